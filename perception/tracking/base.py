"""What both trackers share: the Perceiver loop (cluster, predict, associate, update, manage, report)."""

from __future__ import annotations

import math

import numpy as np

from perception.sensors import RadarSensor
from perception.tracking.management import ManagementConfig, TrackCounters, associate
from perception.tracking.measurement import (
    Cluster,
    ClusterConfig,
    SensorGeometry,
    extract_clusters,
)
from perception.types import ObjectEstimate, PointCloud

__all__ = ["TrackerBase"]


class TrackerBase:
    """Multi-target tracker skeleton. Subclasses define the track state and its filter steps.

    Subclass hooks: `_new_track(cluster, t)`, `_predict(track, dt)`, `_gate_params(track)`
    -> (centre (2,), S (2, 2)), `_update(track, cluster)`, `_position_sigma(track)`,
    `_estimate(track)` -> ObjectEstimate.
    """

    def __init__(self, sensor: RadarSensor | None = None, clustering: ClusterConfig | None = None,
                 management: ManagementConfig | None = None, max_dt: float = 1.0) -> None:
        if sensor is not None and not isinstance(sensor, RadarSensor):
            raise TypeError(f"sensor must be a perception.sensors.RadarSensor or None, got {type(sensor).__name__}")
        management = ManagementConfig() if management is None else management
        if not isinstance(management, ManagementConfig):
            raise TypeError("management must be a ManagementConfig")
        if not (isinstance(max_dt, (int, float)) and max_dt > 0):
            raise ValueError(f"max_dt must be > 0 (s), got {max_dt!r}")
        self.sensor = sensor
        self.geometry = SensorGeometry.from_sensor(sensor)
        self.clustering = ClusterConfig.for_sensor(sensor) if clustering is None else clustering
        self.management = management
        self.max_dt = float(max_dt)  # a longer gap restarts all tracks: predictions are meaningless
        self.reset()

    def reset(self) -> None:
        self.tracks: list = []
        self.t_last: float | None = None
        self._next_id = 1

    # --- the Perceiver protocol ----------------------------------------------------------
    def update(self, pointcloud: PointCloud, t: float) -> list[ObjectEstimate]:
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f"t must be finite (s), got {t}")
        if self.t_last is not None and t < self.t_last:
            raise ValueError(f"t must not decrease: got {t} after {self.t_last}")
        clusters = extract_clusters(pointcloud, self.geometry, self.clustering)
        if self.t_last is not None and t - self.t_last > self.max_dt:
            self.tracks = []
        dt = 0.0 if self.t_last is None else t - self.t_last
        self.t_last = t
        for tr in self.tracks:
            self._predict(tr, dt)
        assigned = self._associate(clusters)
        used = set()
        for ti, cis in assigned.items():
            tr = self.tracks[ti]
            self._update(tr, _merge([clusters[c] for c in cis]))
            tr.counters.hit(self.management)
            used.update(cis)
        for ti, tr in enumerate(self.tracks):
            if ti not in assigned:
                tr.counters.miss()
        self.tracks = [tr for tr in self.tracks if not tr.counters.dead(self.management, self._position_sigma(tr))]
        self._drop_duplicates()
        for ci, cl in enumerate(clusters):
            if ci not in used and cl.n >= self.management.min_points_to_initiate:
                self.tracks.append(self._new_track(cl, self._take_id()))
        return [self._estimate(tr) for tr in self.tracks if tr.counters.reported(self.management)]

    # --- helpers ---------------------------------------------------------------------------
    def _take_id(self) -> TrackCounters:
        c = TrackCounters(self._next_id)
        self._next_id += 1
        return c

    def _drop_duplicates(self) -> None:
        """Two tracks on one object (a car split into clusters at birth): keep the one with more hits."""
        if len(self.tracks) < 2:
            return
        params = [self._gate_params(tr) for tr in self.tracks]
        centres = np.array([p[0] for p in params])
        S = np.array([p[1] for p in params])
        m2 = _mahalanobis2(centres, S, centres)  # (T, T): centre j seen from track i
        close = (m2 <= self.management.duplicate_chi2) & (m2.T <= self.management.duplicate_chi2)
        hits = np.array([tr.counters.hits for tr in self.tracks])
        keep = np.ones(len(self.tracks), dtype=bool)
        for i, j in zip(*np.nonzero(np.triu(close, 1))):
            if keep[i] and keep[j]:
                keep[j if (hits[j], -j) < (hits[i], -i) else i] = False
        self.tracks = [tr for tr, k in zip(self.tracks, keep) if k]

    def _associate(self, clusters: list[Cluster]) -> dict[int, list[int]]:
        if not self.tracks or not clusters:
            return {}
        params = [self._gate_params(tr) for tr in self.tracks]
        centres = np.array([p[0] for p in params])
        S = np.array([p[1] for p in params])
        centroids = np.array([c.zbar for c in clusters])
        pairs, gated = associate(centres, S, centroids, self.management.gate_chi2)
        merge = gated & (_mahalanobis2(centres, S, centroids) <= self.management.merge_chi2)
        out: dict[int, list[int]] = {ti: [ci] for ti, ci in pairs}
        taken = {ci for _, ci in pairs}
        for ci in range(len(clusters)):
            if ci in taken:
                continue
            owners = [ti for ti in out if merge[ti, ci]]
            if owners:  # a split car: merge into the closest assigned track
                best = min(owners, key=lambda ti: float(np.sum((centroids[ci] - centres[ti]) ** 2)))
                out[best].append(ci)
        return out


def _mahalanobis2(centres: np.ndarray, S: np.ndarray, points: np.ndarray) -> np.ndarray:
    d = points[None, :, :] - centres[:, None, :]
    return np.einsum("tci,tij,tcj->tc", d, np.linalg.inv(S), d)


def _merge(clusters: list[Cluster]) -> Cluster:
    if len(clusters) == 1:
        return clusters[0]
    pts = np.concatenate([c.points for c in clusters])
    n = np.array([c.n for c in clusters], dtype=np.float64)
    zbar = pts.mean(axis=0)
    d = pts - zbar
    w = n / n.sum()
    dop = float(np.sum(w * [c.doppler for c in clusters]))
    dvar = float(np.sum(w * w * [c.doppler_var for c in clusters]))
    los = np.sum(w[:, None] * np.array([c.los for c in clusters]), axis=0)
    vp = np.sum(w[:, None] * np.array([c.viewpoint for c in clusters]), axis=0)
    R = np.sum(w[:, None, None] * np.array([c.R for c in clusters]), axis=0)
    return Cluster(pts, zbar, d.T @ d, R, dop, dvar, los, vp)
