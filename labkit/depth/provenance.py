"""What a depth model was trained on, and an evaluation that cannot score a model on it.

A model folder (``labkit train-depth --model-dir DIR``, or ``train-depth --from SOURCE``,
which fine-tunes a member on a recording) holds ``<member>.pt`` and its model card
``<member>.json``. A fine-tuned card lists the recordings it learnt from in
``training_sources`` (resolved paths); the shipped members' cards list none (they learnt from
the twin alone, ``training_data``).

:func:`model_folder` loads such a folder as one model, labelled ``<member>@<folder name>``;
:func:`leaks` finds every (model, source) pair where an evaluation source *is* a recording the
model was trained on (the same path, or one folder inside the other), which
``labkit run depth-eval`` refuses unless ``allow_training_sources = true``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from labkit.errors import ConfigError

__all__ = ["TrainedModel", "model_folder", "training_sources", "leaks", "leak_message"]


@dataclasses.dataclass
class TrainedModel:
    """A model of an evaluation with where its training record is."""

    label: str
    model: Any
    card: dict[str, Any]
    card_path: Path


def training_sources(card: dict[str, Any]) -> list[Path]:
    """The recordings a model card says its model learnt from (none for a twin-only card)."""
    raw = card.get("training_sources", [])
    if not isinstance(raw, list) or not all(isinstance(s, str) for s in raw):
        raise ConfigError(f"model card {card.get('name')!r}: training_sources must be a list of "
                          f"paths, got {raw!r}")
    return [Path(s) for s in raw]


def model_folder(entry: str | Path, threads: int | None = None) -> TrainedModel:
    """The one model of a model folder (or of a ``<member>.pt`` file with its card beside it),
    loaded with :func:`labkit.depth.models.load_builtin` (weights checked against the card).

    Raises
    ------
    ConfigError
        The folder holds no ``.pt`` or several (name the file instead).
    """
    from labkit.depth.models import load_builtin, model_card

    path = Path(entry).expanduser()
    if path.is_file():
        weights = [path]
    else:
        weights = sorted(path.glob("*.pt"))
    if len(weights) != 1:
        raise ConfigError(
            f"models: {entry!r} holds {len(weights)} weights files (.pt); a model folder holds "
            "one (train-depth --from writes one). Fix: name the .pt file itself"
        )
    member, folder = weights[0].stem, weights[0].parent
    model = load_builtin(member, model_dir=folder, threads=threads)
    card = model_card(member, folder)
    return TrainedModel(f"{member}@{folder.resolve().name}", model, card,
                        folder / f"{member}.json")


def _overlap(a: Path, b: Path) -> bool:
    a, b = a.resolve(), b.resolve()
    return a == b or a.is_relative_to(b) or b.is_relative_to(a)


def leaks(
    models: Iterable[TrainedModel], sources: Iterable[tuple[str, Path]]
) -> list[tuple[TrainedModel, str, Path, Path]]:
    """``(model, source name, source path, training source)`` for every evaluation source that
    is (or lies inside, or holds) a recording the model was trained on."""
    sources = list(sources)
    found = []
    for m in models:
        for trained in training_sources(m.card):
            for name, path in sources:
                if _overlap(Path(path), trained):
                    found.append((m, name, Path(path), trained))
    return found


def leak_message(found: list[tuple[TrainedModel, str, Path, Path]]) -> str:
    """The refusal of an evaluation that would score models on their own training data."""
    pairs = "; ".join(
        f"{m.label} was trained on {trained} ({m.card_path}) and source {name!r} is {path}"
        for m, name, path, trained in found
    )
    return (
        f"depth-eval: {pairs}. A model scored on frames it learnt from measures memory, not "
        "transfer. Fix: leave that source out (--set sources=[...]), evaluate another model, "
        "or --set allow_training_sources=true to report it anyway (named in the metrics' "
        "training_sources_evaluated)"
    )
