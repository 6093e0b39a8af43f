"""``korol-stage export-cam``: class activation maps of each image variant's learned features."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from korol.config import Params
from stages.common import TaskOpt, encoder_variants, stage


@stage(track=True)
def export_cam(
    task: TaskOpt,
    method: Annotated[list[str] | None, typer.Option(
        "--method", help="Variant to draw (repeatable; default: every base.methods variant with an image encoder).")] = None,
    models: Annotated[Path | None, typer.Option(help="Folder of the checkpoints (default: models/<task>).")] = None,
    dataset: Annotated[Path | None, typer.Option(help="Zarr store (default: data/datasets/<task>.zarr).")] = None,
    demos: Annotated[Path | None, typer.Option(help="The store's demo folder, replayed to label each pixel with "
                                               "its scene part for cam.json's parts (default: data/demos/<task>).")] = None,
    out: Annotated[Path | None, typer.Option(help="Folder of <variant>/ PNG, GIF, JSON (default: plots/cam/<task>).")] = None,
    p: Params | None = None,
    track: bool = True,
) -> None:
    """Overlay CAMs of the object features on a validation episode's frames, per variant."""
    from korol.atomic import atomic_dir, check_writable
    from korol.data.store import open_store
    from korol.tracking import make_tracker
    from korol.models.build import resolve_device
    from korol.errors import KorolError
    from korol.viz.cam import export_episode_cam, is_cam_folder, validation_episode
    from korol.viz.parts import store_episode_labels

    cfg = p.export_cam
    out = out or Path("plots/cam") / task
    check_writable(folders=(out,))  # a folder that cannot be made or written: one line before the models load
    variants = encoder_variants(p, task, models or Path("models") / task, method)
    store = open_store(dataset or Path("data/datasets") / f"{task}.zarr", task=task)
    validation_episode(store, cfg.episode)  # a bad export_cam.episode: its one-line error before any work

    def is_cam_set(folder: Path) -> bool:
        return all(d.is_dir() and is_cam_folder(d) for d in folder.iterdir())

    with atomic_dir(out, is_cam_set, "CAM export folder") as tmp:
        labels = None  # the part map of the episode, or why there is none
        try:  # the scene part under each pixel: an extra of cam.json, so a demo that cannot be replayed only says why
            if variants:  # no replay when no variant has an image encoder to draw
                labels = store_episode_labels(store, cfg.episode, demos or Path("data/demos") / task)
        except KorolError as exc:
            labels = str(exc)
            typer.echo(f"{task}: no CAM shares of the scene's parts: {labels}")
        for name, agent, _ in variants:
            encoder, with_dct = agent.feature_encoder()
            encoder = encoder.to(resolve_device(p.base.device))
            summary = export_episode_cam(store, encoder, with_dct, cfg.episode, cfg.frames, tmp / name, labels=labels)
            typer.echo(f"{task}: {name} CAMs of validation episode {cfg.episode} (store episode "
                       f"{summary['episode']}, seed {summary['seed']}, strip frames {summary['strip_frames']})")
            with make_tracker(task, f"export-cam-{name}", enabled=track, stage="export-cam", method=name) as tracker:
                tracker.log_params({"export_cam": cfg.model_dump(), "task": task, "method": name})
                lifts = {f"cam_lift_{part}": v["lift"] for part, v in (summary["parts"] or {}).items()
                         if v["area_share"] > 0}
                tracker.log_metrics({"cam_scale": summary["scale"], **lifts})
                for f in ("strip.png", "episode.gif", "cam.json"):
                    tracker.log_artifact(tmp / name / f, f"cam/{name}")
    typer.echo(f"{task}: CAMs of {len(variants)} variants -> {out}")
