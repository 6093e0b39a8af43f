"""The method contract: a method of one's own through train and evaluate without editing korol,
the runner's plumbing (an exact plan re-planned reproduces the open-loop run), and BC."""

from __future__ import annotations

import json
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from typer.testing import CliRunner

from korol.config import load_params
from korol.data.store import open_store
from korol.errors import KorolError
from korol.rollout.execute import run_episode
from korol.methods import Agent, Observation, fit_variant, load_agent
from korol.tasks import get_task
from stages.cli import app
from tests.synthetic import make_blob_store

REPO = Path(__file__).resolve().parents[1]

TOY_METHOD = '''
"""A method of a user's own: replays its first training demo, shifted to the case's start."""
from korol.checkpoint import save_checkpoint
from korol.methods import Agent, Method, Settings, register
import numpy as np
import torch
from pydantic import Field


class ToySettings(Settings):
    scale: float = Field(gt=0)


class ToyAgent(Agent):
    needs = frozenset({"robot_state"})

    def __init__(self, demo):
        self.demo = demo

    def act(self, observations, steps_left):
        now = observations[-1]
        # the runner hands over only what was declared
        assert now.object_state is None and now.rgbd is None and now.goal is None
        plan = self.demo[: steps_left + 1] - self.demo[0] + now.robot_state
        return np.concatenate([plan, np.repeat(plan[-1:], steps_left + 1 - len(plan), 0)])


@register
class ToyMethod(Method):
    name = "toy"
    Settings = ToySettings

    def fit(self, store, run):
        demo = store.episode(int(store.train_episodes[0]), "robot_state").astype(np.float64)
        save_checkpoint(run.out, {**run.header(store, self.name), "demo": torch.from_numpy(demo * run.settings.scale)})
        return {"demo_steps": float(len(demo))}

    def load(self, payload, spec):
        return ToyAgent(payload["demo"].numpy())
'''


@pytest.mark.sim
def test_a_method_from_a_module_of_ones_own_trains_and_evaluates(insertion_store: Path, tmp_path: Path,
                                                                 monkeypatch) -> None:
    (tmp_path / "my_toy_method.py").write_text(textwrap.dedent(TOY_METHOD))
    monkeypatch.syspath_prepend(str(tmp_path))  # spawned workers inherit sys.path
    params = yaml.safe_load((REPO / "params.yaml").read_text())
    params["methods"]["toy"] = {"method": "toy", "module": "my_toy_method", "scale": 1.0}
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    common = ["--task", "insertion", "--method", "toy", "--params", str(tmp_path / "params.yaml"), "--no-track"]
    runner = CliRunner()
    result = runner.invoke(app, ["train", *common, "--dataset", str(insertion_store),
                                 "--out", str(tmp_path / "toy.pt")])
    assert result.exit_code == 0, result.output
    assert json.loads((tmp_path / "toy_train.json").read_text())["runs"] == "toy"
    result = runner.invoke(app, ["train-controller", *common[:2], "--params", str(tmp_path / "params.yaml"),
                                 "--dataset", str(insertion_store), "--out", str(tmp_path / "c.pt"),
                                 "--metrics", str(tmp_path / "c.json")])  # pose tracking: a marker
    assert result.exit_code == 0, result.output
    result = runner.invoke(app, ["evaluate", *common, "--model", str(tmp_path / "toy.pt"), "--cases", "2",
                                 "--controller", str(tmp_path / "c.pt"),
                                 "--workers", "2", "--out", str(tmp_path / "toy.json"),
                                 "--set", "evaluate.distributions=[env]", "--set", "evaluate.videos=0"])
    assert result.exit_code == 0, result.output
    res = json.loads((tmp_path / "toy.json").read_text())
    assert res["runs"] == "toy" and res["env"]["cases"] == 2 and res["env"]["plan_rms_mean"] is not None
    assert res["provenance"]["cpu"] and res["provenance"]["wall_s"] > 0  # where and when it was evaluated

    params["methods"]["toy"]["scale"] = "big"
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    result = runner.invoke(app, ["train", *common, "--dataset", str(insertion_store), "--out", str(tmp_path / "t2.pt")])
    assert result.exit_code == 2 and "methods.toy.scale: Input should be a valid number" in result.output


class _Replay(Agent):
    """An exact planner: at step t it returns the open-loop plan from step t on."""

    def __init__(self, plan: np.ndarray, horizon: int, chunk: int | None = None) -> None:
        self.plan, self.horizon, self.chunk = plan, horizon, chunk
        self.calls: list[int] = []

    def act(self, observations, steps_left):
        t = self.horizon - steps_left
        self.calls.append(t)
        k = steps_left if self.chunk is None else min(self.chunk, steps_left)
        return self.plan[t: t + k + 1]


