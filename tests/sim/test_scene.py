"""Scenes and procedural builders: geometry ground truth."""

from __future__ import annotations

import numpy as np
import pytest

from labkit.errors import ConfigError, DatasetNotFoundError
from labkit.sim import (
    CROP_BOX_MAX,
    CROP_BOX_MIN,
    DepthSensorConfig,
    Material,
    Scene,
    bunny,
    depth_environments,
    figurine,
    random_room,
    random_vignette,
    render_frame,
    room,
)
from labkit.sim.scene import plane_quad
from labkit.sim.scenes import OFFICE_FURNITURE, office_room
from labkit.sim.truth import reachable_mask, reachable_positions

SMALL = DepthSensorConfig(width=640, height=480)
SMALL = DepthSensorConfig(intrinsics=SMALL.intrinsics.scaled(160, 120))


def test_sample_surface_is_uniform_by_area():
    sc = Scene()
    sc.add(plane_quad((0, 0, 0), (1, 0, 0), (0, 1, 0)), "unit", Material())
    sc.add(plane_quad((5, 0, 0), (2, 0, 0), (0, 1, 0)), "double", Material())
    n = 200_000
    pts, nrm, ids = sc.sample_surface(n, np.random.default_rng(0))
    assert pts.shape == (n, 3) and nrm.shape == (n, 3) and ids.shape == (n,)
    assert sc.surface_area() == pytest.approx(3.0)
    assert (ids == 1).mean() == pytest.approx(2 / 3, abs=0.01)
    unit = pts[ids == 0]
    hist, _, _ = np.histogram2d(unit[:, 0], unit[:, 1], bins=4, range=[[0, 1], [0, 1]])
    expected = len(unit) / 16
    assert np.all(np.abs(hist / expected - 1) < 0.05)
    assert np.allclose(np.abs(nrm[:, 2]), 1.0)
    # restricted to a box: uniform over the area inside it
    sub, _, sub_ids = sc.sample_surface(50_000, 1, within=((0, 0, -1), (0.5, 1, 1)))
    assert len(sub) == 50_000 and np.all(sub[:, 0] <= 0.5) and np.all(sub_ids == 0)
    assert (sub[:, 1] < 0.5).mean() == pytest.approx(0.5, abs=0.01)


def test_cast_returns_ground_truth():
    sc = Scene()
    oid = sc.add(plane_quad((-1, -1, 2.0), (2, 0, 0), (0, 2, 0)), "quad",
                 Material("m", (0.5, 0.5, 0.5)))
    hits = sc.cast(np.zeros(3), np.array([[0.1, 0.2, 1.0], [0.0, 0.0, -1.0]]))
    assert hits.hit.tolist() == [True, False]
    assert hits.t[0] == pytest.approx(2.0, abs=1e-5)
    assert np.allclose(hits.points[0], [0.2, 0.4, 2.0], atol=1e-5)
    assert np.allclose(hits.normals[0], [0, 0, -1])  # faces the ray origin
    assert hits.object_id.tolist() == [oid, -1] and hits.material_id[1] == -1


def test_material_validation_and_textures():
    with pytest.raises(ConfigError, match="surface"):
        Material(surface="glossy")
    with pytest.raises(ConfigError, match="texture"):
        Material(texture="marble")
    pts = np.random.default_rng(0).uniform(0, 1, (2000, 3))
    nrm = np.tile([0, 0, 1.0], (2000, 1))
    for tex in ("checker", "tiles", "wood", "noise", "stripes"):
        a = Material(texture=tex, albedo=(0.9, 0.9, 0.9), albedo2=(0.1, 0.1, 0.1)).albedo_at(
            pts, nrm)
        assert a.shape == (2000, 3) and a.std() > 0.05, tex


def test_figurine_fits_the_crop_box():
    for seed in (0, 1):
        sc = figurine(seed)
        obj = [o.object_id for o in sc.objects if o.name != "table"]
        v = np.asarray(sc.mesh(obj).vertices)
        assert np.all(v >= CROP_BOX_MIN - 1e-9) and np.all(v <= CROP_BOX_MAX + 1e-9)
        assert v[:, 2].max() > 0.1  # a real object, not just the plinth
        assert {"body", "bowl", "arm_left", "arm_right", "handle", "plinth"} <= {
            o.name for o in sc.objects}


def test_bunny_fits_the_crop_box():
    try:
        sc = bunny(0)
    except DatasetNotFoundError:
        pytest.skip("bunny mesh not available (set LABKIT_DATA)")
    v = np.asarray(sc.object("bunny").mesh.vertices)
    assert np.all(v >= CROP_BOX_MIN - 1e-9) and np.all(v <= CROP_BOX_MAX + 1e-9)
    assert v[:, 2].max() - v[:, 2].min() == pytest.approx(0.15, abs=1e-6)


