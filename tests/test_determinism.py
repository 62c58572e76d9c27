"""Same seed, same numbers: two runs of a QUICK scan in separate processes give bit-identical
metrics (``time_*`` keys aside). ``tests/test_scans.py`` checks every QUICK metric against
its committed value; this file checks the stronger property, bit for bit, on one machine.

Before the fix these settings gave, on two runs: room-scan ``mesh_triangles`` 78366 / 78367
(multi-threaded screened Poisson), mobile-scan ``drift_registered_mm_per_2m`` 70.39 / 71.03
(Open3D's TBB reductions in ICP and the pose graph), figure-scan ``mesh_fscore`` 0.86003 /
0.85994. The two runs of each experiment run at the same time, so the comparison also holds
under load.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

#: the QUICK settings made smaller; still enough to show both sources of nondeterminism
SMALL = ["width=160", "height=120", "gt_samples=20000"]
#: the mobile scan runs ICP and the pose graph (TBB reductions), the figure scan screened Poisson;
#: the room scan (TSDF mesh, yaw ICP) uses nothing these two do not, and is left out for time
EXPERIMENTS = ["mobile-scan", "figure-scan"]


def _start(experiment: str, out: Path) -> subprocess.Popen:
    # the numbers only: figures, clouds and meshes play no part in them
    cmd = [sys.executable, "-m", "labkit", "run", experiment, "--quick", "--no-figures",
           "--no-save-frames", "--out", str(out)]
    for setting in SMALL:
        cmd += ["--set", setting]
    # both runs render their own frames: the renderer's determinism is part of what is checked
    env = {**os.environ, "LABKIT_RENDER_CACHE": "off"}
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=env)


def _metrics(out: Path) -> dict:
    data = json.loads((out / "metrics.json").read_text())
    return {k: v for k, v in data.items() if not k.startswith("time_")}


@pytest.mark.slow
@pytest.mark.timeout(400)
@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_two_runs_with_one_seed_give_identical_metrics(tmp_path, experiment):
    outs = [tmp_path / "run1", tmp_path / "run2"]
    procs = [_start(experiment, out) for out in outs]
    for proc in procs:
        log, _ = proc.communicate(timeout=300)  # a slow machine waits longer, never fails
        assert proc.returncode == 0, log[-3000:]
    for out in outs:  # --no-figures and --no-save-frames did what they say
        assert not list(out.rglob("*.png")) and not list(out.rglob("*.ply")), out
        assert not (out / "frames").exists()
        assert json.loads((out / "run.json").read_text())["figures"] is False
    first, second = (_metrics(out) for out in outs)
    assert first.keys() == second.keys()
    differ = {k: (first[k], second[k]) for k in first if first[k] != second[k]}
    assert not differ, f"{experiment}: one seed, different numbers: {differ}"
