"""ComplexYOLO training, checkpoints, velocity MLP, detector and CLI (small preset, 128 x 128)."""

import math

import numpy as np
import pytest
import torch

from perception.bev import BEVConfig
from perception.complexyolo import ComplexYOLODetector
from perception.complexyolo.checkpoint import (
    CheckpointError,
    load_checkpoint,
    save_checkpoint,
)
from perception.complexyolo.config import ModelConfig, preset
from perception.complexyolo.data import Sample, make_batch
from perception.complexyolo.detector import DetectConfig, bev_to_dict
from perception.complexyolo.loss import yolo_loss
from perception.complexyolo.model import ComplexYOLO
from perception.complexyolo.train import TrainOptions, match_metrics, train
from perception.complexyolo.velocity import (
    SpeedAugmentation,
    VelocityMLP,
    VelocityTrainingSet,
    fit_velocity_mlp,
    mean_doppler_in_boxes,
    velocity_training_set,
)
from perception.radar import RadarSimulator, VehicleTarget
from perception.sensors import RDL
from perception.types import ObjectEstimate, Perceiver, PointCloud
from precrash_cli.main import main

BEV = BEVConfig(size=(128, 128))


pytestmark = pytest.mark.usefixtures("torch_one_thread")


@pytest.fixture(scope="module")
def samples():
    sim = RadarSimulator(RDL, fidelity="detection", seed=0)
    rng = np.random.default_rng(0)
    out = []
    for k in range(8):
        x, y, h = rng.uniform(4, 15), rng.uniform(-5, 5), rng.uniform(-math.pi, math.pi)
        v = VehicleTarget(x=x, y=y, heading=h, speed=20 / 3.6)
        pc = sim.scan([v], t=0.03 * k)
        out.append(Sample(pc, np.array([[x, y, v.length, v.width, h]]), np.array([v.speed])))
    return out


def test_loss_falls_when_overfitting_eight_frames(samples):
    torch.manual_seed(0)
    cfg = preset("small")
    model = ComplexYOLO(cfg).to(memory_format=torch.channels_last)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    x, targets = make_batch(samples, BEV, 3)
    losses = []
    for _ in range(30):
        loss, parts = yolo_loss(model(x), targets, cfg.anchors, BEV)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert losses[-1] < 0.5 * losses[0]
    assert set(parts) == {"box", "angle", "obj", "noobj"}


def _options(**kw):
    base = dict(epochs=1, image_size=128, batch_size=4, val_frames=0, mirror_p=0.5, max_rotation_deg=3.0)
    base.update(kw)
    return TrainOptions(**base)


def test_resume_continues_bit_for_bit(samples, tmp_path):
    quiet = dict(progress=False, log=lambda s: None, samples=(samples, samples[:2]))
    train("-", tmp_path / "a.pt", _options(epochs=2), **quiet)
    train("-", tmp_path / "b.pt", _options(epochs=1), **quiet)
    train("-", tmp_path / "b.pt", _options(epochs=2), resume=tmp_path / "b.pt", **quiet)
    a, b = load_checkpoint(tmp_path / "a.pt"), load_checkpoint(tmp_path / "b.pt")
    assert b["train"]["epoch"] == 2 and len(b["train"]["history"]) == 2
    for k in a["model"]:
        torch.testing.assert_close(a["model"][k], b["model"][k], rtol=0, atol=0)
    assert "val_fn" in a["train"]["history"][-1]  # validation ran on the last epoch


def test_bf16_training_learns_and_is_reproducible(samples, tmp_path):
    quiet = dict(progress=False, log=lambda s: None, samples=(samples, samples[:2]))
    train("-", tmp_path / "a.pt", _options(epochs=3, bf16=True), **quiet)
    train("-", tmp_path / "b.pt", _options(epochs=3, bf16=True), **quiet)
    train("-", tmp_path / "f.pt", _options(epochs=1), **quiet)
    a, b, f = (load_checkpoint(tmp_path / n) for n in ("a.pt", "b.pt", "f.pt"))
    for k in a["model"]:
        assert a["model"][k].dtype == f["model"][k].dtype  # the weights stay float32
        torch.testing.assert_close(a["model"][k], b["model"][k], rtol=0, atol=0)
    losses = [h["train_loss"] for h in a["train"]["history"]]
    assert losses[-1] < losses[0]
    # autocast is really on: the first epoch's loss differs from the float32 run's
    assert losses[0] != f["train"]["history"][0]["train_loss"]
    assert a["train"]["options"]["bf16"] is True


