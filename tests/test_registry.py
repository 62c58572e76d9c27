"""The experiment registry: one record per experiment, the only dispatch by name."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from labkit.config import CONFIG_DIR
from labkit.errors import ConfigError
from labkit.runner import registry
from labkit.runner.experiment import SCAN_EXPERIMENTS
from labkit.scans import experiments as scan_experiments

LABKIT = Path(registry.__file__).parents[1]  # the labkit package


def test_every_record_has_its_toml_and_a_scan_its_scan_kind():
    for name, record in registry.EXPERIMENTS.items():
        assert record.name == name
        assert (CONFIG_DIR / record.toml_name).is_file(), record.toml_name
    assert SCAN_EXPERIMENTS == ("figure-scan", "room-scan", "mobile-scan")
    for name in SCAN_EXPERIMENTS:
        kind = registry.get(name).scan_kind()
        # the scan's name lives once, on its parameters class; the record must agree
        assert kind.experiment == name and kind.params.EXPERIMENT == name
        assert registry.get(name).load() == kind.run
    assert registry.get("depth-study").scan_kind() is None


def test_a_scan_is_found_by_key_by_name_or_as_its_record():
    room = scan_experiments.ROOM_SCAN
    assert scan_experiments.scan_kind("room") is room
    assert scan_experiments.scan_kind("room-scan") is room
    assert scan_experiments.scan_kind(room) is room
    with pytest.raises(ConfigError, match="scan 'rooms': use one of 'figure', 'room', 'mobile'"):
        scan_experiments.scan_kind("rooms")
    with pytest.raises(ConfigError, match="unknown experiment 'room'; choose one of"):
        registry.get("room")


def test_the_mobile_scan_on_real_devices_asks_for_the_rovers_port():
    cfg = {"width": 640, "height": 480}
    with pytest.raises(ConfigError, match="mobile-scan needs rover_port="):
        scan_experiments.open_devices("bag", "mobile", cfg, servo_port="/dev/null", bag="x")


def _string_constants(path: Path) -> list[tuple[int, str, bool]]:
    """The string constants of a module, its docstrings left out: (line, value, whether it
    is the value of an ``EXPERIMENT = ...`` assignment)."""
    tree = ast.parse(path.read_text())
    skip, named = set(), set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                skip.add(id(body[0].value))
        if isinstance(node, ast.Assign | ast.AnnAssign):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            if any(isinstance(t, ast.Name) and t.id == "EXPERIMENT" for t in targets):
                named.add(id(node.value))
    return [
        (n.lineno, n.value, id(n) in named)
        for n in ast.walk(tree)
        if isinstance(n, ast.Constant) and isinstance(n.value, str) and id(n) not in skip
    ]


def test_each_experiment_name_is_spelt_once_and_only_as_its_experiment_constant():
    # no dispatch by name-string: an experiment's name is written once, as the EXPERIMENT
    # of its own module (or of a scan's parameters class), and the registry collects it
    names = set(registry.EXPERIMENTS)
    homes, stray = {}, []
    for path in sorted(LABKIT.rglob("*.py")):
        for line, value, is_home in _string_constants(path):
            if value not in names:
                continue
            where = f"{path.relative_to(LABKIT)}:{line}"
            (homes.setdefault(value, []) if is_home else stray).append(where)
    assert not stray, stray
    assert {k: len(v) for k, v in homes.items()} == {name: 1 for name in names}, homes
