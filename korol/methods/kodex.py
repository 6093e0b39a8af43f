"""KODex (Han et al., 2023): a Koopman operator on ground-truth object states, the paper's
"Koopman Operator w GT" baseline. K is fitted by least squares (eq. 2) on
``lift(robot_state, object_state)`` over the training episodes; a plan is the unlifted rollout
of K from the case's initial robot and object states (a planner: it observes the robot state and
the ground-truth object state).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict
from typing import Any

import numpy as np
import torch
from pydantic import Field

from korol.atomic import write_text
from korol.checkpoint import save_checkpoint
from korol.data.store import Store
from korol.koopman import fit_operator, lift, lifted_dim, one_step_residuals, plan, predict_object
from korol.methods import Agent, FitRun, Method, Observation, Settings, register

__all__ = ["KodexAgent", "KodexMethod", "KodexSettings", "plan_errors"]


class KodexSettings(Settings):
    ridge: float = Field(0.001, ge=0)  # K = A pinv(G + ridge I); the reference: 0


class KodexAgent(Agent):
    """Plans with a fitted K from the measured initial robot and object states."""

    needs = frozenset({"robot_state", "object_state"})

    def __init__(self, K: np.ndarray, n: int, m: int) -> None:
        self.K, self.n, self.m = K, n, m

    def plan_from(self, x0: np.ndarray, o0: np.ndarray, horizon: int) -> np.ndarray:
        """Return the plan ``(horizon + 1, n)`` from initial states x0 (n,) and o0 (m,)."""
        return plan(self.K, np.asarray(x0, np.float64), np.asarray(o0, np.float64), horizon)

    def act(self, observations: Sequence[Observation], steps_left: int) -> np.ndarray:
        now = observations[-1]
        return self.plan_from(now.robot_state, now.object_state, steps_left)

    def watched(self, obs: Observation) -> np.ndarray:
        return np.asarray(obs.object_state, np.float64)

    def predict_watched(self, robot_state: np.ndarray, watched: np.ndarray) -> np.ndarray:
        return predict_object(self.K, robot_state, watched)

    def watched_residuals(self, store: Store) -> list[np.ndarray]:
        return one_step_residuals(self.K, ((store.episode(int(e), "robot_state"), store.episode(int(e), "object_state"))
                                           for e in store.train_episodes))


def plan_errors(agent: KodexAgent, store: Store, episodes) -> np.ndarray:
    """Return the RMS robot-state error of each episode's plan against its demo (E,)."""
    errors = []
    for e in episodes:
        x, o = store.episode(int(e), "robot_state"), store.episode(int(e), "object_state")
        planned = agent.plan_from(x[0], o[0], len(x) - 1)
        errors.append(float(np.sqrt(np.mean((planned - x) ** 2))))
    return np.asarray(errors)


@register
class KodexMethod(Method):
    name = "kodex"
    Settings = KodexSettings

    def fit(self, store: Store, run: FitRun) -> dict[str, float]:
        trajectories = (
            lift(store.episode(int(e), "robot_state").astype(np.float64),
                 store.episode(int(e), "object_state").astype(np.float64))
            for e in store.train_episodes
        )
        K, info = fit_operator(trajectories, ridge=run.settings.ridge, return_info=True)
        n = store.array("robot_state").shape[1]
        m = store.array("object_state").shape[1]
        agent = KodexAgent(K, n, m)
        metrics = {
            "spectral_radius": info.spectral_radius, "condition_number": info.condition_number,
            "rank": info.rank, "lifted_dim": lifted_dim(n, m), "fit_residual_rms": info.residual_rms,
            "train_plan_rms": float(plan_errors(agent, store, store.train_episodes).mean()),
            "val_plan_rms": float(plan_errors(agent, store, store.val_episodes).mean()),
        }
        if run.curves is not None:  # a one-row "curve": the closed-form fit has no epochs
            write_text(run.curves, "epoch,train_plan_rms,val_plan_rms\n"
                       f"0,{metrics['train_plan_rms']},{metrics['val_plan_rms']}\n")
        save_checkpoint(run.out, {**run.header(store, self.name), "n": n, "m": m,
                                  "K": torch.from_numpy(K), "fit": asdict(info)})
        return metrics

    def load(self, payload: Mapping[str, Any], spec: Any) -> KodexAgent:
        return KodexAgent(payload["K"].numpy(), payload["n"], payload["m"])
