"""``korol-stage train``: a method variant (KOROL, KODex, BC, ...) on a task's store."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer

from korol.config import Params
from stages import paths
from stages.common import MethodOpt, TaskOpt, stage, train_outputs


@stage(track=True)
def train(
    task: TaskOpt,
    method: MethodOpt = "korol",
    dataset: Annotated[Path | None, typer.Option(help="Zarr store (default: data/datasets/<task>.zarr).")] = None,
    out: Annotated[Path | None, typer.Option(help="Checkpoint (default: models/<task>/<method>.pt).")] = None,
    metrics: Annotated[Path | None, typer.Option(help="Metrics JSON (default: metrics/<task>/<method>_train.json; with --out: <out>_train.json beside it).")] = None,
    plots: Annotated[Path | None, typer.Option(help="Folder for loss curves (default: plots/train/<task>; with --out: <out>_curves beside it).")] = None,
    keep_resume: Annotated[bool, typer.Option(help="Keep the resume checkpoint <out>.ckpt/latest.pt after a finished run.")] = False,
    snapshot: Annotated[list[int] | None, typer.Option(help="Also save the model after this epoch as <out stem>.epoch-<N>.pt "
                                                         "(KOROL; repeatable, e.g. the reference's 50, 100, 150, 200).")] = None,
    p: Params | None = None,
    track: bool = True,
) -> None:
    """Train a method variant's model (KOROL: feature extractor and Koopman operator)."""
    from korol.atomic import check_writable, output_lock, write_json
    from korol.data.store import open_store
    from korol.methods import make_run, resolve_variant
    from korol.provenance import stamp
    from korol.methods.korol.train import snapshot_paths
    from korol.tasks import get_task, list_tasks
    from korol.tracking import make_tracker

    started = time.perf_counter()
    get_task(task)
    variant = resolve_variant(p, method, task, known_tasks=list_tasks())  # checked before any work
    out, metrics, plots = train_outputs(task, method, out, metrics, plots)
    snapshots = snapshot_paths(out, snapshot or (), variant.method.name, getattr(variant.settings, "epochs", 0))
    check_writable(checkpoints=(out, *snapshots.values()), json_files={metrics: "train"}, folders=(plots,),
                   csv_files=(plots / f"{method}.csv",))
    with output_lock(out):  # a second train of the same --out is refused, not raced
        store = open_store(dataset or paths.dataset(task), task=task)
        with make_tracker(task, f"train-{method}", enabled=track, stage="train", method=method) as tracker:
            tracker.log_params({"settings": variant.settings.model_dump(mode="json"), "base.seed": p.base.seed, "task": task, "variant": method, "method": variant.method.name})
            _, run = make_run(p, method, out, tracker, curves=plots / f"{method}.csv", task=task, keep_resume=keep_resume)
            run.snapshots = snapshots
            summary = variant.method.fit(store, run)
            tracker.log_metrics(summary)
        write_json(metrics, {"task": task, "method": method, "runs": variant.method.name, **summary,
                             "provenance": stamp(started)}, kind="train")
    typer.echo(f"{task}: {method} ({variant.method.name}) model {out} ({', '.join(f'{k} {v:.4g}' for k, v in summary.items())})")
