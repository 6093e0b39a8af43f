"""The contract between an agent and the runner that lets it act (``korol.rollout.execute``):
what one step's observations hold and what an agent declares and returns. Methods
(``korol.methods``) implement agents; the runner only needs this."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["OBSERVATIONS", "Agent", "ImageInput", "Observation"]

# What an agent may ask the runner for: the measured robot state, the ground-truth object state
# (KODex, BC w GT), the RGB-D frame of the task's camera (KOROL, image baselines), the task goal.
OBSERVATIONS = ("robot_state", "object_state", "rgbd", "goal")


@dataclass(frozen=True)
class Observation:
    """One step's observations; a field an agent did not ask for is None."""

    robot_state: np.ndarray | None = None  # (n,) float64
    object_state: np.ndarray | None = None  # (m,) float64
    rgbd: np.ndarray | None = None  # (4, H, W) uint8, as the store holds frames
    goal: np.ndarray | None = None  # (g,) float64, empty for tasks without a goal


@dataclass(frozen=True)
class ImageInput:
    """How an image agent's frames are made: side in pixels and the depth clip (metres), both
    those of the store it was trained on (so evaluate reads them from the checkpoint)."""

    size: int
    depth_clip: float


class Agent:
    """A loaded model acting in episodes; see the module docstring for the contract."""

    needs: frozenset[str] = frozenset()
    image: ImageInput | None = None
    history: int = 1  # observations handed to ``act``, oldest first

    def reset(self) -> None:
        """Start a new episode (a policy clears its history and internal state)."""

    def act(self, observations: Sequence[Observation], steps_left: int) -> np.ndarray:
        """Return robot states ``(k + 1, n)``, 1 <= k <= steps_left: row 0 the current state
        as the agent sees it, rows 1..k the targets of the next k steps."""
        raise NotImplementedError

    def configure(self, settings: Any) -> None:
        """Apply the variant's evaluate-time settings (an instance of its method's
        ``AgentSettings``); only called for methods that have them."""
        raise NotImplementedError

    def watched(self, obs: Observation) -> np.ndarray | None:
        """Return what the agent's model predicts besides the robot, from one observation
        (KOROL: the object feature; KODex: the object state), or None when it predicts nothing
        (``korol.rollout.trigger``)."""
        return None

    def predict_watched(self, robot_state: np.ndarray, watched: np.ndarray) -> np.ndarray:
        """Return the next step's watched vector that one step of the agent's model predicts."""
        raise NotImplementedError(f"{type(self).__name__} predicts nothing it could watch")

    def watched_residuals(self, store: Any) -> list[np.ndarray]:
        """Return, per training episode of a store, the one-step residuals (observed - predicted
        watched vector) over its consecutive frames, ``(T - 1, m)``: what the trigger is
        calibrated on."""
        raise NotImplementedError(f"{type(self).__name__} predicts nothing it could watch")

    def feature_encoder(self) -> tuple[Any, bool] | None:
        """Return ``(encoder, with_dct)`` when the agent has a learned image encoder (an
        ``ObjectEncoder``: probe and CAM export use it), else None."""
        return None
