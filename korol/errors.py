"""The one exception type that the command line turns into a one-line message, and the one line
that a failure of the machine (an ``OSError``: permissions, a full disk, a read-only filesystem)
becomes."""

from __future__ import annotations

import errno

__all__ = ["KorolError", "os_error_message"]


class KorolError(Exception):
    """Bad input or state that the user can fix; the message says what to change."""


_REMEDIES = {
    errno.EACCES: "pass a path you may write, or change the folder's permissions",
    errno.EPERM: "pass a path you may write, or change the folder's permissions",
    errno.ENOSPC: "free space on that filesystem, or pass a path on another one",
    errno.EDQUOT: "free space within your quota, or pass a path on another filesystem",
    errno.EROFS: "the filesystem is mounted read-only; pass a path on a writable one",
    errno.ENOENT: "a folder on that path does not exist; create it or pass another path",
    errno.ENOTDIR: "a part of that path is a file, not a folder; pass another path",
    errno.EISDIR: "that path is a folder; pass a file path",
}


def os_error_message(exc: OSError, path: object = None) -> str:
    """Return ``<path>: <what>; <what to do>`` for an ``OSError`` (the path from the error unless
    given)."""
    where = path if path is not None else (exc.filename if exc.filename is not None else "")
    what = exc.strerror or type(exc).__name__
    remedy = _REMEDIES.get(exc.errno, "check the path and the filesystem, then run again")
    return f"{where}: {what.lower()}; {remedy}" if where != "" else f"{what.lower()}; {remedy}"
