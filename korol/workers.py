"""Fan-out for demo generation and evaluation: the same results from one process, a local pool
or a Ray cluster, errors as in the serial run, no orphans.

``fan_out(fn, items, setup=..., workers=n, backend=...)`` yields ``fn(*item)`` for every item, in
the items' order, from worker processes that each ran ``setup(*setup_args)`` once (an env, a
renderer, a model). Backends:

* ``local`` (the default): this process when ``workers`` is 1, else a ``WorkerPool`` of
  ``workers`` spawned processes;
* ``ray``: ``workers`` Ray actors of one CPU each, on the cluster named by ``RAY_ADDRESS``, or on
  a local one started on the loopback address for the rest of the process. The cluster's nodes must import
  the same korol (install it there); MuJoCo's and korol's environment variables travel with the
  actors.

The backend is ``KOROL_FANOUT`` (``local`` or ``ray``) unless a caller names one: it says where
the work runs, not what it computes, so it is not a DVC parameter. Every backend runs torch and
numpy's BLAS with one thread in its workers (the serial run too, for the duration of the call):
sums in another order differ in the last bits, so this is what makes the results equal case by
case, to the bit, whichever backend and worker count ran them.

``WorkerPool`` wraps a ``ProcessPoolExecutor`` whose workers are forked on Linux. A parent that
has made a GL context must not fork (a forked child inherits the driver's state): its workers fork
from a forkserver instead, a fresh process started once that imports torch, numpy and MuJoCo and
makes no context; other platforms spawn. A forked worker inherits the parent's imports: an
evaluate stage, which opens two pools, measured 13.3 s spawned and 8.0 s forked (door, mean-plan,
two runs each, 2-core CPU), with the same results case by case. After a GL context, spawned
workers import torch each time: with a training on the other core, five test files that open
such pools took 218 s spawned and 182 s from the forkserver; on an idle machine 114.7 and 113.9 s
(the 2-core CPU). The pool also makes sure that

* an error raised while a worker sets itself up (a missing policy file, a bad model) does not
  break the pool with a logged traceback: it is kept and raised by the worker's first task, so
  the parent re-raises the same ``KorolError`` the serial run gives (one line, exit code 2);
* the first error cancels the tasks not yet started instead of running them all;
* a worker dies with its parent: on Linux ``PR_SET_PDEATHSIG`` sends it SIGKILL when the parent
  is gone (even after ``kill -9``), elsewhere a thread polls the parent's pid.
"""

from __future__ import annotations

import atexit
import itertools
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from typing import Any

from korol.errors import KorolError

__all__ = ["BACKENDS", "WorkerPool", "fan_out", "resolve_backend", "start_method"]

BACKENDS = ("local", "ray")
# environment variables a Ray actor gets from the caller (rendering, expert policies, tracking)
_FORWARDED_ENV = ("MUJOCO_GL", "PYOPENGL_PLATFORM", "EGL_DEVICE_ID", "KOROL_DAPG_DIR", "KOROL_TRACKING",
                  "PYTHONPATH")

_SETUP_ERROR: list[BaseException] = []


def _die_with_parent(parent_pid: int) -> None:
    """End this worker when ``parent_pid`` (the process that opened the pool) ends: on Linux the
    kernel's ``PR_SET_PDEATHSIG``; a forkserver's worker, whose parent is the server (which outlives
    the pool's process while its workers run), polls that pid, and other platforms poll their parent."""
    linux = sys.platform.startswith("linux")
    if linux and os.getppid() == parent_pid:
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
        if os.getppid() != parent_pid:  # the parent went before the signal was armed
            os._exit(1)
        return

    def gone() -> bool:
        return not _alive(parent_pid) if linux else os.getppid() != parent_pid

    def watch() -> None:
        while not gone():
            time.sleep(0.5)
        os._exit(1)

    if gone():
        os._exit(1)
    threading.Thread(target=watch, daemon=True).start()


