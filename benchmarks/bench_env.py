"""Policy steps per second of every PreCrash id (oracle perception) against highway-env's highway-fast-v0.

Run: `precrash bench env` or `python -m benchmarks.bench_env`. Medians over
repeats, ratios against highway-fast-v0 measured in the same process.
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym

import precrash_env


def steps_per_second(env_id: str, steps: int, action: int, seed: int = 0, config: dict | None = None) -> float:
    env = gym.make(env_id, config=config) if config else gym.make(env_id)
    env.reset(seed=seed)
    t0 = time.perf_counter()
    episode = 0
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            episode += 1
            env.reset(seed=seed + episode)
    dt = time.perf_counter() - t0
    env.close()
    return steps / dt


def run(steps: int = 2000, repeats: int = 5, baseline_steps: int = 100) -> list[tuple[str, float, float]]:
    import highway_env  # noqa: F401  (registers highway-fast-v0)

    base = statistics.median(steps_per_second("highway-fast-v0", baseline_steps, 1) for _ in range(repeats))
    rows = [("highway-fast-v0", base, 1.0)]
    for env_id in precrash_env.ENV_IDS:
        med = statistics.median(steps_per_second(env_id, steps, 0, seed=r) for r in range(repeats))
        rows.append((env_id, med, med / base))
    return rows


def format_rows(rows: list[tuple[str, float, float]]) -> str:
    lines = [f"{'env id':24s} {'steps/s (median)':>17s} {'x highway-fast-v0':>18s}"]
    lines += [f"{name:24s} {sps:17.0f} {ratio:18.1f}" for name, sps, ratio in rows]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--repeats", type=int, default=5)
    args = p.parse_args(argv)
    print(format_rows(run(args.steps, args.repeats)))


if __name__ == "__main__":
    main()
