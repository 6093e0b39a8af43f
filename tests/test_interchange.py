"""Demonstrations in and out: a DAPG-format pickle made here (episodes longer than the task's
horizon, one that fails) goes through import, build-dataset, KODex training and evaluation;
Minari and DAPG exports round-trip; bad sources get one-line errors."""

from __future__ import annotations

import json
import os
import pickle
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from korol.data.episodes import read_episode
from korol.experts.interchange import export_demos, import_demos, read_dapg, write_dapg
from korol.errors import KorolError
from stages.cli import app
from tests.conftest import DAPG_DIR, REPO

pytestmark = pytest.mark.sim
STEPS = 85  # door's horizon is 70: imported episodes are kept whole
SMALL = ["--params", str(REPO / "params.yaml"), "--set", "generate_demos.image_size=16"]


def _invoke(args: list[str]) -> str:
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    return result.output


@pytest.fixture(scope="module")
def dapg_pickle(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Four DAPG-expert door episodes of 85 steps and one of random actions (fails), in the
    format of DAPG's human demos: init_state_dict, actions, observations."""
    if DAPG_DIR is None:
        pytest.skip("DAPG policies not found: set KOROL_DAPG_DIR to ../shared/experts/dapg")
    from korol.experts import make_expert
    from korol.tasks import get_task

    spec = get_task("door")
    expert = make_expert(spec, expert_dir=str(DAPG_DIR))
    rng = np.random.default_rng(0)
    demos = []
    with spec.make_env(image_size=16) as env:
        for seed in range(5):
            env.reset(seed)
            expert.reset(env, seed)
            demo = {"init_state_dict": env.init_state(), "observations": [], "actions": []}
            for _ in range(STEPS):
                demo["observations"].append(env.observation())
                action = expert.act(env) if seed < 4 else rng.uniform(-1, 1, spec.action_dim)
                demo["actions"].append(np.asarray(action))
                env.step(demo["actions"][-1])
            demos.append({k: np.asarray(v) if k != "init_state_dict" else v for k, v in demo.items()})
    path = tmp_path_factory.mktemp("dapg") / "door-demos.pickle"
    write_dapg(path, demos)
    return path


def test_dapg_pickle_imports_and_runs_the_pipeline(dapg_pickle: Path, tmp_path: Path) -> None:
    demos = tmp_path / "demos"
    out = _invoke(["import-demos", "--task", "door", "--format", "dapg", "--src", str(dapg_pickle),
                   "--out", str(demos), *SMALL])
    assert "4 of 5 episodes imported" in out and "episode 4: 85 steps" in out and "dropped" in out
    manifest = json.loads((demos / "import.json").read_text())
    assert manifest["kept"] == [0, 1, 2, 3] and manifest["dropped"] == [4]
    # the same simulator replays the same actions: no drift at all
    assert all(d["compared"] == "observation" and d["max_abs"] == 0.0 for d in manifest["drift"].values())
    episode = read_episode(demos / "episode_000002.npz")
    assert episode.horizon == STEPS and episode.success and episode.rgb.shape == (STEPS + 1, 16, 16, 3)

    store, models, metrics = tmp_path / "door.zarr", tmp_path / "models", tmp_path / "metrics"
    _invoke(["build-dataset", "--task", "door", "--demos", str(demos), "--out", str(store), *SMALL,
             "--set", "build_dataset.val_fraction=0.25", "--no-track"])
    from korol.data.store import open_store

    assert list(np.diff(open_store(store).episode_ends, prepend=0)) == [STEPS + 1] * 4
    _invoke(["train-controller", "--task", "door", "--dataset", str(store), "--out", str(models / "controller.pt"),
             "--metrics", str(metrics / "controller.json"), *SMALL,
             "--set", "train_controller.epochs=2", "--set", "train_controller.patience=2", "--no-track"])
    _invoke(["train", "--task", "door", "--method", "kodex", "--dataset", str(store),
             "--out", str(models / "kodex.pt"), "--metrics", str(metrics / "kodex-train.json"),
             "--plots", str(tmp_path / "plots"), *SMALL, "--no-track"])
    _invoke(["evaluate", "--task", "door", "--method", "kodex", "--model", str(models / "kodex.pt"),
             "--controller", str(models / "controller.pt"), "--out", str(metrics / "kodex.json"),
             "--videos", str(tmp_path / "videos"), "--cases", "2", "--workers", "1", *SMALL,
             "--set", "evaluate.videos=0", "--set", "evaluate.distributions=[env]", "--no-track"])
    result = json.loads((metrics / "kodex.json").read_text())
    env = result["env"]
    # KODex fitted on the imported demos planned and was executed on both cases, and the summary is
    # the per-case outcomes' (the expert's own run on each case beside it)
    assert env["cases"] == 2 and [c["seed"] for c in env["per_case"]] == [env["seeds"]["first"], env["seeds"]["last"]]
    assert env["successes"] == sum(c["success"] for c in env["per_case"]) == round(2 * env["success_rate"])
    assert all(np.isfinite(c["plan_rms"]) and c["plan_rms"] > 0 and "expert_success" in c for c in env["per_case"])


def test_minari_and_dapg_exports_round_trip(dapg_pickle: Path, tmp_path: Path) -> None:
    import minari

    demos = tmp_path / "demos"
    import_demos("door", "dapg", dapg_pickle, demos, image_size=32, progress=False)
    originals = [read_episode(f) for f in sorted(demos.glob("episode_*.npz"))]

    root = tmp_path / "minari"
    _invoke(["export-demos", "--task", "door", "--src", str(demos), "--out", str(root / "korol-door-v0"),
             "--images", *SMALL])
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        dataset = minari.load_dataset("korol-door-v0")  # as another library would load it
    finally:
        del os.environ["MINARI_DATASETS_PATH"]
    assert dataset.total_episodes == 4 and dataset.total_steps == 4 * STEPS
    for ep, original in zip(dataset.iterate_episodes(), originals):
        np.testing.assert_array_equal(ep.observations["robot_state"], original.robot_state.astype(np.float32))
        np.testing.assert_array_equal(ep.actions, original.action.astype(np.float32))
        assert ep.observations["rgb"].shape == (STEPS + 1, 32, 32, 3)  # JPEG: close, not equal
        assert np.abs(ep.observations["rgb"].astype(int) - original.rgb).mean() < 10
    seeds = [m["seed"] for m in dataset.storage.get_episode_metadata(range(4))]
    assert seeds == [o.seed for o in originals]

    back = import_demos("door", "minari", root / "korol-door-v0", tmp_path / "back", image_size=16,
                        progress=False)
    assert back.kept == [0, 1, 2, 3]
    # float32 actions: the replay drifts a little from the float64 original
    assert back.max_drift < 1e-3
    again = read_episode(tmp_path / "back" / "episode_000001.npz")
    np.testing.assert_allclose(again.robot_state, originals[1].robot_state, atol=1e-3)


def test_store_export_recovers_initial_states(tmp_path: Path, dapg_dir: Path) -> None:
    from korol.experts.generate import DemoConfig, generate_demos
    from korol.data.store import build_store

    generate_demos("door", tmp_path / "demos", DemoConfig(
        num_demos=2, first_seed=0, max_attempts=10, image_size=16, distribution="paper",
        expert_options={"expert_dir": str(dapg_dir)}), progress=False)
    build_store("door", tmp_path / "demos", tmp_path / "door.zarr", depth_clip=2.0, chunk_frames=64,
                val_fraction=0.5, seed=0, progress=False)
    with pytest.raises(KorolError, match="under case distribution 'env'"):
        export_demos("door", tmp_path / "door.zarr", tmp_path / "x.pickle", "dapg", distribution="env",
                     progress=False)
    export_demos("door", tmp_path / "door.zarr", tmp_path / "door.pickle", "dapg", distribution="paper",
                 progress=False)
    back = read_dapg(tmp_path / "door.pickle")
    original = read_episode(sorted((tmp_path / "demos").glob("episode_*.npz"))[0])
    np.testing.assert_array_equal(back[0].init_state["qpos"], original.initial_state["qpos"])
    report = import_demos("door", "dapg", tmp_path / "door.pickle", tmp_path / "back", image_size=16,
                          progress=False)
    assert report.kept == [0, 1] and report.max_drift == 0.0
    with pytest.raises(KorolError, match="Minari 0.5.3 writes uint8 frames as JPEG"):  # 16 px
        export_demos("door", tmp_path / "door.zarr", tmp_path / "m", images=True, distribution="paper")
    with pytest.raises(KorolError, match="exists; pass a new --out"):
        export_demos("door", tmp_path / "door.zarr", tmp_path / "door.pickle", "dapg", distribution="paper")


class _Evil:
    def __reduce__(self):
        return (os.system, ("echo should-not-run",))


def test_bad_sources_get_one_line_errors(tmp_path: Path) -> None:
    evil = tmp_path / "evil.pickle"
    evil.write_bytes(pickle.dumps([{"init_state_dict": {}, "actions": _Evil()}]))
    with pytest.raises(KorolError, match=r"refused global (posix|os)\.system"):
        read_dapg(evil)
    lacking = tmp_path / "lacking.pickle"
    write_dapg(lacking, [{"actions": np.zeros((3, 28))}])
    with pytest.raises(KorolError, match="episode 0 lacks init_state_dict"):
        read_dapg(lacking)
    with pytest.raises(KorolError, match="not a Minari dataset"):
        import_demos("door", "minari", tmp_path, tmp_path / "out", image_size=16)
    with pytest.raises(KorolError, match="unknown demo format 'd4rl'"):
        import_demos("door", "d4rl", lacking, tmp_path / "out", image_size=16)


def test_import_refuses_a_folder_it_did_not_write(dapg_pickle: Path, tmp_path: Path) -> None:
    precious = tmp_path / "mine"
    precious.mkdir()
    (precious / "notes.txt").write_text("keep me")
    with pytest.raises(KorolError, match="refus"):
        import_demos("door", "dapg", dapg_pickle, precious, image_size=16, progress=False)
    assert (precious / "notes.txt").read_text() == "keep me"
    bad_state = tmp_path / "bad.pickle"
    demos = read_dapg(dapg_pickle)
    write_dapg(bad_state, [{"init_state_dict": {**demos[0].init_state, "qpos": np.zeros(29)},
                            "actions": demos[0].actions}])
    with pytest.raises(KorolError, match=r"'qpos' has shape \(29,\), expected \(30,\)"):
        import_demos("door", "dapg", bad_state, tmp_path / "out", image_size=16, progress=False)
    assert not (tmp_path / "out").exists()


def test_minari_with_simulator_states_in_infos(dapg_pickle: Path, tmp_path: Path) -> None:
    """A D4RL-style Minari dataset: flat simulator observations, the state in infos/state, no
    reset options: the start comes from infos at step 0 and the drift from the observations."""
    from gymnasium import spaces
    from minari.data_collector import EpisodeBuffer
    from minari.dataset.minari_storage import MinariStorage

    from korol.tasks import get_task

    source = read_dapg(dapg_pickle)[0]
    with get_task("door").make_env(image_size=16) as env:
        env.reset_to(source.init_state)
        states, obs = [], []
        for action in [*source.actions, None]:
            states.append(env.init_state())  # qpos, qvel, door_body_pos at each step
            obs.append(env.observation())
            if action is not None:
                env.step(action)
    steps = len(source.actions)
    (tmp_path / "d4rl-door").mkdir()
    storage = MinariStorage.new(tmp_path / "d4rl-door" / "data",
                                observation_space=spaces.Box(-np.inf, np.inf, (len(obs[0]),), np.float64),
                                action_space=spaces.Box(-1, 1, (source.actions.shape[1],), np.float64))
    storage.update_metadata({"dataset_id": "d4rl-door-v0", "minari_version": "0.5.3"})
    storage.update_episodes([EpisodeBuffer(
        id=0, observations=np.asarray(obs), actions=source.actions, rewards=np.zeros(steps),
        terminations=np.zeros(steps, bool), truncations=np.arange(steps) == steps - 1,
        infos={"state": {k: np.asarray([s[k] for s in states]) for k in states[0]}})])
    report = import_demos("door", "minari", tmp_path / "d4rl-door", tmp_path / "out", image_size=16,
                          progress=False)
    assert report.kept == [0] and report.drift[0]["compared"] == "observation"
    assert report.drift[0]["max_abs"] == 0.0  # the same simulator from the same start
