"""Time-to-trigger of the TTC rule across perception stacks, on the same seeded episodes.

    python examples/compare_perception.py [--episodes 40] [--env PreCrash-Overlap-v0 PreCrash-Passing-v0]

Every perceiver registered in `precrash_env.perceivers` is run on the series radar (srr, detection
fidelity) except those that need weights that are not installed; the oracle is the reference.
"""

from __future__ import annotations

import argparse

import precrash_env  # noqa: F401  (registers the PreCrash-* ids)
from policies import TTCThresholdPolicy
from policies.evaluate import run_episodes, summarise
from precrash_env.perceivers import perceiver_names


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=40)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--sensor", default="srr", choices=["srr", "rdl"])
    p.add_argument("--env", nargs="+", default=["PreCrash-Overlap-v0", "PreCrash-Passing-v0"])
    p.add_argument("--perception", nargs="+", default=None, help="default: every registered perceiver")
    args = p.parse_args()
    names = args.perception or perceiver_names()
    print(f"{'env':22s} {'perception':22s} {'collisions':>10s} {'in-window %':>11s} {'lead ms med':>11s} "
          f"{'misses':>6s} {'false fires':>11s}")
    for env_id in args.env:
        for name in names:
            try:
                records = run_episodes(env_id, TTCThresholdPolicy(), args.episodes, args.seed,
                                       {"perception": name, "sensor": args.sensor}, progress=False)
            except FileNotFoundError as err:  # a detector whose weights are not installed
                print(f"{env_id:22s} {name:22s} skipped: {err}")
                continue
            s = summarise(records)
            window = "-" if s.collisions == 0 else f"{100 * s.in_window_rate:.1f}"
            lead = "-" if s.lead_time_ms_median is None else f"{s.lead_time_ms_median:.0f}"
            print(f"{env_id:22s} {name:22s} {s.collisions:10d} {window:>11s} {lead:>11s} {s.misses:6d} "
                  f"{s.false_fires:11d}")


if __name__ == "__main__":
    main()
