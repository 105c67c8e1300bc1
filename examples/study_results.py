"""Regenerate docs/measurements/study.md: the headline time-to-trigger study and its findings, from data.

    python examples/study_results.py [--episodes 200] [--workers 2] [--study studies/headline]
                                     [--rdl-study studies/headline-rdl] [--rdl-envs ...|""] [--no-progress]

Runs (or resumes, or extends) two `precrash study` grids on held-out seeds from 2,000,000: every family with
the srr set-up, and the front families with the single front radar (rdl; Overlap and Evasive with
`approach="front"`, Sudden as it is), every perceiver and policy of the grid. It writes the page: the answers
to the study's three questions computed from the same numbers (paired differences with their own
intervals), the tables of every cell, and the plots copied next to the page.
"""

from __future__ import annotations

import argparse
import datetime
import math
import platform
import shutil
import statistics
import sys
from pathlib import Path
from typing import Any

from perception.atomic import write_text_atomic
from policies.compare import compare, format_interval, lead_time_difference
from policies.registry import policy_doc, policy_names
from policies.study import Cell, StudyGrid, StudyResult, cell_interval, lead_time_cell, run_study, summary_rows

ENVS = ("PreCrash-Overlap-v0", "PreCrash-Passing-v0", "PreCrash-Crossing-v0", "PreCrash-Sudden-v0",
        "PreCrash-Evasive-v0", "PreCrash-Mixed-v0")
RDL_ENVS = ("PreCrash-Overlap-v0", "PreCrash-Sudden-v0", "PreCrash-Evasive-v0")
FRONT = {"scenario": {"approach": "front"}}  # the rdl looks forward: only the front approaches of these families
RDL_ENV_CONFIGS = {"PreCrash-Overlap-v0": FRONT, "PreCrash-Evasive-v0": FRONT}
PERCEIVERS = ("oracle", "standard", "imm-eot", "complexyolo", "complexyolo-nodil", "complexyolo-chassis",
              "complexyolo-wheelext")
POLICIES = ("ttc", "ttc-tuned-mixed-imm-eot", "rl-mixed-imm-eot")
TRACKERS = ("standard", "imm-eot")
VARIANTS = ("complexyolo-chassis", "complexyolo-wheelext", "complexyolo-nodil")  # against complexyolo
RULE = "ttc"
BOOTSTRAP = 2000


def _ms(v: float) -> str:
    return "-" if not math.isfinite(v) else f"{v:.0f}"


def _family(env_id: str) -> str:
    return env_id.split("-")[1]


def _pts(v: tuple[float, float, float]) -> str:
    return format_interval(v, signed=True)


def _ms_interval(v: tuple[float, float, float]) -> str:
    """A paired time difference (s) as signed ms "est [low, high]"."""
    if not math.isfinite(v[0]):
        return "-"
    return f"{1e3 * v[0]:+.0f} [{1e3 * v[1]:+.0f}, {1e3 * v[2]:+.0f}]"


def _verdict(v: tuple[float, float, float], more: str, less: str) -> str:
    """The word a paired interval allows: more / less where it excludes 0, else none shown."""
    if not all(math.isfinite(x) for x in v):
        return "no estimate"
    return more if v[1] > 0 else less if v[2] < 0 else "no difference shown"


def tables(rows: list[dict], grid: StudyGrid) -> str:
    ref = grid.reference_perception
    out = []
    for env_id in grid.envs:
        for sensor in grid.sensors:
            out += [f"### {_family(env_id)}, {sensor}\n",
                    "| policy | perception | collisions | in-window % | vs oracle, pts | late % | early % | miss % | "
                    "false-fire % | vs oracle, pts | lead ms p5 / median / p95 | report delay ms |",
                    "|---|---|---|---|---|---|---|---|---|---|---|---|"]
            for policy in grid.policies:
                for r in rows:
                    if (r["env"], r["sensor"], r["policy"]) != (env_id, sensor, policy):
                        continue
                    same = r["perception"] == ref
                    diff = {k: "-" if same else cell_interval(r, f"{k}_minus_{ref}", signed=True)
                            for k in ("in_window_rate", "false_fire_rate")}
                    cols = [cell_interval(r, "in_window_rate"), diff["in_window_rate"], cell_interval(r, "late_rate"),
                            cell_interval(r, "early_rate"), cell_interval(r, "miss_rate"),
                            cell_interval(r, "false_fire_rate"), diff["false_fire_rate"], lead_time_cell(r),
                            _ms(r["report_delay_ms_median"])]
                    out.append(f"| {policy} | {r['perception']} | {r['collisions']} | " + " | ".join(cols) + " |")
            out.append("")
    return "\n".join(out)