def test_room_dimensions_planes_and_occlusion_holes():
    sc = room(0)
    for name, (n, _d) in sc.planes.items():
        assert np.linalg.norm(n) == pytest.approx(1.0), name
    n, d = sc.planes["wall_west"]
    assert np.allclose(n, [1, 0, 0]) and d == pytest.approx(2.0)  # x = -2, normal into room
    n, d = sc.planes["ceiling"]
    assert np.allclose(n, [0, 0, -1]) and d == pytest.approx(2.6)
    # rays from the centre along the axes hit the planes where they should
    c = np.array([0.0, 0.0, 1.2])
    dirs = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0.5], [0, -1, 0.5], [0, 0, 1], [0, 0, -1]],
                    float)
    hits = sc.cast(c, dirs)
    names = [sc.object(int(i)).name for i in hits.object_id]
    assert names[4] == "ceiling" and hits.t[4] == pytest.approx(1.4, abs=1e-5)
    assert names[5] == "floor" and hits.t[5] == pytest.approx(1.2, abs=1e-5)
    assert names[1] == "wall_west" and hits.t[1] == pytest.approx(2.0, abs=1e-5)
    assert names[3] == "wall_south" and hits.t[3] == pytest.approx(1.75, abs=1e-5)
    for name in sc.meta["plain_walls"]:
        o = sc.object(name)
        assert o.region == "wall" and sc.materials[o.material_id].surface == "textureless"
        assert sc.materials[o.material_id].texture is None
    lo, hi = sc.bounds()
    inside = sc.mesh([o.object_id for o in sc.objects if not o.name.startswith("corridor")])
    v = np.asarray(inside.vertices)
    assert v[:, 0].min() == pytest.approx(-2.1) and v[:, 2].max() == pytest.approx(2.7)
    for needed in ("desk_top", "monitor", "dresser", "filing_cabinet", "carton_1", "window_1",
                   "window_2"):
        sc.object(needed)
    assert sc.materials[sc.object("monitor").material_id].surface in ("dark", "shiny")
    # a 360 deg scan from the centre cannot see everything: real occlusion holes
    lo, hi = sc.meta["interior_box"]
    pts, nrm, ids = sc.sample_surface(20_000, 0, within=(lo, hi))
    assert len(pts) == 20_000
    assert np.all(pts >= lo - 1e-6) and np.all(pts <= hi + 1e-6)
    c = np.array([0.0, 0.0, 1.35])
    facing = np.sum(nrm * (c - pts), axis=1)  # unit normals of either winding
    p = pts + nrm * np.sign(facing)[:, None] * 1e-4
    hidden = sc.occluded(c, p, margin_m=2e-3)
    assert 0.05 < hidden.mean() < 0.5, hidden.mean()
    # per object: the wall behind the dresser is partly hidden, the ceiling fully visible
    west = ids == sc.object("wall_west").object_id
    ceiling = ids == sc.object("ceiling").object_id
    assert hidden[west].mean() > 0.1 and hidden[ceiling].mean() < 0.01


def test_depth_environments():
    envs = depth_environments(0)
    assert len(envs) == 5
    for sc in envs:
        T = sc.meta["T_world_cam_start"]
        n, d = sc.planes["far_wall"]
        assert abs(n @ T[:3, 3] + d) == pytest.approx(2.0, abs=0.05)
        r = render_frame(sc, T, 0, SMALL, with_color=False)
        wall = r.object_id == sc.meta["far_wall_id"]
        assert wall.mean() > 0.2
        assert np.allclose(r.gt_depth[wall], 2.0, atol=1e-4)  # level camera, frontal wall
        regions = set(np.unique(sc.region_map(r.object_id)).tolist())
        assert {0, 1, 3} <= regions, (sc.name, regions)  # wall, floor, foreground
    env1 = envs[0]
    trap = env1.materials[env1.object(env1.meta["trap_object"]).material_id]
    bg = env1.materials[env1.object(env1.meta["trap_background"]).material_id]
    assert np.abs(np.asarray(trap.albedo) - bg.mean_albedo()).max() < 0.03
    # in the image the bottle is seen against the panelling
    T = env1.meta["T_world_cam_start"]
    r = render_frame(env1, T, 0, SMALL)
    bottle = r.object_id == env1.object("bottle").object_id
    panel = r.object_id == env1.object("wall_panel").object_id
    assert bottle.sum() > 10 and panel.sum() > 100
    diff = r.rgb[bottle].mean(0) - r.rgb[panel].mean(0)
    assert np.abs(diff).max() < 30
    assert {"couch_seat", "bin", "box", "duffel_bag"} <= {o.name for e in envs for o in e.objects}


def test_random_rooms_are_disjoint_from_the_study():
    study = {sc.fingerprint() for sc in depth_environments(0)}
    train = [random_room(i).fingerprint() for i in range(6)]
    test = [random_room(i, split="test").fingerprint() for i in range(6)]
    assert len(set(train)) == 6 and len(set(test)) == 6
    assert not (set(train) & set(test)) and not (set(train + test) & study)
    assert random_room(3).fingerprint() == train[3]
    with pytest.raises(ConfigError):
        random_room(0, split="val")