def test_checkpoint_round_trip_gives_the_same_detector(samples, tmp_path):
    torch.manual_seed(1)
    cfg = preset("small")
    model = ComplexYOLO(cfg).eval()
    vel = VelocityMLP()
    path = save_checkpoint(tmp_path / "ck.pt", {
        "model_config": cfg.to_dict(), "bev": bev_to_dict(BEV), "dilation": 3, "model": model.state_dict(),
        "velocity": vel.state_dict(), "detect": {"score_threshold": 0.005, "nms_iou": 0.1, "max_candidates": 8}})
    det = ComplexYOLODetector.from_checkpoint(path)
    assert isinstance(det, Perceiver)
    assert det.bev == BEV and det.dilation == 3 and det.detect == DetectConfig(0.005, 0.1, 8)
    ref = ComplexYOLODetector(model, vel, BEV, 3, DetectConfig(0.005, 0.1, 8))
    b1, _s1, v1 = det.boxes(samples[0].pc)
    b2, _s2, v2 = ref.boxes(samples[0].pc)
    assert b1.shape[0] > 0
    np.testing.assert_array_equal(b1, b2)
    np.testing.assert_array_equal(v1, v2)
    est = det.update(samples[0].pc, 0.0)
    assert all(isinstance(e, ObjectEstimate) for e in est) and len(est) == b1.shape[0]
    assert est[0].vx == pytest.approx(est[0].speed * math.cos(est[0].heading))
    assert ComplexYOLODetector.from_checkpoint(path, dilation=1).dilation == 1


def test_corrupt_or_foreign_checkpoints_give_clear_errors(tmp_path, samples, monkeypatch):
    train("-", tmp_path / "ok.pt", _options(), progress=False, log=lambda s: None, samples=(samples, []))
    raw = (tmp_path / "ok.pt").read_bytes()
    (tmp_path / "cut.pt").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(CheckpointError, match="cut.pt"):
        ComplexYOLODetector.from_checkpoint(tmp_path / "cut.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint at all")
    with pytest.raises(CheckpointError, match="junk.pt"):
        load_checkpoint(tmp_path / "junk.pt")
    torch.save({"format": "other"}, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="format"):
        load_checkpoint(tmp_path / "other.pt")
    data = load_checkpoint(tmp_path / "ok.pt")
    data["format_version"] = 99
    torch.save(data, tmp_path / "new.pt")
    with pytest.raises(CheckpointError, match="newer"):
        load_checkpoint(tmp_path / "new.pt")
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "missing.pt")
    import perception.complexyolo.detector as detmod

    monkeypatch.setattr(detmod, "WEIGHTS_DIR", tmp_path / "weights")
    with pytest.raises(FileNotFoundError, match="train-detector"):
        ComplexYOLODetector.from_pretrained("rdl")
    with pytest.raises(ValueError, match="rdl"):
        ComplexYOLODetector.from_pretrained("lidar")


@pytest.mark.parametrize("edit, match", [
    (lambda p: p["model_config"].update(width=0.25), "detector weights do not fit its architecture: .*size mismatch for stem"),
    (lambda p: p["velocity"].pop(next(iter(p["velocity"]))), "velocity MLP weights do not fit .*Missing key"),
    (lambda p: p.update(model_config="hello"), "model_config must be a dict, got str"),
    (lambda p: p["model_config"].update(anchors="x"), "model_config: "),
    (lambda p: p["bev"].update(size=[1_000_000, 1_000_000]), r"bev\['size'\] must be two ints in \[8, 4096\]"),
    (lambda p: p["bev"].update(roi=[40.0, float("nan")]), r"bev\['roi'\]"),
    (lambda p: p["bev"].update(rcs_range=[20.0, -60.0]), r"bev\['rcs_range'\] must be"),
    (lambda p: p.update(dilation=10**9), "dilation must be an odd int"),
    (lambda p: p.update(dilation=True), "dilation must be an odd int"),
    (lambda p: p.update(detect=[1]), "detect must be a dict"),
])
def test_checkpoints_with_wrong_shapes_or_geometry_give_checkpoint_errors(tmp_path, edit, match):
    import copy

    from perception.complexyolo.checkpoint import save_checkpoint
    from perception.complexyolo.detector import pretrained_path

    ck = load_checkpoint(pretrained_path("rdl"))
    payload = copy.deepcopy({k: v for k, v in ck.items() if k not in ("format", "format_version")})
    edit(payload)
    path = save_checkpoint(tmp_path / "edited.pt", payload)
    with pytest.raises(CheckpointError, match="edited.pt: (the )?" + match):
        ComplexYOLODetector.from_checkpoint(path)


def test_variant_hook_is_applied_before_projection(samples):
    seen = []

    def drop_all(pc):
        seen.append(len(pc))
        return PointCloud.empty(pc.t)

    det = ComplexYOLODetector(ComplexYOLO(preset("small")), VelocityMLP(), BEV, 3, DetectConfig(0.5), variant=drop_all)
    det.update(samples[0].pc, 0.0)
    assert seen == [len(samples[0].pc)]
    with pytest.raises(ValueError, match="variant"):
        ComplexYOLODetector(ComplexYOLO(preset("small")), VelocityMLP(), BEV, 3, variant="lidar")


