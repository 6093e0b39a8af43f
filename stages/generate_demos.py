"""``korol-stage generate-demos``: expert rollouts rendered to episode files."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from stages.common import ParamsOpt, SetOpt, TaskOpt, handle_errors, not_implemented, read_params


@handle_errors
def generate_demos(
    task: TaskOpt,
    out: Annotated[Path | None, typer.Option(help="Episode folder (default: data/demos/<task>).")] = None,
    params: ParamsOpt = Path("params.yaml"),
    set_: SetOpt = None,
) -> None:
    """Roll out the task's expert, render RGB-D, keep successful episodes."""
    read_params(params, set_)
    not_implemented("generate-demos", "ADROIT tasks and DAPG experts; Kinova tasks")
