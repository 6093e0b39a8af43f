"""Demonstrations in and out of other projects' formats: DAPG/mjrl pickles and Minari datasets.

**Import** (``import_demos``) replays every source episode through the task from its recorded
initial state (``TaskEnv.reset_to``), rendering with the task's camera and recording korol's
states, so an imported episode is a korol episode (``korol.data.episodes``) and the folder feeds
``build-dataset`` and the rest of the pipeline unchanged. Per episode it measures the *drift*:
the largest absolute difference between the recorded observations and those of the replay
(the simulator's own observation vector for DAPG pickles and flat Minari observations; robot
and object state for the Minari datasets korol exports). Episodes are kept by the task's success
rule applied to the whole replayed episode (``keep="success"``; ``"all"`` keeps every one).
Episodes longer than the task's horizon are kept whole: training windows come from all of them,
and evaluation keeps the task's horizon.

The output folder holds ``episode_<index>.npz`` (``seed`` = the episode's index in the source)
and ``import.json`` (source, sha256, per-episode drift and outcome). It is written beside its
destination and renamed when complete, and only a folder that an import wrote is replaced.

Formats:

* ``dapg``: a pickle of a list of dicts with ``init_state_dict``, ``actions`` (T, a) and
  optionally ``observations`` (T, d), as the DAPG project's human demos. It is read with an
  allowlisted unpickler (numpy arrays and builtins only): a pickle naming any other global is
  refused before anything runs.
* ``minari``: a Minari (0.5) dataset folder (the one holding ``data/``, or ``data/`` itself).
  The initial state comes from the episode's reset options (``options/init_state/<key>``, as
  korol exports), else from ``infos/state/<key>`` at step 0 where a dataset records the
  simulator state there, else from the episode's seed through ``reset(seed)``.

**Export** (``export_demos``) writes a store or demo folder as a Minari dataset (observations a
dict of ``robot_state``, ``object_state``, ``goal`` where the task has one, and with ``images``
``rgb`` (JPEG-encoded by Minari) and ``depth`` in metres; the initial state in the reset options;
rewards are zero, the last step truncates) or as a DAPG pickle (with the simulator's observation
vectors, recorded by replaying the actions). A store does not hold initial states: they are
recovered through ``reset(seed)`` under the given case distribution and checked against the
store's first frame.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import pickle
from collections.abc import Iterator, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from korol.atomic import atomic_dir, write_json
from korol.data.episodes import Episode, write_episode
from korol.errors import KorolError
from korol.tasks.base import TaskEnv

__all__ = ["EXPORT_FORMATS", "IMPORT_FORMATS", "IMPORT_MANIFEST", "ExportReport", "ImportReport",
           "SourceEpisode", "export_demos", "import_demos", "read_dapg", "read_minari", "replay",
           "write_dapg"]

IMPORT_FORMATS = ("dapg", "minari")
EXPORT_FORMATS = ("minari", "dapg")
IMPORT_MANIFEST = "import.json"


# --- reading sources -----------------------------------------------------------------------
@dataclass
class SourceEpisode:
    """One episode of a source: its actions and where it starts (an initial state in the task's
    terms, or a case seed), with the observations it recorded (for the drift)."""

    index: int
    actions: np.ndarray  # (T, a)
    init_state: dict[str, np.ndarray] | None = None
    seed: int | None = None
    observations: np.ndarray | None = None  # the simulator's observation vectors, (T or T+1, d)
    states: dict[str, np.ndarray] = field(default_factory=dict)  # korol's states (T+1, .), by name


def _demo_globals() -> dict[tuple[str, str], Any]:
    from korol.experts.dapg import ALLOWED_GLOBALS

    allowed = {k: v for k, v in ALLOWED_GLOBALS.items()
               if k[0].startswith("numpy") or k == ("collections", "OrderedDict")}
    # numpy 2 writes numpy._core where numpy 1 wrote numpy.core
    allowed.update({(m.replace("numpy.core", "numpy._core"), n): v for (m, n), v in list(allowed.items())})
    return allowed


class _DemoUnpickler(pickle.Unpickler):
    allowed = _demo_globals()

    def find_class(self, module: str, name: str) -> Any:
        try:
            return self.allowed[(module, name)]
        except KeyError:
            raise pickle.UnpicklingError(f"refused global {module}.{name}: a demo pickle may hold "
                                         "only numpy arrays, lists, dicts and numbers") from None


def read_dapg(path: str | Path) -> list[SourceEpisode]:
    """Return the episodes of a DAPG/mjrl demo pickle (a list of dicts, see the module text)."""
    path = Path(path)
    if not path.is_file():
        raise KorolError(f"{path}: demo pickle not found")
    try:
        with path.open("rb") as f:
            demos = _DemoUnpickler(f).load()
    except (pickle.UnpicklingError, EOFError, AttributeError, TypeError, ValueError, IndexError) as exc:
        raise KorolError(f"{path}: cannot read as a DAPG demo pickle: {exc}") from None
    if not isinstance(demos, list) or not demos:
        raise KorolError(f"{path}: a DAPG demo pickle holds a non-empty list of episode dicts, "
                         f"got {type(demos).__name__}")
    episodes = []
    for i, demo in enumerate(demos):
        if not isinstance(demo, Mapping):
            raise KorolError(f"{path}: episode {i} is a {type(demo).__name__}, not a dict")
        missing = [k for k in ("init_state_dict", "actions") if k not in demo]
        if missing:
            raise KorolError(f"{path}: episode {i} lacks {', '.join(missing)} "
                             f"(it has {', '.join(map(str, demo))})")
        if not isinstance(demo["init_state_dict"], Mapping):
            raise KorolError(f"{path}: episode {i}: init_state_dict is not a dict")
        actions = _float_array(demo["actions"], f"{path}: episode {i}: actions", ndim=2)
        obs = demo.get("observations")
        episodes.append(SourceEpisode(
            index=i, actions=actions, init_state=dict(demo["init_state_dict"]),
            observations=None if obs is None else _float_array(obs, f"{path}: episode {i}: observations", ndim=2),
        ))
    return episodes


def _float_array(value: Any, what: str, ndim: int) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise KorolError(f"{what} is not a numeric array") from None
    if array.ndim != ndim or not array.shape[0]:
        raise KorolError(f"{what} has shape {array.shape}, expected {ndim} dimensions and at least one row")
    return array


def _minari_data_path(path: Path) -> Path:
    for candidate in (path / "data", path):
        if (candidate / "metadata.json").is_file():
            return candidate
    raise KorolError(f"{path}: not a Minari dataset (no data/metadata.json); pass the dataset's "
                     "folder (e.g. ~/.minari/datasets/<id>)")


def read_minari(path: str | Path) -> list[SourceEpisode]:
    """Return the episodes of a Minari dataset folder (see the module text)."""
    from minari import MinariDataset

    data = _minari_data_path(Path(path))
    try:
        dataset = MinariDataset(data)
        metadata = list(dataset.storage.get_episode_metadata(dataset.episode_indices))
        raw = list(dataset.iterate_episodes())
    except (OSError, KeyError, ValueError, TypeError) as exc:
        raise KorolError(f"{path}: cannot read the Minari dataset: {exc}") from None
    episodes = []
    for meta, ep in zip(metadata, raw):
        infos = ep.infos if isinstance(ep.infos, Mapping) else {}
        init = (meta.get("options") or {}).get("init_state") or _first_step(infos.get("state"))
        obs, states = ep.observations, {}
        if isinstance(obs, Mapping):
            states = {k: np.asarray(v, np.float64) for k, v in obs.items()
                      if k in ("robot_state", "object_state", "goal")}
            obs = None
        episodes.append(SourceEpisode(
            index=int(ep.id), actions=_float_array(ep.actions, f"{path}: episode {ep.id}: actions", ndim=2),
            init_state={k: np.asarray(v) for k, v in init.items()} if init else None,
            seed=meta.get("seed"),
            observations=None if obs is None else _float_array(obs, f"{path}: episode {ep.id}: observations", ndim=2),
            states=states,
        ))
    if not episodes:
        raise KorolError(f"{path}: the Minari dataset holds no episodes")
    return episodes


def _first_step(state: Any) -> dict[str, np.ndarray] | None:
    if not isinstance(state, Mapping):
        return None
    return {k: np.asarray(v)[0] for k, v in state.items()}


# --- replay --------------------------------------------------------------------------------
@dataclass
class Drift:
    """How far a replay strays from what the source recorded: ``compared`` names what was
    compared (``none`` when the source recorded nothing comparable, with ``note`` saying why)."""

    compared: str
    max_abs: float = float("nan")
    mean_abs: float = float("nan")
    note: str = ""


def _drift(recorded: Mapping[str, np.ndarray], replayed: Mapping[str, np.ndarray]) -> Drift:
    diffs, names, notes = [], [], []
    for name, rec in recorded.items():
        rep = replayed[name]
        rows = min(len(rec), len(rep))
        if rec.ndim != 2 or rec.shape[1] != rep.shape[1]:
            notes.append(f"{name}: recorded {rec.shape[1:]} per step, the task gives {rep.shape[1:]}")
            continue
        diffs.append(np.abs(rec[:rows] - rep[:rows]).ravel())
        names.append(name)
    if not diffs:
        return Drift("none", note="; ".join(notes) or "nothing recorded to compare")
    d = np.concatenate(diffs)
    return Drift("+".join(names), float(d.max()), float(d.mean()), "; ".join(notes))


def replay(env: TaskEnv, source: SourceEpisode) -> tuple[Episode, Drift]:
    """Replay ``source`` in ``env`` from its initial state (or seed), rendering every state;
    return the korol episode and the drift from what the source recorded."""
    from korol.experts.generate import record_rollout

    if source.init_state is not None:
        first = env.reset_to(source.init_state)
    elif source.seed is not None:
        first = env.reset(int(source.seed))
    else:
        raise KorolError(f"episode {source.index}: neither an initial state nor a seed to start from")
    if source.actions.shape[1] != env.spec.action_dim:
        raise KorolError(f"episode {source.index}: actions have {source.actions.shape[1]} dims, "
                         f"task {env.spec.name} takes {env.spec.action_dim}")
    observations: list[np.ndarray] = []
    steps = iter(source.actions)

    def act(env: TaskEnv) -> np.ndarray:
        if source.observations is not None:
            observations.append(env.observation())
        return next(steps)

    episode, _ = record_rollout(env, act, source.index, len(source.actions), first)
    recorded, replayed = {}, {}
    if source.observations is not None:
        observations.append(env.observation())  # the final state's, where the source has it
        recorded["observation"] = source.observations
        replayed["observation"] = np.asarray(observations)
    for name, values in source.states.items():
        recorded[name] = values
        replayed[name] = getattr(episode, name)
    return episode, _drift(recorded, replayed)


# --- import --------------------------------------------------------------------------------
@dataclass
class ImportReport:
    """What an import did (also ``import.json`` in the folder)."""

    task: str
    format: str
    source: str
    source_sha256: str
    keep: str
    kept: list[int]
    dropped: list[int]  # failed the success rule (with keep="success")
    lengths: dict[int, int]  # steps per episode
    drift: dict[int, dict[str, Any]]

    @property
    def max_drift(self) -> float:
        values = [d["max_abs"] for d in self.drift.values() if d["compared"] != "none"]
        return max(values) if values else float("nan")


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
    for f in files:
        with f.open("rb") as stream:
            for block in iter(lambda: stream.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()


def _is_import_folder(path: Path) -> bool:
    return (path / IMPORT_MANIFEST).is_file()


def import_demos(task: str, fmt: str, src: str | Path, out: str | Path, *, image_size: int,
                 keep: str = "success", progress: bool = True) -> ImportReport:
    """Replay the episodes of ``src`` (format ``fmt``) into a korol demo folder ``out``."""
    from tqdm import tqdm

    from korol.tasks import get_task

    if fmt not in IMPORT_FORMATS:
        raise KorolError(f"unknown demo format {fmt!r}; use one of {', '.join(IMPORT_FORMATS)}")
    if keep not in ("success", "all"):
        raise KorolError(f"keep={keep!r}: use success (the task's rule) or all")
    spec = get_task(task)
    src, out = Path(src), Path(out)
    sources = read_dapg(src) if fmt == "dapg" else read_minari(src)
    kept, dropped, lengths, drift = [], [], {}, {}
    with atomic_dir(out, _is_import_folder, "folder of imported demos") as tmp, \
            spec.make_env(image_size=image_size) as env:
        for source in tqdm(sources, desc=f"{task} import", disable=not progress, unit="ep"):
            try:
                episode, d = replay(env, source)
            except KorolError as exc:
                raise KorolError(f"{src}: {exc}") from None
            episode.generator = {"imported_from": str(src), "format": fmt, "source_index": source.index}
            lengths[source.index] = episode.horizon
            drift[source.index] = asdict(d)
            if keep == "all" or episode.success:
                write_episode(tmp, episode)
                kept.append(source.index)
            else:
                dropped.append(source.index)
        report = ImportReport(task, fmt, str(src), _sha256(src), keep, kept, dropped, lengths, drift)
        if not kept:
            raise KorolError(f"{src}: none of the {len(sources)} episodes met the success rule of "
                             f"{task} ({spec.success_rule}) when replayed; nothing imported "
                             "(--keep all keeps them anyway)")
        write_json(tmp / IMPORT_MANIFEST, json.loads(json.dumps(asdict(report), default=float)),
                   sort_keys=True)
    return report


# --- export --------------------------------------------------------------------------------
@dataclass
class ExportReport:
    task: str
    format: str
    out: str
    episodes: int
    steps: int


def _episodes_for_export(task: str, src: Path, env: TaskEnv, distribution: str,
                         images: bool) -> Iterator[dict[str, Any]]:
    """Yield per episode: seed, init_state, states (T+1), actions (T) and, with ``images``,
    rgb (T+1, H, W, 3) uint8 and depth (T+1, H, W) metres; from a store or a demo folder."""
    from korol.data.episodes import read_episode
    from korol.data.store import is_korol_store, open_store

    if src.is_dir() and is_korol_store(src):
        store = open_store(src, task=task)
        seeds = store.episode_seeds
        keys = ["robot_state", "object_state"] + (["goal"] if store.has("goal") else [])
        for i in range(store.n_episodes):
            seed = int(seeds[i])
            env.reset(seed)
            states = {k: store.episode(i, k).astype(np.float64) for k in keys}
            first = np.concatenate([env.robot_state(), env.object_state()]).astype(np.float32)
            stored = np.concatenate([states["robot_state"][0], states["object_state"][0]]).astype(np.float32)
            if not np.allclose(first, stored, atol=1e-5):
                raise KorolError(f"{src}: episode {i} (seed {seed}) does not start where "
                                 f"reset({seed}) under case distribution {distribution!r} does; pass "
                                 "the distribution its demos were drawn from (--set generate_demos.distribution=...)")
            item = {"seed": seed, "init_state": env.init_state(), "states": states,
                    "actions": store.episode(i, "action").astype(np.float64)[:-1]}
            if images:
                rgbd = store.episode(i, "rgbd")
                item["rgb"] = np.ascontiguousarray(rgbd[:, :3].transpose(0, 2, 3, 1))
                item["depth"] = store.depth_metres(rgbd)
            yield item
        return
    files = sorted(src.glob("episode_*.npz")) if src.is_dir() else []
    if not files:
        raise KorolError(f"{src}: neither a korol store nor a folder of episode files")
    for f in files:
        ep = read_episode(f)
        env.set_state(ep.initial_state)
        item = {"seed": ep.seed, "init_state": env.init_state(),
                "states": {"robot_state": ep.robot_state, "object_state": ep.object_state,
                           **({"goal": ep.goal} if ep.goal.shape[1] else {})},
                "actions": ep.action}
        if images:
            item["rgb"], item["depth"] = ep.rgb, ep.depth
        yield item


def _minari_spaces(first: dict[str, Any]) -> tuple[Any, Any]:
    from gymnasium import spaces

    obs = {k: spaces.Box(-np.inf, np.inf, (v.shape[1],), np.float32) for k, v in first["states"].items()}
    if "rgb" in first:
        obs["rgb"] = spaces.Box(0, 255, first["rgb"].shape[1:], np.uint8)
        obs["depth"] = spaces.Box(0, np.inf, first["depth"].shape[1:], np.float32)
    a = first["actions"].shape[1]
    return spaces.Dict(obs), spaces.Box(-np.inf, np.inf, (a,), np.float32)


def export_demos(task: str, src: str | Path, out: str | Path, fmt: str = "minari", *,
                 distribution: str = "env", images: bool = False, progress: bool = True) -> ExportReport:
    """Write the episodes of a store or demo folder ``src`` as format ``fmt`` at ``out`` (a
    Minari dataset folder, or a pickle file for ``dapg``); an existing ``out`` is refused."""
    from tqdm import tqdm

    from korol.tasks import get_task

    if fmt not in EXPORT_FORMATS:
        raise KorolError(f"unknown export format {fmt!r}; use one of {', '.join(EXPORT_FORMATS)}")
    spec = get_task(task)
    src, out = Path(src), Path(out)
    if out.exists():
        raise KorolError(f"{out}: exists; pass a new --out (an export never overwrites)")
    with spec.make_env(distribution=distribution) as env:
        items = tqdm(_episodes_for_export(task, src, env, distribution, images and fmt == "minari"),
                     desc=f"{task} export", disable=not progress, unit="ep")
        if fmt == "dapg":
            demos = []
            for item in items:  # the simulator's observation vectors, from a replay of the actions
                env.reset_to(item["init_state"])
                obs = []
                for action in item["actions"]:
                    obs.append(env.observation())
                    env.step(action)
                demos.append({"init_state_dict": item["init_state"], "actions": item["actions"],
                              "observations": np.asarray(obs), "seed": item["seed"]})
            write_dapg(out, demos)
            episodes, steps = len(demos), sum(len(d["actions"]) for d in demos)
        else:
            episodes, steps = _write_minari(spec, out, items)
    return ExportReport(task, fmt, str(out), episodes, steps)


def write_dapg(path: str | Path, demos: list[dict[str, Any]]) -> None:
    """Write ``demos`` (dicts of numpy arrays, as DAPG's demo pickles) to ``path`` atomically."""
    from korol.atomic import atomic_file

    with atomic_file(Path(path)) as tmp, open(tmp, "wb") as f:
        pickle.dump(demos, f, protocol=4)


def _write_minari(spec: Any, out: Path, items: Iterator[dict[str, Any]]) -> tuple[int, int]:
    """Write the episodes of ``items`` one by one into a Minari dataset at ``out``; return the
    episodes and steps written."""
    import warnings

    import minari
    from minari.data_collector import EpisodeBuffer
    from minari.dataset.minari_storage import MinariStorage

    import korol

    items = iter(items)
    first = next(items, None)
    if first is None:
        raise KorolError(f"{out}: no episodes to export")
    if "rgb" in first and min(first["rgb"].shape[1:3]) < 32:
        raise KorolError(f"frames of {first['rgb'].shape[1]} px: Minari 0.5.3 writes uint8 frames "
                         "as JPEG but reads frames under 32 px back raw; export without --images, or "
                         "from demos of 32 px or more")
    observation_space, action_space = _minari_spaces(first)
    episodes = steps = 0
    with atomic_dir(out, lambda p: False, "Minari dataset") as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        storage = MinariStorage.new(tmp / "data", observation_space=observation_space,
                                    action_space=action_space)
        storage.update_metadata({
            "dataset_id": out.name, "minari_version": minari.__version__,
            "algorithm_name": f"korol {korol.__version__} experts ({spec.expert})",
            "description": (f"korol's {spec.name} demonstrations: observations robot_state, "
                            "object_state (and goal, rgb, depth); actions in the task's action "
                            "space; the initial state in each episode's options/init_state"),
        })
        for one in itertools.chain([first], items):
            n = len(one["actions"])
            obs = {k: v.astype(np.float32) for k, v in one["states"].items()}
            if "rgb" in one:
                obs["rgb"], obs["depth"] = one["rgb"], one["depth"].astype(np.float32)
            storage.update_episodes([EpisodeBuffer(
                id=episodes, seed=int(one["seed"]), options={"init_state": one["init_state"]},
                observations=obs, actions=one["actions"].astype(np.float32),
                rewards=np.zeros(n), terminations=np.zeros(n, bool),
                truncations=np.arange(n) == n - 1, infos={},
            )])
            episodes, steps = episodes + 1, steps + n
    return episodes, steps
