"""Box refiner (second stage on the detections): geometry of the corrections, inputs, learning, files."""

import dataclasses
import math

import numpy as np
import pytest
import torch

from perception.complexyolo import ComplexYOLODetector
from perception.complexyolo.checkpoint import load_checkpoint
from perception.complexyolo.detector import DetectConfig, detect_frames, pretrained_path
from perception.complexyolo.refine import (
    BoxRefiner,
    RefinerConfig,
    RefinerJitter,
    apply_corrections,
    fit_box_refiner,
    refiner_inputs,
)
from perception.radar import RadarSimulator, VehicleTarget
from perception.sensors import RDL
from perception.types import PointCloud
from precrash_cli.main import main

pytestmark = pytest.mark.usefixtures("torch_one_thread")

SMALL = RefinerConfig(max_points=64, hidden=16)


def test_corrections_move_the_centre_in_the_box_frame_and_are_clipped():
    cfg = RefinerConfig(max_shift_m=1.0, max_turn_rad=math.radians(10))
    box = np.array([[10.0, 2.0, 4.5, 1.8, math.pi / 2]])  # heading +y: u along +y, v along -x
    out = apply_corrections(box, np.array([[0.5, 0.2, math.radians(4)]]), cfg)
    np.testing.assert_allclose(out[0, :2], [10.0 - 0.2, 2.0 + 0.5], atol=1e-12)
    assert out[0, 4] == pytest.approx(math.pi / 2 + math.radians(4))
    np.testing.assert_array_equal(out[0, 2:4], box[0, 2:4])  # size untouched
    far = apply_corrections(box, np.array([[3.0, 4.0, 1.0]]), cfg)  # 5 m asked: 1 m along the same direction
    np.testing.assert_allclose(far[0, :2] - box[0, :2], [-0.8, 0.6], atol=1e-12)
    assert far[0, 4] == pytest.approx(math.pi / 2 + math.radians(10))


def test_jitter_targets_lead_back_to_the_truth():
    rng = np.random.default_rng(3)
    truth = np.array([[8.0, -3.0, 4.6, 1.85, 2.5], [15.0, 4.0, 4.2, 1.75, -0.3]])
    jit = RefinerJitter(copies=50)
    boxes, targets, scores = jit.draw(truth, rng)
    assert boxes.shape == (100, 5) and targets.shape == (100, 3) and scores.shape == (100,)
    assert np.all((scores >= 0.3) & (scores <= 1.0))
    back = apply_corrections(boxes, targets, RefinerConfig(max_shift_m=100.0, max_turn_rad=math.pi))
    want = np.repeat(truth, 50, axis=0)
    np.testing.assert_allclose(back[:, :2], want[:, :2], atol=1e-9)
    # the heading target is axial: a box flipped by 180 deg comes back to the truth's axis
    np.testing.assert_allclose(np.sin(2 * (back[:, 4] - want[:, 4])), 0.0, atol=1e-9)
    assert np.all(np.abs(targets[:, 2]) <= math.pi / 2 + 1e-12)
    flips = np.cos(boxes[:, 4] - want[:, 4]) < 0
    assert 0 < flips.sum() < 20  # flip_p 0.05 of 100


def test_inputs_hold_the_box_detections_in_its_frame_strongest_first():
    # box at (10, 0) heading +x, 4 x 2 m; margin 1 m: |u| <= 3, |v| <= 2
    pc = PointCloud.from_fields(x=[10.0, 12.5, 10.0, 14.5, 9.0, 10.0], y=[0.0, 0.5, 1.9, 0.0, -1.0, 5.0],
                                doppler=[1.0, 2.0, 3.0, 4.0, 5.0, 6.0], rcs=[0.0, -10.0, 5.0, 0.0, 0.0, 0.0],
                                snr=[10.0, 30.0, 20.0, 40.0, 15.0, 50.0])
    box = np.array([[10.0, 0.0, 4.0, 2.0, 0.0]])
    cfg = RefinerConfig(max_points=3)
    pts, mask, feats = refiner_inputs(pc, box, np.array([0.8]), cfg)
    assert pts.shape == (1, 3, 8) and mask.tolist() == [[True, True, True]]
    # inside: indices 0, 1, 2, 4 (3 is 4.5 m ahead, 5 is 5 m aside); strongest three: 1 (30), 2 (20), 4 (15)
    np.testing.assert_allclose(pts[0, :, 0] * 2.5, [2.5, 0.0, -1.0], atol=1e-6)  # u
    np.testing.assert_allclose(pts[0, :, 1], [0.5, 1.9, -1.0], atol=1e-6)  # v
    np.testing.assert_allclose(pts[0, :, 2] * 10, [2.0, 3.0, 5.0], atol=1e-6)  # Doppler
    los = np.arctan2([0.5, 1.9, -1.0], [12.5, 10.0, 9.0])
    np.testing.assert_allclose(pts[0, :, 5], np.cos(los), atol=1e-6)
    np.testing.assert_allclose(pts[0, :, 6], np.sin(los), atol=1e-6)
    np.testing.assert_allclose(pts[0, :, 7] * 3, np.hypot([12.5, 10.0, 9.0], [0.5, 1.9, -1.0]) - 10.0, atol=1e-5)
    # box features: range, aspect (line of sight along the heading), size, all four inside counted, score
    np.testing.assert_allclose(feats[0], [0.5, 1.0, 0.0, 4.0 / 4.5, 2.0 / 1.8, math.log1p(4) / 6, 0.8], atol=1e-6)
    # a box without detections: all masked, zero points
    pts, mask, feats = refiner_inputs(pc, np.array([[-20.0, 0.0, 4.0, 2.0, 0.0]]), np.array([0.5]), cfg)
    assert not mask.any() and not pts.any() and feats[0, 5] == 0.0


