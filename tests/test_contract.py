"""Every registered method through the whole contract on a tiny real store: fit, the checkpoint
saved and loaded back as an agent, and one episode in the task's simulator through the runner
(``korol.rollout.execute.run_episode``), observing only what the agent declares."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from korol.config import load_params
from korol.data.store import open_store
from korol.methods import fit_variant, list_methods, load_agent
from korol.rollout.execute import run_episode
from korol.tasks import get_task

REPO = Path(__file__).resolve().parents[1]
# one variant per single-task method, at a tiny scale; the multi-task methods need the four ADROIT
# stores together and have their own test (tests/test_multi.py)
VARIANTS = {
    "kodex": ("kodex", []),
    "korol": ("korol", ["epochs=1", "iterations_per_epoch=1", "batch_size=2", "horizon=5"]),
    "bc": ("bc-image", ["epochs=1", "validate_every=1"]),
    "ndp": ("ndp-gt", ["epochs=2", "validate_every=1"]),
    "diffusion-policy": ("dp-gt", ["down_dims=[16,32]", "step_dim=16", "groups=4", "train_steps=10",
                                   "warmup_steps=2", "epochs=1", "batch_size=16", "validate_every=1"]),
    "mean-plan": ("mean-plan", []),
    "nearest-demo": ("nearest-demo", []),
}
MULTI_TASK = {"korol-multi", "kodex-multi"}


def test_every_registered_method_is_covered() -> None:
    assert set(list_methods()) == set(VARIANTS) | MULTI_TASK


@pytest.mark.sim
@pytest.mark.parametrize("method", sorted(VARIANTS))
def test_fit_save_load_and_one_episode(method: str, insertion_store: Path, tmp_path: Path) -> None:
    variant, sets = VARIANTS[method]
    params = load_params(REPO / "params.yaml", [f"methods.{variant}.{s}" for s in sets])
    store = open_store(insertion_store)
    metrics = fit_variant(params, variant, store, tmp_path / "m.pt")
    assert isinstance(metrics, dict) and (tmp_path / "m.pt").is_file()
    spec = get_task("insertion")
    agent = load_agent(tmp_path / "m.pt", variant, spec)
    assert agent.needs <= {"robot_state", "object_state", "rgbd", "goal"}
    env = spec.make_env(image_size=16, distribution="env")
    try:
        horizon = 12
        episode = run_episode(env, 100_000, agent, horizon)  # insertion: pose tracking, no controller
        assert len(episode.history) == horizon and episode.calls >= 1
        assert episode.first_chunk.shape[1] == spec.robot_state_dim and np.all(np.isfinite(episode.first_chunk))
        if agent.needs & {"rgbd"}:
            assert agent.image is not None and agent.image.size == 16
    finally:
        env.close()
