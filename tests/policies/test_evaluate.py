"""Evaluation harness: summary arithmetic, atomic JSON output, seeded runs and the `evaluate` CLI."""

import dataclasses
import json
import math
import os

import pytest

from policies.evaluate import (
    RESULTS_FORMAT,
    EpisodeRecord,
    results_payload,
    run_episodes,
    summarise,
    write_json_atomic,
)
from policies.rules import TTCThresholdPolicy
from precrash_cli.main import main


def rec(seed: int, collision: bool, lead: float | None, outcome: str, fired: bool | None = None,
        reward: float = 0.0) -> EpisodeRecord:
    fired = lead is not None if fired is None else fired
    ct = 2.0 if collision else None
    return EpisodeRecord(
        seed=seed, family="overlap", steps=40, reward=reward, collision=collision, collision_time=ct,
        delta_v=3.0 if collision else None, reversible_on_time=1.0 if fired else None,
        irreversible_time=(ct - lead) if (collision and lead is not None) else (1.5 if fired else None),
        lead_time=lead, outcome=outcome,
    )


def _records() -> list[EpisodeRecord]:
    # window (0.03, 0.25) s: 0.1 and 0.2 protected, 0.3 early
    return [
        rec(0, True, 0.1, "protected", reward=1.0),
        rec(1, True, 0.2, "protected", reward=2.0),
        rec(2, True, 0.3, "early", reward=0.5),
        rec(3, True, None, "unprotected", reward=0.0),
        rec(4, False, None, "false_fire", fired=True, reward=-1.0),
        rec(5, False, None, "correct_rejection", reward=0.0),
    ]


def test_summarise_counts_and_rates():
    s = summarise(_records())
    assert s.episodes == 6
    assert s.collisions == 4
    assert s.triggered == 3
    assert s.in_window == 2
    assert s.early == 1
    assert s.late == 0
    assert s.misses == 1
    assert s.false_fires == 1
    assert s.trigger_rate == pytest.approx(3 / 4)
    assert s.in_window_rate == pytest.approx(2 / 4)
    assert s.false_fire_rate == pytest.approx(1 / 2)
    assert s.mean_reward == pytest.approx(2.5 / 6)


def test_summarise_lead_time_in_ms():
    s = summarise(_records())
    assert s.lead_time_ms_median == pytest.approx(200.0)
    # linear interpolation between 100, 200, 300 ms
    assert s.lead_time_ms_p5 == pytest.approx(110.0)
    assert s.lead_time_ms_p95 == pytest.approx(290.0)
    assert s.lead_time_ms_p5 <= s.lead_time_ms_median <= s.lead_time_ms_p95


def test_summarise_in_window_comes_from_outcome():
    # in_window counts the "protected" outcome; a late fire (lead 0.01 s) is not in the window
    records = [rec(0, True, 0.01, "late"), rec(1, True, 0.1, "protected")]
    s = summarise(records)
    assert (s.in_window, s.late, s.triggered) == (1, 1, 2)
    assert s.in_window_rate == pytest.approx(0.5)


def test_summarise_no_collisions_gives_nan_rates_and_no_lead_times():
    s = summarise([rec(0, False, None, "correct_rejection"), rec(1, False, None, "correct_rejection")])
    assert s.collisions == 0 and s.triggered == 0
    assert math.isnan(s.trigger_rate) and math.isnan(s.in_window_rate)
    assert s.false_fire_rate == 0.0
    assert s.lead_time_ms_median is None and s.lead_time_ms_p5 is None and s.lead_time_ms_p95 is None


def test_summarise_only_collisions_gives_nan_false_fire_rate():
    s = summarise([rec(0, True, None, "unprotected")])
    assert math.isnan(s.false_fire_rate)
    assert s.trigger_rate == 0.0 and s.misses == 1


def test_summarise_empty():
    s = summarise([])
    assert s.episodes == 0
    assert math.isnan(s.mean_reward)


# --- write_json_atomic -----------------------------------------------------------------

def test_write_json_atomic_writes_valid_json(tmp_path):
    import numpy as np

    target = tmp_path / "sub" / "out.json"
    payload = {"a": 1, "b": [1.5, None, "x"], "c": {"d": True}, "n": np.float64(0.25), "i": np.int64(3)}
    write_json_atomic(str(target), payload)
    assert json.loads(target.read_text()) == {"a": 1, "b": [1.5, None, "x"], "c": {"d": True}, "n": 0.25, "i": 3}
    assert sorted(os.listdir(target.parent)) == ["out.json"]


def test_write_json_atomic_failure_leaves_nothing(tmp_path):
    target = tmp_path / "out.json"
    payload = {"first": list(range(2000)), "bad": object(), "last": 1}
    with pytest.raises(TypeError):
        write_json_atomic(str(target), payload)
    assert not target.exists()
    assert os.listdir(tmp_path) == []


