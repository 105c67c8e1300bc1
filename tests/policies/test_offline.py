"""Offline rollout on a perception bank equals the env, episode for episode, for any policy."""

import dataclasses
import zlib

import numpy as np
import pytest

from policies.evaluate import run_episodes, summarise
from policies.offline import rollout
from policies.rules import HindsightPolicy, IdlePolicy, TTCThresholdPolicy
from precrash_env.bank import build_bank

ENV = "PreCrash-Mixed-v0"


class ObsHashPolicy:
    """A fixed pseudo-random function of the observation: every action, in every kind of state."""

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        rows = np.atleast_2d(obs)
        h = np.array([zlib.crc32(r.tobytes()) for r in rows])
        a = np.where(h % 61 == 0, 2, np.where(h % 4 == 0, 1, 0))
        return (a[0] if np.ndim(obs) == 1 else a), state


class CountingPolicy:
    """Stateful through SB3's `state` (steps since the episode start): fires at step 30."""

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        rows = np.atleast_2d(obs)
        k = np.zeros(len(rows), np.int64) if state is None else state.copy()
        if episode_start is not None:
            k[np.asarray(episode_start).reshape(-1)] = 0
        a = np.where(k >= 30, 2, np.where(k >= 20, 1, 0))
        return (a[0] if np.ndim(obs) == 1 else a), k + 1


@pytest.fixture(scope="module")
def bank(tmp_path_factory):
    path = tmp_path_factory.mktemp("offline") / "oracle.h5"
    build_bank(ENV, {"perception": "oracle"}, 40, 40, path, workers=1, progress=False)
    return str(path)


WORLD_ONLY = {"scenario", "subject_id", "first_visible_time", "first_reported_time", "time_to_trigger"}


def _strip(records):
    """The record fields an offline rollout knows (the visibility facts need the world)."""
    return [{k: v for k, v in dataclasses.asdict(r).items() if k not in WORLD_ONLY} for r in records]


@pytest.mark.parametrize("make", [TTCThresholdPolicy, IdlePolicy, HindsightPolicy, ObsHashPolicy, CountingPolicy,
                                  lambda: TTCThresholdPolicy(0.6, 0.4, 1)])
def test_rollout_equals_the_env(bank, make):
    live = run_episodes(ENV, make(), 40, 40, {"perception": "oracle"}, progress=False)
    offline = rollout(make(), ENV, {"perception": "oracle", "bank": bank})
    assert _strip(live) == _strip(offline)
    assert [r.scenario for r in live] == [r.scenario for r in offline]


def test_rollout_with_other_reward_and_restraints(bank):
    extra = {"reward": {"false_irreversible_cost": 3.0, "reversible_effectiveness": 0.3},
             "restraints": {"irreversible_window_s": [0.05, 0.3]}}
    live = run_episodes(ENV, ObsHashPolicy(), 40, 40, {"perception": "oracle", **extra}, progress=False)
    offline = rollout(ObsHashPolicy(), ENV, {"perception": "oracle", "bank": bank, **extra})
    assert _strip(live) == _strip(offline)


def test_rollout_in_small_batches_equals_one_batch(bank):
    cfg = {"perception": "oracle", "bank": bank}
    assert _strip(rollout(TTCThresholdPolicy(), ENV, cfg, batch_size=7)) == _strip(rollout(TTCThresholdPolicy(), ENV, cfg))


def test_hindsight_is_the_upper_bound(bank):
    cfg = {"perception": "oracle", "bank": bank}
    hind = summarise(rollout(HindsightPolicy(), ENV, cfg))
    assert hind.false_fires == 0 and hind.collisions > 0
    assert hind.in_window == hind.collisions  # the contact is known: every collision is fired in the window
    for other in (TTCThresholdPolicy(), IdlePolicy(), ObsHashPolicy()):
        assert summarise(rollout(other, ENV, cfg)).mean_reward <= hind.mean_reward


def test_rollout_needs_a_bank_and_a_predict():
    with pytest.raises(ValueError, match="config\\['bank'\\]"):
        rollout(IdlePolicy(), ENV, {"perception": "oracle"})
    with pytest.raises(TypeError, match="predict"):
        rollout(object(), ENV, {"perception": "oracle", "bank": "x.h5"})


@pytest.mark.parametrize("latency", [0, 3])
def test_rollout_equals_the_env_at_any_latency(bank, latency):
    cfg = {"perception": "oracle", "perception_latency_cycles": latency}
    live = run_episodes(ENV, ObsHashPolicy(), 40, 40, cfg, progress=False)
    offline = rollout(ObsHashPolicy(), ENV, {**cfg, "bank": bank})
    assert _strip(live) == _strip(offline)
