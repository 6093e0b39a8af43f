"""``korol-stage probe``: a linear probe of each image variant's object feature for the
ground-truth object state."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from korol.config import Params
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
    from korol.evaluation.probe import Prober
    from korol.tasks import get_task
    from korol.tracking import make_tracker

    out = out or Path("metrics") / task / (f"probe_{'_'.join(method)}.json" if multi and method else
                                           "probe_multi.json" if multi else "probe.json")
    check_writable(json_files={out: "probe"})
    variants = encoder_variants(p, task, models or (Path("models/multi") if multi else Path("models") / task),
                                method, multi=multi)
    store = open_store(dataset or Path("data/datasets") / f"{task}.zarr", task=task)
    distribution = distribution or p.evaluate.distributions[0]
    if first_frames < 0 or distribution not in ("env", "paper", "reference"):
        raise KorolError(f"--first-frames {first_frames} --distribution {distribution}: expected a number of "
                         "cases >= 0 (0: no first-frame probe) and env, paper or reference")
    seeds = range(p.evaluate.first_seed, p.evaluate.first_seed + first_frames)
    prober = Prober(get_task(task), store, p.evaluate.probe_ridge, seeds, distribution)
    results = {"task": task, "ridge": p.evaluate.probe_ridge, "train_episodes": len(store.train_episodes),
               "val_episodes": len(store.val_episodes), "variants": {}}
    if first_frames:
        results["first_frames"] = {"distribution": distribution, "cases": first_frames, "folds": 5,
                                   "first_seed": p.evaluate.first_seed, "variants": {}}
    lines = []
    for name, agent, payload in variants:
        trained, with_dct = agent.feature_encoder()
        res = results["variants"][name] = prober.variant(payload, trained, with_dct)
        if first_frames:
            first = results["first_frames"]["variants"][name] = prober.first_frames(payload, trained, with_dct,
                                                                                     agent.image)
            lines.append(f"{name} first frames of {first_frames} {distribution} cases {_fmt(first['trained'])} "
                         f"(untrained {_fmt(first.get('untrained'))})")
        with make_tracker(task, f"probe-{name}", enabled=track, stage="probe", method=name) as tracker:
            tracker.log_params({"probe_ridge": p.evaluate.probe_ridge, "task": task, "method": name})
            tracker.log_metrics({f"probe_r2_{k}": res[k]["mean_r2"] for k in ("trained", "untrained")
                                 if res[k]["mean_r2"] is not None})
        lines.append(f"{name} trained {_fmt(res['trained'])}, untrained {_fmt(res['untrained'])}" + (
            f" (keypoints {_fmt(res['keypoints']['trained'])}, untrained {_fmt(res['keypoints']['untrained'])})"
            if "keypoints" in res else ""))
    write_json(out, results, kind="probe")
    typer.echo(f"{task}: linear probe R^2 of the object state on {results['val_episodes']} held-out "
               f"episodes: {'; '.join(lines) or 'no variant with an image encoder'} -> {out}")


def _fmt(probe: dict | None) -> str:
    """A probe's mean R^2, two decimals ("-" without one)."""
    v = (probe or {}).get("mean_r2")
    return "-" if v is None else f"{v:.2f}"
