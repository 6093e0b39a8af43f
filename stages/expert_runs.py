"""``korol-stage expert-runs``: the task expert's own rollout of every evaluation case, once."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from korol.config import Params
from stages import paths
from stages.common import BackendOpt, TaskOpt, evaluation_cases, stage


@stage(track=True)
def expert_runs(
    task: TaskOpt,
    out: Annotated[Path | None, typer.Option(help="Runs file (default: data/expert_runs/<task>.npz).")] = None,
    cases: Annotated[int | None, typer.Option(help="Number of unseen cases (default: evaluate.cases).")] = None,
    workers: Annotated[int | None, typer.Option(help="Workers (default: evaluate.workers).")] = None,
    backend: BackendOpt = None,
    p: Params | None = None,
    track: bool = True,
) -> None:
    """Roll the expert out on the evaluation cases of every distribution; evaluate reads the runs
    (--expert-runs) for the plan error and the expert's own success instead of rolling it out."""
    from korol.atomic import check_writable
    from korol.evaluation.expert_runs import roll_out_experts, write_expert_runs
    from korol.evaluation.variant import expert_options
    from korol.tasks import get_task
    from korol.tracking import make_tracker
    from korol.workers import resolve_backend

    backend = resolve_backend(backend)
    seeds, workers = evaluation_cases(p, cases, workers)
    spec = get_task(task)
    out = out or paths.expert_runs(task)
    check_writable(npz_files=(out,))
    horizon = p.evaluate.horizon or spec.horizon
    options = expert_options(p)
    runs = {}
    with make_tracker(task, "expert-runs", enabled=track, stage="expert-runs") as tracker:
        tracker.log_params({"evaluate": {**p.evaluate.model_dump(), "cases": len(seeds)}, "task": task})
        for distribution in p.evaluate.distributions:
            drawn = spec.drawn(distribution)  # as evaluate draws them
            if drawn not in runs:
                runs[drawn] = (seeds, roll_out_experts(task, drawn, seeds, horizon, options,
                                                       workers=workers, backend=backend))
        for distribution in p.evaluate.distributions:  # a name evaluate asks for, drawn as another
            runs.setdefault(distribution, runs[spec.drawn(distribution)])
        write_expert_runs(out, task, horizon, options, runs)
        wins = {d: sum(r.success for r in cases) for d, (_, cases) in runs.items()}
        tracker.log_metrics({f"{d}.expert_success_rate": k / len(seeds) for d, k in wins.items()})
    summary = ", ".join(f"{d} {k}/{len(seeds)}" for d, k in sorted(wins.items()))
    typer.echo(f"{task}: the expert's runs of seeds {seeds[0]}..{seeds[-1]} -> {out} (its success: {summary})")
