"""BEV projection and radar-image dilation against hand computations and brute force."""

import math

import numpy as np
import pytest

from perception.bev import (
    BEVConfig,
    dilate,
    metre_to_pixel,
    occupied_pixels,
    pixel_to_metre,
    project,
)
from perception.types import PointCloud

RES = 40.0 / 416  # m/px of the default grid


def test_hand_placed_points_land_in_their_pixels_with_normalised_channels():
    pc = PointCloud.from_fields(x=[5.0, -3.0], y=[2.0, -7.5], doppler=[-4.0, 30.0], rcs=[-20.0, 40.0])
    img = project(pc)
    assert img.shape == (3, 416, 416) and img.dtype == np.float32
    # row = 208 - x / res, col = 208 - y / res (x up, y left, origin at the centre)
    r0, c0 = math.floor(208 - 5.0 / RES), math.floor(208 - 2.0 / RES)
    r1, c1 = math.floor(208 + 3.0 / RES), math.floor(208 + 7.5 / RES)
    assert (r0, c0) == (156, 187)
    dmax = math.hypot(20.0, 20.0)
    np.testing.assert_allclose(img[:, r0, c0], [math.hypot(5, 2) / dmax, -4.0 / 16.3, 2 * 40 / 80 - 1], rtol=1e-6)
    np.testing.assert_allclose(img[:, r1, c1], [math.hypot(3, 7.5) / dmax, 1.0, 1.0], rtol=1e-6)  # clipped
    assert np.count_nonzero(img[0]) == 2
    assert img.min() >= -1 and img.max() <= 1


def test_first_detection_wins_a_pixel_and_outside_roi_is_dropped():
    pc = PointCloud.from_fields(x=[10.01, 10.02, 25.0, 3.0], y=[0.01, 0.02, 0.0, -21.0],
                                doppler=[1.0, -2.0, 3.0, 4.0], rcs=[0.0, 5.0, 0.0, 0.0])
    img = project(pc)
    r, c = metre_to_pixel(10.01, 0.01)
    assert img[1, int(r), int(c)] == pytest.approx(1.0 / 16.3)
    assert np.count_nonzero(img[0]) == 1


def test_pixel_metre_mapping_round_trips_and_puts_the_origin_at_the_centre():
    cfg = BEVConfig(roi=(30.0, 20.0), size=(300, 100))
    r, c = metre_to_pixel(0.0, 0.0, cfg)
    assert (float(r), float(c)) == (150.0, 50.0)
    x, y = np.random.default_rng(0).uniform(-10, 10, (2, 50))
    xb, yb = pixel_to_metre(*metre_to_pixel(x, y, cfg), cfg)
    np.testing.assert_allclose(xb, x, atol=1e-12)
    np.testing.assert_allclose(yb, y, atol=1e-12)
    assert project(PointCloud.empty(), roi=(30.0, 20.0), size=(300, 100)).shape == (3, 300, 100)


def test_bad_input_raises():
    with pytest.raises(TypeError):
        project(np.zeros(3))
    with pytest.raises(ValueError, match="roi"):
        BEVConfig(roi=(0.0, 40.0))
    with pytest.raises(ValueError, match="size"):
        BEVConfig(size=(416, 0))
    with pytest.raises(ValueError, match="size"):
        dilate(np.zeros((3, 8, 8), np.float32), 2)
    with pytest.raises(ValueError, match="img"):
        dilate(np.zeros(8, np.float32), 3)


def _dilate_brute(img, k):
    c, h, w = img.shape
    out = np.zeros_like(img)
    r = k // 2
    for ch in range(c):
        for i in range(h):
            for j in range(w):
                win = img[ch, max(0, i - r):i + r + 1, max(0, j - r):j + r + 1]
                m = win.max() if win.max() >= -win.min() else win.min()
                # a window that reaches past the border also holds empty (0) pixels
                out[ch, i, j] = m
    return out


def test_dilation_matches_brute_force_and_keeps_sign():
    rng = np.random.default_rng(1)
    img = np.where(rng.random((3, 12, 11)) < 0.2, rng.uniform(-1, 1, (3, 12, 11)), 0.0).astype(np.float32)
    for k in (1, 3, 5):  # dense path
        np.testing.assert_array_equal(dilate(img, k), _dilate_brute(img, k))
    sparse = np.where(rng.random((3, 30, 31)) < 0.01, rng.uniform(-1, 1, (3, 30, 31)), 0.0).astype(np.float32)
    sparse[1, 0, 0], sparse[1, 0, 2] = 0.5, -0.5  # a tie at (0, 1): the positive value wins
    for k in (3, 5):  # sparse path
        np.testing.assert_array_equal(dilate(sparse, k), _dilate_brute(sparse, k))
    assert dilate(sparse, 3)[1, 0, 1] == 0.5 and dilate(sparse[1], 3)[0, 1] == 0.5
    wide = sparse.astype(np.float64)  # the numpy path of the sparse dilation (the compiled one is float32's)
    for k in (3, 5):
        got = dilate(wide, k)
        assert got.dtype == np.float64
        np.testing.assert_array_equal(got, _dilate_brute(wide, k))
    one = np.zeros((1, 5, 5), np.float32)
    one[0, 2, 2], one[0, 2, 3] = -0.8, 0.3
    d = dilate(one, 3)
    assert d[0, 1, 1] == pytest.approx(-0.8) and d[0, 2, 4] == pytest.approx(0.3) and d[0, 1, 2] == pytest.approx(-0.8)


def test_dilation_identity_constant_and_monotone_support():
    rng = np.random.default_rng(2)
    img = np.where(rng.random((3, 40, 40)) < 0.02, rng.uniform(-1, 1, (3, 40, 40)), 0.0).astype(np.float32)
    np.testing.assert_array_equal(dilate(img, 1), img)
    for c in (0.7, -0.4, 0.0):
        const = np.full((2, 9, 9), c, np.float32)
        np.testing.assert_array_equal(dilate(const, 5), const)
    prev = img != 0
    for k in (3, 5, 7, 9):
        sup = dilate(img, k) != 0
        assert np.all(sup[prev]) and sup.sum() > prev.sum()
        prev = sup


@pytest.mark.parametrize("w", [8, 13, 64])
def test_occupied_pixels_are_those_with_a_non_zero_channel(w):
    rng = np.random.default_rng(w)
    img = np.zeros((3, 11, w), np.float32)
    img[rng.integers(0, 3, 20), rng.integers(0, 11, 20), rng.integers(0, w, 20)] = 1.0
    img[2, 10, w - 1] = -0.5  # the last pixel
    rows, cols = occupied_pixels(img)
    want = np.nonzero(img.any(0))
    np.testing.assert_array_equal(rows, want[0])
    np.testing.assert_array_equal(cols, want[1])
