"""The experiments ``labkit run`` knows: one record each, the only dispatch by name.

``labkit run NAME``, ``labkit sweep NAME``, the notebooks' run folders and the seed studies
find an experiment here and call its function as ``run(config, out_dir, **options)``
(:func:`labkit.runner.experiment.run_experiment`). Each name is spelt once, beside the experiment's
own code (``EXPERIMENT`` of its module, or of a scan's parameters class), and collected here;
nothing else in labkit spells one (a test reads the source). A scan's record points at its
:class:`labkit.scans.experiments.ScanKind` (parameters, rig, procedure, metrics).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

from labkit import calibration
from labkit.depth import evaluation, study_results
from labkit.errors import ConfigError
from labkit.scans import experiments as scan_experiments

__all__ = [
    "Experiment", "EXPERIMENTS", "get", "scan_names", "CALIBRATION", "FIGURE_SCAN",
    "ROOM_SCAN", "MOBILE_SCAN", "DEPTH_STUDY", "DEPTH_EVAL",
]


@dataclasses.dataclass(frozen=True)
class Experiment:
    """One experiment of ``labkit run``.

    Attributes
    ----------
    name : ``labkit run NAME``; its config is ``experiments/<name with _>.toml``
    summary : one line for ``--help`` and error messages
    load : () -> the function ``run(config, out_dir, **options)``, importing its module
    keeps_frames : a scan: it keeps its raw frames in ``out_dir/frames`` and takes
        ``save_frames=``, ``resume=`` and ``figures=``
    """

    name: str
    summary: str
    load: Callable[[], Callable[..., dict[str, Any]]]
    keeps_frames: bool = False

    @property
    def toml_name(self) -> str:
        """The config file's name in ``experiments/``."""
        return f"{self.name.replace('-', '_')}.toml"

    def scan_kind(self):
        """The :class:`labkit.scans.experiments.ScanKind` of a scan (None otherwise)."""
        if not self.keeps_frames:
            return None
        return scan_experiments.scan_kind(self.name)


def _scan(kind: scan_experiments.ScanKind):
    return lambda: kind.run


CALIBRATION = Experiment(
    calibration.EXPERIMENT, "chessboard calibration of the twin's camera",
    lambda: calibration.run_experiment,
)
FIGURE_SCAN, ROOM_SCAN, MOBILE_SCAN = (
    Experiment(kind.experiment, summary, _scan(kind), keeps_frames=True)
    for kind, summary in (
        (scan_experiments.FIGURE_SCAN, "Experiment 1: the figure on the turntable"),
        (scan_experiments.ROOM_SCAN, "Experiment 2: the 360 deg pan on the spot"),
        (scan_experiments.MOBILE_SCAN, "Experiment 3: the rover's hops and spins"),
    )
)
DEPTH_STUDY = Experiment(
    study_results.EXPERIMENT, "Experiment 4: the five-environment depth study",
    lambda: _depth_study().run_experiment,
)
DEPTH_EVAL = Experiment(
    evaluation.EXPERIMENT, "monocular depth on real RGB-D frames",
    lambda: evaluation.run_experiment,
)

#: every experiment by name
EXPERIMENTS: dict[str, Experiment] = {
    e.name: e for e in (CALIBRATION, FIGURE_SCAN, ROOM_SCAN, MOBILE_SCAN, DEPTH_STUDY, DEPTH_EVAL)
}


def _depth_study():
    from labkit.depth import study

    return study


def scan_names() -> tuple[str, ...]:
    """The names of the experiments that keep frames (the scans)."""
    return tuple(name for name, e in EXPERIMENTS.items() if e.keeps_frames)


def get(name: str) -> Experiment:
    """The record of experiment ``name``; an unknown name is refused with the choices."""
    try:
        return EXPERIMENTS[name]
    except KeyError:
        raise ConfigError(
            f"unknown experiment {name!r}; choose one of {sorted(EXPERIMENTS)}"
        ) from None
