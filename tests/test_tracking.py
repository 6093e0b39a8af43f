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


def _log_a_run(tracker, artifact: Path) -> None:
    """The run both trackers' tests log and read back: params, a two-step metric, an artifact."""
    tracker.log_params({"train": {"epochs": 3, "lr": 1e-4}})
    tracker.log_metrics({"loss": 2.0}, step=0)
    tracker.log_metrics({"loss": 1.0}, step=1)
    tracker.log_artifact(artifact, "notes")


def test_mlflow_tracker_logs_a_run_that_reads_back(tmp_path: Path, monkeypatch, repo: Path) -> None:
    from mlflow.tracking import MlflowClient

    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    artifact = tmp_path / "note.txt"
    artifact.write_text("hello")
    tracker = MlflowTracker("door", "kodex", tags={"method": "kodex"}, root=tmp_path)
    with tracker:
        _log_a_run(tracker, artifact)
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


def test_spooled_runs_flush_to_mlflow_with_their_own_times(tmp_path: Path, monkeypatch, repo: Path) -> None:
    from mlflow.tracking import MlflowClient
    from typer.testing import CliRunner

    from korol.tracking import SpoolTracker, flush_spool, spool_dir
    from stages.cli import app

    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    artifact = tmp_path / "note.txt"
    artifact.write_text("hello")
    spooled = SpoolTracker("door", "train-korol", tags={"method": "korol"}, root=tmp_path)
    with spooled:
        _log_a_run(spooled, artifact)
        spooled.set_tags({"stage": "train"})
    artifact.write_text("overwritten by a later stage")  # the spool keeps the logged copy
    failing = SpoolTracker("insertion", "evaluate-kodex", root=tmp_path)
    with pytest.raises(RuntimeError, match="boom"), failing:
        raise RuntimeError("boom")
    assert not (tmp_path / "mlflow.db").exists()  # nothing reached MLflow yet
    assert len(list(spool_dir(tmp_path).glob("*.json"))) == 2

    result = CliRunner().invoke(app, ["flush-runs", "--root", str(tmp_path)])
    assert result.exit_code == 0 and "2 spooled runs" in result.output, result.output
    assert list(spool_dir(tmp_path).iterdir()) == [] and flush_spool(tmp_path) == 0

    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path.resolve()}/mlflow.db")
    (run,) = client.search_runs([client.get_experiment_by_name("door").experiment_id])
    assert run.info.status == "FINISHED" and run.info.run_name == "train-korol"
    assert run.info.start_time == spooled.record["start_time"] and run.info.end_time == spooled.record["end_time"]
    assert run.data.params == {"train.epochs": "3", "train.lr": "0.0001"}
    assert [m.value for m in client.get_metric_history(run.info.run_id, "loss")] == [2.0, 1.0]
    assert run.data.tags["method"] == "korol" and run.data.tags["stage"] == "train"
    assert "git_commit" in run.data.tags
    (listed,) = client.list_artifacts(run.info.run_id, "notes")
    local = client.download_artifacts(run.info.run_id, listed.path, str(tmp_path / "back"))
    assert Path(local).read_text() == "hello"
    (failed,) = client.search_runs([client.get_experiment_by_name("insertion").experiment_id])
    assert failed.info.status == "FAILED"


def test_make_tracker_follows_korol_tracking(monkeypatch) -> None:
    from korol.errors import KorolError
    from korol.tracking import SpoolTracker, make_tracker

    for value, kind in (("", MlflowTracker), ("on", MlflowTracker), ("spool", SpoolTracker),
                        ("off", NullTracker), ("0", NullTracker)):
        monkeypatch.setenv("KOROL_TRACKING", value)
        assert isinstance(make_tracker("door", "train-korol"), kind), value
    assert isinstance(make_tracker("door", "train-korol", enabled=False), NullTracker)
    monkeypatch.setenv("KOROL_TRACKING", "spoll")
    with pytest.raises(KorolError, match="KOROL_TRACKING='spoll': expected one of on, off, spool"):
        make_tracker("door", "train-korol")
