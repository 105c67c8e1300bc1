"""Error metrics of object estimates against ground truth: RMSE and false negatives by distance interval.

Definitions (one home for the whole project; ComplexYOLO and the trackers use the same):

- Matching: `perception.evaluation.matching.match_frame` (Hungarian on centre distance, gate).
- A *truth frame* is one ground-truth object in one frame. It is a false negative (FN)
  when no estimate of the frame is matched to it; otherwise its errors enter the RMSE.
  RMSE therefore covers matched truth frames only (for a tracker: once it has a track).
- Errors: x and y of the box centre (m); heading, wrapped to (-180, 180] deg
  (`heading_mode="full"`, the default: a box pointing backwards is 180 deg wrong, since it
  reverses the velocity a time-to-collision uses) or, with `heading_mode="axial"`, taken
  modulo 180 deg into (-90, 90] (orientation of the box only); speed: |estimate speed| -
  |truth speed| (m/s inside, km/h in tables).
- Distance interval of a truth frame: range of the truth box centre from the origin of the
  frame the truth is given in (the sensor frame): I1 >= 12 m, 5 m <= I2 < 12 m, I3 < 5 m
  (the paper's intervals). A false positive (unmatched estimate) is counted in the
  interval of the estimate's own range.
- Settling time of a run and truth object: frames from the object's first truth frame to
  its first matched frame (0 = matched at once); None when never matched.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from perception.evaluation.matching import DEFAULT_GATE_M, check_gate, match_frame
from perception.types import ObjectEstimate, VehicleState

__all__ = [
    "HEADING_MODES",
    "INTERVALS",
    "Accumulator",
    "EvaluationResult",
    "Metrics",
    "RunSequence",
    "evaluate_sequences",
    "heading_error",
]

# (name, lower bound inclusive, upper bound exclusive), metres
INTERVALS: tuple[tuple[str, float, float], ...] = (("I1", 12.0, math.inf), ("I2", 5.0, 12.0), ("I3", 0.0, 5.0))
HEADING_MODES = ("full", "axial")
MPS_TO_KMH = 3.6


def heading_error(estimate: np.ndarray | float, truth: np.ndarray | float, mode: str = "full") -> np.ndarray:
    """Signed heading error (rad): wrapped to [-pi, pi) ("full") or modulo pi into [-pi/2, pi/2) ("axial")."""
    if mode not in HEADING_MODES:
        raise ValueError(f"heading_mode must be one of {HEADING_MODES}, got {mode!r}")
    period = 2.0 * math.pi if mode == "full" else math.pi
    d = np.asarray(estimate, dtype=np.float64) - np.asarray(truth, dtype=np.float64)
    return (d + 0.5 * period) % period - 0.5 * period


@dataclass(frozen=True)
class RunSequence:
    """One run to evaluate: per frame the estimates and the ground-truth objects.

    `estimates[i]` and `truths[i]` belong to frame i (same frame of reference); `times`
    (s), if given, has one entry per frame. `label` names the run in tables (the paper's
    colour / variant), `family` is its scenario family.
    """

    run_id: int | str
    family: str
    estimates: Sequence[Sequence[ObjectEstimate]]
    truths: Sequence[Sequence[VehicleState]]
    times: Sequence[float] | None = None
    label: str = ""
    scenario: Mapping[str, Any] | None = None


@dataclass(frozen=True)
class Metrics:
    """Aggregate errors of a set of truth frames. RMSE values are NaN where nothing was matched.

    rmse_x, rmse_y in m; rmse_heading in deg; rmse_speed in km/h.
    """

    frames: int  # truth frames
    matched: int
    fn: int
    fp: int
    rmse_x: float
    rmse_y: float
    rmse_heading_deg: float
    rmse_speed_kmh: float

    @property
    def fn_rate(self) -> float:
        return self.fn / self.frames if self.frames else math.nan

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {k: getattr(self, k) for k in (
            "frames", "matched", "fn", "fp", "rmse_x", "rmse_y", "rmse_heading_deg", "rmse_speed_kmh")}
        out["fn_rate"] = self.fn_rate
        return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in out.items()}


def _rmse(values: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(values)))) if values.size else math.nan


@dataclass
class _Rows:
    """Column store of truth-frame rows (appended per frame, turned into arrays once)."""

    run: list[int] = field(default_factory=list)  # index into the run table
    frame: list[int] = field(default_factory=list)
    t: list[float] = field(default_factory=list)
    object_id: list[int] = field(default_factory=list)
    distance: list[float] = field(default_factory=list)
    matched: list[bool] = field(default_factory=list)
    truth_xy: list[tuple[float, float]] = field(default_factory=list)
    est_xy: list[tuple[float, float]] = field(default_factory=list)
    err: list[tuple[float, float, float, float]] = field(default_factory=list)  # dx, dy, dpsi (rad), dv (m/s)


class Accumulator:
    """Collects frames of any number of runs and summarises them into an `EvaluationResult`.

    >>> acc = Accumulator(gate=2.5)
    >>> acc.add_frame(estimates, truths, run_id=0, family="overlap")   # once per frame
    >>> result = acc.result()
    """

    def __init__(self, gate: float = DEFAULT_GATE_M, heading_mode: str = "full",
                 intervals: Sequence[tuple[str, float, float]] = INTERVALS) -> None:
        self.gate = check_gate(gate)
        if heading_mode not in HEADING_MODES:
            raise ValueError(f"heading_mode must be one of {HEADING_MODES}, got {heading_mode!r}")
        self.heading_mode = heading_mode
        self.intervals = _check_intervals(intervals)
        self._rows = _Rows()
        self._fp_run: list[int] = []
        self._fp_distance: list[float] = []
        self._runs: list[dict[str, Any]] = []
        self._run_index: dict[Any, int] = {}
        self._frame_count: dict[int, int] = {}

    def _run(self, run_id: Any, family: str, label: str, scenario: Mapping[str, Any] | None) -> int:
        if not isinstance(family, str) or not family:
            raise ValueError(f"family must be a non-empty string, got {family!r}")
        if not isinstance(run_id, (str, numbers.Integral)) or isinstance(run_id, bool):
            raise TypeError(f"run_id must be an int or a str, got {type(run_id).__name__}")
        key = run_id.item() if isinstance(run_id, np.generic) else run_id
        idx = self._run_index.get(key)
        if idx is None:
            idx = len(self._runs)
            self._run_index[key] = idx
            self._runs.append({"run_id": key, "family": family, "label": label or str(key),
                               "scenario": dict(scenario) if scenario else {}})
            self._frame_count[idx] = 0
        elif self._runs[idx]["family"] != family:
            raise ValueError(f"run {key!r} was added with family {self._runs[idx]['family']!r}, now {family!r}")
        return idx

    def add_frame(self, estimates: Sequence[ObjectEstimate], truths: Sequence[VehicleState], *,
                  run_id: int | str = 0, family: str = "all", t: float = math.nan, label: str = "",
                  scenario: Mapping[str, Any] | None = None) -> None:
        """Add the next frame of run `run_id` (frames of a run must be added in order)."""
        m = match_frame(estimates, truths, self.gate)
        ri = self._run(run_id, family, label, scenario)
        frame = self._frame_count[ri]
        self._frame_count[ri] = frame + 1
        r = self._rows
        est_of_truth = {int(g): int(e) for e, g in m.pairs}
        for gi, s in enumerate(truths):
            r.run.append(ri)
            r.frame.append(frame)
            r.t.append(float(t))
            r.object_id.append(int(s.object_id))
            r.distance.append(math.hypot(s.x, s.y))
            r.truth_xy.append((s.x, s.y))
            ei = est_of_truth.get(gi)
            if ei is None:
                r.matched.append(False)
                r.est_xy.append((math.nan, math.nan))
                r.err.append((math.nan,) * 4)
                continue
            e = estimates[ei]
            r.matched.append(True)
            r.est_xy.append((e.x, e.y))
            r.err.append((e.x - s.x, e.y - s.y, float(heading_error(e.heading, s.heading, self.heading_mode)),
                          abs(e.speed) - abs(s.speed)))
        for ei in m.unmatched_estimates:
            self._fp_run.append(ri)
            self._fp_distance.append(math.hypot(estimates[int(ei)].x, estimates[int(ei)].y))

    def add_sequence(self, seq: RunSequence) -> None:
        """Add every frame of one run."""
        if not isinstance(seq, RunSequence):
            raise TypeError(f"seq must be a RunSequence, got {type(seq).__name__}")
        if len(seq.estimates) != len(seq.truths):
            raise ValueError(f"run {seq.run_id!r}: {len(seq.estimates)} estimate frames but {len(seq.truths)} truth frames")
        if seq.times is not None and len(seq.times) != len(seq.truths):
            raise ValueError(f"run {seq.run_id!r}: times has {len(seq.times)} entries for {len(seq.truths)} frames")
        for i, (est, tru) in enumerate(zip(seq.estimates, seq.truths)):
            t = math.nan if seq.times is None else float(seq.times[i])
            self.add_frame(list(est), list(tru), run_id=seq.run_id, family=seq.family, t=t, label=seq.label,
                           scenario=seq.scenario)

    def result(self) -> EvaluationResult:
        r = self._rows
        n = len(r.run)
        err = np.array(r.err, dtype=np.float64).reshape(n, 4)
        return EvaluationResult(
            gate=self.gate,
            heading_mode=self.heading_mode,
            intervals=self.intervals,
            runs=[dict(x) for x in self._runs],
            run=np.array(r.run, dtype=np.int64),
            frame=np.array(r.frame, dtype=np.int64),
            t=np.array(r.t, dtype=np.float64),
            object_id=np.array(r.object_id, dtype=np.int64),
            distance=np.array(r.distance, dtype=np.float64),
            matched=np.array(r.matched, dtype=bool),
            truth_xy=np.array(r.truth_xy, dtype=np.float64).reshape(n, 2),
            est_xy=np.array(r.est_xy, dtype=np.float64).reshape(n, 2),
            errors=err,
            fp_run=np.array(self._fp_run, dtype=np.int64),
            fp_distance=np.array(self._fp_distance, dtype=np.float64),
        )


def _check_intervals(intervals: Sequence[tuple[str, float, float]]) -> tuple[tuple[str, float, float], ...]:
    try:
        out = tuple((str(n), float(lo), float(hi)) for n, lo, hi in intervals)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"intervals must be (name, low_m, high_m) triples, got {intervals!r}") from exc
    if not out or any(not lo < hi or lo < 0 for _, lo, hi in out):
        raise ValueError(f"intervals need 0 <= low < high for each (name, low, high), got {intervals!r}")
    return out


@dataclass(frozen=True, eq=False)
class EvaluationResult:
    """All truth-frame rows of an evaluation plus the false positives; summaries are computed on demand.

    Row arrays (n truth frames): run (index into `runs`), frame, t (s), object_id,
    distance (m), matched, truth_xy (n, 2), est_xy (n, 2; NaN unmatched), errors (n, 4:
    dx m, dy m, dheading rad, dspeed m/s; NaN unmatched).
    """

    gate: float
    heading_mode: str
    intervals: tuple[tuple[str, float, float], ...]
    runs: list[dict[str, Any]]
    run: np.ndarray
    frame: np.ndarray
    t: np.ndarray
    object_id: np.ndarray
    distance: np.ndarray
    matched: np.ndarray
    truth_xy: np.ndarray
    est_xy: np.ndarray
    errors: np.ndarray
    fp_run: np.ndarray
    fp_distance: np.ndarray

    # --- selections ---------------------------------------------------------------
    def _interval_mask(self, distance: np.ndarray, name: str) -> np.ndarray:
        for n, lo, hi in self.intervals:
            if n == name:
                return (distance >= lo) & (distance < hi)
        raise ValueError(f"unknown interval {name!r}; known: {[n for n, _, _ in self.intervals]}")

    def metrics(self, interval: str | None = None, family: str | None = None,
                run_id: int | str | None = None) -> Metrics:
        """Metrics of the truth frames selected by interval name, family and/or run id (None: all)."""
        rows = np.ones(self.run.shape, dtype=bool)
        fps = np.ones(self.fp_run.shape, dtype=bool)
        if interval is not None:
            rows &= self._interval_mask(self.distance, interval)
            fps &= self._interval_mask(self.fp_distance, interval)
        if family is not None or run_id is not None:
            keep = np.array([(family is None or r["family"] == family) and (run_id is None or r["run_id"] == run_id)
                             for r in self.runs], dtype=bool)
            if not keep.any():
                what = f"family {family!r}" if run_id is None else f"run {run_id!r}"
                raise ValueError(f"no run matches {what}; runs: {[r['run_id'] for r in self.runs]}")
            rows &= keep[self.run] if self.run.size else rows
            fps &= keep[self.fp_run] if self.fp_run.size else fps
        sel = rows & self.matched
        e = self.errors[sel]
        return Metrics(
            frames=int(rows.sum()), matched=int(sel.sum()), fn=int((rows & ~self.matched).sum()), fp=int(fps.sum()),
            rmse_x=_rmse(e[:, 0]), rmse_y=_rmse(e[:, 1]), rmse_heading_deg=math.degrees(_rmse(e[:, 2]))
            if e.size else math.nan, rmse_speed_kmh=_rmse(e[:, 3]) * MPS_TO_KMH)

    @property
    def interval_names(self) -> list[str]:
        return [n for n, _, _ in self.intervals]

    @property
    def families(self) -> list[str]:
        return sorted({r["family"] for r in self.runs})

    def total(self) -> Metrics:
        return self.metrics()

    def by_interval(self, family: str | None = None) -> dict[str, Metrics]:
        """{"Total": ..., "I1": ..., "I2": ..., "I3": ...}, optionally within one family."""
        out = {"Total": self.metrics(family=family)}
        out.update({n: self.metrics(interval=n, family=family) for n in self.interval_names})
        return out

    def by_family(self) -> dict[str, dict[str, Metrics]]:
        return {f: self.by_interval(family=f) for f in self.families}

    def by_run(self) -> dict[Any, Metrics]:
        return {r["run_id"]: self.metrics(run_id=r["run_id"]) for r in self.runs}

    def settling_frames(self) -> dict[Any, int | None]:
        """Per run: frames from the first truth frame to the first matched one (first object of the run)."""
        out: dict[Any, int | None] = {}
        for i, r in enumerate(self.runs):
            sel = self.run == i
            if not sel.any():
                out[r["run_id"]] = None
                continue
            frames, matched = self.frame[sel], self.matched[sel]
            first = int(frames.min())
            out[r["run_id"]] = int(frames[matched].min()) - first if matched.any() else None
        return out

    def initialised_metrics(self, family: str | None = None, after_frames: int = 0) -> Metrics:
        """Metrics of the truth frames from each run's first matched frame + `after_frames` on
        (a tracker "once initialised"; `after_frames` > 0 also skips its convergence)."""
        if isinstance(after_frames, bool) or not isinstance(after_frames, numbers.Integral) or after_frames < 0:
            raise ValueError(f"after_frames must be an integer >= 0, got {after_frames!r}")
        keep = np.zeros(self.run.shape, dtype=bool)
        for i, r in enumerate(self.runs):
            if family is not None and r["family"] != family:
                continue
            sel = (self.run == i)
            if (sel & self.matched).any():
                keep |= sel & (self.frame >= self.frame[sel & self.matched].min() + after_frames)
        e = self.errors[keep & self.matched]
        return Metrics(int(keep.sum()), int((keep & self.matched).sum()), int((keep & ~self.matched).sum()), 0,
                       _rmse(e[:, 0]), _rmse(e[:, 1]), math.degrees(_rmse(e[:, 2])) if e.size else math.nan,
                       _rmse(e[:, 3]) * MPS_TO_KMH)

    def trajectory(self, run_id: int | str) -> tuple[np.ndarray, np.ndarray]:
        """(truth xy (k, 2), matched estimate xy (k, 2), NaN where unmatched) of a run, in frame order."""
        idx = next((i for i, r in enumerate(self.runs) if r["run_id"] == run_id), None)
        if idx is None:
            raise ValueError(f"unknown run {run_id!r}; runs: {[r['run_id'] for r in self.runs]}")
        sel = np.flatnonzero(self.run == idx)
        sel = sel[np.argsort(self.frame[sel], kind="stable")]
        return self.truth_xy[sel], self.est_xy[sel]

    def frame_table(self) -> dict[str, np.ndarray]:
        """Every truth-frame row as columns, for failure analysis (`io.write_csv`): run_id, family, frame, t (s),
        object_id, distance_m and azimuth_deg of the truth centre, truth_x / truth_y (m), matched, est_x /
        est_y (m), err_x / err_y (m, estimate minus truth), err_heading_deg (this result's heading mode) and
        err_speed_kmh; NaN where no estimate matched."""
        run_ids = np.array([r["run_id"] for r in self.runs], dtype=object)
        families = np.array([r["family"] for r in self.runs], dtype=object)
        e = self.errors
        return {
            "run_id": run_ids[self.run], "family": families[self.run], "frame": self.frame, "t": self.t,
            "object_id": self.object_id, "distance_m": self.distance,
            "azimuth_deg": np.degrees(np.arctan2(self.truth_xy[:, 1], self.truth_xy[:, 0])),
            "truth_x": self.truth_xy[:, 0], "truth_y": self.truth_xy[:, 1], "matched": self.matched,
            "est_x": self.est_xy[:, 0], "est_y": self.est_xy[:, 1], "err_x": e[:, 0], "err_y": e[:, 1],
            "err_heading_deg": np.degrees(e[:, 2]), "err_speed_kmh": e[:, 3] * MPS_TO_KMH,
        }

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable summary: settings, total / interval / family / run metrics, settling frames."""
        settling = self.settling_frames()
        return {
            "gate_m": self.gate,
            "heading_mode": self.heading_mode,
            "intervals": [{"name": n, "low_m": lo, "high_m": None if math.isinf(hi) else hi}
                          for n, lo, hi in self.intervals],
            "total": {k: m.as_dict() for k, m in self.by_interval().items()},
            "initialised": self.initialised_metrics().as_dict(),
            "families": {f: {k: m.as_dict() for k, m in d.items()} for f, d in self.by_family().items()},
            "runs": [{**{k: r[k] for k in ("run_id", "family", "label")}, "scenario": r["scenario"],
                      "settling_frames": settling[r["run_id"]],
                      **self.metrics(run_id=r["run_id"]).as_dict()} for r in self.runs],
        }


def evaluate_sequences(sequences: Iterable[RunSequence], gate: float = DEFAULT_GATE_M, heading_mode: str = "full",
                       intervals: Sequence[tuple[str, float, float]] = INTERVALS) -> EvaluationResult:
    """Evaluate runs given as `RunSequence`s (estimates and truths per frame)."""
    acc = Accumulator(gate, heading_mode, intervals)
    for seq in sequences:
        acc.add_sequence(seq)
    return acc.result()