def test_mean_doppler_in_boxes_matches_brute_force():
    rng = np.random.default_rng(2)
    pc = PointCloud.from_fields(x=rng.uniform(0, 10, 400), y=rng.uniform(-5, 5, 400), doppler=rng.normal(0, 3, 400))
    boxes = np.array([[5.0, 0.0, 4.0, 2.0, 0.5], [2.0, -3.0, 3.0, 1.0, -1.0], [30.0, 0.0, 1.0, 1.0, 0.0]])
    mean, count = mean_doppler_in_boxes(pc, boxes, margin=0.2)
    for b, m, c in zip(boxes, mean, count):
        sel = [i for i in range(len(pc)) if
               abs((pc.x[i] - b[0]) * math.cos(b[4]) + (pc.y[i] - b[1]) * math.sin(b[4])) <= b[2] / 2 + 0.2
               and abs(-(pc.x[i] - b[0]) * math.sin(b[4]) + (pc.y[i] - b[1]) * math.cos(b[4])) <= b[3] / 2 + 0.2]
        assert c == len(sel)
        assert m == pytest.approx(np.mean(pc.doppler[sel]) if sel else 0.0)


def test_velocity_mlp_learns_speed_from_doppler_and_geometry():
    rng = np.random.default_rng(3)
    n = 600
    x, y = rng.uniform(3, 18, n), rng.uniform(-8, 8, n)
    az = np.arctan2(y, x)
    h = az + np.pi + rng.uniform(-1.0, 1.0, n)  # approaching, up to 57 deg off the line of sight
    speed = rng.uniform(2, 8, n)
    doppler = speed * np.cos(h - az)  # radial component, positive receding
    feats = np.stack([x / 20, y / 20, np.cos(h), np.sin(h), doppler / 10], 1)
    model, rmse = fit_velocity_mlp(feats[:500], speed[:500], seed=0, epochs=60, batch_size=50)
    with torch.no_grad():
        pred = model(torch.tensor(feats[500:], dtype=torch.float32)).numpy()
    base = np.sqrt(np.mean((speed[500:] - speed[:500].mean()) ** 2))
    assert np.sqrt(np.mean((pred - speed[500:]) ** 2)) < 0.35 * base  # 0.24 measured
    _model2, rmse2 = fit_velocity_mlp(feats[:500], speed[:500], seed=0, epochs=60, batch_size=50)
    assert rmse2 == rmse


def _scenes(sim, rng, n, kmh):
    """(pc, truth box (1, 5), speed (1,)) of one simulated car per frame, random pose, `kmh` km/h."""
    out = []
    for _ in range(n):
        x, y = rng.uniform(5, 16), rng.uniform(-5, 5)
        h = math.atan2(y, x) + math.pi + rng.uniform(-1.0, 1.0)  # approaching, off the line of sight
        car = VehicleTarget(x=x, y=y, heading=h, speed=kmh / 3.6)
        out.append((sim.scan([car], t=0.0), np.array([[x, y, car.length, car.width, h]]), np.array([kmh / 3.6])))
    return out


def test_speed_augmentation_teaches_speeds_the_recordings_lack():
    # a catalogue of 20 km/h cars only (as paper-rdl): the plain MLP answers ~20 km/h whatever the
    # Doppler; scaling each box's Doppler with a redrawn speed (rigid body and rolling wheels) and
    # aliasing it as the RDL does makes it follow cars simulated at other speeds
    sim = RadarSimulator(RDL, fidelity="detection", seed=5)
    rng = np.random.default_rng(5)
    data = velocity_training_set(_scenes(sim, rng, 150, 20.0))
    assert data.det_box.size > 50 * data.speeds.size  # the detections of every box are kept
    plain, _ = fit_velocity_mlp(data, None, seed=0, epochs=200, batch_size=16)
    aug = SpeedAugmentation.for_sensor(RDL)
    # up to where the wheel tops (2x the speed) reach the RDL's unambiguous velocity: 29 km/h
    assert aug.v_unambiguous == pytest.approx(RDL.max_unambiguous_velocity_mps)
    assert aug.max_speed == pytest.approx(0.5 * RDL.max_unambiguous_velocity_mps)
    taught, _ = fit_velocity_mlp(data, None, seed=0, epochs=200, batch_size=16, augment=aug)
    for kmh in (6.0, 12.0, 27.0):
        test = _scenes(sim, rng, 30, kmh)
        err_plain = np.median([abs(plain.predict(pc, b)[0] * 3.6 - kmh) for pc, b, _ in test])
        err_taught = np.median([abs(taught.predict(pc, b)[0] * 3.6 - kmh) for pc, b, _ in test])
        assert err_taught < 2.5, (kmh, err_taught)
        assert err_plain > 2 * err_taught, (kmh, err_plain, err_taught)


