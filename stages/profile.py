"""``korol-stage profile``: a profile of profiles/ as DVC experiments, one per training seed."""

from __future__ import annotations

import shlex
import subprocess
from pathlib import Path
from typing import Annotated

import typer

from stages.common import stage


@stage(raw=True)
def profile(
    path: Annotated[Path, typer.Argument(help="Profile file, e.g. profiles/paper-10.yaml.")],
    run: Annotated[bool, typer.Option("--run", help="Run the commands (default: print them).")] = False,
    queue: Annotated[bool, typer.Option(help="Queue the experiments (dvc queue start runs them, each in "
                                              "its own copy) instead of running them in the workspace.")] = True,
    seed: Annotated[list[int] | None, typer.Option(help="Only this seed of the profile's (repeatable).")] = None,
    params: Path = Path("params.yaml"),
    set_: list[str] | None = None,
) -> None:
    """Check a profile against params.yaml and print (or --run) its `dvc exp run` command per
    seed; --set adds overrides after the profile's (e.g. --set base.tasks=[door] for a first try)."""
    from korol.errors import KorolError
    from korol.profiles import load_profile

    prof = load_profile(path, params, extra=set_ or (), seeds=seed)
    commands = prof.commands(queue=queue)
    if not run:
        typer.echo(f"# {prof.name}: {prof.description}")
        for command in commands:
            typer.echo(shlex.join(command))
        if queue:
            typer.echo("dvc queue start --jobs 1   # then: dvc queue status; dvc exp show")
        return
    for command in commands:
        typer.echo(f"$ {shlex.join(command)}")
        if subprocess.run(command).returncode != 0:
            raise KorolError(f"{prof.name}: `{shlex.join(command[:6])} ...` failed; see DVC's message above")
    typer.echo(f"{len(commands)} experiments {'queued (start them with dvc queue start)' if queue else 'run'}: "
               + ", ".join(name for _, _, name, _ in prof.runs()))
