"""Double-bounce ghost suppression: a box on the simulated ghost of a better box goes, other boxes stay."""

import math

import numpy as np
import pytest

from perception.complexyolo.multipath import suppress_double_bounce
from perception.radar import RadarSimulator, VehicleTarget
from perception.sensors import RDL, SRR
from perception.types import Part


def _box(x, y, heading=0.0):
    return [x, y, 4.5, 1.8, heading]


def test_the_simulated_ghost_cluster_is_suppressed_and_the_car_kept():
    car = VehicleTarget(8.0, 2.5, math.pi, 20 / 3.6)
    pcs = [RadarSimulator(RDL, "detection", seed=s).scan([car]) for s in range(6)]
    ghost = np.concatenate([np.stack([pc.x, pc.y], 1)[pc.part == int(Part.GHOST)] for pc in pcs])
    assert len(ghost) >= 3  # the scene model puts double-bounce returns there
    gx, gy = ghost.mean(axis=0)
    # twice the distance of the car's near side (the box centre lies ~1-2.4 m behind it)
    assert 2 * (math.hypot(8.0, 2.5) - 2.4) <= math.hypot(gx, gy) <= 2 * math.hypot(8.0, 2.5)
    boxes = np.array([_box(8.0, 2.5), _box(gx, gy)])
    assert suppress_double_bounce(boxes, np.array([0.9, 0.6])).tolist() == [True, False]
    # the better-scored box stays whatever its range; one box alone always stays
    assert suppress_double_bounce(boxes, np.array([0.5, 0.6])).tolist() == [True, True]
    assert suppress_double_bounce(boxes[:1], np.array([0.9])).tolist() == [True]


def test_boxes_off_the_ghost_geometry_stay():
    r, b = math.hypot(8.0, 2.5), math.atan2(2.5, 8.0)
    boxes = np.array([_box(8.0, 2.5),
                      _box(2 * r * math.cos(b + math.radians(15)), 2 * r * math.sin(b + math.radians(15))),  # bearing
                      _box(1.2 * r * math.cos(b), 1.2 * r * math.sin(b))])  # range: nearer than any ghost
    assert suppress_double_bounce(boxes, np.array([0.9, 0.5, 0.5])).tolist() == [True, True, True]


def test_ghosts_are_taken_per_mount_of_a_multi_sensor_set_up():
    m = SRR.mounts[0]
    c, s = math.cos(m.yaw), math.sin(m.yaw)
    car = (m.x + 6.0 * c, m.y + 6.0 * s)  # 6 m along the mount's boresight
    ghost = (m.x + 12.0 * c, m.y + 12.0 * s)
    boxes = np.array([_box(*car), _box(*ghost)])
    assert suppress_double_bounce(boxes, np.array([0.9, 0.5]), SRR).tolist() == [True, False]


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="boxes"):
        suppress_double_bounce(np.zeros((2, 5)), np.zeros(3))
    with pytest.raises(ValueError, match="range_tol_m"):
        suppress_double_bounce(np.zeros((2, 5)), np.zeros(2), range_tol_m=0.0)
