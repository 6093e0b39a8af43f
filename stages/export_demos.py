"""``korol-stage export-demos``: a store (or demo folder) written in another project's format."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from korol.config import Params
from stages import paths
from stages.common import TaskOpt, stage


@stage()
def export_demos(
    task: TaskOpt,
    format_: Annotated[str, typer.Option("--format", help="minari (a Minari dataset folder) or dapg (a DAPG/mjrl demo pickle).")] = "minari",
    src: Annotated[Path | None, typer.Option(help="Zarr store or episode folder (default: data/datasets/<task>.zarr).")] = None,
    out: Annotated[Path | None, typer.Option(help="Output (default: data/export/korol-<task>-v0, or data/export/<task>.pickle for dapg); never overwritten.")] = None,
    images: Annotated[bool, typer.Option("--images/--no-images", help="minari: add rgb and depth to the observations.")] = False,
    p: Params | None = None,
) -> None:
    """Export the task's demonstrations with their initial states, so other libraries can train
    on them and replay them (a store's initial states are recovered through reset(seed) under
    generate_demos.distribution)."""
    from korol.experts.interchange import export_demos as run

    cfg = p.generate_demos
    src = src or paths.dataset(task)
    out = out or Path("data/export") / (f"{task}.pickle" if format_ == "dapg" else f"korol-{task}-v0")
    report = run(task, src, out, format_, distribution=cfg.distribution, images=images)
    hint = (f"; load it with MINARI_DATASETS_PATH={out.parent} and minari.load_dataset('{out.name}')"
            if format_ == "minari" else "")
    typer.echo(f"{task}: {report.episodes} episodes, {report.steps} steps written to {out} ({format_}){hint}")
