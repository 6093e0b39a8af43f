"""``korol-stage view``: a recording of one evaluation or demo episode that rerun reads back,
with frames, depth, planned and executed states, object state, learned feature and CAM."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from korol.viz.viewer import read_recording
from stages.cli import app
from tests.conftest import DAPG_DIR, REPO

pytestmark = pytest.mark.sim
SMALL = ["--params", str(REPO / "params.yaml"), "--set", "generate_demos.image_size=16",
         "--set", "generate_demos.distribution=env"]
KOROL = ["--set", "methods.korol.epochs=1", "--set", "methods.korol.iterations_per_epoch=1",
         "--set", "methods.korol.refit_every=1", "--set", "methods.korol.batch_size=2",
         "--set", "methods.korol.horizon=10"]


def _invoke(args: list[str], code: int = 0) -> str:
    result = CliRunner().invoke(app, args)
    assert result.exit_code == code, result.output
    return result.output


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two door demos at 16 px, their store, a controller and a (barely) trained KOROL."""
    if DAPG_DIR is None:
        pytest.skip("DAPG policies not found: set KOROL_DAPG_DIR to ../shared/experts/dapg")
    work = tmp_path_factory.mktemp("view")
    _invoke(["generate-demos", "--task", "door", "--out", str(work / "demos"), *SMALL,
             "--set", "generate_demos.num_demos=2", "--set", "generate_demos.workers=1",
             "--set", f"generate_demos.expert_dir={DAPG_DIR}", "--no-track"])
    _invoke(["build-dataset", "--task", "door", "--demos", str(work / "demos"), "--out", str(work / "door.zarr"),
             *SMALL, "--no-track"])
    _invoke(["train-controller", "--task", "door", "--dataset", str(work / "door.zarr"),
             "--out", str(work / "controller.pt"), "--metrics", str(work / "controller.json"), *SMALL,
             "--set", "train_controller.epochs=2", "--set", "train_controller.patience=2", "--no-track"])
    _invoke(["train", "--task", "door", "--method", "korol", "--dataset", str(work / "door.zarr"),
             "--out", str(work / "korol.pt"), "--metrics", str(work / "korol.json"), "--plots", str(work / "plots"),
             *SMALL, *KOROL, "--no-track"])
    return work


def test_evaluation_recording_holds_every_stream(trained: Path) -> None:
    out = trained / "korol-case0.rrd"
    said = _invoke(["view", "--task", "door", "--method", "korol", "--model", str(trained / "korol.pt"),
                    "--controller", str(trained / "controller.pt"), "--out", str(out), *SMALL])
    assert "door korol case 100000" in said and "71 frames" in said
    rows = read_recording(out)
    for entity in ("/camera/rgb", "/camera/depth", "/camera/cam", "/robot_state/executed/ARTz",
                   "/object_state/hinge_vel", "/measure/hinge", "/feature/0"):
        assert rows[entity] == 71, entity  # the door's horizon of 70 steps, and the start
    assert rows["/robot_state/planned/ARTz"] == 71  # the open-loop plan, whole
    assert sum(e.startswith("/feature/") for e in rows) == 8  # the feature size
    assert sum(e.startswith("/robot_state/executed/") for e in rows) == 28

    short = trained / "korol-short.rrd"  # evaluate.horizon: the steps per case, for evaluate too
    said = _invoke(["view", "--task", "door", "--method", "korol", "--model", str(trained / "korol.pt"),
                    "--controller", str(trained / "controller.pt"), "--out", str(short), *SMALL,
                    "--set", "evaluate.horizon=20"])
    assert "21 frames" in said and read_recording(short)["/robot_state/planned/ARTz"] == 21


def test_demo_recording_with_and_without_features(trained: Path) -> None:
    plain = trained / "demo.rrd"
    _invoke(["view", "--task", "door", "--demos", str(trained / "door.zarr"), "--episode", "1",
             "--out", str(plain), *SMALL])
    rows = read_recording(plain)
    assert rows["/camera/rgb"] == 71 and "/camera/cam" not in rows and "/feature/0" not in rows

    drawn = trained / "demo-cam.rrd"
    _invoke(["view", "--task", "door", "--method", "korol", "--model", str(trained / "korol.pt"),
             "--demos", str(trained / "demos"), "--out", str(drawn), *SMALL])
    rows = read_recording(drawn)
    assert rows["/camera/cam"] == 71 and rows["/feature/7"] == 71 and rows["/measure/hinge"] == 71


