"""Diffusion Policy (korol.methods.diffusion, korol.models.unet1d): the U-Net's shapes and
conditioning, its size at the reference's widths, denoising a toy conditional distribution, and
a policy trained on the blob task through the method contract."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from korol.config import load_params
from korol.data.store import open_store
from korol.errors import KorolError
from korol.methods import Observation, fit_variant, load_agent
from korol.methods.diffusion import window_targets
from korol.models.unet1d import ConditionalUnet1D
from korol.tasks import get_task
from tests.synthetic import make_blob_store

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("horizon", [8, 16, 32])
def test_unet_keeps_the_trajectory_shape_and_reads_its_condition(horizon: int) -> None:
    torch.manual_seed(0)
    net = ConditionalUnet1D(5, 6, down_dims=(16, 32, 64), kernel=5, groups=8, step_dim=16)
    a, k = torch.randn(3, horizon, 5), torch.tensor([0, 10, 99])
    cond = torch.randn(3, 6)
    out = net(a, k, cond)
    assert out.shape == a.shape
    assert not torch.allclose(out, net(a, k, cond + 1.0))  # FiLM: the condition matters
    assert not torch.allclose(out, net(a, k + 1, cond))  # so does the noise level
    with pytest.raises(ValueError, match="divisible by 4"):
        net(torch.randn(1, 6, 5), torch.tensor([1]), torch.randn(1, 6))


def test_unet_at_the_reference_widths_has_the_reference_size() -> None:
    """256/512/1024, kernel 5, 8 groups, 256-d step: door GT (34-d states, two 34-d observations)."""
    net = ConditionalUnet1D(34, 68)
    assert sum(p.numel() for p in net.parameters()) == 66_242_082


def test_window_targets_pad_by_repetition() -> None:
    obs, target = window_targets(20, 2, 16, 8)
    assert len(obs) == 13 == len(target)  # t = 0 .. L - 8
    assert obs[0].tolist() == [0, 0] and target[0].tolist() == list(range(16))
    assert obs[-1].tolist() == [11, 12] and target[-1].tolist() == list(range(12, 20)) + [19] * 8


def test_ddpm_denoises_a_toy_conditional_distribution() -> None:
    """Trajectories are +0.5 or -0.5 everywhere, as the condition says; sampled ones follow it."""
    from diffusers import DDPMScheduler

    torch.manual_seed(0)
    net = ConditionalUnet1D(1, 1, down_dims=(16, 32), kernel=3, groups=4, step_dim=16)
    sched = DDPMScheduler(num_train_timesteps=50, beta_schedule="squaredcos_cap_v2", clip_sample=True,
                          prediction_type="epsilon")
    opt = torch.optim.AdamW(net.parameters(), lr=3e-3)
    for _ in range(200):  # the sampled means land within 0.07 of +-0.5 (seeds 0-2; 400 steps: 0.03)
        c = torch.randint(0, 2, (64, 1)).float() * 2 - 1
        x = (0.5 * c)[:, None, :].expand(64, 8, 1)
        noise = torch.randn_like(x)
        k = torch.randint(0, 50, (64,))
        loss = ((net(sched.add_noise(x, noise, k), k, c) - noise) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    sched.set_timesteps(50)
    net.eval()
    with torch.no_grad():
        c = torch.tensor([[1.0]] * 16 + [[-1.0]] * 16)
        a = torch.randn(32, 8, 1, generator=torch.Generator().manual_seed(1))
        for k in sched.timesteps:
            a = sched.step(net(a, k, c), k, a).prev_sample
    means = a.mean(dim=(1, 2))
    assert torch.all((means[:16] - 0.5).abs() < 0.15) and torch.all((means[16:] + 0.5).abs() < 0.15), means


def test_dp_learns_the_blob_task_through_the_method_contract(tmp_path: Path) -> None:
    store = open_store(make_blob_store(tmp_path, episodes=16, steps=20, size=16))
    small = ["down_dims=[16,32]", "step_dim=16", "groups=4", "train_steps=20",
             "warmup_steps=20", "lr=3.0e-3"]
    params = load_params(REPO / "params.yaml", [f"methods.dp-gt.{s}" for s in small] + [
        "methods.dp-gt.epochs=150", "methods.dp-gt.batch_size=64", "methods.dp-gt.validate_every=50",
        *[f"methods.dp-image.{s}" for s in small], "methods.dp-image.epochs=1", "methods.dp-image.batch_size=64",
        "methods.dp-image.encoder.feature_size=8", "methods.dp-image.validate_every=1"])
    metrics = fit_variant(params, "dp-gt", store, tmp_path / "gt.pt", curves=tmp_path / "gt.csv")
    assert metrics["final_val_loss"] < 0.25, metrics  # the untrained eps prediction scores about 1
    agent = load_agent(tmp_path / "gt.pt", "dp-gt", get_task("door"))
    assert agent.history == 2 and agent.needs == {"robot_state", "object_state"}
    robot, obj = store.read("robot_state"), store.read("object_state")
    errors, still = [], []
    for e in store.val_episodes:
        s = int(store.episode_starts[e])
        obs = Observation(robot_state=robot[s].astype(np.float64), object_state=obj[s].astype(np.float64))
        agent.reset()
        chunk = agent.act([obs], 30)
        assert chunk.shape == (9, 2)
        errors.append(np.sqrt(np.mean((chunk[1:] - robot[s + 1:s + 9]) ** 2)))
        still.append(np.sqrt(np.mean((robot[s] - robot[s + 1:s + 9]) ** 2)))
        agent.reset()
        assert np.array_equal(agent.act([obs], 30), chunk)  # re-seeded at each episode
    assert np.mean(errors) < 0.5 * np.mean(still), (errors, still)
    # the evaluate-time sampler: 10 deterministic DDIM steps on the same checkpoint do as well
    fast = load_agent(tmp_path / "gt.pt", "dp-gt", get_task("door"), {"inference_steps": 10, "sampler": "ddim"})
    assert len(fast.scheduler.timesteps) == 10
    fast_errors = []
    for e in store.val_episodes:
        s = int(store.episode_starts[e])
        obs = Observation(robot_state=robot[s].astype(np.float64), object_state=obj[s].astype(np.float64))
        fast.reset()
        fast_errors.append(np.sqrt(np.mean((fast.act([obs], 30)[1:] - robot[s + 1:s + 9]) ** 2)))
    assert np.mean(fast_errors) < 0.75 * np.mean(still), (fast_errors, errors, still)  # DDPM: below 0.5
    with pytest.raises(KorolError, match="inference_steps 21: at most the model's train_steps"):
        load_agent(tmp_path / "gt.pt", "dp-gt", get_task("door"), {"inference_steps": 21, "sampler": "ddpm"})
    fit_variant(params, "dp-image", store, tmp_path / "image.pt")
    image = load_agent(tmp_path / "image.pt", "dp-image", get_task("door"))
    assert image.needs == {"robot_state", "rgbd", "goal"} and image.feature_encoder() is not None
