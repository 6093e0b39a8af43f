"""``korol-stage view``: one demo or evaluation episode as a rerun recording."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from korol.config import Params
from stages import paths
from stages.common import ControllerOpt, ModelOpt, TaskOpt, stage


@stage()
def view(
    task: TaskOpt,
    method: Annotated[str | None, typer.Option(help="Variant: run one evaluation case of it (or, with --demos, draw its features and CAMs on the demo).")] = None,
    demos: Annotated[Path | None, typer.Option(help="Show a demo instead: an episode folder or a Zarr store.")] = None,
    episode: Annotated[int, typer.Option(help="With --demos: which episode (0 = the first).")] = 0,
    case: Annotated[int, typer.Option(help="Evaluation case k: seed evaluate.first_seed + k.")] = 0,
    distribution: Annotated[str | None, typer.Option(help="Case distribution (default: the first of evaluate.distributions).")] = None,
    closed_loop: Annotated[bool, typer.Option("--closed-loop", help="Re-plan every k steps as evaluate --closed-loop does (default: evaluate.replan_every, 0 = open loop).")] = False,
    model: ModelOpt = None,
    controller: ControllerOpt = None,
    out: Annotated[Path | None, typer.Option(help="Recording (default: plots/view/<task>/<method>-case<k>.rrd or demo-<episode>.rrd).")] = None,
    p: Params | None = None,
) -> None:
    """Write frames, depth, robot state (planned and executed), object state, learned feature
    and CAM of one episode on one timeline; open it with `rerun <file>.rrd`."""
    from korol.errors import KorolError
    from korol.evaluation.variant import run_settings
    from korol.methods import load_agent
    from korol.tasks import get_task
    from korol.viz.viewer import demo_episode, evaluation_case, write_recording

    spec = get_task(task)
    if method is None and demos is None:
        raise KorolError("pass --method (an evaluation case) or --demos (a demo episode), or both")
    model = model or (paths.model(task, method) if method else None)
    if model is not None and not model.is_file():
        raise KorolError(f"{model}: model checkpoint not found (run korol-stage train --task {task} --method {method})")
    if demos is not None:
        agent = load_agent(model, method, spec, run_settings(p, method, task, False)[2]) if method else None
        shown = demo_episode(task, demos, episode, agent)
        out = out or Path("plots/view") / task / f"demo-{episode}.rrd"
    else:
        shown = evaluation_case(p, task, method, model, controller or paths.controller(task), case,
                                distribution, closed_loop)
        out = out or Path("plots/view") / task / f"{method}-case{case}.rrd"
    path = write_recording(shown, out)
    outcome = "" if shown.success is None else (" succeeded" if shown.success else " failed")
    typer.echo(f"{shown.title}{outcome}: {len(shown.rgb)} frames -> {path} (open it with: rerun {path})")
