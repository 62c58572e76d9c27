"""Shared fixtures. Tests that need real data read it from LABKIT_DATA (../shared/data in CI).

Where LABKIT_DATA is unset (a user's machine) those tests skip with a reason; under CI
(CI=true) a missing data root or dataset is a failure, never a silent skip.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

# The render cache (labkit.sim.render_cache): one per test session, shared by the xdist
# workers and the notebooks' kernels, so that a frame the suite renders again (the QUICK scans
# of the shared fixture, the notebooks, the seed studies and the resume test take the same
# views) is rendered once. The controlling process makes it empty at the start, so no entry of
# an earlier version can stand in for the renderer under test, and removes it at the end; a
# user's own LABKIT_RENDER_CACHE is never used. Tests of what the renderer itself does call
# it directly, or turn the cache off (test_determinism).
if not os.environ.get("PYTEST_XDIST_WORKER") and not os.environ.get("LABKIT_TEST_RENDERS"):
    import atexit
    import shutil
    import tempfile

    _renders = tempfile.mkdtemp(prefix="labkit-test-renders-")
    os.environ["LABKIT_TEST_RENDERS"] = _renders
    atexit.register(shutil.rmtree, _renders, ignore_errors=True)
os.environ["LABKIT_RENDER_CACHE"] = os.environ.get("LABKIT_TEST_RENDERS") or "off"

os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")
os.environ.setdefault("LABKIT_OFFLINE", "1")  # tests never download

IN_CI = os.environ.get("CI", "").lower() in ("1", "true", "yes")

# Under pytest-xdist (`make test` runs one worker process per core) every worker keeps Open3D,
# torch, OpenCV, OpenMP and BLAS on one thread, as `labkit reproduce` does for notebooks side
# by side: two workers that each spread over both cores take turns and spin in each other's
# way. Set before any of those libraries is imported; a test that sets its own count keeps it.
XDIST_WORKER = os.environ.get("PYTEST_XDIST_WORKER")
if XDIST_WORKER:
    for _name in ("LABKIT_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(_name, "1")


def pytest_addoption(parser):
    parser.addoption(
        "--refresh-golden", action="store_true",
        help="rewrite tests/golden/*.json from this run's QUICK metrics (tests/golden_values.py)",
    )


def pytest_configure(config):
    if config.getoption("--refresh-golden", default=False):
        from tests import golden_values

        golden_values.REFRESH = True


def pytest_sessionstart(session):
    if XDIST_WORKER:
        from labkit.parallel import apply_thread_limit

        apply_thread_limit()


#: test files that run whole experiments, sweeps, notebooks, kills or real sequences: marked
#: ``slow`` (``make test-fast`` leaves them out; ``make test`` runs everything)
SLOW_FILES = (
    "tests/notebooks/", "tests/test_seed_studies.py", "tests/test_sweep.py",
    "tests/test_determinism.py", "tests/test_bench_scan_processing.py", "tests/test_resume.py",
    "tests/test_scans.py", "tests/test_scan_stages.py", "tests/depth/test_study.py",
    "tests/depth/test_depth_eval.py", "tests/depth/test_train.py", "tests/test_atomic.py",
    "tests/recon/", "tests/test_reconstruction.py", "tests/sim/test_chessboard.py",
    "tests/devices/", "tests/test_calibration.py", "tests/test_targets.py",
    "tests/test_parallel.py", "tests/test_experiment.py", "tests/test_cli.py",
    "tests/test_plots.py", "tests/test_fuzz.py", "tests/depth/test_hf.py",
    "tests/depth/test_finetune.py",
)
#: fixtures that run a QUICK experiment
SLOW_FIXTURES = frozenset({"quick_scans", "quick_runs"})


def pytest_collection_modifyitems(session, config, items):
    """Mark the ``slow`` tests (:data:`SLOW_FILES`, :data:`SLOW_FIXTURES`); the QUICK notebooks
    (the longest file, one module fixture of several minutes) first, so that under
    pytest-xdist's file-by-file distribution they start at once and the other worker works
    through the remaining files beside them, not after them."""
    for item in items:
        path = item.nodeid.split("::")[0]
        if path.startswith(SLOW_FILES) or SLOW_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.slow)
    items.sort(key=lambda item: "tests/notebooks/" not in item.nodeid)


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


@pytest.fixture(scope="session")
def quick_scans(tmp_path_factory):
    """One QUICK scan per experiment (seed 0), measured and written as ``labkit run`` writes
    it (metrics.json, results.csv, targets.csv, figures): the scans' one end-to-end path,
    shared by every test that needs one. ``quick_scans(name)`` -> namespace of ``result``,
    ``sim``, ``config``, ``metrics``, ``out``."""
    from types import SimpleNamespace

    from labkit.config import load_config
    from labkit.runner import experiment
    from labkit.scans import experiments as scan_experiments

    cache = {}

    def get(name: str):
        if name not in cache:
            cfg = load_config(name, quick=True, seed=0)
            out = tmp_path_factory.mktemp(name)
            result, sim, _ = scan_experiments.scan_sim(name, cfg)
            m = scan_experiments.finish_run(name, result, sim, cfg, out)
            experiment.write_metrics(out, {**m, "experiment": name, "quick": True, "seed": 0})
            experiment.write_targets(out, name, m)
            cache[name] = SimpleNamespace(result=result, sim=sim, config=cfg, metrics=m, out=out)
        return cache[name]

    return get
