"""``korol-stage build-dataset``: episode files to one Zarr store with DCT channels."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from korol.config import Params
from stages import paths
from stages.common import TaskOpt, stage


@stage(track=True)
def build_dataset(
    task: TaskOpt,
    demos: Annotated[Path | None, typer.Option(help="Episode folder (default: data/demos/<task>).")] = None,
    out: Annotated[Path | None, typer.Option(help="Zarr store (default: data/datasets/<task>.zarr).")] = None,
    allow_incomplete: Annotated[bool, typer.Option(
        "--allow-incomplete", help="Build from a demos folder whose generate-demos run did not finish.")] = False,
    p: Params | None = None,
    track: bool = True,
) -> None:
    """Write the task's Zarr store: states, actions, RGB-D, precomputed DCT channels."""
    from korol.data.store import build_store, open_store
    from korol.errors import KorolError
    from korol.experts.generate import unfinished_demos
    from korol.tasks import get_task
    from korol.tracking import make_tracker

    cfg = p.build_dataset
    get_task(task)
    demos = demos or paths.demos(task)
    out = out or paths.dataset(task)
    unfinished = unfinished_demos(demos) if demos.is_dir() else None
    if unfinished and not allow_incomplete:
        raise KorolError(f"{demos}: {unfinished}; rerun korol-stage generate-demos --task {task} to finish it, "
                         "or pass --allow-incomplete to build from what is there")
    if unfinished:
        typer.echo(f"warning: {demos}: {unfinished}; building from it (--allow-incomplete)", err=True)
    with make_tracker(task, "build-dataset", enabled=track, stage="build-dataset") as tracker:
        tracker.log_params({"build_dataset": cfg.model_dump(), "base.seed": p.base.seed, "task": task})
        report = build_store(task, demos, out, depth_clip=cfg.depth_clip, chunk_frames=cfg.chunk_frames,
                             val_fraction=cfg.val_fraction, seed=p.base.seed)
        store = open_store(out, task=task)
        tracker.log_metrics({"episodes": report.episodes, "frames": report.frames,
                             "store_mb": report.bytes / 1e6, "build_frames_per_s": report.frames / report.seconds,
                             "compression_ratio": report.raw_bytes / report.bytes})
    typer.echo(
        f"{task}: {out} holds {report.episodes} episodes, {report.frames} frames "
        f"({len(store.train_episodes)} train / {len(store.val_episodes)} val episodes); "
        f"{report.bytes / 1e6:.1f} MB ({report.bytes / report.frames / 1024:.1f} KiB/frame, "
        f"{report.raw_bytes / report.bytes:.1f}x compressed), {report.frames / report.seconds:.0f} frames/s"
    )
