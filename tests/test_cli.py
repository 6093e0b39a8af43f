"""The korol-stage command: every command registered and documented, every command dvc.yaml
runs among them, the shared options on each, one-line errors."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import typer.main
import yaml
from typer.testing import CliRunner

from stages.cli import app
from stages.common import EXIT_BAD_INPUT

COMMANDS = sorted(typer.main.get_command(app).commands)
# the commands that read a task's data and write its outputs
STAGES = ["generate-demos", "build-dataset", "train-controller", "train", "evaluate", "export-cam"]
runner = CliRunner()


def test_help_lists_every_command_with_its_summary() -> None:
    result = runner.invoke(app, ["--help"])
    assert result.exit_code == 0
    assert len(COMMANDS) >= 16 and set(STAGES) <= set(COMMANDS)
    for command in COMMANDS:
        assert command in result.output, command
        summary = typer.main.get_command(app).commands[command].help
        assert summary and summary.strip(), f"{command} has no help text"


def test_every_command_dvc_runs_is_a_registered_command(repo: Path) -> None:
    used = set()
    for path in ("dvc.yaml", "pipelines/data/dvc.yaml", "pipelines/probe/dvc.yaml"):
        for stage in yaml.safe_load((repo / path).read_text())["stages"].values():
            used |= set(re.findall(r"korol-stage ([a-z-]+)", (stage.get("do") or stage)["cmd"]))
    assert used and used <= set(COMMANDS), used - set(COMMANDS)
    assert set(STAGES) <= used


@pytest.mark.parametrize("command", [c for c in COMMANDS if c != "flush-runs"])
def test_every_command_takes_params_and_set(command: str) -> None:
    result = runner.invoke(app, [command, "--help"])
    assert result.exit_code == 0
    assert "--params" in result.output and "--set" in result.output
    assert "--p " not in result.output  # the validated params a stage gets is no option


def test_the_shared_options_are_declared_once() -> None:
    """--params, --set and --track are declared in stages/common.py (``stage``) and nowhere else."""
    stages = Path(__file__).resolve().parents[1] / "stages"
    for path in stages.glob("*.py"):
        if path.name != "common.py":
            text = path.read_text()
            assert not any(name in text for name in ("ParamsOpt", "SetOpt", "TrackOpt", '"--params"')), path.name


@pytest.mark.parametrize("stage", STAGES)
def test_each_stage_takes_task_and_an_output(stage: str) -> None:
    result = runner.invoke(app, [stage, "--help"])
    assert result.exit_code == 0
    assert "--task" in result.output and "--out" in result.output


@pytest.mark.parametrize("command", ["train", "evaluate", "probe", "report", "view", "expert-runs"])
def test_a_typo_in_set_is_one_line_naming_the_key(command: str, repo: Path) -> None:
    args = [command, "--params", str(repo / "params.yaml"), "--set", "evaluate.casez=3"]
    if command != "report":
        args += ["--task", "door"]
    result = runner.invoke(app, args)
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert result.exit_code == EXIT_BAD_INPUT and len(lines) == 1, result.output
    assert lines[0].startswith("error: ") and "evaluate.casez" in lines[0], lines


def test_bad_params_give_a_one_line_error_and_exit_2(repo: Path, tmp_path: Path) -> None:
    result = runner.invoke(
        app, ["train", "--task", "door", "--params", str(repo / "params.yaml"), "--set", "methods.korol.epoks=3"]
    )
    assert result.exit_code == EXIT_BAD_INPUT
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and "methods.korol.epoks" in lines[0]
    result = runner.invoke(app, ["train", "--task", "door", "--params", str(tmp_path / "x.yaml")])
    assert result.exit_code == EXIT_BAD_INPUT and "params file not found" in result.output


def test_installed_console_script_runs() -> None:
    exe = shutil.which("korol-stage") or str(Path(__import__("sys").executable).parent / "korol-stage")
    out = subprocess.run([exe, "--help"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and "export-cam" in out.stdout


def test_every_stage_function_is_thin() -> None:
    """A stage reads its options and calls the library: no function in stages/ over 40 lines."""
    import ast

    stages = Path(__file__).resolve().parents[1] / "stages"
    long = [f"{path.name}:{node.name} ({node.end_lineno - node.lineno + 1} lines)"
            for path in sorted(stages.glob("*.py")) for node in ast.walk(ast.parse(path.read_text()))
            if isinstance(node, ast.FunctionDef) and node.end_lineno - node.lineno + 1 > 40]
    assert not long, long


def test_the_command_starts_without_the_heavy_libraries() -> None:
    """Every DVC stage is a fresh `korol-stage` process: loading the command must not import torch,
    MuJoCo, MLflow or zarr; each stage imports what it uses inside its body (docs/budgets.md)."""
    heavy = ("torch", "mujoco", "mlflow", "zarr", "robosuite", "gymnasium")
    code = f"import sys, stages.cli; print(' '.join(m for m in {heavy!r} if m in sys.modules))"
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert loaded == [], f"importing stages.cli loads {loaded}; import them inside the stage function"
