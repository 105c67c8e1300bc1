"""Fitted policy iteration for the fire (policies.stopping): the realised values, the exported trees, the
fit on a known stopping problem, and on banks: its own value equals the env's, files, CLI."""

import json

import numpy as np
import pytest

from policies import load_policy
from policies.evaluate import run_episodes, summarise
from policies.offline import rollout
from policies.stopping import (FEATURE_NAMES, BoostedTrees, StoppingData, StoppingFileError, StoppingPolicy,
                               fit_stopping, stopping_data)
from precrash_cli.main import main
from precrash_env.bank import build_bank

ENV = "PreCrash-Mixed-v0"
F = len(FEATURE_NAMES)
SMALL = {"n_estimators": 30, "min_samples_leaf": 5}
RULE = {"reversible_ttc_s": 1.0, "irreversible_ttc_s": 0.25, "confirm_frames": 2}


def _data(fire_reward, episode, never, x=None):
    fire_reward = np.asarray(fire_reward, float)
    x = np.zeros((len(fire_reward), F), np.float32) if x is None else x
    return StoppingData(x, fire_reward, np.asarray(episode), np.asarray(never, float), list(range(len(never))))


def test_realised_wait_is_the_first_later_fire_or_never():
    d = _data([1.0, 2.0, 3.0, 4.0, 5.0], [0, 0, 0, 1, 1], [-1.0, -2.0])
    fire = np.array([False, True, False, False, True])
    # episode 0: after step 0 the policy fires at step 1 (2.0); after steps 1 and 2 nothing fires later
    assert d.realised_wait(fire).tolist() == [2.0, -1.0, -1.0, 5.0, -2.0]
    assert d.mean_reward(fire) == pytest.approx((2.0 + 5.0) / 2)
    assert d.mean_reward(np.zeros(5, bool)) == pytest.approx(-1.5)
    assert d.mean_reward(np.ones(5, bool)) == pytest.approx((1.0 + 4.0) / 2)


def test_boosted_trees_predict_as_scikit_learn_and_survive_json():
    from sklearn.ensemble import GradientBoostingRegressor

    rng = np.random.default_rng(0)
    x = rng.normal(size=(400, 5)).astype(np.float32)
    y = np.sin(3 * x[:, 0]) + x[:, 1] * x[:, 2] + 0.1 * rng.normal(size=400)
    reg = GradientBoostingRegressor(n_estimators=25, max_depth=3, subsample=0.8, random_state=1).fit(x, y)
    model = BoostedTrees.from_sklearn(reg)
    probe = rng.normal(size=(300, 5)).astype(np.float32)
    np.testing.assert_allclose(model.predict(probe), reg.predict(probe), rtol=0, atol=1e-12)
    again = BoostedTrees.from_json(json.loads(json.dumps(model.to_json())), "t")
    assert np.array_equal(again.predict(probe), model.predict(probe))
    bad = model.to_json()
    bad["trees"][3]["left"][0] = 10_000
    with pytest.raises(StoppingFileError, match="tree 3: node indices"):
        BoostedTrees.from_json(bad, "t")


