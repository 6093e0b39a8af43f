"""Trivial references: what a success rate must beat before it says anything about a method.

On easy case ranges a replay of the demos already succeeds (``../shared/notes/adroit.md``: on the
env's door range the mean demo plan succeeds 97-99% of the time, the nearest demo 99.5-100%).
Both references plan robot states, as every method does, so ``evaluate`` executes them through
the same controller or pose tracking on the same cases:

* ``mean-plan``: the mean of the training demos' robot-state trajectories, whatever the case;
* ``nearest-demo``: the robot-state trajectory of the training demo whose ground-truth initial
  object state is nearest to the case's (Euclidean, each dimension divided by its standard
  deviation over the training frames; dimensions that never vary are left out). It reads the
  ground-truth object state, as KODex does.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from korol.atomic import write_text
from korol.checkpoint import provenance, save_checkpoint
from korol.config import Params
from korol.data.store import Store
from korol.tasks.base import TaskEnv
from korol.tasks.registry import TaskSpec
from korol.tracking import Tracker
from korol.training.methods import load_checkpoint

__all__ = ["MeanPlanMethod", "NearestDemoMethod", "fit_length"]


def fit_length(trajectory: np.ndarray, horizon: int) -> np.ndarray:
    """Return the first ``horizon + 1`` rows of a trajectory, holding its last row if shorter."""
    if len(trajectory) >= horizon + 1:
        return trajectory[: horizon + 1].copy()
    pad = np.repeat(trajectory[-1:], horizon + 1 - len(trajectory), axis=0)
    return np.concatenate([trajectory, pad])


def _trajectories(store: Store, episodes) -> list[np.ndarray]:
    return [store.episode(int(e), "robot_state").astype(np.float64) for e in episodes]


def _rms(plan: np.ndarray, demo: np.ndarray) -> float:
    return float(np.sqrt(np.mean((fit_length(plan, len(demo) - 1) - demo) ** 2)))


def _write_curve(plots_dir: Path | None, name: str, val_plan_rms: float) -> None:
    if plots_dir is not None:  # a one-row "curve", as KODex's: nothing is trained over epochs
        write_text(plots_dir / f"{name}.csv", f"epoch,val_plan_rms\n0,{val_plan_rms}\n")


class MeanPlanPlanner:
    """Plans the mean demo trajectory for every case."""

    def __init__(self, mean: np.ndarray) -> None:
        self.mean = mean

    def plan(self, env: TaskEnv, horizon: int) -> np.ndarray:
        return fit_length(self.mean, horizon)


class MeanPlanMethod:
    name = "mean-plan"

    def fit(self, store: Store, params: Params, out: Path, tracker: Tracker,
            plots_dir: Path | None = None) -> dict[str, float]:
        train = _trajectories(store, store.train_episodes)
        length = max(len(t) for t in train)
        mean = np.mean([fit_length(t, length - 1) for t in train], axis=0)
        val = _trajectories(store, store.val_episodes)
        metrics = {"val_plan_rms": float(np.mean([_rms(mean, x) for x in val])),
                   "train_episodes": len(train)}
        _write_curve(plots_dir, self.name, metrics["val_plan_rms"])
        save_checkpoint(out, {"method": self.name, "task": store.task, **provenance(store),
                              "mean": torch.from_numpy(mean)})
        return metrics

    def load(self, path: Path, spec: TaskSpec) -> MeanPlanPlanner:
        return MeanPlanPlanner(load_checkpoint(path, self.name, spec)["mean"].numpy())


class NearestDemoPlanner:
    """Plans the trajectory of the demo whose (scaled) initial object state is nearest."""

    def __init__(self, initial_objects: np.ndarray, trajectories: list[np.ndarray],
                 scale: np.ndarray) -> None:
        self.initial_objects, self.trajectories, self.scale = initial_objects, trajectories, scale

    def nearest(self, object_state: np.ndarray) -> int:
        """Return the index of the demo nearest to an initial object state (m,)."""
        d = (self.initial_objects - np.asarray(object_state, np.float64)) * self.scale
        return int(np.argmin(np.einsum("ij,ij->i", d, d)))

    def plan(self, env: TaskEnv, horizon: int) -> np.ndarray:
        return fit_length(self.trajectories[self.nearest(env.object_state())], horizon)


def _scale(store: Store) -> np.ndarray:
    """Return 1/std per object-state dimension over the training frames (0 where constant)."""
    std = np.asarray(store.stats("object_state")["std"], np.float64)
    return np.where(std > 1e-9, 1.0 / np.maximum(std, 1e-9), 0.0)


class NearestDemoMethod:
    name = "nearest-demo"

    def fit(self, store: Store, params: Params, out: Path, tracker: Tracker,
            plots_dir: Path | None = None) -> dict[str, float]:
        episodes = [int(e) for e in store.train_episodes]
        initial = np.array([store.episode(e, "object_state")[0] for e in episodes], np.float64)
        planner = NearestDemoPlanner(initial, _trajectories(store, episodes), _scale(store))
        errors = []
        for e in store.val_episodes:
            x = store.episode(int(e), "robot_state").astype(np.float64)
            nearest = planner.nearest(store.episode(int(e), "object_state")[0])
            errors.append(_rms(planner.trajectories[nearest], x))
        metrics = {"val_plan_rms": float(np.mean(errors)), "train_episodes": len(episodes)}
        _write_curve(plots_dir, self.name, metrics["val_plan_rms"])
        save_checkpoint(out, {
            "method": self.name, "task": store.task, **provenance(store), "episodes": episodes,
            "initial_objects": torch.from_numpy(initial), "scale": torch.from_numpy(planner.scale),
            "trajectories": [torch.from_numpy(t) for t in planner.trajectories],
        })
        return metrics

    def load(self, path: Path, spec: TaskSpec) -> NearestDemoPlanner:
        p = load_checkpoint(path, self.name, spec)
        return NearestDemoPlanner(p["initial_objects"].numpy(), [t.numpy() for t in p["trajectories"]],
                                  p["scale"].numpy())
