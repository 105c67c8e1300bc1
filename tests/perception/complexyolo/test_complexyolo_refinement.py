"""Speed and heading refined on the rigid chassis (`velocity.refine_speeds`, `heading.refine_headings`) against
hand-built and simulated frames."""

import math

import numpy as np
import pytest

from perception.complexyolo import ComplexYOLODetector, DetectConfig
from perception.complexyolo.heading import HeadingRefinement, refine_headings
from perception.complexyolo.velocity import (
    SpeedRefinement,
    mean_doppler_in_boxes,
    refine_speeds,
    snr_weights,
)
from perception.radar import RadarSimulator, VehicleTarget
from perception.sensors import RDL
from perception.types import Part, PointCloud

V = 20 / 3.6


def _car(x, y, heading, speed, rng, n_body=30, n_wheel=150):
    """Detections of a car: body points on its near side with Doppler speed cos(heading - los) (+2 cm/s
    noise), wheel points over the box with Doppler uniform in [0, 2] x that projection (micro-Doppler)."""
    c, s = math.cos(heading), math.sin(heading)
    along = rng.uniform(-2.25, 2.25, n_body + n_wheel)
    across = rng.uniform(-0.9, 0.9, n_body + n_wheel)
    px, py = x + along * c - across * s, y + along * s + across * c
    los = np.arctan2(py, px)
    radial = speed * np.cos(heading - los)
    factor = np.concatenate([np.ones(n_body), rng.uniform(0.0, 2.0, n_wheel)])
    doppler = radial * factor + np.concatenate([rng.normal(0, 0.02, n_body), np.zeros(n_wheel)])
    part = np.concatenate([np.full(n_body, Part.BODY), np.full(n_wheel, Part.WHEEL)])
    snr = np.concatenate([np.full(n_body, 20.0), np.full(n_wheel, 12.0)])
    return PointCloud.from_fields(x=px, y=py, doppler=doppler, rcs=np.zeros_like(px),
                                  snr=snr, part=part)


def _approaching_cars(seed, n, x_range, max_off):
    """(pc, x, y, heading, rng) of n detection-fidelity RDL frames of one car at V, x in `x_range`, |y| <= 4 m,
    driving at the sensor within `max_off` rad of head-on."""
    sim = RadarSimulator(RDL, fidelity="detection", seed=seed)
    rng = np.random.default_rng(seed)
    for k in range(n):
        x, y = rng.uniform(*x_range), rng.uniform(-4, 4)
        h = math.atan2(y, x) + math.pi + rng.uniform(-max_off, max_off)
        yield sim.scan([VehicleTarget(x=x, y=y, heading=h, speed=V)], t=0.05 * k), x, y, h, rng


def _box(x, y, heading):
    return np.array([[x, y, 4.5, 1.8, heading]])


def test_refinement_finds_the_chassis_speed_the_mean_doppler_misses():
    rng = np.random.default_rng(0)
    x, y, h = 9.0, 2.0, math.atan2(2.0, 9.0) + math.pi + 0.3  # approaching, 17 deg off the line of sight
    pc = _car(x, y, h, V, rng)
    box = _box(x, y, h)
    mean_d, _ = mean_doppler_in_boxes(pc, box)
    assert abs(mean_d[0] / math.cos(h - math.atan2(y, x)) - V) < 0.5  # the wheels' mean is v on average ...
    prior = np.array([0.85 * V])  # ... but a frame's wheel share moves it: a prior 15 % off
    refined = refine_speeds(pc, box, prior)
    assert refined[0] == pytest.approx(V, abs=0.03)
    # the sign convention follows the heading: the same car with the heading turned by pi moves at -v
    assert refine_speeds(pc, _box(x, y, h + math.pi), -prior)[0] == pytest.approx(-V, abs=0.03)


def test_refinement_keeps_the_mlp_speed_where_the_doppler_cannot_tell():
    rng = np.random.default_rng(1)
    prior = np.array([0.8 * V])
    # crossing the line of sight: |cos(heading - los)| below min_cos for every detection (u = d / cos undefined)
    h = math.pi / 2
    pc = _car(15.0, 0.0, h, V, rng)
    assert refine_speeds(pc, _box(15.0, 0.0, h), prior)[0] == prior[0]
    # fewer detections in the box than min_points
    few = _car(9.0, 0.0, math.pi, V, rng, n_body=3, n_wheel=0)
    assert refine_speeds(few, _box(9.0, 0.0, math.pi), prior)[0] == prior[0]
    # the chassis lies outside the window around the MLP speed: no cluster near it, nothing changes
    pc = _car(9.0, 0.0, math.pi, V, rng, n_wheel=0)
    assert refine_speeds(pc, _box(9.0, 0.0, math.pi), np.array([0.5 * V]))[0] == 0.5 * V
    # no box, empty cloud
    assert refine_speeds(pc, np.zeros((0, 5)), np.zeros(0)).shape == (0,)
    empty = PointCloud.empty()
    assert refine_speeds(empty, _box(9.0, 0.0, math.pi), prior)[0] == prior[0]


