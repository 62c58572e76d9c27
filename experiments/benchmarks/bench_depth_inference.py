"""Ensemble inference time per 640x480 frame on this machine, against the 100 ms budget.

Study B wants at least 10 Hz (about 100 ms per frame). Prints, per built-in member, the mean
+- std over ``--runs`` calls (PyTorch and, with ``--onnx``, onnxruntime on the same input)
and the ensemble total, each as a ratio to the budget.

    .venv/bin/python experiments/benchmarks/bench_depth_inference.py [--runs 20] [--threads 2]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

BUDGET_MS = 100.0


def _time(fn, runs: int) -> np.ndarray:
    fn()  # warm-up
    out = np.zeros(runs)
    for i in range(runs):
        t0 = time.perf_counter()
        fn()
        out[i] = 1e3 * (time.perf_counter() - t0)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=20)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--onnx", action="store_true", help="also time the ONNX exports")
    args = p.parse_args(argv)

    import torch

    from labkit.depth.ensemble import default_ensemble
    from labkit.sim import DepthSensorConfig, d415_rgb, depth_environments, render_frame

    torch.set_num_threads(args.threads)
    scene = depth_environments(0)[0]
    frame = render_frame(
        scene, scene.meta["T_world_cam_start"], 0, DepthSensorConfig(model="D415"), d415_rgb()
    )
    rgb = frame.rgb  # (480, 640, 3)
    ens = default_ensemble(threads=args.threads)
    print(
        f"input {rgb.shape[1]}x{rgb.shape[0]}, {args.runs} runs, torch {torch.__version__}, "
        f"{args.threads} threads, CUDA available: {torch.cuda.is_available()}"
    )
    print(f"{'model':<28}{'backend':<9}{'mean ms':>9}{'std':>8}{'x budget':>10}")
    total = 0.0
    for m in ens.members:
        t = _time(lambda m=m: m.predict(rgb), args.runs)
        total += t.mean()
        print(
            f"{m.name:<28}{'torch':<9}{t.mean():>9.2f}{t.std():>8.2f}{t.mean() / BUDGET_MS:>10.3f}"
        )
        if args.onnx:
            from labkit.depth.onnx import OnnxDepthModel, export_onnx

            with tempfile.TemporaryDirectory() as d:
                path = export_onnx(m, Path(d) / f"{m.name}.onnx", image_size=(640, 480))
                om = OnnxDepthModel(path, threads=args.threads)
                t = _time(lambda om=om: om.predict(rgb), args.runs)
            print(
                f"{'':<28}{'onnx':<9}{t.mean():>9.2f}{t.std():>8.2f}{t.mean() / BUDGET_MS:>10.3f}"
            )
    t = _time(lambda: ens.predict(rgb), args.runs)
    print(
        f"{'ensemble (3 members + merge)':<28}{'torch':<9}{t.mean():>9.2f}{t.std():>8.2f}"
        f"{t.mean() / BUDGET_MS:>10.3f}"
    )
    print(
        f"sum of members {total:.1f} ms; budget {BUDGET_MS:.0f} ms -> ensemble at "
        f"{t.mean() / BUDGET_MS:.2f} x budget ({'within' if t.mean() <= BUDGET_MS else 'OVER'})"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
