import itertools
import json
import math
import os
import stat

import numpy as np
import pytest

from perception.evaluation import (
    Accumulator,
    RunSequence,
    evaluate_sequences,
    format_table,
    heading_error,
    match_frame,
    plot_trajectories,
    read_json,
    write_csv,
    write_json,
)
from perception.types import ObjectEstimate, VehicleState


def est(x, y, heading=0.0, speed=5.0):
    return ObjectEstimate(x, y, 0.0, 0.0, heading, 4.5, 1.8, speed)


def truth(x, y, heading=0.0, speed=5.0, oid=1):
    return VehicleState(x, y, heading, speed, 4.5, 1.8, object_id=oid)


def brute_force(e, g, gate):
    """Maximum number of gated pairs, then smallest total distance: the documented rule, by enumeration."""
    best = (0, 0.0, ())
    n = max(len(e), len(g))
    for perm in itertools.permutations(range(n), len(g)) if len(e) >= len(g) else []:
        pairs = [(perm[j], j) for j in range(len(g)) if perm[j] < len(e)]
        d = [math.hypot(e[i].x - g[j].x, e[i].y - g[j].y) for i, j in pairs]
        kept = tuple((i, j) for (i, j), dd in zip(pairs, d) if dd <= gate)
        cost = sum(dd for dd in d if dd <= gate)
        if (len(kept), -cost) > (best[0], -best[1]):
            best = (len(kept), cost, kept)
    return best


def test_match_frame_equals_brute_force_on_random_frames():
    rng = np.random.default_rng(3)
    for _ in range(60):
        ne, ng = rng.integers(1, 5), rng.integers(1, 4)
        ne = max(ne, ng)
        e = [est(*rng.uniform(-4, 4, 2)) for _ in range(ne)]
        g = [truth(*rng.uniform(-4, 4, 2)) for _ in range(ng)]
        m = match_frame(e, g, gate=2.0)
        n, cost, _ = brute_force(e, g, 2.0)
        assert len(m.pairs) == n
        assert m.distances.sum() == pytest.approx(cost, abs=1e-9)
        assert len(m.unmatched_truths) == ng - n and len(m.unmatched_estimates) == ne - n


def test_gate_and_empty_frames():
    m = match_frame([est(10.0, 0.0)], [truth(0.0, 0.0)], gate=2.5)
    assert m.pairs.shape == (0, 2) and list(m.unmatched_truths) == [0] and list(m.unmatched_estimates) == [0]
    m = match_frame([], [truth(0.0, 0.0)])
    assert list(m.unmatched_truths) == [0]
    m = match_frame([est(1.0, 1.0)], [])
    assert list(m.unmatched_estimates) == [0]
    with pytest.raises(ValueError, match="gate"):
        match_frame([], [], gate=0.0)
    with pytest.raises(TypeError, match="estimates"):
        match_frame([truth(0, 0)], [])


def test_heading_error_wraps_and_axial_mode():
    assert heading_error(math.radians(179), math.radians(-179)) == pytest.approx(math.radians(-2))
    assert heading_error(math.pi, 0.0, "full") == pytest.approx(-math.pi)
    assert heading_error(math.radians(178), 0.0, "axial") == pytest.approx(math.radians(-2))
    with pytest.raises(ValueError, match="heading_mode"):
        heading_error(0.0, 0.0, "half")


def test_rmse_fn_and_intervals_against_hand_computation():
    # truths at 20 m (I1), 8 m (I2), 3 m (I3); errors known
    truths = [[truth(20.0, 0.0)], [truth(8.0, 0.0)], [truth(3.0, 0.0, heading=math.radians(179))], [truth(2.0, 0.0)]]
    ests = [[est(20.3, 0.4, heading=math.radians(10), speed=6.0)], [est(8.0, -0.2)],
            [est(3.1, 0.0, heading=math.radians(-179), speed=4.0)], []]
    res = evaluate_sequences([RunSequence(7, "overlap", ests, truths)])
    tot = res.total()
    assert (tot.frames, tot.matched, tot.fn, tot.fp) == (4, 3, 1, 0)
    assert tot.rmse_x == pytest.approx(math.sqrt((0.09 + 0 + 0.01) / 3))
    assert tot.rmse_y == pytest.approx(math.sqrt((0.16 + 0.04 + 0) / 3))
    assert tot.rmse_heading_deg == pytest.approx(math.sqrt((100 + 0 + 4) / 3))
    assert tot.rmse_speed_kmh == pytest.approx(3.6 * math.sqrt(2 / 3))
    iv = res.by_interval()
    assert (iv["I1"].frames, iv["I2"].frames, iv["I3"].frames) == (1, 1, 2)
    assert iv["I3"].fn == 1 and iv["I3"].fn_rate == 0.5
    assert iv["I1"].rmse_x == pytest.approx(0.3)
    assert res.settling_frames() == {7: 0}


