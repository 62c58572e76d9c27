import json
import os

import nbformat
import pytest

from labkit import cli, config
from labkit.errors import ConfigError
from labkit.runner import experiment, reproduce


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
    cfg = config.load_config("demo", {"radius_m": 0.4}, quick=True, config_dir=tmp_path)
    assert cfg == {"stops": 3, "radius_m": 0.4, "quick": True, "seed": 0}
    with pytest.raises(ConfigError, match="no key 'radius'.*radius_m"):
        config.load_config("demo", {"radius": 1}, config_dir=tmp_path)
    assert config.parse_value("[10, 20]") == [10, 20]
    assert config.parse_value("true") is True
    assert config.parse_value("sim") == "sim"


def test_a_config_seed_is_honoured(tmp_path):
    """A TOML ``seed`` (train-depth has one) and ``--set seed=`` reach the config; an explicit
    ``seed`` argument wins, and one that contradicts ``--set seed=`` is refused."""
    (tmp_path / "demo.toml").write_text("seed = 3\nsteps = 2\n")
    assert config.load_config("demo", config_dir=tmp_path)["seed"] == 3
    assert config.load_config("demo", {"seed": 5}, config_dir=tmp_path)["seed"] == 5
    assert config.load_config("demo", seed=7, config_dir=tmp_path)["seed"] == 7
    assert config.load_config("demo", {"seed": 7}, seed=7, config_dir=tmp_path)["seed"] == 7
    with pytest.raises(ConfigError, match="seed=7 and --set seed=5 disagree"):
        config.load_config("demo", {"seed": 5}, seed=7, config_dir=tmp_path)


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


def _rendezvous(me: str, other: str) -> str:
    """A notebook body that leaves ``me``.flag in OUT_DIR's parent and waits (at most 120 s)
    for ``other``.flag: it completes only when the other notebook runs at the same time."""
    return (
        "import pathlib, time\n"
        "root = pathlib.Path(OUT_DIR).parent\n"
        f"(root / '{me}.flag').write_text('here')\n"
        "t0 = time.monotonic()\n"
        f"while not (root / '{other}.flag').exists():\n"
        "    assert time.monotonic() - t0 < 120, 'the other notebook never started'\n"
        "    time.sleep(0.05)\n"
        "pathlib.Path(OUT_DIR).mkdir(parents=True, exist_ok=True)\n"
        f"(pathlib.Path(OUT_DIR) / 'done.json').write_text('\"{me}\"')\n"
    )


def test_notebooks_run_two_at_a_time_and_report_in_their_order(tmp_path):
    a = _notebook(tmp_path / "10_a.ipynb", _rendezvous("a", "b"))
    b = _notebook(tmp_path / "20_b.ipynb", _rendezvous("b", "a"))
    reports = tmp_path / "reports"
    done = reproduce._execute_all([a, b], reports, quick=True, seed=0, jobs=2)
    assert [r.name for r in done] == ["10_a", "20_b"]
    assert [r.status for r in done] == ["ok", "ok"], [r.message for r in done]
    for name, me in (("10_a", "a"), ("20_b", "b")):
        assert json.loads((reports / "figures" / name / "done.json").read_text()) == me
        assert (reports / "notebooks" / f"{name}.ipynb").is_file()


def test_the_longest_notebook_of_the_previous_run_starts_first(tmp_path, monkeypatch):
    paths = [tmp_path / f"{n}.ipynb" for n in ("00_x", "01_y", "02_z", "03_new")]
    assert reproduce.longest_first(paths, tmp_path) == paths  # no previous run
    (tmp_path / "summary.json").write_text(
        json.dumps([{"name": "00_x", "seconds": 5.0}, {"name": "01_y", "seconds": 90.0},
                    {"name": "02_z", "seconds": 30.0}])
    )
    names = [p.stem for p in reproduce.longest_first(paths, tmp_path)]
    assert names == ["03_new", "01_y", "02_z", "00_x"]  # one it has not timed goes first
    (tmp_path / "summary.json").write_text("{torn")
    assert reproduce.longest_first(paths, tmp_path) == paths
    names = ("00_rgbd_basics", "03_mobile_scan", "04_depth_study")
    shipped = [tmp_path / f"{n}.ipynb" for n in names]
    first = reproduce.longest_first(shipped, tmp_path / "fresh-clone")  # no summary.json yet
    assert [p.stem for p in first] == ["04_depth_study", "03_mobile_scan", "00_rgbd_basics"]
    monkeypatch.setenv("LABKIT_NOTEBOOK_JOBS", "1")
    assert reproduce.resolve_jobs() == 1
    assert reproduce.resolve_jobs(3) == 3
    monkeypatch.setenv("LABKIT_NOTEBOOK_JOBS", "two")
    with pytest.raises(ConfigError, match="LABKIT_NOTEBOOK_JOBS='two'"):
        reproduce.resolve_jobs()
    monkeypatch.delenv("LABKIT_NOTEBOOK_JOBS")
    assert 1 <= reproduce.resolve_jobs() <= reproduce.MAX_JOBS
    with pytest.raises(ConfigError, match="jobs=0"):
        reproduce.resolve_jobs(0)


