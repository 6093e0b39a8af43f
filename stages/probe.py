"""``korol-stage probe``: a linear probe of each image variant's object feature for the
ground-truth object state."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from korol.config import Params
from stages import paths
from stages.common import TaskOpt, encoder_variants, stage


@stage(track=True)
def probe(
    task: TaskOpt,
    method: Annotated[list[str] | None, typer.Option(
        "--method", help="Variant to probe (repeatable; default: every base.methods variant with an image encoder).")] = None,
    models: Annotated[Path | None, typer.Option(help="Folder of the checkpoints (default: models/<task>).")] = None,
    dataset: Annotated[Path | None, typer.Option(help="Zarr store (default: data/datasets/<task>.zarr).")] = None,
    out: Annotated[Path | None, typer.Option(help="Metrics JSON (default: metrics/<task>/probe.json; --multi: probe_<method>.json, or probe_multi.json).")] = None,
    first_frames: Annotated[int, typer.Option(
        "--first-frames", help="Also probe the first frame's feature of this many evaluation cases (evaluate's "
        "case seeds) for the object state that defines each case, cross-validated over the cases (0: no).")] = 0,
    distribution: Annotated[str | None, typer.Option(
        help="The case distribution of --first-frames (default: the first of evaluate.distributions).")] = None,
    multi: Annotated[bool, typer.Option("--multi", help="Probe the multi-task variants' shared encoders (models/multi; --method, else base.multi_task); one without an image encoder gives an empty result.")] = False,
    p: Params | None = None,
    track: bool = True,
) -> None:
    """Ridge-regress the object state on each learned feature; R^2 on held-out episodes."""
    from korol.atomic import check_writable, write_json
    from korol.data.store import open_store
    from korol.errors import KorolError
    from korol.evaluation.probe import probe_variants
    from korol.tasks import get_task

    out = out or paths.METRICS / task / (f"probe_{'_'.join(method)}.json" if multi and method else
                                           "probe_multi.json" if multi else "probe.json")
    check_writable(json_files={out: "probe"})
    variants = encoder_variants(p, task, models or (paths.MODELS / "multi" if multi else paths.models(task)),
                                method, multi=multi)
    store = open_store(dataset or paths.dataset(task), task=task)
    distribution = distribution or p.evaluate.distributions[0]
    if first_frames < 0 or distribution not in ("env", "paper", "reference"):
        raise KorolError(f"--first-frames {first_frames} --distribution {distribution}: expected a number of "
                         "cases >= 0 (0: no first-frame probe) and env, paper or reference")
    results, lines = probe_variants(p, get_task(task), store, variants, first_frames, distribution, track)
    write_json(out, results, kind="probe")
    typer.echo(f"{task}: linear probe R^2 of the object state on {results['val_episodes']} held-out "
               f"episodes: {'; '.join(lines) or 'no variant with an image encoder'} -> {out}")
