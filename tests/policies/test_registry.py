"""The policy registry: every shipped name loads and acts, files load by path, unknown names are refused."""

import json

import gymnasium as gym
import numpy as np
import pytest

import precrash_env  # noqa: F401
from policies import load_policy, policy_names
from policies.registry import ALIASES, SHIPPED_DIR
from policies.rules import IdlePolicy, TTCThresholdPolicy
from policies.stopping import StoppingPolicy

SHIPPED = ("idle", "ttc", "hindsight", "ttc-tuned-mixed-oracle", "ttc-tuned-mixed-imm-eot", "rl-mixed-oracle",
           "rl-mixed-imm-eot", "ppo-mixed-oracle", "ppo-mixed-imm-eot")


def test_the_shipped_names():
    assert set(SHIPPED) <= set(policy_names())


@pytest.mark.parametrize("name", [n for n in SHIPPED if n != "hindsight"])
def test_every_name_loads_and_acts_on_an_observation(name):
    policy = load_policy(name)
    obs, _ = gym.make("PreCrash-Mixed-v0").reset(seed=0)
    action, _ = policy.predict(obs, episode_start=np.array([True]))
    assert int(action) in (0, 1, 2)
    batch, _ = policy.predict(np.stack([obs, obs]), episode_start=np.array([True, True]))
    assert np.asarray(batch).shape == (2,)


@pytest.mark.parametrize("name", ["ttc-tuned-mixed-oracle", "ttc-tuned-mixed-imm-eot"])
def test_shipped_rules_carry_their_provenance(name):
    payload = json.loads((SHIPPED_DIR / f"{name}.json").read_text())
    assert payload["tuned_on"]["env"] == "PreCrash-Mixed-v0" and payload["tuned_on"]["sensor"] == "srr"
    assert payload["tuned_on"]["perception"] == name.removeprefix("ttc-tuned-mixed-")
    lo, hi = payload["tuned_on"]["train_seeds"]
    assert hi <= 1_000_000  # training seeds only
    assert payload["command"].startswith("precrash tune-rule")
    assert isinstance(load_policy(name), TTCThresholdPolicy)


@pytest.mark.parametrize("name", ["ppo-mixed-oracle", "ppo-mixed-imm-eot"])
def test_shipped_runs_carry_their_provenance(name):
    run = SHIPPED_DIR / name
    meta = json.loads((run / "metadata.json").read_text())
    assert meta["spec"]["env_id"] == "PreCrash-Mixed-v0" and meta["spec"]["sensor"] == "srr"
    assert meta["spec"]["perception"] == name.removeprefix("ppo-mixed-")
    assert meta["command"].startswith("precrash train-policy") and meta["validation"]
    assert sum(p.stat().st_size for p in run.iterdir()) < 2_000_000  # small files in the package


@pytest.mark.parametrize("name", ["rl-mixed-oracle", "rl-mixed-imm-eot"])
def test_shipped_stopping_policies_carry_their_provenance(name):
    path = SHIPPED_DIR / f"{name}.json"
    meta = json.loads(path.read_text())
    assert meta["trained_on"]["env"] == "PreCrash-Mixed-v0" and meta["trained_on"]["sensor"] == "srr"
    assert meta["trained_on"]["perception"] == name.removeprefix("rl-mixed-")
    assert meta["command"].startswith("precrash train-stopping") and meta["history"]
    (lo, hi), (vlo, vhi) = meta["trained_on"]["train_seeds"], meta["trained_on"]["val_seeds"]
    assert hi <= vlo or vhi <= lo  # apart
    assert max(hi, vhi) <= 2_000_000  # never the held-out seeds
    assert path.stat().st_size < 2_000_000  # a small file in the package
    assert isinstance(load_policy(name), StoppingPolicy)


def test_aliases_and_paths(tmp_path):
    assert isinstance(load_policy("never"), IdlePolicy)
    assert set(ALIASES.values()) <= set(policy_names())
    rule = tmp_path / "r.json"
    rule.write_text(json.dumps(TTCThresholdPolicy(0.8, 0.2, 3).to_json()))
    assert load_policy(rule).params == {"reversible_ttc_s": 0.8, "irreversible_ttc_s": 0.2, "confirm_frames": 3,
                                        "min_closing_speed_mps": 0.0}


def test_unknown_names_and_bad_files_are_refused(tmp_path):
    with pytest.raises(ValueError, match="unknown policy 'nope'.*'rl-mixed-oracle'"):
        load_policy("nope")
    with pytest.raises(TypeError, match="name or a path"):
        load_policy(3)
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "precrash-rule", "format_version": 1, "rule": "ttc-threshold", "params": {"x": 1}}')
    with pytest.raises(ValueError, match="'params' must be a dict with keys from"):
        load_policy(bad)
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="not JSON"):
        load_policy(bad)
