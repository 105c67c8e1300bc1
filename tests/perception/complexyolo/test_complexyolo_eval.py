"""`precrash eval-detector`: the paper's Tables II-IV on a tiny dataset with a tiny checkpoint."""

import json
import math

import numpy as np
import pytest
import torch

from perception.bev import BEVConfig
from perception.complexyolo import ComplexYOLODetector
from perception.complexyolo.checkpoint import save_checkpoint
from perception.complexyolo.config import preset
from perception.complexyolo.detector import DetectConfig, bev_to_dict
from perception.complexyolo.evaluate import evaluate_detector
from perception.complexyolo.model import ComplexYOLO
from perception.complexyolo.velocity import VelocityMLP
from perception.datasets.h5 import Run, read_runs, truth_from_states, write_runs
from perception.radar import RadarSimulator, VehicleTarget
from perception.sensors import RDL
from perception.types import VehicleState
from precrash_cli.main import main

BEV = BEVConfig(size=(128, 128))


pytestmark = pytest.mark.usefixtures("torch_one_thread")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """Two test runs (overlap, passing) of 4 frames; one overlap frame's target lies at x = 30 m,
    outside the 40 m x 40 m image, one passing frame has no valid truth."""
    sim = RadarSimulator(RDL, fidelity="detection", seed=0)
    runs = []
    for rid, family, xs in ((0, "overlap", (30.0, 12.0, 8.0, 4.0)), (1, "passing", (10.0, 8.0, 6.0, 5.0))):
        frames, states = [], []
        for i, x in enumerate(xs):
            y = 0.5 if family == "overlap" else 3.0
            target = VehicleTarget(x=x, y=y, heading=math.pi, speed=5.0, object_id=1)  # the recorder's car id
            frames.append(sim.scan([target], t=0.05 * i))
            states.append(VehicleState(x, y, math.pi, 5.0, target.length, target.width)
                          if not (family == "passing" and i == 3) else None)
        truth, valid = truth_from_states(states)
        runs.append(Run(rid, family, rid, {"approach": "front"}, "test", np.array([f.t for f in frames]),
                        frames, truth, valid))
    path = tmp_path_factory.mktemp("eval") / "d.h5"
    write_runs(path, runs, "rdl", "detection")
    return path


def _checkpoint(path, threshold, dilation=3):
    torch.manual_seed(0)
    cfg = preset("small")
    model = ComplexYOLO(cfg).eval()
    return save_checkpoint(path, {
        "model_config": cfg.to_dict(), "bev": bev_to_dict(BEV), "dilation": dilation, "model": model.state_dict(),
        "velocity": VelocityMLP().state_dict(),
        "detect": {"score_threshold": threshold, "nms_iou": 0.1, "max_candidates": 8}})


def test_fn_rule_counts_visible_truth_frames_only(dataset, tmp_path):
    # a threshold no untrained score reaches: every visible truth frame is a false negative
    det = ComplexYOLODetector.from_checkpoint(_checkpoint(tmp_path / "none.pt", 0.999999))
    res, seqs = evaluate_detector(det, read_runs(dataset, "test"))
    assert sum(len(e) for s in seqs for e in s.estimates) == 0
    t = res.total()
    assert t.frames == 6 and t.fn == 6 and t.fp == 0  # 8 frames - 1 off the image - 1 invalid
    by = res.by_interval()
    assert (by["I1"].frames, by["I2"].frames, by["I3"].frames) == (1, 4, 1)  # 12 | 8, 10, 8, 6 | 4 (5 m: I2)
    assert math.isnan(t.rmse_x)


