"""``korol-stage export-cam``: class activation maps of each image variant's learned features."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from korol.config import Params
from stages import paths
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
    from korol.models.build import resolve_device
    from korol.viz.cam import export_variant_cams, is_cam_folder, validation_episode

    cfg = p.export_cam
    out = out or paths.cams(task)
    check_writable(folders=(out,))  # a folder that cannot be made or written: one line before the models load
    variants = encoder_variants(p, task, models or paths.models(task), method)
    store = open_store(dataset or paths.dataset(task), task=task)
    validation_episode(store, cfg.episode)  # a bad export_cam.episode: its one-line error before any work

    def is_cam_set(folder: Path) -> bool:
        return all(d.is_dir() and is_cam_folder(d) for d in folder.iterdir())

    with atomic_dir(out, is_cam_set, "CAM export folder") as tmp:
        export_variant_cams(task, store, variants, cfg, tmp, demos or paths.demos(task),
                            resolve_device(p.base.device), track)
    typer.echo(f"{task}: CAMs of {len(variants)} variants -> {out}")
