"""Mobile-scan processing: Study A's pipeline against labkit's, on the same rendered frames.

The mission of ``experiments/mobile_scan.toml`` (default 2 stops x 12 views at 640x480;
``--quick``: its [quick] values) is rendered once on the simulated rig into a temporary
capture folder (:class:`labkit.io.CaptureWriter`). Each pipeline then runs in its own
``spawn`` child process, which reads the frames back (not timed) and processes them, so that
its peak RSS (``ru_maxrss``) is its own:

- ``study``: the study's processing, written from its description: per full frame a cloud
  with normals (hybrid KD-tree, radius 0.1 m / 30 neighbours, oriented to the camera) and
  statistical outlier removal (100 neighbours, 2.0 sigma); every point accumulated; a stop
  whose accumulated odometric uncertainty (the config's model) exceeds ``icp_gate_m`` is
  refined by point-to-plane ICP (0.1 m, 50 iterations, clouds on 5 cm voxels) against the
  stops before it; normals once more on the merged cloud; screened Poisson at depth 9
  (``poisson_depth``), trimmed and smoothed by ``labkit.recon.meshing.poisson_mesh`` as labkit's;
- ``labkit poisson`` / ``labkit tsdf``: ``labkit.scans.mobile_scan`` replaying the frames
  on a fresh simulated rig of the same config (no rendering), ``mesh_method`` poisson (labkit's
  implementation of the study's path: full clouds, outlier removal, coarse-to-fine ICP, fused
  normals, Poisson) / tsdf (labkit's default: registration clouds at the ICP scale, prepared
  ICP, TSDF fusion of the frames).

Every result is measured in the parent against one set of truth samples, as
``labkit.scans.experiments.room_metrics`` measures a scan: cloud accuracy / completeness /
F-score at ``tau_mm``, the same on 400 000 points of the mesh, and the mesh's RMS on the
plain walls to the true plane (``wall_rms_mm``). Printed: one table (CPU and wall seconds of
the processing, the ratio study / labkit of each, peak RSS, frames fused per second of the
fusion stage, the metrics), then the stages' times; ``--out FILE.csv`` writes the table.
Timings are side by side in this one run.

Usage::

    python experiments/benchmarks/bench_scan_processing.py [--quick] [--out table.csv]
    python experiments/benchmarks/bench_scan_processing.py --stops 10 --rss-only \\
        --mesh-method tsdf            # labkit's peak RSS on a 10-stop mission (640x480)
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import multiprocessing
import os
import resource
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from labkit.runner import benchlog

NAME = "bench_scan_processing"
TITLE = "The scan pipeline: labkit's against the study's on the same frames"

#: the pipelines, in the table's order: (row label, kind, mesh method, config overrides);
#: "labkit tsdf grey" is labkit's default path without the TSDF's colour
PIPELINES = (
    ("study", "study", "poisson", {}),
    ("labkit poisson", "labkit", "poisson", {}),
    ("labkit tsdf", "labkit", "tsdf", {}),
    ("labkit tsdf grey", "labkit", "tsdf", {"tsdf_color": False}),
)

#: the study's per-frame normals and outlier removal (REFERENCE.md, Study A stage 1)
STUDY_NORMALS = (0.1, 30)
STUDY_SOR = (100, 2.0)
#: the study's panorama ICP: point-to-plane, threshold, iterations, voxel
STUDY_ICP = (0.1, 50, 0.05)


# --------------------------------------------------------------------------------------------
# Config and rendering
# --------------------------------------------------------------------------------------------


def mission_config(args: argparse.Namespace) -> dict[str, Any]:
    """The mobile scan's config with the command line's overrides."""
    from labkit.config import load_config
    from labkit.scans.params import MobileScanParams

    over: dict[str, Any] = {}
    if args.stops is not None:
        over["stops"] = args.stops
        if args.stops > 2:  # a longer traverse, centred in the room (4 m along x)
            hop = load_config(MobileScanParams.EXPERIMENT, quick=args.quick)["hop_m"]
            over["start"] = [-0.5 * hop * (args.stops - 1), 0.0, 0.0]
    if args.width is not None:
        over["width"] = args.width
    if args.height is not None:
        over["height"] = args.height
    if args.pan_stops is not None:
        over["pan_stops"] = args.pan_stops
        over["pan_step_deg"] = 360.0 / args.pan_stops
    if args.gt_samples is not None:
        over["gt_samples"] = args.gt_samples
    return load_config(MobileScanParams.EXPERIMENT, over, quick=args.quick)


def render_mission(config: dict[str, Any], folder: Path):
    """Capture the mission's frames into ``folder`` on the simulated rig, driving and panning
    as ``labkit.scans.acquire_stop`` does (hop, pan, unwind); returns the rig (its scene is
    the ground truth) and the number of frames."""
    from labkit import io, scans
    from labkit.scans.experiments import make_mobile_rig

    sim = make_mobile_rig(config)
    n = 0
    with sim, io.CaptureWriter(folder, meta={"bench": "scan_processing"}) as writer:
        for s in range(config["stops"]):
            if s > 0:
                sim.rover.forward(config["hop_m"])
            T_odo = np.asarray(sim.rover.odometry(), dtype=np.float64)
            frames, _ = scans.capture_pan(
                sim.camera,
                sim.servo,
                sim.rig,
                stops=config["pan_stops"],
                step_deg=config["pan_step_deg"],
                settle_s=config["settle_s"],
                T_world_base=T_odo,
                writer=writer,
                view_offset=n,
                meta={"rover_stop": s, "T_world_base": T_odo.tolist()},
            )
            n += len(frames)
            sim.servo.rotate(-config["pan_step_deg"] * (config["pan_stops"] - 1))
    return sim, n


# --------------------------------------------------------------------------------------------
# The two pipelines (run in child processes)
# --------------------------------------------------------------------------------------------


def _study_icp(stop_clouds: list, s: int):
    """The study's ICP of stop ``s``'s cloud to the stops before it (5 cm voxels, normals on
    the target, point-to-plane from the identity); the cloud moved by the result."""
    import open3d as o3d

    thr, iters, vox = STUDY_ICP
    target = o3d.geometry.PointCloud()
    for c in stop_clouds[:s]:
        target += c
    target = target.voxel_down_sample(vox)
    target.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(*STUDY_NORMALS))
    source = stop_clouds[s].voxel_down_sample(vox)
    reg = o3d.pipelines.registration
    res = reg.registration_icp(
        source,
        target,
        thr,
        np.eye(4),
        reg.TransformationEstimationPointToPlane(),
        reg.ICPConvergenceCriteria(max_iteration=iters),
    )
    return stop_clouds[s].transform(res.transformation)


def study_pipeline(frames: list, config: dict[str, Any], timer) -> tuple[Any, Any, dict]:
    """Study A's mobile processing of ``frames`` (see the module's doc); returns the merged
    cloud, the mesh and what it decided (ICP per stop)."""
    import open3d as o3d

    from labkit import scans
    from labkit.recon import fusion
    from labkit.recon.meshing import poisson_mesh

    n_stops = 1 + max(int(f.meta.get("rover_stop", 0)) for f in frames)
    stop_clouds = [o3d.geometry.PointCloud() for _ in range(n_stops)]
    with timer.stage("normals_sor"):
        for f in frames:
            pcd = fusion.frame_cloud(
                f,
                depth_max_m=config["depth_max_m"],
                normals_radius_m=STUDY_NORMALS[0],
                normals_max_nn=STUDY_NORMALS[1],
            )
            stop_clouds[int(f.meta.get("rover_stop", 0))] += fusion.remove_outliers(pcd, *STUDY_SOR)
    invoked = [False] * n_stops
    with timer.stage("icp"):
        for s in range(1, n_stops):
            sigma = scans.odometric_uncertainty_m(
                s * config["hop_m"],
                drift_per_m=config["uncertainty_drift_per_m"],
                heading_sigma_deg=config["uncertainty_heading_sigma_deg"],
                lever_arm_m=config["uncertainty_lever_arm_m"],
                include_heading=config["uncertainty_heading"],
            )
            if sigma > config["icp_gate_m"]:
                invoked[s] = True
                stop_clouds[s] = _study_icp(stop_clouds, s)
    with timer.stage("merge_normals"):
        merged = o3d.geometry.PointCloud()
        for c in stop_clouds:
            merged += c
        merged.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(*STUDY_NORMALS))
    with timer.stage("mesh"):
        mesh = poisson_mesh(
            merged,
            depth=config["poisson_depth"],
            density_quantile=config["density_quantile"],
            smooth_iterations=config["smooth_iterations"],
        )
    return merged, mesh, {"icp_invoked": int(sum(invoked)), "points": len(merged.points)}


def labkit_pipeline(frames: list, config: dict[str, Any], mesh_method: str, sim, timer):
    """labkit's ``mobile_scan`` replaying ``frames`` on ``sim``, a fresh simulated rig of the
    same config; its own stage timer is copied into ``timer``."""
    from labkit import scans
    from labkit.scans.experiments import scan_kwargs

    with sim:
        res = scans.mobile_scan(
            sim.camera,
            sim.servo,
            sim.rover,
            sim.rig,
            **scan_kwargs(config, "mobile"),
            replay=list(frames),
            mesh_method=mesh_method,
        )
    timer.times.update(res.timer.times)
    info = {
        "icp_invoked": int(np.sum(res.extra["icp_invoked"])),
        "points": len(res.cloud.points),
    }
    return res.cloud, res.mesh, info


def _rss_mb() -> float:
    """Peak resident set of this process so far (MB; Linux reports kB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run_child(kind: str, mesh_method: str, capture: str, config: dict, out: str) -> None:
    """One pipeline in this (child) process: read the capture and build labkit's rig (not
    timed), process the frames (timed: wall and CPU), record the peak RSS, write
    ``cloud.npy``, ``mesh.ply`` and ``info.json`` to ``out``."""
    import open3d  # noqa: F401  (imported before the clock starts)

    from labkit import io, scans  # noqa: F401
    from labkit.recon import fusion, meshing  # noqa: F401
    from labkit.scans.experiments import make_mobile_rig

    frames = list(io.read_capture(capture))
    sim = make_mobile_rig(config) if kind == "labkit" else None
    rss_before = _rss_mb()
    timer = scans.Timer()
    w0, c0 = time.perf_counter(), time.process_time()
    if kind == "study":
        cloud, mesh, info = study_pipeline(frames, config, timer)
    else:
        cloud, mesh, info = labkit_pipeline(frames, config, mesh_method, sim, timer)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    info |= {
        "wall_s": wall,
        "cpu_s": cpu,
        "rss_peak_mb": _rss_mb(),
        "rss_before_mb": rss_before,
        "stages": timer.times,
    }
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    np.save(out_dir / "cloud.npy", np.asarray(cloud.points, dtype=np.float32))
    if mesh is not None:
        io.write_mesh(out_dir / "mesh.ply", mesh)
    (out_dir / "info.json").write_text(json.dumps(info))


def spawn_pipeline(kind: str, mesh_method: str, capture: Path, config: dict, out: Path) -> dict:
    """:func:`run_child` in a fresh ``spawn`` process; its ``info.json``."""
    ctx = multiprocessing.get_context("spawn")
    proc = ctx.Process(target=run_child, args=(kind, mesh_method, str(capture), config, str(out)))
    proc.start()
    proc.join()
    if proc.exitcode != 0:
        raise RuntimeError(f"the {kind} ({mesh_method}) pipeline's process exited {proc.exitcode}")
    return json.loads((out / "info.json").read_text())


# --------------------------------------------------------------------------------------------
# Measuring and reporting
# --------------------------------------------------------------------------------------------


def measure(out: Path, mesh_method: str, scene, config: dict, truth, gt_mesh) -> dict:
    """A pipeline's cloud and mesh against the truth, as ``room_metrics`` measures a scan
    (cloud accuracy / completeness / F-score; the mesh's and its wall RMS by
    ``room_mesh_metrics``)."""
    from labkit import io, metrics
    from labkit.scans.experiments import room_mesh_metrics

    cloud = np.load(out / "cloud.npy").astype(np.float64)
    tau = config["tau_mm"] / 1000
    m = metrics.reconstruction_metrics(cloud, truth, tau, gt_mesh=gt_mesh)
    m["voxel_gap_pct"] = metrics.voxel_gap_pct(cloud, truth, 0.05)
    mesh_file = out / "mesh.ply"
    if mesh_file.is_file():
        result = SimpleNamespace(mesh=io.read_mesh(mesh_file), mesh_method=mesh_method)
        m |= room_mesh_metrics(result, scene, config, truth, gt_mesh)
    return m


#: the printed columns: key, width, decimals (None: as is)
COLUMNS = (
    ("pipeline", 15, None),
    ("cpu_s", 8, 1),
    ("wall_s", 8, 1),
    ("ratio_cpu", 9, 2),
    ("ratio_wall", 10, 2),
    ("rss_peak_mb", 11, 0),
    ("fusion_fps", 10, 1),
    ("points", 9, None),
    ("accuracy_mm", 11, 2),
    ("completeness_pct", 16, 1),
    ("mesh_accuracy_mm", 16, 2),
    ("mesh_completeness_pct", 21, 1),
    ("mesh_fscore", 11, 3),
    ("wall_rms_mm", 11, 2),
)


def _cell(value: Any, width: int, decimals: int | None) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return f"{'-':>{width}}"
    if decimals is None:
        return f"{value:<{width}}" if isinstance(value, str) else f"{value:>{width}}"
    return f"{float(value):>{width}.{decimals}f}"


def print_table(rows: list[dict]) -> None:
    """The rows under a header, one line each, then each pipeline's stage times."""
    print(
        " ".join(
            f"{k:<{w}}" if d is None and k == "pipeline" else f"{k:>{w}}" for k, w, d in COLUMNS
        )
    )
    for r in rows:
        print(" ".join(_cell(r.get(k), w, d) for k, w, d in COLUMNS))
    for r in rows:
        stages = ", ".join(f"{k} {v:.2f} s" for k, v in r["stages"].items())
        print(f"  {r['pipeline']} stages: {stages}")


def write_csv(rows: list[dict], path: Path) -> None:
    """The table as CSV: the printed columns, then the stage times and the other metrics."""
    keys = [k for k, _, _ in COLUMNS]
    for r in rows:
        keys += [k for k in r if k not in keys and k != "stages"]
        keys += [f"stage_{k}_s" for k in r["stages"] if f"stage_{k}_s" not in keys]
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow(r | {f"stage_{k}_s": v for k, v in r["stages"].items()})


# --------------------------------------------------------------------------------------------
# Main
# --------------------------------------------------------------------------------------------


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="the TOML's [quick] values")
    ap.add_argument("--stops", type=int, default=None, help="rover stops (default: the TOML's)")
    ap.add_argument("--pan-stops", type=int, default=None, help="views per stop (360 deg)")
    ap.add_argument("--width", type=int, default=None, help="frame width (px)")
    ap.add_argument("--height", type=int, default=None, help="frame height (px)")
    ap.add_argument("--gt-samples", type=int, default=None, help="truth samples")
    ap.add_argument(
        "--rss-only",
        action="store_true",
        help="only labkit's pipeline (--mesh-method): its time and peak RSS",
    )
    ap.add_argument("--mesh-method", default="tsdf", help="labkit's path in --rss-only")
    ap.add_argument("--out", type=Path, default=None, help="write the table as CSV here")
    ap.add_argument(
        "--keep",
        type=Path,
        default=None,
        help="work in this (new) folder and keep the capture and outputs",
    )
    return ap.parse_args(argv)


