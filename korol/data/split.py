"""The seeded train/validation split, by episode."""

from __future__ import annotations

import numpy as np

from korol.errors import KorolError

__all__ = ["split_episodes"]


def split_episodes(n_episodes: int, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Return sorted (train, val) episode indices: ``round(val_fraction * n)`` for validation,
    clamped so that each side keeps at least one episode; the same seed gives the same split."""
    if n_episodes < 2:
        raise KorolError(f"a train/validation split needs at least 2 episodes, got {n_episodes}: "
                         "generate more demos")
    if not 0.0 < val_fraction < 1.0:
        raise KorolError(f"val_fraction must lie in (0, 1), got {val_fraction}")
    n_val = min(max(int(round(val_fraction * n_episodes)), 1), n_episodes - 1)
    order = np.random.default_rng(seed).permutation(n_episodes)
    return np.sort(order[n_val:]).astype(np.int64), np.sort(order[:n_val]).astype(np.int64)
