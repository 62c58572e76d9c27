"""What the sweep modules share: the serial scheduler's name, file names, columns."""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

#: ``scheduler=`` value that runs the cells one after the other in this process
SERIAL = "serial"
#: resamples and generator seed of the summary's bootstrap intervals
BOOTSTRAP_RESAMPLES = 10_000
BOOTSTRAP_SEED = 0
#: the file a failed cell leaves its traceback in
ERROR_FILE = "error.txt"
#: the file a cell's log records (labkit's loggers, INFO and above) go to
LOG_FILE = "cell.log"
#: columns of the long-form table besides the grid keys
TABLE_COLUMNS = ("experiment", "point", "cell", "seed", "metric", "value", "status", "error")
#: config keys a grid cannot sweep (they have flags of their own)
_NOT_GRID = {"seed": "--seeds", "quick": "--quick"}


@dataclasses.dataclass(frozen=True)
class Cell:
    """One (grid point, seed) of a sweep.

    Attributes
    ----------
    experiment : the experiment's name
    point : the grid values of this cell, in the grid's key order
    seed : the seed
    slug : the grid point's folder name (``views=4,supersample=1``; ``default`` for an
        empty grid)
    folder : the cell's run folder, absolute
    overrides : the ``--set`` overrides of its run (the sweep's fixed ones, then the point)
    quick : QUICK mode
    config_hash : :func:`config_hash` of its effective config
    """

    experiment: str
    point: dict[str, Any]
    seed: int
    slug: str
    folder: Path
    overrides: dict[str, Any]
    quick: bool
    config_hash: str

    @property
    def name(self) -> str:
        """``<slug>/seed-<seed>``, the cell's name in the tables."""
        return f"{self.slug}/seed-{self.seed}"

    def spec(self, overwrite: bool) -> dict[str, Any]:
        """What a worker needs to run it (:func:`run_cell`): plain, picklable values."""
        return {
            "experiment": self.experiment,
            "folder": str(self.folder),
            "quick": self.quick,
            "seed": self.seed,
            "overrides": dict(self.overrides),
            "overwrite": overwrite,
        }


@dataclasses.dataclass
class CellOutcome:
    """What became of a cell: ``status`` ``"ok"`` (ran now), ``"skipped"`` (complete from an
    earlier sweep, its metrics read back) or ``"failed"`` (``error`` says why)."""

    cell: Cell
    status: str
    metrics: dict[str, Any]
    error: str | None = None


@dataclasses.dataclass
class SweepResult:
    """The outcome of :func:`run_sweep`: one :class:`CellOutcome` per cell (in grid, then
    seed order), the long-form ``table``, the ``summary`` and the files written."""

    experiment: str
    out_dir: Path
    outcomes: list[CellOutcome]
    table: Any
    summary: Any
    paths: list[Path]

    def count(self, status: str) -> int:
        """How many cells have ``status`` (``"ok"``, ``"skipped"``, ``"failed"``)."""
        return sum(o.status == status for o in self.outcomes)

    @property
    def failed(self) -> list[CellOutcome]:
        return [o for o in self.outcomes if o.status == "failed"]
