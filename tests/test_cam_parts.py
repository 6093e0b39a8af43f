"""The scene parts under a CAM: geoms grouped by body, a replayed episode's labels and frames, and
the CAM's share of each part against known answers, and export-cam's cam.json with them."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from korol.config import load_params
from korol.data.episodes import write_episode
from korol.data.store import build_store, open_store
from korol.errors import KorolError
from korol.experts.generate import record_rollout
from korol.methods import make_run
from korol.tasks import get_task
from korol.methods.korol.train import train_korol
from korol.viz.parts import PARTS, REST, cam_part_shares, geom_parts, part_shares, replay_labels
from stages.cli import app

runner = CliRunner()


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
    # as export-cam scores a CAM: above each frame's minimum; a flat (1x1) map is spread evenly
    flat = cam_part_shares(np.stack([np.full((1, 1), 3.0), np.zeros((1, 1))]), labels, ["a", "b"])
    assert flat["a"]["lift"] == pytest.approx(1.0) and flat["b"]["cam_share"] == pytest.approx(0.5)
    # a 2x2 map lit on its upper row, bilinearly upsampled to 4x4: rows 1, 0.75, 0.25, 0
    top = cam_part_shares(np.tile([[[2.0, 2.0], [1.0, 1.0]]], (2, 1, 1)), labels, ["a", "b"])
    assert top["b"]["cam_share"] == pytest.approx(1.75 / 2.0) and top["a"]["lift"] == pytest.approx(0.25)
    with pytest.raises(KorolError, match=">= 0"):
        part_shares(-np.ones((2, 4, 4)), labels, ["a", "b"])


def test_export_cam_writes_the_part_shares_of_a_replayed_demo(tmp_path: Path, repo: Path) -> None:
    """export-cam on a real door store: cam.json holds each part's share of the CAM; without the
    demo files it says why it has none, and the export still succeeds."""
    env = get_task("door").make_env(64)
    rng = np.random.default_rng(1)
    for seed in range(4):
        first = env.reset(seed)
        episode, _ = record_rollout(env, lambda e: rng.uniform(-0.5, 0.5, e.spec.action_dim), seed, 5, first)
        write_episode(tmp_path / "demos", episode)
    env.close()
    build_store("door", tmp_path / "demos", tmp_path / "door.zarr", depth_clip=2.0, chunk_frames=64,
                val_fraction=0.25, seed=0, progress=False)
    store = open_store(tmp_path / "door.zarr")
    params = load_params(repo / "params.yaml", [
        "methods.korol.epochs=1", "methods.korol.refit_every=0", "methods.korol.horizon=3",
        "methods.korol.batch_size=2", "methods.korol.iterations_per_epoch=1"])
    train_korol(store, make_run(params, "korol", tmp_path / "models" / "korol.pt")[1])

    def export(demos: Path, out: Path):
        return runner.invoke(app, ["export-cam", "--task", "door", "--models", str(tmp_path / "models"),
                                   "--method", "korol", "--dataset", str(store.path), "--demos", str(demos),
                                   "--out", str(out), "--params", str(repo / "params.yaml"), "--no-track",
                                   "--set", "export_cam.frames=2"])

    result = export(tmp_path / "demos", tmp_path / "cam")
    assert result.exit_code == 0, result.output
    parts = json.loads((tmp_path / "cam" / "korol" / "cam.json").read_text())["parts"]
    assert list(parts) == [*PARTS["door"], REST]
    assert sum(p["cam_share"] for p in parts.values()) == pytest.approx(1.0)
    assert sum(p["area_share"] for p in parts.values()) == pytest.approx(1.0)
    assert parts["handle"]["area_share"] > 0 and parts["hand"]["area_share"] > 0

    (tmp_path / "none").mkdir()
    result = export(tmp_path / "none", tmp_path / "cam2")
    assert result.exit_code == 0, result.output
    summary = json.loads((tmp_path / "cam2" / "korol" / "cam.json").read_text())
    assert summary["parts"] is None and "not found" in summary["parts_note"]
    assert "no CAM shares of the scene's parts" in result.output
