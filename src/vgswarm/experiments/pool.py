"""Local worker processes that an interrupt or an error ends at once.

:func:`process_pool` is a ``spawn`` :class:`~concurrent.futures.ProcessPoolExecutor` whose exit
depends on how the block ends:

* normally (every result collected): the workers are shut down and joined, as usual;
* by an exception (Ctrl-C, a failed trial, a generator closed early): work not started is
  cancelled and the workers are **killed** without waiting for what they run; the caller keeps
  only the results it already has. A graceful shutdown here would wait for the trials in
  flight, and a second Ctrl-C during that wait left the pool half shut down: the interpreter
  then waited at exit, forever, for a worker that never got its stop signal.

Workers ignore SIGINT: a Ctrl-C to the whole process group and a SIGINT to the parent alone
(``kill -INT``, ``timeout -s INT``, schedulers) end a sweep the same way, through the parent;
the sweep commands turn SIGTERM into the same interruption
(:func:`~vgswarm.atomic.sigterm_as_interrupt`).

Workers also end by themselves when the parent dies without ending them (SIGKILL, a crash): on
Linux the kernel kills them at once (``PR_SET_PDEATHSIG``); everywhere, a watchdog thread in
each worker sees the parent gone (its parent process id changes) within
:data:`PARENT_POLL_S` and exits.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import ctypes
import ctypes.util
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from typing import Any

from vgswarm.atomic import deferred_interrupts

# how long to wait for a terminated worker (then SIGKILL) and for the pool's manager thread
_TERMINATE_WAIT_S = 3.0
# how often a worker's watchdog checks that its parent is alive
PARENT_POLL_S = 0.5
_PR_SET_PDEATHSIG = 1  # linux/prctl.h


def _die_with_parent_linux() -> None:
    """Ask the kernel to SIGKILL this process when its parent dies (Linux; else nothing)."""
    if not sys.platform.startswith("linux"):
        return
    with contextlib.suppress(OSError, AttributeError, TypeError):
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)


def _watch_parent(parent_pid: int) -> None:
    """Exit this process as soon as its parent is no longer ``parent_pid`` (it died: the
    orphan is re-parented). Runs in a daemon thread of each worker."""
    while os.getppid() == parent_pid:
        time.sleep(PARENT_POLL_S)
    os._exit(1)  # no clean-up: nothing of a trial in flight is kept anyway


def _init_worker(parent_pid: int | None = None) -> None:
    """Worker initializer: the parent handles Ctrl-C and ends the workers itself; a worker
    whose parent ``parent_pid`` dies exits (module docstring).

    Progress bars in a worker (disabled ones included) get a thread lock: tqdm's default, a
    named semaphore, would be reported as leaked by the resource tracker once a worker is killed.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if parent_pid is not None:
        _die_with_parent_linux()
        if os.getppid() != parent_pid:  # the parent died before the line above
            os._exit(1)
        threading.Thread(
            target=_watch_parent, args=(parent_pid,), name="vgswarm-parent-watchdog", daemon=True
        ).start()
    from tqdm import tqdm

    tqdm.set_lock(threading.RLock())


@contextlib.contextmanager
def process_pool(workers: int) -> Iterator[cf.ProcessPoolExecutor]:
    """A pool of ``workers`` spawned processes (module docstring for how it ends)."""
    ctx = multiprocessing.get_context("spawn")
    before = set(multiprocessing.active_children())
    pool = cf.ProcessPoolExecutor(
        workers, mp_context=ctx, initializer=_init_worker, initargs=(os.getpid(),)
    )
    try:
        yield pool
        pool.shutdown(wait=True)
    except BaseException:
        # a second Ctrl-C must not cut the clean-up short: it is held until the workers are gone
        with deferred_interrupts():
            kill_pool(pool, before)
        raise


def submit_all(
    pool: cf.Executor, fn: Callable[..., Any], calls: Iterable[tuple]
) -> list[cf.Future]:
    """``pool.submit(fn, *args)`` for every call, with Ctrl-C held until all are submitted: a
    submit cut short (a worker being started) leaves the pool in a state no shutdown cleans up."""
    with deferred_interrupts():
        return [pool.submit(fn, *args) for args in calls]


def kill_pool(pool: cf.ProcessPoolExecutor, before: set | frozenset = frozenset()) -> None:
    """Cancel what ``pool`` has not started and kill its workers; return once they are gone.

    ``before``: the :func:`multiprocessing.active_children` from before the pool was made; any
    child started since is treated as a worker (one whose start was interrupted is not yet in
    the pool's own table).
    """
    manager = getattr(pool, "_executor_manager_thread", None)
    workers = list((getattr(pool, "_processes", None) or {}).values())
    # shut down first: the manager thread then drops the cancelled work before it sees the
    # workers die (and marks only the running futures as broken)
    pool.shutdown(wait=False, cancel_futures=True)
    strays = [p for p in multiprocessing.active_children() if p not in before]
    procs = list(dict.fromkeys([*workers, *strays]))
    for p in procs:
        with contextlib.suppress(OSError, ValueError, AttributeError):
            p.terminate()
    deadline = time.monotonic() + _TERMINATE_WAIT_S
    for p in procs:
        with contextlib.suppress(OSError, ValueError, AttributeError):
            p.join(max(0.0, deadline - time.monotonic()))
            if p.is_alive():
                p.kill()
                p.join(1.0)
    if manager is not None and manager.is_alive():
        manager.join(_TERMINATE_WAIT_S)
