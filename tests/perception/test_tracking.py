"""StandardTracker and IMMEOTTracker on simulated radar frames (perception.radar, detection fidelity)."""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from perception.radar import RadarSimulator, VehicleTarget
from perception.sensors import RDL, SRR
from perception.tracking import CVModel, IMMEOTConfig, IMMEOTTracker, StandardTracker
from perception.types import ObjectEstimate, Perceiver, PointCloud


def drive(sensor, tracker, states, seed=0):
    """Feed frames of the targets `states[k]` (lists of VehicleTarget) to `tracker`; estimates per frame."""
    sim = RadarSimulator(sensor, "detection", seed=seed)
    out = []
    for k, targets in enumerate(states):
        t = k * sensor.cycle_time_s
        out.append(tracker.update(sim.scan(targets, t), t))
    return out


def passing_states(n=60, x0=-6.0, y=3.0, v=5.0, dt=SRR.cycle_time_s, length=4.5, width=1.8):
    return [[VehicleTarget(x0 + v * k * dt, y, 0.0, v, length, width, object_id=1)] for k in range(n)]


def nearest(est, x, y):
    return min(est, key=lambda e: (e.x - x) ** 2 + (e.y - y) ** 2) if est else None


def errors(outs, states, start):
    err = []
    for est, tg in zip(outs[start:], states[start:]):
        e = nearest(est, tg[0].x, tg[0].y)
        err.append((np.nan, np.nan) if e is None else (e.x - tg[0].x, e.y - tg[0].y))
    return np.array(err)


def test_trackers_are_perceivers_and_validate_input():
    for cls in (StandardTracker, IMMEOTTracker):
        tr = cls(SRR)
        assert isinstance(tr, Perceiver)
        assert tr.update(PointCloud.empty(), 0.0) == []
        with pytest.raises(TypeError, match="pointcloud"):
            tr.update(np.zeros((3, 2)), 0.1)
        with pytest.raises(ValueError, match="t must not decrease"):
            tr.update(PointCloud.empty(), -1.0)
        with pytest.raises(TypeError, match="sensor"):
            cls("srr")


def test_imm_eot_passing_car_accuracy_and_better_than_standard():
    """RMSE pooled over four seeded runs of a car overtaking at 3 m lateral offset, once tracked."""
    states = passing_states()
    imm = np.concatenate([errors(drive(SRR, IMMEOTTracker(SRR), states, s), states, 10) for s in range(4)])
    std = np.concatenate([errors(drive(SRR, StandardTracker(SRR), states, s), states, 10) for s in range(4)])
    assert not np.isnan(imm).any()
    rmse_imm = np.sqrt(np.mean(imm ** 2, axis=0))
    rmse_std = np.sqrt(np.nanmean(std ** 2, axis=0))
    assert np.all(rmse_imm <= 0.5), rmse_imm
    assert np.all(rmse_imm < rmse_std), (rmse_imm, rmse_std)


def test_extent_of_a_passing_car_after_one_second():
    """Length and width within +-20 % of the truth: the mean over the frames after 1 s of tracking
    and over five seeded runs (single runs scatter by about +-30 %, see the README)."""
    length, width = 4.6, 1.9
    states = passing_states(n=60, x0=-4.0, length=length, width=width)
    L, W = [], []
    for seed in range(5):
        outs = drive(SRR, IMMEOTTracker(SRR), states, seed=seed)
        ests = [nearest(o, s[0].x, s[0].y) for o, s in zip(outs[20:], states[20:])]
        L += [e.length for e in ests]
        W += [e.width for e in ests]
    assert abs(np.mean(L) / length - 1) <= 0.2, np.mean(L)
    assert abs(np.mean(W) / width - 1) <= 0.2, np.mean(W)


def test_mode_probability_moves_to_ct_in_a_turn():
    tr = IMMEOTTracker(SRR)
    sim = RadarSimulator(SRR, "detection", seed=1)
    x, y, h, v = 12.0, 4.0, math.pi, 5.0
    ct = tr.mode_names.index("CT")
    straight, turn = [], []
    for k in range(70):
        t = k * SRR.cycle_time_s
        w = 0.6 if 30 <= k < 60 else 0.0
        tr.update(sim.scan([VehicleTarget(x, y, h, v, yaw_rate=w, object_id=1)], t), t)
        if tr.tracks:
            i = int(np.argmax([q.counters.hits for q in tr.tracks]))
            p = tr.mode_probabilities(i)
            assert p.sum() == pytest.approx(1.0)
            (turn if 30 <= k < 60 else straight).append(p[ct])
        x += v * math.cos(h) * SRR.cycle_time_s
        y += v * math.sin(h) * SRR.cycle_time_s
        h += w * SRR.cycle_time_s
    assert max(turn) > 0.6 and max(turn) > max(straight[:25]) + 0.2


