"""``korol-stage probe``: a linear probe of each image variant's object feature for the
ground-truth object state."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from stages.common import ParamsOpt, SetOpt, TaskOpt, TrackOpt, encoder_variants, handle_errors, read_params


@handle_errors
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
    params: ParamsOpt = Path("params.yaml"),
    set_: SetOpt = None,
    track: TrackOpt = True,
) -> None:
    """Ridge-regress the object state on each learned feature; R^2 on held-out episodes."""
    import json

    import torch

    from korol.atomic import check_writable, write_json
    from korol.data.store import open_store
    from korol.errors import KorolError
    from korol.evaluation.probe import case_frames, encode_episodes, encode_frames, first_frame_probe, linear_probe
    from korol.methods import EncoderSettings
    from korol.models.encoder import ObjectEncoder
    from korol.tasks import get_task
    from korol.tracking import make_tracker
    from korol.models.build import build_encoder

    p = read_params(params, set_)
    spec = get_task(task)
    out = out or Path("metrics") / task / (f"probe_{'_'.join(method)}.json" if multi and method else
                                           "probe_multi.json" if multi else "probe.json")
    check_writable(json_files={out: "probe"})
    variants = encoder_variants(p, task, models or (Path("models/multi") if multi else Path("models") / task),
                                method, multi=multi)
    store = open_store(dataset or Path("data/datasets") / f"{task}.zarr", task=task)
    if first_frames < 0:
        raise KorolError(f"--first-frames {first_frames}: expected 0 (no first-frame probe) or a number of cases")
    distribution = distribution or p.evaluate.distributions[0]
    if distribution not in ("env", "paper", "reference"):
        raise KorolError(f"--distribution {distribution!r}: expected env, paper or reference")
    frames: dict[tuple[int, float], tuple] = {}  # (image size, depth clip) -> the cases' first frames
    results = {"task": task, "ridge": p.evaluate.probe_ridge, "train_episodes": len(store.train_episodes),
               "val_episodes": len(store.val_episodes), "variants": {}}
    lines = []
    # variants whose encoders start alike (the same settings and seed: korol and bc-image share
    # &encoder) share the untrained probe, computed once
    untrained_probes: dict[str, dict] = {}

    def probe_of(encoder: ObjectEncoder, with_dct: bool, layer: str = "feature") -> dict:
        train_x, train_y = encode_episodes(encoder, store, store.train_episodes, with_dct, layer=layer)
        val_x, val_y = encode_episodes(encoder, store, store.val_episodes, with_dct, layer=layer)
        return linear_probe(train_x, train_y, val_x, val_y, p.evaluate.probe_ridge,
                            names=spec.object_state_names).as_dict()

    def untrained_probe(encoder: ObjectEncoder, with_dct: bool) -> dict:
        """The initial encoder's feature probe [and keypoint probe]."""
        out = {"feature": probe_of(encoder, with_dct)}
        if encoder.keypoints is not None:
            out["keypoints"] = probe_of(encoder, with_dct, "keypoints")
        return out

    def first_frame_probe_of(encoder: ObjectEncoder, with_dct: bool, image) -> dict:
        key = (image.size, image.depth_clip)
        if key not in frames:
            seeds = list(range(p.evaluate.first_seed, p.evaluate.first_seed + first_frames))
            frames[key] = case_frames(spec, distribution, seeds, image.size, image.depth_clip)
        rgbd, goal, objects = frames[key]
        return first_frame_probe(encode_frames(encoder, rgbd, goal, with_dct), objects, p.evaluate.probe_ridge,
                                 names=spec.object_state_names).as_dict()

    if first_frames:
        results["first_frames"] = {"distribution": distribution, "cases": first_frames, "folds": 5,
                                   "first_seed": p.evaluate.first_seed, "variants": {}}
    for name, agent, payload in variants:
        trained, with_dct = agent.feature_encoder()
        res = {"method": payload["method"], "trained": probe_of(trained, with_dct)}
        if "multi_task" in payload:  # built for the union of the tasks: its sizes, its input scaling
            torch.manual_seed(int(payload["seed"]))  # the training run's own initial encoder
            untrained = ObjectEncoder(**payload["encoder_config"])
            untrained.set_normalisation(trained.input_mean.clone(), trained.input_std.clone())
            initial = untrained_probe(untrained, with_dct)
        else:
            key = json.dumps([payload["settings"]["encoder"], int(payload["seed"])], sort_keys=True)
            if key not in untrained_probes:
                torch.manual_seed(int(payload["seed"]))  # the training run's own initial encoder
                untrained = build_encoder(EncoderSettings(**payload["settings"]["encoder"]), store)
                untrained_probes[key] = untrained_probe(untrained, with_dct)
            initial = untrained_probes[key]
        res["untrained"] = initial["feature"]
        if trained.keypoints is not None:  # where the keypoints found the object, before the head
            res["keypoints"] = {"trained": probe_of(trained, with_dct, "keypoints"),
                                "untrained": initial["keypoints"]}
        results["variants"][name] = res
        if first_frames:
            torch.manual_seed(int(payload["seed"]))
            initial = (build_encoder(EncoderSettings(**payload["settings"]["encoder"]), store)
                       if "multi_task" not in payload else None)
            first = {"trained": first_frame_probe_of(trained, with_dct, agent.image)}
            if initial is not None:
                first["untrained"] = first_frame_probe_of(initial, with_dct, agent.image)
            results["first_frames"]["variants"][name] = first
            lines.append(f"{name} first frames of {first_frames} {distribution} cases "
                         f"{_fmt(first['trained']['mean_r2'])} (untrained "
                         f"{_fmt(first.get('untrained', {}).get('mean_r2'))})")
        with make_tracker(task, f"probe-{name}", enabled=track, stage="probe", method=name) as tracker:
            tracker.log_params({"probe_ridge": p.evaluate.probe_ridge, "task": task, "method": name})
            tracker.log_metrics({f"probe_r2_{k}": res[k]["mean_r2"] for k in ("trained", "untrained")
                                 if res[k]["mean_r2"] is not None})
        lines.append(f"{name} trained {_fmt(res['trained']['mean_r2'])}, untrained {_fmt(res['untrained']['mean_r2'])}"
                     + (f" (keypoints {_fmt(res['keypoints']['trained']['mean_r2'])}, untrained "
                        f"{_fmt(res['keypoints']['untrained']['mean_r2'])})" if "keypoints" in res else ""))
    write_json(out, results, kind="probe")
    typer.echo(f"{task}: linear probe R^2 of the object state on {results['val_episodes']} held-out "
               f"episodes: {'; '.join(lines) or 'no variant with an image encoder'} -> {out}")


def _fmt(v: float | None) -> str:
    return "-" if v is None else f"{v:.2f}"
