"""E-RPN box encoding and decoding on the three YOLO grids.

Boxes are rows ``(x, y, length, width, heading)`` in the sensor frame (m, rad), the
layout of `rotated.py`. The grids live on the BEV image (`perception.bev`, origin at the
image centre, row along -x, column along -y); the centre of a box is encoded as the
cell (row i, col j) of its continuous pixel position and the offset inside the cell.

Heading convention: psi is the sensor-frame yaw (CCW from +x, i.e. from the image's up
direction towards its left), regressed as E-RPN ``(im, re) = (sin psi, cos psi)`` and
decoded as ``psi = atan2(im, re)``. Because the image origin is the sensor and the axes
only flip sign (x up, y left), no per-pixel angle correction is needed.

Raw network outputs per anchor (`model.N_OUT` = 7): t_row, t_col (offset logits),
t_len, t_wid (log of size / anchor size), im, re, objectness logit.
"""

from __future__ import annotations

import torch

from perception.bev import BEVConfig, metre_to_pixel, pixel_to_metre
from perception.complexyolo.config import N_ANCHORS_PER_SCALE, STRIDES
from perception.complexyolo.rotated import rotated_iou_aligned

__all__ = ["assign", "decode", "decode_above", "decode_cells", "encode_raw", "scale_anchors"]

_OFFSET_EPS = 1e-6


def scale_anchors(anchors, scale: int) -> torch.Tensor:
    """The (3, 3) anchors (length, width, heading) of scale index `scale` (0 = stride 8)."""
    a = torch.as_tensor(anchors, dtype=torch.float32)
    return a[N_ANCHORS_PER_SCALE * scale: N_ANCHORS_PER_SCALE * (scale + 1)]


def _best_anchor(boxes: torch.Tensor, anchors: torch.Tensor) -> torch.Tensor:
    """Index of the anchor of best rotated IoU with each box, both centred at the origin."""
    n = boxes.shape[0]
    centred = torch.cat([torch.zeros(n, 2, dtype=boxes.dtype), boxes[:, 2:5]], 1)
    anc = torch.cat([torch.zeros(anchors.shape[0], 2, dtype=boxes.dtype), anchors.to(boxes.dtype)], 1)
    iou = rotated_iou_aligned(centred[:, None, :], anc[None, :, :])  # (n, 3)
    return iou.argmax(1)


