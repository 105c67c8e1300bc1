"""Box refinement on the detections: a second stage after the network (as two-stage LiDAR detectors
refine their proposals on the raw points).

The network regresses a box from a 0.096 m-pixel image through cells of 8 pixels (0.77 m), and on the
held-out runs most of its position error lies across the car and across the line of sight, beyond
12 m, where an azimuth cell is ~2 m wide and the car's visible contour is a few dozen detections. The
refiner looks at those detections directly, in the box's own frame (u along the heading, v to its
left), and answers the offset (du, dv) of the true centre and the axial heading correction dpsi:

- input: the detections inside the box grown by `RefinerConfig.margin_m`, strongest SNR first, at most
  `max_points`: u, v (m), Doppler, RCS, SNR, the line of sight's direction in the box frame and the
  range relative to the box centre's; per box its range, the line of sight's direction, size, number
  of detections and score;
- a PointNet (a shared per-detection MLP, max- and mean-pooled, then an MLP with the box features);
- training (`fit_box_refiner`): ground-truth boxes of the training frames moved, turned and resized at
  random by about the detector's own errors (`RefinerJitter`), the target being the way back; the
  network never sees its training boxes, so the refiner learns where a car lies from its
  detections, not the detector's habits on its training frames;
- the corrections are clipped (`max_shift_m`, `max_turn_rad`): a box far from its car stays where the
  detector put it rather than be moved onto the detections of another object;
- the detector averages them with the refiner's answer on the mirror image of the box's inputs about its
  axis (`BoxRefiner.refine(..., mirror=True)`): the mean is mirror-equivariant, the refiner alone is not.

How the defaults were chosen: docs/detector-training.md ("Box refiner"); held-out figures:
docs/measurements/detector.md."""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable
from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn

from perception.complexyolo.velocity import check_settings
from perception.microdoppler import line_of_sight_angle
from perception.sensors import RadarSensor
from perception.types import PointCloud

__all__ = ["BoxRefiner", "RefinerConfig", "RefinerJitter", "apply_corrections", "box_features", "fit_box_refiner",
           "refiner_inputs"]

N_POINT_FEATURES = 8
N_BOX_FEATURES = 7


def _signs(n: int, flipped: tuple[int, ...]) -> torch.Tensor:
    s = torch.ones(n)
    s[list(flipped)] = -1.0
    return s


# the features whose sign a mirror image about the box's axis flips (v -> -v, every angle to the box's
# heading -> its negative): the point's v and sin(line of sight - heading), the box's sin(line of sight -
# heading); the outputs dv and dpsi flip with them
_MIRROR_POINT_SIGNS = _signs(N_POINT_FEATURES, (1, 6))
_MIRROR_BOX_SIGNS = _signs(N_BOX_FEATURES, (2,))
_MIRROR_OUTPUT_SIGNS = _signs(3, (1, 2)).double()


@dataclass(frozen=True)
class RefinerConfig:
    """Input window and output limits of the refiner (stored with its weights).

    margin_m: the box is grown by this on each side to collect its detections (covers the
    detector's errors, which are below 1 m in 99 % of the matched held-out frames);
    max_points: detections per box, strongest SNR first (an RDL car has up to ~700; 192 instead of 128
    measured the same on the validation runs at 1.5 times the cost);
    max_shift_m, max_turn_rad: the largest correction applied."""

    margin_m: float = 1.0
    max_points: int = 128
    max_shift_m: float = 1.0
    max_turn_rad: float = math.radians(15.0)
    hidden: int = 32

    def __post_init__(self) -> None:
        check_settings(self, positive=("margin_m", "max_shift_m", "max_turn_rad"), counts=("max_points", "hidden"))

    def to_dict(self) -> dict:
        return asdict(self)


