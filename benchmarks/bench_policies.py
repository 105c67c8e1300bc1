"""Training-loop speed: env steps/s under SB3's vectorised envs with live perception and with a bank replay,
the offline rollout of a bank, and the bank build time per episode per perceiver.

Run: `precrash bench policies` or `python -m benchmarks.bench_policies`. Medians over repeats; every
ratio is against live oracle perception (n_envs 1) measured in the same process.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time

import numpy as np

import precrash_env  # noqa: F401  (registers the ids)
from benchmarks.timing import format_cases

ENV = "PreCrash-Mixed-v0"


def vec_steps_per_second(config: dict, n_envs: int, steps: int) -> float:
    """Random actions through SB3's DummyVecEnv (1 env) or SubprocVecEnv (more), as training steps them."""
    import gymnasium as gym
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    def make():
        return gym.make(ENV, config=config)

    venv = SubprocVecEnv([make] * n_envs) if n_envs > 1 else DummyVecEnv([make])
    try:
        venv.seed(0)
        venv.reset()
        rng = np.random.default_rng(0)
        venv.step(rng.integers(0, 2, n_envs))  # workers warm
        t0 = time.perf_counter()
        for _ in range(steps // n_envs):
            venv.step(rng.choice(3, size=n_envs, p=[0.9, 0.09, 0.01]))
        return (steps // n_envs) * n_envs / (time.perf_counter() - t0)
    finally:
        venv.close()


def bank_ms_per_episode(perception: str, episodes: int, workers: int) -> float:
    from precrash_env.bank import build_bank

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        build_bank(ENV, {"perception": perception}, 0, episodes, os.path.join(tmp, "b.h5"), workers=workers,
                   progress=False)
        return 1000 * (time.perf_counter() - t0) / episodes


def rollout_steps_per_second(bank: str, repeats: int) -> float:
    from policies.offline import rollout
    from policies.rules import TTCThresholdPolicy
    from precrash_env.bank import load_bank

    cfg = {"perception": load_bank(bank).perception, "bank": bank}
    rollout(TTCThresholdPolicy(), ENV, cfg)  # observations cached
    steps = sum(e.steps for e in load_bank(bank).episodes.values())
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        rollout(TTCThresholdPolicy(), ENV, cfg)
        times.append(time.perf_counter() - t0)
    return steps / statistics.median(times)


def run(steps: int = 2000, repeats: int = 3, bank_episodes: int = 20) -> list[tuple[str, float, str]]:
    from precrash_env.bank import build_bank

    rows: list[tuple[str, float, str]] = []
    with tempfile.TemporaryDirectory() as tmp:
        bank = os.path.join(tmp, "imm-eot.h5")
        build_bank(ENV, {"perception": "imm-eot"}, 0, bank_episodes, bank, workers=1, progress=False)
        base = statistics.median(vec_steps_per_second({"perception": "oracle"}, 1, steps) for _ in range(repeats))
        rows.append(("env steps/s, oracle live, n_envs 1", base, "1.0"))
        cases = [("oracle live, n_envs 2", {"perception": "oracle"}, 2),
                 ("imm-eot bank replay, n_envs 1", {"perception": "imm-eot", "bank": bank}, 1),
                 ("imm-eot bank replay, n_envs 2", {"perception": "imm-eot", "bank": bank}, 2),
                 ("imm-eot live, n_envs 1", {"perception": "imm-eot"}, 1),
                 ("imm-eot live, n_envs 2", {"perception": "imm-eot"}, 2)]
        for name, cfg, n in cases:
            live = "bank" not in cfg and cfg["perception"] != "oracle"
            k = max(200, steps // 5) if live else steps
            v = statistics.median(vec_steps_per_second(cfg, n, k) for _ in range(repeats))
            rows.append((f"env steps/s, {name}", v, f"{v / base:.2f}"))
        v = rollout_steps_per_second(bank, repeats)
        rows.append(("policy steps/s, offline rollout of the imm-eot bank (TTC rule)", v, f"{v / base:.1f}"))
    for perception in ("oracle", "standard", "imm-eot"):
        for workers in (1, 2):
            ms = statistics.median(bank_ms_per_episode(perception, bank_episodes, workers) for _ in range(repeats))
            rows.append((f"bank build ms/episode, {perception}, {workers} worker(s) (with their start)", ms, "-"))
    return rows


def format_rows(rows: list[tuple[str, float, str]]) -> str:
    return format_cases(rows, "x oracle live")


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--bank-episodes", type=int, default=20)
    args = p.parse_args(argv)
    print(format_rows(run(args.steps, args.repeats, args.bank_episodes)))


if __name__ == "__main__":
    main()
