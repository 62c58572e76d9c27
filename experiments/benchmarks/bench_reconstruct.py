"""Odometry + TSDF throughput and accuracy: labkit against Open3D's own pipeline.

Both sides run on the same frames, held in memory (file reading is left out), in one process:

- labkit: ``labkit.reconstruction.run_odometry`` (frame-to-model point-to-plane ICP) with
  every frame streamed into ``labkit.fusion.TsdfVolume`` (Open3D's tensor VoxelBlockGrid);
- Open3D: frame-to-frame hybrid RGB-D odometry (``compute_rgbd_odometry``, photometric +
  geometric terms, Open3D's default options) with every frame integrated into a
  VoxelBlockGrid of the same voxel size.

Printed: frames per second of each, their ratio, and the ATE / RPE of each against the
sequence's ground truth. Loop closure is not part of the timed loop (it runs once per
sequence; ``python -m labkit reconstruct`` reports its time separately).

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


def _default_sequence() -> Path:
    from labkit import datasets

    folder = datasets.find("shelf_bin")
    if folder is None:
        here = Path(__file__).resolve().parents[3] / "shared" / "data" / "shelf_bin"
        folder = here
    return folder


def labkit_pipeline(frames, params):
    """``labkit.reconstruction.reconstruct`` without loop closure: odometry with every frame
    streamed into the TSDF, the stage this benchmark times."""
    import dataclasses

    from labkit.reconstruction import reconstruct

    rec = reconstruct(frames, dataclasses.replace(params, loop_closure=False), progress=False)
    return rec.poses, rec.timings["total"], len(rec.mesh().vertices), rec.volume.voxel_m


def open3d_pipeline(frames, voxel_m, depth_max_m):
    import open3d as o3d

    from labkit.camera import invert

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

    line = f"{name:<7} {n / t:6.1f} frames/s  {1000 * t / n:6.1f} ms/frame  mesh {verts} vertices"
    if gt is not None:
        e = trajectory_errors(poses, gt, valid=valid)
        line += (
            f"  ATE {1000 * e['ate_rmse_m']:.1f} mm (max {1000 * e['ate_max_m']:.1f})"
            f"  RPE {1000 * e['rpe_trans_m']:.1f} mm / {e['rpe_rot_deg']:.2f} deg"
        )
    print(line)


def main() -> None:
    from labkit.reconstruction import ReconstructionParams
    from labkit.sequences import open_sequence

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("sequence", nargs="?", default=None)
    ap.add_argument("--twin", action="store_true", help="the twin's out-and-back room pan")
    ap.add_argument("--frames", type=int, default=0, help="first N frames (0: all)")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs of each (best kept)")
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
    params = ReconstructionParams()
    lk_best = o3_best = float("inf")
    for _ in range(args.repeats):
        lk_poses, t_lk, lk_vertices, tsdf_voxel = labkit_pipeline(frames, params)
        lk_best = min(lk_best, t_lk)
        o3_poses, t_o3, o3_vertices = open3d_pipeline(frames, tsdf_voxel, params.depth_max_m)
        o3_best = min(o3_best, t_o3)
    n = len(frames)
    print(f"TSDF voxel {1000 * tsdf_voxel:.1f} mm for both; best of {args.repeats} runs")
    _report("labkit", lk_poses, lk_best, lk_vertices, n, gt, valid)
    _report("open3d", o3_poses, o3_best, o3_vertices, n, gt, valid)
    print(f"throughput ratio labkit / open3d: {o3_best / lk_best:.2f}")
    print(f"labkit target 10 frames/s: {'met' if n / lk_best >= 10 else 'missed'}")


if __name__ == "__main__":
    main()