def test_cli_prints_tables_ii_iii_iv_with_the_paper(dataset, tmp_path, capsys):
    ck = _checkpoint(tmp_path / "low.pt", 0.01)  # untrained: many low-score boxes, some near the truth
    nodil = _checkpoint(tmp_path / "nodil.pt", 0.01, dilation=1)
    out_json, out_csv = tmp_path / "m.json", tmp_path / "frames.csv"
    assert main(["eval-detector", "--data", str(dataset), "--checkpoint", str(ck), "--variant", "native", "wheelext",
                 "--dilation", "3", "1", "--threads", "1", "--json", str(out_json),
                 "--nodil-checkpoint", str(nodil), "--frames-csv", str(out_csv)]) == 0
    text = capsys.readouterr().out
    for needle in ("Table II (ours", "Paper Table II", "Table III (ours)", "Paper Table III", "Table IV (ours",
                   "Paper Table IV", "NativeDB-DIL-3", "WheelExtDB-DIL-1", "NativeDB-OL-DIL-3", "RGB-DIL-3",
                   "RGB-own-model", "NativeDB-OL-RGB-model", "trained and run with DIL-1",
                   "13.94", "false negative", "(modulo 180: "):
        assert needle in text, needle
    data = json.loads(out_json.read_text())
    assert set(data["results"]) >= {"NativeDB-DIL-3", "NativeDB-DIL-1", "WheelExtDB-DIL-3", "RGB-DIL-1-runtime-overlap",
                                    "RGB-DIL-3-overlap", "RGB-own-model-overlap", "NativeDB-RGB-model"}
    tot = data["results"]["NativeDB-DIL-3"]["total"]["Total"]
    assert tot["frames"] == 6 and tot["matched"] + tot["fn"] == 6
    assert data["results"]["RGB-DIL-1-runtime-overlap"]["total"]["Total"]["frames"] == 3
    assert data["results"]["RGB-own-model-overlap"]["total"]["Total"]["frames"] == 3
    # the same numbers as the library call
    det = ComplexYOLODetector.from_checkpoint(ck, detect=DetectConfig(0.01, 0.1, 8))
    res, _ = evaluate_detector(det, read_runs(dataset, "test"))
    assert res.total().fn == tot["fn"]
    # one row per visible truth frame and database; the misses, and the car's detections from the recording
    import csv

    with open(out_csv, newline="") as fh:
        rows = list(csv.DictReader(fh))
    dbs = ["NativeDB-DIL-3", "WheelExtDB-DIL-3", "NativeDB-DIL-1", "WheelExtDB-DIL-1", "NativeDB-RGB-model"]
    assert sorted({r["database"] for r in rows}) == sorted(dbs) and len(rows) == 6 * len(dbs)
    native = [r for r in rows if r["database"] == "NativeDB-DIL-3"]
    assert sum(r["matched"] == "False" for r in native) == tot["fn"]
    assert all((r["err_x"] == "") == (r["matched"] == "False") for r in native)
    runs = {r.run_id: r for r in read_runs(dataset, "test")}
    for r in native:
        pc = runs[int(r["run_id"])].frames[int(r["frame"])]
        assert int(r["car_detections"]) == int(np.sum(pc.object_id == 1)) > 0
        assert int(r["wheel_detections"]) == int(np.sum((pc.object_id == 1) & (pc.part == 1)))
        assert float(r["truth_x"]) == runs[int(r["run_id"])].truth[int(r["frame"])]["x"]


def test_cli_errors(dataset, tmp_path):
    with pytest.raises(SystemExit, match="exactly one"):
        main(["eval-detector", "--data", str(dataset)])
    with pytest.raises(SystemExit, match="checkpoint"):
        main(["eval-detector", "--data", str(dataset), "--checkpoint", str(tmp_path / "missing.pt")])
    with pytest.raises(SystemExit, match="dilation"):
        main(["eval-detector", "--data", str(dataset), "--checkpoint", "x.pt", "--dilation", "2"])
    with pytest.raises(SystemExit, match="nope.h5"):
        main(["eval-detector", "--data", str(tmp_path / "nope.h5"), "--checkpoint", "x.pt"])


