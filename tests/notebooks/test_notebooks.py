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
