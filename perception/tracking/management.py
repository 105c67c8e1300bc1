"""Track management shared by the trackers: association (gating + Hungarian), initiation, confirmation, deletion.

- Association: cost of track i and cluster j is the squared Mahalanobis distance of the
  cluster centroid to the predicted centre under S_i (prediction + spread + noise) plus
  log det S_i; pairs beyond the chi-square gate are not allowed; the assignment is the
  Hungarian optimum. Clusters left over but inside the gate of an assigned track are merged
  into it (one car split into several clusters); the rest start tentative tracks if they
  hold at least `min_points_to_initiate` detections.
- Initiator: a tentative track is confirmed after `confirm_hits` hits within its first
  `confirm_window` frames, and dropped as soon as that can no longer happen.
- Duplicates: of two tracks whose centres lie within each other's `duplicate_chi2` gate
  (one object split into two clusters at birth), the one with fewer hits is dropped.
- Deleter: a confirmed track is deleted after `delete_misses` consecutive misses, or when
  its position standard deviation exceeds `max_position_sigma`.
- Output: confirmed tracks that were updated within the last `max_coast_frames` frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

__all__ = ["ManagementConfig", "TrackCounters", "associate"]


@dataclass(frozen=True)
class ManagementConfig:
    gate_chi2: float = 13.8  # 2 dof, 99.9 %
    merge_chi2: float = 9.0  # extra clusters this close (3 sigma, extent included) to an assigned track merge into it
    min_points_to_initiate: int = 2  # a lone detection (clutter) never starts a track
    # Doppler gate (1 dof, 99.9 %) of a cluster's radial velocity over ground against a track's predicted
    # one; model sigma for wheels and rotation (m/s). A moving car beside a parked one stays its own track.
    doppler_gate_chi2: float = 10.8
    doppler_gate_sigma: float = 0.5
    # two tracks whose centres are this close (both ways, extent in S) are one object: a car seen
    # only at its front and rear corners by the SRR splits into two clusters 4 m apart and, with
    # 2.0, into two half-car tracks (passing runs: length -30 %)
    duplicate_chi2: float = 6.0
    confirm_hits: int = 3
    confirm_window: int = 4
    delete_misses: int = 5
    max_coast_frames: int = 2
    max_position_sigma: float = 5.0  # m

    def __post_init__(self) -> None:
        if not self.gate_chi2 > 0:
            raise ValueError(f"gate_chi2 must be > 0, got {self.gate_chi2}")
        if not 1 <= self.confirm_hits <= self.confirm_window:
            raise ValueError(f"need 1 <= confirm_hits <= confirm_window, got {self.confirm_hits}, {self.confirm_window}")
        if self.delete_misses < 1 or self.max_coast_frames < 0:
            raise ValueError("delete_misses must be >= 1 and max_coast_frames >= 0")


@dataclass
class TrackCounters:
    """Bookkeeping of one track: id, hits and frames since birth, consecutive misses, confirmation."""

    track_id: int
    age: int = 1
    hits: int = 1
    misses: int = 0
    confirmed: bool = False

    def hit(self, cfg: ManagementConfig) -> None:
        self.age += 1
        self.hits += 1
        self.misses = 0
        if not self.confirmed and self.hits >= cfg.confirm_hits and self.age <= cfg.confirm_window:
            self.confirmed = True

    def miss(self) -> None:
        self.age += 1
        self.misses += 1

    def dead(self, cfg: ManagementConfig, position_sigma: float) -> bool:
        if not np.isfinite(position_sigma) or position_sigma > cfg.max_position_sigma:
            return True
        if self.confirmed:
            return self.misses >= cfg.delete_misses
        # tentative: can it still reach confirm_hits inside the window?
        return self.hits + (cfg.confirm_window - self.age) < cfg.confirm_hits

    def reported(self, cfg: ManagementConfig) -> bool:
        return self.confirmed and self.misses <= cfg.max_coast_frames


def associate(centres: np.ndarray, S: np.ndarray, centroids: np.ndarray, gate_chi2: float,
              allowed: np.ndarray | None = None) -> tuple[list[tuple[int, int]], np.ndarray]:
    """Hungarian assignment of clusters (C, 2) to tracks (T, 2) with innovation covariances S (T, 2, 2).

    Returns (pairs [(track, cluster)], gated (T, C) bool: squared Mahalanobis distance <= gate_chi2, and
    `allowed` (T, C) where given, e.g. the Doppler gate).
    """
    T, C = centres.shape[0], centroids.shape[0]
    if T == 0 or C == 0:
        return [], np.zeros((T, C), dtype=bool)
    d = centroids[None, :, :] - centres[:, None, :]  # (T, C, 2)
    Sinv = np.linalg.inv(S)
    m2 = np.einsum("tci,tij,tcj->tc", d, Sinv, d)
    gated = m2 <= gate_chi2
    if allowed is not None:
        gated &= allowed
    cost = m2 + np.linalg.slogdet(S)[1][:, None]
    big = 1e6 + np.abs(cost).max()
    rows, cols = linear_sum_assignment(np.where(gated, cost, big))
    pairs = [(int(r), int(c)) for r, c in zip(rows, cols) if gated[r, c]]
    return pairs, gated
