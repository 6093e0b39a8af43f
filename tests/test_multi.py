"""The multi-task Koopman operator K_multi: several tasks' stores as one (joints aligned by name
and zero-padded as the paper's appendix says), the padding kept out of the loss, and
train-multi / evaluate end to end on door and tool."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from korol.data.episodes import Episode, write_episode
from korol.data.multi import MultiStore, joint_layout
from korol.data.store import build_store, open_store
from korol.errors import KorolError
from korol.tasks import get_task
from stages.cli import app
from tests.conftest import DAPG_DIR, REPO

ADROIT = ("door", "tool", "relocation", "reorientation")


def test_joints_align_as_the_reference_pads_them() -> None:
    names, index = joint_layout([get_task(t) for t in ADROIT])
    assert len(names) == 30 and names[:6] == ["ARTx", "ARTy", "ARTz", "ARRx", "ARRy", "ARRz"]
    # hychen-naza/KOROL utils/demo_loader.py, multi_task=True: door pad[2:], hammer pad[3:5] and
    # pad[6:], relocate as is, pen pad[6:]
    assert index["door"].tolist() == list(range(2, 30))
    assert index["tool"].tolist() == [3, 4, *range(6, 30)]
    assert index["relocation"].tolist() == list(range(30))
    assert index["reorientation"].tolist() == list(range(6, 30))


def _store(root: Path, task: str, episodes: int, steps: int, seed: int) -> Path:
    """A store of ``task``'s sizes with random states and a blank 16 px frame."""
    spec = get_task(task)
    rng = np.random.default_rng(seed)
    for e in range(episodes):
        t1 = steps + 1
        write_episode(root / task, Episode(
            seed=e, robot_state=rng.normal(seed, 1 + seed, (t1, spec.robot_state_dim)),
            action=rng.normal(0, 1, (steps, spec.action_dim)),
            object_state=rng.normal(0, 1, (t1, spec.object_state_dim)),
            goal=rng.normal(0, 1, (t1, spec.goal_dim)), rgb=rng.integers(0, 255, (t1, 16, 16, 3), np.uint8),
            depth_mm=np.full((t1, 16, 16), 900, np.uint16), measures={}, initial_state={}, success=True,
            spec={"name": task, "goal_dim": spec.goal_dim}))
    build_store(task, root / task, root / f"{task}.zarr", depth_clip=2.0, chunk_frames=64, val_fraction=0.25,
                seed=0, progress=False)
    return root / f"{task}.zarr"


def test_multi_store_pads_masks_and_pools_statistics(tmp_path: Path) -> None:
    door = open_store(_store(tmp_path, "door", 4, 10, seed=1), "door")
    reloc = open_store(_store(tmp_path, "relocation", 4, 15, seed=2), "relocation")
    multi = MultiStore([door, reloc], [get_task("door"), get_task("relocation")])
    assert multi.n_episodes == 8 and multi.n_frames == 4 * 11 + 4 * 16 and multi.goal_dim == 3
    robot, mask = multi.read("robot_state"), multi.robot_mask
    np.testing.assert_array_equal(robot[:44, 2:], door.read("robot_state"))
    assert not robot[:44, :2].any() and not mask[:44, :2].any() and mask[:44, 2:].all() and mask[44:].all()
    assert not multi.read("goal")[:44].any()  # the door has no goal: zeros
    np.testing.assert_array_equal(multi.read("goal")[44:], reloc.read("goal"))
    assert multi.train_episodes.tolist() == door.train_episodes.tolist() + (reloc.train_episodes + 4).tolist()
    # pooled training statistics = those of the union's training frames, per joint where it exists
    train = np.concatenate([np.arange(multi.episode_starts[e], multi.episode_ends[e]) for e in multi.train_episodes])
    for j in (0, 5):  # ARTx: relocation only; ARRz: both
        real = train[mask[train, j] > 0]
        assert multi.stats("robot_state")["mean"][j] == pytest.approx(robot[real, j].mean(), rel=1e-4)
        assert multi.stats("robot_state")["std"][j] == pytest.approx(robot[real, j].std(), rel=1e-3)
    rgbd = multi.read("rgbd")[train].astype(np.float64)
    assert multi.stats("rgbd")["mean"][0] == pytest.approx(rgbd[:, 0].mean(), rel=1e-4)
    with pytest.raises(KorolError, match="pass the specs in the stores' order"):
        MultiStore([door, reloc], [get_task("relocation"), get_task("door")])


def test_padding_never_enters_the_loss(tmp_path: Path) -> None:
    from korol.methods import resolve_variant
    from korol.config import load_params
    from korol.koopman import lifted_dim
    from korol.methods.korol.train import KorolTrainer

    door = open_store(_store(tmp_path, "door", 4, 10, seed=1), "door")
    reloc = open_store(_store(tmp_path, "relocation", 4, 10, seed=2), "relocation")
    multi = MultiStore([door, reloc], [get_task("door"), get_task("relocation")], keys=("rgbd",))
    p = load_params(REPO / "params.yaml", ["methods.korol-multi.horizon=1", "methods.korol-multi.tasks=[door,relocation]"])
    trainer = KorolTrainer(multi, resolve_variant(p, "korol-multi").settings, seed=0)
    trainer.refit_operator()
    door_windows, reloc_windows = np.array([[0, 3], [1, 0]]), np.array([[5, 3], [6, 0]])
    before = [trainer.window_loss(w).item() for w in (door_windows, reloc_windows)]
    assert trainer.K.shape[0] == lifted_dim(30, 8)
    trainer.K[0] += 100.0  # the next ARTx, which the door lacks, predicted very wrong
    after = [trainer.window_loss(w).item() for w in (door_windows, reloc_windows)]
    assert after[0] == pytest.approx(before[0], rel=1e-6) and after[1] > before[1] + 10