def test_speed_augmentation_scales_and_aliases_each_detection():
    data = VelocityTrainingSet(features=np.zeros((2, 5), np.float32), speeds=np.array([5.0, 0.1]),
                               det_box=np.array([0, 0, 1]), det_doppler=np.array([-4.0, -6.0, 0.05]))
    aug = SpeedAugmentation(max_speed=20.0, v_unambiguous=16.0)
    feats, speeds = aug.draw(data, np.random.default_rng(0))
    k = speeds[0] / 5.0
    wrapped = (np.array([-4.0, -6.0]) * k + 16.0) % 32.0 - 16.0
    assert feats[0, 4] == pytest.approx(wrapped.mean() / 10.0, rel=1e-6)
    assert speeds[1] == 0.1 and feats[1, 4] == pytest.approx(0.005)  # too slow to scale: kept
    with pytest.raises(ValueError, match="VelocityTrainingSet"):
        fit_velocity_mlp(np.zeros((2, 5)), np.zeros(2), seed=0, augment=aug)
    with pytest.raises(ValueError, match="max_speed"):
        SpeedAugmentation(max_speed=0.0)


def test_match_metrics_simple_rule():
    t = [np.array([[5.0, 1.0, 4.5, 1.8, 0.0]]), np.array([[10.0, 0.0, 4.5, 1.8, 3.0]]), np.zeros((0, 5))]
    e = [np.array([[5.1, 0.8, 4.5, 1.8, 0.1], [9.0, 9.0, 4, 2, 0]]), np.array([[13.0, 0.0, 4.5, 1.8, 3.0]]),
         np.array([[1.0, 1.0, 4, 2, 0]])]
    m = match_metrics(t, [np.array([5.0]), np.array([5.0]), np.zeros(0)], e,
                      [np.array([5.5, 1.0]), np.array([5.0]), np.array([1.0])])
    assert m["fn"] == 1 and m["gt"] == 2 and m["fp"] == 3
    assert m["rmse_x_m"] == pytest.approx(0.1) and m["rmse_y_m"] == pytest.approx(0.2)
    assert m["rmse_heading_deg"] == pytest.approx(math.degrees(0.1)) and m["rmse_speed_kmh"] == pytest.approx(1.8)


def test_cli_train_detector(tmp_path, samples, capsys):
    from perception.datasets.h5 import Run, truth_from_states, write_runs
    from perception.types import VehicleState
    runs = []
    for rid, split in ((0, "train"), (1, "test")):
        chunk = samples[4 * rid: 4 * rid + 4]
        frames = [PointCloud(s.pc.data, 0.03 * i) for i, s in enumerate(chunk)]
        states = [VehicleState(*s.boxes[0, :2], s.boxes[0, 4], s.speeds[0], *s.boxes[0, 2:4]) for s in chunk]
        truth, valid = truth_from_states(states)
        runs.append(Run(rid, "passing", rid, {}, split, np.array([f.t for f in frames]), frames, truth, valid))
    write_runs(tmp_path / "d.h5", runs, "rdl", "detection")
    out = tmp_path / "ck.pt"
    assert main(["train-detector", "--data", str(tmp_path / "d.h5"), "--epochs", "1", "--out", str(out),
                 "--batch-size", "4", "--threads", "1", "--no-progress", "--sparse-body-p", "0.5"]) == 0
    text = capsys.readouterr().out
    assert "validation after epoch 1" in text and "FN" in text
    det = ComplexYOLODetector.from_checkpoint(out)
    assert det.bev == BEVConfig() and det.dilation == 3
    assert load_checkpoint(out)["train"]["options"]["sparse_body_p"] == 0.5
    with pytest.raises(SystemExit, match="train-detector"):
        main(["train-detector", "--data", str(tmp_path / "nope.h5"), "--epochs", "1", "--out", str(out)])
    with pytest.raises(SystemExit, match="sparse_body_min_keep"):
        main(["train-detector", "--data", str(tmp_path / "d.h5"), "--epochs", "1", "--out", str(out),
              "--sparse-body-min-keep", "2"])


def test_batchnorm_folding_keeps_the_outputs():
    torch.manual_seed(2)
    model = ComplexYOLO(preset("small"))
    x = torch.randn(2, 3, 64, 64)
    with torch.no_grad():
        for _ in range(3):
            model(x)  # non-trivial running statistics
    model.eval()
    with torch.no_grad():
        ref = model(x)
        import copy

        got = copy.deepcopy(model).fuse_batchnorm()(x)
    for a, b in zip(ref, got):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-4)
    with pytest.raises(RuntimeError, match="eval"):
        ComplexYOLO(preset("small")).fuse_batchnorm()


def test_inference_layout_keeps_the_outputs_and_sets_the_formats():
    """NCHW early layers, channels_last later ones: the same outputs to float32 rounding, from inputs in
    either format; the detector's model is in that layout."""
    torch.manual_seed(3)
    model = ComplexYOLO(preset("small")).eval().fuse_batchnorm()
    x = torch.randn(2, 3, 96, 96)
    with torch.no_grad():
        ref = model(x)
        fast = model.inference_layout()
        for inp in (x, x.contiguous(memory_format=torch.channels_last)):
            for a, b in zip(ref, fast(inp)):
                torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)
    assert fast.inference_ready
    assert fast.stage2.down[0].weight.is_contiguous() and not fast.stage2.down[0].weight.is_contiguous(
        memory_format=torch.channels_last)
    assert fast.stage3.down[0].weight.is_contiguous(memory_format=torch.channels_last)
    det = ComplexYOLODetector(ComplexYOLO(preset("small")), VelocityMLP(), BEVConfig(), 3)
    assert det.model.inference_ready and det.model.layout == (torch.contiguous_format, torch.channels_last)


