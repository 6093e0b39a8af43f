"""Evaluation on unseen cases: plan, execute, apply the task's rule; rates with Wilson intervals.

Each case is a seed (disjoint from the demo seeds that the model and the controller record;
``check_case_seeds`` refuses any overlap) drawn from a case distribution (``env`` or
``paper``, ``korol.tasks.base``). The planner sees the freshly reset case (KODex: its measured
robot and object states; KOROL: its first image), plans the task's horizon, and the plan is
executed open loop (``korol.rollout.execute``). Cases run in worker processes when asked;
results are ordered by seed, so they equal the serial run's.

Next to success, each case records finer measures (issue "results that mean something"):

* ``margin``: the task's graded rule (``TaskSpec.margin_rule``, e.g. the door's final hinge angle);
* ``plan_rms`` and ``plan_final_rms``: the open-loop plan against the task expert's own
  robot-state trajectory from the same initial state (RMS over the horizon, and over the state's
  dimensions at the last step), with the expert's own success and margin on that case.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from korol.errors import KorolError
from korol.rollout.execute import PlanDiverged, RecordingEnv, run_episode
from korol.rollout.trigger import Trigger
from korol.tasks.disturbance import case_disturbance
from korol.evaluation.expert_runs import ExpertRun, read_expert_runs, roll_out_expert
from korol.methods import load_agent
from korol.models.controller import load_controller
from korol.tasks.registry import get_task
from korol.rollout.controller import make_policy_controller
from korol.workers import fan_out

__all__ = ["TIMINGS", "CaseResult", "CaseRunner", "EvalConfig", "check_case_seeds", "evaluate", "evaluate_distributions", "summarise",
           "wilson_interval"]


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Return the Wilson score interval (95% by default) of a success rate."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == n else min(1.0, centre + half)  # exact at the ends, not 1 - 1e-16
    return (low, high)


@dataclass(frozen=True)
class EvalConfig:
    """Everything a worker needs to rebuild the evaluation (paths, not objects)."""

    task: str
    method: str  # the variant
    model: str
    controller: str | None
    controller_state: str
    image_size: int  # the env's frames (videos); an image agent's own size from its checkpoint wins
    horizon: int | None = None  # None: the task's
    replan_every: int = 0  # 0: open loop (the reference); k: closed loop, replanning every k steps
    distribution: str = "env"  # where the cases are drawn from (korol.tasks.base.DISTRIBUTIONS)
    expert_reference: bool = False  # the task's expert per case: plan error, its success
    expert_runs: str | None = None  # with expert_reference: its stored runs (korol.evaluation.expert_runs), else rolled out
    expert_options: tuple[tuple[str, str], ...] = ()  # e.g. (("expert_dir", "/path"),)
    agent: Mapping[str, Any] | None = None  # the variant's evaluate-time settings (None: the agent's defaults)
    perturb: bool = False  # move the task's object or goal once per case (korol.tasks.disturbance)
    trigger_quantile: float = 0.0  # > 0: event-triggered re-planning (korol.rollout.trigger) at this quantile
    trigger_calibration: str = "executions"  # of what the quantile is taken: executions | demos (calibrate_trigger)
    dataset: str | None = None  # the model's training store: the trigger is calibrated on its demos
    trigger: Trigger | None = None  # the calibrated trigger (``evaluate`` makes it once for every worker)
    video_every: int = 1  # a rollout GIF shows every k-th state (its frame shown k x 50 ms)


# the CaseResult fields that are wall times: they differ from run to run, the rest do not
TIMINGS = ("plan_s", "sim_s", "ms_per_step", "ms_per_step_max")


@dataclass
class CaseResult:
    """One case: its seed, outcome, final measures, finer measures and timings (None: not
    measured, e.g. the plan error of a diverged plan or of a closed-loop run)."""

    seed: int
    success: bool
    final: dict[str, float]
    plan_s: float
    sim_s: float
    margin: float | None = None
    plan_rms: float | None = None
    plan_final_rms: float | None = None
    expert_success: bool | None = None
    expert_margin: float | None = None
    replans: int = 0  # the agent's calls after the first
    triggered: list[int] | None = None  # with a trigger: the steps at which it made the agent re-plan
    disturbance: dict[str, Any] | None = None  # with perturb: its step and offset
    ms_per_step: float | None = None  # the decision's wall time per control step: mean, and the slowest step
    ms_per_step_max: float | None = None


def _plan_errors(plan: np.ndarray, expert: np.ndarray) -> tuple[float, float]:
    """Return the RMS of plan - expert over the horizon and over the dimensions at the end."""
    diff = np.asarray(plan, np.float64)[: len(expert)] - expert[: len(plan)]
    return float(np.sqrt(np.mean(diff ** 2))), float(np.sqrt(np.mean(diff[-1] ** 2)))


class _Timer:
    """Adds up the seconds spent in the agent's ``act`` calls."""

    def __init__(self) -> None:
        self.seconds = 0.0

    def __call__(self, act):
        start = time.perf_counter()
        try:
            return act()
        finally:
            self.seconds += time.perf_counter() - start


