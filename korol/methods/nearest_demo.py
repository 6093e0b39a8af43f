"""``nearest-demo``, a trivial reference: the robot-state trajectory of the training demo whose
ground-truth initial object state is nearest to the case's (Euclidean, each dimension divided by
its standard deviation over the training frames; dimensions that never vary are left out). It
observes the ground-truth object state, as KODex does."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch

from korol.checkpoint import save_checkpoint
from korol.data.store import Store
from korol.methods import Agent, FitRun, Method, Observation, register
from korol.methods._replay import fit_length, rms, trajectories, write_curve

__all__ = ["NearestDemoAgent", "NearestDemoMethod"]


class NearestDemoAgent(Agent):
    """Plans the trajectory of the demo whose (scaled) initial object state is nearest."""

    needs = frozenset({"object_state"})

    def __init__(self, initial_objects: np.ndarray, trajectories: list[np.ndarray],
                 scale: np.ndarray) -> None:
        self.initial_objects, self.trajectories, self.scale = initial_objects, trajectories, scale

    def nearest(self, object_state: np.ndarray) -> int:
        """Return the index of the demo nearest to an initial object state (m,)."""
        d = (self.initial_objects - np.asarray(object_state, np.float64)) * self.scale
        return int(np.argmin(np.einsum("ij,ij->i", d, d)))

    def act(self, observations: Sequence[Observation], steps_left: int) -> np.ndarray:
        return fit_length(self.trajectories[self.nearest(observations[-1].object_state)], steps_left)


def _scale(store: Store) -> np.ndarray:
    """Return 1/std per object-state dimension over the training frames (0 where constant)."""
    std = np.asarray(store.stats("object_state")["std"], np.float64)
    return np.where(std > 1e-9, 1.0 / np.maximum(std, 1e-9), 0.0)


@register
class NearestDemoMethod(Method):
    reference = True
    name = "nearest-demo"

    def fit(self, store: Store, run: FitRun) -> dict[str, float]:
        episodes = [int(e) for e in store.train_episodes]
        initial = np.array([store.episode(e, "object_state")[0] for e in episodes], np.float64)
        agent = NearestDemoAgent(initial, trajectories(store, episodes), _scale(store))
        errors = []
        for e in store.val_episodes:
            x = store.episode(int(e), "robot_state").astype(np.float64)
            nearest = agent.nearest(store.episode(int(e), "object_state")[0])
            errors.append(rms(agent.trajectories[nearest], x))
        metrics = {"val_plan_rms": float(np.mean(errors)), "train_episodes": len(episodes)}
        write_curve(run.curves, metrics["val_plan_rms"])
        save_checkpoint(run.out, {
            **run.header(store, self.name), "episodes": episodes,
            "initial_objects": torch.from_numpy(initial), "scale": torch.from_numpy(agent.scale),
            "trajectories": [torch.from_numpy(t) for t in agent.trajectories],
        })
        return metrics

    def load(self, payload: Mapping[str, Any], spec: Any) -> NearestDemoAgent:
        return NearestDemoAgent(payload["initial_objects"].numpy(),
                                [t.numpy() for t in payload["trajectories"]], payload["scale"].numpy())
