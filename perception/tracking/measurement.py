"""From a radar frame to cluster measurements: DBSCAN (perception.clustering), then per-cluster statistics.

A `Cluster` holds the detections of one DBSCAN cluster in the fusion (sensor) frame and
what the filters need: centroid (m), scatter matrix sum_i (z_i - zbar)(z_i - zbar)' (m^2),
the Cartesian sensor noise R at the centroid (from range and azimuth accuracy), the median
Doppler (m/s, positive receding) and the line-of-sight unit vector of the median-Doppler
detection(s) (from its own mount, so for a rigid translating body Doppler = los . v).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from threadpoolctl import ThreadpoolController

from perception.clustering import dbscan
from perception.sensors import RadarSensor
from perception.types import MAX_ABS_MEASURED, PointCloud

__all__ = ["Cluster", "ClusterConfig", "SensorGeometry", "extract_clusters", "ground_radial_velocity",
           "single_linkage_labels", "summarise"]

_THREADPOOLS: ThreadpoolController | None = None


def one_thread():
    """Run scikit-learn's OpenMP kernels single-threaded: a frame has tens to hundreds of points, and a
    thread team on a loaded machine costs tens of ms of spin-waiting (measured: 44 ms vs 0.6 ms)."""
    global _THREADPOOLS
    if _THREADPOOLS is None:
        _THREADPOOLS = ThreadpoolController()
    return _THREADPOOLS.limit(limits=1, user_api="openmp")


# frames up to this many detections with min_samples 1 are clustered here (an n x n distance
# matrix) instead of by scikit-learn, whose input checks alone cost ~0.4 ms a call
SMALL_FRAME = 256


def single_linkage_labels(xy: np.ndarray, eps_xy: tuple[float, float]) -> np.ndarray:
    """DBSCAN with min_samples 1, exactly: connected components of the graph linking points whose
    eps-scaled distance is <= 1. xy (n, 2) finite, m; labels (n,) int64, numbered in the order of
    their first point (as scikit-learn's). Vectorised label propagation with pointer jumping."""
    u = xy / np.asarray(eps_xy, dtype=np.float64)
    n = u.shape[0]
    d = u[:, None, :] - u[None, :, :]
    linked = np.einsum("ijk,ijk->ij", d, d) <= 1.0
    lab = np.arange(n)
    while True:
        new = np.where(linked, lab[None, :], n).min(axis=1)
        new = new[new]
        if np.array_equal(new, lab):
            break
        lab = new
    roots, first, inv = np.unique(lab, return_index=True, return_inverse=True)
    rank = np.empty(roots.size, dtype=np.int64)
    rank[np.argsort(first)] = np.arange(roots.size)
    return rank[inv.ravel()]


@dataclass(frozen=True)
class ClusterConfig:
    """DBSCAN parameters in the x-y plane: semi-axes `eps_xy` (m) and `min_samples`."""

    eps_xy: tuple[float, float] = (2.5, 2.5)  # about half a car length: its sparse detections stay one cluster
    min_samples: int = 1

    @classmethod
    def for_sensor(cls, sensor: RadarSensor | None) -> ClusterConfig:
        # sparse series radar (~10 detections per car): any detection may seed a cluster;
        # dense research radar (~700 per frame, clutter): ask for a dense neighbourhood
        if sensor is not None and sensor.range_resolution_m < 0.3:
            return cls(eps_xy=(0.8, 0.8), min_samples=3)
        return cls()


@dataclass(frozen=True)
class SensorGeometry:
    """Mount positions (n_mounts, 2) in the fusion frame and 1-sigma range / azimuth noise."""

    mounts: np.ndarray
    range_sigma: float
    azimuth_sigma: float
    doppler_sigma: float

    @classmethod
    def from_sensor(cls, sensor: RadarSensor | None) -> SensorGeometry:
        if sensor is None:  # a single radar at the origin, SRR-like accuracy
            return cls(np.zeros((1, 2)), 0.2, math.radians(1.3), 0.1)
        if not isinstance(sensor, RadarSensor):
            raise TypeError(f"sensor must be a perception.sensors.RadarSensor or None, got {type(sensor).__name__}")
        mounts = np.array([(m.x, m.y) for m in sensor.mounts], dtype=np.float64)
        # uniform quantisation of one resolution cell, floored at 5 cm
        return cls(mounts, max(sensor.range_resolution_m / math.sqrt(12.0), 0.05),
                   math.radians(sensor.azimuth_accuracy_deg), max(sensor.doppler_resolution_mps, 0.05))


@dataclass(frozen=True)
class Cluster:
    points: np.ndarray  # (n, 2) m
    zbar: np.ndarray  # (2,)
    scatter: np.ndarray  # (2, 2)
    R: np.ndarray  # (2, 2) sensor noise at the centroid
    doppler: float  # median Doppler, m/s
    doppler_var: float  # its variance (MAD-based), (m/s)^2
    los: np.ndarray  # (2,) line of sight of the median-Doppler detection(s) (mean of two: not renormalised)
    viewpoint: np.ndarray  # (2,) mean mount position of its detections
    mounts_seen: np.ndarray | None = None  # (m, 2) positions of the mounts that contributed detections
    point_doppler: np.ndarray | None = None  # (n,) Doppler of each detection, m/s
    point_sensor: np.ndarray | None = None  # (n,) mount index of each detection

    @property
    def n(self) -> int:
        return self.points.shape[0]


def _points(pc: PointCloud) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    xy = np.column_stack([pc.x, pc.y]).astype(np.float64) if len(pc) else np.zeros((0, 2))
    doppler = np.asarray(pc.doppler, dtype=np.float64)
    sensor = np.asarray(pc.sensor, dtype=np.int64)
    return xy, doppler, sensor


def extract_clusters(pc: PointCloud, geometry: SensorGeometry, config: ClusterConfig,
                     max_abs_coordinate: float = 1e4) -> list[Cluster]:
    """Cluster a frame and summarise each cluster. Non-finite or absurd (> max_abs_coordinate m, Doppler beyond
    MAX_ABS_MEASURED) detections are dropped."""
    if not isinstance(pc, PointCloud):
        raise TypeError(f"pointcloud must be a perception.types.PointCloud, got {type(pc).__name__}")
    xy, doppler, sensor = _points(pc)
    ok = (np.all(np.isfinite(xy), axis=1) & (np.abs(doppler) <= MAX_ABS_MEASURED)
          & np.all(np.abs(xy) < max_abs_coordinate, axis=1))
    if len(geometry.mounts) and np.any(ok & ((sensor < 0) | (sensor >= len(geometry.mounts)))):
        raise ValueError(f"pointcloud.sensor holds mount indices outside 0..{len(geometry.mounts) - 1} "
                         "of the tracker's sensor set-up")
    xy, doppler, sensor = xy[ok], doppler[ok], sensor[ok]
    if xy.shape[0] == 0:
        return []
    if config.min_samples == 1 and xy.shape[0] <= SMALL_FRAME:
        labels = single_linkage_labels(xy, config.eps_xy)
    else:
        with one_thread():
            labels = dbscan(xy, config.eps_xy, config.min_samples)
    return summarise(xy, doppler, sensor, labels, geometry)


def _line_of_sight(xy: np.ndarray, sensor: np.ndarray, geometry: SensorGeometry) -> np.ndarray:
    """(n, 2) unit vectors from each detection's mount to it."""
    rel = xy - geometry.mounts[sensor]
    return rel / np.maximum(np.hypot(rel[:, 0], rel[:, 1]), 1e-3)[:, None]


def summarise(xy: np.ndarray, doppler: np.ndarray, sensor: np.ndarray, labels: np.ndarray,
              geometry: SensorGeometry) -> list[Cluster]:
    """The Cluster of each label >= 0 (noise -1 dropped): detections xy (n, 2) m, Doppler (n,) m/s and
    mount index (n,), all clusters in one pass over the detections (no loop per detection)."""
    keep = labels >= 0
    if not keep.any():
        return []
    xy, doppler, labels, sensor = xy[keep], doppler[keep], labels[keep], sensor[keep]
    mount_xy = geometry.mounts[sensor]
    los = _line_of_sight(xy, sensor, geometry)
    # per-cluster statistics in one pass over the detections (no loop per detection)
    k = int(labels.max()) + 1
    n = np.bincount(labels, minlength=k).astype(np.float64)
    present = n > 0

    def mean_of(v: np.ndarray) -> np.ndarray:
        return np.stack([np.bincount(labels, v[:, j], k) for j in range(v.shape[1])], axis=1) / np.maximum(n, 1)[:, None]

    zbar = mean_of(xy)
    d = xy - zbar[labels]
    outer = np.stack([d[:, 0] * d[:, 0], d[:, 0] * d[:, 1], d[:, 1] * d[:, 1]], axis=1)
    sc = np.stack([np.bincount(labels, outer[:, j], k) for j in range(3)], axis=1)
    vp = mean_of(mount_xy)
    los_mean = mean_of(los)
    c = zbar - vp
    r = np.maximum(np.hypot(c[:, 0], c[:, 1]), 0.1)
    cb, sb = c[:, 0] / r, c[:, 1] / r
    J = np.stack([np.stack([cb, -r * sb], -1), np.stack([sb, r * cb], -1)], -2)  # (k, 2, 2)
    R = (J * np.array([geometry.range_sigma ** 2, geometry.azimuth_sigma ** 2])) @ np.swapaxes(J, -1, -2)
    # median and MAD of the Doppler per cluster: wheel detections spread over [0, 2v] and would
    # pull a mean towards 0
    order = np.lexsort((doppler, labels))
    ds, ls = doppler[order], labels[order]
    start = np.concatenate([[0], np.cumsum(n)[:-1]]).astype(np.int64)
    cnt = n.astype(np.int64)
    lo, hi = start + (cnt - 1) // 2, start + cnt // 2
    med = 0.5 * (ds[np.minimum(lo, len(ds) - 1)] + ds[np.minimum(hi, len(ds) - 1)])
    dev = np.abs(ds - med[ls])
    dev_sorted = dev[np.lexsort((dev, ls))]
    mad = 1.4826 * 0.5 * (dev_sorted[np.minimum(lo, len(ds) - 1)] + dev_sorted[np.minimum(hi, len(ds) - 1)])
    dvar = np.maximum(mad * mad, geometry.doppler_sigma ** 2) / np.maximum(n, 1)
    # the line of sight that goes with the median: of the median detection(s) themselves (a car
    # beside a front and a rear corner radar has Dopplers of both signs; their mean line of sight
    # is lateral and would turn a median of +-3 m/s into a lateral velocity)
    los_sorted = los[order]
    los_mean = 0.5 * (los_sorted[np.minimum(lo, len(ds) - 1)] + los_sorted[np.minimum(hi, len(ds) - 1)])
    out: list[Cluster] = []
    seen = np.zeros((k, len(geometry.mounts)), dtype=bool)
    seen[labels, sensor] = True
    for j in np.flatnonzero(present):
        member = labels == j
        scatter = np.array([[sc[j, 0], sc[j, 1]], [sc[j, 1], sc[j, 2]]])
        out.append(Cluster(xy[member], zbar[j], scatter, R[j], float(med[j]), float(dvar[j]), los_mean[j], vp[j],
                           geometry.mounts[seen[j]], doppler[member], sensor[member]))
    return out


def ground_radial_velocity(points: np.ndarray, doppler: np.ndarray, sensor: np.ndarray, geometry: SensorGeometry,
                           ego_velocity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(radial velocity over ground (n,) m/s, line of sight (n, 2)) of detections: Doppler = los . (v - v_ego)."""
    los = _line_of_sight(points, sensor, geometry)
    return doppler + los @ np.asarray(ego_velocity, dtype=np.float64), los
