"""Atomic writes: an output is either the finished one or absent, never half written.

Every stage writes through these: a file goes to ``<name>.tmp`` beside it and is renamed over the
target when complete; a folder (a Zarr store, a CAM export) is built as ``.<name>.tmp-<pid>`` and
renamed likewise. On an error the temporary is removed and the old output is left as it was.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

__all__ = ["TMP_SUFFIX", "atomic_dir", "atomic_file", "save_torch", "write_json"]

TMP_SUFFIX = ".tmp"


@contextmanager
def atomic_file(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; it replaces ``path`` when the block completes."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + TMP_SUFFIX)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


@contextmanager
def atomic_dir(path: str | Path) -> Iterator[Path]:
    """Yield an empty temporary folder beside ``path``; it replaces ``path`` (and whatever was
    there) when the block completes."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}{TMP_SUFFIX}-{os.getpid()}")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    try:
        yield tmp
        if path.exists():
            shutil.rmtree(path)
        os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def write_json(path: str | Path, data: Any, **dumps: Any) -> None:
    """Write ``data`` as JSON (indent 1 unless given) atomically."""
    with atomic_file(path) as tmp:
        tmp.write_text(json.dumps(data, **{"indent": 1, **dumps}))


def save_torch(path: str | Path, payload: Any) -> None:
    """``torch.save`` a checkpoint atomically."""
    import torch

    with atomic_file(path) as tmp:
        torch.save(payload, tmp)
