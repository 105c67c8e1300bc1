"""DBSCAN with one epsilon per dimension (paper, section II: "DBSCAN with two epsilons").

The neighbourhood of a point is an axis-aligned ellipsoid with semi-axes ``eps``:
each coordinate d is divided by ``eps[d]`` and scikit-learn's DBSCAN runs with
``eps=1.0`` on the scaled coordinates. The combined metric is therefore the Euclidean
distance in scaled space, ``sqrt(sum_d ((a_d - b_d) / eps_d)^2)``, and two points are
neighbours when it is <= 1 (scikit-learn's inclusive bound). A point is a core point when
its neighbourhood, the point itself included, holds at least ``min_samples`` points.

Labels are integers, ``-1`` for noise, clusters numbered 0, 1, ... in the order
scikit-learn discovers them (input order); the same input gives the same labels.

Functions:

- `dbscan(points, eps, min_samples)`: plain arrays, shape (n_points, n_dims).
- `cluster_pointcloud(pc, fields, eps, min_samples)`: the same on fields of a `PointCloud`.
- `cluster_two_planes(pc, eps_xy, eps_rd, min_samples)`: the paper's two-plane
  clustering: x-y first, then every x-y cluster split in the range-Doppler plane.
"""

from __future__ import annotations

import numbers
from typing import Sequence

import numpy as np
from sklearn.cluster import DBSCAN

from perception.types import POINT_DTYPE, PointCloud

__all__ = ["dbscan", "cluster_pointcloud", "cluster_two_planes"]

NOISE = -1


def _check_eps(eps: Sequence[float], n_dims: int, name: str) -> np.ndarray:
    try:
        values = np.asarray(eps, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a sequence of {n_dims} positive numbers, got {eps!r}") from exc
    if values.ndim != 1 or values.shape[0] != n_dims:
        raise ValueError(f"{name} must give one epsilon per dimension ({n_dims}), got {eps!r}")
    if not np.all(np.isfinite(values)) or not np.all(values > 0):
        raise ValueError(f"{name} must be finite and > 0 in every dimension, got {eps!r}")
    return values


def _check_min_samples(min_samples: int) -> int:
    if isinstance(min_samples, bool) or not isinstance(min_samples, numbers.Integral):
        raise ValueError(f"min_samples must be an integer >= 1, got {min_samples!r}")
    if min_samples < 1:
        raise ValueError(f"min_samples must be >= 1, got {min_samples}")
    return int(min_samples)


def _dbscan_unit(scaled: np.ndarray, min_samples: int) -> np.ndarray:
    """DBSCAN with eps=1 on already scaled, validated, non-empty coordinates."""
    labels = DBSCAN(eps=1.0, min_samples=min_samples, metric="euclidean").fit_predict(scaled)
    return labels.astype(np.int64, copy=False)


def dbscan(points: np.ndarray, eps: Sequence[float], min_samples: int = 3) -> np.ndarray:
    """Cluster `points` (n_points, n_dims) with one epsilon per dimension.

    Args:
        points: coordinates, shape (n_points, n_dims), finite (any units; `eps` in the same).
        eps: neighbourhood semi-axis per dimension, length n_dims, each > 0.
        min_samples: points (itself included) a neighbourhood needs for a core point, >= 1.

    Returns:
        int64 labels, shape (n_points,): cluster index >= 0, or -1 for noise.

    Raises:
        ValueError: `points` not 2-D or containing NaN/inf, bad `eps` or `min_samples`.
    """
    arr = np.asarray(points, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] < 1:
        raise ValueError(f"points must have shape (n_points, n_dims) with n_dims >= 1, got {arr.shape}")
    eps_arr = _check_eps(eps, arr.shape[1], "eps")
    min_samples = _check_min_samples(min_samples)
    if not np.all(np.isfinite(arr)):
        raise ValueError("points contains NaN or infinite values")
    if arr.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    return _dbscan_unit(arr / eps_arr, min_samples)


def _field_columns(pc: PointCloud, fields: Sequence[str]) -> np.ndarray:
    if not isinstance(pc, PointCloud):
        raise TypeError(f"pc must be a perception.types.PointCloud, got {type(pc).__name__}")
    if isinstance(fields, str) or len(fields) == 0:
        raise ValueError(f"fields must be a non-empty sequence of field names, got {fields!r}")
    unknown = [f for f in fields if f not in POINT_DTYPE.names]
    if unknown:
        raise ValueError(f"fields: unknown PointCloud fields {unknown}; allowed: {list(POINT_DTYPE.names)}")
    columns = np.column_stack([np.asarray(pc.data[f], dtype=np.float64) for f in fields]) if len(pc) else (
        np.zeros((0, len(fields)), dtype=np.float64)
    )
    bad = [f for i, f in enumerate(fields) if not np.all(np.isfinite(columns[:, i]))]
    if bad:
        raise ValueError(f"pc: fields {bad} contain NaN or infinite values")
    return columns


def cluster_pointcloud(
    pc: PointCloud,
    fields: Sequence[str] = ("x", "y"),
    eps: Sequence[float] = (1.0, 1.0),
    min_samples: int = 3,
) -> np.ndarray:
    """DBSCAN over the given fields of a `PointCloud`, one epsilon per field (field units).

    Returns int64 labels, shape (len(pc),), -1 for noise.
    """
    columns = _field_columns(pc, fields)
    eps_arr = _check_eps(eps, len(fields), "eps")
    min_samples = _check_min_samples(min_samples)
    if columns.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    return _dbscan_unit(columns / eps_arr, min_samples)


def cluster_two_planes(
    pc: PointCloud,
    eps_xy: Sequence[float],
    eps_rd: Sequence[float],
    min_samples: int = 3,
) -> np.ndarray:
    """Two-plane DBSCAN of the paper: cluster in x-y, then split each cluster in range-Doppler.

    Args:
        pc: the radar frame.
        eps_xy: (x_eps, y_eps) in m.
        eps_rd: (range_eps in m, doppler_eps in m/s).
        min_samples: used by both stages.

    Returns:
        int64 labels, shape (len(pc),), unique across the frame (0, 1, ...), -1 for noise.
        A detection is noise when it is noise in x-y, or when, within its x-y cluster, it
        belongs to no dense range-Doppler region.

    The second stage runs as one DBSCAN over (range/range_eps, doppler/doppler_eps,
    2 * xy_label): points of different x-y clusters are at least 2 > 1 apart in scaled
    space, so they are never neighbours and each x-y cluster is split on its own.
    """
    xy = _field_columns(pc, ("x", "y"))
    rd = _field_columns(pc, ("range", "doppler"))
    eps_xy_arr = _check_eps(eps_xy, 2, "eps_xy")
    eps_rd_arr = _check_eps(eps_rd, 2, "eps_rd")
    min_samples = _check_min_samples(min_samples)
    labels = np.full(xy.shape[0], NOISE, dtype=np.int64)
    if xy.shape[0] == 0:
        return labels
    xy_labels = _dbscan_unit(xy / eps_xy_arr, min_samples)
    member = xy_labels >= 0
    if not np.any(member):
        return labels
    scaled = np.column_stack([rd[member] / eps_rd_arr, 2.0 * xy_labels[member].astype(np.float64)])
    labels[member] = _dbscan_unit(scaled, min_samples)
    return labels

