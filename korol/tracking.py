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

Tracking never costs a stage its outputs. The store is checked when the run starts, before the
stage's work (``check_store``: an sqlite file that is not a database, a folder that cannot be
written, a file store MLflow refuses), and a store that still fails to open is one line naming
``MLFLOW_TRACKING_URI`` / ``KOROL_TRACKING``, after at most about a second of MLflow's engine
retries (it otherwise retries for 101 s) or, for a tracking server, two retries of 15 s each.
A failure to log once the work has begun is a warning, and the stage goes on untracked. A spool
folder that cannot be written is refused when the run starts, not after the work.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
import uuid
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Protocol

from korol.errors import KorolError

__all__ = [
    "MODES", "MlflowTracker", "NullTracker", "SpoolTracker", "Tracker", "check_store", "default_tracking_uri",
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


_SQLITE_HEADER = b"SQLite format 3\x00"
_FIX = "set MLFLOW_TRACKING_URI to a store you can write, or KOROL_TRACKING=off (or spool)"


def _setting(uri: str) -> str:
    """Name the setting that chose ``uri``, for the one-line error."""
    return f"MLFLOW_TRACKING_URI={uri}" if os.environ.get("MLFLOW_TRACKING_URI") else f"tracking store {uri}"


def _writable_folder(folder: Path) -> str | None:
    """Return why files cannot be created in ``folder`` (or the nearest folder above it that
    exists, which MLflow would create it in), or None if they can: a real create, which also
    sees a read-only filesystem."""
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    if not folder.is_dir():
        return f"{folder} is not a folder"
    probe = folder / f".korol-write-probe-{os.getpid()}"
    try:
        os.close(os.open(probe, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600))
    except FileExistsError:
        return None
    except OSError as exc:
        return f"cannot create files in {folder}: {exc.strerror or exc}"
    probe.unlink(missing_ok=True)
    return None


def check_store(uri: str) -> None:
    """Raise a one-line ``KorolError`` if the MLflow store ``uri`` cannot take a run: an sqlite
    file that is not a database or sits where nothing can be written, a file store that MLflow
    refuses (unless ``MLFLOW_ALLOW_FILE_STORE``) or cannot write. A tracking server is checked when
    the run opens, with its retries bounded here (``MLFLOW_HTTP_REQUEST_*``, unless set)."""
    match = re.match(r"([A-Za-z][A-Za-z0-9+.-]+):", uri)  # two letters or more: not a drive
    scheme = match.group(1).lower() if match else "file"
    if scheme in ("http", "https", "databricks"):
        os.environ.setdefault("MLFLOW_HTTP_REQUEST_MAX_RETRIES", "2")
        os.environ.setdefault("MLFLOW_HTTP_REQUEST_TIMEOUT", "15")
        return
    if scheme == "sqlite":
        name = uri[len("sqlite:///"):] if uri.startswith("sqlite:///") else ""
        if not name or name == ":memory:":
            return
        path = Path(name)
        if path.is_dir():
            raise KorolError(f"{_setting(uri)}: {path} is a folder, not an SQLite database; {_FIX}")
        if path.is_file() and path.stat().st_size:
            with path.open("rb") as f:
                if f.read(len(_SQLITE_HEADER)) != _SQLITE_HEADER:
                    raise KorolError(f"{_setting(uri)}: {path} is not an SQLite database; {_FIX}")
        why = _writable_folder(path.parent)  # sqlite writes its journal beside the database
        if why is None and path.exists() and not os.access(path, os.W_OK):
            why = f"{path} is read-only"
        if why:
            raise KorolError(f"{_setting(uri)}: not writable ({why}); {_FIX}")
        return
    if scheme in ("file", ""):
        if os.environ.get("MLFLOW_ALLOW_FILE_STORE", "").strip().lower() not in ("1", "true", "yes"):
            raise KorolError(f"{_setting(uri)}: MLflow refuses file stores (its maintenance mode); use "
                             "sqlite:///<folder>/mlflow.db, or set MLFLOW_ALLOW_FILE_STORE=true")
        folder = Path(uri[len("file://"):] if uri.startswith("file://") else uri)
        why = _writable_folder(folder)
        if why:
            raise KorolError(f"{_setting(uri)}: not writable ({why}); {_FIX}")


def _warn_untracked(uri: str, exc: BaseException) -> None:
    first = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:200]
    print(f"warning: tracking to {uri} failed ({type(exc).__name__}: {first}); the stage goes on, "
          "the rest of this run is not logged", file=sys.stderr)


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
        check_store(self.tracking_uri)
        import mlflow.store.db.utils as db_utils
        from mlflow.tracking import MlflowClient

        # MLflow retries opening a database 10 times with doubling sleeps (101 s); 4 tries (1.1 s)
        # ride out a concurrent creation, and a store that is broken is reported, not waited on
        db_utils.MAX_RETRY_COUNT = min(db_utils.MAX_RETRY_COUNT, 4)
        try:
            self._client = MlflowClient(tracking_uri=self.tracking_uri)
            experiment_id = _experiment_id(self._client, self.experiment, self.tracking_uri, self.root)
            run = self._client.create_run(experiment_id, run_name=self.run_name, tags=self._tags)
        except Exception as exc:  # noqa: BLE001 - any failure of the store is the user's setting
            first = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:200]
            raise KorolError(f"{_setting(self.tracking_uri)}: cannot start a run ({type(exc).__name__}: {first}); "
                             f"{_FIX}") from None
        self.run_id = run.info.run_id
        return self

    def __exit__(self, exc_type: object, *rest: object) -> None:
        if self._client is not None and self.run_id is not None:
            self._call(self._client.set_terminated, self.run_id, "FAILED" if exc_type else "FINISHED")

    def _require_run(self) -> Any:
        if self._client is None or self.run_id is None:
            raise RuntimeError("MlflowTracker: use it as a context manager (with ...: ...)")
        return self._client

    def _call(self, fn: Any, *args: Any, **kwargs: Any) -> None:
        """Call the store; once the work has begun a failure is a warning and tracking stops."""
        if self._client is None:  # an earlier call failed: untracked from there on
            return
        try:
            fn(*args, **kwargs)
        except Exception as exc:  # noqa: BLE001 - tracking must not cost the outputs
            _warn_untracked(self.tracking_uri, exc)
            self._client = None

    def log_params(self, params: Mapping[str, Any]) -> None:
        self._require_run()
        self._call(_log_batches, self._client, self.run_id, params={k: str(v) for k, v in flatten(params).items()})

    def log_metrics(self, metrics: Mapping[str, float], step: int | None = None) -> None:
        now = _now_ms()
        self._require_run()
        self._call(_log_batches, self._client, self.run_id,
                   metrics=[(k, float(v), now, step or 0) for k, v in metrics.items()])

    def log_artifact(self, path: str | Path, artifact_dir: str | None = None) -> None:
        client = self._require_run()
        self._call(client.log_artifact, self.run_id, str(path), artifact_path=artifact_dir)

    def set_tags(self, tags: Mapping[str, str]) -> None:
        client = self._require_run()
        for key, value in tags.items():
            self._call(client.set_tag, self.run_id, key, str(value))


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
        why = _writable_folder(self.spool)
        if why is None:
            try:
                self.spool.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                why = exc.strerror or str(exc)
        if why:
            raise KorolError(f"KOROL_TRACKING=spool: cannot spool to {self.spool} ({why}); run the stage "
                             "from a folder you can write, or set KOROL_TRACKING=on or off")
        self.record["start_time"] = _now_ms()
        return self

    def __exit__(self, exc_type: object, *rest: object) -> None:
        from korol.atomic import write_json

        self.record["end_time"] = _now_ms()
        self.record["status"] = "FAILED" if exc_type else "FINISHED"
        try:
            self.spool.mkdir(parents=True, exist_ok=True)
            write_json(self.spool / f"{self.run_id}.json", self.record)
        except OSError as exc:  # the outputs are written by now: a lost record is only a warning
            _warn_untracked(str(self.spool), exc)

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
