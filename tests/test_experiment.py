"""Typed configuration, notebook parameters and run folders owned by the run (issue 15)."""

import hashlib
import importlib.util
import json
import os

import pytest

from labkit import cli, config
from labkit.atomic import atomic_write_bytes, atomic_write_text
from labkit.errors import ConfigError
from labkit.runner import experiment, registry

DEMO_TOML = """
stops = 6
step_deg = 20.0
mesh = true
name = "figurine"
crop = [0.26, 0.26]
extra = false     # the fake experiment writes extra.txt when true

[limits]
stops = { ge = 1 }
step_deg = { gt = 0, le = 360 }
crop = [0.01, 1]
"""

#: the long table the runner writes: CSV, and Parquet where pyarrow imports (it does in the
#: pinned environment)
TABLES = ("results.csv",) + (
    ("results.parquet",) if importlib.util.find_spec("pyarrow") is not None else ()
)


@pytest.fixture
def demo(tmp_path, monkeypatch):
    """A tiny fake experiment ``demo`` with its own TOML; returns the list of calls."""
    config_dir = tmp_path / "experiments"
    config_dir.mkdir()
    (config_dir / "demo.toml").write_text(DEMO_TOML)
    monkeypatch.setattr(config, "CONFIG_DIR", config_dir)
    calls = []

    def run(config, out_dir):
        calls.append(config)
        if config["name"] == "boom":
            raise RuntimeError("the servo cable came loose")
        # as labkit's experiments write: through labkit.atomic, which the run folder journals
        atomic_write_bytes(out_dir / "cloud.ply", b"ply\n" + bytes(range(256)))
        if config["extra"]:
            atomic_write_text(out_dir / "extra.txt", "only the first run writes me\n")
        return {"points": 256}

    monkeypatch.setitem(
        registry.EXPERIMENTS, "demo", registry.Experiment("demo", "a test's fake", lambda: run)
    )
    return calls


# ------------------------------------------------------------------------------------------
# typed configuration
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("key", "text", "spelling"),
    [
        ("mesh", "False", "true/false"),
        ("mesh", "yes", "true/false"),
        ("stops", '"3"', "write 3 without quotes"),
        ("stops", "2.5", "an integer like 3"),
        ("stops", "three", "an integer like 3"),
        ("step_deg", '"0.5"', "a number like 0.5"),
        ("name", "3", 'a quoted string like "text"'),
        ("crop", "0.3", "a list like [1, 2]"),
    ],
)
def test_a_set_value_of_the_wrong_type_is_refused_with_the_toml_spelling(
    demo, key, text, spelling
):
    with pytest.raises(ConfigError, match=f"--set {key}=") as info:
        config.load_config("demo", {key: config.parse_value(text)})
    assert spelling in str(info.value)


def test_right_types_pass_and_an_int_is_fine_for_a_float(demo):
    cfg = config.load_config("demo", {"step_deg": 30, "mesh": False, "crop": [0.1, 0.2]})
    assert cfg["step_deg"] == 30.0 and isinstance(cfg["step_deg"], float)
    assert cfg["mesh"] is False and cfg["crop"] == [0.1, 0.2]


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("stops", 0, "stops=0 is out of range: stops must be >= 1"),
        ("step_deg", 0.0, "step_deg=0.0 is out of range: step_deg must be > 0 and <= 360"),
        ("step_deg", 361, "must be > 0 and <= 360"),
        ("crop", [0.5, 2.0], r"crop=\[0.5, 2.0\] is out of range: crop must be >= 0.01 and <= 1"),
    ],
)
def test_out_of_range_values_are_refused_naming_key_value_and_range(demo, key, value, message):
    with pytest.raises(ConfigError, match=message):
        config.load_config("demo", {key: value})


def test_a_bad_limits_table_is_named(tmp_path):
    (tmp_path / "bad.toml").write_text("stops = 6\n[limits]\nstops = 1\n")
    with pytest.raises(ConfigError, match=r"\[limits\] stops = 1: give \[min, max\]"):
        config.load_config("bad", config_dir=tmp_path)
    (tmp_path / "bad.toml").write_text("stops = 6\n[limits]\nstpos = [1, 2]\n")
    with pytest.raises(ConfigError, match="names 'stpos'"):
        config.load_config("bad", config_dir=tmp_path)


