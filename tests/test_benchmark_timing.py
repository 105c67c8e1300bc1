"""The benchmarks' timing helpers: call order and the round-by-round ratio (no wall-clock assertions)."""

import pytest

from benchmarks.timing import interleaved_ms, median_ratio


def test_interleaved_calls_alternate_and_skip_the_warmup():
    calls = []
    times = interleaved_ms({"a": lambda: calls.append("a"), "b": lambda: calls.append("b")}, repeats=3, warmup=2)
    assert calls == ["a", "b"] * 5
    assert [len(times["a"]), len(times["b"])] == [3, 3]


def test_median_ratio_is_taken_round_by_round():
    # per-round ratios 1, 2, 3, 10, 2: their median is 2 (the ratio of the medians would be 5 / 1)
    times = {"frame": [1.0, 2.0, 6.0, 10.0, 5.0], "floor": [1.0, 1.0, 2.0, 1.0, 2.5]}
    assert median_ratio(times, "frame", "floor") == 2.0
    with pytest.raises(ValueError):
        median_ratio({"frame": [1.0], "floor": [1.0, 2.0]}, "frame", "floor")
    with pytest.raises(ValueError, match="repeats"):
        interleaved_ms({"a": lambda: None}, repeats=0)
    with pytest.raises(ValueError, match="warmup"):
        interleaved_ms({"a": lambda: None}, repeats=1, warmup=-1)


def test_soak_reports_checkpoints_of_memory_and_descriptors():
    from benchmarks.bench_soak import format_rows, run

    res = run(oracle=10, radar=0)
    rows = res["oracle"]
    assert [r["episodes"] for r in rows] == [2, 4, 6, 8, 10]
    assert all(r["rss_mb"] > 10 and r["fds"] >= 3 for r in rows) and rows[-1]["steps"] > rows[0]["steps"]
    assert "RSS from the first checkpoint to the last" in format_rows(res)


def test_study_bench_times_a_cell_live_and_through_its_bank():
    from benchmarks.bench_study import cell_episodes_per_second

    live, replay = cell_episodes_per_second("oracle", episodes=2, repeats=1)
    assert live > 0 and replay > 0
