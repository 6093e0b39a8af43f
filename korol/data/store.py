"""The Zarr store of one task: episodes concatenated along time, DCT channels precomputed.

Layout (zarr v3; every array chunked along time only, Blosc-zstd compressed, crc32c-checked)::

    data/robot_state   (T, n)       float32   x_r(t)
    data/action        (T, a)       float32   a(t) taken at frame t; at an episode's last frame
                                              (where no action is taken) it repeats the one before
    data/object_state  (T, m)       float32   ground-truth object state (KODex)
    data/goal          (T, g)       float32   only for tasks with a goal (g > 0)
    data/rgbd          (T, 4, H, W) uint8     RGB, and depth as round(255 * min(d, clip) / clip)
                                              with d in metres and clip = attrs["depth_clip"]
                                              (a step of clip / 255: 7.8 mm at 2 m)
    data/dct           (T, 4, H, W) float16   dct2(rgbd / 255): orthonormal 2-D DCT-II per channel
    meta/episode_ends  (E,)         int64     exclusive end frame of each episode
    meta/episode_seeds (E,)         int64     the case seed of each episode
    meta/split/train, meta/split/val (int64)  episode indices of the seeded split
    meta/stats/<key>/{mean,std,min,max}       over the training episodes: per dimension for the
                                              state arrays, per channel for rgbd, per
                                              coefficient (4, H, W) for dct

Root attributes: ``korol_store`` (layout version), ``task`` and ``spec``, ``versions``
(korol, zarr, numpy, and the simulator's from the episodes), ``build`` (the build params),
``sources`` (sha256 of every episode file), and the checksums that ``open_store`` checks:

* ``chunks``: size and sha256 of every chunk file (a truncated or missing chunk is found without
  reading the data; every chunk also carries zarr's crc32c, checked as it is read);
* ``array_metadata``: sha256 of every array's ``zarr.json`` (shape, dtype, codecs);
* ``meta_sha256``: sha256 of the values of every ``meta/`` array (read and checked at open:
  they are small, and a changed byte there moves an episode boundary or a std);
* ``attrs_sha256``: sha256 of all the other attributes (canonical JSON).

``Store.fingerprint`` is ``attrs_sha256``: it covers the build params, the sources and every
chunk's sha256, so it changes whenever the store's content does (training resumes only on the
same fingerprint).

A store is built under a temporary name beside the output and renamed when complete
(``korol.atomic.atomic_dir``), so a crash never leaves a half store at the output path, and a
build replaces only a folder that is a korol store (``is_korol_store``).
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from korol.atomic import atomic_dir
from korol.data.dct import dct2, normalise_rgbd
from korol.data.episodes import Episode, depth_to_mm, mm_to_metres, read_episode, read_episode_info
from korol.data.split import split_episodes
from korol.errors import KorolError

__all__ = ["LAYOUT_VERSION", "Store", "StoreReport", "build_store", "is_korol_store", "open_store"]

LAYOUT_VERSION = 2  # 2: checksums of the attributes, the array metadata and the meta values
STATE_KEYS = ("robot_state", "action", "object_state", "goal")
DTYPES = {"robot_state": "float32", "action": "float32", "object_state": "float32",
          "goal": "float32", "rgbd": "uint8", "dct": "float16"}


def _codecs(dtype: str) -> list[Any]:
    from zarr.codecs import BloscCodec, Crc32cCodec

    shuffle = "bitshuffle" if dtype == "uint8" else "shuffle"
    return [BloscCodec(cname="zstd", clevel=5, shuffle=shuffle), Crc32cCodec()]


def quantise_depth(depth_m: np.ndarray, clip: float) -> np.ndarray:
    """Return depth in metres as uint8 steps of ``clip / 255`` (clipped at ``clip``)."""
    return np.round(np.clip(depth_m, 0.0, clip) * (255.0 / clip)).astype(np.uint8)


def rgbd_from_mm(rgb: np.ndarray, depth_mm: np.ndarray, clip: float) -> np.ndarray:
    """Return RGB (..., H, W, 3) uint8 and depth (..., H, W) uint16 mm as stored uint8 RGB-D
    (..., 4, H, W): the one conversion demo frames and live renders both go through."""
    depth = quantise_depth(mm_to_metres(depth_mm), clip)[..., None, :, :]
    return np.concatenate([np.moveaxis(rgb, -1, -3), depth], axis=-3)


def rgbd_from_render(rgb: np.ndarray, depth_m: np.ndarray, clip: float) -> np.ndarray:
    """Return a live render (rgb (H, W, 3) uint8, depth (H, W) metres) as stored uint8 (4, H, W).

    Depth is rounded to millimetres first, as the episode files do, so the result equals what a
    demo frame of the same scene gives.
    """
    return rgbd_from_mm(rgb, depth_to_mm(depth_m), clip)


def episode_rgbd(episode: Episode, clip: float) -> np.ndarray:
    """Return an episode's frames as uint8 RGB-D ``(T+1, 4, H, W)``."""
    return rgbd_from_mm(episode.rgb, episode.depth_mm, clip)


