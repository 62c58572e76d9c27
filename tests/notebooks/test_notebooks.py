"""Every notebook runs under papermill in QUICK mode, and is committed clean."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from labkit import reproduce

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
    params = [c for c in nb["cells"] if "parameters" in c.get("metadata", {}).get("tags", [])]
    assert len(params) == 1, f"{path.name}: needs exactly one cell tagged 'parameters'"
    src = "".join(params[0]["source"])
    for name in ("QUICK", "OUT_DIR", "SEED"):
        assert f"{name} =" in src, f"{path.name}: the parameters cell must define {name}"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_executes_quick(path: Path, tmp_path: Path):
    res = reproduce.execute(path, tmp_path / path.name, tmp_path / "figures", quick=True, seed=0)
    if res.status == "skipped":
        if IN_CI:
            pytest.fail(f"{path.name} skipped under CI: {res.message}")
        pytest.skip(res.message)
    if res.status != "ok":
        # the executed copy holds the failing cell's traceback; show it
        nb = json.loads((tmp_path / path.name).read_text())
        tb = [
            "\n".join(o.get("traceback", []))
            for c in nb["cells"]
            if c["cell_type"] == "code"
            for o in c.get("outputs", [])
            if o.get("output_type") == "error"
        ]
        pytest.fail(f"{path.name}: {res.message}\n" + "\n".join(tb))
    assert res.figures >= 1, f"{path.name} wrote no PNG figure into OUT_DIR"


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
