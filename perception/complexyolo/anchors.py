"""Anchors by k-means on rotated IoU (distance 1 - IoU of boxes centred at the origin)."""

from __future__ import annotations

import numpy as np
import torch

from perception.complexyolo.config import N_ANCHORS_PER_SCALE, STRIDES
from perception.complexyolo.rotated import rotated_iou

__all__ = ["kmeans_anchors"]


def _centred(shapes: np.ndarray) -> torch.Tensor:
    s = torch.as_tensor(shapes, dtype=torch.float64)
    return torch.cat([torch.zeros(s.shape[0], 2, dtype=s.dtype), s], 1)


def kmeans_anchors(boxes: np.ndarray, rng: np.random.Generator, k: int = N_ANCHORS_PER_SCALE * len(STRIDES),
                   iterations: int = 50, max_boxes: int = 2000) -> tuple[tuple[float, float, float], ...]:
    """k (length, width, heading) anchors from training boxes (n, 5) (or (n, 3) shapes).

    Lloyd iterations with distance 1 - rotated IoU; a cluster's centre is the median
    length and width and the axial (mod pi) mean heading of its members; empty clusters are
    re-seeded from the worst-covered box (with fewer than k boxes some anchors repeat). Sorted by area then heading (fine scale first).
    At most `max_boxes` boxes (drawn with `rng`) enter.
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError("rng must be a numpy.random.Generator")
    b = np.asarray(boxes, dtype=np.float64)
    if b.ndim != 2 or b.shape[1] not in (3, 5):
        raise ValueError(f"boxes must have shape (n, 5) or (n, 3), got {b.shape}")
    shapes = b[:, -3:]
    if shapes.shape[0] == 0:
        raise ValueError("k-means anchors need at least one training box")
    if shapes.shape[0] > max_boxes:
        shapes = shapes[rng.choice(shapes.shape[0], max_boxes, replace=False)]
    pts = _centred(shapes)
    centres = shapes[rng.choice(shapes.shape[0], k, replace=shapes.shape[0] < k)].copy()
    for _ in range(iterations):
        iou = rotated_iou(pts, _centred(centres)).numpy()  # (n, k)
        label = iou.argmax(1)
        new = centres.copy()
        for c in range(k):  # k clusters, not box pairs
            m = label == c
            if not m.any():
                new[c] = shapes[int(iou.max(1).argmin())]
                continue
            new[c, 0] = np.median(shapes[m, 0])
            new[c, 1] = np.median(shapes[m, 1])
            # axial mean: a box and its 180-deg turn are the same shape (IoU 1)
            new[c, 2] = 0.5 * np.arctan2(np.sin(2 * shapes[m, 2]).mean(), np.cos(2 * shapes[m, 2]).mean())
        if np.allclose(new, centres):
            break
        centres = new
    order = np.lexsort((centres[:, 2], centres[:, 0] * centres[:, 1]))
    return tuple(tuple(float(v) for v in centres[i]) for i in order)