def test_imm_of_identical_models_equals_the_single_filter():
    states = passing_states(n=30)
    single = IMMEOTConfig.for_sensor(SRR, models=(CVModel(),), initial_mode_probabilities=(1.0,))
    triple = IMMEOTConfig.for_sensor(SRR, models=(CVModel(),) * 3, initial_mode_probabilities=(0.5, 0.3, 0.2))
    a = drive(SRR, IMMEOTTracker(SRR, single), states)
    b = drive(SRR, IMMEOTTracker(SRR, triple), states)
    for ea, eb in zip(a, b):
        assert len(ea) == len(eb)
        for p, q in zip(ea, eb):
            np.testing.assert_allclose([p.x, p.y, p.vx, p.vy, p.length, p.width],
                                       [q.x, q.y, q.vx, q.vy, q.length, q.width], rtol=1e-7, atol=1e-9)


def test_two_targets_get_two_tracks():
    dt = SRR.cycle_time_s
    states = [[VehicleTarget(-6 + 5 * k * dt, 3.5, 0.0, 5.0, object_id=1),
               VehicleTarget(15 - 4 * k * dt, -4.0, math.pi, 4.0, object_id=2)] for k in range(40)]
    # the centre-of-gravity tracker sits on the visible edge: up to half a car length off
    for cls, tol in ((IMMEOTTracker, 1.0), (StandardTracker, 2.5)):
        outs = drive(SRR, cls(SRR), states, seed=4)
        last, tg = outs[-1], states[-1]
        e1, e2 = nearest(last, tg[0].x, tg[0].y), nearest(last, tg[1].x, tg[1].y)
        assert e1 is not None and e2 is not None and e1.track_id != e2.track_id
        assert math.hypot(e1.x - tg[0].x, e1.y - tg[0].y) < tol
        assert math.hypot(e2.x - tg[1].x, e2.y - tg[1].y) < tol


def test_rdl_dense_frames_are_tracked():
    dt = RDL.cycle_time_s
    states = [[VehicleTarget(12 - 4 * k * dt, 1.5, math.pi, 4.0, object_id=1)] for k in range(25)]
    outs = drive(RDL, IMMEOTTracker(RDL), states, seed=0)
    err = errors(outs, states, 8)
    assert not np.isnan(err).any() and np.sqrt(np.mean(err ** 2)) < 0.6


frames_strategy = st.lists(
    st.one_of(
        st.just("empty"),
        st.tuples(st.just("one"), st.floats(-50, 50), st.floats(-50, 50)),
        st.tuples(st.just("line"), st.floats(-30, 30), st.integers(2, 12)),
        st.tuples(st.just("outlier"), st.sampled_from([1e3, -5e3, 9e3])),
        st.tuples(st.just("car"), st.floats(3, 20), st.floats(-5, 5)),
        st.tuples(st.just("gap"), st.floats(0.5, 30.0)),
    ),
    min_size=1, max_size=25)


def _frame(kind, rng, t):
    if kind == "empty":
        return PointCloud.empty(t), 0.0
    tag = kind[0]
    if tag == "one":
        return PointCloud.from_fields(t, x=[kind[1]], y=[kind[2]], doppler=[0.0]), 0.0
    if tag == "line":  # collinear, identical Doppler
        n = kind[2]
        return PointCloud.from_fields(t, x=np.full(n, kind[1]), y=np.linspace(-1, 1, n), doppler=np.zeros(n)), 0.0
    if tag == "outlier":
        return PointCloud.from_fields(t, x=[kind[1], 5.0, 5.2], y=[kind[1], 1.0, 1.1], doppler=[1e3, 0.0, 0.0]), 0.0
    if tag == "car":
        n = 8
        return PointCloud.from_fields(t, x=kind[1] + rng.uniform(-2, 2, n), y=kind[2] + rng.uniform(-0.9, 0.9, n),
                                      doppler=rng.normal(-3, 0.2, n)), 0.0
    return PointCloud.empty(t), kind[1]  # gap: a long pause before the next frame


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(frames_strategy)
def test_fuzzed_input_never_gives_nan_or_non_spd_extent(kinds):
    rng = np.random.default_rng(0)
    trackers = [IMMEOTTracker(SRR), StandardTracker(SRR)]
    t = 0.0
    for kind in kinds:
        pc, gap = _frame(kind, rng, t)
        for tr in trackers:
            for e in tr.update(pc, t):
                assert isinstance(e, ObjectEstimate)
                vals = np.array([e.x, e.y, e.vx, e.vy, e.heading, e.length, e.width, e.speed])
                assert np.all(np.isfinite(vals)) and e.length >= 0 and e.width >= 0
        imm = trackers[0]
        for q in imm.tracks:
            assert np.all(np.isfinite(q.x)) and np.all(np.isfinite(q.P))
            assert np.all(np.linalg.eigvalsh(q.X) > 0)
            assert np.exp(q.log_mu).sum() == pytest.approx(1.0)
        t += SRR.cycle_time_s + gap
