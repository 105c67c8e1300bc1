"""Trajectories against numerical integration; visibility against hand geometry."""

import math

import pytest
from highway_env.vehicle.kinematics import Vehicle
from scipy.integrate import solve_ivp

from perception.sensors import RDL, SRR
from precrash_env.world import ScriptedVehicle, Segment, Trajectory, World, make_road


def _ode(segments, x0, y0, h0, v0, t_end):
    def controls(t):
        a = w = 0.0
        for s in segments:
            if t >= s.t_start:
                a, w = s.acceleration, s.yaw_rate
        return a, w

    def f(t, z):
        a, w = controls(t)
        if z[3] <= 0 and a <= 0:
            return [0.0, 0.0, 0.0, 0.0]
        return [z[3] * math.cos(z[2]), z[3] * math.sin(z[2]), w, a]

    knots = sorted({0.0, t_end, *[s.t_start for s in segments if s.t_start < t_end]})
    z = [x0, y0, h0, v0]
    for ta, tb in zip(knots[:-1], knots[1:]):
        z = solve_ivp(f, (ta, tb), z, rtol=1e-11, atol=1e-11).y[:, -1]
    return z


@pytest.mark.parametrize("segments", [
    [],
    [Segment(0.5, 2.0, 0.3)],
    [Segment(0.2, -1.0, -0.4), Segment(1.0, 0.5, 0.8), Segment(2.0, 0.0, 0.0)],
    [Segment(0.0, 0.0, 1e-12)],
])
def test_closed_form_matches_ode(segments):
    traj = Trajectory(1.0, -2.0, 0.3, 8.0, segments)
    for t in (0.0, 0.7, 1.5, 2.9):
        x, y, h, v, _, _ = traj.state(t)
        want = _ode(segments, 1.0, -2.0, 0.3, 8.0, t) if t > 0 else [1.0, -2.0, 0.3, 8.0]
        assert (x, y, h, v) == pytest.approx(tuple(want), abs=1e-7)


def test_braking_stops_and_stays_stopped():
    traj = Trajectory(0.0, 0.0, 0.0, 10.0, [Segment(1.0, -5.0, 0.0)])
    # stops 2 s after braking, at 10 + 10 m
    x, _, _, v, a, _ = traj.state(5.0)
    assert v == 0.0 and a == 0.0 and x == pytest.approx(20.0, abs=1e-9)
    # a later segment that starts before the predicted stop still applies
    traj = Trajectory(0.0, 0.0, 0.0, 10.0, [Segment(1.0, -5.0, 0.0), Segment(2.0, 0.0, 0.0)])
    x, _, _, v, _, _ = traj.state(4.0)
    assert v == pytest.approx(5.0) and x == pytest.approx(10.0 + 7.5 + 10.0)


def test_negative_speed_rejected():
    with pytest.raises(ValueError, match="speed"):
        Trajectory(0, 0, 0, -1.0)


def test_scripted_vehicle_is_a_highway_env_vehicle_with_equivalent_steering():
    road = make_road()
    v = ScriptedVehicle(road, Trajectory(0, 0, 0, 10.0, [Segment(0.0, 0.0, 0.5)]), 4.5, 1.8)
    assert isinstance(v, Vehicle)
    v.step(0.1)
    # bicycle model: yaw rate = v sin(beta) / (L/2), beta = atan(tan(delta)/2)
    beta = math.atan(0.5 * math.tan(v.action["steering"]))
    assert 10.0 * math.sin(beta) / 2.25 == pytest.approx(0.5)
    assert v.time == pytest.approx(0.1)


def _world(target_xy, occluder_xy=None, target_dims=(4.5, 1.8), occ_dims=(4.5, 1.8)):
    road = make_road()
    ego = ScriptedVehicle(road, Trajectory(0, 0, 0, 0), 4.5, 1.8, kind="ego")
    others = [ScriptedVehicle(road, Trajectory(*target_xy, 0.0, 0.0), *target_dims, kind="target")]
    if occluder_xy is not None:
        others.append(ScriptedVehicle(road, Trajectory(*occluder_xy, 0.0, 0.0), *occ_dims, kind="occluder"))
    return World(road, ego, others)


def test_visibility_fov_range_and_occlusion():
    w = _world((15.0, 0.0))
    assert w.visible_fraction(RDL, w.target) == pytest.approx(1.0)
    w = _world((-15.0, 0.0))  # behind a front radar
    assert w.visible_fraction(RDL, w.target) == 0.0
    assert w.visible_fraction(SRR, w.target) == pytest.approx(1.0)  # rear corners see it
    w = _world((40.0, 0.0))  # beyond the RDL's 25.6 m
    assert w.visible_fraction(RDL, w.target) == 0.0
    # a small car right behind a wide truck, on the RDL's boresight
    w2 = _world((20.0, 0.0), (10.0, 0.0), target_dims=(4.0, 1.6), occ_dims=(6.0, 2.6))
    assert w2.visible_fraction(RDL, w2.target) == 0.0
    # partly hidden: the occluder subtends up to atan2(1.3, 4.75) = 15.3 deg, the target 12-20 deg
    w3 = _world((20.0, 5.0), (10.0, 0.0), target_dims=(4.0, 1.6), occ_dims=(6.0, 2.6))
    assert 0.0 < w3.visible_fraction(RDL, w3.target) < 1.0


def test_sensor_frame_transform():
    w = _world((15.0, 2.0))
    s = w.to_sensor_frame(RDL, w.target, 1)
    assert (s.x, s.y) == pytest.approx((15.0 - 2.25, 2.0))  # RDL frame: front bumper centre
    s = w.to_sensor_frame(SRR, w.target, 1)
    assert (s.x, s.y) == pytest.approx((15.0 + 1.35, 2.0))  # SRR frame: rear axle
