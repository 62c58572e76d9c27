"""Every notebook runs under papermill in QUICK mode, and is committed clean."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from labkit.runner import reproduce

NOTEBOOKS = reproduce.notebooks()
IN_CI = os.environ.get("CI", "").lower() in ("1", "true", "yes")


def test_there_are_notebooks():
    assert NOTEBOOKS, "no notebooks/NN_*.ipynb found"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_committed_clean_with_parameters_cell(path: Path):
    nb = json.loads(path.read_text())
    code = [c for c in nb["cells"] if c["cell_type"] == "code"]
    dirty = [i for i, c in enumerate(code) if c.get("outputs") or c.get("execution_count")]
    assert not dirty, f"{path.name}: code cells {dirty} have stored outputs; clear them"
    # nbformat 4.5 cells carry an id; without one nbformat warns on every run and will refuse
    ids = [c.get("id") for c in nb["cells"]]
    assert all(ids) and len(set(ids)) == len(ids), f"{path.name}: every cell needs a unique id"
    params = [c for c in nb["cells"] if "parameters" in c.get("metadata", {}).get("tags", [])]
    assert len(params) == 1, f"{path.name}: needs exactly one cell tagged 'parameters'"
    src = "".join(params[0]["source"])
    for name in ("QUICK", "OUT_DIR", "SEED"):
        assert f"{name} =" in src, f"{path.name}: the parameters cell must define {name}"


@pytest.fixture(scope="module")
def quick_runs(request, tmp_path_factory) -> tuple[Path, dict[Path, reproduce.NotebookResult]]:
    """The notebooks this session's tests select, executed in QUICK mode as `labkit reproduce
    --quick --seeds 1` runs them: two at a time on a 2-core machine, one thread each (what a
    notebook computes does not depend on it), each study over one seed (the seed studies'
    intervals, their tables and targets over several seeds are tested in
    tests/test_seed_studies.py; here each notebook only has to execute and show its tables).
    Returns the reports folder and each notebook's result."""
    wanted = [
        item.callspec.params["path"]
        for item in request.session.items
        if getattr(item, "originalname", "") == "test_notebook_executes_quick"
    ]
    reports = tmp_path_factory.mktemp("quick_notebooks")
    results = reproduce._execute_all(
        wanted, reports, quick=True, seed=0, seeds=1, jobs=reproduce.resolve_jobs()
    )
    return reports, dict(zip(wanted, results, strict=True))


@pytest.mark.timeout(3600)  # the first of these runs every selected notebook (the fixture)
@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_executes_quick(path: Path, quick_runs):
    reports, results = quick_runs
    res = results[path]
    if res.status == "skipped":
        if IN_CI:
            pytest.fail(f"{path.name} skipped under CI: {res.message}")
        pytest.skip(res.message)
    if res.status != "ok":
        # the executed copy holds the failing cell's traceback; show it
        nb = json.loads((reports / "notebooks" / path.name).read_text())
        tb = [
            "\n".join(o.get("traceback", []))
            for c in nb["cells"]
            if c["cell_type"] == "code"
            for o in c.get("outputs", [])
            if o.get("output_type") == "error"
        ]
        pytest.fail(f"{path.name}: {res.message}\n" + "\n".join(tb))
    assert res.figures >= 1, f"{path.name} wrote no PNG figure into OUT_DIR"
    # a notebook whose experiment has [targets] checks them, for the report's index
    if path.stem.startswith(("01_", "02_", "03_", "04_")):
        assert (reports / "figures" / path.stem / "targets.csv").is_file(), path.name


def test_a_relative_data_root_keeps_its_meaning_in_the_kernel(tmp_path, monkeypatch):
    """The kernel runs in the notebook's folder; LABKIT_DATA=./rel must still find ./rel."""
    import nbformat

    (tmp_path / "roots" / "mine").mkdir(parents=True)
    (tmp_path / "nbs").mkdir()
    nb = nbformat.v4.new_notebook()
    params = nbformat.v4.new_code_cell('QUICK = True\nOUT_DIR = "out"\nSEED = 0')
    params.metadata["tags"] = ["parameters"]
    nb.cells = [
        params,
        nbformat.v4.new_code_cell(
            "from pathlib import Path\nfrom labkit import datasets\n"
            "root = datasets.data_roots()[0]\n"
            "Path(OUT_DIR).mkdir(parents=True, exist_ok=True)\n"
            "Path(OUT_DIR, 'root.txt').write_text(str(root))\n"
            "assert root.is_dir(), root"
        ),
    ]
    path = tmp_path / "nbs" / "99_env.ipynb"
    nbformat.write(nb, path)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("LABKIT_DATA", os.path.join("roots", "mine"))
    out = tmp_path / "figures"
    res = reproduce.execute(path, tmp_path / "ran.ipynb", out, quick=True)
    assert res.status == "ok", res.message
    assert Path((out / "root.txt").read_text()) == (tmp_path / "roots" / "mine").resolve()
