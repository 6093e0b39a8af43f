"""Demonstration generation: roll out a task's expert from seeds, keep the successful episodes.

Seeds ``first_seed, first_seed + 1, ...`` are tried in order until ``num_demos`` episodes meet
the task's success rule (at most ``max_attempts`` seeds). The kept set is the first
``num_demos`` successful seeds, so it does not depend on the number of worker processes. Each
episode is written atomically as soon as it is done; ``manifest.json`` records the rejected
seeds, so a rerun after a kill only rolls out what is missing, and a finished folder is a no-op.
A folder generated with other settings (image size, horizon, case distribution, task spec) is
cleared first.
"""

from __future__ import annotations

import json
import re
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from korol.atomic import is_temporary, stale_temporaries, write_json
from korol.data.episodes import (Episode, depth_to_mm, episode_path, read_episode, read_episode_info,
                                 write_episode)
from korol.errors import KorolError
from korol.experts import Expert, make_expert
from korol.tasks.base import Measures, TaskEnv
from korol.tasks.registry import TaskSpec, get_task
from korol.workers import fan_out

__all__ = ["DemoConfig", "DemoReport", "generate_demos", "record_rollout", "rollout_expert"]

MANIFEST = "manifest.json"


@dataclass(frozen=True)
class DemoConfig:
    """What ``generate_demos`` needs; ``horizon=None`` takes the task's own; ``distribution``
    is where the cases are drawn from (``korol.tasks.base.DISTRIBUTIONS``)."""

    num_demos: int
    first_seed: int
    max_attempts: int
    image_size: int
    horizon: int | None = None
    workers: int = 1
    distribution: str = "env"
    expert_options: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_params(cls, cfg: Any) -> DemoConfig:
        """The config of params.yaml's ``generate_demos`` section."""
        return cls(num_demos=cfg.num_demos, first_seed=cfg.first_seed, max_attempts=cfg.max_attempts,
                   image_size=cfg.image_size, horizon=cfg.horizon, workers=cfg.workers,
                   distribution=cfg.distribution,
                   expert_options={"expert_dir": cfg.expert_dir} if cfg.expert_dir else {})


@dataclass
class DemoReport:
    """Summary of a generation run (also written into the manifest)."""

    task: str
    kept: list[int]
    rejected: list[int]
    generated: int  # episodes rolled out by this run (0 when the folder was complete)
    sim_steps_per_s: float
    render_frames_per_s: float
    bytes_per_episode: float

    @property
    def yield_rate(self) -> float:
        tried = len(self.kept) + len(self.rejected)
        return len(self.kept) / tried if tried else float("nan")

    def metrics(self) -> dict[str, float]:
        """What the tracker logs of the run."""
        return {"demo_yield": self.yield_rate, "demos_kept": len(self.kept), "sim_steps_per_s": self.sim_steps_per_s,
                "render_frames_per_s": self.render_frames_per_s, "bytes_per_episode": self.bytes_per_episode}


def rollout_expert(env: TaskEnv, expert: Expert, seed: int, horizon: int) -> tuple[Episode, dict[str, float]]:
    """Return one rendered expert episode from ``seed`` and its timings (sim and render seconds)."""
    start = time.perf_counter()
    first = env.reset(seed)
    expert.reset(env, seed)
    return record_rollout(env, expert.act, seed, horizon, first, time.perf_counter() - start)


def record_rollout(env: TaskEnv, act: Callable[[TaskEnv], np.ndarray], seed: int, horizon: int,
                   first: Measures, sim_s: float = 0.0) -> tuple[Episode, dict[str, float]]:
    """Step ``env`` from the episode start it is at (``first``: its measures there) for
    ``horizon`` actions ``act(env)``, rendering every state; return the episode (under ``seed``)
    and its timings."""
    render_s = 0.0
    start = time.perf_counter()
    history = [first]
    initial_state = env.get_state()
    robot, objects, goals, actions, rgbs, depths = [], [], [], [], [], []
    sim_s += time.perf_counter() - start
    for t in range(horizon + 1):
        robot.append(env.robot_state())
        objects.append(env.object_state())
        goals.append(env.goal())
        start = time.perf_counter()
        rgb, depth = env.render()
        render_s += time.perf_counter() - start
        rgbs.append(rgb)
        depths.append(depth_to_mm(depth))
        if t == horizon:
            break
        start = time.perf_counter()
        action = np.asarray(act(env), dtype=np.float64)
        history.append(env.step(action))
        actions.append(action)
        sim_s += time.perf_counter() - start
    episode = Episode(
        seed=int(seed),
        robot_state=np.asarray(robot, np.float64),
        action=np.asarray(actions, np.float64).reshape(horizon, -1),
        object_state=np.asarray(objects, np.float64),
        goal=np.asarray(goals, np.float64).reshape(horizon + 1, -1),
        rgb=np.asarray(rgbs, np.uint8),
        depth_mm=np.asarray(depths, np.uint16),
        measures={k: np.array([m[k] for m in history], np.float64) for k in history[0]},
        initial_state=initial_state,
        success=bool(env.success(history[1:])),
        spec=env.spec.to_dict(),
        env=env.serialize(),
    )
    return episode, {"sim_s": sim_s, "render_s": render_s, "steps": horizon, "frames": horizon + 1}