def _row(rows: list[dict], env: str, sensor: str, perception: str, policy: str) -> dict:
    return next(r for r in rows if (r["env"], r["sensor"], r["perception"], r["policy"]) == (env, sensor, perception, policy))


def settling(result: StudyResult, rows: list[dict], sensor: str) -> list[str]:
    """Question 1: does single-frame detection fire in the window where the trackers are still settling?"""
    grid, out = result.grid, []
    trackers = [t for t in TRACKERS if t in grid.perceptions]
    if "complexyolo" not in grid.perceptions or not trackers or RULE not in grid.policies:
        return out
    for env_id in ("PreCrash-Sudden-v0", "PreCrash-Crossing-v0"):
        if env_id not in grid.envs:
            continue
        for policy in grid.policies:
            recs = {p: result.records[Cell(env_id, p, sensor, policy)] for p in ["complexyolo", *trackers]}
            if not any(r.irreversible_time is not None for rs in recs.values() for r in rs):
                out.append(f"- {_family(env_id)}, {sensor}, {policy}: fires with none of these perceivers.")
                continue
            c = compare(recs, "complexyolo", n=BOOTSTRAP, seed=0)
            parts = []
            for t in trackers:
                d = c.differences[t]["in_window_rate"]
                neg = tuple(0.0 - x for x in (d[0], d[2], d[1]))  # complexyolo minus the tracker
                parts.append(f"{_pts(neg)} pts against {t} ({_verdict(neg, 'more often in the window', 'less often in the window')})")
            cy = _row(rows, env_id, sensor, "complexyolo", policy)
            delays = ", ".join(f"{p} {_ms(_row(rows, env_id, sensor, p, policy)['report_delay_ms_median'])}"
                               for p in ["complexyolo", *trackers])
            out.append(f"- **{_family(env_id)}, {sensor}, {policy}:** complexyolo {cell_interval(cy, 'in_window_rate')} % "
                       f"in window, " + "; ".join(parts) + f". Report delay (ms, median): {delays}.")
    return out


def micro_doppler(result: StudyResult, sensor: str) -> list[str]:
    """Question 2: what does removing micro-Doppler (and dilation) cost, in in-window rate and lead time?"""
    grid = result.grid
    variants = [v for v in VARIANTS if v in grid.perceptions]
    if "complexyolo" not in grid.perceptions or not variants or RULE not in grid.policies:
        return []
    head = " | ".join(f"{v.removeprefix('complexyolo-')}: in-window pts / lead ms (n)" for v in variants)
    out = [f"| family ({sensor}, {RULE}) | {head} |", "|---|" + "---|" * len(variants)]
    for env_id in grid.envs:
        recs = {p: result.records[Cell(env_id, p, sensor, RULE)] for p in ["complexyolo", *variants]}
        if not any(r.collision for r in recs["complexyolo"]):
            continue
        c = compare(recs, "complexyolo", n=BOOTSTRAP, seed=0)
        cols = []
        for v in variants:
            lead, n = lead_time_difference(recs["complexyolo"], recs[v], n=BOOTSTRAP, seed=0)
            cols.append(f"{_pts(c.differences[v]['in_window_rate'])} / {_ms_interval(lead)} ({n})")
        out.append(f"| {_family(env_id)} | " + " | ".join(cols) + " |")
    return out


def _median_key(recs: list, key: str) -> float:
    vals = [r.scenario[key] for r in recs if isinstance(r.scenario.get(key), (int, float))]
    return statistics.median(vals) if vals else math.nan


