"""The ``korol-stage`` command: one subcommand per pipeline stage, in data-flow order."""

from __future__ import annotations

import typer

from stages.build_dataset import build_dataset
from stages.evaluate import evaluate
from stages.evaluate_disturbed import evaluate_disturbed
from stages.expert_runs import expert_runs
from stages.export_cam import export_cam
from stages.export_demos import export_demos
from stages.flush_runs import flush_runs
from stages.generate_demos import generate_demos
from stages.import_demos import import_demos
from stages.method_code import method_code
from stages.probe import probe
from stages.profile import profile
from stages.report import report
from stages.train import train
from stages.train_controller import train_controller
from stages.train_multi import train_multi
from stages.view import view

app = typer.Typer(
    name="korol-stage",
    help="KOROL pipeline stages. Each reads params.yaml (--params) and names its inputs and outputs.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
for name, command in [
    ("generate-demos", generate_demos),
    ("import-demos", import_demos),
    ("export-demos", export_demos),
    ("build-dataset", build_dataset),
    ("train-controller", train_controller),
    ("method-code", method_code),
    ("train", train),
    ("train-multi", train_multi),
    ("expert-runs", expert_runs),
    ("evaluate", evaluate),
    ("evaluate-disturbed", evaluate_disturbed),
    ("probe", probe),
    ("export-cam", export_cam),
    ("report", report),
    ("flush-runs", flush_runs),
    ("profile", profile),
    ("view", view),
]:
    app.command(name)(command)


def main() -> None:
    """Entry point of the ``korol-stage`` console script."""
    app()