def test_cli_bench_detector_prints_ratios(capsys):
    assert main(["bench", "detector", "--repeats", "1", "--train-steps", "1", "--no-paper"]) == 0
    text = capsys.readouterr().out
    assert "baseline: one 3->16 3x3 conv" in text and "small preset, channels_last" in text
    assert "frames/s" in text and "paper preset" not in text
    assert "bfloat16 autocast" in text and "DetectConfig(bf16=True)" in text
    assert "with 2-view TTA" in text and "with 6-view TTA" in text and "with 10-view TTA" in text
    assert "box refiner, one car" in text and "averaged with its mirror image" in text
    assert "in the inference layout" in text and "on the car frame (sparse to stage 3)" in text
    assert "shipped rdl weights, mirror_tta_near, car ahead" in text and "a car beside the sensor" in text


def test_cosine_learning_rate_schedule():
    o = TrainOptions(epochs=5, lr=1e-3, lr_schedule="cosine", lr_min_ratio=0.1)
    assert o.lr_at(1) == pytest.approx(1e-3) and o.lr_at(5) == pytest.approx(1e-4)
    assert o.lr_at(3) == pytest.approx(1e-4 + 0.9e-3 * 0.5)  # half way: cos(pi/2) = 0
    lrs = [o.lr_at(e) for e in range(1, 6)]
    assert all(a > b for a, b in zip(lrs, lrs[1:]))
    assert TrainOptions(epochs=5).lr_at(4) == 1e-3
    with pytest.raises(ValueError, match="lr_schedule"):
        TrainOptions(lr_schedule="step")
    with pytest.raises(ValueError, match="lr_min_ratio"):
        TrainOptions(lr_min_ratio=0.0)


def test_best_checkpoint_and_exported_weights(samples, tmp_path, monkeypatch):
    import perception.complexyolo.train as trainmod
    from perception.complexyolo.checkpoint import MAX_SHIPPED_BYTES, export_weights
    from perception.complexyolo.train import best_path

    # scripted validation results (the selection rule is under test, not the model)
    scripted = iter([(0.5, 0.3, 0.1), (0.2, 0.2, 0.1), (0.3, 0.3, 0.0), (0.25, 0.25, 0.0)])

    def scripted_eval(*_a, **_k):
        x, y, fn = next(scripted)
        return {"rmse_x_m": x, "rmse_y_m": y, "rmse_heading_deg": 1.0, "rmse_speed_kmh": 1.0,
                "fn": 0, "fp": 0, "gt": 10, "fn_rate": fn}

    monkeypatch.setattr(trainmod, "evaluate_samples", scripted_eval)
    out = tmp_path / "run.pt"
    quiet = dict(progress=False, log=lambda s: None, samples=(samples, samples[:2]))
    train("-", out, _options(epochs=3, lr_schedule="cosine"), **quiet)
    ck = load_checkpoint(out)
    assert [h["lr"] for h in ck["train"]["history"]] == pytest.approx([1e-3, 1e-3 * (0.05 + 0.95 * 0.5), 5e-5])
    assert load_checkpoint(best_path(out))["train"]["epoch"] == 2  # score 0.5 < 0.6 < 0.9
    assert ck["train"]["best"]["epoch"] == 2 and ck["train"]["best"]["score"] == pytest.approx(0.5)
    train("-", out, _options(epochs=4, lr_schedule="cosine"), resume=out, **quiet)  # epoch 4 scores 0.5: no gain
    assert load_checkpoint(best_path(out))["train"]["epoch"] == 2
    path, size = export_weights(out, tmp_path / "w" / "rdl.pt")
    assert size == path.stat().st_size < out.stat().st_size and size < MAX_SHIPPED_BYTES
    shipped, ck = load_checkpoint(path), load_checkpoint(out)
    assert "optimizer" not in shipped["train"] and shipped["train"]["epoch"] == 4
    for k in ck["model"]:
        torch.testing.assert_close(shipped["model"][k], ck["model"][k], rtol=0, atol=0)
    ComplexYOLODetector.from_checkpoint(path)  # loads as a detector
    with pytest.raises(CheckpointError, match="shipped"):
        train("-", tmp_path / "again.pt", _options(epochs=5), resume=path, **quiet)


