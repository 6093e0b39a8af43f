"""Controller, KODex and evaluate: a known inverse model, then the loop on real door demos."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from korol.data.episodes import Episode, write_episode
from korol.data.store import build_store, open_store
from korol.evaluation.evaluate import TIMINGS as _TIMINGS
from korol.evaluation.evaluate import EvalConfig, evaluate, wilson_interval
from korol.experts.generate import DemoConfig, generate_demos
from korol.models.controller import load_controller, save_controller
from korol.tasks import get_task
from korol.training.controller import controller_pairs, fit_controller
from stages.cli import app


def _linear_demos(folder: Path, rng: np.random.Generator, A: np.ndarray, B: np.ndarray) -> None:
    n = A.shape[0]
    for seed in range(8):
        x = [rng.uniform(-1, 1, n)]
        actions = rng.uniform(-1, 1, (40, n))
        for a in actions:
            x.append(A @ x[-1] + B @ a)
        x = np.asarray(x)
        write_episode(folder, Episode(
            seed=seed, robot_state=x, action=actions, object_state=np.zeros((41, 1)),
            goal=np.zeros((41, 0)), rgb=np.zeros((41, 8, 8, 3), np.uint8),
            depth_mm=np.zeros((41, 8, 8), np.uint16), measures={}, initial_state={},
            success=True, spec={"name": "door", "goal_dim": 0}))


def test_controller_learns_a_linear_inverse_model(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    n = 3
    A = np.eye(n) * 0.9 + rng.normal(size=(n, n)) * 0.05
    B = np.eye(n) * 0.5 + rng.normal(size=(n, n)) * 0.05
    _linear_demos(tmp_path / "demos", rng, A, B)
    build_store("door", tmp_path / "demos", tmp_path / "s.zarr", depth_clip=2.0, chunk_frames=64,
                val_fraction=0.25, seed=0, progress=False)
    store = open_store(tmp_path / "s.zarr")
    fit = fit_controller(store, epochs=400, batch_size=64, lr=3e-3, patience=400, seed=0)
    x, xn, a = controller_pairs(store, store.val_episodes)
    with torch.no_grad():
        pred = fit.model(torch.from_numpy(x), torch.from_numpy(xn)).numpy()
    rmse = float(np.sqrt(np.mean((pred - a) ** 2)))
    assert rmse < 0.05, rmse  # actions are U(-1, 1): std 0.58
    assert fit.history[fit.best_epoch]["val_loss"] < 0.01

    save_controller(tmp_path / "c.pt", fit.model, "door")
    payload = torch.load(tmp_path / "c.pt", weights_only=True)  # plain data only
    assert payload["kind"] == "inverse_dynamics"
    again = load_controller(tmp_path / "c.pt", task="door")
    np.testing.assert_allclose(again.act(x[0], xn[0]), fit.model.act(x[0], xn[0]))


def test_a_refitted_controller_is_the_same_file_so_dvc_keeps_what_depends_on_it(tmp_path: Path) -> None:
    """A rerun of train_controller (its code dependency changed, a worktree made anew) must give
    the same bytes: DVC then finds every evaluation's recorded controller hash unchanged, and
    seeds whose methods ran at different times share one controller."""
    rng = np.random.default_rng(1)
    n = 3
    _linear_demos(tmp_path / "demos", rng, np.eye(n) * 0.9, np.eye(n) * 0.5)
    build_store("door", tmp_path / "demos", tmp_path / "s.zarr", depth_clip=2.0, chunk_frames=64,
                val_fraction=0.25, seed=0, progress=False)
    store = open_store(tmp_path / "s.zarr")
    files = []
    for run in ("a", "b"):
        fit = fit_controller(store, epochs=20, batch_size=16, lr=3e-3, patience=20, seed=3)
        (tmp_path / run).mkdir()
        save_controller(tmp_path / run / "controller.pt", fit.model, "door")
        files.append((tmp_path / run / "controller.pt").read_bytes())
    assert files[0] == files[1]
    other = fit_controller(store, epochs=20, batch_size=16, lr=3e-3, patience=20, seed=4)
    first = [next(iter(f.model.parameters())) for f in (fit, other)]
    assert not torch.equal(*first)  # the seed does reach the weights


def test_wilson_interval_known_values() -> None:
    lo, hi = wilson_interval(20, 20)
    assert hi == 1.0 and lo == pytest.approx(0.8389, abs=1e-4)
    lo, hi = wilson_interval(5, 10)
    assert (lo, hi) == (pytest.approx(0.2366, abs=1e-4), pytest.approx(0.7634, abs=1e-4))
    assert wilson_interval(50, 50)[1] == 1.0 and wilson_interval(0, 50)[0] == 0.0  # exact ends


@pytest.fixture(scope="module")
def door_models(tmp_path_factory, request) -> dict[str, Path]:
    from tests.conftest import DAPG_DIR

    if DAPG_DIR is None:
        pytest.skip("DAPG policies not found: set KOROL_DAPG_DIR")
    root = tmp_path_factory.mktemp("door")
    generate_demos("door", root / "demos", DemoConfig(
        num_demos=4, first_seed=0, max_attempts=8, image_size=16,
        expert_options={"expert_dir": str(DAPG_DIR)}), progress=False)
    build_store("door", root / "demos", root / "door.zarr", depth_clip=2.0, chunk_frames=64,
                val_fraction=0.25, seed=0, progress=False)
    return {"root": root, "store": root / "door.zarr"}


def _params(repo: Path, *extra: str) -> list[str]:
    return ["--params", str(repo / "params.yaml"), "--no-track",
            "--set", "train_controller.epochs=30", "--set", "evaluate.videos=1", *extra]


@pytest.fixture(scope="module")
def door_kodex(door_models) -> dict[str, Path]:
    """door_models with a controller and a KODex model trained by their stages."""
    from tests.conftest import REPO

    root, store = door_models["root"], door_models["store"]
    runner = CliRunner()
    result = runner.invoke(app, ["train-controller", "--task", "door", "--dataset", str(store),
                                 "--out", str(root / "controller.pt"), "--metrics", str(root / "c.json"),
                                 *_params(REPO)])
    assert result.exit_code == 0, result.output
    result = runner.invoke(app, ["train", "--task", "door", "--method", "kodex", "--dataset", str(store),
                                 "--out", str(root / "kodex.pt"), "--metrics", str(root / "k.json"),
                                 "--plots", str(root / "plots"), *_params(REPO)])
    assert result.exit_code == 0, result.output
    return door_models


@pytest.mark.sim
def test_a_policy_is_reported_closed_loop(door_kodex, repo: Path) -> None:
    """Diffusion Policy is asked again after every chunk it returns: its evaluation must not call
    itself open loop, as the one-plan methods' do."""
    root = door_kodex["root"]
    runner = CliRunner()
    small = [*_params(repo), "--set", "methods.dp-gt.epochs=1", "--set", "methods.dp-gt.down_dims=[16,32]",
             "--set", "methods.dp-gt.step_dim=16", "--set", "methods.dp-gt.warmup_steps=1"]
    result = runner.invoke(app, ["train", "--task", "door", "--method", "dp-gt", "--dataset", str(door_kodex["store"]),
                                 "--out", str(root / "dp.pt"), "--metrics", str(root / "dp.json"),
                                 "--plots", str(root / "plots"), *small])
    assert result.exit_code == 0, result.output
    result = runner.invoke(app, ["evaluate", "--task", "door", "--method", "dp-gt", "--model", str(root / "dp.pt"),
                                 "--controller", str(root / "controller.pt"), "--cases", "1", "--workers", "1",
                                 "--out", str(root / "dp_eval.json"), "--videos", str(root / "dp_videos"),
                                 *small, "--set", "evaluate.videos=0"])
    assert result.exit_code == 0, result.output
    lines = [line for line in result.output.splitlines() if "unseen cases" in line]
    assert len(lines) == 2 and all("closed loop, the policy asked again after each chunk)" in x for x in lines)
    assert "open loop" not in result.output


