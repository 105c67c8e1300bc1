"""Tuning the TTC rule: exhaustive, deterministic, the best point really is the best, and the CLI's rule file."""

import json

import pytest

from policies import load_policy
from policies.evaluate import run_episodes, summarise
from policies.tune import check_grid, tune_rule
from precrash_cli.main import main
from precrash_env.bank import build_bank

ENV = "PreCrash-Mixed-v0"
GRID = {"irreversible_ttc_s": [0.15, 0.25, 0.4], "confirm_frames": [1, 3]}


@pytest.fixture(scope="module")
def bank(tmp_path_factory):
    path = tmp_path_factory.mktemp("tune") / "oracle.h5"
    build_bank(ENV, {"perception": "oracle"}, 0, 60, path, workers=1, progress=False)
    return str(path)


def test_grid_search_is_exhaustive_deterministic_and_right(bank):
    cfg = {"perception": "oracle", "bank": bank}
    a = tune_rule(ENV, cfg, grid=GRID, progress=False)
    b = tune_rule(ENV, cfg, grid=GRID, progress=False)
    assert a.rows == b.rows and a.best.params == b.best.params
    assert len(a.rows) == 6
    assert a.best_reward == max(r["mean_reward"] for r in a.rows) >= a.default_reward
    # the reported score is the env's: the best rule re-run live on the same seeds
    live = summarise(run_episodes(ENV, a.best, 60, 0, {"perception": "oracle"}, progress=False))
    assert live.mean_reward == pytest.approx(a.best_reward, abs=1e-12)
    assert a.best.reversible_ttc_s == 1.0  # not in the grid: the default


def test_bad_grids_are_refused():
    with pytest.raises(ValueError, match="grid must be a dict"):
        check_grid({"threshold": [1]})
    with pytest.raises(ValueError, match="confirm_frames must be an int >= 1"):
        check_grid({"confirm_frames": [0]})
    with pytest.raises(ValueError, match="is empty"):
        check_grid({"confirm_frames": []})


def test_cli_writes_a_rule_that_loads(bank, tmp_path, capsys):
    out = tmp_path / "rule.json"
    rc = main(["tune-rule", "--env", ENV, "--bank", bank, "--train-seeds", "0:60", "--grid", json.dumps(GRID),
               "--out", str(out), "--no-progress"])
    assert rc == 0
    payload = json.loads(out.read_text())
    assert payload["tuned_on"]["train_seeds"] == [0, 60] and payload["objective"] == "mean episode reward"
    rule = load_policy(str(out))
    assert rule.params == payload["params"]
    assert "best:" in capsys.readouterr().out


def test_cli_refuses_seeds_outside_the_bank(bank, tmp_path):
    with pytest.raises(SystemExit, match="not in the bank"):
        main(["tune-rule", "--env", ENV, "--bank", bank, "--train-seeds", "50:80", "--out", str(tmp_path / "r.json"),
              "--no-progress"])
