"""The benchmarks write their own page: a section a benchmark, replaced only by its own run."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from labkit.errors import ConfigError
from labkit.runner import benchlog

ROOT = Path(__file__).resolve().parents[1]


def test_a_section_is_replaced_by_its_own_benchmark_and_the_others_stay(tmp_path):
    page = tmp_path / "benchmarks.md"
    benchlog.record_section("a", "A", "a 1.0 s\n", command="python a.py", page=page,
                            when="2026-01-01", where="m1")
    benchlog.record_section("b", "B", "b 2.0 s\n", command="python b.py", page=page,
                            when="2026-01-02", where="m2")
    first = page.read_text()
    assert first.startswith("# Benchmarks")
    assert "`python a.py` on 2026-01-01, m1:" in first and "a 1.0 s" in first
    b_part = first[first.index("<!-- bench:b -->"):]
    benchlog.record_section("a", "A", "a 0.5 s\n", command="python a.py --x", page=page,
                            when="2026-02-01", where="m3")
    second = page.read_text()
    assert "a 1.0 s" not in second and "a 0.5 s" in second and "on 2026-02-01, m3" in second
    assert second.endswith(b_part)  # b's section byte for byte, after a's
    assert second.count("<!-- bench:a -->") == 1


def test_nothing_printed_or_a_bad_name_is_refused(tmp_path):
    with pytest.raises(ConfigError, match="printed nothing"):
        benchlog.record_section("a", "A", "  \n", command="x", page=tmp_path / "p.md")
    with pytest.raises(ConfigError, match="letters, digits"):
        benchlog.record_section("a b", "A", "x", command="x", page=tmp_path / "p.md")


def test_report_tees_the_output_and_records_only_a_finished_run(tmp_path, capsys):
    page = tmp_path / "p.md"
    with benchlog.report("bench_x", "X", record=True, page=page, argv=["bench_x.py", "--n", "3"]):
        print("ratio 2.50")
    out = capsys.readouterr().out
    assert "ratio 2.50" in out and f"recorded in {page}" in out
    text = page.read_text()
    assert "`python bench_x.py --n 3` on " in text and "ratio 2.50" in text
    with pytest.raises(RuntimeError), benchlog.report("bench_y", "Y", record=True, page=page):
        print("half a table")
        raise RuntimeError("the benchmark failed")
    assert "half a table" not in page.read_text()  # a failed run records nothing


def test_the_machine_line_names_the_cores():
    import os

    line = benchlog.machine()
    assert f"{os.cpu_count()} cores" in line and "Python" in line


def test_a_benchmark_script_takes_record_off_its_command_line(tmp_path):
    script = tmp_path / "bench_tiny.py"
    script.write_text(
        "import argparse\nfrom labkit.runner import benchlog\n"
        "def main():\n"
        "    a = argparse.ArgumentParser(); a.add_argument('--n', type=int); n = a.parse_args().n\n"
        "    print(f'n={n} ratio 1.25')\n    return 0\n"
        f"benchlog.PAGE = __import__('pathlib').Path({str(tmp_path / 'page.md')!r})\n"
        "raise SystemExit(benchlog.run_main('bench_tiny', 'Tiny', main))\n"
    )
    subprocess.run([sys.executable, str(script), "--n", "4", "--record"], check=True, cwd=ROOT,
                   capture_output=True, text=True)
    text = (tmp_path / "page.md").read_text()
    assert "n=4 ratio 1.25" in text
    command = text[text.index("<!-- bench:bench_tiny -->"):].split("`")[1]
    assert command.startswith("python ") and command.endswith("bench_tiny.py --n 4")  # no --record


def test_a_benchmark_can_keep_one_section_per_input(tmp_path, monkeypatch):
    monkeypatch.setattr(benchlog, "PAGE", tmp_path / "page.md")
    for seq in ("kitchen", "shelf"):
        argv = ["bench_r.py", f"/data/{seq}", "--record"]
        monkeypatch.setattr("sys.argv", list(argv))
        benchlog.run_main(lambda args: f"bench_r.{args[0].rsplit('/', 1)[-1]}", "R",
                          lambda seq=seq: print(f"{seq} ATE 7.0 mm"), argv=argv)
    text = (tmp_path / "page.md").read_text()
    assert "<!-- bench:bench_r.kitchen -->" in text and "<!-- bench:bench_r.shelf -->" in text
    assert "kitchen ATE" in text and "shelf ATE" in text


def test_colour_codes_and_library_log_lines_stay_off_the_page(tmp_path):
    page = tmp_path / "p.md"
    text = ("frames: 200\n\x1b[1;33m[Open3D WARNING] Could not generate full range map\x1b[0;m\n"
            "[Open3D INFO] Reallocating 247 fragments\nlabkit icp  \x1b[1m18.3\x1b[0m frames/s\n")
    benchlog.record_section("r", "R", text, command="x", page=page, when="d", where="m")
    body = page.read_text()
    assert "Open3D" not in body and "\x1b" not in body
    assert "frames: 200\nlabkit icp  18.3 frames/s\n```" in body
