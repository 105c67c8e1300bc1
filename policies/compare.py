"""Paired comparisons of policies on the same seeded episodes, with bootstrap confidence intervals.

Every policy is scored on the same episodes (seed for seed), so a difference between two policies
is measured episode against episode: the replicates (`perception.evaluation.bootstrap`) draw the
same episodes for both, and the spread between episodes cancels from the difference. Rates are
over the episodes they concern (in-window, early, late and misses: collisions; false fires: decided
non-collision episodes); the mean reward is over all episodes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from perception.evaluation.bootstrap import difference_intervals, ratio_intervals, resample_counts
from policies.evaluate import EpisodeRecord, summarise

# statistic: (numerator of a record, denominator of a record)
STATISTICS: dict[str, tuple[Any, Any]] = {
    "mean_reward": (lambda r: r.reward, lambda r: 1.0),
    "in_window_rate": (lambda r: r.outcome == "protected", lambda r: r.collision),
    "early_rate": (lambda r: r.outcome == "early", lambda r: r.collision),
    "late_rate": (lambda r: r.outcome == "late", lambda r: r.collision),
    "miss_rate": (lambda r: r.outcome == "unprotected", lambda r: r.collision),
    "false_fire_rate": (lambda r: r.outcome == "false_fire",
                        lambda r: not r.collision and r.outcome != "undecided"),
}


def _columns(records: Sequence[EpisodeRecord]) -> tuple[np.ndarray, np.ndarray]:
    num = np.array([[float(f(r)) for f, _ in STATISTICS.values()] for r in records])
    den = np.array([[float(g(r)) for _, g in STATISTICS.values()] for r in records])
    return num, den


@dataclass
class Comparison:
    """Per policy: {statistic: (estimate, low, high)}; per policy but the reference: the paired difference
    policy - reference, likewise; per family: the summaries."""

    policies: list[str]
    reference: str
    episodes: int
    level: float
    resamples: int
    intervals: dict[str, dict[str, tuple[float, float, float]]] = field(default_factory=dict)
    differences: dict[str, dict[str, tuple[float, float, float]]] = field(default_factory=dict)
    families: dict[str, dict[str, Any]] = field(default_factory=dict)  # family -> policy -> Summary

    def to_json(self) -> dict[str, Any]:
        def clean(d):
            return {k: [None if not math.isfinite(x) else x for x in v] for k, v in d.items()}

        return {"policies": self.policies, "reference": self.reference, "episodes": self.episodes,
                "level": self.level, "resamples": self.resamples,
                "intervals": {p: clean(v) for p, v in self.intervals.items()},
                "differences": {p: clean(v) for p, v in self.differences.items()},
                "families": {f: {p: vars(s) for p, s in v.items()} for f, v in self.families.items()}}


def compare(records: dict[str, Sequence[EpisodeRecord]], reference: str, n: int = 2000, seed: int = 0,
            level: float = 0.95) -> Comparison:
    """Paired bootstrap intervals of `records` ({policy: records of the same seeds, in the same order})."""
    if reference not in records:
        raise ValueError(f"reference must be one of {list(records)}, got {reference!r}")
    seeds = [r.seed for r in records[reference]]
    for name, recs in records.items():
        if [r.seed for r in recs] != seeds:
            raise ValueError(f"the records of {name!r} are not of the reference's seeds in its order (not paired)")
    if not seeds:
        raise ValueError("no episodes to compare")
    counts = resample_counts(len(seeds), n, seed)
    cols = {name: _columns(recs) for name, recs in records.items()}
    out = Comparison(list(records), reference, len(seeds), level, n)
    for name, (num, den) in cols.items():
        est, lo, hi = ratio_intervals(num, den, counts, level)
        out.intervals[name] = {k: (float(est[j]), float(lo[j]), float(hi[j])) for j, k in enumerate(STATISTICS)}
        if name != reference:
            rn, rd = cols[reference]
            est, lo, hi = difference_intervals(rn, num, counts, level, rd, den)
            out.differences[name] = {k: (float(est[j]), float(lo[j]), float(hi[j])) for j, k in enumerate(STATISTICS)}
    families = sorted({r.family for r in records[reference]})
    for fam in families:
        out.families[fam] = {name: summarise([r for r in recs if r.family == fam]) for name, recs in records.items()}
    return out


def lead_time_difference(reference: Sequence[EpisodeRecord], other: Sequence[EpisodeRecord], n: int = 2000,
                         seed: int = 0, level: float = 0.95) -> tuple[tuple[float, float, float], int]:
    """((estimate, low, high) s, episodes) of the mean lead time of `other` minus `reference` over the collisions
    that both fired on (same seeds, paired bootstrap): positive = `other` fires earlier."""
    if [r.seed for r in reference] != [r.seed for r in other]:
        raise ValueError("reference and other must hold records of the same seeds in the same order (paired)")
    if not reference:
        raise ValueError("no episodes to compare")
    both = np.array([a.collision and a.lead_time is not None and b.lead_time is not None
                     for a, b in zip(reference, other)], dtype=float)
    a = np.array([r.lead_time if r.lead_time is not None else 0.0 for r in reference]) * both
    b = np.array([r.lead_time if r.lead_time is not None else 0.0 for r in other]) * both
    counts = resample_counts(len(both), n, seed)
    est, lo, hi = difference_intervals(a[:, None], b[:, None], counts, level, both[:, None], both[:, None])
    est, lo, hi = (float(np.ravel(v)[0]) for v in (est, lo, hi))
    return (est, lo, hi), int(both.sum())


def format_interval(v: tuple[float, float, float], percent: bool = True, signed: bool = False) -> str:
    """"est [low, high]": a rate in percent (one decimal) or a number (three decimals); "-" without an
    estimate, the bounds left out where they are not finite."""
    if not math.isfinite(v[0]):
        return "-"
    k, f = (100.0, ".1f") if percent else (1.0, ".3f")
    f = ("+" if signed else "") + f
    bounds = f" [{k * v[1]:{f}}, {k * v[2]:{f}}]" if math.isfinite(v[1]) and math.isfinite(v[2]) else ""
    return f"{k * v[0]:{f}}{bounds}"


def _pct(v: tuple[float, float, float], signed: bool = False) -> str:
    return format_interval(v, True, signed)


def _num(v: tuple[float, float, float], signed: bool = False) -> str:
    return format_interval(v, False, signed)


def format_markdown(c: Comparison, title: str = "") -> str:
    """Markdown tables: every policy with its intervals, the paired differences, the per-family summaries."""
    pct = f"{100 * c.level:g} %"
    lines = [f"{title}\n" if title else "",
             f"{c.episodes} paired episodes; [{pct} bootstrap interval, {c.resamples} resamples]\n",
             "| policy | mean reward | in-window % | early % | late % | miss % | false-fire % |",
             "|---|---|---|---|---|---|---|"]
    for p in c.policies:
        v = c.intervals[p]
        lines.append(f"| {p} | {_num(v['mean_reward'])} | {_pct(v['in_window_rate'])} | {_pct(v['early_rate'])} | "
                     f"{_pct(v['late_rate'])} | {_pct(v['miss_rate'])} | {_pct(v['false_fire_rate'])} |")
    if c.differences:
        lines += ["", f"Paired difference, policy - {c.reference}:\n",
                  "| policy | mean reward | in-window pts | false-fire pts |", "|---|---|---|---|"]
        for p, v in c.differences.items():
            lines.append(f"| {p} | {_num(v['mean_reward'], True)} | {_pct(v['in_window_rate'], True)} | "
                         f"{_pct(v['false_fire_rate'], True)} |")
    lines += ["", "Per family (the episodes' sampled family):\n",
              "| family | policy | episodes | collisions | in-window % | false fires | lead ms p5 / median / p95 | "
              "mean reward |", "|---|---|---|---|---|---|---|---|"]
    for fam, per in c.families.items():
        for p, s in per.items():
            iw = "-" if math.isnan(s.in_window_rate) else f"{100 * s.in_window_rate:.1f}"
            lead = "-" if s.lead_time_ms_median is None else (
                f"{s.lead_time_ms_p5:.0f} / {s.lead_time_ms_median:.0f} / {s.lead_time_ms_p95:.0f}")
            lines.append(f"| {fam} | {p} | {s.episodes} | {s.collisions} | {iw} | {s.false_fires} | {lead} | "
                         f"{s.mean_reward:.3f} |")
    return "\n".join(lines).lstrip("\n") + "\n"
