"""Scan procedures on the simulated rig: world transforms against the true poses, and every
experiment end to end in QUICK mode."""

import json

import numpy as np
import pandas as pd
import pytest

from labkit import io, results, scans
from labkit.config import load_config
from labkit.runner.experiment import run_experiment
from labkit.scans import experiments as scan_experiments
from labkit.sim.actuators import SimServoModel

PERFECT_SERVO = dict(angle_noise_std_deg=0.0, backlash_deg=0.0, speed_error_std=0.0)


def test_labkit_run_writes_the_run_folder_of_a_scan(tmp_path):
    # the whole runner once (the other tests share quick_scans): run.json lists every output
    m = run_experiment("figure-scan", tmp_path, quick=True, seed=0, save_frames=False)
    record = json.loads((tmp_path / "run.json").read_text())
    assert record["status"] == "ok" and m["experiment"] == "figure-scan"
    listed = {o["path"] for o in record["outputs"]}
    assert {"metrics.json", "results.csv", "targets.csv", "figure.stl", "scan_log.json"} <= listed


def _yaw_err_deg(A, B):
    ya = np.degrees(np.arctan2(A[:, 1, 2], A[:, 0, 2]))
    yb = np.degrees(np.arctan2(B[:, 1, 2], B[:, 0, 2]))
    return np.abs((ya - yb + 180) % 360 - 180)


def test_figure_scan_poses_match_the_truth_with_a_perfect_servo(tmp_path):
    from labkit.devices.sim import SimRig
    from labkit.rig import TurntableRig
    from labkit.sim import scenes

    rig = TurntableRig(tilt_deg=22.5)
    sim = SimRig.turntable(
        scenes.figurine(0),
        seed=1,
        rig=rig,
        servo_model=SimServoModel(**PERFECT_SERVO),
        depth_config=scan_experiments.depth_config(160, 120),
    )
    with io.CaptureWriter(tmp_path / "cap") as writer:
        res = scans.figure_scan(sim.camera, sim.servo, sim.rig, stops=4, mesh=False, writer=writer)
    np.testing.assert_allclose(res.believed_poses, res.true_poses, atol=1e-9)
    # the stops are 90 deg apart on the 0.375 m circle (digital angle = 360 - servo angle)
    pos = res.true_poses[:, :3, 3]
    assert np.allclose(np.hypot(pos[:, 0], pos[:, 1]), np.hypot(0.375, 0.035), atol=1e-9)
    assert len(list(io.read_capture(tmp_path / "cap"))) == 4
    assert res.time_acquisition_sim_s >= 3 * 1.0  # three moves, 1 s settling each


def test_servo_error_shows_in_believed_poses_and_yaw_icp_reduces_it():
    # full-resolution noise (f = 390 px), every second pixel back-projected
    cfg = load_config(
        "room-scan",
        quick=True,
        overrides={
            "step_deg": 45.0,
            "mesh": False,
            "icp": False,
            "width": 640,
            "height": 480,
            "stride": 2,
        },
    )
    plain, _, _ = scan_experiments.room_scan_sim(cfg)
    err_plain = _yaw_err_deg(plain.believed_poses, plain.true_poses)
    assert err_plain.max() > 1.0  # the timed servo's error accumulates
    refined, _, _ = scan_experiments.room_scan_sim({**cfg, "icp": True})
    err_ref = _yaw_err_deg(refined.poses, refined.true_poses)
    assert err_ref.mean() < 0.6 * err_plain.mean()
    # pure yaw: ICP never moves the camera off the pan axis
    np.testing.assert_allclose(refined.poses[:, :3, 3], refined.true_poses[:, :3, 3], atol=1e-9)
    assert all(r.fitness > 0 for r in refined.icp)


