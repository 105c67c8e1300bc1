"""Paired policy comparisons: intervals bracket their estimates, cover a known difference, and refuse unpaired data."""

import dataclasses

import numpy as np
import pytest

from perception.evaluation.bootstrap import difference_intervals, ratio_intervals, resample_counts
from policies.compare import compare, format_markdown, lead_time_difference
from policies.evaluate import EpisodeRecord
from precrash_cli.main import main


def rec(seed: int, reward: float, outcome: str, family: str = "evasive") -> EpisodeRecord:
    collision = outcome in ("protected", "late", "early", "unprotected")
    return EpisodeRecord(seed=seed, family=family, steps=10, reward=reward, collision=collision,
                         collision_time=1.0 if collision else None, delta_v=3.0 if collision else None,
                         reversible_on_time=None, irreversible_time=None, lead_time=None, outcome=outcome)


def test_resample_counts_draw_every_unit_count_within_strata():
    c = resample_counts(10, 50, seed=3, strata=["a"] * 4 + ["b"] * 6)
    assert c.shape == (50, 10) and np.all(c.sum(axis=1) == 10)
    assert np.all(c[:, :4].sum(axis=1) == 4) and np.all(c[:, 4:].sum(axis=1) == 6)
    assert np.array_equal(c, resample_counts(10, 50, seed=3, strata=["a"] * 4 + ["b"] * 6))
    with pytest.raises(ValueError, match="one label per unit"):
        resample_counts(3, 50, strata=["a"])


def test_mean_interval_covers_the_population_mean():
    # 200 draws of 400 normal values: the 95 % interval holds the true mean in about 95 % of them
    rng = np.random.default_rng(0)
    hits = 0
    for trial in range(200):
        x = rng.normal(1.0, 2.0, 400)
        est, lo, hi = ratio_intervals(x, np.ones_like(x), resample_counts(400, 400, seed=trial))
        assert lo <= est <= hi
        hits += lo <= 1.0 <= hi
    assert 0.90 <= hits / 200 <= 0.99


def test_paired_difference_is_tighter_than_unpaired():
    rng = np.random.default_rng(1)
    base = rng.normal(0.0, 5.0, 500)  # a large spread between episodes
    a, b = base, base + 0.3 + rng.normal(0.0, 0.1, 500)  # a small, consistent improvement
    counts = resample_counts(500, 1000, seed=0)
    est, lo, hi = difference_intervals(a, b, counts)
    assert est == pytest.approx(np.mean(b - a)) and 0.25 < lo <= est <= hi < 0.35
    _, alo, ahi = ratio_intervals(a, np.ones(500), counts)
    assert (hi - lo) < 0.1 * (ahi - alo)


def test_compare_rates_and_differences():
    ref = [rec(i, 1.0, "protected") for i in range(6)] + [rec(6, -20.0, "false_fire"), rec(7, 0.0, "correct_rejection")]
    other = [rec(i, 1.0, "protected") for i in range(5)] + [rec(5, 0.0, "unprotected"), rec(6, 0.0, "correct_rejection"),
                                                          rec(7, 0.0, "correct_rejection")]
    c = compare({"ref": ref, "other": other}, "ref", n=500)
    est = {k: v[0] for k, v in c.intervals["ref"].items()}
    assert est["in_window_rate"] == 1.0 and est["false_fire_rate"] == 0.5 and est["mean_reward"] == pytest.approx(-14 / 8)
    d = c.differences["other"]
    assert d["mean_reward"][0] == pytest.approx((5 - (-14)) / 8)
    assert d["in_window_rate"][0] == pytest.approx(-1 / 6) and d["false_fire_rate"][0] == pytest.approx(-0.5)
    for stats in (*c.intervals.values(), *c.differences.values()):
        for est_, lo, hi in stats.values():
            assert lo <= est_ + 1e-12 and est_ <= hi + 1e-12
    md = format_markdown(c, "t")
    assert "| other | +2.375 [" in md and "| evasive | ref | 8 | 6 |" in md


def test_compare_refuses_unpaired_records():
    with pytest.raises(ValueError, match="not paired"):
        compare({"a": [rec(0, 1.0, "protected")], "b": [rec(1, 1.0, "protected")]}, "a")
    with pytest.raises(ValueError, match="reference must be one of"):
        compare({"a": [rec(0, 1.0, "protected")]}, "b")


def test_cli_compare_checks_names_before_work(tmp_path):
    with pytest.raises(SystemExit, match="unknown policy 'nope'"):
        main(["compare", "--env", "PreCrash-Mixed-v0", "--policies", "ttc,nope", "--seeds", "0:5", "--no-progress"])
    with pytest.raises(SystemExit, match="--reference 'idle' is not one of"):
        main(["compare", "--env", "PreCrash-Mixed-v0", "--policies", "ttc", "--reference", "idle", "--seeds", "0:5"])


def test_cli_compare_live(tmp_path, capsys):
    out = tmp_path / "c.json"
    rc = main(["compare", "--env", "PreCrash-Overlap-v0", "--policies", "ttc,hindsight,idle", "--seeds", "0:6",
               "--bootstrap", "100", "--out", str(out), "--no-progress"])
    assert rc == 0 and out.is_file()
    text = capsys.readouterr().out
    assert "6 paired episodes" in text and "| hindsight |" in text


def test_lead_time_difference_is_paired_over_the_collisions_both_fired_on():
    def hit(seed, lead):
        r = rec(seed, 1.0, "protected" if lead is not None else "unprotected")
        return dataclasses.replace(r, lead_time=lead)

    ref = [hit(0, 0.10), hit(1, 0.20), hit(2, None), hit(3, 0.12), rec(4, 0.0, "correct_rejection")]
    other = [hit(0, 0.15), hit(1, 0.30), hit(2, 0.50), hit(3, 0.14), rec(4, 0.0, "correct_rejection")]
    (est, lo, hi), n = lead_time_difference(ref, other, n=500)
    assert n == 3  # seed 2: the reference did not fire; seed 4: no collision
    assert est == pytest.approx((0.05 + 0.10 + 0.02) / 3)
    assert 0.02 - 1e-12 <= lo <= est <= hi <= 0.10 + 1e-12  # a mean of the paired shifts stays within them
    with pytest.raises(ValueError, match="same seeds"):
        lead_time_difference(ref, other[::-1])
