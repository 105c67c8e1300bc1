"""Statistics of the micro-Doppler databases: wheel extraction accuracy against simulator
labels, the paper's Table I (detection distribution over the target's edges) and the
cumulative heatmaps in the target frame (paper Fig. 3 and 4).

Distance intervals (paper): I1 >= 12 m, 5 m <= I2 < 12 m, I3 < 5 m, the distance being the
one of the target box centre from the fusion-frame origin (run truth).

Edges (Table I): a detection in the target frame (x forward along the heading, y left,
origin at the box centre) is an edge detection when its distance to the nearest side of
the box lies between `EDGE_OUTER_M` outside and `EDGE_INNER_M` inside (the radar
penetrates ~0.3 m into the contour, paper section III); it counts for that nearest side
(front, back, left, right of the target).
"""

from __future__ import annotations

import math
import os
from collections import defaultdict
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from perception.evaluation.plots import save_png
from perception.datasets.h5 import Run, iter_runs, open_info
from perception.microdoppler import (
    WheelConfig,
    WheelExtraction,
    extract_wheels,
    make_variant,
)
from perception.sensors import RadarSensor, get_sensor
from perception.types import Part, PointCloud

__all__ = [
    "EDGE_INNER_M",
    "EDGE_OUTER_M",
    "INTERVALS",
    "PAPER_TABLE_I",
    "PAPER_TABLE_I_PCT",
    "REFERENCE_BOX",
    "Distribution",
    "WheelScores",
    "distribution",
    "edge_sides",
    "extract_run",
    "family_key",
    "format_distribution",
    "format_wheel_scores",
    "interval_index",
    "save_heatmaps",
    "score_wheels",
    "target_frame",
]

INTERVALS = (("I1 >= 12 m", 12.0, math.inf), ("I2 5-12 m", 5.0, 12.0), ("I3 < 5 m", 0.0, 5.0))
EDGE_INNER_M = 0.3  # paper: radar penetrates ~0.3 m into the body contour
EDGE_OUTER_M = 0.2  # [EST] tolerance outside the contour (range cell, azimuth error, smear)
HEATMAP_BIN_M = 0.1  # paper: 10 x 10 cm bins
SIDES = ("front", "back", "left", "right")
# heatmaps shift each half of a target so its sides land on this car's (length, width):
# the edge bands of targets of different sizes then add up, their depth kept exact
REFERENCE_BOX = (4.5, 1.8)

# Paper Table I: all detections, all edges, front, back, left, right (counts) and the
# percentages as printed there (all: of RDL-NativeDB; edges: of all; sides: of edges).
PAPER_TABLE_I_PCT = {
    "SRR native": (None, 50, 19, 10, 41, 30),
    "RDL native": (None, 55, 9, 5, 46, 40),
    "RDL wheel": (67, 60, 3, 4, 50, 43),
    "RDL wheelext": (33, 47, 25, 7, 33, 35),
}
PAPER_TABLE_I = {
    "SRR native": (81395, 40591, 7459, 3829, 16853, 12450),
    "RDL native": (8039326, 4450437, 379383, 208638, 2044870, 1817546),
    "RDL wheel": (5391276, 3213995, 79518, 122306, 1629655, 1382516),
    "RDL wheelext": (2620614, 1219715, 299429, 85659, 404433, 430194),
}


def interval_index(distance: np.ndarray | float) -> np.ndarray:
    """0 (I1 >= 12 m), 1 (5-12 m) or 2 (< 5 m) per distance (m); -1 for NaN."""
    d = np.asarray(distance, dtype=np.float64)
    out = np.where(d >= 12.0, 0, np.where(d >= 5.0, 1, 2))
    return np.where(np.isfinite(d), out, -1)


def family_key(run: Run) -> str:
    """Scenario family of a run; evasive runs add their manoeuvre (evasive/brake, ...)."""
    manoeuvre = run.scenario.get("manoeuvre")
    return f"{run.family}/{manoeuvre}" if manoeuvre else run.family


