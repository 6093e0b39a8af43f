"""Safe writes: an output is either the finished one or the old one, never half written, and a
stage replaces only what it made.

Every stage writes through these:

* a file goes to ``<name>.tmp-<pid>`` beside it and is renamed over the target when complete
  (``atomic_file``, ``write_json``);
* a folder (a Zarr store, a CAM export) is built as ``.<name>.tmp-<pid>``; when complete the old
  folder is renamed aside to ``.<name>.old-<pid>``, the new one renamed in, and only then is the
  old one removed (``atomic_dir``). Before anything is built the folder at the path must be this
  output's own kind (``owned``) or empty, else the stage refuses it; leftovers of killed runs of
  the same output (their pid gone) are removed, and an old folder that a kill left aside while
  the path is empty is renamed back;
* ``check_writable`` checks output paths before the work starts.
"""

from __future__ import annotations

import json
import os
import re
import shutil
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from korol.errors import KorolError, os_error_message

__all__ = ["CSV_HEADERS", "JSON_KINDS", "OUTPUT_MARKER", "TMP_SUFFIX", "atomic_dir", "atomic_file", "check_writable",
           "is_temporary", "output_lock", "stale_temporaries", "write_csv", "write_json", "write_text"]

TMP_SUFFIX = ".tmp"


