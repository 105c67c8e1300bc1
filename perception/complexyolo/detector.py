"""`ComplexYOLODetector`: a Perceiver that runs ComplexYOLO on the BEV image of each radar frame.

Pipeline per frame: optional input variant (a callable PointCloud -> PointCloud, e.g.
the micro-Doppler databases of `perception.microdoppler.make_variant`) -> `bev.project` ->
`bev.dilate` -> network (channels_last) -> E-RPN decode -> score threshold -> rotated NMS
-> velocity MLP -> `ObjectEstimate` (sensor frame, m, rad, m/s).

`vx, vy` of an estimate are speed * (cos heading, sin heading): the object's velocity for
a stationary sensor (the paper's RDL set-up). A moving sensor would have to subtract its
own velocity; the detector does not know it.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from perception.bev import BEVConfig, dilate, project
from perception.complexyolo.checkpoint import load_checkpoint
from perception.complexyolo.config import ModelConfig
from perception.complexyolo.encoding import decode
from perception.complexyolo.model import ComplexYOLO
from perception.complexyolo.rotated import rotated_nms
from perception.complexyolo.velocity import VelocityMLP
from perception.types import ObjectEstimate, PointCloud

__all__ = ["WEIGHTS_DIR", "ComplexYOLODetector", "DetectConfig", "detect_boxes"]

WEIGHTS_DIR = Path(__file__).resolve().parent.parent / "weights"
PRETRAINED = {"rdl": "complexyolo_rdl.pt", "srr": "complexyolo_srr.pt"}


@dataclass(frozen=True)
class DetectConfig:
    score_threshold: float = 0.3
    nms_iou: float = 0.1  # vehicles do not overlap: any real overlap is a duplicate
    max_candidates: int = 64  # best-scored boxes entering NMS

    def __post_init__(self) -> None:
        if not 0.0 < self.score_threshold < 1.0:
            raise ValueError(f"score_threshold must be in (0, 1), got {self.score_threshold!r}")
        if not 0.0 <= self.nms_iou <= 1.0:
            raise ValueError(f"nms_iou must be in [0, 1], got {self.nms_iou!r}")
        if int(self.max_candidates) < 1:
            raise ValueError(f"max_candidates must be >= 1, got {self.max_candidates!r}")


@torch.inference_mode()
def detect_boxes(model: ComplexYOLO, images: torch.Tensor, bev: BEVConfig,
                 detect: DetectConfig = DetectConfig()) -> list[tuple[np.ndarray, np.ndarray]]:
    """Boxes (K, 5) and scores (K,) per image of a (B, 3, H, W) batch after threshold and NMS."""
    boxes, scores = decode(model(images), model.config.anchors, bev)
    out = []
    for b, s in zip(boxes, scores):
        keep = s >= detect.score_threshold
        b, s = b[keep], s[keep]
        if s.numel() > detect.max_candidates:
            top = s.topk(detect.max_candidates).indices
            b, s = b[top], s[top]
        k = rotated_nms(b.float(), s.float(), detect.nms_iou)
        out.append((b[k].double().numpy(), s[k].double().numpy()))
    return out


class ComplexYOLODetector:
    """Single-frame radar object detector (Perceiver protocol: `reset`, `update`)."""

    def __init__(self, model: ComplexYOLO, velocity: VelocityMLP, bev: BEVConfig, dilation: int,
                 detect: DetectConfig = DetectConfig(),
                 variant: str | Callable[[PointCloud], PointCloud] | None = None, seed: int = 0) -> None:
        if not isinstance(model, ComplexYOLO):
            raise TypeError(f"model must be a ComplexYOLO, got {type(model).__name__}")
        if not isinstance(velocity, VelocityMLP):
            raise TypeError(f"velocity must be a VelocityMLP, got {type(velocity).__name__}")
        dilate(np.zeros((1, 1), dtype=np.float32), dilation)  # validates dilation
        # a private, BatchNorm-folded copy: the caller's model stays trainable
        self.model = copy.deepcopy(model).eval().fuse_batchnorm().to(memory_format=torch.channels_last)
        self.velocity = velocity.eval()
        self.bev = bev
        self.dilation = int(dilation)
        self.detect = detect
        self.seed = int(seed)
        self.variant_name, self._variant = self._make_variant(variant)
        self.reset()

    def _make_variant(self, variant):
        if variant is None or variant == "native":
            return "native", None
        if callable(variant):
            return getattr(variant, "__name__", "custom"), variant
        if not isinstance(variant, str):
            raise TypeError(f"variant must be None, a variant name or a callable PointCloud -> PointCloud, got {variant!r}")
        try:
            from perception.microdoppler import (  # lazy: optional sibling module
                VARIANTS,
                make_variant,
            )
        except ImportError as exc:
            raise ValueError(f"variant {variant!r} needs perception.microdoppler.make_variant: {exc}") from exc
        if variant not in VARIANTS:
            raise ValueError(f"variant must be one of {VARIANTS} or a callable, got {variant!r}")

        def transform(pc: PointCloud) -> PointCloud:
            return make_variant(pc, variant, rng=self._rng)

        return variant, transform

    def reset(self) -> None:
        self._rng = np.random.default_rng(self.seed)

    def boxes(self, pointcloud: PointCloud) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(boxes (K, 5), scores (K,), speeds (K,) m/s) of one frame, variant applied."""
        if not isinstance(pointcloud, PointCloud):
            raise TypeError(f"pointcloud must be a PointCloud, got {type(pointcloud).__name__}")
        pc = self._variant(pointcloud) if self._variant is not None else pointcloud
        img = dilate(project(pc, config=self.bev), self.dilation)
        x = torch.from_numpy(img[None]).contiguous(memory_format=torch.channels_last)
        ((boxes, scores),) = detect_boxes(self.model, x, self.bev, self.detect)
        speeds = self.velocity.predict(pc, boxes) if boxes.shape[0] else np.zeros(0)
        return boxes, scores, speeds

    def update(self, pointcloud: PointCloud, t: float) -> list[ObjectEstimate]:
        boxes, scores, speeds = self.boxes(pointcloud)
        return [
            ObjectEstimate(x=float(b[0]), y=float(b[1]), vx=float(v * math.cos(b[4])), vy=float(v * math.sin(b[4])),
                           heading=float(b[4]), length=float(b[2]), width=float(b[3]), speed=float(v),
                           score=float(s))
            for b, s, v in zip(boxes, scores, speeds)
        ]

    # --- construction from files ---
    @classmethod
    def from_checkpoint(cls, path: str | os.PathLike[str], variant=None, dilation: int | None = None,
                        detect: DetectConfig | None = None, seed: int = 0) -> ComplexYOLODetector:
        """Load a checkpoint written by training (`perception.complexyolo.train`).

        `dilation` overrides the one trained with (e.g. 1 for the no-dilation variant)."""
        ck = load_checkpoint(path)
        model = ComplexYOLO(ModelConfig.from_dict(ck["model_config"]))
        model.load_state_dict(ck["model"])
        vel = VelocityMLP()
        vel.load_state_dict(ck["velocity"])
        bev = BEVConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in ck["bev"].items()})
        det = detect or DetectConfig(**ck["detect"])
        return cls(model, vel, bev, ck["dilation"] if dilation is None else dilation, det, variant, seed)

    @classmethod
    def from_pretrained(cls, name: str, variant=None, **kwargs) -> ComplexYOLODetector:
        """Shipped small-preset weights: "rdl" or "srr" (perception/weights/complexyolo_<name>.pt)."""
        if name not in PRETRAINED:
            raise ValueError(f"name must be one of {sorted(PRETRAINED)}, got {name!r}")
        path = WEIGHTS_DIR / PRETRAINED[name]
        if not path.is_file():
            raise FileNotFoundError(
                f"no shipped ComplexYOLO weights for {name!r} at {path}; train them with "
                f"`precrash train-detector --data data/{name}.h5 --preset small --dilation 3 --epochs N --out {path}`")
        return cls.from_checkpoint(path, variant=variant, **kwargs)


def bev_to_dict(bev: BEVConfig) -> dict:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(bev).items()}
