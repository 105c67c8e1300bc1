"""Confidence intervals of the evaluation metrics: the bootstrap over runs.

The frames of one run are one car in one manoeuvre, far from independent, so the unit resampled is the run
(a cluster bootstrap): a replicate draws, within each scenario family, as many of its runs as were evaluated,
with replacement (a catalogue fixes how many runs of each family there are), and computes the RMSEs and the
FN rate from the rows of the runs drawn, each as often as it was drawn. The intervals are the replicates'
percentiles. `paired_difference` draws the same runs for two evaluations of the same runs
(two perception variants, two detectors): the spread between runs then cancels from the difference, which
is what tells a real difference from the luck of the runs.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping, Sequence

import numpy as np

from perception.evaluation.metrics import MPS_TO_KMH, EvaluationResult

__all__ = ["BOOTSTRAP_METRICS", "bootstrap", "difference_intervals", "format_bootstrap", "paired_difference",
           "ratio_intervals", "resample_counts"]

#: What the intervals are given for: RMSE x, y (m), heading (deg), speed (km/h), FN rate (fraction)
BOOTSTRAP_METRICS = ("rmse_x", "rmse_y", "rmse_heading_deg", "rmse_speed_kmh", "fn_rate")


def _check(result: EvaluationResult, name: str) -> None:
    if not isinstance(result, EvaluationResult):
        raise TypeError(f"{name} must be an EvaluationResult, got {type(result).__name__}")
    if not result.runs:
        raise ValueError(f"{name} holds no runs")


def _check_settings(n: int, seed: int, level: float) -> None:
    if isinstance(n, bool) or not isinstance(n, numbers.Integral) or n < 10:
        raise ValueError(f"n must be an integer >= 10 (resamples), got {n!r}")
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral):
        raise ValueError(f"seed must be an integer, got {seed!r}")
    if isinstance(level, bool) or not isinstance(level, numbers.Real) or not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), e.g. 0.95, got {level!r}")


def _run_sums(result: EvaluationResult, interval: str | None) -> np.ndarray:
    """(runs, 7): truth frames, matched, FN, and the sums of squared x, y, heading, speed errors per run."""
    rows = np.ones(result.run.shape, dtype=bool)
    if interval is not None:
        rows &= result._interval_mask(result.distance, interval)
    k = len(result.runs)
    hit = rows & result.matched
    e = np.where(hit[:, None], result.errors, 0.0)
    out = np.zeros((k, 7))
    out[:, 0] = np.bincount(result.run[rows], minlength=k)
    out[:, 1] = np.bincount(result.run[hit], minlength=k)
    out[:, 2] = out[:, 0] - out[:, 1]
    for j in range(4):
        out[:, 3 + j] = np.bincount(result.run, weights=np.square(e[:, j]), minlength=k)
    return out


def _metrics(sums: np.ndarray) -> np.ndarray:
    """(..., 5) metrics of summed rows (..., 7), in BOOTSTRAP_METRICS order; NaN where nothing to average."""
    with np.errstate(invalid="ignore", divide="ignore"):
        matched = np.where(sums[..., 1] > 0, sums[..., 1], np.nan)
        frames = np.where(sums[..., 0] > 0, sums[..., 0], np.nan)
        out = np.stack([np.sqrt(sums[..., 3] / matched), np.sqrt(sums[..., 4] / matched),
                        np.degrees(np.sqrt(sums[..., 5] / matched)), np.sqrt(sums[..., 6] / matched) * MPS_TO_KMH,
                        sums[..., 2] / frames], axis=-1)
    return out


def resample_counts(units: int, n: int = 2000, seed: int = 0, strata: Sequence | None = None) -> np.ndarray:
    """(n, units) how often each unit is drawn in each of n bootstrap replicates: `units` draws with
    replacement, or, with `strata` (one label per unit), as many draws within each stratum as it has units.
    The one home of the package's resampling: runs here, episodes in `policies.compare`."""
    if isinstance(units, bool) or not isinstance(units, numbers.Integral) or units < 1:
        raise ValueError(f"units must be an integer >= 1, got {units!r}")
    _check_settings(n, seed, 0.5)
    rng = np.random.default_rng(seed)
    labels = np.zeros(units, dtype=np.int64) if strata is None else np.asarray(strata, dtype=object)
    if labels.shape != (units,):
        raise ValueError(f"strata must hold one label per unit ({units}), got shape {labels.shape}")
    out = np.zeros((n, units))
    for f in sorted(set(labels.tolist()), key=str):
        idx = np.flatnonzero(labels == f)
        out[:, idx] = rng.multinomial(idx.size, np.full(idx.size, 1.0 / idx.size), size=n)
    return out


