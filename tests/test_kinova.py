"""The Kinova tasks in robosuite: contract, scripted experts, plan execution, lazy imports."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from korol.errors import KorolError
from korol.tasks import get_task, list_tasks

KINOVA_TASKS = ("toy-relocation", "pickup", "insertion")
ALL_TASKS = ("door", "insertion", "pickup", "relocation", "reorientation", "tool", "toy-relocation")


# -- without a simulator ------------------------------------------------------------------------
def test_unknown_task_lists_all_seven():
    assert list_tasks() == sorted(ALL_TASKS)
    with pytest.raises(KorolError) as err:
        get_task("nope")
    message = str(err.value)
    assert "nope" in message and "\n" not in message
    for name in ALL_TASKS:
        assert name in message


def test_registering_kinova_tasks_imports_no_simulator():
    code = ("import sys; from korol.tasks import get_task; get_task('insertion'); "
            "print('robosuite' in sys.modules, 'mujoco' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]


@pytest.mark.parametrize("name", KINOVA_TASKS)
def test_spec(name):
    spec = get_task(name)
    assert spec.suite == "kinova" and spec.actuation == "pose_tracking"
    assert spec.robot_state_dim == spec.action_dim == 7 and spec.goal_dim == 0
    assert len(spec.robot_state_names) == 7
    assert len(spec.object_state_names) == spec.object_state_dim
    assert spec.expert == "scripted"


def test_success_rules_on_measures():
    from korol.tasks.kinova import rules

    toy = {"toy_offset": 0.01, "toy_height": 0.025, "toy_speed": 0.0, "gripper_opening": 0.99,
           "toy_gripper_contact": 0.0}
    assert rules.toy_released_in_target(toy)
    assert not rules.toy_released_in_target({**toy, "toy_offset": 0.2})
    assert not rules.toy_released_in_target({**toy, "gripper_opening": 0.5})
    assert not rules.toy_released_in_target({**toy, "toy_gripper_contact": 1.0})
    lifted = {"lift": 0.15, "handle_contact": 1.0, "gripper_opening": 0.2}
    assert rules.pickup_success([lifted] * 5)
    assert not rules.pickup_success([lifted] * 4)  # too short to have held it
    assert not rules.pickup_success([lifted] * 4 + [{**lifted, "lift": 0.05}])
    cube = {"cube_offset": 0.0, "cube_depth": 0.04, "gripper_opening": 0.99,
            "cube_gripper_contact": 0.0}
    assert rules.cube_in_sorter(cube)
    assert not rules.cube_in_sorter({**cube, "cube_depth": -0.01})
    assert not rules.cube_in_sorter({**cube, "cube_offset": 0.1})


# -- in robosuite ---------------------------------------------------------------------------------
@pytest.fixture(scope="module", params=KINOVA_TASKS)
def env(request):
    env = get_task(request.param).make_env(image_size=64)
    yield env
    env.close()


def _expert_episode(env, seed, steps=None, expert_seed=None):
    """Run the scripted expert; return (measures history, robot states (T+1, 7), actions)."""
    from korol.experts import make_expert

    expert = make_expert(env.spec)
    if expert_seed is None:
        env.reset(seed)
        expert.reset(env, seed)
    else:  # plan for another case's layout, act in this one's
        env.reset(expert_seed)
        expert.reset(env, expert_seed)
        env.reset(seed)
    states, actions, history = [env.robot_state()], [], []
    for _ in range(steps or env.spec.horizon):
        actions.append(expert.act(env))
        history.append(env.step(actions[-1]))
        states.append(env.robot_state())
    return history, np.array(states), np.array(actions)


@pytest.mark.sim
def test_contract(env):
    spec = env.spec
    m0 = env.reset(7)
    x0, o0, s0 = env.robot_state(), env.object_state(), env.get_state()
    assert x0.shape == (spec.robot_state_dim,) and o0.shape == (spec.object_state_dim,)
    assert env.goal().shape == (0,)
    assert env.observation().shape == (spec.robot_state_dim + spec.object_state_dim,)
    assert 0.0 <= x0[6] <= 1.0
    assert set(m0) and all(isinstance(v, float) for v in m0.values())
    env.reset(8)
    assert not np.allclose(env.object_state(), o0)  # another case, another layout
    env.reset(7)
    np.testing.assert_array_equal(env.robot_state(), x0)
    np.testing.assert_array_equal(env.object_state(), o0)
    for key, value in env.get_state().items():
        np.testing.assert_array_equal(value, s0[key], err_msg=key)


@pytest.mark.sim
def test_state_round_trip_is_exact(env):
    from korol.experts import make_expert

    expert = make_expert(env.spec)
    env.reset(3)
    expert.reset(env, 3)
    for _ in range(15):  # into the motion: object held, arm moving
        env.step(expert.act(env))
    saved, x, o = env.get_state(), env.robot_state(), env.object_state()
    later = [expert.act(env) for _ in range(5)]
    after = []
    for a in later:
        env.step(a)
        after.append((env.robot_state(), env.object_state()))
    env.reset(11)  # another layout in between
    env.set_state(saved)
    np.testing.assert_array_equal(env.robot_state(), x)
    np.testing.assert_array_equal(env.object_state(), o)
    for a, (xr, orr) in zip(later, after):
        env.step(a)
        np.testing.assert_array_equal(env.robot_state(), xr)
        np.testing.assert_array_equal(env.object_state(), orr)
    with pytest.raises(KorolError):
        env.set_state({"physics": saved["physics"]})


@pytest.mark.sim
def test_render(env):
    env.reset(0)
    rgb, depth = env.render()
    assert rgb.shape == (64, 64, 3) and rgb.dtype == np.uint8
    assert depth.shape == (64, 64) and depth.dtype == np.float32
    assert rgb.std() > 10  # not a blank frame
    # camera ~1 m from the table centre: the table and objects lie well inside 0.4-2 m
    assert 0.4 < depth.min() and 0.6 < np.median(depth) < 2.0 and depth.max() <= 10.0


@pytest.mark.sim
def test_bad_action_is_refused(env):
    env.reset(0)
    with pytest.raises(KorolError, match="shape"):
        env.step(np.zeros(6))
    with pytest.raises(KorolError, match="non-finite"):
        env.step(np.full(7, np.nan))


@pytest.mark.sim
def test_expert_succeeds(env):
    for seed in (0, 1, 2):
        history, states, actions = _expert_episode(env, seed)
        assert env.success(history), (env.spec.name, seed, history[-1])
        assert actions.shape == (env.spec.horizon, 7) and states.shape == (env.spec.horizon + 1, 7)


@pytest.mark.sim
def test_expert_fails_on_another_layout(env):
    # the expert plans for case 5 and acts in case 6, where the target/teapot/sorter is elsewhere
    env.reset(5)
    layout_5 = env.object_state()
    env.reset(6)
    assert np.abs(env.object_state() - layout_5).max() > 0.05
    history, _, _ = _expert_episode(env, 6, expert_seed=5)
    assert not env.success(history), history[-1]
    # and a truncated expert run (stopped before it is done) fails too
    history, _, _ = _expert_episode(env, 6, steps=20)
    assert not env.success(history), history[-1]


@pytest.mark.sim
def test_execute_plan_refuses_bad_plans(env):
    from korol.rollout.execute import execute_plan

    with pytest.raises(KorolError, match="shape"):
        execute_plan(env, 0, np.zeros((5, 6)))
    with pytest.raises(KorolError, match="shape"):
        execute_plan(env, 0, np.zeros((1, 7)))
    with pytest.raises(KorolError, match="no controller"):
        execute_plan(env, 0, np.zeros((3, 7)), controller=lambda x, y: y)


@pytest.mark.sim
def test_execute_plan_needs_a_controller_for_inverse_dynamics():
    from korol.rollout.execute import execute_plan

    spec = get_task("door")
    env = spec.make_env()
    try:
        plan = np.zeros((4, spec.robot_state_dim))
        with pytest.raises(KorolError, match="needs a controller"):
            execute_plan(env, 0, plan)
        calls = []

        def controller(x, x_next):
            calls.append((x, x_next))
            return np.zeros(spec.action_dim)

        history = execute_plan(env, 0, plan, controller=controller)
        assert len(history) == 3 and len(calls) == 3
    finally:
        env.close()


@pytest.mark.sim
@pytest.mark.slow
@pytest.mark.parametrize("name", KINOVA_TASKS)
def test_replaying_expert_states_succeeds(name):
    """The expert's achieved robot states, executed as a plan, succeed on >= 9 of 10 cases."""
    from korol.rollout.execute import execute_plan

    env = get_task(name).make_env()
    try:
        wins = 0
        for seed in range(100, 110):
            _, states, _ = _expert_episode(env, seed)
            wins += env.success(execute_plan(env, seed, states))
        assert wins >= 9, f"{name}: replay succeeded on {wins}/10"
    finally:
        env.close()
