"""Exact geometry of oriented rectangles: overlap, distance, time to collision, first contact.

Boxes are (x, y, heading, length, width) with (x, y) the box centre. Touching
counts as contact. Everything is continuous in time: no sampling.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

Pose = tuple[float, float, float]  # x, y, heading

# Position tolerance of the contact search. At 1 mm/s closing speed this is 1 ms.
CONTACT_TOLERANCE_M = 1e-6


def corner_points(box) -> list[tuple[float, float]]:
    """Corners of box (x, y, heading, length, width): front-right, front-left, rear-left, rear-right."""
    x, y, h, length, width = box
    c, s = math.cos(h), math.sin(h)
    ux, uy, vx, vy = 0.5 * length * c, 0.5 * length * s, -0.5 * width * s, 0.5 * width * c
    return [(x + ux - vx, y + uy - vy), (x + ux + vx, y + uy + vy), (x - ux + vx, y - uy + vy), (x - ux - vx, y - uy - vy)]


def box_corners(x: float, y: float, heading: float, length: float, width: float) -> np.ndarray:
    """(4, 2) array of `corner_points`."""
    return np.array(corner_points((x, y, heading, length, width)))


def _axes_and_radii(boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit axes (N, 2, 2) [long, lat] and half extents (N, 2) of boxes (N, 5)."""
    h = boxes[:, 2]
    c, s = np.cos(h), np.sin(h)
    axes = np.stack([np.stack([c, s], -1), np.stack([-s, c], -1)], 1)
    half = 0.5 * boxes[:, 3:5]
    return axes, half, boxes[:, 0:2]


def _separated(ca: list, cb: list) -> bool:
    """Separating-axis test on the edge normals of both rectangles (touching is not separated)."""
    for poly in (ca, cb):
        for i in (0, 1):
            (x0, y0), (x1, y1) = poly[i], poly[i + 1]
            nx, ny = y1 - y0, x0 - x1
            pa = [nx * px + ny * py for px, py in ca]
            pb = [nx * px + ny * py for px, py in cb]
            if max(pa) < min(pb) or max(pb) < min(pa):
                return True
    return False


def _point_segments(p: tuple[float, float], poly: list) -> float:
    best = math.inf
    px, py = p
    for i in range(4):
        (x0, y0), (x1, y1) = poly[i], poly[(i + 1) % 4]
        ex, ey = x1 - x0, y1 - y0
        t = ((px - x0) * ex + (py - y0) * ey) / (ex * ex + ey * ey)
        t = 0.0 if t < 0.0 else 1.0 if t > 1.0 else t
        best = min(best, math.hypot(px - x0 - t * ex, py - y0 - t * ey))
    return best


def box_distance(a, b) -> float:
    """Euclidean distance (m) between two boxes; 0 when they touch or overlap.

    Plain Python on purpose: for one pair of rectangles it is ~10x faster than numpy.
    """
    ca, cb = corner_points(a), corner_points(b)
    if not _separated(ca, cb):
        return 0.0
    return min(min(_point_segments(p, cb) for p in ca), min(_point_segments(p, ca) for p in cb))


def point_box_distance(p: tuple[float, float], box) -> float:
    """Signed distance (m) from point p to box (x, y, heading, length, width): negative inside it."""
    x, y, h, length, width = box
    c, s = math.cos(h), math.sin(h)
    dx, dy = p[0] - x, p[1] - y
    ex = abs(c * dx + s * dy) - 0.5 * length
    ey = abs(-s * dx + c * dy) - 0.5 * width
    if ex > 0 or ey > 0:
        return math.hypot(max(ex, 0.0), max(ey, 0.0))
    return max(ex, ey)


def boxes_overlap(a, b) -> bool:
    """True when box a and box b touch or overlap."""
    return not _separated(corner_points(a), corner_points(b))


def distance_lower_bound(a, b) -> float:
    """Centre distance minus both half diagonals: a cheap lower bound of `box_distance`."""
    return math.hypot(b[0] - a[0], b[1] - a[1]) - 0.5 * (math.hypot(a[3], a[4]) + math.hypot(b[3], b[4]))


def time_to_collision(
    a: np.ndarray, va: np.ndarray, b: np.ndarray, vb: np.ndarray
) -> np.ndarray:
    """Time (s) until box a and each box b first touch, both keeping velocity and heading.

    Swept separating-axis test: on each of the four axes the projections
    overlap during an interval linear in t; contact is the intersection of
    the intervals (exact for convex polygons). 0 if touching now, inf if never.

    a: (5,) box, va: (2,) velocity; b: (N, 5) boxes, vb: (N, 2) velocities.
    """
    a = np.asarray(a, dtype=float).reshape(1, 5)
    b = np.atleast_2d(np.asarray(b, dtype=float))
    vrel = np.atleast_2d(np.asarray(vb, dtype=float)) - np.asarray(va, dtype=float).reshape(1, 2)
    ax_a, half_a, ca = _axes_and_radii(a)
    ax_b, half_b, cb = _axes_and_radii(b)
    axes = np.concatenate([np.broadcast_to(ax_a, ax_b.shape), ax_b], 1)
    ra = np.abs(np.einsum("nkd,njd->nkj", axes, np.broadcast_to(ax_a, ax_b.shape))) @ half_a[0]
    rb = np.einsum("nkj,nj->nk", np.abs(np.einsum("nkd,njd->nkj", axes, ax_b)), half_b)
    r = ra + rb
    d0 = np.einsum("nkd,nd->nk", axes, cb - ca)
    s = np.einsum("nkd,nd->nk", axes, vrel)
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-r - d0) / s
        t2 = (r - d0) / s
    lo = np.minimum(t1, t2)
    hi = np.maximum(t1, t2)
    still = np.abs(s) < 1e-12
    inside = np.abs(d0) <= r
    lo = np.where(still, np.where(inside, -np.inf, np.inf), lo)
    hi = np.where(still, np.where(inside, np.inf, -np.inf), hi)
    t_enter = lo.max(1)
    t_exit = hi.min(1)
    hit = (t_enter <= t_exit) & (t_exit >= 0.0)
    return np.where(hit, np.maximum(t_enter, 0.0), np.inf)


def first_contact(
    pose_a: Callable[[float], Pose],
    dims_a: tuple[float, float],
    pose_b: Callable[[float], Pose],
    dims_b: tuple[float, float],
    t0: float,
    t1: float,
    speed_bound: float,
    tolerance_m: float = CONTACT_TOLERANCE_M,
    max_iterations: int = 100_000,
) -> float | None:
    """Earliest t in [t0, t1] at which the two moving boxes touch, or None.

    Conservative advancement: with `speed_bound` an upper bound of how fast
    any point of one box moves relative to the other on [t0, t1], the boxes
    cannot touch before t + distance / speed_bound, so stepping by that never
    passes the contact and never tunnels through a thin overlap.
    """
    if not speed_bound > 0.0:
        speed_bound = 1e-9
    t = t0
    for _ in range(max_iterations):
        a = (*pose_a(t), *dims_a)
        b = (*pose_b(t), *dims_b)
        d = distance_lower_bound(a, b)  # far apart: skip the exact distance
        if d <= 1.0:
            d = box_distance(a, b)
            if d <= tolerance_m:
                return t
        t += d / speed_bound
        if t > t1:
            return None
    raise RuntimeError("first_contact did not converge; check speed_bound")
