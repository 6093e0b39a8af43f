"""The pipeline's default paths: what a stage reads and writes when its option is not given, and
what dvc.yaml passes it (``tests/test_dvc.py`` checks every path of dvc.yaml's commands against
these). Relative to the repository root, where ``dvc repro`` runs the stages."""

from __future__ import annotations

from pathlib import Path

DATA, MODELS, METRICS, PLOTS = Path("data"), Path("models"), Path("metrics"), Path("plots")


def demos(task: str) -> Path:
    return DATA / "demos" / task


def dataset(task: str) -> Path:
    return DATA / "datasets" / f"{task}.zarr"


def expert_runs(task: str) -> Path:
    return DATA / "expert_runs" / f"{task}.npz"


def models(task: str) -> Path:
    return MODELS / task


def model(task: str, method: str) -> Path:
    return models(task) / f"{method}.pt"


def controller(task: str) -> Path:
    return models(task) / "controller.pt"


def multi_model(method: str) -> Path:
    return MODELS / "multi" / f"{method}.pt"


def evaluation(task: str, method: str) -> Path:
    return METRICS / task / f"{method}.json"


def disturbed(task: str, method: str) -> Path:
    return METRICS / task / f"{method}_disturbed.json"


def train_metrics(task: str, method: str) -> Path:
    return METRICS / task / f"{method}_train.json"


def controller_metrics(task: str) -> Path:
    return METRICS / task / "controller.json"


def probe(task: str) -> Path:
    return METRICS / task / "probe.json"


def train_plots(task: str) -> Path:
    return PLOTS / "train" / task


def rollouts(task: str, method: str) -> Path:
    return PLOTS / "rollouts" / task / method


def cams(task: str) -> Path:
    return PLOTS / "cam" / task


def multi_train_metrics(method: str) -> Path:
    return METRICS / "multi" / f"{method}_train.json"


def multi_train_plots() -> Path:
    return PLOTS / "train" / "multi"


REPORTS = Path("reports")
SUCCESS_CHART, LOSS_CHART = PLOTS / "report" / "success.png", PLOTS / "report" / "loss.png"
