"""Safe writes: an output is either the finished one or the old one, never half written, and a
stage replaces only what it made.

Every stage writes through these:

* a file goes to ``<name>.tmp`` beside it and is renamed over the target when complete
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
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from korol.errors import KorolError

__all__ = ["TMP_SUFFIX", "atomic_dir", "atomic_file", "check_writable", "write_csv", "write_json", "write_text"]

TMP_SUFFIX = ".tmp"


@contextmanager
def atomic_file(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; it replaces ``path`` when the block completes."""
    path = Path(path)
    if path.is_dir():
        raise KorolError(f"{path}: is a folder, expected a file path; pass another path")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + TMP_SUFFIX)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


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
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    shutil.rmtree(old, ignore_errors=True)


def _is_kind(path: Path, kind: str) -> bool:
    """Return whether the existing file ``path`` is an output of ``kind`` (what may replace it)."""
    import zipfile

    if kind in ("checkpoint", "npz"):  # torch.save and numpy's savez write zip archives
        return zipfile.is_zipfile(path)
    if kind in ("json", "csv"):
        try:
            text = path.read_text()
        except (OSError, UnicodeDecodeError):
            return False
        if kind == "csv":
            return True
        try:
            return isinstance(json.loads(text), dict)
        except ValueError:
            return False
    raise ValueError(kind)


def check_writable(*, checkpoints: tuple[str | Path | None, ...] = (), json_files: tuple[str | Path | None, ...] = (),
                   csv_files: tuple[str | Path | None, ...] = (), folders: tuple[str | Path | None, ...] = (),
                   npz_files: tuple[str | Path | None, ...] = ()) -> None:
    """Raise ``KorolError`` before any work if an output could not be written, or would replace
    a file of another kind: an existing checkpoint path must hold a torch checkpoint (a zip
    archive), a JSON path a JSON object, a CSV path text; a folder is refused where a file goes
    and the other way round. ``None`` entries are skipped; nothing is created."""
    targets = [(p, kind) for kind, group in (("checkpoint", checkpoints), ("json", json_files),
                                              ("csv", csv_files), ("folder", folders), ("npz", npz_files))
               for p in group]
    for target, kind in targets:
        if target is None:
            continue
        target = Path(target)
        is_dir = kind == "folder"
        if not is_dir and target.is_file() and not _is_kind(target, kind):
            raise KorolError(f"{target}: exists and is not a {kind} file; refusing to replace it "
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
        if not os.access(parent, os.W_OK | os.X_OK) or (target.exists() and not os.access(target, os.W_OK)):
            raise KorolError(f"{target}: not writable (permission denied in {parent}); pass another path")


def write_text(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically (creating its folder)."""
    with atomic_file(path) as tmp:
        tmp.write_text(text)


def write_csv(path: str | Path, rows: list[dict[str, Any]], fieldnames: list[str]) -> None:
    """Write ``rows`` as CSV with a header atomically."""
    import csv
    import io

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


def write_json(path: str | Path, data: Any, **dumps: Any) -> None:
    """Write ``data`` as JSON (indent 1 unless given) atomically."""
    with atomic_file(path) as tmp:
        tmp.write_text(json.dumps(data, **{"indent": 1, **dumps}))
