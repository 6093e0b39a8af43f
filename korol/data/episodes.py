"""Episode files: one compressed ``.npz`` per demonstration, written atomically.

Layout of ``episode_<seed>.npz`` (T = the episode's horizon, steps; every array has a fixed dtype
so the same rollout gives byte-identical arrays):

===================  ===================  ===========================================================
key                  shape, dtype         meaning
===================  ===================  ===========================================================
robot_state          (T+1, n) float64     x_r(0..T): before every action and after the last
action               (T, a) float64       a(t), taken at robot_state[t]; robot_state[t+1] follows
object_state         (T+1, m) float64     ground-truth object state (KODex baseline)
goal                 (T+1, g) float64     task goal (g = 0 for tasks without one)
rgb                  (T+1, H, W, 3) uint8 the task camera's image of each state
depth_mm             (T+1, H, W) uint16   depth in millimetres (rounded; the renderer clips at 10 m)
measure/<name>       (T+1,) float64       task measures (e.g. hinge angle) at each state
initial_state/<k>    any                  ``env.get_state()`` right after ``reset(seed)``
seed, success        () int64, () bool    the case seed; whether the paper's rule was met
spec, env, generator () str (JSON)        task spec, ``env.serialize()``, generation params
===================  ===================  ===========================================================
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from korol.atomic import write_npz
from korol.errors import KorolError

__all__ = ["DEPTH_SCALE", "Episode", "EpisodeInfo", "episode_path", "read_episode",
           "read_episode_info", "write_episode"]

DEPTH_SCALE = 1000.0  # depth_mm = round(depth_m * DEPTH_SCALE)


def depth_to_mm(depth_m: np.ndarray) -> np.ndarray:
    """Return depth in metres as uint16 millimetres (rounded, clipped to the uint16 range)."""
    return np.round(np.asarray(depth_m, np.float64) * DEPTH_SCALE).clip(0, 65535).astype(np.uint16)


def mm_to_metres(depth_mm: np.ndarray) -> np.ndarray:
    """Return uint16 millimetres as float32 metres (the one conversion every reader uses)."""
    return depth_mm.astype(np.float32) / np.float32(DEPTH_SCALE)
_ARRAYS = {
    "robot_state": np.float64, "action": np.float64, "object_state": np.float64,
    "goal": np.float64, "rgb": np.uint8, "depth_mm": np.uint16,
}


@dataclass
class Episode:
    """One demonstration, arrays as in the module table (depth kept in millimetres)."""

    seed: int
    robot_state: np.ndarray
    action: np.ndarray
    object_state: np.ndarray
    goal: np.ndarray
    rgb: np.ndarray
    depth_mm: np.ndarray
    measures: dict[str, np.ndarray]
    initial_state: dict[str, np.ndarray]
    success: bool
    spec: dict[str, Any]
    env: dict[str, Any] = field(default_factory=dict)
    generator: dict[str, Any] = field(default_factory=dict)

    @property
    def horizon(self) -> int:
        return int(self.action.shape[0])

    @property
    def depth(self) -> np.ndarray:
        """Depth in metres, float32 (T+1, H, W)."""
        return mm_to_metres(self.depth_mm)

    def validate(self) -> None:
        """Raise ``KorolError`` if the arrays disagree in length or dtype, or a state, action,
        goal or measure is not finite."""
        t1 = self.robot_state.shape[0]
        lengths = {"robot_state": t1, "action": self.action.shape[0] + 1,
                   "object_state": self.object_state.shape[0], "goal": self.goal.shape[0],
                   "rgb": self.rgb.shape[0], "depth_mm": self.depth_mm.shape[0],
                   **{f"measure/{k}": v.shape[0] for k, v in self.measures.items()}}
        bad = {k: v for k, v in lengths.items() if v != t1}
        if bad:
            raise KorolError(f"episode {self.seed}: lengths disagree with robot_state ({t1}): {bad}")
        for key, dtype in _ARRAYS.items():
            if getattr(self, key).dtype != dtype:
                raise KorolError(f"episode {self.seed}: {key} is {getattr(self, key).dtype}, expected {np.dtype(dtype)}")
        floats = {k: getattr(self, k) for k, d in _ARRAYS.items() if d == np.float64}
        floats.update({f"measure/{k}": np.asarray(v) for k, v in self.measures.items()})
        for key, values in floats.items():
            bad = ~np.isfinite(values)
            if bad.any():
                frame = int(np.argwhere(bad)[0][0])
                raise KorolError(f"episode {self.seed}: {key} holds NaN or infinity (first at frame "
                                 f"{frame}); regenerate the episode or drop its file")


def episode_path(folder: str | Path, seed: int) -> Path:
    """Return the file of the episode of ``seed`` in ``folder``."""
    return Path(folder) / f"episode_{seed:06d}.npz"


def write_episode(folder: str | Path, episode: Episode) -> Path:
    """Write an episode atomically (temp file, then rename) and return its path."""
    episode.validate()
    arrays: dict[str, np.ndarray] = {k: getattr(episode, k) for k in _ARRAYS}
    arrays.update({f"measure/{k}": np.asarray(v, np.float64) for k, v in episode.measures.items()})
    arrays.update({f"initial_state/{k}": np.asarray(v) for k, v in episode.initial_state.items()})
    arrays["seed"] = np.int64(episode.seed)
    arrays["success"] = np.bool_(episode.success)
    for key in ("spec", "env", "generator"):
        arrays[key] = np.array(json.dumps(getattr(episode, key), sort_keys=True))
    path = episode_path(folder, episode.seed)
    write_npz(path, arrays)
    return path


def read_episode(path: str | Path) -> Episode:
    """Return the episode in ``path``; a truncated or foreign file gives a clear ``KorolError``."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise KorolError(f"{path}: episode file not found") from None
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as exc:
        raise KorolError(f"{path}: not a readable episode file ({exc}); delete it and rerun "
                         "generate-demos to redo it") from None
    missing = [k for k in (*_ARRAYS, "seed", "success", "spec") if k not in data]
    if missing:
        raise KorolError(f"{path}: not an episode file, missing {', '.join(missing)}")

    def group(prefix: str) -> dict[str, np.ndarray]:
        return {k[len(prefix):]: v for k, v in data.items() if k.startswith(prefix)}

    episode = Episode(
        seed=int(data["seed"]),
        **{k: data[k] for k in _ARRAYS},
        measures=group("measure/"),
        initial_state=group("initial_state/"),
        success=bool(data["success"]),
        spec=json.loads(str(data["spec"])),
        env=json.loads(str(data.get("env", "{}"))),
        generator=json.loads(str(data.get("generator", "{}"))),
    )
    try:
        episode.validate()
    except KorolError as exc:
        raise KorolError(f"{path}: {exc}") from None
    return episode


