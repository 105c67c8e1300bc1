"""Work shared by the threads of one process: `share(n_tasks, task)` runs task(i, workspace) for every i on the
calling thread and up to `THREADS - 1` helper threads, and `workspace()` lends per-thread scratch arrays.

The helpers are started once and wait for work (starting a thread costs ~50 us, and a signal frame shares
work twice: the cube's blocks of chirps, then its blocks of range rows). numpy, scipy and the compiled kernels
release the GIL in the heavy steps. Which thread runs which task depends on the scheduling,
so a task's result must not: the callers give each task its own output and its own random generator.
"""

from __future__ import annotations

import contextlib
import os
import queue
import threading
from collections.abc import Callable, Iterator

import numpy as np

#: Threads that share a job (the caller's included).
THREADS = max(1, min(4, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1))


class Workspace:
    """Scratch arrays reused between calls (a fresh multi-megabyte array costs page faults, and numpy's
    huge-page zeroing, on every call: more than the arithmetic done in it). One worker uses one at a time:
    `workspace()` lends one from a pool."""

    def __init__(self) -> None:
        self.arrays: dict[tuple, np.ndarray] = {}

    def flat(self, name: str, size: int, dtype: type) -> np.ndarray:
        """The first `size` elements of a 1-D scratch array (contiguous, contents undefined)."""
        key = (name, np.dtype(dtype).str)
        arr = self.arrays.get(key)
        if arr is None or arr.size < size:
            arr = self.arrays[key] = np.zeros(size, dtype)
        return arr[:size]


class _Helpers:
    """Daemon threads that run the callables put on one queue, one at a time each."""

    def __init__(self) -> None:
        self.jobs: queue.SimpleQueue[Callable[[], None]] = queue.SimpleQueue()
        self.threads: list[threading.Thread] = []
        self.lock = threading.Lock()

    def ensure(self, n: int) -> None:
        with self.lock:
            while len(self.threads) < n:
                thread = threading.Thread(target=self._run, name=f"radar-helper-{len(self.threads)}", daemon=True)
                thread.start()
                self.threads.append(thread)

    def _run(self) -> None:
        while True:
            self.jobs.get()()


_POOL: list[Workspace] = []
_POOL_LOCK = threading.Lock()
_HELPERS = _Helpers()


def _after_fork_in_child() -> None:
    # a forked child has only the forking thread: no helpers, and locks another thread may have held
    global _POOL, _POOL_LOCK, _HELPERS
    _POOL, _POOL_LOCK, _HELPERS = [], threading.Lock(), _Helpers()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_after_fork_in_child)


@contextlib.contextmanager
def workspace() -> Iterator[Workspace]:
    with _POOL_LOCK:
        ws = _POOL.pop() if _POOL else Workspace()
    try:
        yield ws
    finally:
        with _POOL_LOCK:
            _POOL.append(ws)


def share(n_tasks: int, task: Callable[[int, Workspace], None]) -> None:
    """Run task(i, workspace) for i = 0 .. n_tasks - 1 on up to `THREADS` threads, each task once; an exception
    in any of them stops the others' next tasks and is re-raised here.

    The caller works too and returns once every task is done; a helper still busy with another job when this
    one ends never joins it (so a task may call `share` itself, and concurrent callers do not wait on each
    other's helpers)."""
    lock = threading.Lock()
    done = threading.Condition(lock)
    state = {"next": 0, "started": 0, "finished": 0, "closed": False}
    failure: list[BaseException] = []

    def worker() -> None:
        with workspace() as ws:
            while True:
                with lock:
                    i = state["next"]
                    state["next"] += 1
                if i >= n_tasks:
                    return
                task(i, ws)

    def helper() -> None:
        with lock:
            if state["closed"]:
                return
            state["started"] += 1
        try:
            worker()
        except BaseException as exc:  # re-raised in the calling thread
            failure.append(exc)
            with lock:
                state["next"] = n_tasks
        finally:
            with lock:
                state["finished"] += 1
                done.notify()

    n_helpers = min(THREADS, n_tasks) - 1
    if n_helpers > 0:
        _HELPERS.ensure(n_helpers)
        for _ in range(n_helpers):
            _HELPERS.jobs.put(helper)
    try:
        worker()
    except BaseException:
        with lock:
            state["next"] = n_tasks
        raise
    finally:
        with lock:
            state["closed"] = True
            while state["finished"] < state["started"]:
                done.wait()
    if failure:
        raise failure[0]
