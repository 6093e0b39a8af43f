"""``mean-plan``, a trivial reference: the mean of the training demos' robot-state trajectories,
whatever the case (it observes nothing)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch

from korol.checkpoint import save_checkpoint
from korol.data.store import Store
from korol.methods import Agent, FitRun, Method, Observation, register
from korol.methods._replay import fit_length, rms, trajectories, write_curve

__all__ = ["MeanPlanAgent", "MeanPlanMethod"]


class MeanPlanAgent(Agent):
    """Plans the mean demo trajectory for every case."""

    def __init__(self, mean: np.ndarray) -> None:
        self.mean = mean

    def act(self, observations: Sequence[Observation], steps_left: int) -> np.ndarray:
        return fit_length(self.mean, steps_left)


@register
class MeanPlanMethod(Method):
    reference = True
    name = "mean-plan"

    def fit(self, store: Store, run: FitRun) -> dict[str, float]:
        train = trajectories(store, store.train_episodes)
        length = max(len(t) for t in train)
        mean = np.mean([fit_length(t, length - 1) for t in train], axis=0)
        val = trajectories(store, store.val_episodes)
        metrics = {"val_plan_rms": float(np.mean([rms(mean, x) for x in val])),
                   "train_episodes": len(train)}
        write_curve(run.curves, metrics["val_plan_rms"])
        save_checkpoint(run.out, {**run.header(store, self.name), "mean": torch.from_numpy(mean)})
        return metrics

    def load(self, payload: Mapping[str, Any], spec: Any) -> MeanPlanAgent:
        return MeanPlanAgent(payload["mean"].numpy())
