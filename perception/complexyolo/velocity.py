"""Velocity MLP (paper): speed over ground from a box (x, y, heading) and the mean Doppler of
the detections inside it. Trained on ground-truth boxes, applied to detector boxes.

Recorded catalogues hold few speeds (every paper-rdl target drives at 20 km/h), and an MLP fitted
on them answers that speed whatever the Doppler says. `SpeedAugmentation` teaches it the others
from the same detections: a rigid car's scatterers, rolling wheels included, all move in
proportion to its speed, so a box driven at s' instead of s has every Doppler scaled by s'/s,
wrapped into the sensor's unambiguous interval as the radar measures it (at high speed the wheel
tops alias first).

The mean Doppler is a noisy speed cue: ~78 % of an RDL car's detections are wheels, whose Doppler
spreads over [0, 2v] projected and, the upper half hidden in the arch, averages 0.56-0.96 of the
body's, with a share that changes frame by frame (signal-fidelity validation frames, radial aspect:
mean Doppler / (v cos) = 0.89 +- 0.11, body detections alone 0.996 +- 0.026). `refine_speeds`
therefore looks, near the MLP's answer, for the rigid chassis: every body detection i gives the same
u_i = d_i / cos(heading - phi_i) = v, the wheels scatter. It returns the SNR-weighted mean of the
densest u cluster within `SpeedRefinement.window` of the MLP speed, and keeps the MLP speed where
the box offers no such cluster (across the line of sight |cos| is small and u undefined; the SRR's
few detections rarely form one)."""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from perception.microdoppler import line_of_sight_angle
from perception.radar.detection import wrap_velocity
from perception.sensors import RadarSensor
from perception.types import PointCloud

__all__ = ["BOX_MARGIN_M", "MAX_AUGMENTED_SPEED_MPS", "SpeedAugmentation", "SpeedRefinement", "VelocityMLP",
           "VelocityTrainingSet", "check_settings", "fit_velocity_mlp", "mean_doppler_in_boxes", "points_in_boxes", "refine_speeds",
           "snr_weights", "velocity_features", "velocity_training_set"]

BOX_MARGIN_M = 0.3  # m added to each side: radar returns scatter ~0.3 m around the contour
MAX_AUGMENTED_SPEED_MPS = 60.0 / 3.6  # above the env's sampled target speeds (10-50 km/h)
_MIN_SCALABLE_SPEED_MPS = 0.5  # a box slower than this keeps its speed (its Doppler is mostly noise)


def points_in_boxes(pc: PointCloud, boxes: np.ndarray, margin: float = BOX_MARGIN_M) -> np.ndarray:
    """(K, N) bool: detection n lies inside box k (K, 5) grown by `margin` m on each side."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 5)
    dx = pc.x[None, :] - b[:, 0:1]
    dy = pc.y[None, :] - b[:, 1:2]
    c, s = np.cos(b[:, 4:5]), np.sin(b[:, 4:5])
    u = dx * c + dy * s
    v = -dx * s + dy * c
    return (np.abs(u) <= 0.5 * b[:, 2:3] + margin) & (np.abs(v) <= 0.5 * b[:, 3:4] + margin)


def mean_doppler_in_boxes(pc: PointCloud, boxes: np.ndarray, margin: float = BOX_MARGIN_M) -> tuple[np.ndarray, np.ndarray]:
    """(mean Doppler m/s, count) of the detections inside each box (K, 5), grown by `margin`.

    Vectorised over detections x boxes; boxes without detections get mean 0, count 0.
    """
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 5)
    if len(pc) == 0 or b.shape[0] == 0:
        return np.zeros(b.shape[0]), np.zeros(b.shape[0], dtype=np.int64)
    inside = points_in_boxes(pc, b, margin)
    return _mean_doppler(inside, pc), inside.sum(1)


def _mean_doppler(inside: np.ndarray, pc: PointCloud) -> np.ndarray:
    """Mean Doppler of the detections each row of the (K, N) mask `inside` selects (0 where none)."""
    count = inside.sum(1)
    total = (inside * pc.doppler[None, :]).sum(1)
    return np.where(count > 0, total / np.maximum(count, 1), 0.0)


def velocity_features(boxes: np.ndarray, mean_doppler: np.ndarray) -> np.ndarray:
    """(K, 5) float32 inputs: x/20, y/20, cos h, sin h (heading as a continuous pair), Doppler/10."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 5)
    return np.stack([b[:, 0] / 20.0, b[:, 1] / 20.0, np.cos(b[:, 4]), np.sin(b[:, 4]),
                     np.asarray(mean_doppler, dtype=np.float64) / 10.0], 1).astype(np.float32)


