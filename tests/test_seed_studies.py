"""labkit.runner.seed_studies: the notebooks' studies as sweeps over seeds. Seed 0 of a study equals
the notebook's old loop over its variants, the intervals and paired headline numbers are
those of the cells, a rerun resumes, bad input is refused before any work."""

from __future__ import annotations

import math

import numpy as np
import pytest

from labkit.config import load_config
from labkit.errors import ConfigError
from labkit.runner import seed_studies as ss
from labkit.scans import experiments as se


def test_seed_count_defaults_and_refusals():
    assert ss.seed_count(None, quick=True) == 2
    assert ss.seed_count(None, quick=False) == 1
    assert ss.seed_count(10, quick=False) == 10
    assert ss.seed_count("3", quick=True) == 3  # papermill's -p SEEDS 3 from a shell
    for bad in (0, -2, True, 2.5, "ten"):
        with pytest.raises(ConfigError, match="SEEDS"):
            ss.seed_count(bad, quick=True)


def test_unknown_notebooks_studies_and_values_are_refused_before_any_work(tmp_path):
    config = load_config("room-scan", quick=True)
    with pytest.raises(ConfigError, match="no studies over seeds"):
        ss.run_studies("07_nothing", config, 2, quick=True, out_dir=tmp_path)
    with pytest.raises(ConfigError, match="no study 'pan'.*room_step"):
        ss.run_studies("02_room_scan", config, 2, quick=True, out_dir=tmp_path, studies=["pan"])
    with pytest.raises(ConfigError, match="voxel_m"):  # the notebook's own bad value
        ss.run_studies("02_room_scan", {**config, "voxel_m": -0.01}, 2, quick=True,
                       out_dir=tmp_path, studies=["room_step"], scheduler="serial")
    assert not any(tmp_path.iterdir())


@pytest.fixture(scope="module")
def room_step(tmp_path_factory):
    out = tmp_path_factory.mktemp("studies")
    config = load_config("room-scan", quick=True, seed=0)
    # the notebook's own call: its default studies (in QUICK mode the headline runs are left
    # out, so this is room_step alone; test_a_headline_run... checks it)
    res = ss.run_studies("02_room_scan", config, 2, quick=True, out_dir=out,
                         scheduler="serial", progress=False)
    return config, out, res


def test_seed_zero_of_a_study_is_the_notebooks_loop_and_the_intervals_are_the_cells(room_step):
    config, _, res = room_step
    assert res.failures() == []
    table = res.table("room_step")
    assert list(table.index) == ["30 deg (12 views)", "60 deg (6 views)"]  # QUICK variants
    loop = se.room_step_study(config, (30, 60), workers=1)
    long = res.long("room_step")
    for label in table.index:
        seed0 = long[(long["variant"] == label) & (long["seed"] == 0)].set_index("metric")
        for metric in ("completeness_pct", "voxel_gap_pct", "accuracy_mm", "points"):
            assert seed0.loc[metric, "value"] == pytest.approx(loop.loc[label, metric], rel=1e-12)
    # the mean and its interval are those of the two seeds' values
    summary = res.summary("room_step")
    row = summary[(summary["variant"] == "30 deg (12 views)")
                  & (summary["metric"] == "completeness_pct")].iloc[0]
    values = long[(long["variant"] == "30 deg (12 views)")
                  & (long["metric"] == "completeness_pct")]["value"].to_numpy()
    assert row["n"] == 2 and row["mean"] == pytest.approx(values.mean())
    assert row["ci_low"] == pytest.approx(values.min()) and row["ci_high"] == pytest.approx(
        values.max())  # a bootstrap of two values spans them
    assert values[0] != values[1]  # the seeds differ (servo, sensor noise)
    assert table.loc["30 deg (12 views)", "completeness_pct ci_low"] == row["ci_low"]
    assert (table["n"] == 2).all()


def test_a_rerun_reads_the_cells_back(room_step):
    config, out, res = room_step
    again = ss.run_studies("02_room_scan", config, 2, quick=True, out_dir=out,
                           studies=["room_step"], scheduler="serial", progress=False)
    assert all(s.count("skipped") == 2 for s in again.sweeps.values())
    assert again.summary("room_step").equals(res.summary("room_step"))


def test_the_interval_figure_is_written(room_step, tmp_path):
    _, _, res = room_step
    path = tmp_path / "step.png"
    assert ss.plot_intervals(res, "room_step", ["completeness_pct", "voxel_gap_pct"], path) == path
    assert path.is_file() and path.stat().st_size > 5000


