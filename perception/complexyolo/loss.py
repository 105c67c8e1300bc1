"""YOLO loss with E-RPN: box (centre offset, log size), objectness and im/re terms.

Per positive (every ground-truth box on each of the three scales, best rotated-IoU
anchor of the scale):

- box: ``coord * |sigmoid(t_rc) - offset|^2 + size * |t_lw - log(size / anchor)|^2``
- E-RPN: ``(im - sin psi)^2 + (re - cos psi)^2 + (1 - sqrt(im^2 + re^2))^2`` (the
  unit-circle term of Complex-YOLO, im and re are unbounded outputs)
- objectness: binary cross-entropy, target 1.

Every other cell and anchor is a negative (objectness target 0), except those whose
predicted box already overlaps a ground-truth box with rotated IoU > `ignore_iou` (the
usual YOLO ignore rule; only cells near a box are tested, so it stays cheap).
Each term is summed and divided by the batch size.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from perception.bev import BEVConfig, metre_to_pixel
from perception.complexyolo.config import STRIDES
from perception.complexyolo.encoding import assign, decode_cells, scale_anchors
from perception.complexyolo.rotated import rotated_iou_aligned

__all__ = ["LossWeights", "yolo_loss"]


@dataclass(frozen=True)
class LossWeights:
    coord: float = 5.0
    size: float = 1.0
    angle: float = 2.0
    obj: float = 1.0
    noobj: float = 1.0
    ignore_iou: float = 0.5


def yolo_loss(outputs: list[torch.Tensor], targets: list[torch.Tensor], anchors, bev: BEVConfig,
              weights: LossWeights = LossWeights()) -> tuple[torch.Tensor, dict[str, float]]:
    """Total loss and its parts. `outputs`: the model's three (B, 3, h, w, 7) tensors;
    `targets`: one (n_i, 5) tensor of boxes (x, y, length, width, heading) per image."""
    bsz = outputs[0].shape[0]
    if len(targets) != bsz:
        raise ValueError(f"targets must hold one box tensor per image ({bsz}), got {len(targets)}")
    counts = [t.shape[0] for t in targets]
    gt = torch.cat([t.float().reshape(-1, 5) for t in targets], 0) if sum(counts) else torch.zeros(0, 5)
    img_of = torch.repeat_interleave(torch.arange(bsz), torch.tensor(counts, dtype=torch.long))
    parts = {"box": outputs[0].new_zeros(()), "angle": outputs[0].new_zeros(()),
             "obj": outputs[0].new_zeros(()), "noobj": outputs[0].new_zeros(())}
    for scale, out in enumerate(outputs):
        obj_target = torch.zeros(out.shape[:4], dtype=out.dtype)
        negative = torch.ones(out.shape[:4], dtype=torch.bool)
        if gt.shape[0]:
            t = assign(gt, scale, anchors, bev)
            ok = t["inside"]
            b, a, r, c = img_of[ok], t["anchor"][ok], t["row"][ok], t["col"][ok]
            with torch.no_grad():
                negative &= ~_ignore_mask(out.detach(), scale, gt, img_of, anchors, bev, weights.ignore_iou)
            if b.numel():
                p = out[b, a, r, c]  # (n, 7)
                parts["box"] = parts["box"] + weights.coord * ((torch.sigmoid(p[:, 0:2]) - t["offset"][ok]) ** 2).sum() \
                    + weights.size * ((p[:, 2:4] - t["log_size"][ok]) ** 2).sum()
                im_re = p[:, 4:6]
                norm = torch.sqrt((im_re ** 2).sum(1) + 1e-9)
                parts["angle"] = parts["angle"] + weights.angle * (((im_re - t["im_re"][ok]) ** 2).sum()
                                                                   + ((1.0 - norm) ** 2).sum())
                obj_target[b, a, r, c] = 1.0
                negative[b, a, r, c] = False
                parts["obj"] = parts["obj"] + weights.obj * F.binary_cross_entropy_with_logits(
                    p[:, 6], torch.ones_like(p[:, 6]), reduction="sum")
        logits = out[..., 6]
        parts["noobj"] = parts["noobj"] + weights.noobj * F.binary_cross_entropy_with_logits(
            logits[negative], obj_target[negative], reduction="sum")
    total = sum(parts.values()) / bsz
    return total, {k: float(v.detach()) / bsz for k, v in parts.items()}


def _ignore_mask(out: torch.Tensor, scale: int, gt: torch.Tensor, img_of: torch.Tensor, anchors,
                 bev: BEVConfig, thr: float) -> torch.Tensor:
    """(B, 3, h, w) True where a predicted box overlaps a ground truth of its image by IoU > thr.

    Only cells within one box half-diagonal (plus a cell) of a ground-truth centre are tested.
    """
    bsz, na, gh, gw, _ = out.shape
    stride = STRIDES[scale]
    mask = torch.zeros(bsz, na, gh, gw, dtype=torch.bool)
    rows, cols = metre_to_pixel(gt[:, 0].numpy(), gt[:, 1].numpy(), bev)
    cr = torch.as_tensor(rows, dtype=torch.float32) / stride
    cc = torch.as_tensor(cols, dtype=torch.float32) / stride
    px = bev.metres_per_pixel[0] * stride  # m per cell
    radius = 0.5 * torch.hypot(gt[:, 2], gt[:, 3]) / px + 1.0
    ii = torch.arange(gh, dtype=torch.float32).view(1, gh, 1) + 0.5
    jj = torch.arange(gw, dtype=torch.float32).view(1, 1, gw) + 0.5
    near = (ii - cr.view(-1, 1, 1)) ** 2 + (jj - cc.view(-1, 1, 1)) ** 2 <= radius.view(-1, 1, 1) ** 2
    g, i, j = near.nonzero(as_tuple=True)
    if g.numel() == 0:
        return mask
    b = img_of[g]
    anc = scale_anchors(anchors, scale).view(1, na, 3)
    boxes = decode_cells(out[b, :, i, j], i.float().view(-1, 1), j.float().view(-1, 1), stride, anc, bev)  # (P, 3, 5)
    iou = rotated_iou_aligned(boxes, gt[g][:, None, :])  # (P, 3)
    hit = iou > thr
    pb, pa = hit.nonzero(as_tuple=True)
    mask[b[pb], pa, i[pb], j[pb]] = True
    return mask
