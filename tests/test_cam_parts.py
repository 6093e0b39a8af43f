"""The scene parts under a CAM: geoms grouped by body, a replayed episode's labels and frames, and
the CAM's share of each part against known answers."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from korol.errors import KorolError
from korol.experts.generate import record_rollout
from korol.tasks import get_task
from korol.viz.parts import PARTS, REST, geom_parts, part_shares, replay_labels


@pytest.fixture(scope="module")
def door_episode():
    """A 6-step door episode at 32 px under seeded random actions, and its env."""
    env = get_task("door").make_env(32)
    rng = np.random.default_rng(0)
    first = env.reset(3)
    episode, _ = record_rollout(env, lambda e: rng.uniform(-0.5, 0.5, e.spec.action_dim), 3, 6, first)
    yield env, episode
    env.close()


def test_geoms_take_the_part_of_their_nearest_listed_body(door_episode) -> None:
    env, _ = door_episode
    m, names = env.model, list(PARTS["door"])
    labels = geom_parts(m, PARTS["door"])
    body = {g: m.body(int(m.geom_bodyid[g])).name for g in range(m.ngeom)}
    part = {g: (names + [REST])[labels[g]] for g in range(m.ngeom)}
    assert {part[g] for g in part if body[g] == "latch"} == {"handle"}  # under door, but latch is listed
    assert {part[g] for g in part if body[g] == "door"} == {"door"}
    assert {part[g] for g in part if body[g] in ("palm", "ffdistal", "thdistal")} == {"hand"}
    assert part[0] == REST  # the ground belongs to the world body
    with pytest.raises(KorolError, match="body 'lid' is not in the model"):
        geom_parts(m, {"lid": ("lid",)})


def test_replay_reproduces_the_frames_and_labels_the_handle(door_episode) -> None:
    env, episode = door_episode
    labels, rgb = replay_labels(env, episode, PARTS["door"])
    assert labels.shape == episode.rgb.shape[:3]
    np.testing.assert_array_equal(rgb, episode.rgb)  # the replay is the recorded episode
    handle, hand = list(PARTS["door"]).index("handle"), list(PARTS["door"]).index("hand")
    assert (labels[0] == handle).sum() > 0 and (labels[0] == hand).sum() > 0
    # a recorded action that is not the one taken: the replay stops at the next frame
    wrong = dataclasses.replace(episode, action=episode.action + 0.3)
    with pytest.raises(KorolError, match="left its recorded robot state at frame 1"):
        replay_labels(env, wrong, PARTS["door"])


def test_part_shares_against_known_maps() -> None:
    labels = np.zeros((2, 4, 4), np.int8)
    labels[:, :2] = 1  # part "b" covers the top half, "a" the bottom half; nothing is REST
    shares = part_shares(np.ones((2, 4, 4)), labels, ["a", "b"])  # an even map: lift 1
    assert shares["a"]["cam_share"] == pytest.approx(0.5) and shares["b"]["lift"] == pytest.approx(1.0)
    assert shares[REST]["area_share"] == 0.0 and np.isnan(shares[REST]["lift"])
    heat = np.zeros((2, 4, 4))
    heat[0, 0, 0] = 1.0          # frame 0: all on b
    heat[1, 3, :] = [1, 2, 3, 4]  # frame 1: all on a, peak at (3, 3)
    shares = part_shares(heat, labels, ["a", "b"])
    assert shares["b"]["cam_share"] == pytest.approx(0.5) and shares["b"]["lift"] == pytest.approx(1.0)
    assert shares["a"]["peak_frames"] == 0.5 and shares["b"]["peak_frames"] == 0.5
    heat[1] = 0  # a zero frame is left out: everything on b
    assert part_shares(heat, labels, ["a", "b"])["b"]["lift"] == pytest.approx(2.0)
    with pytest.raises(KorolError, match="zero on every frame"):
        part_shares(np.zeros((2, 4, 4)), labels, ["a", "b"])
    with pytest.raises(KorolError, match=">= 0"):
        part_shares(-np.ones((2, 4, 4)), labels, ["a", "b"])