def _box_frame(pc: PointCloud, box: np.ndarray, los: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    c, s = math.cos(box[4]), math.sin(box[4])
    dx, dy = pc.x - box[0], pc.y - box[1]
    return c * dx + s * dy, -s * dx + c * dy, los - box[4]


def box_features(boxes: np.ndarray, counts: np.ndarray, scores: np.ndarray) -> np.ndarray:
    """(K, 7) float32 per-box inputs: range/20, cos and sin of (line of sight - heading), length/4.5,
    width/1.8, log(1 + detections)/6, score."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 5)
    los = np.arctan2(b[:, 1], b[:, 0]) - b[:, 4]
    return np.stack([np.hypot(b[:, 0], b[:, 1]) / 20.0, np.cos(los), np.sin(los), b[:, 2] / 4.5, b[:, 3] / 1.8,
                     np.log1p(np.asarray(counts, dtype=np.float64)) / 6.0,
                     np.asarray(scores, dtype=np.float64)], 1).astype(np.float32)


def refiner_inputs(pc: PointCloud, boxes: np.ndarray, scores: np.ndarray, config: RefinerConfig,
                   sensor: RadarSensor | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(points (K, P, 8) float32, mask (K, P) bool, box features (K, 7)) of the boxes (K, 5) in frame
    `pc` (`sensor`: the set-up, for the mount yaws of multi-sensor clouds; None: one radar)."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 5)
    scores = np.asarray(scores, dtype=np.float64)
    if scores.shape != (b.shape[0],):
        raise ValueError(f"scores must hold one value per box, shape ({b.shape[0]},), got {scores.shape}")
    k, p = b.shape[0], int(config.max_points)
    pts = np.zeros((k, p, N_POINT_FEATURES), dtype=np.float32)
    mask = np.zeros((k, p), dtype=bool)
    counts = np.zeros(k, dtype=np.int64)
    if len(pc) and k:
        los = line_of_sight_angle(pc, sensor)
        rng_pt = np.asarray(pc.range, dtype=np.float64)
        order = np.argsort(-np.asarray(pc.snr), kind="stable")  # strongest first, ties by index
        for i in range(k):
            u, v, rel = _box_frame(pc, b[i], los)
            inside = ((np.abs(u) <= 0.5 * b[i, 2] + config.margin_m) & (np.abs(v) <= 0.5 * b[i, 3] + config.margin_m))
            sel = order[inside[order]][:p]
            n = sel.size
            counts[i] = int(inside.sum())
            if not n:
                continue
            pts[i, :n] = np.stack([u[sel] / 2.5, v[sel] / 1.0, pc.doppler[sel] / 10.0, pc.rcs[sel] / 20.0,
                                   pc.snr[sel] / 30.0, np.cos(rel[sel]), np.sin(rel[sel]),
                                   (rng_pt[sel] - math.hypot(b[i, 0], b[i, 1])) / 3.0], 1)
            mask[i, :n] = True
    return pts, mask, box_features(b, counts, scores)


class BoxRefiner(nn.Module):
    """PointNet on a box's detections -> (du m, dv m, dpsi rad) in the box frame."""

    def __init__(self, config: RefinerConfig = RefinerConfig()) -> None:
        super().__init__()
        if not isinstance(config, RefinerConfig):
            raise TypeError(f"config must be a RefinerConfig, got {type(config).__name__}")
        self.config = config
        h = int(config.hidden)
        self.point = nn.Sequential(nn.Linear(N_POINT_FEATURES, h), nn.ReLU(), nn.Linear(h, 2 * h), nn.ReLU(),
                                   nn.Linear(2 * h, 2 * h), nn.ReLU())
        self.head = nn.Sequential(nn.Linear(4 * h + N_BOX_FEATURES, 2 * h), nn.ReLU(), nn.Linear(2 * h, h), nn.ReLU(),
                                  nn.Linear(h, 3))

    def forward(self, points: torch.Tensor, mask: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
        f = self.point(points)
        m = mask.unsqueeze(-1)
        count = m.sum(1).clamp(min=1)
        fmax = torch.where(m, f, torch.zeros((), dtype=f.dtype)).amax(1)  # features are >= 0 after ReLU
        fmean = (f * m).sum(1) / count
        return self.head(torch.cat([fmax, fmean, boxes], 1))

    @torch.inference_mode()
    def refine(self, pc: PointCloud, boxes: np.ndarray, scores: np.ndarray,
               sensor: RadarSensor | None = None, mirror: bool = False) -> np.ndarray:
        """The boxes (K, 5) moved and turned by the refiner's clipped corrections; a box without
        detections stays as it is (the head would answer its bias alone). `mirror`: the corrections are
        the mean of the refiner's on the box's inputs and on their mirror image about the box's axis (the
        refiner is not mirror-equivariant; the mean is, for the cost of a second pass:
        docs/detector-training.md); the detector asks for it by default (`DetectConfig.refine_box_mirror`)."""
        if not isinstance(mirror, (bool, np.bool_)):
            raise TypeError(f"mirror must be a bool, got {type(mirror).__name__}")
        b = np.asarray(boxes, dtype=np.float64).reshape(-1, 5)
        if not b.shape[0]:
            return b.copy()
        pts, mask, feats = (torch.from_numpy(a) for a in refiner_inputs(pc, b, scores, self.config, sensor))
        if mirror:
            both = self(torch.cat([pts, pts * _MIRROR_POINT_SIGNS]), torch.cat([mask, mask]),
                        torch.cat([feats, feats * _MIRROR_BOX_SIGNS])).double()
            out = (0.5 * (both[:b.shape[0]] + both[b.shape[0]:] * _MIRROR_OUTPUT_SIGNS)).numpy()
        else:
            out = self(pts, mask, feats).double().numpy()
        out[~mask.numpy().any(1)] = 0.0
        return apply_corrections(b, out, self.config)


def apply_corrections(boxes: np.ndarray, out: np.ndarray, config: RefinerConfig) -> np.ndarray:
    """Boxes (K, 5) with the refiner's outputs (K, 3) applied: the centre moved by (du, dv) in the box
    frame (its length clipped to `max_shift_m`), the heading turned by dpsi (clipped to `max_turn_rad`)."""
    b = np.array(boxes, dtype=np.float64).reshape(-1, 5)
    du, dv = out[:, 0], out[:, 1]
    norm = np.hypot(du, dv)
    f = np.minimum(1.0, config.max_shift_m / np.maximum(norm, 1e-12))
    du, dv = du * f, dv * f
    c, s = np.cos(b[:, 4]), np.sin(b[:, 4])
    b[:, 0] += c * du - s * dv
    b[:, 1] += s * du + c * dv
    b[:, 4] = np.angle(np.exp(1j * (b[:, 4] + np.clip(out[:, 2], -config.max_turn_rad, config.max_turn_rad))))
    return b


@dataclass(frozen=True)
class RefinerJitter:
    """How training boxes are displaced from the truth: a centre shift of Student-t(3) draws scaled by
    `shift_m` per axis (heavy tails, like the detector's errors: 5 % of its matched held-out boxes hold
    46 % of the squared error), a heading turn of N(0, turn_deg), a turn by 180 deg with `flip_p` (the
    network's front/back confusions), size changes of N(0, length_m / width_m), and a score ~ U(0.3, 1)."""

    shift_m: float = 0.15
    turn_deg: float = 5.0
    flip_p: float = 0.05
    length_m: float = 0.3
    width_m: float = 0.08
    copies: int = 6

    def __post_init__(self) -> None:
        check_settings(self, positive=("shift_m", "turn_deg", "length_m", "width_m"), counts=("copies",),
                       fractions=("flip_p",))

    def draw(self, truth: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(boxes (n, 5), targets (n, 3), scores (n,)) for truth boxes (m, 5), `copies` per truth box."""
        t = np.repeat(np.asarray(truth, dtype=np.float64).reshape(-1, 5), int(self.copies), axis=0)
        n = t.shape[0]
        b = t.copy()
        b[:, 0:2] += self.shift_m * rng.standard_t(3.0, size=(n, 2))
        b[:, 2] = np.maximum(t[:, 2] + self.length_m * rng.standard_normal(n), 1.0)
        b[:, 3] = np.maximum(t[:, 3] + self.width_m * rng.standard_normal(n), 0.5)
        b[:, 4] = t[:, 4] + math.radians(self.turn_deg) * rng.standard_normal(n) + math.pi * (rng.random(n) < self.flip_p)
        scores = rng.uniform(0.3, 1.0, n)
        c, s = np.cos(b[:, 4]), np.sin(b[:, 4])
        dx, dy = t[:, 0] - b[:, 0], t[:, 1] - b[:, 1]
        dpsi = np.angle(np.exp(2j * (t[:, 4] - b[:, 4]))) / 2.0  # axial: a box turned by 180 deg is the same box
        return b, np.stack([c * dx + s * dy, -s * dx + c * dy, dpsi], 1), scores


def fit_box_refiner(frames: Iterable[tuple[PointCloud, np.ndarray]], seed: int, config: RefinerConfig = RefinerConfig(),
                    jitter: RefinerJitter = RefinerJitter(), sensor: RadarSensor | None = None, epochs: int = 40,
                    lr: float = 1e-3, batch_size: int = 256, turn_weight: float = 1.0,
                    log=None) -> tuple[BoxRefiner, dict]:
    """Train a `BoxRefiner` on (point cloud, truth boxes (K, 5)) frames: `jitter` draws the inputs once
    (seeded), Adam on the smooth-L1 loss of (du, dv) in metres and `turn_weight` x dpsi in radians,
    cosine learning rate. Deterministic for a seed. Returns (refiner, {"samples", "rmse_shift_m_before",
    "rmse_shift_m", "rmse_turn_deg_before", "rmse_turn_deg"} on the training inputs)."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seed must be an integer, got {seed!r}")
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed!r}")
    for name, v in (("epochs", epochs), ("batch_size", batch_size)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
    for name, v in (("lr", lr), ("turn_weight", turn_weight)):
        if isinstance(v, bool) or not isinstance(v, numbers.Real) or not (math.isfinite(v) and v >= 0):
            raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
    if not isinstance(config, RefinerConfig):
        raise TypeError(f"config must be a RefinerConfig, got {type(config).__name__}")
    if not isinstance(jitter, RefinerJitter):
        raise TypeError(f"jitter must be a RefinerJitter, got {type(jitter).__name__}")
    rng = np.random.default_rng([int(seed), 11])
    pts, masks, feats, targets = [], [], [], []
    for pc, truth in frames:
        t = np.asarray(truth, dtype=np.float64).reshape(-1, 5)
        if not t.shape[0]:
            continue
        boxes, target, scores = jitter.draw(t, rng)
        p, m, f = refiner_inputs(pc, boxes, scores, config, sensor)
        pts.append(p), masks.append(m), feats.append(f), targets.append(target.astype(np.float32))
    if not pts:
        raise ValueError("no training frame holds a target box: cannot fit the box refiner")
    x = torch.from_numpy(np.concatenate(pts))
    mk = torch.from_numpy(np.concatenate(masks))
    g = torch.from_numpy(np.concatenate(feats))
    y = torch.from_numpy(np.concatenate(targets))
    n = x.shape[0]
    w = torch.tensor([1.0, 1.0, float(turn_weight)])
    gen = torch.Generator().manual_seed(int(seed))
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(seed))
        model = BoxRefiner(config)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    steps = int(epochs) * math.ceil(n / batch_size)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda k: 0.5 * (1.0 + math.cos(math.pi * min(k, steps) / steps)))
    for epoch in range(int(epochs)):
        perm = torch.randperm(n, generator=gen)
        total = 0.0
        for k in range(0, n, batch_size):
            idx = perm[k:k + batch_size]
            loss = (nn.functional.smooth_l1_loss(model(x[idx], mk[idx], g[idx]), y[idx], reduction="none",
                                                 beta=0.1) * w).sum(1).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += float(loss.detach()) * idx.numel()
        if log is not None:
            log(f"box refiner epoch {epoch + 1}/{epochs}: loss {total / n:.4f}")
    model.eval()
    with torch.inference_mode():
        out = torch.cat([model(x[k:k + 1024], mk[k:k + 1024], g[k:k + 1024]) for k in range(0, n, 1024)])
    clipped = apply_corrections(np.zeros((n, 5)), out.double().numpy(), config)  # boxes at 0 heading: out in x, y
    res = y.double().numpy()
    stats = {"samples": int(n),
             "rmse_shift_m_before": float(np.sqrt(np.mean(np.sum(res[:, :2] ** 2, 1)))),
             "rmse_shift_m": float(np.sqrt(np.mean(np.sum((res[:, :2] - clipped[:, :2]) ** 2, 1)))),
             "rmse_turn_deg_before": float(np.degrees(np.sqrt(np.mean(res[:, 2] ** 2)))),
             "rmse_turn_deg": float(np.degrees(np.sqrt(np.mean((res[:, 2] - clipped[:, 4]) ** 2))))}
    return model, stats
