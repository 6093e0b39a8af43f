"""The inverse-dynamics controller at run time: how a planned pair of robot states becomes an
action (ADROIT's ``actuation: inverse_dynamics``; ``korol.training.controller`` trains it)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from korol.models.controller import InverseDynamics
from korol.tasks.base import TaskEnv

__all__ = ["Controller", "make_policy_controller"]

Controller = Callable[[np.ndarray, np.ndarray], np.ndarray]


def make_policy_controller(env: TaskEnv, model: InverseDynamics, controller_state: str):
    """Return ``(x_plan_t, x_plan_t+1) -> a_t`` using the planned or the measured current state."""
    if controller_state == "predicted":
        return model.act
    if controller_state == "measured":
        return lambda x_t, x_next: model.act(env.robot_state(), x_next)
    raise ValueError(f"controller_state must be 'predicted' or 'measured', got {controller_state!r}")
