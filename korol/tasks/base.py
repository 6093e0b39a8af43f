"""The env adapter interface every task implements, whatever its simulator."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from korol.errors import KorolError
from korol.tasks.disturbance import DisturbanceSpec
from korol.tasks.registry import TaskSpec

__all__ = ["DISTRIBUTIONS", "Measures", "TaskEnv"]

Measures = Mapping[str, float]

# Where a case's initial object state is drawn from (issue "results that mean something"):
# ``env``: the simulator's own reset; ``paper``: the ranges of the paper's appendix "Task State
# Space Design" (where a task's ranges equal the simulator's, or the paper gives none, the two
# are the same draw); ``reference``: the authors' own test cases, value for value (ADROIT:
# korol.tasks.adroit; a Kinova task is korol's own build, so its reference cases are its env draw).
DISTRIBUTIONS = ("env", "paper", "reference")


class TaskEnv(ABC):
    """One simulated task: seeded reset, stepping, states, RGB-D, exact state save/restore.

    States are float64 vectors in the spec's sizes: ``robot_state()`` (n), ``object_state()``
    (ground truth, m; for the KODex baseline), ``goal()`` (g, empty when the task has none).
    ``step`` returns the task measures after the step (e.g. the door's hinge angle); ``success``
    applies the paper's rule to the measures of a whole episode, and ``margin`` says by how
    much it was met or missed. ``distribution`` (one of ``DISTRIBUTIONS``) picks where ``reset``
    draws the case from.
    """

    # what evaluate's ``perturb`` moves during an episode (``korol.tasks.disturbance``); None:
    # the task cannot be disturbed
    disturbance: DisturbanceSpec | None = None

    def __init__(self, spec: TaskSpec, image_size: int = 64, distribution: str = "env") -> None:
        if distribution not in DISTRIBUTIONS:
            raise KorolError(f"{spec.name}: unknown case distribution {distribution!r}; "
                             f"use one of {', '.join(DISTRIBUTIONS)}")
        self.spec = spec
        self.image_size = image_size
        self.distribution = distribution
        self._renderer = None

    def _mujoco_renderer(self, model):
        """Return the one renderer of the spec's camera, made on first use."""
        if self._renderer is None:
            from korol.tasks.render import RgbdRenderer

            self._prepare_render(model)
            self._renderer = RgbdRenderer(model, self.image_size, self.spec.camera)
        return self._renderer

    def _render_mujoco(self, model, data) -> tuple[np.ndarray, np.ndarray]:
        """Render a MuJoCo model/data pair from the spec's camera with one lazily made renderer."""
        return self._mujoco_renderer(model).render(data)

    def _prepare_render(self, model) -> None:
        """Adjust the model's drawing options once, before the renderer is made."""

    def _close_renderer(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    @abstractmethod
    def reset(self, seed: int) -> Measures:
        """Reset to the initial state of case ``seed``; return the measures there."""

    @abstractmethod
    def step(self, action: np.ndarray) -> Measures:
        """Apply one action (the simulator's own action space); return the measures after it."""

    @abstractmethod
    def robot_state(self) -> np.ndarray:
        """Return the robot state x_r, shape (n,)."""

    @abstractmethod
    def object_state(self) -> np.ndarray:
        """Return the ground-truth object state x_o, shape (m,)."""

    def goal(self) -> np.ndarray:
        """Return the task goal, shape (g,); empty for tasks without one."""
        return np.zeros(0)

    @abstractmethod
    def observation(self) -> np.ndarray:
        """Return the simulator's own observation vector (what a simulator expert reads)."""

    @abstractmethod
    def render(self) -> tuple[np.ndarray, np.ndarray]:
        """Return RGB uint8 (H, W, 3) and depth float32 metres (H, W) from the task's camera."""

    def segment(self) -> np.ndarray:
        """Return the geom id seen at each pixel of ``render``'s image (H, W), -1 for none."""
        raise KorolError(f"{self.spec.name}: this task's env cannot segment its images")

    def disturbed_value(self) -> np.ndarray:
        """Return the quantity ``disturbance`` moves, now (e.g. the door frame's position)."""
        raise KorolError(f"{self.spec.name}: this task defines no disturbance")

    def set_disturbed_value(self, value: np.ndarray) -> None:
        """Move the quantity ``disturbance`` moves to ``value`` (states, frames and measures
        follow at once)."""
        raise KorolError(f"{self.spec.name}: this task defines no disturbance")

    def init_state_layout(self) -> dict[str, tuple[int, ...]]:
        """Return the keys and shapes of an initial state in the task's own terms (what
        ``init_state`` gives and ``reset_to`` takes)."""
        raise NotImplementedError(f"{self.spec.name}: no initial-state terms defined")

    def init_state(self) -> dict[str, np.ndarray]:
        """Return the current case's initial state in the task's own terms (call it right after
        ``reset``: for ADROIT qpos, qvel and the object's placement, as DAPG's ``init_state_dict``)."""
        raise NotImplementedError(f"{self.spec.name}: no initial-state terms defined")

    def reset_to(self, state: Mapping[str, Any]) -> Measures:
        """Start an episode from an explicit initial state (``init_state_layout`` says the keys
        and shapes; a wrong size, a missing or unknown key or a non-finite value is a
        ``KorolError`` naming it); return the measures there."""
        raise NotImplementedError(f"{self.spec.name}: no initial-state terms defined")

    def _check_init_state(self, state: Mapping[str, Any], optional: Mapping[str, tuple[int, ...]] = {}
                          ) -> dict[str, np.ndarray]:
        """Return ``state`` as float64 arrays after checking it against ``init_state_layout``
        (plus ``optional`` keys, accepted when present); raise a one-line ``KorolError``."""
        if not isinstance(state, Mapping):
            raise KorolError(f"{self.spec.name}: an initial state is a mapping of arrays, got "
                             f"{type(state).__name__}")
        layout = self.init_state_layout()
        missing = [k for k in layout if k not in state]
        if missing:
            raise KorolError(f"{self.spec.name}: initial state lacks {', '.join(missing)} "
                             f"(it needs {', '.join(layout)})")
        unknown = [k for k in state if k not in layout and k not in optional]
        if unknown:
            raise KorolError(f"{self.spec.name}: initial state has unknown keys {', '.join(map(str, unknown))} "
                             f"(it takes {', '.join([*layout, *optional])})")
        out = {}
        for key, value in state.items():
            try:
                array = np.asarray(value, dtype=np.float64)
            except (TypeError, ValueError):
                raise KorolError(f"{self.spec.name}: initial state {key!r} is not numeric") from None
            shape = {**optional, **layout}[key]
            if len(shape) == 1 and array.size == shape[0]:
                array = array.reshape(shape)  # a (k, 1) column, as some recorders write, is fine
            if array.shape != tuple(shape):
                raise KorolError(f"{self.spec.name}: initial state {key!r} has shape {array.shape}, "
                                 f"expected {tuple(shape)}")
            if not np.all(np.isfinite(array)):
                raise KorolError(f"{self.spec.name}: initial state {key!r} holds NaN or infinity")
            out[key] = array
        return out

    @abstractmethod
    def get_state(self) -> dict[str, np.ndarray]:
        """Return everything needed to restore the simulation exactly."""

    @abstractmethod
    def set_state(self, state: Mapping[str, np.ndarray]) -> None:
        """Restore a state from ``get_state`` (the next step behaves as from the saved one)."""

    @abstractmethod
    def success(self, history: Sequence[Measures]) -> bool:
        """Return whether an episode's measures (one per step) meet the paper's rule."""

    def margin(self, history: Sequence[Measures]) -> float:
        """Return the task's margin over an episode's measures (the spec's ``margin_rule``): a
        graded version of the success rule, e.g. the door's final hinge angle."""
        raise NotImplementedError(f"{self.spec.name}: no margin defined")

    @abstractmethod
    def serialize(self) -> dict[str, Any]:
        """Return name, simulator versions and constructor arguments, JSON-able."""

    def close(self) -> None:
        """Free the simulator and renderer."""

    def __enter__(self) -> TaskEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
