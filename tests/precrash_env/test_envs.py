"""The Gymnasium contract of every id, determinism, config validation, exact timing, the TTC rule's acceptance."""

import copy
import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import precrash_env
from policies import TTCThresholdPolicy
from policies.evaluate import run_episodes, summarise

IDS = list(precrash_env.ENV_IDS)
INFO_KEYS = {"time", "ego", "target", "ttc", "collision", "collision_time", "delta_v", "closing_speed",
             "reversible_on_time", "irreversible_time", "lead_time", "outcome", "rewards"}
STATE_KEYS = {"x", "y", "heading", "speed", "length", "width"}
OUTCOMES = {"protected", "late", "early", "unprotected", "false_fire", "correct_rejection", "undecided", "pending"}


@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_check_env_without_warnings(env_id):
    env = gym.make(env_id)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=True)
    assert [str(w.message) for w in caught] == []


@pytest.mark.parametrize("env_id", IDS)
def test_stable_baselines3_check_env(env_id):
    from stable_baselines3.common.env_checker import check_env as sb3_check

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_check(gym.make(env_id).unwrapped, warn=True)
    assert [str(w.message) for w in caught] == []


@pytest.mark.parametrize("env_id", IDS)
def test_observations_and_info_contract_over_whole_episodes(env_id):
    env = gym.make(env_id)
    policy = TTCThresholdPolicy()
    rng = np.random.default_rng(0)
    for seed in range(3):
        obs, info = env.reset(seed=seed)
        policy.reset()
        done = False
        while not done:
            assert env.observation_space.contains(obs)
            assert INFO_KEYS <= set(info)
            assert STATE_KEYS <= set(info["ego"]) and STATE_KEYS <= set(info["target"])
            assert info["outcome"] in OUTCOMES
            action = policy.predict(obs)[0] if seed < 2 else int(rng.integers(3))
            obs, reward, terminated, truncated, info = env.step(action)
            assert math.isfinite(reward)
            assert reward == pytest.approx(sum(info["rewards"].values()))
            done = terminated or truncated
        assert env.observation_space.contains(obs)
        assert info["outcome"] != "pending"
        # a contact or the scenario's end terminate (both real ends); the default 20 s never cuts a scenario
        assert terminated and not truncated
        if info["collision"]:
            assert info["delta_v"] > 0 and info["collision_time"] == info["time"]


def _rollout(env_id, seed, config=None):
    env = gym.make(env_id, config=config or {})
    obs, info = env.reset(seed=seed)
    out = [(obs.copy(), 0.0, info)]
    done = False
    policy = TTCThresholdPolicy()
    while not done:
        obs, r, te, tr, info = env.step(policy.predict(obs)[0])
        out.append((obs.copy(), r, info))
        done = te or tr
    return out


def _same(a, b):
    if len(a) != len(b):
        return False
    return all(np.array_equal(x[0], y[0]) and x[1] == y[1] and repr(x[2]) == repr(y[2]) for x, y in zip(a, b))


@pytest.mark.parametrize("env_id", IDS)
def test_same_seed_same_episode_different_seed_differs(env_id):
    assert _same(_rollout(env_id, 7), _rollout(env_id, 7))
    assert not _same(_rollout(env_id, 7), _rollout(env_id, 8))


def test_reset_without_seed_continues_the_stream_reproducibly():
    def two(env):
        env.reset(seed=3)
        return env.reset()[1]["scenario"], env.reset()[1]["scenario"]

    assert two(gym.make("PreCrash-Mixed-v0")) == two(gym.make("PreCrash-Mixed-v0"))


@pytest.mark.parametrize("config, key", [
    ({"sensr": "srr"}, "sensr"),
    ({"perception": "magic"}, "perception"),
    ({"scenario": {"target_speed_kmh": -10.0}}, "target_speed_kmh"),
    ({"scenario": {"overlap_pct": 120.0}}, "overlap_pct"),
    ({"scenario": {"bogus": 1}}, "bogus"),
    ({"sensor": "lidar"}, "lidar"),
    ({"restraints": {"reversible_takeup_s": -0.1}}, "reversible_takeup_s"),
    ({"restraints": {"irreversible_window_s": (0.3, 0.1)}}, "irreversible_window_s"),
    ({"restraints": {"airbag": 1}}, "airbag"),
    ({"impact": {"restitution": 2.0}}, "restitution"),
    ({"observation": {"max_objects": 0}}, "max_objects"),
    ({"policy_frequency": 10}, "policy_frequency"),
])
def test_bad_configs_raise_value_error_naming_the_key(config, key):
    with pytest.raises(ValueError, match=key):
        gym.make("PreCrash-Overlap-v0", config=config)