def _ratios(rows: list[dict]) -> None:
    """ratio_* = the study's time / the row's (1 for the study itself)."""
    study = next((r for r in rows if r["pipeline"] == "study"), None)
    for r in rows:
        for key in ("cpu", "wall"):
            ok = study is not None and r[f"{key}_s"] > 0
            r[f"ratio_{key}"] = study[f"{key}_s"] / r[f"{key}_s"] if ok else float("nan")


def run(args: argparse.Namespace, work: Path) -> list[dict]:
    """Render once, run the pipelines one after the other, measure them; the table's rows."""
    from labkit.sim.truth import room_truth_samples

    config = mission_config(args)
    t0 = time.perf_counter()
    sim, n = render_mission(config, work / "capture")
    print(
        f"mission: {config['stops']} stops x {config['pan_stops']} views at "
        f"{config['width']}x{config['height']} = {n} frames, rendered in "
        f"{time.perf_counter() - t0:.1f} s; {os.cpu_count()} CPUs, load "
        f"{os.getloadavg()[0]:.2f}",
        flush=True,
    )
    todo = (
        [("labkit " + args.mesh_method, "labkit", args.mesh_method, {})]
        if args.rss_only
        else PIPELINES
    )
    rows = []
    for label, kind, method, over in todo:
        out = work / label.replace(" ", "_")
        info = spawn_pipeline(kind, method, work / "capture", {**config, **over}, out)
        print(f"  {label}: {info['wall_s']:.1f} s wall, {info['rss_peak_mb']:.0f} MB", flush=True)
        rows.append({"pipeline": label, "mesh_method": method, **info, "_out": out})
    if not args.rss_only:
        truth = room_truth_samples(sim.scene, config["gt_samples"], config["seed"])[0]
        gt_mesh = sim.scene.mesh()
        for r in rows:
            r |= measure(r["_out"], r["mesh_method"], sim.scene, config, truth, gt_mesh)
    for r in rows:
        r.pop("_out")
        r["frames"], r["width"], r["height"] = n, config["width"], config["height"]
        if r["stages"].get("fusion"):  # frames fused per second of the fusion stage (wall)
            r["fusion_fps"] = n / r["stages"]["fusion"]
    _ratios(rows)
    return rows


def main(argv: list[str] | None = None) -> list[dict]:
    """Run the benchmark; print (and with ``--out`` write) the table; return its rows."""
    args = parse_args(argv)
    if args.keep is not None:
        args.keep.mkdir(parents=True, exist_ok=False)
        rows = run(args, args.keep)
    else:
        with tempfile.TemporaryDirectory(prefix="bench_scan_") as tmp:
            rows = run(args, Path(tmp))
    print_table(rows)
    if args.out is not None:
        write_csv(rows, args.out)
        print(f"wrote {args.out}")
    return rows


if __name__ == "__main__":
    sys.exit(0 if benchlog.run_main(NAME, TITLE, main) else 1)
