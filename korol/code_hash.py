"""The code a result depends on, read from the source: a module and every module of korol (or of a
user's package) it imports, transitively, at module level or inside a function (``ast``, not
what happens to be imported), each hashed.

``method_code`` is what a variant's ``method_code`` file gives DVC (``korol.methods._code``) and
what a resumed training must share (``korol.methods.korol.train``). It lives apart from
``korol.methods._code``, which imports the task registry, so that the closure of every method
that records its own code (through ``korol.methods.make_run``) stays free of it.
"""

from __future__ import annotations

import ast
import hashlib
import importlib.util
from pathlib import Path

__all__ = ["import_closure", "method_code"]


def _source(module: str) -> Path | None:
    """Return the source file of ``module`` from its top-level package's folder (or a top-level
    module's file), without importing anything below the top level; None if there is none."""
    top, _, rest = module.partition(".")
    spec = importlib.util.find_spec(top)
    if spec is None:
        return None
    if not spec.submodule_search_locations:  # a single-file module
        return Path(spec.origin) if not rest and spec.origin and spec.origin.endswith(".py") else None
    base = Path(list(spec.submodule_search_locations)[0]).joinpath(*rest.split(".")) if rest else \
        Path(list(spec.submodule_search_locations)[0])
    for path in (base / "__init__.py", base.with_suffix(".py")):
        if path.is_file():
            return path
    return None


def _imports(path: Path, module: str, roots: tuple[str, ...]) -> set[str]:
    """Return the modules under ``roots`` that the source of ``module`` imports."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(parts + ([base] if base else []))
            names = [base] + [f"{base}.{a.name}" for a in node.names]
        for name in names:
            if name.split(".")[0] in roots:
                found.add(name)
    return found


def import_closure(module: str, roots: tuple[str, ...] = ("korol",)) -> list[str]:
    """Return ``module`` and every module under ``roots`` it imports, transitively, sorted
    (a package's ``__init__`` counts as imported with any of its modules)."""
    seen: set[str] = set()
    todo = [module]
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        path = _source(name)
        if path is None:  # ``from pkg import name`` where name is not a module
            continue
        seen.add(name)
        parents = [".".join(name.split(".")[:i]) for i in range(1, name.count(".") + 1)]
        todo.extend(parents)
        todo.extend(_imports(path, name, roots))
    return sorted(seen)


def method_code(module: str, extra: str | None = None) -> dict[str, str]:
    """Return the sha256 of every module that ``module`` (a method's) imports, transitively, and of
    ``extra`` (a variant's own ``module:``) with its imports: what the variant's ``method_code``
    file holds, so what DVC reruns the variant's stages on, and what a resumed training must share."""
    roots = ("korol",) + ((str(extra).split(".")[0],) if extra else ())
    modules = import_closure(module, roots) + (import_closure(str(extra), roots) if extra else [])
    return {m: hashlib.sha256(_source(m).read_bytes()).hexdigest() for m in sorted(set(modules))}
