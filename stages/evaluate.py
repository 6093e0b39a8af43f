"""``korol-stage evaluate``: a method on unseen cases in simulation."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from stages.common import MethodOpt, ParamsOpt, SetOpt, TaskOpt, handle_errors, not_implemented, read_params


@handle_errors
def evaluate(
    task: TaskOpt,
    method: MethodOpt = "korol",
    model: Annotated[Path | None, typer.Option(help="Checkpoint (default: models/<task>/<method>.pt).")] = None,
    controller: Annotated[Path | None, typer.Option(help="Controller (default: models/<task>/controller.pt).")] = None,
    out: Annotated[Path | None, typer.Option(help="Metrics JSON (default: metrics/<task>/<method>.json).")] = None,
    params: ParamsOpt = Path("params.yaml"),
    set_: SetOpt = None,
) -> None:
    """Run the method on unseen seeds; success rate with a 95% interval."""
    read_params(params, set_)
    not_implemented("evaluate", "inverse-dynamics controller, evaluate, KODex")