# --- worker processes: one env, renderer and expert each, reused for every seed ---------------
_WORKER: dict[str, Any] = {}


def _init_worker(task: str, image_size: int, distribution: str,
                 expert_options: dict[str, Any]) -> None:
    """A worker's set-up (``korol.workers.fan_out``)."""
    spec = get_task(task)
    _WORKER["env"] = spec.make_env(image_size=image_size, distribution=distribution)
    _WORKER["expert"] = make_expert(spec, **expert_options)
    _WORKER["env"].render()  # make the GL context now, so its own atexit teardown runs after ours


def _close_worker() -> None:
    """Free the worker's renderer before interpreter shutdown (EGL cannot clean up after it)."""
    env = _WORKER.pop("env", None)
    if env is not None:
        env.close()


def _worker_rollout(seed: int, horizon: int) -> tuple[Episode, dict[str, float]]:
    return rollout_expert(_WORKER["env"], _WORKER["expert"], seed, horizon)


def _fingerprint(spec: TaskSpec, cfg: DemoConfig, horizon: int) -> dict[str, Any]:
    """Return what every episode in a folder must share, as it reads back from JSON."""
    fingerprint = {"spec": spec.to_dict(), "image_size": cfg.image_size, "horizon": horizon,
                   "distribution": cfg.distribution}
    return json.loads(json.dumps(fingerprint))


def _read_manifest(out: Path) -> dict[str, Any] | None:
    try:
        return json.loads((out / MANIFEST).read_text())
    except FileNotFoundError:
        return None
    except json.JSONDecodeError:
        return {}  # unreadable: treat as foreign, regenerate


def unfinished_demos(folder: str | Path) -> str | None:
    """Return why the generate-demos run that wrote ``folder`` did not finish (killed, or too few
    successes), or None if it finished or the folder is not generate-demos' (no manifest: episodes
    brought from elsewhere)."""
    folder = Path(folder)
    manifest = _read_manifest(folder)
    if manifest is None:
        return None
    episodes = len(list(folder.glob("episode_*.npz")))
    if manifest.get("complete") is True:
        return None
    if "complete" not in manifest:
        return f"its generate-demos run did not finish ({episodes} episodes written; killed or still running)"
    return f"its generate-demos run kept only {episodes} episodes, fewer than it was asked for"


def _is_demo_file(path: Path) -> bool:
    """Return whether ``path`` is something ``generate_demos`` writes (an episode file, the
    manifest, a temporary of a killed writer)."""
    return path.is_file() and bool(re.fullmatch(r"episode_\d+\.npz", path.name) or path.name == MANIFEST
                                   or is_temporary(path))


def _refuse_other_task(out: Path, owner: Any, task: str) -> None:
    if owner != task:
        raise KorolError(f"{out}: holds demos of task {owner!r}, not {task!r}; refusing to "
                         f"replace them (pass --out data/demos/{task})")


def _prepare_folder(out: Path, task: str, fingerprint: dict[str, Any]) -> tuple[set[int], set[int]]:
    """Return (seeds with episode files, rejected seeds) usable from an earlier run; refuse an
    ``out`` that is not a demo folder of ``task`` before touching anything."""
    if out.exists() and not out.is_dir():
        raise KorolError(f"{out}: exists and is not a folder; pass another --out")
    foreign = sorted(p.name for p in out.iterdir() if not _is_demo_file(p)) if out.is_dir() else []
    if foreign:
        raise KorolError(f"{out}: holds files that generate-demos did not write ({', '.join(foreign[:3])}); "
                         "refusing to use it (pass another --out)")
    manifest = _read_manifest(out)
    files = sorted(out.glob("episode_*.npz"))
    owner = ((manifest or {}).get("fingerprint") or {}).get("spec", {}).get("name")
    if owner is None and files:  # no manifest, or an unreadable one: the episodes say
        owner = read_episode_info(files[0]).task
    _refuse_other_task(out, owner or task, task)
    out.mkdir(parents=True, exist_ok=True)
    for tmp in stale_temporaries(out):  # left by a killed run
        tmp.unlink()
    if manifest is not None and manifest.get("fingerprint") != fingerprint:
        print(f"{out}: episodes were generated with other settings; regenerating them")
        for f in files:
            f.unlink()
        return set(), set()
    done = set()
    for f in files:
        try:
            episode = read_episode(f)
        except KorolError as exc:  # atomic writes make this rare: a disk error, a hand edit
            print(f"{exc}; rolling it out again")
            f.unlink()
            continue
        _refuse_other_task(out, episode.spec.get("name"), task)  # a folder without a manifest
        done.add(episode.seed)
    rejected = set(manifest.get("rejected", [])) if manifest else set()
    return done, rejected


