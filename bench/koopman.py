"""Benchmark: Koopman fit for 200 trajectories x 100 steps at p = 633 (relocation, n=30, m=8).

Prints the lift time, the fit time (streamed sums plus the pseudo-inverse), the memory the fit
held beyond its input, and a batched torch rollout. Run: ``make bench-koopman``.
"""

from __future__ import annotations

import time
import tracemalloc

import numpy as np
import torch

from korol.koopman import fit_operator, lift, lifted_dim, rollout


def main(episodes: int = 200, steps: int = 100, n: int = 30, m: int = 8) -> None:
    """Time lift, fit and rollout on random smooth trajectories and print the figures."""
    torch.set_num_threads(2)
    rng = np.random.default_rng(0)
    p = lifted_dim(n, m)
    t = np.linspace(0, 1, steps)[None, :, None]
    x = np.sin(2 * np.pi * t * rng.uniform(0.5, 2, (episodes, 1, n)) + rng.uniform(0, 6, (episodes, 1, n)))
    o = np.cos(2 * np.pi * t * rng.uniform(0.5, 2, (episodes, 1, m)))

    start = time.perf_counter()
    z = lift(x, o)  # (E, T, p)
    lift_s = time.perf_counter() - start

    start = time.perf_counter()
    K, info = fit_operator(iter(z), return_info=True)
    fit_s = time.perf_counter() - start
    tracemalloc.start()  # a second fit, for memory only (tracing slows it)
    fit_operator(iter(z))
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()

    Kt = torch.from_numpy(K).float()
    z0 = torch.from_numpy(z[:8, 0]).float()
    rollout(Kt, z0, 40)  # warm-up
    start = time.perf_counter()
    rollout(Kt, z0, 40)
    rollout_ms = (time.perf_counter() - start) * 1e3

    print(f"pairs {info.n_pairs} ({episodes} x {steps - 1}), p = {p}, float64")
    print(f"lift            {lift_s:7.3f} s  ({z.nbytes / 2**20:.0f} MiB of observables)")
    print(f"fit_operator    {fit_s:7.3f} s  (peak {peak / 2**20:.1f} MiB beyond its input "
          f"= {peak / (8 * p * p):.1f} p x p float64 matrices)")
    print(f"  rank {info.rank}/{p}, condition number {info.condition_number:.3g}, "
          f"spectral radius {info.spectral_radius:.4f}, residual rms {info.residual_rms:.3g}")
    print(f"rollout         {rollout_ms:7.2f} ms (batch 8, 40 steps, float32, torch)")


if __name__ == "__main__":
    main()