@pytest.mark.parametrize("name", sorted(experiment.EXPERIMENTS) + ["train-depth"])
def test_shipped_configs_are_in_their_own_limits(name):
    for quick in (False, True):
        config.load_config(name, quick=quick)


def test_stops_zero_is_refused_before_any_work(tmp_path, capsys, monkeypatch):
    called = []
    fake = registry.Experiment("figure-scan", "", lambda: lambda c, o, **kw: called.append(1), True)
    monkeypatch.setitem(registry.EXPERIMENTS, "figure-scan", fake)
    out = tmp_path / "run"
    assert cli.main(["run", "figure-scan", "--set", "stops=0", "--out", str(out)]) == 2
    assert "stops=0 is out of range: stops must be >= 1" in capsys.readouterr().err
    assert not called and not out.exists()
    assert cli.main(["run", "figure-scan", "--set", "mesh=False", "--out", str(out)]) == 2
    assert "true/false" in capsys.readouterr().err


# ------------------------------------------------------------------------------------------
# notebook parameters
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("given", "expected"),
    [(True, True), (False, False), ("false", False), ("False", False), ("TRUE", True)],
)
def test_notebook_quick_accepts_bools_and_exactly_true_false_strings(given, expected):
    quick, out, seed = experiment.notebook_parameters(given, "out", 3)
    assert quick is expected and out == "out" and seed == 3


@pytest.mark.parametrize("bad", ["yes", "0", "1", 1, 0, None, "no"])
def test_notebook_quick_refuses_anything_else(bad):
    with pytest.raises(ConfigError, match="QUICK=.*-p QUICK false"):
        experiment.notebook_parameters(bad, "out", 0)


def test_notebook_seed_out_dir_and_others_are_checked(tmp_path):
    with pytest.raises(ConfigError, match="SEED='3'.*integer"):
        experiment.notebook_parameters(False, "out", "3")
    with pytest.raises(ConfigError, match="SEED=True"):
        experiment.notebook_parameters(False, "out", True)
    with pytest.raises(ConfigError, match="SEED=-1: give a non-negative integer"):
        experiment.notebook_parameters(False, "out", -1)
    with pytest.raises(ConfigError, match="OUT_DIR=''"):
        experiment.notebook_parameters(False, "", 0)
    assert experiment.notebook_parameters(False, tmp_path, 0)[1] == str(tmp_path)
    got = experiment.notebook_parameters("false", "o", 1, DEVICE="sim", PORT=None, SERIAL=123)
    assert got == (False, "o", 1, "sim", None, "123")
    with pytest.raises(ConfigError, match="DEVICE=1.5"):
        experiment.notebook_parameters(False, "o", 1, DEVICE=1.5)


# ------------------------------------------------------------------------------------------
# run folders
# ------------------------------------------------------------------------------------------


def test_a_run_writes_run_json_with_its_record_and_checksums(demo, tmp_path):
    out = tmp_path / "run"
    experiment.run_experiment("demo", out, seed=4, overrides={"stops": 3})
    record = json.loads((out / "run.json").read_text())
    assert record["experiment"] == "demo" and record["status"] == "ok"
    assert record["error"] is None and record["seed"] == 4
    assert record["overrides"] == {"stops": 3}
    assert record["config"]["stops"] == 3 and record["config"]["seed"] == 4
    assert record["labkit_version"]
    assert set(record["git"]) == {"commit", "dirty"}
    assert {"numpy", "open3d", "torch", "opencv"} <= set(record["packages"])
    assert record["packages"]["numpy"]
    assert record["started"].endswith("+00:00") and record["finished"] >= record["started"]
    listed = {o["path"]: o for o in record["outputs"]}
    # results.csv: the metrics as a long table, written by the runner for every experiment
    assert set(listed) == {"cloud.ply", "metrics.json", *TABLES}
    for rel, entry in listed.items():
        data = (out / rel).read_bytes()
        assert entry["sha256"] == hashlib.sha256(data).hexdigest()
        assert entry["bytes"] == len(data)
    assert not [p for p in os.listdir(out) if p.endswith(".tmp")]


