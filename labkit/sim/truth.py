"""Ground truth of the digital twin's scans: surface samples a rig could see, a room's
interior, the figure scan's object box and the true planes of a room's plain walls.

They depend only on the scene (and, for the figure scan, the true rig geometry), so a study
builds them once per scene and reuses them for every run it measures.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = [
    "observable_samples",
    "reachable_positions",
    "reachable_mask",
    "room_truth_samples",
    "figure_truth",
    "plain_wall",
]


def observable_samples(
    scene,
    viewpoints: np.ndarray,
    n: int,
    seed: int,
    object_ids: Sequence[int] | None = None,
    max_range_m: float = 10.0,
):
    """Ground-truth surface samples that at least one of ``viewpoints`` can see.

    A sample counts when its face points towards a viewpoint and the segment between them is
    not blocked. For the figure scan the viewpoints are a dense orbit of the rig, so that
    completeness measures what the rig could have captured (the inside of a closed cup or
    the face resting on the plinth cannot be seen from anywhere on the circle).

    Parameters
    ----------
    viewpoints : (V, 3) float, metres, world frame
    n : samples drawn on the surface (before visibility); seed : their RNG seed
    object_ids : sample only these objects (None: all)

    Returns
    -------
    points (M, 3), normals (M, 3), object ids (M,) of the visible samples
    """
    pts, nrm, ids = scene.sample_surface(n, np.random.default_rng(seed), object_ids)
    vp = np.asarray(viewpoints, dtype=np.float64).reshape(-1, 3)
    seen = np.zeros(len(pts), bool)
    for v in vp:
        todo = ~seen
        d = v - pts[todo]
        dist = np.linalg.norm(d, axis=1)
        facing = (np.einsum("ij,ij->i", nrm[todo], d) > 0) & (dist < max_range_m)
        cand = np.flatnonzero(todo)[facing]
        if len(cand) == 0:
            continue
        blocked = scene.occluded(np.repeat(v[None], len(cand), 0), pts[cand], margin_m=1e-3)
        seen[cand[~blocked]] = True
    return pts[seen], nrm[seen], ids[seen]


def reachable_positions(
    scene, height_m: float, *, spacing_m: float = 0.2, clearance_m: float = 0.3
) -> np.ndarray:
    """Camera centres a floor robot can reach in a room scene: a ``spacing_m`` grid over the
    room's floor, at ``height_m``, keeping the points with nothing within ``clearance_m``
    horizontally (16 directions, at 5 cm and at ``height_m``) and only floor below, so that
    a rover of that half-width can stand there.

    Returns
    -------
    (P, 3) float, metres, world frame
    """
    from labkit.errors import ConfigError

    lo, hi = scene.meta["interior_box"]
    xs = np.arange(lo[0] + clearance_m, hi[0] - clearance_m + 1e-9, spacing_m)
    ys = np.arange(lo[1] + clearance_m, hi[1] - clearance_m + 1e-9, spacing_m)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    xy = np.stack([gx.ravel(), gy.ravel()], 1)
    if len(xy) == 0:
        raise ConfigError(
            f"reachable_positions: no grid point {clearance_m} m inside the room; "
            "lower clearance_m or spacing_m"
        )
    ok = np.ones(len(xy), bool)
    ang = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    dirs = np.stack([np.cos(ang), np.sin(ang), np.zeros(16)], 1) * clearance_m
    for z in (0.05, float(height_m)):
        o = np.repeat(np.column_stack([xy, np.full(len(xy), z)]), 16, 0)
        ok &= ~scene.occluded_dirs(o, np.tile(dirs, (len(xy), 1))).reshape(-1, 16).any(1)
    down = scene.cast(np.column_stack([xy, np.full(len(xy), float(height_m))]),
                      np.tile([0.0, 0.0, -1.0], (len(xy), 1)))
    ok &= down.hit & (np.abs(down.points[:, 2]) < 0.01)
    return np.column_stack([xy[ok], np.full(int(ok.sum()), float(height_m))])


def reachable_mask(
    scene,
    points: np.ndarray,
    normals: np.ndarray,
    positions: np.ndarray,
    *,
    vfov_deg: float,
    depth_max_m: float,
    min_depth_m: float = 0.0,
    grazing_deg: float = 90.0,
) -> np.ndarray:
    """Which surface samples a level camera (vertical field of view ``vfov_deg``, panning
    freely) at one of ``positions`` can see: the sample faces the camera at less than
    ``grazing_deg`` incidence, lies within the camera's vertical field of view (the
    elevation seen from the camera at most ``vfov_deg / 2``), between ``min_depth_m`` and
    ``depth_max_m`` away horizontally (the depth of a level camera looking at it), and the
    segment between them is not blocked. The surface no such camera can see (the ceiling
    above a low camera, a shelf's top, the wall behind a wardrobe) is outside the mask.

    Returns
    -------
    (N,) bool
    """
    pts = np.asarray(points, dtype=np.float64)
    nrm = np.asarray(normals, dtype=np.float64)
    tan_half = np.tan(np.deg2rad(vfov_deg) / 2)
    cos_graze = np.cos(np.deg2rad(grazing_deg))
    seen = np.zeros(len(pts), bool)
    for c in np.asarray(positions, dtype=np.float64).reshape(-1, 3):
        todo = np.flatnonzero(~seen)
        d = c - pts[todo]
        r_xy = np.hypot(d[:, 0], d[:, 1])
        dist = np.linalg.norm(d, axis=1)
        cos_inc = np.einsum("ij,ij->i", nrm[todo], d) / np.maximum(dist, 1e-9)
        cand = (cos_inc > cos_graze) & (np.abs(d[:, 2]) <= tan_half * r_xy)
        cand &= (r_xy >= min_depth_m) & (r_xy <= depth_max_m)
        idx = todo[cand]
        if len(idx) == 0:
            continue
        blocked = scene.occluded(np.repeat(c[None], len(idx), 0), pts[idx], margin_m=1e-3)
        seen[idx[~blocked]] = True
    return seen


def room_truth_samples(scene, n: int, seed: int):
    """Interior surface samples of a room scene: inside the room's box, without the faces
    resting on the floor (never visible) and without the corridor beyond the door.

    Returns
    -------
    points (M, 3), normals (M, 3), object ids (M,)
    """
    sx, sy, h = scene.meta["size_m"]
    pts, nrm, ids = scene.sample_surface(n, np.random.default_rng(seed))
    eps = 0.02
    inside = (
        (np.abs(pts[:, 0]) <= sx / 2 + eps)
        & (np.abs(pts[:, 1]) <= sy / 2 + eps)
        & (pts[:, 2] >= -eps)
        & (pts[:, 2] <= h + eps)
    )
    # faces that only look into the wall's inside (outer faces of walls) or into the floor
    resting = (nrm[:, 2] < -0.9) & (pts[:, 2] < 0.01)
    keep = inside & ~resting
    # wall faces pointing outwards (the outer face of an inner wall box) are not interior
    centre = np.array([0.0, 0.0, h / 2])
    outward = np.einsum("ij,ij->i", nrm, pts - centre) > 0
    on_shell = (
        (np.abs(np.abs(pts[:, 0]) - sx / 2) < eps)
        | (np.abs(np.abs(pts[:, 1]) - sy / 2) < eps)
        | (pts[:, 2] < eps)
        | (pts[:, 2] > h - eps)
    )
    keep &= ~(on_shell & outward)
    return pts[keep], nrm[keep], ids[keep]


def figure_truth(
    scene,
    true_rig: Any,
    *,
    n: int,
    seed: int,
    crop_center: Sequence[float],
    crop_size: Sequence[float],
    orbit_step_deg: float = 5,
):
    """Ground truth of the figure scan: the object and its support inside the crop box, as
    far as a camera anywhere on the rig's circle (every ``orbit_step_deg``) could see it.

    Returns
    -------
    samples : (M, 3) observable surface samples; mesh : the objects' mesh (for exact
    point-to-surface distances); samples_all : every sample in the box (full surface)
    """
    ids = [o.object_id for o in scene.objects if o.region != "floor"]
    orbit = [true_rig.T_world_cam(a)[:3, 3] for a in np.arange(0.0, 360.0, orbit_step_deg)]
    pts, _, _ = observable_samples(scene, orbit, n, seed, ids)
    lo = np.asarray(crop_center) - 0.5 * np.asarray(crop_size)
    hi = np.asarray(crop_center) + 0.5 * np.asarray(crop_size)
    inside = np.all((pts >= lo) & (pts <= hi), axis=1)
    all_pts, _, _ = scene.sample_surface(n, np.random.default_rng(seed), ids)
    all_in = all_pts[np.all((all_pts >= lo) & (all_pts <= hi), axis=1)]
    return pts[inside], scene.mesh(ids), all_in


def plain_wall(scene, name: str, margin_m: float = 0.25):
    """True plane of a room's plain wall and its interior bounds.

    Returns
    -------
    n : (3,) unit normal into the room; offset : float, ``n . x = offset`` on the wall;
    bounds : (lo, hi) (3,) each, the wall's interior ``margin_m`` away from its edges
    (unbounded along the normal)
    """
    n, d = scene.planes[name]
    n = np.asarray(n, dtype=np.float64)
    offset = -float(d)
    sx, sy, h = scene.meta["size_m"]
    lo = np.array([-sx / 2 + margin_m, -sy / 2 + margin_m, margin_m])
    hi = np.array([sx / 2 - margin_m, sy / 2 - margin_m, h - margin_m])
    axis = int(np.argmax(np.abs(n)))
    lo[axis], hi[axis] = -10.0, 10.0
    return n, offset, (lo, hi)