def test_random_vignettes_face_a_wall_with_objects_in_view():
    study = {sc.fingerprint() for sc in depth_environments(0)}
    rooms = {random_room(i).fingerprint() for i in range(8)}
    train = [random_vignette(i) for i in range(8)]
    test = [random_vignette(i, split="test") for i in range(8)]
    fps = [sc.fingerprint() for sc in train + test]
    assert len(set(fps)) == 16 and not (set(fps) & study) and not (set(fps) & rooms)
    assert random_vignette(5).fingerprint() == fps[5]
    with pytest.raises(ConfigError, match="split"):
        random_vignette(0, split="val")
    with_foreground = 0
    for sc in train:
        T = sc.meta["T_world_cam_start"]
        n, off = sc.planes["far_wall"]
        assert 1.0 <= sc.meta["far_wall_distance_m"] <= 4.0
        # the far-wall plane lies far_wall_distance_m ahead of the camera centre
        assert abs((np.asarray(n) @ T[:3, 3] + off) - sc.meta["far_wall_distance_m"]) < 1e-9
        r = render_frame(sc, T, 0, SMALL)
        regions = sc.region_map(r.object_id)
        wall = r.object_id == sc.object("far_wall").object_id
        assert wall.mean() > 0.1, sc.name  # the far wall is in view
        if (regions == 3).mean() > 0.01:
            with_foreground += 1
        fg_depth = r.gt_depth[(regions == 3) & (r.gt_depth > 0)]
        assert np.all(fg_depth < sc.meta["far_wall_distance_m"] / np.cos(0.8) + 0.1)
    assert with_foreground >= 6  # objects stand between the camera and the wall


def test_scenes_pickle_and_copy():
    import copy
    import pickle

    sc = figurine(0)
    sc.cast(np.zeros(3), np.array([[0.0, 0.0, 1.0]]))  # builds the raycaster
    for other in (pickle.loads(pickle.dumps(sc)), copy.deepcopy(sc)):
        assert other.fingerprint() == sc.fingerprint()
        h = other.cast(np.array([0.0, 0.0, 0.5]), np.array([[0.0, 0.0, -1.0]]))
        assert h.hit[0] and other.object(int(h.object_id[0])).name in ("body", "plinth")


def test_office_room_adds_furniture_off_the_rovers_line_and_leaves_its_stops_clear():
    from labkit.config import load_config

    base, sc = room(0), office_room(0)
    assert len(sc.objects) > len(base.objects) and sc.name == "office_0"
    cfg = load_config("mobile-scan")
    assert cfg["scene"] == "office"
    for name, (_x, y) in sc.meta["office_furniture"].items():
        assert name in OFFICE_FURNITURE and abs(y) >= 0.5, (name, y)
    # every stop of the mission and of the long traverse: nothing within 0.3 m of the rover
    x0, x1 = cfg["start"][0], cfg["drift_start"][0]
    stops = [(x0 + k * cfg["hop_m"], 0.0) for k in range(4)]
    stops += [(x1 + k * cfg["hop_m"], 0.0) for k in range(cfg["drift_stops"])]
    ang = np.linspace(0, 2 * np.pi, 32, endpoint=False)
    dirs = np.c_[np.cos(ang), np.sin(ang), np.zeros(32)] * 0.3
    for z in (0.05, 0.3, 0.5):
        for x, y in stops:
            assert not sc.occluded_dirs(np.tile([x, y, z], (32, 1)), dirs).any(), (x, y, z)
    # the additions cast shadows a camera on that line cannot see past
    c = np.array([cfg["start"][0], 0.0, cfg["camera_height_m"]])
    wall = sc.object("wall_north").object_id
    pts, _, ids = sc.sample_surface(20_000, 0)
    on = (ids == wall) & (pts[:, 2] < 0.6)
    hidden_office = sc.occluded(c, pts[on], margin_m=2e-3).mean()
    hidden_room = base.occluded(c, pts[on], margin_m=2e-3).mean()
    assert hidden_office > hidden_room + 0.1


def test_reachable_mask_sees_what_a_level_camera_can_and_not_behind_or_above():
    sc = office_room(0)
    P = reachable_positions(sc, 0.3)
    assert len(P) > 20 and np.allclose(P[:, 2], 0.3)
    # no position inside the furniture's footprint (the pedestal's centre)
    x, y = sc.meta["office_furniture"]["pedestal"]
    assert np.min(np.hypot(P[:, 0] - x, P[:, 1] - y)) > 0.3
    pts = np.array([
        [-2.0, -1.0, 0.5],    # the west wall low down: seen
        [0.0, 0.0, 2.6],      # the ceiling above the middle: above a 58 deg field of view
        [-1.95, 0.5, 0.3],    # the wall behind the dresser (0.85 m high) at 0.3 m: hidden
    ])
    nrm = np.array([[1.0, 0, 0], [0, 0, -1.0], [1.0, 0, 0]])
    seen = reachable_mask(sc, pts, nrm, P, vfov_deg=58.0, depth_max_m=6.0)
    assert seen.tolist() == [True, False, False]
    # a wide enough field of view reaches the ceiling
    assert reachable_mask(sc, pts[1:2], nrm[1:2], P, vfov_deg=170.0, depth_max_m=6.0)[0]
