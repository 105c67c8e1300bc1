"""The perception latency: every perceiver's estimates reach the policy the same number of cycles late."""

import dataclasses

import gymnasium as gym
import pytest

import precrash_env  # noqa: F401


def _run(env_id, config, seed):
    """(raw estimates, delayed estimates, truth of the visible objects) per observation of an idle episode."""
    env = gym.make(env_id, config=config)
    env.reset(seed=seed)
    base = env.unwrapped
    raw, seen, truth = [], [], []

    def keep():
        raw.append([dataclasses.astuple(e) for e in base.raw_estimates])
        seen.append([dataclasses.astuple(e) for e in base.estimates])
        truth.append([(s.x, s.y) for s, _ in base._visible_truth()])

    keep()
    done = False
    while not done:
        _, _, te, tr, _ = env.step(0)
        keep()
        done = te or tr
    env.close()
    return raw, seen, truth


@pytest.mark.parametrize("latency", [0, 1, 3])
@pytest.mark.parametrize("perception", ["oracle", "standard"])
def test_estimates_are_the_frame_latency_cycles_ago(perception, latency):
    raw, seen, _ = _run("PreCrash-Crossing-v0", {"perception": perception, "perception_latency_cycles": latency}, 3)
    assert any(raw)  # the episode has estimates to delay
    for k, est in enumerate(seen):
        assert est == (raw[k - latency] if k >= latency else [])


def test_the_oracle_reports_the_truth_of_its_frame():
    raw, seen, truth = _run("PreCrash-Crossing-v0", {"perception": "oracle", "perception_latency_cycles": 1}, 3)
    for k in range(len(raw)):
        assert [(e[0], e[1]) for e in raw[k]] == truth[k]
        assert [(e[0], e[1]) for e in seen[k]] == (truth[k - 1] if k else [])


def test_latency_does_not_change_the_world():
    a = _run("PreCrash-Overlap-v0", {"perception": "oracle", "perception_latency_cycles": 0}, 1)
    b = _run("PreCrash-Overlap-v0", {"perception": "oracle", "perception_latency_cycles": 4}, 1)
    assert a[0] == b[0] and a[2] == b[2]


@pytest.mark.parametrize("bad", [-1, 21, 1.0, True, "1", None])
def test_bad_latency_is_refused(bad):
    with pytest.raises(ValueError, match="perception_latency_cycles"):
        gym.make("PreCrash-Overlap-v0", config={"perception_latency_cycles": bad})


def _final_info(env_id, config, seed, action=0):
    env = gym.make(env_id, config=config)
    env.reset(seed=seed)
    done = False
    while not done:
        _, _, te, tr, info = env.step(action(env.unwrapped) if callable(action) else action)
        done = te or tr
    env.close()
    return info


@pytest.mark.parametrize("latency", [0, 1, 3])
def test_the_oracle_reports_its_subject_latency_cycles_after_it_became_visible(latency):
    cycle = 0.05  # srr
    for env_id, seed in (("PreCrash-Sudden-v0", 0), ("PreCrash-Overlap-v0", 2), ("PreCrash-Passing-v0", 1)):
        info = _final_info(env_id, {"perception": "oracle", "perception_latency_cycles": latency}, seed)
        assert info["perception_latency_s"] == pytest.approx(latency * cycle)
        assert info["first_reported_time"] == pytest.approx(info["first_visible_time"] + latency * cycle, abs=1e-9)


def test_sudden_subject_appears_late_and_the_trigger_counts_from_then():
    fire_at = 0.6  # s: fire at the first step at or after it

    def act(base):
        return 2 if base.time >= fire_at else 0

    info = _final_info("PreCrash-Sudden-v0", {"perception": "oracle"}, 0, act)
    assert info["collision"] and info["subject_id"] == 1  # the emerging car is hit
    assert info["first_visible_time"] > 0.0  # hidden behind the van at first
    assert info["time_to_trigger"] == pytest.approx(info["irreversible_time"] - info["first_visible_time"])
    idle = _final_info("PreCrash-Sudden-v0", {"perception": "oracle"}, 0)
    assert idle["time_to_trigger"] is None and idle["first_visible_time"] == info["first_visible_time"]


def test_a_tracker_reports_after_its_confirmation_frames():
    info = _final_info("PreCrash-Sudden-v0", {"perception": "imm-eot"}, 0)
    oracle = _final_info("PreCrash-Sudden-v0", {"perception": "oracle"}, 0)
    assert info["first_visible_time"] == oracle["first_visible_time"]
    assert info["first_reported_time"] >= oracle["first_reported_time"] + 2 * 0.05 - 1e-9
