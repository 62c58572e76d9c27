"""The scan-processing benchmark runs end to end on a tiny mission and reports both pipelines."""

from __future__ import annotations

import csv
import math
import sys
from pathlib import Path

BENCH_DIR = Path(__file__).resolve().parents[1] / "experiments" / "benchmarks"


def test_bench_scan_processing_tiny(tmp_path, capsys):
    # on sys.path so that the spawned children can import the module by name
    sys.path.insert(0, str(BENCH_DIR))
    try:
        import bench_scan_processing as bench

        out = tmp_path / "table.csv"
        rows = bench.main(
            [
                "--quick",
                "--width", "64",
                "--height", "48",
                "--stops", "2",
                "--pan-stops", "3",
                "--gt-samples", "5000",
                "--out", str(out),
            ]
        )  # fmt: skip
    finally:
        sys.path.remove(str(BENCH_DIR))
    printed = capsys.readouterr().out
    with out.open() as fh:
        table = list(csv.DictReader(fh))
    names = [r["pipeline"] for r in table]
    assert names == ["study", "labkit poisson", "labkit tsdf", "labkit tsdf grey"]
    assert [r["pipeline"] for r in rows] == names
    for r in table:
        assert r["pipeline"] in printed
        for key in ("cpu_s", "wall_s", "rss_peak_mb", "ratio_wall", "ratio_cpu"):
            v = float(r[key])
            assert math.isfinite(v) and v > 0, (r["pipeline"], key, v)
        assert 0.0 <= float(r["completeness_pct"]) <= 100.0
        assert 0.0 <= float(r["mesh_completeness_pct"]) <= 100.0
        assert math.isfinite(float(r["accuracy_mm"]))
        assert int(r["frames"]) == 6
    assert float(table[0]["ratio_wall"]) == 1.0
    # labkit's path fuses at a rate; the grey TSDF has the same surface (same measured mesh)
    tsdf, grey = table[2], table[3]
    assert float(tsdf["fusion_fps"]) > 0 and float(grey["fusion_fps"]) > 0
    assert grey["mesh_accuracy_mm"] == tsdf["mesh_accuracy_mm"]
    assert grey["mesh_triangles"] == tsdf["mesh_triangles"]