def extract_run(run: Run, sensor: RadarSensor, config: WheelConfig | None = None) -> list[WheelExtraction]:
    """`extract_wheels` on every frame; frame i of run r draws from default_rng([run_id, i])."""
    return [extract_wheels(f, np.random.default_rng([run.run_id, i]), sensor=sensor, config=config)
            for i, f in enumerate(run.frames)]


def _sensor_of(path: str | os.PathLike[str]) -> RadarSensor:
    return get_sensor(open_info(path)["sensor"])


# --- wheel precision / recall ----------------------------------------------------------------

@dataclass
class WheelScores:
    """Point counts tp / fp / fn of wheel detections per (family, interval index)."""

    counts: dict[tuple[str, int], np.ndarray] = field(
        default_factory=lambda: defaultdict(lambda: np.zeros(3, np.int64)))
    frames: dict[tuple[str, int], int] = field(default_factory=lambda: defaultdict(int))

    def add(self, family: str, interval: int, truth: np.ndarray, predicted: np.ndarray) -> None:
        c = self.counts[(family, interval)]
        c += [int(np.sum(truth & predicted)), int(np.sum(~truth & predicted)), int(np.sum(truth & ~predicted))]
        self.frames[(family, interval)] += 1

    def total(self, family: str | None = None, interval: int | None = None) -> np.ndarray:
        out = np.zeros(3, np.int64)
        for (f, i), c in self.counts.items():
            if (family is None or f == family) and (interval is None or i == interval):
                out += c
        return out

    @staticmethod
    def precision_recall(c: np.ndarray) -> tuple[float, float]:
        tp, fp, fn = (int(x) for x in c)
        return (tp / (tp + fp) if tp + fp else math.nan, tp / (tp + fn) if tp + fn else math.nan)


def score_wheels(path: str | os.PathLike[str], config: WheelConfig | None = None,
                 progress: Callable[[Iterable], Iterable] | None = None) -> WheelScores:
    """Wheel-point precision / recall of `extract_wheels` against the labels (part == WHEEL).

    Frames without valid target truth are left out (no distance interval).
    """
    sensor = _sensor_of(path)
    scores = WheelScores()
    runs: Iterable[Run] = iter_runs(path)
    for run in progress(runs) if progress else runs:
        fam = family_key(run)
        dist = np.hypot(run.truth["x"], run.truth["y"])
        for f, ext, d, valid in zip(run.frames, extract_run(run, sensor, config), dist, run.truth_valid):
            if valid:
                scores.add(fam, int(interval_index(d)), f.part == int(Part.WHEEL), ext.wheel_mask)
    return scores


def _fmt(x: float) -> str:
    return "  -  " if math.isnan(x) else f"{x:.3f}"


def format_wheel_scores(scores: WheelScores, title: str = "") -> str:
    head = f"{'family':16s} {'interval':11s} {'frames':>6s} {'wheel pts':>9s} {'precision':>9s} {'recall':>7s}"
    lines = [title, head, "-" * len(head)] if title else [head, "-" * len(head)]
    families = sorted({f for f, _ in scores.counts})
    for fam in [*families, "all"]:
        for i, (name, _, _) in enumerate(INTERVALS):
            c = scores.total(None if fam == "all" else fam, i)
            n_frames = sum(v for (f, j), v in scores.frames.items() if (fam == "all" or f == fam) and j == i)
            if not n_frames:
                continue
            p, r = scores.precision_recall(c)
            lines.append(f"{fam:16s} {name:11s} {n_frames:6d} {int(c[0] + c[2]):9d} {_fmt(p):>9s} {_fmt(r):>7s}")
        c = scores.total(None if fam == "all" else fam)
        p, r = scores.precision_recall(c)
        n_frames = sum(v for (f, _), v in scores.frames.items() if fam == "all" or f == fam)
        lines.append(f"{fam:16s} {'total':11s} {n_frames:6d} {int(c[0] + c[2]):9d} {_fmt(p):>9s} {_fmt(r):>7s}")
    return "\n".join(lines)


# --- Table I and heatmaps ----------------------------------------------------------------------

