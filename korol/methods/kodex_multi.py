"""KODex across tasks: one Koopman operator on the ground-truth object states of several tasks,
as the reference's multi-task KODex does it (hychen-naza/KOROL
``Koopman_operator_multi_task_training.py``): ground-truth object states of different sizes
cannot share one lift, so each task's object state goes through a fixed random linear map
(an untrained ``nn.Linear``, seeded, in the reference) into ``object_size`` dims; robot states are
zero-padded into the tasks' union of joints (``korol.data.multi``); one K is fitted by least
squares on all tasks' training episodes.

Departures: the reference feeds its multi-task KODex a shorter object state per task (door: the
handle position; tool: position, orientation and nail goal; relocation and pen: position and
orientation); here each task's full ground-truth object state (``TaskSpec.object_state_dim``,
velocities included, as single-task KODex sees it) is projected. The projection is drawn from
numpy's generator (``projection_seed`` + the task's position) with ``nn.Linear``'s default
bounds, +-1/sqrt(m) for weights and bias.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
from pydantic import Field

from korol.atomic import write_text
from korol.checkpoint import save_checkpoint
from korol.koopman import fit_operator, lift, plan
from korol.methods import Agent, FitRun, Method, Observation, Settings, register

__all__ = ["KodexMultiAgent", "KodexMultiMethod", "KodexMultiSettings", "projection"]


class KodexMultiSettings(Settings):
    ridge: float = Field(0.001, ge=0)  # K = A pinv(G + ridge I); the reference: 0
    tasks: tuple[str, ...] = Field(min_length=2)
    object_size: int = Field(8, gt=0)  # the shared object dims (the reference: 8)
    projection_seed: int = Field(100, ge=0)  # the reference: 100


def projection(m: int, size: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Return a fixed random linear map (W (size, m), b (size,)) with nn.Linear's default bounds."""
    rng = np.random.default_rng(seed)
    bound = 1.0 / np.sqrt(m)
    return rng.uniform(-bound, bound, (size, m)), rng.uniform(-bound, bound, size)


class KodexMultiAgent(Agent):
    """One task's view of the multi-task KODex: pad the robot state, project the object state."""

    needs = frozenset({"robot_state", "object_state"})

    def __init__(self, K: np.ndarray, joints: np.ndarray, n: int, W: np.ndarray, b: np.ndarray) -> None:
        self.K, self.joints, self.n, self.W, self.b = K, np.asarray(joints), n, W, b

    def act(self, observations: Sequence[Observation], steps_left: int) -> np.ndarray:
        now = observations[-1]
        x = np.zeros(self.n)
        x[self.joints] = now.robot_state
        o = self.W @ np.asarray(now.object_state, np.float64) + self.b
        return plan(self.K, x, o, steps_left)[:, self.joints]


@register
class KodexMultiMethod(Method):
    name = "kodex-multi"
    Settings = KodexMultiSettings

    def fit(self, store: Any, run: FitRun) -> dict[str, float]:
        from korol.data.multi import require_multi

        store = require_multi(store, run.variant)
        cfg = run.settings
        robot = store.read("robot_state").astype(np.float64)
        maps, trajectories, per_task = {}, [], {}
        for k, single in enumerate(store.stores):
            m = single.array("object_state").shape[1]
            W, b = projection(m, cfg.object_size, cfg.projection_seed + k)
            maps[single.task] = {"W": torch.from_numpy(W), "b": torch.from_numpy(b)}
            first = int(np.flatnonzero(store.episode_task == k)[0])
            for e in single.train_episodes:
                rows = slice(int(store.episode_starts[first + e]), int(store.episode_ends[first + e]))
                o = single.episode(int(e), "object_state").astype(np.float64) @ W.T + b
                trajectories.append(lift(robot[rows], o))
            per_task[single.task] = len(single.train_episodes)
        K, info = fit_operator(trajectories, ridge=cfg.ridge, return_info=True)
        metrics = {"train_episodes": float(sum(per_task.values())), "condition_number": info.condition_number,
                   "spectral_radius": info.spectral_radius, "rank": float(info.rank)}
        for k, single in enumerate(store.stores):  # each task's held-out plan error, its own joints
            agent = KodexMultiAgent(K, store.joint_index[single.task], robot.shape[1],
                                    maps[single.task]["W"].numpy(), maps[single.task]["b"].numpy())
            errors = []
            for e in single.val_episodes:
                x, o = single.episode(int(e), "robot_state"), single.episode(int(e), "object_state")
                planned = agent.act([Observation(robot_state=x[0].astype(np.float64), object_state=o[0])], len(x) - 1)
                errors.append(np.sqrt(np.mean((planned - x) ** 2)))
            metrics[f"{single.task}_val_plan_rms"] = float(np.mean(errors))
        if run.curves is not None:  # a one-row "curve": the closed-form fit has no epochs
            names = [f"{t}_val_plan_rms" for t in store.tasks]
            write_text(run.curves, ",".join(["epoch", *names]) + "\n" + ",".join(["0", *(str(metrics[n]) for n in names)]) + "\n")
        save_checkpoint(run.out, {**run.header(store, self.name), "K": torch.from_numpy(K), "n": robot.shape[1],
                                  "m": cfg.object_size, "projections": maps, "multi_task": store.describe()})
        return metrics

    def load(self, payload: Mapping[str, Any], spec: Any) -> KodexMultiAgent:
        from korol.data.multi import task_layout

        joints, n, _ = task_layout(payload, spec.name)
        p = payload["projections"][spec.name]
        return KodexMultiAgent(payload["K"].double().numpy(), joints, n, p["W"].double().numpy(),
                               p["b"].double().numpy())


