"""``korol-stage probe``: a linear probe of KOROL's object feature for the ground-truth object state."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from stages.common import ParamsOpt, SetOpt, TaskOpt, TrackOpt, handle_errors, read_params


@handle_errors
def probe(
    task: TaskOpt,
    model: Annotated[Path | None, typer.Option(help="KOROL checkpoint (default: models/<task>/korol.pt).")] = None,
    dataset: Annotated[Path | None, typer.Option(help="Zarr store (default: data/datasets/<task>.zarr).")] = None,
    out: Annotated[Path | None, typer.Option(help="Metrics JSON (default: metrics/<task>/korol_probe.json).")] = None,
    params: ParamsOpt = Path("params.yaml"),
    set_: SetOpt = None,
    track: TrackOpt = True,
) -> None:
    """Ridge-regress the object state on the learned feature; R^2 on held-out episodes."""
    import torch

    from korol.atomic import check_writable, write_json
    from korol.data.store import open_store
    from korol.evaluation.probe import encode_episodes, linear_probe
    from korol.tasks import get_task
    from korol.tracking import make_tracker
    from korol.training.korol import KorolMethod, build_encoder

    p = read_params(params, set_)
    spec = get_task(task)
    model = model or Path("models") / task / "korol.pt"
    out = out or Path("metrics") / task / "korol_probe.json"
    check_writable(json_files=(out,))
    planner = KorolMethod().load(model, spec)  # checks it is a KOROL model of this task
    store = open_store(dataset or Path("data/datasets") / f"{task}.zarr", task=task)
    torch.manual_seed(p.base.seed)  # the training run's own initial encoder (KorolTrainer)
    untrained = build_encoder(p.train, store)
    results = {"task": task, "method": "korol", "ridge": p.evaluate.probe_ridge,
               "train_episodes": len(store.train_episodes), "val_episodes": len(store.val_episodes)}
    for name, encoder in (("trained", planner.encoder), ("untrained", untrained)):
        train_x, train_y = encode_episodes(encoder, store, store.train_episodes, planner.with_dct)
        val_x, val_y = encode_episodes(encoder, store, store.val_episodes, planner.with_dct)
        res = linear_probe(train_x, train_y, val_x, val_y, p.evaluate.probe_ridge,
                           names=spec.object_state_names)
        results[name] = res.as_dict()
    with make_tracker(task, "probe-korol", enabled=track, stage="probe", method="korol") as tracker:
        tracker.log_params({"probe_ridge": p.evaluate.probe_ridge, "task": task, "method": "korol"})
        tracker.log_metrics({f"probe_r2_{k}": results[k]["mean_r2"] for k in ("trained", "untrained")
                             if results[k]["mean_r2"] is not None})
        write_json(out, results)
        tracker.log_artifact(out)

    def fmt(v: float | None) -> str:
        return "-" if v is None else f"{v:.2f}"

    typer.echo(f"{task}: linear probe R^2 of the object state on {results['val_episodes']} held-out "
               f"episodes: trained encoder {fmt(results['trained']['mean_r2'])}, untrained "
               f"{fmt(results['untrained']['mean_r2'])} -> {out}")
