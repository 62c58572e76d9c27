"""Reconstruction accuracy and throughput: labkit against Open3D on the same frames.

Four systems, on the same frames held in memory (file reading left out), one after the other
in one process:

- ``labkit icp``: the whole ``labkit.recon.reconstruct`` (sparse frame-to-model ICP
  against the last keyframes, loop closure with its model-residual check, streaming TSDF);
- ``labkit dense``: the same with ``odometry="dense"`` (experimental: the TSDF raycast);
- ``o3d slam``: Open3D's dense SLAM (``o3d.t.pipelines.slam.Model``, its example's defaults);
- ``o3d hybrid``: Open3D's frame-to-frame hybrid RGB-D odometry into a ``VoxelBlockGrid``.

Printed: frames per second, ATE / RPE against the sequence's ground truth, and labkit's
frames per second over Open3D dense SLAM's.

Usage::

    python experiments/benchmarks/bench_reconstruct.py [SEQUENCE] [--frames N] [--repeats R]
    python experiments/benchmarks/bench_reconstruct.py --twin   # the twin's room pan

SEQUENCE defaults to the shared shelf-bin recording (``LABKIT_DATA`` or ../shared/data).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

from labkit.runner import benchlog

NAME = "bench_reconstruct"
TITLE = "labkit reconstruct against Open3D on the same frames"


def _default_sequence() -> Path:
    from labkit import datasets

    folder = datasets.find("shelf_bin")
    if folder is None:
        here = Path(__file__).resolve().parents[3] / "shared" / "data" / "shelf_bin"
        folder = here
    return folder


def open3d_pipeline(frames, voxel_m, depth_max_m):
    import open3d as o3d

    from labkit.poses import invert

    o3c = o3d.core
    odo = o3d.pipelines.odometry
    intr = frames[0].intrinsics
    K = o3c.Tensor(intr.K, o3c.float64)
    grid = o3d.t.geometry.VoxelBlockGrid(
        attr_names=("tsdf", "weight", "color"),
        attr_dtypes=(o3c.float32, o3c.float32, o3c.float32),
        attr_channels=(1, 1, 3),
        voxel_size=voxel_m,
        block_resolution=16,
        block_count=40000,
        device=o3c.Device("CPU:0"),
    )
    option = odo.OdometryOption()
    jacobian = odo.RGBDOdometryJacobianFromHybridTerm()
    pinhole = intr.to_open3d()
    t0 = time.perf_counter()
    poses, prev = [np.eye(4)], None
    for f in frames:
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(f.rgb),
            o3d.geometry.Image(f.depth),
            depth_scale=1.0,
            depth_trunc=depth_max_m,
            convert_rgb_to_intensity=True,
        )
        if prev is not None:
            _, T_rel, _ = odo.compute_rgbd_odometry(
                rgbd, prev, pinhole, np.eye(4), jacobian, option
            )
            poses.append(poses[-1] @ np.asarray(T_rel))
        prev = rgbd
        ext = o3c.Tensor(invert(poses[-1]), o3c.float64)
        depth = o3d.t.geometry.Image(o3c.Tensor(f.depth))
        color = o3d.t.geometry.Image(o3c.Tensor(f.rgb.astype(np.float32) / 255.0))
        blocks = grid.compute_unique_block_coordinates(depth, K, ext, 1.0, depth_max_m, 4.0)
        grid.integrate(blocks, depth, color, K, K, ext, 1.0, depth_max_m, 4.0)
    elapsed = time.perf_counter() - t0
    mesh = grid.extract_triangle_mesh(weight_threshold=0.5)
    return np.array(poses), elapsed, int(mesh.vertex.positions.shape[0])


def twin_pan(steps: int = 20, step_deg: float = 5.0):
    """The digital twin's room, a pan of ``steps x step_deg`` out and back (dense depth with
    the D435 noise model, colour registered): frames and their true poses."""
    import math

    from labkit import sim

    scene = sim.room(seed=0)
    out = []
    for i in range(steps + 1):
        a = math.radians(step_deg * i)
        eye = np.array([0.15 * math.cos(a), 0.15 * math.sin(a), 1.3])
        out.append(sim.look_at(eye, eye + [math.cos(a), math.sin(a), -0.15]))
    poses = out + out[-2::-1]
    frames = [sim.render_frame(scene, T, i).to_frame() for i, T in enumerate(poses)]
    return frames, np.array(poses)


def _report(name, poses, t, verts, n, gt, valid):
    from labkit.metrics import trajectory_errors

    line = f"{name:<13} {n / t:6.1f} frames/s  {1000 * t / n:6.1f} ms/frame  mesh {verts} vertices"
    if gt is not None:
        e = trajectory_errors(poses, gt, valid=valid)
        line += (
            f"  ATE {1000 * e['ate_rmse_m']:.1f} mm (max {1000 * e['ate_max_m']:.1f})"
            f"  RPE {1000 * e['rpe_trans_m']:.1f} mm / {e['rpe_rot_deg']:.2f} deg"
        )
    print(line)


def labkit_reconstruct(frames, odometry: str):
    """The whole ``labkit.recon.reconstruct`` (odometry, loop closure and its check,
    TSDF): poses, seconds, mesh vertices, TSDF voxel."""
    from labkit.recon import ReconstructionParams, reconstruct

    rec = reconstruct(frames, ReconstructionParams(odometry=odometry), progress=False)
    return rec.poses, rec.timings["total"], len(rec.mesh().vertices), rec.volume.voxel_m


def open3d_dense_slam(frames, voxel_m: float = 3.0 / 512, depth_max_m: float = 3.0):
    """Open3D's dense SLAM (``o3d.t.pipelines.slam.Model``: frame-to-model tracking on the
    raycast TSDF) with its example's defaults (5.86 mm voxels, 3 m, 7 cm correspondence
    distance, truncation 8 voxels); a frame whose solve fails keeps the last pose."""
    import open3d as o3d

    o3c = o3d.core
    dev = o3c.Device("CPU:0")
    intr = frames[0].intrinsics
    K = o3c.Tensor(intr.K, o3c.float64)
    T = o3c.Tensor(np.eye(4))
    model = o3d.t.pipelines.slam.Model(voxel_m, 16, 40000, T, dev)
    frame = o3d.t.pipelines.slam.Frame(intr.height, intr.width, K, dev)
    raycast = o3d.t.pipelines.slam.Frame(intr.height, intr.width, K, dev)
    poses, t0 = [], time.perf_counter()
    for i, f in enumerate(frames):
        depth = np.round(f.depth * 1000.0).astype(np.uint16)
        rgb = f.rgb if f.rgb is not None else np.zeros(f.depth.shape + (3,), np.uint8)
        frame.set_data_from_image("depth", o3d.t.geometry.Image(o3c.Tensor(depth)))
        frame.set_data_from_image("color", o3d.t.geometry.Image(o3c.Tensor(rgb)))
        if i > 0:
            try:
                res = model.track_frame_to_model(frame, raycast, 1000.0, depth_max_m, 0.07)
                T = T @ res.transformation
            except RuntimeError:
                pass
        poses.append(T.cpu().numpy())
        model.update_frame_pose(i, T)
        model.integrate(frame, 1000.0, depth_max_m, 8.0)
        model.synthesize_model_frame(raycast, 1000.0, 0.1, depth_max_m, 8.0, False)
    elapsed = time.perf_counter() - t0
    mesh = model.voxel_grid.extract_triangle_mesh()
    return np.array(poses), elapsed, int(mesh.vertex.positions.shape[0])


def _section(args: list[str]) -> str:
    """One section of docs/benchmarks.md per input: the sequence folder's name, or the twin."""
    if "--twin" in args:
        return f"{NAME}.twin"
    given = [a for a in args if not a.startswith("-") and not a.isdigit()]
    return f"{NAME}.{Path(given[0]).name if given else 'shelf_bin'}"