def test_false_positive_and_settling_and_families():
    acc = Accumulator(gate=1.0)
    for k in range(5):  # matched from frame 3 on
        e = [est(10.0, 5.0)] + ([est(10.0, 0.1)] if k >= 3 else [])
        acc.add_frame(e, [truth(10.0, 0.0)], run_id="a", family="passing")
    acc.add_frame([est(4.0, 0.0)], [truth(4.0, 0.0)], run_id="b", family="overlap")
    res = acc.result()
    assert res.settling_frames() == {"a": 3, "b": 0}
    assert res.metrics(family="passing").fp == 5 and res.metrics(family="passing").fn == 3
    assert res.metrics(family="overlap").fn == 0
    assert res.initialised_metrics(family="passing").frames == 2
    assert res.families == ["overlap", "passing"]
    with pytest.raises(ValueError, match="family"):
        acc.add_frame([], [truth(1, 1)], run_id="a", family="overlap")
    with pytest.raises(ValueError, match="no run"):
        res.metrics(family="crossing")


def test_tables_json_and_plot(tmp_path):
    truths = [[truth(15.0 - i, 1.0)] for i in range(14)]
    ests = [[est(15.0 - i + 0.1, 1.0)] if i % 4 else [] for i in range(14)]
    res = evaluate_sequences([RunSequence(0, "overlap", ests, truths, label="red")])
    t3 = format_table(res)
    assert "I1 >= 12 m" in t3 and "5 <= I2 < 12 m" in t3 and "I3 < 5 m" in t3
    assert "0.10" in t3
    t2 = format_table(res, kind="runs")
    assert "overlap" in t2 and "red" in t2
    t5 = format_table({"A": res, "B": res}, kind="comparison")
    assert "A" in t5 and "*" in t5
    p = write_json(tmp_path / "m.json", {"A": res}, meta={"tracker": "x"})
    data = read_json(p)
    assert data["results"]["A"]["total"]["Total"]["fn"] == 4
    assert data["results"]["A"]["runs"][0]["settling_frames"] == 1
    (tmp_path / "bad.json").write_text(p.read_text()[:50])
    with pytest.raises(ValueError, match="truncated"):
        read_json(tmp_path / "bad.json")
    (tmp_path / "other.json").write_text(json.dumps({"format": "x"}))
    with pytest.raises(ValueError, match="not a"):
        read_json(tmp_path / "other.json")
    png = plot_trajectories(res, tmp_path / "traj.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_frame_table_rows_against_hand_values_and_csv_round_trip(tmp_path):
    import csv

    truths = [[truth(20.0, 0.0)], [truth(3.0, 3.0, heading=math.radians(179))], [truth(2.0, -2.0)]]
    ests = [[est(20.3, 0.4, speed=6.0)], [est(3.1, 3.0, heading=math.radians(-179))], []]
    res = evaluate_sequences([RunSequence(7, "overlap", ests, truths, times=[0.0, 0.05, 0.1])])
    t = res.frame_table()
    assert list(t["run_id"]) == [7, 7, 7] and list(t["family"]) == ["overlap"] * 3 and list(t["frame"]) == [0, 1, 2]
    assert list(t["matched"]) == [True, True, False]
    np.testing.assert_allclose(t["azimuth_deg"], [0.0, 45.0, -45.0])
    np.testing.assert_allclose(t["distance_m"], [20.0, math.hypot(3, 3), math.hypot(2, 2)])
    np.testing.assert_allclose(t["err_x"][:2], [0.3, 0.1], atol=1e-12)
    np.testing.assert_allclose(t["err_heading_deg"][:2], [0.0, 2.0], atol=1e-9)  # wrapped: -179 - 179 = 2
    np.testing.assert_allclose(t["err_speed_kmh"][:2], [3.6, 0.0], atol=1e-12)
    assert np.isnan(t["est_x"][2]) and np.isnan(t["err_heading_deg"][2])

    path = write_csv(tmp_path / "frames.csv", t)
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["matched"] for r in rows] == ["True", "True", "False"]
    assert float(rows[0]["err_y"]) == t["err_y"][0]  # floats round-trip
    assert rows[2]["est_x"] == "" and rows[1]["t"] == "0.05"  # NaN as an empty cell
    with pytest.raises(ValueError, match="equal lengths"):
        write_csv(tmp_path / "bad.csv", {"a": [1, 2], "b": [1]})
    with pytest.raises(ValueError, match="non-empty"):
        write_csv(tmp_path / "bad.csv", {})
    assert not (tmp_path / "bad.csv").exists()

    class Boom:
        def __len__(self):
            return 3

        def __iter__(self):
            yield 1
            raise RuntimeError("interrupted")

    with pytest.raises(RuntimeError, match="interrupted"):  # an interrupted write keeps the old file whole
        write_csv(path, {"a": Boom()})
    with open(path, newline="") as fh:
        assert len(list(csv.DictReader(fh))) == 3
    assert [p.name for p in tmp_path.iterdir()] == ["frames.csv"]
    old = os.umask(0o027)  # the new file gets open()'s permissions, not mkstemp's 0o600
    try:
        mode = stat.S_IMODE(write_csv(tmp_path / "shared.csv", {"a": [1]}).stat().st_mode)
    finally:
        os.umask(old)
    assert mode == 0o640
