"""``korol-stage generate-demos``: expert rollouts rendered to episode files."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from korol.config import Params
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
    from korol.experts.generate import DemoConfig, generate_demos as run
    from korol.tasks import get_task
    from korol.tracking import make_tracker

    from korol.workers import resolve_backend

    backend = resolve_backend(backend)
    cfg = p.generate_demos
    spec = get_task(task)
    out = out or Path("data/demos") / task
    demo_cfg = DemoConfig(
        num_demos=cfg.num_demos, first_seed=cfg.first_seed, max_attempts=cfg.max_attempts,
        image_size=cfg.image_size, horizon=cfg.horizon, workers=cfg.workers,
        distribution=cfg.distribution,
        expert_options={"expert_dir": cfg.expert_dir} if cfg.expert_dir else {},
    )
    with make_tracker(task, "generate-demos", enabled=track, stage="generate-demos") as tracker:
        tracker.log_params({"generate_demos": cfg.model_dump(), "task": task})
        report = run(task, out, demo_cfg, backend=backend)
        tracker.log_metrics({
            "demo_yield": report.yield_rate, "demos_kept": len(report.kept),
            "sim_steps_per_s": report.sim_steps_per_s,
            "render_frames_per_s": report.render_frames_per_s,
            "bytes_per_episode": report.bytes_per_episode,
        })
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
