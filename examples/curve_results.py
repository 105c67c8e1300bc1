"""Regenerate docs/measurements/curves.md: operating curves (in-window rate against false-fire rate) per perceiver.

    python examples/curve_results.py [--episodes 2000] [--workers 2] [--banks banks] [--perceivers oracle,imm-eot]
                                     [--costs 5,20,80] [--runs runs/costs]

On the held-out PreCrash-Mixed-v0 banks of `examples/policy_results.py` (seeds from 2,000,000; built where
missing) it sweeps the TTC rule's irreversible threshold and the fire margin of each perceiver's shipped
fitted-stopping policy, and scores fitted-stopping policies trained at each false-fire cost
(`reward.false_irreversible_cost`; trained into --runs where missing, by `precrash train-stopping` with one
fixed recipe, on the training and validation banks of docs/policies.md, built where missing)
(`policies.curves`); it writes a table and a plot with 95 % paired bootstrap intervals next to the page.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys
from pathlib import Path

from perception.atomic import write_text_atomic
from perception.evaluation.plots import save_png
from policies import load_policy
from policies.compare import format_interval
from policies.curves import margin_curve, rule_curve, trained_curve
from precrash_cli.main import main as precrash

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from policy_results import bank  # noqa: E402  (the held-out banks, one home)

THRESHOLDS = (0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5, 0.75)
MARGINS = (0.0, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0)
# training banks (seed, episodes) per perceiver: the shipped policies' (docs/policies.md)
TRAIN = {"oracle": (0, 2000), "imm-eot": (0, 4000)}
VAL = (1_000_000, 1000)


def _bank_file(folder: str, perception: str, kind: str, seed: int, episodes: int, workers: int) -> str:
    name = {"train": f"mixed-{perception}-train.h5", "val": f"mixed-{perception}-val-{episodes}.h5"}[kind]
    path = os.path.join(folder, name)
    if not os.path.exists(path):
        precrash(["bank", "--env", "PreCrash-Mixed-v0", "--perception", perception, "--seed", str(seed),
                  "--episodes", str(episodes), "--out", path, "--workers", str(workers)])
    return path


def cost_policy(perception: str, cost: float, runs: str, banks: str, workers: int) -> str:
    """The fitted-stopping policy trained at this false-fire cost (trained here if missing): the shipped
    recipe's banks and reversible stage, default trees, 5 iterations, seed 0, no false-fire constraint."""
    out = os.path.join(runs, f"stop-mixed-{perception}-cost{cost:g}.json")
    if not os.path.exists(out):
        os.makedirs(runs, exist_ok=True)
        precrash(["train-stopping", "--env", "PreCrash-Mixed-v0", "--perception", perception,
                  "--bank", _bank_file(banks, perception, "train", *TRAIN[perception], workers),
                  "--val-bank", _bank_file(banks, perception, "val", *VAL, workers),
                  "--reversible", f"ttc-tuned-mixed-{perception}", "--iterations", "5", "--seed", "0",
                  "--config", json.dumps({"reward": {"false_irreversible_cost": cost}}), "--no-progress",
                  "--out", out])
    return out


