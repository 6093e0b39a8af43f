"""``korol-stage evaluate``: a method on unseen cases in simulation."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from korol.config import Params
from stages import paths
from stages.common import BackendOpt, ControllerOpt, MethodOpt, ModelOpt, TaskOpt, evaluation_cases, stage


@stage(track=True)
def evaluate(
    task: TaskOpt,
    method: MethodOpt = "korol",
    model: ModelOpt = None,
    controller: ControllerOpt = None,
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
    from korol.atomic import check_writable
    from korol.evaluation.variant import evaluate_variant
    from korol.workers import resolve_backend

    backend = resolve_backend(backend)
    seeds, workers = evaluation_cases(p, cases, workers)
    model = model or paths.model(task, method)
    controller = controller or paths.controller(task)
    video_dir = videos or (out.with_name(f"{out.stem}_videos") if out else paths.rollouts(task, method))
    out = out or paths.evaluation(task, method)
    check_writable(json_files={out: "evaluate"}, folders=(video_dir,))
    evaluate_variant(p, task, method, model, controller, out, video_dir, seeds, workers, expert_runs, closed_loop,
                     backend, track)
    typer.echo(f"{task}: {method} results -> {out}")
