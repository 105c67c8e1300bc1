"""DBSCAN with one epsilon per dimension, on arrays, PointClouds and in two planes."""

import math

import numpy as np
import pytest

from perception.clustering import cluster_pointcloud, cluster_two_planes, dbscan
from perception.types import PointCloud


def two_blobs_and_noise(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    a = rng.normal([0.0, 0.0], 0.2, size=(30, 2))
    b = rng.normal([10.0, 5.0], 0.2, size=(25, 2))
    # Noise points far from the blobs and from each other (a 6 m grid, jittered).
    gx, gy = np.meshgrid([-20.0, -14.0, 22.0, 28.0], [-20.0, 20.0])
    noise = np.column_stack([gx.ravel(), gy.ravel()]) + rng.uniform(-0.5, 0.5, size=(8, 2))
    points = np.vstack([a, b, noise])
    truth = np.r_[np.zeros(30, int), np.ones(25, int), -np.ones(8, int)]
    return points, truth


def test_two_blobs_and_noise():
    points, truth = two_blobs_and_noise(np.random.default_rng(1))
    labels = dbscan(points, eps=(1.0, 1.0), min_samples=3)
    assert labels.shape == (len(points),)
    assert labels.dtype == np.int64
    assert set(labels[truth == 0]) == {labels[0]} and labels[0] >= 0
    assert set(labels[truth == 1]) == {labels[30]} and labels[30] >= 0
    assert labels[0] != labels[30]
    np.testing.assert_array_equal(labels[truth == -1], -1)
    assert set(labels) == {-1, 0, 1}


def test_anisotropic_eps():
    # A column of points 0.5 apart in x and a second column 3 m away in y.
    x = np.arange(6) * 0.5
    points = np.vstack([np.column_stack([x, np.zeros(6)]), np.column_stack([x, np.full(6, 3.0)])])
    wide = dbscan(points, eps=(1.0, 4.0), min_samples=3)
    assert len(set(wide)) == 1 and wide[0] >= 0
    narrow = dbscan(points, eps=(1.0, 1.0), min_samples=3)
    assert len(set(narrow[:6])) == 1 and len(set(narrow[6:])) == 1
    assert narrow[0] != narrow[6] and -1 not in narrow


def test_scaling_equivalence():
    rng = np.random.default_rng(7)
    points = rng.uniform(0.0, 10.0, size=(200, 3))
    eps = np.array([0.8, 2.5, 0.3])
    np.testing.assert_array_equal(dbscan(points, eps, 4), dbscan(points / eps, (1.0, 1.0, 1.0), 4))
    scale = np.array([3.0, 0.5, 10.0])
    np.testing.assert_array_equal(dbscan(points, eps, 4), dbscan(points * scale, eps * scale, 4))


def test_deterministic():
    points, _ = two_blobs_and_noise(np.random.default_rng(3))
    np.testing.assert_array_equal(dbscan(points, (1.0, 1.0)), dbscan(points.copy(), (1.0, 1.0)))


def test_min_samples_one_has_no_noise():
    points, _ = two_blobs_and_noise(np.random.default_rng(2))
    assert np.all(dbscan(points, (1.0, 1.0), min_samples=1) >= 0)


def test_cluster_pointcloud_fields():
    points, truth = two_blobs_and_noise(np.random.default_rng(1))
    pc = PointCloud.from_fields(x=points[:, 0], y=points[:, 1])
    np.testing.assert_array_equal(cluster_pointcloud(pc), dbscan(points, (1.0, 1.0), 3))
    # Range-azimuth works as well (any numeric fields).
    rd = cluster_pointcloud(pc, fields=("range", "doppler"), eps=(1.0, 0.5), min_samples=3)
    assert rd.shape == (len(pc),)


def test_two_plane_split_by_doppler():
    rng = np.random.default_rng(5)
    # Two objects on top of each other in x-y (e.g. a crossing car and a pedestrian)
    # at 3 m/s and -2 m/s; a third object elsewhere.
    n = 20
    x = np.r_[rng.normal(10.0, 0.3, 2 * n), rng.normal(20.0, 0.3, n)]
    y = np.r_[rng.normal(0.0, 0.3, 2 * n), rng.normal(-5.0, 0.3, n)]
    doppler = np.r_[np.full(n, 3.0), np.full(n, -2.0), np.full(n, 1.0)] + rng.normal(0.0, 0.05, 3 * n)
    pc = PointCloud.from_fields(x=x, y=y, doppler=doppler)
    xy_only = cluster_pointcloud(pc, eps=(1.0, 1.0))
    assert xy_only[0] == xy_only[n] >= 0  # one blob in x-y
    labels = cluster_two_planes(pc, eps_xy=(1.0, 1.0), eps_rd=(1.0, 0.5), min_samples=3)
    groups = [set(labels[:n]), set(labels[n : 2 * n]), set(labels[2 * n :])]
    assert all(len(g) == 1 for g in groups)
    ids = [next(iter(g)) for g in groups]
    assert min(ids) >= 0 and len(set(ids)) == 3  # unique across the frame
    assert set(labels) == {0, 1, 2}


def test_two_plane_labels_unique_across_xy_clusters():
    # Two separate x-y objects with identical range-Doppler content must not share a label.
    n = 10
    az = np.r_[np.full(n, 0.3), np.full(n, -0.3)] + np.tile(np.linspace(-0.01, 0.01, n), 2)
    r = np.tile(np.linspace(9.8, 10.2, n), 2)
    pc = PointCloud.from_fields(range=r, azimuth=az, doppler=np.zeros(2 * n))
    labels = cluster_two_planes(pc, eps_xy=(0.5, 0.5), eps_rd=(1.0, 1.0))
    assert len(set(labels[:n])) == 1 and len(set(labels[n:])) == 1
    assert labels[0] != labels[n] and min(labels) >= 0


def test_two_plane_noise_and_empty():
    pc = PointCloud.from_fields(x=[0.0, 50.0], y=[0.0, 50.0])
    np.testing.assert_array_equal(cluster_two_planes(pc, (1.0, 1.0), (1.0, 1.0)), [-1, -1])
    empty = cluster_two_planes(PointCloud.empty(), (1.0, 1.0), (1.0, 1.0))
    assert empty.shape == (0,) and empty.dtype == np.int64


def test_empty_inputs():
    assert dbscan(np.zeros((0, 2)), (1.0, 1.0)).shape == (0,)
    labels = cluster_pointcloud(PointCloud.empty())
    assert labels.shape == (0,) and labels.dtype == np.int64


@pytest.mark.parametrize(
    "eps, match",
    [((1.0,), "eps"), ((1.0, 0.0), "eps"), ((1.0, -1.0), "eps"), ((1.0, math.nan), "eps"), ((1.0, math.inf), "eps")],
)
def test_bad_eps(eps, match):
    with pytest.raises(ValueError, match=match):
        dbscan(np.zeros((3, 2)), eps)


@pytest.mark.parametrize("min_samples", [0, -1, 1.5, True])
def test_bad_min_samples(min_samples):
    with pytest.raises(ValueError, match="min_samples"):
        dbscan(np.zeros((3, 2)), (1.0, 1.0), min_samples)


def test_nan_points_rejected():
    with pytest.raises(ValueError, match="points"):
        dbscan(np.array([[0.0, math.nan]]), (1.0, 1.0))
    with pytest.raises(ValueError, match="points"):
        dbscan(np.zeros(3), (1.0,))  # not 2-D
    pc = PointCloud.from_fields(x=[0.0, 1.0], y=[0.0, 0.0], doppler=[0.0, math.nan])
    with pytest.raises(ValueError, match="doppler"):
        cluster_pointcloud(pc, fields=("x", "doppler"), eps=(1.0, 1.0))
    with pytest.raises(ValueError, match="doppler"):
        cluster_two_planes(pc, (1.0, 1.0), (1.0, 1.0))


def test_bad_pointcloud_params():
    pc = PointCloud.from_fields(x=[0.0], y=[0.0])
    with pytest.raises(ValueError, match="fields"):
        cluster_pointcloud(pc, fields=("x", "speed"), eps=(1.0, 1.0))
    with pytest.raises(ValueError, match="eps"):
        cluster_pointcloud(pc, fields=("x", "y"), eps=(1.0, 1.0, 1.0))
    with pytest.raises(ValueError, match="eps_xy"):
        cluster_two_planes(pc, eps_xy=(1.0, 0.0), eps_rd=(1.0, 1.0))
    with pytest.raises(ValueError, match="eps_rd"):
        cluster_two_planes(pc, eps_xy=(1.0, 1.0), eps_rd=(1.0,))
    with pytest.raises(ValueError, match="min_samples"):
        cluster_two_planes(pc, eps_xy=(1.0, 1.0), eps_rd=(1.0, 1.0), min_samples=0)