def _rollouts(task: str, cfg: DemoConfig, seeds: list[int], horizon: int,
              backend: str | None) -> Iterator[tuple[Episode, dict[str, float]]]:
    """Yield rollouts of ``seeds`` in order, from ``cfg.workers`` workers (``fan_out``)."""
    yield from fan_out(_worker_rollout, [(seed, horizon) for seed in seeds], setup=_init_worker,
                       setup_args=(task, cfg.image_size, cfg.distribution, cfg.expert_options),
                       teardown=_close_worker, workers=cfg.workers, backend=backend)


def generate_demos(task: str, out: str | Path, cfg: DemoConfig, progress: bool = True,
                   backend: str | None = None) -> DemoReport:
    """Fill ``out`` with the first ``cfg.num_demos`` successful expert episodes of ``task``;
    ``backend`` is where the rollouts run (``korol.workers.fan_out``: the same episodes)."""
    from tqdm import tqdm

    spec = get_task(task)
    out = Path(out)
    horizon = cfg.horizon or spec.horizon
    fingerprint = _fingerprint(spec, cfg, horizon)
    done, rejected = _prepare_folder(out, task, fingerprint)
    seeds = list(range(cfg.first_seed, cfg.first_seed + cfg.max_attempts))

    def selection() -> list[int]:
        return [s for s in seeds if s in done][: cfg.num_demos]

    # Seeds to roll out: in order, skipping known ones, until enough could be kept.
    todo = [s for s in seeds if s not in done and s not in rejected]
    needed = cfg.num_demos - len(selection())
    timings = {"sim_s": 0.0, "render_s": 0.0, "steps": 0, "frames": 0}
    generated = 0
    bar = tqdm(total=cfg.num_demos, initial=len(selection()), desc=f"{task} demos",
               disable=not progress, unit="ep")
    try:  # closed on an error too, so that the error line starts a line of its own
        if needed > 0:
            for episode, t in _rollouts(task, cfg, todo, horizon, backend):
                generated += 1
                for k in timings:
                    timings[k] += t[k]
                if episode.success:
                    episode.generator = {**asdict(cfg), "horizon": horizon}
                    write_episode(out, episode)
                    done.add(episode.seed)
                    bar.update(1)
                else:
                    rejected.add(episode.seed)
                write_json(out / MANIFEST, {"fingerprint": fingerprint, "rejected": sorted(rejected)},
                           sort_keys=True)
                if len(selection()) >= cfg.num_demos and all(
                    s in done or s in rejected for s in seeds if s <= max(selection())
                ):
                    break
    finally:
        bar.close()
    kept = selection()
    # The folder holds exactly the selected demos (e.g. after num_demos was lowered).
    for f in out.glob("episode_*.npz"):
        if int(f.stem.split("_")[1]) not in kept:
            f.unlink()
    sizes = [episode_path(out, s).stat().st_size for s in kept]
    report = DemoReport(
        task=task, kept=kept,
        rejected=sorted(s for s in rejected if not kept or s < max(kept)),
        generated=generated,
        sim_steps_per_s=timings["steps"] / timings["sim_s"] if timings["sim_s"] else float("nan"),
        render_frames_per_s=timings["frames"] / timings["render_s"] if timings["render_s"] else float("nan"),
        bytes_per_episode=float(np.mean(sizes)) if sizes else 0.0,
    )
    write_json(out / MANIFEST, {"fingerprint": fingerprint, "rejected": sorted(rejected),
                                "kept": kept, "complete": len(kept) >= cfg.num_demos}, sort_keys=True)
    if len(kept) < cfg.num_demos:
        raise KorolError(
            f"{task}: only {len(kept)} of {cfg.num_demos} episodes met the success rule in "
            f"{cfg.max_attempts} seeds (yield {report.yield_rate:.0%}); raise "
            "generate_demos.max_attempts or lower num_demos"
        )
    return report
