"""Views of a frame (mirror, rotation about the sensor) and test-time augmentation over them."""

import dataclasses
import math

import numpy as np
import pytest
import torch

from perception.complexyolo import ComplexYOLODetector, DetectConfig
from perception.complexyolo.views import (
    merge_views,
    unview_boxes,
    view_boxes,
    view_cloud,
)
from perception.radar import RadarSimulator, VehicleTarget
from perception.sensors import RDL


@pytest.fixture(scope="module")
def frames():
    sim = RadarSimulator(RDL, "detection", seed=2)
    cars = [VehicleTarget(9.0, 2.0, math.pi - 0.2, 20 / 3.6), VehicleTarget(13.0, -4.0, math.pi, 5.0, object_id=1)]
    return cars, [sim.scan(cars, t=0.05 * i) for i in range(4)]


@pytest.mark.parametrize("mirror, theta", [(False, 0.1), (True, -0.05), (True, 0.0)])
def test_a_view_keeps_range_and_doppler_and_turns_the_geometry(frames, mirror, theta):
    pc = frames[1][0]
    v = view_cloud(pc, mirror, theta)
    np.testing.assert_allclose(np.hypot(v.x, v.y), np.hypot(pc.x, pc.y), rtol=1e-12)
    assert np.array_equal(v.doppler, pc.doppler) and np.array_equal(v.range, pc.range)
    # the azimuth follows the moved points: it is still their bearing from the sensor
    np.testing.assert_allclose(np.angle(np.exp(1j * (v.azimuth - np.arctan2(v.y, v.x)))), 0.0, atol=1e-6)
    sign = -1.0 if mirror else 1.0
    np.testing.assert_allclose(np.angle(np.exp(1j * (v.azimuth - (sign * pc.azimuth + theta)))), 0.0, atol=1e-12)


def test_boxes_move_with_their_points_and_unview_undoes_view():
    rng = np.random.default_rng(0)
    boxes = np.column_stack([rng.uniform(-15, 15, (20, 2)), rng.uniform(1, 5, (20, 2)), rng.uniform(-3, 3, 20)])
    for mirror in (False, True):
        for theta in (0.0, 0.07, -0.3):
            b = view_boxes(boxes, mirror, theta)
            # the front of a box (centre + l/2 along the heading) lands on the front of the viewed box
            front = boxes[:, :2] + 0.5 * boxes[:, 2:3] * np.column_stack([np.cos(boxes[:, 4]), np.sin(boxes[:, 4])])
            y = -front[:, 1] if mirror else front[:, 1]
            moved = np.column_stack([np.cos(theta) * front[:, 0] - np.sin(theta) * y,
                                     np.sin(theta) * front[:, 0] + np.cos(theta) * y])
            np.testing.assert_allclose(b[:, :2] + 0.5 * b[:, 2:3] * np.column_stack([np.cos(b[:, 4]), np.sin(b[:, 4])]),
                                       moved, atol=1e-12)
            back = unview_boxes(b, mirror, theta)
            np.testing.assert_allclose(back[:, :4], boxes[:, :4], atol=1e-12)
            np.testing.assert_allclose(np.angle(np.exp(1j * (back[:, 4] - boxes[:, 4]))), 0.0, atol=1e-12)


def test_merge_views_rule():
    a = np.array([[10.0, 1.0, 4.4, 1.8, 0.1], [20.0, 0.0, 4.0, 2.0, 0.0]])
    b = np.array([[10.2, 1.2, 4.6, 1.8, 0.3], [5.0, 5.0, 4.0, 2.0, 1.0]])
    boxes, scores = merge_views([(a, np.array([0.9, 0.5])), (b, np.array([0.7, 0.9]))], threshold=0.3)
    np.testing.assert_allclose(boxes[0], [10.1, 1.1, 4.5, 1.8, 0.2])  # the pair, averaged
    np.testing.assert_allclose(scores, [0.8, 0.45])  # then the unmatched (5, 5) at half score; (20, 0) is dropped
    np.testing.assert_allclose(boxes[1], b[1])
    flipped = b.copy()
    flipped[0, 4] = 0.3 + math.pi  # 180 deg apart: the axis is still averaged, the direction is the better score's
    boxes, _ = merge_views([(a, np.array([0.9, 0.5])), (flipped, np.array([0.7, 0.9]))], threshold=0.3)
    assert boxes[0, 4] == pytest.approx(0.2, abs=1e-12)
    boxes, _ = merge_views([(a, np.array([0.6, 0.5])), (flipped, np.array([0.7, 0.9]))], threshold=0.3)
    assert boxes[0, 4] == pytest.approx(0.2 - math.pi, abs=1e-12)
    # one view: the boxes as they are, best first
    boxes, scores = merge_views([(b, np.array([0.7, 0.9]))], threshold=0.3)
    np.testing.assert_array_equal(boxes, b[::-1])
    np.testing.assert_array_equal(scores, [0.9, 0.7])
    assert merge_views([(a[:0], np.zeros(0))], 0.3)[0].shape == (0, 5)


