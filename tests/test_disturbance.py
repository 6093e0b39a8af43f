"""Disturbances (``korol.tasks.disturbance``) and event-triggered re-planning
(``korol.rollout.trigger``): on a toy task whose planner is exact, a moved goal must trigger
one re-plan that recovers the case, and nothing must trigger when nothing moves; on the real
tasks, the draw is seeded by the case alone and the moved quantity is what the states show."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pytest

from korol.errors import KorolError
from korol.rollout.agent import Agent, Observation
from korol.rollout.execute import run_episode
from korol.rollout.trigger import Trigger
from korol.tasks.base import TaskEnv
from korol.tasks.disturbance import Disturbance, DisturbanceSpec, case_disturbance, draw_disturbance
from korol.tasks.registry import CameraSpec, TaskSpec

HORIZON = 30
SPEC = TaskSpec(name="toy-reach", suite="kinova", robot_state_dim=1, object_state_dim=1, goal_dim=0,
                action_dim=1, horizon=HORIZON, camera=CameraSpec(), actuation="pose_tracking",
                expert="none", success_rule="final |x - goal| < 0.02", adapter="tests:none")


class ReachEnv(TaskEnv):
    """A point that goes where it is told; the object state is the goal it must end at."""

    disturbance = DisturbanceSpec("goal", window=(8, 8), magnitude=((0.5, 0.5),), bounds=((-1.0, 1.0),))

    def __init__(self) -> None:
        super().__init__(SPEC)

    def reset(self, seed: int):
        self.x, self.g = 0.0, float(np.random.default_rng(seed).uniform(-0.4, 0.4))
        return self.measures()

    def measures(self):
        return {"error": abs(self.x - self.g)}

    def step(self, action):
        self.x = float(action[0])
        return self.measures()

    def robot_state(self):
        return np.array([self.x])

    def object_state(self):
        return np.array([self.g])

    def disturbed_value(self):
        return np.array([self.g])

    def set_disturbed_value(self, value):
        self.g = float(value[0])

    def success(self, history):
        return history[-1]["error"] < 0.02

    observation = render = get_state = set_state = serialize = None


class ExactPlanner(Agent):
    """Plans x halfway to the goal each step (exact for this task); predicts the goal stays."""

    needs = frozenset({"robot_state", "object_state"})

    def act(self, observations: Sequence[Observation], steps_left: int) -> np.ndarray:
        now = observations[-1]
        x, g = float(now.robot_state[0]), float(now.object_state[0])
        return np.array([[g + (x - g) * 0.5 ** k] for k in range(steps_left + 1)])

    def watched(self, obs: Observation) -> np.ndarray:
        return np.asarray(obs.object_state, np.float64)

    def predict_watched(self, robot_state: np.ndarray, watched: np.ndarray) -> np.ndarray:
        return watched


def _trigger() -> Trigger:
    # the demos' one-step residuals: the goal never moves, up to a measurement noise of 1 mm
    rng = np.random.default_rng(0)
    return Trigger.calibrate([rng.normal(0, 1e-3, size=(HORIZON, 1)) for _ in range(20)], quantile=0.999)


def test_the_trigger_replans_once_after_a_move_and_recovers_where_open_loop_fails() -> None:
    env, agent, trigger = ReachEnv(), ExactPlanner(), _trigger()
    moved = case_disturbance(3, HORIZON)
    open_loop = run_episode(env, 3, agent, HORIZON, disturbance=moved)
    assert open_loop.calls == 1 and not env.success(open_loop.history)
    event = run_episode(env, 3, agent, HORIZON, disturbance=moved, trigger=trigger)
    step = event.disturbance.step
    assert event.triggered == [step + 1]  # the first observation after the move
    assert event.calls == 2 and env.success(event.history)
    assert abs(event.disturbance.offset[0]) == pytest.approx(0.5)
    assert len(event.decide_s) == HORIZON and all(s >= 0 for s in event.decide_s)


def test_a_threshold_from_the_planners_own_runs_is_that_quantile_of_their_scores() -> None:
    env, agent, trigger = ReachEnv(), ExactPlanner(), _trigger()
    silent = Trigger(trigger.scale, float("inf"), 0.5)
    moved = run_episode(env, 3, agent, HORIZON, disturbance=case_disturbance(3, HORIZON), trigger=silent)
    # a score after every step but the first (nothing to compare) and the last (nothing left to plan)
    assert moved.triggered == [] and len(moved.scores) == HORIZON - 2
    step = moved.disturbance.step  # moved before step's action: seen after it, scores[step - 1]
    assert moved.scores[step - 1] > 100 and max(moved.scores[:step - 1] + moved.scores[step + 1:]) == 0
    raised = silent.with_threshold(np.array([1.0, 2.0, 3.0]), "executions")
    assert raised.threshold == 2.0 and raised.calibration == "executions" and raised.scale is silent.scale


def test_nothing_triggers_when_nothing_moves() -> None:
    env, agent = ReachEnv(), ExactPlanner()
    for seed in range(5):
        episode = run_episode(env, seed, agent, HORIZON, trigger=_trigger())
        assert episode.triggered == [] and episode.calls == 1 and env.success(episode.history)


def test_every_k_replanning_also_recovers_but_asks_more_often() -> None:
    env, agent = ReachEnv(), ExactPlanner()
    episode = run_episode(env, 3, agent, HORIZON, replan_every=10, disturbance=case_disturbance(3, HORIZON))
    assert episode.calls == 3 and env.success(episode.history) and episode.triggered == []


def test_the_draw_is_the_case_seeds_and_stays_in_bounds() -> None:
    spec = DisturbanceSpec("x", window=(2, 9), magnitude=((0.1, 0.2), (0.3, 0.3)), bounds=((-1, 1), (0.0, 0.5)))
    a = draw_disturbance(spec, 7, np.array([0.95, 0.1]), 20)
    assert a == draw_disturbance(spec, 7, np.array([0.95, 0.1]), 20)
    assert a != draw_disturbance(spec, 8, np.array([0.95, 0.1]), 20)
    assert 2 <= a.step <= 9
    assert a.offset[0] < 0 and a.offset[1] == pytest.approx(0.3)  # only one sign stays inside
    for seed in range(50):
        d = draw_disturbance(spec, seed, np.array([0.0, 0.25]), 20)
        assert 0.1 <= abs(d.offset[0]) <= 0.2 and 0.0 <= 0.25 + d.offset[1] <= 0.5
    with pytest.raises(KorolError, match="past the horizon"):
        draw_disturbance(spec, 0, np.zeros(2), 9)
    assert Disturbance(3, (0.1,)).to_dict() == {"step": 3, "offset": [0.1]}


def test_a_planner_that_predicts_nothing_cannot_be_watched() -> None:
    class Blind(Agent):
        needs = frozenset({"robot_state"})

    with pytest.raises(KorolError, match="predicts nothing"):
        _trigger().start(Blind(), Observation(robot_state=np.zeros(1)))


@pytest.mark.parametrize("task", ["door", "tool", "relocation", "reorientation", "toy-relocation", "pickup", "insertion"])
def test_each_task_moves_what_its_disturbance_names(task: str) -> None:
    from korol.tasks.registry import get_task

    spec = get_task(task)
    with spec.make_env(distribution="paper") as env:
        env.reset(100_001)
        value, objects, goal = env.disturbed_value(), env.object_state(), env.goal()
        moved = draw_disturbance(env.disturbance, 100_001, value, spec.horizon)
        lows, highs = np.array(env.disturbance.bounds).T
        assert np.all(lows - 1e-9 <= value + moved.offset) and np.all(value + moved.offset <= highs + 1e-9)
        env.set_disturbed_value(value + np.asarray(moved.offset))
        np.testing.assert_allclose(env.disturbed_value(), value + np.asarray(moved.offset), atol=1e-9)
        # the methods see it: the object state (KODex) or the goal (the image agents' input) changes
        changed = np.abs(env.object_state() - objects).max() + (np.abs(env.goal() - goal).max() if goal.size else 0)
        assert changed > 0.02