@pytest.mark.parametrize(
    "name,keys",
    [
        (
            "figure-scan",
            [
                "accuracy_mm",
                "completeness_pct",
                "fscore",
                "tau_mm",
                "points",
                "voxel_gap_pct",
                "time_acquisition_sim_s",
                "time_processing_s",
                "time_processing_clouds_s",
                "time_processing_mesh_s",
            ],
        ),
        (
            "room-scan",
            [
                "accuracy_mm",
                "completeness_pct",
                "fscore",
                "tau_mm",
                "points",
                "voxel_gap_pct",
                "wall_rms_mm",
                "wall_rms_fit_mm",
                "mesh_method",
                "mesh_accuracy_mm",
                "mesh_fscore",
                "time_acquisition_sim_s",
                "time_processing_s",
            ],
        ),
        (
            "mobile-scan",
            [
                "accuracy_mm",
                "completeness_pct",
                "fscore",
                "voxel_gap_pct",
                "wall_rms_mm",
                "wall_rms_fit_mm",
                "seam_mm",
                "drift_odometry_mm_per_2m",
                "drift_registered_mm_per_2m",
                "icp_invoked_fraction",
                "mesh_method",
                "mesh_accuracy_mm",
                "time_acquisition_sim_s",
                "time_processing_s",
            ],
        ),
    ],
)
def test_experiment_quick_end_to_end(name, keys, quick_scans):
    run = quick_scans(name)
    m, tmp_path = run.metrics, run.out
    saved = json.loads((tmp_path / "metrics.json").read_text())
    missing = [k for k in keys if k not in saved]
    assert not missing, f"{name} metrics.json lacks {missing}"
    assert saved["points"] > 1000 and 0 <= saved["completeness_pct"] <= 100
    assert m["time_acquisition_sim_s"] > 0
    stem = name.split("-")[0]
    assert (tmp_path / f"{stem}_fused.png").stat().st_size > 0
    if "tau_mm" in keys:
        assert saved["tau_mm"] == (2.0 if name == "figure-scan" else 10.0)
    if "mesh_method" in keys:
        assert saved["mesh_method"] == "tsdf"  # labkit's path is the default
    # the long-form table is the same numbers (results as data), and the targets are checked
    table = results.read_table(tmp_path / "results.csv")
    flat = results.flatten(table, lambda r: r["metric"])
    numeric = {
        k: v for k, v in saved.items() if isinstance(v, int | float) and not isinstance(v, bool)
    }
    assert {k: flat[k] for k in numeric if k in flat} == pytest.approx(
        {k: float(v) for k, v in numeric.items() if k in flat}
    )
    # added after the table: by the runner (seed, total time) and the room scan (its step)
    assert set(numeric) - set(flat) <= {"seed", "time_total_s", "step_deg"}
    checked = pd.read_csv(tmp_path / "targets.csv", index_col=0)
    assert len(checked) == len(results.load_targets(name))
    assert set(checked["status"]) <= {"met", "missed", "absent"}
    if name == "figure-scan":
        assert saved["accuracy_mm"] < 2.0  # exact geometry: sub-2 mm even at 320x240
        stl = io.read_mesh(tmp_path / "figure.stl")
        extent = stl.get_axis_aligned_bounding_box().get_extent()
        assert 100 < extent.max() < 300  # millimetres


def test_open_devices_names_what_is_missing():
    from labkit.errors import ConfigError

    cfg = load_config("figure-scan", quick=True)
    with pytest.raises(ConfigError, match="servo_port"):
        scan_experiments.open_devices("realsense", "figure", cfg)
    with pytest.raises(ConfigError, match="'sim', 'realsense' or 'bag'"):
        scan_experiments.open_devices("kinect", "figure", cfg)
    with pytest.raises(ConfigError, match="needs bag="):
        scan_experiments.open_devices("bag", "room", cfg, servo_port="/dev/null")


