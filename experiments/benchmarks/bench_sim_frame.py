"""Time one simulated 640x480 D4xx RGB-D frame of the room against the 0.25 s budget.

Run: ``.venv/bin/python experiments/benchmarks/bench_sim_frame.py [--frames 10] [--width 640]``.
Prints the mean and best time per frame for depth only and for depth + aligned colour, and
their ratio to the budget. A benchmark, not a test: the numbers depend on the machine.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from labkit.poses import rot_z
from labkit.runner import benchlog
from labkit.sim import DepthSensorConfig, look_at, render_frame, room

NAME, TITLE = "bench_sim_frame", "One simulated 640x480 frame against the 0.25 s budget"

BUDGET_S = 0.25


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--width", type=int, default=640, choices=(640, 848))
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    scene = room(args.seed)
    cfg = DepthSensorConfig(width=args.width, height=480)
    base = look_at((0.0, 0.0, 1.35), (1.0, 0.0, 1.35))
    poses = []
    for k in range(args.frames):
        T = base.copy()
        T[:3, :3] = rot_z(2 * np.pi * k / args.frames) @ T[:3, :3]
        poses.append(T)
    render_frame(scene, poses[0], 0, cfg)  # warm up: ray cache, BVH build
    rng = np.random.default_rng(args.seed)
    for label, with_color in (("depth only", False), ("depth + colour", True)):
        times, cpu = [], []
        for T in poses:
            t0, c0 = time.perf_counter(), time.process_time()
            render_frame(scene, T, rng, cfg, with_color=with_color)
            times.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        mean = float(np.mean(times))
        print(
            f"{label:15s} {args.width}x480: mean {mean * 1000:6.1f} ms  best "
            f"{min(times) * 1000:6.1f} ms  (CPU time {np.mean(cpu) * 1000:6.1f} ms, all "
            f"threads) over {len(times)} frames  ratio to {BUDGET_S:.2f} s budget: "
            f"{mean / BUDGET_S:.2f}"
        )
    print(f"load average (1 min): {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")


if __name__ == "__main__":
    raise SystemExit(benchlog.run_main(NAME, TITLE, main))
