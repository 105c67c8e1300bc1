"""Evaluation of a ComplexYOLO detector on recorded runs, with the paper's Tables II, III and IV.

Rules (the shared `perception.evaluation` module does the matching and the metrics):

- each frame of each run is detected independently (single-frame detector); the input
  variant (native / chassis / wheelext, `perception.microdoppler.make_variant`) is applied
  at run time with the detector's seeded generator, reset at the start of every run;
- ground truth: the run's target where `truth_valid`, and only while its centre lies inside
  the BEV image (the detector cannot see beyond it; the same rule builds the training
  targets, `data.sample_boxes`);
- matching: `perception.evaluation.match_frame` (Hungarian on centre distance, gate
  `DEFAULT_GATE_M` = 2.5 m); a false negative (FN) is a ground-truth frame without a
  matched estimate; RMSE over matched frames; heading error wrapped to +-180 deg (a box
  pointing backwards counts 180 deg); speed error |estimate| - |truth| (km/h);
- distance intervals of the paper: I1 >= 12 m, 5 m <= I2 < 12 m, I3 < 5 m, by the range of
  the truth box centre from the sensor origin.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from perception.bev import metre_to_pixel
from perception.complexyolo.detector import ComplexYOLODetector, estimates_from_boxes
from perception.datasets.h5 import Run
from perception.evaluation import (
    DEFAULT_GATE_M,
    EvaluationResult,
    RunSequence,
    ego_motion_of_run,
    evaluate_sequences,
    run_label,
    truths_from_run,
)

__all__ = ["PAPER_TABLE_II", "PAPER_TABLE_III", "PAPER_TABLE_IV", "detect_run", "evaluate_detector",
           "format_operating_curve", "format_paper_table_ii", "format_paper_table_iii", "format_paper_table_iv",
           "format_table_iv", "operating_curve", "restrict"]

# Paper (RDL, real radar), Table II: scenario, variant, RMSE x m, y m, psi deg, v km/h
PAPER_TABLE_II = (
    ("passing", "Orange", 0.09, 0.08, 1.41, 1.13),
    ("passing", "Light Blue", 0.13, 0.07, 3.86, 1.36),
    ("passing", "Dark Blue", 0.07, 0.09, 3.03, 1.74),
    ("overlap", "Green", 0.07, 0.14, 1.85, 0.61),
    ("overlap", "Magenta", 0.14, 0.10, 1.98, 1.11),
    ("overlap", "Red", 0.16, 0.11, 7.02, 1.75),
)
_NAN = math.nan
# Table III: row -> per group (Total, I1, I2, I3): (x, y, psi, v, FN); NaN = not printed in the paper
PAPER_TABLE_III = {
    "NativeDB": ((0.11, 0.13, 4.00, 1.40, 34), (0.11, 0.11, 3.83, 1.26, 2), (0.09, 0.12, 2.63, 1.20, 3),
                 (0.15, 0.16, 6.42, 1.97, 29)),
    "ChassisDB": ((0.11, 0.17, 3.92, 2.59, 50), (0.11, 0.11, 3.78, 2.61, 7), (0.10, 0.12, 2.63, 1.97, 6),
                  (0.15, 0.30, 6.20, 3.71, 37)),
    "WheelExtDB": ((0.19, 0.22, 5.80, 2.40, 126), (0.15, 0.14, 4.87, 2.26, 9), (0.20, 0.18, 5.29, 1.95, 32),
                   (0.21, 0.37, 8.22, 3.52, 85)),
    "NativeDB-OL": ((0.14, 0.17, 4.77, 1.46, 29), (0.13, 0.09, 2.97, 0.87, 0), (0.12, 0.20, 2.56, 1.19, 0),
                    (0.21, 0.20, 9.47, 2.52, 29)),
    "ChassisDB-OL": ((0.14, 0.26, 4.60, 2.86, 37), (0.13, 0.09, 2.85, 2.46, 0), (0.12, 0.20, 2.58, 2.45, 1),
                     (0.21, 0.49, 9.16, 4.22, 36)),
    "WheelExtDB-OL": ((0.20, 0.31, 5.84, 2.51, 91), (0.16, 0.14, 4.60, 1.71, 1), (0.19, 0.29, 4.67, 2.06, 18),
                      (0.27, 0.56, 10.22, 4.53, 72)),
}
# Table IV (overlap runs, native): row -> per group (Total, I1, I2, I3): (FN, FN %, FR)
PAPER_TABLE_IV = {
    "RGB": ((29, 2.93, 989), (0, _NAN, 302), (0, _NAN, 479), (29, 13.94, 208)),
    "RGB-DIL-3": ((6, 0.61, 989), (0, _NAN, 302), (2, 0.42, 479), (4, 1.92, 208)),
}
_GROUPS = ("Total", "I1 >= 12 m", "5 <= I2 < 12 m", "I3 < 5 m")


def _visible_truths(run: Run, detector: ComplexYOLODetector) -> list:
    out = []
    for states in truths_from_run(run):
        keep = []
        for s in states:
            r, c = metre_to_pixel(s.x, s.y, detector.bev)
            if 0 <= r < detector.bev.size[0] and 0 <= c < detector.bev.size[1]:
                keep.append(s)
        out.append(keep)
    return out


def detect_run(detector: ComplexYOLODetector, run: Run) -> RunSequence:
    """Detect every frame of `run` (variant generator reset first; Doppler compensated by the run's
    ego motion, `ego_motion_of_run`) and pair it with the visible truth."""
    detector.reset()
    ego = ego_motion_of_run(run)
    velocity = [None] * run.n_frames if ego is None else [(float(vx), float(vy)) for vx, vy, _ in ego]
    estimates = [estimates_from_boxes(*r, v) for r, v in zip(detector.frames(run.frames, ego), velocity)]
    return RunSequence(run.run_id, run.family, estimates, _visible_truths(run, detector),
                       np.asarray(run.frame_time), run_label(run), dict(run.scenario))


def evaluate_detector(detector: ComplexYOLODetector, runs: Sequence[Run], gate: float = DEFAULT_GATE_M,
                      on_run: Callable[[int], None] | None = None) -> tuple[EvaluationResult, list[RunSequence]]:
    """(result, sequences) of `detector` on `runs` (module rules)."""
    if not runs:
        raise ValueError("runs must hold at least one recorded run")
    seqs = []
    for i, run in enumerate(runs):
        seqs.append(detect_run(detector, run))
        if on_run is not None:
            on_run(i)
    return evaluate_sequences(seqs, gate=gate), seqs


def operating_curve(detector: ComplexYOLODetector, runs: Sequence[Run], thresholds: Sequence[float],
                    gate: float = DEFAULT_GATE_M) -> dict[float, EvaluationResult]:
    """{score threshold: evaluation} of `detector` on `runs` at each of `thresholds` (module rules), ascending.

    The detector runs once, its threshold lowered to the smallest one, and each frame's boxes are then cut at
    each threshold. With one view that is the evaluation a detector of that threshold gives: a box's fate
    depends on itself (heading fix, speed, refiner) and on better-scored boxes only (the best
    `max_candidates`, NMS, the ghost filter). Merged views are refused: a view's box joins a merge from its
    own score, so a cut merge is not the merge of a higher threshold."""
    if not isinstance(detector, ComplexYOLODetector):
        raise TypeError(f"detector must be a ComplexYOLODetector, got {type(detector).__name__}")
    given = thresholds
    if isinstance(thresholds, (str, bytes)) or not isinstance(thresholds, Sequence):
        raise ValueError(f"thresholds must be a sequence of scores in (0, 1), got {given!r}")
    if not thresholds or not all(isinstance(t, numbers.Real) and not isinstance(t, bool) and 0.0 < t < 1.0
                                 for t in thresholds) or len(set(thresholds)) < len(thresholds):
        raise ValueError(f"thresholds must be distinct scores in (0, 1), got {given!r}")
    if len(detector.detect.views()) > 1 or detector.detect.mirror_tta_near is not None:
        raise ValueError("operating_curve needs a one-view detector (mirror_tta, rotation_tta_deg and "
                         "mirror_tta_near off): cutting merged views at a score is not a merge at that score")
    levels = sorted(float(t) for t in thresholds)
    kept = detector.detect
    detector.detect = dataclasses.replace(kept, score_threshold=levels[0])
    try:
        _, seqs = evaluate_detector(detector, runs, gate=gate)
    finally:
        detector.detect = kept
    return {t: evaluate_sequences([dataclasses.replace(s, estimates=[[e for e in frame if e.score >= t]
                                                                      for frame in s.estimates]) for s in seqs],
                                  gate=gate) for t in levels}


def format_operating_curve(curves: Mapping[str, Mapping[float, EvaluationResult]], title: str) -> str:
    """Per database and score threshold: FN (count, % of the truth frames) per interval, and the boxes without
    a car (FP) over all intervals."""
    sub = f"{'FN':>5s} {'FN%':>6s}"
    lw = max(12, *(len(k) for k in curves)) if curves else 12
    lines = [title, f"{'':{lw}s} {'score':>5s} | " + " | ".join(f"{g:^{len(sub)}s}" for g in _GROUPS) + " |    FP",
             f"{'':{lw}s} {'>=':>5s} | " + " | ".join(sub for _ in _GROUPS) + " |"]
    lines.append("-" * len(lines[1]))
    for name, curve in curves.items():
        for t, res in curve.items():
            groups = res.by_interval().values()
            lines.append(f"{name:{lw}s} {t:5.2f} | " + " | ".join(
                f"{m.fn:5d} {_n(100 * m.fn_rate if m.frames else math.nan, 6, 2)}" for m in groups)
                + f" | {res.total().fp:5d}")
            name = ""
    return "\n".join(lines)


def restrict(sequences: Sequence[RunSequence], family: str, gate: float = DEFAULT_GATE_M) -> EvaluationResult | None:
    """The evaluation of the runs of one family (None when there are none)."""
    sel = [s for s in sequences if s.family == family]
    return evaluate_sequences(sel, gate=gate) if sel else None


def _n(v, width=6, digits=2) -> str:
    return f"{'-':>{width}s}" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:{width}.{digits}f}"


def format_paper_table_ii() -> str:
    head = f"{'Scenario':10s} {'Variant':10s} " + " ".join(f"{h:>7s}" for h in ("x m", "y m", "psi deg", "v km/h"))
    lines = ["Paper Table II (RDL, real radar, NativeDB, DIL-3)", head, "-" * len(head)]
    last = None
    for fam, var, *vals in PAPER_TABLE_II:
        lines.append(f"{(fam if fam != last else ''):10s} {var:10s} " + " ".join(_n(v, 7) for v in vals))
        last = fam
    return "\n".join(lines)


def format_paper_table_iii() -> str:
    sub = " ".join(f"{h:>6s}" for h in ("x m", "y m", "psi", "v", "FN"))
    lw = 14
    lines = ["Paper Table III (RDL, real radar, DIL-3)",
             f"{'':{lw}s} | " + " | ".join(f"{g:^{len(sub)}s}" for g in _GROUPS),
             f"{'':{lw}s} | " + " | ".join(sub for _ in _GROUPS)]
    lines.append("-" * len(lines[-1]))
    for name, groups in PAPER_TABLE_III.items():
        lines.append(f"{name:{lw}s} | " + " | ".join(" ".join([_n(v) for v in g[:4]] + [f"{g[4]:6d}"]) for g in groups))
    return "\n".join(lines)


def format_paper_table_iv() -> str:
    return _format_fn_table("Paper Table IV (RDL, real radar, overlap runs, NativeDB)", PAPER_TABLE_IV)


def _format_fn_table(title: str, rows: dict) -> str:
    sub = f"{'FN':>5s} {'FN%':>6s} {'FR':>5s}"
    lw = max(12, *(len(k) for k in rows)) if rows else 12
    lines = [title, f"{'':{lw}s} | " + " | ".join(f"{g:^{len(sub)}s}" for g in _GROUPS),
             f"{'':{lw}s} | " + " | ".join(sub for _ in _GROUPS)]
    lines.append("-" * len(lines[-1]))
    for name, groups in rows.items():
        lines.append(f"{name:{lw}s} | " + " | ".join(f"{int(fn):5d} {_n(pct, 6, 2)} {int(fr):5d}" for fn, pct, fr in groups))
    return "\n".join(lines)


def format_table_iv(results: dict[str, EvaluationResult], title: str) -> str:
    """Table IV shape for our results (overlap runs): FN, FN %, truth frames per interval."""
    rows = {}
    for name, res in results.items():
        groups = []
        for m in res.by_interval().values():
            groups.append((m.fn, 100 * m.fn_rate if m.frames else math.nan, m.frames))
        rows[name] = tuple(groups)
    return _format_fn_table(title, rows)