def test_both_paths_of_a_quick_room_scan_process_the_same_frames_against_the_truth(quick_scans):
    run = quick_scans("room-scan")  # labkit's path (TSDF), the default
    cfg, scene = run.config, run.sim.scene
    both = scan_experiments.both_paths(run.result, "room", cfg, scene)
    assert list(both) == ["poisson", "tsdf"] and both["tsdf"] is run.result
    study = both["poisson"]
    assert study.mesh_method == "poisson" and study.params.mesh_method == "poisson"
    assert study.params == run.result.params.replace(mesh_method="poisson")
    # the same frames, replayed (not rendered again): same believed and true poses
    np.testing.assert_array_equal(study.believed_poses, run.result.believed_poses)
    np.testing.assert_array_equal(study.true_poses, run.result.true_poses)
    for a, b in zip(study.frames, run.result.frames, strict=True):
        np.testing.assert_array_equal(a.depth, b.depth)
    table = scan_experiments.path_table(both, "room", scene, cfg)
    assert list(table.columns) == ["the study's path (Poisson)", "labkit (TSDF)"]
    labkit_col, study_col = table["labkit (TSDF)"], table["the study's path (Poisson)"]
    assert labkit_col["mesh_accuracy_mm"] == pytest.approx(run.metrics["mesh_accuracy_mm"])
    # 320 x 240, 6 views, seed 0 (measured): TSDF mesh 29.4 mm mean, F 0.154; the study's
    # Poisson (octree depth 7 in QUICK) 53.7 mm, F 0.146
    assert labkit_col["mesh_accuracy_mm"] < 40.0 and labkit_col["mesh_fscore"] > 0.10
    assert study_col["mesh_accuracy_mm"] < 65.0 and study_col["mesh_fscore"] > 0.10
    assert table.loc["time_processing_mesh_s"].gt(0).all()


def test_remesh_by_poisson_fuses_the_study_clouds_at_the_scan_s_own_poses(quick_scans):
    run = quick_scans("mobile-scan")  # labkit's path: its cloud is the TSDF mesh's vertices
    cfg, scene = run.config, run.sim.scene
    res = scans.remesh(run.result, "poisson")
    assert res.mesh_method == "poisson" and res.params.mesh_method == "poisson"
    assert res.poses is run.result.poses and res.frames is run.result.frames
    # the study's fused cloud (per-view clouds at voxel_m, outlier removal, normals)
    assert res.cloud is not run.result.cloud and res.cloud.has_normals()
    assert res.timer.times["fusion"] > 0 and res.timer.times["icp"] == run.result.timer.times["icp"]
    m = scan_experiments.mobile_metrics(res, scene, cfg)
    assert m["mesh_method"] == "poisson" and m["mesh_triangles"] > 10_000
    # measured 39.0 mm mean, 18.0 mm median, F 0.25 (2 stops x 6 views at 320 x 240, seed 0)
    assert m["mesh_accuracy_mm"] < 50.0 and m["mesh_accuracy_median_mm"] < 25.0
    assert m["mesh_fscore"] > 0.15


def test_a_mesh_method_other_than_poisson_or_tsdf_is_refused(tmp_path):
    from labkit.errors import ConfigError

    choices = r"mesh_method='marching'.*'poisson'.*'tsdf'"
    with pytest.raises(ConfigError, match=choices):
        run_experiment("room-scan", tmp_path, quick=True, overrides={"mesh_method": "marching"})
    # refused before the devices move
    with pytest.raises(ConfigError, match=choices):
        scans.mobile_scan(None, None, None, None, mesh_method="marching")
    with pytest.raises(ConfigError, match="tsdf_voxel_m"):
        scans.room_scan(None, None, None, mesh_method="tsdf", tsdf_voxel_m=0.0)
    with pytest.raises(ConfigError, match="tsdf_trunc_voxels"):
        scans.check_mesh_options("tsdf", 0.02, 0.5)