def target_frame(pc: PointCloud, truth: np.void | dict) -> tuple[np.ndarray, np.ndarray]:
    """Detections in the target frame (x forward along the heading, y left, origin box centre), m."""
    c, s = math.cos(float(truth["heading"])), math.sin(float(truth["heading"]))
    dx, dy = pc.x - float(truth["x"]), pc.y - float(truth["y"])
    return c * dx + s * dy, -s * dx + c * dy


def edge_sides(u: np.ndarray, w: np.ndarray, length: float, width: float, inner: float = EDGE_INNER_M,
               outer: float = EDGE_OUTER_M) -> np.ndarray:
    """Nearest side per target-frame point: 0 front, 1 back, 2 left, 3 right; -1 not an edge detection.

    A point is an edge detection when it lies within the box grown by `outer` and its
    distance inside the nearest side is at most `inner` (negative distances are outside).
    """
    u = np.asarray(u, dtype=np.float64)
    w = np.asarray(w, dtype=np.float64)
    inside = np.stack([0.5 * length - u, u + 0.5 * length, 0.5 * width - w, w + 0.5 * width], axis=-1)
    nearest = np.argmin(inside, axis=-1)
    depth = np.take_along_axis(inside, nearest[..., None], axis=-1)[..., 0]
    within = (inside >= -outer).all(axis=-1) & (depth <= inner)
    return np.where(within, nearest, -1)


@dataclass
class Distribution:
    """Table I counts and heatmaps per variant label ("RDL native", ...)."""

    counts: dict[str, np.ndarray] = field(default_factory=dict)  # all, edges, front, back, left, right
    heatmaps: dict[str, np.ndarray] = field(default_factory=dict)  # (4 intervals incl. all, nx, ny)
    extent: tuple[float, float, float, float] = (-4.0, 4.0, -2.5, 2.5)  # u_min, u_max, w_min, w_max (m)
    box: tuple[float, float] = REFERENCE_BOX  # outline drawn on the heatmaps (m)
    frames: dict[str, int] = field(default_factory=dict)  # frames with valid truth per sensor ("RDL", ...)


