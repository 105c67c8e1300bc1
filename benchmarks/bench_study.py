"""Study speed: episodes/s of one study cell through its perception bank against the same cell live, and
a whole (small) study with 1 and 2 workers.

Run: `precrash bench study` or `python -m benchmarks.bench_study`. Medians over repeats; the cell ratios
are against the live cell, the worker ratio against 1 worker, each measured in the same process.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time

from benchmarks.timing import format_cases

ENV = "PreCrash-Mixed-v0"


def cell_episodes_per_second(perception: str, episodes: int, repeats: int) -> tuple[float, float]:
    """(live, through the bank) episodes/s of the TTC rule on `episodes` seeds; the bank is built first
    (its cost is the live perception, paid once per group and shared by every policy of it)."""
    from policies.evaluate import run_episodes
    from policies.registry import load_policy
    from policies.study import evaluate_chunk
    from precrash_env.bank import build_bank

    seeds = list(range(episodes))
    config = {"perception": perception, "sensor": "srr", "fidelity": "detection"}
    with tempfile.TemporaryDirectory() as tmp:
        bank = os.path.join(tmp, "b.h5")
        build_bank(ENV, config, 0, episodes, bank, workers=1, progress=False)
        live, replay = [], []
        for _ in range(repeats):
            t0 = time.perf_counter()
            run_episodes(ENV, load_policy("ttc"), seeds=seeds, config=config, progress=False)
            live.append(episodes / (time.perf_counter() - t0))
            t0 = time.perf_counter()
            evaluate_chunk(ENV, {**config, "bank": bank}, "ttc", seeds)
            replay.append(episodes / (time.perf_counter() - t0))
    return statistics.median(live), statistics.median(replay)


def study_episodes_per_second(workers: int, episodes: int) -> float:
    """Cell-episodes/s of a fresh study (Mixed; oracle and standard; ttc and idle) from start to tables."""
    from policies.study import StudyGrid, run_study

    grid = StudyGrid(envs=(ENV,), perceptions=("oracle", "standard"), policies=("ttc", "idle"), episodes=episodes,
                     seed=0, chunk=10)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        run_study(grid, os.path.join(tmp, "s"), workers=workers, progress=False, bootstrap=500)
        return len(grid.cells()) * episodes / (time.perf_counter() - t0)


def run(episodes: int = 20, repeats: int = 3, study_episodes: int = 40) -> list[tuple[str, float, str]]:
    rows = []
    for perception in ("oracle", "imm-eot"):
        live, replay = cell_episodes_per_second(perception, episodes, repeats)
        rows.append((f"cell episodes/s, {perception}, live", live, "1.0"))
        rows.append((f"cell episodes/s, {perception}, through the bank", replay, f"{replay / live:.1f}"))
    one = statistics.median(study_episodes_per_second(1, study_episodes) for _ in range(repeats))
    rows.append(("study cell-episodes/s, 1 worker (perception, policies, tables)", one, "1.0"))
    two = statistics.median(study_episodes_per_second(2, study_episodes) for _ in range(repeats))
    rows.append(("study cell-episodes/s, 2 workers", two, f"{two / one:.2f}"))
    return rows


def format_rows(rows: list[tuple[str, float, str]]) -> str:
    return format_cases(rows, "ratio")


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--study-episodes", type=int, default=40)
    args = p.parse_args(argv)
    print(format_rows(run(args.episodes, args.repeats, args.study_episodes)))


if __name__ == "__main__":
    main()
