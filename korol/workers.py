"""Worker processes for demo generation and evaluation: errors as in the serial run, no orphans.

``WorkerPool`` wraps a spawn-context ``ProcessPoolExecutor`` so that

* an error raised while a worker sets itself up (a missing policy file, a bad model) does not
  break the pool with a logged traceback: it is kept and raised by the worker's first task, so
  the parent re-raises the same ``KorolError`` the serial run gives (one line, exit code 2);
* the first error cancels the tasks not yet started instead of running them all;
* a worker dies with its parent: on Linux ``PR_SET_PDEATHSIG`` sends it SIGKILL when the parent
  is gone (even after ``kill -9``), elsewhere a thread polls the parent's pid.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from typing import Any

__all__ = ["WorkerPool"]

_SETUP_ERROR: list[BaseException] = []


def _die_with_parent(parent_pid: int) -> None:
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
    else:
        def watch() -> None:
            while os.getppid() == parent_pid:
                time.sleep(0.5)
            os._exit(1)

        threading.Thread(target=watch, daemon=True).start()
    if os.getppid() != parent_pid:  # the parent went before the signal was armed
        os._exit(1)


def _setup(parent_pid: int, initializer: Callable[..., None], initargs: tuple[Any, ...]) -> None:
    _die_with_parent(parent_pid)
    try:
        initializer(*initargs)
    except Exception as exc:  # kept for the first task: the parent sees it as the serial run would
        _SETUP_ERROR.append(exc)


def _call(fn: Callable[..., Any], args: tuple[Any, ...]) -> Any:
    if _SETUP_ERROR:
        raise _SETUP_ERROR[0]
    return fn(*args)


class WorkerPool:
    """``with WorkerPool(n, init, args) as pool: pool.submit(fn, *args)``; see the module docstring."""

    def __init__(self, workers: int, initializer: Callable[..., None], initargs: tuple[Any, ...]) -> None:
        self._pool = ProcessPoolExecutor(
            workers, mp_context=multiprocessing.get_context("spawn"), initializer=_setup,
            initargs=(os.getpid(), initializer, initargs))

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future:
        return self._pool.submit(_call, fn, args)

    def __enter__(self) -> WorkerPool:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        # on an error, drop the queued tasks; the running ones finish (seconds each)
        self._pool.shutdown(wait=True, cancel_futures=exc_type is not None)
