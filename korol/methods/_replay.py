"""What the two trivial references share (``mean_plan``, ``nearest_demo``): they replay demo
robot-state trajectories, fitted to the horizon.

On easy case ranges a replay of the demos already succeeds (``../shared/notes/adroit.md``: on the
env's door range the mean demo plan succeeds 97-99% of the time, the nearest demo 99.5-100%).
Both plan robot states, as every method does, so ``evaluate`` executes them through the same
controller or pose tracking on the same cases.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from korol.atomic import write_text
from korol.data.store import Store

__all__ = ["fit_length", "rms", "trajectories", "write_curve"]


def fit_length(trajectory: np.ndarray, horizon: int) -> np.ndarray:
    """Return the first ``horizon + 1`` rows of a trajectory, holding its last row if shorter."""
    if len(trajectory) >= horizon + 1:
        return trajectory[: horizon + 1].copy()
    pad = np.repeat(trajectory[-1:], horizon + 1 - len(trajectory), axis=0)
    return np.concatenate([trajectory, pad])


def trajectories(store: Store, episodes) -> list[np.ndarray]:
    """Return the robot-state trajectories (float64) of the store's ``episodes``."""
    return [store.episode(int(e), "robot_state").astype(np.float64) for e in episodes]


def rms(plan: np.ndarray, demo: np.ndarray) -> float:
    """Return the RMS of a plan, fitted to the demo's length, against the demo."""
    return float(np.sqrt(np.mean((fit_length(plan, len(demo) - 1) - demo) ** 2)))


def write_curve(curves: Path | None, val_plan_rms: float) -> None:
    """Write a one-row "curve", as KODex's: nothing is trained over epochs."""
    if curves is not None:
        write_text(curves, f"epoch,val_plan_rms\n0,{val_plan_rms}\n")
