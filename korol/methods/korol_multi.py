"""KOROL across tasks: one object-feature extractor f_theta and one Koopman operator K_multi
trained on the demos of several tasks together (the paper's section "Multi-tasking Koopman
Operator" and its multi-tasking table: 800 demos of the four ADROIT tasks).

Training is Algorithm 1 (``korol.methods.korol.train``) on a ``korol.data.multi.MultiStore``: robot
states aligned by joint name and zero-padded to the union of the tasks' joints (30 for ADROIT),
goals zero-padded to the largest goal (3), the padding left out of the loss. Execution is per
task, through that task's own controller (as the paper's appendix does): the agent pads the
task's robot state and goal, plans with K_multi, and returns the task's own joints of the plan.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from pydantic import Field

from korol.methods import Agent, FitRun, Method, Observation, register
from korol.methods.korol import KorolAgent, KorolMethod, KorolSettings

__all__ = ["KorolMultiMethod", "KorolMultiSettings", "MultiTaskAgent"]


class KorolMultiSettings(KorolSettings):
    """KOROL's settings, plus the tasks whose stores are trained on together."""

    tasks: tuple[str, ...] = Field(min_length=2)


class MultiTaskAgent(Agent):
    """One task's view of a multi-task planner: observations padded into the shared layout, the
    plan cut back to the task's own joints."""

    def __init__(self, inner: KorolAgent, joints: np.ndarray, n: int, goal_dim: int) -> None:
        self.inner, self.joints, self.n, self.goal_dim = inner, np.asarray(joints), n, goal_dim
        self.needs, self.image = inner.needs, inner.image

    def pad(self, obs: Observation) -> Observation:
        """Return ``obs`` in the shared layout (zeros where the task has no joint or goal); the
        same object for the same observation, so the inner agent encodes it once."""
        last = getattr(self, "_last", None)
        if last is not None and last[0] is obs:
            return last[1]
        self._last = (obs, self._padded(obs))
        return self._last[1]

    def _padded(self, obs: Observation) -> Observation:
        robot = np.zeros(self.n)
        robot[self.joints] = obs.robot_state
        goal = np.zeros(self.goal_dim)
        if obs.goal is not None and obs.goal.size:
            goal[: obs.goal.size] = obs.goal
        return dataclasses.replace(obs, robot_state=robot, goal=goal)

    def act(self, observations: Sequence[Observation], steps_left: int) -> np.ndarray:
        return self.inner.act([self.pad(o) for o in observations], steps_left)[:, self.joints]

    def feature(self, obs: Observation) -> np.ndarray:
        return self.inner.feature(self.pad(obs))

    def watched(self, obs: Observation) -> np.ndarray:
        return self.feature(obs)

    def predict_watched(self, robot_state: np.ndarray, watched: np.ndarray) -> np.ndarray:
        robot = np.zeros(self.n)
        robot[self.joints] = robot_state
        return self.inner.predict_watched(robot, watched)

    def watched_residuals(self, store: Any) -> list[np.ndarray]:
        """The residuals on one task's store (its own demos, padded into the shared layout)."""
        from korol.koopman import one_step_residuals

        def padded(e: int) -> tuple[np.ndarray, np.ndarray]:
            x = store.episode(e, "robot_state")
            robot = np.zeros((len(x), self.n))
            robot[:, self.joints] = x
            return robot, self.inner.store_features(store, e, goal_dim=self.goal_dim)

        return one_step_residuals(self.inner.K, (padded(int(e)) for e in store.train_episodes))

    def feature_encoder(self) -> tuple[Any, bool]:
        return self.inner.feature_encoder()


@register
class KorolMultiMethod(Method):
    name = "korol-multi"
    Settings = KorolMultiSettings

    def fit(self, store: Any, run: FitRun) -> dict[str, float]:
        from korol.data.multi import require_multi
        from korol.methods.korol.train import train_korol

        store = require_multi(store, run.variant)
        return train_korol(store, run, method=self.name, extra={"multi_task": store.describe()})

    def load(self, payload: Mapping[str, Any], spec: Any) -> MultiTaskAgent:
        from korol.data.multi import task_layout

        joints, n, goal_dim = task_layout(payload, spec.name)
        return MultiTaskAgent(KorolMethod().load(payload, spec), joints, n, goal_dim)