def test_merge_views_direction_is_the_score_majority_and_groups_take_one_box_per_view():
    car = np.array([8.0, -2.0, 4.5, 1.8, 1.0])
    views = []
    for k, (dx, flip, score) in enumerate([(0.0, False, 0.5), (0.1, True, 0.9), (-0.1, True, 0.8), (0.05, False, 0.6)]):
        box = car + [dx, 0.0, 0.0, 0.0, math.pi if flip else 0.0]
        near_duplicate = car + [0.3, 0.0, 0.0, 0.0, 0.0]  # a second box of view 0 near the car
        views.append((np.array([box, near_duplicate]) if k == 0 else box[None], np.array([score, 0.31][:1 + (k == 0)])))
    boxes, scores = merge_views(views, threshold=0.05)
    assert boxes.shape == (2, 5)  # the car (one box per view), and view 0's second box on its own
    np.testing.assert_allclose(boxes[0, :2], [8.0125, -2.0])
    assert scores[0] == pytest.approx((0.5 + 0.9 + 0.8 + 0.6) / 4)
    # two views (1.7) say 1 + pi, two (1.1) say 1: the group points along 1 + pi
    assert np.angle(np.exp(1j * (boxes[0, 4] - (1.0 + math.pi)))) == pytest.approx(0.0, abs=1e-12)
    assert scores[1] == pytest.approx(0.31 / 4)
    assert merge_views(views, threshold=0.05, gate_m=0.02)[0].shape[0] == 5  # a gate too tight: none groups


def test_merge_views_direction_follows_the_majority_against_the_seed():
    car = np.array([8.0, -2.0, 4.5, 1.8, 0.0])
    back = car + [0.0, 0.0, 0.0, 0.0, math.pi]
    views = [(car[None], np.array([0.9])), (back[None], np.array([0.6])), (back[None], np.array([0.6]))]
    boxes, scores = merge_views(views, threshold=0.1)
    assert np.angle(np.exp(1j * (boxes[0, 4] - math.pi))) == pytest.approx(0.0, abs=1e-12)  # 1.2 against 0.9
    assert scores[0] == pytest.approx(0.7)


def test_merge_views_a_nan_box_joins_nothing():
    a = np.array([[10.0, 0.0, 4.5, 1.8, 0.0]])
    b = np.array([[np.nan, np.nan, 4.5, 1.8, 0.0], [10.1, 0.0, 4.5, 1.8, 0.0]])
    boxes, scores = merge_views([(a, np.array([0.9])), (b, np.array([0.2, 0.9]))], threshold=0.3)
    assert boxes.shape == (1, 5) and scores[0] == pytest.approx(0.9)
    np.testing.assert_allclose(boxes[0, :2], [10.05, 0.0])


def test_merge_views_errors():
    with pytest.raises(ValueError, match="at least one"):
        merge_views([], 0.3)
    with pytest.raises(ValueError, match="2 boxes but 1 scores"):
        merge_views([(np.zeros((2, 5)), np.zeros(1))], 0.3)
    with pytest.raises(ValueError, match="gate_m"):
        merge_views([(np.zeros((0, 5)), np.zeros(0))], 0.3, gate_m=0.0)