def test_cli_threshold_and_heading_fix_flags(dataset, tmp_path, capsys):
    ck = _checkpoint(tmp_path / "low.pt", 0.01)
    assert main(["eval-detector", "--data", str(dataset), "--checkpoint", str(ck), "--score-threshold", "0.999999",
                 "--no-heading-fix", "--threads", "1"]) == 0
    assert "FN 6/6 (100.00 %)" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="score_threshold"):
        main(["eval-detector", "--data", str(dataset), "--checkpoint", str(ck), "--score-threshold", "1.5"])
    out = tmp_path / "m.json"
    assert main(["eval-detector", "--data", str(dataset), "--checkpoint", str(ck), "--bf16", "--mirror-tta",
                 "--rotation-tta", "3", "--tta-view-threshold", "0.005", "--no-speed-refinement",
                 "--no-heading-refinement", "--no-refiner-mirror", "--threads", "1",
                 "--json", str(out)]) == 0
    detect = json.loads(out.read_text())["meta"]["detect"]
    assert detect["bf16"] is True and detect["mirror_tta"] is True and detect["score_threshold"] == 0.01
    assert detect["rotation_tta_deg"] == [3.0] and detect["tta_view_threshold"] == 0.005
    with pytest.raises(SystemExit, match="rotation_tta_deg"):
        main(["eval-detector", "--data", str(dataset), "--checkpoint", str(ck), "--rotation-tta", "60"])
    with pytest.raises(SystemExit, match="needs views to merge"):
        main(["eval-detector", "--data", str(dataset), "--checkpoint", str(ck), "--tta-view-threshold", "0.1"])
    assert detect["refine_speed"] is False and detect["refine_heading"] is False
    assert detect["refine_box_mirror"] is False and detect["refine_box"] is True
    assert DetectConfig().refine_speed and DetectConfig().refine_heading  # on unless turned off
    assert DetectConfig().refine_box_mirror
    for flags, want in ((["--no-mirror-tta-near"], None), (["--mirror-tta-near", "4", "30"], [4.0, 30.0])):
        assert main(["eval-detector", "--data", str(dataset), "--checkpoint", str(ck), *flags, "--threads", "1",
                     "--json", str(out)]) == 0
        assert json.loads(out.read_text())["meta"]["detect"]["mirror_tta_near"] == want
    assert DetectConfig().mirror_tta_near is None  # off unless asked for
    with pytest.raises(SystemExit):  # one or the other
        main(["eval-detector", "--data", str(dataset), "--checkpoint", str(ck), "--no-mirror-tta-near",
              "--mirror-tta-near", "4", "30"])


def test_recorded_ego_motion_compensates_the_doppler():
    # one approaching car seen from a standing radar, and the same frames as a radar driving at
    # 8 m/s sees them (every Doppler lowered by the sensor's own radial motion)
    sim = RadarSimulator(RDL, fidelity="detection", seed=3)
    frames, states = [], []
    for i, x in enumerate((14.0, 12.0, 10.0, 8.0, 6.0)):
        target = VehicleTarget(x=x, y=1.0, heading=math.pi, speed=5.0)
        frames.append(sim.scan([target], t=0.05 * i))
        states.append(VehicleState(x, 1.0, math.pi, 5.0, target.length, target.width))
    truth, valid = truth_from_states(states)
    times = np.array([f.t for f in frames])
    ve = 8.0
    driving = []
    for f in frames:
        d = f.data.copy()
        d["doppler"] -= ve * np.cos(d["azimuth"])
        driving.append(type(f)(d, f.t))
    standing = Run(0, "overlap", 0, {}, "test", times, frames, truth, valid)
    moving = Run(0, "overlap", 0, {}, "test", times, driving, truth, valid, np.tile([ve, 0.0, 0.0], (5, 1)))
    unknown = Run(0, "overlap", 0, {}, "test", times, driving, truth, valid)  # ego motion not recorded
    det = ComplexYOLODetector.from_pretrained("rdl")
    ref, ref_seq = evaluate_detector(det, [standing])
    comp, comp_seq = evaluate_detector(det, [moving])
    _raw, raw_seq = evaluate_detector(det, [unknown])
    assert ref.total().matched == 5 and comp.total().matched == 5
    for a, b in zip(ref_seq[0].estimates, comp_seq[0].estimates):
        for ea, eb in zip(a, b):
            assert (eb.x, eb.y, eb.heading, eb.speed) == pytest.approx((ea.x, ea.y, ea.heading, ea.speed), abs=1e-6)
            assert (eb.vx, eb.vy) == pytest.approx((ea.vx - ve, ea.vy), abs=1e-6)  # relative to the sensor
    # without the recorded ego motion the detector sees other Doppler images and answers otherwise
    ref_xy = [(e.x, e.y) for f in ref_seq[0].estimates for e in f]
    raw_xy = [(e.x, e.y) for f in raw_seq[0].estimates for e in f]
    assert len(raw_xy) != len(ref_xy) or np.abs(np.subtract(raw_xy, ref_xy)).max() > 0.01


