"""Operating curves: the sweeps are monotone where the logic says so, and each point is that policy's rollout."""

import numpy as np
import pytest

from policies.curves import margin_curve, rule_curve, trained_curve
from policies.offline import rollout
from policies.rules import TTCThresholdPolicy
from policies.stopping import fit_stopping, stopping_data
from precrash_env.bank import build_bank

ENV = "PreCrash-Mixed-v0"
RULE = {"reversible_ttc_s": 1.0, "irreversible_ttc_s": 0.25, "confirm_frames": 2}


@pytest.fixture(scope="module")
def bank(tmp_path_factory):
    path = tmp_path_factory.mktemp("curves") / "b.h5"
    build_bank(ENV, {"perception": "oracle"}, 0, 60, path, workers=1, progress=False)
    return str(path)


def test_a_higher_threshold_never_fires_less(bank):
    cfg = {"perception": "oracle", "bank": bank}
    pts = rule_curve(ENV, cfg, [0.0, 0.1, 0.25, 0.5, 2.0], bootstrap=200)
    assert pts[0].false_fires == 0 and pts[0].in_window_rate[0] == 0.0  # threshold 0: never fires
    ff = [p.false_fires for p in pts]
    assert ff == sorted(ff) and ff[-1] > 0
    recs = rollout(TTCThresholdPolicy(irreversible_ttc_s=0.25), ENV, cfg)
    assert pts[2].mean_reward[0] == pytest.approx(np.mean([r.reward for r in recs]), abs=1e-12)
    assert pts[2].in_window_rate[1] <= pts[2].in_window_rate[0] <= pts[2].in_window_rate[2]


def test_a_higher_margin_never_fires_more(bank):
    cfg = {"perception": "oracle", "bank": bank}
    data = stopping_data(ENV, cfg, RULE)
    policy = fit_stopping(data, data, RULE, iterations=1, trees={"n_estimators": 20, "min_samples_leaf": 5}).policy
    pts = margin_curve(ENV, cfg, policy, [0.0, 1.0, 4.0, 1e6], "fit", bootstrap=200)
    ff = [p.false_fires for p in pts]
    assert ff == sorted(ff, reverse=True) and pts[-1].false_fires == 0 and pts[-1].in_window_rate[0] == 0.0
    assert policy.fire_margin == 0.0  # the sweep leaves the caller's policy alone
    with pytest.raises(TypeError, match="StoppingPolicy"):
        margin_curve(ENV, cfg, TTCThresholdPolicy(), [0.0])
    with pytest.raises(ValueError, match="thresholds must be"):
        rule_curve(ENV, cfg, [-1.0])


def test_policies_trained_at_several_costs_are_points_of_their_rollouts(bank):
    cfg = {"perception": "oracle", "bank": bank}
    fitted = {}
    for cost in (80.0, 2.0):  # given out of order: the curve sorts by value
        c = {**cfg, "reward": {"false_irreversible_cost": cost}}
        data = stopping_data(ENV, c, RULE)
        fitted[cost] = fit_stopping(data, data, RULE, iterations=1,
                                    trees={"n_estimators": 20, "min_samples_leaf": 5}).policy
    pts = trained_curve(ENV, cfg, fitted, bootstrap=200)
    assert [p.value for p in pts] == [2.0, 80.0] and pts[0].parameter == "false_irreversible_cost"
    for p in pts:
        recs = rollout(fitted[p.value], ENV, cfg)  # scored under the env's own (default) reward
        assert p.mean_reward[0] == pytest.approx(np.mean([r.reward for r in recs]), abs=1e-12)
        assert p.false_fires == sum(r.outcome == "false_fire" for r in recs)
    with pytest.raises(ValueError, match="policies must be a non-empty dict"):
        trained_curve(ENV, cfg, {})
