import json

import nbformat
import pytest

from labkit import cli, experiment, reproduce
from labkit.errors import ConfigError


def _notebook(path, body):
    nb = nbformat.v4.new_notebook()
    params = nbformat.v4.new_code_cell('QUICK = False\nOUT_DIR = "."\nSEED = 0')
    params.metadata["tags"] = ["parameters"]
    nb.cells = [params, nbformat.v4.new_code_cell(body)]
    nbformat.write(nb, path)
    return path


def test_reproduce_reports_a_missing_dataset_as_skipped(tmp_path):
    nb = _notebook(
        tmp_path / "90_missing.ipynb",
        "from labkit.errors import DatasetNotFoundError\n"
        "raise DatasetNotFoundError('dataset x: put it in <root>/x')",
    )
    res = reproduce.execute(nb, tmp_path / "out.ipynb", tmp_path / "fig", quick=True)
    assert res.status == "skipped"
    assert "put it in <root>/x" in res.message
    assert "skipped" in res.summary()


def test_reproduce_reports_other_errors_as_failed(tmp_path):
    nb = _notebook(tmp_path / "91_fail.ipynb", "assert QUICK is False, 'QUICK was injected'")
    res = reproduce.execute(nb, tmp_path / "out.ipynb", tmp_path / "fig", quick=True)
    assert res.status == "failed"
    assert "QUICK was injected" in res.message


def test_parameters_are_injected(tmp_path):
    nb = _notebook(
        tmp_path / "92_params.ipynb",
        "import pathlib, json\n"
        "pathlib.Path(OUT_DIR).mkdir(parents=True, exist_ok=True)\n"
        "pathlib.Path(OUT_DIR, 'p.json').write_text(json.dumps([QUICK, SEED]))",
    )
    res = reproduce.execute(nb, tmp_path / "out.ipynb", tmp_path / "fig", quick=True, seed=7)
    assert res.status == "ok", res.message
    assert json.loads((tmp_path / "fig" / "p.json").read_text()) == [True, 7]


def test_config_overrides_and_quick_section(tmp_path):
    (tmp_path / "demo.toml").write_text("stops = 6\nradius_m = 0.375\n[quick]\nstops = 3\n")
    cfg = experiment.load_config("demo", {"radius_m": 0.4}, quick=True, config_dir=tmp_path)
    assert cfg == {"stops": 3, "radius_m": 0.4, "quick": True, "seed": 0}
    with pytest.raises(ConfigError, match="no key 'radius'.*radius_m"):
        experiment.load_config("demo", {"radius": 1}, config_dir=tmp_path)
    assert experiment.parse_value("[10, 20]") == [10, 20]
    assert experiment.parse_value("true") is True
    assert experiment.parse_value("sim") == "sim"


def test_a_config_seed_is_honoured(tmp_path):
    """A TOML ``seed`` (train-depth has one) and ``--set seed=`` reach the config; an explicit
    ``seed`` argument wins, and one that contradicts ``--set seed=`` is refused."""
    (tmp_path / "demo.toml").write_text("seed = 3\nsteps = 2\n")
    assert experiment.load_config("demo", config_dir=tmp_path)["seed"] == 3
    assert experiment.load_config("demo", {"seed": 5}, config_dir=tmp_path)["seed"] == 5
    assert experiment.load_config("demo", seed=7, config_dir=tmp_path)["seed"] == 7
    assert experiment.load_config("demo", {"seed": 7}, seed=7, config_dir=tmp_path)["seed"] == 7
    with pytest.raises(ConfigError, match="seed=7 and --set seed=5 disagree"):
        experiment.load_config("demo", {"seed": 5}, seed=7, config_dir=tmp_path)


def test_metrics_json_is_flat_and_finite(tmp_path):
    path = experiment.write_metrics(tmp_path, {"accuracy_mm": 0.8, "points": 12, "name": "x"})
    assert json.loads(path.read_text())["points"] == 12
    with pytest.raises(ConfigError, match="flat"):
        experiment.write_metrics(tmp_path, {"times": {"a": 1.0}})
    with pytest.raises(ConfigError, match="finite"):
        experiment.write_metrics(tmp_path, {"x": float("nan")})


def test_unknown_experiment_is_a_clear_error(capsys):
    assert cli.main(["run", "no-such-thing", "--out", "/tmp/x"]) == 2
    assert "unknown experiment" in capsys.readouterr().err


def test_datasets_command_lists_every_dataset(capsys):
    assert cli.main(["datasets"]) == 0
    out = capsys.readouterr().out
    for name in ("tum_rgbd", "redwood_synthetic", "icl_nuim", "realsense_d435"):
        assert name in out


def test_train_depth_takes_overrides_and_names_bad_ones(capsys):
    """train-depth --set reaches its config; an unknown key or a bad device stops at once."""
    pytest.importorskip("torch")
    assert cli.main(["train-depth", "--quick", "--set", "no_such_key=1"]) == 2
    assert "no key 'no_such_key'" in capsys.readouterr().err
    assert cli.main(["train-depth", "--quick", "--set", "device=tpu"]) == 2
    assert "device='tpu'" in capsys.readouterr().err
    assert cli.main(["train-depth", "--quick", "--set", "device"]) == 2
    assert "expected key=value" in capsys.readouterr().err