def _scenes(seed, n):
    sim = RadarSimulator(RDL, fidelity="detection", seed=seed)
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        x, y, h = rng.uniform(5, 16), rng.uniform(-6, 6), rng.uniform(-math.pi, math.pi)
        v = VehicleTarget(x=x, y=y, heading=h, speed=rng.uniform(2, 8))
        out.append((sim.scan([v], t=0.05 * k), np.array([[x, y, v.length, v.width, h]])))
    return out


@pytest.fixture(scope="module")
def fitted():
    train = _scenes(0, 160)
    return fit_box_refiner(train, seed=0, config=SMALL, epochs=120, batch_size=64)


def test_fitted_refiner_finds_the_car_from_displaced_boxes_on_new_scenes(fitted):
    """Trained on displaced truth boxes of simulated cars, the refiner cuts the centre error of displaced
    boxes of cars it never saw (the truth is the simulator's box, not the refiner's output)."""
    refiner, stats = fitted
    assert stats["samples"] == 160 * RefinerJitter().copies
    assert stats["rmse_shift_m"] < stats["rmse_shift_m_before"]
    rng = np.random.default_rng(99)
    before, after = [], []
    for pc, truth in _scenes(7, 40):
        boxes, _targets, scores = RefinerJitter(copies=4, flip_p=0.0).draw(truth, rng)
        out = refiner.refine(pc, boxes, scores)
        before.append(np.hypot(*(boxes[:, :2] - truth[:, :2]).T))
        after.append(np.hypot(*(out[:, :2] - truth[:, :2]).T))
    rb, ra = (float(np.sqrt(np.mean(np.concatenate(e) ** 2))) for e in (before, after))
    assert ra < 0.7 * rb, (rb, ra)  # 0.30 -> 0.16 m when written


def test_mirror_averaged_refinement_is_mirror_equivariant(fitted):
    """Averaged with its mirror image's, the correction of a mirrored scene is the mirror of the scene's
    correction (y -> -y, heading -> -heading): true only if the features the average flips are those the
    scene's mirror flips. The refiner alone is not equivariant."""
    from perception.complexyolo.views import view_boxes, view_cloud

    refiner, _ = fitted
    rng = np.random.default_rng(5)
    gaps = {True: 0.0, False: 0.0}
    before, after = [], []
    for pc, truth in _scenes(8, 12):
        boxes, _targets, scores = RefinerJitter(copies=3, flip_p=0.0).draw(truth, rng)
        moved = refiner.refine(pc, boxes, scores, mirror=True)
        before.append(np.hypot(*(boxes[:, :2] - truth[:, :2]).T))
        after.append(np.hypot(*(moved[:, :2] - truth[:, :2]).T))
        for mirror in (True, False):
            seen = refiner.refine(view_cloud(pc, True, 0.0), view_boxes(boxes, True, 0.0), scores, mirror=mirror)
            want = view_boxes(refiner.refine(pc, boxes, scores, mirror=mirror), True, 0.0)
            heading_gap = np.abs(np.angle(np.exp(1j * (seen[:, 4] - want[:, 4]))))
            gaps[mirror] = max(gaps[mirror], float(np.abs(seen[:, :2] - want[:, :2]).max()), float(heading_gap.max()))
    assert gaps[True] < 1e-5, gaps
    assert gaps[False] > 1e-3, gaps
    rb, ra = (float(np.sqrt(np.mean(np.concatenate(e) ** 2))) for e in (before, after))
    assert ra < 0.8 * rb, (rb, ra)  # the average still finds the cars (a do-nothing one is equivariant too)
    with pytest.raises(TypeError, match="mirror"):
        refiner.refine(pc, boxes, scores, mirror="yes")


