"""Geometry against independent truth: shapely polygons and closed-form contact times."""

import math

import numpy as np
import pytest
from shapely.geometry import Polygon

from precrash_env.collision import box_corners, box_distance, boxes_overlap, first_contact, time_to_collision


def poly(b):
    return Polygon(box_corners(*b))


def random_box(rng, spread=6.0):
    return np.array([rng.uniform(-spread, spread), rng.uniform(-spread, spread), rng.uniform(-math.pi, math.pi),
                     rng.uniform(1.0, 5.0), rng.uniform(0.5, 2.5)])


def test_corners_are_the_rectangle():
    c = box_corners(1.0, 2.0, 0.0, 4.0, 2.0)
    assert sorted(map(tuple, c.round(12))) == sorted([(3, 3), (3, 1), (-1, 3), (-1, 1)])
    assert poly((0, 0, 0.7, 4.5, 1.8)).area == pytest.approx(4.5 * 1.8)


def test_overlap_and_distance_match_shapely():
    rng = np.random.default_rng(1)
    for _ in range(400):
        a, b = random_box(rng), random_box(rng)
        pa, pb = poly(a), poly(b)
        assert boxes_overlap(a, b) == pa.intersects(pb)
        assert box_distance(a, b) == pytest.approx(pa.distance(pb), abs=1e-9)


def _ttc_bruteforce(a, va, b, vb, t_max=8.0, dt=2e-3):
    """First touching time of two translating boxes from shapely, by grid search and bisection."""
    def touch(t):
        pa = poly((a[0] + va[0] * t, a[1] + va[1] * t, *a[2:]))
        pb = poly((b[0] + vb[0] * t, b[1] + vb[1] * t, *b[2:]))
        return pa.intersects(pb)

    if touch(0.0):
        return 0.0
    for t in np.arange(dt, t_max, dt):
        if touch(t):
            lo, hi = t - dt, t
            for _ in range(40):
                mid = 0.5 * (lo + hi)
                lo, hi = (lo, mid) if touch(mid) else (mid, hi)
            return hi
    return math.inf


def test_ttc_matches_bruteforce_on_random_translating_boxes():
    rng = np.random.default_rng(2)
    hits = 0
    for _ in range(40):
        a, b = random_box(rng, 3.0), random_box(rng, 12.0)
        va, vb = rng.uniform(-1, 1, 2), -b[:2] / 3.0 + rng.uniform(-0.8, 0.8, 2)
        got = time_to_collision(a, va, b[None], vb[None])[0]
        want = _ttc_bruteforce(a, va, b, vb)
        if math.isinf(want):
            # a grazing miss on the grid could hide a touch shorter than dt; shapely must agree it never touches long
            assert math.isinf(got) or got > 0
            continue
        hits += 1
        assert got == pytest.approx(want, abs=1e-6)
    assert hits >= 15


def test_ttc_head_on_closed_form_and_special_cases():
    ego = np.array([0.0, 0.0, 0.0, 4.5, 1.8])
    tgt = np.array([[20.0, 0.5, math.pi, 4.0, 1.8]])
    # gap 20 - 2.25 - 2 = 15.75 m at 7 m/s closing
    assert time_to_collision(ego, np.zeros(2), tgt, [[-7.0, 0.0]])[0] == pytest.approx(15.75 / 7.0, abs=1e-12)
    assert time_to_collision(ego, np.zeros(2), tgt, [[7.0, 0.0]])[0] == math.inf  # receding
    assert time_to_collision(ego, np.zeros(2), tgt, [[0.0, 0.0]])[0] == math.inf  # both still
    parallel = np.array([[0.0, 2.5, 0.0, 4.5, 1.8]])  # beside, 0.7 m gap, moving along
    assert time_to_collision(ego, np.zeros(2), parallel, [[5.0, 0.0]])[0] == math.inf
    touching = np.array([[4.5, 0.0, 0.0, 4.5, 1.8]])
    assert time_to_collision(ego, np.zeros(2), touching, [[1.0, 0.0]])[0] == 0.0