@pytest.mark.sim
@pytest.mark.parametrize("task", ["door", "insertion"])
def test_re_planning_an_exact_plan_reproduces_the_open_loop_run(task: str, dapg_dir: Path) -> None:
    """The runner's plumbing: chunks, re-planning and the controller's rows line up, so a planner
    whose re-plans continue its first plan, or a policy returning that plan 3 steps at a time,
    gives the open-loop run step for step (with inverse dynamics and with pose tracking)."""
    from korol.experts import make_expert

    spec = get_task(task)
    env = spec.make_env(image_size=16, distribution="env")
    try:
        horizon = 30
        expert = make_expert(spec, expert_dir=str(dapg_dir)) if task == "door" else make_expert(spec)
        env.reset(7)
        expert.reset(env, 7)
        states = [env.robot_state()]
        for _ in range(horizon):
            env.step(np.asarray(expert.act(env), np.float64))
            states.append(env.robot_state())
        plan = np.asarray(states)
        controller = None
        if spec.actuation == "inverse_dynamics":
            # any fixed function of both rows: it checks that row t and t + 1 reach it
            controller = lambda x, xn: (xn + 0.5 * (xn - x))[: spec.action_dim]  # noqa: E731
        reference = run_episode(env, 7, _Replay(plan, horizon), horizon, 0, controller).history
        for every, chunk in ((10, None), (7, None), (0, 3)):
            agent = _Replay(plan, horizon, chunk)
            episode = run_episode(env, 7, agent, horizon, every, controller)
            assert [dict(m) for m in episode.history] == [dict(m) for m in reference], (every, chunk)
            assert agent.calls == list(range(0, horizon, every or chunk))
    finally:
        env.close()


def test_bc_learns_the_blob_dynamics_and_declares_what_it_observes(tmp_path: Path) -> None:
    store = open_store(make_blob_store(tmp_path, episodes=12, steps=10, size=16))
    sets = ["methods.bc-gt.epochs=1000", "methods.bc-gt.lr=3.0e-3", "methods.bc-gt.lr_decay_every=100",
            "methods.bc-gt.validate_every=500", "methods.bc-image.epochs=2", "methods.bc-image.validate_every=1"]
    params = load_params(REPO / "params.yaml", sets)
    gt = fit_variant(params, "bc-gt", store, tmp_path / "gt.pt", curves=tmp_path / "gt.csv")
    mean = fit_variant(params, "mean-plan", store, tmp_path / "mean.pt")
    # x' = 0.8 x + 0.2 o with o fixed per episode: the MLP learns it (held-out: 0.13 against 0.27)
    assert gt["final_val_plan_rms"] < 0.7 * mean["val_plan_rms"], (gt, mean)
    spec = get_task("door")
    agent = load_agent(tmp_path / "gt.pt", "bc-gt", spec)
    assert agent.needs == frozenset({"robot_state", "object_state"}) and agent.feature_encoder() is None
    e = int(store.train_episodes[0])
    x, o = store.episode(e, "robot_state").astype(np.float64), store.episode(e, "object_state").astype(np.float64)
    planned = agent.act([Observation(robot_state=x[0], object_state=o[0])], len(x) - 1)
    assert planned.shape == x.shape and np.sqrt(np.mean((planned - x) ** 2)) < 0.05  # open loop

    fitted = fit_variant(params, "bc-image", store, tmp_path / "image.pt")
    # one encoder pass in train mode a step: x_t's frame (x_t+1's object part is no target)
    encoder = torch.load(tmp_path / "image.pt", weights_only=True)["encoder"]
    assert int(encoder["stem.1.num_batches_tracked"]) == fitted["steps"] > 0
    image = load_agent(tmp_path / "image.pt", "bc-image", spec)
    assert image.needs == frozenset({"robot_state", "rgbd", "goal"}) and image.feature_encoder() is not None
    assert image.image.size == 16
    frame = store.episode(e, "rgbd")[0]
    assert image.act([Observation(robot_state=x[0], rgbd=frame, goal=np.zeros(0))], 5).shape == (6, 2)
    with pytest.raises(KorolError, match="'bc-image' model of task 'door', not 'bc-gt'"):
        load_agent(tmp_path / "image.pt", "bc-gt", spec)


class _Ramp(Agent):
    """Re-plans from the measured state every step, asking for +0.1 of gripper opening."""

    needs = frozenset({"robot_state"})

    def act(self, observations, steps_left):
        now = observations[-1].robot_state
        return np.stack([now, now + np.eye(len(now))[6] * 0.1])


@pytest.mark.sim
def test_a_commanded_gripper_continues_from_its_last_target_when_re_planning() -> None:
    """Kinova's gripper opening is commanded, not servoed: a re-plan adds its change to the last
    target, so a ramp asked for 0.1 a step crosses the 0.9 that opens the gripper."""
    spec = get_task("insertion")
    assert spec.commanded_dims == (6,) and get_task("door").commanded_dims == ()
    env = spec.make_env(image_size=16, distribution="env")
    try:
        sent = []
        step = env.step
        env.step = lambda a: (sent.append(np.array(a)), step(a))[1]  # record the targets sent
        env.reset(0)
        start = env.robot_state()[6]
        run_episode(env, 0, _Ramp(), 6, 0)
        np.testing.assert_allclose([a[6] for a in sent], start + 0.1 * np.arange(1, 7))
    finally:
        env.close()
