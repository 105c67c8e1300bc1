"""Ordered process pools for per-episode work (perception banks, studies).

Results come back in task order whatever the worker count, and every task runs on one
BLAS / OpenMP thread (and one torch thread where a perceiver uses torch), in the pool
and in-process alike, so a result does not depend on how many workers computed it.
"""

from __future__ import annotations

import contextlib
import itertools
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections import deque
from concurrent.futures import Future, ProcessPoolExecutor
from typing import Callable, Iterable, Iterator, TypeVar

T = TypeVar("T")
R = TypeVar("R")

IN_FLIGHT_PER_WORKER = 4
PARENT_POLL_S = 0.5
_END = object()


def _worker_init(parent_pid: int) -> None:
    """In each worker: exit when the parent is gone (a `kill -9` of the command must not leave workers,
    and with them the resource tracker, running), and leave Ctrl-C to the parent, which shuts the pool
    down in order."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


@contextlib.contextmanager
def single_threaded(torch: bool = False) -> Iterator[None]:
    """One BLAS / OpenMP thread (and one torch thread if `torch`) inside the block, restored after."""
    from threadpoolctl import threadpool_limits

    previous = None
    if torch:
        import torch as _torch

        previous = _torch.get_num_threads()
        _torch.set_num_threads(1)
    try:
        with threadpool_limits(limits=1):
            yield
    finally:
        if previous is not None:
            sys.modules["torch"].set_num_threads(previous)


class OrderedPool:
    """A pool of `workers` spawned processes (in-process for 1) that maps task lists in order; one pool
    serves several `map` calls, so a job of several phases starts its workers once."""

    def __init__(self, workers: int) -> None:
        if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
            raise ValueError(f"workers must be an int >= 1, got {workers!r}")
        self.workers = workers
        self._pool: ProcessPoolExecutor | None = None

    def __enter__(self) -> "OrderedPool":
        return self  # the workers start with the first task

    def __exit__(self, *exc: object) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def map(self, fn: Callable[[T], R], tasks: Iterable[T]) -> Iterator[R]:
        """`fn(task)` for every task, yielded in task order. At most IN_FLIGHT_PER_WORKER tasks per worker
        are queued, so memory stays bounded for long task lists; an exception in a task is raised here and
        cancels what is still queued."""
        it = iter(tasks)
        if self.workers == 1:
            for t in it:
                yield fn(t)
            return
        first = next(it, _END)
        if first is _END:
            return
        it = itertools.chain([first], it)
        if self._pool is None:
            self._pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=multiprocessing.get_context("spawn"),
                                             initializer=_worker_init, initargs=(os.getpid(),))
        pending: deque[Future] = deque()
        try:
            for t in itertools.islice(it, self.workers * IN_FLIGHT_PER_WORKER):
                pending.append(self._pool.submit(fn, t))
            while pending:
                result = pending.popleft().result()
                nxt = next(it, _END)
                if nxt is not _END:
                    pending.append(self._pool.submit(fn, nxt))
                yield result
        finally:
            for f in pending:
                f.cancel()


def ordered_map(fn: Callable[[T], R], tasks: Iterable[T], workers: int) -> Iterator[R]:
    """`fn(task)` for every task, yielded in task order; on `workers` spawned processes (in-process for 1),
    see `OrderedPool.map`."""
    with OrderedPool(workers) as pool:
        yield from pool.map(fn, tasks)