def assign(boxes: torch.Tensor, scale: int, anchors, bev: BEVConfig) -> dict[str, torch.Tensor]:
    """Grid targets of `boxes` (n, 5) on scale `scale`: every box is assigned on every scale,
    to the cell holding its centre and the scale's anchor of best rotated IoU.

    Returns dict of tensors (n,): ``anchor, row, col`` (long) and ``offset`` (n, 2) in [0, 1),
    ``log_size`` (n, 2), ``im_re`` (n, 2), plus ``inside`` (n,) bool (centre on the image).
    """
    stride = STRIDES[scale]
    h, w = bev.size
    rows, cols = metre_to_pixel(boxes[:, 0].detach().numpy(), boxes[:, 1].detach().numpy(), bev)
    gr = torch.as_tensor(rows, dtype=torch.float32) / stride
    gc = torch.as_tensor(cols, dtype=torch.float32) / stride
    row, col = torch.floor(gr), torch.floor(gc)
    inside = (row >= 0) & (row < h // stride) & (col >= 0) & (col < w // stride)
    anc = scale_anchors(anchors, scale)
    best = _best_anchor(boxes.float(), anc) if boxes.shape[0] else torch.zeros(0, dtype=torch.long)
    size = boxes[:, 2:4].float() / anc[best, :2]
    psi = boxes[:, 4].float()
    return {
        "anchor": best,
        "row": row.long(),
        "col": col.long(),
        "offset": torch.stack([gr - row, gc - col], 1),
        "log_size": torch.log(size),
        "im_re": torch.stack([torch.sin(psi), torch.cos(psi)], 1),
        "inside": inside,
    }


def encode_raw(boxes: torch.Tensor, scale: int, anchors, bev: BEVConfig, logit: float = 10.0) -> torch.Tensor:
    """Raw head outputs (1, 3, H/s, W/s, 7) that decode to exactly `boxes` (n, 5) on one scale
    with objectness `logit`; other cells get objectness -`logit`. The inverse of `decode`."""
    stride = STRIDES[scale]
    h, w = bev.size[0] // stride, bev.size[1] // stride
    out = torch.zeros(1, N_ANCHORS_PER_SCALE, h, w, 7, dtype=torch.float64)
    out[..., 6] = -logit
    out[..., 5] = 1.0
    t = assign(boxes, scale, anchors, bev)
    if not bool(t["inside"].all()):
        raise ValueError("every box centre must lie on the BEV image")
    off = t["offset"].double().clamp(_OFFSET_EPS, 1 - _OFFSET_EPS)
    a, r, c = t["anchor"], t["row"], t["col"]
    out[0, a, r, c, 0:2] = torch.log(off) - torch.log1p(-off)
    out[0, a, r, c, 2:4] = t["log_size"].double()
    out[0, a, r, c, 4:6] = t["im_re"].double()
    out[0, a, r, c, 6] = logit
    return out


def decode_cells(raw: torch.Tensor, row: torch.Tensor, col: torch.Tensor, stride: int, anchor: torch.Tensor,
                 bev: BEVConfig) -> torch.Tensor:
    """Boxes (..., 5) from raw outputs (..., 7) of grid cells (row, col) (broadcastable) with
    anchors (..., 3) (length, width, heading) on a grid of the given stride (px)."""
    r = (row + torch.sigmoid(raw[..., 0])) * stride
    c = (col + torch.sigmoid(raw[..., 1])) * stride
    x, y = _pixel_to_metre_t(r, c, bev)
    length = anchor[..., 0] * torch.exp(raw[..., 2].clamp(max=4.0))
    width = anchor[..., 1] * torch.exp(raw[..., 3].clamp(max=4.0))
    heading = torch.atan2(raw[..., 4], raw[..., 5])
    return torch.stack([x, y, length, width, heading], -1)


def decode(outputs: list[torch.Tensor], anchors, bev: BEVConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """All candidate boxes of a batch: (B, K, 5) in metres / rad and scores (B, K) in (0, 1),
    K = sum over scales of 3 * H/s * W/s. `outputs` as returned by `ComplexYOLO.forward`."""
    boxes, scores = [], []
    for scale, out in enumerate(outputs):
        b, na, gh, gw, _ = out.shape
        anc = scale_anchors(anchors, scale).to(out.dtype).view(1, na, 1, 1, 3)
        ii = torch.arange(gh, dtype=out.dtype).view(1, 1, gh, 1)
        jj = torch.arange(gw, dtype=out.dtype).view(1, 1, 1, gw)
        boxes.append(decode_cells(out, ii, jj, STRIDES[scale], anc, bev).reshape(b, -1, 5))
        scores.append(torch.sigmoid(out[..., 6]).reshape(b, -1))
    return torch.cat(boxes, 1), torch.cat(scores, 1)


def decode_above(outputs: list[torch.Tensor], anchors, bev: BEVConfig, threshold: float
                 ) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """`decode`'s boxes (K, 5) and scores (K,) with score >= threshold, per image, in decode's order, decoding
    only those cells (a frame holds a few dozen of its ~10^4 candidates); the values are decode's, but
    for the last bit of the vectorised functions, which may round otherwise on a gathered vector."""
    found: list[list[tuple[torch.Tensor, torch.Tensor]]] = [[] for _ in range(outputs[0].shape[0])]
    for scale, out in enumerate(outputs):
        anc = scale_anchors(anchors, scale).to(out.dtype)
        score = torch.sigmoid(out[..., 6])
        for i, per in enumerate(found):
            a, r, c = torch.nonzero(score[i] >= threshold, as_tuple=True)  # (row-major: decode's order)
            boxes = decode_cells(out[i, a, r, c], r.to(out.dtype), c.to(out.dtype), STRIDES[scale], anc[a], bev)
            per.append((boxes, score[i, a, r, c]))
    return [(torch.cat([f[0] for f in per]), torch.cat([f[1] for f in per])) for per in found]


def _pixel_to_metre_t(row: torch.Tensor, col: torch.Tensor, bev: BEVConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """`perception.bev.pixel_to_metre` for torch tensors (same affine map, keeps autograd)."""
    x0, y0 = pixel_to_metre(0.0, 0.0, bev)
    x1, y1 = pixel_to_metre(1.0, 1.0, bev)
    return float(x0) + row * float(x1 - x0), float(y0) + col * float(y1 - y0)