def main() -> None:
    from labkit.sequences import open_sequence

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("sequence", nargs="?", default=None)
    ap.add_argument("--twin", action="store_true", help="the twin's out-and-back room pan")
    ap.add_argument("--frames", type=int, default=0, help="first N frames (0: all)")
    ap.add_argument("--repeats", type=int, default=1, help="timed runs of each (best kept)")
    args = ap.parse_args()
    if args.twin:
        frames, gt = twin_pan()
        valid = np.ones(len(frames), bool)
        print(f"twin room pan: {len(frames)} frames 640x480; {os.cpu_count()} CPUs")
    else:
        seq = open_sequence(args.sequence or _default_sequence(), max_frames=args.frames or None)
        frames = list(seq)
        valid = seq.gt_valid
        gt = seq.ground_truth  # NaN rows where gt_valid is False, left out by valid
        print(f"{seq.describe()}; {os.cpu_count()} CPUs")
    runs = {
        "labkit icp": lambda: labkit_reconstruct(frames, "icp")[:3],
        "labkit dense": lambda: labkit_reconstruct(frames, "dense")[:3],
        "o3d slam": lambda: open3d_dense_slam(frames),
    }
    if frames[0].rgb is not None:  # photometric: registered colour only
        runs["o3d hybrid"] = lambda: open3d_pipeline(frames, 3.0 / 512, 3.0)
    else:
        print("o3d hybrid: left out, the sequence has no colour registered to depth")
    best = {}
    for name, fn in runs.items():
        for _ in range(args.repeats):
            poses, t, verts = fn()
            if name not in best or t < best[name][1]:
                best[name] = (poses, t, verts)
    n = len(frames)
    print(f"best of {args.repeats} run(s); labkit: the whole reconstruct (loop closure included)")
    for name, (poses, t, verts) in best.items():
        _report(name, poses, t, verts, n, gt, valid)
    ref = best["o3d slam"][1]
    for name in ("labkit icp", "labkit dense"):
        print(f"frames/s {name} over Open3D dense SLAM: {ref / best[name][1]:.2f}")
    for name in ("labkit icp", "labkit dense"):
        fps = n / best[name][1]
        print(f"{name} target 10 frames/s: {'met' if fps >= 10 else 'missed'} ({fps:.1f})")


if __name__ == "__main__":
    raise SystemExit(benchlog.run_main(_section, TITLE, main))