class CaseRunner:
    """One evaluation set-up (agent, env, controller, expert) that runs cases of ``cfg``."""

    def __init__(self, cfg: EvalConfig) -> None:
        self.cfg = cfg
        self.spec = get_task(cfg.task)
        self.agent = load_agent(Path(cfg.model), cfg.method, self.spec, cfg.agent)
        size = self.agent.image.size if self.agent.image is not None else cfg.image_size
        self.env = self.spec.make_env(image_size=size, distribution=cfg.distribution)
        model = load_controller(cfg.controller, cfg.task) if cfg.controller else None
        self.controller = (make_policy_controller(self.env, model, cfg.controller_state)
                           if model is not None else None)
        self.expert = None
        if cfg.expert_reference and (not cfg.expert_runs or cfg.perturb):  # stored runs are undisturbed
            from korol.experts import make_expert

            self.expert = make_expert(self.spec, **dict(cfg.expert_options))

    def run_expert(self, seed: int, horizon: int) -> ExpertRun:
        """Roll the task's expert out from case ``seed`` (no rendering), disturbed as the
        method's run is when the config perturbs."""
        return roll_out_expert(self.env, self.expert, seed, horizon,
                               case_disturbance(seed, horizon) if self.cfg.perturb else None)

    def run(self, seed: int, video: Path | None = None, expert: ExpertRun | None = None) -> CaseResult:
        """Run case ``seed``; ``expert``: the expert's stored run of it (else rolled out here when
        the config asks for the expert reference)."""
        horizon = self.cfg.horizon or self.spec.horizon
        if expert is None and self.expert is not None:
            expert = self.run_expert(seed, horizon)
        env = RecordingEnv(self.env, self.cfg.video_every) if video is not None else self.env
        timer = _Timer()
        plan = margin = None
        finer: dict[str, Any] = {}
        disturbance = case_disturbance(seed, horizon) if self.cfg.perturb else None
        start = time.perf_counter()
        try:
            episode = run_episode(env, seed, self.agent, horizon, self.cfg.replan_every,
                                  controller=self.controller, on_act=timer, disturbance=disturbance,
                                  trigger=self.cfg.trigger)
            history = episode.history
            plan = episode.first_chunk if episode.calls == 1 else None  # open loop: the one plan
            success, final = bool(self.env.success(history)), dict(history[-1])
            margin = float(self.env.margin(history))
            decide_ms = 1000.0 * np.asarray(episode.decide_s)
            finer.update(replans=episode.calls - 1, ms_per_step=float(decide_ms.mean()),
                         ms_per_step_max=float(decide_ms.max()))
            if self.cfg.trigger is not None:
                finer["triggered"] = episode.triggered
            if episode.disturbance is not None:
                finer["disturbance"] = episode.disturbance.to_dict()
        except PlanDiverged:  # a diverged rollout is a failed case, not a crash
            success, final, plan = False, {"plan_diverged": 1.0}, None
        sim_s = time.perf_counter() - start - timer.seconds
        plan_s = timer.seconds
        finer["margin"] = margin
        if expert is not None:
            finer.update(expert_success=expert.success, expert_margin=expert.margin)
            if plan is not None:
                finer["plan_rms"], finer["plan_final_rms"] = _plan_errors(plan, expert.states)
        if video is not None and env.rows.get("rgb"):
            import imageio.v2 as imageio

            video.parent.mkdir(parents=True, exist_ok=True)
            imageio.mimsave(video, env.rows["rgb"], duration=50 * self.cfg.video_every, loop=0)  # ms per frame
        return CaseResult(int(seed), success, final, plan_s, sim_s, **finer)

    def close(self) -> None:
        self.env.close()


_WORKER: dict[str, CaseRunner] = {}


def _open_runner(cfg: EvalConfig) -> None:
    """A worker's set-up (``korol.workers.fan_out``): one runner, reused for every case."""
    _WORKER["runner"] = CaseRunner(cfg)
    _WORKER["runner"].env.render()  # GL context first, so its teardown runs after ours


