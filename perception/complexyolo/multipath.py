"""Suppression of double-bounce ghost boxes.

A car's strongest returns (its surfaces facing the sensor) that bounce car -> ego -> car -> sensor
arrive at twice their path range, on the same bearing, with twice the Doppler
(`perception.scene.double_bounce_ghosts`); in the BEV image they form a dimmer cluster at twice the
distance of the car's near side, which the detector can take for a car. `suppress_double_bounce` drops
a box whose centre lies where the ghost of a better-scored box falls, seen from a mount: distance
between twice the near side's (box distance minus its half-diagonal, up to the box distance) widened by
`range_tol_m`, bearing within the larger of `bearing_tol_rad` and half the angle the box's half-diagonal
subtends. A real car there would be mostly hidden behind the first one (the scene occludes it).
"""

from __future__ import annotations

import math

import numpy as np

from perception.sensors import RadarSensor

__all__ = ["suppress_double_bounce"]


def suppress_double_bounce(boxes: np.ndarray, scores: np.ndarray, sensor: RadarSensor | None = None,
                           range_tol_m: float = 1.0, bearing_tol_rad: float = math.radians(4.0)) -> np.ndarray:
    """Boolean keep mask over `boxes` (K, 5: x, y, length, width, heading; fused frame) with `scores` (K,).

    `sensor`: the set-up whose mounts the ghosts come from (None: one radar at the origin)."""
    boxes = np.asarray(boxes, dtype=np.float64)
    scores = np.asarray(scores, dtype=np.float64)
    if boxes.ndim != 2 or boxes.shape[1] < 2 or scores.shape != (boxes.shape[0],):
        raise ValueError(f"boxes must be (K, 5) and scores (K,), got {boxes.shape} and {scores.shape}")
    if not (range_tol_m > 0 and bearing_tol_rad > 0):
        raise ValueError(f"range_tol_m and bearing_tol_rad must be > 0, got {range_tol_m!r}, {bearing_tol_rad!r}")
    keep = np.ones(len(boxes), dtype=bool)
    if len(boxes) < 2:
        return keep
    half_diag = 0.5 * np.hypot(boxes[:, 2], boxes[:, 3])
    mounts = [(0.0, 0.0)] if sensor is None else [(m.x, m.y) for m in sensor.mounts]
    for mx, my in mounts:
        dx, dy = boxes[:, 0] - mx, boxes[:, 1] - my
        r, bearing = np.hypot(dx, dy), np.arctan2(dy, dx)
        lo = 2.0 * np.maximum(r - half_diag, 0.0) - range_tol_m  # ghost distances of box i's near side
        hi = 2.0 * r + range_tol_m
        tol = np.maximum(bearing_tol_rad, 0.5 * np.arctan2(half_diag, np.maximum(r, 1e-9)))
        # ghost[j, i]: box j sits where the double bounce of box i falls, and i scores higher
        off = (bearing[:, None] - bearing[None, :] + math.pi) % (2 * math.pi) - math.pi
        ghost = ((r[:, None] >= lo[None, :]) & (r[:, None] <= hi[None, :]) & (np.abs(off) <= tol[None, :])
                 & (scores[None, :] > scores[:, None]))
        keep &= ~ghost.any(axis=1)
    return keep