def test_detect_config_views_and_errors():
    assert DetectConfig().views() == [(False, 0.0)]
    assert DetectConfig(mirror_tta=True).views() == [(False, 0.0), (True, -0.0)]
    views = DetectConfig(mirror_tta=True, rotation_tta_deg=[3]).views()  # a list, as read from a checkpoint
    a = math.radians(3.0)
    assert views == [(False, 0.0), (False, a), (False, -a), (True, -0.0), (True, -a), (True, a)]
    assert DetectConfig(rotation_tta_deg=[3]).rotation_tta_deg == (3.0,)
    assert DetectConfig(rotation_tta_deg=iter([np.float32(3.0), 5])).rotation_tta_deg == (3.0, 5.0)
    for bad in (3.0, None, "3", (0.0,), (-2.0,), (50.0,), (math.nan,), (True,), ("3",), (3.0, 3)):
        with pytest.raises(ValueError, match="rotation_tta_deg"):
            DetectConfig(rotation_tta_deg=bad)
    # the per-view threshold applies only where views are merged
    assert DetectConfig(tta_view_threshold=0.1).view_threshold(merging=False) == 0.3
    assert DetectConfig(tta_view_threshold=np.float32(0.25)).view_threshold(merging=True) == 0.25
    assert DetectConfig().view_threshold(merging=True) == 0.3
    for bad in (0.0, 1.0, "0.1", math.nan):
        with pytest.raises(ValueError, match="tta_view_threshold"):
            DetectConfig(tta_view_threshold=bad)


def test_tta_view_threshold_lets_views_below_the_score_threshold_join(frames, monkeypatch):
    # rotated views made weak (scores halved, all under the 0.5 threshold): without a lower view threshold
    # a group holds the plain view only and scores at most 1/3; with views from 0.1 it scores 2/3 of the car's
    import perception.complexyolo.detector as detector

    decode_above, factor = detector.decode_above, {"rotated": 0.5}

    def weak(outputs, anchors, bev, threshold):
        found = decode_above(outputs, anchors, bev, threshold)
        n = len(found) // 3  # images view-major: the plain view of every frame first
        out = []
        for k, (boxes, scores) in enumerate(found):
            if k >= n:  # the halved scores, cut at the same threshold
                scores = scores * factor["rotated"]
                boxes, scores = boxes[scores >= threshold], scores[scores >= threshold]
            out.append((boxes, scores))
        return out

    monkeypatch.setattr(detector, "decode_above", weak)
    cars, frames = frames
    det = ComplexYOLODetector.from_pretrained("rdl", detect=DetectConfig(score_threshold=0.5, rotation_tta_deg=(3.0,)))
    assert all(len(b) == 0 for b, _, _ in det.frames(frames))
    det.detect = dataclasses.replace(det.detect, tta_view_threshold=0.1)
    for boxes, scores, _ in det.frames(frames):
        assert np.all(scores >= 0.5)
        for car in cars:
            assert np.hypot(boxes[:, 0] - car.x, boxes[:, 1] - car.y).min() < 0.5
    # detect_boxes merges the mirror only: with rotations alone it runs one view, cut at the score threshold
    from perception.bev import dilate, project

    image = torch.from_numpy(np.stack([dilate(project(frames[0], config=det.bev), det.dilation)]))
    image = image.contiguous(memory_format=torch.channels_last)  # one image: the stub halves its scores
    ((boxes, _),) = detector.detect_boxes(det.model, image, det.bev, det.detect)
    assert len(boxes) == 0  # not cut at 0.1
    lower = dataclasses.replace(det.detect, score_threshold=0.2)
    ((boxes, _),) = detector.detect_boxes(det.model, image, det.bev, lower)
    assert len(boxes) >= 2  # the two cars are there at half score


def _mirror(pc):
    return view_cloud(pc, True, 0.0)


@pytest.mark.parametrize("rotations", [(), (3.0,)])
def test_mirror_tta_makes_the_detector_mirror_equivariant(frames, rotations):
    cars, frames = frames
    det = ComplexYOLODetector.from_pretrained("rdl")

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

    # the box refiner runs after the merge on the detections, and is not equivariant itself: off here
    base = dataclasses.replace(det.detect, refine_box=False)
    plain = mirrored_gap(dataclasses.replace(base, mirror_tta=False, rotation_tta_deg=rotations))
    tta = mirrored_gap(dataclasses.replace(base, mirror_tta=True, rotation_tta_deg=rotations))
    assert tta < 1e-6 < plain  # the network alone is not equivariant; the merged views are
    boxes = det.frames(frames)[0][0]  # and the merged detector still finds both cars
    for car in cars:
        assert np.hypot(boxes[:, 0] - car.x, boxes[:, 1] - car.y).min() < 0.5