def test_unknown_perception_lists_the_known_ones():
    with pytest.raises(ValueError, match="oracle"):
        gym.make("PreCrash-Overlap-v0", config={"perception": "magic"})


def test_reset_options_config_and_configure():
    env = gym.make("PreCrash-Overlap-v0")
    _, info = env.reset(seed=0, options={"config": {"scenario": {"approach": "rear"}}})
    assert info["scenario"]["approach"] == "rear"
    with pytest.raises(ValueError, match="overlap_pct"):
        env.reset(options={"config": {"scenario": {"overlap_pct": -101}}})
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(options={"conf": {}})


def test_bad_actions():
    env = gym.make("PreCrash-Overlap-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(3)
    with pytest.raises(TypeError, match="action"):
        env.step(1.5)


@pytest.mark.parametrize("sensor", ["srr", "rdl"])
def test_policy_step_is_the_sensor_cycle(sensor):
    env = gym.make("PreCrash-Passing-v0", config={"sensor": sensor})
    env.reset(seed=0)
    _, _, _, _, info = env.step(0)
    cycle = {"srr": 0.050, "rdl": 512 * 60e-6}[sensor]
    assert info["time"] == pytest.approx(cycle)


@pytest.mark.parametrize("sensor", ["srr", "rdl"])
@pytest.mark.parametrize("case", [
    # head-on, stationary ego: the gap closes at the target speed
    {"approach": "front", "overlap_pct": 100.0, "target_speed_kmh": 37.0, "time_to_contact_s": 2.713},
    # rear-end with a moving ego: closes at the speed difference
    {"approach": "rear", "overlap_pct": -40.0, "target_speed_kmh": 45.0, "ego_speed_kmh": 20.0,
     "time_to_contact_s": 3.301},
])
def test_collision_time_matches_closed_form_to_1ms(sensor, case):
    case = case | {"target_length_m": 4.2, "target_width_m": 1.8}
    env = gym.make("PreCrash-Overlap-v0", config={"sensor": sensor, "scenario": case})
    _, info = env.reset(seed=0)
    e, t = info["ego"], info["target"]
    gap = abs(t["x"] - e["x"]) - 0.5 * (e["length"] + t["length"])
    closing = abs(t["speed"] * math.cos(t["heading"]) - e["speed"])
    done = False
    while not done:
        _, _, te, tr, info = env.step(0)
        done = te or tr
    assert info["collision"]
    assert info["collision_time"] == pytest.approx(gap / closing, abs=1e-3)
    assert info["collision_time"] == pytest.approx(case["time_to_contact_s"], abs=1e-6)


def test_crossing_at_right_angle_hits_at_the_closed_form_time():
    case = {"angle_deg": 90.0, "impact_position": 0.1, "side": "left", "target_speed_kmh": 25.0,
            "time_to_contact_s": 2.345}
    for sensor in ("srr", "rdl"):
        env = gym.make("PreCrash-Crossing-v0", config={"sensor": sensor, "scenario": case})
        _, info = env.reset(seed=1)
        gap = info["target"]["y"] - 0.5 * info["target"]["length"] - 0.5 * info["ego"]["width"]
        done = False
        while not done:
            _, _, te, tr, info = env.step(0)
            done = te or tr
        assert info["collision_time"] == pytest.approx(gap / (25.0 / 3.6), abs=1e-3)


def test_true_ttc_counts_down_under_constant_velocity():
    env = gym.make("PreCrash-Overlap-v0", config={"scenario": {"approach": "front", "time_to_contact_s": 3.0}})
    _, info = env.reset(seed=0)
    assert info["ttc"] == pytest.approx(3.0, abs=1e-9)
    _, _, _, _, info = env.step(0)
    assert info["ttc"] == pytest.approx(3.0 - 0.05, abs=1e-9)
    assert gym.make("PreCrash-Passing-v0").reset(seed=0)[1]["ttc"] == math.inf


def test_oracle_is_one_cycle_late_and_hides_the_occluded_target():
    env = gym.make("PreCrash-Overlap-v0", config={"scenario": {"approach": "front", "overlap_pct": 100.0}})
    obs, info = env.reset(seed=0)
    assert obs[0] == 0.0  # nothing reported before the first frame has been processed
    prev = info["target"]
    obs, _, _, _, info = env.step(0)
    assert obs[0] == 1.0
    # obs x is the target at the previous cycle, in the SRR frame (origin at the rear axle, 1.35 m behind the centre)
    assert obs[1] == pytest.approx(prev["x"] + 1.35, abs=1e-4)

    env = gym.make("PreCrash-Sudden-v0")
    _, info = env.reset(seed=3)
    scenario = env.unwrapped.scenario
    t_emerge = scenario.notes["emergence_time_s"]
    done = False
    while not done:
        obs, _, te, tr, info = env.step(0)
        done = te or tr
        target_ids = [e.track_id for e in env.unwrapped.estimates]
        if info["time"] <= t_emerge:
            assert 1 not in target_ids  # the target (id 1) is hidden; the occluder (id 2) may be seen
    assert info["collision"]


def test_firing_timing_enters_info_and_reward():
    case = {"approach": "front", "overlap_pct": 100.0, "target_speed_kmh": 36.0, "time_to_contact_s": 2.0}
    env = gym.make("PreCrash-Overlap-v0", config={"scenario": case})
    env.reset(seed=0)
    done, t, total = False, 0.0, 0.0
    while not done:
        action = 2 if t >= 1.85 - 1e-9 else (1 if t >= 1.0 - 1e-9 else 0)
        _, r, te, tr, info = env.step(action)
        total += r
        t = info["time"]
        done = te or tr
    assert info["irreversible_time"] == pytest.approx(1.85)
    assert info["reversible_on_time"] == pytest.approx(1.0)
    assert info["lead_time"] == pytest.approx(0.15, abs=1e-6)
    assert info["outcome"] == "protected"
    assert info["rewards"]["injury_reduction"] > 0 and total == pytest.approx(info["rewards"]["injury_reduction"])


def test_false_fire_is_costly():
    env = gym.make("PreCrash-Passing-v0")
    env.reset(seed=0)
    done, total = False, 0.0
    while not done:
        _, r, te, tr, info = env.step(2)
        total += r
        done = te or tr
    assert info["outcome"] == "false_fire"
    assert total == pytest.approx(-20.0 - 0.05)


def test_the_scenario_end_terminates_and_a_max_duration_cut_truncates():
    # a near miss that runs to its horizon: a real end of the task, terminated, scored
    env = gym.make("PreCrash-Passing-v0")
    env.reset(seed=0)
    done = False
    while not done:
        _, r, te, tr, info = env.step(0)
        done = te or tr
    assert (te, tr) == (True, False) and info["outcome"] == "correct_rejection"
    assert info["time"] == pytest.approx(env.unwrapped.scenario.horizon_s, abs=1e-9)
    # the same near miss cut at 1 s, after a fire: neither a false fire nor a rejection, nothing scored
    env = gym.make("PreCrash-Passing-v0", config={"max_duration_s": 1.0})
    env.reset(seed=0)
    done, total = False, 0.0
    while not done:
        _, r, te, tr, info = env.step(2)
        total += r
        done = te or tr
    assert (te, tr) == (False, True) and info["outcome"] == "undecided" and total == 0.0
    s = summarise(run_episodes("PreCrash-Passing-v0", TTCThresholdPolicy(), 3, 0, {"max_duration_s": 1.0},
                               progress=False))
    assert s.undecided == 3 and math.isnan(s.false_fire_rate)


def test_ttc_rule_with_oracle_meets_the_acceptance_figures():
    overlap = summarise(run_episodes("PreCrash-Overlap-v0", TTCThresholdPolicy(), 200, seed=1000, progress=False))
    assert overlap.collisions == 200
    assert overlap.in_window_rate >= 0.95
    passing = summarise(run_episodes("PreCrash-Passing-v0", TTCThresholdPolicy(), 200, seed=2000, progress=False))
    assert passing.collisions == 0  # passing never touches
    assert passing.false_fire_rate <= 0.01


def test_a_registered_perceiver_plugs_in_without_changing_the_env():
    from perception.types import ObjectEstimate
    from precrash_env.perceivers import register_perceiver

    class SceneEcho:
        """Reports every scene object at once (no latency, no occlusion): exercises the seam."""

        def __init__(self, ctx):
            self.ctx = ctx

        def reset(self):
            pass

        def update(self, pointcloud, t):
            return [ObjectEstimate(s.x, s.y, v[0], v[1], s.heading, s.length, s.width, s.speed, 0.5, s.object_id)
                    for s, v in self.ctx.scene()]

    register_perceiver("test-scene-echo", SceneEcho, needs_pointcloud=False)
    env = gym.make("PreCrash-Sudden-v0", config={"perception": "test-scene-echo", "perception_latency_cycles": 0})
    obs, info = env.reset(seed=0)
    assert len(env.unwrapped.estimates) == 2  # target and occluder, occluded or not
    assert env.observation_space.contains(obs) and obs[9] == pytest.approx(0.5)


@pytest.mark.parametrize("sensor", ["rdl", "srr"])
def test_pointcloud_observation_carries_the_radar_frame(sensor):
    from precrash_env.observation import POINT_FEATURES

    env = gym.make("PreCrash-Overlap-v0", config={"sensor": sensor, "observation": {"type": "pointcloud", "max_points": 128},
                                                  "scenario": {"approach": "front", "time_to_contact_s": 1.0}})
    obs, _ = env.reset(seed=0)
    assert obs.shape == (128 * len(POINT_FEATURES) + 4,)
    for _ in range(5):
        obs, *_ = env.step(0)
        assert env.observation_space.contains(obs)
    rows = obs[:-4].reshape(128, len(POINT_FEATURES))
    pc = env.unwrapped.pointcloud
    assert rows[:, 0].sum() == min(len(pc), 128)
    assert np.any(pc.object_id == 1)  # the target (object id 1) is detected
    assert np.all(np.diff(rows[rows[:, 0] > 0, 3]) >= 0)  # nearest first


def test_radar_runs_only_when_consumed_and_fidelity_is_validated():
    env = gym.make("PreCrash-Overlap-v0")
    env.reset(seed=0)
    env.step(0)
    assert env.unwrapped.radar is None and len(env.unwrapped.pointcloud) == 0
    with pytest.raises(ValueError, match="fidelity"):
        gym.make("PreCrash-Overlap-v0", config={"fidelity": "cartoon"})


def test_pointcloud_env_is_reproducible():
    def frames(seed):
        env = gym.make("PreCrash-Sudden-v0", config={"observation": {"type": "pointcloud"}, "sensor": "rdl"})
        out = [env.reset(seed=seed)[0]]
        for _ in range(15):
            out.append(env.step(0)[0])
        return np.stack(out)

    assert np.array_equal(frames(4), frames(4))
    assert not np.array_equal(frames(4), frames(5))


@pytest.mark.parametrize("bad", [{"scenario": {"target_speed_kmh": 500}}, {"scenario": {"approach": "above"}},
                                 {"reward": {"scale": -1}}, {"screen_width": -5}])
def test_a_refused_config_leaves_the_env_as_it_was(bad):
    env = gym.make("PreCrash-Overlap-v0")
    env.reset(seed=0)
    before = copy.deepcopy(env.unwrapped.config)
    with pytest.raises(ValueError):
        env.reset(options={"config": bad})
    with pytest.raises(ValueError):
        env.unwrapped.configure(bad)
    assert env.unwrapped.config == before
    obs, _ = env.reset(seed=1)  # still usable
    assert env.observation_space.contains(obs)


@pytest.mark.parametrize("config, key", [
    ({"max_duration_s": True}, "max_duration_s"),
    ({"reward": {"scale": True}}, "scale"),
    ({"restraints": {"reversible_takeup_s": False}}, "reversible_takeup_s"),
    ({"observation": {"ttc_max_s": True}}, "ttc_max_s"),
    ({"scenario": {"target_speed_kmh": True}}, "target_speed_kmh"),
    ({"scenario": {"target_speed_kmh": [True, 30]}}, "target_speed_kmh"),
    ({"screen_width": -5}, "screen_width"),
    ({"screen_height": 2.5}, "screen_height"),
    ({"scaling": 0}, "scaling"),
    ({"centering_position": [0.5]}, "centering_position"),
    ({"show_fov": "yes"}, "show_fov"),
])
def test_bools_and_bad_render_settings_are_refused(config, key):
    with pytest.raises(ValueError, match=key):
        gym.make("PreCrash-Overlap-v0", config=config)


def test_mixed_weights_refuse_bools():
    with pytest.raises(ValueError, match="weights"):
        gym.make("PreCrash-Mixed-v0", config={"scenario": {"weights": {"overlap": True}}})


def test_seeds_numpy_integers_yes_bools_no():
    env = gym.make("PreCrash-Overlap-v0")
    a = env.reset(seed=np.int64(5))[0]
    assert np.array_equal(a, env.reset(seed=5)[0])
    with pytest.raises(TypeError, match="seed"):
        env.reset(seed=True)
    with pytest.raises(TypeError, match="seed"):
        env.reset(seed=1.5)
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=-1)


def test_step_before_reset_raises_on_the_unwrapped_env():
    env = gym.make("PreCrash-Overlap-v0").unwrapped
    with pytest.raises(RuntimeError, match="reset"):
        env.step(0)
    env.reset(seed=0)
    env.step(0)
