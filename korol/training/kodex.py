"""KODex (Han et al., 2023): a Koopman operator on ground-truth object states, the paper's
"Koopman Operator w GT" baseline. K is fitted by least squares (eq. 2) on
``lift(robot_state, object_state)`` over the training episodes; a plan is the unlifted rollout
of K from the case's initial robot and object states.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from korol.atomic import write_text
from korol.checkpoint import provenance, save_checkpoint
from korol.config import Params
from korol.data.store import Store
from korol.koopman import fit_operator, lift, lifted_dim, plan
from korol.tasks.base import TaskEnv
from korol.tasks.registry import TaskSpec
from korol.tracking import Tracker
from korol.training.methods import load_checkpoint

__all__ = ["KodexMethod", "KodexPlanner", "plan_errors"]


class KodexPlanner:
    """Plans with a fitted K from the env's measured initial robot and object states."""

    def __init__(self, K: np.ndarray, n: int, m: int) -> None:
        self.K, self.n, self.m = K, n, m

    def plan_from(self, x0: np.ndarray, o0: np.ndarray, horizon: int) -> np.ndarray:
        """Return the plan ``(horizon + 1, n)`` from initial states x0 (n,) and o0 (m,)."""
        return plan(self.K, np.asarray(x0, np.float64), np.asarray(o0, np.float64), horizon)

    def plan(self, env: TaskEnv, horizon: int) -> np.ndarray:
        return self.plan_from(env.robot_state(), env.object_state(), horizon)


def plan_errors(planner: KodexPlanner, store: Store, episodes) -> np.ndarray:
    """Return the RMS robot-state error of each episode's plan against its demo (E,)."""
    errors = []
    for e in episodes:
        x, o = store.episode(int(e), "robot_state"), store.episode(int(e), "object_state")
        plan = planner.plan_from(x[0], o[0], len(x) - 1)
        errors.append(float(np.sqrt(np.mean((plan - x) ** 2))))
    return np.asarray(errors)


class KodexMethod:
    name = "kodex"

    def fit(self, store: Store, params: Params, out: Path, tracker: Tracker,
            plots_dir: Path | None = None) -> dict[str, float]:
        trajectories = (
            lift(store.episode(int(e), "robot_state").astype(np.float64),
                 store.episode(int(e), "object_state").astype(np.float64))
            for e in store.train_episodes
        )
        K, info = fit_operator(trajectories, ridge=params.train.ridge, return_info=True)
        n = store.array("robot_state").shape[1]
        m = store.array("object_state").shape[1]
        planner = KodexPlanner(K, n, m)
        metrics = {
            "spectral_radius": info.spectral_radius, "condition_number": info.condition_number,
            "rank": info.rank, "lifted_dim": lifted_dim(n, m), "fit_residual_rms": info.residual_rms,
            "train_plan_rms": float(plan_errors(planner, store, store.train_episodes).mean()),
            "val_plan_rms": float(plan_errors(planner, store, store.val_episodes).mean()),
        }
        if plots_dir is not None:  # a one-row "curve": the closed-form fit has no epochs
            write_text(plots_dir / f"{self.name}.csv", 
                "epoch,train_plan_rms,val_plan_rms\n"
                f"0,{metrics['train_plan_rms']},{metrics['val_plan_rms']}\n")
        save_checkpoint(out, {"method": self.name, "task": store.task, **provenance(store), "n": n, "m": m,
                         "K": torch.from_numpy(K), "fit": asdict(info), "ridge": params.train.ridge})
        return metrics

    def load(self, path: Path, spec: TaskSpec) -> KodexPlanner:
        payload = load_checkpoint(path, self.name, spec)
        return KodexPlanner(payload["K"].numpy(), payload["n"], payload["m"])