def test_a_rerun_is_refused_and_overwrite_removes_the_previous_outputs_only(demo, tmp_path):
    out = tmp_path / "run"
    experiment.run_experiment("demo", out, overrides={"extra": True})
    (out / "notes.txt").write_text("mine, not the run's\n")
    with pytest.raises(ConfigError, match="already holds a run.*--overwrite"):
        experiment.run_experiment("demo", out)
    assert len(demo) == 1  # refused before the experiment ran
    assert (out / "extra.txt").is_file()
    experiment.run_experiment("demo", out, overwrite=True)
    assert not (out / "extra.txt").exists()  # stale output of the first run: gone
    assert (out / "notes.txt").is_file()  # not listed: left alone
    record = json.loads((out / "run.json").read_text())
    assert {o["path"] for o in record["outputs"]} == {"cloud.ply", "metrics.json", *TABLES}


def test_a_folder_with_only_metrics_json_counts_as_used(demo, tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "metrics.json").write_text("{}\n")
    assert cli.main(["run", "demo", "--out", str(out)]) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert cli.main(["run", "demo", "--out", str(out), "--overwrite"]) == 0
    assert json.loads((out / "metrics.json").read_text())["points"] == 256


def test_out_that_is_a_file_is_refused_before_the_experiment_runs(demo, tmp_path, capsys):
    target = tmp_path / "a_file"
    target.write_text("x")
    assert cli.main(["run", "demo", "--out", str(target)]) == 2
    err = capsys.readouterr().err
    assert f"--out {target}: is a file" in err and "give a folder" in err
    assert not demo


def test_out_that_cannot_be_created_or_written_is_refused(demo, tmp_path):
    blocker = tmp_path / "blocker"
    blocker.write_text("x")
    with pytest.raises(ConfigError, match="cannot be created"):
        experiment.run_experiment("demo", blocker / "sub")
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        if os.access(locked, os.W_OK):  # root writes anywhere
            pytest.skip("running as root: a read-only folder is still writable")
        with pytest.raises(ConfigError, match="not writable"):
            experiment.run_experiment("demo", locked)
    finally:
        locked.chmod(0o700)
    assert not demo


def test_a_failing_experiment_leaves_status_failed_with_the_message(demo, tmp_path):
    out = tmp_path / "run"
    with pytest.raises(RuntimeError, match="cable"):
        experiment.run_experiment("demo", out, overrides={"name": "boom"})
    record = json.loads((out / "run.json").read_text())
    assert record["status"] == "failed"
    assert record["error"] == "RuntimeError: the servo cable came loose"
    assert record["finished"]
    assert not (out / "metrics.json").exists()


