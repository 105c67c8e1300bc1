"""`precrash eval-tracker` and `precrash bench tracking` through precrash_cli.main.main."""

import json

import pytest

from precrash_cli.main import main
from precrash_env.recording import record


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("trk") / "srr.h5"
    return record("paper-srr", "srr", "detection", runs=3, out=path, workers=1, progress=False)


def test_eval_tracker_prints_tables_and_writes_json_and_plots(dataset, tmp_path, capsys):
    out = tmp_path / "m.json"
    rc = main(["eval-tracker", "--data", str(dataset), "--tracker", "both", "--json", str(out),
               "--plots", str(tmp_path / "plots"), "--no-progress"])
    assert rc == 0
    text = capsys.readouterr().out
    for needle in ("I1 >= 12 m", "5 <= I2 < 12 m", "I3 < 5 m", "Table II", "Table V", "imm-eot", "standard"):
        assert needle in text
    data = json.loads(out.read_text())
    assert data["format"] == "precrash-evaluation-metrics"
    assert set(data["results"]) == {"standard", "imm-eot"}
    assert len(data["results"]["imm-eot"]["runs"]) == 3
    assert (tmp_path / "plots" / "trajectories_imm-eot.png").read_bytes()[:4] == b"\x89PNG"


def test_eval_tracker_rejects_bad_arguments(tmp_path):
    with pytest.raises(SystemExit, match="no such file"):
        main(["eval-tracker", "--data", str(tmp_path / "missing.h5")])


def test_bench_tracking_prints_medians(capsys):
    assert main(["bench", "tracking", "--frames", "8", "--repeats", "1"]) == 0
    text = capsys.readouterr().out
    assert "srr" in text and "rdl" in text and "IMM/std" in text


def test_recorded_runs_give_the_trackers_their_ego_speed():
    from precrash_cli.cmd_tracking import ego_motion_of_run

    assert ego_motion_of_run({"ego_speed_kmh": 0.0}) is None and ego_motion_of_run({}) is None
    assert ego_motion_of_run({"ego_speed_kmh": 36.0})() == pytest.approx((10.0, 0.0, 0.0))