def ratio_intervals(numerator: np.ndarray, denominator: np.ndarray, counts: np.ndarray, level: float = 0.95
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(estimate, low, high) of sum(numerator) / sum(denominator) over the units (axis 0; more columns are
    more statistics), the interval from the replicates `counts` (`resample_counts`), percentile method.
    A mean is a ratio with denominator 1 per unit, a rate one with 0/1 columns; NaN where a replicate has a
    zero denominator is left out of the percentiles (NaN bounds if all are)."""
    num, den = np.asarray(numerator, float), np.asarray(denominator, float)
    if num.shape != den.shape or num.shape[0] != counts.shape[1]:
        raise ValueError(f"numerator {num.shape}, denominator {den.shape} and counts {counts.shape} do not fit")
    with np.errstate(invalid="ignore", divide="ignore"):
        est = num.sum(axis=0) / den.sum(axis=0)
        reps = (counts @ num) / (counts @ den)
    lo, hi = _finite_percentiles(reps, level)
    return est, lo, hi


def difference_intervals(values_a: np.ndarray, values_b: np.ndarray, counts: np.ndarray, level: float = 0.95,
                         denominator_a: np.ndarray | None = None, denominator_b: np.ndarray | None = None
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(estimate, low, high) of ratio(b) - ratio(a) over paired units (the same units drawn for both in each
    replicate), ratios as in `ratio_intervals` (denominators default to 1 per unit: means)."""
    a, b = np.asarray(values_a, float), np.asarray(values_b, float)
    da = np.ones_like(a) if denominator_a is None else np.asarray(denominator_a, float)
    db = np.ones_like(b) if denominator_b is None else np.asarray(denominator_b, float)
    if not a.shape == b.shape == da.shape == db.shape or a.shape[0] != counts.shape[1]:
        raise ValueError("paired values, their denominators and counts must have matching shapes")
    with np.errstate(invalid="ignore", divide="ignore"):
        est = b.sum(axis=0) / db.sum(axis=0) - a.sum(axis=0) / da.sum(axis=0)
        reps = (counts @ b) / (counts @ db) - (counts @ a) / (counts @ da)
    lo, hi = _finite_percentiles(reps, level)
    return est, lo, hi


def _finite_percentiles(reps: np.ndarray, level: float) -> tuple[np.ndarray, np.ndarray]:
    tail = 50.0 * (1.0 - level)
    reps = reps.reshape(reps.shape[0], -1)
    lo, hi = np.full(reps.shape[1], math.nan), np.full(reps.shape[1], math.nan)
    for j in range(reps.shape[1]):
        v = reps[:, j][np.isfinite(reps[:, j])]
        if v.size:
            lo[j], hi[j] = np.percentile(v, tail), np.percentile(v, 100.0 - tail)
    return lo.squeeze(), hi.squeeze()


def _draws(result: EvaluationResult, n: int, seed: int) -> np.ndarray:
    """(n, runs) how often each run is drawn in each of n replicates, runs drawn within their family."""
    return resample_counts(len(result.runs), n, seed, [r["family"] for r in result.runs])


def _percentiles(values: np.ndarray, level: float) -> dict[str, tuple[float, float]]:
    tail = 50.0 * (1.0 - level)
    out = {}
    for j, name in enumerate(BOOTSTRAP_METRICS):
        v = values[:, j][np.isfinite(values[:, j])]
        out[name] = ((float(np.percentile(v, tail)), float(np.percentile(v, 100.0 - tail))) if v.size
                     else (math.nan, math.nan))
    return out


def bootstrap(result: EvaluationResult, n: int = 2000, seed: int = 0, level: float = 0.95,
              interval: str | None = None) -> dict[str, tuple[float, float]]:
    """{metric: (low, high)} of `result` over its runs (module rules), for BOOTSTRAP_METRICS (RMSE x, y m,
    heading deg, speed km/h; FN rate as a fraction), from `n` replicates drawn with `seed`; `interval`: one
    distance interval's truth frames (e.g. "I3"; None: all). (NaN, NaN) where no replicate has a value."""
    _check(result, "result")
    _check_settings(n, seed, level)
    sums = _run_sums(result, interval)
    return _percentiles(_metrics(_draws(result, n, seed) @ sums), level)


def paired_difference(reference: EvaluationResult, other: EvaluationResult, n: int = 2000, seed: int = 0,
                      level: float = 0.95, interval: str | None = None) -> dict[str, tuple[float, float]]:
    """{metric: (low, high)} of metric(other) - metric(reference), both evaluations of the same runs, the same
    runs drawn for both in each replicate (module rules; arguments as in `bootstrap`). An interval that holds 0
    is a difference these runs cannot tell from chance."""
    _check(reference, "reference")
    _check(other, "other")
    _check_settings(n, seed, level)
    ids = [r["run_id"] for r in reference.runs]
    if [r["run_id"] for r in other.runs] != ids:
        raise ValueError("reference and other must evaluate the same runs in the same order, got run ids "
                         f"{ids} and {[r['run_id'] for r in other.runs]}")
    a, b = _run_sums(reference, interval), _run_sums(other, interval)
    if not np.array_equal(a[:, 0], b[:, 0]):
        raise ValueError("reference and other must hold the same truth frames per run (the same recording)")
    w = _draws(reference, n, seed)
    return _percentiles(_metrics(w @ b) - _metrics(w @ a), level)


def format_bootstrap(results: Mapping[str, EvaluationResult], n: int = 2000, seed: int = 0, level: float = 0.95,
                     reference: str | None = None) -> str:
    """Bootstrap intervals of every result, total and per interval; with `reference` (a key of `results`) also
    the paired differences of the others against it."""
    if reference is not None and reference not in results:
        raise ValueError(f"reference must be one of {list(results)}, got {reference!r}")
    pct = round(100 * level, 1)
    lw = max(12, *(len(k) for k in results)) if results else 12

    def row(name: str, group: str, ci: dict[str, tuple[float, float]], signed: bool) -> str:
        f = "+.3f" if signed else ".3f"
        g = "+.2f" if signed else ".2f"
        (xl, xh), (yl, yh), (hl, hh), (vl, vh), (fl, fh) = (ci[m] for m in BOOTSTRAP_METRICS)
        return (f"{name:{lw}s} {group:5s} x {xl:{f}} .. {xh:{f}}  y {yl:{f}} .. {yh:{f}}  psi {hl:{g}} .. {hh:{g}}"
                f"  v {vl:{g}} .. {vh:{g}}  FN% {100 * fl:{g}} .. {100 * fh:{g}}")

    lines = [f"Bootstrap over runs ({pct:g} % intervals, {n} resamples, seed {seed}): RMSE x, y m; psi deg; "
             "v km/h; FN % of the truth frames"]
    for name, res in results.items():
        for group in [None, *res.interval_names]:
            lines.append(row(name if group is None else "", group or "Total", bootstrap(res, n, seed, level, group),
                             False))
    if reference is not None and len(results) > 1:
        lines.append(f"Paired differences against {reference} (the same runs drawn for both; an interval "
                     "holding 0: not told apart by these runs)")
        for name, res in results.items():
            if name == reference:
                continue
            for group in [None, *res.interval_names]:
                lines.append(row(name if group is None else "", group or "Total",
                                 paired_difference(results[reference], res, n, seed, level, group), True))
    return "\n".join(lines)
