"""Rotated-box geometry in torch, vectorised over all box pairs (no Python loop over pairs).

A box is a row ``(x, y, length, width, heading)``: centre (m), extent along the heading
(length) and across it (width), heading in rad (CCW from +x). The intersection of two
convex quadrilaterals is the convex polygon spanned by (corners of A inside B) plus
(corners of B inside A) plus (edge-edge crossings); all 24 candidates of every pair are
computed at once, sorted by angle about their mean and summed with the shoelace formula.
"""

from __future__ import annotations

import torch

__all__ = ["box_corners", "rotated_iou", "rotated_iou_aligned", "rotated_nms"]

_EPS = 1e-6


def box_corners(boxes: torch.Tensor) -> torch.Tensor:
    """Corners (..., 4, 2) of boxes (..., 5), counter-clockwise."""
    if boxes.shape[-1] != 5:
        raise ValueError(f"boxes must have a last dimension of 5 (x, y, length, width, heading), got {tuple(boxes.shape)}")
    x, y, ln, wd, h = boxes.unbind(-1)
    c, s = torch.cos(h), torch.sin(h)
    # local corner offsets, CCW: (+l/2, +w/2), (-l/2, +w/2), (-l/2, -w/2), (+l/2, -w/2)
    sl = boxes.new_tensor([1.0, -1.0, -1.0, 1.0])
    sw = boxes.new_tensor([1.0, 1.0, -1.0, -1.0])
    dx = 0.5 * ln[..., None] * sl
    dy = 0.5 * wd[..., None] * sw
    cx = x[..., None] + c[..., None] * dx - s[..., None] * dy
    cy = y[..., None] + s[..., None] * dx + c[..., None] * dy
    return torch.stack([cx, cy], dim=-1)


def _inside(points: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
    """points (..., K, 2) inside boxes (..., 5) (boundary included, small tolerance)."""
    d = points - boxes[..., None, 0:2]
    c, s = torch.cos(boxes[..., 4])[..., None], torch.sin(boxes[..., 4])[..., None]
    u = d[..., 0] * c + d[..., 1] * s
    v = -d[..., 0] * s + d[..., 1] * c
    tol = _EPS * (1.0 + boxes[..., 2:4].abs().amax(-1, keepdim=True))
    return (u.abs() <= 0.5 * boxes[..., 2:3] + tol) & (v.abs() <= 0.5 * boxes[..., 3:4] + tol)


def _intersection_area(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Intersection area of broadcast-compatible box tensors a (..., 5), b (..., 5)."""
    a, b = torch.broadcast_tensors(a, b)
    ca, cb = box_corners(a), box_corners(b)  # (..., 4, 2)
    in_a = _inside(ca, b)  # corners of A inside B
    in_b = _inside(cb, a)
    # edge crossings: edge i of A (p -> p + r), edge j of B (q -> q + t)
    p = ca[..., :, None, :]
    r = (torch.roll(ca, -1, dims=-2) - ca)[..., :, None, :]
    q = cb[..., None, :, :]
    t = (torch.roll(cb, -1, dims=-2) - cb)[..., None, :, :]
    denom = r[..., 0] * t[..., 1] - r[..., 1] * t[..., 0]  # (..., 4, 4)
    qp = q - p
    safe = torch.where(denom.abs() > 1e-12, denom, torch.ones_like(denom))
    ta = (qp[..., 0] * t[..., 1] - qp[..., 1] * t[..., 0]) / safe
    tb = (qp[..., 0] * r[..., 1] - qp[..., 1] * r[..., 0]) / safe
    cross_ok = (denom.abs() > 1e-12) & (ta >= -_EPS) & (ta <= 1 + _EPS) & (tb >= -_EPS) & (tb <= 1 + _EPS)
    xpts = (p + ta[..., None] * r).flatten(-3, -2)  # (..., 16, 2)
    pts = torch.cat([ca, cb, xpts], dim=-2)  # (..., 24, 2)
    valid = torch.cat([in_a, in_b, cross_ok.flatten(-2)], dim=-1)  # (..., 24)
    n = valid.sum(-1, keepdim=True)
    w = valid.to(pts.dtype)
    centre = (pts * w[..., None]).sum(-2) / n.clamp(min=1).to(pts.dtype)
    rel = pts - centre[..., None, :]
    ang = torch.atan2(rel[..., 1], rel[..., 0])
    ang = torch.where(valid, ang, torch.full_like(ang, 10.0))  # invalid points sort last
    order = ang.argsort(-1)
    sp = torch.gather(pts, -2, order[..., None].expand_as(pts))
    sv = torch.gather(valid, -1, order)
    first = sp[..., :1, :].expand_as(sp)
    sp = torch.where(sv[..., None], sp, first)  # invalid -> first valid point: zero-area edges
    nxt = torch.roll(sp, -1, dims=-2)
    area = 0.5 * (sp[..., 0] * nxt[..., 1] - sp[..., 1] * nxt[..., 0]).sum(-1)
    return torch.where(n.squeeze(-1) >= 3, area.abs(), torch.zeros_like(area))


def _check(boxes: torch.Tensor, name: str) -> torch.Tensor:
    if not isinstance(boxes, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(boxes).__name__}")
    if boxes.ndim != 2 or boxes.shape[1] != 5:
        raise ValueError(f"{name} must have shape (N, 5) = (x, y, length, width, heading), got {tuple(boxes.shape)}")
    return boxes


def rotated_iou_aligned(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """IoU of matching rows: a, b broadcastable (..., 5) -> (...)."""
    inter = _intersection_area(a, b)
    area_a = a[..., 2] * a[..., 3]
    area_b = b[..., 2] * b[..., 3]
    union = area_a + area_b - inter
    return inter / union.clamp(min=1e-12)


def rotated_iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Pairwise IoU matrix (N, M) of rotated boxes a (N, 5) and b (M, 5)."""
    _check(a, "a")
    _check(b, "b")
    return rotated_iou_aligned(a[:, None, :], b[None, :, :])


def rotated_nms(boxes: torch.Tensor, scores: torch.Tensor, iou_threshold: float) -> torch.Tensor:
    """Greedy NMS: indices of kept boxes, by descending score.

    A box is dropped when its rotated IoU with a higher-scored kept box exceeds
    `iou_threshold`. Only the kept boxes' IoUs are computed, each kept box against the lower-scored
    boxes still in play in one vector operation: the rows of the full IoU matrix that the greedy
    pass reads (a frame's candidates are mostly duplicates of one car: one row instead of N).
    """
    _check(boxes, "boxes")
    if scores.shape != (boxes.shape[0],):
        raise ValueError(f"scores must have shape ({boxes.shape[0]},), got {tuple(scores.shape)}")
    if not 0.0 <= float(iou_threshold) <= 1.0:
        raise ValueError(f"iou_threshold must be in [0, 1], got {iou_threshold!r}")
    if boxes.shape[0] == 0:
        return torch.zeros(0, dtype=torch.long)
    order = scores.argsort(descending=True)
    ranked = boxes[order]
    n = order.shape[0]
    alive = torch.ones(n, dtype=torch.bool)
    keep = []
    for i in range(n):
        if not alive[i]:
            continue
        keep.append(i)
        rest = torch.nonzero(alive[i + 1:]).squeeze(1) + (i + 1)
        if rest.numel() == 0:
            break
        alive[rest[rotated_iou_aligned(ranked[i], ranked[rest]) > iou_threshold]] = False
    return order[torch.tensor(keep, dtype=torch.long)]
