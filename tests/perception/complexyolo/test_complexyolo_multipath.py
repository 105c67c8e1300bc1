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


def _along(origin, bearing_deg, dist):
    return origin[0] + dist * math.cos(math.radians(bearing_deg)), origin[1] + dist * math.sin(math.radians(bearing_deg))


def test_ghosts_are_taken_per_mount_of_a_multi_sensor_set_up():
    # a car 5 m from the front-left corner radar, and its ghost 10 m out on that radar's bearing: seen from
    # the rear-axle origin the two are 11 deg apart, so only the mount's geometry drops the ghost
    m = SRR.mounts[0]
    car, ghost = _along((m.x, m.y), 80.0, 5.0), _along((m.x, m.y), 80.0, 10.0)
    boxes = np.array([_box(*car), _box(*ghost)])
    assert suppress_double_bounce(boxes, np.array([0.9, 0.5]), SRR).tolist() == [True, False]
    assert suppress_double_bounce(boxes, np.array([0.9, 0.5])).tolist() == [True, True]


def test_a_box_out_of_every_mounts_view_drops_nothing():
    # 100 deg off the RDL's boresight (its view: +-60 deg) the front radar sees neither box
    boxes = np.array([_box(*_along((0.0, 0.0), 100.0, 6.0)), _box(*_along((0.0, 0.0), 100.0, 12.0))])
    assert suppress_double_bounce(boxes, np.array([0.9, 0.5]), RDL).tolist() == [True, True]
    assert suppress_double_bounce(boxes, np.array([0.9, 0.5])).tolist() == [True, False]  # a radar seeing all round
    # a box on the sensor has no bearing: it drops nothing
    near = np.array([_box(0.0, 0.0), _box(0.5, 0.3)])
    assert suppress_double_bounce(near, np.array([0.9, 0.5])).tolist() == [True, True]


def test_only_kept_boxes_drop_others():
    # B is A's ghost, C would be B's: with B gone, C stays
    boxes = np.array([_box(5.0, 0.0), _box(9.0, 0.0), _box(17.0, 0.0)])
    assert suppress_double_bounce(boxes, np.array([0.9, 0.6, 0.5])).tolist() == [True, False, True]


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="boxes"):
        suppress_double_bounce(np.zeros((2, 5)), np.zeros(3))
    with pytest.raises(ValueError, match="boxes"):
        suppress_double_bounce(np.zeros((2, 2)), np.zeros(2))
    with pytest.raises(ValueError, match="range_tol_m"):
        suppress_double_bounce(np.zeros((2, 5)), np.zeros(2), range_tol_m=0.0)