@contextmanager
def atomic_file(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; it replaces ``path`` when the block completes."""
    path = Path(path)
    if path.is_dir():
        raise KorolError(f"{path}: is a folder, expected a file path; pass another path")
    created = _missing_parents(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}{TMP_SUFFIX}-{os.getpid()}")  # per process: writers never share one
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException as exc:
        tmp.unlink(missing_ok=True)
        _remove_empty(created)  # a failed write leaves no folder it made
        _raise_with_path(exc, path)
        raise


_FILE_TMP = re.compile(rf"^(.+){re.escape(TMP_SUFFIX)}(?:-(\d+))?$")


def is_temporary(path: str | Path) -> bool:
    """Return whether ``path`` is the temporary of an ``atomic_file`` write (``<name>.tmp-<pid>``,
    or ``<name>.tmp`` of an older korol)."""
    return _FILE_TMP.match(Path(path).name) is not None


def stale_temporaries(folder: str | Path) -> list[Path]:
    """Return the ``atomic_file`` temporaries in ``folder`` whose writing process is gone (a live
    writer's temporary is its own)."""
    stale = []
    for entry in sorted(Path(folder).iterdir()):
        match = _FILE_TMP.match(entry.name)
        if match and entry.is_file() and (match.group(2) is None or not _pid_alive(int(match.group(2)))):
            stale.append(entry)
    return stale


def _missing_parents(path: Path) -> list[Path]:
    """Return the folders above ``path`` that do not exist yet, deepest first."""
    missing, parent = [], path.parent
    while not parent.exists() and parent != parent.parent:
        missing.append(parent)
        parent = parent.parent
    return missing


def _remove_empty(folders: list[Path]) -> None:
    for folder in folders:  # deepest first
        try:
            folder.rmdir()
        except OSError:
            return


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


def _leftovers(path: Path) -> Iterator[tuple[str, Path]]:
    """Yield (kind, folder) for the temporaries of ``path`` whose writing process is gone."""
    pattern = re.compile(rf"^\.{re.escape(path.name)}\.(tmp|old)-(\d+)$")
    if not path.parent.is_dir():
        return
    for entry in sorted(path.parent.iterdir()):
        match = pattern.match(entry.name)
        if match and not _pid_alive(int(match.group(2))):
            yield match.group(1), entry


def clean_leftovers(path: str | Path) -> None:
    """Remove what killed writers of ``path`` left beside it; restore an old folder set aside
    by a writer killed between its two renames (when nothing is at ``path`` now)."""
    path = Path(path)
    for kind, entry in _leftovers(path):
        if kind == "old" and not path.exists():
            os.replace(entry, path)
            print(f"{path}: restored the previous output that an interrupted run had set aside")
        else:
            shutil.rmtree(entry, ignore_errors=True)


def _refuse_foreign(path: Path, owned: Callable[[Path], bool], what: str) -> None:
    """Raise ``KorolError`` unless ``path`` is absent, an empty folder, or ``owned``."""
    if not path.exists() and not path.is_symlink():
        return
    if not path.is_dir():
        raise KorolError(f"{path}: exists and is not a {what}; refusing to replace it "
                         "(pass another --out, or remove it yourself)")
    if any(path.iterdir()) and not owned(path):
        raise KorolError(f"{path}: this folder is not a {what}; refusing to replace it "
                         "(pass another --out, or remove it yourself)")


@contextmanager
def atomic_dir(path: str | Path, owned: Callable[[Path], bool], what: str) -> Iterator[Path]:
    """Yield an empty temporary folder beside ``path``; it replaces ``path`` when the block
    completes. ``owned(path)`` says whether an existing folder is this kind of output (``what``,
    e.g. "korol Zarr store"); anything else at ``path`` is refused before any work."""
    path = Path(path)
    _refuse_foreign(path, owned, what)
    clean_leftovers(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}{TMP_SUFFIX}-{os.getpid()}")
    old = path.with_name(f".{path.name}.old-{os.getpid()}")
    for stale in (tmp, old):
        if stale.exists():
            shutil.rmtree(stale)
    tmp.mkdir()
    try:
        yield tmp
        _refuse_foreign(path, owned, what)  # something may have appeared there meanwhile
        if path.exists():
            os.replace(path, old)
        os.replace(tmp, path)
    except BaseException as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        _raise_with_path(exc, path)
        raise
    shutil.rmtree(old, ignore_errors=True)


def _raise_with_path(exc: BaseException, path: Path) -> None:
    """Re-raise an ``OSError`` that names no file (zarr's and numpy's writes) as one naming the
    output being written, so its one line says where the disk filled up."""
    if isinstance(exc, OSError) and exc.filename is None and exc.errno is not None:
        raise OSError(exc.errno, exc.strerror or str(exc), str(path)) from exc


# The key every metrics JSON of a stage carries, with the stage's kind as its value: what proves
# that a JSON file at an output path is korol's own (any JSON object could be a user's file).
OUTPUT_MARKER = "korol_output"

# The JSON kinds a stage writes with the marker (``write_json(..., kind=...)``), and
# ``method-code``: build/methods' files, recognised by their shape instead (a ``variant`` name and
# a ``code`` map of module names to sha256 digests), since they are DVC dependencies of every
# stage of a variant and a marker added to them would re-run every cached result.
JSON_KINDS = ("train", "train-multi", "train-controller", "evaluate", "evaluate-disturbed", "probe", "method-code")

# The header lines of the CSV files korol writes (``write_csv`` refuses any other, so this list
# stays whole); a CSV at an output path is korol's when its first line is one of them.
CSV_HEADERS = frozenset({
    "epoch,train_loss,val_loss",  # the controller's loss curve
    "epoch,train_loss,val_loss,lr",  # Diffusion Policy's curves
    "epoch,train_loss,val_plan_rms,lr",  # BC's and NDP's curves
    "epoch,train_loss,val_loss,val_plan_rms,refit,spectral_radius,condition_number,images_per_s,lr",  # KOROL's
    "task,method,mode,distribution,cases,successes,success_rate,ci95_low,ci95_high,margin_mean,"
    "plan_rms_mean,plan_final_rms_mean,probe_r2_trained,probe_r2_untrained",  # report's results.csv, before provenance
    "task,method,mode,distribution,cases,successes,success_rate,ci95_low,ci95_high,margin_mean,"
    "plan_rms_mean,plan_final_rms_mean,probe_r2_trained,probe_r2_untrained,commit,cpu,cores,threads,date,"
    "evaluate_wall_s,train_wall_s",  # report's results.csv, before the decision's speed
    "task,method,mode,distribution,cases,successes,success_rate,ci95_low,ci95_high,margin_mean,"
    "plan_rms_mean,plan_final_rms_mean,probe_r2_trained,probe_r2_untrained,ms_per_step,control_hz,commit,cpu,"
    "cores,threads,date,evaluate_wall_s,train_wall_s",  # report's results.csv
    "task,method,mode,distribution,seed,cases,success_rate",  # a profile report's seeds CSV
})

# What an expert-runs file's ``meta`` names as its format (korol/evaluation/expert_runs.py).
_NPZ_FORMATS = ("korol-expert-runs/",)


@contextmanager
def output_lock(path: str | Path) -> Iterator[None]:
    """Hold ``.<name>.lock`` beside ``path`` while a stage writes it: a second writer of the same
    output is refused in one line instead of racing the first (a lock whose process is gone is
    taken over)."""
    path = Path(path)
    lock = path.with_name(f".{path.name}.lock")
    created = _missing_parents(lock)
    lock.parent.mkdir(parents=True, exist_ok=True)
    for _ in range(3):
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            try:
                pid = int(lock.read_text().strip() or 0)
            except (OSError, ValueError):
                pid = 0
            if pid and pid != os.getpid() and _pid_alive(pid):
                _remove_empty(created)
                raise KorolError(f"{path}: another korol process (pid {pid}) is writing it; wait for it to "
                                 f"finish, or pass another --out") from None
            lock.unlink(missing_ok=True)  # its writer is gone
            continue
        os.write(fd, str(os.getpid()).encode())
        os.close(fd)
        break
    try:
        yield
    finally:
        lock.unlink(missing_ok=True)


def _is_checkpoint(path: Path) -> bool:
    """A torch archive that ``torch.load(weights_only=True)`` reads as korol's (its marker key)."""
    import torch

    try:  # mmap: the tensors are not read, so a 140 MB checkpoint is checked in milliseconds
        payload = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
    except Exception:  # noqa: BLE001  (torch raises several types for a foreign file)
        return False
    return isinstance(payload, dict) and "korol_checkpoint" in payload


def _json_kind(path: Path) -> str | None:
    """Return the korol JSON kind of the file ``path``, or None when it is not a korol output."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):  # UnicodeDecodeError is a ValueError
        return None
    if not isinstance(data, dict):
        return None
    marker = data.get(OUTPUT_MARKER)
    if isinstance(marker, str) and marker in JSON_KINDS:
        return marker
    code = data.get("code")
    if (isinstance(data.get("variant"), str) and isinstance(code, dict) and code
            and all(isinstance(v, str) and re.fullmatch(r"[0-9a-f]{64}", v) for v in code.values())):
        return "method-code"
    return None


def _is_csv(path: Path) -> bool:
    try:
        with open(path, encoding="utf-8", newline="") as f:
            header = f.readline().rstrip("\r\n")
    except (OSError, ValueError):
        return False
    return header in CSV_HEADERS


def _is_npz(path: Path) -> bool:
    import zipfile

    import numpy as np

    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"])) if "meta" in z.files else None
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError):
        return False
    return isinstance(meta, dict) and str(meta.get("format", "")).startswith(_NPZ_FORMATS)


def _owner_kind(path: Path, kind: str) -> tuple[bool, str]:
    """Return (whether the existing file ``path`` may be replaced by an output of ``kind``, what
    it is when it may not)."""
    if kind == "checkpoint":
        if _is_checkpoint(path):
            return True, ""
    elif kind == "npz":
        if _is_npz(path):
            return True, ""
    elif kind == "csv":
        if _is_csv(path):
            return True, ""
    else:  # a JSON kind
        found = _json_kind(path)
        if found == kind:
            return True, ""
        if found is not None:
            return False, f"korol's {found} JSON, not a {kind} JSON"
    return False, f"not a {_KIND_NAMES.get(kind, f'korol {kind} JSON')} that korol wrote"


_KIND_NAMES = {"checkpoint": "checkpoint", "npz": "expert-runs file", "csv": "CSV file"}


def check_writable(*, checkpoints: tuple[str | Path | None, ...] = (),
                   json_files: Mapping[str | Path | None, str] | None = None,
                   csv_files: tuple[str | Path | None, ...] = (), folders: tuple[str | Path | None, ...] = (),
                   npz_files: tuple[str | Path | None, ...] = ()) -> None:
    """Raise ``KorolError`` before any work if an output could not be written, or would replace
    a file that korol cannot show to be its own output of that kind.

    Ownership is proved, not guessed: a checkpoint must carry korol's marker (``save_checkpoint``),
    a JSON file korol's marker with the same kind (``json_files`` maps each path to its kind, one of
    ``JSON_KINDS``), a CSV one of korol's headers, an npz the expert-runs format. A folder is
    refused where a file goes and the other way round. ``None`` entries are skipped; nothing is
    created."""
    targets = [(p, kind) for kind, group in (("checkpoint", checkpoints), ("csv", csv_files),
                                              ("folder", folders), ("npz", npz_files)) for p in group]
    targets += [(p, kind) for p, kind in (json_files or {}).items()]
    for target, kind in targets:
        if target is None:
            continue
        if kind not in ("checkpoint", "csv", "folder", "npz") and kind not in JSON_KINDS:
            raise ValueError(f"unknown output kind {kind!r}")
        target = Path(target)
        is_dir = kind == "folder"
        if not is_dir and target.is_file():
            ok, what = _owner_kind(target, kind)
            if not ok:
                raise KorolError(f"{target}: exists and is {what}; refusing to replace it "
                                 "(pass another path, or remove it yourself)")
        if not is_dir and target.is_dir():
            raise KorolError(f"{target}: is a folder, expected a file path; pass another path")
        if is_dir and target.exists() and not target.is_dir():
            raise KorolError(f"{target}: is a file, expected a folder; pass another path")
        parent = target.parent
        while not parent.exists() and parent != parent.parent:
            parent = parent.parent
        if not parent.is_dir():
            raise KorolError(f"{target}: cannot be written, {parent} is a file; pass another path")
        _probe_write(parent, target)  # the filesystem's own answer: read-only, permission, ...
        if target.exists() and not os.access(target, os.W_OK):
            raise KorolError(f"{target}: not writable (permission denied); pass another path")


def _probe_write(folder: Path, target: Path) -> None:
    """Create and remove a file in ``folder``: what ``os.access`` cannot tell (a read-only
    filesystem, for root too) is a one-line ``KorolError`` before the work."""
    probe = folder / f".korol-write-probe-{os.getpid()}"
    try:
        fd = os.open(probe, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600)
    except FileExistsError:
        return
    except OSError as exc:
        raise KorolError(os_error_message(exc, target)) from None
    os.close(fd)
    probe.unlink(missing_ok=True)


def write_text(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically (creating its folder)."""
    with atomic_file(path) as tmp:
        tmp.write_text(text)


def write_csv(path: str | Path, rows: list[dict[str, Any]], fieldnames: list[str]) -> None:
    """Write ``rows`` as CSV with a header (one of ``CSV_HEADERS``) atomically."""
    import csv
    import io

    if ",".join(fieldnames) not in CSV_HEADERS:
        raise ValueError(f"CSV header {fieldnames} is not in korol.atomic.CSV_HEADERS; add it there")

    text = io.StringIO(newline="")
    writer = csv.DictWriter(text, fieldnames=fieldnames)
    writer.writeheader()
    writer.writerows(rows)
    write_text(path, text.getvalue())


def write_npz(path: str | Path, arrays: dict[str, Any]) -> None:
    """Write ``arrays`` as a compressed ``.npz`` atomically, synced to disk before the rename."""
    import io

    import numpy as np

    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    with atomic_file(path) as tmp, open(tmp, "wb") as f:
        f.write(buffer.getvalue())
        f.flush()
        os.fsync(f.fileno())


def write_json(path: str | Path, data: Any, kind: str | None = None, **dumps: Any) -> None:
    """Write ``data`` as JSON (indent 1 unless given) atomically; with ``kind`` (one of
    ``JSON_KINDS``), a stage's output, ``data`` gets korol's marker first (``OUTPUT_MARKER``)."""
    if kind is not None:
        if kind not in JSON_KINDS:
            raise ValueError(f"unknown output kind {kind!r}")
        data = {OUTPUT_MARKER: kind, **{k: v for k, v in data.items() if k != OUTPUT_MARKER}}
    with atomic_file(path) as tmp:
        tmp.write_text(json.dumps(data, **{"indent": 1, **dumps}))
