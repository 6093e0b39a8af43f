"""Several tasks' stores as one (the paper's multi-tasking Koopman operator, section
"Multi-tasking Koopman Operator" and appendix "Multi-tasking Experimental Details").

``MultiStore`` holds the union of the stores' episodes in memory, each frame keeping its task,
and answers what a trainer asks of a ``korol.data.store.Store``. Robot states of different sizes
are aligned by joint name into the union of the tasks' joints, in the order of the task that
has the most (the ADROIT hand: relocation's 30 = 6 arm joints + 24 hand joints), with zeros
where a task lacks a joint: door has no ARTx, ARTy; tool no ARTx, ARTy, ARTz, ARRz; the pen
only the 24 hand joints. This is the paper's padding ("we pad zeros to the Tx and Ty motion
directions" of the door); ``robot_mask`` (frames x joints, 1 where the task has the joint) lets
the loss leave the padding out. Goals are padded the same way to the largest goal size, zeros
for a task without one (the reference feeds the door and the hammer a zero goal).

Training statistics (``stats``) are those of the union's training frames; a joint's statistics
come from the tasks that have it only. All stores must share image size and depth clip.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from korol.data.store import EpisodeIndex, Store
from korol.errors import KorolError

__all__ = ["MultiStore", "joint_layout", "open_multi", "require_multi", "task_layout"]


def joint_layout(specs: Sequence) -> tuple[list[str], dict[str, np.ndarray]]:
    """Return the union of the tasks' robot-state names (the largest task's order, then any
    other's new names) and, per task, the index of each of its joints in the union."""
    ordered = sorted(specs, key=lambda s: -s.robot_state_dim)
    names: list[str] = []
    for spec in ordered:
        own = list(spec.robot_state_names or ())
        if len(own) != spec.robot_state_dim:
            raise KorolError(f"{spec.name}: robot-state names are needed to align tasks "
                             f"({len(own)} names for {spec.robot_state_dim} dims)")
        names += [n for n in own if n not in names]
    index = {s.name: np.array([names.index(n) for n in s.robot_state_names], np.int64) for s in specs}
    return names, index


@dataclass
class _Array:
    """What ``Store.array`` answers that a trainer reads: the shape."""

    shape: tuple[int, ...]


class MultiStore(EpisodeIndex):
    """The union of ``stores`` (one per task, the order given), in memory (see the module text)."""

    def __init__(self, stores: Sequence[Store], specs: Sequence, keys: Sequence[str] = ("rgbd", "dct")) -> None:
        if len(stores) < 2:
            raise KorolError("a multi-task store needs the stores of two tasks or more")
        tasks = [s.task for s in stores]
        if len(set(tasks)) != len(tasks):
            raise KorolError(f"a task appears twice among {tasks}")
        sizes = {s.array("rgbd").shape[1:] for s in stores}
        clips = {s.depth_clip for s in stores}
        if len(sizes) > 1 or len(clips) > 1:
            raise KorolError(f"the stores of {', '.join(tasks)} differ in image size {sorted(sizes)} or "
                             f"depth clip {sorted(clips)}; rebuild them with one generate_demos.image_size "
                             "and build_dataset.depth_clip")
        for s, spec in zip(stores, specs):
            if spec.name != s.task or s.array("robot_state").shape[1] != spec.robot_state_dim:
                raise KorolError(f"{s.path}: a store of {s.task!r} with {s.array('robot_state').shape[1]} "
                                 f"robot-state dims, given with the spec of {spec.name!r} "
                                 f"({spec.robot_state_dim}); pass the specs in the stores' order")
        self.stores, self.tasks = list(stores), tasks
        self.task = "+".join(tasks)
        self.names, index = joint_layout(specs)
        self.joint_index = {t: index[t] for t in tasks}
        n = len(self.names)
        self.goal_dim = max(s.array("goal").shape[1] if s.has("goal") else 0 for s in stores)
        lengths = [s.n_frames for s in stores]
        offsets = np.concatenate([[0], np.cumsum(lengths)])
        total = int(offsets[-1])
        self._data: dict[str, np.ndarray] = {}
        self._data["robot_state"] = np.zeros((total, n), np.float32)
        self.robot_mask = np.zeros((total, n), np.float32)
        self._data["goal"] = np.zeros((total, self.goal_dim), np.float32)
        for k, s in enumerate(stores):
            rows = slice(offsets[k], offsets[k + 1])
            cols = self.joint_index[s.task]
            self._data["robot_state"][rows, cols] = s.read("robot_state")
            self.robot_mask[rows, cols] = 1.0
            if s.has("goal"):
                self._data["goal"][rows, : s.array("goal").shape[1]] = s.read("goal")
        for key in keys:
            if all(s.has(key) for s in stores):
                self._data[key] = np.concatenate([s.read(key) for s in stores])
        self.episode_ends = np.concatenate([s.episode_ends + offsets[k] for k, s in enumerate(stores)])
        episodes = np.concatenate([[0], np.cumsum([s.n_episodes for s in stores])])
        self.episode_task = np.repeat(np.arange(len(stores)), [s.n_episodes for s in stores])
        self.episode_seeds = np.concatenate([s.episode_seeds for s in stores])
        self.train_episodes = np.concatenate([s.train_episodes + episodes[k] for k, s in enumerate(stores)])
        self.val_episodes = np.concatenate([s.val_episodes + episodes[k] for k, s in enumerate(stores)])
        self.depth_clip = stores[0].depth_clip
        self.fingerprint = hashlib.sha256(json.dumps([s.fingerprint for s in stores]).encode()).hexdigest()
        self._stats = self._training_stats()

    def describe(self) -> dict:
        """What a checkpoint records of the layout: the tasks, the shared joints, each task's
        joints in them, the goal size."""
        return {"tasks": list(self.tasks), "robot_state_names": list(self.names),
                "joint_index": {t: [int(i) for i in ix] for t, ix in self.joint_index.items()},
                "goal_dim": int(self.goal_dim)}

    # --- what a trainer reads of a Store (n_episodes, n_frames, episode_starts: EpisodeIndex) ----
    def has(self, key: str) -> bool:
        return key in self._data and (key != "goal" or self.goal_dim > 0)

    def array(self, key: str) -> _Array:
        return _Array(self._data[key].shape)

    def read(self, key: str, start: int | None = None, end: int | None = None) -> np.ndarray:
        if key not in self._data:
            raise KorolError(f"{self.task}: the multi-task store has no {key!r} (its stores lack it)")
        return self._data[key][start:end]

    def episode(self, index: int, key: str) -> np.ndarray:
        return self.read(key, int(self.episode_starts[index]), int(self.episode_ends[index]))

    def stats(self, key: str) -> dict[str, np.ndarray]:
        return self._stats[key]

    # --- statistics of the union's training frames -------------------------------------------
    def _training_stats(self) -> dict[str, dict[str, np.ndarray]]:
        """Pool each store's training-split stats, weighted by its training frames; a joint's
        robot-state stats pool the tasks that have it only."""
        counts = np.array([float(sum(s.episode_ends[e] - s.episode_starts[e] for e in s.train_episodes))
                           for s in self.stores])
        out: dict[str, dict[str, np.ndarray]] = {}
        for key in ("rgbd", "dct", "action", "object_state"):
            if all(s.has(key) for s in self.stores):
                per = [s.stats(key) for s in self.stores]
                if len({p["mean"].shape for p in per}) == 1:
                    out[key] = _pool(per, counts)
        n = len(self.names)
        robot = {k: np.zeros(n, np.float64) for k in ("mean", "std", "min", "max")}
        for j in range(n):
            have = [(s.stats("robot_state"), k, int(np.flatnonzero(self.joint_index[s.task] == j)[0]))
                    for k, s in enumerate(self.stores) if j in self.joint_index[s.task]]
            pooled = _pool([{m: st[m][col:col + 1] for m in st} for st, _, col in have],
                           counts[[k for _, k, _ in have]])
            for m in robot:
                robot[m][j] = pooled[m][0]
        out["robot_state"] = {k: v.astype(np.float32) for k, v in robot.items()}
        return out


