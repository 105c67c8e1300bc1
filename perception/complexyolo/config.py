"""ComplexYOLO network configuration: presets and anchors.

Presets (width / depth multipliers of CSP-Darknet53 + SPP + PANet, three YOLO heads):

- ``paper``: full size (width 1.0, depth 1.0; stage widths 64-1024, CSP blocks 1-2-8-8-4),
  the network of the paper (63.9 M parameters with our 7-output E-RPN heads).
- ``small``: width 0.125, depth 0.33 (stem 4, stage widths 8-128, blocks 1-1-3-3-1;
  0.82 M parameters); trains on a 2-core CPU in under an hour and infers in <= 20 ms
  per 416 x 416 frame (batch 1, channels_last, BatchNorm folded).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

__all__ = ["N_ANCHORS_PER_SCALE", "PRESETS", "STRIDES", "ModelConfig", "preset"]

STRIDES = (8, 16, 32)  # px, the three YOLO heads (fine to coarse)
N_ANCHORS_PER_SCALE = 3
BASE_WIDTHS = (32, 64, 128, 256, 512, 1024)  # stem, then the five CSP stages
BASE_DEPTHS = (1, 2, 8, 8, 4)

# Default anchors (length m, width m, heading rad), fine scale first; replaced by k-means
# on the training boxes (`anchors.kmeans_anchors`) when a detector is trained.
_DEFAULT_ANCHORS = tuple(
    (4.5, 1.85, h) for h in (0.0, math.pi / 3, 2 * math.pi / 3, math.pi, -2 * math.pi / 3, -math.pi / 3,
                             math.pi / 2, -math.pi / 2, math.pi / 6)
)


@dataclass(frozen=True)
class ModelConfig:
    """Network shape. `anchors`: 9 (length, width, heading) triples, 3 per scale, fine first."""

    width: float = 1.0
    depth: float = 1.0
    activation: str = "leaky"  # "leaky" | "mish" | "silu"
    anchors: tuple[tuple[float, float, float], ...] = field(default=_DEFAULT_ANCHORS)

    def __post_init__(self) -> None:
        if not (isinstance(self.width, (int, float)) and 0 < self.width <= 2):
            raise ValueError(f"width must be in (0, 2], got {self.width!r}")
        if not (isinstance(self.depth, (int, float)) and 0 < self.depth <= 2):
            raise ValueError(f"depth must be in (0, 2], got {self.depth!r}")
        if self.activation not in ("leaky", "mish", "silu"):
            raise ValueError(f"activation must be 'leaky', 'mish' or 'silu', got {self.activation!r}")
        anchors = tuple(tuple(float(v) for v in a) for a in self.anchors)
        if len(anchors) != N_ANCHORS_PER_SCALE * len(STRIDES) or any(len(a) != 3 for a in anchors):
            raise ValueError(f"anchors must be {N_ANCHORS_PER_SCALE * len(STRIDES)} (length, width, heading) triples")
        if any(not (a[0] > 0 and a[1] > 0) for a in anchors):
            raise ValueError("anchor length and width must be > 0 m")
        object.__setattr__(self, "anchors", anchors)

    @property
    def channels(self) -> tuple[int, ...]:
        return tuple(max(4, int(round(c * self.width))) for c in BASE_WIDTHS)

    @property
    def depths(self) -> tuple[int, ...]:
        return tuple(max(1, int(round(d * self.depth))) for d in BASE_DEPTHS)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["anchors"] = [list(a) for a in self.anchors]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> ModelConfig:
        if not isinstance(d, dict):
            raise TypeError(f"a model config must be a dict, got {type(d).__name__}")
        unknown = set(d) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ValueError(f"unknown model config keys {sorted(unknown)}")
        d = dict(d)
        if "anchors" in d:
            d["anchors"] = tuple(tuple(a) for a in d["anchors"])
        return cls(**d)


PRESETS = {
    "paper": ModelConfig(width=1.0, depth=1.0, activation="mish"),
    "small": ModelConfig(width=0.125, depth=0.33, activation="leaky"),
}


def preset(name: str, **overrides) -> ModelConfig:
    """A named preset (`PRESETS`), optionally with fields replaced."""
    if name not in PRESETS:
        raise ValueError(f"preset must be one of {sorted(PRESETS)}, got {name!r}")
    return dataclasses.replace(PRESETS[name], **overrides)
