"""Random kill -9 of a process in its output phase: are files under their final names whole?

A writer process loops over labkit's own writers (a 200 000-point PLY through Open3D, a
200 000-row CSV and Parquet through pandas, a 640x480 16-bit PNG through OpenCV, a
matplotlib PNG, a TUM trajectory); it is killed at a seeded random moment; then every file
under its final name is read back and checked complete (the point count against the PLY
header, the CSV's and Parquet's rows, the PNG's pixels, the trajectory's lines). Prints the
kills, the files checked, the truncated ones (the target is 0) and the temporaries left.

Usage::

    python experiments/benchmarks/kill_outputs.py [--kills 200] [--seed 28]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

WRITER = r"""
import sys
import numpy as np
import open3d as o3d
import pandas as pd
import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt
from labkit import io, plots, results
out = sys.argv[1]
rng = np.random.default_rng(0)
pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(rng.normal(size=(200_000, 3))))
table = pd.DataFrame({"a": np.arange(200_000), "b": rng.normal(size=200_000)})
depth = np.full((480, 640), 1.5, np.float32)
poses = np.tile(np.eye(4), (5000, 1, 1))
fig, ax = plt.subplots()
ax.plot(rng.normal(size=1000))
print("ready", flush=True)
while True:
    io.write_point_cloud(f"{out}/cloud.ply", pcd)
    results.write_table(table, out, "results")
    io.write_depth_png(f"{out}/depth.png", depth, 1000.0)
    plots.save(fig, f"{out}/figure.png")
    io.write_tum_trajectory(f"{out}/trajectory.txt", np.arange(5000.0), poses)
"""


def check(out: Path) -> tuple[int, list[str]]:
    """(files checked, the names of truncated ones)."""
    import cv2
    import pandas as pd

    from labkit import atomic, io

    checked, bad = 0, []

    def test(name, ok):
        nonlocal checked
        if (out / name).exists():
            checked += 1
            try:
                good = ok(out / name)
            except Exception:  # noqa: BLE001 - any failure to read back is a truncation
                good = False
            if not good:
                bad.append(name)

    test("cloud.ply", lambda p: len(io.read_point_cloud(p).points) == 200_000)
    test("results.csv", lambda p: len(pd.read_csv(p)) == 200_000)
    test("results.parquet", lambda p: len(pd.read_parquet(p)) == 200_000)
    test("depth.png", lambda p: (cv2.imread(str(p), cv2.IMREAD_UNCHANGED) == 1500).all())
    test("figure.png", lambda p: cv2.imread(str(p)) is not None)
    test("trajectory.txt", lambda p: len(io.read_tum_trajectory(p)[0]) == 5000)
    stray = [f.name for f in out.iterdir() if f.name.startswith(".")]
    bad += [f"unexpected {n}" for n in stray if not atomic.is_temporary(n)]
    return checked, bad


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--kills", type=int, default=200)
    ap.add_argument("--seed", type=int, default=28)
    ap.add_argument("--max-delay", type=float, default=2.0, help="seconds after 'ready'")
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    total, truncated, temporaries = 0, [], 0
    with tempfile.TemporaryDirectory() as root:
        for k in range(args.kills):
            out = Path(root) / f"kill{k}"
            out.mkdir()
            proc = subprocess.Popen(
                [sys.executable, "-c", WRITER, str(out)], stdout=subprocess.PIPE, text=True
            )
            if proc.stdout.readline().strip() != "ready":
                raise SystemExit("the writer did not start")
            time.sleep(float(rng.uniform(0.0, args.max_delay)))
            proc.kill()
            proc.wait()
            n, bad = check(out)
            total += n
            truncated += [f"kill {k}: {b}" for b in bad]
            temporaries += sum(1 for f in out.iterdir() if f.name.startswith("."))
    print(f"{args.kills} kills (seed {args.seed}, uniform 0-{args.max_delay} s after start-up): "
          f"{total} files under final names checked, {len(truncated)} truncated, "
          f"{temporaries} temporaries left beside them")
    for line in truncated:
        print("  ", line)


if __name__ == "__main__":
    main()