def _close_runner() -> None:
    runner = _WORKER.pop("runner", None)
    if runner is not None:
        runner.close()


def _run_case(seed: int, video: str | None, expert: ExpertRun | None) -> CaseResult:
    return _WORKER["runner"].run(seed, Path(video) if video else None, expert)


def check_case_seeds(seeds: list[int], *checkpoints: tuple[str | Path | None, str, str]) -> None:
    """Raise ``KorolError`` if a case seed is one of the demo seeds that a checkpoint (a model,
    a controller) was trained on, as recorded in it (``korol.checkpoint.provenance``).

    ``checkpoints`` are ``(path, what, remedy)`` as ``read_checkpoint`` takes them.
    """
    from korol.checkpoint import read_checkpoint

    wanted = set(int(s) for s in seeds)
    for path, what, remedy in checkpoints:
        if path is None or not Path(path).is_file():  # the runner says which command makes it
            continue
        payload = read_checkpoint(path, what, remedy)
        overlap = sorted(wanted & set(payload.get("demo_seeds", ())))
        if overlap:
            raise KorolError(
                f"evaluation seeds {min(seeds)}..{max(seeds)} include {len(overlap)} seeds of the demos "
                f"that {path} was trained on (first {overlap[0]}): set evaluate.first_seed >= "
                f"{max(payload['demo_seeds']) + 1}")


def evaluate(
    cfg: EvalConfig,
    seeds: list[int],
    workers: int = 1,
    videos: int = 0,
    video_dir: Path | None = None,
    progress: bool = True,
    backend: str | None = None,
) -> dict[str, Any]:
    """Run every case and return the results dict written to ``metrics/<task>/<method>.json``.

    ``workers`` and ``backend`` say where the cases run (``korol.workers.fan_out``); the
    results are the same case by case whichever ran them."""
    from tqdm import tqdm

    if not seeds:
        raise KorolError("no evaluation cases: pass --cases >= 1")
    check_case_seeds(
        seeds, (cfg.model, "model checkpoint", f"run korol-stage train --task {cfg.task} --method {cfg.method}"),
        (cfg.controller, "controller checkpoint", f"run korol-stage train-controller --task {cfg.task}"))
    video_for = {s: str(video_dir / f"case_{s}.gif") for s in seeds[:videos]} if video_dir else {}
    stored: dict[int, ExpertRun] = {}
    if cfg.trigger_quantile and cfg.trigger is None:
        cfg = replace(cfg, trigger=calibrate_trigger(cfg))
    if cfg.expert_reference and cfg.expert_runs and not cfg.perturb:  # checked here, before any worker starts
        stored = read_expert_runs(cfg.expert_runs, cfg.task, cfg.distribution, seeds,
                                  cfg.horizon or get_task(cfg.task).horizon)
    bar = tqdm(total=len(seeds), desc=f"{cfg.task} {cfg.method}", disable=not progress, unit="case")
    results: list[CaseResult] = []
    for result in fan_out(_run_case, [(s, video_for.get(s), stored.get(s)) for s in seeds], setup=_open_runner,
                          setup_args=(cfg,), teardown=_close_runner, workers=workers, backend=backend):
        results.append(result)
        bar.update(1)
    bar.close()
    results.sort(key=lambda r: r.seed)
    k, n = sum(r.success for r in results), len(results)
    lo, hi = wilson_interval(k, n)
    return {
        "task": cfg.task,
        "method": cfg.method,
        "distribution": cfg.distribution,
        "controller_state": cfg.controller_state,
        **({"agent": dict(cfg.agent)} if cfg.agent is not None else {}),  # e.g. Diffusion Policy's sampler
        "replan_every": cfg.replan_every,
        "perturb": cfg.perturb,
        **({"trigger": cfg.trigger.describe()} if cfg.trigger is not None else {}),
        "cases": n,
        "successes": k,
        "success_rate": k / n if n else float("nan"),
        "ci95_low": lo,
        "ci95_high": hi,
        "diverged": sum("plan_diverged" in r.final for r in results),
        **summarise(results),
        **decision_speed(results),
        "mean_plan_s": float(np.mean([r.plan_s for r in results])),
        "mean_sim_s": float(np.mean([r.sim_s for r in results])),
        "seeds": {"first": min(seeds), "last": max(seeds)},
        "per_case": [asdict(r) for r in results],
        "videos": sorted(video_for.values()),
    }


