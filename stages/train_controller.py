"""``korol-stage train-controller``: the inverse-dynamics controller C(x_t, x_t+1) -> a_t."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from korol.config import Params
from stages import paths
from stages.common import TaskOpt, stage


@stage(track=True)
def train_controller(
    task: TaskOpt,
    dataset: Annotated[Path | None, typer.Option(help="Zarr store (default: data/datasets/<task>.zarr).")] = None,
    out: Annotated[Path | None, typer.Option(help="Checkpoint (default: models/<task>/controller.pt).")] = None,
    metrics: Annotated[Path | None, typer.Option(
        help="Metrics JSON (default: metrics/<task>/controller.json; with --out: <out>.json beside it); "
             "the loss curve goes beside it as <metrics>_loss.csv.")] = None,
    p: Params | None = None,
    track: bool = True,
) -> None:
    """Fit the inverse-dynamics MLP on consecutive robot states (ADROIT tasks)."""
    from korol.atomic import check_writable, write_csv, write_json, write_text
    from korol.checkpoint import provenance
    from korol.data.store import open_store
    from korol.models.controller import save_controller
    from korol.tasks import get_task
    from korol.tracking import make_tracker
    from korol.training.controller import train_task_controller

    spec = get_task(task)
    metrics = metrics or (out.with_name(f"{out.stem}.json") if out else paths.controller_metrics(task))
    out = out or paths.controller(task)
    loss_csv = metrics.with_name(f"{metrics.stem}_loss.csv")
    check_writable(checkpoints=(out,), json_files={metrics: "train-controller"}, csv_files=(loss_csv,))
    if spec.actuation == "pose_tracking":
        save_controller(out, None, task)
        write_json(metrics, {"task": task, "kind": "pose_tracking"}, kind="train-controller")
        write_text(loss_csv, "epoch,train_loss,val_loss\n")  # no curve: nothing is trained
        return typer.echo(f"{task}: pose tracking executes plans directly; no controller to train ({out})")
    store = open_store(dataset or paths.dataset(task), task=task)
    with make_tracker(task, "train-controller", enabled=track, stage="train-controller") as tracker:
        tracker.log_params({"train_controller": p.train_controller.model_dump(), "base.seed": p.base.seed, "task": task})
        fit, summary = train_task_controller(spec, store, p.train_controller, p.base.seed, tracker)
    save_controller(out, fit.model, task, best_epoch=fit.best_epoch, best_val_loss=fit.best_val_loss, **provenance(store))
    write_json(metrics, summary, kind="train-controller")
    write_csv(loss_csv, fit.history, ["epoch", "train_loss", "val_loss"])
    typer.echo(f"{task}: controller {out} (best epoch {fit.best_epoch} of {len(fit.history)}, val MSE "
               f"{fit.best_val_loss:.4f}); replay success on {len(store.val_episodes)} validation demos: predicted "
               f"{summary['replay_success_predicted']:.0%}, measured {summary['replay_success_measured']:.0%}")
