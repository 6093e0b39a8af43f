"""``korol-stage train-controller``: the inverse-dynamics controller C(x_t, x_t+1) -> a_t."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from stages.common import ParamsOpt, SetOpt, TaskOpt, handle_errors, not_implemented, read_params


@handle_errors
def train_controller(
    task: TaskOpt,
    dataset: Annotated[Path | None, typer.Option(help="Zarr store (default: data/datasets/<task>.zarr).")] = None,
    out: Annotated[Path | None, typer.Option(help="Checkpoint (default: models/<task>/controller.pt).")] = None,
    params: ParamsOpt = Path("params.yaml"),
    set_: SetOpt = None,
) -> None:
    """Fit the inverse-dynamics MLP on consecutive robot states (ADROIT tasks)."""
    read_params(params, set_)
    not_implemented("train-controller", "inverse-dynamics controller, evaluate, KODex")
