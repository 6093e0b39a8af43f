"""Koopman core: polynomial lifting, least-squares operator fit, batched rollout.

The observables are those of the paper's appendix "Policy Design and Training" (eq. ``lift``),
taken from KODex (Han et al., 2023), arranged as in the paper's eq. (3)
``phi(x) = [x_r, psi_r(x_r), x_o, psi_o(x_o)]``. The order inside ``z`` is fixed::

    robot block  (3n + n(n-1)/2)      object block  (2m + m^2 + m(m-1)/2)
    x_i                 n             o_i                    m
    x_i x_j  (i<j)      n(n-1)/2      o_i o_j  (i<j)         m(m-1)/2
    x_i^2               n             o_i^2                  m
    x_i^3               n             o_i^2 o_j (all i, j)   m^2      (row-major in i, then j)

so ``p = 3n + 2m + m^2 + n(n-1)/2 + m(m-1)/2``; pairs ``(i, j)`` with ``i < j`` run in the
row-major order of ``numpy.triu_indices(n, 1)``. There is no constant term (as in the reference).
Unlifting (eq. 4) selects ``z[..., robot_slice(n)]``.

The operator is fitted as in the reference, ``K = A pinv(G)`` with ``A = sum z_{t+1} z_t^T`` and
``G = sum z_t z_t^T`` (the minimiser of eq. 2), with the sums streamed over trajectories so memory
stays at a few ``p x p`` matrices whatever the dataset size.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "FitInfo",
    "fit_operator",
    "lift",
    "lifted_dim",
    "object_slice",
    "one_step_residuals",
    "plan",
    "predict_object",
    "robot_slice",
    "rollout",
    "spectral_radius",
    "unlift",
]


def lifted_dim(n: int, m: int) -> int:
    """Return p, the size of ``lift(x, o)`` for robot-state size n and object size m."""
    if n < 0 or m < 0:
        raise ValueError(f"state sizes must be non-negative, got n={n}, m={m}")
    return 3 * n + 2 * m + m * m + n * (n - 1) // 2 + m * (m - 1) // 2


def _robot_block_dim(n: int) -> int:
    return 3 * n + n * (n - 1) // 2


def robot_slice(n: int) -> slice:
    """Return where the robot state x (size n) sits in z: ``z[..., robot_slice(n)] == x``."""
    return slice(0, n)


def object_slice(n: int, m: int) -> slice:
    """Return where the object state o (size m) sits in z, after the whole robot block."""
    start = _robot_block_dim(n)
    return slice(start, start + m)


def unlift(z: Any, n: int) -> Any:
    """Return the robot state ``(..., n)`` from lifted states ``(..., p)`` (eq. 4)."""
    return z[..., :n]


def _is_torch(a: Any) -> bool:
    return type(a).__module__.startswith("torch")


def _concat(parts: list[Any], like: Any) -> Any:
    if _is_torch(like):
        import torch

        return torch.cat(parts, dim=-1)
    return np.concatenate(parts, axis=-1)


def _pairs(k: int) -> tuple[np.ndarray, np.ndarray]:
    i, j = np.triu_indices(k, 1)
    return i, j


def _robot_observables(x: Any) -> list[Any]:
    i, j = _pairs(x.shape[-1])
    return [x, x[..., i] * x[..., j], x * x, x * x * x]


def _object_observables(o: Any) -> list[Any]:
    m = o.shape[-1]
    i, j = _pairs(m)
    sq = o * o
    # o_i^2 o_j for all (i, j), row-major: (..., m, 1) * (..., 1, m) -> (..., m * m)
    sq_times = (sq[..., :, None] * o[..., None, :]).reshape(*o.shape[:-1], m * m)
    return [o, o[..., i] * o[..., j], sq, sq_times]


def lift(x: Any, o: Any) -> Any:
    """Return the observables z ``(..., p)`` of robot state x ``(..., n)`` and object state o ``(..., m)``.

    Works on numpy arrays and torch tensors alike (differentiable in torch), batched over any
    leading dimensions, which must agree between x and o. The block order is the module's table.
    """
    if _is_torch(x) != _is_torch(o):
        raise ValueError("lift: x and o must both be numpy arrays or both be torch tensors")
    if x.ndim == 0 or o.ndim == 0:
        raise ValueError("lift: x and o need a trailing state dimension, got scalars")
    if tuple(x.shape[:-1]) != tuple(o.shape[:-1]):
        raise ValueError(
            f"lift: leading dimensions of x {tuple(x.shape)} and o {tuple(o.shape)} differ"
        )
    return _concat(_robot_observables(x) + _object_observables(o), like=x)


@dataclass(frozen=True)
class FitInfo:
    """Diagnostics of one operator fit.

    condition_number: ratio of the largest to the smallest singular value of G (inf if singular).
    rank: numerical rank of G used by the pseudo-inverse.
    spectral_radius: largest eigenvalue modulus of K (>1 means the rollout can grow).
    n_pairs: number of (z_t, z_{t+1}) pairs in the sums.
    residual_rms: root-mean-square of z_{t+1} - K z_t over all pairs and observables.
    """

    condition_number: float
    rank: int
    spectral_radius: float
    n_pairs: int
    residual_rms: float


def _as_pair_blocks(
    z_t: Any, z_next: Any | None
) -> Iterable[tuple[np.ndarray, np.ndarray]]:
    """Yield (z_t, z_next) blocks of stacked pairs from any accepted input layout."""
    if z_next is None:
        if isinstance(z_t, np.ndarray) and z_t.ndim == 3:
            z_t = list(z_t)
        if isinstance(z_t, np.ndarray):
            raise ValueError(
                "fit_operator: with z_next omitted, pass trajectories: a list of (T, p) arrays "
                f"or one (E, T, p) array, got an array of shape {z_t.shape}"
            )
        for traj in z_t:
            traj = _as_float_array(traj, "trajectory")
            if traj.ndim != 2:
                raise ValueError(
                    f"fit_operator: each trajectory must be (T, p), got shape {traj.shape}"
                )
            yield traj[:-1], traj[1:]
        return
    if isinstance(z_t, (np.ndarray,)) or _is_torch(z_t):
        z_t, z_next = [z_t], [z_next]
    z_t, z_next = list(z_t), list(z_next)
    if len(z_t) != len(z_next):
        raise ValueError(
            f"fit_operator: {len(z_t)} blocks of z_t but {len(z_next)} blocks of z_next"
        )
    for a, b in zip(z_t, z_next):
        a, b = _as_float_array(a, "z_t"), _as_float_array(b, "z_next")
        if a.ndim != 2 or a.shape != b.shape:
            raise ValueError(
                f"fit_operator: z_t and z_next must be matching (N, p) arrays, "
                f"got {a.shape} and {b.shape}"
            )
        yield a, b


def _as_float_array(a: Any, what: str) -> np.ndarray:
    if _is_torch(a):
        a = a.detach().cpu().numpy()
    arr = np.asarray(a, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        bad = int(np.size(arr) - np.count_nonzero(np.isfinite(arr)))
        raise ValueError(f"fit_operator: {what} holds {bad} non-finite values (NaN or inf)")
    return arr


def fit_operator(
    z_t: Any,
    z_next: Any | None = None,
    ridge: float = 0.0,
    rcond: float | None = None,
    return_info: bool = False,
) -> np.ndarray | tuple[np.ndarray, FitInfo]:
    """Return the least-squares Koopman operator K ``(p, p)`` with ``z_next ~= K z_t``.

    Inputs, in either form:
      * ``fit_operator(trajectories)``: an iterable of lifted trajectories ``(T_i, p)`` (a
        generator is fine: each is read once) or an ``(E, T, p)`` array; pairs never cross
        trajectories.
      * ``fit_operator(z_t, z_next)``: stacked pairs ``(N, p)`` each, or lists of such blocks.

    K = A pinv(G + ridge I), A = sum z_{t+1} z_t^T, G = sum z_t z_t^T, accumulated in float64
    (the reference's fit; ``ridge=0`` reproduces it). A rank-deficient G is fine: the
    pseudo-inverse gives the minimum-norm solution, and ``FitInfo`` reports the condition number
    and rank. With ``return_info=True`` returns ``(K, FitInfo)``.

    The pseudo-inverse drops the singular values below ``rcond`` times the largest; ``None`` is
    ``scipy.linalg.pinv``'s default, ``p * eps`` (float64), which the reference calls (its
    ``train_koopman``, Korol/utils/Koopman_evaluation.py, and Koopman_gt_operator_training.py:
    "do not use np.linalg.pinv"). NumPy's default, 1e-15, keeps about p times more of G's
    near-null directions: with ridge 0 at 10 demos that made KOROL-reference's K unstable on
    tool (spectral radius 1.24, plan error 0.88 rad, 26% success against 100% with this cutoff).
    """
    if ridge < 0:
        raise ValueError(f"fit_operator: ridge must be >= 0, got {ridge}")
    A = G = None
    n_pairs = 0
    sq_next = 0.0  # sum |z_{t+1}|^2, for the residual without a second pass
    for a, b in _as_pair_blocks(z_t, z_next):
        if G is None:
            p = a.shape[1]
            A, G = np.zeros((p, p)), np.zeros((p, p))
        elif a.shape[1] != G.shape[0]:
            raise ValueError(
                f"fit_operator: observable size changed from {G.shape[0]} to {a.shape[1]}"
            )
        A += b.T @ a
        G += a.T @ a
        sq_next += float(np.sum(b * b))
        n_pairs += a.shape[0]
    if G is None or n_pairs == 0:
        raise ValueError("fit_operator: no (z_t, z_next) pairs: the dataset is empty")
    p = G.shape[0]
    G_reg = G + ridge * np.eye(p) if ridge > 0 else G
    # G is symmetric PSD: its SVD gives both the pseudo-inverse and the condition number.
    u, s, vt = np.linalg.svd(G_reg, hermitian=True)
    cutoff = p * np.finfo(np.float64).eps if rcond is None else rcond
    keep = s > cutoff * s[0] if s[0] > 0 else np.zeros_like(s, dtype=bool)
    s_inv = np.where(keep, 1.0 / np.where(keep, s, 1.0), 0.0)
    K = (A @ vt.T) * s_inv @ u.T
    if not return_info:
        return K
    # sum |b - K a|^2 = sum|b|^2 - 2 tr(K^T A) + tr(K G K^T)
    resid = max(sq_next - 2.0 * np.sum(K * A) + np.sum((K @ G) * K), 0.0)
    info = FitInfo(
        condition_number=float(s[0] / s[-1]) if s[-1] > 0 else float("inf"),
        rank=int(keep.sum()),
        spectral_radius=spectral_radius(K),
        n_pairs=n_pairs,
        residual_rms=float(np.sqrt(resid / (n_pairs * p))),
    )
    return K, info


def spectral_radius(K: Any) -> float:
    """Return the largest eigenvalue modulus of a square operator."""
    if _is_torch(K):
        K = K.detach().cpu().numpy()
    return float(np.max(np.abs(np.linalg.eigvals(np.asarray(K, dtype=np.float64)))))


def rollout(K: Any, z0: Any, steps: int) -> Any:
    """Return the rollout ``(B, steps + 1, p)`` of ``z_{t+1} = K z_t`` from z0 ``(B, p)``.

    Index 0 is z0 itself. In torch the result is differentiable with respect to z0 (and K, if it
    requires grad), which is how KOROL's loss reaches the feature extractor. A numpy K and z0 give
    a numpy result. A single state ``(p,)`` gives ``(steps + 1, p)``.
    """
    if steps < 0:
        raise ValueError(f"rollout: steps must be >= 0, got {steps}")
    if K.ndim != 2 or K.shape[0] != K.shape[1]:
        raise ValueError(f"rollout: K must be square (p, p), got {tuple(K.shape)}")
    if z0.shape[-1] != K.shape[0]:
        raise ValueError(
            f"rollout: z0 has {z0.shape[-1]} observables but K is {tuple(K.shape)}"
        )
    single = z0.ndim == 1
    z = z0[None] if single else z0
    if z.ndim != 2:
        raise ValueError(f"rollout: z0 must be (B, p) or (p,), got {tuple(z0.shape)}")
    torch_mode = _is_torch(z0) or _is_torch(K)
    if torch_mode:
        import torch

        K = torch.as_tensor(K, dtype=z.dtype, device=z.device) if not _is_torch(K) else K
        Kt = K.to(z.dtype).T
        states = [z]
        for _ in range(steps):
            states.append(states[-1] @ Kt)  # row form of z_{t+1} = K z_t, (B, p)
        out = torch.stack(states, dim=1)  # (B, steps + 1, p)
    else:
        Kt = np.asarray(K).T
        out = np.empty((z.shape[0], steps + 1, z.shape[1]), dtype=np.result_type(z, Kt))
        out[:, 0] = z
        for t in range(steps):
            out[:, t + 1] = out[:, t] @ Kt
    return out[0] if single else out


def predict_object(K: Any, x: Any, o: Any) -> np.ndarray:
    """Return the object part ``(..., m)`` of one step of K from robot states x ``(..., n)`` and
    object states or features o ``(..., m)``: o_{t+1} as the operator predicts it (numpy)."""
    x, o = np.asarray(x, np.float64), np.asarray(o, np.float64)
    z = lift(x, o) @ np.asarray(K, np.float64).T
    return z[..., object_slice(x.shape[-1], o.shape[-1])]


def one_step_residuals(K: Any, episodes: Iterable[tuple[np.ndarray, np.ndarray]]) -> list[np.ndarray]:
    """Return, per ``(robot states (T, n), object states or features (T, m))`` episode, the
    observed minus predicted object part over its consecutive frames, ``(T - 1, m)``."""
    return [np.asarray(o[1:], np.float64) - predict_object(K, x[:-1], o[:-1]) for x, o in episodes]


def plan(K: Any, x0: Any, o0: Any, steps: int) -> Any:
    """Return the planned robot states ``(..., steps + 1, n)`` from x0 ``(..., n)`` and o0
    ``(..., m)``: lift, roll K out ``steps`` times, unlift (KODex and KOROL plan alike)."""
    return unlift(rollout(K, lift(x0, o0), steps), x0.shape[-1])
