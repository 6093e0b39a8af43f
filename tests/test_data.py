"""The Zarr store, DCT channels and window sampler, on synthetic episodes and on real demos."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import fft

from korol.data.dct import dct2, idct2, normalise_rgbd
from korol.data.episodes import Episode, read_episode, write_episode
from korol.data.sampler import WindowDataset, window_index
from korol.data.split import split_episodes
from korol.data.store import build_store, open_store
from korol.errors import KorolError

SPEC = {"name": "door", "goal_dim": 0}
CLIP = 2.0


def _episode(seed: int, length: int, size: int = 16, goal_dim: int = 0, task: str = "door") -> Episode:
    rng = np.random.default_rng(seed)
    return Episode(
        seed=seed,
        robot_state=rng.normal(size=(length + 1, 5)),
        action=rng.uniform(-1, 1, (length, 5)),
        object_state=rng.normal(size=(length + 1, 3)),
        goal=rng.normal(size=(length + 1, goal_dim)),
        rgb=rng.integers(0, 256, (length + 1, size, size, 3), dtype=np.uint8),
        depth_mm=rng.integers(100, 3000, (length + 1, size, size), dtype=np.uint16),
        measures={"hinge": rng.normal(size=length + 1)},
        initial_state={"qpos": rng.normal(size=7)},
        success=True,
        spec={**SPEC, "name": task, "goal_dim": goal_dim},
    )


@pytest.fixture
def demos(tmp_path: Path) -> Path:
    folder = tmp_path / "demos"
    for seed, length in [(0, 30), (1, 25), (2, 41), (3, 12)]:
        write_episode(folder, _episode(seed, length))
    return folder


def _build(demos: Path, out: Path, **kw):
    args = dict(depth_clip=CLIP, chunk_frames=16, val_fraction=0.25, seed=0, progress=False)
    return build_store("door", demos, out, **{**args, **kw})


def test_dct_matches_scipy_and_inverts() -> None:
    x = np.random.default_rng(0).uniform(0, 1, (3, 4, 16, 16)).astype(np.float32)
    expected = np.stack([[fft.dctn(x[i, c], norm="ortho") for c in range(4)] for i in range(3)])
    np.testing.assert_allclose(dct2(x), expected, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(idct2(dct2(x)), x, atol=1e-5)


def test_store_round_trips_every_episode(demos: Path, tmp_path: Path) -> None:
    report = _build(demos, tmp_path / "s.zarr")
    store = open_store(tmp_path / "s.zarr", task="door")
    assert report.frames == store.n_frames == 31 + 26 + 42 + 13
    np.testing.assert_array_equal(store.episode_seeds, [0, 1, 2, 3])
    for i, seed in enumerate([0, 1, 2, 3]):
        ep = read_episode(demos / f"episode_{seed:06d}.npz")
        np.testing.assert_array_equal(store.episode(i, "robot_state"), ep.robot_state.astype(np.float32))
        np.testing.assert_array_equal(store.episode(i, "object_state"), ep.object_state.astype(np.float32))
        actions = store.episode(i, "action")
        np.testing.assert_array_equal(actions[:-1], ep.action.astype(np.float32))
        np.testing.assert_array_equal(actions[-1], actions[-2])  # documented padding
        rgbd = store.episode(i, "rgbd")
        np.testing.assert_array_equal(rgbd[:, :3], np.moveaxis(ep.rgb, -1, 1))
        depth = store.depth_metres(rgbd)
        np.testing.assert_allclose(depth, np.minimum(ep.depth, CLIP), atol=CLIP / 510 + 1e-6)
        assert store.episode(i, "goal").shape == (ep.horizon + 1, 0)
    assert store.attrs["sources"].keys() == {f"episode_{s:06d}.npz" for s in range(4)}
    assert store.attrs["build"]["depth_clip"] == CLIP and "zarr" in store.attrs["versions"]


def test_stored_dct_is_the_dct_of_the_stored_normalised_rgbd(demos: Path, tmp_path: Path) -> None:
    _build(demos, tmp_path / "s.zarr")
    store = open_store(tmp_path / "s.zarr")
    rgbd = np.asarray(store.array("rgbd")[:])
    stored = np.asarray(store.array("dct")[:]).astype(np.float32)
    x = normalise_rgbd(rgbd)
    expected = fft.dctn(x.astype(np.float64), norm="ortho", axes=(-2, -1))
    # float16 keeps 11 significant bits: rounding is within 2^-11 relative; the float32 transform
    # before it adds an absolute error of about eps32 * |DC| (1e-6 here), which atol covers
    np.testing.assert_allclose(stored, expected, rtol=2**-11, atol=1e-5)
    np.testing.assert_allclose(idct2(stored), x, atol=0.01)


def test_stats_are_over_the_training_episodes(demos: Path, tmp_path: Path) -> None:
    _build(demos, tmp_path / "s.zarr")
    store = open_store(tmp_path / "s.zarr")
    train = np.concatenate([store.episode(int(e), "robot_state") for e in store.train_episodes])
    stats = store.stats("robot_state")
    np.testing.assert_allclose(stats["mean"], train.mean(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(stats["std"], train.std(0), rtol=1e-4)
    assert stats["min"].shape == (5,) and store.stats("rgbd")["mean"].shape == (4,)
    assert store.stats("dct")["std"].shape == (4, 16, 16)
    assert len(store.train_episodes) == 3 and len(store.val_episodes) == 1


def test_split_is_seeded_and_keeps_both_sides() -> None:
    a, b = split_episodes(10, 0.2, seed=3), split_episodes(10, 0.2, seed=3)
    np.testing.assert_array_equal(a[0], b[0])
    assert len(a[1]) == 2 and set(a[0]) | set(a[1]) == set(range(10)) and not set(a[0]) & set(a[1])
    assert not np.array_equal(split_episodes(10, 0.2, seed=4)[1], a[1])
    assert [len(s) for s in split_episodes(2, 0.9, 0)] == [1, 1]
    assert [len(s) for s in split_episodes(3, 0.01, 0)] == [2, 1]
    with pytest.raises(KorolError, match="at least 2 episodes"):
        split_episodes(1, 0.2, 0)


def test_windows_never_cross_episode_ends() -> None:
    ends = np.array([31, 57, 99, 112])
    idx = window_index(ends, [0, 1, 2, 3], horizon=20)
    starts = np.concatenate([[0], ends[:-1]])
    lengths = ends - starts
    assert np.all(idx[:, 1] + 20 <= lengths[idx[:, 0]] - 1)
    assert 3 not in idx[:, 0]  # 13 frames cannot hold a 20-step window
    assert len(idx) == (31 - 20) + (26 - 20) + (42 - 20)
    short = window_index(ends, [3], horizon=20, full_only=False)
    assert len(short) == 12
    with pytest.raises(KorolError, match="no window"):
        window_index(ends, [3], horizon=20)


@pytest.mark.parametrize("in_memory", [True, False])
def test_dataset_items_match_the_store(demos: Path, tmp_path: Path, in_memory: bool) -> None:
    _build(demos, tmp_path / "s.zarr")
    store = open_store(tmp_path / "s.zarr")
    data = WindowDataset(store, store.train_episodes, horizon=10, full_only=False, in_memory=in_memory)
    for i in [0, len(data) - 1]:
        item = data[i]
        e, t0 = int(item["episode"]), int(item["t0"])
        states = store.episode(e, "robot_state")
        valid = int(item["mask"].sum())
        np.testing.assert_array_equal(item["robot_state"][:valid].numpy(), states[t0:t0 + valid])
        assert item["image"].shape == (8, 16, 16)
        np.testing.assert_allclose(item["image"][:4].numpy(), store.episode(e, "rgbd")[t0] / 255.0)
        assert item["robot_state"].shape == (11, 5) and item["goal"].shape == (0,)
    assert not data[len(data) - 1]["mask"][-1]  # the last window runs past its episode


def _corrupt(store: Path, what: str) -> None:
    if what == "missing array":
        import shutil

        shutil.rmtree(store / "data" / "object_state")
        meta = json.loads((store / "data" / "zarr.json").read_text())
        (store / "data" / "zarr.json").write_text(json.dumps(meta))
    elif what == "lengths":
        import zarr

        root = zarr.open_group(store, mode="r+")
        ends = np.asarray(root["meta/episode_ends"][:])
        ends[-1] += 5
        root["meta/episode_ends"][:] = ends
    elif what == "truncated chunk":
        chunk = next(p for p in (store / "data" / "rgbd").rglob("*") if p.is_file() and p.name != "zarr.json")
        chunk.write_bytes(chunk.read_bytes()[:100])
    elif what == "dtype":
        meta_path = store / "data" / "robot_state" / "zarr.json"
        meta = json.loads(meta_path.read_text())
        meta["data_type"] = "float64"
        meta_path.write_text(json.dumps(meta))


@pytest.mark.parametrize(
    ("what", "message"),
    [("missing array", "data/object_state/zarr.json is missing or does not match its checksum"),
     ("lengths", "meta/episode_ends does not match its checksum"),
     ("truncated chunk", "chunk data/rgbd/c/.* is truncated"),
     ("dtype", "data/robot_state/zarr.json is missing or does not match its checksum")],
)
def test_corrupt_stores_give_clear_errors(demos: Path, tmp_path: Path, what: str, message: str) -> None:
    path = tmp_path / "s.zarr"
    _build(demos, path)
    _corrupt(path, what)
    with pytest.raises(KorolError, match=message):
        open_store(path)


def test_wrong_task_and_no_store(demos: Path, tmp_path: Path) -> None:
    _build(demos, tmp_path / "s.zarr")
    with pytest.raises(KorolError, match="a store of task 'door', not 'tool'"):
        open_store(tmp_path / "s.zarr", task="tool")
    with pytest.raises(KorolError, match="no Zarr store here"):
        open_store(tmp_path / "none.zarr")
    with pytest.raises(KorolError, match="an episode of task 'door', not 'tool'"):
        build_store("tool", demos, tmp_path / "t.zarr", depth_clip=2.0, chunk_frames=8,
                    val_fraction=0.2, seed=0, progress=False)


def test_a_build_killed_half_way_leaves_no_store_and_the_rerun_succeeds(tmp_path: Path) -> None:
    demos = tmp_path / "demos"
    for seed in range(40):
        write_episode(demos, _episode(seed, 60, size=48))
    out = tmp_path / "s.zarr"
    # the build kills itself (SIGKILL: no cleanup runs) as it reads its 20th episode, after
    # chunks of the first 19 are written: the same point every run
    code = ("import os, signal; import korol.data.store as s; read = s.read_episode; calls = []\n"
            "def killing(f):\n"
            "    calls.append(f)\n"
            "    if len(calls) == 21: os.kill(os.getpid(), signal.SIGKILL)\n"
            "    return read(f)\n"
            "s.read_episode = killing\n"
            f"s.build_store('door', {str(demos)!r}, {str(out)!r}, depth_clip=2.0, chunk_frames=16, "
            "val_fraction=0.2, seed=0, progress=False)")
    proc = subprocess.run([sys.executable, "-c", code])
    assert proc.returncode == -signal.SIGKILL
    half = list(tmp_path.glob(".s.zarr.tmp-*"))
    assert len(half) == 1 and list(half[0].glob("data/rgbd/c/*")), "the kill should leave written chunks"
    assert not out.exists()
    _build(demos, out)
    assert open_store(out).n_episodes == 40
    assert not list(tmp_path.glob(".s.zarr.tmp-*"))  # the rerun removed the killed build's folder
