"""The env adapter interface every task implements, whatever its simulator."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from korol.tasks.registry import TaskSpec

__all__ = ["Measures", "TaskEnv"]

Measures = Mapping[str, float]


class TaskEnv(ABC):
    """One simulated task: seeded reset, stepping, states, RGB-D, exact state save/restore.

    States are float64 vectors in the spec's sizes: ``robot_state()`` (n), ``object_state()``
    (ground truth, m; for the KODex baseline), ``goal()`` (g, empty when the task has none).
    ``step`` returns the task measures after the step (e.g. the door's hinge angle); ``success``
    applies the paper's rule to the measures of a whole episode.
    """

    def __init__(self, spec: TaskSpec, image_size: int = 64) -> None:
        self.spec = spec
        self.image_size = image_size
        self._renderer = None

    def _render_mujoco(self, model, data) -> tuple[np.ndarray, np.ndarray]:
        """Render a MuJoCo model/data pair from the spec's camera with one lazily made renderer."""
        if self._renderer is None:
            from korol.tasks.render import RgbdRenderer

            self._prepare_render(model)
            self._renderer = RgbdRenderer(model, self.image_size, self.spec.camera)
        return self._renderer.render(data)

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

    @abstractmethod
    def get_state(self) -> dict[str, np.ndarray]:
        """Return everything needed to restore the simulation exactly."""

    @abstractmethod
    def set_state(self, state: Mapping[str, np.ndarray]) -> None:
        """Restore a state from ``get_state`` (the next step behaves as from the saved one)."""

    @abstractmethod
    def success(self, history: Sequence[Measures]) -> bool:
        """Return whether an episode's measures (one per step) meet the paper's rule."""

    @abstractmethod
    def serialize(self) -> dict[str, Any]:
        """Return name, simulator versions and constructor arguments, JSON-able."""

    def close(self) -> None:
        """Free the simulator and renderer."""

    def __enter__(self) -> TaskEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
