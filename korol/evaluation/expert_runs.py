"""The task expert's own rollout of each evaluation case, rolled out once per task and shared.

Open-loop evaluation measures each plan against the expert's robot-state trajectory from the same
initial state (``plan_rms``, ``plan_final_rms``) and records the expert's own success and margin
on the case. Those runs depend on the task, the expert, the cases and the horizon, not on the
method, so the ``expert-runs`` stage rolls them out once per task and every evaluate stage reads
them (``--expert-runs``) instead of rolling the expert out again; without that flag evaluate rolls
it out itself, with the same results. On Kinova tasks the expert's rollout was half of an
open-loop evaluation's time (``make bench-ratios``).

The file is one ``.npz`` (no pickles): ``meta`` (JSON: format, task, horizon, the expert's
options) and, per case distribution ``d``, ``d/seeds``, ``d/states`` (cases, horizon + 1, robot
state), ``d/success`` and ``d/margin``.
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from korol.atomic import write_npz
from korol.errors import KorolError
from korol.tasks.base import TaskEnv
from korol.tasks.disturbance import Disturbance
from korol.workers import fan_out

__all__ = ["ExpertRun", "read_expert_runs", "roll_out_expert", "roll_out_experts", "write_expert_runs"]

FORMAT = "korol-expert-runs/1"


@dataclass
class ExpertRun:
    """The expert's rollout of one case: robot states (horizon + 1, n), success and margin."""

    states: np.ndarray
    success: bool
    margin: float


def roll_out_expert(env: TaskEnv, expert: Any, seed: int, horizon: int,
                    disturbance: Callable[[TaskEnv], Disturbance] | None = None) -> ExpertRun:
    """Roll the task's expert out from case ``seed`` (no rendering); ``disturbance`` (given the
    reset env) moves the object or goal as it does for the methods (the expert reacts to the
    state it observes)."""
    history = [env.reset(seed)]
    moved = disturbance(env) if disturbance is not None else None
    expert.reset(env, seed)
    states = [env.robot_state()]
    for t in range(horizon):
        if moved is not None and t == moved.step:
            env.set_disturbed_value(env.disturbed_value() + np.asarray(moved.offset))
            if hasattr(expert, "layout_changed"):  # a scripted expert plans from the layout once
                expert.layout_changed(env)
        history.append(env.step(np.asarray(expert.act(env), np.float64)))
        states.append(env.robot_state())
    return ExpertRun(np.asarray(states), bool(env.success(history[1:])), float(env.margin(history[1:])))


# --- workers (korol.workers.fan_out): one env and expert each ---------------------------------
_WORKER: dict[str, Any] = {}


def _open(task: str, distribution: str, expert_options: tuple[tuple[str, str], ...]) -> None:
    from korol.experts import make_expert
    from korol.tasks.registry import get_task

    spec = get_task(task)
    _WORKER["env"] = spec.make_env(distribution=distribution)
    _WORKER["expert"] = make_expert(spec, **dict(expert_options))


def _close() -> None:
    env = _WORKER.pop("env", None)
    if env is not None:
        env.close()


def _run(seed: int, horizon: int) -> ExpertRun:
    return roll_out_expert(_WORKER["env"], _WORKER["expert"], seed, horizon)


def roll_out_experts(task: str, distribution: str, seeds: list[int], horizon: int,
                     expert_options: tuple[tuple[str, str], ...] = (), workers: int = 1,
                     backend: str | None = None, progress: bool = True) -> list[ExpertRun]:
    """Return the expert's run of every seed, in order (the same from any workers and backend)."""
    from tqdm import tqdm

    runs = []
    with tqdm(total=len(seeds), desc=f"{task} expert", disable=not progress, unit="case") as bar:
        for run in fan_out(_run, [(s, horizon) for s in seeds], setup=_open,
                           setup_args=(task, distribution, expert_options), teardown=_close,
                           workers=workers, backend=backend):
            runs.append(run)
            bar.update(1)
    return runs


def write_expert_runs(path: str | Path, task: str, horizon: int, expert_options: tuple[tuple[str, str], ...],
                      runs: dict[str, tuple[list[int], list[ExpertRun]]]) -> None:
    """Write ``{distribution: (seeds, runs)}`` to ``path`` atomically."""
    meta = {"format": FORMAT, "task": task, "horizon": horizon,
            "expert_options": {k: v for k, v in expert_options}, "distributions": sorted(runs)}
    arrays: dict[str, np.ndarray] = {"meta": np.array(json.dumps(meta, sort_keys=True))}
    for distribution, (seeds, cases) in runs.items():
        arrays[f"{distribution}/seeds"] = np.asarray(seeds, np.int64)
        arrays[f"{distribution}/states"] = np.stack([c.states for c in cases])
        arrays[f"{distribution}/success"] = np.array([c.success for c in cases], np.bool_)
        arrays[f"{distribution}/margin"] = np.array([c.margin for c in cases], np.float64)
    write_npz(path, arrays)


def read_expert_runs(path: str | Path, task: str, distribution: str, seeds: list[int],
                     horizon: int) -> dict[int, ExpertRun]:
    """Return the stored runs of ``seeds`` on ``distribution``; a one-line error, saying what to
    rerun, if the file is not there, unreadable, of another task or horizon, or lacks a case."""
    path = Path(path)
    remedy = f"run korol-stage expert-runs --task {task} --out {path}"
    if not path.is_file():
        raise KorolError(f"{path}: expert runs not found ({remedy})")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
        meta = json.loads(str(data["meta"]))
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as exc:
        raise KorolError(f"{path}: not a readable expert-runs file ({type(exc).__name__}); {remedy}") from None
    if meta.get("format") != FORMAT:
        raise KorolError(f"{path}: format {meta.get('format')!r}, expected {FORMAT!r}; {remedy}")
    if meta["task"] != task or meta["horizon"] != horizon:
        raise KorolError(f"{path}: holds task {meta['task']!r} at horizon {meta['horizon']}, not {task!r} at "
                         f"{horizon}; {remedy}")
    if f"{distribution}/seeds" not in data:
        raise KorolError(f"{path}: has no runs of the {distribution} distribution (it has "
                         f"{', '.join(meta['distributions'])}); {remedy} with that distribution in evaluate.distributions")
    index = {int(s): i for i, s in enumerate(data[f"{distribution}/seeds"])}
    missing = [s for s in seeds if s not in index]
    if missing:
        raise KorolError(f"{path}: lacks {len(missing)} of the {len(seeds)} cases (first seed {missing[0]}); "
                         f"{remedy} with the same evaluate.first_seed and cases")
    states, success, margin = (data[f"{distribution}/{k}"] for k in ("states", "success", "margin"))
    return {s: ExpertRun(states[index[s]], bool(success[index[s]]), float(margin[index[s]])) for s in seeds}