def test_selection_score_and_refit_on_resume(samples, tmp_path):
    from perception.complexyolo.train import selection_score

    assert selection_score({"val_rmse_x_m": 0.1, "val_rmse_y_m": 0.2, "val_fn_rate": 0.05}) == pytest.approx(0.35)
    assert selection_score({"train_loss": 1.0}) == float("inf")
    quiet = dict(progress=False, log=lambda s: None)
    train("-", tmp_path / "a.pt", _options(), samples=(samples, []), **quiet)
    slow = [Sample(s.pc, s.boxes, s.speeds * 0.25) for s in samples]  # other data: other speeds
    train("-", tmp_path / "a.pt", _options(epochs=2, refit_velocity=True), resume=tmp_path / "a.pt",
          samples=(slow, []), **quiet)
    vel = VelocityMLP()
    vel.load_state_dict(load_checkpoint(tmp_path / "a.pt")["velocity"])
    pred = vel.predict(samples[0].pc, samples[0].boxes)
    assert abs(pred[0] - slow[0].speeds[0]) < abs(pred[0] - samples[0].speeds[0])


def test_validation_on_multi_sensor_srr_frames_uses_the_data_sensor(tmp_path):
    """Training on an SRR recording validates with the set-up's mount yaws (the heading check needs them
    for a cloud of four sensors); without the sensor that check refuses the cloud."""
    from perception.complexyolo.detector import detect_frames
    from perception.datasets.h5 import Run, truth_from_states, write_runs
    from perception.sensors import SRR
    from perception.types import VehicleState

    sim = RadarSimulator(SRR, fidelity="detection", seed=1)
    frames, states = [], []
    for k in range(6):
        v = VehicleTarget(x=9.0 - 0.3 * k, y=-2.5, heading=math.pi, speed=5.0, object_id=1)
        frames.append(sim.scan([v], t=0.05 * k))
        states.append(VehicleState(v.x, v.y, v.heading, v.speed, v.length, v.width, object_id=1))
    truth, valid = truth_from_states(states)
    times = np.array([f.t for f in frames])
    runs = [Run(i, "passing", i, {}, split, times, frames, truth, valid) for i, split in ((0, "train"), (1, "test"))]
    path = tmp_path / "srr.h5"
    assert write_runs(path, runs, sensor="srr", fidelity="detection") == 2
    val = train(path, tmp_path / "srr.pt", _options(val_frames=0), progress=False, log=lambda s: None)
    assert math.isfinite(val["history"][-1]["val_fn_rate"])
    model = load_checkpoint(tmp_path / "srr.pt")
    assert model["dilation"] == 3
    # the same frames without the sensor: the heading check cannot place the four mounts
    assert len({int(s) for f in frames for s in f.sensor}) > 1
    with pytest.raises(ValueError, match="sensor"):
        det = ComplexYOLODetector.from_checkpoint(tmp_path / "srr.pt", detect=DetectConfig(score_threshold=1e-3))
        detect_frames(det.model, det.velocity, frames, det.bev, 3, det.detect)


def test_init_from_exported_weights_starts_a_new_run(samples, tmp_path):
    from perception.complexyolo.checkpoint import export_weights

    quiet = dict(progress=False, log=lambda s: None, samples=(samples, samples[:2]))
    train("-", tmp_path / "a.pt", _options(epochs=2), **quiet)
    weights, _ = export_weights(tmp_path / "a.pt", tmp_path / "w.pt")
    # a vanishing learning rate: the new run's parameters are the initial weights
    train("-", tmp_path / "b.pt", _options(epochs=1, lr=1e-12, seed=1), init=weights, **quiet)
    a, b = load_checkpoint(weights), load_checkpoint(tmp_path / "b.pt")
    assert b["train"]["epoch"] == 1 and len(b["train"]["history"]) == 1  # epoch 1, own history
    assert b["model_config"] == a["model_config"]
    model = ComplexYOLO(ModelConfig.from_dict(a["model_config"]))
    for name, _ in model.named_parameters():
        torch.testing.assert_close(b["model"][name], a["model"][name], rtol=0, atol=1e-9)
    for k in a["velocity"]:
        torch.testing.assert_close(b["velocity"][k], a["velocity"][k], rtol=0, atol=0)
    with pytest.raises(ValueError, match="dilation 3"):
        train("-", tmp_path / "c.pt", _options(dilation=1), init=weights, **quiet)
    with pytest.raises(ValueError, match="not both"):
        train("-", tmp_path / "c.pt", _options(), init=weights, resume=tmp_path / "a.pt", **quiet)


def _one_car(x, y, heading, seed, speed=5.0):
    sim = RadarSimulator(RDL, "detection", seed=seed)
    car = VehicleTarget(x, y, heading, speed)
    return Sample(sim.scan([car]), np.array([[x, y, car.length, car.width, heading]]), np.array([speed]))


