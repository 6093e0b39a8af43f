"""``korol-stage train``: KOROL (Algorithm 1) or a baseline such as KODex."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from stages.common import MethodOpt, ParamsOpt, SetOpt, TaskOpt, handle_errors, not_implemented, read_params


@handle_errors
def train(
    task: TaskOpt,
    method: MethodOpt = "korol",
    dataset: Annotated[Path | None, typer.Option(help="Zarr store (default: data/datasets/<task>.zarr).")] = None,
    out: Annotated[Path | None, typer.Option(help="Checkpoint (default: models/<task>/<method>.pt).")] = None,
    params: ParamsOpt = Path("params.yaml"),
    set_: SetOpt = None,
) -> None:
    """Train a method's model (KOROL: feature extractor and Koopman operator)."""
    read_params(params, set_)
    not_implemented("train", "KOROL training, Algorithm 1; KODex baseline")
