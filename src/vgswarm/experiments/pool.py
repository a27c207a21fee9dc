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
(``kill -INT``, ``timeout -s INT``, schedulers) end a sweep the same way, through the parent.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import multiprocessing
import signal
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from typing import Any

from vgswarm.atomic import deferred_interrupts

# how long to wait for a terminated worker (then SIGKILL) and for the pool's manager thread
_TERMINATE_WAIT_S = 3.0


def _init_worker() -> None:
    """Worker initializer: the parent handles Ctrl-C and ends the workers itself.

    Progress bars in a worker (disabled ones included) get a thread lock: tqdm's default, a
    named semaphore, would be reported as leaked by the resource tracker once a worker is killed.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from tqdm import tqdm

    tqdm.set_lock(threading.RLock())


@contextlib.contextmanager
def process_pool(workers: int) -> Iterator[cf.ProcessPoolExecutor]:
    """A pool of ``workers`` spawned processes (module docstring for how it ends)."""
    ctx = multiprocessing.get_context("spawn")
    before = set(multiprocessing.active_children())
    pool = cf.ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker)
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
