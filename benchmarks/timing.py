"""The one timing rule of every benchmark: the median wall time of repeated calls."""

from __future__ import annotations

import statistics
import time
from typing import Callable


def median_ms(fn: Callable[[], object], repeats: int, warmup: int = 0) -> float:
    """Median wall-clock time of `fn()` over `repeats` calls (after `warmup` untimed ones), in ms."""
    return statistics.median(interleaved_ms({"fn": fn}, repeats, warmup)["fn"])


def interleaved_ms(fns: dict[str, Callable[[], object]], repeats: int, warmup: int = 1) -> dict[str, list[float]]:
    """Wall times (ms) of each of `fns`, called in turn `repeats` times (after `warmup` untimed rounds), so that
    every round sees the same machine: on a shared CPU whose speed drifts, the ratio of two functions is best
    taken round by round (`median_ratio`)."""
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats!r}")
    if warmup < 0:
        raise ValueError(f"warmup must be >= 0, got {warmup!r}")
    times: dict[str, list[float]] = {name: [] for name in fns}
    for k in range(warmup + repeats):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            if k >= warmup:
                times[name].append(1e3 * (time.perf_counter() - t0))
    return times


def median_ratio(times: dict[str, list[float]], num: str, den: str) -> float:
    """Median over rounds of times[num] / times[den] (from `interleaved_ms`)."""
    return statistics.median(a / b for a, b in zip(times[num], times[den], strict=True))


def format_cases(rows: list[tuple[str, float, str]], ratio_header: str = "ratio") -> str:
    """A table of (case, median, ratio) rows, the shape of `precrash bench policies` and `bench study`."""
    w = max(len(r[0]) for r in rows)
    rw = max(len(ratio_header), 7) + 1
    lines = [f"{'case':{w}s} {'median':>10s} {ratio_header:>{rw}s}"]
    lines += [f"{name:{w}s} {value:10.1f} {ratio:>{rw}s}" for name, value, ratio in rows]
    return "\n".join(lines)