def plot(curves: dict[str, list], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    for label, pts in curves.items():
        x = [100 * p.false_fire_rate[0] for p in pts]
        y = [100 * p.in_window_rate[0] for p in pts]
        xerr = [[100 * (p.false_fire_rate[0] - p.false_fire_rate[1]) for p in pts],
                [100 * (p.false_fire_rate[2] - p.false_fire_rate[0]) for p in pts]]
        yerr = [[100 * (p.in_window_rate[0] - p.in_window_rate[1]) for p in pts],
                [100 * (p.in_window_rate[2] - p.in_window_rate[0]) for p in pts]]
        ax.errorbar(x, y, xerr=xerr, yerr=yerr, marker="o", ms=3, capsize=2, lw=1, label=label)
    ax.set(xlabel="false-fire rate (% of episodes without contact)", ylabel="in-window rate (% of collisions)",
           ylim=(0, 100))
    ax.set_xscale("symlog", linthresh=1.0)
    ax.set_xlim(left=0.0)
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_png(fig, path)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=2000)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--banks", default="banks")
    p.add_argument("--perceivers", default="oracle,imm-eot")
    p.add_argument("--costs", default="5,20,80", help="false-fire costs to train fitted-stopping policies at")
    p.add_argument("--runs", default="runs/costs", help="where the cost policies are (trained there if missing)")
    p.add_argument("--out", default="docs/measurements/curves.md")
    args = p.parse_args(argv)
    costs = [float(c) for c in args.costs.split(",")]
    env_id = "PreCrash-Mixed-v0"
    curves, lines = {}, []
    for perception in args.perceivers.split(","):
        config = {"perception": perception, "bank": bank(env_id, perception, args.episodes, args.workers, args.banks)}
        learned = f"rl-mixed-{perception}"
        curves[f"{perception}: ttc rule, irreversible TTC"] = rule_curve(env_id, config, THRESHOLDS)
        curves[f"{perception}: {learned}, fire margin"] = margin_curve(env_id, config, load_policy(learned), MARGINS,
                                                                       learned)
        trained = {c: load_policy(cost_policy(perception, c, args.runs, args.banks, args.workers)) for c in costs}
        curves[f"{perception}: fitted stopping trained at each false-fire cost"] = trained_curve(
            env_id, config, trained, name="fitted stopping")
    for label, pts in curves.items():
        lines += [f"### {label}\n", f"| {pts[0].parameter} | collisions | in-window % | false fires | false-fire % | "
                  "mean reward |", "|---|---|---|---|---|---|"]
        lines += [f"| {q.value:g} | {q.collisions} | {format_interval(q.in_window_rate)} | {q.false_fires} | "
                  f"{format_interval(q.false_fire_rate)} | {format_interval(q.mean_reward, percent=False)} |"
                  for q in pts]
        lines.append("")
    trained = {label.split(":")[0]: pts for label, pts in curves.items() if "trained at" in label}
    findings = [f"- {perc}, fitted stopping trained at false-fire cost "
                + ", ".join(f"{q.value:g}: {format_interval(q.in_window_rate)} % in window, {q.false_fires} false fires"
                            for q in pts) + "." for perc, pts in trained.items()]
    if len(trained) > 1:
        names = list(trained)
        for i, q in enumerate(trained[names[0]]):
            others = [(n, trained[n][i]) for n in names[1:] if i < len(trained[n])]
            findings.append(f"- At cost {q.value:g}: " + "; ".join(
                f"{names[0]} {100 * q.in_window_rate[0]:.1f} % in window at {q.false_fires} false fires against "
                f"{n} {100 * o.in_window_rate[0]:.1f} % at {o.false_fires}" for n, o in others) + ".")
    figure = Path(args.out).parent / "curves.png"
    plot(curves, figure)
    cmd = "python examples/curve_results.py " + " ".join(sys.argv[1:] if argv is None else argv)
    text = f"""# Results: operating curves

Generated by `{cmd.strip()}` on {datetime.date.today().isoformat()} ({platform.machine()}, Python
{platform.python_version()}). {env_id}, srr, held-out seeds from 2,000,000 ({args.episodes} episodes, the banks
of [the learned-policy results](policies.md)); every point is scored on the same episodes, offline from
the perception bank, with 95 % paired bootstrap intervals. Three knobs: the TTC rule's irreversible
threshold (reversible stage 1.0 s, 2 confirming frames); the fire margin of the shipped
fitted-stopping policy (it fires where its fitted advantage of firing over waiting exceeds the margin, in
reward points; 0 is the fit's own rule); and the false-fire cost `reward.false_irreversible_cost`
(default 20) that a fitted-stopping policy is trained at ({", ".join(f"{c:g}" for c in costs)}; one recipe
for every cost and perceiver: `precrash train-stopping` on the training and validation banks of
[Policies](../policies.md#rebuilding-the-shipped-policies), the perceiver's tuned rule as the reversible
stage, default trees, 5 iterations, seed 0, no false-fire constraint; the files in `{args.runs}/`). Mean
rewards are under the default reward, whatever cost a policy was trained at. A curve that lies higher and
further left is the better perception-and-policy pair at every operating point.

![operating curves](curves.png)

## Trained at several false-fire costs

{chr(10).join(findings)}

## Tables

{chr(10).join(lines)}"""
    write_text_atomic(args.out, lambda fh: fh.write(text))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