def test_variant_checks(tmp_path: Path) -> None:
    result = CliRunner().invoke(app, ["train-multi", "--method", "korol", "--params", str(REPO / "params.yaml")])
    assert result.exit_code == 2 and "not a multi-task variant" in result.output
    result = CliRunner().invoke(app, ["train-multi", "--method", "korol-multi", "--params", str(REPO / "params.yaml"),
                                      "--set", "methods.korol-multi.tasks=[door,tool]",
                                      "--set", "base.multi_task=[korol-multi]"])
    assert result.exit_code == 2 and "differ from base.multi_tasks" in result.output
    result = CliRunner().invoke(app, ["train-multi", "--method", "korol-multi", "--params", str(REPO / "params.yaml"),
                                      "--set", "base.tasks=[door,tool]"])
    assert result.exit_code == 2 and "base.multi_tasks: 'relocation' is not in base.tasks" in result.output
    result = CliRunner().invoke(app, ["train", "--task", "door", "--method", "korol-multi", "--params",
                                      str(REPO / "params.yaml"), "--dataset", str(_store(tmp_path, "door", 4, 10, 1)),
                                      "--out", str(tmp_path / "m.pt"), "--no-track"])
    assert result.exit_code == 2 and "korol-stage train-multi --method korol-multi" in result.output


@pytest.mark.sim
def test_train_multi_then_evaluate_each_task(tmp_path: Path) -> None:
    if DAPG_DIR is None:
        pytest.skip("DAPG policies not found: set KOROL_DAPG_DIR to ../shared/experts/dapg")
    small = ["--params", str(REPO / "params.yaml"), "--set", "generate_demos.image_size=16",
             "--set", "generate_demos.distribution=env"]

    def invoke(args: list[str], code: int = 0) -> str:
        result = CliRunner().invoke(app, [*args, *small])
        assert result.exit_code == code, result.output
        return result.output

    for task in ("door", "tool"):
        invoke(["generate-demos", "--task", task, "--out", str(tmp_path / "demos" / task), "--no-track",
                "--set", "generate_demos.num_demos=2", "--set", "generate_demos.workers=1",
                "--set", f"generate_demos.expert_dir={DAPG_DIR}"])
        invoke(["build-dataset", "--task", task, "--demos", str(tmp_path / "demos" / task),
                "--out", str(tmp_path / "datasets" / f"{task}.zarr"), "--no-track"])
        invoke(["train-controller", "--task", task, "--dataset", str(tmp_path / "datasets" / f"{task}.zarr"),
                "--out", str(tmp_path / task / "controller.pt"), "--metrics", str(tmp_path / task / "c.json"),
                "--set", "train_controller.epochs=2", "--set", "train_controller.patience=2", "--no-track"])
    model = tmp_path / "multi" / "korol-multi.pt"
    said = invoke(["train-multi", "--method", "korol-multi", "--datasets", str(tmp_path / "datasets"),
                   "--out", str(model), "--metrics", str(tmp_path / "multi" / "train.json"),
                   "--plots", str(tmp_path / "multi" / "plots"), "--no-track",
                   "--set", "methods.korol-multi.tasks=[door,tool]", "--set", "base.multi_tasks=[door,tool]",
                   "--set", "methods.korol-multi.epochs=1",
                   "--set", "methods.korol-multi.iterations_per_epoch=1", "--set", "methods.korol-multi.batch_size=2",
                   "--set", "methods.korol-multi.horizon=10"])
    assert "door+tool: korol-multi" in said and "on 4 episodes" in said
    payload = torch.load(model, weights_only=True)
    assert payload["method"] == "korol-multi" and payload["n"] == 28  # door's joints hold the tool's
    from korol.methods import load_agent

    for task, n in (("door", 28), ("tool", 26)):
        agent = load_agent(model, "korol-multi", get_task(task))
        assert agent.joints.tolist() == payload["multi_task"]["joint_index"][task] and len(agent.joints) == n
        out = tmp_path / task / "korol-multi.json"
        invoke(["evaluate", "--task", task, "--method", "korol-multi", "--model", str(model),
                "--controller", str(tmp_path / task / "controller.pt"), "--out", str(out), "--cases", "1",
                "--workers", "1", "--set", "evaluate.videos=0", "--set", "evaluate.distributions=[env]", "--no-track"])
        assert json.loads(out.read_text())["env"]["cases"] == 1
    with pytest.raises(KorolError, match="not 'korol-multi' of 'relocation'"):
        load_agent(model, "korol-multi", get_task("relocation"))
    # the shared feature's linear probe, per task (the door has no goal: zeros fill the encoder's)
    for task in ("door", "tool"):
        out = tmp_path / task / "probe_multi.json"
        invoke(["probe", "--task", task, "--multi", "--models", str(tmp_path / "multi"),
                "--dataset", str(tmp_path / "datasets" / f"{task}.zarr"), "--out", str(out), "--no-track",
                "--set", "base.multi_task=[korol-multi]", "--set", "base.multi_tasks=[door,tool]",
                "--set", "methods.korol-multi.tasks=[door,tool]", "--first-frames", "10", "--distribution", "reference"])
        probe = json.loads(out.read_text())
        assert list(probe["variants"]) == ["korol-multi"]
        assert {"trained", "untrained"} <= probe["variants"]["korol-multi"].keys()
        first = probe["first_frames"]  # the first frames of 10 reference cases, cross-validated
        assert (first["distribution"], first["cases"]) == ("reference", 10)
        assert set(first["variants"]["korol-multi"]["trained"]["r2"]) == set(get_task(task).object_state_names)
