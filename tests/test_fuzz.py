"""Property-based fuzzing (hypothesis) of what users hand in: env configs, reset options and actions, and
radar frames to every perceiver. Nothing but ValueError / TypeError may come out, and nothing non-finite."""

import math

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import precrash_env  # noqa: F401
from perception.types import POINT_DTYPE, ObjectEstimate, PointCloud

# derandomize: the same examples on every run (CI is reproducible); drop it locally to explore others
FUZZ = settings(max_examples=40, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])

odd_numbers = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**12, 10**12),
                        st.booleans())
odd_values = st.one_of(odd_numbers, st.none(), st.text(max_size=5), st.lists(odd_numbers, max_size=3),
                       st.dictionaries(st.text(max_size=4), odd_numbers, max_size=2))
# (section, key): where a user puts a value; plus unknown keys
KEYS = [(None, "max_duration_s"), (None, "sensor"), (None, "perception"), (None, "fidelity"), (None, "bank"),
        (None, "screen_width"), (None, "scaling"), (None, "show_fov"), (None, "centering_position"),
        ("scenario", "target_speed_kmh"), ("scenario", "ego_speed_kmh"), ("scenario", "overlap_pct"),
        ("scenario", "approach"), ("reward", "scale"), ("reward", "false_irreversible_cost"),
        ("reward", "risk_b0"), ("restraints", "reversible_takeup_s"), ("restraints", "irreversible_window_s"),
        ("observation", "max_objects"), ("observation", "ttc_max_s"), ("observation", "type"),
        ("impact", "restitution"), ("ego", "length"), (None, "nonsense"), ("reward", "nonsense")]


@st.composite
def configs(draw):
    cfg: dict = {}
    for section, key in draw(st.lists(st.sampled_from(KEYS), max_size=3, unique=True)):
        value = draw(odd_values)
        if section is None:
            cfg[key] = value
        else:
            cfg.setdefault(section, {})[key] = value
    return cfg


def _check_obs(env, obs):
    assert np.all(np.isfinite(obs)) and env.observation_space.contains(obs)


@FUZZ
@given(configs())
def test_fuzzed_configs_work_or_raise_value_or_type_errors(cfg):
    try:
        env = gym.make("PreCrash-Overlap-v0", config=cfg)
    except (ValueError, TypeError):
        return
    try:
        obs, _ = env.reset(seed=0)
        _check_obs(env, obs)
        for a in (0, 1, 2):
            obs, reward, terminated, truncated, _ = env.step(a)
            _check_obs(env, obs)
            assert math.isfinite(reward)
            if terminated or truncated:
                break
    finally:
        env.close()


@FUZZ
@given(configs(), st.one_of(st.integers(-5, 2**40), st.none(), st.booleans(), st.floats(), st.text(max_size=3)))
def test_fuzzed_reset_options_and_seeds_leave_a_working_env(cfg, seed):
    env = gym.make("PreCrash-Mixed-v0")
    env.reset(seed=1)
    try:
        env.reset(seed=seed, options={"config": cfg})
    except (ValueError, TypeError):
        pass
    obs, _ = env.reset(seed=2)  # a refused reset leaves the env usable
    _check_obs(env, obs)
    env.close()


@FUZZ
@given(st.lists(st.one_of(st.integers(-3, 5), st.floats(), st.booleans(), st.none(), st.text(max_size=2),
                          st.just(np.array([1])), st.just(np.array([1, 2])), st.just(np.int8(2))), max_size=6))
def test_fuzzed_actions_step_or_raise_value_or_type_errors(actions):
    env = gym.make("PreCrash-Crossing-v0").unwrapped
    env.reset(seed=0)
    for a in actions:
        try:
            obs, reward, terminated, truncated, _ = env.step(a)
        except (ValueError, TypeError):
            continue
        assert np.all(np.isfinite(obs)) and math.isfinite(reward)
        if terminated or truncated:
            break


field_values = st.floats(allow_nan=True, allow_infinity=True, width=64)


@st.composite
def pointclouds(draw):
    n = draw(st.integers(0, 40))
    data = np.zeros(n, dtype=POINT_DTYPE)
    rng = np.random.default_rng(draw(st.integers(0, 2**31)))
    scale = draw(st.sampled_from([1.0, 30.0, 1e6]))
    for name in ("x", "y", "doppler", "rcs", "snr"):
        data[name] = rng.normal(0, scale, n)
    data["range"], data["azimuth"] = np.hypot(data["x"], data["y"]), np.arctan2(data["y"], data["x"])
    data["object_id"], data["part"], data["wheel_index"] = -1, -1, -1
    for _ in range(draw(st.integers(0, 3)) if n else 0):  # poison some fields
        i, name = draw(st.integers(0, n - 1)), draw(st.sampled_from(["x", "y", "doppler", "rcs", "azimuth", "range"]))
        data[name][i] = draw(field_values)
    return PointCloud(data, 0.0)


@pytest.fixture(scope="module")
def perceivers():
    from perception.complexyolo import ComplexYOLODetector
    from perception.sensors import SRR
    from perception.tracking import IMMEOTTracker, StandardTracker

    return {"standard": StandardTracker(SRR), "imm-eot": IMMEOTTracker(SRR),
            "complexyolo": ComplexYOLODetector.from_pretrained("srr")}


@settings(max_examples=30, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow,
                                                                  HealthCheck.function_scoped_fixture])
@given(st.lists(pointclouds(), min_size=1, max_size=4))
def test_fuzzed_frames_to_every_perceiver_give_finite_estimates(perceivers, frames):
    for p in perceivers.values():
        p.reset()
        for k, pc in enumerate(frames):
            t = 0.05 * (k + 1)
            try:
                estimates = p.update(PointCloud(pc.data, t), t)
            except (ValueError, TypeError):
                continue
            for e in estimates:
                assert isinstance(e, ObjectEstimate)
                assert np.all(np.isfinite([e.x, e.y, e.vx, e.vy, e.heading, e.length, e.width, e.speed]))
