"""Checkpoints that say when they are corrupt, where they came from, and which code wrote them.

A checkpoint is still a ``torch.save`` of plain data (state dicts, tensors, numbers, strings), so
``torch.load(path, weights_only=True)`` reads it anywhere. ``save_checkpoint`` adds two keys:

* ``korol_checkpoint``: the format version (1);
* ``checksum``: sha256 over the payload's content (every key, every tensor's dtype, shape and
  bytes, every number exactly), checked by ``read_checkpoint``: a flipped byte in a tensor that
  ``torch.load`` still reads is refused instead of planning with garbage.

``provenance(store)`` gives what every method checkpoint records of its training data (the
store's content fingerprint and the demo seeds, which evaluation must not reuse). What a resumed
training must share is in ``korol.methods.korol.train`` (its code is the method's, ``korol.methods._code``).
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import TYPE_CHECKING, Any

from korol.atomic import atomic_file
from korol.errors import KorolError

if TYPE_CHECKING:
    from korol.data.store import Store

__all__ = ["FORMAT_VERSION", "payload_digest", "provenance", "read_checkpoint",
           "save_checkpoint"]

FORMAT_VERSION = 1


def _feed(h: Any, obj: Any, np: Any, torch: Any) -> None:
    if isinstance(obj, torch.Tensor):
        t = obj.detach().cpu().contiguous()
        h.update(f"T{t.dtype}{tuple(t.shape)}".encode())
        h.update(np.ascontiguousarray(t.reshape(-1).view(torch.uint8).numpy()))
    elif isinstance(obj, dict):
        h.update(f"D{len(obj)}".encode())
        for key in sorted(obj, key=lambda k: (type(k).__name__, str(k))):
            _feed(h, key, np, torch)
            _feed(h, obj[key], np, torch)
    elif isinstance(obj, (list, tuple)):
        h.update(f"{'L' if isinstance(obj, list) else 'U'}{len(obj)}".encode())
        for item in obj:
            _feed(h, item, np, torch)
    elif isinstance(obj, bool) or obj is None:
        h.update(f"B{obj}".encode())
    elif isinstance(obj, int):
        h.update(f"I{obj}".encode())
    elif isinstance(obj, float):
        h.update(f"F{obj.hex()}".encode())
    elif isinstance(obj, str):
        data = obj.encode()
        h.update(f"S{len(data)}".encode() + data)
    elif isinstance(obj, bytes):
        h.update(f"Y{len(obj)}".encode() + obj)
    else:
        raise TypeError(f"a checkpoint holds plain data only, not {type(obj).__name__}")


def payload_digest(payload: Any) -> str:
    """Return the sha256 (hex) of a checkpoint payload's content (see the module docstring)."""
    import numpy as np
    import torch

    h = hashlib.sha256()
    _feed(h, payload, np, torch)  # the modules passed down: imported once, not per element
    return h.hexdigest()


def save_checkpoint(path: str | Path, payload: dict[str, Any]) -> None:
    """``torch.save`` ``payload`` with its format version and checksum, atomically."""
    import torch

    import io
    import os

    full = {**payload, "korol_checkpoint": FORMAT_VERSION}
    full["checksum"] = payload_digest(full)
    buffer = io.BytesIO()
    torch.save(full, buffer)  # in memory first: a full disk is then Python's OSError (ENOSPC), not
    # torch's "basic_ios::clear" from inside its zip writer
    with atomic_file(path) as tmp, open(tmp, "wb") as f:  # a failure removes the temporary, the old file stays
        f.write(buffer.getbuffer())
        f.flush()
        os.fsync(f.fileno())


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    line = text[0] if text else type(exc).__name__
    return line if len(line) <= 160 else line[:157] + "..."


def read_checkpoint(path: str | Path, what: str, remedy: str, map_location: Any = "cpu") -> dict[str, Any]:
    """Return a checkpoint's payload after checking its checksum (the two added keys removed).

    ``what`` names the file in errors ("model checkpoint") and ``remedy`` says what to run or
    delete; every failure is a one-line ``KorolError``.
    """
    import torch

    path = Path(path)
    if not path.is_file():
        raise KorolError(f"{path}: {what} not found ({remedy})")
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # torch raises several types for a foreign or broken file
        raise KorolError(f"{path}: not a loadable {what} ({_first_line(exc)}); {remedy}") from None
    if not isinstance(payload, dict) or "checksum" not in payload:
        raise KorolError(f"{path}: a {what} without a checksum (written by an older korol or "
                         f"another program); {remedy}")
    payload = dict(payload)
    checksum = payload.pop("checksum")
    try:
        ok = payload_digest(payload) == checksum
    except TypeError:
        ok = False
    if not ok:
        raise KorolError(f"{path}: {what} is corrupt (its content does not match its checksum); {remedy}")
    payload.pop("korol_checkpoint", None)
    return payload


def provenance(store: Store) -> dict[str, Any]:
    """Return what a checkpoint records of the store it was trained on."""
    return {"store_fingerprint": store.fingerprint,
            "demo_seeds": [int(s) for s in store.episode_seeds]}
