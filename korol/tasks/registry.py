"""One registry for every task (ADROIT and Kinova): frozen specs, lazy env construction.

A task is registered by a suite module (``korol.tasks.adroit``, ``korol.tasks.kinova``) with a
``TaskSpec``; the spec names its env adapter by import path, so listing or looking up tasks never
imports a simulator. ``get_task("nope")`` names the tasks that exist.
"""

from __future__ import annotations

import importlib
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any, Literal

from korol.errors import KorolError

if TYPE_CHECKING:
    from korol.tasks.base import TaskEnv

__all__ = ["CameraSpec", "TaskSpec", "get_task", "list_tasks", "register_task"]


@dataclass(frozen=True)
class CameraSpec:
    """A fixed camera: a free (orbiting) camera around ``lookat``, or a named model camera."""

    lookat: tuple[float, float, float] | None = None  # None: the model's centre (mjv default)
    distance: float = 1.5
    azimuth: float = 90.0  # degrees
    elevation: float = -45.0  # degrees
    name: str | None = None  # a camera defined in the model; overrides the free camera


@dataclass(frozen=True)
class TaskSpec:
    """What a method may know of a task; see ../shared/DESIGN.md "Tasks".

    ``actuation`` says how a planned robot-state sequence becomes actions: ``inverse_dynamics``
    (a learned controller C(x_t, x_t+1) -> a_t, ADROIT) or ``pose_tracking`` (Kinova).
    """

    name: str
    suite: Literal["adroit", "kinova"]
    robot_state_dim: int
    object_state_dim: int
    goal_dim: int
    action_dim: int
    horizon: int
    camera: CameraSpec
    actuation: Literal["inverse_dynamics", "pose_tracking"]
    expert: str  # e.g. "dapg" or "scripted"
    success_rule: str  # the paper's evaluation rule, in words
    adapter: str  # "module:Class" of the TaskEnv subclass
    adapter_kwargs: dict[str, Any] = field(default_factory=dict)
    margin_rule: str = ""  # what ``TaskEnv.margin`` returns, in words
    # whether the ``paper`` case distribution differs from the simulator's own (``env``); where it
    # does not, the two are one draw and evaluate runs the cases once
    paper_cases_differ: bool = False
    robot_state_names: tuple[str, ...] = ()
    object_state_names: tuple[str, ...] = ()
    # robot-state dimensions that pose tracking commands but does not servo to the target (the
    # Kinova gripper: a target below 0.9 closes it, and its measured opening stops at the width of
    # a held object). On re-planning, the runner carries them on from the last target
    # (``korol.rollout.execute.run_episode``).
    commanded_dims: tuple[int, ...] = ()

    def drawn(self, distribution: str) -> str:
        """The distribution whose draw ``distribution``'s cases are (``env`` for ``paper`` where
        the paper gives no ranges of its own, and for ``reference`` on the Kinova tasks, which are
        korol's own build: the reference code has no cases of them): runs of one draw are shared
        by both names."""
        if distribution == "reference":
            return "reference" if self.suite == "adroit" else "env"
        if distribution == "paper":
            return "paper" if self.paper_cases_differ else "env"
        return distribution

    def adapter_class(self) -> type[TaskEnv]:
        """Return the env adapter's class (imports its module, not yet the simulator)."""
        module_name, _, class_name = self.adapter.partition(":")
        return getattr(importlib.import_module(module_name), class_name)

    def make_env(self, image_size: int = 64, **overrides: Any) -> TaskEnv:
        """Return a new env adapter for this task (imports the simulator now)."""
        return self.adapter_class()(self, image_size=image_size, **{**self.adapter_kwargs, **overrides})

    def to_dict(self) -> dict[str, Any]:
        """Return the spec as plain JSON-able data (for episode files and store attributes)."""
        data = asdict(self)
        data["camera"] = asdict(self.camera)
        return data


_REGISTRY: dict[str, TaskSpec] = {}
_SUITES = ("korol.tasks.adroit", "korol.tasks.kinova")


def register_task(spec: TaskSpec) -> TaskSpec:
    """Add a task; names are unique across suites."""
    if spec.name in _REGISTRY and _REGISTRY[spec.name] != spec:
        raise KorolError(f"task {spec.name!r} is already registered with another spec")
    _REGISTRY[spec.name] = spec
    return spec


def _load_suites() -> None:
    for module in _SUITES:
        try:
            importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name != module:  # a suite's own import failed: that is a real error
                raise


def list_tasks() -> list[str]:
    """Return the registered task names, sorted."""
    _load_suites()
    return sorted(_REGISTRY)


def get_task(name: str) -> TaskSpec:
    """Return the spec of a task, or raise ``KorolError`` naming the known tasks."""
    _load_suites()
    try:
        return _REGISTRY[name]
    except KeyError:
        known = ", ".join(sorted(_REGISTRY))
        raise KorolError(f"unknown task {name!r}; known tasks: {known}") from None
