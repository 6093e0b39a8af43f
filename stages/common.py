"""What every stage command shares: the params options, error handling, default paths."""

from __future__ import annotations

import functools
import inspect
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer

from korol.config import Params, load_params
from korol.errors import KorolError, os_error_message
from stages import paths

F = TypeVar("F", bound=Callable[..., Any])

EXIT_BAD_INPUT = 2

TaskOpt = Annotated[str, typer.Option("--task", help="Task name, e.g. door or insertion.")]
ParamsOpt = Annotated[
    Path, typer.Option("--params", help="Params file (YAML).", dir_okay=False)
]
SetOpt = Annotated[
    list[str] | None,
    typer.Option("--set", help="Override one param, section.key=value (repeatable)."),
]
TrackOpt = Annotated[
    bool, typer.Option("--track/--no-track", help="Log the run to MLflow ($KOROL_TRACKING=off too; =spool: to mlruns/.spool for korol-stage flush-runs).")
]
MethodOpt = Annotated[str, typer.Option("--method", help="Method name, e.g. korol or kodex.")]
BackendOpt = Annotated[str | None, typer.Option(
    help="Where the workers run: local (processes) or ray ($RAY_ADDRESS, else a local cluster); "
    "default $KOROL_FANOUT, else local. The results are the same.")]
# a trained variant's checkpoint and the task's controller, as evaluate, evaluate-disturbed and view take them
ModelOpt = Annotated[Path | None, typer.Option(help="Checkpoint (default: models/<task>/<method>.pt).")]
ControllerOpt = Annotated[Path | None, typer.Option(help="Controller (default: models/<task>/controller.pt).")]



def train_outputs(task: str, method: str, out: Path | None, metrics: Path | None,
                  plots: Path | None) -> tuple[Path, Path, Path]:
    """``train``'s checkpoint, metrics JSON and curves folder: the pipeline's paths, or with
    ``--out`` paths beside it (an ablation by hand never overwrites the pipeline's)."""
    if out is not None:
        return out, metrics or out.with_name(f"{out.stem}_train.json"), plots or out.with_name(f"{out.stem}_curves")
    return paths.model(task, method), metrics or paths.train_metrics(task, method), plots or paths.train_plots(task)


def fail(message: str, code: int = EXIT_BAD_INPUT) -> None:
    """Print ``error: message`` to stderr and exit with ``code`` (no traceback)."""
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code)


def read_params(params: Path, overrides: list[str] | None) -> Params:
    """Return validated params (errors surface as one line through ``handle_errors``)."""
    return load_params(params, overrides or ())


def stage(track: bool = False, raw: bool = False) -> Callable[[F], F]:
    """Make ``func`` a stage command with the options every stage shares, declared here once:
    ``--params`` and ``--set`` (read and validated into the ``p`` argument ``func`` takes; with
    ``raw``, handed over as ``params`` and ``set_``) and, with ``track``, ``--track/--no-track``
    (its ``track`` argument); a ``KorolError`` or a machine's ``OSError`` becomes one line
    (``handle_errors``)."""

    def decorate(func: F) -> F:
        own = inspect.signature(func, eval_str=True).parameters
        shared = {"p", "params", "set_", "track"}
        options = [prm for name, prm in own.items() if name not in shared]
        keyword = inspect.Parameter.KEYWORD_ONLY
        options += [inspect.Parameter("params", keyword, default=Path("params.yaml"), annotation=ParamsOpt),
                    inspect.Parameter("set_", keyword, default=None, annotation=SetOpt)]
        if track:
            options.append(inspect.Parameter("track", keyword, default=True, annotation=TrackOpt))

        @functools.wraps(func)
        def command(*args: Any, params: Path = Path("params.yaml"), set_: list[str] | None = None,
                    **kwargs: Any) -> Any:
            if raw:
                return func(*args, params=params, set_=set_, **kwargs)
            return func(*args, p=read_params(params, set_), **kwargs)

        command.__signature__ = inspect.Signature(  # type: ignore[attr-defined]
            sorted(options, key=lambda prm: prm.kind))  # what typer reads: the options, not p
        command.__annotations__ = {prm.name: prm.annotation for prm in options}
        return handle_errors(command)  # type: ignore[return-value]

    return decorate


def handle_errors(func: F) -> F:
    """Turn a ``KorolError`` raised by a stage, or an ``OSError`` of the machine (permissions, a
    full disk, a read-only filesystem), into a one-line message and exit code 2."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return func(*args, **kwargs)
        except KorolError as exc:
            fail(str(exc))
        except OSError as exc:
            fail(os_error_message(exc))
        except KeyboardInterrupt:
            typer.echo("interrupted", err=True)
            sys.exit(130)

    return wrapper  # type: ignore[return-value]


def encoder_variants(p: Params, task: str, models: Path, only: list[str] | None, multi: bool = False):
    """Return ``[(variant, agent, payload)]`` for the variants (``only``, else base.methods) whose
    checkpoint in ``models`` has a learned image encoder, as its agent declares
    (``Agent.feature_encoder``); a named variant without one is an error."""
    from korol.methods import agent_from_payload, read_model
    from korol.tasks import get_task

    spec = get_task(task)
    found = []
    for name in only or (p.base.multi_task if multi else p.base.methods):
        path = models / f"{name}.pt"
        if not path.is_file():
            raise KorolError(f"{path}: model checkpoint not found (run korol-stage train --task {task} --method {name})")
        payload = read_model(path, name, task)
        agent = agent_from_payload(payload, spec)
        if agent.feature_encoder() is not None:
            found.append((name, agent, payload))
        elif only and not multi:  # a multi-task stage names each variant: one without is skipped
            raise KorolError(f"{name}: its model has no learned image encoder (nothing to probe or draw)")
    return found


def evaluation_cases(p: Params, cases: int | None, workers: int | None) -> tuple[list[int], int]:
    """Return the case seeds and the worker count of an evaluation: ``--cases`` / ``--workers``
    over ``evaluate.cases`` / ``evaluate.workers``; below 1 is a one-line error."""
    for flag, value in (("--cases", cases), ("--workers", workers)):
        if value is not None and value < 1:
            raise KorolError(f"{flag} {value}: expected 1 or more")
    n = cases if cases is not None else p.evaluate.cases
    return list(range(p.evaluate.first_seed, p.evaluate.first_seed + n)), workers or p.evaluate.workers


def multi_task_variant(params: Params, name: str) -> tuple[Any, tuple[Any, ...]]:
    """Variant ``name`` of a multi-task method and the specs of the tasks it trains on; a variant whose
    settings name no tasks, or one of ``base.multi_task`` whose tasks differ from
    ``base.multi_tasks`` (dvc.yaml evaluates it on those), is a one-line error."""
    from korol.methods import resolve_variant
    from korol.tasks import get_task, list_tasks

    variant = resolve_variant(params, name, known_tasks=list_tasks())
    tasks = tuple(getattr(variant.settings, "tasks", None) or ())
    if not tasks:
        raise KorolError(f"{name}: not a multi-task variant (its settings name no tasks); "
                         f"train it with korol-stage train --task <task> --method {name}")
    if name in params.base.multi_task and tasks != tuple(params.base.multi_tasks):
        raise KorolError(f"methods.{name}.tasks {list(tasks)} differ from base.multi_tasks "
                         f"{list(params.base.multi_tasks)}: dvc.yaml evaluates the variants of base.multi_task "
                         "on base.multi_tasks; set both to the same list")
    return variant, tuple(get_task(task) for task in tasks)