class VelocityMLP(nn.Module):
    """5 -> hidden -> hidden -> 1 (speed over ground, m/s, signed along the heading)."""

    def __init__(self, hidden: int = 64) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(5, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                                 nn.Linear(hidden, 1))

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return self.net(features).squeeze(-1)

    @torch.no_grad()
    def predict(self, pc: PointCloud, boxes: np.ndarray) -> np.ndarray:
        """Speed (m/s) of each box (K, 5) in frame `pc`."""
        dopp, _ = mean_doppler_in_boxes(pc, boxes)
        return self(torch.from_numpy(velocity_features(boxes, dopp))).double().numpy()


@dataclass(frozen=True)
class VelocityTrainingSet:
    """Ground-truth boxes for the MLP: features (n, 5), speeds (n,) m/s, and the detections inside
    each box (grown by `BOX_MARGIN_M`) as box index (m,) and Doppler (m,) m/s, for `SpeedAugmentation`."""

    features: np.ndarray
    speeds: np.ndarray
    det_box: np.ndarray
    det_doppler: np.ndarray
    det_count: np.ndarray = field(init=False, repr=False)  # detections per box, fixed: counted once

    def __post_init__(self) -> None:
        object.__setattr__(self, "det_count", np.bincount(self.det_box, minlength=np.size(self.speeds)))


def velocity_training_set(frames: Iterable[tuple[PointCloud, np.ndarray, np.ndarray]]) -> VelocityTrainingSet:
    """The `VelocityTrainingSet` of (point cloud, truth boxes (K, 5), truth speeds (K,)) frames."""
    feats, speeds, det_box, det_doppler = [], [], [], []
    n = 0
    for pc, boxes, sp in frames:
        b = np.asarray(boxes, dtype=np.float64).reshape(-1, 5)
        if not b.shape[0]:
            continue
        inside = points_in_boxes(pc, b) if len(pc) else np.zeros((b.shape[0], 0), dtype=bool)
        k, i = np.nonzero(inside)
        d = np.asarray(pc.doppler, dtype=np.float64)[i]
        feats.append(velocity_features(b, _mean_doppler(inside, pc)))
        speeds.append(np.asarray(sp, dtype=np.float64).reshape(-1))
        det_box.append(k + n)
        det_doppler.append(d)
        n += b.shape[0]
    if not feats:
        raise ValueError("no training frame holds a target box: cannot fit the velocity MLP")
    return VelocityTrainingSet(np.concatenate(feats), np.concatenate(speeds), np.concatenate(det_box),
                               np.concatenate(det_doppler))


