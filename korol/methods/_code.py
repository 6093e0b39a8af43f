"""What a variant's results depend on, as one JSON file DVC can track (``korol-stage method-code``).

A variant's train and evaluate stages depend on its settings and on the code of its method: the
method's module and every module of korol (or of the variant's own ``module:``) that it imports,
transitively, at module level or inside a function. That set is read from the source (``ast``),
not from what happens to be imported, and each module is hashed. The ``method_code`` stage of
dvc.yaml reruns whenever any of korol's code changes, but rewrites the same file unless this
variant's code or settings changed, so DVC reruns only that variant's stages.

A variant's evaluate-time settings (``Variant.evaluate_settings``) go to a second file
(``evaluate_settings``) that only its evaluate stages depend on: changing how a checkpoint is
run (Diffusion Policy's denoising steps, the controller's state) re-evaluates without retraining.
That file also holds the sha256 of the evaluation harness (``EVALUATION_CODE``: the stage, the
rollout, the controller, the fan-out, every task and expert module), which the evaluate stages
listed in dvc.yaml one by one before: DVC rewrites the whole dvc.lock after every stage, and
those 9 entries of each of the 57 evaluate stages were a fifth of it.
"""

from __future__ import annotations

import ast
import hashlib
import importlib.util
from pathlib import Path
from typing import Any

from korol.errors import KorolError

__all__ = ["EVALUATION_CODE", "evaluate_settings", "evaluation_code", "import_closure", "variant_code"]

# what every evaluate stage runs besides the variant's own method: modules, and packages whose
# every file counts (the task registry imports its tasks by name, which an import closure misses)
EVALUATION_CODE = ("stages.evaluate", "korol.evaluation.evaluate", "korol.evaluation.execute",
                   "korol.evaluation.expert_runs", "korol.training.controller", "korol.models.controller",
                   "korol.workers", "korol.tasks", "korol.experts")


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


def evaluation_code() -> dict[str, str]:
    """Return the sha256 of every file of ``EVALUATION_CODE``, by its path under its top package."""
    digests: dict[str, str] = {}
    for module in EVALUATION_CODE:
        path = _source(module)
        if path is None:
            raise KorolError(f"{module}: no source file to hash (is korol installed with its stages?)")
        files = sorted(f for f in path.parent.rglob("*") if f.is_file() and "__pycache__" not in f.parts) \
            if path.name == "__init__.py" else [path]
        top = _source(module.split(".")[0]).parent
        for f in files:
            digests[f"{top.name}/{f.relative_to(top).as_posix()}"] = hashlib.sha256(f.read_bytes()).hexdigest()
    return digests


def evaluate_settings(params: Any, name: str) -> dict[str, Any]:
    """Return the variant's evaluate-time settings (``Variant.evaluate_settings``) and the hashes
    of the evaluation harness (``evaluation_code``) under ``code``."""
    from korol.methods import resolve_variant
    from korol.tasks import list_tasks

    settings = resolve_variant(params, name, known_tasks=list_tasks()).evaluate_settings()
    return {"variant": name, **settings, "code": evaluation_code()}


def variant_code(params: Any, name: str) -> dict[str, Any]:
    """Return the variant's method, trained settings and the sha256 of every module its method
    imports (what its checkpoint depends on)."""
    from korol.methods import resolve_variant
    from korol.tasks import list_tasks

    variant = resolve_variant(params, name, known_tasks=list_tasks())
    per_task = {t: resolve_variant(params, name, t).settings.model_dump(mode="json")
                for t in params.methods[name].get("per_task") or {}}
    module = type(variant.method).__module__
    extra = params.methods[name].get("module")
    roots = ("korol",) + ((str(extra).split(".")[0],) if extra else ())
    modules = import_closure(module, roots) + (import_closure(str(extra), roots) if extra else [])
    digests = {m: hashlib.sha256(_source(m).read_bytes()).hexdigest() for m in sorted(set(modules))}
    return {"variant": name, "method": variant.method.name, "module": module,
            "settings": variant.settings.model_dump(mode="json"), "code": digests,
            **({"per_task": per_task} if per_task else {})}
