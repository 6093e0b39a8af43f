"""The Koopman core against known answers: hand-computed lifts, closed systems, lstsq."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from korol.koopman import (
    fit_operator,
    lift,
    lifted_dim,
    object_slice,
    robot_slice,
    rollout,
    unlift,
)


@pytest.mark.parametrize(
    ("n", "m", "p"),
    [(28, 8, 570), (26, 8, 511), (30, 8, 633), (24, 8, 456), (28, 7, 546), (1, 0, 3), (0, 1, 3)],
)
def test_lifted_dim_matches_paper_sizes(n: int, m: int, p: int) -> None:
    assert lifted_dim(n, m) == p
    x, o = np.ones(n), np.ones(m)
    assert lift(x, o).shape == (p,)


def test_lift_of_a_hand_computed_example() -> None:
    x = np.array([1.0, 2.0, 3.0])
    o = np.array([2.0, 5.0])
    expected = [
        1, 2, 3,            # x
        2, 3, 6,            # x0x1 x0x2 x1x2
        1, 4, 9,            # squares
        1, 8, 27,           # cubes
        2, 5,               # o
        10,                 # o0o1
        4, 25,              # squares
        8, 20, 50, 125,     # o0^2 o0, o0^2 o1, o1^2 o0, o1^2 o1
    ]
    np.testing.assert_array_equal(lift(x, o), expected)
    z = lift(x, o)
    np.testing.assert_array_equal(z[robot_slice(3)], x)
    np.testing.assert_array_equal(z[object_slice(3, 2)], o)
    np.testing.assert_array_equal(unlift(z, 3), x)


def test_lift_is_batched_over_leading_dimensions() -> None:
    rng = np.random.default_rng(0)
    x, o = rng.normal(size=(2, 5, 4)), rng.normal(size=(2, 5, 3))
    z = lift(x, o)
    assert z.shape == (2, 5, lifted_dim(4, 3))
    np.testing.assert_array_equal(z[1, 3], lift(x[1, 3], o[1, 3]))


def test_lift_rejects_mismatched_leading_dimensions() -> None:
    with pytest.raises(ValueError, match="leading dimensions"):
        lift(np.zeros((4, 3)), np.zeros((5, 2)))
    with pytest.raises(ValueError, match="both"):
        lift(np.zeros(3), torch.zeros(2))


def test_torch_and_numpy_lift_agree_and_torch_is_differentiable() -> None:
    rng = np.random.default_rng(1)
    x, o = rng.normal(size=(6, 5)), rng.normal(size=(6, 4))
    zt = lift(torch.from_numpy(x), torch.from_numpy(o))
    np.testing.assert_allclose(zt.numpy(), lift(x, o), rtol=1e-14, atol=0)
    xt = torch.from_numpy(x[:2]).requires_grad_()
    ot = torch.from_numpy(o[:2]).requires_grad_()
    assert torch.autograd.gradcheck(lift, (xt, ot))


def _simulate(step, x0: np.ndarray, steps: int) -> np.ndarray:
    traj = [x0]
    for _ in range(steps):
        traj.append(step(traj[-1]))
    return np.stack(traj)


def test_exact_recovery_of_a_nonlinear_system_closed_in_its_observables() -> None:
    # x1' = a x1, x2' = b x2 + c x1^2 is linear in z = (x1, x2, x1^2): z' = K z with
    a, b, c = 0.95, 0.8, 0.4
    K_true = np.array([[a, 0, 0], [0, b, c], [0, 0, a * a]])

    def step(x: np.ndarray) -> np.ndarray:
        return np.array([a * x[0], b * x[1] + c * x[0] ** 2])

    def observe(traj: np.ndarray) -> np.ndarray:
        return np.column_stack([traj[:, 0], traj[:, 1], traj[:, 0] ** 2])

    rng = np.random.default_rng(2)
    trajs = [observe(_simulate(step, rng.uniform(-1, 1, 2), 20)) for _ in range(10)]
    K, info = fit_operator(trajs, return_info=True)
    np.testing.assert_allclose(K, K_true, atol=1e-8)
    assert info.rank == 3 and info.n_pairs == 200 and info.residual_rms < 1e-8
    assert info.spectral_radius == pytest.approx(a, abs=1e-8)

    x0 = np.array([0.7, -0.3])
    truth = _simulate(step, x0, 50)
    z0 = observe(x0[None])[0]
    np.testing.assert_allclose(rollout(K, z0, 50)[:, :2], truth, atol=1e-8)


def test_exact_recovery_through_lift_for_a_decoupled_system() -> None:
    # Diagonal linear robot and object dynamics: every monomial of the lifting is an eigenfunction.
    ax = np.array([0.99, 0.9, -0.8])
    ao = np.array([0.97, 0.85])
    rng = np.random.default_rng(3)
    trajs = []
    for _ in range(30):
        x0, o0 = rng.uniform(-1, 1, 3), rng.uniform(-1, 1, 2)
        t = np.arange(25)[:, None]
        trajs.append(lift(x0 * ax**t, o0 * ao**t))
    K = fit_operator(trajs)
    p = lifted_dim(3, 2)
    assert K.shape == (p, p)
    # Robot rows of K: x_i' = a_i x_i exactly.
    np.testing.assert_allclose(K[:3, :3], np.diag(ax), atol=1e-8)
    np.testing.assert_allclose(K[:3, 3:], 0, atol=1e-8)

    x0, o0 = np.array([0.5, -0.4, 0.3]), np.array([-0.6, 0.2])
    plan = unlift(rollout(K, lift(x0, o0), 50), 3)
    truth = x0 * ax ** np.arange(51)[:, None]
    np.testing.assert_allclose(plan, truth, atol=1e-8)


def test_fit_agrees_with_numpy_lstsq_on_random_data() -> None:
    rng = np.random.default_rng(4)
    z_t, z_next = rng.normal(size=(400, 25)), rng.normal(size=(400, 25))
    K = fit_operator(z_t, z_next)
    K_ls = np.linalg.lstsq(z_t, z_next, rcond=None)[0].T
    np.testing.assert_allclose(K, K_ls, atol=1e-8)


def test_the_pseudo_inverse_cuts_where_scipy_linalg_pinv_does_as_the_reference() -> None:
    """The reference fits K = A scipy.linalg.pinv(G) (and says not to use np.linalg.pinv): G's
    singular values below p * eps of the largest are dropped. Data whose G has singular values
    between NumPy's cutoff (1e-15) and SciPy's (p * eps, 2.2e-14 at p = 100) tell the two apart."""
    import scipy.linalg

    rng = np.random.default_rng(11)
    p = 100
    basis = np.linalg.qr(rng.normal(size=(p, p)))[0]
    sigma = np.concatenate([np.logspace(0, -6, 90), np.full(10, 5e-15)])  # G's singular values
    z_t = np.sqrt(sigma)[:, None] * basis.T  # z_t^T z_t = basis diag(sigma) basis^T
    z_next = rng.normal(size=(p, p))
    A, G = z_next.T @ z_t, z_t.T @ z_t
    K = fit_operator(z_t, z_next)
    np.testing.assert_allclose(K, A @ scipy.linalg.pinv(G), rtol=1e-6, atol=1e-9)
    numpy_default = A @ np.linalg.pinv(G)  # NumPy's cutoff, which the reference does not use
    assert np.abs(K - numpy_default).max() > 1e-3
    assert fit_operator(z_t, z_next, return_info=True)[1].rank == 90  # the 10 near-null directions dropped
    assert fit_operator(z_t, z_next, rcond=1e-15, return_info=True)[1].rank == 100  # NumPy's cutoff keeps them


def test_trajectories_pairs_blocks_and_generators_give_the_same_fit() -> None:
    rng = np.random.default_rng(5)
    trajs = [rng.normal(size=(int(rng.integers(5, 15)), 6)) for _ in range(8)]
    K_list = fit_operator(trajs)
    K_gen = fit_operator(t for t in trajs)
    K_pairs = fit_operator([t[:-1] for t in trajs], [t[1:] for t in trajs])
    stacked = (np.concatenate([t[:-1] for t in trajs]), np.concatenate([t[1:] for t in trajs]))
    K_stacked = fit_operator(*stacked)
    K_3d = fit_operator(np.stack([t[:5] for t in trajs]))
    np.testing.assert_allclose(K_gen, K_list, atol=1e-12)
    np.testing.assert_allclose(K_pairs, K_list, atol=1e-12)
    np.testing.assert_allclose(K_stacked, K_list, atol=1e-12)
    np.testing.assert_allclose(K_3d, fit_operator([t[:5] for t in trajs]), atol=1e-12)
    K_torch = fit_operator([torch.from_numpy(t) for t in trajs])
    np.testing.assert_allclose(K_torch, K_list, atol=1e-12)


def test_rank_deficient_data_uses_the_pseudo_inverse_and_reports_it() -> None:
    rng = np.random.default_rng(6)
    base = rng.normal(size=(200, 4))
    z_t = np.column_stack([base, base[:, 0] + base[:, 1]])  # column 4 is a combination
    K_true = rng.normal(size=(5, 5)) * 0.3
    z_next = z_t @ K_true.T
    K, info = fit_operator(z_t, z_next, return_info=True)
    assert info.rank == 4
    assert info.condition_number > 1e12
    np.testing.assert_allclose(z_t @ K.T, z_next, atol=1e-8)  # fits the data exactly
    # minimum-norm solution: K is orthogonal to G's null space (1, 1, 0, 0, -1)
    null = np.array([1.0, 1.0, 0.0, 0.0, -1.0])
    np.testing.assert_allclose(K @ null, 0, atol=1e-8)


def test_ridge_shrinks_the_operator() -> None:
    rng = np.random.default_rng(7)
    z_t, z_next = rng.normal(size=(50, 5)), rng.normal(size=(50, 5))
    K0, K1 = fit_operator(z_t, z_next), fit_operator(z_t, z_next, ridge=100.0)
    assert np.linalg.norm(K1) < np.linalg.norm(K0)
    with pytest.raises(ValueError, match="ridge"):
        fit_operator(z_t, z_next, ridge=-1.0)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (([],), "empty"),
        (([np.zeros((1, 3))],), "empty"),
        ((np.zeros((5, 3)), np.zeros((5, 4))), "matching"),
        ((np.zeros((5, 3)), np.full((5, 3), np.nan)), "non-finite"),
        (([np.array([[0.0, np.inf], [1.0, 2.0]])],), "non-finite"),
        (([np.zeros((4, 3)), np.zeros((4, 2))],), "observable size changed"),
        ((np.zeros((4, 3)),), "trajectories"),
    ],
)
def test_bad_fit_input_raises_a_clear_value_error(args: tuple, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        fit_operator(*args)


def test_rollout_shapes_and_numpy_torch_agreement() -> None:
    rng = np.random.default_rng(8)
    K = rng.normal(size=(7, 7)) * 0.3
    z0 = rng.normal(size=(4, 7))
    out_np = rollout(K, z0, 10)
    out_t = rollout(torch.from_numpy(K), torch.from_numpy(z0), 10)
    assert out_np.shape == (4, 11, 7) and tuple(out_t.shape) == (4, 11, 7)
    np.testing.assert_allclose(out_t.numpy(), out_np, rtol=1e-12)
    np.testing.assert_array_equal(out_np[:, 0], z0)
    np.testing.assert_allclose(out_np[:, 3], z0 @ np.linalg.matrix_power(K, 3).T, rtol=1e-12)
    with pytest.raises(ValueError, match="observables"):
        rollout(K, np.zeros((2, 6)), 3)
    with pytest.raises(ValueError, match="square"):
        rollout(np.zeros((3, 4)), np.zeros((2, 4)), 3)


def test_rollout_gradients_match_finite_differences() -> None:
    gen = torch.Generator().manual_seed(0)
    K = (torch.randn(6, 6, generator=gen, dtype=torch.float64) * 0.4).requires_grad_()
    z0 = torch.randn(3, 6, generator=gen, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda z, k: rollout(k, z, 8), (z0, K))
    # the loss of KOROL: L1 of the unlifted states, summed over the horizon
    loss = unlift(rollout(K.detach(), z0, 8), 2).abs().sum()
    loss.backward()
    assert z0.grad is not None and torch.all(torch.isfinite(z0.grad))