def _kodex_config(root: Path) -> EvalConfig:
    return EvalConfig(task="door", method="kodex", model=str(root / "kodex.pt"),
                      controller=str(root / "controller.pt"), controller_state="predicted",
                      image_size=16, distribution="env")


def _outcomes(per_case: list[dict]) -> list[dict]:
    """Each case's record but its timings: what two runs of the same cases must agree on."""
    return [{k: v for k, v in case.items() if k not in _TIMINGS} for case in per_case]


@pytest.mark.sim
def test_evaluate_kodex_end_to_end_and_workers_match_serial(door_kodex, repo: Path) -> None:
    root = door_kodex["root"]
    runner = CliRunner()
    summary = json.loads((root / "c.json").read_text())
    assert {"val_loss", "replay_success_predicted", "replay_success_measured"} <= summary.keys()
    assert json.loads((root / "k.json").read_text())["lifted_dim"] == 546

    args = ["evaluate", "--task", "door", "--method", "kodex", "--model", str(root / "kodex.pt"),
            "--controller", str(root / "controller.pt"), "--cases", "2"]
    serial = runner.invoke(app, [*args, "--out", str(root / "serial.json"), "--workers", "1",
                                 "--videos", str(root / "videos"), *_params(repo)])
    assert serial.exit_code == 0, serial.output
    assert "controller sees the predicted state, open loop)" in serial.output
    results = json.loads((root / "serial.json").read_text())
    assert results["distributions"] == ["paper", "env"]
    metrics = results["env"]
    assert results["paper"]["distribution"] == "paper" and metrics["distribution"] == "env"
    # the summary is the per-case outcomes' (a success is the task's rule on the final hinge angle)
    wins = [case["final"]["hinge"] > 1.35 for case in metrics["per_case"]]
    assert [case["success"] for case in metrics["per_case"]] == wins
    assert metrics["cases"] == 2 and metrics["successes"] == sum(wins) and metrics["success_rate"] == sum(wins) / 2
    assert (metrics["ci95_low"], metrics["ci95_high"]) == wilson_interval(sum(wins), 2)
    assert [c["seed"] for c in metrics["per_case"]] == [100000, 100001]
    assert len(metrics["videos"]) == 1 and Path(metrics["videos"][0]).stat().st_size > 1000
    # evaluate.video_frame_every 2 (the default): the reset's state and every 2nd step's, 100 ms each
    from PIL import Image, ImageSequence

    with Image.open(metrics["videos"][0]) as gif:
        durations = [frame.info["duration"] for frame in ImageSequence.Iterator(gif)]
    horizon = get_task("door").horizon  # (repeated frames may be merged into one of a longer duration)
    assert sum(durations) == (horizon // 2 + 1) * 100 and all(d % 100 == 0 for d in durations)
    # finer measures: the margin is the final hinge angle; the expert ran on the same cases
    for case in metrics["per_case"]:
        assert case["margin"] == pytest.approx(case["final"]["hinge"])
        assert case["expert_success"] is not None and case["plan_rms"] > 0
        assert case["plan_final_rms"] > 0 and case["expert_margin"] > 1.35
    assert metrics["expert_success_rate"] == 1.0 and metrics["margin_mean"] is not None

    cfg = _kodex_config(root)
    with_expert = replace(cfg, expert_reference=True)  # as the stage runs it: every per-case measure
    parallel = evaluate(with_expert, [100000, 100001], workers=2, progress=False)
    assert _outcomes(metrics["per_case"]) == _outcomes(parallel["per_case"])

    # the expert's runs, rolled out once by the expert-runs stage, give the same cases exactly
    result = runner.invoke(app, ["expert-runs", "--task", "door", "--cases", "2", "--workers", "2",
                                 "--out", str(root / "expert.npz"), *_params(repo)])
    assert result.exit_code == 0, result.output
    assert "(its success: env 2/2, paper" in result.output
    stored = runner.invoke(app, [*args, "--out", str(root / "stored.json"), "--workers", "1",
                                 "--expert-runs", str(root / "expert.npz"), *_params(repo, "--set", "evaluate.videos=0")])
    assert stored.exit_code == 0, stored.output
    from_file = json.loads((root / "stored.json").read_text())
    for distribution in ("paper", "env"):
        assert _outcomes(results[distribution]["per_case"]) == _outcomes(from_file[distribution]["per_case"])
    more = runner.invoke(app, [*args[:-1], "3", "--out", str(root / "more.json"),
                               "--expert-runs", str(root / "expert.npz"), *_params(repo)])
    assert more.exit_code == 2 and "lacks 1 of the 3 cases (first seed 100002)" in more.output, more.output

    # closed loop that never re-plans is open loop, exactly; re-planning runs and changes the run
    never = evaluate(replace(cfg, replan_every=70), [100000], progress=False)["per_case"][0]
    assert never["final"] == metrics["per_case"][0]["final"]
    often = evaluate(replace(cfg, replan_every=7), [100000], progress=False)
    assert often["replan_every"] == 7 and often["per_case"][0]["final"] != never["final"]


@pytest.mark.sim
@pytest.mark.ray
def test_evaluation_on_a_loopback_ray_cluster_equals_the_local_pool(door_kodex) -> None:
    cfg = replace(_kodex_config(door_kodex["root"]), expert_reference=True)
    local = evaluate(cfg, [100000, 100001], workers=2, progress=False)
    on_ray = evaluate(cfg, [100000, 100001], workers=2, progress=False, backend="ray")
    assert _outcomes(on_ray["per_case"]) == _outcomes(local["per_case"])
    assert [case["seed"] for case in on_ray["per_case"]] == [100000, 100001]


def test_unknown_method_and_missing_model_are_one_line_errors(repo: Path, tmp_path: Path) -> None:
    runner = CliRunner()
    result = runner.invoke(app, ["evaluate", "--task", "door", "--method", "bc", *_params(repo)])
    assert result.exit_code == 2 and "no variant 'bc' in methods (known: bc-gt, bc-image, dp-gt" in result.output
    result = runner.invoke(app, ["evaluate", "--task", "door", "--method", "kodex", *_params(repo),
                                 "--set", "methods.kodex.method=kodx"])
    assert result.exit_code == 2 and "methods.kodex.method: unknown method 'kodx'; known methods: bc," in result.output
    result = runner.invoke(app, ["evaluate", "--task", "door", "--method", "kodex",
                                 "--model", str(tmp_path / "none.pt"), *_params(repo)])
    assert result.exit_code == 2 and "model checkpoint not found" in result.output
    assert len(result.output.strip().splitlines()) == 1


def test_pose_tracking_tasks_record_that_no_controller_is_trained(repo: Path, tmp_path: Path) -> None:
    result = CliRunner().invoke(app, ["train-controller", "--task", "insertion", "--out", str(tmp_path / "c.pt"),
                                      "--metrics", str(tmp_path / "c.json"), *_params(repo)])
    assert result.exit_code == 0, result.output
    assert json.loads((tmp_path / "c.json").read_text())["kind"] == "pose_tracking"
    assert load_controller(tmp_path / "c.pt", task="insertion") is None
    assert (tmp_path / "c_loss.csv").read_text().startswith("epoch,")  # beside --metrics
