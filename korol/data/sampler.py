"""Training windows over a store: an index of (episode, t0) that never crosses an episode end.

A window of horizon N starting at t0 holds the frames t0 .. t0 + N of one episode: the image
channels at t0 (what KOROL's encoder sees), and the robot and object states over the window.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch.utils.data import Dataset

from korol.data.store import Store
from korol.errors import KorolError

__all__ = ["WindowDataset", "window_index"]

IMAGE_KEYS = ("rgbd", "dct")


def window_index(
    episode_ends: np.ndarray, episodes: Sequence[int], horizon: int, full_only: bool = True
) -> np.ndarray:
    """Return ``(K, 2)`` int64 rows ``(episode, t0)`` of windows of ``horizon`` steps.

    With ``full_only`` every window has all ``horizon + 1`` frames inside its episode (episodes
    shorter than that contribute none); otherwise every t0 with at least one step after it is
    kept and the dataset pads the window past the episode's end (with ``mask`` False there).
    """
    if horizon < 1:
        raise KorolError(f"window horizon must be >= 1, got {horizon}")
    starts = np.concatenate([[0], episode_ends[:-1]])
    rows = []
    for e in episodes:
        length = int(episode_ends[e] - starts[e])
        last = length - 1 - horizon if full_only else length - 2
        if last >= 0:
            rows.append(np.column_stack([np.full(last + 1, e), np.arange(last + 1)]))
    if not rows:
        raise KorolError(f"no window of {horizon} steps fits in episodes {list(episodes)}: "
                         "lower the horizon")
    return np.concatenate(rows).astype(np.int64)


class WindowDataset(Dataset):
    """Windows of a store's episodes as torch tensors.

    Item: ``image`` (C, H, W) float32 at t0 (``rgbd / 255``, then the DCT channels when
    ``image_keys`` has "dct": C = 4 or 8), ``robot_state`` (N+1, n), ``object_state``
    (N+1, m), ``goal`` (g,) at t0, ``mask`` (N+1,) bool (False past the episode's end),
    ``episode`` and ``t0``. With ``in_memory`` the arrays are read once into RAM (uint8/float16,
    as stored); otherwise every item reads its frames from zarr.
    """

    def __init__(
        self,
        store: Store,
        episodes: Sequence[int],
        horizon: int,
        image_keys: Sequence[str] = IMAGE_KEYS,
        full_only: bool = True,
        in_memory: bool = True,
    ) -> None:
        unknown = set(image_keys) - set(IMAGE_KEYS)
        if unknown or not image_keys or image_keys[0] != "rgbd":
            raise KorolError(f"image_keys must be ('rgbd',) or ('rgbd', 'dct'), got {tuple(image_keys)}")
        self.store, self.horizon, self.image_keys = store, horizon, tuple(image_keys)
        self.index = window_index(store.episode_ends, episodes, horizon, full_only)
        self.starts = store.episode_starts
        keys = ["robot_state", "object_state", *self.image_keys] + (["goal"] if store.has("goal") else [])
        self._data = {k: (store.read(k) if in_memory or k not in IMAGE_KEYS
                          else store.array(k)) for k in keys}
        self.goal_dim = self._data["goal"].shape[1] if "goal" in self._data else 0

    def __len__(self) -> int:
        return len(self.index)

    def _frames(self, key: str, lo: int, hi: int) -> np.ndarray:
        return np.asarray(self._data[key][lo:hi])

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        episode, t0 = (int(v) for v in self.index[i])
        start, end = int(self.starts[episode]), int(self.store.episode_ends[episode])
        lo = start + t0
        hi = min(lo + self.horizon + 1, end)
        valid = hi - lo
        pad = self.horizon + 1 - valid

        def window(key: str) -> torch.Tensor:
            rows = self._frames(key, lo, hi)
            if pad:
                rows = np.concatenate([rows, np.repeat(rows[-1:], pad, axis=0)])
            return torch.from_numpy(np.ascontiguousarray(rows, dtype=np.float32))

        channels = [self._frames(self.image_keys[0], lo, lo + 1)[0].astype(np.float32) / 255.0]
        if "dct" in self.image_keys:
            channels.append(self._frames("dct", lo, lo + 1)[0].astype(np.float32))
        goal = (self._frames("goal", lo, lo + 1)[0] if self.goal_dim else np.zeros(0, np.float32))
        mask = torch.zeros(self.horizon + 1, dtype=torch.bool)
        mask[:valid] = True
        return {
            "image": torch.from_numpy(np.concatenate(channels, axis=0)),
            "robot_state": window("robot_state"),
            "object_state": window("object_state"),
            "goal": torch.from_numpy(np.asarray(goal, np.float32)),
            "mask": mask,
            "episode": torch.tensor(episode),
            "t0": torch.tensor(t0),
        }