def test_a_run_started_inside_jupyterlab_gives_its_kernels_no_session(tmp_path, monkeypatch):
    # `labkit reproduce` from a JupyterLab terminal: the kernels must not count as
    # interactive (no trame views, no progress bars in the executed notebooks)
    monkeypatch.setenv("JPY_SESSION_NAME", "/home/me/notebooks/02_room_scan.ipynb")
    nb = _notebook(
        tmp_path / "93_session.ipynb",
        "import json, os, pathlib\n"
        "from labkit import plots, progress\n"
        "pathlib.Path(OUT_DIR).mkdir(parents=True, exist_ok=True)\n"
        "seen = [os.environ.get('JPY_SESSION_NAME'), plots.interactive_3d(),\n"
        "        progress.progress_enabled()]\n"
        "pathlib.Path(OUT_DIR, 'seen.json').write_text(json.dumps(seen))",
    )
    monkeypatch.delenv("LABKIT_INTERACTIVE", raising=False)
    monkeypatch.delenv("LABKIT_PROGRESS", raising=False)
    res = reproduce.execute(nb, tmp_path / "out.ipynb", tmp_path / "fig", quick=True)
    assert res.status == "ok", res.message
    assert json.loads((tmp_path / "fig" / "seen.json").read_text()) == [None, False, False]
    assert os.environ["JPY_SESSION_NAME"].endswith("02_room_scan.ipynb")  # restored here


def test_every_command_s_help_renders(capsys):
    """argparse formats help strings with %: a bare "95 % intervals" crashed `--help`."""
    parser = cli.build_parser()
    commands = next(a for a in parser._actions if a.choices and "run" in a.choices).choices
    for argv in [[], *([name] for name in commands)]:
        with pytest.raises(SystemExit) as exit_:
            cli.main([*argv, "--help"])
        assert exit_.value.code == 0, argv
        assert "usage:" in capsys.readouterr().out, argv


def test_reproduce_only_with_no_matching_notebook_is_refused_before_any_work(tmp_path):
    """`--only nosuch` ran 0 of 0 notebooks, exit 0, and replaced the report with an empty
    one; now it names the notebooks there are, and writes nothing."""
    with pytest.raises(ConfigError, match=r"--only nosuch: no notebook's name contains "
                                          r"'nosuch'; notebooks: 00_calibration, "):
        reproduce.reproduce(quick=True, only=["03_mobile", "nosuch"], reports=tmp_path)
    assert not any(tmp_path.iterdir())


def test_top_level_help_is_plain_text():
    from labkit.cli import build_parser

    text = build_parser().format_help()
    assert "``" not in text and "\n--------" not in text
    assert "reconstruct SOURCE" in text and "Commands:" in text


def test_reproduce_summary_counts_skipped_notebooks_apart(monkeypatch, capsys):
    import argparse

    from labkit import cli
    from labkit.runner.reproduce import NotebookResult

    results = [NotebookResult("01_figure_scan", "ok", 1.0, 3, ""),
               NotebookResult("05_real_sequence", "skipped", 0.5, 0, "dataset 'shelf_bin' ...")]
    monkeypatch.setattr(cli, "reproduce", lambda **kw: results)
    args = argparse.Namespace(quick=True, only=None, seed=0, seeds=None, jobs=1)
    assert cli._cmd_reproduce(args) == 0
    out = capsys.readouterr().out
    assert "1 of 2 notebooks ran, 0 failed, 1 skipped" in out and "05_real_sequence" in out


def test_notebook_kernels_get_transport_encryption_where_supported():
    """ipykernel >= 7.3 warns on every kernel start over plain TCP; papermill's kernel manager
    provisions CurveZMQ keys (the labkit kernelspec declares curve support)."""
    from labkit.runner.reproduce import _kernel_manager_options

    manager = _kernel_manager_options()["kernel_manager_class"]
    if "transport_encryption" not in manager.class_trait_names():
        pytest.skip("this jupyter_client has no transport encryption")
    assert manager().transport_encryption == "auto"


def test_a_finished_kernel_is_shut_down_without_an_interrupt():
    """jupyter_client sends SIGINT before every shutdown request; a kernel busy with a message
    then prints "KeyboardInterrupt caught in kernel." into a run that went well. labkit's
    manager shuts a real kernel down with no SIGINT, and the kernel still stops."""
    import asyncio
    import signal

    from labkit.runner.reproduce import _kernel_manager_options

    async def run() -> tuple[list[int], bool]:
        km = _kernel_manager_options()["kernel_manager_class"](kernel_name="python3")
        sent: list[int] = []
        send = km._async_signal_kernel

        async def record(signum):
            sent.append(signum)
            await send(signum)

        km._async_signal_kernel = record
        await km.start_kernel()
        kc = km.client()
        kc.start_channels()
        try:
            await kc.wait_for_ready(timeout=120)
            await km.interrupt_kernel()  # an interrupt asked for still reaches the kernel
            kc.stop_channels()
            await km.shutdown_kernel()
        finally:
            kc.stop_channels()
            if await km.is_alive():
                await km.shutdown_kernel(now=True)
        return sent, await km.is_alive()

    sent, alive = asyncio.run(run())
    assert sent == [signal.SIGINT] and not alive


def test_the_dash_comm_notice_is_dropped_and_other_papermill_records_pass():
    import logging

    from labkit.runner.reproduce import quiet_frontend_notices

    quiet_frontend_notices()
    quiet_frontend_notices()  # once is enough: no second filter
    log = logging.getLogger("papermill")
    assert sum(type(f).__name__ == "_FrontendNotices" for f in log.filters) == 1

    def record(msg):
        return logging.LogRecord("papermill", logging.WARNING, __file__, 1, msg, None, None)

    assert not log.filter(record("No handler found for comm target 'dash'"))
    assert log.filter(record("No handler found for comm target 'jupyter.widget'"))
    assert log.filter(record("Executing Cell 1"))
