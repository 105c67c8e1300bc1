"""What both trackers share: the Perceiver loop (cluster, predict, associate, update, manage, report).

Ego motion: track states hold positions relative to the sensor but velocities OVER GROUND,
both in the current sensor frame axes. An optional `ego_motion()` callable (the vehicle
bus: CAN speed and yaw rate) gives the sensor frame's velocity over ground (vx, vy) (m/s,
sensor axes) and yaw rate (rad/s) at the time of the frame being processed. The prediction
moves relative positions by (v_object - v_sensor) dt and then rotates every track into the
new sensor axes (by -yaw_rate dt); the Doppler measures los . (v_object - v_sensor).
Output: `ObjectEstimate.vx, vy` = v_object - v_sensor (relative, the frame's rotation not
included, as the environment's truth), `speed` = |v_object| and heading from v_object.
Without `ego_motion` the sensor is taken as standing still.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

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

__all__ = ["MAX_FRAME_DETECTIONS", "EgoMotion", "EgoStep", "TrackerBase"]

EgoMotion = Callable[[], tuple[float, float, float]]

# Clustering keeps each detection's neighbours: a dense frame of n detections costs O(n^2) time and memory
# (a 10,000-detection car-sized blob: seconds and ~1 GB). Real frames are far smaller (the simulated SRR set-up
# gives ~10 a frame at detection level, a few hundred at signal level), so larger ones are refused.
MAX_FRAME_DETECTIONS = 10_000


@dataclass(frozen=True)
class EgoStep:
    """Sensor motion over one prediction step: displacement `shift` (2,) m in the old sensor axes,
    rotation `rot` (2, 2) from old into new axes (R(-theta)), `theta` rad, and the sensor's
    velocity over ground now `velocity` (2,) m/s in the new axes."""

    shift: np.ndarray
    rot: np.ndarray | None
    theta: float
    velocity: np.ndarray

    @property
    def moving(self) -> bool:
        return bool(np.any(self.shift != 0.0))


class TrackerBase:
    """Multi-target tracker skeleton. Subclasses define the track state and its filter steps.

    Subclass hooks: `_new_track(cluster, t)`, `_predict(track, dt, ego: EgoStep)`, `_gate_params(track)`
    -> (centre (2,), S (2, 2)), `_update(track, cluster)`, `_position_sigma(track)`,
    `_estimate(track)` -> ObjectEstimate. `self.ego_velocity` (2,) is the sensor's velocity
    over ground of the current frame (zeros without `ego_motion`).
    """

    def __init__(self, sensor: RadarSensor | None = None, clustering: ClusterConfig | None = None,
                 management: ManagementConfig | None = None, max_dt: float = 1.0,
                 ego_motion: EgoMotion | None = None) -> None:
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
        if ego_motion is not None and not callable(ego_motion):
            raise TypeError(f"ego_motion must be a callable returning (vx, vy, yaw_rate) or None, "
                            f"got {type(ego_motion).__name__}")
        self.max_dt = float(max_dt)  # a longer gap restarts all tracks: predictions are meaningless
        self.ego_motion = ego_motion
        self.reset()

    def reset(self) -> None:
        self.tracks: list = []
        self.t_last: float | None = None
        self._next_id = 1
        self.ego_velocity = np.zeros(2)
        self._ego_yaw_rate = 0.0

    def _read_ego(self) -> tuple[np.ndarray, float]:
        if self.ego_motion is None:
            return np.zeros(2), 0.0
        m = self.ego_motion()
        try:
            vx, vy, w = (float(v) for v in m)
        except (TypeError, ValueError):
            raise ValueError(f"ego_motion() must return (vx, vy, yaw_rate) numbers, got {m!r}") from None
        if not (math.isfinite(vx) and math.isfinite(vy) and math.isfinite(w)):
            raise ValueError(f"ego_motion() returned non-finite values {m!r} (m/s, m/s, rad/s)")
        return np.array([vx, vy]), w

    def _ego_step(self, dt: float, v_now: np.ndarray, w_now: float) -> EgoStep:
        """Trapezoid over the step: mean velocity and yaw rate of the last and this frame."""
        theta = 0.5 * (self._ego_yaw_rate + w_now) * dt
        shift = 0.5 * (self.ego_velocity + v_now) * dt
        rot = None
        if theta != 0.0:
            c, s = math.cos(theta), math.sin(theta)
            rot = np.array([[c, s], [-s, c]])
        return EgoStep(shift, rot, theta, v_now)

    # --- the Perceiver protocol ----------------------------------------------------------
    def update(self, pointcloud: PointCloud, t: float) -> list[ObjectEstimate]:
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f"t must be finite (s), got {t}")
        if self.t_last is not None and t < self.t_last:
            raise ValueError(f"t must not decrease: got {t} after {self.t_last}")
        if isinstance(pointcloud, PointCloud) and len(pointcloud) > MAX_FRAME_DETECTIONS:
            raise ValueError(f"pointcloud has {len(pointcloud)} detections; a tracker takes at most "
                             f"{MAX_FRAME_DETECTIONS} per frame (a radar frame of this package has hundreds)")
        clusters = extract_clusters(pointcloud, self.geometry, self.clustering)
        v_ego, w_ego = self._read_ego()
        if self.t_last is not None and t - self.t_last > self.max_dt:
            self.tracks = []
        dt = 0.0 if self.t_last is None else t - self.t_last
        self.t_last = t
        if self.tracks:
            ego = self._ego_step(dt, v_ego, w_ego)
            for tr in self.tracks:
                self._predict(tr, dt, ego)
        self.ego_velocity, self._ego_yaw_rate = v_ego, w_ego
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

    def _velocity(self, tr) -> tuple[np.ndarray, np.ndarray] | None:
        """Track velocity over ground (2,) m/s and its covariance (2, 2) for the Doppler gate, or None
        (the default) for a tracker whose filter does not use the Doppler: no gate."""
        return None

    def _doppler_compatible(self, clusters: list[Cluster]) -> np.ndarray | None:
        """(T, C) bool: each cluster's median radial velocity over ground within the Doppler gate of
        each track's predicted one, los . v; None without a gate."""
        vs = [self._velocity(tr) for tr in self.tracks]
        if vs[0] is None:
            return None
        m = self.management
        los = np.array([c.los for c in clusters])  # (C, 2)
        ground = np.array([c.doppler for c in clusters]) + los @ self.ego_velocity
        var_c = np.array([c.doppler_var for c in clusters]) + m.doppler_gate_sigma ** 2
        v = np.array([a for a, _ in vs])  # (T, 2)
        P = np.array([b for _, b in vs])  # (T, 2, 2)
        pred = v @ los.T  # (T, C)
        var = var_c[None, :] + np.einsum("ci,tij,cj->tc", los, P, los)
        return (ground[None, :] - pred) ** 2 <= m.doppler_gate_chi2 * var

    def _associate(self, clusters: list[Cluster]) -> dict[int, list[int]]:
        if not self.tracks or not clusters:
            return {}
        params = [self._gate_params(tr) for tr in self.tracks]
        centres = np.array([p[0] for p in params])
        S = np.array([p[1] for p in params])
        centroids = np.array([c.zbar for c in clusters])
        allowed = self._doppler_compatible(clusters)
        pairs, gated = associate(centres, S, centroids, self.management.gate_chi2, allowed)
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
    seen = [c.mounts_seen if c.mounts_seen is not None else c.viewpoint[None] for c in clusters]
    per_point = all(c.point_doppler is not None and c.point_sensor is not None for c in clusters)
    return Cluster(pts, zbar, d.T @ d, R, dop, dvar, los, vp, np.unique(np.concatenate(seen), axis=0),
                   np.concatenate([c.point_doppler for c in clusters]) if per_point else None,
                   np.concatenate([c.point_sensor for c in clusters]) if per_point else None)
