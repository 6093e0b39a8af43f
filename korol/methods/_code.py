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

import hashlib
from typing import Any

from korol.code_hash import _source, import_closure, method_code
from korol.errors import KorolError

__all__ = ["EVALUATION_CODE", "evaluate_settings", "evaluation_code", "import_closure", "method_code", "variant_code"]

# what every evaluate stage runs besides the variant's own method: modules, and packages whose
# every file counts (the task registry imports its tasks by name, which an import closure misses)
EVALUATION_CODE = ("stages.evaluate", "stages.evaluate_disturbed", "stages.common", "korol.evaluation.variant",
                   "korol.evaluation.evaluate", "korol.evaluation.disturbed",
                   "korol.rollout", "korol.evaluation.expert_runs", "korol.models.controller",
                   "korol.workers", "korol.tasks", "korol.experts")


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
    digests = method_code(module, params.methods[name].get("module"))
    return {"variant": name, "method": variant.method.name, "module": module,
            "settings": variant.settings.model_dump(mode="json"), "code": digests,
            **({"per_task": per_task} if per_task else {})}