def episode_frames(episode: Episode, clip: float) -> dict[str, np.ndarray]:
    """Return the store rows of one episode (T+1 frames each)."""
    action = np.concatenate([episode.action, episode.action[-1:]], axis=0)
    rgbd = episode_rgbd(episode, clip)
    rows = {
        "robot_state": episode.robot_state.astype(np.float32),
        "action": action.astype(np.float32),
        "object_state": episode.object_state.astype(np.float32),
        "goal": episode.goal.astype(np.float32),
        "rgbd": rgbd,
        "dct": dct2(normalise_rgbd(rgbd)).astype(np.float16),
    }
    return rows


class _Moments:
    """Streaming mean, std, min and max over the leading axis (float64 sums)."""

    def __init__(self) -> None:
        self.n = 0
        self.s = self.s2 = self.lo = self.hi = None

    def add(self, x: np.ndarray) -> None:
        x = x.astype(np.float64)
        s, s2, lo, hi = x.sum(0), (x * x).sum(0), x.min(0), x.max(0)
        if self.s is None:
            self.s, self.s2, self.lo, self.hi = s, s2, lo, hi
        else:
            self.s += s
            self.s2 += s2
            self.lo, self.hi = np.minimum(self.lo, lo), np.maximum(self.hi, hi)
        self.n += x.shape[0]

    def result(self) -> dict[str, np.ndarray]:
        mean = self.s / self.n
        var = np.maximum(self.s2 / self.n - mean * mean, 0.0)
        return {"mean": mean, "std": np.sqrt(var), "min": self.lo, "max": self.hi}


def _stat_view(key: str, rows: np.ndarray) -> np.ndarray:
    """Return the rows reduced to what the key's stats are over (per channel for rgbd)."""
    if key == "rgbd":
        return rows.transpose(0, 2, 3, 1).reshape(-1, rows.shape[1])  # (T*H*W, 4)
    return rows


@dataclass
class StoreReport:
    """Summary of a build."""

    path: Path
    episodes: int
    frames: int
    bytes: int
    seconds: float
    raw_bytes: int  # uncompressed size of what was written


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _episode_files(demos: Path, task: str) -> list[Path]:
    files = sorted(demos.glob("episode_*.npz"))
    if not files:
        raise KorolError(f"{demos}: no episode files (run generate-demos --task {task} first)")
    return files


def _store_files(root: Path) -> tuple[list[Path], list[Path]]:
    """Return (chunk files, array zarr.json files) under ``root``, sorted (root zarr.json excluded)."""
    chunks, metadata = [], []
    for dirpath, _, names in os.walk(root):
        for name in names:
            path = Path(dirpath) / name
            if name != "zarr.json":
                chunks.append(path)
            elif path.parent != root:
                metadata.append(path)
    return sorted(chunks), sorted(metadata)


def _values_sha256(values: np.ndarray) -> str:
    values = np.ascontiguousarray(values)
    return hashlib.sha256(f"{values.dtype.str}{values.shape}".encode() + values.tobytes()).hexdigest()