def test_metrics_json_is_replaced_atomically(tmp_path, monkeypatch):
    good = experiment.write_metrics(tmp_path, {"points": 12})
    before = good.read_bytes()

    def full_disk(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(experiment.os, "fsync", full_disk)
    with pytest.raises(ConfigError, match="could not write .*metrics.json.*No space left"):
        experiment.write_metrics(tmp_path, {"points": 13})
    assert good.read_bytes() == before
    assert json.loads(good.read_text()) == {"points": 12}
    assert sorted(os.listdir(tmp_path)) == ["metrics.json"]  # no temporary file left


def test_overwrite_of_a_killed_run_removes_what_it_wrote_and_nothing_else(demo, tmp_path):
    """A run killed mid-way leaves run.json at "running" and its journal of outputs;
    --overwrite removes exactly the files it wrote and the temporary file it left under its
    pid, never a file that someone else put there (before, during or after the run)."""
    import os

    from labkit import atomic

    out = tmp_path / "run"
    out.mkdir()
    (out / "notes.txt").write_text("there before the run\n")
    folder = experiment.RunFolder(out, "demo", {}, overwrite=False).prepare()
    atomic.atomic_write_text(out / "done.csv", "a,b\n1,2\n")  # a whole output, journaled
    import subprocess
    import sys

    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()  # a pid that has exited: the run's, once it "died"
    (out / f".half.{gone.pid}.tmp.png").write_bytes(b"\x89PNG trunc")  # killed mid-write
    (out / "MY_NOTES.txt").write_text("the user's, written while the run went\n")
    (out / "mysub").mkdir()
    (out / "mysub" / "keep.txt").write_text("the user's too\n")
    atomic.set_journal(None)  # kill -9: finish() never ran
    assert folder.record["status"] == "running"
    record = json.loads((out / "run.json").read_text())
    assert record["pid"] == os.getpid() and record["host"]
    with pytest.raises(ConfigError, match=f"still running as pid {os.getpid()}"):
        experiment.run_experiment("demo", out)
    record["pid"] = gone.pid
    (out / "run.json").write_text(json.dumps(record))
    with pytest.raises(ConfigError, match=r"died after writing done\.csv \(1 files\).*--resume"):
        experiment.run_experiment("demo", out)
    experiment.run_experiment("demo", out, overwrite=True)
    assert not (out / "done.csv").exists() and not list(out.glob(".half.*"))
    for kept in ("notes.txt", "MY_NOTES.txt", "mysub/keep.txt"):
        assert (out / kept).is_file(), kept
    record = json.loads((out / "run.json").read_text())
    assert {o["path"] for o in record["outputs"]} == {"cloud.ply", "metrics.json", *TABLES}
    assert not (out / ".labkit-journal").exists()


def test_a_file_written_beside_a_running_run_is_not_claimed(demo, tmp_path, monkeypatch):
    out = tmp_path / "run"
    real = experiment.resolve("demo")

    def run_and_a_user_file(config, out_dir):
        (out_dir / "user.txt").write_text("mine\n")  # another process's file, during the run
        return real(config, out_dir)

    monkeypatch.setitem(
        registry.EXPERIMENTS, "demo", registry.Experiment("demo", "", lambda: run_and_a_user_file)
    )
    experiment.run_experiment("demo", out)
    record = json.loads((out / "run.json").read_text())
    assert "user.txt" not in {o["path"] for o in record["outputs"]}
    assert record["foreign"] == ["user.txt"]
    experiment.run_experiment("demo", out, overwrite=True)
    assert (out / "user.txt").is_file()


def test_a_folder_with_only_a_failed_runs_record_is_reused_with_a_note(demo, tmp_path):
    out = tmp_path / "run"
    with pytest.raises(RuntimeError, match="servo cable"):
        experiment.run_experiment("demo", out, overrides={"name": "boom"})
    assert json.loads((out / "run.json").read_text())["status"] == "failed"
    experiment.run_experiment("demo", out)  # the fix: the same command, no --overwrite
    record = json.loads((out / "run.json").read_text())
    assert record["status"] == "ok" and record["replaced_failed_run"]


def test_papermill_quick_false_string_becomes_a_real_false(tmp_path):
    """``papermill -p QUICK false`` injects the string "false"; the notebooks' first call
    turns it into False (before: a non-empty string, so QUICK ran silently)."""
    import nbformat
    import papermill as pm

    from labkit.runner import reproduce

    nb = nbformat.v4.new_notebook()
    params = nbformat.v4.new_code_cell('QUICK = True\nOUT_DIR = "."\nSEED = 0')
    params.metadata["tags"] = ["parameters"]
    body = (
        "from labkit.runner.experiment import notebook_parameters; "
        "QUICK, OUT_DIR, SEED = notebook_parameters(QUICK, OUT_DIR, SEED)\n"
        "import json, pathlib\n"
        "pathlib.Path(OUT_DIR, 'p.json').write_text(json.dumps([QUICK, SEED]))"
    )
    nb.cells = [params, nbformat.v4.new_code_cell(body)]
    nbformat.write(nb, tmp_path / "in.ipynb")
    pm.execute_notebook(
        str(tmp_path / "in.ipynb"),
        str(tmp_path / "out.ipynb"),
        parameters={"QUICK": "false", "OUT_DIR": str(tmp_path), "SEED": 5},
        kernel_name=reproduce.kernel_name(),
        language="python",
        progress_bar=False,
    )
    assert json.loads((tmp_path / "p.json").read_text()) == [False, 5]
    with pytest.raises(pm.PapermillExecutionError, match="QUICK='yes'"):
        pm.execute_notebook(
            str(tmp_path / "in.ipynb"),
            str(tmp_path / "out2.ipynb"),
            parameters={"QUICK": "yes", "OUT_DIR": str(tmp_path), "SEED": 5},
            kernel_name=reproduce.kernel_name(),
            language="python",
            progress_bar=False,
        )


def test_a_negative_seed_is_refused_with_the_spelling_to_use():
    """numpy's generators raise deep inside the first draw ("expected non-negative
    integer"); the config says which seed and what to give instead."""
    with pytest.raises(ConfigError, match=r"calibration: seed=-1: give a non-negative"):
        config.load_config("calibration", seed=-1)
    with pytest.raises(ConfigError, match=r"room-scan: seed=-2: give a non-negative"):
        config.load_config("room-scan", quick=True, seed=-2)
