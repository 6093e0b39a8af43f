"""A variant evaluated as ``korol-stage evaluate`` runs it: how its checkpoint is run (the
re-planning period, the controller's state, its agent settings), its results on each case
distribution, logged and written as ``metrics/<task>/<variant>.json``."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from korol.atomic import write_json
from korol.errors import KorolError
from korol.evaluation.evaluate import EvalConfig, evaluate_distributions
from korol.methods import resolve_variant
from korol.provenance import stamp
from korol.tasks import get_task
from korol.tracking import make_tracker

__all__ = ["SUMMARY", "evaluate_variant", "expert_options", "run_settings"]

# What each distribution logs to MLflow (the JSON holds everything, per case too).
SUMMARY = ("success_rate", "ci95_low", "ci95_high", "margin_mean", "plan_rms_mean",
           "plan_final_rms_mean", "expert_success_rate", "mean_plan_s", "mean_sim_s")


def run_settings(p: Any, method: str, task: str, closed_loop: bool) -> tuple[int, str, dict[str, Any] | None]:
    """Return how a variant's checkpoint is run, as evaluate and view run it: the re-planning
    period (with ``closed_loop`` the variant's closed_loop_replan_every, else
    evaluate.closed_loop_replan_every; without, evaluate.replan_every), the controller's state
    (the variant's controller_state, else evaluate.controller_state) and its agent settings as a
    map (None: the agent's defaults)."""
    variant = resolve_variant(p, method, task)
    replan = ((variant.closed_loop_replan_every or p.evaluate.closed_loop_replan_every) if closed_loop
              else p.evaluate.replan_every)
    return replan, variant.controller_state or p.evaluate.controller_state, variant.evaluate_settings()["agent"]


def expert_options(p: Any) -> tuple[tuple[str, str], ...]:
    """The task expert's options from params (``generate_demos.expert_dir``), as EvalConfig takes them."""
    return (("expert_dir", p.generate_demos.expert_dir),) if p.generate_demos.expert_dir else ()


def evaluate_variant(p: Any, task: str, method: str, model: Path, controller: Path, out: Path, video_dir: Path,
                     seeds: list[int], workers: int, expert_runs: Path | None = None, closed_loop: bool = False,
                     backend: str | None = None, track: bool = True) -> dict[str, Any]:
    """Evaluate variant ``method``'s checkpoint ``model`` on ``seeds`` of each of
    ``evaluate.distributions``, as ``korol-stage evaluate`` does: a line per distribution, the
    run logged (``track``), the results written to ``out`` and returned."""
    started = time.perf_counter()
    cfg, spec, variant = p.evaluate, get_task(task), resolve_variant(p, method, task)
    replan_every, controller_state, agent = run_settings(p, method, task, closed_loop)
    if not model.is_file():
        raise KorolError(f"{model}: model checkpoint not found (run korol-stage train --task {task} --method {method})")
    if spec.actuation == "inverse_dynamics" and not controller.is_file():
        raise KorolError(f"{controller}: controller not found (run korol-stage train-controller --task {task})")
    results = {"task": task, "method": method, "runs": variant.method.name,
               "reference_method": variant.method.reference, "distributions": list(cfg.distributions),
               "demo_distribution": p.generate_demos.distribution}
    execution = (f"controller sees the {controller_state} state"
                 if spec.actuation == "inverse_dynamics" else "plan tracked by OSC")
    loop = ("closed loop, the policy asked again after each chunk" if variant.method.kind == "policy"
            else f"re-planning every {replan_every} steps" if replan_every else "open loop")
    if cfg.perturb:
        loop += ", each case disturbed once"
    eval_cfg = EvalConfig(
        task=task, method=method, model=str(model), controller=str(controller), controller_state=controller_state,
        agent=agent, image_size=p.generate_demos.image_size, horizon=cfg.horizon, replan_every=replan_every,
        expert_reference=not replan_every,  # the expert's own run per case gives the plan error (open loop only)
        expert_options=expert_options(p), expert_runs=str(expert_runs) if expert_runs and not replan_every else None,
        perturb=cfg.perturb, video_every=cfg.video_frame_every)
    run_name = (f"evaluate-{method}" + (f"-replan{replan_every}" if replan_every else "")
                + ("-perturbed" if cfg.perturb else ""))
    with make_tracker(task, run_name, enabled=track, stage="evaluate", method=method,
                      replan_every=str(replan_every)) as tracker:
        tracker.log_params({"evaluate": {**cfg.model_dump(), "cases": len(seeds), "replan_every": replan_every,
                                         "controller_state": controller_state, "agent": agent},
                            "task": task, "method": method, "demo_distribution": p.generate_demos.distribution})

        def report(distribution: str, res: dict, same_as: str | None) -> None:
            tracker.log_metrics({f"{distribution}.{k}": res[k] for k in SUMMARY if res.get(k) is not None})
            print(f"{task}: the {distribution} distribution is the {same_as} one for this task; its results "
                  "are reused" if same_as else
                  f"{task}: {method} on the {distribution} distribution succeeded in {res['successes']}/"
                  f"{res['cases']} unseen cases ({res['success_rate']:.1%}, 95% CI {res['ci95_low']:.1%}-"
                  f"{res['ci95_high']:.1%}; seeds {seeds[0]}..{seeds[-1]}, {execution}, {loop})", flush=True)

        results.update(evaluate_distributions(eval_cfg, cfg.distributions, seeds, workers, cfg.videos, video_dir,
                                              backend, report))
        results["provenance"] = stamp(started)  # where and when: the report's CSV carries it
        write_json(out, results, kind="evaluate")
        tracker.log_artifact(out)
        for distribution in cfg.distributions:
            for video in results[distribution]["videos"]:
                tracker.log_artifact(video, f"videos/{distribution}")
    return results