def _edges_u_w(extent: tuple[float, float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    u0, u1, w0, w1 = extent
    return (np.arange(u0, u1 + 1e-9, HEATMAP_BIN_M), np.arange(w0, w1 + 1e-9, HEATMAP_BIN_M))


def distribution(path: str | os.PathLike[str], variants: Sequence[str] = ("native", "wheel", "wheelext"),
                 config: WheelConfig | None = None, inner: float = EDGE_INNER_M, outer: float = EDGE_OUTER_M,
                 progress: Callable[[Iterable], Iterable] | None = None, out: Distribution | None = None
                 ) -> Distribution:
    """Table I counts and target-frame heatmaps of `path`, one entry per variant.

    All detections of every frame count under "all"; edges and heatmaps use the frames
    with valid truth. Several files (RDL, SRR) may accumulate into one `out`.
    """
    sensor = _sensor_of(path)
    dist = Distribution() if out is None else out
    bu, bw = _edges_u_w(dist.extent)
    runs: Iterable[Run] = iter_runs(path)
    for run in progress(runs) if progress else runs:
        need_ext = any(v != "native" for v in variants)
        exts = extract_run(run, sensor, config) if need_ext else [None] * run.n_frames
        dvals = interval_index(np.hypot(run.truth["x"], run.truth["y"]))
        for f, ext, t, valid, iv in zip(run.frames, exts, run.truth, run.truth_valid, dvals):
            if valid:
                dist.frames[sensor.name.upper()] = dist.frames.get(sensor.name.upper(), 0) + 1
            for v in variants:
                label = f"{sensor.name.upper()} {v}"
                pc = make_variant(f, v, ext) if v != "native" else f
                counts = dist.counts.setdefault(label, np.zeros(6, np.int64))
                heat = dist.heatmaps.setdefault(label, np.zeros((4, bu.size - 1, bw.size - 1), np.int64))
                counts[0] += len(pc)
                if not valid or not len(pc):
                    continue
                u, w = target_frame(pc, t)
                side = edge_sides(u, w, float(t["length"]), float(t["width"]), inner, outer)
                counts[1] += int(np.sum(side >= 0))
                counts[2:] += np.bincount(side[side >= 0], minlength=4)
                us = u + np.sign(u) * 0.5 * (REFERENCE_BOX[0] - float(t["length"]))
                ws = w + np.sign(w) * 0.5 * (REFERENCE_BOX[1] - float(t["width"]))
                h, _, _ = np.histogram2d(us, ws, bins=(bu, bw))
                heat[0] += h.astype(np.int64)
                heat[1 + int(iv)] += h.astype(np.int64)
    return dist


def _pct(part: float, whole: float) -> str:
    return "  -" if not whole else f"{100.0 * part / whole:3.0f}"


def format_distribution(dist: Distribution) -> str:
    """Table I, ours beside the paper's: edges in percent of all detections, sides in percent
    of all edges, Wheel / WheelExt "all" in percent of Native (the paper's percentages as
    printed there)."""
    rows = ("All detections", "All edges", "Front", "Back", "Left", "Right")
    lines = []
    ours_cols = list(dist.counts)
    head = f"{'ours':7s} {'area':15s}" + "".join(f"{c:>22s}" for c in ours_cols)
    lines += [head, "-" * len(head)]
    for r, name in enumerate(rows):
        cells = []
        for c in ours_cols:
            v = dist.counts[c]
            native = dist.counts.get(c.split()[0] + " native")
            if r == 0:
                ref = None if c.endswith("native") or native is None else native[0]
                pct = f" ({_pct(v[0], ref)} %)" if ref is not None else "       "
            else:
                pct = f" ({_pct(v[r], v[0] if r == 1 else v[1])} %)"
            cells.append(f"{int(v[r]):>14d}{pct}")
        lines.append(f"{'':7s} {name:15s}" + "".join(f"{x:>22s}" for x in cells))
    lines.append("")
    head = f"{'paper':7s} {'area':15s}" + "".join(f"{c:>22s}" for c in PAPER_TABLE_I)
    lines += [head, "-" * len(head)]
    for r, name in enumerate(rows):
        cells = []
        for c, counts in PAPER_TABLE_I.items():
            p = PAPER_TABLE_I_PCT[c][r]
            cells.append(f"{counts[r]:>14d}" + (f" ({p:3d} %)" if p is not None else "       "))
        lines.append(f"{'':7s} {name:15s}" + "".join(f"{x:>22s}" for x in cells))
    return "\n".join(lines)


def save_heatmaps(dist: Distribution, out_dir: str | os.PathLike[str], inner: float = EDGE_INNER_M) -> list[Path]:
    """One PNG per variant: cumulative detections in 10 x 10 cm bins of the target frame, panels
    all / I1 / I2 / I3, with the chassis outline and the inner edge of the 0.3 m band.
    Files are written atomically (`perception.evaluation.plots.save_png`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    length, width = dist.box
    u0, u1, w0, w1 = dist.extent
    written = []
    for label, heat in dist.heatmaps.items():
        fig, axes = plt.subplots(1, 4, figsize=(16, 3.6), constrained_layout=True)
        titles = ("all distances", *(name for name, _, _ in INTERVALS))
        for ax, h, title in zip(axes, heat, titles):
            vmax = max(int(h.max()), 1)
            im = ax.imshow(np.where(h > 0, h, np.nan).T, origin="lower", extent=(u0, u1, w0, w1), aspect="equal",
                           cmap="viridis", norm=LogNorm(vmin=1, vmax=vmax) if vmax > 1 else None,
                           interpolation="nearest")
            for grow, style in ((0.0, "-"), (-inner, "--")):
                hl, hw = 0.5 * length + grow, 0.5 * width + grow
                ax.plot([-hl, hl, hl, -hl, -hl], [-hw, -hw, hw, hw, -hw], "k" + style, lw=1.0)
            ax.set_title(f"{label}, {title}: {int(h.sum())} det.", fontsize=9)
            ax.set_xlabel("x target frame (m, forward)")
            ax.set_ylabel("y (m, left)")
            fig.colorbar(im, ax=ax, shrink=0.8, label="detections / 10x10 cm")
        path = out / f"heatmap_{label.lower().replace(' ', '_')}.png"
        try:
            save_png(fig, path, dpi=90)
        finally:
            plt.close(fig)
        written.append(path)
    return written
