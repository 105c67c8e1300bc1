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


def ordered_map(fn: Callable[[T], R], tasks: Iterable[T], workers: int) -> Iterator[R]:
    """`fn(task)` for every task, yielded in task order; on `workers` spawned processes (in-process for 1).

    At most IN_FLIGHT_PER_WORKER tasks per worker are queued, so memory stays bounded for long
    task lists; an exception in a task is raised here and cancels what is still queued.
    """
    if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
        raise ValueError(f"workers must be an int >= 1, got {workers!r}")
    if workers == 1:
        for t in tasks:
            yield fn(t)
        return
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init,
                             initargs=(os.getpid(),)) as pool:
        pending: deque[Future] = deque()
        it = iter(tasks)
        try:
            for t in itertools.islice(it, workers * IN_FLIGHT_PER_WORKER):
                pending.append(pool.submit(fn, t))
            while pending:
                result = pending.popleft().result()
                nxt = next(it, _END)
                if nxt is not _END:
                    pending.append(pool.submit(fn, nxt))
                yield result
        finally:
            for f in pending:
                f.cancel()
