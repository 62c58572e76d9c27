"""Unit tests of the scan stages of :mod:`labkit.scans` on synthetic clouds (issue #16).

No renderer and no SimRig: every cloud is sampled with numpy from a box-shaped room (floor,
ceiling, four walls) with a few clutter boxes, so that ICP is constrained in all six degrees
of freedom. A "measurement" of the room from a base pose ``T_true`` placed at the believed
pose ``T_believed`` is the room's points mapped by ``T_believed @ inv(T_true)``; the
registration must find the correction ``T_true @ inv(T_believed)``. Every panorama samples
the room afresh (its own points and 1 mm of noise), so that no two clouds share points.

Grouped by stage, one class per function (kornia's layout): the uncertainty model, the yaw
helpers, the loop-closure spreading, the sector ICP and its gate, the panorama registration
(gate, acceptance, rejection, uncertainty), the pose graph, the placement of the frames and
the parameters dataclasses.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib

import numpy as np
import open3d as o3d
import pytest

from labkit import scans
from labkit.camera import Frame, Intrinsics
from labkit.config import CONFIG_DIR, load_config
from labkit.errors import ConfigError
from labkit.poses import invert, make_pose, rot_x, rot_y, rot_z
from labkit.recon import registration
from labkit.scans.params import FigureScanParams, MobileScanParams, RoomScanParams

# --------------------------------------------------------------------------------------------
# The synthetic scene
# --------------------------------------------------------------------------------------------

#: the room: a box of 4 x 3 x 2.4 m, floor at z = 0, centred on the origin in x and y
ROOM_SIZE = (4.0, 3.0, 2.4)
#: clutter boxes (centre, size), metres: they break the symmetries of the bare room
CLUTTER = [
    ((0.6, 0.5, 0.4), (0.5, 0.4, 0.8)),
    ((-1.2, -0.8, 0.55), (0.4, 0.6, 1.1)),
    ((1.3, -1.0, 0.25), (0.3, 0.3, 0.5)),
    ((-0.5, 1.1, 0.75), (0.6, 0.3, 0.3)),
]
#: mean point spacing (metres): about 25 000 points for the room, enough neighbours for the
#: normals of the 5 cm ICP level (estimated within 2 voxels)
SPACING_M = 0.05
#: 1-sigma noise of a "measured" point (metres), a little below the 1.25 cm finest ICP voxel
NOISE_M = 0.001


def _box_surface(rng, center, size, spacing):
    """Points uniformly on the six faces of a box (numbers in proportion to their areas)."""
    s = np.asarray(size, dtype=np.float64)
    areas = np.array([s[1] * s[2]] * 2 + [s[0] * s[2]] * 2 + [s[0] * s[1]] * 2)
    n = int(areas.sum() / spacing**2)
    face = rng.choice(6, n, p=areas / areas.sum())
    pts = rng.uniform(-0.5, 0.5, (n, 3)) * s
    axis = face // 2
    pts[np.arange(n), axis] = np.where(face % 2 == 0, -0.5, 0.5) * s[axis]
    return pts + np.asarray(center, dtype=np.float64)


def room_points(rng, spacing=SPACING_M, noise=NOISE_M):
    """(N, 3) world points of the room and its clutter, with Gaussian noise."""
    w, d, h = ROOM_SIZE
    parts = [_box_surface(rng, (0.0, 0.0, h / 2), ROOM_SIZE, spacing)]
    parts += [_box_surface(rng, c, s, spacing) for c, s in CLUTTER]
    pts = np.vstack(parts)
    return pts + rng.normal(0.0, noise, pts.shape)


def cloud(points):
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points)))


def moved(points, T):
    """``points`` (N, 3) mapped by the (4, 4) ``T``."""
    T = np.asarray(T)
    return points @ T[:3, :3].T + T[:3, 3]


def base_pose(x, y, yaw_deg):
    """A rover base pose: on the floor, turned by ``yaw_deg`` about the vertical."""
    return make_pose(rot_z(math.radians(yaw_deg)), [x, y, 0.0])


def yaw_deg(T):
    R = np.asarray(T)[:3, :3]
    return math.degrees(math.atan2(R[1, 0], R[0, 0]))


def pose_error(T_est, T_true):
    """(metres, degrees) of ``T_est`` relative to ``T_true``."""
    return registration.correction_size(T_true, T_est)


def panorama(stop, T_odo, T_true, rng, *, frames=None, corrections=None):
    """A :class:`labkit.scans.Panorama` of the room measured from ``T_true`` and placed at
    the odometry ``T_odo``: its merged world cloud, no views (the registration reads only the
    cloud and ``T_world_base``)."""
    pts = moved(room_points(rng), T_odo @ invert(T_true))
    frames = frames or []
    pcd = cloud(pts)
    # normals, as labkit's registration clouds carry them (towards the believed base, 1 m up)
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(2 * SPACING_M, 30))
    pcd.orient_normals_towards_camera_location(T_odo[:3, 3] + [0.0, 0.0, 1.0])
    return scans.Panorama(
        stop=stop,
        frames=frames,
        truths=[None] * len(frames),
        T_world_base=T_odo,
        T_true_base=T_true,
        clouds=[],
        view_corrections=corrections or [],
        view_icp=[],
        cloud=pcd,
    )


@pytest.fixture(scope="module", params=["tsdf", "poisson"])
def params(request):
    """The mobile scan's own parameters (experiments/mobile_scan.toml): hop 0.4 m, gate 20 mm,
    ICP 5 cm / 0.1 m then two finer levels; on labkit's path ("tsdf": registration clouds
    with normals, the source at 5 cm, the thresholds on the prepared clouds) and the study's
    ("poisson": both clouds down-sampled again at each level)."""
    return MobileScanParams.defaults().replace(mesh_method=request.param)


def hop_sigma(p, distance_m):
    return scans.odometric_uncertainty_m(
        distance_m,
        drift_per_m=p.uncertainty_drift_per_m,
        heading_sigma_deg=p.uncertainty_heading_sigma_deg,
        lever_arm_m=p.uncertainty_lever_arm_m,
        include_heading=p.uncertainty_heading,
    )


# --------------------------------------------------------------------------------------------
# 1. The odometric uncertainty model
# --------------------------------------------------------------------------------------------


class TestOdometricUncertainty:
    MODEL = dict(drift_per_m=0.0175, heading_sigma_deg=0.87, lever_arm_m=1.5)

    def test_zero_at_the_start(self):
        assert scans.odometric_uncertainty_m(0.0, **self.MODEL) == 0.0
        assert scans.odometric_uncertainty_m(0.0, **self.MODEL, include_heading=False) == 0.0

    @pytest.mark.parametrize("distance_m", [0.4, 1.0, 2.0, 7.3])
    def test_translation_only_is_drift_times_distance(self, distance_m):
        got = scans.odometric_uncertainty_m(distance_m, **self.MODEL, include_heading=False)
        # one multiplication: exact to the last bits
        assert got == pytest.approx(0.0175 * distance_m, rel=1e-12)

    def test_study_drift_is_35_mm_per_2_m(self):
        got = scans.odometric_uncertainty_m(2.0, **self.MODEL, include_heading=False)
        assert got == pytest.approx(0.035, rel=1e-12)

    @pytest.mark.parametrize("distance_m", [0.4, 0.8, 2.0])
    def test_heading_adds_in_quadrature(self, distance_m):
        got = scans.odometric_uncertainty_m(distance_m, **self.MODEL)
        expected = math.hypot(0.0175 * distance_m, 1.5 * math.radians(0.87))
        assert got == pytest.approx(expected, rel=1e-12)

    def test_one_hop_of_the_study_exceeds_the_20_mm_gate(self):
        # 7 mm of drift and 22.8 mm of heading lever: 23.8 mm, so the study's ICP runs
        got = scans.odometric_uncertainty_m(0.4, **self.MODEL)
        assert got == pytest.approx(0.02382, abs=1e-5)
        assert got > 0.020
        assert scans.odometric_uncertainty_m(0.4, **self.MODEL, include_heading=False) < 0.020

    @pytest.mark.parametrize("include_heading", [True, False])
    def test_monotone_in_distance(self, include_heading):
        d = np.linspace(0.0, 10.0, 101)
        u = [
            scans.odometric_uncertainty_m(x, **self.MODEL, include_heading=include_heading)
            for x in d
        ]
        assert np.all(np.diff(u) > 0)

    def test_scan_params_feed_the_model(self, params):
        # register_panoramas reads the model from the params (uncertainty_* keys)
        assert hop_sigma(params, 0.4) == pytest.approx(
            math.hypot(
                params.uncertainty_drift_per_m * 0.4,
                params.uncertainty_lever_arm_m * math.radians(params.uncertainty_heading_sigma_deg),
            ),
            rel=1e-12,
        )


# --------------------------------------------------------------------------------------------
# 2. yaw_about / project_to_yaw
# --------------------------------------------------------------------------------------------


class TestYawHelpers:
    PIVOT = np.array([0.7, -0.3, 1.2])

    @pytest.mark.parametrize("angle_deg", [-30.0, -1.0, 0.5, 90.0, 179.0])
    def test_pivot_is_a_fixed_point(self, angle_deg):
        T = registration.yaw_about(self.PIVOT, math.radians(angle_deg))
        # float rounding of R @ c - R @ c only
        np.testing.assert_allclose(moved(self.PIVOT[None], T)[0], self.PIVOT, atol=1e-12)
        assert yaw_deg(T) == pytest.approx(angle_deg, abs=1e-9)

    def test_points_on_the_axis_stay_and_others_turn_about_it(self):
        T = registration.yaw_about(self.PIVOT, math.radians(90.0))
        on_axis = self.PIVOT + [0.0, 0.0, 0.8]
        np.testing.assert_allclose(moved(on_axis[None], T)[0], on_axis, atol=1e-12)
        # 1 m along +x from the pivot goes to 1 m along +y (a right-handed turn about +z)
        p = self.PIVOT + [1.0, 0.0, 0.0]
        np.testing.assert_allclose(moved(p[None], T)[0], self.PIVOT + [0.0, 1.0, 0.0], atol=1e-12)

    @pytest.mark.parametrize("angle_deg", [-7.0, 0.0, 2.5, 120.0])
    def test_pure_yaw_projects_onto_itself(self, angle_deg):
        T = registration.yaw_about(self.PIVOT, math.radians(angle_deg))
        P = registration.project_to_yaw(T, self.PIVOT)
        np.testing.assert_allclose(P, T, atol=1e-12)

    def test_roll_pitch_and_translation_are_dropped(self):
        yaw = math.radians(3.0)
        R = rot_z(yaw) @ rot_y(math.radians(2.0)) @ rot_x(math.radians(-1.5))
        T = make_pose(R, [0.05, -0.02, 0.03])
        P = registration.project_to_yaw(T, self.PIVOT)
        # roll and pitch together tilt the heading by about their product (second order:
        # 2 deg x 1.5 deg = 0.05 deg): 0.1 deg
        assert yaw_deg(P) == pytest.approx(3.0, abs=0.1)
        # what remains is a rotation about the vertical through the pivot, nothing else
        np.testing.assert_allclose(P[:3, :3] @ [0, 0, 1.0], [0, 0, 1.0], atol=1e-12)
        np.testing.assert_allclose(moved(self.PIVOT[None], P)[0], self.PIVOT, atol=1e-12)
        np.testing.assert_allclose(
            P, registration.yaw_about(self.PIVOT, math.radians(yaw_deg(P))), atol=1e-12
        )

    @pytest.mark.parametrize("tilt", [rot_x, rot_y], ids=["roll", "pitch"])
    def test_a_single_tilt_leaves_the_yaw_exact(self, tilt):
        # one tilt alone (no product of two) keeps every horizontal axis' heading but one
        # at its yaw exactly: float rounding only
        T = make_pose(rot_z(math.radians(-4.0)) @ tilt(math.radians(5.0)), [0.1, 0.0, 0.0])
        P = registration.project_to_yaw(T, self.PIVOT)
        assert yaw_deg(P) == pytest.approx(-4.0, abs=1e-9)


# --------------------------------------------------------------------------------------------
# 3. _spread_loop_yaw
# --------------------------------------------------------------------------------------------


def _loop_result(T):
    return registration.IcpResult(T, T, 1.0, 0.0, True)


class TestSpreadLoopYaw:
    PIVOT = np.array([0.2, 0.4, 0.3])

    @pytest.mark.parametrize("n_views", [3, 6, 12])
    def test_view_k_gets_k_over_n_minus_1(self, n_views):
        rng = np.random.default_rng(n_views)
        delta_deg = -2.4
        corrections = [np.eye(4)] + [
            registration.yaw_about(self.PIVOT, math.radians(a))
            for a in rng.uniform(-3.0, 3.0, n_views - 1)
        ]
        loop = _loop_result(registration.yaw_about(self.PIVOT, math.radians(delta_deg)))
        out = scans.refine._spread_loop_yaw(list(corrections), loop, self.PIVOT)
        assert len(out) == n_views
        assert out[0] is corrections[0]  # view 0 is the reference: unchanged
        for k in range(1, n_views):
            extra = out[k] @ invert(corrections[k])
            share = delta_deg * k / (n_views - 1)
            # composition of exact rotations: float rounding only
            assert yaw_deg(extra) == pytest.approx(share, abs=1e-9), k
            np.testing.assert_allclose(
                extra, registration.yaw_about(self.PIVOT, math.radians(share)), atol=1e-12
            )
        # the last view gets all of the loop's yaw
        assert yaw_deg(out[-1] @ invert(corrections[-1])) == pytest.approx(delta_deg, abs=1e-9)

    def test_only_the_yaw_of_the_loop_is_spread(self):
        # a loop result with some roll and translation: only its yaw, about the pivot
        T = make_pose(rot_z(math.radians(1.0)) @ rot_x(math.radians(0.5)), [0.1, 0.0, 0.05])
        out = scans.refine._spread_loop_yaw([np.eye(4)] * 3, _loop_result(T), self.PIVOT)
        np.testing.assert_allclose(
            out[1], registration.yaw_about(self.PIVOT, math.radians(0.5)), atol=1e-12
        )
        np.testing.assert_allclose(
            out[2], registration.yaw_about(self.PIVOT, math.radians(1.0)), atol=1e-12
        )


# --------------------------------------------------------------------------------------------
# 4. register_sequential: the yaw-only sector ICP of a pan and its gate
# --------------------------------------------------------------------------------------------

#: the pan axis (a camera 1.2 m above the floor, off the room's centre)
PAN_PIVOT = np.array([0.25, -0.15, 1.2])


def sector_views(rng, centers_deg, half_width_deg=60.0):
    """World points of the room seen from the pan axis, one sector of azimuth each
    (``half_width_deg`` either side of its centre: 30 deg steps overlap by 90 deg)."""
    out = []
    for c in centers_deg:
        pts = room_points(rng)
        az = np.degrees(np.arctan2(pts[:, 1] - PAN_PIVOT[1], pts[:, 0] - PAN_PIVOT[0]))
        off = (az - c + 180.0) % 360.0 - 180.0
        out.append(pts[np.abs(off) <= half_width_deg])
    return out


def pan_head_error(views, perturb_deg):
    """Each view turned by its pan-head error about the pan axis, as clouds."""
    return [
        cloud(moved(v, registration.yaw_about(PAN_PIVOT, math.radians(e))))
        for v, e in zip(views, perturb_deg, strict=True)
    ]


#: the sector ICP of acquire_stop (20 iterations, fitness 0.3, 8 deg, 5 cm voxels, against the
#: previous view) at a 5 cm threshold instead of its 10 cm: at 10 cm the points of a view past
#: the edge of the previous view's sector pair with the wrong faces at the room's corners and
#: bias each pair by up to 0.03 deg (0.1-0.3 deg with narrower sectors), which would pile up
#: along the chain; at 5 cm a pair lands within 0.015 deg of the truth
SECTOR_ICP = dict(
    threshold_m=0.05,
    max_iterations=20,
    min_fitness=0.3,
    max_correction_deg=8.0,
    against="previous",
    voxel_m=0.05,
)
#: a pan of 5 views, 30 deg apart
CENTERS = [0.0, 30.0, 60.0, 90.0, 120.0]


@pytest.fixture(scope="module")
def views():
    return sector_views(np.random.default_rng(4), CENTERS)


class TestRegisterSequential:
    PERTURB_DEG = [0.0, 1.5, -1.0, 2.0, 0.5]  # pan-head error of each view (view 0: none)

    def test_corrections_undo_the_pan_head_error(self, views):
        clouds = pan_head_error(views, self.PERTURB_DEG)
        corrections, results = scans.register_sequential(clouds, yaw_pivot=PAN_PIVOT, **SECTOR_ICP)
        assert len(corrections) == len(clouds) and len(results) == len(clouds) - 1
        assert all(r.accepted for r in results), [r.reason for r in results]
        np.testing.assert_array_equal(corrections[0], np.eye(4))
        for k, (T, e) in enumerate(zip(corrections, self.PERTURB_DEG, strict=True)):
            # 0.03 deg: up to 0.015 deg a pair (see SECTOR_ICP), chained over 4 pairs
            assert yaw_deg(T) == pytest.approx(-e, abs=0.03), k
            # a pure yaw about the pan axis (the projection), nothing else
            np.testing.assert_allclose(moved(PAN_PIVOT[None], T)[0], PAN_PIVOT, atol=1e-9)
            np.testing.assert_allclose(T[:3, :3] @ [0, 0, 1.0], [0, 0, 1.0], atol=1e-12)

    def test_accumulated_registers_to_the_union(self, views):
        clouds = pan_head_error(views, self.PERTURB_DEG)
        corrections, results = scans.register_sequential(
            clouds, yaw_pivot=PAN_PIVOT, **{**SECTOR_ICP, "against": "accumulated"}
        )
        assert all(r.accepted for r in results), [r.reason for r in results]
        for k, (T, e) in enumerate(zip(corrections, self.PERTURB_DEG, strict=True)):
            assert yaw_deg(T) == pytest.approx(-e, abs=0.03), k  # as above

    def test_without_a_pivot_the_correction_is_a_full_pose(self, views):
        clouds = pan_head_error(views[:2], [0.0, 1.5])
        corrections, results = scans.register_sequential(clouds, **SECTOR_ICP)
        assert results[0].accepted
        # ICP alone finds the turn about the pan axis: 0.015 deg as above, and 3 mm at the
        # pivot (a yaw error of 0.015 deg is 0.5 mm at 2 m; the rest is sampling)
        assert yaw_deg(corrections[1]) == pytest.approx(-1.5, abs=0.015)
        dt, dr = pose_error(corrections[1], registration.yaw_about(PAN_PIVOT, math.radians(-1.5)))
        assert dt < 0.003 and dr < 0.05

    def test_a_correction_beyond_the_gate_is_rejected_and_leaves_identity(self, views):
        clouds = pan_head_error(views[:2], [0.0, 5.0])
        corrections, results = scans.register_sequential(
            clouds, yaw_pivot=PAN_PIVOT, **{**SECTOR_ICP, "max_correction_deg": 2.0}
        )
        (res,) = results
        assert not res.accepted
        assert "rotation jump" in res.reason
        # ICP itself found the 5 deg (0.015 deg as above); it is the gate that refused it
        assert res.correction_deg == pytest.approx(5.0, abs=0.015)
        assert yaw_deg(res.refined) == pytest.approx(-5.0, abs=0.015)
        np.testing.assert_array_equal(corrections[1], np.eye(4))
        np.testing.assert_array_equal(res.transformation, np.eye(4))

    def test_the_same_error_within_the_gate_is_accepted(self, views):
        clouds = pan_head_error(views[:2], [0.0, 5.0])
        corrections, results = scans.register_sequential(clouds, yaw_pivot=PAN_PIVOT, **SECTOR_ICP)
        assert results[0].accepted, results[0].reason
        assert yaw_deg(corrections[1]) == pytest.approx(-5.0, abs=0.015)  # as above

    def test_rejected_view_stays_and_the_next_registers_to_it(self, views):
        # view 1 is refused (5 deg > 2 deg), so view 2 is registered to the unrefined view 1
        clouds = pan_head_error(views[:3], [0.0, 5.0, 5.5])
        corrections, results = scans.register_sequential(
            clouds, yaw_pivot=PAN_PIVOT, **{**SECTOR_ICP, "max_correction_deg": 2.0}
        )
        assert [r.accepted for r in results] == [False, True]
        np.testing.assert_array_equal(corrections[1], np.eye(4))
        # view 2 is aligned to where view 1 was left (0.5 deg off it), not to the truth;
        # 0.03 deg: both sectors turned by 5 deg put the overlap's edges on other faces than
        # in the unturned pairs (measured 0.023 deg)
        assert yaw_deg(corrections[2]) == pytest.approx(-0.5, abs=0.03)

    def test_refine_views_notes_the_rejection_and_moves_the_clouds(self, views):
        clouds = pan_head_error(views[:3], [0.0, 5.0, 5.5])
        before = [np.asarray(c.points).copy() for c in clouds]
        out, corrections, results, notes = scans.refine_views(
            clouds,
            label="stop 0 sector",
            yaw_pivot=PAN_PIVOT,
            **{**SECTOR_ICP, "max_correction_deg": 2.0},
        )
        assert notes == [f"stop 0 sector 1: ICP rejected ({results[0].reason})"]
        for pts, c, T in zip(before, out, corrections, strict=True):
            np.testing.assert_allclose(np.asarray(c.points), moved(pts, T), atol=1e-12)

    def test_against_must_be_known(self, views):
        with pytest.raises(ConfigError, match="against"):
            scans.register_sequential(
                [cloud(v) for v in views[:2]], **{**SECTOR_ICP, "against": "first"}
            )


class TestLoopClosure:
    """A full pan whose chain breaks once: view 6 shares nothing with view 5 (a 120 deg
    jump), so its ICP is refused (fitness 0). The pan head's error accumulates, step by step,
    as a timed-pulse servo's does: view 6 keeps view 5's correction (the last fix carried),
    so views 6-8 are off by the one step's error, not by all the steps before it; the last
    view overlaps the first, and the loop closure spreads what is left over the chain."""

    CENTERS = [0.0, 30.0, 60.0, 90.0, 120.0, 150.0, 270.0, 300.0, 330.0]
    STEP_DEG = [0.0, 0.8, 0.5, 0.6, 0.4, 0.7, 0.3, 0.5, 0.4]
    PERTURB_DEG = list(np.cumsum(STEP_DEG))  # 0 ... 4.2 deg at the last view

    @pytest.fixture(scope="class")
    @classmethod
    def pan(cls):
        clouds = pan_head_error(
            sector_views(np.random.default_rng(12), cls.CENTERS), cls.PERTURB_DEG
        )
        open_chain = scans.register_sequential(clouds, yaw_pivot=PAN_PIVOT, **SECTOR_ICP)
        closed = scans.register_sequential(
            clouds, yaw_pivot=PAN_PIVOT, close_loop=True, **SECTOR_ICP
        )
        return open_chain, closed

    def residual_deg(self, corrections):
        return np.array(
            [yaw_deg(T) + e for T, e in zip(corrections, self.PERTURB_DEG, strict=True)]
        )

    def test_the_open_chain_keeps_the_break(self, pan):
        (corrections, results), _ = pan
        assert [r.accepted for r in results] == [True] * 5 + [False] + [True] * 2
        assert "fitness" in results[5].reason
        # views 0-5 on the truth, views 6-8 off by view 6's one step (0.3 deg), not by the
        # 3.3 deg the servo had accumulated there; 0.05 deg: 0.015 deg a pair (see
        # SECTOR_ICP) over up to 5 pairs
        step = self.STEP_DEG[6]
        expected = [0.0] * 6 + [step] * 3
        np.testing.assert_allclose(self.residual_deg(corrections), expected, atol=0.05)

    def test_the_loop_spreads_the_leftover_yaw_linearly(self, pan):
        _, (corrections, results) = pan
        # the view-to-view results, then the loop closure (last view to the first) last
        assert len(results) == len(self.CENTERS)
        loop = results[-1]
        assert loop.accepted, loop.reason
        step = self.STEP_DEG[6]
        # 0.08 deg: the loop pair's own ICP precision on a 0.3 deg residual
        assert yaw_deg(loop.transformation) == pytest.approx(-step, abs=0.08)
        # view k gets k / 8 of the loop's yaw: the last view ends on the first
        n = len(self.CENTERS) - 1
        expected = [-step * k / n + (step if k >= 6 else 0.0) for k in range(n + 1)]
        np.testing.assert_allclose(self.residual_deg(corrections), expected, atol=0.08)
        assert abs(self.residual_deg(corrections)[-1]) < 0.08

    def test_loop_needs_a_pivot(self, views):
        clouds = pan_head_error(views, [0.0] * len(views))
        _, results = scans.register_sequential(clouds, close_loop=True, **SECTOR_ICP)
        assert len(results) == len(views) - 1  # no loop result without a pan axis


# --------------------------------------------------------------------------------------------
# 5. register_panoramas: the gate, acceptance, rejection and the uncertainty
# --------------------------------------------------------------------------------------------


def true_bases(n, hop_m=0.4):
    """The true base poses of a straight traverse along x, ``hop_m`` apart (the TOML's)."""
    return [base_pose(-0.6 + hop_m * s, 0.1, 0.0) for s in range(n)]


def odometry_error(T_true, dx=0.02, dy=-0.0224, dyaw_deg=1.0):
    """A believed base pose off ``T_true`` by a world-frame error: 1 deg about the vertical
    through the origin and 3 cm (seen from the base: 3 cm +- 4 mm and 1 deg)."""
    return make_pose(rot_z(math.radians(dyaw_deg)), [dx, dy, 0.0]) @ T_true


class TestRegisterPanoramas:
    @pytest.fixture(scope="class")
    @classmethod
    def two_stops(cls, params):
        rng = np.random.default_rng(1)
        truth = true_bases(2)
        odo = [truth[0], odometry_error(truth[1])]
        panos = [panorama(s, odo[s], truth[s], rng) for s in range(2)]
        before = [np.asarray(p.cloud.points).copy() for p in panos]
        reg = scans.register_panoramas(panos, params)
        return panos, truth, odo, reg, before

    def test_odometry_error_is_3_cm_and_1_deg(self, two_stops):
        _, truth, odo, _, _ = two_stops
        dt, dr = pose_error(odo[1], truth[1])
        assert dt == pytest.approx(0.03, abs=2e-3) and dr == pytest.approx(1.0, abs=1e-9)

    def test_icp_is_invoked_and_accepted(self, two_stops, params):
        _, _, _, reg, _ = two_stops
        # one hop: 23.8 mm > the 20 mm gate
        assert reg.uncertainty_m[1] > params.icp_gate_m
        assert reg.invoked == [False, True]
        assert len(reg.icp) == 1 and reg.icp[0].accepted, reg.icp[0].reason
        assert reg.notes == []

    def test_final_base_is_the_truth(self, two_stops):
        _, truth, odo, reg, _ = two_stops
        np.testing.assert_array_equal(reg.final_base[0], odo[0])  # stop 0: never moved
        dt, dr = pose_error(reg.final_base[1], truth[1])
        # 3 mm / 0.2 deg: point-to-plane ICP of two independent 1 mm-noise samplings of the
        # same planes lands well inside that (measured: 0.7 mm, 0.02 deg)
        assert dt < 0.003 and dr < 0.2
        # the correction is the one stored
        np.testing.assert_allclose(reg.final_base[1], reg.corrections[1] @ odo[1], atol=1e-12)

    def test_panoramas_are_not_changed(self, two_stops):
        panos, _, _, _, before = two_stops
        for pano, pts in zip(panos, before, strict=True):
            np.testing.assert_array_equal(np.asarray(pano.cloud.points), pts)

    def test_a_huge_gate_keeps_the_odometry_exactly(self, two_stops, params):
        panos, _, odo, _, _ = two_stops
        reg = scans.register_panoramas(panos, params.replace(icp_gate_m=1e9))
        assert reg.invoked == [False, False] and reg.icp == [] and reg.notes == []
        for T, T_odo, C in zip(reg.final_base, odo, reg.corrections, strict=True):
            np.testing.assert_array_equal(C, np.eye(4))
            np.testing.assert_array_equal(T, T_odo)

    def test_translation_only_model_stays_under_the_gate(self, two_stops, params):
        # 0.4 m x 17.5 mm/m = 7 mm < 20 mm: the translation-only reading never runs ICP
        panos, _, odo, _, _ = two_stops
        reg = scans.register_panoramas(panos, params.replace(uncertainty_heading=False))
        assert reg.invoked == [False, False]
        assert reg.uncertainty_m[1] == pytest.approx(0.007, rel=1e-12)
        np.testing.assert_array_equal(reg.final_base[1], odo[1])

    def test_an_implausible_odometry_error_is_rejected(self, params):
        # 0.5 m is beyond the gate's 3 sigma (about 0.17 m) and beyond ICP's 0.1 m reach
        rng = np.random.default_rng(2)
        truth = true_bases(2)
        odo = [truth[0], make_pose(None, [0.5, 0.0, 0.0]) @ truth[1]]
        panos = [panorama(s, odo[s], truth[s], rng) for s in range(2)]
        reg = scans.register_panoramas(panos, params)
        assert reg.invoked == [False, True]
        assert len(reg.icp) == 1 and not reg.icp[0].accepted
        assert len(reg.notes) == 1
        assert reg.notes[0].startswith("stop 1: ICP rejected (")
        assert "odometry kept" in reg.notes[0]
        np.testing.assert_array_equal(reg.corrections[1], np.eye(4))
        np.testing.assert_array_equal(reg.final_base[1], odo[1])

    def test_gate_of_the_correction(self, params):
        # the largest plausible correction: 3 sigma of heading and pan yaw plus the margin,
        # and the pan sigma's lever arm
        max_deg, pan_lever = scans.mobile._yaw_gate(params)
        assert max_deg == pytest.approx(3 * math.hypot(0.87, 2.0) + 1.0, rel=1e-12)
        assert pan_lever == pytest.approx(1.5 * math.radians(2.0), rel=1e-12)

    def test_uncertainty_follows_the_accumulated_hops(self, params):
        rng = np.random.default_rng(3)
        truth = true_bases(4)
        panos = [panorama(s, truth[s], truth[s], rng) for s in range(4)]
        reg = scans.register_panoramas(panos, params.replace(icp_gate_m=1e9))
        expected = [hop_sigma(params, s * params.hop_m) for s in range(4)]
        # the distances are sums of 0.4 m hops: float rounding only
        assert reg.uncertainty_m == pytest.approx(expected, rel=1e-12)
        assert reg.uncertainty_m[0] == 0.0
        assert np.all(np.diff(reg.uncertainty_m) > 0)


# --------------------------------------------------------------------------------------------
# 6. The pose graph over the stops
# --------------------------------------------------------------------------------------------

#: odometry error of each hop, in the rover's frame: 12 mm long, 6 mm to the left, 0.5 deg
HOP_ERROR = make_pose(rot_z(math.radians(0.5)), [0.012, 0.006, 0.0])


def drifting_odometry(truth, hop_error=HOP_ERROR):
    """Dead reckoning: each hop's true motion composed with ``hop_error`` (errors pile up)."""
    odo = [truth[0]]
    for s in range(1, len(truth)):
        odo.append(odo[-1] @ invert(truth[s - 1]) @ truth[s] @ hop_error)
    return odo


class TestStopPoseGraph:
    N = 4

    @pytest.fixture(scope="class")
    @classmethod
    def chain(cls):
        rng = np.random.default_rng(6)
        truth = true_bases(cls.N)
        odo = drifting_odometry(truth)
        panos = [panorama(s, odo[s], truth[s], rng) for s in range(cls.N)]
        return panos, truth, odo

    @pytest.fixture(scope="class")
    @classmethod
    def with_graph(cls, chain, params):
        panos, _, _ = chain
        p = params.replace(pose_graph=True)
        return scans.register_panoramas(panos, p), scans.register_panoramas(panos, p)

    def test_odometry_drifts(self, chain):
        _, truth, odo = chain
        errors = [pose_error(odo[s], truth[s]) for s in range(self.N)]
        assert errors[0] == (0.0, 0.0)
        # 0.5 deg a hop: 1.5 deg at stop 3, and more than 3 cm off
        assert errors[-1][1] == pytest.approx(1.5, abs=1e-9)
        assert errors[-1][0] > 0.03
        assert all(errors[s][0] < errors[s + 1][0] for s in range(self.N - 1))

    def test_final_bases_are_closer_to_the_truth_than_the_odometry(self, chain, with_graph):
        _, truth, odo = chain
        reg, _ = with_graph
        assert reg.invoked == [False] + [True] * (self.N - 1)
        assert all(r.accepted for r in reg.icp), [r.reason for r in reg.icp]
        # the pose graph ran: its result is not the sequential corrections'
        sequential = [C @ T for C, T in zip(reg.corrections, odo, strict=True)]
        assert any(
            not np.array_equal(a, b) for a, b in zip(reg.final_base, sequential, strict=True)
        )
        for s in range(1, self.N):
            dt, dr = pose_error(reg.final_base[s], truth[s])
            dt_odo, dr_odo = pose_error(odo[s], truth[s])
            # 5 mm / 0.2 deg: ICP edges of independent 1 mm-noise samplings of the same room
            # carry sub-millimetre information; the graph must keep it
            assert dt < 0.005 and dr < 0.2, (s, dt, dr)
            assert dt < dt_odo / 4 and dr < dr_odo / 2, s

    def test_reference_stop_is_held(self, chain, with_graph):
        _, _, odo = chain
        reg, _ = with_graph
        # node 0 is the graph's fixed reference: float rounding of the optimiser only
        np.testing.assert_allclose(reg.final_base[0], odo[0], atol=1e-9)

    def test_deterministic(self, with_graph):
        a, b = with_graph
        for x, y in zip(a.final_base, b.final_base, strict=True):
            np.testing.assert_array_equal(x, y)
        for x, y in zip(a.corrections, b.corrections, strict=True):
            np.testing.assert_array_equal(x, y)
        assert a.notes == b.notes

    def test_stop_pose_graph_alone_fixes_raw_odometry(self, chain, params):
        # no sequential correction at all: the ICP edges between every pair of stops do it
        panos, truth, odo = chain
        notes: list[str] = []
        final = scans.stop_pose_graph(
            odo,
            [p.cloud for p in panos],
            [np.eye(4)] * self.N,
            [hop_sigma(params, s * params.hop_m) for s in range(self.N)],
            scans.panorama_aligner(params),
            max_correspondence_m=params.icp_threshold_m,
            max_correction_m=params.pose_graph_max_correction_m,
            max_correction_deg=scans.mobile._yaw_gate(params)[0],
            notes=notes,
        )
        assert notes == []
        for s in range(1, self.N):
            dt, dr = pose_error(final[s], truth[s])
            assert dt < 0.005 and dr < 0.2, (s, dt, dr)  # as above

    def test_icp_levels(self):
        # the docstring's example: 5 cm / 0.1 m -> 2.5 cm / 4 cm -> 1.25 cm / 1.6 cm
        levels = scans.icp_levels(0.05, 0.1, 50, 2, 30)
        assert len(levels) == 3
        np.testing.assert_allclose(
            np.array(levels),
            [[0.05, 0.1, 50], [0.025, 0.04, 30], [0.0125, 0.016, 30]],
            rtol=1e-12,
        )
        assert scans.icp_levels(0.05, 0.1, 50, 0, 30) == [(0.05, 0.1, 50)]


class TestGateAfterAFix:
    """The gate counts the uncertainty "since the last accepted fix", so a fix must be carried
    to the stops after it: a stop the gate skips is placed from the fixed stop by the relative
    odometry, not left at its raw odometry, whose error has piled up since the start (a bug
    this test found, fixed in register_panoramas)."""

    @pytest.fixture(scope="class")
    @classmethod
    def skipped_after_fix(cls, params):
        # gate 25 mm, between one hop (23.8 mm) and two hops (26.7 mm) of uncertainty: stop 1
        # skipped, stop 2 registered (0.8 m since the start), stop 3 skipped (0.4 m since the
        # fix) although uncertainty_m[3] is 31 mm; no pose graph to repair it afterwards
        rng = np.random.default_rng(9)
        truth = true_bases(4)
        odo = drifting_odometry(truth)
        panos = [panorama(s, odo[s], truth[s], rng) for s in range(4)]
        p = params.replace(icp_gate_m=0.025, pose_graph=False)
        return truth, odo, scans.register_panoramas(panos, p), p

    def test_the_gate_decisions(self, skipped_after_fix):
        _, _, reg, p = skipped_after_fix
        assert reg.invoked == [False, False, True, False]
        assert [r.accepted for r in reg.icp] == [True]
        assert reg.uncertainty_m[3] > p.icp_gate_m  # from the start: above the gate

    # was a bug (found by this test): the skipped stop was left at its raw odometry
    def test_a_skipped_stop_after_a_fix_is_not_left_at_raw_odometry(self, skipped_after_fix):
        truth, odo, reg, _ = skipped_after_fix
        dt_odo, _ = pose_error(odo[3], truth[3])
        dt, _ = pose_error(reg.final_base[3], truth[3])
        # placed from the fixed stop 2 by one hop of odometry: exactly stop 2's correction
        # carried along the relative odometry
        np.testing.assert_allclose(reg.final_base[3], reg.corrections[2] @ odo[3], atol=1e-12)
        # so it carries the fix's own error (13 mm: its map holds stop 1 unregistered) plus one
        # hop of drift, not all three hops (measured 27.6 mm against 45.9 mm of raw odometry)
        assert dt < 0.7 * dt_odo, (dt, dt_odo)


# --------------------------------------------------------------------------------------------
# 7. place_frames
# --------------------------------------------------------------------------------------------


def _frames(poses):
    K = Intrinsics(width=4, height=3, fx=2.0, fy=2.0, cx=1.5, cy=1.0)
    return [Frame(None, np.zeros((3, 4), np.float32), K, T_world_cam=T) for T in poses]


class TestPlaceFrames:
    @pytest.fixture
    def pano(self):
        rng = np.random.default_rng(7)
        T_base = base_pose(0.3, -0.2, 20.0)
        mount = (T_base @ [0.1, 0.0, 0.3, 1.0])[:3]
        cams = [T_base @ make_pose(rot_z(math.radians(a)), [0.1, 0.0, 0.3]) for a in (0, 60, 120)]
        corrections = [np.eye(4)] + [
            registration.yaw_about(mount, math.radians(a)) for a in (0.7, -1.1)
        ]
        return panorama(0, T_base, T_base, rng, frames=_frames(cams), corrections=corrections)

    def test_unmoved_base_keeps_the_view_corrections_exactly(self, pano):
        poses, clouds = scans.place_frames([pano], [pano.T_world_base])
        assert poses.shape == (3, 4, 4)
        for P, C, f in zip(poses, pano.view_corrections, pano.frames, strict=True):
            np.testing.assert_array_equal(P, C @ f.T_world_cam)
        assert clouds[0] is pano.cloud

    def test_equal_but_new_base_moves_nothing(self, pano):
        poses, clouds = scans.place_frames([pano], [pano.T_world_base.copy()])
        for P, C, f in zip(poses, pano.view_corrections, pano.frames, strict=True):
            # T @ inv(T) is the identity up to float rounding
            np.testing.assert_allclose(P, C @ f.T_world_cam, atol=1e-12)
        np.testing.assert_allclose(
            np.asarray(clouds[0].points), np.asarray(pano.cloud.points), atol=1e-12
        )

    def test_moved_base_carries_frames_and_cloud(self, pano):
        before = np.asarray(pano.cloud.points).copy()
        T_final = make_pose(rot_z(math.radians(1.5)), [0.02, -0.01, 0.0]) @ pano.T_world_base
        poses, clouds = scans.place_frames([pano], [T_final])
        move = T_final @ invert(pano.T_world_base)
        for P, C, f in zip(poses, pano.view_corrections, pano.frames, strict=True):
            np.testing.assert_allclose(P, move @ C @ f.T_world_cam, atol=1e-12)
        # a point of the cloud, by hand: the first one, carried by T_final @ inv(T_base)
        p0 = before[0]
        expected = (
            T_final[:3, :3] @ (invert(pano.T_world_base) @ np.r_[p0, 1.0])[:3] + T_final[:3, 3]
        )
        np.testing.assert_allclose(np.asarray(clouds[0].points)[0], expected, atol=1e-12)
        np.testing.assert_allclose(np.asarray(clouds[0].points), moved(before, move), atol=1e-12)
        # the panorama's own cloud (odometry placement) is left as it was
        np.testing.assert_array_equal(np.asarray(pano.cloud.points), before)

    def test_frames_of_several_panoramas_in_capture_order(self, pano):
        rng = np.random.default_rng(8)
        T_b = base_pose(0.7, -0.2, 25.0)
        other = panorama(
            1,
            T_b,
            T_b,
            rng,
            frames=_frames([T_b, T_b @ make_pose(rot_z(1.0))]),
            corrections=[np.eye(4), np.eye(4)],
        )
        poses, clouds = scans.place_frames([pano, other], [pano.T_world_base, other.T_world_base])
        assert poses.shape == (5, 4, 4) and len(clouds) == 2
        np.testing.assert_array_equal(poses[3], T_b)

    def test_one_final_base_per_panorama(self, pano):
        with pytest.raises(ValueError):
            scans.place_frames([pano], [pano.T_world_base, pano.T_world_base])


# --------------------------------------------------------------------------------------------
# 8. scan_params
# --------------------------------------------------------------------------------------------

PARAMS_CLASSES = [FigureScanParams, RoomScanParams, MobileScanParams]


def _toml(cls):
    with (CONFIG_DIR / f"{cls.EXPERIMENT.replace('-', '_')}.toml").open("rb") as fh:
        raw = tomllib.load(fh)
    for table in ("quick", "limits", "targets"):
        raw.pop(table, None)
    return raw


class TestScanParams:
    def test_defaults_are_the_toml(self):
        assert MobileScanParams.defaults() == MobileScanParams.from_config(
            load_config("mobile-scan")
        )

    def test_quick_defaults_take_the_quick_table(self):
        quick = MobileScanParams.defaults(quick=True)
        assert quick.voxel_m == 0.02 and MobileScanParams.defaults().voxel_m == 0.01
        assert (quick.pan_stops, quick.pan_step_deg) == (12, 30.0)  # the study's pan kept

    def test_unknown_key_is_refused_with_the_closest_name(self):
        config = load_config("mobile-scan")
        config["icp_treshold_m"] = 0.1
        with pytest.raises(ConfigError) as err:
            MobileScanParams.from_config(config)
        msg = str(err.value)
        assert "'icp_treshold_m'" in msg
        assert "did you mean 'icp_threshold_m'?" in msg

    def test_missing_key_is_refused(self):
        config = load_config("mobile-scan")
        del config["icp_gate_m"]
        with pytest.raises(ConfigError, match="icp_gate_m"):
            MobileScanParams.from_config(config)

    def test_replace_checks_types(self):
        p = MobileScanParams.defaults()
        with pytest.raises(ConfigError, match="icp_gate_m"):
            p.replace(icp_gate_m="x")
        with pytest.raises(ConfigError, match="icp_treshold_m"):
            p.replace(icp_treshold_m=0.1)

    def test_replace_makes_a_copy_of_a_frozen_instance(self):
        p = MobileScanParams.defaults()
        q = p.replace(stops=3)
        assert q.stops == 3 and p.stops == 2
        assert q.replace(stops=2) == p
        with pytest.raises(dataclasses.FrozenInstanceError):
            p.stops = 5  # type: ignore[misc]
        # an int for a float is fine, and stays a number
        assert p.replace(icp_gate_m=1).icp_gate_m == 1.0

    @pytest.mark.parametrize("cls", PARAMS_CLASSES, ids=lambda c: c.__name__)
    def test_every_field_is_a_toml_key_without_a_literal_default(self, cls):
        raw = _toml(cls)
        for f in dataclasses.fields(cls):
            assert f.name in raw, f"{cls.__name__}.{f.name} is not in its TOML"
            assert f.default is dataclasses.MISSING, f.name
            assert f.default_factory is dataclasses.MISSING, f.name
        # and every key of the TOML is read by someone: a parameter or one of OTHER_KEYS
        assert set(raw) <= set(cls.names()) | cls.OTHER_KEYS | {"seed"}

    @pytest.mark.parametrize("cls", PARAMS_CLASSES, ids=lambda c: c.__name__)
    def test_lists_are_frozen_to_tuples(self, cls):
        p = cls.defaults()
        for name in cls.names():
            assert not isinstance(getattr(p, name), list), name
        hash(p)  # frozen and hashable: no list inside
