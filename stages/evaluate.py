"""``korol-stage evaluate``: a method on unseen cases in simulation."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from korol.config import Params
from stages.common import (BackendOpt, MethodOpt, TaskOpt, evaluation_cases, expert_options, run_settings, stage)


@stage(track=True)
def evaluate(
    task: TaskOpt,
    method: MethodOpt = "korol",
    model: Annotated[Path | None, typer.Option(help="Checkpoint (default: models/<task>/<method>.pt).")] = None,
    controller: Annotated[Path | None, typer.Option(help="Controller (default: models/<task>/controller.pt).")] = None,
    out: Annotated[Path | None, typer.Option(help="Metrics JSON (default: metrics/<task>/<method>.json).")] = None,
    videos: Annotated[Path | None, typer.Option(
        help="Rollout GIFs (default: plots/rollouts/<task>/<method>; with --out: <out>_videos beside it).")] = None,
    cases: Annotated[int | None, typer.Option(help="Number of unseen cases (default: evaluate.cases).")] = None,
    workers: Annotated[int | None, typer.Option(help="Worker processes (default: evaluate.workers).")] = None,
    expert_runs: Annotated[Path | None, typer.Option(
        help="The expert's stored runs of the cases (korol-stage expert-runs), for the plan error "
        "(default: the expert is rolled out here, with the same results).")] = None,
    closed_loop: Annotated[bool, typer.Option(
        "--closed-loop", help="Re-plan every k steps: the variant's closed_loop_replan_every, else "
        "evaluate.closed_loop_replan_every (default: evaluate.replan_every, 0 = open loop).")] = False,
    backend: BackendOpt = None,
    p: Params | None = None,
    track: bool = True,
) -> None:
    """Run a method variant on unseen seeds; success rate with a 95% interval."""
    from korol.atomic import check_writable, write_json
    from korol.errors import KorolError
    from korol.evaluation.evaluate import EvalConfig, evaluate_distributions
    from korol.methods import resolve_variant
    from korol.tasks import get_task
    from korol.tracking import make_tracker
    from korol.workers import resolve_backend

    backend = resolve_backend(backend)
    seeds, workers = evaluation_cases(p, cases, workers)
    cfg = p.evaluate
    spec = get_task(task)
    variant = resolve_variant(p, method, task)
    replan_every, controller_state, agent = run_settings(p, method, task, closed_loop)
    model = model or Path("models") / task / f"{method}.pt"
    controller = controller or Path("models") / task / "controller.pt"
    video_dir = videos or (out.with_name(f"{out.stem}_videos") if out else Path("plots/rollouts") / task / method)
    out = out or Path("metrics") / task / f"{method}.json"
    check_writable(json_files={out: "evaluate"}, folders=(video_dir,))
    if not model.is_file():
        raise KorolError(f"{model}: model checkpoint not found (run korol-stage train --task {task} --method {method})")
    if spec.actuation == "inverse_dynamics" and not controller.is_file():
        raise KorolError(f"{controller}: controller not found (run korol-stage train-controller --task {task})")
    run_name = f"evaluate-{method}" + (f"-replan{replan_every}" if replan_every else "")
    results = {"task": task, "method": method, "runs": variant.method.name,
               "reference_method": variant.method.reference, "distributions": list(cfg.distributions),
               "demo_distribution": p.generate_demos.distribution}
    execution = (f"controller sees the {controller_state} state"
                 if spec.actuation == "inverse_dynamics" else "plan tracked by OSC")
    loop = ("closed loop, the policy asked again after each chunk" if variant.method.kind == "policy"
            else f"re-planning every {replan_every} steps" if replan_every else "open loop")
    eval_cfg = EvalConfig(
        task=task, method=method, model=str(model), controller=str(controller), controller_state=controller_state,
        agent=agent, image_size=p.generate_demos.image_size, horizon=cfg.horizon, replan_every=replan_every,
        expert_reference=not replan_every,  # the expert's own run per case gives the plan error (open loop only)
        expert_options=expert_options(p), expert_runs=str(expert_runs) if expert_runs and not replan_every else None)
    with make_tracker(task, run_name, enabled=track, stage="evaluate", method=method,
                      replan_every=str(replan_every)) as tracker:
        tracker.log_params({"evaluate": {**cfg.model_dump(), "cases": len(seeds), "replan_every": replan_every,
                                         "controller_state": controller_state, "agent": agent},
                            "task": task, "method": method, "demo_distribution": p.generate_demos.distribution})

        def report(distribution: str, res: dict, same_as: str | None) -> None:
            tracker.log_metrics({f"{distribution}.{k}": res[k] for k in SUMMARY if res.get(k) is not None})
            typer.echo(f"{task}: the {distribution} distribution is the {same_as} one for this task; its results "
                       "are reused" if same_as else
                       f"{task}: {method} on the {distribution} distribution succeeded in {res['successes']}/"
                       f"{res['cases']} unseen cases ({res['success_rate']:.1%}, 95% CI {res['ci95_low']:.1%}-"
                       f"{res['ci95_high']:.1%}; seeds {seeds[0]}..{seeds[-1]}, {execution}, {loop})")

        results.update(evaluate_distributions(eval_cfg, cfg.distributions, seeds, workers, cfg.videos, video_dir,
                                              backend, report))
        write_json(out, results, kind="evaluate")
        tracker.log_artifact(out)
        for distribution in cfg.distributions:
            for video in results[distribution]["videos"]:
                tracker.log_artifact(video, f"videos/{distribution}")
    typer.echo(f"{task}: {method} results -> {out}")


# What each distribution logs to MLflow (the JSON holds everything, per case too).
SUMMARY = ("success_rate", "ci95_low", "ci95_high", "margin_mean", "plan_rms_mean",
           "plan_final_rms_mean", "expert_success_rate", "mean_plan_s", "mean_sim_s")
