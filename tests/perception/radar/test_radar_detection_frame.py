"""The detection model's one-call frame (`kernels.detection_frame` / `detection_points`) against the steps it
fused: the output-list cut of the simulator, the fusion into records, the argument checks, and the generator
typing of the kernels."""

from __future__ import annotations

import dataclasses
import math

import numba
import numpy as np
import pytest

from perception.jit import GENERATOR, kernel
from perception.radar import RadarSimulator, VehicleTarget
from perception.radar.cube import LinkBudget
from perception.radar.detection import detect, detect_points
from perception.radar.kernels import _gamma_constants, noncentral_chisquare
from perception.radar.simulator import _fuse, _strongest
from perception.scene import Scatterers, SceneConfig, build_scene, scene_set
from perception.sensors import RDL, SRR

LINK = LinkBudget()


def _scene(seed: int, sensor):
    rs = np.random.default_rng(seed)
    cars = [VehicleTarget(rs.uniform(3, 25), rs.uniform(-5, 5), rs.uniform(-math.pi, math.pi), rs.uniform(0, 20),
                          object_id=i) for i in range(3)]
    return build_scene(cars, SceneConfig(clutter_density_per_m2=0.02), rs, sensor.fov_half_rad)


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("peaks", ["local-max", "all"])
def test_output_list_cut_keeps_the_strongest_in_their_order(seed, peaks):
    sensor = SRR if seed % 2 else RDL
    sc = _scene(seed, sensor)
    full = detect(sensor, sc, LINK, np.random.default_rng(seed), 1e-5, sensor_z=0.5, peaks=peaks)
    n = max(1, len(full["range"]) // 3)
    assert len(full["range"]) > n  # the cut removes detections
    cut = detect(sensor, sc, LINK, np.random.default_rng(seed), 1e-5, sensor_z=0.5, peaks=peaks, max_detections=n)
    want = _strongest(full, n)  # the simulator's cut of the signal chain's list
    assert len(cut["range"]) == n
    for k in want:
        np.testing.assert_array_equal(cut[k], want[k], err_msg=k)
    assert np.min(cut["power_db"]) >= np.max(np.delete(full["power_db"], np.isin(full["range"], cut["range"])))


@pytest.mark.parametrize("seed", range(4))
def test_records_are_the_detections_fused_from_the_mount(seed):
    sensor = SRR
    for k, mount in enumerate(sensor.mounts):
        sc = _scene(seed, sensor)
        det = detect(sensor, sc, LINK, np.random.default_rng(seed), 1e-5, sensor_z=mount.z, max_detections=6)
        pts = detect_points(sensor, sc.as_set(), LINK, np.random.default_rng(seed), 1e-5, mount, k, max_detections=6)
        want = _fuse(det, mount, k)
        assert pts.dtype == want.dtype and len(pts) == len(want) > 0
        for name in want.dtype.names:
            np.testing.assert_array_equal(pts[name], want[name], err_msg=name)
        # the fused position is the detection's polar position turned and moved by the mount's pose
        c, s = math.cos(mount.yaw), math.sin(mount.yaw)
        xl, yl = det["range"] * np.cos(det["azimuth"]), det["range"] * np.sin(det["azimuth"])
        np.testing.assert_allclose(pts["x"], mount.x + c * xl - s * yl, atol=1e-12)
        np.testing.assert_allclose(pts["y"], mount.y + s * xl + c * yl, atol=1e-12)


def test_simulator_frames_are_the_mounts_records_in_order():
    targets = [VehicleTarget(6.0, 3.0, 2.5, 8.0)]
    sim = RadarSimulator(SRR, "detection", seed=3)
    pc = sim.scan(targets)
    again = RadarSimulator(SRR, "detection", seed=3)
    parts = []
    for k, mount in enumerate(SRR.mounts):
        sc = again.scatterers(targets, mount)
        parts.append(detect_points(SRR, sc.as_set(), again.link, again.rng, again.processing.pfa, mount, k,
                                   max_detections=again.processing.max_detections))
    want = np.concatenate(parts)
    assert len(pc) == len(want) > 0
    for name in want.dtype.names:
        np.testing.assert_array_equal(pc.data[name], want[name], err_msg=name)


@pytest.mark.parametrize("kw, match", [({"peaks": "max"}, "peaks"), ({"max_detections": 0}, "max_detections"),
                                       ({"max_detections": 2.5}, "max_detections")])
def test_bad_arguments_are_refused(kw, match):
    sc = _scene(0, RDL)
    with pytest.raises(ValueError, match=match):
        detect(RDL, sc, LINK, np.random.default_rng(0), 1e-5, **kw)


def test_kernels_type_a_generator_at_once_and_still_refuse_other_objects():
    @kernel(GENERATOR, numba.types.int64)
    def draws(rng, n):
        return rng.random(n)

    a, b = np.random.default_rng(5), np.random.default_rng(5)
    np.testing.assert_array_equal(draws(a, 4), b.random(4))  # numpy's own stream
    with pytest.raises(TypeError):
        draws(np.random.RandomState(5), 4)
    with pytest.raises(TypeError):
        draws(None, 4)


# (numba.njit without the disk cache: a cached test kernel would not see an edit of the helper it inlines)
@numba.njit((GENERATOR, numba.types.float64, numba.types.float64[:]))
def _hoisted_noncentral_chisquare(rng, df, nonc):
    b, c = _gamma_constants((df - 1) / 2.0)
    out = np.empty(len(nonc))
    for k in range(len(nonc)):
        out[k] = noncentral_chisquare(rng, df, nonc[k], b, c)
    return out


@pytest.mark.parametrize("df", [32.0, 16.0, 5.0, 3.0, 2.0, 1.5])
def test_hoisted_noncentral_chisquare_is_numpys_draw_for_draw(df):
    rs = np.random.default_rng(int(df * 10))
    # zero, tiny, cell-sized and huge non-centralities, and a NaN (numpy's own answers for the last two kinds)
    nonc = np.concatenate([[0.0, 1e-300, np.nan], rs.exponential(50.0, 3000), rs.uniform(1e5, 1e7, 50)])
    a, b = np.random.default_rng(7), np.random.default_rng(7)
    got = _hoisted_noncentral_chisquare(a, df, nonc)
    want = np.array([b.noncentral_chisquare(df, v) if np.isfinite(v) else np.nan for v in nonc])
    np.testing.assert_array_equal(got, want)
    assert a.random() == b.random()  # the same draws consumed
    assert np.isnan(got[2]) and got[0] > 0


def test_hoisted_noncentral_chisquare_follows_the_law():
    from scipy import stats
    nonc = np.full(20000, 40.0)
    got = _hoisted_noncentral_chisquare(np.random.default_rng(11), 32.0, nonc)
    assert stats.kstest(got, stats.ncx2(32, 40.0).cdf).pvalue > 1e-3


def test_scene_set_is_build_scene_as_the_kernels_set():
    cars = [VehicleTarget(7.0, 1.0, 0.4, 9.0, object_id=2)]
    cfg = SceneConfig(clutter_density_per_m2=0.05)
    sc = build_scene(cars, cfg, np.random.default_rng(4), RDL.fov_half_rad)
    floats, oid, part, wheel, pf = scene_set(cars, cfg, np.random.default_rng(4), RDL.fov_half_rad)
    assert floats.shape == (12, len(sc)) and floats.flags.c_contiguous
    back = Scatterers.from_set(sc.as_set())
    for name in Scatterers.__dataclass_fields__:
        np.testing.assert_array_equal(getattr(back, name), getattr(sc, name), err_msg=name)
    for name, got in zip(("object_id", "part", "wheel_index", "path_factor"), (oid, part, wheel, pf)):
        np.testing.assert_array_equal(got, getattr(sc, name), err_msg=name)
    np.testing.assert_array_equal(floats[0], sc.x)
    np.testing.assert_array_equal(floats[11], sc.phase)


@pytest.mark.parametrize("peaks", ["local-max", "all"])
def test_frame_time_moves_the_scatterers(peaks):
    """A frame at t0 sees the scatterers where they are at t0: the same detections as the frame at 0 of the
    scatterers moved on by t0 (bodies along their velocity, wheel points turned by omega t0)."""
    t0 = 0.37
    sc = _scene(3, RDL)
    moved = dataclasses.replace(sc, x=sc.x + sc.vx * t0, y=sc.y + sc.vy * t0, phi0=sc.phi0 - sc.omega * t0)
    at_t0 = detect(RDL, sc, LINK, np.random.default_rng(1), 1e-5, t0=t0, sensor_z=0.5, peaks=peaks)
    want = detect(RDL, moved, LINK, np.random.default_rng(1), 1e-5, sensor_z=0.5, peaks=peaks)
    at_0 = detect(RDL, sc, LINK, np.random.default_rng(1), 1e-5, sensor_z=0.5, peaks=peaks)
    assert len(at_t0["range"]) == len(want["range"]) > 0
    np.testing.assert_array_equal(at_t0["object_id"], want["object_id"])
    np.testing.assert_allclose(at_t0["range"], want["range"], atol=1e-9)
    np.testing.assert_allclose(at_t0["doppler"], want["doppler"], atol=1e-9)
    # the cars moved ~2-7 m meanwhile: not the frame at 0
    assert len(at_0["range"]) != len(at_t0["range"]) or not np.allclose(at_0["range"], at_t0["range"])


def test_rcs_estimate_broadcasts_and_refuses_unequal_lengths_in_the_kernel():
    from perception.radar import kernels
    from perception.radar.detection import rcs_estimate
    one = rcs_estimate(20.0, np.array([5.0, 10.0, 20.0]), 0.0, RDL, LINK)
    each = [rcs_estimate(np.array([20.0]), np.array([r]), np.array([0.0]), RDL, LINK)[0] for r in (5.0, 10.0, 20.0)]
    np.testing.assert_array_equal(one, each)
    # the radar equation: the same SNR at twice the range is 40 log10(2) dB more RCS
    np.testing.assert_allclose(np.diff(one), 40 * np.log10(2), atol=1e-9)
    with pytest.raises(ValueError, match="one length"):
        kernels.rcs_estimate(np.zeros(1), np.ones(3), np.zeros(3), 1.0, 1.0)
