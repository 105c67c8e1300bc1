"""Trajectory plots like the paper's Fig. 12: reference path dashed, predicted centres as triangles.

Bird's-eye view in the sensor frame: x (forward) up, y (left) to the left, the sensor
at the origin. One colour per run. Written with matplotlib's Agg backend (no display).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from perception.atomic import atomic_path
from perception.evaluation.metrics import EvaluationResult

__all__ = ["plot_trajectories", "save_png"]


def plot_trajectories(result: EvaluationResult, path: str | os.PathLike[str],
                      runs: Sequence[int | str] | None = None, title: str = "") -> Path:
    """Plot truth (dashed) and matched estimates (triangles) of `runs` (default: all) into a PNG at `path`."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    ids = [r["run_id"] for r in result.runs] if runs is None else list(runs)
    if not ids:
        raise ValueError("no runs to plot")
    fig = Figure(figsize=(6.0, 6.0), dpi=110)
    ax = fig.add_subplot(1, 1, 1)
    cmap = matplotlib.colormaps["tab10"]
    label_of = {r["run_id"]: f"{r['family']}/{r['label']}" for r in result.runs}
    for k, rid in enumerate(ids):
        truth, est = result.trajectory(rid)
        colour = cmap(k % 10)
        ax.plot(-truth[:, 1], truth[:, 0], "--", color=colour, lw=1.0)
        ok = np.isfinite(est[:, 0])
        ax.plot(-est[ok, 1], est[ok, 0], "^", color=colour, ms=3.5, label=label_of[rid])
    ax.add_patch(Rectangle((-0.9, -1.0), 1.8, 1.0, fill=False, color="black", lw=1.2))
    ax.set_xlabel("y (m, left is left)")
    ax.set_ylabel("x (m, forward)")
    ticks = ax.get_xticks()
    ax.set_xticks(ticks)
    ax.set_xticklabels([f"{(-t) + 0.0:g}" for t in ticks])
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, lw=0.3)
    ax.legend(fontsize=6, loc="best")
    ax.set_title(title or "reference (dashed) and predicted centre (triangles)", fontsize=9)
    return save_png(fig, path)


def save_png(fig: Any, path: str | os.PathLike[str], dpi: float = 100) -> Path:
    """Write a matplotlib figure as PNG atomically (no half file), its folder made if missing, without
    the "Software" metadata, so the same figure gives the same bytes."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi, metadata={"Software": None})
    return path
