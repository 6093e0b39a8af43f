"""Experiment tracking: a small MLflow wrapper and a no-op twin with the same interface.

One MLflow experiment per task, one run per (stage, method), so ``mlflow ui`` lines up KOROL and
its baselines on the same params names. The store defaults to ``sqlite:///<root>/mlflow.db`` with
artifacts under ``<root>/mlruns`` (both ignored by git); ``MLFLOW_TRACKING_URI`` overrides it.
MLflow is imported only when a real run starts.

``$KOROL_TRACKING`` says how a stage logs: ``on`` (the default) to MLflow as it runs; ``off`` not
at all; ``spool`` to a JSON record per run under ``<root>/mlruns/.spool`` (artifacts copied
beside it), which ``flush_spool`` (``korol-stage flush-runs``) then logs to MLflow in one process,
with each run's own start and end times. ``make repro`` spools: importing MLflow and opening its
sqlite store costs each stage about 2.5 s here (2-core CPU: ``import mlflow`` 1.0 s, the store
0.7 s), about 6 minutes over the pipeline's stages.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import time
import uuid
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Protocol

from korol.errors import KorolError

__all__ = [
    "MODES", "MlflowTracker", "NullTracker", "SpoolTracker", "Tracker", "default_tracking_uri",
    "flatten", "flush_spool", "git_commit", "make_tracker", "spool_dir", "tracking_mode",
]

MODES = ("on", "off", "spool")
_MODE_ALIASES = {"": "on", "1": "on", "true": "on", "0": "off", "false": "off"}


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


def _experiment_id(client: Any, name: str, tracking_uri: str, root: str | Path) -> str:
    """Return experiment ``name``'s id, creating it (artifacts under ``<root>/mlruns`` with the
    sqlite store) if it does not exist."""
    found = client.get_experiment_by_name(name)
    if found is not None:
        return found.experiment_id
    location = (Path(root).resolve() / "mlruns").as_uri() if tracking_uri.startswith("sqlite:") else None
    return client.create_experiment(name, artifact_location=location)


def _log_batches(client: Any, run_id: str, params: Mapping[str, str] | None = None,
                 metrics: list[tuple[str, float, int, int]] | None = None) -> None:
    """Log ``params`` (name -> value) and ``metrics`` ((name, value, time ms, step)) in MLflow's
    batch limits (100 params, 1000 metrics a call)."""
    from mlflow.entities import Metric, Param

    items = [Param(k, v) for k, v in (params or {}).items()]
    for start in range(0, len(items), 100):
        client.log_batch(run_id, params=items[start : start + 100])
    points = [Metric(k, v, t, step) for k, v, t, step in metrics or ()]
    for start in range(0, len(points), 1000):
        client.log_batch(run_id, metrics=points[start : start + 1000])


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
        experiment_id = _experiment_id(self._client, self.experiment, self.tracking_uri, self.root)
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
        _log_batches(self._require_run(), self.run_id, params={k: str(v) for k, v in flatten(params).items()})

    def log_metrics(self, metrics: Mapping[str, float], step: int | None = None) -> None:
        now = _now_ms()
        _log_batches(self._require_run(), self.run_id,
                     metrics=[(k, float(v), now, step or 0) for k, v in metrics.items()])

    def log_artifact(self, path: str | Path, artifact_dir: str | None = None) -> None:
        self._require_run().log_artifact(self.run_id, str(path), artifact_path=artifact_dir)

    def set_tags(self, tags: Mapping[str, str]) -> None:
        client = self._require_run()
        for key, value in tags.items():
            client.set_tag(self.run_id, key, str(value))


def _now_ms() -> int:
    return int(time.time() * 1000)


def spool_dir(root: str | Path = ".") -> Path:
    """Return the folder of the spooled runs under ``root``."""
    return Path(root) / "mlruns" / ".spool"


class SpoolTracker:
    """Records one run as ``<root>/mlruns/.spool/<start>-<id>.json`` for ``flush_spool`` to log.

    Artifacts are copied into the run's folder when logged (the stage may overwrite the file
    later); the JSON is written, atomically, when the run ends, so a killed stage leaves no record.
    """

    def __init__(self, experiment: str, run_name: str, tags: Mapping[str, str] | None = None,
                 root: str | Path = ".") -> None:
        self.record: dict[str, Any] = {
            "experiment": experiment, "run_name": run_name,
            "tags": {"git_commit": git_commit(root), **{k: str(v) for k, v in (tags or {}).items()}},
            "params": {}, "metrics": [], "artifacts": []}
        self.spool = spool_dir(root)
        self.run_id = f"{time.time_ns()}-{uuid.uuid4().hex[:12]}"

    def __enter__(self) -> SpoolTracker:
        self.record["start_time"] = _now_ms()
        return self

    def __exit__(self, exc_type: object, *rest: object) -> None:
        from korol.atomic import write_json

        self.record["end_time"] = _now_ms()
        self.record["status"] = "FAILED" if exc_type else "FINISHED"
        self.spool.mkdir(parents=True, exist_ok=True)
        write_json(self.spool / f"{self.run_id}.json", self.record)

    def log_params(self, params: Mapping[str, Any]) -> None:
        self.record["params"].update({k: str(v) for k, v in flatten(params).items()})

    def log_metrics(self, metrics: Mapping[str, float], step: int | None = None) -> None:
        now = _now_ms()
        self.record["metrics"].extend([k, float(v), now, step or 0] for k, v in metrics.items())

    def log_artifact(self, path: str | Path, artifact_dir: str | None = None) -> None:
        path = Path(path)
        copy = self.spool / self.run_id / (artifact_dir or "") / path.name
        copy.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(path, copy)
        self.record["artifacts"].append([str(copy.relative_to(self.spool)), artifact_dir])

    def set_tags(self, tags: Mapping[str, str]) -> None:
        self.record["tags"].update({k: str(v) for k, v in tags.items()})


def flush_spool(root: str | Path = ".", tracking_uri: str | None = None) -> int:
    """Log every spooled run under ``root`` to MLflow, oldest first, and remove it; return how many.

    A run's folder of artifacts without its JSON (a stage killed mid-run, or one still running)
    is left alone.
    """
    spool = spool_dir(root)
    records = sorted(spool.glob("*.json")) if spool.is_dir() else []
    if not records:
        return 0
    from mlflow.tracking import MlflowClient

    uri = tracking_uri or default_tracking_uri(root)
    client = MlflowClient(tracking_uri=uri)
    experiments: dict[str, str] = {}
    for path in records:
        try:
            record = json.loads(path.read_text())
            name = record["experiment"]
        except (OSError, ValueError, KeyError) as exc:
            raise KorolError(f"{path}: not a spooled run ({exc}); delete it and flush again") from None
        if name not in experiments:
            experiments[name] = _experiment_id(client, name, uri, root)
        run = client.create_run(experiments[name], start_time=record["start_time"],
                                tags=record["tags"], run_name=record["run_name"])
        run_id = run.info.run_id
        _log_batches(client, run_id, params=record["params"], metrics=record["metrics"])
        for relative, artifact_dir in record["artifacts"]:
            client.log_artifact(run_id, str(spool / relative), artifact_path=artifact_dir)
        client.set_terminated(run_id, record["status"], end_time=record["end_time"])
        path.unlink()
        shutil.rmtree(spool / path.stem, ignore_errors=True)
    return len(records)


def tracking_mode() -> str:
    """Return ``$KOROL_TRACKING`` as one of ``MODES``; one-line error if it is none of them."""
    raw = os.environ.get("KOROL_TRACKING", "").strip().lower()
    mode = _MODE_ALIASES.get(raw, raw)
    if mode not in MODES:
        raise KorolError(f"KOROL_TRACKING={raw!r}: expected one of {', '.join(MODES)}")
    return mode


def make_tracker(experiment: str, run_name: str, enabled: bool = True, **tags: str) -> Tracker:
    """Return the tracker ``$KOROL_TRACKING`` asks for (module docstring) for one run, or a
    ``NullTracker`` when ``enabled`` is false or tracking is ``off``."""
    mode = tracking_mode()
    if not enabled or mode == "off":
        return NullTracker()
    if mode == "spool":
        return SpoolTracker(experiment, run_name, tags=tags)
    return MlflowTracker(experiment, run_name, tags=tags)
