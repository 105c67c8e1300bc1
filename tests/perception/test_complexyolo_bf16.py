"""bfloat16 autocast inference (DetectConfig(bf16=True)) finds what float32 finds."""

import dataclasses
import math

import numpy as np

from perception.complexyolo import ComplexYOLODetector
from perception.radar import RadarSimulator, VehicleTarget
from perception.sensors import RDL


def test_bf16_inference_finds_the_car_where_float32_does():
    det = ComplexYOLODetector.from_pretrained("rdl")
    sim = RadarSimulator(RDL, "detection", seed=4)
    cars = [VehicleTarget(8.0, 2.5, math.pi, 20 / 3.6), VehicleTarget(11.0, -3.0, math.pi, 5.0, object_id=1)]
    frames = [sim.scan(cars, t=0.05 * i) for i in range(3)]
    fp32 = det.frames(frames)
    det.detect = dataclasses.replace(det.detect, bf16=True)
    bf16 = det.frames(frames)
    for (b32, _, v32), (b16, _, v16) in zip(fp32, bf16):
        assert len(b16) == len(b32) == 2
        for car in cars:
            i = int(np.argmin(np.hypot(b32[:, 0] - car.x, b32[:, 1] - car.y)))
            j = int(np.argmin(np.hypot(b16[:, 0] - car.x, b16[:, 1] - car.y)))
            assert math.hypot(b32[i, 0] - car.x, b32[i, 1] - car.y) < 0.5  # both find the truth
            assert math.hypot(b16[j, 0] - b32[i, 0], b16[j, 1] - b32[i, 1]) < 0.1
            dh = (b16[j, 4] - b32[i, 4] + math.pi) % (2 * math.pi) - math.pi
            assert abs(dh) < math.radians(3.0)
            assert abs(v16[j] - v32[i]) < 0.3
    # autocast is really on: the bfloat16 network answers slightly differently
    assert any(not np.array_equal(b16, b32) for (b32, _, _), (b16, _, _) in zip(fp32, bf16))


def test_from_checkpoint_loads_a_file_once_per_version(tmp_path):
    import shutil

    from perception.complexyolo.detector import pretrained_path

    path = shutil.copy(pretrained_path("rdl"), tmp_path / "w.pt")
    a = ComplexYOLODetector.from_checkpoint(path, seed=1)
    b = ComplexYOLODetector.from_checkpoint(path, variant="chassis", seed=2)
    assert a.model is b.model and a.velocity is b.velocity  # one folded network, shared
    assert (a.variant_name, b.variant_name) == ("native", "chassis")
    pc = RadarSimulator(RDL, "detection", seed=0).scan([VehicleTarget(8.0, 2.5, math.pi, 20 / 3.6)])
    before = a.boxes(pc)[0]
    import os

    os.utime(path, ns=(0, 0))  # a new file version is loaded again
    c = ComplexYOLODetector.from_checkpoint(path)
    assert c.model is not a.model
    np.testing.assert_array_equal(c.boxes(pc)[0], before)


def _mirror(pc):
    from perception.types import PointCloud

    d = pc.data.copy()
    d["y"], d["azimuth"] = -d["y"], -d["azimuth"]
    return PointCloud(d, pc.t)


def test_mirror_tta_makes_the_detector_mirror_equivariant():
    det = ComplexYOLODetector.from_pretrained("rdl")
    sim = RadarSimulator(RDL, "detection", seed=2)
    cars = [VehicleTarget(9.0, 2.0, math.pi - 0.2, 20 / 3.6), VehicleTarget(13.0, -4.0, math.pi, 5.0, object_id=1)]
    frames = [sim.scan(cars, t=0.05 * i) for i in range(4)]

    def mirrored_gap(config):
        det.detect = config
        worst = 0.0
        for (b, _, v), (bm, _, vm) in zip(det.frames(frames), det.frames([_mirror(pc) for pc in frames])):
            assert len(b) == len(bm)
            bm = bm[np.lexsort((bm[:, 1] * -1, bm[:, 0]))]
            b = b[np.lexsort((b[:, 1], b[:, 0]))]
            gap = np.abs(np.concatenate([b[:, 0] - bm[:, 0], b[:, 1] + bm[:, 1], b[:, 2:4].ravel() - bm[:, 2:4].ravel(),
                                         np.angle(np.exp(1j * (b[:, 4] + bm[:, 4])))]))
            worst = max(worst, float(gap.max(initial=0.0)))
        return worst

    plain = mirrored_gap(dataclasses.replace(det.detect, mirror_tta=False))
    tta = mirrored_gap(dataclasses.replace(det.detect, mirror_tta=True))
    assert tta < 1e-6 < plain  # the network alone is not equivariant; the merged views are
    boxes = det.frames(frames)[0][0]  # and the merged detector still finds both cars
    for car in cars:
        assert np.hypot(boxes[:, 0] - car.x, boxes[:, 1] - car.y).min() < 0.5


def test_merge_views_rule():
    from perception.complexyolo.detector import merge_views

    a = np.array([[10.0, 1.0, 4.4, 1.8, 0.1], [20.0, 0.0, 4.0, 2.0, 0.0]])
    b = np.array([[10.2, 1.2, 4.6, 1.8, 0.3], [5.0, 5.0, 4.0, 2.0, 1.0]])
    boxes, scores = merge_views(a, np.array([0.9, 0.5]), b, np.array([0.7, 0.9]), threshold=0.3)
    np.testing.assert_allclose(boxes[0], [10.1, 1.1, 4.5, 1.8, 0.2])  # the pair, averaged
    np.testing.assert_allclose(scores, [0.8, 0.45])  # then the unmatched (5, 5) at half score; (20, 0) is dropped
    np.testing.assert_allclose(boxes[1], b[1])
    flipped = b.copy()
    flipped[0, 4] = 0.1 + math.pi  # heading disagreement of 180 deg: the better-scored view's heading
    boxes, _ = merge_views(a, np.array([0.9, 0.5]), flipped, np.array([0.7, 0.9]), threshold=0.3)
    assert boxes[0, 4] == 0.1


def test_detector_scenes_benchmark_reports_recalls(capsys):
    from benchmarks.detector_scenes import main, scenes

    a = scenes(5)
    assert a == scenes(5)  # seeded
    assert all(math.hypot(p[0] - q[0], p[1] - q[1]) >= 6.0 for p, q in a)
    main(["--scenes", "3"])
    out = capsys.readouterr().out
    assert "one car" in out and "two cars" in out and "broadside" in out
    lines = out.splitlines()
    values = [float(line.split()[-4]) for line in lines if "of" in line and "cars" in line and "km/h" not in line]
    assert values and all(0.0 <= v <= 1.0 or math.isnan(v) for v in values)
    speeds = [float(line.split()[-4]) for line in lines if line.strip().startswith("cars at")]
    assert len(speeds) == 3 and all(v >= 0.0 or math.isnan(v) for v in speeds)
