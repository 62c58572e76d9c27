"""The scene cards of ``docs/scenes.md``: the two scan rooms from above, the mobile scan's
stops drawn where its config puts them.

``python -m labkit.scans.experiments.cards docs/figures`` writes ``room_top.png`` and
``office_top.png`` there (:func:`labkit.sim.cards.plot_top_view`; the rover's stops from
``experiments/mobile_scan.toml``).
"""

from __future__ import annotations

import sys
from pathlib import Path

from labkit.config import load_config
from labkit.scans.params import MobileScanParams
from labkit.sim import scenes
from labkit.sim.cards import plot_top_view

__all__ = ["write_cards"]


def write_cards(folder) -> list[Path]:
    """The figures of ``docs/scenes.md`` into ``folder``."""
    cfg = load_config(MobileScanParams.EXPERIMENT)
    x0, y0, _ = cfg["start"]
    stops = [(x0 + k * cfg["hop_m"], y0) for k in range(4)]
    folder = Path(folder)
    return [
        plot_top_view(scenes.room(0), folder / "room_top.png",
                      title="room (notebook 02), from above: object, height"),
        plot_top_view(scenes.office_room(0), folder / "office_top.png", stops_xy=stops,
                      title="office (notebook 03), from above: object, height; 4 stops"),
    ]


if __name__ == "__main__":  # pragma: no cover
    for p in write_cards(sys.argv[1] if len(sys.argv) > 1 else "docs/figures"):
        print(p)