def test_fit_is_reproducible_for_a_seed_and_refuses_empty_data():
    frames = _scenes(1, 12)
    a, _ = fit_box_refiner(frames, seed=5, config=SMALL, epochs=2)
    b, _ = fit_box_refiner(frames, seed=5, config=SMALL, epochs=2)
    c, _ = fit_box_refiner(frames, seed=6, config=SMALL, epochs=2)
    for k, v in a.state_dict().items():
        torch.testing.assert_close(b.state_dict()[k], v, rtol=0, atol=0)
    assert any(not torch.equal(c.state_dict()[k], v) for k, v in a.state_dict().items())
    with pytest.raises(ValueError, match="no training frame"):
        fit_box_refiner([(frames[0][0], np.zeros((0, 5)))], seed=0, config=SMALL)
    with pytest.raises(TypeError, match="seed"):
        fit_box_refiner(frames, seed=1.5)
    with pytest.raises(ValueError, match="epochs"):
        fit_box_refiner(frames, seed=0, epochs=0)


@pytest.mark.parametrize("kw", [dict(margin_m=0.0), dict(max_shift_m=-1.0), dict(max_turn_rad=float("nan")),
                                dict(max_points=0), dict(hidden=2.5), dict(margin_m=True)])
def test_config_errors_name_the_parameter(kw):
    with pytest.raises(ValueError, match=next(iter(kw))):
        RefinerConfig(**kw)


def test_detector_applies_the_refiner_only_where_asked(fitted):
    refiner, _ = fitted
    det = ComplexYOLODetector.from_pretrained("rdl")
    pcs = [pc for pc, _ in _scenes(3, 4)]
    plain = detect_frames(det.model, det.velocity, pcs, det.bev, det.dilation, det.detect)
    off = detect_frames(det.model, det.velocity, pcs, det.bev, det.dilation,
                        DetectConfig(refine_box=False), refiner=refiner)
    on = detect_frames(det.model, det.velocity, pcs, det.bev, det.dilation, det.detect, refiner=refiner)
    for p, f, o in zip(plain, off, on):
        np.testing.assert_array_equal(p[0], f[0])
        assert o[0].shape == p[0].shape
    assert any(len(p[0]) and not np.array_equal(p[0], o[0]) for p, o in zip(plain, on))
    # the refiner runs last, on the boxes the detector had, averaged with its mirror image unless told not to
    one_pass = detect_frames(det.model, det.velocity, pcs, det.bev, det.dilation,
                             dataclasses.replace(det.detect, refine_box_mirror=False), refiner=refiner)
    for pc, p, o, q in zip(pcs, plain, on, one_pass):
        np.testing.assert_array_equal(o[0], refiner.refine(pc, p[0], p[1], mirror=True))
        np.testing.assert_array_equal(q[0], refiner.refine(pc, p[0], p[1], mirror=False))
    assert any(len(p[0]) and not np.array_equal(o[0], q[0]) for p, o, q in zip(plain, on, one_pass))
    with pytest.raises(TypeError, match="refiner"):
        detect_frames(det.model, det.velocity, pcs, det.bev, det.dilation, det.detect, refiner="yes")
    with pytest.raises(TypeError, match="refiner"):
        ComplexYOLODetector(det.model, det.velocity, det.bev, det.dilation, refiner=object())


def test_cli_fit_refiner_writes_weights_that_carry_it(tmp_path, capsys):
    from perception.datasets.h5 import Run, truth_from_states, write_runs
    from perception.types import VehicleState

    scenes = _scenes(4, 10)
    frames = [pc for pc, _ in scenes]
    truth, valid = truth_from_states([VehicleState(b[0, 0], b[0, 1], b[0, 4], 5.0, b[0, 2], b[0, 3])
                                      for _, b in scenes])
    path = tmp_path / "rdl.h5"
    times = np.array([0.05 * k for k in range(len(frames))])
    write_runs(path, [Run(0, "passing", 0, {}, "train", times, frames, truth, valid)], "rdl", "detection")
    out = tmp_path / "refined.pt"
    assert main(["fit-refiner", "--weights", "rdl", "--data", str(path), "--out", str(out), "--epochs", "1",
                 "--threads", "1"]) == 0
    assert "wrote" in capsys.readouterr().out
    old, new = load_checkpoint(pretrained_path("rdl")), load_checkpoint(out)
    for part in ("model", "velocity"):
        for k in old[part]:
            torch.testing.assert_close(new[part][k], old[part][k], rtol=0, atol=0)
    assert new["refiner_fit"]["data"] == str(path) and new["refiner_fit"]["epochs"] == 1
    det = ComplexYOLODetector.from_checkpoint(out)
    assert isinstance(det.refiner, BoxRefiner)
    for k, v in new["refiner"].items():
        torch.testing.assert_close(det.refiner.state_dict()[k], v, rtol=0, atol=0)
    # training from those weights carries the refiner into its checkpoints (it does not depend on the network)
    from perception.complexyolo.train import TrainOptions, train

    trained = tmp_path / "trained.pt"
    train(path, trained, TrainOptions(epochs=1, train_frames=2, val_frames=0, batch_size=2), init=out,
          progress=False, log=lambda s: None)
    ck = load_checkpoint(trained)
    for k, v in new["refiner"].items():
        torch.testing.assert_close(ck["refiner"][k], v, rtol=0, atol=0)
    assert ck["refiner_config"] == new["refiner_config"]
    # and a resumed run keeps it in the checkpoints it writes
    resumed = tmp_path / "resumed.pt"
    train(path, resumed, TrainOptions(epochs=2, train_frames=2, val_frames=0, batch_size=2), resume=trained,
          progress=False, log=lambda s: None)
    ck = load_checkpoint(resumed)
    assert ck["train"]["epoch"] == 2
    for k, v in new["refiner"].items():
        torch.testing.assert_close(ck["refiner"][k], v, rtol=0, atol=0)
    assert ck["refiner_config"] == new["refiner_config"] and ck["refiner_fit"] == new["refiner_fit"]
    with pytest.raises(SystemExit, match="--threads"):
        main(["fit-refiner", "--weights", "rdl", "--data", str(path), "--out", str(out), "--threads", "0"])


