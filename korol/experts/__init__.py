"""Experts that produce demonstrations: a registry from the task spec's ``expert`` name; and demos in
and out of other formats (``interchange``: DAPG pickles and Minari datasets).

An expert is reset at the start of each episode and then asked for one action per step; it may
read anything of the env (the simulator's observation, privileged object poses).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from korol.errors import KorolError
from korol.tasks.base import TaskEnv
from korol.tasks.registry import TaskSpec

__all__ = ["Expert", "make_expert", "register_expert"]


class Expert(Protocol):
    def reset(self, env: TaskEnv, seed: int) -> None: ...
    def act(self, env: TaskEnv) -> np.ndarray: ...


ExpertFactory = Callable[..., Expert]
_FACTORIES: dict[str, str | ExpertFactory] = {
    "dapg": "korol.experts.adroit:make_dapg_expert",
    "scripted": "korol.experts.scripted:make_scripted_expert",
}


def register_expert(name: str, factory: ExpertFactory) -> None:
    """Add an expert kind that task specs can name."""
    _FACTORIES[name] = factory


def make_expert(spec: TaskSpec, **options: Any) -> Expert:
    """Return the expert the task's spec names, built with ``options`` (e.g. ``expert_dir``)."""
    factory = _FACTORIES.get(spec.expert)
    if factory is None:
        raise KorolError(f"task {spec.name!r} names unknown expert {spec.expert!r}; "
                         f"known: {', '.join(sorted(_FACTORIES))}")
    if isinstance(factory, str):
        module, _, attr = factory.partition(":")
        factory = getattr(importlib.import_module(module), attr)
    return factory(spec, **options)