def test_view_errors_are_one_line(trained: Path) -> None:
    said = _invoke(["view", "--task", "door", *SMALL], code=2)
    assert "pass --method" in said
    said = _invoke(["view", "--task", "door", "--demos", str(trained / "demos"), "--episode", "5", *SMALL], code=2)
    assert "--episode 5" in said and "0..1" in said
    said = _invoke(["view", "--task", "door", "--demos", str(trained / "demos"), "--out", str(trained / "x.gif"),
                    *SMALL], code=2)
    assert ".rrd" in said and not (trained / "x.gif").exists()
    said = _invoke(["view", "--task", "door", "--method", "korol", "--model", str(trained / "none.pt"), *SMALL], code=2)
    assert "model checkpoint not found" in said
    # a demo seed of the model is refused, as evaluate refuses it
    said = _invoke(["view", "--task", "door", "--method", "korol", "--model", str(trained / "korol.pt"),
                    "--controller", str(trained / "controller.pt"), "--case", "1", *SMALL,
                    "--set", "evaluate.first_seed=0", "--set", "generate_demos.first_seed=300"], code=2)
    assert "include 1 seeds of the demos" in said and "set evaluate.first_seed >=" in said


def test_a_disturbed_case_is_named_in_the_recording_and_seen_in_its_object_state(trained: Path) -> None:
    import numpy as np

    from korol.viz.viewer import evaluation_episode

    said = _invoke(["view", "--task", "door", "--method", "korol", "--model", str(trained / "korol.pt"),
                    "--controller", str(trained / "controller.pt"), "--out", str(trained / "moved.rrd"), *SMALL,
                    "--set", "evaluate.perturb=true"])
    assert "door frame position (x, z) moved by" in said
    episode = evaluation_episode("door", "korol", trained / "korol.pt", trained / "controller.pt", 100_000,
                                 distribution="env", controller_state="predicted", image_size=16, perturb=True)
    door_x = episode.object_state[:, 4]  # the frame's x: moved once, between two recorded states
    jumps = np.flatnonzero(np.abs(np.diff(door_x)) > 0.01)
    assert len(jumps) == 1 and 5 <= jumps[0] <= 15


def test_evaluate_disturbed_writes_every_row_disturbed_and_not(trained: Path) -> None:
    import json

    out = trained / "korol_disturbed.json"
    said = _invoke(["evaluate-disturbed", "--task", "door", "--method", "korol", "--model", str(trained / "korol.pt"),
                    "--controller", str(trained / "controller.pt"), "--dataset", str(trained / "door.zarr"),
                    "--out", str(out), "--videos", str(trained / "dv"), "--cases", "2", "--workers", "1", *SMALL,
                    "--set", f"generate_demos.expert_dir={DAPG_DIR}", "--set", "evaluate.videos=0", "--no-track"])
    assert "korol event disturbed" in said
    data = json.loads(out.read_text())
    assert set(data["rows"]) == {"open", "every_k", "event"} and data["trigger"]["calibration"] == "executions"
    for row in data["rows"].values():
        assert set(row) == {"disturbed", "undisturbed"} and row["disturbed"]["cases"] == 2
    assert data["rows"]["open"]["disturbed"]["replans_mean"] == 0 and data["rows"]["every_k"]["disturbed"]["replans_mean"] == 6
    moved = data["per_case"]["open"]["disturbed"]
    assert [c["disturbance"] for c in moved] == [c["disturbance"] for c in data["per_case"]["event"]["disturbed"]]
    assert all(c["disturbance"] is None for c in data["per_case"]["open"]["undisturbed"])
    assert set(data["expert"]) == {"disturbed", "undisturbed"}
    _invoke(["evaluate-disturbed", "--task", "door", "--method", "mean-plan", "--model", str(trained / "korol.pt"),
             "--controller", str(trained / "controller.pt"), "--dataset", str(trained / "door.zarr"),
             "--out", str(trained / "x.json"), "--cases", "1", *SMALL, "--no-track"], code=2)
