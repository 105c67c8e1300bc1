"""The trackers as env perceivers: `config["perception"] = "standard" | "imm-eot"`."""

import math

import gymnasium as gym
import pytest

import precrash_env  # noqa: F401
from precrash_env.perceivers import perceiver_names, perceiver_spec


def run_episode(env_id, config, seed=0):
    env = gym.make(env_id, config=config)
    obs, info = env.reset(seed=seed)
    assert env.observation_space.contains(obs)
    done, steps = False, 0
    while not done:
        obs, reward, terminated, truncated, info = env.step(0)
        assert env.observation_space.contains(obs)
        assert math.isfinite(reward)
        done = terminated or truncated
        steps += 1
    env.close()
    return steps, info


def test_trackers_are_registered_and_need_the_radar():
    for name in ("standard", "imm-eot"):
        assert name in perceiver_names()
        assert perceiver_spec(name).needs_pointcloud


@pytest.mark.parametrize("perception", ["imm-eot", "standard"])
def test_overlap_episode_with_a_tracker_srr(perception):
    steps, info = run_episode("PreCrash-Overlap-v0", {"perception": perception, "sensor": "srr"})
    assert steps > 10 and info["outcome"] != "pending"


def test_overlap_episode_with_imm_eot_rdl():
    # a short horizon: dense frames (~200-700 detections) cost ~10 ms each in the tracker
    steps, _ = run_episode("PreCrash-Overlap-v0", {"perception": "imm-eot", "sensor": "rdl",
                                                      "fidelity": "detection", "max_duration_s": 0.5})
    assert steps >= 5


def settling_frames(perception, seed):
    """Frames from the first frame with the target visible to the first estimate within 2.5 m of it."""
    env = gym.make("PreCrash-Sudden-v0", config={"perception": perception, "sensor": "srr"})
    env.reset(seed=seed)
    base = env.unwrapped
    first_visible = None
    k, done = 0, False
    while not done:
        _, _, terminated, truncated, _ = env.step(0)
        done = terminated or truncated
        k += 1
        truth = [s for s, _ in base._visible_truth() if s.object_id == 1]
        if truth and first_visible is None:
            first_visible = k
        if truth and any(math.hypot(e.x - truth[0].x, e.y - truth[0].y) <= 2.5 for e in base.raw_estimates):
            env.close()
            return k - first_visible
    env.close()
    return None


def test_sudden_target_settling_time():
    """A car emerging < 10 m away: the oracle reports it in its first frame; a tracker needs its
    confirmation hits (3) first, so at least 2 frames more."""
    oracle = settling_frames("oracle", 0)
    for name in ("standard", "imm-eot"):
        s = settling_frames(name, 0)
        assert s is not None and s >= 2 and s > oracle


def sudden_speed_errors(perception, seed, ego_motion=True):
    """RMS of reported speed minus speed over ground (m/s) per object id, over the frames from 5
    frames after it became visible, nearest estimate within 2.5 m; the ego drives at 15-40 km/h."""
    env = gym.make("PreCrash-Sudden-v0", config={"perception": perception, "sensor": "srr"})
    env.reset(seed=seed)
    base = env.unwrapped
    assert base.world.ego.speed > 3.0
    if not ego_motion:
        base.perceiver.ego_motion = None
    errs, seen, k, done = {}, {}, 0, False
    while not done:
        _, _, terminated, truncated, _ = env.step(0)
        done = terminated or truncated
        k += 1
        for s, _ in base._visible_truth():
            seen.setdefault(s.object_id, k)
            near = [e for e in base.raw_estimates if math.hypot(e.x - s.x, e.y - s.y) <= 2.5]
            if near and k - seen[s.object_id] >= 5:
                e = min(near, key=lambda e: math.hypot(e.x - s.x, e.y - s.y))
                errs.setdefault(s.object_id, []).append(e.speed - s.speed)
    env.close()
    return {i: math.sqrt(sum(v * v for v in e) / len(e)) for i, e in errs.items()}


def test_sudden_moving_ego_speed_over_ground():
    """Ego motion from the vehicle bus (PerceptionContext.ego_motion): the pulling-out target (id 1,
    accelerating 2.5-4 m/s^2 from standstill while turning, so a CV/CA filter lags) within 2.5 m/s
    RMS once settled (measured 1.4-2.2 m/s; the Doppler gate keeps it off the van's track), the parked 5-7 m van (id 2, at rest, passed at 1 m: its
    visible part slides along it) within 2.5 m/s (IMM-EOT; measured 1.3-2.1); the standard tracker's median
    run within 2.5 m/s on the target; without the input
    the van moves at the ego speed (6-10 m/s)."""
    for seed in (0, 1, 2):
        e = sudden_speed_errors("imm-eot", seed)
        assert e[1] <= 2.5 and e[2] <= 2.5, (seed, e)
    # the standard tracker loses the target now and then (seeds 0-7: 1.3-2.2 m/s, twice 3.5-4.5 m/s): its median
    assert sorted(sudden_speed_errors("standard", seed)[1] for seed in (0, 1, 2))[1] <= 2.5
    assert sudden_speed_errors("imm-eot", 0, ego_motion=False)[2] >= 5.0