def test_paired_headline_numbers_and_targets_over_seeds():
    values = {("static (1 stop)", "voxel_gap_pct"): 30.0,
              ("mobile (2 stops)", "voxel_gap_pct"): 22.5,
              ("static (1 stop)", "points"): 1000.0, ("mobile (2 stops)", "points"): 2600.0}
    derived = ss.DERIVED["static_vs_mobile"](values)
    assert derived == {
        "static_vs_mobile.static_voxel_gap_pct": 30.0,
        "static_vs_mobile.voxel_gap_static_minus_mobile_pct": 7.5,
        "static_vs_mobile.points_mobile_over_static": 2.6,
    }
    assert ss.DERIVED["static_vs_mobile"]({}) == {}  # a variant missing: nothing made up


def test_a_prefixed_variant_and_a_derived_number_reach_the_targets(tmp_path):
    config = load_config("mobile-scan", quick=True, seed=0)
    res = ss.run_studies("03_mobile_scan", config, 2, quick=True, out_dir=tmp_path,
                         studies=["static_vs_mobile"], scheduler="serial", progress=False)
    per_seed = res.per_seed()
    long = res.long("static_vs_mobile")
    for seed in (0, 1):
        gap = long[(long["seed"] == seed) & (long["metric"] == "voxel_gap_pct")].set_index(
            "variant")["value"]
        got = per_seed[(per_seed["seed"] == seed) & (
            per_seed["metric"] == "static_vs_mobile.voxel_gap_static_minus_mobile_pct")]
        assert got["value"].item() == pytest.approx(
            gap["static (1 stop)"] - gap["mobile (2 stops)"])
    targets = res.targets()
    targets.index = [label.split(" ")[0] for label in targets.index]  # "metric <= bound"
    row = targets.loc["static_vs_mobile.voxel_gap_static_minus_mobile_pct"]
    assert row["n"] == 2 and row["status"] in ("met", "missed", "within noise")
    assert row["ci_low"] <= row["mean"] <= row["ci_high"]
    # the mobile scan's own targets were not run here: absent, not made up
    assert targets.loc["wall_rms_mm", "status"] == "absent" and math.isnan(
        targets.loc["wall_rms_mm", "mean"])
    assert np.isfinite(res.headline()["mean"]).all()
    # the files the notebook writes, and the README's table made from them
    res.write(tmp_path / "figures" / "03_mobile_scan")
    md = ss.headline_markdown(tmp_path / "figures")
    line = next(x for x in md.splitlines() if "voxel_gap_static_minus_mobile_pct" in x)
    gap = targets.loc["static_vs_mobile.voxel_gap_static_minus_mobile_pct"]
    assert f"{gap['mean']:.2f} [{gap['ci_low']:.2f}, {gap['ci_high']:.2f}]" in line
    assert line.endswith(f"| 2 | > 0 | {gap['status']} |")
    assert "| 03_mobile_scan | mesh RMS on the plain walls" in md
    assert "| 0 | <= 9.7 | absent |" in md
    with pytest.raises(ConfigError, match="reproduce --seeds 10"):
        ss.headline_markdown(tmp_path / "nothing")


def test_a_headline_run_over_seeds_is_the_notebooks_own_run_under_the_targets_names(tmp_path,
                                                                                   room_step):
    """Seed 0 of the room scan's headline study (``labkit run room-scan`` without and with
    the sector ICP) gives the numbers notebook 02 measures on its own pan, under the names of
    the experiment's targets (``yaw_icp.`` for the ICP variant); QUICK leaves headline runs
    out unless asked for."""
    config, default_out, default = room_step  # the notebook's default call, over 2 seeds
    assert list(default.studies) == ["room_step"] and not (default_out / "room").exists()
    res = ss.run_studies("02_room_scan", config, [0], quick=True, out_dir=tmp_path / "b",
                         studies=["room"], scheduler="serial", progress=False)
    rig = se.open_devices("sim", "room", config)
    with rig:
        own = se.run_scan(rig, "room", config)
    mine = se.room_metrics(own, rig.scene, config)
    per_seed = res.per_seed().set_index("metric")["value"]
    for metric in ("wall_rms_mm", "voxel_gap_pct", "completeness_pct", "mesh_accuracy_mm"):
        assert per_seed[metric] == pytest.approx(mine[metric], rel=1e-9)
    assert "yaw_icp.wall_rms_mm" in per_seed and per_seed["yaw_icp.wall_rms_mm"] > 0
    targets = res.targets()
    assert set(targets["status"]) == {"absent"}  # one seed: no interval, nothing claimed


