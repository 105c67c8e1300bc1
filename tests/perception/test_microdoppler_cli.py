"""`precrash variants`, `precrash report wheels|distribution`, `precrash bench microdoppler`."""

from __future__ import annotations

import math

import numpy as np
import pytest

from perception.datasets.h5 import (
    FORMAT,
    FORMAT_VERSION,
    Run,
    open_info,
    read_runs,
    truth_from_states,
    write_runs,
)
from perception.microdoppler import VARIANTS, extract_wheels
from perception.radar import RadarSimulator, VehicleTarget
from perception.sensors import RDL
from perception.types import Part, VehicleState
from precrash_cli.main import main

SPEED = 20 / 3.6


def _run(run_id: int, family: str, y: float, xs: list[float], split: str, seed: int) -> Run:
    sim = RadarSimulator(RDL, fidelity="detection", seed=seed)
    frames, states = [], []
    for i, x in enumerate(xs):
        t = 0.05 * i
        car = VehicleTarget(x=x, y=y, heading=math.pi, speed=SPEED)
        pc = sim.scan([car], t=t)
        frames.append(pc)
        states.append(VehicleState(x, y, math.pi, SPEED, car.length, car.width))
    truth, valid = truth_from_states(states)
    valid[-1] = False  # a frame without target truth (left out of the scores)
    return Run(run_id, family, seed, {"clearance_m": abs(y) - 0.9}, split, np.array([f.t for f in frames]), frames,
               truth, valid)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("md") / "rdl.h5"
    runs = [_run(0, "passing", 3.0, [14.0, 9.0, 7.0, 6.0], "train", 0),
            _run(1, "overlap", 0.3, [8.0, 4.0, 3.0], "test", 1)]
    write_runs(path, runs, RDL, "detection")
    return path


def test_variants_writes_four_databases_with_the_same_runs(dataset, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["variants", str(dataset), "--out-dir", str(out), "--no-progress"]) == 0
    assert "wheel share" in capsys.readouterr().out
    native_in = read_runs(dataset)
    dbs = {v: read_runs(out / f"rdl_{v}.h5") for v in VARIANTS}
    for v, runs in dbs.items():
        info = open_info(out / f"rdl_{v}.h5")
        assert (info["format"], info["format_version"], info["sensor"], info["fidelity"]) == (
            FORMAT, FORMAT_VERSION, "rdl", "detection")
        assert [(r.run_id, r.family, r.split, r.seed, r.n_frames) for r in runs] == [
            (r.run_id, r.family, r.split, r.seed, r.n_frames) for r in native_in]
        for a, b in zip(runs, native_in):
            np.testing.assert_array_equal(a.truth, b.truth)
            np.testing.assert_array_equal(a.frame_time, b.frame_time)
    for r_in, r_nat, r_w, r_x, r_c in zip(native_in, *(dbs[v] for v in VARIANTS)):
        for i, f in enumerate(r_in.frames):
            np.testing.assert_array_equal(r_nat.frames[i].data, f.data)
            mask = extract_wheels(f, np.random.default_rng([r_in.run_id, i]), sensor=RDL).wheel_mask
            np.testing.assert_array_equal(r_w.frames[i].data, f.data[mask])
            np.testing.assert_array_equal(r_x.frames[i].data, f.data[~mask])
            chassis = r_c.frames[i].data
            np.testing.assert_array_equal(chassis["x"], f.data["x"])
            np.testing.assert_array_equal(chassis["doppler"][~mask], f.data["doppler"][~mask])
            if mask.any():
                assert np.any(chassis["doppler"][mask] != f.data["doppler"][mask])
    # no temporary files left behind
    assert sorted(p.name for p in out.iterdir()) == sorted(f"rdl_{v}.h5" for v in VARIANTS)


def test_variants_errors(dataset, tmp_path):
    with pytest.raises(SystemExit, match="no such dataset"):
        main(["variants", str(tmp_path / "missing.h5"), "--out-dir", str(tmp_path)])
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not hdf5")
    with pytest.raises(SystemExit, match="precrash variants"):
        main(["variants", str(junk), "--out-dir", str(tmp_path / "o"), "--no-progress"])
    afile = tmp_path / "afile"
    afile.write_text("x")
    with pytest.raises(SystemExit, match="is a file"):
        main(["variants", str(dataset), "--out-dir", str(afile), "--no-progress"])


def _score_by_hand(path):
    """tp, fp, fn per (family, interval name) from labels and extract_wheels, independently of the report."""
    out = {}
    for run in read_runs(path):
        for i, (f, t, ok) in enumerate(zip(run.frames, run.truth, run.truth_valid)):
            if not ok:
                continue
            d = math.hypot(t["x"], t["y"])
            name = "I1 >= 12 m" if d >= 12 else ("I2 5-12 m" if d >= 5 else "I3 < 5 m")
            pred = extract_wheels(f, np.random.default_rng([run.run_id, i]), sensor=RDL).wheel_mask
            truth = f.part == int(Part.WHEEL)
            c = out.setdefault((run.family, name), np.zeros(3, int))
            c += [np.sum(pred & truth), np.sum(pred & ~truth), np.sum(~pred & truth)]
    return out


def test_report_wheels_prints_precision_recall_per_family_and_interval(dataset, capsys):
    assert main(["report", "wheels", str(dataset), "--no-progress"]) == 0
    text = capsys.readouterr().out
    rows = {}
    for line in text.splitlines():
        parts = line.split()
        if len(parts) >= 6 and parts[0] in ("passing", "overlap", "all"):
            rows[(parts[0], " ".join(parts[1:-4]))] = (int(parts[-4]), int(parts[-3]), parts[-2], parts[-1])
    expected = _score_by_hand(dataset)
    assert expected
    for (fam, name), (tp, fp, fn) in expected.items():
        _, n_wheel, p, r = rows[(fam, name)]
        assert n_wheel == tp + fn
        assert float(p) == pytest.approx(tp / (tp + fp), abs=6e-4)
        assert float(r) == pytest.approx(tp / (tp + fn), abs=6e-4)
    # the passing car at 5-12 m meets the goal
    _, _, p, r = rows[("passing", "I2 5-12 m")]
    assert float(p) >= 0.9 and float(r) >= 0.9
    assert rows[("passing", "I2 5-12 m")][0] == 2  # frames at 9 and 7 m (the one at 6 m has no truth)


def test_report_distribution_table_and_heatmaps(dataset, tmp_path, capsys):
    png = tmp_path / "png"
    assert main(["report", "distribution", str(dataset), "--png-dir", str(png), "--no-progress"]) == 0
    text = capsys.readouterr().out
    total = sum(len(f) for r in read_runs(dataset) for f in r.frames)
    line = next(x for x in text.splitlines() if x.strip().startswith("All detections"))
    assert int(line.split()[2]) == total  # RDL native: every detection of the file
    assert "paper" in text and "8039326" in text
    files = sorted(p.name for p in png.iterdir())
    assert files == ["heatmap_rdl_native.png", "heatmap_rdl_wheel.png", "heatmap_rdl_wheelext.png"]
    for name in files:
        assert (png / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bench_microdoppler_prints_medians_and_ratio(capsys):
    assert main(["bench", "microdoppler", "--repeats", "2"]) == 0
    text = capsys.readouterr().out
    assert "extract_wheels" in text and "DBSCAN" in text and "extract / DBSCAN" in text
    n = int(text.split("RDL frame: ")[1].split()[0])
    assert 600 <= n <= 800
