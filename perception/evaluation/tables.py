"""Plain-text tables shaped like the paper's.

- `format_interval_table` (Table III / IV): one row per result (or per result and family),
  column groups Total, I1 >= 12 m, 5 <= I2 < 12 m, I3 < 5 m, each with RMSE of x (m),
  y (m), heading (deg), speed (km/h), FN, FN % and FR (truth frames).
- `format_run_table` (Table II): Scenario (family) | Variant (run label) | x, y, psi, v, FN, FR.
- `format_comparison_table` (Table V): rows = runs or families, one column group of
  x, y, psi, v per algorithm; the lowest value of each quantity in a row is marked `*`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from perception.evaluation.metrics import EvaluationResult, Metrics

__all__ = ["format_comparison_table", "format_interval_table", "format_run_table", "format_table"]

_Q = ("rmse_x", "rmse_y", "rmse_heading_deg", "rmse_speed_kmh")
_QHEAD = ("x m", "y m", "psi deg", "v km/h")


def _num(v: float, width: int, digits: int = 2) -> str:
    return f"{'-':>{width}s}" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:{width}.{digits}f}"


def _interval_title(result: EvaluationResult, name: str) -> str:
    for n, lo, hi in result.intervals:
        if n == name:
            if math.isinf(hi):
                return f"{n} >= {lo:g} m"
            return f"{n} < {hi:g} m" if lo == 0 else f"{lo:g} <= {n} < {hi:g} m"
    return name


def _group(m: Metrics) -> str:
    return " ".join([_num(getattr(m, q), 6) for q in _Q] + [f"{m.fn:5d}", _num(100 * m.fn_rate, 6, 1),
                                                            f"{m.frames:5d}"])


def format_interval_table(results: EvaluationResult | Mapping[str, EvaluationResult], by_family: bool = False,
                          title: str = "") -> str:
    """Table III shape: RMSE and FN per distance interval; `results` maps a row label to a result."""
    if isinstance(results, EvaluationResult):
        results = {"all": results}
    if not results:
        raise ValueError("results must hold at least one EvaluationResult")
    first = next(iter(results.values()))
    groups = ["Total", *first.interval_names]
    rows: list[tuple[str, dict[str, Metrics]]] = []
    for name, res in results.items():
        if by_family:
            rows += [(f"{name}/{fam}", d) for fam, d in res.by_family().items()]
        rows.append((f"{name}" + ("/all" if by_family else ""), res.by_interval()))
    lw = max(8, *(len(r[0]) for r in rows))
    sub = " ".join(f"{h:>6s}" for h in (*_QHEAD[:2], "psi", "v")) + f" {'FN':>5s} {'FN%':>6s} {'FR':>5s}"
    gw = len(sub)
    lines = [title] if title else []
    lines.append(f"{'':{lw}s} | " + " | ".join(
        f"{(g if g == 'Total' else _interval_title(first, g)):^{gw}s}" for g in groups))
    lines.append(f"{'':{lw}s} | " + " | ".join(sub for _ in groups))
    lines.append("-" * len(lines[-1]))
    for label, d in rows:
        lines.append(f"{label:{lw}s} | " + " | ".join(_group(d[g]) for g in groups))
    lines.append("units: x, y m; psi deg; v km/h; FN truth frames without a matched estimate; FR truth frames")
    return "\n".join(lines)


def format_run_table(result: EvaluationResult, title: str = "") -> str:
    """Table II shape: one row per run, grouped by scenario family."""
    runs = sorted(result.runs, key=lambda r: (r["family"], isinstance(r["run_id"], str), r["run_id"]))
    settling = result.settling_frames()
    fw = max(8, *(len(r["family"]) for r in runs)) if runs else 8
    vw = max(7, *(len(r["label"]) for r in runs)) if runs else 7
    head = (f"{'Scenario':{fw}s} {'Variant':{vw}s} " + " ".join(f"{h:>7s}" for h in _QHEAD)
            + f" {'FN':>5s} {'FR':>5s} {'settle':>6s}")
    lines = ([title] if title else []) + [head, "-" * len(head)]
    last = None
    for r in runs:
        m = result.metrics(run_id=r["run_id"])
        fam = r["family"] if r["family"] != last else ""
        last = r["family"]
        s = settling[r["run_id"]]
        lines.append(f"{fam:{fw}s} {r['label']:{vw}s} " + " ".join(_num(getattr(m, q), 7) for q in _Q)
                     + f" {m.fn:5d} {m.frames:5d} {('-' if s is None else str(s)):>6s}")
    lines.append("settle: frames from the first truth frame to the first matched estimate")
    return "\n".join(lines)


def format_comparison_table(results: Mapping[str, EvaluationResult], by: str = "family", title: str = "") -> str:
    """Table V shape: rows = families (or runs), one x/y/psi/v group per algorithm; best of a row marked `*`."""
    if by not in ("family", "run"):
        raise ValueError(f"by must be 'family' or 'run', got {by!r}")
    if not results:
        raise ValueError("results must hold at least one EvaluationResult")
    names = list(results)
    first = results[names[0]]
    if by == "family":
        keys = sorted({f for res in results.values() for f in res.families})
        def get(res: EvaluationResult, k):
            return res.metrics(family=k) if k in res.families else None
        labels = [str(k) for k in keys]
    else:
        keys = [r["run_id"] for r in first.runs]
        def get(res: EvaluationResult, k):
            return res.metrics(run_id=k) if any(r["run_id"] == k for r in res.runs) else None
        labels = [f"{r['family']}/{r['label']}" for r in first.runs]
    lw = max(9, *(len(s) for s in labels)) if labels else 9
    gw = 4 * 8 - 1
    lines = [title] if title else []
    lines.append(f"{'Algorithm':{lw}s} | " + " | ".join(f"{n:^{gw}s}" for n in names))
    lines.append(f"{'Parameter':{lw}s} | " + " | ".join(" ".join(f"{h:>7s}" for h in _QHEAD) for _ in names))
    lines.append("-" * len(lines[-1]))
    for key, label in zip(keys, labels):
        ms = [get(results[n], key) for n in names]
        best = []
        for q in _Q:
            vals = [getattr(m, q) for m in ms if m is not None and not math.isnan(getattr(m, q))]
            best.append(min(vals) if vals else None)
        cells = []
        for m in ms:
            if m is None:
                cells.append(" ".join(f"{'-':>7s}" for _ in _Q))
                continue
            parts = []
            for q, b in zip(_Q, best):
                v = getattr(m, q)
                mark = "*" if b is not None and len(names) > 1 and v == b else " "
                parts.append(_num(v, 6) + mark)
            cells.append(" ".join(parts))
        lines.append(f"{label:{lw}s} | " + " | ".join(cells))
    lines.append("* lowest RMSE of the row; units: x, y m; psi deg; v km/h")
    return "\n".join(lines)


def format_table(result: EvaluationResult | Mapping[str, EvaluationResult], kind: str = "intervals",
                 **kwargs) -> str:
    """Dispatch: kind "intervals" (Table III), "runs" (Table II) or "comparison" (Table V)."""
    if kind == "intervals":
        return format_interval_table(result, **kwargs)
    if kind == "runs":
        if not isinstance(result, EvaluationResult):
            raise TypeError("kind='runs' needs one EvaluationResult")
        return format_run_table(result, **kwargs)
    if kind == "comparison":
        if isinstance(result, EvaluationResult):
            raise TypeError("kind='comparison' needs a mapping {algorithm name: EvaluationResult}")
        return format_comparison_table(result, **kwargs)
    raise ValueError(f"kind must be 'intervals', 'runs' or 'comparison', got {kind!r}")
