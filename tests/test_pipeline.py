"""End to end: the real ``dvc repro`` over every stage of dvc.yaml on a tiny profile, one ADROIT
and one Kinova task, in a temporary copy of the pipeline; then a second repro has nothing to do."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

TINY = {
    "base": {"tasks": ["door", "insertion"],
             "methods": ["kodex", "korol", "bc-gt", "bc-image", "mean-plan", "nearest-demo"],
             "closed_loop": ["kodex", "bc-image"],
             "multi_task": ["korol-multi", "kodex-multi"], "multi_tasks": ["door", "insertion"]},
    "generate_demos": {"num_demos": 2, "image_size": 16, "workers": 1},
    "build_dataset": {"chunk_frames": 64},
    "train_controller": {"epochs": 2, "patience": 2},
    "evaluate": {"cases": 2, "workers": 1, "videos": 1, "closed_loop_replan_every": 40,
                 "distributions": ["paper", "env"]},
    "export_cam": {"frames": 3},
}
TINY_METHODS = {
    "korol": {"epochs": 2, "iterations_per_epoch": 1, "refit_every": 1, "batch_size": 2, "horizon": 10},
    "bc-gt": {"epochs": 2, "validate_every": 1},
    "bc-image": {"epochs": 2, "validate_every": 1},
    # one model on the door's and insertion's stores: plumbing only (the paper's is the ADROIT four)
    "korol-multi": {"epochs": 1, "iterations_per_epoch": 1, "refit_every": 1, "batch_size": 2, "horizon": 10,
                    "tasks": ["door", "insertion"]},
    "kodex-multi": {"tasks": ["door", "insertion"]},
}


def _tiny_params(repo: Path) -> dict:
    params = yaml.safe_load((repo / "params.yaml").read_text())
    for section, values in TINY.items():
        params[section].update(values)
    for variant, values in TINY_METHODS.items():
        params["methods"][variant].update(values)
    return params


def _run(args: list[str], cwd: Path, env: dict[str, str], timeout: int = 900) -> str:
    out = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert out.returncode == 0, f"{' '.join(args)} failed:\n{out.stdout[-3000:]}\n{out.stderr[-3000:]}"
    return out.stdout + out.stderr


@pytest.mark.sim
@pytest.mark.e2e
def test_dvc_repro_runs_every_stage_then_does_nothing(repo: Path, tmp_path: Path, dapg_dir: Path) -> None:
    work = tmp_path / "pipeline"
    for folder in ("korol", "stages"):
        shutil.copytree(repo / folder, work / folder, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(repo / "dvc.yaml", work / "dvc.yaml")
    shutil.copytree(repo / "pipelines", work / "pipelines", ignore=shutil.ignore_patterns("dvc.lock"))
    (work / "params.yaml").write_text(yaml.safe_dump(_tiny_params(repo), sort_keys=False))
    bin_dir = Path(sys.executable).parent
    env = {**os.environ, "PATH": f"{bin_dir}{os.pathsep}{os.environ['PATH']}", "MUJOCO_GL": "egl",
           "KOROL_DAPG_DIR": str(dapg_dir), "KOROL_TRACKING": "spool"}  # as make repro runs it
    env.pop("MLFLOW_TRACKING_URI", None)  # each stage logs to the copy's own mlflow.db
    dvc = str(bin_dir / "dvc")
    _run([dvc, "init", "--no-scm", "-q"], work, env)

    log = _run([dvc, "repro"], work, env)
    stages = _run([dvc, "stage", "list", "--all", "--name-only"], work, env).split()
    # demos, store, controller, the expert's runs; train and evaluate per variant; closed loop; probe, CAM
    per_task = 4 + 2 * len(TINY["base"]["methods"]) + len(TINY["base"]["closed_loop"]) + 2
    # train once; evaluate and probe per task
    multi = len(TINY["base"]["multi_task"]) * (1 + 2 * len(TINY["base"]["multi_tasks"]))
    expected = len(TINY["base"]["tasks"]) * per_task + multi + 2  # method_code (every variant), report
    assert len(stages) == expected and all(f"Running stage '{s}'" in log for s in stages), log[-2000:]

    for task in TINY["base"]["tasks"]:
        for method in [*TINY["base"]["methods"], *TINY["base"]["multi_task"]]:
            res = json.loads((work / "metrics" / task / f"{method}.json").read_text())
            assert res["distributions"] == ["paper", "env"]
            assert res["paper"]["cases"] == 2 and res["env"]["expert_success_rate"] is not None
            # insertion's paper cases are the env's (the paper gives no ranges): run once
            assert ("same_cases_as" in res["env"]) == (task == "insertion")
        multi_probe = json.loads((work / "metrics" / task / "probe_korol-multi.json").read_text())["variants"]
        assert sorted(multi_probe) == ["korol-multi"]
        assert not json.loads((work / "metrics" / task / "probe_kodex-multi.json").read_text())["variants"]
        probe = json.loads((work / "metrics" / task / "probe.json").read_text())["variants"]
        assert sorted(probe) == ["bc-image", "korol"]  # the variants with an image encoder
        assert all({"trained", "untrained"} <= v.keys() for v in probe.values())
        assert set(probe["korol"]["keypoints"]) == {"trained", "untrained"}  # the keypoint encoder's layer
        assert "keypoints" not in probe["bc-image"]  # average pooling has none
        for variant in probe:
            assert (work / "plots/cam" / task / variant / "strip.png").stat().st_size > 1000
    table = (work / "reports/results.md").read_text()
    assert "### door" in table and "### insertion" in table and "nearest-demo" in table
    assert "| bc-image | closed loop (1) |" in table
    assert "| korol-multi | open loop |" in table and "| kodex-multi | open loop |" in table
    assert (work / "plots/report/success.png").stat().st_size > 5000

    again = _run([dvc, "repro"], work, env)
    # method_code runs on every repro (a variant's own module may be anywhere) and rewrites nothing
    reran = [line for line in again.splitlines() if "Running stage" in line]
    assert len(reran) == 1 and "method_code" in reran[0], again
    shown = _run([dvc, "metrics", "show"], work, env)
    assert "paper.success_rate" in shown and "metrics/insertion/korol.json" in shown

    assert not (work / "mlflow.db").exists()  # the stages spooled their runs
    spooled = len(list((work / "mlruns/.spool").glob("*.json")))
    assert spooled > len(stages) // 2
    flushed = _run([str(bin_dir / "korol-stage"), "flush-runs"], work, env)
    assert flushed.startswith(f"{spooled} spooled runs"), flushed
    assert not list((work / "mlruns/.spool").glob("*.json"))

    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=f"sqlite:///{work / 'mlflow.db'}")
    for task in TINY["base"]["tasks"]:
        experiment = client.get_experiment_by_name(task)
        runs = client.search_runs([experiment.experiment_id])
        names = {r.info.run_name for r in runs}
        assert {"evaluate-kodex", "evaluate-korol", "train-korol", "train-bc-image", "evaluate-bc-image-replan1",
                "export-cam-korol", "export-cam-bc-image"} <= names, names