@dataclass(frozen=True)
class EpisodeInfo:
    """What an episode file holds, read from its headers without decompressing the images."""

    seed: int
    task: str
    frames: int  # T + 1
    image_shape: tuple[int, int]


def _member_shape(archive: zipfile.ZipFile, key: str) -> tuple[int, ...]:
    with archive.open(f"{key}.npy") as member:
        version = np.lib.format.read_magic(member)
        shape, _, _ = np.lib.format._read_array_header(member, version)
    return tuple(shape)


def read_episode_info(path: str | Path) -> EpisodeInfo:
    """Return the seed, task, length and image size of an episode file (cheap)."""
    path = Path(path)
    try:
        with zipfile.ZipFile(path) as archive, np.load(path, allow_pickle=False) as z:
            frames = _member_shape(archive, "robot_state")[0]
            image_shape = _member_shape(archive, "rgb")[1:3]
            spec = json.loads(str(z["spec"]))
            return EpisodeInfo(int(z["seed"]), spec.get("name", "?"), frames, image_shape)
    except FileNotFoundError:
        raise KorolError(f"{path}: episode file not found") from None
    except (zipfile.BadZipFile, KeyError, ValueError, OSError, EOFError) as exc:
        raise KorolError(f"{path}: not a readable episode file ({exc}); delete it and rerun "
                         "generate-demos to redo it") from None
