"""Event-triggered re-planning: re-plan when the world leaves the agent's own prediction of it.

A planner whose lift predicts its own non-robot part (KOROL and K_multi: the object feature
o_t = f_theta(y_t); KODex: the measured object state) can say at every step how surprised it is.
From the previous step's measured robot state x_{t-1} and observed o_{t-1}, one step of its
operator predicts o_t (the object block of ``K lift(x_{t-1}, o_{t-1})``, ``Agent.predict_watched``):
the residual r_t = observed o_t - predicted o_t. The score is the change of the residual from the
previous step's, r_t - r_{t-1}, as the RMS over the dimensions of each divided by that change's
std over the training demos. When the score passes the threshold, the runner re-plans
from the current observation (``korol.rollout.execute.run_episode``).

Why the change and not the residual itself: away from the demos the operator's one-step error
grows smoothly (on door, while the hand pushes the door open, the residual's own score climbs
to 10-19 in undisturbed cases, against 5.2 at most over the demos), so a test of the residual
fires at every step of that phase; a moved object makes the residual jump within one step
(to 5-14 from about 1 at the next step, on door). The next prediction starts from the moved o_t,
so the residual falls back at the following step; that step is not tested, and one move fires once.

The threshold is a stated quantile of the same score over every consecutive pair of residuals of
the training demos (``Trigger.calibrate``, ``Agent.watched_residuals``), never of test cases.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from korol.errors import KorolError
from korol.rollout.agent import Agent, Observation

__all__ = ["Trigger", "Watch"]


@dataclass(frozen=True)
class Trigger:
    """The calibrated test: residual scale per dimension and the score's threshold."""

    scale: np.ndarray  # (m,) the std of the residual's change per watched dimension, floored
    threshold: float
    quantile: float
    calibration: str = "demos"  # of what the quantile was taken: the demos' frames, or executions

    def with_threshold(self, scores: np.ndarray, calibration: str) -> Trigger:
        """Return this trigger with the threshold at its quantile of ``scores`` (the scores of
        the planner's own runs, each episode's first, which has nothing to compare, left out)."""
        from dataclasses import replace

        return replace(self, threshold=float(np.quantile(np.asarray(scores, np.float64), self.quantile)),
                       calibration=calibration)

    def describe(self) -> dict[str, object]:
        return {"quantile": self.quantile, "threshold": self.threshold, "calibration": self.calibration}

    @classmethod
    def calibrate(cls, residuals: Sequence[np.ndarray], quantile: float, floor: float = 1e-3) -> Trigger:
        """Return the trigger whose threshold is the ``quantile`` of the demos' scores, from the
        one-step residuals ``(T - 1, m)`` of each training demo's consecutive frames."""
        if not 0 < quantile < 1:
            raise KorolError(f"trigger quantile must be in (0, 1), got {quantile}")
        changes = [np.diff(np.asarray(r, np.float64), axis=0) for r in residuals if len(r) >= 2]
        if not changes or sum(map(len, changes)) < 2:
            raise KorolError("trigger calibration needs demos of at least 3 frames")
        change = np.concatenate(changes)
        std = change.std(axis=0)
        scale = np.maximum(std, floor * max(float(std.max()), 1e-12))
        scores = np.sqrt(np.mean((change / scale) ** 2, axis=1))
        return cls(scale, float(np.quantile(scores, quantile)), float(quantile))

    def score(self, change: np.ndarray) -> float:
        """Return the score of a residual's change (m,): RMS of its scaled dimensions."""
        return float(np.sqrt(np.mean((np.asarray(change, np.float64) / self.scale) ** 2)))

    def start(self, agent: Agent, first: Observation) -> Watch:
        """Return the watch over one episode, from its first observation."""
        if agent.watched(first) is None:
            raise KorolError(f"{type(agent).__name__} predicts nothing it could watch: event-triggered "
                             "re-planning needs a planner whose lift predicts its object part (KOROL, K_multi, KODex)")
        return Watch(self, agent, first)


class Watch:
    """One episode's running test: ``fired(obs)`` after each step."""

    def __init__(self, trigger: Trigger, agent: Agent, first: Observation) -> None:
        self.trigger, self.agent = trigger, agent
        self.robot, self.watched = first.robot_state, agent.watched(first)
        self.previous: np.ndarray | None = None  # the previous step's residual (None: the first step)
        self.rest = False  # the step after a firing: its residual falls back from the jump
        self.scores: list[float] = []

    def fired(self, now: Observation) -> bool:
        """Score ``now``'s residual against the previous one; True past the threshold."""
        predicted = self.agent.predict_watched(self.robot, self.watched)
        self.robot, self.watched = now.robot_state, self.agent.watched(now)
        residual = self.watched - predicted
        first = self.previous is None
        score = 0.0 if first else self.trigger.score(residual - self.previous)
        self.previous = residual
        if not first:
            self.scores.append(score)
        fired = score > self.trigger.threshold and not self.rest
        self.rest = fired
        return fired
