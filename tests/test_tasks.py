"""Contract tests over every registered task: build, seeded reset, shapes, state round trip, render."""

from __future__ import annotations

import json

import numpy as np
import pytest

from korol.errors import KorolError
from korol.tasks import get_task, list_tasks

pytestmark = pytest.mark.sim
TASKS = list_tasks()


def test_registry_lists_the_adroit_tasks_and_names_them_on_a_typo() -> None:
    assert {"door", "tool", "relocation", "reorientation"} <= set(TASKS)
    with pytest.raises(KorolError, match="unknown task 'dor'; known tasks: .*door"):
        get_task("dor")


@pytest.fixture(scope="module", params=TASKS)
def env(request):
    env = get_task(request.param).make_env(image_size=32)
    yield env
    env.close()


def _snapshot(env) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return env.robot_state(), env.object_state(), env.goal()


def test_shapes_match_the_spec(env) -> None:
    spec = env.spec
    env.reset(0)
    x, o, g = _snapshot(env)
    assert x.shape == (spec.robot_state_dim,) and x.dtype == np.float64
    assert o.shape == (spec.object_state_dim,) and g.shape == (spec.goal_dim,)
    assert len(spec.robot_state_names) == spec.robot_state_dim
    assert len(spec.object_state_names) == spec.object_state_dim
    measures = env.step(np.zeros(spec.action_dim))
    assert measures and all(isinstance(v, float) for v in measures.values())
    json.dumps(env.serialize())
    json.dumps(spec.to_dict())


def test_seeded_reset_repeats_and_seeds_differ(env) -> None:
    env.reset(3)
    first = _snapshot(env)
    env.step(np.full(env.spec.action_dim, 0.3))
    env.reset(3)
    for a, b in zip(first, _snapshot(env)):
        np.testing.assert_array_equal(a, b)
    env.reset(4)
    assert not np.array_equal(first[1], env.object_state()) or not np.array_equal(first[2], env.goal())


def test_state_round_trip_is_exact_and_stepping_on_repeats(env) -> None:
    rng = np.random.default_rng(0)
    env.reset(5)
    for _ in range(5):
        env.step(rng.uniform(-1, 1, env.spec.action_dim))
    saved = env.get_state()
    actions = rng.uniform(-1, 1, (5, env.spec.action_dim))
    original = []
    for a in actions:
        env.step(a)
        original.append(np.concatenate(_snapshot(env)))
    env.reset(6)  # somewhere else entirely, other randomised model fields
    env.set_state(saved)
    for a, expected in zip(actions, original):
        env.step(a)
        np.testing.assert_array_equal(np.concatenate(_snapshot(env)), expected)


def test_render_gives_rgb_and_metric_depth(env) -> None:
    env.reset(0)
    rgb, depth = env.render()
    assert rgb.shape == (32, 32, 3) and rgb.dtype == np.uint8
    assert depth.shape == (32, 32) and depth.dtype == np.float32
    assert np.all(np.isfinite(depth)) and depth.min() > 0.05
    assert rgb.std() > 5  # not a blank frame


def test_success_is_not_met_at_the_start(env) -> None:
    measures = env.reset(0)
    assert not env.success([measures])
    assert not env.success([])
