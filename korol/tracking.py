"""Experiment tracking: a small MLflow wrapper and a no-op twin with the same interface.

One MLflow experiment per task, one run per (stage, method), so ``mlflow ui`` lines up KOROL and
its baselines on the same params names. The store defaults to ``sqlite:///<root>/mlflow.db`` with
artifacts under ``<root>/mlruns`` (both ignored by git); ``MLFLOW_TRACKING_URI`` overrides it.
MLflow is imported only when a real run starts.
"""

from __future__ import annotations

import os
import subprocess
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Protocol

__all__ = [
    "MlflowTracker", "NullTracker", "Tracker", "default_tracking_uri", "flatten", "git_commit",
    "make_tracker",
]


class Tracker(Protocol):
    """What stages log to; use as a context manager around one run."""

    def log_params(self, params: Mapping[str, Any]) -> None: ...
    def log_metrics(self, metrics: Mapping[str, float], step: int | None = None) -> None: ...
    def log_artifact(self, path: str | Path, artifact_dir: str | None = None) -> None: ...
    def set_tags(self, tags: Mapping[str, str]) -> None: ...
    def __enter__(self) -> Tracker: ...
    def __exit__(self, *exc: object) -> None: ...


def flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Return a nested mapping as ``{"section.key": value}`` (lists become their repr)."""
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(flatten(value, prefix=name + "."))
        else:
            flat[name] = value
    return flat


def default_tracking_uri(root: str | Path = ".") -> str:
    """Return ``$MLFLOW_TRACKING_URI`` or the repo-local sqlite store under ``root``."""
    return os.environ.get("MLFLOW_TRACKING_URI") or f"sqlite:///{Path(root).resolve() / 'mlflow.db'}"


def git_commit(root: str | Path = ".") -> str:
    """Return the current git commit of ``root`` (with ``-dirty`` if it has changes), or ``unknown``."""
    try:
        sha = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=root, capture_output=True, text=True, check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return sha + ("-dirty" if dirty else "")


class NullTracker:
    """A tracker that records calls in memory and logs nowhere (tests, ``--no-track``)."""

    def __init__(self) -> None:
        self.params: dict[str, Any] = {}
        self.metrics: list[tuple[str, float, int | None]] = []
        self.artifacts: list[tuple[str, str | None]] = []
        self.tags: dict[str, str] = {}

    def log_params(self, params: Mapping[str, Any]) -> None:
        self.params.update(flatten(params))

    def log_metrics(self, metrics: Mapping[str, float], step: int | None = None) -> None:
        self.metrics.extend((k, float(v), step) for k, v in metrics.items())

    def log_artifact(self, path: str | Path, artifact_dir: str | None = None) -> None:
        self.artifacts.append((str(path), artifact_dir))

    def set_tags(self, tags: Mapping[str, str]) -> None:
        self.tags.update({k: str(v) for k, v in tags.items()})

    def __enter__(self) -> NullTracker:
        return self

    def __exit__(self, *exc: object) -> None:
        return None


class MlflowTracker:
    """Logs one MLflow run: experiment ``experiment``, run name ``run_name``.

    The run starts on ``__enter__`` and ends on ``__exit__`` (marked FAILED if an exception
    escaped). The git commit and the given tags are set as run tags.
    """

    def __init__(
        self,
        experiment: str,
        run_name: str,
        tags: Mapping[str, str] | None = None,
        tracking_uri: str | None = None,
        root: str | Path = ".",
    ) -> None:
        self.experiment = experiment
        self.run_name = run_name
        self.tracking_uri = tracking_uri or default_tracking_uri(root)
        self.root = Path(root)
        self._tags = {"git_commit": git_commit(root), **(tags or {})}
        self._client: Any = None
        self.run_id: str | None = None

    def __enter__(self) -> MlflowTracker:
        from mlflow.tracking import MlflowClient

        self._client = MlflowClient(tracking_uri=self.tracking_uri)
        found = self._client.get_experiment_by_name(self.experiment)
        if found is not None:
            experiment_id = found.experiment_id
        else:
            location = None
            if self.tracking_uri.startswith("sqlite:"):
                location = (self.root.resolve() / "mlruns").as_uri()
            experiment_id = self._client.create_experiment(self.experiment, artifact_location=location)
        run = self._client.create_run(experiment_id, run_name=self.run_name, tags=self._tags)
        self.run_id = run.info.run_id
        return self

    def __exit__(self, exc_type: object, *rest: object) -> None:
        if self._client is not None and self.run_id is not None:
            self._client.set_terminated(self.run_id, "FAILED" if exc_type else "FINISHED")

    def _require_run(self) -> Any:
        if self._client is None or self.run_id is None:
            raise RuntimeError("MlflowTracker: use it as a context manager (with ...: ...)")
        return self._client

    def log_params(self, params: Mapping[str, Any]) -> None:
        from mlflow.entities import Param

        client = self._require_run()
        items = [Param(k, str(v)) for k, v in flatten(params).items()]
        for start in range(0, len(items), 100):  # MLflow's batch limit is 100 params
            client.log_batch(self.run_id, params=items[start : start + 100])

    def log_metrics(self, metrics: Mapping[str, float], step: int | None = None) -> None:
        import time

        from mlflow.entities import Metric

        client = self._require_run()
        now = int(time.time() * 1000)
        items = [Metric(k, float(v), now, step or 0) for k, v in metrics.items()]
        for start in range(0, len(items), 1000):
            client.log_batch(self.run_id, metrics=items[start : start + 1000])

    def log_artifact(self, path: str | Path, artifact_dir: str | None = None) -> None:
        self._require_run().log_artifact(self.run_id, str(path), artifact_path=artifact_dir)

    def set_tags(self, tags: Mapping[str, str]) -> None:
        client = self._require_run()
        for key, value in tags.items():
            client.set_tag(self.run_id, key, str(value))


def make_tracker(experiment: str, run_name: str, enabled: bool = True, **tags: str) -> Tracker:
    """Return an MLflow tracker for one run, or a ``NullTracker`` when tracking is off.

    Tracking is off when ``enabled`` is false or ``$KOROL_TRACKING`` is ``off``.
    """
    if not enabled or os.environ.get("KOROL_TRACKING", "").lower() in {"off", "0", "false"}:
        return NullTracker()
    return MlflowTracker(experiment, run_name, tags=tags)
