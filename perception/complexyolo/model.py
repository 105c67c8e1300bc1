"""CSP-Darknet53 backbone + SPP + PANet neck + three YOLO heads with E-RPN outputs.

Output per anchor and grid cell (raw, `encoding.decode` interprets them): tx, ty (cell
offset logits), tl, tw (log scale of the anchor length / width), im, re (E-RPN, unbounded),
objectness logit: `N_OUT` = 7 numbers.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from perception.complexyolo.config import N_ANCHORS_PER_SCALE, ModelConfig
from perception.complexyolo.layers import SPP, Conv, CSPStage, Residual, activation  # noqa: F401  (Residual: a name of this module too)
from perception.complexyolo.sparse import SparseEarlyStages

__all__ = ["N_OUT", "ComplexYOLO"]

N_OUT = 7


def _five(c_in: int, c: int) -> nn.Sequential:
    return nn.Sequential(Conv(c_in, c, 1), Conv(c, 2 * c, 3), Conv(2 * c, c, 1), Conv(c, 2 * c, 3), Conv(2 * c, c, 1))


class ComplexYOLO(nn.Module):
    """Input (B, 3, H, W) BEV images (H, W multiples of 32); output three tensors
    (B, A, H/s, W/s, N_OUT) for strides s = 8, 16, 32 (A = 3 anchors per scale)."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        ch, dp, act = config.channels, config.depths, config.activation
        self.stem = Conv(3, ch[0], 3, 1, act)
        self.stage1 = CSPStage(ch[0], ch[1], dp[0], act)  # /2
        self.stage2 = CSPStage(ch[1], ch[2], dp[1], act)  # /4
        self.stage3 = CSPStage(ch[2], ch[3], dp[2], act)  # /8
        self.stage4 = CSPStage(ch[3], ch[4], dp[3], act)  # /16
        self.stage5 = CSPStage(ch[4], ch[5], dp[4], act)  # /32
        c3, c4, c5 = ch[3], ch[4], ch[5]
        self.spp = SPP(c5, c4, act)  # -> c4 at /32
        # top-down (FPN)
        self.lat5 = Conv(c4, c3, 1)
        self.lat4 = Conv(c4, c3, 1)
        self.td4 = _five(2 * c3, c3)  # /16
        self.lat4b = Conv(c3, c3 // 2, 1)
        self.lat3 = Conv(c3, c3 // 2, 1)
        self.td3 = _five(c3, c3 // 2)  # /8
        # bottom-up (PAN)
        self.down3 = Conv(c3 // 2, c3, 3, 2)
        self.bu4 = _five(2 * c3, c3)  # /16
        self.down4 = Conv(c3, c4, 3, 2)
        self.bu5 = _five(2 * c4, c4)  # /32
        na = N_ANCHORS_PER_SCALE
        self.head3 = nn.Sequential(Conv(c3 // 2, c3, 3), nn.Conv2d(c3, na * N_OUT, 1))
        self.head4 = nn.Sequential(Conv(c3, c4, 3), nn.Conv2d(c4, na * N_OUT, 1))
        self.head5 = nn.Sequential(Conv(c4, c5, 3), nn.Conv2d(c5, na * N_OUT, 1))
        self.up = nn.Upsample(scale_factor=2, mode="nearest")
        self._init_heads()

    def _init_heads(self) -> None:
        for head in (self.head3, self.head4, self.head5):
            conv = head[-1]
            nn.init.normal_(conv.weight, std=0.01)
            b = conv.bias.detach().view(N_ANCHORS_PER_SCALE, N_OUT)
            b.zero_()
            b[:, 6] = -4.6  # objectness prior ~1 %: few cells hold a target
            b[:, 5] = 1.0  # re = cos 0

    @torch.no_grad()
    def fuse_batchnorm(self) -> ComplexYOLO:
        """Fold every BatchNorm into its convolution, in place (inference only: call after
        `eval()`; the outputs are unchanged up to rounding, a forward pass is ~10-20 % cheaper)."""
        if self.training:
            raise RuntimeError("fuse_batchnorm is for inference: call model.eval() first")
        for m in self.modules():
            if isinstance(m, Conv) and isinstance(m[1], nn.BatchNorm2d):
                conv, bn = m[0], m[1]
                scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
                fused = nn.Conv2d(conv.in_channels, conv.out_channels, conv.kernel_size, conv.stride,
                                  conv.padding, bias=True)
                fused.weight.copy_(conv.weight * scale.view(-1, 1, 1, 1))
                fused.bias.copy_(bn.bias - bn.running_mean * scale)
                m[0], m[1] = fused, nn.Identity()
        self.batchnorm_folded = True
        return self

    #: the layers that `inference_layout` keeps in the default (NCHW) memory format
    EARLY_LAYERS = ("stem", "stage1", "stage2")
    #: the CSP stages that the inference layout's forward runs at the sparse image's active pixels, after the stem
    SPARSE_STAGES = 3

    @torch.no_grad()
    def inference_layout(self) -> ComplexYOLO:
        """Set the memory formats that run fastest at batch 1 on a CPU, in place: the stem and the first two
        stages (3-16 channels on 416-104 px maps) in NCHW, the rest channels_last. On one thread oneDNN runs
        1x1 convolutions of so few channels 3-7x slower on channels_last tensors, and converting the
        3-channel input to it costs ~1.6 ms; from stage 3 on (16-128 channels) channels_last is faster.
        `forward` then converts its input to NCHW and the second stage's output to channels_last (no-ops
        where they already are). The outputs equal the all-channels_last model's to float32 rounding
        (a different summation order). Measured (`precrash bench detector`): ~3 ms of ~25 ms a frame. With
        leaky ReLU it also sets `sparse_early`, which runs the stem and stages 1-3 at a sparse image's active
        pixels only (`perception.complexyolo.sparse`)."""
        if not getattr(self, "batchnorm_folded", False):
            raise RuntimeError("inference_layout needs the BatchNorm folded: call model.eval().fuse_batchnorm() first")
        self.to(memory_format=torch.channels_last)
        for name in self.EARLY_LAYERS:
            getattr(self, name).to(memory_format=torch.contiguous_format)
        self.layout = (torch.contiguous_format, torch.channels_last)
        self.sparse_early = SparseEarlyStages(self, self.SPARSE_STAGES) if self.config.activation == "leaky" else None
        return self

    @property
    def inference_ready(self) -> bool:
        """In eval mode with every BatchNorm folded and the inference layout set: what `ComplexYOLODetector`
        runs (it shares such a model)."""
        return not self.training and getattr(self, "batchnorm_folded", False) and getattr(self, "layout", None) is not None

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        layout, sparse = getattr(self, "layout", None), getattr(self, "sparse_early", None)
        f3 = sparse(x) if sparse is not None else None  # (stem to stage 3; None where the dense layers run)
        if f3 is None:
            if layout is not None:
                x = x.contiguous(memory_format=layout[0])
            x = self.stage2(self.stage1(self.stem(x)))
            if layout is not None:
                x = x.contiguous(memory_format=layout[1])
            f3 = self.stage3(x)
        f4 = self.stage4(f3)
        p5 = self.spp(self.stage5(f4))
        p4 = self.td4(torch.cat([self.lat4(f4), self.up(self.lat5(p5))], 1))
        p3 = self.td3(torch.cat([self.lat3(f3), self.up(self.lat4b(p4))], 1))
        n4 = self.bu4(torch.cat([self.down3(p3), p4], 1))
        n5 = self.bu5(torch.cat([self.down4(n4), p5], 1))
        outs = []
        for head, feat in ((self.head3, p3), (self.head4, n4), (self.head5, n5)):
            y = head(feat)
            b, _, h, w = y.shape
            outs.append(y.view(b, N_ANCHORS_PER_SCALE, N_OUT, h, w).permute(0, 1, 3, 4, 2))
        return outs
