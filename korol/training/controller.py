"""Fitting the inverse-dynamics controller on a store's consecutive robot-state pairs."""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from korol.data.store import Store
from korol.models.controller import InverseDynamics
from korol.tasks.base import TaskEnv

__all__ = ["ControllerFit", "controller_pairs", "fit_controller", "replay_success"]


def controller_pairs(store: Store, episodes: Sequence[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return (x_t, x_t+1, a_t) stacked over ``episodes``: ``(P, n), (P, n), (P, a)`` float32.

    Pairs never cross an episode end; the padded action of each episode's last frame is unused.
    """
    xs, xn, acts = [], [], []
    for e in episodes:
        states, actions = store.episode(int(e), "robot_state"), store.episode(int(e), "action")
        xs.append(states[:-1])
        xn.append(states[1:])
        acts.append(actions[:-1])
    return np.concatenate(xs), np.concatenate(xn), np.concatenate(acts)


@dataclass
class ControllerFit:
    """A fitted controller and its per-epoch losses (standardised MSE)."""

    model: InverseDynamics
    history: list[dict[str, float]] = field(default_factory=list)
    best_epoch: int = 0

    @property
    def best_val_loss(self) -> float:
        return self.history[self.best_epoch]["val_loss"]


def _mse(model: InverseDynamics, x: torch.Tensor, xn: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    target = (a - model.action_mean) / model.action_std
    return torch.mean((model.forward_normalised(x, xn) - target) ** 2)


def fit_controller(
    store: Store,
    *,
    epochs: int,
    batch_size: int,
    lr: float,
    patience: int,
    seed: int,
    widths: tuple[int, ...] = (4, 4, 2),
) -> ControllerFit:
    """Return the controller fitted on the store's training episodes, early-stopped on validation.

    Adam on the standardised MSE; the state and action standardisation comes from the store's
    training-split stats. The weights of the epoch with the lowest validation loss are kept.
    """
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    train = [torch.from_numpy(v) for v in controller_pairs(store, store.train_episodes)]
    val = [torch.from_numpy(v) for v in controller_pairs(store, store.val_episodes)]
    n, a = train[0].shape[1], train[2].shape[1]
    model = InverseDynamics(n, a, widths)
    s, act = store.stats("robot_state"), store.stats("action")
    model.set_normalisation(s["mean"], s["std"], act["mean"], act["std"])
    optimiser = torch.optim.Adam(model.parameters(), lr=lr)
    fit = ControllerFit(model)
    best_state, best, since = copy.deepcopy(model.state_dict()), float("inf"), 0
    for epoch in range(epochs):
        model.train()
        order = torch.randperm(train[0].shape[0], generator=gen)
        total = 0.0
        for start in range(0, len(order), batch_size):
            idx = order[start:start + batch_size]
            loss = _mse(model, *(v[idx] for v in train))
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            total += loss.item() * len(idx)
        model.eval()
        with torch.no_grad():
            val_loss = float(_mse(model, *val))
        fit.history.append({"epoch": epoch, "train_loss": total / len(order), "val_loss": val_loss})
        if val_loss < best:
            best, since, fit.best_epoch = val_loss, 0, epoch
            best_state = copy.deepcopy(model.state_dict())
        else:
            since += 1
            if since >= patience:
                break
    model.load_state_dict(best_state)
    model.eval()
    return fit


def replay_success(
    env: TaskEnv,
    store: Store,
    episodes: Sequence[int],
    model: InverseDynamics,
    controller_state: str = "predicted",
) -> list[bool]:
    """Return, per episode, whether executing its *recorded* robot states through the controller
    meets the task's rule (``predicted``: the controller sees the recorded current state;
    ``measured``: the simulator's)."""
    from korol.rollout.controller import make_policy_controller
    from korol.rollout.execute import execute_plan

    outcomes = []
    for e in episodes:
        plan = store.episode(int(e), "robot_state").astype(np.float64)
        controller = make_policy_controller(env, model, controller_state)
        history = execute_plan(env, int(store.episode_seeds[int(e)]), plan, controller=controller)
        outcomes.append(bool(env.success(history)))
    return outcomes


def train_task_controller(spec: Any, store: Store, cfg: Any, seed: int, tracker: Any) -> tuple[ControllerFit, dict[str, Any]]:
    """What ``train-controller`` does on an inverse-dynamics task: fit the controller with the
    ``train_controller`` settings ``cfg``, log its curves, replay the validation demos through it
    with the predicted and the measured state; return the fit and the metrics summary."""
    fit = fit_controller(store, epochs=cfg.epochs, batch_size=cfg.batch_size, lr=cfg.lr,
                         patience=cfg.patience, seed=seed)
    for row in fit.history:
        tracker.log_metrics({"train_loss": row["train_loss"], "val_loss": row["val_loss"]}, step=row["epoch"])
    with spec.make_env(image_size=16) as env:
        replay = {mode: replay_success(env, store, store.val_episodes, fit.model, mode)
                  for mode in ("predicted", "measured")}
    summary = {
        "task": spec.name, "kind": "inverse_dynamics", "epochs_run": len(fit.history),
        "best_epoch": fit.best_epoch, "train_loss": fit.history[fit.best_epoch]["train_loss"],
        "val_loss": fit.best_val_loss,
        **{f"replay_success_{m}": float(np.mean(r)) for m, r in replay.items()},
        "replay_episodes": len(store.val_episodes),
    }
    tracker.log_metrics({k: v for k, v in summary.items() if isinstance(v, float)})
    return fit, summary
