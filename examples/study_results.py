"""Regenerate docs/measurements/study.md: the headline time-to-trigger study and its findings, from data.

    python examples/study_results.py [--episodes 200] [--workers 2] [--study studies/headline]
                                     [--perceivers oracle,standard,imm-eot] [--policies ttc,...] [--envs ...]

Runs (or resumes, or extends) `precrash study` into --study on held-out seeds from 2,000,000 and
writes the page: per family the cells of every policy with their paired intervals, the findings
sentences computed from the same numbers, and the study's plots copied next to the page.
"""

from __future__ import annotations

import argparse
import datetime
import math
import platform
import shutil
import sys
from pathlib import Path
from typing import Any

from perception.atomic import write_text_atomic
from policies.registry import policy_doc, policy_names
from policies.compare import compare, format_interval
from policies.study import Cell, StudyGrid, cell_interval, lead_time_cell, run_study

ENVS = ("PreCrash-Overlap-v0", "PreCrash-Passing-v0", "PreCrash-Crossing-v0", "PreCrash-Sudden-v0",
        "PreCrash-Evasive-v0", "PreCrash-Mixed-v0")
PERCEIVERS = ("oracle", "standard", "imm-eot")
POLICIES = ("ttc", "ttc-tuned-mixed-imm-eot", "rl-mixed-imm-eot")


def _ms(v: float) -> str:
    return "-" if not math.isfinite(v) else f"{v:.0f}"


def _family(env_id: str) -> str:
    return env_id.split("-")[1]