def _attrs_sha256(attrs: dict[str, Any]) -> str:
    """Return the sha256 of the attributes other than ``attrs_sha256``, as JSON reads them back."""
    rest = {k: v for k, v in attrs.items() if k != "attrs_sha256"}
    return hashlib.sha256(json.dumps(rest, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def _seal(root: Any, path: Path, meta_values: dict[str, np.ndarray]) -> None:
    """Write the checksum attributes of a finished store (see the module docstring);
    ``meta_values`` are the ``meta/`` arrays as written, by name."""
    chunks, metadata = _store_files(path)
    root.attrs.update({
        "chunks": {p.relative_to(path).as_posix(): {"bytes": p.stat().st_size, "sha256": _sha256(p)}
                   for p in chunks},
        "array_metadata": {p.relative_to(path).as_posix(): _sha256(p) for p in metadata},
        "meta_sha256": {name: _values_sha256(values) for name, values in meta_values.items()},
    })
    root.attrs["attrs_sha256"] = _attrs_sha256(json.loads(json.dumps(dict(root.attrs))))


def is_korol_store(path: Path) -> bool:
    """Return whether the folder ``path`` is a korol store (of any layout, even a damaged one):
    what a build may replace."""
    try:
        attrs = json.loads((path / "zarr.json").read_text()).get("attributes", {})
        if "korol_store" in attrs:
            return True
    except (OSError, ValueError, AttributeError):
        pass
    entries = {p.name for p in path.iterdir()}
    return "zarr.json" in entries and entries <= {"zarr.json", "data", "meta"}


def _versions(first: Episode) -> dict[str, str]:
    import zarr

    import korol

    return {"korol": korol.__version__, "zarr": zarr.__version__, "numpy": np.__version__,
            **first.env.get("versions", {})}


def build_store(
    task: str,
    demos: str | Path,
    out: str | Path,
    *,
    depth_clip: float,
    chunk_frames: int,
    val_fraction: float,
    seed: int,
    progress: bool = True,
) -> StoreReport:
    """Write the Zarr store of ``task`` from the episode files in ``demos``; return a summary."""
    import time

    import zarr
    from tqdm import tqdm

    start = time.perf_counter()
    demos, out = Path(demos), Path(out)
    files = _episode_files(demos, task)
    episodes_meta = []
    for f in files:  # the headers first: lengths and consistency, before anything is written
        info = read_episode_info(f)
        if info.task != task:
            raise KorolError(f"{f}: an episode of task {info.task!r}, not {task!r}")
        episodes_meta.append((f, info.seed, info.frames, info.image_shape))
    sizes = {m[3] for m in episodes_meta}
    if len(sizes) != 1:
        raise KorolError(f"{demos}: episodes have different image sizes {sorted(sizes)}; regenerate them")
    (h, w), = sizes
    lengths = np.array([m[2] for m in episodes_meta], dtype=np.int64)
    ends = np.cumsum(lengths)
    total = int(ends[-1])
    train, val = split_episodes(len(files), val_fraction, seed)
    train_set = set(train.tolist())

    with atomic_dir(out, is_korol_store, "korol Zarr store") as tmp:
        first = read_episode(files[0])
        dims = {"robot_state": first.robot_state.shape[1], "action": first.action.shape[1],
                "object_state": first.object_state.shape[1], "goal": first.goal.shape[1]}
        keys = [k for k in DTYPES if not (k == "goal" and dims["goal"] == 0)]
        shapes = {**{k: (dims[k],) for k in STATE_KEYS}, "rgbd": (4, h, w), "dct": (4, h, w)}
        root = zarr.open_group(tmp, mode="w")
        arrays = {
            k: root.create_array(f"data/{k}", shape=(total, *shapes[k]), dtype=DTYPES[k],
                                 chunks=(chunk_frames, *shapes[k]), compressors=_codecs(DTYPES[k]))
            for k in keys
        }
        buffers = {k: np.empty((chunk_frames, *shapes[k]), DTYPES[k]) for k in keys}
        moments = {k: _Moments() for k in keys}
        filled, written, raw = 0, 0, 0
        for idx, (f, *_rest) in enumerate(tqdm(episodes_meta, desc=f"{task} store",
                                               disable=not progress, unit="ep")):
            ep = read_episode(f)
            rows = episode_frames(ep, depth_clip)
            if idx in train_set:
                for k in keys:
                    moments[k].add(_stat_view(k, rows[k]))
            pos = 0
            n = rows["robot_state"].shape[0]
            while pos < n:  # fill the chunk buffers; write whole chunks only
                take = min(chunk_frames - filled, n - pos)
                for k in keys:
                    buffers[k][filled:filled + take] = rows[k][pos:pos + take]
                filled, pos = filled + take, pos + take
                if filled == chunk_frames:
                    for k in keys:
                        arrays[k][written:written + filled] = buffers[k]
                    written, filled = written + filled, 0
            raw += sum(r.nbytes for r in rows.values())
        if filled:
            for k in keys:
                arrays[k][written:written + filled] = buffers[k][:filled]
        meta_values = {
            "episode_ends": ends, "episode_seeds": np.array([m[1] for m in episodes_meta], np.int64),
            "split/train": train, "split/val": val,
        }
        meta_values = {k: np.asarray(v, np.int64) for k, v in meta_values.items()}
        for k in keys:
            for stat, values in moments[k].result().items():
                meta_values[f"stats/{k}/{stat}"] = values.astype(np.float32)
        for name, values in meta_values.items():
            root.create_array(f"meta/{name}", data=values, compressors=_codecs(str(values.dtype)))
        root.attrs.update({
            "korol_store": LAYOUT_VERSION,
            "task": task,
            "spec": first.spec,
            "versions": _versions(first),
            "build": {"depth_clip": depth_clip, "chunk_frames": chunk_frames,
                      "val_fraction": val_fraction, "seed": seed, "image_size": [h, w]},
            "sources": {f.name: _sha256(f) for f, *_ in episodes_meta},
        })
        _seal(root, tmp, {f"meta/{name}": values for name, values in meta_values.items()})
        size = sum(chunk["bytes"] for chunk in root.attrs["chunks"].values())
    return StoreReport(out, len(files), total, size, time.perf_counter() - start, raw)


class EpisodeIndex:
    """What ``episode_ends`` (one frame count past each episode's last frame) implies; a
    ``Store`` and a ``MultiStore`` both index their frames this way."""

    episode_ends: np.ndarray

    @property
    def n_episodes(self) -> int:
        return len(self.episode_ends)

    @property
    def n_frames(self) -> int:
        return int(self.episode_ends[-1])

    @property
    def episode_starts(self) -> np.ndarray:
        return np.concatenate([[0], self.episode_ends[:-1]])


class Store(EpisodeIndex):
    """A validated store (see ``open_store``); arrays are read lazily from zarr."""

    def __init__(self, path: Path, root: Any) -> None:
        self.path = path
        self.root = root
        self.attrs: dict[str, Any] = dict(root.attrs)
        self.task: str = self.attrs["task"]
        self.episode_ends = np.asarray(root["meta/episode_ends"][:], np.int64)
        self.episode_seeds = np.asarray(root["meta/episode_seeds"][:], np.int64)
        self.train_episodes = np.asarray(root["meta/split/train"][:], np.int64)
        self.val_episodes = np.asarray(root["meta/split/val"][:], np.int64)

    @property
    def depth_clip(self) -> float:
        return float(self.attrs["build"]["depth_clip"])

    @property
    def fingerprint(self) -> str:
        """Return the sha256 that changes whenever the store's content or build does."""
        return str(self.attrs["attrs_sha256"])

    def has(self, key: str) -> bool:
        return f"data/{key}" in self.root

    def array(self, key: str) -> Any:
        """Return the zarr array ``data/<key>`` (lazy; ``read`` gives checked numpy); a name the
        store does not hold is a ``KorolError`` that lists the ones it does."""
        if not self.has(key):
            held = ", ".join(sorted(self.root["data"].array_keys()))
            raise KorolError(f"{self.path}: no array {key!r} in this store (it holds {held})")
        return self.root[f"data/{key}"]

    def read(self, key: str, start: int | None = None, end: int | None = None) -> np.ndarray:
        """Return frames ``start:end`` of ``data/<key>``; a chunk failing its crc32c is a
        ``KorolError`` that names the array."""
        array = self.array(key)
        try:
            data = np.asarray(array[start:end])
        except Exception as exc:  # zarr raises several types for a corrupt chunk
            _fail(self.path, f"a chunk of data/{key} is corrupt ({exc})")
        if data.dtype.kind == "f" and not np.isfinite(data).all():
            self._non_finite(key, data, start)
        return data

    def _non_finite(self, key: str, data: np.ndarray, start: int | None) -> None:
        """Raise a ``KorolError`` naming the first frame of ``data/<key>`` (read from ``start``)
        that holds a NaN or an infinity: its episode, that episode's seed and the frame in it."""
        bad = int(np.argmax(~np.isfinite(data.reshape(len(data), -1)).all(axis=1)))
        frame = (start or 0) + bad
        episode = int(np.searchsorted(self.episode_ends, frame, side="right"))
        seed = int(self.episode_seeds[episode]) if episode < len(self.episode_seeds) else -1
        raise KorolError(f"{self.path}: data/{key} holds a non-finite value at episode {episode} (seed {seed}), "
                         f"frame {frame - int(self.episode_starts[episode])}; korol trains only on finite "
                         "data: rebuild the store with korol-stage build-dataset, or fix its source")

    def episode(self, index: int, key: str) -> np.ndarray:
        """Return the frames of one episode of ``data/<key>``."""
        start, end = self.episode_starts[index], self.episode_ends[index]
        if key == "goal" and not self.has("goal"):
            return np.zeros((end - start, 0), np.float32)
        return self.read(key, int(start), int(end))

    def stats(self, key: str) -> dict[str, np.ndarray]:
        """Return the training-split stats of ``key`` (mean, std, min, max)."""
        return {s: np.asarray(self.root[f"meta/stats/{key}/{s}"][:]) for s in ("mean", "std", "min", "max")}

    def depth_metres(self, rgbd: np.ndarray) -> np.ndarray:
        """Return the depth channel of stored uint8 RGB-D in metres."""
        return rgbd[..., 3, :, :].astype(np.float32) * (self.depth_clip / 255.0)


def _fail(path: Path, what: str) -> None:
    raise KorolError(f"{path}: {what}; rebuild it with korol-stage build-dataset")


def open_store(path: str | Path, task: str | None = None) -> Store:
    """Return the store at ``path`` after checking its layout; errors say what is wrong.

    Checked: it is a korol store of this layout version (and of ``task`` if given); its
    attributes, every array's metadata and every ``meta/`` array's values match their
    checksums; every array is there with its dtype; all data arrays have ``episode_ends[-1]`` frames and
    ``episode_ends`` is increasing with one seed per episode; every chunk file has the size
    recorded at build time (a truncated or missing chunk is named).
    """
    import zarr

    path = Path(path)
    if not (path / "zarr.json").is_file():
        raise KorolError(f"{path}: no Zarr store here (run korol-stage build-dataset first)")
    try:
        root = zarr.open_group(path, mode="r")
    except Exception as exc:  # zarr raises several types for a broken zarr.json
        _fail(path, f"unreadable Zarr metadata ({exc})")
    attrs = dict(root.attrs)
    if attrs.get("korol_store") != LAYOUT_VERSION:
        _fail(path, f"not a korol store of layout {LAYOUT_VERSION} (found {attrs.get('korol_store')!r})")
    if attrs.get("attrs_sha256") != _attrs_sha256(attrs):
        _fail(path, "its attributes do not match their checksum (zarr.json was changed or is corrupt)")
    if task is not None and attrs.get("task") != task:
        raise KorolError(f"{path}: a store of task {attrs.get('task')!r}, not {task!r}")
    for rel, digest in attrs["array_metadata"].items():
        file = path / rel
        if not file.is_file() or _sha256(file) != digest:
            _fail(path, f"{rel} is missing or does not match its checksum")
    has_goal = attrs["spec"]["goal_dim"] > 0
    required = [f"data/{k}" for k in DTYPES if k != "goal" or has_goal]
    required += ["meta/episode_ends", "meta/episode_seeds", "meta/split/train", "meta/split/val"]
    for name in required:
        if name not in root:
            _fail(path, f"missing array {name}")
    for key, dtype in DTYPES.items():
        if f"data/{key}" in root and str(root[f"data/{key}"].dtype) != dtype:
            _fail(path, f"data/{key} has dtype {root[f'data/{key}'].dtype}, expected {dtype}")
    meta: dict[str, np.ndarray] = {}
    for name, digest in attrs["meta_sha256"].items():
        try:
            meta[name] = root[name][:]
        except Exception as exc:  # a missing or corrupt chunk
            _fail(path, f"{name} is unreadable ({exc})")
        if _values_sha256(meta[name]) != digest:
            _fail(path, f"{name} does not match its checksum (the store's meta data is corrupt)")
    ends = np.asarray(meta["meta/episode_ends"])
    if ends.size == 0 or np.any(np.diff(ends) <= 0) or ends[0] <= 0:
        _fail(path, "meta/episode_ends is empty or not increasing")
    if root["meta/episode_seeds"].shape != ends.shape:
        _fail(path, f"{root['meta/episode_seeds'].shape[0]} episode seeds for {ends.size} episodes")
    for name in required[: -4]:
        if root[name].shape[0] != ends[-1]:
            _fail(path, f"{name} has {root[name].shape[0]} frames but episode_ends says {ends[-1]}")
    for rel, chunk in attrs["chunks"].items():
        file = path / rel
        if not file.is_file():
            _fail(path, f"chunk {rel} is missing")
        if file.stat().st_size != chunk["bytes"]:
            _fail(path, f"chunk {rel} is truncated ({file.stat().st_size} of {chunk['bytes']} bytes)")
    return Store(path, root)

