"""Bird's-eye-view (BEV) radar images and radar-image dilation (paper section III).

Image layout, origin at the image centre (as in the paper):

- row index grows with *decreasing* x (x forward points up in the image),
- column index grows with *decreasing* y (y left points left in the image),
- pixel (row, col) covers the metric cell whose centre is ``pixel_to_metre(row + 0.5, col + 0.5)``.

The pixel <-> metre mapping has exactly one home, `_affine`; `metre_to_pixel` and
`pixel_to_metre` are its two directions. Everything else (the detector's anchors, its
decoding) goes through them.

Channels (each normalised to [-1, 1], empty pixels are exactly 0):

0. distance: Euclidean range of the detection from the sensor, ``d / d_max`` with
   ``d_max`` the half diagonal of the ROI; in (0, 1] for every occupied pixel, which also
   makes the channel an occupancy mask.
1. Doppler: ``clip(v_d / doppler_max, -1, 1)`` (positive receding; default 16.3 m/s, the
   RDL's unambiguous velocity).
2. RCS: ``clip(2 (rcs - rcs_min) / (rcs_max - rcs_min) - 1, -1, 1)`` with the dBsm span
   ``rcs_range`` (default -60 .. 20 dBsm).
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass

import numpy as np
from numba import types

from perception.jit import I8, I8_1D, kernel
from perception.types import PointCloud

__all__ = ["DEFAULT_BEV", "BEVConfig", "dilate", "metre_to_pixel", "pixel_to_metre", "project"]

N_CHANNELS = 3


@dataclass(frozen=True)
class BEVConfig:
    """Region of interest and resolution of a BEV image.

    `roi` = (extent along x, extent along y) in metres, centred on the sensor;
    `size` = (H rows, W columns) in pixels. Defaults: 40 m x 40 m at 416 x 416 (~0.096 m/px),
    the paper's best for RDL.
    """

    roi: tuple[float, float] = (40.0, 40.0)
    size: tuple[int, int] = (416, 416)
    doppler_max: float = 16.3  # m/s, maps to +-1
    rcs_range: tuple[float, float] = (-60.0, 20.0)  # dBsm, maps to -1 .. 1

    def __post_init__(self) -> None:
        roi = tuple(float(v) for v in self.roi)
        if len(roi) != 2 or not all(np.isfinite(v) and v > 0 for v in roi):
            raise ValueError(f"roi must be two positive extents in metres (x, y), got {self.roi!r}")
        size = tuple(self.size)
        if len(size) != 2 or not all(isinstance(v, numbers.Integral) and not isinstance(v, bool) and v >= 1
                                     for v in size):
            raise ValueError(f"size must be two positive integers (rows, columns), got {self.size!r}")
        if not (np.isfinite(self.doppler_max) and self.doppler_max > 0):
            raise ValueError(f"doppler_max must be > 0 m/s, got {self.doppler_max!r}")
        lo, hi = (float(v) for v in self.rcs_range)
        if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo):
            raise ValueError(f"rcs_range must be (low, high) dBsm with high > low, got {self.rcs_range!r}")
        object.__setattr__(self, "roi", roi)
        object.__setattr__(self, "size", (int(size[0]), int(size[1])))
        object.__setattr__(self, "rcs_range", (lo, hi))

    @property
    def metres_per_pixel(self) -> tuple[float, float]:
        """(along x per row, along y per column) in m/px."""
        return self.roi[0] / self.size[0], self.roi[1] / self.size[1]

    @property
    def distance_max(self) -> float:
        """Half diagonal of the ROI (m): the distance that maps to 1."""
        return 0.5 * float(np.hypot(*self.roi))


DEFAULT_BEV = BEVConfig()


def _affine(config: BEVConfig) -> tuple[float, float, float, float]:
    """The one pixel<->metre mapping: row = r0 + sr * x, col = c0 + sc * y (continuous pixels)."""
    h, w = config.size
    sx, sy = config.metres_per_pixel
    return 0.5 * h, -1.0 / sx, 0.5 * w, -1.0 / sy


def metre_to_pixel(x, y, config: BEVConfig = DEFAULT_BEV) -> tuple[np.ndarray, np.ndarray]:
    """Continuous (row, col) pixel coordinates of sensor-frame points (m). Pixel i spans [i, i + 1)."""
    r0, sr, c0, sc = _affine(config)
    return r0 + sr * np.asarray(x, dtype=np.float64), c0 + sc * np.asarray(y, dtype=np.float64)


def pixel_to_metre(row, col, config: BEVConfig = DEFAULT_BEV) -> tuple[np.ndarray, np.ndarray]:
    """Sensor-frame (x, y) in metres of continuous pixel coordinates (inverse of `metre_to_pixel`)."""
    r0, sr, c0, sc = _affine(config)
    return (np.asarray(row, dtype=np.float64) - r0) / sr, (np.asarray(col, dtype=np.float64) - c0) / sc


def project(pc: PointCloud, roi: tuple[float, float] | None = None, size: tuple[int, int] | None = None,
            config: BEVConfig | None = None) -> np.ndarray:
    """BEV image of one radar frame: float32 array of shape (3, H, W), channels distance, Doppler, RCS.

    Detections outside the ROI or with a non-finite or absurd field (`PointCloud.usable`) are dropped; when several fall into one pixel the first
    one in the point cloud's order wins (as in the paper). `roi` (m) and `size` (px)
    override those of `config` (default `DEFAULT_BEV`). Normalisation: module docstring.
    """
    if not isinstance(pc, PointCloud):
        raise TypeError(f"pc must be a perception.types.PointCloud, got {type(pc).__name__}")
    cfg = config if config is not None else DEFAULT_BEV
    if not isinstance(cfg, BEVConfig):
        raise TypeError(f"config must be a BEVConfig, got {type(cfg).__name__}")
    if roi is not None or size is not None:
        cfg = BEVConfig(roi=cfg.roi if roi is None else roi, size=cfg.size if size is None else size,
                        doppler_max=cfg.doppler_max, rcs_range=cfg.rcs_range)
    h, w = cfg.size
    img = np.zeros((N_CHANNELS, h, w), dtype=np.float32)
    pc = pc.usable()  # a NaN (or a 1e300) Doppler or RCS would reach the image
    if len(pc) == 0:
        return img
    with np.errstate(over="ignore", invalid="ignore"):  # absurd positions fall outside below
        rowf, colf = metre_to_pixel(pc.x, pc.y, cfg)
    row, col = np.floor(rowf), np.floor(colf)
    inside = (row >= 0) & (row < h) & (col >= 0) & (col < w) & np.isfinite(rowf) & np.isfinite(colf)
    idx = np.flatnonzero(inside)
    if idx.size == 0:
        return img
    flat = row[idx].astype(np.int64) * w + col[idx].astype(np.int64)
    _, first = np.unique(flat, return_index=True)  # index of the first detection per pixel
    keep = idx[first]
    pix = flat[first]
    lo, hi = cfg.rcs_range
    dist = np.hypot(pc.x[keep], pc.y[keep]) / cfg.distance_max
    dopp = np.clip(pc.doppler[keep] / cfg.doppler_max, -1.0, 1.0)
    rcs = np.clip(2.0 * (pc.rcs[keep] - lo) / (hi - lo) - 1.0, -1.0, 1.0)
    # A detection exactly at the sensor would have distance 0 and vanish; keep it visible.
    dist = np.clip(dist, np.finfo(np.float32).tiny, 1.0)
    img.reshape(N_CHANNELS, -1)[:, pix] = np.stack([dist, dopp, rcs]).astype(np.float32)
    return img


def _box_filter(arr: np.ndarray, size: int, op) -> np.ndarray:
    """`op` (np.maximum / np.minimum) over the size x size window of the last two axes, zero padded."""
    r = size // 2
    pad = [(0, 0)] * (arr.ndim - 2) + [(r, r), (r, r)]
    p = np.pad(arr, pad)
    h, w = arr.shape[-2:]
    rows = p[..., 0:h, :].copy()
    for k in range(1, size):
        op(rows, p[..., k:k + h, :], out=rows)
    out = rows[..., 0:w].copy()
    for k in range(1, size):
        op(out, rows[..., k:k + w], out=out)
    return out


def dilate(img: np.ndarray, size: int) -> np.ndarray:
    """Radar-image dilation: per channel, the value of largest magnitude in the size x size
    neighbourhood of each pixel, with its sign kept (paper: C*(x, y)).

    `img` has shape (C, H, W) or (H, W); `size` is an odd integer >= 1 (1 is the identity).
    Outside the image counts as empty (0). Ties between +a and -a resolve to +a.
    Vectorised: sparse images (radar BEVs) are dilated from their occupied pixels
    (`_dilate_points` compiled for float32, `_dilate_sparse` otherwise); dense ones by separable running max and min over
    shifted views (the rectangle's max is the max over rows of the max over columns).
    """
    if isinstance(size, bool) or not isinstance(size, numbers.Integral) or size < 1 or size % 2 == 0:
        raise ValueError(f"size must be an odd integer >= 1, got {size!r}")
    arr = np.asarray(img)
    if arr.ndim not in (2, 3):
        raise ValueError(f"img must have shape (C, H, W) or (H, W), got {arr.shape}")
    if not np.issubdtype(arr.dtype, np.floating):
        raise TypeError(f"img must be a floating-point array, got dtype {arr.dtype}")
    if size == 1:
        return arr.copy()
    planes = arr.reshape((-1,) + arr.shape[-2:])
    compiled = planes.dtype == np.float32
    if compiled:
        planes = np.ascontiguousarray(planes)
        rows, cols = occupied_pixels(planes)
        occupied = rows * planes.shape[2] + cols
    else:
        occupied = np.flatnonzero(np.any(planes != 0, axis=0))
    if occupied.size == 0:
        return np.zeros_like(arr)
    if occupied.size * size * size < planes.shape[1] * planes.shape[2]:
        if compiled:
            return _dilate_points(planes, rows, cols, size).reshape(arr.shape)
        return _dilate_sparse(planes, occupied, size).reshape(arr.shape)
    hi = _box_filter(arr, size, np.maximum)
    lo = _box_filter(arr, size, np.minimum)
    return np.where(-lo > hi, lo, hi).astype(arr.dtype, copy=False)


_F4_3D_C = types.float32[:, :, ::1]


@kernel(_F4_3D_C, vectorised=True)
def occupied_pixels(image):
    """(rows, cols) of the pixels of a float32 (C, H, W) image with any non-zero channel, row-major: per row,
    the channels' flags OR-ed into a byte row (a loop that vectorises), then the row scanned eight bytes at
    a time (nearly all are zero in a radar BEV)."""
    c, h, w = image.shape
    wp = -(-w // 8) * 8
    flags = np.zeros(wp, np.uint8)
    words = flags.view(np.uint64)
    rows, cols = np.empty(h * w, np.int64), np.empty(h * w, np.int64)
    n = 0
    for i in range(h):
        for j in range(w):
            flags[j] = np.uint8(image[0, i, j] != 0.0)
        for q in range(1, c):
            for j in range(w):
                flags[j] |= np.uint8(image[q, i, j] != 0.0)
        for k in range(wp // 8):
            if words[k] != 0:
                for j in range(8 * k, 8 * k + 8):
                    if flags[j]:
                        rows[n], cols[n] = i, j
                        n += 1
    return rows[:n].copy(), cols[:n].copy()


@kernel(_F4_3D_C, I8_1D, I8_1D, I8)
def _dilate_points(planes, rows, cols, size):
    """`_dilate_sparse` compiled, for float32 images: each occupied pixel proposes its values to its neighbours,
    a proposal replacing the held value where its magnitude is larger, or equal with the positive sign (the
    winner does not depend on the order of the proposals)."""
    c, h, w = planes.shape
    r = size // 2
    out = np.zeros((c, h, w), np.float32)
    for p in range(len(rows)):
        y, x = rows[p], cols[p]
        for ch in range(c):
            v = planes[ch, y, x]
            a = abs(v)
            for ty in range(max(y - r, 0), min(y + r, h - 1) + 1):
                for tx in range(max(x - r, 0), min(x + r, w - 1) + 1):
                    held = out[ch, ty, tx]
                    if a > abs(held) or (a == abs(held) and v > held):
                        out[ch, ty, tx] = v
    return out


def _dilate_sparse(planes: np.ndarray, occupied: np.ndarray, size: int) -> np.ndarray:
    """`dilate` of a sparse (C, H, W) image from its occupied pixels only (radar BEV images
    hold a few hundred detections in 10^5 pixels): every occupied pixel proposes its values to
    its size x size neighbours; per channel and target pixel the proposal of largest magnitude
    wins (ties: the positive one), found by one lexicographic sort."""
    c, h, w = planes.shape
    r = size // 2
    oy, ox = np.divmod(occupied, w)
    dy, dx = np.meshgrid(np.arange(-r, r + 1), np.arange(-r, r + 1), indexing="ij")
    ty = (oy[:, None] + dy.ravel()[None, :]).ravel()
    tx = (ox[:, None] + dx.ravel()[None, :]).ravel()
    src = np.repeat(occupied, size * size)
    ok = (ty >= 0) & (ty < h) & (tx >= 0) & (tx < w)
    target, src = ty[ok] * w + tx[ok], src[ok]
    out = np.zeros((c, h * w), dtype=planes.dtype)
    flat = planes.reshape(c, -1)
    for ch in range(c):  # channels (3), not detections
        v = flat[ch, src]
        order = np.lexsort((v, np.abs(v), target))  # last per target: largest |v|, then +v
        t_sorted = target[order]
        last = np.r_[t_sorted[1:] != t_sorted[:-1], True]
        out[ch, t_sorted[last]] = v[order][last]
    return out.reshape(c, h, w)
