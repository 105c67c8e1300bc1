"""The network's building blocks: convolution + BatchNorm + activation, residual, CSP stage, SPP.

Their own module so that the model (`model.py`) and the sparse early layers (`sparse.py`), which both
walk them, import them without importing each other.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

__all__ = ["CSPStage", "Conv", "Residual", "SPP", "activation"]


def activation(name: str) -> nn.Module:
    if name == "mish":
        return nn.Mish(inplace=True)
    if name == "silu":
        return nn.SiLU(inplace=True)
    return nn.LeakyReLU(0.1, inplace=True)


class Conv(nn.Sequential):
    def __init__(self, c_in: int, c_out: int, k: int = 1, s: int = 1, act: str = "leaky") -> None:
        super().__init__(nn.Conv2d(c_in, c_out, k, s, k // 2, bias=False), nn.BatchNorm2d(c_out), activation(act))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # functional calls: a module call costs ~5 us, ~1 ms over the ~80 layers of a batch-1 frame
        conv, norm, act = self._modules.values()
        x = F.conv2d(x, conv.weight, conv.bias, conv.stride, conv.padding)
        if not isinstance(norm, nn.Identity):  # (folded away by `fuse_batchnorm`)
            x = norm(x)
        if isinstance(act, nn.LeakyReLU):
            return F.leaky_relu(x, act.negative_slope, inplace=act.inplace)
        return act(x)


class Residual(nn.Module):
    def __init__(self, c: int, hidden: int, act: str) -> None:
        super().__init__()
        self.body = nn.Sequential(Conv(c, hidden, 1, act=act), Conv(hidden, c, 3, act=act))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.body(x)


class CSPStage(nn.Module):
    """Downsample by 2, split into a shortcut and a residual path, merge (CSPNet)."""

    def __init__(self, c_in: int, c_out: int, n: int, act: str) -> None:
        super().__init__()
        half = c_out // 2
        self.down = Conv(c_in, c_out, 3, 2, act)
        self.split_a = Conv(c_out, half, 1, act=act)
        self.split_b = Conv(c_out, half, 1, act=act)
        self.blocks = nn.Sequential(*[Residual(half, half, act) for _ in range(n)], Conv(half, half, 1, act=act))
        self.merge = Conv(2 * half, c_out, 1, act=act)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.down(x)
        return self.merge(torch.cat([self.blocks(self.split_b(x)), self.split_a(x)], 1))


class SPP(nn.Module):
    def __init__(self, c_in: int, c_out: int, act: str) -> None:
        super().__init__()
        hidden = c_in // 2
        self.pre = nn.Sequential(Conv(c_in, hidden, 1, act="leaky"), Conv(hidden, c_in, 3, act="leaky"),
                                 Conv(c_in, hidden, 1, act="leaky"))
        self.pools = nn.ModuleList([nn.MaxPool2d(k, 1, k // 2) for k in (5, 9, 13)])
        self.post = nn.Sequential(Conv(4 * hidden, hidden, 1, act="leaky"), Conv(hidden, c_in, 3, act="leaky"),
                                  Conv(c_in, c_out, 1, act="leaky"))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.pre(x)
        return self.post(torch.cat([x] + [p(x) for p in self.pools], 1))