def _alive(pid: int) -> bool:
    """Whether process ``pid`` exists (POSIX: signal 0)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _setup(parent_pid: int, environ: dict[str, str] | None, initializer: Callable[..., None],
           initargs: tuple[Any, ...]) -> None:
    _die_with_parent(parent_pid)
    if environ is not None:  # a forkserver's worker: the pool's environment now, not the server's at its start
        os.environ.clear()
        os.environ.update(environ)
    try:
        initializer(*initargs)
    except Exception as exc:  # kept for the first task: the parent sees it as the serial run would
        _SETUP_ERROR.append(exc)


def _pin_one_thread() -> Callable[[], None]:
    """Put torch and numpy's BLAS on one thread; return what puts the caller's counts back."""
    import torch
    from threadpoolctl import threadpool_limits

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    blas = threadpool_limits(1)

    def restore() -> None:
        blas.restore_original_limits()
        torch.set_num_threads(before)

    return restore


def _one_thread_setup(setup: Callable[..., None], setup_args: tuple[Any, ...],
                      teardown: Callable[[], None] | None) -> None:
    """A worker process's set-up: one thread for the rest of the process, ``setup``, ``teardown``
    at exit (after ``setup`` made its GL context, so that ours runs before the context's own one)."""
    _pin_one_thread()
    setup(*setup_args)
    if teardown is not None:
        atexit.register(teardown)


def _call(fn: Callable[..., Any], args: tuple[Any, ...]) -> Any:
    if _SETUP_ERROR:
        raise _SETUP_ERROR[0]
    return fn(*args)


def start_method() -> str:
    """``fork`` on Linux unless this process has made a GL context (``korol.tasks.render``), then
    ``forkserver``; ``spawn`` elsewhere."""
    render = sys.modules.get("korol.tasks.render")
    rendered = render is not None and render.made_contexts() > 0
    if not sys.platform.startswith("linux"):
        return "spawn"
    return "forkserver" if rendered else "fork"


def _context(method: str) -> multiprocessing.context.BaseContext:
    """The start method's context; the forkserver imports the heavy modules once, and each worker
    forks from it with them (and gets the parent's ``sys.path`` and main module, as spawned ones)."""
    ctx = multiprocessing.get_context(method)
    if method == "forkserver":
        ctx.set_forkserver_preload(["korol.workers", "torch", "numpy", "mujoco"])
    return ctx


class WorkerPool:
    """``with WorkerPool(n, init, args) as pool: pool.submit(fn, *args)``; see the module docstring."""

    def __init__(self, workers: int, initializer: Callable[..., None], initargs: tuple[Any, ...]) -> None:
        method = start_method()
        self._pool = ProcessPoolExecutor(
            workers, mp_context=_context(method), initializer=_setup,
            initargs=(os.getpid(), dict(os.environ) if method == "forkserver" else None, initializer, initargs))

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future:
        return self._pool.submit(_call, fn, args)

    def __enter__(self) -> WorkerPool:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        # on an error, drop the queued tasks; the running ones finish (seconds each)
        self._pool.shutdown(wait=True, cancel_futures=exc_type is not None)


def resolve_backend(backend: str | None = None) -> str:
    """Return ``backend``, else ``$KOROL_FANOUT``, else ``local``; one-line error if unknown."""
    name = backend or os.environ.get("KOROL_FANOUT") or "local"
    if name not in BACKENDS:
        source = "--backend" if backend else "KOROL_FANOUT"
        raise KorolError(f"{source} {name!r}: expected one of {', '.join(BACKENDS)}")
    return name


def fan_out(fn: Callable[..., Any], items: Iterable[tuple[Any, ...]], *, setup: Callable[..., None],
            setup_args: tuple[Any, ...] = (), teardown: Callable[[], None] | None = None,
            workers: int = 1, backend: str | None = None) -> Iterator[Any]:
    """Yield ``fn(*item)`` for each of ``items`` in order; see the module docstring.

    At most ``2 * workers`` items are in flight (``workers`` on Ray), so a consumer that stops
    early (demo generation once it has enough successes) leaves the rest unstarted; closing the
    generator drops the queued ones (Ray: kills the actors).
    """
    name = resolve_backend(backend)
    if workers < 1:
        raise KorolError(f"workers {workers}: expected 1 or more")
    if name == "ray":
        yield from _fan_out_ray(fn, items, setup, setup_args, workers)  # teardown: the actors are killed
    elif workers == 1:
        yield from _fan_out_serial(fn, items, setup, setup_args, teardown)
    else:
        with WorkerPool(workers, _one_thread_setup, (setup, setup_args, teardown)) as pool:
            yield from _ordered(lambda item: pool.submit(fn, *item), Future.result, Future.cancel,
                                items, 2 * workers)


def _ordered(submit: Callable[[Any], Any], result: Callable[[Any], Any], cancel: Callable[[Any], Any],
             items: Iterable[Any], in_flight: int) -> Iterator[Any]:
    """Keep ``in_flight`` submissions going and yield their results in submission order."""
    pending: deque[Any] = deque()
    queue = iter(items)
    try:
        while True:
            while len(pending) < in_flight:
                item = next(queue, None)
                if item is None:
                    break
                pending.append(submit(item))
            if not pending:
                return
            yield result(pending.popleft())
    finally:
        for handle in pending:
            cancel(handle)


def _fan_out_serial(fn, items, setup, setup_args, teardown) -> Iterator[Any]:
    restore = _pin_one_thread()  # as in a worker, for the duration of the call
    try:
        setup(*setup_args)
        try:
            for item in items:
                yield fn(*item)
        finally:
            if teardown is not None:
                teardown()
    finally:
        restore()


# --- Ray -----------------------------------------------------------------------------------------
class _RayWorker:
    """One actor: ``setup`` once (its error kept for the first task, as in ``WorkerPool``)."""

    def __init__(self, setup, setup_args) -> None:
        self.error: BaseException | None = None
        try:
            _one_thread_setup(setup, setup_args, None)
        except Exception as exc:
            self.error = exc

    def run(self, fn, args):
        if self.error is not None:
            raise self.error
        return fn(*args)


def _start_ray(workers: int) -> None:
    """Connect to ``$RAY_ADDRESS``, or start a loopback cluster that lives as long as this process
    (so a stage's second fan-out reuses it); refuse more workers than the cluster has CPUs."""
    try:
        import ray
    except ImportError as exc:
        raise KorolError("the ray backend needs Ray: pip install 'ray==2.60.0' (or unset KOROL_FANOUT)") from exc
    if not ray.is_initialized():
        env = {k: os.environ[k] for k in _FORWARDED_ENV if k in os.environ}
        options = dict(runtime_env={"env_vars": env}, log_to_driver=False, logging_level="error")
        address = os.environ.get("RAY_ADDRESS")
        try:
            if address:
                ray.init(address=address, **options)
            else:  # a cluster of our own on the loopback address
                ray.init(num_cpus=max(workers, os.cpu_count() or 1), include_dashboard=False,
                         _node_ip_address="127.0.0.1", object_store_memory=512 * 2**20, **options)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            where = f"RAY_ADDRESS={address}" if address else "a local Ray cluster"
            raise KorolError(f"cannot start or reach {where}: {str(exc).splitlines()[0]}") from exc
        atexit.register(ray.shutdown)
    cpus = int(ray.cluster_resources().get("CPU", 0))
    if workers > cpus:
        raise KorolError(f"{workers} workers asked of a Ray cluster with {cpus} CPUs: pass --workers {cpus} "
                         "or fewer (or add nodes)")


def _ray_result(ref: Any) -> Any:
    import ray

    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError as err:  # the worker's own exception, as the serial run raises it
        cause = getattr(err, "cause", None)
        if isinstance(cause, BaseException):
            raise cause from None
        raise KorolError(f"a Ray worker failed: {str(err).splitlines()[0]}") from None
    except ray.exceptions.RayActorError as err:
        raise KorolError(f"a Ray worker died (out of memory, or its node went): {str(err).splitlines()[0]}") from None


def _fan_out_ray(fn, items, setup, setup_args, workers: int) -> Iterator[Any]:
    import ray

    _start_ray(workers)
    actor_class = ray.remote(num_cpus=1, max_restarts=0)(_RayWorker)
    actors = [actor_class.remote(setup, setup_args) for _ in range(workers)]  # teardown: ray.kill
    # one item in flight per actor, results taken in order: item i's actor is free again once
    # item i - workers was taken, and that is the same actor, so round robin keeps every actor busy
    turn = itertools.count()

    def submit(item: tuple[Any, ...]) -> Any:
        return actors[next(turn) % workers].run.remote(fn, item)

    try:
        # an unfinished task is not cancelled: the actors are killed at the end, whatever they run
        # (ray.cancel of a running actor task made the next call on that actor wait ~30 s)
        yield from _ordered(submit, _ray_result, lambda ref: None, items, workers)
    finally:
        for actor in actors:
            ray.kill(actor)  # its process ends: the renderer goes with it, no teardown to run