def calibrate_trigger(cfg: EvalConfig) -> Trigger:
    """Return the event trigger of ``cfg``'s model, calibrated on its training store's demos
    (``korol.rollout.trigger``): the scale of each dimension from the demos' frames, and the
    threshold, with ``trigger_calibration = executions``, from the planner's own open-loop runs of
    the training demos' cases (their seeds, undisturbed; ``demos``: from the demos' frames)."""
    from korol.data.store import open_store

    if not cfg.dataset:
        raise KorolError(f"{cfg.task} {cfg.method}: event-triggered re-planning is calibrated on the "
                         "model's training demos: pass --dataset data/datasets/<task>.zarr")
    store = open_store(cfg.dataset)
    runner = CaseRunner(replace(cfg, trigger=None, trigger_quantile=0.0, perturb=False, expert_reference=False))
    try:
        try:
            residuals = runner.agent.watched_residuals(store)
        except NotImplementedError:
            raise KorolError(f"{cfg.method}: its agent predicts nothing it could watch; event-triggered re-planning "
                             "needs a Koopman planner (korol, korol-multi, kodex)") from None
        demos = Trigger.calibrate(residuals, cfg.trigger_quantile)
        if cfg.trigger_calibration == "demos":
            return demos
        seeds = [int(store.episode_seeds[e]) for e in store.train_episodes]
        if min(seeds) < 0:
            raise KorolError(f"{cfg.dataset}: its demos have no case seeds to run (imported); "
                             "set evaluate.trigger_calibration=demos")
        silent = replace(demos, threshold=float("inf"))
        horizon = cfg.horizon or runner.spec.horizon
        scores = [run_episode(runner.env, s, runner.agent, horizon, controller=runner.controller,
                              trigger=silent).scores for s in seeds]
    finally:
        runner.close()
    return demos.with_threshold(np.concatenate(scores), "executions")


def decision_speed(results: list[CaseResult]) -> dict[str, float | None]:
    """Return the decision's mean milliseconds per control step over the cases, the slowest
    step of any case and the control rate the mean allows (Hz)."""
    means = [r.ms_per_step for r in results if r.ms_per_step is not None]
    if not means:
        return {"ms_per_step": None, "ms_per_step_max": None, "control_hz": None, "replans_mean": None}
    mean = float(np.mean(means))
    return {"ms_per_step": mean, "ms_per_step_max": float(max(r.ms_per_step_max for r in results
                                                               if r.ms_per_step_max is not None)),
            "control_hz": 1000.0 / mean if mean > 0 else None,
            "replans_mean": float(np.mean([r.replans for r in results]))}


def summarise(results: list[CaseResult]) -> dict[str, float | None]:
    """Return means and medians of the finer per-case measures over the cases that have them
    (None where no case has one), and the expert's success rate on the same cases."""
    out: dict[str, float | None] = {}
    for key in ("margin", "plan_rms", "plan_final_rms"):
        values = np.array([getattr(r, key) for r in results if getattr(r, key) is not None])
        out[f"{key}_mean"] = float(values.mean()) if values.size else None
        out[f"{key}_median"] = float(np.median(values)) if values.size else None
    expert = [r for r in results if r.expert_success is not None]
    out["expert_success_rate"] = (float(np.mean([r.expert_success for r in expert]))
                                  if expert else None)
    out["expert_margin_mean"] = (float(np.mean([r.expert_margin for r in expert]))
                                 if expert else None)
    return out


def evaluate_distributions(cfg: EvalConfig, distributions: Sequence[str], seeds: list[int], workers: int = 1,
                           videos: int = 0, video_dir: Path | None = None, backend: str | None = None,
                           report: Callable[[str, dict[str, Any], str | None], None] | None = None,
                           ) -> dict[str, dict[str, Any]]:
    """``evaluate`` ``cfg`` on the same case seeds of each of ``distributions`` (its videos under
    ``video_dir/<distribution>``). A distribution whose draw is one already run for this task
    (``TaskSpec.drawn``: tool's paper ranges are its env ranges) reuses those results, marked
    ``same_cases_as``. ``report(distribution, results, same_as)`` is called after each."""
    spec = get_task(cfg.task)
    results: dict[str, dict[str, Any]] = {}
    ran: dict[str, str] = {}  # drawn distribution -> the name it ran under
    for distribution in distributions:
        drawn = spec.drawn(distribution)
        same = ran.get(drawn)
        if same is not None:
            results[distribution] = {**results[same], "distribution": distribution, "same_cases_as": same}
        else:
            ran[drawn] = distribution
            results[distribution] = evaluate(replace(cfg, distribution=distribution), seeds, workers=workers,
                                             videos=videos, backend=backend,
                                             video_dir=video_dir / distribution if video_dir else None)
        if report is not None:
            report(distribution, results[distribution], same)
    return results