def test_write_json_atomic_failure_keeps_previous_file(tmp_path):
    target = tmp_path / "out.json"
    write_json_atomic(str(target), {"version": 1})
    with pytest.raises(TypeError):
        write_json_atomic(str(target), {"version": 2, "bad": {1, 2}})
    assert json.loads(target.read_text()) == {"version": 1}
    assert os.listdir(tmp_path) == ["out.json"]


def _strict_loads(text: str):
    def reject(c):
        raise ValueError(f"non-standard JSON constant {c}")
    return json.loads(text, parse_constant=reject)


def test_results_payload_is_strict_json(tmp_path):
    # NaN rates (no collisions) must not end up as the non-standard NaN token.
    records = [rec(0, False, None, "correct_rejection")]
    payload = results_payload("PreCrash-Passing-v0", "ttc", {}, 0, records)
    target = tmp_path / "r.json"
    write_json_atomic(str(target), payload)
    data = _strict_loads(target.read_text())
    assert data["format"] == RESULTS_FORMAT
    assert data["summary"]["trigger_rate"] is None


# --- run_episodes ----------------------------------------------------------------------

OVERLAP = "PreCrash-Overlap-v0"


@pytest.fixture(scope="module")
def overlap_records():
    return run_episodes(OVERLAP, TTCThresholdPolicy(), 3, seed=5, progress=False)


def test_run_episodes_seeds_and_collisions(overlap_records):
    assert len(overlap_records) == 3
    assert [r.seed for r in overlap_records] == [5, 6, 7]
    assert all(isinstance(r, EpisodeRecord) for r in overlap_records)
    assert all(r.collision for r in overlap_records)
    assert all(r.family == "overlap" for r in overlap_records)
    for r in overlap_records:
        assert r.steps > 0
        assert r.collision_time is not None and r.collision_time > 0
        assert r.outcome in {"protected", "late", "early", "unprotected"}
        if r.irreversible_time is not None:
            assert r.lead_time == pytest.approx(r.collision_time - r.irreversible_time)
            # the TTC rule fires, so the reversible stage was on no later than the fire
            assert r.reversible_on_time is not None and r.reversible_on_time <= r.irreversible_time


def test_run_episodes_is_deterministic(overlap_records):
    again = run_episodes(OVERLAP, TTCThresholdPolicy(), 3, seed=5, progress=False)
    assert [dataclasses.asdict(r) for r in again] == [dataclasses.asdict(r) for r in overlap_records]


def test_run_episodes_single_episode_replays(overlap_records):
    # "Episode i is reset with seed + i, so any single episode can be replayed alone."
    alone = run_episodes(OVERLAP, TTCThresholdPolicy(), 1, seed=6, progress=False)
    assert dataclasses.asdict(alone[0]) == dataclasses.asdict(overlap_records[1])


@pytest.mark.parametrize("episodes", [0, -1, 2.0])
def test_run_episodes_bad_count(episodes):
    with pytest.raises(ValueError):
        run_episodes(OVERLAP, TTCThresholdPolicy(), episodes, progress=False)


# --- CLI ---------------------------------------------------------------------------------

def test_cli_evaluate_passing(tmp_path, capsys):
    out = tmp_path / "r.json"
    rc = main(["evaluate", "--env", "PreCrash-Passing-v0", "--episodes", "3", "--no-progress", "--out", str(out)])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "false fires" in printed
    assert "PreCrash-Passing-v0" in printed
    data = _strict_loads(out.read_text())
    assert data["format"] == "precrash-evaluation/1"
    assert data["env"] == "PreCrash-Passing-v0"
    assert data["policy"] == "ttc"
    assert len(data["episodes"]) == 3
    assert data["summary"]["episodes"] == 3
    assert [e["seed"] for e in data["episodes"]] == [0, 1, 2]
    assert data["summary"]["collisions"] == sum(e["collision"] for e in data["episodes"])
    assert os.listdir(tmp_path) == ["r.json"]


def test_cli_unknown_env():
    with pytest.raises(SystemExit):
        main(["evaluate", "--env", "PreCrash-Nope-v0", "--episodes", "1", "--no-progress"])


def test_cli_unknown_policy():
    with pytest.raises(SystemExit):
        main(["evaluate", "--policy", "nope", "--episodes", "1", "--no-progress"])


def test_write_json_atomic_gives_the_permissions_of_a_new_file(tmp_path):
    import os
    import stat

    old = os.umask(0o022)
    try:
        write_json_atomic(str(tmp_path / "r.json"), {"a": 1})
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "r.json").stat().st_mode) == 0o644  # mkstemp alone gives 0o600