def false_fires(result: StudyResult, rows: list[dict], sensor: str) -> list[str]:
    """Question 3: which perceiver makes the most false fires on Passing and Evasive, and why (from the
    episodes: the oracle's fires on the same seeds, and the scenario parameter that separates them)."""
    grid, out = result.grid, []
    why_key = {"PreCrash-Passing-v0": ("clearance_m", "lateral clearance", "m"),
               "PreCrash-Evasive-v0": ("manoeuvre_lead_s", "manoeuvre start before the nominal contact", "s")}
    for env_id in ("PreCrash-Passing-v0", "PreCrash-Evasive-v0"):
        if env_id not in grid.envs:
            continue
        key, what, unit = why_key[env_id]
        for policy in grid.policies:
            cells = [_row(rows, env_id, sensor, p, policy) for p in grid.perceptions]
            worst = max(cells, key=lambda r: r["false_fires"])
            if worst["false_fires"] == 0:
                out.append(f"- {_family(env_id)}, {sensor}, {policy}: no false fire with any perceiver.")
                continue
            others = ", ".join(f"{r['perception']} {r['false_fires']}" for r in cells if r is not worst)
            recs = result.records[Cell(env_id, worst["perception"], sensor, policy)]
            fired = [r for r in recs if r.outcome == "false_fire"]
            rest = [r for r in recs if not r.collision and r.outcome != "false_fire"]
            why = f"its false fires had a median {what} of {_median_key(fired, key):.2f} {unit}"
            why += (f" against {_median_key(rest, key):.2f} {unit} in the no-contact episodes it held back on" if rest
                    else ", and it held back on no episode without contact")
            if "oracle" in grid.perceptions and worst["perception"] != "oracle":
                oracle = {r.seed: r.outcome for r in result.records[Cell(env_id, "oracle", sensor, policy)]}
                shared = sum(oracle[r.seed] == "false_fire" for r in fired)
                why += f"; {shared} of them the oracle fires on too"
            out.append(f"- {_family(env_id)}, {sensor}, {policy}: most false fires with **{worst['perception']}**, "
                       f"{worst['false_fires']} ({cell_interval(worst, 'false_fire_rate')} % of the episodes without "
                       f"contact; others: {others}); {why}.")
    return out


def answers(result: StudyResult, rows: list[dict]) -> str:
    out = []
    for sensor in result.grid.sensors:
        st = settling(result, rows, sensor)
        if st:
            out += [f"**1. Single-frame detection against settling trackers ({sensor}).** Paired in-window "
                    "differences, complexyolo minus each tracker, on the same episodes:\n", *st, ""]
        md = micro_doppler(result, sensor)
        if md:
            out += [f"**2. Removing micro-Doppler, and dilation ({sensor}, TTC rule).** Each variant minus complexyolo on "
                    "the same episodes: in-window rate (pts) and the mean lead-time shift of the collisions both fired on "
                    "(ms, + = earlier; n: those collisions). Chassis and WheelExt run the "
                    "native weights on transformed input (as the paper); nodil runs the weights trained without "
                    "dilation:\n", *md, ""]
        ff = false_fires(result, rows, sensor)
        if ff:
            out += [f"**3. False fires ({sensor}).**\n", *ff, ""]
    return "\n".join(out)


def _grid_text(grid: StudyGrid, label: str) -> str:
    own = "; ".join(f"{_family(e)}: `{c}`" for e, c in grid.env_configs.items())
    return (f"{label}: {', '.join(_family(e) for e in grid.envs)} x {', '.join(grid.perceptions)} x "
            f"{', '.join(grid.policies)}, sensor {', '.join(grid.sensors)}" + (f" ({own})" if own else ""))


