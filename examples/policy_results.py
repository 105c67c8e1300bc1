"""Regenerate docs/measurements/policies.md: the shipped policies on held-out seeds, paired, with intervals.

    python examples/policy_results.py [--episodes 2000] [--workers 2] [--out docs/measurements/policies.md] [--banks banks]
                                      [--seed 2000000] [--perceivers oracle,imm-eot]

Builds (once, into --banks) the held-out banks of PreCrash-Mixed-v0 and PreCrash-Passing-v0 from seed
--seed (default 2,000,000; never used for training, tuning or validation) for oracle and imm-eot perception on srr, then
scores idle, ttc, the tuned rule, the learned policies (fitted stopping and MaskablePPO) and the hindsight bound on the same episodes
(`precrash compare`, offline from the banks) and writes the tables.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import sys

from perception.atomic import write_text_atomic
from policies import load_policy
from policies.compare import compare, format_markdown
from policies.offline import rollout
from policies.rl import HELD_OUT_SEED
from precrash_env.bank import build_bank

PERCEIVERS = ("oracle", "imm-eot")
CYCLE_S = 0.05  # the srr cycle


def bank(env_id: str, perception: str, episodes: int, workers: int, folder: str, seed: int = HELD_OUT_SEED) -> str:
    family = env_id.split("-")[1].lower()
    tag = f"{episodes}" if seed == HELD_OUT_SEED else f"{seed}-{episodes}"
    path = os.path.join(folder, f"{family}-{perception}-test-{tag}.h5")
    if not os.path.exists(path):
        build_bank(env_id, {"perception": perception}, seed, episodes, path, workers=workers)
    return path


def section(env_id: str, perception: str, path: str, reference: str) -> str:
    names = [reference, f"rl-mixed-{perception}", f"ppo-mixed-{perception}", "ttc", "idle", "hindsight"]
    config = {"perception": perception, "bank": path}
    records = {n: rollout(load_policy(n), env_id, config) for n in names}
    c = compare(records, reference, n=4000, seed=0)
    out = format_markdown(c, f"### {env_id}, {perception} perception, srr")
    if env_id == "PreCrash-Mixed-v0":
        out += precision_needed(records) + evasive_false_fires(records)
    return out


def precision_needed(records: dict) -> str:
    """Why firing is hard to learn: a fire pays only if it is right often enough. G is the mean gain of an
    in-window fire over the reversible stage alone, per collision (scale * risk(dv) * 0.4 * (1 - 0.15) with
    the default reward); a false fire costs C = 20, so firing pays only above the precision C / (C + G)."""
    from precrash_env.reward import RewardConfig, injury_risk

    cfg = RewardConfig()
    gains = [cfg.scale * injury_risk(r.delta_v, cfg) * cfg.irreversible_effectiveness
             * (1 - cfg.reversible_effectiveness) for r in next(iter(records.values())) if r.collision]
    g = sum(gains) / len(gains)
    need = cfg.false_irreversible_cost / (cfg.false_irreversible_cost + g)
    lines = [f"\nA fire is worth G = {g:.2f} points per collision on average (an in-window fire over the "
             f"reversible stage alone) and a false one costs {cfg.false_irreversible_cost:g}: firing pays only "
             f"where it is right in more than {100 * need:.1f} % of the fires.\n",
             "| policy | fires | in collisions | precision % |", "|---|---|---|---|"]
    for name, recs in records.items():
        fires = [r for r in recs if r.irreversible_time is not None and r.outcome != "undecided"]
        hits = sum(r.collision for r in fires)
        prec = "-" if not fires else f"{100 * hits / len(fires):.1f}"
        lines.append(f"| {name} | {len(fires)} | {hits} | {prec} |")
    return "\n".join(lines) + "\n"


def evasive_false_fires(records: dict) -> str:
    """Evasive false fires split by when they came: before the avoidance could be seen (the fire precedes
    the manoeuvre's start plus one radar cycle of latency), which no causal policy can tell from a crash at
    that time, or after it."""
    lines = []
    for name, recs in records.items():
        before = after = 0
        for r in recs:
            if r.family != "evasive" or r.outcome != "false_fire":
                continue
            start = r.scenario["time_to_contact_s"] - r.scenario["manoeuvre_lead_s"]
            if r.irreversible_time < start + CYCLE_S:
                before += 1
            else:
                after += 1
        if before + after:
            lines.append(f"| {name} | {before + after} | {before} | {after} |")
    if not lines:
        return ""
    return ("\nEvasive false fires by when the policy fired: before the target's avoidance could be seen "
            "(earlier than the manoeuvre's start plus one 50 ms cycle) or after it:\n\n"
            "| policy | evasive false fires | before the avoidance was visible | after |\n|---|---|---|---|\n"
            + "\n".join(lines) + "\n")


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=2000, help="held-out Mixed episodes (Passing: half)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", default="docs/measurements/policies.md")
    p.add_argument("--banks", default="banks", help="folder of the held-out banks (built where missing)")
    p.add_argument("--seed", type=int, default=HELD_OUT_SEED, help=f"first held-out seed (>= {HELD_OUT_SEED:,})")
    p.add_argument("--perceivers", default=",".join(PERCEIVERS), help="comma-separated, of " + ", ".join(PERCEIVERS))
    args = p.parse_args(argv)
    if args.seed < HELD_OUT_SEED:
        p.error(f"--seed must be a held-out seed, >= {HELD_OUT_SEED}")
    perceivers = [q for q in args.perceivers.split(",") if q]
    if not perceivers or set(perceivers) - set(PERCEIVERS):
        p.error(f"--perceivers must name some of {list(PERCEIVERS)}")
    parts = []
    for perception in perceivers:
        ref = f"ttc-tuned-mixed-{perception}"
        parts.append(section("PreCrash-Mixed-v0", perception,
                             bank("PreCrash-Mixed-v0", perception, args.episodes, args.workers, args.banks, args.seed),
                             ref))
        parts.append(section("PreCrash-Passing-v0", perception,
                             bank("PreCrash-Passing-v0", perception, max(1, args.episodes // 2), args.workers,
                                  args.banks, args.seed), ref))
    cmd = "python examples/policy_results.py " + " ".join(sys.argv[1:] if argv is None else argv)
    head = f"""# Results: learned policies

Generated by `{cmd.strip()}` on {datetime.date.today().isoformat()} ({platform.machine()}, Python
{platform.python_version()}); the banks are built once into `banks/` and reused. Every policy is scored
on the same held-out episodes (seeds from {args.seed:,}, never used for training, tuning or
validation), offline from a perception bank (equal to live perception episode for episode). Intervals
are 95 % paired bootstrap intervals over episodes (4,000 resamples); a difference whose interval holds
0 cannot be told from chance on these episodes. How each policy is made: [Policies and RL](../policies.md).

"""
    write_text_atomic(args.out, lambda fh: fh.write(head + "\n".join(parts)))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
