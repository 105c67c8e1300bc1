"""Per-frame association of object estimates to ground-truth objects.

Rule: globally optimal one-to-one assignment (Hungarian, `scipy.optimize.linear_sum_assignment`)
on the Euclidean distance between box centres in the x-y plane, then every pair farther
apart than `gate` (m) is dropped. A truth without a pair is a false negative, an estimate
without a pair a false positive. The default gate, 2.5 m, is about half a car length plus
the SRR range resolution: an estimate within it lies on or next to the object's box.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from perception.types import ObjectEstimate, VehicleState

__all__ = ["DEFAULT_GATE_M", "FrameMatch", "match_frame"]

DEFAULT_GATE_M = 2.5


@dataclass(frozen=True)
class FrameMatch:
    """Result of `match_frame`.

    pairs: int array (k, 2) of (estimate index, truth index), sorted by truth index.
    distances: float array (k,), centre distance of each pair (m).
    unmatched_estimates, unmatched_truths: int arrays of the indices left without a pair.
    """

    pairs: np.ndarray
    distances: np.ndarray
    unmatched_estimates: np.ndarray
    unmatched_truths: np.ndarray


def check_gate(gate: float) -> float:
    if isinstance(gate, bool) or not isinstance(gate, (int, float, np.floating, np.integer)):
        raise TypeError(f"gate must be a positive number of metres, got {gate!r}")
    gate = float(gate)
    if not math.isfinite(gate) or gate <= 0:
        raise ValueError(f"gate must be finite and > 0 (m), got {gate}")
    return gate


def _centres(items: Sequence[object], name: str, kind: type) -> np.ndarray:
    if isinstance(items, (str, bytes)) or not isinstance(items, Sequence):
        raise TypeError(f"{name} must be a sequence of {kind.__name__}, got {type(items).__name__}")
    for i, it in enumerate(items):
        if not isinstance(it, kind):
            raise TypeError(f"{name}[{i}] must be a {kind.__name__}, got {type(it).__name__}")
    xy = np.array([(it.x, it.y) for it in items], dtype=np.float64).reshape(-1, 2)
    if not np.all(np.isfinite(xy)):
        raise ValueError(f"{name} holds a non-finite centre position")
    return xy


def match_frame(estimates: Sequence[ObjectEstimate], truths: Sequence[VehicleState],
                gate: float = DEFAULT_GATE_M) -> FrameMatch:
    """Match the estimates of one frame to its ground-truth objects (see the module rule).

    Args:
        estimates: the perceiver's output for the frame.
        truths: ground truth of the objects present in the frame (same frame as the estimates).
        gate: largest centre distance (m) of an accepted pair, > 0.
    """
    gate = check_gate(gate)
    e = _centres(estimates, "estimates", ObjectEstimate)
    g = _centres(truths, "truths", VehicleState)
    empty = np.zeros(0, dtype=np.int64)
    if len(e) == 0 or len(g) == 0:
        return FrameMatch(np.zeros((0, 2), dtype=np.int64), np.zeros(0), np.arange(len(e)), np.arange(len(g)))
    dist = np.hypot(e[:, None, 0] - g[None, :, 0], e[:, None, 1] - g[None, :, 1])
    # Pairs beyond the gate cost more than any admissible set, so the assignment never
    # trades an admissible pair for an inadmissible one.
    cost = np.where(dist <= gate, dist, gate * (len(e) + len(g) + 1.0))
    rows, cols = linear_sum_assignment(cost)
    keep = dist[rows, cols] <= gate
    rows, cols = rows[keep], cols[keep]
    order = np.argsort(cols, kind="stable")
    rows, cols = rows[order], cols[order]
    pairs = np.column_stack([rows, cols]).astype(np.int64) if len(rows) else np.zeros((0, 2), dtype=np.int64)
    un_e = np.setdiff1d(np.arange(len(e)), rows).astype(np.int64) if len(e) else empty
    un_g = np.setdiff1d(np.arange(len(g)), cols).astype(np.int64)
    return FrameMatch(pairs, dist[rows, cols], un_e, un_g)
