"""``korol-stage train-controller``: the inverse-dynamics controller C(x_t, x_t+1) -> a_t."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from korol.config import Params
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
    import numpy as np

    from korol.atomic import check_writable, write_csv, write_json, write_text
    from korol.checkpoint import provenance
    from korol.data.store import open_store
    from korol.models.controller import save_controller
    from korol.tasks import get_task
    from korol.tracking import make_tracker
    from korol.training.controller import fit_controller, replay_success

    cfg = p.train_controller
    spec = get_task(task)
    if out is not None and metrics is None:  # derived outputs follow --out
        metrics = out.with_name(f"{out.stem}.json")
    out = out or Path("models") / task / "controller.pt"
    metrics = metrics or Path("metrics") / task / "controller.json"
    loss_csv = metrics.with_name(f"{metrics.stem}_loss.csv")
    check_writable(checkpoints=(out,), json_files={metrics: "train-controller"}, csv_files=(loss_csv,))
    if spec.actuation == "pose_tracking":
        save_controller(out, None, task)
        write_json(metrics, {"task": task, "kind": "pose_tracking"}, kind="train-controller")
        write_text(loss_csv, "epoch,train_loss,val_loss\n")  # no curve: nothing is trained
        typer.echo(f"{task}: pose tracking executes plans directly; no controller to train ({out})")
        return
    store = open_store(dataset or Path("data/datasets") / f"{task}.zarr", task=task)
    with make_tracker(task, "train-controller", enabled=track, stage="train-controller") as tracker:
        tracker.log_params({"train_controller": cfg.model_dump(), "base.seed": p.base.seed, "task": task})
        fit = fit_controller(store, epochs=cfg.epochs, batch_size=cfg.batch_size, lr=cfg.lr,
                             patience=cfg.patience, seed=p.base.seed)
        for row in fit.history:
            tracker.log_metrics({"train_loss": row["train_loss"], "val_loss": row["val_loss"]}, step=row["epoch"])
        with spec.make_env(image_size=16) as env:
            replay = {mode: replay_success(env, store, store.val_episodes, fit.model, mode)
                      for mode in ("predicted", "measured")}
        save_controller(out, fit.model, task, best_epoch=fit.best_epoch, best_val_loss=fit.best_val_loss,
                        **provenance(store))
        summary = {
            "task": task, "kind": "inverse_dynamics", "epochs_run": len(fit.history),
            "best_epoch": fit.best_epoch, "train_loss": fit.history[fit.best_epoch]["train_loss"],
            "val_loss": fit.best_val_loss,
            **{f"replay_success_{m}": float(np.mean(r)) for m, r in replay.items()},
            "replay_episodes": len(store.val_episodes),
        }
        tracker.log_metrics({k: v for k, v in summary.items() if isinstance(v, float)})
    write_json(metrics, summary, kind="train-controller")
    write_csv(loss_csv, fit.history, ["epoch", "train_loss", "val_loss"])
    typer.echo(
        f"{task}: controller {out} (best epoch {fit.best_epoch} of {len(fit.history)}, val MSE "
        f"{fit.best_val_loss:.4f}); replay success on {len(store.val_episodes)} validation demos: "
        f"predicted {summary['replay_success_predicted']:.0%}, measured {summary['replay_success_measured']:.0%}"
    )