@dataclass(frozen=True)
class SpeedAugmentation:
    """Each epoch every moving training box gets a new speed s' ~ U(0, max_speed) m/s: its detections'
    Doppler scale by s'/s and wrap into [-v_unambiguous, v_unambiguous) (module docstring)."""

    max_speed: float = MAX_AUGMENTED_SPEED_MPS
    v_unambiguous: float = float("inf")

    def __post_init__(self) -> None:
        for name in ("max_speed", "v_unambiguous"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) or not v > 0:
                raise ValueError(f"{name} must be a speed > 0 m/s, got {v!r}")
        if not np.isfinite(self.max_speed):
            raise ValueError(f"max_speed must be finite, got {self.max_speed!r}")

    @classmethod
    def for_sensor(cls, sensor) -> SpeedAugmentation:
        """Car speeds up to half the unambiguous velocity of `sensor` (a `RadarSensor`), where the wheel
        tops (twice the car's speed) reach it, at most `MAX_AUGMENTED_SPEED_MPS`: for the RDL (16.3 m/s
        unambiguous) cars up to 8.1 m/s = 29 km/h. Beyond, aliased wheel returns make the mean Doppler
        ambiguous: the MLP cannot tell those speeds apart."""
        v = float(sensor.max_unambiguous_velocity_mps)
        return cls(min(MAX_AUGMENTED_SPEED_MPS, 0.5 * v), v)

    def draw(self, data: VelocityTrainingSet, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """(features (n, 5) float32, speeds (n,)) of one augmented epoch."""
        s = data.speeds
        moving = np.abs(s) >= _MIN_SCALABLE_SPEED_MPS
        new = rng.uniform(0.0, self.max_speed, s.shape)
        scale = np.where(moving, new / np.where(moving, np.abs(s), 1.0), 1.0)
        d = data.det_doppler * scale[data.det_box]
        if np.isfinite(self.v_unambiguous):
            d = wrap_velocity(d, self.v_unambiguous)
        mean = np.bincount(data.det_box, weights=d, minlength=s.size) / np.maximum(data.det_count, 1)
        feats = data.features.copy()
        feats[:, 4] = (mean / 10.0).astype(np.float32)
        return feats, s * scale


def fit_velocity_mlp(features: np.ndarray | VelocityTrainingSet, speeds: np.ndarray | None, seed: int,
                     epochs: int = 300, lr: float = 3e-3, batch_size: int = 256,
                     augment: SpeedAugmentation | None = None) -> tuple[VelocityMLP, float]:
    """Train a `VelocityMLP` (Adam, MSE) on ground-truth features (n, 5) and speeds (n,) m/s, or on a
    `VelocityTrainingSet` (speeds None), which `augment` needs: its speeds are redrawn every epoch.

    Deterministic for a seed. Returns (model, training RMSE m/s on the recorded speeds).
    """
    data = features if isinstance(features, VelocityTrainingSet) else None
    if data is not None:
        if speeds is not None:
            raise ValueError("speeds must be None when features is a VelocityTrainingSet (it holds them)")
        features, speeds = data.features, data.speeds
    if augment is not None and not isinstance(augment, SpeedAugmentation):
        raise TypeError(f"augment must be a SpeedAugmentation or None, got {type(augment).__name__}")
    if augment is not None and data is None:
        raise ValueError("augment needs the detections of each box: pass a VelocityTrainingSet")
    x = torch.as_tensor(np.asarray(features, dtype=np.float32))
    y = torch.as_tensor(np.asarray(speeds, dtype=np.float32))
    if x.ndim != 2 or x.shape[1] != 5 or y.shape != (x.shape[0],):
        raise ValueError(f"features must be (n, 5) and speeds (n,), got {tuple(x.shape)} and {tuple(y.shape)}")
    if x.shape[0] == 0:
        raise ValueError("fit_velocity_mlp needs at least one training box")
    gen = torch.Generator().manual_seed(int(seed))
    rng = np.random.default_rng([int(seed), 7])
    with torch.random.fork_rng(devices=[]):  # seeded init without touching the global RNG
        torch.manual_seed(int(seed))
        model = VelocityMLP()
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    n = x.shape[0]
    for _ in range(epochs):
        xe, ye = x, y
        if augment is not None:
            fa, sa = augment.draw(data, rng)
            xe, ye = torch.from_numpy(fa), torch.from_numpy(sa.astype(np.float32))
        perm = torch.randperm(n, generator=gen)
        for k in range(0, n, batch_size):
            idx = perm[k:k + batch_size]
            loss = ((model(xe[idx]) - ye[idx]) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
    with torch.no_grad():
        rmse = float(((model(x) - y) ** 2).mean().sqrt())
    return model.eval(), rmse


@dataclass(frozen=True)
class SpeedRefinement:
    """Parameters of `refine_speeds`.

    window: the search interval is the MLP speed +- window * max(|MLP speed|, 1 m/s);
    bandwidth: m/s, half width of the cluster (RDL Doppler cell 0.064 m/s: ~1.5 cells);
    min_points: detections the cluster needs, else the MLP speed stays;
    min_cos: detections with |cos(heading - line of sight)| below it give no candidate: u = d / cos
    amplifies their noise, and beside the sensor, where the line of sight sweeps over the car, their
    densest cluster is often a wheel's. Defaults chosen on the validation runs of the training
    recordings (min_cos 0.3 / 0.5 / 0.7 / 0.85: speed RMSE 2.13 / 2.10 / 2.01 / 1.99 km/h, MLP alone 2.54)."""

    window: float = 0.25
    bandwidth: float = 0.1
    min_points: int = 5
    min_cos: float = 0.85

    def __post_init__(self) -> None:
        check_settings(self, positive=("window", "bandwidth"), counts=("min_points",))
        v = self.min_cos
        if isinstance(v, bool) or not isinstance(v, numbers.Real) or not 0.0 < v <= 1.0:
            raise ValueError(f"min_cos must be a number in (0, 1], got {v!r}")


def check_settings(obj: object, positive: tuple[str, ...] = (), counts: tuple[str, ...] = (),
                   fractions: tuple[str, ...] = ()) -> None:
    """ValueError naming the first field of `obj` in `positive` that is not a finite number > 0, in
    `fractions` not one in [0, 1], or in `counts` not an integer >= 1 (the refinements' and the box
    refiner's settings). The fields are stored back as plain float / int, also on frozen dataclasses:
    numpy scalars would make a checkpoint that `torch.load(weights_only=True)` refuses."""
    for name in positive + fractions:
        v = getattr(obj, name)
        ok = not isinstance(v, bool) and isinstance(v, numbers.Real) and math.isfinite(v)
        if not ok or (name in positive and v <= 0) or (name in fractions and not 0 <= v <= 1):
            raise ValueError(f"{name} must be a finite number {'in [0, 1]' if name in fractions else '> 0'}, "
                             f"got {v!r}")
        object.__setattr__(obj, name, float(v))
    for name in counts:
        v = getattr(obj, name)
        if isinstance(v, bool) or not isinstance(v, numbers.Integral) or v < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        object.__setattr__(obj, name, int(v))


def snr_weights(snr_db: np.ndarray) -> np.ndarray:
    """Linear SNR weights of a box's detections relative to its strongest (in (0, 1]; no overflow at any
    SNR); detections without a finite SNR get weight 0."""
    snr = np.asarray(snr_db, dtype=np.float64)
    finite = np.isfinite(snr)
    if not finite.any():
        return np.zeros(snr.shape)
    return np.where(finite, 10.0 ** ((np.where(finite, snr, 0.0) - snr[finite].max()) / 10.0), 0.0)


def refine_speeds(pc: PointCloud, boxes: np.ndarray, speeds: np.ndarray, sensor: RadarSensor | None = None,
                  config: SpeedRefinement | None = None) -> np.ndarray:
    """Speeds (K,) m/s (signed along each heading) of boxes (K, 5) refined on the rigid chassis (module
    docstring): per box, the candidates u_i = d_i / cos(heading - phi_i) of its detections (grown by
    `BOX_MARGIN_M`) within the window around `speeds`, each weighted by its linear SNR; the candidate
    whose +-bandwidth neighbourhood holds the most weight wins, and the weighted mean of that
    neighbourhood is the speed. Boxes without a finite MLP speed keep it. One pass of sorting per box:
    no loop over detections. `config` None: `SpeedRefinement()`."""
    config = SpeedRefinement() if config is None else config
    if not isinstance(config, SpeedRefinement):
        raise TypeError(f"config must be a SpeedRefinement or None, got {type(config).__name__}")
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 5)
    s0 = np.asarray(speeds, dtype=np.float64).reshape(-1)
    if s0.shape != (b.shape[0],):
        raise ValueError(f"speeds must have one value per box ({b.shape[0]},), got shape {s0.shape}")
    out = s0.copy()
    if not b.shape[0] or len(pc) == 0:
        return out
    inside = points_in_boxes(pc, b)
    phi = line_of_sight_angle(pc, sensor)
    doppler = np.asarray(pc.doppler, dtype=np.float64)
    snr = np.asarray(pc.snr, dtype=np.float64)
    for k in np.flatnonzero((inside.sum(1) >= config.min_points) & np.isfinite(s0)):
        c = np.cos(b[k, 4] - phi[inside[k]])
        ok = (np.abs(c) >= config.min_cos) & np.isfinite(doppler[inside[k]])
        u = doppler[inside[k]][ok] / c[ok]
        w = snr_weights(snr[inside[k]][ok])
        near = np.abs(u - s0[k]) <= config.window * max(abs(s0[k]), 1.0)
        if near.sum() < config.min_points:
            continue
        order = np.argsort(u[near], kind="stable")
        u, w = u[near][order], w[near][order]
        lo = np.searchsorted(u, u - config.bandwidth, side="left")
        hi = np.searchsorted(u, u + config.bandwidth, side="right")
        cw = np.concatenate([[0.0], np.cumsum(w)])
        best = int(np.argmax(cw[hi] - cw[lo]))
        if hi[best] - lo[best] < config.min_points or not cw[hi[best]] > cw[lo[best]]:
            continue
        sel = slice(lo[best], hi[best])
        out[k] = float((w[sel] * u[sel]).sum() / w[sel].sum())
    return out
