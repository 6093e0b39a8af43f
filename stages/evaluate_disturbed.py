"""``korol-stage evaluate-disturbed``: a planner under disturbance, open loop and re-planning."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from korol.config import Params
from stages import paths
from stages.common import BackendOpt, ControllerOpt, MethodOpt, ModelOpt, TaskOpt, evaluation_cases, stage


@stage(track=True)
def evaluate_disturbed(
    task: TaskOpt,
    method: MethodOpt = "korol",
    model: ModelOpt = None,
    controller: ControllerOpt = None,
    dataset: Annotated[Path | None, typer.Option(
        help="The model's training store: the event trigger is calibrated on its demos "
        "(default: data/datasets/<task>.zarr).")] = None,
    out: Annotated[Path | None, typer.Option(
        help="Results JSON (default: metrics/<task>/<method>_disturbed.json).")] = None,
    videos: Annotated[Path | None, typer.Option(
        help="Disturbed rollout GIFs per row (default: plots/rollouts/<task>/<method>_disturbed).")] = None,
    cases: Annotated[int | None, typer.Option(help="Number of unseen cases (default: evaluate.cases).")] = None,
    workers: Annotated[int | None, typer.Option(help="Worker processes (default: evaluate.workers).")] = None,
    expert_runs: Annotated[Path | None, typer.Option(
        help="The expert's stored undisturbed runs (korol-stage expert-runs); the disturbed ones are rolled out.")] = None,
    backend: BackendOpt = None,
    p: Params | None = None,
    track: bool = True,
) -> None:
    """Run a Koopman planner open loop, re-planning every k steps and event-triggered, each with
    and without the task's disturbance, beside the expert under the same disturbance."""
    from korol.atomic import check_writable
    from korol.evaluation.disturbed import evaluate_disturbed as run
    from korol.workers import resolve_backend

    seeds, workers = evaluation_cases(p, cases, workers)
    out = out or paths.disturbed(task, method)
    video_dir = videos or paths.rollouts(task, f"{method}_disturbed")
    check_writable(json_files={out: "evaluate-disturbed"}, folders=(video_dir,))
    run(p, task, method, model or paths.model(task, method), controller or paths.controller(task),
        dataset or paths.dataset(task), out, video_dir, seeds, workers, expert_runs, resolve_backend(backend), track)
    typer.echo(f"{task}: {method} under disturbance -> {out}")
