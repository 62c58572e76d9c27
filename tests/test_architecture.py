"""The package's shape, read from its own imports: the layers hold.

Every module of ``labkit/`` belongs to a *room*: a sub-package (``labkit.recon``,
``labkit.runner`` ...) or a top-level module. The rooms' imports (every ``import`` in a file,
lazy ones inside functions included) must form no cycle, so each room can be read and tested
on top of those below it; the base modules import only one another.
"""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "labkit"
#: top-level modules every layer may use; they import nothing outside this set
BASE = {
    "errors", "progress", "determinism", "atomic", "parallel", "config", "results", "poses",
    "camera", "rig", "metrics", "plots", "datasets",
}
MAX_LINES = 800


def _room(module: str) -> str | None:
    parts = module.split(".")
    if parts[0] != "labkit" or len(parts) < 2:
        return None
    return parts[1]


def _imports(path: Path) -> set[str]:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    package = list(rel.parts[:-1]) if rel.name != "__init__" else list(rel.parts[:-1])
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            found.add(module)
            found.update(f"{module}.{a.name}" for a in node.names)
    return found


def _room_graph() -> dict[str, dict[str, set[str]]]:
    rooms = {p.stem if p.is_file() else p.name for p in PACKAGE.iterdir()
             if (p.suffix == ".py" or (p / "__init__.py").exists()) and p.name != "__pycache__"}
    graph: dict[str, dict[str, set[str]]] = defaultdict(lambda: defaultdict(set))
    for path in PACKAGE.rglob("*.py"):
        rel = path.relative_to(PACKAGE)
        src = rel.parts[0].removesuffix(".py")
        if src == "__init__":
            continue
        for module in _imports(path):
            dst = _room(module)
            if dst in rooms and dst != src and dst not in ("__init__", "__main__"):
                graph[src][dst].add(str(rel))
    return graph


def _cycle(graph) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n):
        state[n] = 1
        stack.append(n)
        for m in sorted(graph.get(n, {})):
            if state.get(m) == 1:
                return stack[stack.index(m):] + [m]
            if m not in state:
                found = visit(m)
                if found:
                    return found
        state[n] = 2
        stack.pop()
        return None

    for n in sorted(graph):
        if n not in state:
            found = visit(n)
            if found:
                return found
    return None


def test_the_rooms_import_one_another_without_a_cycle():
    graph = _room_graph()
    cycle = _cycle(graph)
    if cycle:
        steps = [
            f"{a} -> {b} ({', '.join(sorted(graph[a][b]))})"
            for a, b in zip(cycle, cycle[1:], strict=False)
        ]
        raise AssertionError("an import cycle between labkit's rooms:\n  " + "\n  ".join(steps))


def test_the_cycle_check_finds_a_cycle():
    assert _cycle({"a": {"b": set()}, "b": {"c": set()}, "c": {"a": set()}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b": set()}, "b": {}}) is None


def test_base_modules_import_only_the_base():
    graph = _room_graph()
    upward = {
        f"{src} -> {dst}": sorted(files)
        for src in BASE
        for dst, files in graph.get(src, {}).items()
        if dst not in BASE
    }
    assert not upward, f"base modules importing above the base: {upward}"


def test_no_file_over_800_lines():
    long = {str(p.relative_to(PACKAGE)): n for p in PACKAGE.rglob("*.py")
            if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert not long, f"files over {MAX_LINES} lines (split them by stage): {long}"


def test_experiments_are_not_looked_up_by_name():
    """No ``globals()`` lookup or inline ``__import__("...")`` picks code by a name: the
    registry's records hold each experiment's code."""
    offenders = []
    for path in PACKAGE.rglob("*.py"):
        text = path.read_text()
        if "globals()[" in text or '__import__("' in text:
            offenders.append(str(path.relative_to(PACKAGE)))
    assert not offenders, offenders


MAX_FUNCTION_CODE_LINES = 80


def _code_lines(node: ast.AST, lines: list[str]) -> int:
    """Lines of code of a function: its lines less blank lines, comments and its docstring."""
    skip = set()
    body = getattr(node, "body", [])
    if body and isinstance(body[0], ast.Expr) and isinstance(getattr(body[0], "value", None),
                                                             ast.Constant):
        skip = set(range(body[0].lineno, body[0].end_lineno + 1))
    return sum(
        1
        for i in range(node.lineno, node.end_lineno + 1)
        if i not in skip and lines[i - 1].strip() and not lines[i - 1].strip().startswith("#")
    )


def test_no_function_over_80_lines_of_code():
    long = {}
    for path in PACKAGE.rglob("*.py"):
        text = path.read_text()
        lines = text.splitlines()
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                n = _code_lines(node, lines)
                if n > MAX_FUNCTION_CODE_LINES:
                    long[f"{path.relative_to(PACKAGE)}:{node.lineno} {node.name}"] = n
    assert not long, f"functions over {MAX_FUNCTION_CODE_LINES} lines of code: {long}"


def test_the_line_count_leaves_out_docstring_comments_and_blanks():
    src = 'def f():\n    """doc\n    more"""\n    # note\n\n    x = 1\n    return x\n'
    node = ast.parse(src).body[0]
    assert _code_lines(node, src.splitlines()) == 3  # def, x = 1, return
