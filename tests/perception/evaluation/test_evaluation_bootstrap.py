"""Bootstrap intervals over runs: analytic cases, coverage against a known population, paired differences."""

import math

import numpy as np
import pytest

from perception.evaluation import (
    INTERVALS,
    EvaluationResult,
    RunSequence,
    evaluate_sequences,
)
from perception.evaluation.bootstrap import (
    BOOTSTRAP_METRICS,
    bootstrap,
    format_bootstrap,
    paired_difference,
)
from perception.types import ObjectEstimate, VehicleState


def _result(errors: np.ndarray, matched: np.ndarray, distance: np.ndarray | None = None,
            families: list[str] | None = None) -> EvaluationResult:
    """An evaluation of (runs, frames) truth frames with the given errors (runs, frames, 4) and matches."""
    k, m = matched.shape
    n = k * m
    err = np.where(matched[..., None], errors, np.nan).reshape(n, 4)
    dist = np.full(n, 8.0) if distance is None else distance.reshape(n)
    return EvaluationResult(
        gate=2.5, heading_mode="full", intervals=INTERVALS,
        runs=[{"run_id": i, "family": "f" if families is None else families[i], "label": "", "scenario": {}}
              for i in range(k)],
        run=np.repeat(np.arange(k), m), frame=np.tile(np.arange(m), k), t=np.zeros(n), object_id=np.ones(n, np.int64),
        distance=dist, matched=matched.reshape(n), truth_xy=np.zeros((n, 2)), est_xy=np.zeros((n, 2)), errors=err,
        fp_run=np.zeros(0, np.int64), fp_distance=np.zeros(0))


def test_identical_runs_give_a_point_and_the_full_sample_metrics():
    rng = np.random.default_rng(0)
    one = rng.normal(0.0, 0.2, (1, 12, 4))
    hit = np.ones((1, 12), bool)
    hit[0, 3] = False
    res = _result(np.repeat(one, 9, axis=0), np.repeat(hit, 9, axis=0))
    t = res.total()
    want = {"rmse_x": t.rmse_x, "rmse_y": t.rmse_y, "rmse_heading_deg": t.rmse_heading_deg,
            "rmse_speed_kmh": t.rmse_speed_kmh, "fn_rate": t.fn_rate}
    ci = bootstrap(res, n=50)
    for name in BOOTSTRAP_METRICS:  # every replicate is the same sample again
        assert ci[name] == pytest.approx((want[name], want[name]), rel=1e-12)
    assert want["fn_rate"] == pytest.approx(1 / 12)


def test_runs_are_drawn_within_their_family():
    # two families of identical runs each, one with twice the errors: every replicate keeps the mix
    rng = np.random.default_rng(5)
    one = rng.normal(0.0, 0.2, (1, 10, 4))
    err = np.concatenate([np.repeat(one, 4, axis=0), np.repeat(2.0 * one, 6, axis=0)])
    hit = np.ones((10, 10), bool)
    fams = ["overlap"] * 4 + ["passing"] * 6
    ci = bootstrap(_result(err, hit, families=fams), n=100)
    t = _result(err, hit, families=fams).total()
    assert ci["rmse_x"] == pytest.approx((t.rmse_x, t.rmse_x), rel=1e-12)
    lo, hi = bootstrap(_result(err, hit), n=100)["rmse_x"]  # one family: the mix varies
    assert lo < t.rmse_x < hi


def test_intervals_cover_the_population_values_at_their_level():
    # runs with a bias of their own (sd 0.1 m) and frame noise (sd 0.1 m): RMSE x of the population
    # sqrt(0.02); each run misses frames with its own rate p ~ U(0, 0.2): FN rate 0.1
    rng = np.random.default_rng(1)
    k, m, trials = 30, 15, 200
    cover = {"rmse_x": 0, "fn_rate": 0}
    naive = 0
    for trial in range(trials):
        err = np.zeros((k, m, 4))
        err[..., 0] = rng.normal(0.0, 0.1, (k, 1)) + rng.normal(0.0, 0.1, (k, m))
        hit = rng.random((k, m)) >= rng.uniform(0.0, 0.2, (k, 1))
        ci = bootstrap(_result(err, hit), n=400, seed=trial)
        cover["rmse_x"] += ci["rmse_x"][0] <= math.sqrt(0.02) <= ci["rmse_x"][1]
        cover["fn_rate"] += ci["fn_rate"][0] <= 0.1 <= ci["fn_rate"][1]
        # frames drawn as if independent: too narrow, since a run's frames share its bias
        e = err[..., 0][hit]
        draws = rng.choice(e, size=(400, e.size))
        lo, hi = np.percentile(np.sqrt(np.mean(draws ** 2, axis=1)), [2.5, 97.5])
        naive += lo <= math.sqrt(0.02) <= hi
    assert 0.88 <= cover["rmse_x"] / trials <= 0.99
    assert 0.88 <= cover["fn_rate"] / trials <= 0.99
    assert naive / trials < 0.8


