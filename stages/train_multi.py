"""``korol-stage train-multi``: one model on the stores of several tasks (K_multi)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from korol.config import Params
from stages import paths
from stages.common import MethodOpt, multi_task_variant, stage


@stage(track=True)
def train_multi(
    method: MethodOpt = "korol-multi",
    datasets: Annotated[Path, typer.Option(help="Folder of the Zarr stores (<task>.zarr for each task the variant names).")] = paths.DATA / "datasets",
    out: Annotated[Path | None, typer.Option(help="Checkpoint (default: models/multi/<method>.pt).")] = None,
    metrics: Annotated[Path | None, typer.Option(help="Metrics JSON (default: metrics/multi/<method>_train.json).")] = None,
    plots: Annotated[Path | None, typer.Option(help="Folder for loss curves (default: plots/train/multi).")] = None,
    keep_resume: Annotated[bool, typer.Option(help="Keep the resume checkpoint <out>.ckpt/latest.pt after a finished run.")] = False,
    p: Params | None = None,
    track: bool = True,
) -> None:
    """Train a multi-task variant (its settings' tasks) on the union of its tasks' stores."""
    from korol.atomic import check_writable, output_lock, write_json
    from korol.data.multi import open_multi
    from korol.methods import make_run
    from korol.tracking import make_tracker

    variant, specs = multi_task_variant(p, method)
    out = out or paths.multi_model(method)
    metrics = metrics or paths.multi_train_metrics(method)
    plots = plots or paths.multi_train_plots()
    check_writable(checkpoints=(out,), json_files={metrics: "train-multi"}, folders=(plots,),
                   csv_files=(plots / f"{method}.csv",))
    encoder = getattr(variant.settings, "encoder", None)  # the frames an image method reads
    with output_lock(out):  # a second train-multi of the same --out is refused, not raced
        store, label = open_multi(datasets, specs, encoder and encoder.channels), "+".join(s.name for s in specs)
        with make_tracker("multi", f"train-{method}", enabled=track, stage="train", method=method) as tracker:
            tracker.log_params({"settings": variant.settings.model_dump(mode="json"), "base.seed": p.base.seed,
                                "tasks": label, "variant": method, "method": variant.method.name})
            _, run = make_run(p, method, out, tracker, curves=plots / f"{method}.csv", keep_resume=keep_resume)
            summary = variant.method.fit(store, run)
            tracker.log_metrics(summary)
        write_json(metrics, {"task": label, "method": method, "runs": variant.method.name,
                             "episodes": store.n_episodes, "frames": store.n_frames, **summary}, kind="train-multi")
    shown = ", ".join(f"{k} {v:.4g}" for k, v in summary.items())
    typer.echo(f"{label}: {method} ({variant.method.name}) model {out} on {store.n_episodes} episodes ({shown})")
