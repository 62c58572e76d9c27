"""Shared fixtures. Tests that need real data read it from LABKIT_DATA (../shared/data in CI).

Where LABKIT_DATA is unset (a user's machine) those tests skip with a reason; under CI
(CI=true) a missing data root or dataset is a failure, never a silent skip.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")
os.environ.setdefault("LABKIT_OFFLINE", "1")  # tests never download

IN_CI = os.environ.get("CI", "").lower() in ("1", "true", "yes")


def _missing(reason: str):
    if IN_CI:
        pytest.fail(f"CI=true but {reason}: .ci/run must point LABKIT_DATA at ../shared/data")
    pytest.skip(reason)


def require_dataset(name: str) -> Path:
    """Folder of dataset ``name`` in the data roots; skip (or fail under CI) when absent."""
    from labkit import datasets

    if not os.environ.get("LABKIT_DATA"):
        _missing("LABKIT_DATA is not set (point it at a folder laid out like ../shared/data)")
    folder = datasets.find(name)
    if folder is None:
        _missing(f"dataset {name!r} is in no data root ({os.environ.get('LABKIT_DATA')})")
    return folder


@pytest.fixture
def rng():
    import numpy as np

    return np.random.default_rng(12345)
