"""labkit.progress: bars where someone watches, nothing in logs."""

from labkit import progress as pg


def test_forced_on_and_off_by_the_environment(monkeypatch):
    monkeypatch.setenv("LABKIT_PROGRESS", "1")
    assert pg.progress_enabled()
    monkeypatch.setenv("LABKIT_PROGRESS", "off")
    assert not pg.progress_enabled()
    assert pg.progress_enabled(True)  # an explicit choice wins


def test_silent_under_ci_and_in_a_pipe(monkeypatch):
    monkeypatch.delenv("LABKIT_PROGRESS", raising=False)
    monkeypatch.setenv("CI", "true")
    assert not pg.progress_enabled()
    monkeypatch.delenv("CI")
    monkeypatch.delenv("JPY_SESSION_NAME", raising=False)
    # pytest captures stderr: not a terminal, and no Jupyter server session
    assert not pg.progress_enabled()


def test_disabled_returns_the_iterable_itself_enabled_yields_the_same_items(capsys):
    items = [1, 2, 3]
    assert pg.progress(items, enabled=False) is items
    bar = pg.progress(items, desc="views", unit="view", enabled=True)
    assert bar is not items and list(bar) == items
    assert "views" in capsys.readouterr().err  # the bar was drawn on stderr


def _double(x):
    return 2 * x


def test_map_jobs_counts_its_jobs_serial_too(monkeypatch, capsys):
    from labkit.parallel import map_jobs

    monkeypatch.setenv("LABKIT_PROGRESS", "1")
    assert map_jobs(_double, [(1,), (2,)], workers=1, desc="scenes", unit="scene") == [2, 4]
    assert "scenes" in capsys.readouterr().err
    monkeypatch.setenv("LABKIT_PROGRESS", "0")
    assert map_jobs(_double, [(3,)], workers=1, desc="scenes") == [6]
    assert capsys.readouterr().err == ""