def test_a_study_table_is_long_and_its_wide_form_keeps_order_counts_and_gaps():
    rows = [
        scan_experiments.metrics_table(
            {"points": 10, "accuracy_mm": 2.5, "mesh_method": "poisson", "quick": True},
            "room:0",
            "stops",
            "static (1 stop)",
        ),
        scan_experiments.metrics_table(
            {"points": 30, "accuracy_mm": 2.0, "seam_mm": 1.5},
            "room:0",
            "stops",
            "mobile (2 stops)",
        ),
    ]
    table = pd.concat(rows, ignore_index=True)
    # labels (strings, flags) are not measurements
    assert set(table["metric"]) == {"points", "accuracy_mm", "seam_mm"}
    wide = scan_experiments.wide(table, ["points", "accuracy_mm", "seam_mm"])
    assert list(wide.index) == ["static (1 stop)", "mobile (2 stops)"]  # the order they ran
    assert wide["points"].dtype.kind == "i" and wide["points"].tolist() == [10, 30]
    assert np.isnan(wide.loc["static (1 stop)", "seam_mm"])  # not measured: NaN, not -1
    derived = scan_experiments.static_vs_mobile_metrics(
        wide.assign(voxel_gap_pct=[30.0, 12.0]), mobile_stops=2
    )
    assert derived == {
        "static_vs_mobile.static_voxel_gap_pct": 30.0,
        "static_vs_mobile.voxel_gap_static_minus_mobile_pct": 18.0,
        "static_vs_mobile.points_mobile_over_static": 3.0,
    }
    assert scan_experiments.variant_metrics(wide, "absent", "x", ["points"]) == {}
    assert scan_experiments.variant_metrics(wide, "static (1 stop)", "s", ["points"]) == {
        "s.points": 10.0
    }


def test_a_study_reuses_only_a_scan_of_the_same_set_up_and_parameters():
    from labkit.scans.params import MobileScanParams

    cfg = load_config("mobile-scan", quick=True)
    params = MobileScanParams.from_config(cfg)
    empty = np.zeros((0, 4, 4))

    def scan(setup):
        return scans.ScanResult(
            frames=[],
            clouds=[],
            cloud=None,
            mesh=None,
            poses=empty,
            believed_poses=empty,
            true_poses=None,
            icp=[],
            log=[],
            timer=scans.Timer(),
            time_acquisition_sim_s=None,
            params=params,
            extra={} if setup is None else {"setup": setup},
        )

    same = scan(scan_experiments.scan_setup(cfg))
    reusable = scan_experiments.studies._reusable
    assert reusable(same, params.replace(mesh=False), cfg)  # meshing aside
    assert not reusable(same, params.replace(stops=3), cfg)  # another procedure
    assert not reusable(same, params.replace(sector_icp=False), cfg)
    moved = {**cfg, "start": [-1.0, 0.0, 0.0]}  # another rig set-up, same parameters
    assert not reusable(same, MobileScanParams.from_config(moved), moved)
    assert not reusable(same, params, {**cfg, "seed": 1})
    # the metrics' own keys do not matter; a scan of unknown set-up (real hardware) never
    assert reusable(same, params, {**cfg, "gt_samples": 5, "tau_mm": 3.0})
    assert not reusable(scan(None), params, cfg) and not reusable(None, params, cfg)
    # a simulated rig stamps its set-up on the scans made with it
    assert scan_experiments.make_mobile_rig(cfg).setup == scan_experiments.scan_setup(cfg)


def test_a_grey_tsdf_has_the_same_surface_without_colour(quick_scans):
    run = quick_scans("room-scan")  # labkit's path: a coloured TSDF mesh
    grey = scans.remesh(run.result, "tsdf", tsdf_color=False)
    assert run.result.mesh.has_vertex_colors() and not grey.mesh.has_vertex_colors()
    # the signed distances do not depend on colour: the same vertices and triangles
    np.testing.assert_array_equal(
        np.asarray(grey.mesh.vertices), np.asarray(run.result.mesh.vertices)
    )
    np.testing.assert_array_equal(
        np.asarray(grey.mesh.triangles), np.asarray(run.result.mesh.triangles)
    )


@pytest.mark.parametrize("name", ["figure-scan", "room-scan", "mobile-scan"])
def test_quick_scan_metrics_match_their_golden_values(name, quick_scans):
    """Every metric of each QUICK scan (seed 0) against its committed golden value
    (``tests/golden/<experiment>.json``, tolerances per key: :mod:`tests.golden_values`)."""
    from tests import golden_values

    golden_values.check(name, quick_scans(name).metrics)
