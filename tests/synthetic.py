"""A tiny synthetic task whose object feature is visible: a blob drawn where the goal g lies.

The robot state follows x_{t+1} = 0.8 x_t + 0.2 g, so predicting it needs g, which only the image
shows. Used by the KOROL tests; written as real episode files and built into a real store.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from korol.data.episodes import Episode, write_episode
from korol.data.store import build_store


def blob_image(g: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Return (rgb (size, size, 3) uint8, depth_mm (size, size) uint16) with a blob at g in [-1, 1]^2."""
    yy, xx = np.mgrid[0:size, 0:size] / (size - 1) * 2 - 1
    blob = np.exp(-((xx - g[0]) ** 2 + (yy - g[1]) ** 2) / 0.05)
    rgb = np.zeros((size, size, 3), np.uint8)
    rgb[..., 0] = (255 * blob).astype(np.uint8)
    rgb[..., 1] = 40
    depth = (1000 - 300 * blob).astype(np.uint16)
    return rgb, depth


def make_blob_store(root: Path, episodes: int = 16, steps: int = 20, size: int = 32, seed: int = 0) -> Path:
    """Write the synthetic episodes under ``root/demos`` and return the built store's path."""
    rng = np.random.default_rng(seed)
    for e in range(episodes):
        g = rng.uniform(-0.8, 0.8, 2)
        x = [rng.uniform(-0.5, 0.5, 2)]
        for _ in range(steps):
            x.append(0.8 * x[-1] + 0.2 * g)
        x = np.asarray(x)
        rgb, depth = blob_image(g, size)
        write_episode(root / "demos", Episode(
            seed=e, robot_state=x, action=np.diff(x, axis=0), object_state=np.tile(g, (steps + 1, 1)),
            goal=np.zeros((steps + 1, 0)), rgb=np.repeat(rgb[None], steps + 1, 0),
            depth_mm=np.repeat(depth[None], steps + 1, 0), measures={}, initial_state={},
            success=True, spec={"name": "door", "goal_dim": 0}))
    out = root / "blob.zarr"
    build_store("door", root / "demos", out, depth_clip=2.0, chunk_frames=64, val_fraction=0.25,
                seed=0, progress=False)
    return out
