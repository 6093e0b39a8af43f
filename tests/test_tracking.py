"""Tracking: the MLflow wrapper against a real local sqlite store, and its no-op twin."""

from __future__ import annotations

from pathlib import Path

import pytest

from korol.tracking import MlflowTracker, NullTracker, default_tracking_uri, flatten


def test_flatten_nests_with_dots() -> None:
    assert flatten({"train": {"lr": 1e-4, "opt": {"b": 1}}, "seed": 0}) == {
        "train.lr": 1e-4, "train.opt.b": 1, "seed": 0,
    }


def test_null_tracker_records_in_memory() -> None:
    with NullTracker() as tracker:
        tracker.log_params({"train": {"epochs": 3}})
        tracker.log_metrics({"loss": 1.5}, step=2)
        tracker.set_tags({"method": "korol"})
    assert tracker.params == {"train.epochs": 3}
    assert tracker.metrics == [("loss", 1.5, 2)]
    assert tracker.tags == {"method": "korol"}


def test_default_uri_is_a_repo_local_sqlite_store_unless_overridden(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    assert default_tracking_uri(tmp_path) == f"sqlite:///{tmp_path.resolve()}/mlflow.db"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "sqlite:////elsewhere.db")
    assert default_tracking_uri(tmp_path) == "sqlite:////elsewhere.db"


def test_mlflow_tracker_logs_a_run_that_reads_back(tmp_path: Path, monkeypatch, repo: Path) -> None:
    from mlflow.tracking import MlflowClient

    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    artifact = tmp_path / "note.txt"
    artifact.write_text("hello")
    tracker = MlflowTracker("door", "kodex", tags={"method": "kodex"}, root=tmp_path)
    with tracker:
        tracker.log_params({"train": {"epochs": 3, "lr": 1e-4}})
        tracker.log_metrics({"loss": 2.0}, step=0)
        tracker.log_metrics({"loss": 1.0}, step=1)
        tracker.log_artifact(artifact, "notes")
    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path.resolve()}/mlflow.db")
    run = client.get_run(tracker.run_id)
    assert run.info.status == "FINISHED" and run.info.run_name == "kodex"
    assert run.data.params == {"train.epochs": "3", "train.lr": "0.0001"}
    assert [m.value for m in client.get_metric_history(tracker.run_id, "loss")] == [2.0, 1.0]
    assert run.data.tags["method"] == "kodex" and "git_commit" in run.data.tags
    assert [a.path for a in client.list_artifacts(tracker.run_id, "notes")] == ["notes/note.txt"]
    assert (tmp_path / "mlruns").is_dir()  # artifacts stay inside the root

    failing = MlflowTracker("door", "korol", root=tmp_path)
    with pytest.raises(RuntimeError, match="boom"), failing:
        raise RuntimeError("boom")
    assert client.get_run(failing.run_id).info.status == "FAILED"
    experiment = client.get_experiment_by_name("door")
    assert len(client.search_runs([experiment.experiment_id])) == 2  # one experiment per task
