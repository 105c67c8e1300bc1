"""StandardTracker and IMMEOTTracker on simulated radar frames (perception.radar, detection fidelity)."""

import dataclasses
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
    """Length and width within +-20 % of the truth in single runs: per seeded run, the mean over the
    frames after 1 s of tracking; at least 9 runs in 10 (measured 19 of these 20, 29 of seeds 0-29)."""
    length, width = 4.6, 1.9
    states = passing_states(n=60, x0=-4.0, length=length, width=width)
    ok = 0
    for seed in range(20):
        outs = drive(SRR, IMMEOTTracker(SRR), states, seed=seed)
        ests = [nearest(o, s[0].x, s[0].y) for o, s in zip(outs[20:], states[20:])]
        assert all(e is not None for e in ests)
        L, W = np.mean([e.length for e in ests]), np.mean([e.width for e in ests])
        ok += abs(L / length - 1) <= 0.2 and abs(W / width - 1) <= 0.2
    assert ok >= 18, ok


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


@settings(max_examples=25, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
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


def moving_sensor_run(cls, seed, ego_speed=6.0, ego_yaw_rate=0.3, target_speed=4.0, n=50, use_ego=True):
    """World: the sensor drives an arc (speed, yaw rate) from the origin; a target drives straight along
    world x from (10, 4). Frames are simulated in the sensor frame. Per frame after 10: (speed error,
    heading error of the over-ground velocity, relative vx error, vy error)."""
    dt = SRR.cycle_time_s
    sim = RadarSimulator(SRR, "detection", seed=seed)
    tr = cls(SRR, ego_motion=(lambda: (ego_speed, 0.0, ego_yaw_rate)) if use_ego else None)
    ex = ey = eh = 0.0
    tx, ty = 10.0, 4.0
    out = []
    for k in range(n):
        t = k * dt
        c, s = math.cos(eh), math.sin(eh)
        xs, ys = c * (tx - ex) + s * (ty - ey), -s * (tx - ex) + c * (ty - ey)
        pc = sim.scan([VehicleTarget(xs, ys, -eh, target_speed, object_id=1)], t, ego_velocity=(ego_speed, 0.0))
        est = tr.update(pc, t)
        e = nearest(est, xs, ys)
        if k >= 10:
            assert e is not None
            rel = (target_speed * math.cos(eh) - ego_speed, -target_speed * math.sin(eh))
            out.append((e.speed - target_speed, math.remainder(e.heading + eh, 2 * math.pi), e.vx - rel[0], e.vy - rel[1]))
        tx += target_speed * dt
        ex += ego_speed / ego_yaw_rate * (math.sin(eh + ego_yaw_rate * dt) - math.sin(eh))
        ey -= ego_speed / ego_yaw_rate * (math.cos(eh + ego_yaw_rate * dt) - math.cos(eh))
        eh += ego_yaw_rate * dt
    return np.array(out)


@pytest.mark.parametrize("cls, tol_speed", [(IMMEOTTracker, 1.2), (StandardTracker, 1.5)])
def test_ego_motion_gives_speed_and_heading_over_ground_from_a_turning_sensor(cls, tol_speed):
    """A sensor turning at 0.3 rad/s and 6 m/s: with the vehicle-bus input the reported speed and heading
    are over ground and vx, vy stay relative; without it, the heading follows the relative velocity.
    Static clutter seen from the moving sensor sits next to the target (IMM-EOT measured: speed 1.05 m/s,
    heading 0.30 rad RMS with its per-detection Doppler gate, 0.64 / 0.53 without)."""
    with_ego = np.concatenate([moving_sensor_run(cls, s) for s in range(3)])
    rms = np.sqrt(np.mean(with_ego ** 2, axis=0))
    assert rms[0] <= tol_speed and rms[1] <= 0.4, rms
    assert np.all(rms[2:] <= 1.5), rms
    without = np.concatenate([moving_sensor_run(cls, s, use_ego=False) for s in range(3)])
    assert np.sqrt(np.mean(without[:, 1] ** 2)) > 1.0


def test_ego_motion_at_rest_changes_nothing_and_bad_ego_input_is_rejected():
    states = passing_states(n=25)
    for cls in (IMMEOTTracker, StandardTracker):
        a = drive(SRR, cls(SRR), states)
        b = drive(SRR, cls(SRR, ego_motion=lambda: (0.0, 0.0, 0.0)), states)
        assert [[dataclasses.astuple(e) for e in f] for f in a] == [[dataclasses.astuple(e) for e in f] for f in b]
        with pytest.raises(TypeError, match="ego_motion"):
            cls(SRR, ego_motion=(1.0, 0.0, 0.0))
        with pytest.raises(ValueError, match="ego_motion"):
            cls(SRR, ego_motion=lambda: (1.0, 0.0)).update(PointCloud.empty(), 0.0)
        with pytest.raises(ValueError, match="non-finite"):
            cls(SRR, ego_motion=lambda: (math.nan, 0.0, 0.0)).update(PointCloud.empty(), 0.0)


def test_frames_above_the_documented_size_are_refused_before_clustering():
    from perception.tracking.base import MAX_FRAME_DETECTIONS

    n = MAX_FRAME_DETECTIONS + 1
    pc = PointCloud.from_fields(0.05, x=np.full(n, 10.0), y=np.zeros(n), doppler=np.zeros(n))
    for tr in (IMMEOTTracker(SRR), StandardTracker(SRR)):
        with pytest.raises(ValueError, match=f"pointcloud has {n} detections; a tracker takes at most"):
            tr.update(pc, 0.05)
        assert tr.update(pc[:100], 0.05) is not None  # the tracker is still usable
