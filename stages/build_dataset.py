"""``korol-stage build-dataset``: episode files to one Zarr store with DCT channels."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from stages.common import ParamsOpt, SetOpt, TaskOpt, handle_errors, not_implemented, read_params


@handle_errors
def build_dataset(
    task: TaskOpt,
    demos: Annotated[Path | None, typer.Option(help="Episode folder (default: data/demos/<task>).")] = None,
    out: Annotated[Path | None, typer.Option(help="Zarr store (default: data/datasets/<task>.zarr).")] = None,
    params: ParamsOpt = Path("params.yaml"),
    set_: SetOpt = None,
) -> None:
    """Write the task's Zarr store: states, actions, RGB-D, precomputed DCT channels."""
    read_params(params, set_)
    not_implemented("build-dataset", "Zarr dataset build and window sampler")
