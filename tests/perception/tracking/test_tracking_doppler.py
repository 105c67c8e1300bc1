"""Doppler in the trackers' data association: the track-level gate, the per-detection gate of IMM-EOT on
sparse sensors, and the radial velocity over ground they use. Hand-made frames with exact geometry."""

import numpy as np
import pytest

from perception.sensors import SRR
from perception.tracking import IMMEOTConfig, IMMEOTTracker, StandardTracker
from perception.tracking.measurement import (
    ClusterConfig,
    SensorGeometry,
    extract_clusters,
    ground_radial_velocity,
)
from perception.types import POINT_DTYPE, PointCloud

DT = SRR.cycle_time_s


def cloud(xy, doppler, t, sensor=None):
    """A frame of detections at `xy` (n, 2) with Doppler (n,), all seen by mount 0 of the SRR set-up
    unless `sensor` is given (ranges and azimuths from that mount)."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    d = np.zeros(len(xy), POINT_DTYPE)
    d["x"], d["y"], d["doppler"] = xy[:, 0], xy[:, 1], doppler
    d["sensor"] = 0 if sensor is None else sensor
    m = SRR.mounts[0]
    d["range"] = np.hypot(xy[:, 0] - m.x, xy[:, 1] - m.y)
    d["azimuth"] = np.arctan2(xy[:, 1] - m.y, xy[:, 0] - m.x) - m.yaw
    d["object_id"] = -1
    return PointCloud(d, t)


def radial(xy, v, mount=SRR.mounts[0]):
    """Doppler of points at xy moving at v (2,) relative to a standing mount."""
    rel = np.asarray(xy) - np.array([mount.x, mount.y])
    return (rel / np.hypot(rel[:, 0], rel[:, 1])[:, None]) @ np.asarray(v)


def box_points(cx, cy, length=4.0, width=1.8, n=8, rng=None):
    """n points on the outline of an axis-aligned box (a car driving along x)."""
    rng = rng or np.random.default_rng(0)
    s = rng.uniform(-0.5, 0.5, n)
    side = rng.integers(0, 2, n)
    x = np.where(side == 0, cx + s * length, cx + np.sign(s) * length / 2)
    y = np.where(side == 0, cy - width / 2, cy + s * width)
    return np.column_stack([x, y])


def test_ground_radial_velocity_turns_a_static_point_seen_from_a_moving_ego_into_zero():
    geo = SensorGeometry.from_sensor(SRR)
    xy = np.array([[8.0, 3.0], [12.0, -1.0], [5.0, 6.0]])
    v_ego = np.array([6.0, 0.5])
    raw = radial(xy, -v_ego)  # a static point approaches a moving sensor
    g, los = ground_radial_velocity(xy, raw, np.zeros(3, np.int64), geo, v_ego)
    np.testing.assert_allclose(g, 0.0, atol=1e-12)
    np.testing.assert_allclose(np.hypot(los[:, 0], los[:, 1]), 1.0)


def test_doppler_gate_of_a_parked_track_admits_static_clusters_only():
    """A parked car's IMM-EOT track (velocity ~0, radial part known from the Doppler) gates a cluster
    at the same place by its radial velocity over ground: 0 m/s passes, 4 m/s does not; the
    position-only standard tracker has no Doppler in its filter, hence no gate."""
    geo = SensorGeometry.from_sensor(SRR)
    tr = IMMEOTTracker(SRR)
    rng = np.random.default_rng(4)
    for k in range(12):
        pts = box_points(12.0, 4.0, 4.5, 1.9, 8, rng)
        tr.update(cloud(pts, radial(pts, [0.0, 0.0]), k * DT), k * DT)
    assert len(tr.tracks) == 1
    pts = box_points(12.0, 4.0, 4.5, 1.9, 8, rng)
    static = extract_clusters(cloud(pts, radial(pts, [0.0, 0.0]), 0.0), geo, ClusterConfig())
    moving = extract_clusters(cloud(pts, radial(pts, [4.0, 0.0]), 0.0), geo, ClusterConfig())
    np.testing.assert_array_equal(tr._doppler_compatible(static + moving), [[True, False]])
    std = StandardTracker(SRR)
    std.update(cloud(pts, radial(pts, [0.0, 0.0]), 0.0), 0.0)
    assert std._doppler_compatible(static + moving) is None


def test_per_detection_gate_drops_static_clutter_from_a_moving_track():
    """A car tracked driving away at 5 m/s; a cluster of its detections plus static clutter beside it:
    IMM-EOT's gate (on for the sparse SRR) drops exactly the static detections, keeps the car's, and
    leaves a standing track's cluster alone."""
    geo = SensorGeometry.from_sensor(SRR)
    assert IMMEOTConfig.for_sensor(SRR).point_doppler_gate and not IMMEOTConfig().point_doppler_gate
    tr = IMMEOTTracker(SRR)
    rng = np.random.default_rng(3)
    for k in range(20):
        car = box_points(8.0 + 5.0 * k * DT, 1.0, 4.0, 1.8, 8, rng)
        tr.update(cloud(car, radial(car, [5.0, 0.0]), k * DT), k * DT)
    (track,) = tr.tracks
    assert np.hypot(*track.combined[0][2:4]) == pytest.approx(5.0, abs=0.5)
    cx = 8.0 + 5.0 * 19 * DT
    car = box_points(cx, 1.0, 4.0, 1.8, 8, rng)
    clutter = np.column_stack([rng.uniform(cx - 2.0, cx + 2.0, 5), rng.uniform(0.0, 2.0, 5)])
    (cl,) = extract_clusters(cloud(np.concatenate([car, clutter]), np.concatenate([radial(car, [5.0, 0.0]),
                                                                                  np.zeros(5)]), 1.0),
                             geo, ClusterConfig())
    assert cl.n == 13
    gated = tr._gate_points(track, cl)
    assert gated.n == 8
    np.testing.assert_allclose(np.sort(gated.points, axis=0), np.sort(car, axis=0))
    np.testing.assert_allclose(gated.zbar, car.mean(axis=0))
    # a standing track cannot tell its detections from clutter: nothing is dropped
    still = IMMEOTTracker(SRR)
    for k in range(12):
        pts = box_points(cx, 1.0, 4.0, 1.8, 8, rng)
        still.update(cloud(pts, radial(pts, [0.0, 0.0]), k * DT), k * DT)
    assert still._gate_points(still.tracks[0], cl) is cl
