"""`precrash eval-tracker` and `precrash bench tracking` through precrash_cli.main.main."""

import json

import numpy as np
import pytest

from precrash_cli.main import main
from precrash_env.recording import record


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("trk") / "srr.h5"
    return record("paper-srr", "srr", "detection", runs=3, out=path, workers=1, progress=False)


def test_eval_tracker_prints_tables_and_writes_json_and_plots(dataset, tmp_path, capsys):
    out = tmp_path / "m.json"
    rows_csv = tmp_path / "frames.csv"
    rc = main(["eval-tracker", "--data", str(dataset), "--tracker", "both", "--json", str(out),
               "--plots", str(tmp_path / "plots"), "--no-progress", "--frames-csv", str(rows_csv),
               "--bootstrap", "50"])
    assert rc == 0
    text = capsys.readouterr().out
    for needle in ("I1 >= 12 m", "5 <= I2 < 12 m", "I3 < 5 m", "Table II", "Table V", "imm-eot", "standard",
                   "Bootstrap over runs (95 % intervals, 50 resamples", "Paired differences against standard"):
        assert needle in text
    data = json.loads(out.read_text())
    assert data["format"] == "precrash-evaluation-metrics"
    assert set(data["results"]) == {"standard", "imm-eot"}
    assert len(data["results"]["imm-eot"]["runs"]) == 3
    assert (tmp_path / "plots" / "trajectories_imm-eot.png").read_bytes()[:4] == b"\x89PNG"
    import csv

    with open(rows_csv, newline="") as fh:
        rows = list(csv.DictReader(fh))
    for name in ("standard", "imm-eot"):
        mine = [r for r in rows if r["tracker"] == name]
        total = data["results"][name]["total"]["Total"]
        assert len(mine) == total["frames"] and sum(r["matched"] == "False" for r in mine) == total["fn"]
    assert all(int(r["car_detections"]) >= 0 for r in rows) and any(int(r["car_detections"]) > 0 for r in rows)


def test_eval_tracker_rejects_bad_arguments(tmp_path):
    with pytest.raises(SystemExit, match="no such file"):
        main(["eval-tracker", "--data", str(tmp_path / "missing.h5")])
    with pytest.raises(SystemExit, match="--bootstrap"):
        main(["eval-tracker", "--data", __file__, "--bootstrap", "5"])


def test_bench_tracking_prints_medians(capsys):
    assert main(["bench", "tracking", "--frames", "8", "--repeats", "1"]) == 0
    text = capsys.readouterr().out
    assert "srr" in text and "rdl" in text and "IMM/std" in text


def test_recorded_runs_give_the_trackers_their_ego_motion():
    from perception.datasets.h5 import Run
    from perception.evaluation import RunEgoMotion, ego_motion_of_run
    from perception.types import PointCloud

    frames = [PointCloud.empty(0.1 * i) for i in range(3)]
    truth = np.zeros(3, dtype=[(k, float) for k in ("x", "y", "heading", "speed", "length", "width")])

    def run(scenario, ego=None):
        return Run(0, "sudden", 0, scenario, "test", np.array([f.t for f in frames]), frames, truth,
                   np.ones(3, bool), ego)

    assert ego_motion_of_run(run({"ego_speed_kmh": 0.0})) is None and ego_motion_of_run(run({})) is None
    # files without recorded rows (format 1): the scenario's constant speed straight ahead
    assert ego_motion_of_run(run({"ego_speed_kmh": 36.0})) == pytest.approx(np.tile([10.0, 0.0, 0.0], (3, 1)))
    # recorded rows win over the scenario (an impact changes the ego's motion)
    rows = np.array([[10.0, 0.0, 0.0], [9.0, 0.0, 0.1], [2.0, 0.0, 0.3]])
    feed = RunEgoMotion(run({"ego_speed_kmh": 36.0}, rows))
    assert feed.moving
    seen = []
    for i in range(3):
        feed.frame = i
        seen.append(feed())
    assert seen == [tuple(r) for r in rows]
    assert not RunEgoMotion(run({}, np.zeros((3, 3)))).moving
    turning = np.zeros((3, 3))
    turning[1, 2] = 0.2  # turning on the spot: the trackers need the yaw rate
    assert RunEgoMotion(run({}, turning)).moving


def test_perceive_run_refuses_another_runs_ego_motion():
    from perception.datasets.h5 import Run
    from perception.evaluation import RunEgoMotion, perceive_run
    from perception.sensors import SRR
    from perception.tracking import StandardTracker
    from perception.types import PointCloud

    def run(rid, n):
        frames = [PointCloud.empty(0.1 * i) for i in range(n)]
        truth = np.zeros(n, dtype=[(k, float) for k in ("x", "y", "heading", "speed", "length", "width")])
        return Run(rid, "sudden", 0, {"ego_speed_kmh": 36.0}, "test", np.array([f.t for f in frames]), frames,
                   truth, np.zeros(n, bool))

    a, b = run(0, 3), run(1, 5)
    feed = RunEgoMotion(a)
    with pytest.raises(ValueError, match="run 0"):
        perceive_run(StandardTracker(SRR, ego_motion=feed), b, ego=feed)
    assert len(perceive_run(StandardTracker(SRR, ego_motion=feed), a, ego=feed).estimates) == 3
