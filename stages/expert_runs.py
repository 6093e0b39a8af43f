"""``korol-stage expert-runs``: the task expert's own rollout of every evaluation case, once."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from stages.common import BackendOpt, ParamsOpt, SetOpt, TaskOpt, TrackOpt, handle_errors, read_params


@handle_errors
def expert_runs(
    task: TaskOpt,
    out: Annotated[Path | None, typer.Option(help="Runs file (default: data/expert_runs/<task>.npz).")] = None,
    cases: Annotated[int | None, typer.Option(help="Number of unseen cases (default: evaluate.cases).")] = None,
    workers: Annotated[int | None, typer.Option(help="Workers (default: evaluate.workers).")] = None,
    params: ParamsOpt = Path("params.yaml"),
    set_: SetOpt = None,
    track: TrackOpt = True,
    backend: BackendOpt = None,
) -> None:
    """Roll the expert out on the evaluation cases of every distribution; evaluate reads the runs
    (--expert-runs) for the plan error and the expert's own success instead of rolling it out."""
    from korol.atomic import check_writable
    from korol.errors import KorolError
    from korol.evaluation.expert_runs import roll_out_experts, write_expert_runs
    from korol.tasks import get_task
    from korol.tracking import make_tracker
    from korol.workers import resolve_backend

    backend = resolve_backend(backend)
    for flag, value in (("--cases", cases), ("--workers", workers)):
        if value is not None and value < 1:
            raise KorolError(f"{flag} {value}: expected 1 or more")
    p = read_params(params, set_)
    cfg = p.evaluate
    spec = get_task(task)
    out = out or Path("data/expert_runs") / f"{task}.npz"
    check_writable(npz_files=(out,))
    n_cases = cases if cases is not None else cfg.cases
    seeds = list(range(cfg.first_seed, cfg.first_seed + n_cases))
    horizon = cfg.horizon or spec.horizon
    expert_dir = p.generate_demos.expert_dir
    options = (("expert_dir", expert_dir),) if expert_dir else ()
    runs = {}
    with make_tracker(task, "expert-runs", enabled=track, stage="expert-runs") as tracker:
        tracker.log_params({"evaluate": {**cfg.model_dump(), "cases": n_cases}, "task": task})
        for distribution in cfg.distributions:
            drawn = distribution if spec.paper_cases_differ else "env"  # as evaluate draws them
            if drawn not in runs:
                runs[drawn] = (seeds, roll_out_experts(task, drawn, seeds, horizon, options,
                                                       workers=workers or cfg.workers, backend=backend))
        for distribution in cfg.distributions:  # a name evaluate asks for, drawn as another
            runs.setdefault(distribution, runs[distribution if spec.paper_cases_differ else "env"])
        write_expert_runs(out, task, horizon, options, runs)
        rates = {d: sum(r.success for r in cases) / len(cases) for d, (_, cases) in runs.items()}
        tracker.log_metrics({f"{d}.expert_success_rate": rate for d, rate in rates.items()})
    summary = ", ".join(f"{d} {sum(r.success for r in cases)}/{len(cases)}" for d, (_, cases) in sorted(runs.items()))
    typer.echo(f"{task}: the expert's runs of seeds {seeds[0]}..{seeds[-1]} -> {out} (its success: {summary})")