def test_frame_tables_need_the_runs_evaluated_and_a_result(dataset, tmp_path):
    from perception.evaluation import frame_table_of_runs, frame_tables_of_runs

    runs = read_runs(dataset, "test")
    res, _ = evaluate_detector(ComplexYOLODetector.from_checkpoint(_checkpoint(tmp_path / "n.pt", 0.999999)), runs)
    with pytest.raises(ValueError, match="not among the runs"):
        frame_table_of_runs(res, runs[:1])
    with pytest.raises(ValueError, match="at least one"):
        frame_tables_of_runs({}, runs)
    with pytest.raises(ValueError, match="name must not be"):
        frame_tables_of_runs({"a": res}, runs, name="frame")
    both = frame_tables_of_runs({"a": res, "b": res}, runs, name="who")
    assert list(both)[0] == "who" and list(both["who"]) == ["a"] * 6 + ["b"] * 6


@pytest.fixture(scope="module")
def beside_runs():
    """Three runs of a car passing beside the sensor, out of its view at the end: scores from 0.01 to 1
    for the shipped weights."""
    sim = RadarSimulator(RDL, fidelity="detection", seed=0)
    runs = []
    for rid, (y, xs) in enumerate(((3.5, (3.0, 1.5, 0.5, -0.5)), (-4.0, (2.5, 1.0, 0.0, -1.0)),
                                   (12.0, (4.0, 2.0, 0.0, -2.0)))):
        frames, states = [], []
        for i, x in enumerate(xs):
            target = VehicleTarget(x=x, y=y, heading=math.pi, speed=5.0, object_id=1)
            frames.append(sim.scan([target], t=0.05 * i))
            states.append(VehicleState(x, y, math.pi, 5.0, target.length, target.width))
        truth, valid = truth_from_states(states)
        runs.append(Run(rid, "passing", rid, {}, "test", np.array([f.t for f in frames]), frames, truth, valid))
    return runs


def test_operating_curve_is_the_evaluation_at_each_threshold(beside_runs):
    import dataclasses

    from perception.complexyolo.evaluate import format_operating_curve, operating_curve

    det = ComplexYOLODetector.from_pretrained("rdl", variant="chassis")  # a seeded variant, the box refiner on
    low = dataclasses.replace(det.detect, score_threshold=0.01)
    det.detect = low
    levels = (0.9, 0.05, 0.3, 0.6)
    curve = operating_curve(det, beside_runs, levels)
    assert list(curve) == sorted(levels) and det.detect == low  # ascending; the detector as it was
    fns = []
    for t, res in curve.items():
        ref_det = ComplexYOLODetector.from_pretrained("rdl", variant="chassis",
                                                      detect=dataclasses.replace(low, score_threshold=t))
        ref, _ = evaluate_detector(ref_det, beside_runs)
        for a, b in zip([res.total(), *res.by_interval().values()], [ref.total(), *ref.by_interval().values()]):
            assert (a.frames, a.matched, a.fn, a.fp) == (b.frames, b.matched, b.fn, b.fp)
            assert (a.rmse_x, a.rmse_y, a.rmse_heading_deg, a.rmse_speed_kmh) == pytest.approx(
                (b.rmse_x, b.rmse_y, b.rmse_heading_deg, b.rmse_speed_kmh), rel=1e-6, nan_ok=True)
        fns.append(res.total().fn)
    assert fns == sorted(fns) and fns[0] < fns[-1]  # more misses the higher the cut
    text = format_operating_curve({"ChassisDB-DIL-3": curve}, "curve")
    assert text.count("\n") == 3 + len(levels) and "ChassisDB-DIL-3  0.05 |" in text and "\n                 0.30 |" in text


