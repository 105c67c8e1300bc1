"""Rotated IoU / NMS against shapely, E-RPN encode/decode, anchors, augmentation geometry."""

import math

import numpy as np
import pytest
import shapely.geometry as sg
import torch

from perception.bev import BEVConfig, project
from perception.complexyolo.anchors import kmeans_anchors
from perception.complexyolo.config import preset
from perception.complexyolo.data import Augment, Sample, augment
from perception.complexyolo.encoding import (
    assign,
    decode,
    decode_above,
    encode_raw,
    scale_anchors,
)
from perception.complexyolo.rotated import box_corners, rotated_iou, rotated_nms
from perception.types import PointCloud


def _poly(box):
    x, y, ln, wd, h = box
    c, s = math.cos(h), math.sin(h)
    pts = [(x + c * u - s * v, y + s * u + c * v) for u, v in
           ((ln / 2, wd / 2), (-ln / 2, wd / 2), (-ln / 2, -wd / 2), (ln / 2, -wd / 2))]
    return sg.Polygon(pts)


def _shapely_iou(a, b):
    pa, pb = _poly(a), _poly(b)
    return pa.intersection(pb).area / pa.union(pb).area


def _random_boxes(rng, n):
    return np.c_[rng.uniform(-3, 3, (n, 2)), rng.uniform(0.3, 5, (n, 2)), rng.uniform(-math.pi, math.pi, n)]


def test_corners_match_an_independent_construction():
    b = np.array([[1.0, -2.0, 4.0, 2.0, 0.7]])
    got = box_corners(torch.tensor(b))[0].numpy()
    ref = np.array(_poly(b[0]).exterior.coords)[:4]
    np.testing.assert_allclose(got, ref, atol=1e-12)


def test_rotated_iou_matches_shapely_on_random_and_degenerate_pairs():
    rng = np.random.default_rng(0)
    a, b = _random_boxes(rng, 40), _random_boxes(rng, 30)
    b[:4] = a[:4]  # identical
    b[4:8] = a[4:8] + [0, 0, 0, 0, math.pi / 2]  # same centre, quarter turn
    b[8:12] = a[8:12] + [0, 0, 0, 0, math.pi]  # half turn: IoU 1
    b[12:16] = a[12:16] * [1, 1, 0.5, 0.5, 1]  # contained
    b[16:20] = a[16:20]
    b[16:20, 0] += a[16:20, 2] * np.cos(a[16:20, 4])  # shifted by one length: touching
    b[16:20, 1] += a[16:20, 2] * np.sin(a[16:20, 4])
    got = rotated_iou(torch.tensor(a), torch.tensor(b)).numpy()
    ref = np.array([[_shapely_iou(p, q) for q in b] for p in a])
    np.testing.assert_allclose(got, ref, atol=1e-9)
    np.testing.assert_allclose(np.diag(got)[8:12], 1.0, atol=1e-9)


def _nms_brute(boxes, scores, thr):
    order = np.argsort(-scores, kind="stable")
    keep = []
    for i in order:
        if all(_shapely_iou(boxes[i], boxes[k]) <= thr for k in keep):
            keep.append(i)
    return keep


@pytest.mark.parametrize("thr", [0.0, 0.3])
def test_nms_matches_brute_force(thr):
    rng = np.random.default_rng(3)
    boxes = np.c_[rng.uniform(-4, 4, (40, 2)), rng.uniform(1, 4, (40, 1)), rng.uniform(0.5, 2, (40, 1)),
                  rng.uniform(-math.pi, math.pi, 40)]
    scores = rng.permutation(40) / 40.0 + 0.01
    got = rotated_nms(torch.tensor(boxes), torch.tensor(scores), thr).tolist()
    ref = _nms_brute(boxes, scores, thr)
    assert got == ref and 1 < len(ref) < 40


@pytest.mark.parametrize("seed", range(3))
def test_nms_of_clustered_duplicates_matches_brute_force(seed):
    """A detector's candidates: a few cars, each with many jittered duplicates (and float32 boxes)."""
    rng = np.random.default_rng(seed)
    cars = np.c_[rng.uniform(-10, 10, (3, 2)), np.full((3, 1), 4.5), np.full((3, 1), 1.8), rng.uniform(-3, 3, 3)]
    boxes = np.repeat(cars, 20, axis=0) + rng.normal(0, [0.3, 0.3, 0.2, 0.1, 0.2], (60, 5))
    boxes = boxes.astype(np.float32).astype(np.float64)
    scores = rng.uniform(0.3, 1.0, 60)
    got = rotated_nms(torch.tensor(boxes, dtype=torch.float32), torch.tensor(scores, dtype=torch.float32), 0.1)
    assert got.tolist() == _nms_brute(boxes, scores.astype(np.float32), 0.1)


