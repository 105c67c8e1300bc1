"""Scenario families: ranges, explicit cases, and what each family promises (collide or not)."""

import math

import numpy as np
import pytest
from shapely.geometry import Polygon
from shapely.ops import nearest_points

from perception.sensors import RDL, SRR
from precrash_env.collision import box_corners
from precrash_env.scenarios import FAMILY_PARAMS, sample_scenario


def contact_time(scenario):
    world = scenario.build_world()
    world.others = [world.target]  # ego vs target only
    t = 0.0
    while t < scenario.horizon_s:
        t1 = min(t + 0.05, scenario.horizon_s)
        if world.advance(t1) is not None:
            return world.time
        t = t1
    return None


@pytest.mark.parametrize("family", list(FAMILY_PARAMS))
def test_sampled_parameters_inside_documented_ranges(family):
    rng = np.random.default_rng(0)
    for _ in range(20):
        sc = sample_scenario(family, {}, rng, SRR)
        for p in FAMILY_PARAMS[family]:
            v = sc.params[p.name]
            if p.is_choice:
                assert v in p.sample
            else:
                assert p.sample[0] <= v <= p.sample[1], p.name


@pytest.mark.parametrize("family", ["overlap", "crossing", "sudden"])
def test_collision_families_always_collide(family):
    rng = np.random.default_rng(1)
    for _ in range(40):
        assert contact_time(sample_scenario(family, {}, rng, SRR)) is not None


def test_passing_never_touches():
    rng = np.random.default_rng(2)
    for _ in range(200):
        assert contact_time(sample_scenario("passing", {}, rng, SRR)) is None


def test_evasive_is_mixed_and_mixed_is_about_half():
    rng = np.random.default_rng(3)
    ev = [contact_time(sample_scenario("evasive", {}, rng, SRR)) is not None for _ in range(150)]
    assert 0.3 < np.mean(ev) < 0.7
    mixed = [contact_time(sample_scenario("mixed", {}, rng, SRR)) is not None for _ in range(200)]
    assert 0.4 < np.mean(mixed) < 0.6


@pytest.mark.parametrize("overlap", [100.0, 50.0, -50.0, 25.0, -100.0])
def test_overlap_at_contact_is_the_requested_share_of_the_ego_width(overlap):
    given = {"overlap_pct": overlap, "approach": "front", "target_speed_kmh": 30.0, "time_to_contact_s": 3.0,
             "target_width_m": 1.8, "target_length_m": 4.5}
    sc = sample_scenario("overlap", given, np.random.default_rng(0), SRR)
    t = contact_time(sc)
    assert t == pytest.approx(3.0, abs=1e-3)
    y = sc.target[0].state(t)[1]
    lo, hi = max(-0.9, y - 0.9), min(0.9, y + 0.9)
    assert (hi - lo) / 1.8 == pytest.approx(abs(overlap) / 100.0, abs=1e-9)
    assert math.copysign(1.0, y) == math.copysign(1.0, overlap) or overlap == 100.0 or overlap == -100.0


@pytest.mark.parametrize("side", ["left", "right"])
def test_crossing_hits_the_ego_side(side):
    rng = np.random.default_rng(4)
    for _ in range(20):
        sc = sample_scenario("crossing", {"side": side}, rng, SRR)
        t = contact_time(sc)
        x, y, h, *_ = sc.target[0].state(t - 1e-5)
        target = Polygon(box_corners(x, y, h, sc.target[1], sc.target[2]))
        ego = Polygon(box_corners(0.0, 0.0, 0.0, 4.5, 1.8))
        on_ego = nearest_points(ego, target)[0]
        # the first touch is on the struck side line y = +-W/2 (a corner of it included)
        sign = 1.0 if side == "left" else -1.0
        assert sign * on_ego.y == pytest.approx(0.9, abs=1e-3)


@pytest.mark.parametrize("sensor", [SRR, RDL])
def test_sudden_target_hidden_until_it_emerges_within_10_m(sensor):
    rng = np.random.default_rng(5)
    for _ in range(10):
        sc = sample_scenario("sudden", {}, rng, sensor)
        world = sc.build_world()
        assert [o.kind for o in world.others] == ["target", "occluder"]
        t_emerge = sc.notes["emergence_time_s"]
        for t in np.arange(0.0, t_emerge - 1e-9, 0.01):
            world.set_time(float(t))
            assert world.visible_fraction(sensor, world.target) == 0.0
        assert sc.notes["emergence_distance_m"] < 10.0
        assert contact_time(sc) is not None


