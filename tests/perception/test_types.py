"""Core data types: PointCloud construction and immutability, Part, VehicleState, Perceiver."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from perception.types import POINT_DTYPE, ObjectEstimate, Part, Perceiver, PointCloud, VehicleState


# --- PointCloud construction -----------------------------------------------------------

def test_from_xy_derives_range_and_azimuth():
    pc = PointCloud.from_fields(x=[3.0], y=[4.0])
    assert pc.range[0] == pytest.approx(5.0)
    assert pc.azimuth[0] == pytest.approx(math.atan2(4.0, 3.0))


def test_azimuth_positive_to_the_left():
    pc = PointCloud.from_fields(x=[1.0, 1.0, 0.0, -1.0], y=[1.0, -1.0, 2.0, 0.0])
    assert pc.azimuth[0] == pytest.approx(math.pi / 4)
    assert pc.azimuth[1] == pytest.approx(-math.pi / 4)
    assert pc.azimuth[2] == pytest.approx(math.pi / 2)
    assert abs(pc.azimuth[3]) == pytest.approx(math.pi)
    np.testing.assert_allclose(pc.range, [math.sqrt(2), math.sqrt(2), 2.0, 1.0])


def test_from_range_azimuth_derives_xy():
    pc = PointCloud.from_fields(range=[5.0, 2.0], azimuth=[math.atan2(4.0, 3.0), -math.pi / 2])
    np.testing.assert_allclose(pc.x, [3.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(pc.y, [4.0, -2.0], atol=1e-12)


def test_label_fields_default_to_minus_one():
    pc = PointCloud.from_fields(x=[1.0, 2.0], y=[0.0, 1.0], doppler=[0.5, -0.5])
    np.testing.assert_array_equal(pc.object_id, [-1, -1])
    np.testing.assert_array_equal(pc.part, [-1, -1])
    np.testing.assert_array_equal(pc.wheel_index, [-1, -1])
    assert all(Part(p) is Part.UNKNOWN for p in pc.part)
    # non-label fields not given are zero
    np.testing.assert_array_equal(pc.rcs, [0.0, 0.0])
    np.testing.assert_array_equal(pc.snr, [0.0, 0.0])


def test_given_labels_are_kept():
    pc = PointCloud.from_fields(x=[1.0, 2.0], y=[0.0, 0.0], object_id=[7, 8], part=[int(Part.WHEEL), int(Part.BODY)],
                                wheel_index=[2, -1])
    np.testing.assert_array_equal(pc.object_id, [7, 8])
    assert Part(pc.part[0]) is Part.WHEEL and Part(pc.part[1]) is Part.BODY
    np.testing.assert_array_equal(pc.wheel_index, [2, -1])


def test_len_and_attribute_access():
    pc = PointCloud.from_fields(t=1.25, x=[1.0, 2.0, 3.0], y=[0.0, 0.0, 0.0], doppler=[-1.0, 0.0, 2.5])
    assert len(pc) == 3
    np.testing.assert_array_equal(pc.doppler, [-1.0, 0.0, 2.5])
    assert pc.t == 1.25
    assert pc.data.dtype == POINT_DTYPE
    with pytest.raises(AttributeError):
        pc.not_a_field  # noqa: B018


def test_assigning_attribute_raises():
    pc = PointCloud.from_fields(x=[1.0], y=[1.0])
    with pytest.raises(AttributeError):
        pc.x = np.array([2.0])
    with pytest.raises(AttributeError):
        pc.t = 3.0
    with pytest.raises(AttributeError):
        pc.new_attribute = 1


def test_arrays_are_read_only():
    pc = PointCloud.from_fields(x=[1.0, 2.0], y=[1.0, 2.0])
    with pytest.raises(ValueError):
        pc.x[0] = 10.0
    with pytest.raises(ValueError):
        pc.data["doppler"][:] = 1.0
    assert pc.x[0] == 1.0


def test_constructor_does_not_alias_a_writeable_input():
    data = np.zeros(2, dtype=POINT_DTYPE)
    pc = PointCloud(data)
    data["x"][0] = 5.0
    assert pc.x[0] == 0.0
    assert data.flags.writeable  # the caller's array is left writeable


def test_input_lists_are_copied():
    xs = np.array([1.0, 2.0])
    pc = PointCloud.from_fields(x=xs, y=[0.0, 0.0])
    xs[0] = 99.0
    assert pc.x[0] == 1.0


def test_unknown_field_raises_value_error():
    with pytest.raises(ValueError, match="velocity"):
        PointCloud.from_fields(x=[1.0], y=[1.0], velocity=[0.0])


def test_mismatched_lengths_raise_value_error():
    with pytest.raises(ValueError):
        PointCloud.from_fields(x=[1.0, 2.0], y=[1.0])
    with pytest.raises(ValueError):
        PointCloud.from_fields(x=[1.0, 2.0], y=[1.0, 2.0], doppler=[0.0, 0.0, 0.0])


def test_missing_positions_raise_value_error():
    with pytest.raises(ValueError):
        PointCloud.from_fields(doppler=[1.0, 2.0])
    with pytest.raises(ValueError):
        PointCloud.from_fields(x=[1.0], range=[1.0])


def test_wrong_dtype_raises_type_error():
    with pytest.raises(TypeError):
        PointCloud(np.zeros(3, dtype=np.float64))
    with pytest.raises(TypeError):
        PointCloud([(0.0,) * 10])  # type: ignore[arg-type]


def test_two_dimensional_data_rejected():
    with pytest.raises(ValueError):
        PointCloud(np.zeros((2, 2), dtype=POINT_DTYPE))


def test_indexing_returns_pointcloud():
    pc = PointCloud.from_fields(t=0.5, x=[1.0, 2.0, 3.0], y=[0.0, 1.0, 2.0])
    one = pc[1]
    assert isinstance(one, PointCloud)
    assert len(one) == 1
    assert one.x[0] == 2.0 and one.y[0] == 1.0
    assert one.t == 0.5
    sl = pc[1:]
    assert isinstance(sl, PointCloud) and len(sl) == 2
    np.testing.assert_array_equal(sl.x, [2.0, 3.0])
    mask = pc[pc.x > 1.5]
    assert isinstance(mask, PointCloud)
    np.testing.assert_array_equal(mask.x, [2.0, 3.0])
    # a sub-cloud is read-only too
    with pytest.raises(ValueError):
        sl.x[0] = 0.0
    assert pc.x[1] == 2.0


def test_empty():
    pc = PointCloud.empty()
    assert len(pc) == 0
    assert pc.x.shape == (0,)
    assert PointCloud.empty(t=2.0).t == 2.0
    assert len(PointCloud.from_fields()) == 0


# --- Part, VehicleState, ObjectEstimate, Perceiver --------------------------------------

def test_part_values():
    parts = [Part.BODY, Part.WHEEL, Part.GHOST, Part.CLUTTER]
    assert all(isinstance(p, int) for p in parts)
    assert len({int(p) for p in parts}) == 4
    assert int(Part.UNKNOWN) == -1
    assert int(Part.UNKNOWN) not in {int(p) for p in parts}
    # the codes must fit the int8 "part" field
    for p in Part:
        assert np.iinfo(np.int8).min <= int(p) <= np.iinfo(np.int8).max


@pytest.mark.parametrize(
    "speed, heading, vx, vy",
    [
        (10.0, 0.0, 10.0, 0.0),
        (10.0, math.pi / 2, 0.0, 10.0),
        (10.0, math.pi, -10.0, 0.0),
        (2.0, math.pi / 6, math.sqrt(3.0), 1.0),
        (-4.0, 0.0, -4.0, 0.0),
    ],
)
def test_vehicle_state_velocity_components(speed, heading, vx, vy):
    s = VehicleState(x=0.0, y=0.0, heading=heading, speed=speed, length=4.5, width=1.8)
    assert s.vx == pytest.approx(vx, abs=1e-12)
    assert s.vy == pytest.approx(vy, abs=1e-12)
    assert math.hypot(s.vx, s.vy) == pytest.approx(abs(speed))


def test_vehicle_state_frozen_and_as_dict():
    s = VehicleState(x=1.0, y=2.0, heading=0.3, speed=5.0, length=4.5, width=1.8)
    with pytest.raises(AttributeError):
        s.x = 3.0  # type: ignore[misc]
    assert s.as_dict() == {"x": 1.0, "y": 2.0, "heading": 0.3, "speed": 5.0, "length": 4.5, "width": 1.8}


def test_object_estimate_defaults():
    e = ObjectEstimate(x=1.0, y=2.0, vx=-1.0, vy=0.0, heading=0.0, length=4.0, width=1.8, speed=3.0)
    assert e.score == 1.0
    assert e.track_id == -1


class _GoodPerceiver:
    def reset(self) -> None:
        pass

    def update(self, pointcloud, t):
        return []


class _NoUpdate:
    def reset(self) -> None:
        pass


def test_perceiver_protocol():
    assert isinstance(_GoodPerceiver(), Perceiver)
    assert not isinstance(_NoUpdate(), Perceiver)
    assert not isinstance(object(), Perceiver)


# --- property ------------------------------------------------------------------------------

_coords = hnp.arrays(
    np.float64,
    st.integers(0, 50),
    elements=st.floats(-1.0e4, 1.0e4, allow_nan=False, allow_infinity=False),
)


@settings(max_examples=100, deadline=None, derandomize=True)
@given(st.data())
def test_xy_round_trip_property(data):
    x = data.draw(_coords)
    y = data.draw(hnp.arrays(np.float64, x.shape, elements=st.floats(-1.0e4, 1.0e4, allow_nan=False)))
    pc = PointCloud.from_fields(x=x, y=y)
    assert len(pc) == x.shape[0]
    assert np.all(pc.range >= 0)
    assert np.all(np.abs(pc.azimuth) <= math.pi)
    np.testing.assert_allclose(pc.range * np.cos(pc.azimuth), x, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(pc.range * np.sin(pc.azimuth), y, rtol=1e-9, atol=1e-9)
    # and back through (range, azimuth)
    back = PointCloud.from_fields(range=pc.range, azimuth=pc.azimuth)
    np.testing.assert_allclose(back.x, x, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(back.y, y, rtol=1e-9, atol=1e-9)