def test_operating_curve_refuses_merged_views_and_bad_thresholds(dataset):
    import dataclasses

    from perception.complexyolo.evaluate import operating_curve

    runs = read_runs(dataset, "test")
    det = ComplexYOLODetector.from_pretrained("rdl")
    for bad in ((), (0.0, 0.5), (0.5, 1.0), (0.2, 0.2), "0.3", (True,), 0.3):
        with pytest.raises(ValueError, match="thresholds"):
            operating_curve(det, runs, bad)
    for views in ({"mirror_tta": True}, {"rotation_tta_deg": (3.0,)}, {"mirror_tta_near": (6.0, 45.0)}):
        det.detect = dataclasses.replace(DetectConfig(), **views)
        with pytest.raises(ValueError, match="one-view"):
            operating_curve(det, runs, (0.3,))
    with pytest.raises(TypeError, match="ComplexYOLODetector"):
        operating_curve(object(), runs, (0.3,))


def test_cli_operating_curve(dataset, tmp_path, capsys):
    out = tmp_path / "m.json"
    assert main(["eval-detector", "--data", str(dataset), "--pretrained", "rdl", "--variant", "native", "chassis",
                 "--operating-curve", "0.1", "0.3", "0.6", "--threads", "1", "--json", str(out),
                 "--bootstrap", "50"]) == 0
    text = capsys.readouterr().out
    assert "Operating curve (ours)" in text and "ChassisDB-DIL-3  0.10 |" in text
    assert "Bootstrap over runs (95 % intervals, 50 resamples" in text
    assert "Paired differences against NativeDB-DIL-3" in text
    results = json.loads(out.read_text())["results"]
    # the curve's point at the detector's own threshold is the main evaluation
    assert results["NativeDB-DIL-3-score-0.3"]["total"] == results["NativeDB-DIL-3"]["total"]
    assert {"ChassisDB-DIL-3-score-0.1", "ChassisDB-DIL-3-score-0.6"} <= set(results)
    with pytest.raises(SystemExit, match="--bootstrap"):
        main(["eval-detector", "--data", str(dataset), "--pretrained", "rdl", "--bootstrap", "3"])
    with pytest.raises(SystemExit, match="one-view"):
        main(["eval-detector", "--data", str(dataset), "--pretrained", "rdl", "--mirror-tta",
              "--operating-curve", "0.3", "--threads", "1"])


def test_non_finite_detections_are_dropped_before_the_image_and_the_estimate():
    import gymnasium as gym

    import precrash_env  # noqa: F401
    from perception.bev import project
    from perception.types import PointCloud

    env = gym.make("PreCrash-Overlap-v0", config={"sensor": "rdl", "perception": "standard"})
    env.reset(seed=0)
    for _ in range(60):
        env.step(0)
    pc = env.unwrapped.pointcloud
    assert len(pc) > 5
    det = ComplexYOLODetector.from_pretrained("rdl")
    clean = det.update(pc, pc.t)
    assert clean  # the target is seen
    for field in ("doppler", "azimuth", "rcs", "x"):
        data = np.concatenate([pc.data, pc.data[:2]])
        data[field][-2:] = (np.nan, np.inf) if field in ("doppler", "x") else (1e300, -1e300)  # beyond float32
        dirty = PointCloud(data, pc.t)
        assert np.array_equal(project(dirty), project(pc))
        est = det.update(dirty, pc.t)
        assert est == clean and all(np.isfinite([e.x, e.y, e.vx, e.vy, e.heading]).all() for e in est)
    for bad in (float("nan"), float("inf"), True, "1"):
        with pytest.raises(ValueError, match="t must be a finite time"):
            det.update(pc, bad)
