"""How a KOROL run spends its epochs (Algorithm 1, lines 4-5 and 16): which windows each
optimiser step sees, the learning rate of each epoch, after which epochs K is refitted, and
whether Adam starts afresh each epoch.

Two ways to count an epoch (``sampling``):

* ``windows``: ``iterations_per_epoch`` batches, each of ``batch_size`` windows drawn uniformly
  from all training windows (every t0 with a whole window inside its episode), of which
  ``first_frame_fraction`` start at an episode's first frame.
* ``demos``: the reference's (hychen-naza/KOROL ``Korol/*_optimal_feature_training.py``, where
  ``Dataset.__len__`` is the number of demos): ``passes`` shuffled passes over the training demos,
  one window per demo, batches of ``batch_size`` (the last one smaller), t0 drawn as the
  reference's ``random.randint(0, len - N - 2)`` (both ends included, so the episode's very last
  window is never drawn). 200 demos in batches of 8 make 25 steps a pass.

Learning rate (``lr_schedule``) of epoch e = 0, 1, ...: ``linear`` decays to
``lr * lr_final_fraction`` at the last epoch; ``step`` is the reference's
``lr * lr_decay ** (e // lr_decay_every)`` (door, tool, relocation: x0.9 every 10 epochs; pen:
x0.9 every epoch). ``optimiser_per_epoch`` re-creates Adam at each epoch's start, as the reference
does (its moments start from zero every epoch).

Refits: K is fitted before the first epoch, and again after ``c`` completed epochs when
``c > refit_offset`` and ``(c - refit_offset) % refit_every == 0``. The reference refits after its
0-based epochs 50, 100, ... (``if epoch % 50 == 0 and epoch > 0``), which is c = 51, 101, ...:
offset 1. ``refit_every = 0`` never refits (the M = infinity ablation).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from korol.data.sampler import window_index

if TYPE_CHECKING:
    from korol.methods.korol import KorolSettings

__all__ = ["Schedule"]


@dataclass(frozen=True)
class Schedule:
    """The schedule of one run: ``settings`` over the training episodes ``episodes`` (indices
    into ``episode_ends``) with windows of ``horizon`` steps."""

    settings: KorolSettings
    episode_ends: np.ndarray
    episodes: np.ndarray
    horizon: int

    def __post_init__(self) -> None:
        windows = window_index(self.episode_ends, self.episodes, self.horizon)
        object.__setattr__(self, "windows", windows)
        object.__setattr__(self, "first_windows", windows[windows[:, 1] == 0])
        starts = np.concatenate([[0], self.episode_ends[:-1]])
        lengths = (self.episode_ends - starts)[np.asarray(self.episodes)]
        # the reference's randint(0, len - N - 2), inclusive: t0 < len - N - 1 (at least t0 = 0)
        object.__setattr__(self, "t0_bound", np.maximum(lengths - self.horizon - 1, 1))

    # --- optimiser steps --------------------------------------------------------------------
    def steps_per_epoch(self) -> int:
        s = self.settings
        if s.sampling == "windows":
            return s.iterations_per_epoch
        return s.passes * -(-len(self.episodes) // s.batch_size)

    def total_steps(self) -> int:
        return self.steps_per_epoch() * self.settings.epochs

    def epoch_batches(self, rng: np.random.Generator) -> Iterator[np.ndarray]:
        """Yield one epoch's batches of windows, rows (episode, t0), drawing from ``rng``."""
        s = self.settings
        n_first = int(round(s.first_frame_fraction * s.batch_size))
        if s.sampling == "windows":
            for _ in range(s.iterations_per_epoch):
                windows = self.windows[rng.integers(0, len(self.windows), s.batch_size)]
                if n_first:
                    windows[:n_first] = self.first_windows[rng.integers(0, len(self.first_windows), n_first)]
                yield windows
            return
        episodes = np.asarray(self.episodes, np.int64)
        for _ in range(s.passes):
            order = rng.permutation(len(episodes))
            for start in range(0, len(order), s.batch_size):
                pick = order[start:start + s.batch_size]
                t0 = rng.integers(0, self.t0_bound[pick])
                t0[:n_first] = 0
                yield np.column_stack([episodes[pick], t0]).astype(np.int64)

    # --- learning rate, optimiser, refits ---------------------------------------------------
    def lr(self, epoch: int) -> float:
        """Return the learning rate of 0-based epoch ``epoch``."""
        s = self.settings
        if s.lr_schedule == "step":
            return s.lr * s.lr_decay ** (epoch // s.lr_decay_every)
        final, epochs = s.lr_final_fraction, s.epochs
        return s.lr * (1.0 - (1.0 - final) * min(epoch, epochs) / max(epochs, 1))

    def refit_after(self, completed: int) -> bool:
        """Whether K is refitted after ``completed`` epochs (K is always fitted before the first)."""
        every, offset = self.settings.refit_every, self.settings.refit_offset
        return every > 0 and completed > offset and (completed - offset) % every == 0

    def refits(self) -> list[int]:
        """Return the completed-epoch counts after which K is refitted."""
        return [c for c in range(1, self.settings.epochs + 1) if self.refit_after(c)]
