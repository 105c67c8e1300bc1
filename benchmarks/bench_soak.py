"""Soak: many episodes in one process, with the resident memory and the open file descriptors along the way.

Run: `precrash bench soak` or `python -m benchmarks.bench_soak [--oracle 10000] [--radar 500]`. One env per
perceiver, reset with seeds 0, 1, ... and driven by the TTC rule to the end of each episode; RSS (VmRSS)
and the number of open descriptors are read from /proc at checkpoints. A leak shows as growth after
the first checkpoint (caches and compiled kernels fill during the first episodes).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

import precrash_env  # noqa: F401  (registers the ids)

ENV = "PreCrash-Mixed-v0"


def rss_mb() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    raise RuntimeError("no VmRSS in /proc/self/status")


def open_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


def soak(perception: str, episodes: int, checkpoints: int = 5) -> list[dict[str, float]]:
    """Rows (episodes done, steps, RSS MB, open fds, s) at `checkpoints` evenly spaced points."""
    import gymnasium as gym

    from policies.rules import TTCThresholdPolicy

    env = gym.make(ENV, config={"perception": perception})
    policy = TTCThresholdPolicy()
    marks = set(np.linspace(episodes / checkpoints, episodes, checkpoints).round().astype(int).tolist())
    rows, steps, t0 = [], 0, time.perf_counter()
    try:
        for i in range(episodes):
            obs, _ = env.reset(seed=i)
            done, start = False, True
            while not done:
                action, _ = policy.predict(obs, episode_start=np.array([start]))
                obs, _, terminated, truncated, _ = env.step(int(action))
                done, start, steps = terminated or truncated, False, steps + 1
            if i + 1 in marks:
                rows.append({"episodes": i + 1, "steps": steps, "rss_mb": rss_mb(), "fds": open_fds(),
                             "seconds": time.perf_counter() - t0})
    finally:
        env.close()
    return rows


def run(oracle: int, radar: int, radar_perception: str = "imm-eot") -> dict[str, list[dict[str, float]]]:
    out = {}
    if oracle:
        out["oracle"] = soak("oracle", oracle)
    if radar:
        out[radar_perception] = soak(radar_perception, radar)
    return out


def format_rows(results: dict[str, list[dict[str, float]]]) -> str:
    lines = [f"soak of {ENV}, the TTC rule, one process (RSS and open fds from /proc)",
             f"{'perception':<11} {'episodes':>9} {'steps':>9} {'RSS MB':>8} {'fds':>5} {'s':>7}"]
    for name, rows in results.items():
        for r in rows:
            lines.append(f"{name:<11} {r['episodes']:>9} {r['steps']:>9} {r['rss_mb']:>8.1f} {r['fds']:>5} "
                         f"{r['seconds']:>7.1f}")
        growth = rows[-1]["rss_mb"] - rows[0]["rss_mb"]
        lines.append(f"{name:<11} RSS from the first checkpoint to the last: {growth:+.1f} MB, "
                     f"fds {rows[0]['fds']} -> {rows[-1]['fds']}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--oracle", type=int, default=10_000, help="oracle episodes")
    p.add_argument("--radar", type=int, default=500, help="radar-perception episodes")
    p.add_argument("--radar-perception", default="imm-eot")
    args = p.parse_args(argv)
    print(format_rows(run(args.oracle, args.radar, args.radar_perception)))


if __name__ == "__main__":
    main()
