"""NDP (korol.methods.ndp): the DMP against its closed form and against the reference's update
order written out, and learning the synthetic blob task through the method contract."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from korol.config import load_params
from korol.data.store import open_store
from korol.methods import Observation, fit_variant, load_agent
from korol.methods.ndp import DmpNet, dmp_rollout
from korol.tasks import get_task
from tests.synthetic import make_blob_store

REPO = Path(__file__).resolve().parents[1]


def test_without_forcing_the_dmp_is_the_critically_damped_spring() -> None:
    """w = 0: y'' + a_z y' + (a_z^2 / 4)(y - g) = 0, so y = g + (e0 + (omega e0 + v0) t) e^(-omega t)
    with omega = a_z / 2, e0 = y0 - g, v0 = 0.01; Euler with a small step follows it."""
    y0, g = torch.tensor([[0.3, -1.0]], dtype=torch.float64), torch.tensor([[1.0, 2.0]], dtype=torch.float64)
    dt, points, a_z = 1e-4, 10001, 25.0
    traj = dmp_rollout(y0, g, torch.zeros(1, 2, 30, dtype=torch.float64), points, a_z, dt)[0]
    omega = a_z / 2
    for i in (100, 1000, 5000, 10000):
        t = i * dt
        e0 = (y0 - g)[0]
        expected = g[0] + (e0 + (omega * e0 + 0.01) * t) * math.exp(-omega * t)
        np.testing.assert_allclose(traj[i].numpy(), expected.numpy(), atol=2e-3)
    assert traj.shape == (points, 2) and torch.equal(traj[0], y0[0])


@pytest.mark.parametrize("points", [2, 3, 50])
def test_the_dmp_follows_the_reference_update_order(points: int) -> None:
    """dmp_layer.py's integrate, one scalar at a time: x first, psi at the new x, y with the old z
    (dmp_rollout computes the same recursion in closed form)."""
    rng = np.random.default_rng(0)
    d, n_basis, a_z, dt = 3, 30, 25.0, 0.01
    y0, g, w = rng.normal(size=d), rng.normal(size=d), rng.normal(size=(d, n_basis)) * 50
    got = dmp_rollout(*(torch.from_numpy(a)[None] for a in (y0, g, w)), points, a_z, dt)[0].numpy()
    c = np.exp(-np.linspace(0, 1, n_basis))
    h = n_basis ** 1.5 / c
    for k in range(d):
        y, z, x, ys = y0[k], 0.01, 1.0, [y0[k]]
        for _ in range(points - 1):
            x = x + (-x) * dt
            psi = np.exp(-h * (x - c) ** 2)
            f = (w[k] @ psi) * x * (g[k] - y0[k]) / psi.sum()
            dz = a_z * (a_z / 4 * (g[k] - y) - z) + f
            y, z = y + z * dt, z + dz * dt
            ys.append(y)
        np.testing.assert_allclose(got[:, k], ys, rtol=1e-10, atol=1e-12)


def test_the_network_output_is_goal_then_weights_per_dimension() -> None:
    net = DmpNet(4, [16], n_basis=5, output_scale=1000.0)
    s0 = torch.rand(2, 4)
    goal, w = net(s0)
    raw = net.net(s0) * 1000.0
    assert goal.shape == (2, 4) and w.shape == (2, 4, 5) and raw.shape == (2, 4 * 5 + 8)
    assert torch.equal(goal, raw[:, :4]) and torch.equal(w[:, 1], raw[:, 4 + 5:4 + 10])


def test_ndp_learns_the_blob_task_through_the_method_contract(tmp_path: Path) -> None:
    store = open_store(make_blob_store(tmp_path, episodes=16, steps=20, size=16))
    params = load_params(REPO / "params.yaml", ["methods.ndp-gt.epochs=2000", "methods.ndp-gt.validate_every=2000",
                                                "methods.ndp-image.epochs=2", "methods.ndp-image.validate_every=1",
                                                "methods.ndp-image.horizon=10"])
    metrics = fit_variant(params, "ndp-gt", store, tmp_path / "gt.pt", curves=tmp_path / "gt.csv")
    # standing still at x0 misses the move toward g: the plan must beat it by far
    robot = store.read("robot_state")
    still = np.mean([np.sqrt(np.mean((robot[s:e] - robot[s]) ** 2))
                     for s, e in zip(store.episode_starts[store.val_episodes], store.episode_ends[store.val_episodes])])
    # measured: 0.50 x (seed 0 in this test's one thread), 0.21-0.39 x over seeds 0-3 and 1-2 threads;
    # the training is chaotic in float rounding (the same DMP looped in Python: 0.20-0.31 x)
    assert metrics["final_val_plan_rms"] < 0.6 * still, (metrics, still)
    spec = get_task("door")
    agent = load_agent(tmp_path / "gt.pt", "ndp-gt", spec)
    assert agent.needs == {"robot_state", "object_state"}
    e = int(store.val_episodes[0])
    obs = Observation(robot_state=robot[store.episode_starts[e]].astype(np.float64),
                      object_state=store.read("object_state")[store.episode_starts[e]].astype(np.float64))
    assert agent.act([obs], 30).shape == (31, 2)  # the DMP integrates past the demos' length
    fit_variant(params, "ndp-image", store, tmp_path / "image.pt")
    image = load_agent(tmp_path / "image.pt", "ndp-image", spec)
    assert image.needs == {"robot_state", "rgbd", "goal"} and image.feature_encoder() is not None
