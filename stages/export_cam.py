"""``korol-stage export-cam``: class activation maps of the learned object features."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from stages.common import ParamsOpt, SetOpt, TaskOpt, handle_errors, not_implemented, read_params


@handle_errors
def export_cam(
    task: TaskOpt,
    model: Annotated[Path | None, typer.Option(help="KOROL checkpoint (default: models/<task>/korol.pt).")] = None,
    dataset: Annotated[Path | None, typer.Option(help="Zarr store (default: data/datasets/<task>.zarr).")] = None,
    out: Annotated[Path | None, typer.Option(help="Folder of PNG/GIF (default: plots/cam/<task>).")] = None,
    params: ParamsOpt = Path("params.yaml"),
    set_: SetOpt = None,
) -> None:
    """Overlay CAMs of the object features on an episode's frames."""
    read_params(params, set_)
    not_implemented("export-cam", "export-cam and the whole pipeline")
