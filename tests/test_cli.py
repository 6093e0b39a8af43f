"""The korol-stage command: six stages, placeholders that say so, one-line errors."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest
from typer.testing import CliRunner

from stages.cli import app
from stages.common import EXIT_BAD_INPUT

STAGES = ["generate-demos", "build-dataset", "train-controller", "train", "evaluate", "export-cam"]
runner = CliRunner()


def test_help_lists_the_six_stages() -> None:
    result = runner.invoke(app, ["--help"])
    assert result.exit_code == 0
    for stage in STAGES:
        assert stage in result.output


@pytest.mark.parametrize("stage", STAGES)
def test_each_stage_takes_task_params_and_paths(stage: str) -> None:
    result = runner.invoke(app, [stage, "--help"])
    assert result.exit_code == 0
    assert "--task" in result.output and "--params" in result.output and "--set" in result.output
    assert "--out" in result.output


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
