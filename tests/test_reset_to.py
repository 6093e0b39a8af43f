"""Starting a task from an explicit initial state (``TaskEnv.reset_to``): the state that
``init_state`` reads right after ``reset(seed)`` starts the same episode, step for step, and a
bad state is refused with a one-line error that names what to change."""

from __future__ import annotations

import numpy as np
import pytest

from korol.errors import KorolError
from korol.tasks import get_task

pytestmark = pytest.mark.sim


def _actions(env, rng: np.random.Generator) -> np.ndarray:
    if env.spec.suite == "kinova":  # robot-state targets near the start
        x0 = env.robot_state()
        return np.array([x0 + 0.002 * k for k in range(8)])
    return rng.uniform(-1, 1, (8, env.spec.action_dim))


@pytest.mark.parametrize("task,distribution", [("door", "paper"), ("tool", "env"), ("relocation", "paper"),
                                               ("reorientation", "env"), ("insertion", "env")])
def test_reset_to_repeats_the_seeded_episode(task: str, distribution: str) -> None:
    with get_task(task).make_env(image_size=32, distribution=distribution) as env:
        first = env.reset(11)
        state = env.init_state()
        before = (env.robot_state(), env.object_state(), env.goal(), env.render()[0])
        actions = _actions(env, np.random.default_rng(0))
        steps = [env.step(a) for a in actions]
        end = (env.robot_state(), env.object_state())

        env.reset(12)  # another case in between
        assert env.reset_to(state) == first
        for a, b in zip(before, (env.robot_state(), env.object_state(), env.goal(), env.render()[0])):
            np.testing.assert_array_equal(a, b)
        assert [env.step(a) for a in actions] == steps
        np.testing.assert_array_equal(end[0], env.robot_state())
        np.testing.assert_array_equal(end[1], env.object_state())


def test_reset_to_places_the_object_where_asked() -> None:
    with get_task("door").make_env(image_size=32) as env:
        env.reset(0)
        state = env.init_state()
        state["door_body_pos"] = np.array([-0.25, 0.3, 0.3])
        env.reset_to(state)
        np.testing.assert_allclose(env.object_state()[4:], [-0.25, 0.3, 0.3])


def test_reset_to_refuses_bad_states() -> None:
    with get_task("relocation").make_env(image_size=32) as env:
        env.reset(0)
        good = env.init_state()
        with pytest.raises(KorolError, match="lacks target_pos"):
            env.reset_to({k: v for k, v in good.items() if k != "target_pos"})
        with pytest.raises(KorolError, match=r"'qpos' has shape \(35,\), expected \(36,\)"):
            env.reset_to({**good, "qpos": good["qpos"][:35]})
        with pytest.raises(KorolError, match="'qvel' holds NaN"):
            env.reset_to({**good, "qvel": np.full_like(good["qvel"], np.nan)})
        with pytest.raises(KorolError, match="unknown keys door_body_pos"):
            env.reset_to({**good, "door_body_pos": np.zeros(3)})
        # what DAPG's init_state_dict adds is accepted: a (k, 1) column too
        env.reset_to({**good, "palm_pos": np.zeros(3), "hand_qpos": good["qpos"][:30],
                      "obj_pos": good["obj_pos"].reshape(3, 1)})
