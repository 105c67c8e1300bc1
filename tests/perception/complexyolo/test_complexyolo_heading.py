"""Heading flip fix: Doppler velocity fit of the detections inside a box (analytic truth)."""

import math

import numpy as np
import pytest

from perception.complexyolo.heading import (
    HeadingConfig,
    box_velocities,
    resolve_heading,
)
from perception.sensors import SRR
from perception.types import PointCloud


def _car(x, y, heading, speed, rng, n=40, sensor_xy=None, sensor_yaw=None, sensor_idx=None, wheels=0.0):
    """Points on the outline of a 4.5 x 1.8 m car at (x, y, heading) moving at `speed` along
    its heading; Doppler = exact radial velocity seen from each detection's sensor (plus, for a
    fraction `wheels` of the points, a wheel-like factor uniform in [0, 2])."""
    u = rng.uniform(-2.25, 2.25, n)
    v = rng.choice([-0.9, 0.9], n) + rng.normal(0, 0.05, n)
    c, s = math.cos(heading), math.sin(heading)
    px, py = x + c * u - s * v, y + s * u + c * v
    vel = speed * np.array([c, s])
    if sensor_xy is None:
        sx, sy, yaw, idx = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n, dtype=np.int8)
    else:
        sx, sy, yaw, idx = sensor_xy[0], sensor_xy[1], sensor_yaw, sensor_idx
    los = np.arctan2(py - sy, px - sx)
    dopp = vel[0] * np.cos(los) + vel[1] * np.sin(los)
    if wheels:
        w = rng.random(n) < wheels
        dopp[w] *= rng.uniform(0, 2, w.sum())
    return PointCloud.from_fields(x=px, y=py, range=np.hypot(px - sx, py - sy), azimuth=los - yaw,
                                  doppler=dopp, sensor=idx)


@pytest.mark.parametrize("heading", [0.0, 0.7, math.pi / 2, 2.5, math.pi, -2.0, -math.pi / 2])
@pytest.mark.parametrize("speed", [8.0, -8.0])  # along / against the car's heading
def test_flip_follows_motion(heading, speed):
    rng = np.random.default_rng(1)
    pc = _car(12.0, 3.0, heading, speed, rng, wheels=0.2)
    motion = heading if speed > 0 else heading + math.pi
    for given in (heading, heading + math.pi):
        box = np.array([[12.0, 3.0, 4.5, 1.8, given]])
        out, flipped = resolve_heading(pc, box)
        err = math.remainder(out[0, 4] - motion, 2 * math.pi)
        assert abs(err) < 1e-9, (given, out[0, 4], motion)
        assert flipped[0] == (abs(math.remainder(given - motion, 2 * math.pi)) > 1)
        assert np.array_equal(out[0, :4], box[0, :4])


def test_velocity_fit_exact_without_wheels():
    rng = np.random.default_rng(2)
    pc = _car(8.0, -4.0, 0.4, 6.0, rng)
    v, cov, n, sigma = box_velocities(pc, np.array([[8.0, -4.0, 4.5, 1.8, 0.4]]))
    assert n[0] == 40
    np.testing.assert_allclose(v[0], 6.0 * np.array([math.cos(0.4), math.sin(0.4)]), atol=1e-3)
    assert sigma[0] == pytest.approx(0.1)  # the floor: the fit is exact
    assert np.all(np.isfinite(cov))


def test_stationary_and_empty_boxes_keep_heading():
    rng = np.random.default_rng(3)
    pc = _car(10.0, 0.0, 0.3, 0.0, rng)
    boxes = np.array([[10.0, 0.0, 4.5, 1.8, 0.3 + math.pi], [30.0, 10.0, 4.5, 1.8, 1.0]])
    out, flipped = resolve_heading(pc, boxes)
    assert not flipped.any()
    np.testing.assert_array_equal(out, boxes)
    out0, f0 = resolve_heading(pc, np.zeros((0, 5)))
    assert out0.shape == (0, 5) and f0.shape == (0,)


def test_tangential_motion_far_away_is_ambiguous_without_spread():
    # a car crossing at 35 m, 1 m of it visible: the tangential velocity is not observable
    # from a 2 deg angular spread with 0.3 m/s Doppler noise -> no flip on a guess
    rng = np.random.default_rng(4)
    n = 30
    px = np.full(n, 35.0) + rng.normal(0, 0.05, n)
    py = rng.uniform(-0.5, 0.5, n)
    los = np.arctan2(py, px)
    dopp = 5.0 * np.sin(los) + rng.normal(0, 0.3, n)  # moving +y at 5 m/s
    pc = PointCloud.from_fields(x=px, y=py, doppler=dopp)
    _out, flipped = resolve_heading(pc, np.array([[35.0, 0.0, 4.5, 1.8, -math.pi / 2]]))
    assert not flipped[0]