def test_reproduce_gives_seeds_to_the_notebooks_with_studies_over_seeds():
    from labkit.runner.reproduce import NOTEBOOK_DIR, notebook_parameter_names, reproduce

    with_seeds = {p.stem for p in sorted(NOTEBOOK_DIR.glob("*.ipynb"))
                  if "SEEDS" in notebook_parameter_names(p)}
    assert with_seeds == set(ss.STUDIES)  # the notebooks of STUDIES, and only those
    with pytest.raises(ConfigError, match="--seeds 0"):
        reproduce(seeds=0, only=["nothing"])


def test_headline_cli_writes_the_table_between_the_readme_markers(tmp_path, capsys):
    from labkit.cli import HEADLINE_MARKERS, main

    figures = tmp_path / "figures" / "02_room_scan"
    figures.mkdir(parents=True)
    pd = pytest.importorskip("pandas")
    pd.DataFrame({"what": ["mesh wall RMS (mm)"], "mean": [8.0], "ci_low": [7.5],
                  "ci_high": [8.6], "n": [10], "limit": [9.7], "status": ["met"],
                  "source": ["Study A"]}, index=pd.Index(["wall_rms_mm <= 9.7"], name="target")
                 ).to_csv(figures / "targets_over_seeds.csv")
    pd.DataFrame({"metric": ["completeness_pct"], "mean": [12.7], "std": [1.0], "n": [10],
                  "ci_low": [10.4], "ci_high": [15.2]}).to_csv(
        figures / "headline_over_seeds.csv", index=False)
    readme = tmp_path / "README.md"
    begin, end = HEADLINE_MARKERS
    readme.write_text(f"intro\n{begin}\nold table\n{end}\noutro\n")
    assert main(["headline", str(tmp_path / "figures"), "--readme", str(readme)]) == 0
    text = readme.read_text()
    assert "old table" not in text and text.startswith("intro\n") and text.endswith("outro\n")
    assert ("| 02_room_scan | mesh wall RMS (mm) (`wall_rms_mm`) | 8.00 [7.50, 8.60] | 10 | <= 9.7 "
            "| met |") in text
    assert "| 02_room_scan | `completeness_pct` | 12.70 [10.40, 15.20] | 10 |  |  |" in text
    readme.write_text("no markers\n")
    assert main(["headline", str(tmp_path / "figures"), "--readme", str(readme)]) == 2
    assert "markers" in capsys.readouterr().err


def test_a_failed_cell_stops_the_notebook_with_its_name_after_the_others_ran(tmp_path,
                                                                             monkeypatch,
                                                                             room_step):
    import shutil

    from labkit.errors import LabkitError
    from labkit.runner import sweep

    # the notebook's default cells, run once by the fixture: three are read back, and the
    # fourth (60 deg, seed 1) is taken away so that it runs again, and fails
    _, default_out, _ = room_step
    shutil.copytree(default_out, tmp_path, dirs_exist_ok=True)
    again = [p for p in tmp_path.rglob("seed-1") if "60" in str(p.relative_to(tmp_path))]
    assert len(again) == 1
    shutil.rmtree(again[0])

    real = sweep.run_cell

    def flaky(spec):
        if spec["seed"] == 1 and "60" in spec["folder"]:
            return {"status": "failed", "metrics": {}, "error": "RuntimeError: sensor unplugged"}
        return real(spec)

    monkeypatch.setattr(sweep.running, "run_cell", flaky)
    config = load_config("room-scan", quick=True, seed=0)
    kw = dict(quick=True, out_dir=tmp_path, studies=["room_step"], scheduler="serial",
              progress=False)
    with pytest.raises(LabkitError, match=r"1 of 4 cells failed(.|\n)*60 deg \(6 views\) / "
                                          r"seed-1: RuntimeError: sensor unplugged"):
        ss.run_studies("02_room_scan", config, 2, **kw)
    res = ss.run_studies("02_room_scan", config, 2, strict=False, **kw)  # the rest read back
    assert res.failures() == ["room_step / 60 deg (6 views) / seed-1: RuntimeError: sensor "
                              "unplugged"]
    assert sum(s.count("skipped") for s in res.sweeps.values()) == 3
    assert res.table("room_step").loc["60 deg (6 views)", "n"] == 1  # the table says so
