"""``korol-stage flush-runs``: log the runs that stages spooled ($KOROL_TRACKING=spool) to MLflow."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from stages.common import handle_errors


@handle_errors
def flush_runs(
    root: Annotated[Path, typer.Option(help="Folder whose mlruns/.spool holds the runs (the repo).")] = Path("."),
) -> None:
    """Log every spooled run to MLflow (``$MLFLOW_TRACKING_URI``, else <root>/mlflow.db) in one
    process, with its own start and end times, then remove it from the spool."""
    from korol.tracking import default_tracking_uri, flush_spool, spool_dir

    count = flush_spool(root)
    where = default_tracking_uri(root)
    typer.echo(f"{count} spooled run{'s' if count != 1 else ''} from {spool_dir(root)} -> {where}"
               if count else f"no spooled runs in {spool_dir(root)}")