def test_shipped_rdl_weights_refine_their_boxes_towards_the_cars():
    """The shipped weights hold a refiner; on new simulated cars it moves the matched boxes closer to
    the simulator's boxes (held-out runs: README)."""
    det = ComplexYOLODetector.from_pretrained("rdl")
    assert isinstance(det.refiner, BoxRefiner)
    scenes = _scenes(21, 30)
    pcs = [pc for pc, _ in scenes]
    errors = {}
    for on in (False, True):
        res = detect_frames(det.model, det.velocity, pcs, det.bev, det.dilation,
                            DetectConfig(refine_box=on), refiner=det.refiner)
        e = []
        for (boxes, _, _), (_, truth) in zip(res, scenes):
            d = np.hypot(boxes[:, 0] - truth[0, 0], boxes[:, 1] - truth[0, 1]) if len(boxes) else np.array([])
            if d.size and d.min() < 1.5:
                e.append(d.min())
        errors[on] = np.sqrt(np.mean(np.square(e)))
        assert len(e) >= 25
    assert errors[True] < 0.9 * errors[False], errors


def test_a_box_without_detections_stays_and_bad_arguments_are_named(fitted):
    refiner, _ = fitted
    pc, truth = _scenes(5, 1)[0]
    boxes = np.array([[-15.0, 8.0, 4.5, 1.8, 0.4], truth[0] + np.array([0.3, -0.2, 0.0, 0.0, 0.05])])
    out = refiner.refine(pc, boxes, np.array([0.9, 0.9]))
    np.testing.assert_array_equal(out[0], boxes[0])  # nothing there: the head's bias alone would move it
    assert not np.array_equal(out[1], boxes[1])
    with pytest.raises(ValueError, match="scores"):
        refiner.refine(pc, boxes, np.array([0.9]))
    frames = [(pc, truth)]
    for kw, err in ((dict(batch_size=0), ValueError), (dict(epochs=1.5), ValueError), (dict(turn_weight=-1.0), ValueError),
                    (dict(seed=-1), ValueError), (dict(config={}), TypeError), (dict(jitter=None), TypeError)):
        kw = {"seed": 0, **kw}
        with pytest.raises(err, match=next(k for k in kw if k != "seed") if len(kw) > 1 else "seed"):
            fit_box_refiner(frames, **kw)
    for kw in (dict(copies=0), dict(flip_p=1.5), dict(shift_m=-0.1)):
        with pytest.raises(ValueError, match=next(iter(kw))):
            RefinerJitter(**kw)
    # numpy scalars are stored as plain numbers (a checkpoint must load with weights_only=True)
    cfg = RefinerConfig(max_points=np.int64(64), margin_m=np.float32(0.5))
    assert type(cfg.max_points) is int and type(cfg.margin_m) is float


def test_a_corrupt_refiner_entry_is_a_checkpoint_error(tmp_path):
    from perception.complexyolo.checkpoint import CheckpointError, save_checkpoint

    ck = load_checkpoint(pretrained_path("rdl"))
    payload = {k: v for k, v in ck.items() if k not in ("format", "format_version")}
    payload["refiner_config"] = {**payload["refiner_config"], "hidden": 7}  # weights of another width
    bad = save_checkpoint(tmp_path / "bad.pt", payload)
    with pytest.raises(CheckpointError, match="box refiner"):
        ComplexYOLODetector.from_checkpoint(bad)