def test_srr_mount_yaw_and_moving_sensor():
    rng = np.random.default_rng(5)
    m = SRR.mounts[0]  # front-left corner radar, boresight 45 deg
    n = 40
    pc = _car(6.0, 6.0, -2.4, 7.0, rng, n=n, sensor_xy=(np.full(n, m.x), np.full(n, m.y)),
              sensor_yaw=np.full(n, m.yaw), sensor_idx=np.zeros(n, dtype=np.int8))
    box = np.array([[6.0, 6.0, 4.5, 1.8, -2.4 + math.pi]])
    with pytest.raises(ValueError, match="sensor"):
        resolve_heading(PointCloud.from_fields(x=[1.0, 2.0], y=[0.0, 0.0], sensor=[0, 1]), box)
    out, flipped = resolve_heading(pc, box, sensor=SRR)
    assert flipped[0] and abs(math.remainder(out[0, 4] + 2.4, 2 * math.pi)) < 1e-9
    # the same Doppler seen by a sensor moving at -v_rel: the object is at rest over ground
    v_ego = 7.0 * np.array([math.cos(-2.4), math.sin(-2.4)])
    _out, flipped = resolve_heading(pc, box, sensor=SRR, sensor_velocity=tuple(-v_ego))
    assert not flipped[0]


def test_config_validation():
    with pytest.raises(ValueError, match="min_speed"):
        HeadingConfig(min_speed=-1)
    with pytest.raises(ValueError, match="min_points"):
        HeadingConfig(min_points=1)


def test_ego_compensation_zeroes_static_points():
    from perception.complexyolo.heading import ego_compensated

    rng = np.random.default_rng(6)
    x, y = rng.uniform(2, 30, 50), rng.uniform(-10, 10, 50)
    v_ego = np.array([12.0, -1.0])
    los = np.arctan2(y, x)
    dopp = -(v_ego[0] * np.cos(los) + v_ego[1] * np.sin(los))  # static world seen from a moving sensor
    pc = PointCloud.from_fields(x=x, y=y, doppler=dopp)
    out = ego_compensated(pc, tuple(v_ego))
    np.testing.assert_allclose(out.doppler, 0.0, atol=1e-12)
    np.testing.assert_array_equal(out.x, pc.x)
    assert ego_compensated(pc, (0.0, 0.0)) is pc
    with pytest.raises(ValueError, match="sensor_velocity"):
        ego_compensated(pc, (1.0, float("nan")))


def test_implausibly_fast_fits_do_not_flip():
    rng = np.random.default_rng(7)
    pc = _car(12.0, 3.0, 0.5, -30.0, rng)  # 108 km/h against the box heading
    box = np.array([[12.0, 3.0, 4.5, 1.8, 0.5]])
    assert not resolve_heading(pc, box)[1][0]
    assert resolve_heading(pc, box, config=HeadingConfig(max_speed=40.0))[1][0]


def test_mean_doppler_must_agree_where_the_radial_direction_is_informative():
    # two groups of detections at +-0.3 rad: Doppler +3 and -1 m/s. Least squares: v = (1.047, -6.77)
    # m/s, against a heading of 1.0 rad (s = -5.1 m/s); the mean Doppler (+1, receding) agrees
    # with the heading, whose radial share cos(1.0) = 0.54 is informative (>= 0.5): no flip.
    phi = np.repeat([-0.3, 0.3], 10) + np.tile(np.linspace(-0.01, 0.01, 10), 2)
    r = 12.0
    pc = PointCloud.from_fields(range=np.full(20, r), azimuth=phi, doppler=np.repeat([3.0, -1.0], 10))
    box = np.array([[r, 0.0, 8.0, 8.0, 1.0]])  # holds both groups
    v, _cov, n, _s = box_velocities(pc, box)
    assert n[0] == 20
    np.testing.assert_allclose(v[0], [1.0 / math.cos(0.3), -4.0 / (2 * math.sin(0.3))], rtol=2e-3)
    assert not resolve_heading(pc, box)[1][0]
    assert resolve_heading(pc, box, config=HeadingConfig(min_radial=0.6))[1][0]  # radial part deemed uninformative


def test_mean_doppler_vetoes_a_flip_down_to_a_radial_share_of_0_2():
    # the groups above under a heading of 1.3 rad: the fit's along-heading part is -6.2 m/s, but cos(1.3) = 0.27
    # of the heading lies along the mean line of sight, where the mean Doppler (+1, receding) agrees with it
    phi = np.repeat([-0.3, 0.3], 10) + np.tile(np.linspace(-0.01, 0.01, 10), 2)
    r = 12.0
    pc = PointCloud.from_fields(range=np.full(20, r), azimuth=phi, doppler=np.repeat([3.0, -1.0], 10))
    box = np.array([[r, 0.0, 8.0, 8.0, 1.3]])
    assert HeadingConfig().min_radial == 0.2
    assert not resolve_heading(pc, box)[1][0]
    assert resolve_heading(pc, box, config=HeadingConfig(min_radial=0.5))[1][0]  # the former default flipped it
    assert resolve_heading(pc, np.array([[r, 0.0, 8.0, 8.0, 1.45]]))[1][0]  # cos = 0.12: the fit decides
