"""Ensemble inference time per 640x480 frame on this machine, against the 100 ms budget.

Study B wants at least 10 Hz (about 100 ms per frame). Prints, per built-in member, the mean
+- std over ``--runs`` calls (PyTorch and, with ``--onnx``, onnxruntime on the same input)
and the ensemble total, each as a ratio to the budget.

    .venv/bin/python experiments/benchmarks/bench_depth_inference.py [--runs 20] [--threads 2]

``--contended`` times the ensemble per frame on a quiet machine and again beside a busy-loop
child process (a pure-Python spin, pinned to core 0 where ``os.sched_setaffinity`` exists:
"one busy core"), at 1 and 2 intra-op threads and at the ensemble's default
(:func:`labkit.depth.ensemble.inference_threads`), with the ratio contended / quiet for
each ("one busy core costs at most 2x" is the goal). ``--runs`` defaults to 5 there.
``--omp-passive`` sets ``OMP_WAIT_POLICY=PASSIVE`` before torch is imported.

    .venv/bin/python experiments/benchmarks/bench_depth_inference.py --contended [--runs 5]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import signal
import tempfile
import time
from pathlib import Path

import numpy as np

from labkit.runner import benchlog

NAME, TITLE = "bench_depth_inference", "Monocular depth inference per 640x480 frame"

BUDGET_MS = 100.0


def _time(fn, runs: int) -> np.ndarray:
    fn()  # warm-up
    out = np.zeros(runs)
    for i in range(runs):
        t0 = time.perf_counter()
        fn()
        out[i] = 1e3 * (time.perf_counter() - t0)
    return out


def _spin(core: int | None) -> None:
    """Busy loop of the contended mode: pure Python, one core, until terminated."""
    if core is not None and hasattr(os, "sched_setaffinity"):
        try:
            os.sched_setaffinity(0, {core})
        except OSError:
            pass
    x = 0
    while True:
        x = (x + 1) % 1_000_003


class BusyCore:
    """A busy-loop child process, pinned to ``core`` where possible, paused and resumed with
    SIGSTOP / SIGCONT so quiet and busy blocks can alternate without restarting it."""

    def __init__(self, core: int | None = 0) -> None:
        self.proc = mp.get_context("spawn").Process(target=_spin, args=(core,), daemon=True)
        self.proc.start()
        time.sleep(1.0)  # spawn imports this module; let it reach the loop
        self.pause()

    def pause(self) -> None:
        os.kill(self.proc.pid, signal.SIGSTOP)

    def resume(self) -> None:
        os.kill(self.proc.pid, signal.SIGCONT)
        time.sleep(0.05)

    def close(self) -> None:
        self.resume()
        self.proc.terminate()
        self.proc.join(5)


def _frame():
    from labkit.sim import DepthSensorConfig, d415_rgb, depth_environments, render_frame

    scene = depth_environments(0)[0]
    frame = render_frame(
        scene, scene.meta["T_world_cam_start"], 0, DepthSensorConfig(model="D415"), d415_rgb()
    )
    return frame.rgb  # (480, 640, 3)


def contended(runs: int, blocks: int = 2) -> int:
    """Quiet vs one-busy-core ensemble time per frame, for 1, 2 and the default threads.

    Per thread count, ``blocks`` quiet and busy blocks of ``runs`` frames alternate (so a
    burst of other work on the machine falls on both); medians over all frames of a kind.
    """
    import torch

    from labkit.depth.ensemble import apply_inference_threads, default_ensemble, inference_threads

    rgb = _frame()
    default = inference_threads()
    counts = [(n, f"{n} (default)" if n == default else str(n)) for n in (1, 2)]
    if default not in (1, 2):
        counts.append((default, f"{default} (default)"))
    try:
        n_cores = len(os.sched_getaffinity(0))
    except AttributeError:
        n_cores = os.cpu_count() or 1
    print(
        f"input {rgb.shape[1]}x{rgb.shape[0]}, {blocks} x {runs} frames quiet and busy per "
        f"thread count, torch {torch.__version__}, {n_cores} usable cores, interop threads "
        f"{torch.get_num_interop_threads()}, "
        f"OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY', '(unset)')}, busy loop pinned to "
        f"core 0: {hasattr(os, 'sched_setaffinity')}; load average before "
        f"{os.getloadavg()[0]:.2f}"
    )
    print(
        f"{'threads':<14}{'quiet ms':>10}{'(min)':>8}{'contended ms':>14}{'(min)':>8}{'ratio':>8}"
    )
    busy = BusyCore(0)
    ratios = {}
    try:
        for n, label in counts:
            ens = default_ensemble(threads=n)
            apply_inference_threads(n)
            ens.predict(rgb)  # warm-up at this thread count
            quiet, loaded = [], []
            for _ in range(blocks):
                quiet.append(_time(lambda ens=ens: ens.predict(rgb), runs))
                busy.resume()
                try:
                    loaded.append(_time(lambda ens=ens: ens.predict(rgb), runs))
                finally:
                    busy.pause()
            q, c = np.concatenate(quiet), np.concatenate(loaded)
            ratios[label] = np.median(c) / np.median(q)
            print(
                f"{label:<14}{np.median(q):>10.1f}{q.min():>8.1f}{np.median(c):>14.1f}"
                f"{c.min():>8.1f}{ratios[label]:>7.2f}x"
            )
    finally:
        busy.close()
    worst = ratios[next(label for n, label in counts if n == default)]
    print(
        f"default: one busy core costs {worst:.2f} x its quiet time "
        f"({'within' if worst <= 2.0 else 'OVER'} the 2x goal); medians (min) in ms"
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=None, help="default 20 (5 with --contended)")
    p.add_argument(
        "--threads", type=int, default=None, help="default: labkit's inference_threads()"
    )
    p.add_argument("--onnx", action="store_true", help="also time the ONNX exports")
    p.add_argument(
        "--contended", action="store_true", help="quiet vs one busy core, 1 / 2 / default threads"
    )
    p.add_argument(
        "--blocks", type=int, default=2, help="--contended: alternating quiet / busy blocks"
    )
    p.add_argument(
        "--omp-passive", action="store_true", help="OMP_WAIT_POLICY=PASSIVE before torch loads"
    )
    args = p.parse_args(argv)
    if args.omp_passive:
        os.environ["OMP_WAIT_POLICY"] = "PASSIVE"
    if args.contended:
        return contended(args.runs or 5, args.blocks)
    args.runs = args.runs or 20

    import torch

    from labkit.depth.ensemble import apply_inference_threads, default_ensemble

    args.threads = apply_inference_threads(args.threads)
    rgb = _frame()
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
    raise SystemExit(benchlog.run_main(NAME, TITLE, main))
