"""Suppression of double-bounce ghost boxes.

A car's strongest returns (its surfaces facing the sensor) that bounce car -> ego -> car -> sensor
arrive at twice their path range, on the same bearing, with twice the Doppler
(`perception.scene.double_bounce_ghosts`); in the BEV image they form a dimmer cluster at twice the
distance of the car's near side, which the detector can take for a car. `suppress_double_bounce` goes
through the boxes best score first and drops a box whose centre lies where the ghost of a better box it
kept falls, seen from a mount that has that box (partly) in view: farther than it, at a distance between twice
the near side's (box distance minus its half-diagonal) and twice the box distance, widened by
`range_tol_m`, and on its bearing, within the larger of `bearing_tol_rad` and half the angle the box's
half-diagonal subtends. A real car there would be mostly hidden behind the first one (the scene
occludes it). A box with a NaN coordinate, size or score neither drops nor is dropped.
"""

from __future__ import annotations

import math

import numpy as np

from perception.sensors import RadarSensor

__all__ = ["suppress_double_bounce"]


def suppress_double_bounce(boxes: np.ndarray, scores: np.ndarray, sensor: RadarSensor | None = None,
                           range_tol_m: float = 1.0, bearing_tol_rad: float = math.radians(4.0)) -> np.ndarray:
    """Boolean keep mask over `boxes` (K, 5: x, y, length, width, heading; fused frame) with `scores` (K,).

    `sensor`: the set-up whose mounts the ghosts come from (None: one radar at the origin looking along +x,
    seeing every bearing)."""
    boxes = np.asarray(boxes, dtype=np.float64)
    scores = np.asarray(scores, dtype=np.float64)
    if boxes.ndim != 2 or boxes.shape[1] != 5 or scores.shape != (boxes.shape[0],):
        raise ValueError(f"boxes must be (K, 5) and scores (K,), got {boxes.shape} and {scores.shape}")
    if not (range_tol_m > 0 and bearing_tol_rad > 0):
        raise ValueError(f"range_tol_m and bearing_tol_rad must be > 0, got {range_tol_m!r}, {bearing_tol_rad!r}")
    n = len(boxes)
    keep = np.ones(n, dtype=bool)
    if n < 2:
        return keep
    half_diag = 0.5 * np.hypot(boxes[:, 2], boxes[:, 3])
    mounts = [(0.0, 0.0, 0.0, math.pi)] if sensor is None else [
        (m.x, m.y, m.yaw, sensor.fov_half_rad) for m in sensor.mounts]
    # ghost[j, i]: box j sits where the double bounce of box i falls, seen from some mount that sees box i
    ghost = np.zeros((n, n), dtype=bool)
    for mx, my, yaw, fov in mounts:
        dx, dy = boxes[:, 0] - mx, boxes[:, 1] - my
        r, bearing = np.hypot(dx, dy), np.arctan2(dy, dx)
        # box i must be (partly) in this mount's view and clear of the mount (a box on the sensor has no bearing)
        extent = np.arctan2(half_diag, np.maximum(r, 1e-9))
        seen = (np.abs((bearing - yaw + math.pi) % (2 * math.pi) - math.pi) <= fov + extent) & (r > half_diag)
        lo = 2.0 * (r - half_diag) - range_tol_m  # ghost distances of box i's near side ...
        hi = 2.0 * r + range_tol_m  # ... to its centre
        tol = np.maximum(bearing_tol_rad, 0.5 * extent)
        off = (bearing[:, None] - bearing[None, :] + math.pi) % (2 * math.pi) - math.pi
        ghost |= ((r[:, None] >= lo[None, :]) & (r[:, None] <= hi[None, :]) & (r[:, None] > r[None, :])
                  & (np.abs(off) <= tol[None, :]) & seen[None, :])
    # best first: only a box that is kept drops others (as in NMS)
    for i in np.argsort(-scores, kind="stable"):
        if keep[i]:
            below = scores < scores[i]
            keep &= ~(ghost[:, i] & below)
    return keep
