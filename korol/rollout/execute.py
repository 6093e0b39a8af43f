"""Carry out a planned robot-state sequence in a task's simulator (DESIGN.md "Execution").

How a plan becomes actions is the task spec's ``actuation``:

* ``pose_tracking`` (Kinova): the adapter's action *is* a robot-state target, tracked by an
  absolute OSC (``korol.tasks.kinova.adapter``), so step t sends the planned state ``plan[t+1]``.
* ``inverse_dynamics`` (ADROIT): a learned controller ``C(x_t, x_t+1) -> a_t`` turns consecutive
  planned states into an action, ``a_t = controller(plan[t], plan[t+1])``.

``execute_plan`` carries out one fixed plan (open loop, as in the paper); ``run_episode`` lets an
agent (``korol.rollout.agent``) act: a planner's plan executed whole or re-planned every k steps, a
policy's chunks one after another.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from korol.errors import KorolError
from korol.rollout.agent import Agent, Observation
from korol.rollout.controller import Controller
from korol.rollout.trigger import Trigger
from korol.tasks.base import Measures, TaskEnv
from korol.tasks.disturbance import Disturbance

__all__ = ["Controller", "Episode", "PlanDiverged", "RecordingEnv", "execute_plan", "observe", "run_episode"]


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
    _check_actuation(spec, controller)
    env.reset(seed)
    history = []
    for t in range(len(plan) - 1):
        action = plan[t + 1] if controller is None else controller(plan[t], plan[t + 1])
        history.append(env.step(np.asarray(action, dtype=np.float64)))
    return history


def observe(env: TaskEnv, agent: Agent) -> Observation:
    """Return what ``agent`` declared it needs of ``env``'s current step, and nothing else
    (the frame is rendered only when it asks for ``rgbd``, at the size it was trained on)."""
    from korol.data.store import rgbd_from_render

    needs = agent.needs
    rgbd = None
    if "rgbd" in needs:
        if agent.image is None or agent.image.size != env.image_size:
            raise KorolError(f"{env.spec.name}: the agent wants {agent.image.size if agent.image else '?'} px "
                             f"frames and the env renders {env.image_size} px")
        rgb, depth = env.render()
        rgbd = rgbd_from_render(rgb, depth, agent.image.depth_clip)
    return Observation(
        robot_state=env.robot_state() if "robot_state" in needs else None,
        object_state=env.object_state() if "object_state" in needs else None,
        rgbd=rgbd,
        goal=env.goal() if "goal" in needs else None,
    )


class RecordingEnv:
    """Delegates to an env and records every state it reaches, after the reset and each step:
    ``rows`` holds ``rgb``, ``depth``, ``robot_state``, ``object_state``, ``goal`` and
    ``measure/<name>``, one entry per state (rollout GIFs, the episode viewer). ``every=k``
    records the reset's state and every k-th step's only (a GIF's frames: each is a render)."""

    def __init__(self, env: TaskEnv, every: int = 1) -> None:
        if every < 1:
            raise KorolError(f"recording every {every} steps: expected 1 or more")
        self._env, self._every, self._steps = env, every, 0
        self.rows: dict[str, list[Any]] = {}

    def __getattr__(self, name: str) -> Any:
        return getattr(self._env, name)

    def _record(self, measures: Measures) -> None:
        rgb, depth = self._env.render()
        for key, value in (("rgb", rgb), ("depth", depth), ("robot_state", self._env.robot_state()),
                           ("object_state", self._env.object_state()), ("goal", self._env.goal()),
                           *((f"measure/{k}", v) for k, v in measures.items())):
            self.rows.setdefault(key, []).append(value)

    def reset(self, seed: int) -> Measures:
        self.rows, self._steps = {}, 0
        measures = self._env.reset(seed)
        self._record(measures)
        return measures

    def step(self, action: np.ndarray) -> Measures:
        measures = self._env.step(action)
        self._steps += 1
        if self._steps % self._every == 0:
            self._record(measures)
        return measures


@dataclass
class Episode:
    """One executed episode: the measures of each step, the first chunk the agent returned
    (an open-loop planner's whole plan), how many times it was asked, the steps at which an
    event trigger made it re-plan, and the seconds each step's decision took (``decide_s``:
    the agent's calls, the trigger's encoding and test, the controller; not the simulator or
    its rendering)."""

    history: list[Measures]
    first_chunk: np.ndarray
    calls: int
    triggered: list[int] = field(default_factory=list)
    decide_s: list[float] = field(default_factory=list)
    disturbance: Disturbance | None = None
    scores: list[float] = field(default_factory=list)  # the trigger's score after each step but the first and last


def run_episode(env: TaskEnv, seed: int, agent: Agent, horizon: int, replan_every: int = 0,
                controller: Controller | None = None, on_act=None,
                disturbance: Disturbance | Callable[[TaskEnv], Disturbance] | None = None,
                trigger: Trigger | None = None) -> Episode:
    """Reset ``env`` to case ``seed`` and let ``agent`` act for ``horizon`` steps.

    Each call's chunk ``(k + 1, n)`` is executed step by step as ``execute_plan`` does (row t and
    t + 1 through the controller, or row t + 1 as the pose target), for its k steps, or only the
    first ``replan_every`` of them when that is set (closed loop: a planner re-plans every k
    steps from what it observes then); then the agent is asked again until the horizon is done.
    ``replan_every = 0`` with a planner is the paper's open loop: one plan, executed whole.
    With a ``trigger`` (``korol.rollout.trigger``) the agent is observed after every step and
    re-plans when what it observes leaves its model's one-step prediction (event-triggered
    re-planning; with ``replan_every`` too, whichever comes first). ``disturbance`` moves the
    task's object or goal before the action of its step (``korol.tasks.disturbance``; a callable
    is given the freshly reset env and returns the case's disturbance).
    An agent with ``history > 1`` is observed after every step; ``on_act`` wraps each call
    (for timing).

    The task's ``commanded_dims`` (the Kinova gripper) continue from the last target at each
    call after the first: the new chunk's change from its row 0 is added to the last target, not
    to the measured value. A gripper holding an object reads an opening of about 0.5 whatever it
    is commanded, and opens only when a target exceeds 0.9; a plan restarted from that reading
    ramps up from 0.5 again at every re-plan and never releases (KODex re-planning every 10 steps:
    0% on toy-relocation and insertion, measured on 10 cases each; with the carry-on 10/10 and 9/10).
    A re-plan that continues the previous plan is unchanged by it.
    """
    from collections import deque

    if replan_every < 0:
        raise KorolError(f"replan_every must be >= 0, got {replan_every}")
    _check_actuation(env.spec, controller)
    env.reset(seed)
    if callable(disturbance):
        disturbance = disturbance(env)
    agent.reset()
    seen: deque[Observation] = deque(maxlen=max(1, agent.history))
    seen.append(observe(env, agent))
    history: list[Measures] = []
    decide = [0.0] * horizon
    clock = time.perf_counter
    watch = trigger.start(agent, seen[-1]) if trigger is not None else None
    carried = list(env.spec.commanded_dims) if env.spec.actuation == "pose_tracking" else []
    first, calls, t, last_target, triggered = None, 0, 0, None, []
    while t < horizon:
        def act() -> np.ndarray:
            return agent.act(list(seen), horizon - t)

        began = clock()
        chunk = _checked_chunk(env.spec, act() if on_act is None else on_act(act), horizon - t, t)
        decide[t] += clock() - began
        if carried and last_target is not None:
            chunk[:, carried] += last_target[carried] - chunk[0, carried]
        calls += 1
        first = chunk if first is None else first
        steps = len(chunk) - 1 if not replan_every else min(len(chunk) - 1, replan_every)
        for k in range(steps):
            if disturbance is not None and t + k == disturbance.step:
                env.set_disturbed_value(env.disturbed_value() + np.asarray(disturbance.offset))
            began = clock()
            action = chunk[k + 1] if controller is None else controller(chunk[k], chunk[k + 1])
            decide[t + k] += clock() - began
            history.append(env.step(np.asarray(action, dtype=np.float64)))
            last = t + k + 1 == horizon
            if agent.history > 1 or (k == steps - 1 and not last) or (watch is not None and not last):
                seen.append(observe(env, agent))
            if watch is not None and not last:
                began = clock()
                fired = watch.fired(seen[-1])
                decide[t + k] += clock() - began
                if fired and k < steps - 1:  # re-plan now from what it sees
                    triggered.append(t + k + 1)
                    steps = k + 1
                    break
        last_target = chunk[steps]
        t += steps
    return Episode(history, first, calls, triggered, decide, disturbance, watch.scores if watch is not None else [])


def _check_actuation(spec, controller: Controller | None) -> None:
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


def _checked_chunk(spec, chunk: np.ndarray, steps_left: int, t: int) -> np.ndarray:
    chunk = np.asarray(chunk, dtype=np.float64)
    if chunk.ndim != 2 or chunk.shape[1] != spec.robot_state_dim or not 2 <= len(chunk) <= steps_left + 1:
        raise KorolError(f"{spec.name}: an agent must return robot states (k+1, {spec.robot_state_dim}) "
                         f"with 1 <= k <= {steps_left} at step {t}, got {chunk.shape}")
    if not np.all(np.isfinite(chunk)):
        raise PlanDiverged(f"{spec.name}: the plan has non-finite values at step {t}")
    return chunk