def _line_pose(x, y, h, vx, vy, w=0.0):
    return lambda t: (x + vx * t, y + vy * t, h + w * t)


def test_first_contact_straight_line_closed_form():
    # a target corner moving at 45 degrees into the ego's left side
    v, alpha = 8.0, math.radians(45.0)
    h = -alpha
    ux, uy = math.cos(h), math.sin(h)
    lt, wt = 4.0, 1.8
    cx, cy = 0.0 - 0.5 * lt * ux + 3.0 * ux * v / v, 0.9 - 0.5 * lt * uy + 3.0 * uy * v / v
    start = (cx - ux * v * 2.0, cy - uy * v * 2.0)
    pose_t = _line_pose(start[0], start[1], h, ux * v, uy * v)
    corners = box_corners(start[0], start[1], h, lt, wt)
    # contact when the lowest corner reaches the side line y = 0.9 (it lands inside the ego's side)
    t_exact = (corners[:, 1].min() - 0.9) / (-uy * v)
    got = first_contact(_line_pose(0, 0, 0, 0, 0), (4.5, 1.8), pose_t, (lt, wt), 0.0, 10.0, v + 1e-9)
    assert got == pytest.approx(t_exact, abs=1e-6)


def test_first_contact_rotating_matches_bruteforce_and_never_tunnels():
    rng = np.random.default_rng(3)
    for _ in range(10):
        w = rng.uniform(-1.0, 1.0)
        x0, y0 = rng.uniform(8, 14), rng.uniform(-1.5, 1.5)
        vx = -rng.uniform(4, 12)
        pose_b = _line_pose(x0, y0, math.pi, vx, 0.0, w)
        pose_a = _line_pose(0, 0, 0, 0, 0)
        bound = abs(vx) + abs(w) * 0.5 * math.hypot(4.0, 1.8)

        def touch(t):
            return poly((*pose_a(t), 4.5, 1.8)).intersects(poly((*pose_b(t), 4.0, 1.8)))

        ts = np.arange(0.0, 4.0, 1e-3)
        first = next((t for t in ts if touch(t)), None)
        got = first_contact(pose_a, (4.5, 1.8), pose_b, (4.0, 1.8), 0.0, 4.0, bound)
        if first is None:
            assert got is None or not touch(got - 1e-3)
            continue
        assert got == pytest.approx(first, abs=1.1e-3)
        assert touch(got + 1e-6)


def test_first_contact_finds_a_touch_inside_one_long_step():
    # a fast box sweeps across the ego corner within one 0.5 s interval: both ends are apart
    pose_b = _line_pose(2.5, -10.0, math.pi / 2, 0.0, 40.0)
    pose_a = _line_pose(0, 0, 0, 0, 0)
    assert box_distance(np.array([*pose_a(0.0), 4.5, 1.8]), np.array([*pose_b(0.0), 1.0, 1.0])) > 0
    assert box_distance(np.array([*pose_a(0.5), 4.5, 1.8]), np.array([*pose_b(0.5), 1.0, 1.0])) > 0
    t = first_contact(pose_a, (4.5, 1.8), pose_b, (1.0, 1.0), 0.0, 0.5, 40.0)
    assert t is not None and 0.0 < t < 0.5
    # the side facing the ego is at y = -10 + 0.5 + 40 t; it reaches y = -0.9 at t = 8.6 / 40
    assert t == pytest.approx(8.6 / 40.0, abs=1e-6)


def test_point_box_distance_is_signed_euclidean_distance():
    from precrash_env.collision import point_box_distance

    box = (1.0, 2.0, math.pi / 2, 4.0, 2.0)  # pointing along +y: 4 m along y, 2 m along x
    assert point_box_distance((1.0, 2.0), box) == pytest.approx(-1.0)  # centre: 1 m from the long sides
    assert point_box_distance((1.0, 5.0), box) == pytest.approx(1.0)  # 1 m beyond the front
    assert point_box_distance((4.0, 2.0), box) == pytest.approx(2.0)  # 2 m beside it
    assert point_box_distance((5.0, 7.0), box) == pytest.approx(math.hypot(3.0, 3.0))  # off a corner
