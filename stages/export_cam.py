"""``korol-stage export-cam``: class activation maps of the learned object features."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from stages.common import ParamsOpt, SetOpt, TaskOpt, TrackOpt, handle_errors, read_params


@handle_errors
def export_cam(
    task: TaskOpt,
    model: Annotated[Path | None, typer.Option(help="KOROL checkpoint (default: models/<task>/korol.pt).")] = None,
    dataset: Annotated[Path | None, typer.Option(help="Zarr store (default: data/datasets/<task>.zarr).")] = None,
    out: Annotated[Path | None, typer.Option(help="Folder of PNG/GIF (default: plots/cam/<task>).")] = None,
    params: ParamsOpt = Path("params.yaml"),
    set_: SetOpt = None,
    track: TrackOpt = True,
) -> None:
    """Overlay CAMs of the object features on a validation episode's frames."""
    from korol.data.store import open_store
    from korol.tasks import get_task
    from korol.tracking import make_tracker
    from korol.training.korol import KorolMethod, resolve_device
    from korol.viz.cam import export_episode_cam

    p = read_params(params, set_)
    cfg = p.export_cam
    spec = get_task(task)
    model = model or Path("models") / task / "korol.pt"
    out = out or Path("plots/cam") / task
    planner = KorolMethod().load(model, spec)  # checks it is a KOROL model of this task
    encoder = planner.encoder.to(resolve_device(p.base.device))
    store = open_store(dataset or Path("data/datasets") / f"{task}.zarr", task=task)
    with make_tracker(task, "export-cam", enabled=track, stage="export-cam", method="korol") as tracker:
        tracker.log_params({"export_cam": cfg.model_dump(), "task": task, "method": "korol"})
        summary = export_episode_cam(store, encoder, planner.with_dct, cfg.episode, cfg.frames, out)
        tracker.log_metrics({"cam_scale": summary["scale"]})
        for name in ("strip.png", "episode.gif", "cam.json"):
            tracker.log_artifact(out / name, "cam")
    typer.echo(f"{task}: CAMs of validation episode {cfg.episode} (store episode {summary['episode']}, "
               f"seed {summary['seed']}, {summary['episode_frames']} frames, strip frames "
               f"{summary['strip_frames']}) -> {out}")