def test_paste_adds_the_donor_car_and_applies_occlusion():
    from perception.complexyolo.data import Augment, augment, paste

    base, far = _one_car(15.0, 0.0, math.pi, 1), _one_car(10.0, 6.0, math.pi / 2, 2)
    out = paste(base, far)
    assert out.boxes.shape == (2, 5) and np.array_equal(out.boxes[1], far.boxes[0])
    np.testing.assert_array_equal(out.speeds, [5.0, 5.0])
    pasted = out.pc.object_id == 1
    assert pasted.sum() == (far.pc.object_id >= 0).sum()  # its car, not its clutter
    assert (out.pc.object_id == 0).sum() == (base.pc.object_id == 0).sum()  # nothing in between: all kept
    assert paste(base, _one_car(16.0, 1.0, 0.0, 3)) is None  # would overlap
    assert paste(base, Sample(far.pc, np.zeros((0, 5)), np.zeros(0))) is None  # no car to paste
    # a car pasted between the sensor and the frame's car hides it
    front = paste(base, _one_car(8.0, 0.0, math.pi, 4))
    kept, before = (front.pc.object_id == 0).sum(), (base.pc.object_id == 0).sum()
    assert before > 30 and kept < 0.1 * before
    assert (front.pc.object_id == 1).sum() == (_one_car(8.0, 0.0, math.pi, 4).pc.object_id >= 0).sum()
    # through augment: always with paste_p=1, never with 0 (and then no random draw is spent on it)
    rng = np.random.default_rng(0)
    assert augment(base, rng, Augment(mirror_p=0.0, max_rotation_deg=0.0, paste_p=1.0), [far]).boxes.shape[0] == 2
    a = augment(base, np.random.default_rng(5), Augment(paste_p=0.0), [far])
    b = augment(base, np.random.default_rng(5), Augment(paste_p=0.0))
    assert a.boxes.shape[0] == 1 and np.array_equal(a.boxes, b.boxes)
    with pytest.raises(ValueError, match="paste_p"):
        Augment(paste_p=1.5)
    with pytest.raises(ValueError, match="paste_p"):
        TrainOptions(paste_p=-0.1)


def test_sparse_body_augmentation_thins_the_body_only_and_keeps_the_box():
    from perception.complexyolo.data import Augment, augment
    from perception.types import Part

    base = _one_car(6.0, 3.0, math.pi / 2, 7)
    body = base.pc.part == Part.BODY
    assert body.sum() > 20
    off = Augment(mirror_p=0.0, max_rotation_deg=0.0)
    thin = Augment(mirror_p=0.0, max_rotation_deg=0.0, sparse_body_p=1.0, sparse_body_min_keep=0.0)
    ref = augment(base, np.random.default_rng(0), off).pc.data  # the identity view (azimuths recomputed)
    assert len(ref) == len(base.pc)
    shares = []
    for seed in range(40):
        out = augment(base, np.random.default_rng(seed), thin)
        np.testing.assert_array_equal(out.boxes, base.boxes)
        # every other detection stays, in order
        np.testing.assert_array_equal(out.pc.data[out.pc.part != Part.BODY], ref[~body])
        shares.append(np.sum(out.pc.part == Part.BODY) / body.sum())
    # the kept share is uniform in [0, 1]: mean 1/2, sd of the mean of 40 ~ 0.046
    assert 0.35 < np.mean(shares) < 0.65 and min(shares) < 0.2 and max(shares) > 0.8
    # with p = 0 no draw is spent: the other augmentations see the same random numbers
    a = augment(base, np.random.default_rng(9), Augment(sparse_body_p=0.0))
    b = augment(base, np.random.default_rng(9), Augment())
    np.testing.assert_array_equal(a.pc.data, b.pc.data)
    with pytest.raises(ValueError, match="sparse_body_min_keep"):
        Augment(sparse_body_min_keep=1.5)
    with pytest.raises(ValueError, match="sparse_body_p"):
        TrainOptions(sparse_body_p=2.0)


def test_cli_refit_velocity_replaces_only_the_velocity_mlp(samples, tmp_path, capsys):
    from perception.complexyolo.detector import pretrained_path
    from perception.datasets.h5 import Run, truth_from_states, write_runs
    from perception.types import VehicleState

    frames = [s.pc for s in samples]
    truth, valid = truth_from_states([VehicleState(*s.boxes[0, :2], s.boxes[0, 4], s.speeds[0], *s.boxes[0, 2:4])
                                      for s in samples])
    times = np.array([f.t for f in frames])
    path = tmp_path / "rdl.h5"
    write_runs(path, [Run(0, "passing", 0, {}, "train", times, frames, truth, valid)], "rdl", "detection")
    out = tmp_path / "refit.pt"
    assert main(["refit-velocity", "--weights", "rdl", "--data", str(path), "--out", str(out)]) == 0
    assert "wrote" in capsys.readouterr().out
    old, new = load_checkpoint(pretrained_path("rdl")), load_checkpoint(out)
    for k in old["model"]:
        torch.testing.assert_close(new["model"][k], old["model"][k], rtol=0, atol=0)
    assert any(not torch.equal(new["velocity"][k], old["velocity"][k]) for k in old["velocity"])
    assert new["velocity_refit"] == {"data": str(path), "seed": 0, "speed_augment": True}
    ComplexYOLODetector.from_checkpoint(out)  # loads as a detector
    # several recordings pool their train runs: the same runs twice fit another MLP than once
    path2 = tmp_path / "rdl2.h5"
    write_runs(path2, [Run(1, "passing", 1, {}, "train", times, frames, truth, valid)], "rdl", "detection")
    out2 = tmp_path / "refit2.pt"
    assert main(["refit-velocity", "--weights", "rdl", "--data", str(path), str(path2), "--out", str(out2)]) == 0
    both = load_checkpoint(out2)
    assert both["velocity_refit"]["data"] == f"{path}+{path2}"
    assert any(not torch.equal(both["velocity"][k], new["velocity"][k]) for k in new["velocity"])
    with pytest.raises(SystemExit, match="neither a file nor shipped"):
        main(["refit-velocity", "--weights", "nope", "--data", str(path), "--out", str(out)])
    with pytest.raises(SystemExit, match="refit-velocity"):
        main(["refit-velocity", "--weights", "rdl", "--data", str(tmp_path / "none.h5"), "--out", str(out)])


