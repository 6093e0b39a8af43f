"""``korol-stage import-demos``: another project's demonstrations replayed into korol episodes."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from korol.config import Params
from stages.common import TaskOpt, stage


@stage()
def import_demos(
    task: TaskOpt,
    format_: Annotated[str, typer.Option("--format", help="Source format: dapg (DAPG/mjrl demo pickle) or minari (a Minari dataset folder).")],
    src: Annotated[Path, typer.Option(help="The demo pickle, or the Minari dataset's folder.")],
    out: Annotated[Path | None, typer.Option(help="Episode folder (default: data/demos/<task>-imported).")] = None,
    keep: Annotated[str, typer.Option(help="success: keep the episodes whose replay meets the task's success rule; all: keep every one.")] = "success",
    p: Params | None = None,
) -> None:
    """Replay each episode from its initial state through the task, rendering with the task's
    camera (generate_demos.image_size); report the drift from the recorded observations."""
    from korol.experts.interchange import import_demos as run
    from korol.tasks import get_task

    cfg = p.generate_demos
    spec = get_task(task)
    out = out or Path("data/demos") / f"{task}-imported"
    report = run(task, format_, src, out, image_size=cfg.image_size, keep=keep)
    lengths = sorted(report.lengths.values())
    for index, d in sorted(report.drift.items()):
        outcome = "kept" if index in report.kept else "dropped (replay fails the success rule)"
        detail = (f"drift {d['max_abs']:.2e} max / {d['mean_abs']:.2e} mean ({d['compared']})"
                  if d["compared"] != "none" else f"no drift measured ({d['note']})")
        typer.echo(f"  episode {index}: {report.lengths[index]} steps, {detail}, {outcome}")
    typer.echo(
        f"{task}: {len(report.kept)} of {len(report.lengths)} episodes imported into {out} "
        f"(kept by: {spec.success_rule if keep == 'success' else 'all'}; {lengths[0]}-{lengths[-1]} steps, "
        f"task horizon {spec.horizon}); largest drift {report.max_drift:.2e}. "
        f"Next: korol-stage build-dataset --task {task} --demos {out}"
    )
