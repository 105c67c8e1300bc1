"""Velocity MLP (paper): speed over ground from a box (x, y, heading) and the mean Doppler of
the detections inside it. Trained on ground-truth boxes, applied to detector boxes."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from perception.types import PointCloud

__all__ = ["BOX_MARGIN_M", "VelocityMLP", "fit_velocity_mlp", "mean_doppler_in_boxes", "points_in_boxes", "velocity_features"]

BOX_MARGIN_M = 0.3  # m added to each side: radar returns scatter ~0.3 m around the contour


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
    count = inside.sum(1)
    total = (inside * pc.doppler[None, :]).sum(1)
    return np.where(count > 0, total / np.maximum(count, 1), 0.0), count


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


def fit_velocity_mlp(features: np.ndarray, speeds: np.ndarray, seed: int, epochs: int = 300,
                     lr: float = 3e-3, batch_size: int = 256) -> tuple[VelocityMLP, float]:
    """Train a `VelocityMLP` (Adam, MSE) on ground-truth features (n, 5) and speeds (n,) m/s.

    Deterministic for a seed. Returns (model, training RMSE m/s).
    """
    x = torch.as_tensor(np.asarray(features, dtype=np.float32))
    y = torch.as_tensor(np.asarray(speeds, dtype=np.float32))
    if x.ndim != 2 or x.shape[1] != 5 or y.shape != (x.shape[0],):
        raise ValueError(f"features must be (n, 5) and speeds (n,), got {tuple(x.shape)} and {tuple(y.shape)}")
    if x.shape[0] == 0:
        raise ValueError("fit_velocity_mlp needs at least one training box")
    gen = torch.Generator().manual_seed(int(seed))
    with torch.random.fork_rng(devices=[]):  # seeded init without touching the global RNG
        torch.manual_seed(int(seed))
        model = VelocityMLP()
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    n = x.shape[0]
    for _ in range(epochs):
        perm = torch.randperm(n, generator=gen)
        for k in range(0, n, batch_size):
            idx = perm[k:k + batch_size]
            loss = ((model(x[idx]) - y[idx]) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
    with torch.no_grad():
        rmse = float(((model(x) - y) ** 2).mean().sqrt())
    return model.eval(), rmse
