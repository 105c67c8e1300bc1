"""Standard tracker: DBSCAN clusters -> centre of gravity -> constant-velocity Kalman filter.

The series-radar baseline of the paper: the measurement is the centroid of the cluster
(its centre of gravity), which lies on the visible edges rather than at the box centre --
the systematic error the extended-object tracker removes. State [x, y, vx, vy] in the
sensor frame (velocity over ground, in sensor axes); measurement noise = sensor noise at the
centroid plus the centroid's sampling spread (cluster covariance / n) plus `cog_sigma`^2.
Heading from the velocity; length and width from the cluster's extent along and across it.
With `ego_motion` (see `perception.tracking.base`) the velocity is over ground: x' = x + (v - v_ego) dt.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from perception.sensors import RadarSensor
from perception.tracking.base import EgoMotion, EgoStep, TrackerBase
from perception.tracking.kalman import kalman_update
from perception.tracking.management import ManagementConfig, TrackCounters
from perception.tracking.measurement import Cluster, ClusterConfig
from perception.types import ObjectEstimate

__all__ = ["StandardTracker", "StandardTrackerConfig"]

_H = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0]])


@dataclass(frozen=True)
class StandardTrackerConfig:
    q_accel: float = 4.0  # (m/s^2)^2/Hz, white-noise acceleration
    init_velocity_sigma: float = 8.0  # m/s
    cog_sigma: float = 0.3  # m, extra centroid noise
    min_speed_for_heading: float = 0.5  # m/s


@dataclass
class _Track:
    counters: TrackCounters
    x: np.ndarray
    P: np.ndarray
    heading: float
    length: float
    width: float
    points: np.ndarray


class StandardTracker(TrackerBase):
    """Centre-of-gravity CV Kalman tracker; a `perception.types.Perceiver`."""

    def __init__(self, sensor: RadarSensor | None = None, config: StandardTrackerConfig | None = None,
                 clustering: ClusterConfig | None = None, management: ManagementConfig | None = None,
                 max_dt: float = 1.0, ego_motion: EgoMotion | None = None) -> None:
        config = StandardTrackerConfig() if config is None else config
        if not isinstance(config, StandardTrackerConfig):
            raise TypeError("config must be a StandardTrackerConfig")
        self.config = config
        super().__init__(sensor, clustering, management, max_dt, ego_motion)

    def _R(self, cl: Cluster) -> np.ndarray:
        return cl.R + cl.scatter / max(cl.n * cl.n, 1) + self.config.cog_sigma ** 2 * np.eye(2)

    def _new_track(self, cl: Cluster, counters: TrackCounters) -> _Track:
        x = np.array([cl.zbar[0], cl.zbar[1], 0.0, 0.0])
        P = np.diag([*np.diag(self._R(cl)), self.config.init_velocity_sigma ** 2, self.config.init_velocity_sigma ** 2])
        tr = _Track(counters, x, P, 0.0, 0.0, 0.0, cl.points)
        self._shape(tr)
        return tr

    def _predict(self, tr: _Track, dt: float, ego: EgoStep) -> None:
        F = np.eye(4)
        F[0, 2] = F[1, 3] = dt
        q = self.config.q_accel
        b = q * np.array([[dt ** 3 / 3, dt ** 2 / 2], [dt ** 2 / 2, dt]])
        Q = np.zeros((4, 4))
        Q[np.ix_([0, 2], [0, 2])] = b
        Q[np.ix_([1, 3], [1, 3])] = b
        tr.x = F @ tr.x
        tr.P = F @ tr.P @ F.T + Q
        if ego.moving:
            tr.x[:2] -= ego.shift
        if ego.rot is not None:  # into the new sensor axes
            G = np.kron(np.eye(2), ego.rot)
            tr.x, tr.P = G @ tr.x, G @ tr.P @ G.T
            tr.heading -= ego.theta

    def _gate_params(self, tr: _Track) -> tuple[np.ndarray, np.ndarray]:
        S = tr.P[:2, :2] + (self.config.cog_sigma ** 2 + 1.0) * np.eye(2)
        return tr.x[:2], S

    def _update(self, tr: _Track, cl: Cluster) -> None:
        tr.x, tr.P, _, _ = kalman_update(tr.x, tr.P, cl.zbar, _H, self._R(cl))
        tr.points = cl.points
        self._shape(tr)

    def _shape(self, tr: _Track) -> None:
        v = tr.x[2:]
        if math.hypot(v[0], v[1]) > self.config.min_speed_for_heading:
            tr.heading = math.atan2(v[1], v[0])
        c, s = math.cos(tr.heading), math.sin(tr.heading)
        u = tr.points @ np.array([[c, -s], [s, c]])
        span = u.max(axis=0) - u.min(axis=0)
        tr.length, tr.width = float(span[0]), float(span[1])

    def _position_sigma(self, tr: _Track) -> float:
        return math.sqrt(max(tr.P[0, 0], tr.P[1, 1]))

    def _estimate(self, tr: _Track) -> ObjectEstimate:
        x, y, vx, vy = (float(v) for v in tr.x)
        ex, ey = self.ego_velocity
        return ObjectEstimate(x, y, vx - float(ex), vy - float(ey), tr.heading, tr.length, tr.width,
                              math.hypot(vx, vy), 1.0, tr.counters.track_id)
