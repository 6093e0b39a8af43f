"""How closely NDP's DMP can follow a task's demos at all: the best fit of each training demo alone.

For every training episode of a store, the goal g and forcing weights w of one DMP per robot
dimension (korol.methods.ndp.dmp_rollout, a_z 25, dt 0.01, from the demo's first state) are fitted
to that demo's first T states (T: the shortest episode) by Adam; prints the RMS left per demo for
each basis count. A lower bound on ndp-gt's plan error with that many bases (docs/methods.md,
"NDP's CPU scale at 10 demos": tool at 10 demos leaves 0.033 rad with 30 bases, 0.026 with 60).

Run: ``.venv/bin/python bench/dmp_fit.py data/datasets/tool.zarr [30 60 100]`` (a paper-10 store;
32 s for 30 and 60 bases at 10 demos, one thread, the 2-core CPU).
"""

from __future__ import annotations

import sys

import numpy as np
import torch

from korol.data.store import open_store
from korol.methods.ndp import dmp_rollout


def best_fit_rms(demos: torch.Tensor, n_basis: int, iterations: int = 3000, a_z: float = 25.0,
                 dt: float = 0.01) -> torch.Tensor:
    """RMS per demo (E,) of the DMP fitted to each of ``demos`` (E, T, n) alone."""
    y0, points = demos[:, 0], demos.shape[1]
    goal = demos[:, -1].clone().requires_grad_(True)
    w = torch.zeros(demos.shape[0], demos.shape[2], n_basis, requires_grad=True)
    optimiser = torch.optim.Adam([goal, w], lr=1.0)
    for _ in range(iterations):
        loss = ((dmp_rollout(y0, goal, w, points, a_z, dt) - demos) ** 2).mean()
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    with torch.no_grad():
        return ((dmp_rollout(y0, goal, w, points, a_z, dt) - demos) ** 2).mean(dim=(1, 2)).sqrt()


def main(path: str, bases: list[int]) -> None:
    torch.set_num_threads(1)
    store = open_store(path)
    robot = store.read("robot_state").astype(np.float32)
    starts, ends = store.episode_starts, store.episode_ends
    points = int((ends - starts).min())
    demos = torch.from_numpy(np.stack([robot[s:s + points] for s in starts[store.train_episodes]]))
    for n_basis in bases:
        rms = best_fit_rms(demos, n_basis)
        print(f"{path}: {len(demos)} demos x {points} points, {n_basis} bases: "
              f"RMS per demo mean {rms.mean():.4f}, max {rms.max():.4f} (rad)")


if __name__ == "__main__":
    main(sys.argv[1], [int(b) for b in sys.argv[2:]] or [30, 60, 100])
