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
