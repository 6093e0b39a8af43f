"""Carry out a planned robot-state sequence in a task's simulator (DESIGN.md "Execution").

How a plan becomes actions is the task spec's ``actuation``:

* ``pose_tracking`` (Kinova): the adapter's action *is* a robot-state target, tracked by an
  absolute OSC (``korol.tasks.kinova.adapter``), so step t sends the planned state ``plan[t+1]``.
* ``inverse_dynamics`` (ADROIT): a learned controller ``C(x_t, x_t+1) -> a_t`` turns consecutive
  planned states into an action, ``a_t = controller(plan[t], plan[t+1])``.

Execution is open loop, as in the paper: the plan is fixed before the first step.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from korol.errors import KorolError
from korol.tasks.base import Measures, TaskEnv

__all__ = ["Controller", "PlanDiverged", "execute_closed_loop", "execute_plan"]

Controller = Callable[[np.ndarray, np.ndarray], np.ndarray]


class PlanDiverged(KorolError):
    """A plan holds non-finite values (the Koopman rollout blew up): the case fails."""


def execute_plan(env: TaskEnv, seed: int, plan: np.ndarray,
                 controller: Controller | None = None) -> list[Measures]:
    """Return the measures of each step after resetting ``env`` to ``seed`` and executing ``plan``.

    ``plan`` is ``(T+1, n)``: the planned robot states from the initial one, so T steps are taken.
    Pass the result to ``env.success``.
    """
    spec = env.spec
    plan = np.asarray(plan, dtype=np.float64)
    if plan.ndim != 2 or plan.shape[1] != spec.robot_state_dim or len(plan) < 2:
        raise KorolError(f"{spec.name}: a plan must have shape (T+1, {spec.robot_state_dim}) "
                         f"with T >= 1, got {plan.shape}")
    if not np.all(np.isfinite(plan)):
        raise PlanDiverged(f"{spec.name}: the plan has non-finite values")
    if spec.actuation == "inverse_dynamics":
        if controller is None:
            raise KorolError(f"{spec.name}: actuation is inverse_dynamics, so executing a plan "
                             "needs a controller C(x_t, x_t+1) -> a_t (train-controller makes one)")
    elif spec.actuation == "pose_tracking":
        if controller is not None:
            raise KorolError(f"{spec.name}: actuation is pose_tracking (the planned states are the "
                             "actions); pass no controller")
    else:
        raise KorolError(f"{spec.name}: unknown actuation {spec.actuation!r}")

    env.reset(seed)
    history = []
    for t in range(len(plan) - 1):
        action = plan[t + 1] if controller is None else controller(plan[t], plan[t + 1])
        history.append(env.step(np.asarray(action, dtype=np.float64)))
    return history


def execute_closed_loop(env: TaskEnv, seed: int, planner, horizon: int, replan_every: int,
                        controller: Controller | None = None) -> list[Measures]:
    """Return the measures of each step of a closed-loop run: every ``replan_every`` steps the
    planner plans the rest of the horizon again from the env's *current* frame and measured
    robot state (KOROL re-encodes the image; KODex re-reads the object state), and the next
    ``replan_every`` steps of that plan are executed as ``execute_plan`` would.

    None of the reference implementations has this; ``replan_every >= horizon`` is open loop.
    """
    if replan_every < 1:
        raise KorolError(f"replan_every must be >= 1, got {replan_every}")
    env.reset(seed)
    history: list[Measures] = []
    t = 0
    while t < horizon:
        plan = np.asarray(planner.plan(env, horizon - t), dtype=np.float64)
        if not np.all(np.isfinite(plan)):
            raise PlanDiverged(f"{env.spec.name}: the plan diverged (non-finite) at step {t}")
        for k in range(min(replan_every, horizon - t)):
            action = plan[k + 1] if controller is None else controller(plan[k], plan[k + 1])
            history.append(env.step(np.asarray(action, dtype=np.float64)))
        t += replan_every
    return history