def tables(rows: list[dict], grid: StudyGrid) -> str:
    ref = grid.reference_perception
    out = []
    for env_id in grid.envs:
        out += [f"### {_family(env_id)}\n",
                "| policy | perception | collisions | in-window % | vs oracle, pts | late % | early % | miss % | "
                "false-fire % | vs oracle, pts | lead ms p5 / median / p95 | report delay ms |",
                "|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for policy in grid.policies:
            for r in rows:
                if (r["env"], r["policy"]) != (env_id, policy):
                    continue
                same = r["perception"] == ref
                lead = lead_time_cell(r)
                diff = {k: "-" if same else cell_interval(r, f"{k}_minus_{ref}", signed=True)
                        for k in ("in_window_rate", "false_fire_rate")}
                cols = [cell_interval(r, "in_window_rate"), diff["in_window_rate"], cell_interval(r, "late_rate"),
                        cell_interval(r, "early_rate"), cell_interval(r, "miss_rate"),
                        cell_interval(r, "false_fire_rate"), diff["false_fire_rate"], lead,
                        _ms(r["report_delay_ms_median"])]
                out.append(f"| {policy} | {r['perception']} | {r['collisions']} | " + " | ".join(cols) + " |")
        out.append("")
    return "\n".join(out)


def _get(rows: list[dict], env: str, perception: str, policy: str) -> dict | None:
    return next((r for r in rows if (r["env"], r["perception"], r["policy"]) == (env, perception, policy)), None)


def findings(rows: list[dict], grid: StudyGrid, result: Any) -> str:
    """Sentences computed from the table rows: the issue's three questions, answered where the grid can."""
    ref = grid.reference_perception
    rule = "ttc"
    out = []
    # 1. settling: report delay and in-window rate on Sudden and Crossing
    for env_id in ("PreCrash-Sudden-v0", "PreCrash-Crossing-v0"):
        if env_id not in grid.envs or rule not in grid.policies:
            continue
        parts = []
        for p in grid.perceptions:
            r = _get(rows, env_id, p, rule)
            parts.append(f"{p} {cell_interval(r, 'in_window_rate')} % in window (reported {_ms(r['report_delay_ms_median'])} "
                         f"ms after first visibility, median)")
        out.append(f"- **{_family(env_id)}, TTC rule:** " + "; ".join(parts) + ".")
    # 2. single-frame detection against the trackers, and the cost of removing micro-Doppler: paired
    # differences to complexyolo on the same episodes, with their own intervals
    others = [p for p in grid.perceptions if p in ("standard", "imm-eot", "complexyolo-chassis", "complexyolo-wheelext")]
    if "complexyolo" in grid.perceptions and others and rule in grid.policies:
        for env_id in ("PreCrash-Sudden-v0", "PreCrash-Crossing-v0", "PreCrash-Overlap-v0"):
            if env_id not in grid.envs:
                continue
            recs = {p: result.records[Cell(env_id, p, grid.sensors[0], rule)] for p in ["complexyolo", *others]}
            c = compare(recs, "complexyolo", n=2000, seed=0)
            parts = [f"{p} {format_interval(c.differences[p]['in_window_rate'], signed=True)}" for p in others]
            out.append(f"- {_family(env_id)}, TTC rule, in-window rate minus complexyolo's (pts, paired): "
                       + "; ".join(parts) + ".")
    else:
        out.append("- ComplexYOLO perceivers are not in this grid, so single-frame detection against the trackers "
                   "and the cost of removing micro-Doppler (chassis, wheelext) are answered on the "
                   "[detector-variant study](study-detector.md), not here.")
    # 3. false fires on Passing and Evasive
    for env_id in ("PreCrash-Passing-v0", "PreCrash-Evasive-v0"):
        if env_id not in grid.envs:
            continue
        for policy in grid.policies:
            cells = [r for r in rows if (r["env"], r["policy"]) == (env_id, policy)]
            worst = max(cells, key=lambda r: (r["false_fire_rate"] if math.isfinite(r["false_fire_rate"]) else -1))
            if not math.isfinite(worst["false_fire_rate"]) or worst["false_fires"] == 0:
                out.append(f"- {_family(env_id)}, {policy}: no false fire with any perceiver.")
                continue
            others = ", ".join(f"{r['perception']} {r['false_fires']}" for r in cells if r is not worst)
            out.append(f"- {_family(env_id)}, {policy}: most false fires with **{worst['perception']}**, "
                       f"{worst['false_fires']} ({cell_interval(worst, 'false_fire_rate')} % of the episodes without contact; "
                       f"others: {others}).")
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--study", default="studies/headline", help="the study folder (resumed or extended)")
    p.add_argument("--out", default="docs/measurements/study.md")
    p.add_argument("--envs", default=",".join(ENVS))
    p.add_argument("--perceivers", default=",".join(PERCEIVERS))
    p.add_argument("--policies", default=",".join(POLICIES))
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    grid = StudyGrid(envs=tuple(args.envs.split(",")), perceptions=tuple(args.perceivers.split(",")),
                     policies=tuple(args.policies.split(",")), episodes=args.episodes)
    result = run_study(grid, args.study, workers=args.workers, progress=not args.no_progress)
    from policies.study import summary_rows

    rows = summary_rows(result)
    out = Path(args.out)
    figures = out.parent / out.stem  # the page links <page name>/<plot>.png
    figures.mkdir(parents=True, exist_ok=True)
    for name in ("lead_time_ecdf.png", "outcomes.png", "trigger_vs_visible.png"):
        shutil.copyfile(Path(args.study) / "plots" / name, figures / name)
    policies = "; ".join(f"`{q}`: {policy_doc(q)}" if q in policy_names() else f"`{q}`" for q in grid.policies)
    cmd = "python examples/study_results.py " + " ".join(sys.argv[1:] if argv is None else argv)
    text = f"""# Results: time-to-trigger study

Generated by `{cmd.strip()}` on {datetime.date.today().isoformat()} ({platform.machine()}, Python
{platform.python_version()}) with [`precrash study`](../study.md): {grid.episodes} episodes per cell on
held-out seeds {grid.seed:,}..{grid.seed + grid.episodes - 1:,} (paired: the same episodes in every cell),
sensor {", ".join(grid.sensors)}, {grid.fidelity} fidelity, the default perception latency of one radar
cycle for every perceiver. Intervals are 95 % paired bootstrap intervals over episodes; "vs oracle" is
the paired difference perceiver minus oracle. Rates: in-window, late, early and miss over collisions,
false fires over the episodes without contact. The report delay is the median time from the
subject's first visibility to the first estimate the policy sees near it
([timing facts](../environments.md#perception-latency-and-timing-facts)).

Policies ([Policies and RL](../policies.md)): {policies}.

## Findings

{findings(rows, grid, result)}
## Per family

{tables(rows, grid)}
## Plots

![lead time ECDF]({out.stem}/lead_time_ecdf.png)

*Share of each family's collisions fired at least the lead time on the x axis before contact,
per perceiver; grey: the irreversible window.*

![outcomes]({out.stem}/outcomes.png)

![trigger against first visibility]({out.stem}/trigger_vs_visible.png)
"""
    write_text_atomic(args.out, lambda fh: fh.write(text))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
