"""Where a batch's tasks run: a process pool on this machine, a ``dask.distributed``
``LocalCluster``, or a running dask scheduler (``tcp://HOST:PORT``).

All three are a ``concurrent.futures.Executor`` to :func:`compare.fleet.batch.run_batch`
(a dask client's :meth:`~distributed.Client.get_executor`), so the same tasks go everywhere.
dask is imported only for a scheduler (the optional ``dask`` extra).
"""

from __future__ import annotations

import concurrent.futures as cf
import ctypes
import multiprocessing
import os
import signal
import sys
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass

from agrinav.errors import InputError

__all__ = ["LOCAL_CLUSTER", "Workers", "default_workers", "open_executor"]

LOCAL_CLUSTER = "local"
"""``--scheduler local``: a dask LocalCluster on this machine."""


@dataclass(frozen=True)
class Workers:
    """An executor, how many tasks to keep in flight, and what it is (for the summary)."""

    executor: cf.Executor
    max_in_flight: int
    description: str


def default_workers() -> int:
    """The cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def _dask():
    try:
        import distributed
    except ImportError:
        raise InputError("--scheduler needs dask.distributed: install agrinav's 'dask' "
                         "extra (pip install 'agrinav[dask]')") from None
    return distributed


_PR_SET_PDEATHSIG = 1  # linux/prctl.h


def die_with_parent() -> None:
    """A pool worker's initializer: on Linux, the kernel sends the worker SIGTERM when the
    batch process that started it ends, however it ends (SIGTERM or SIGKILL to that process
    alone left its workers running a run nobody would collect). Elsewhere a no-op."""
    if not sys.platform.startswith("linux"):
        return
    with suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM))
    if os.getppid() == 1:  # the parent ended before the request took effect
        os._exit(1)


@contextmanager
def open_executor(workers: int, scheduler: str | None = None) -> Iterator[Workers]:
    """The executor of a batch, shut down on exit (pending tasks cancelled).

    Args:
        workers: processes on this machine (a pool's, or a LocalCluster's with
            ``scheduler='local'``); ignored for a running scheduler.
        scheduler: None (a process pool), ``'local'`` (a dask LocalCluster) or a running
            scheduler's address (``tcp://HOST:PORT``).

    Raises:
        InputError: ``workers`` below 1, dask missing, or the scheduler cannot be reached.
    """
    if workers < 1:
        raise InputError(f"--workers must be at least 1, got {workers}")
    if scheduler is None:
        # spawn: a worker never inherits a forked copy of threads (GTSAM's, matplotlib's)
        # (the pool is started from this thread: a worker's parent-death signal follows the
        # thread that forked it)
        pool = cf.ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                                      initializer=die_with_parent)
        try:
            yield Workers(pool, 2 * workers, f"{workers} local processes")
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
        return
    distributed = _dask()
    cluster = None
    try:
        if scheduler == LOCAL_CLUSTER:
            cluster = distributed.LocalCluster(n_workers=workers, threads_per_worker=1,
                                               processes=True, dashboard_address=None)
            client = distributed.Client(cluster)
            where = f"a dask LocalCluster of {workers} workers"
        else:
            client = distributed.Client(scheduler, timeout="30s")
            where = f"the dask scheduler {scheduler}"
    except (OSError, TimeoutError) as exc:
        if cluster is not None:
            cluster.close()
        raise InputError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
    try:
        threads = sum(client.nthreads().values()) or workers
        yield Workers(client.get_executor(pure=False), 2 * threads, where)
    finally:
        with suppress(Exception):
            client.close()
        if cluster is not None:
            with suppress(Exception):
                cluster.close()
