"""``korol-stage generate-demos``: expert rollouts rendered to episode files."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from korol.config import Params
from stages import paths
from stages.common import BackendOpt, TaskOpt, stage


@stage(track=True)
def generate_demos(
    task: TaskOpt,
    out: Annotated[Path | None, typer.Option(help="Episode folder (default: data/demos/<task>).")] = None,
    backend: BackendOpt = None,
    p: Params | None = None,
    track: bool = True,
) -> None:
    """Roll out the task's expert, render RGB-D, keep successful episodes."""
    from korol.experts.generate import DemoConfig
    from korol.experts.generate import generate_demos as run
    from korol.tasks import get_task
    from korol.tracking import make_tracker
    from korol.workers import resolve_backend

    backend, spec, cfg = resolve_backend(backend), get_task(task), p.generate_demos  # bad input before any work
    out = out or paths.demos(task)
    with make_tracker(task, "generate-demos", enabled=track, stage="generate-demos") as tracker:
        tracker.log_params({"generate_demos": cfg.model_dump(), "task": task})
        report = run(task, out, DemoConfig.from_params(cfg), backend=backend)
        tracker.log_metrics(report.metrics())
    if report.generated == 0:
        typer.echo(f"{task}: {out} already holds the {len(report.kept)} demos; nothing to do")
        return
    typer.echo(
        f"{task}: {len(report.kept)} demos in {out} (expert {spec.expert}; yield "
        f"{len(report.kept)}/{len(report.kept) + len(report.rejected)} seeds; "
        f"{report.generated} rolled out now, {report.sim_steps_per_s:.0f} sim steps/s, "
        f"{report.render_frames_per_s:.0f} render frames/s at {cfg.image_size}px, "
        f"{report.bytes_per_episode / 1024:.0f} KiB/episode)"
    )