def test_each_box_is_refined_on_its_own_detections():
    rng = np.random.default_rng(2)
    a = _car(8.0, -4.0, math.pi, V, rng)
    b = _car(14.0, 5.0, math.pi - 0.2, 0.5 * V, rng)
    pc = PointCloud(np.concatenate([a.data, b.data]), 0.0)
    boxes = np.concatenate([_box(8.0, -4.0, math.pi), _box(14.0, 5.0, math.pi - 0.2)])
    refined = refine_speeds(pc, boxes, np.array([0.9 * V, 0.45 * V]))
    np.testing.assert_allclose(refined, [V, 0.5 * V], atol=0.03)


def test_refinement_on_simulated_rdl_frames():
    # detection fidelity, cars at 8-16 m within 40 deg of head-on, 20 km/h, the prior 15 % low (as the
    # mean Doppler's wheel share leaves it): the chassis cluster brings the median error under 0.5 km/h
    err_prior, err_refined = [], []
    for pc, x, y, h, _rng in _approaching_cars(4, 20, (8, 16), 0.7):
        prior = np.array([0.85 * V])
        err_prior.append(abs(prior[0] - V) * 3.6)
        err_refined.append(abs(refine_speeds(pc, _box(x, y, h), prior)[0] - V) * 3.6)
    assert np.median(err_refined) < 0.5, np.median(err_refined)
    assert np.median(err_refined) < 0.2 * np.median(err_prior)


@pytest.mark.parametrize("kw, match", [({"window": 0.0}, "window"), ({"bandwidth": float("nan")}, "bandwidth"),
                                       ({"min_points": 0}, "min_points"), ({"min_cos": 1.5}, "min_cos"),
                                       ({"min_cos": True}, "min_cos")])
def test_refinement_settings_are_checked(kw, match):
    with pytest.raises(ValueError, match=match):
        SpeedRefinement(**kw)


def test_speeds_must_match_the_boxes():
    pc = _car(9.0, 0.0, math.pi, V, np.random.default_rng(5))
    with pytest.raises(ValueError, match="speeds"):
        refine_speeds(pc, _box(9.0, 0.0, math.pi), np.zeros(2))


def _heading_error_deg(boxes, truth):
    return abs(math.degrees((boxes[0, 4] - truth + math.pi) % (2 * math.pi) - math.pi))


def test_heading_moves_to_the_chassis_velocity():
    rng = np.random.default_rng(6)
    x, y = 7.0, 1.5
    h = math.atan2(y, x) + math.pi + 0.6  # approaching, 34 deg off the line of sight
    pc = _car(x, y, h, V, rng)
    off = math.radians(6.0)  # the network's answer, 6 deg off
    out = refine_headings(pc, _box(x, y, h + off), np.array([V]))
    assert _heading_error_deg(out, h) < 1.0  # the body's profile pins the direction far better than 6 deg
    # the same with the heading turned by pi and the speed negative (moving backwards along the box)
    back = refine_headings(pc, _box(x, y, h + math.pi + off), np.array([-V]))
    assert _heading_error_deg(back, h + math.pi) < 1.0
    # a worse prior speed too (15 % low, as the MLP may give): still locked on the body, not on a wheel
    assert _heading_error_deg(refine_headings(pc, _box(x, y, h + off), np.array([0.85 * V])), h) < 1.5


def test_heading_refinement_leaves_what_it_cannot_judge():
    rng = np.random.default_rng(7)
    x, y = 7.0, 1.5
    h = math.atan2(y, x) + math.pi + 0.6
    pc = _car(x, y, h, V, rng)
    far_off = _box(x, y, h + math.radians(30.0))  # beyond the 20-deg gate: the fit is not trusted
    np.testing.assert_array_equal(refine_headings(pc, far_off, np.array([V])), far_off)
    slow = _car(x, y, h, 0.5, rng)  # 0.5 m/s: below min_speed, no direction
    box = _box(x, y, h + 0.1)
    np.testing.assert_array_equal(refine_headings(slow, box, np.array([0.5])), box)
    few = _car(x, y, h, V, rng, n_body=3, n_wheel=0)
    np.testing.assert_array_equal(refine_headings(few, box, np.array([V])), box)
    assert refine_headings(pc, np.zeros((0, 5)), np.zeros(0)).shape == (0, 5)
    with pytest.raises(ValueError, match="speeds"):
        refine_headings(pc, box, np.zeros(3))
    with pytest.raises(ValueError, match="gate_deg"):
        HeadingRefinement(gate_deg=0.0)
    with pytest.raises(ValueError, match="iterations"):
        HeadingRefinement(iterations=0)