def test_paired_difference_of_scaled_errors_and_of_the_same_result():
    rng = np.random.default_rng(2)
    err = rng.normal(0.0, 0.2, (20, 10, 4))
    hit = rng.random((20, 10)) > 0.1
    a, b = _result(err, hit), _result(1.5 * err, hit)
    same = paired_difference(a, a, n=200)
    assert all(same[name] == (0.0, 0.0) for name in BOOTSTRAP_METRICS)
    diff, ci_a = paired_difference(a, b, n=200, seed=4), bootstrap(a, n=200, seed=4)
    # every replicate's RMSE is 1.5x the reference's: the difference is 0.5x it, the same draws
    assert diff["rmse_x"] == pytest.approx((0.5 * ci_a["rmse_x"][0], 0.5 * ci_a["rmse_x"][1]), rel=1e-9)
    assert diff["fn_rate"] == (0.0, 0.0)
    # a difference far smaller than the spread between runs is still told apart when paired
    c = _result(1.02 * err, hit)
    lo, hi = paired_difference(a, c, n=200)["rmse_y"]
    assert 0.0 < lo < hi
    assert bootstrap(a, n=200)["rmse_y"][1] - bootstrap(a, n=200)["rmse_y"][0] > 5 * (hi - lo)


def test_by_interval_seeds_and_errors():
    rng = np.random.default_rng(3)
    err = rng.normal(0.0, 0.2, (10, 8, 4))
    hit = np.ones((10, 8), bool)
    dist = np.tile(np.array([3.0, 4.0, 6.0, 8.0, 10.0, 13.0, 15.0, 20.0]), (10, 1))
    res = _result(err, hit, dist)
    near = bootstrap(res, n=100, interval="I3")
    sub = _result(err[:, :2], hit[:, :2], dist[:, :2])  # the near frames alone
    assert near == bootstrap(sub, n=100)
    assert bootstrap(res, n=100, seed=7) == bootstrap(res, n=100, seed=7) != bootstrap(res, n=100, seed=8)
    for kw, match in (({"n": 5}, "n must"), ({"n": 10.0}, "n must"), ({"seed": 1.5}, "seed"),
                      ({"level": 1.0}, "level"), ({"level": True}, "level"), ({"interval": "I9"}, "interval")):
        with pytest.raises(ValueError, match=match):
            bootstrap(res, **kw)
    with pytest.raises(TypeError, match="EvaluationResult"):
        bootstrap(object())
    with pytest.raises(ValueError, match="same runs"):
        paired_difference(res, _result(err[:9], hit[:9], dist[:9]))
    hit2 = hit.copy()
    with pytest.raises(ValueError, match="same truth frames"):
        paired_difference(res, _result(err[:, :7], hit2[:, :7], dist[:, :7]))
    nothing = bootstrap(_result(err, np.zeros_like(hit)), n=20)
    assert all(math.isnan(v) for v in nothing["rmse_x"]) and nothing["fn_rate"] == (1.0, 1.0)


def test_format_bootstrap_and_an_evaluation_of_sequences():
    truth = [[VehicleState(8.0, 0.0, 0.0, 5.0, 4.5, 1.8)]] * 4
    seqs = [RunSequence(r, "f", [[ObjectEstimate(8.0 + 0.1 * r, 0.05, 5.0, 0.0, 0.0, 4.5, 1.8, 5.0)]] * 4, truth)
            for r in range(5)]
    a = evaluate_sequences(seqs)
    b = evaluate_sequences([RunSequence(s.run_id, s.family, [[]] + list(s.estimates[1:]), s.truths) for s in seqs])
    text = format_bootstrap({"A": a, "B": b}, n=100, reference="A")
    lines = text.splitlines()
    assert lines[0].startswith("Bootstrap over runs (95 % intervals, 100 resamples, seed 0)")
    assert sum(line.startswith("A ") for line in lines) == 1 and "Paired differences against A" in text
    diff_total = lines[next(i for i, line in enumerate(lines) if line.startswith("Paired")) + 1]
    assert diff_total.startswith("B ")
    assert "FN% +25.00 .. +25.00" in diff_total  # one frame of four missed in every run
    with pytest.raises(ValueError, match="reference"):
        format_bootstrap({"A": a}, reference="C")
