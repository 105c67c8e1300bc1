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
