"""Scatterer geometry and kinematics against hand-derived truth."""

import math

import numpy as np
import pytest

from perception.scene import (PointTarget, SceneConfig, Scatterers, VehicleTarget, build_scene,
                              mirror_ghosts, occluded, vehicle_scatterers)
from perception.types import Part

V = 20 / 3.6
QUIET = SceneConfig(clutter_density_per_m2=0.0, double_bounce_points=0)


def test_only_surfaces_facing_the_sensor_return_and_within_the_penetration_depth():
    rng = np.random.default_rng(0)
    # car driving away along the boresight: only its rear (x = 10 - 2.25) faces the sensor
    sc = vehicle_scatterers(VehicleTarget(10.0, 0.0, 0.0, 0.0), QUIET, rng)
    body = sc.select(sc.part == Part.BODY)
    assert len(body) > 20
    assert body.x.min() >= 7.75 - 1e-9 and body.x.max() <= 7.75 + 0.3 + 1e-9
    assert np.all(np.abs(body.y) <= 0.9 + 1e-9)


def test_corners_are_denser_than_the_middle_of_an_edge():
    rng = np.random.default_rng(1)
    xs = np.concatenate([vehicle_scatterers(VehicleTarget(10.0, 0.0, 0.0, 0.0), QUIET, rng).y for _ in range(50)])
    near_corner = np.mean(np.abs(xs) > 0.9 - 0.2)
    assert near_corner > 2 * 0.2 / 1.8  # more than a uniform distribution would put there


def test_wheel_points_move_between_zero_and_twice_the_body_speed():
    rng = np.random.default_rng(2)
    sc = vehicle_scatterers(VehicleTarget(0.0, 6.0, math.pi, V), QUIET, rng)
    w = sc.select(sc.part == Part.WHEEL)
    vx, vy = w.velocities(0.0)
    speed_along = -(vx)  # heading pi: along the heading is -x
    assert speed_along.min() >= -1e-9 and speed_along.max() <= 2 * V + 1e-9
    assert speed_along.max() > 1.7 * V and speed_along.min() < 0.3 * V  # the spread is really there
    # projected: radial velocity of wheel points relative to their hub's lies in [0, 2]
    r_hub = (w.x * w.vx + w.y * w.vy) / np.hypot(w.x, w.y)
    ratio = w.radial_velocity(0.0) / r_hub
    assert ratio.min() > -0.05 and ratio.max() < 2.05


def test_broadside_view_sees_the_near_side_wheels_only():
    rng = np.random.default_rng(3)
    # car at y = +6 heading -x: its right side (-y body... world y < 6) faces the sensor
    sc = vehicle_scatterers(VehicleTarget(0.5, 6.0, math.pi, V), QUIET, rng)
    seen = set(np.unique(sc.wheel_index[sc.part == Part.WHEEL]).tolist())
    assert seen == {0, 1}  # wheel 0/1 sit at body +y, which is world -y for heading pi


def test_wheel_points_rotate_during_the_cpi():
    rng = np.random.default_rng(4)
    sc = vehicle_scatterers(VehicleTarget(0.0, 6.0, math.pi, 10.0), QUIET, rng)
    w = sc.select(sc.part == Part.WHEEL)
    # omega = v / R: after 30.72 ms a wheel turns 0.153 rev (REFERENCE: ~0.16 at 10 m/s)
    assert w.omega[0] * 0.03072 / (2 * math.pi) == pytest.approx(10.0 * 0.03072 / (2 * math.pi * 0.32))
    x0, y0, z0 = w.positions(0.0)
    x1, y1, z1 = w.positions(0.03072)
    hub_dx = -10.0 * 0.03072
    assert not np.allclose(x1 - x0, hub_dx)  # the points move relative to the hub


def test_double_bounce_ghost_at_twice_the_range_and_velocity():
    rng = np.random.default_rng(5)
    sc = build_scene([VehicleTarget(8.0, 0.0, math.pi, V)], SceneConfig(clutter_density_per_m2=0.0), rng)
    ghost = sc.select(sc.part == Part.GHOST)
    assert len(ghost) == 5
    direct_range = np.sqrt(ghost.x ** 2 + ghost.y ** 2 + ghost.z ** 2)  # sensor at z = 0 here
    assert ghost.ranges(0.0) == pytest.approx(2 * direct_range)
    assert ghost.radial_velocity(0.0) == pytest.approx(2 * (ghost.x * ghost.vx + ghost.y * ghost.vy) / direct_range)


def test_mirror_ghost_is_the_image_behind_the_reflecting_line():
    rng = np.random.default_rng(6)
    sc = vehicle_scatterers(VehicleTarget(10.0, 2.0, math.pi, V), QUIET, rng)
    g = mirror_ghosts(sc, line_y=4.0, loss_db=-6.0)
    assert len(g) == len(sc)
    assert np.allclose(g.y, 8.0 - sc.y) and np.allclose(g.x, sc.x) and np.allclose(g.vy, -sc.vy)
    assert np.allclose(g.amplitude, sc.amplitude * 10 ** (-6 / 20))
    assert np.all(g.part == Part.GHOST)


