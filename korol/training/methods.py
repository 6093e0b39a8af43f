"""Methods behind one registry: each provides ``fit`` (store -> checkpoint) and ``load`` (->
planner). ``evaluate`` and the stages know no method by name (diffusion_policy's N tasks + M
methods rule).
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from korol.checkpoint import read_checkpoint
from korol.config import Params
from korol.data.store import Store
from korol.errors import KorolError
from korol.tasks.base import TaskEnv
from korol.tasks.registry import TaskSpec
from korol.tracking import Tracker

__all__ = ["Method", "Planner", "get_method", "list_methods", "load_checkpoint", "register_method"]


class Planner(Protocol):
    """Plans robot states from the env's current (freshly reset) case."""

    def plan(self, env: TaskEnv, horizon: int) -> np.ndarray:
        """Return the planned robot states ``(horizon + 1, n)``, row 0 the current state."""
        ...


class Method(Protocol):
    name: str

    def fit(self, store: Store, params: Params, out: Path, tracker: Tracker,
            plots_dir: Path | None = None) -> dict[str, float]:
        """Train on the store's training episodes, write the checkpoint ``out`` (and curves such
        as ``plots_dir/<method>.csv`` where the method has them), return metrics."""
        ...

    def load(self, path: Path, spec: TaskSpec) -> Planner:
        """Return the planner of a checkpoint written by ``fit``."""
        ...


_METHODS: dict[str, str] = {
    "kodex": "korol.training.kodex:KodexMethod",
    "korol": "korol.training.korol:KorolMethod",
    "mean-plan": "korol.training.references:MeanPlanMethod",
    "nearest-demo": "korol.training.references:NearestDemoMethod",
}


def register_method(name: str, target: str) -> None:
    """Register ``"module:Class"`` (constructed without arguments) under ``name``."""
    _METHODS[name] = target


def list_methods() -> list[str]:
    """Return the registered method names."""
    return sorted(_METHODS)


def get_method(name: str) -> Method:
    """Return a method by name, or raise ``KorolError`` naming the known ones."""
    target = _METHODS.get(name)
    if target is None:
        raise KorolError(f"unknown method {name!r}; known methods: {', '.join(list_methods())}")
    module, _, cls = target.partition(":")
    method: Any = getattr(importlib.import_module(module), cls)()
    return method


def load_checkpoint(path: Path, method: str, spec: TaskSpec) -> dict[str, Any]:
    """Return a method checkpoint's payload (plain data, ``weights_only``, checksum checked),
    checking that it is ``method``'s model of ``spec``'s task; errors say which command makes the
    right one."""
    remedy = f"run korol-stage train --task {spec.name} --method {method}"
    payload = read_checkpoint(path, "model checkpoint", remedy)
    if payload.get("method") != method or payload.get("task") != spec.name:
        raise KorolError(f"{path}: a {payload.get('method')!r} model of task {payload.get('task')!r}, "
                         f"not {method!r} of {spec.name!r}")
    return payload