def test_heading_refinement_on_simulated_rdl_frames():
    # detection fidelity, near and mid range, headings disturbed by 6 deg (the network's RMSE): the
    # refined headings are closer to the truth
    before, after = [], []
    for pc, x, y, h, rng in _approaching_cars(8, 20, (4, 12), 0.8):
        box = _box(x, y, h + math.radians(rng.choice([-6.0, 6.0])))
        before.append(_heading_error_deg(box, h))
        after.append(_heading_error_deg(refine_headings(pc, box, refine_speeds(pc, box, np.array([V]))), h))
    assert np.sqrt(np.mean(np.square(after))) < 0.6 * np.sqrt(np.mean(np.square(before)))


def _with_snr(pc, snr):
    d = pc.data.copy()
    d["snr"] = snr
    return PointCloud(d, pc.t)


def test_snr_weights_are_relative_and_ignore_missing_values():
    w = snr_weights(np.array([4000.0, 3990.0, np.nan, -np.inf]))  # 10**400 would overflow
    np.testing.assert_allclose(w, [1.0, 0.1, 0.0, 0.0])
    np.testing.assert_array_equal(snr_weights(np.full(3, -60.0)), np.ones(3))
    np.testing.assert_array_equal(snr_weights(np.array([np.nan])), [0.0])


def test_refinements_at_any_snr_scale_and_with_bad_values():
    rng = np.random.default_rng(9)
    x, y = 7.0, 1.5
    h = math.atan2(y, x) + math.pi + 0.6
    pc = _car(x, y, h, V, rng)
    box = _box(x, y, h + math.radians(6.0))
    ref_speed = refine_speeds(pc, box, np.array([0.85 * V]))
    ref_box = refine_headings(pc, box, np.array([V]))
    # the weights are relative: every SNR 80 dB lower (or higher) gives the same answers
    for shift in (-80.0, 80.0):
        shifted = _with_snr(pc, pc.snr + shift)
        np.testing.assert_allclose(refine_speeds(shifted, box, np.array([0.85 * V])), ref_speed, rtol=1e-9)
        np.testing.assert_allclose(refine_headings(shifted, box, np.array([V])), ref_box, rtol=1e-9)
    # a detection without a finite SNR carries no weight; a box without a finite prior speed is left alone
    snr = pc.snr.copy()
    snr[0] = np.nan
    assert np.isfinite(refine_speeds(_with_snr(pc, snr), box, np.array([0.85 * V]))).all()
    assert np.isfinite(refine_headings(_with_snr(pc, snr), box, np.array([V]))).all()
    assert np.isinf(refine_speeds(pc, box, np.array([np.inf]))[0])
    np.testing.assert_array_equal(refine_headings(pc, box, np.array([np.nan])), box)
    with pytest.raises(TypeError, match="config"):
        refine_speeds(pc, box, np.array([V]), config=HeadingRefinement())
    with pytest.raises(TypeError, match="config"):
        refine_headings(pc, box, np.array([V]), config=SpeedRefinement())


def test_the_detector_applies_the_refinements_unless_told_not_to():
    # shipped RDL weights on a car driving at the sensor: with the refinements the speed is the chassis's
    sim = RadarSimulator(RDL, fidelity="detection", seed=10)
    car = VehicleTarget(x=10.0, y=1.0, heading=math.pi - 0.1, speed=V)
    pc = sim.scan([car], t=0.0)
    # the box refiner (`refine`), which turns the box after these, off in both: it is tested on its own
    on = ComplexYOLODetector.from_pretrained("rdl", detect=DetectConfig(refine_box=False))
    off = ComplexYOLODetector.from_pretrained("rdl", detect=DetectConfig(refine_speed=False, refine_heading=False,
                                                                        refine_box=False))
    b_on, _, v_on = on.boxes(pc)
    b_off, _, v_off = off.boxes(pc)
    assert b_on.shape[0] == b_off.shape[0] >= 1
    np.testing.assert_array_equal(b_on[:, :4], b_off[:, :4])  # position and size untouched
    assert abs(v_on[0] - V) < 0.1 < abs(v_off[0] - V)
    assert _heading_error_deg(b_on, car.heading) < 0.5 * _heading_error_deg(b_off, car.heading)
