"""Actuator state machine, readiness curves, risk curve, outcome classification."""

import math

import pytest

from precrash_env.restraints import FIRE, IDLE, REVERSIBLE, RestraintConfig, Restraints
from precrash_env.reward import RewardConfig, classify, injury_risk, risk_reduction


def test_action_semantics():
    r = Restraints(RestraintConfig())
    r.apply(REVERSIBLE, 1.0)
    assert r.reversible_on and not r.fired
    r.apply(IDLE, 1.5)  # idle releases the reversible stage
    assert not r.reversible_on and r.reversible_activations == 1
    r.apply(FIRE, 2.0)  # fire implies the reversible stage and latches
    assert r.fired and r.reversible_on and r.irreversible_time == 2.0
    r.apply(IDLE, 2.1)
    assert r.fired and r.reversible_on and r.irreversible_time == 2.0
    assert r.first_reversible_time == 1.0 and r.reversible_activations == 2
    with pytest.raises(ValueError, match="action"):
        r.apply(5, 3.0)


def test_readiness_curves():
    cfg = RestraintConfig(reversible_takeup_s=0.2, irreversible_window_s=(0.03, 0.25), irreversible_decay_s=0.1)
    r = Restraints(cfg)
    assert r.reversible_readiness(1.0) == 0.0
    r.apply(REVERSIBLE, 1.0)
    assert r.reversible_readiness(1.1) == pytest.approx(0.5)
    assert r.reversible_readiness(1.5) == 1.0
    r.apply(FIRE, 2.0)
    assert r.irreversible_readiness(2.015) == pytest.approx(0.5)  # half inflated at half min_lead
    assert r.irreversible_readiness(2.1) == 1.0
    assert r.irreversible_readiness(2.25) == 1.0
    assert r.irreversible_readiness(2.35) == pytest.approx(math.exp(-1.0))


def test_risk_curve_documented_points():
    cfg = RewardConfig()
    assert injury_risk(50 / 3.6, cfg) == pytest.approx(0.5)
    assert injury_risk(30 / 3.6, cfg) == pytest.approx(1 / (1 + math.exp(2.0)))
    assert injury_risk(10 / 3.6, cfg) == pytest.approx(1 / (1 + math.exp(4.0)))
    assert injury_risk(5.0, cfg) < injury_risk(10.0, cfg)


def test_reduction_combines_independent_restraints():
    cfg = RewardConfig(reversible_effectiveness=0.2, irreversible_effectiveness=0.5)
    assert risk_reduction(0, 0, cfg) == 0.0
    assert risk_reduction(1, 1, cfg) == pytest.approx(1 - 0.8 * 0.5)
    assert risk_reduction(0.5, 0, cfg) == pytest.approx(0.1)


@pytest.mark.parametrize("collision, lead, fired, want", [
    (True, 0.1, True, "protected"), (True, 0.01, True, "late"), (True, 0.4, True, "early"),
    (True, None, False, "unprotected"), (False, None, True, "false_fire"), (False, None, False, "correct_rejection"),
])
def test_outcomes(collision, lead, fired, want):
    assert classify(collision, lead, fired, (0.03, 0.25)) == want


@pytest.mark.parametrize("kwargs, key", [
    ({"reversible_takeup_s": 0.0}, "reversible_takeup_s"),
    ({"irreversible_window_s": (0.1,)}, "irreversible_window_s"),
    ({"irreversible_decay_s": -1.0}, "irreversible_decay_s"),
])
def test_bad_restraint_config(kwargs, key):
    with pytest.raises(ValueError, match=key):
        RestraintConfig(**kwargs)


def test_bad_reward_config():
    with pytest.raises(ValueError, match="irreversible_effectiveness"):
        RewardConfig(irreversible_effectiveness=1.5)
    with pytest.raises(ValueError, match="false_irreversible_cost"):
        RewardConfig(false_irreversible_cost=-1.0)