def _copy_plots(study: str, folder: Path, prefix: str) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for name in ("lead_time_ecdf.png", "outcomes.png", "trigger_vs_visible.png"):
        shutil.copyfile(Path(study) / "plots" / name, folder / f"{prefix}{name}")


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--study", default="studies/headline", help="the srr study folder (resumed or extended)")
    p.add_argument("--rdl-study", default="studies/headline-rdl", help="the rdl study folder")
    p.add_argument("--out", default="docs/measurements/study.md")
    p.add_argument("--envs", default=",".join(ENVS))
    p.add_argument("--rdl-envs", default=",".join(RDL_ENVS), help="front families for the rdl grid; '' skips it")
    p.add_argument("--perceivers", default=",".join(PERCEIVERS))
    p.add_argument("--policies", default=",".join(POLICIES))
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    common = dict(perceptions=tuple(args.perceivers.split(",")), policies=tuple(args.policies.split(",")),
                  episodes=args.episodes)
    grids = [(StudyGrid(envs=tuple(args.envs.split(",")), **common), args.study, "")]
    rdl_envs = tuple(e for e in args.rdl_envs.split(",") if e)
    if rdl_envs:
        grids.append((StudyGrid(envs=rdl_envs, sensors=("rdl",), env_configs={e: c for e, c in RDL_ENV_CONFIGS.items()
                                                                               if e in rdl_envs}, **common),
                      args.rdl_study, "rdl-"))
    out = Path(args.out)
    figures = out.parent / out.stem  # the page links <page name>/<plot>.png
    sections, grid_lines, plots = [], [], []
    for grid, folder, prefix in grids:
        result = run_study(grid, folder, workers=args.workers, progress=not args.no_progress)
        rows = summary_rows(result)
        _copy_plots(folder, figures, prefix)
        sensor = grid.sensors[0]
        grid_lines.append("- " + _grid_text(grid, f"`{folder}`"))
        sections.append((sensor, answers(result, rows), tables(rows, grid)))
        plots.append(f"""![lead time ECDF, {sensor}]({out.stem}/{prefix}lead_time_ecdf.png)

*{sensor}: share of each family's collisions fired at least the lead time on the x axis before contact,
per perceiver; grey: the irreversible window.*

![outcomes, {sensor}]({out.stem}/{prefix}outcomes.png)

![trigger against first visibility, {sensor}]({out.stem}/{prefix}trigger_vs_visible.png)
""")
    policies = "; ".join(f"`{q}`: {policy_doc(q)}" if q in policy_names() else f"`{q}`"
                         for q in grids[0][0].policies)
    cmd = "python examples/study_results.py " + " ".join(sys.argv[1:] if argv is None else argv)
    g = grids[0][0]
    body = "\n".join(f"## Findings, {s}\n\n{a}" for s, a, _ in sections)
    per_family = "\n".join(t for _, _, t in sections)
    text = f"""# Results: time-to-trigger study

Generated by `{cmd.strip()}` on {datetime.date.today().isoformat()} ({platform.machine()}, Python
{platform.python_version()}) with [`precrash study`](../study.md): {g.episodes} episodes per cell on
held-out seeds {g.seed:,}..{g.seed + g.episodes - 1:,} (paired: the same episodes in every cell of a grid),
{g.fidelity} fidelity, the default perception latency of one radar cycle for every perceiver. Two grids:

{chr(10).join(grid_lines)}

The rdl grid's draws are not the srr grid's (a front-only scenario, and Sudden accepts only draws whose
target the configured set-up cannot see before it moves), so rdl and srr are compared within their grids,
not episode against episode. Intervals are 95 % paired bootstrap intervals over episodes; "vs oracle" is
the paired difference perceiver minus oracle. Rates: in-window, late, early and miss over collisions,
false fires over the episodes without contact. The report delay is the median time from the subject's
first visibility to the first estimate the policy sees near it
([timing facts](../environments.md#perception-latency-and-timing-facts)); a negative delay means an estimate
was inside the report gate before the subject could be seen, so it was an estimate of something else
(e.g. of Sudden's parked van, or of clutter).

Policies ([Policies and RL](../policies.md)): {policies}. The tuned and learned policies were fitted to
imm-eot on srr and are run unchanged with every perceiver and sensor.

{body}
## Per family

{per_family}
## Plots

{chr(10).join(plots)}"""
    write_text_atomic(args.out, lambda fh: fh.write(text))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