def _pool(stats: Sequence[dict[str, np.ndarray]], counts: np.ndarray) -> dict[str, np.ndarray]:
    """Mean, std, min and max of the union of groups with these stats and sizes."""
    w = counts / counts.sum()
    mean = sum(wi * s["mean"].astype(np.float64) for wi, s in zip(w, stats))
    second = sum(wi * (s["std"].astype(np.float64) ** 2 + s["mean"].astype(np.float64) ** 2)
                 for wi, s in zip(w, stats))
    return {"mean": mean.astype(np.float32), "std": np.sqrt(np.maximum(second - mean ** 2, 0)).astype(np.float32),
            "min": np.min([s["min"] for s in stats], axis=0), "max": np.max([s["max"] for s in stats], axis=0)}


def require_multi(store: object, variant: str) -> MultiStore:
    """Return ``store`` if it is a ``MultiStore``; else say how a multi-task variant is trained."""
    if not isinstance(store, MultiStore):
        raise KorolError(f"{variant}: a multi-task variant trains on several tasks' stores: "
                         f"korol-stage train-multi --method {variant}")
    return store


def task_layout(payload: dict, task: str) -> tuple[np.ndarray, int, int]:
    """Return (the task's joints in the shared layout, its size, the goal size) of a multi-task
    checkpoint; a task it was not trained on is an error."""
    multi = payload.get("multi_task")
    if not multi or task not in multi["joint_index"]:
        raise KorolError(f"{task}: the {payload.get('variant')!r} model was trained on "
                         f"{', '.join(multi['tasks']) if multi else 'one task'}, not on {task}")
    return (np.asarray(multi["joint_index"][task], np.int64), len(multi["robot_state_names"]),
            int(multi["goal_dim"]))


def open_multi(datasets: Path, specs: Sequence, channels: str | None) -> MultiStore:
    """The union of ``datasets/<task>.zarr`` for the tasks of ``specs`` (their ``TaskSpec``s), with
    the frames an image method of ``channels`` reads (``rgbd`` or ``rgbd+dct``; None: a
    ground-truth method reads none)."""
    from korol.data.store import open_store

    keys = () if channels is None else ("rgbd", "dct") if channels == "rgbd+dct" else ("rgbd",)
    return MultiStore([open_store(Path(datasets) / f"{s.name}.zarr", task=s.name) for s in specs], specs, keys)

