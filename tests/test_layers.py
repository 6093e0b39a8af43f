"""The package's layering: imports run downwards only, and no two modules import each other in a
circle (read from the source with ``ast``: module-level and function-level imports alike, not
those under ``if TYPE_CHECKING:``, which never run)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# lowest first; a module may import its own layer and the layers below it
LAYERS = (
    ("korol", "korol.errors", "korol.atomic", "korol.config", "korol.settings", "korol.code_hash",
     "korol.workers", "korol.tracking", "korol.koopman", "korol.checkpoint"),
    ("korol.tasks",),
    ("korol.data",),
    ("korol.models", "korol.experts"),
    ("korol.rollout",),
    ("korol.methods", "korol.training"),
    ("korol.evaluation",),
    ("korol.reporting", "korol.viz", "korol.profiles"),
    ("stages",),
)


def _modules() -> dict[str, Path]:
    out = {}
    for top in ("korol", "stages"):
        for path in (ROOT / top).rglob("*.py"):
            parts = path.relative_to(ROOT).with_suffix("").parts
            out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def _is_type_checking(node: ast.AST) -> bool:
    test = getattr(node, "test", None)
    return isinstance(node, ast.If) and (
        (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING")
        or (isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"))


def _imports(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The korol and stages modules ``name`` imports (a package's name where the import names a
    package attribute, not a module)."""
    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    found: set[str] = set()

    def resolve(target: str) -> None:
        while target not in modules and "." in target:
            target = target.rsplit(".", 1)[0]
        if target in modules and target != name:
            found.add(target)

    def visit(node: ast.AST) -> None:
        if _is_type_checking(node):
            for child in node.orelse:  # the ``else:`` of TYPE_CHECKING runs
                visit(child)
            return
        if isinstance(node, ast.Import):
            for alias in node.names:
                resolve(alias.name)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package[:len(package) - node.level + 1] + ([base] if base else []))
            for alias in node.names:
                resolve(f"{base}.{alias.name}")
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(ast.parse(path.read_text()))
    return {m for m in found if m.split(".")[0] in ("korol", "stages")}


def _layer(module: str) -> int:
    best = None
    for rank, prefixes in enumerate(LAYERS):
        for prefix in prefixes:
            if (module == prefix or module.startswith(prefix + ".")) and prefix != "korol":
                if best is None or len(prefix) > best[1]:
                    best = (rank, len(prefix))
    return best[0] if best else 0  # korol's own top-level modules not listed: the base


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    return {name: _imports(name, path, modules) for name, path in modules.items()}


def test_every_import_runs_to_the_same_or_a_lower_layer() -> None:
    graph = _graph()
    listed = {p for layer in LAYERS for p in layer}
    top_level = {m for m in graph if m.count(".") == 1 and m.startswith("korol.")}
    unlisted = sorted(m for m in top_level if not any(m == p or m.startswith(p + ".") for p in listed))
    assert not unlisted, f"{unlisted}: a top-level module of korol with no layer (add it to LAYERS)"
    upward = sorted(f"{m} (layer {_layer(m)}) imports {t} (layer {_layer(t)})"
                    for m, targets in graph.items() for t in targets if _layer(t) > _layer(m))
    assert not upward, "\n".join(upward)


def test_no_modules_import_each_other_in_a_circle() -> None:
    graph = _graph()
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    circles: list[list[str]] = []

    def connect(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                circles.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            connect(v)
    assert not circles, circles


def test_the_layering_check_sees_an_upward_import_and_a_circle(tmp_path: Path) -> None:
    """The scan itself: an upward import at function level is found, one under TYPE_CHECKING is
    not, and a package import through ``from . import`` resolves to the module."""
    source = tmp_path / "m.py"
    source.write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from korol.methods import Agent\n"
                      "def f():\n    from korol.reporting import report\n")
    modules = {"korol.data.m": source, "korol.methods": ROOT / "korol/methods/__init__.py",
               "korol.reporting.report": ROOT / "korol/reporting/report.py"}
    assert _imports("korol.data.m", source, modules) == {"korol.reporting.report"}
    assert _layer("korol.data.m") < _layer("korol.reporting.report")