def test_an_object_behind_another_is_hidden():
    rng = np.random.default_rng(7)
    targets = [VehicleTarget(8.0, 0.0, 0.0, 0.0, object_id=1, width=2.4), VehicleTarget(16.0, 0.0, 0.0, 0.0, object_id=2)]
    sc = build_scene(targets, QUIET, rng)
    assert np.any(sc.object_id == 1)
    assert not np.any(sc.object_id == 2)
    # beside it, not behind: visible
    sc = build_scene([targets[0], VehicleTarget(16.0, 6.0, 0.0, 0.0, object_id=2)], QUIET, rng)
    assert np.any(sc.object_id == 2)


def test_occlusion_slab_test_by_hand():
    sc = build_scene([PointTarget(10.0, 0.0), PointTarget(10.0, 3.0, object_id=1)], QUIET, np.random.default_rng(0))
    hidden = occluded(sc, np.array([[5.0, 0.0, 0.0, 1.0, 1.0]]), np.array([9]))
    assert hidden.tolist() == [True, False]


def test_clutter_is_static_and_counted_by_density():
    cfg = SceneConfig(clutter_density_per_m2=0.01, double_bounce_points=0)
    counts = [int(np.sum(build_scene([], cfg, np.random.default_rng(s), ego_velocity=(5.0, 0.0)).part == Part.CLUTTER))
              for s in range(20)]
    expect = 0.01 * (math.pi / 2) * 25.0 ** 2
    assert np.mean(counts) == pytest.approx(expect, rel=0.15)
    sc = build_scene([], cfg, np.random.default_rng(0), ego_velocity=(5.0, 0.0))
    assert np.allclose(sc.vx, -5.0)


def test_ego_motion_is_subtracted_from_targets():
    rng = np.random.default_rng(8)
    sc = build_scene([PointTarget(10.0, 0.0, vx=-3.0)], QUIET, rng, ego_velocity=(4.0, 0.0))
    assert sc.vx[0] == pytest.approx(-7.0)


def test_bad_inputs():
    with pytest.raises(ValueError, match="length"):
        VehicleTarget(1.0, 0.0, 0.0, 1.0, length=0.0)
    with pytest.raises(ValueError, match="x"):
        VehicleTarget(float("nan"), 0.0, 0.0, 1.0)
    with pytest.raises(ValueError, match="penetration_m"):
        SceneConfig(penetration_m=0.0)
    with pytest.raises(TypeError, match="targets"):
        build_scene([(1.0, 2.0)], QUIET, np.random.default_rng(0))
    assert len(Scatterers.concat([])) == 0


def test_cars_culled_as_out_of_view_have_no_scatterer_in_view():
    from perception.scene import out_of_view

    rng = np.random.default_rng(7)
    culled = kept = 0
    for _ in range(400):
        car = VehicleTarget(float(rng.uniform(-30, 30)), float(rng.uniform(-30, 30)), float(rng.uniform(-4, 4)),
                            float(rng.uniform(0, 25)), yaw_rate=float(rng.normal(0, 0.5)))
        half, max_range, horizon = float(rng.choice([math.radians(60), math.pi / 2])), 25.0, 0.03
        drift = (car.speed + abs(car.yaw_rate) * car.length) * horizon
        if not out_of_view(car, half, max_range, 0.1 + drift):
            kept += 1
            continue
        culled += 1
        # every scatterer, over the whole interval, lies outside the view or beyond the range
        sc = vehicle_scatterers(car, QUIET, np.random.default_rng(0), sensor_xy=(0.0, 0.0))
        sc_all = build_scene([car], SceneConfig(clutter_density_per_m2=0.0), np.random.default_rng(0))
        for pts in (sc, sc_all):
            x, y, _ = pts.positions(np.linspace(0.0, horizon, 5))
            visible = (np.abs(np.arctan2(y, x)) <= half) & (np.hypot(x, y) < max_range)
            assert not visible.any()
    assert culled > 100 and kept > 100  # both outcomes exercised
    # and the scene builder drops such cars but keeps their boxes as occluders
    behind = VehicleTarget(-10.0, 0.0, 0.0, 5.0, object_id=3)
    sc = build_scene([behind, VehicleTarget(10.0, 0.0, math.pi, 5.0, object_id=4)], QUIET,
                     np.random.default_rng(0), cull_half_angle_rad=math.radians(60), cull_range_m=25.0)
    assert set(np.unique(sc.object_id)) == {4}
    sc = build_scene([behind], QUIET, np.random.default_rng(0))  # no culling asked: the car is there
    assert set(np.unique(sc.object_id)) == {3}