@pytest.mark.parametrize("mirror", [False, True])
def test_tta_merges_the_views_own_detections(frames, mirror):
    # every view is the viewed frame run on its own, turned back; the detector merges exactly those
    cars, frames = frames
    plain = dataclasses.replace(DetectConfig(), suppress_ghosts=False, resolve_heading=False, refine_heading=False,
                                refine_box=False)
    det = ComplexYOLODetector.from_pretrained("rdl", detect=plain)
    tta = dataclasses.replace(plain, rotation_tta_deg=(4.0,), mirror_tta=mirror)
    own = {view: det.frames([view_cloud(pc, *view) for pc in frames]) for view in tta.views()}
    assert len(own) == (6 if mirror else 3)
    det.detect = tta
    for i, (boxes, scores, _) in enumerate(det.frames(frames)):
        views = [(unview_boxes(own[view][i][0], *view), own[view][i][1]) for view in tta.views()]
        expected, expected_scores = merge_views(views, plain.score_threshold)
        np.testing.assert_allclose(boxes, expected, atol=1e-9)
        np.testing.assert_allclose(scores, expected_scores, atol=1e-9)
        for car in cars:
            assert np.hypot(boxes[:, 0] - car.x, boxes[:, 1] - car.y).min() < 0.5


def test_mirror_tta_near_adds_the_mirror_view_only_to_frames_with_a_car_near_and_beside(monkeypatch):
    import perception.complexyolo.detector as detector

    sim = RadarSimulator(RDL, "detection", seed=4)
    ahead = sim.scan([VehicleTarget(9.0, 1.0, math.pi, 20 / 3.6)])  # 9 m, 6 deg off the boresight
    beside = sim.scan([VehicleTarget(3.0, 4.2, -math.pi / 2, 10 / 3.6)])  # 5.2 m, 54 deg off it
    det = ComplexYOLODetector.from_pretrained("rdl")
    assert det.detect.mirror_tta_near is None  # off by default
    one = det.detect
    both = dataclasses.replace(one, mirror_tta=True)
    images = []
    real = detector._view_boxes
    monkeypatch.setattr(detector, "_view_boxes", lambda model, x, *a: images.append(len(x)) or real(model, x, *a))

    def run(config, pc):
        det.detect = config
        images.clear()
        return det.frames([pc])[0], list(images)

    for pc, twin in ((ahead, one), (beside, both)):
        got, calls = run(dataclasses.replace(one, mirror_tta_near=(6.0, 45.0)), pc)
        want, _ = run(twin, pc)
        assert len(got[0]) >= 1
        for a, b in zip(got, want, strict=True):
            np.testing.assert_allclose(a, b, atol=1e-4)
        assert calls == ([1] if pc is ahead else [1, 1])  # the network on the mirror image only beside the sensor
    # the one-view box beside the sensor is not the merged one (else the test shows nothing)
    assert not np.allclose(run(one, beside)[0][0], run(both, beside)[0][0], atol=1e-4)
    # a mixed batch: only its frame beside the sensor gets the mirror view, in detect_frames and detect_boxes
    near = dataclasses.replace(one, mirror_tta_near=(6.0, 45.0))
    det.detect = near
    batch = det.frames([ahead, beside, ahead])
    alone = [run(near, pc)[0] for pc in (ahead, beside, ahead)]
    for got, want in zip(batch, alone, strict=True):
        for a, b in zip(got, want, strict=True):
            np.testing.assert_allclose(a, b, atol=1e-4)
    from perception.bev import dilate, project

    stack = torch.from_numpy(np.stack([dilate(project(pc, config=det.bev), det.dilation) for pc in (ahead, beside, ahead)]))
    boxes = detector.detect_boxes(det.model, stack, det.bev, near)
    plain = detector.detect_boxes(det.model, stack, det.bev, one)
    mirrored = detector.detect_boxes(det.model, stack, det.bev, dataclasses.replace(one, mirror_tta=True))
    for k, want in enumerate((plain[0], mirrored[1], plain[2])):
        np.testing.assert_allclose(boxes[k][0], want[0], atol=1e-4)
        np.testing.assert_allclose(boxes[k][1], want[1], atol=1e-6)


@pytest.mark.parametrize("bad", [(0.0, 45.0), (6.0,), "6 45", (6.0, 180.0), (6.0, float("nan")), (True, 45.0)])
def test_mirror_tta_near_rejects_what_is_not_a_range_and_an_angle(bad):
    with pytest.raises(ValueError, match="mirror_tta_near"):
        DetectConfig(mirror_tta_near=bad)
    with pytest.raises(ValueError, match="tta_view_threshold"):  # (one view: both cut at score_threshold)
        DetectConfig(mirror_tta_near=(6.0, 45.0), tta_view_threshold=0.1)
    assert DetectConfig(mirror_tta_near=iter([6, 45])).mirror_tta_near == (6.0, 45.0)