def test_training_pools_several_datasets_of_one_sensor(samples, tmp_path):
    from perception.datasets.h5 import Run, truth_from_states, write_runs
    from perception.types import VehicleState

    def runs_of(chunk, split, rid):
        frames = [s.pc for s in chunk]
        truth, valid = truth_from_states([VehicleState(*s.boxes[0, :2], s.boxes[0, 4], s.speeds[0],
                                                       *s.boxes[0, 2:4]) for s in chunk])
        return Run(rid, "passing", rid, {}, split, np.array([f.t for f in frames]), frames, truth, valid)

    a, b = tmp_path / "a.h5", tmp_path / "b.h5"
    write_runs(a, [runs_of(samples[:4], "train", 0)], "rdl", "detection")  # no test runs
    write_runs(b, [runs_of(samples[4:6], "train", 0), runs_of(samples[6:], "test", 1)], "rdl", "detection")
    out = tmp_path / "pooled.pt"
    result = train([a, b], out, _options(), progress=False, log=lambda s: None)
    last = result["history"][-1]
    assert last["val_gt"] == 2  # validation on b's test run
    assert load_checkpoint(out)["train"]["epoch"] == 1
    srr = tmp_path / "srr.h5"
    write_runs(srr, [runs_of(samples[:2], "train", 0)], "srr", "detection")
    with pytest.raises(ValueError, match="one sensor"):
        train([a, srr], tmp_path / "x.pt", _options(), progress=False, log=lambda s: None)


def test_training_samples_are_ego_compensated_like_evaluation(samples, tmp_path):
    from perception.complexyolo.data import load_samples
    from perception.datasets.h5 import Run, truth_from_states, write_runs
    from perception.types import VehicleState

    ve = 6.0
    frames, driving = [s.pc for s in samples], []
    for f in frames:
        d = f.data.copy()
        d["doppler"] -= ve * np.cos(d["azimuth"])  # what a radar driving at 6 m/s measures
        driving.append(PointCloud(d, f.t))
    truth, valid = truth_from_states([VehicleState(*s.boxes[0, :2], s.boxes[0, 4], s.speeds[0], *s.boxes[0, 2:4])
                                      for s in samples])
    times = np.array([f.t for f in frames])
    path = tmp_path / "moving.h5"
    write_runs(path, [Run(0, "sudden", 0, {}, "train", times, driving, truth, valid, np.tile([ve, 0.0, 0.0], (8, 1)))],
               "rdl", "detection")
    loaded = load_samples(path, "train", BEVConfig(size=(128, 128)))
    for got, want in zip(loaded, frames):
        np.testing.assert_allclose(got.pc.doppler, want.doppler, atol=1e-5)  # float32 storage
    with pytest.raises(TypeError, match="augment"):
        fit_velocity_mlp(velocity_training_set((s.pc, s.boxes, s.speeds) for s in samples), None, seed=0,
                         augment="yes")
    for bad in ({"max_speed": True}, {"v_unambiguous": "16"}, {"max_speed": float("inf")}):
        with pytest.raises(ValueError, match="max_speed|v_unambiguous"):
            SpeedAugmentation(**bad)


@pytest.mark.parametrize("act", ["leaky", "mish"])
def test_conv_layer_functional_forward_is_the_sequential_one(act):
    """`model.Conv` calls conv and activation functionally: the same values as running its three modules in
    turn, in training (BatchNorm on batch statistics) and in eval mode."""
    from perception.complexyolo.model import Conv

    torch.manual_seed(4)
    layer = Conv(3, 8, 3, 2, act)
    x = torch.randn(2, 3, 20, 20)
    for training in (True, False):
        layer.train(training)
        want = torch.nn.Sequential.forward(layer, x.clone())
        got = layer(x.clone())
        torch.testing.assert_close(got, want, rtol=0, atol=0)