def test_fit_finds_the_optimal_stop_of_a_known_problem():
    """Episodes of 6 armed steps; in a crash the in-window step is marked by feature 0 and pays 10, an early
    fire pays 1, waiting past it pays 0; without a crash every fire costs 20. Feature 1 tells crash from
    none only from step 3 on. Optimum: fire at the marked step of crashes: mean 10 * crash share."""
    rng = np.random.default_rng(3)
    n, steps = 600, 6
    crash = rng.random(n) < 0.4
    window = rng.integers(3, steps, n)
    x, reward, owner = [], [], []
    for e in range(n):
        for k in range(steps):
            row = rng.normal(size=F) * 0.1
            row[0] = float(crash[e] and k == window[e])
            row[1] = float(crash[e]) if k >= 3 else 0.5
            row[2] = k
            x.append(row)
            reward.append((10.0 if k == window[e] else 1.0 if k < window[e] else 0.0) if crash[e] else -20.0)
            owner.append(e)
    x = np.asarray(x, np.float32)
    half = np.asarray(owner) < n // 2
    train = _data(np.asarray(reward)[half], np.asarray(owner)[half], np.zeros(n // 2), x[half])
    val = _data(np.asarray(reward)[~half], np.asarray(owner)[~half] - n // 2, np.zeros(n // 2), x[~half])
    fit = fit_stopping(train, val, RULE, iterations=3, trees={"n_estimators": 60, "min_samples_leaf": 5})
    optimum = 10.0 * crash[n // 2:].mean()
    assert fit.history[fit.best_iteration - 1]["val_mean_reward"] == pytest.approx(optimum, abs=1e-9)
    assert fit.history[0]["val_mean_reward"] < optimum  # the first iteration, against "never", fires early


@pytest.fixture(scope="module")
def banks(tmp_path_factory):
    d = tmp_path_factory.mktemp("stopping")
    train, val = d / "train.h5", d / "val.h5"
    build_bank(ENV, {"perception": "oracle"}, 0, 80, train, workers=1, progress=False)
    build_bank(ENV, {"perception": "oracle"}, 1_000_000, 30, val, workers=1, progress=False)
    return str(train), str(val)


@pytest.fixture(scope="module")
def fitted(banks):
    cfg = lambda b: {"perception": "oracle", "bank": b}  # noqa: E731
    train, val = (stopping_data(ENV, cfg(b), RULE) for b in banks)
    return train, val, fit_stopping(train, val, RULE, iterations=2, trees=SMALL)


def test_the_fit_scores_as_the_env(banks, fitted):
    train, val, fit = fitted
    assert train.x.shape[1] == F and len(train.x) > 40 and train.never_reward.shape == (80,)
    claimed = fit.history[fit.best_iteration - 1]["val_mean_reward"]
    offline = rollout(fit.policy, ENV, {"perception": "oracle", "bank": banks[1]})
    assert np.mean([r.reward for r in offline]) == pytest.approx(claimed, abs=1e-12)
    live = run_episodes(ENV, fit.policy, 30, 1_000_000, {"perception": "oracle"}, progress=False)
    assert summarise(live).mean_reward == pytest.approx(claimed, abs=1e-12)
    assert [r.irreversible_time for r in live] == [r.irreversible_time for r in offline]


def test_fit_is_deterministic_and_the_file_round_trips(fitted, tmp_path):
    train, val, fit = fitted
    again = fit_stopping(train, val, RULE, iterations=2, trees=SMALL)
    assert json.dumps(again.policy.to_json()) == json.dumps(fit.policy.to_json())
    path = fit.policy.save(tmp_path / "p.json")
    loaded = load_policy(str(path))
    assert isinstance(loaded, StoppingPolicy) and loaded.to_json() == fit.policy.to_json()
    assert loaded.reversible["irreversible_ttc_s"] == 0.0


def test_predict_without_state_is_a_new_episode(fitted):
    policy = fitted[2].policy
    obs = np.zeros(4 * 11 + 4, np.float32)
    obs[:11] = (1, 3.0, 0.0, -20.0, 0, 1, 0, 4.5, 1.8, 1.0, 0.1)  # a car 0.1 s away, closing at 20 m/s
    action, state = policy.predict(obs)
    assert np.ndim(action) == 0 and int(action) in (0, 1, 2)
    assert state[0].shape == (1, 3, obs.size) and state[1].tolist() == [1]
    obs[-1] = 1.0  # fired: stays fired
    assert int(policy.predict(obs, state)[0]) == 2


def test_bad_files_are_refused(fitted, tmp_path):
    payload = fitted[2].policy.to_json()
    for edit, match in ((lambda p: p.update(format="other"), "not a precrash-stopping-policy"),
                        (lambda p: p.update(format_version=9), "format_version 9"),
                        (lambda p: p.update(features=["x"]), "features differ"),
                        (lambda p: p.update(arm_ttc_s=-1), "arm_ttc_s must be")):
        bad = json.loads(json.dumps(payload))
        edit(bad)
        (tmp_path / "bad.json").write_text(json.dumps(bad))
        with pytest.raises(StoppingFileError, match=match):
            StoppingPolicy.load(tmp_path / "bad.json")
    (tmp_path / "cut.json").write_text(json.dumps(payload)[:500])
    with pytest.raises(StoppingFileError, match="cannot read"):
        StoppingPolicy.load(tmp_path / "cut.json")


def test_cli_trains_a_policy_that_evaluates(banks, tmp_path, capsys):
    out = tmp_path / "stop.json"
    rc = main(["train-stopping", "--env", ENV, "--bank", banks[0], "--val-bank", banks[1], "--iterations", "2",
               "--trees", json.dumps(SMALL), "--out", str(out), "--no-progress"])
    assert rc == 0 and "kept iteration" in capsys.readouterr().out
    meta = json.loads(out.read_text())
    assert meta["trained_on"]["perception"] == "oracle" and meta["armed_steps"]["train"] > 40
    assert meta["command"].startswith("precrash train-stopping")
    assert main(["evaluate", "--env", ENV, "--policy", str(out), "--episodes", "3", "--no-progress"]) == 0


def test_cli_refuses_shared_and_held_out_seeds(banks, tmp_path):
    with pytest.raises(SystemExit, match="share 80 seeds"):
        main(["train-stopping", "--bank", banks[0], "--val-bank", banks[0], "--out", str(tmp_path / "a.json"),
              "--no-progress"])
    held = tmp_path / "held.h5"
    build_bank(ENV, {"perception": "oracle"}, 2_000_000, 2, held, workers=1, progress=False)
    with pytest.raises(SystemExit, match="kept for held-out"):
        main(["train-stopping", "--bank", banks[0], "--val-bank", str(held), "--out", str(tmp_path / "b.json"),
              "--no-progress"])
    with pytest.raises(SystemExit, match="--reversible must name a TTC rule"):
        main(["train-stopping", "--bank", banks[0], "--val-bank", banks[1], "--reversible", "idle",
              "--out", str(tmp_path / "c.json"), "--no-progress"])


def test_margin_is_the_smallest_that_keeps_the_false_fires():
    # episodes 0-2 end without contact (peak advantages 0.5, 2.0, -1.0), episode 3 is a crash (peak 5)
    d = _data([0.0] * 6, [0, 1, 1, 2, 3, 3], [0.0] * 4)
    d.no_contact = np.array([True, True, True, False])
    adv = np.array([0.5, 1.0, 2.0, -1.0, 5.0, 0.0])
    assert [d.margin_for(adv, k) for k in (0, 1, 2, 3)] == [2.0, 0.5, 0.0, 0.0]
    assert d.false_fires(adv > 2.0) == 0 and d.false_fires(adv > 0.5) == 1 and d.false_fires(adv > 0) == 2


def test_constrained_fit_has_no_false_fire_on_the_constraint_bank(banks, fitted, tmp_path):
    train, val, _ = fitted
    passing = tmp_path / "passing.h5"
    build_bank("PreCrash-Passing-v0", {"perception": "oracle"}, 1_000_000, 30, passing, workers=1, progress=False)
    constraint = stopping_data("PreCrash-Passing-v0", {"perception": "oracle", "bank": str(passing)}, RULE)
    assert constraint.no_contact.any()
    fit = fit_stopping(train, val, RULE, iterations=2, trees=SMALL, constraint=constraint, max_false_fires=0)
    loaded = StoppingPolicy.from_json(json.loads(json.dumps(fit.policy.to_json())))
    assert loaded.fire_margin == fit.policy.fire_margin >= 0.0
    records = rollout(loaded, "PreCrash-Passing-v0", {"perception": "oracle", "bank": str(passing)})
    assert sum(r.outcome == "false_fire" for r in records) == 0
    claimed = fit.history[fit.best_iteration - 1]
    assert claimed["constraint_false_fires"] == 0 and claimed["fire_margin"] == fit.policy.fire_margin
    offline = rollout(loaded, ENV, {"perception": "oracle", "bank": banks[1]})
    assert np.mean([r.reward for r in offline]) == pytest.approx(claimed["val_mean_reward"], abs=1e-12)
    with pytest.raises(ValueError, match="fire_margin"):
        StoppingPolicy(fit.policy.model, RULE, fire_margin=-1.0)