def test_explicit_values_reproduce_one_case():
    given = {"target_speed_kmh": 20.0, "time_to_contact_s": 3.0, "overlap_pct": 50.0, "approach": "rear",
             "ego_speed_kmh": 0.0, "target_length_m": 4.5, "target_width_m": 1.8}
    a = sample_scenario("overlap", given, np.random.default_rng(0), SRR)
    b = sample_scenario("overlap", given, np.random.default_rng(99), SRR)
    assert a.params == b.params == given
    assert a.target[0].state(1.0) == b.target[0].state(1.0)


def test_ranges_can_be_narrowed():
    rng = np.random.default_rng(0)
    for _ in range(10):
        sc = sample_scenario("overlap", {"target_speed_kmh": [20.0, 21.0]}, rng, SRR)
        assert 20.0 <= sc.params["target_speed_kmh"] <= 21.0


@pytest.mark.parametrize("given, key", [
    ({"target_speed_kmh": -5.0}, "target_speed_kmh"),
    ({"overlap_pct": 150.0}, "overlap_pct"),
    ({"approach": "sideways"}, "approach"),
    ({"wheels": 3}, "wheels"),
    ({"target_speed_kmh": [30.0, 20.0]}, "target_speed_kmh"),
])
def test_bad_values_name_the_key(given, key):
    with pytest.raises(ValueError, match=key):
        sample_scenario("overlap", given, np.random.default_rng(0), SRR)


def test_impossible_fixed_case_is_a_clear_error():
    # a rear approach needs the target faster than the ego
    given = {"approach": "rear", "target_speed_kmh": 20.0, "ego_speed_kmh": 30.0}
    with pytest.raises(ValueError, match="admit no valid"):
        sample_scenario("overlap", given | {p.name: p.sample[0] for p in FAMILY_PARAMS["overlap"]
                                             if not p.is_choice and p.name not in given},
                        np.random.default_rng(0), SRR)


def _peak_lateral_accel(trajectory, t_end, dt=0.002):
    """Largest |a x v| / |v| of the box centre, from second differences of its positions."""
    t = np.arange(0.0, t_end, dt)
    p = np.array([trajectory.pose(float(ti))[:2] for ti in t])
    v = (p[2:] - p[:-2]) / (2 * dt)
    a = (p[2:] - 2 * p[1:-1] + p[:-2]) / dt ** 2
    speed = np.hypot(v[:, 0], v[:, 1])
    moving = speed > 0.5
    return float(np.max(np.abs(v[moving, 0] * a[moving, 1] - v[moving, 1] * a[moving, 0]) / speed[moving]))


@pytest.mark.parametrize("manoeuvre", ["swerve", "turn"])
def test_evasive_manoeuvres_stay_within_tyre_friction(manoeuvre):
    # dry asphalt gives ~0.8 g; the unbounded two-arc swerve used to reach ~3 g
    rng = np.random.default_rng(11)
    peaks = []
    for _ in range(60):
        sc = sample_scenario("evasive", {"manoeuvre": manoeuvre}, rng, SRR)
        peaks.append(_peak_lateral_accel(sc.target[0], sc.horizon_s))
    assert max(peaks) <= 8.0 * 1.01
    assert max(peaks) > 4.0  # the manoeuvres are still hard


def test_a_three_g_swerve_is_refused():
    given = {p.name: p.sample[0] for p in FAMILY_PARAMS["evasive"] if not p.is_choice}
    given |= {"approach": "front", "manoeuvre": "swerve", "target_speed_kmh": 20.0,
              "swerve_offset_m": 3.1, "swerve_duration_s": 0.8}
    with pytest.raises(ValueError, match="admit no valid"):
        sample_scenario("evasive", given, np.random.default_rng(0), SRR)
    ok = sample_scenario("evasive", given | {"swerve_duration_s": 1.5}, np.random.default_rng(0), SRR)
    assert ok.params["swerve_duration_s"] == 1.5