def test_decode_of_encode_is_the_box_on_every_scale():
    bev = BEVConfig(size=(128, 128))
    anchors = preset("small").anchors
    boxes = torch.tensor([[5.3, -2.1, 4.5, 1.8, 2.5], [-8.0, 7.0, 4.2, 1.7, -0.4], [0.2, 0.1, 3.0, 1.5, 3.1]],
                         dtype=torch.float64)
    for scale in range(3):
        outs = [torch.full((1, 3, 128 // s, 128 // s, 7), -30.0, dtype=torch.float64) for s in (8, 16, 32)]
        outs[scale] = encode_raw(boxes, scale, anchors, bev)
        dec, score = decode(outs, anchors, bev)
        top = score[0].topk(3).indices
        got = dec[0, top]
        order = got[:, 0].argsort()
        ref = boxes[boxes[:, 0].argsort()]
        np.testing.assert_allclose(got[order].numpy(), ref.numpy(), atol=1e-6)


def test_decode_above_is_decode_filtered_by_the_score():
    bev = BEVConfig(size=(128, 128))
    anchors = preset("small").anchors
    torch.manual_seed(5)
    outs = [torch.randn(2, 3, 128 // s, 128 // s, 7) for s in (8, 16, 32)]
    for o in outs:
        o[..., 6] -= 2.0  # a few percent of the cells above 0.5
    outs = [o.permute(0, 1, 3, 2, 4).contiguous().permute(0, 1, 3, 2, 4) for o in outs]  # strided, as the heads
    boxes, scores = decode(outs, anchors, bev)
    got = decode_above(outs, anchors, bev, 0.5)
    assert len(got) == 2
    for i, (b, s) in enumerate(got):
        keep = scores[i] >= 0.5
        assert 0 < int(keep.sum()) < keep.numel() // 4
        torch.testing.assert_close(s, scores[i][keep], rtol=0, atol=0)
        torch.testing.assert_close(b, boxes[i][keep], rtol=1e-6, atol=1e-5)
    assert decode_above(outs, anchors, bev, 1.0)[0][0].shape == (0, 5)


def test_assignment_takes_the_best_rotated_iou_anchor_of_each_scale():
    bev = BEVConfig()
    anchors = preset("small").anchors
    rng = np.random.default_rng(4)
    boxes = np.c_[rng.uniform(-15, 15, (20, 2)), rng.uniform(3.5, 5, 20), rng.uniform(1.5, 2, 20),
                  rng.uniform(-math.pi, math.pi, 20)]
    for scale in range(3):
        t = assign(torch.tensor(boxes, dtype=torch.float32), scale, anchors, bev)
        anc = scale_anchors(anchors, scale).numpy()
        for k, b in enumerate(boxes):
            ious = [_shapely_iou([0, 0, *b[2:]], [0, 0, *a]) for a in anc]
            assert ious[int(t["anchor"][k])] == pytest.approx(max(ious), abs=1e-5)
        assert bool(t["inside"].all())


def test_kmeans_anchors_recover_two_shape_clusters():
    rng = np.random.default_rng(5)
    cars = np.c_[rng.normal(4.5, 0.05, 200), rng.normal(1.8, 0.02, 200), rng.normal(0.0, 0.02, 200)]
    trucks = np.c_[rng.normal(10.0, 0.1, 200), rng.normal(2.5, 0.02, 200), rng.normal(math.pi / 2, 0.02, 200)]
    anchors = np.array(kmeans_anchors(np.r_[cars, trucks], np.random.default_rng(0), k=2))
    np.testing.assert_allclose(anchors[0, :2], [4.5, 1.8], atol=0.05)
    np.testing.assert_allclose(anchors[1, :2], [10.0, 2.5], atol=0.1)
    assert abs(math.remainder(anchors[1, 2] - math.pi / 2, math.pi)) < 0.05
    assert kmeans_anchors(np.r_[cars, trucks], np.random.default_rng(0), k=2) == tuple(map(tuple, anchors))


def _cloud(rng, n=300):
    x, y = rng.uniform(1, 18, n), rng.uniform(-10, 10, n)
    return PointCloud.from_fields(x=x, y=y, doppler=rng.uniform(-8, 8, n), rcs=rng.uniform(-40, 10, n))


def test_mirror_flips_the_image_and_the_heading_and_keeps_doppler():
    rng = np.random.default_rng(6)
    pc = _cloud(rng)
    s = Sample(pc, np.array([[8.0, 3.0, 4.5, 1.8, 0.6]]), np.array([5.0]))
    m = augment(s, np.random.default_rng(0), Augment(mirror_p=1.0, max_rotation_deg=0.0))
    np.testing.assert_array_equal(project(m.pc), project(pc)[:, :, ::-1])
    np.testing.assert_allclose(m.pc.azimuth, -pc.azimuth)
    np.testing.assert_array_equal(m.pc.doppler, pc.doppler)
    np.testing.assert_allclose(m.boxes, [[8.0, -3.0, 4.5, 1.8, -0.6]])


def test_rotation_keeps_ranges_doppler_and_points_relative_to_the_box():
    rng = np.random.default_rng(7)
    pc = _cloud(rng)
    box = np.array([[8.0, 3.0, 4.5, 1.8, 0.6]])
    r = augment(Sample(pc, box, np.array([5.0])), np.random.default_rng(1), Augment(mirror_p=0.0, max_rotation_deg=5.0))
    theta = r.boxes[0, 4] - 0.6
    assert 0 < abs(theta) <= math.radians(5.0)
    np.testing.assert_allclose(np.hypot(r.pc.x, r.pc.y), pc.range)
    np.testing.assert_allclose(np.arctan2(r.pc.y, r.pc.x), r.pc.azimuth, atol=1e-12)
    np.testing.assert_array_equal(r.pc.doppler, pc.doppler)

    def local(p, b):
        dx, dy = p.x - b[0], p.y - b[1]
        return np.c_[dx * math.cos(b[4]) + dy * math.sin(b[4]), -dx * math.sin(b[4]) + dy * math.cos(b[4])]

    np.testing.assert_allclose(local(r.pc, r.boxes[0]), local(pc, box[0]), atol=1e-9)
