"""The fast radar paths against their references.

- `detect` (sparse main-lobe smear and peak test over the occupied cells) against the dense-map
  implementation it replaced, frozen below: the same detections, labels and RNG draws, the values to rounding.
- `synthesize_cube` (non-uniform FFT over fast time, blocks of chirps in threads) against the exact sum of
  tones (the matrix-product reference with one chirp per block): relative error of the noise-free cube.
- The cube noise: i.i.d. circular complex Gaussian, unit variance; the same generator state gives the
  same cube, whatever the number of threads.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.ndimage import convolve1d, maximum_filter, uniform_filter

from perception.radar import cube as cube_mod
from perception.radar import kernels, parallel
from perception.radar.cfar import pfa_threshold_factor
from perception.radar.cube import LinkBudget, circular_gaussian_noise, synthesize_cube
from perception.radar.detection import (
    _SIDE_LOBE,
    _scratch_maps,
    coherent_gain_db,
    detect,
    wrap_velocity,
)
from perception.scene import (
    PointTarget,
    Scatterers,
    SceneConfig,
    VehicleTarget,
    build_scene,
)
from perception.sensors import RDL, SRR, RadarSensor
from perception.types import Part

LINK = LinkBudget()
V = 20 / 3.6


# --------------------------------------------------------------------------- detection fidelity
def _dense_detect(sensor, sc, link, rng, pfa, t0=0.0, sensor_z=0.0, window_loss_db=1.76):
    """The dense-map detect() this project shipped before the sparse one (REFERENCE, frozen), with the
    CFAR-relative SNR report written densely (uniform filters on the whole map)."""
    n_r, n_d = sensor.n_samples, sensor.n_chirps
    dr, dv, vmax = sensor.range_resolution_m, sensor.doppler_resolution_mps, sensor.max_unambiguous_velocity_mps
    tm = t0 + 0.5 * sensor.cpi_s
    if len(sc):
        r = sc.ranges(tm, sensor_z)
        v = wrap_velocity(sc.radial_velocity(tm, sensor_z), vmax)
        az = sc.azimuth(tm)
        amp = link.amplitude(sensor, sc.amplitude, r, az) * 10 ** (coherent_gain_db(sensor, window_loss_db) / 20)
        inside = (amp > 0) & (r < sensor.max_range_m) & (np.abs(az) <= sensor.fov_half_rad)
        r, v, az, amp = r[inside], v[inside], az[inside], amp[inside]
        phase = sc.phase[inside]
        labels = (sc.object_id[inside], sc.part[inside], sc.wheel_index[inside], sc.amplitude[inside])
    else:
        r = v = az = amp = phase = np.zeros(0)
        labels = (np.zeros(0, np.int32), np.zeros(0, np.int8), np.zeros(0, np.int8), np.zeros(0))
    ri = np.floor(r / dr).astype(np.int64)
    di = np.floor((v + vmax) / dv).astype(np.int64) % n_d
    cell = ri * n_d + di
    field = np.zeros(n_r * n_d, dtype=np.complex128)
    np.add.at(field, cell, amp * np.exp(1j * phase))
    power = np.abs(field) ** 2
    order = np.lexsort((-amp, cell))
    first = np.ones(len(order), dtype=bool)
    first[1:] = cell[order][1:] != cell[order][:-1]
    strongest = order[first]
    lobe = np.array([0.25, 1.0, 0.25])
    pmap = convolve1d(convolve1d(power.reshape(n_r, n_d), lobe, axis=0, mode="constant"), lobe, axis=1, mode="wrap")
    power = pmap.reshape(-1)
    peaks = (pmap == maximum_filter(pmap, size=3, mode=("nearest", "wrap"))) & (pmap > 0)
    cand = strongest[peaks.reshape(-1)[cell[strongest]]]
    snr = power[cell[cand]]
    # CA-CFAR on the antenna-mean map: the 17 x 17 ring minus the 5 x 5 guard of the (unsmeared) map times
    # the smear's power gain 1.5^2; per antenna (the map carries sqrt(n_virtual) of gain); the measured
    # power is 1/(2L) non-central chi-square(2L, 2L S) (L antennas of signal plus unit noise)
    pm = np.zeros(n_r * n_d)
    pm[cell[strongest]] = np.abs(field[cell[strongest]]) ** 2
    pm = pm.reshape(n_r, n_d)
    box = [uniform_filter(pm, size=k, mode=("constant", "wrap")) * k * k for k in (17, 5)]
    ring = ((box[0] - box[1]) / (17 * 17 - 5 * 5) * 2.25).reshape(-1)[cell[cand]]
    big_l, g = sensor.n_virtual, math.sqrt(sensor.n_virtual)
    alpha = pfa_threshold_factor(17 * 17 - 5 * 5, pfa, big_l)
    measured = rng.noncentral_chisquare(2 * big_l, 2 * big_l * snr / g) / (2 * big_l)
    noise = 1.0 + ring / g
    sel = measured > alpha * noise
    hit = cand[sel]
    snr, reported = power[cell[hit]], (measured / noise)[sel]
    s = 1.0 / np.sqrt(2.0 * np.maximum(snr, 1.0))
    rng_meas = r[hit] + rng.normal(0, 1, len(hit)) * dr * s / 1.8
    dop_meas = wrap_velocity(v[hit] + rng.normal(0, 1, len(hit)) * dv * s / 1.8, vmax)
    az_sigma = np.hypot(sensor.beamwidth_rad * s / 1.6, math.radians(sensor.azimuth_accuracy_deg))
    az_meas = az[hit] + rng.normal(0, 1, len(hit)) * az_sigma
    n_fa = int(rng.poisson(pfa * n_r * n_d))
    fa_r = (rng.integers(0, n_r, n_fa) + rng.random(n_fa)) * dr
    fa_v = (rng.integers(0, n_d, n_fa) + rng.random(n_fa)) * dv - vmax
    fa_az = rng.uniform(-sensor.fov_half_rad, sensor.fov_half_rad, n_fa)
    power = snr
    snr = reported
    fa_snr = alpha + rng.exponential(1.0 / big_l, n_fa)
    all_r = np.concatenate([rng_meas, fa_r])
    all_snr = np.concatenate([snr, fa_snr])
    all_az = np.concatenate([az_meas, fa_az])
    unit = link.amplitude(sensor, np.ones_like(all_r), np.maximum(all_r, 0.1), all_az)
    rcs = 10 * np.log10(np.maximum(all_snr, 1e-12) / np.maximum(unit ** 2 * n_r * n_d, 1e-30))
    oid, part, wheel, _ = labels
    return {
        "power_db": 10 * np.log10(np.maximum(np.concatenate([power, fa_snr]), 1e-12)),
        "range": all_r, "azimuth": all_az, "doppler": np.concatenate([dop_meas, fa_v]), "rcs": rcs,
        "snr": 10 * np.log10(np.maximum(all_snr, 1e-12)),
        "object_id": np.concatenate([oid[hit], np.full(n_fa, -1, np.int32)]),
        "part": np.concatenate([part[hit], np.full(n_fa, int(Part.CLUTTER), np.int8)]),
        "wheel_index": np.concatenate([wheel[hit], np.full(n_fa, -1, np.int8)]),
    }


def _random_scene(seed: int, sensor: RadarSensor) -> Scatterers:
    rs = np.random.default_rng(seed)
    targets = [VehicleTarget(rs.uniform(1, 30), rs.uniform(-6, 6), rs.uniform(-math.pi, math.pi), rs.uniform(0, 35),
                             object_id=i) for i in range(int(rs.integers(0, 4)))]
    targets += [PointTarget(rs.uniform(0.3, 40), rs.uniform(-10, 10), rs.uniform(-60, 60), rs.uniform(-60, 60),
                            object_id=9)]
    cfg = SceneConfig(clutter_density_per_m2=rs.uniform(0, 0.05), mirror_line_y=rs.choice([None, 4.0]))
    return build_scene(targets, cfg, rs, sensor.fov_half_rad)


def _assert_same(a: dict, b: dict) -> None:
    """The same detections and labels; values to rounding (the CFAR ring mean: integral image vs uniform
    filters; the compiled frame's libm arctan2, modulus and log10 vs numpy's SIMD ones)."""
    assert a.keys() == b.keys()
    for k in a:
        assert a[k].dtype == b[k].dtype, k
        if k in ("snr", "rcs"):  # (the integral image's cancellation: seen up to 4e-7 dB, see test_radar_kernels)
            np.testing.assert_allclose(a[k], b[k], rtol=0, atol=1e-5, err_msg=k)
        elif a[k].dtype.kind == "f":
            np.testing.assert_allclose(a[k], b[k], rtol=1e-12, atol=1e-12, err_msg=k)
        else:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)


@pytest.mark.parametrize("seed", range(40))
def test_sparse_detect_is_the_dense_one(seed):
    sensor = SRR if seed % 4 == 0 else RDL
    sc = _random_scene(seed, sensor)
    r1, r2 = np.random.default_rng(seed), np.random.default_rng(seed)
    _assert_same(detect(sensor, sc, LINK, r1, 1e-5, sensor_z=0.3),
                 _dense_detect(sensor, sc, LINK, r2, 1e-5, sensor_z=0.3))
    assert r1.random() == r2.random()  # the same draws, in the same order


def test_sparse_detect_on_an_empty_scene_and_a_small_sensor():
    small = dataclasses.replace(RDL, n_samples=64)
    for sensor in (RDL, small):
        sc = build_scene([], SceneConfig(clutter_density_per_m2=0.0), np.random.default_rng(0), sensor.fov_half_rad)
        _assert_same(detect(sensor, sc, LINK, np.random.default_rng(1), 1e-3),
                     _dense_detect(sensor, sc, LINK, np.random.default_rng(1), 1e-3))


def _smeared_peaks(occupied, power, n_r, n_d):
    slots, _, _ = _scratch_maps(n_r, n_d)
    return kernels.smeared_peaks(np.asarray(occupied, np.int64), np.asarray(power, np.float64), n_r, n_d, _SIDE_LOBE,
                                 slots)


def _dense_smeared_peaks(occupied, power, n_r, n_d):
    dense = np.zeros(n_r * n_d)
    dense[occupied] = power
    lobe = np.array([0.25, 1.0, 0.25])
    pmap = convolve1d(convolve1d(dense.reshape(n_r, n_d), lobe, axis=0, mode="constant"), lobe, axis=1, mode="wrap")
    peaks = (pmap == maximum_filter(pmap, size=3, mode=("nearest", "wrap"))) & (pmap > 0)
    return pmap.reshape(-1)[occupied], peaks.reshape(-1)[occupied]


@pytest.mark.parametrize("seed", range(20))
def test_sparse_smear_and_peak_test_equal_the_dense_filters_at_the_map_edges(seed):
    rs = np.random.default_rng(seed)
    n_r, n_d = 12, 10
    n = int(rs.integers(1, 60))
    # crowd the edges: range bins 0 and n_r - 1, Doppler bins 0 and n_d - 1 (wrapping)
    ri = rs.choice([0, 1, n_r - 2, n_r - 1, *range(n_r)], n)
    di = rs.choice([0, 1, n_d - 2, n_d - 1, *range(n_d)], n)
    occupied = np.unique(ri * n_d + di)
    power = rs.exponential(1.0, len(occupied)) * rs.choice([1.0, 1e-3, 1e3], len(occupied))
    power[rs.random(len(occupied)) < 0.1] = 0.0  # cells whose returns cancelled exactly
    got = _smeared_peaks(occupied, power, n_r, n_d)  # the compiled kernel
    want = _dense_smeared_peaks(occupied, power, n_r, n_d)
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_array_equal(got[1], want[1])


def test_sparse_smear_of_equal_neighbours_keeps_the_plateau_rule():
    # two equal cells side by side: both are maxima of the smeared map (ties count as peaks), as densely
    occupied = np.array([5 * 8 + 3, 5 * 8 + 4])
    got = _smeared_peaks(occupied, np.array([2.0, 2.0]), 10, 8)  # the compiled kernel
    want = _dense_smeared_peaks(occupied, np.array([2.0, 2.0]), 10, 8)
    np.testing.assert_array_equal(got[1], want[1])
    np.testing.assert_array_equal(got[0], want[0])


# --------------------------------------------------------------------------- cube synthesis
SMALL_RDL = dataclasses.replace(RDL, n_samples=128, n_chirps=96)
SMALL_SRR = dataclasses.replace(SRR, n_chirps=150)


def _car_scene(sensor: RadarSensor, seed: int, **kw) -> Scatterers:
    targets = kw.pop("targets", [VehicleTarget(8.0, 2.5, math.pi, V)])
    return build_scene(targets, SceneConfig(**kw), np.random.default_rng(seed), sensor.fov_half_rad)


def _relative_error(sensor: RadarSensor, sc: Scatterers, t0: float = 0.0) -> float:
    fast = synthesize_cube(sensor, sc, LINK, np.random.default_rng(0), t0=t0, sensor_z=0.3, noise=False)
    exact = synthesize_cube(sensor, sc, LINK, np.random.default_rng(0), t0=t0, sensor_z=0.3, noise=False,
                            method="blocks", block_chirps=1)
    assert fast.dtype == np.complex64 and fast.shape == (sensor.n_samples, sensor.n_chirps, sensor.n_virtual)
    assert fast.flags.c_contiguous
    return float(np.linalg.norm(fast - exact) / np.linalg.norm(exact))


def test_cube_matches_the_exact_sum_of_tones_for_the_benchmark_car():
    """RDL 256 x 512 x 16, one car at 8 m (the benchmark scene): relative error below 1e-2 (the old
    32-chirp blocks were at 1.1e-2); the non-uniform FFT reaches ~5e-4."""
    assert _relative_error(RDL, _car_scene(RDL, 0)) < 2e-3


@pytest.mark.parametrize("sensor", [SMALL_RDL, SMALL_SRR], ids=["rdl", "srr"])
@pytest.mark.parametrize("case", ["fast-car", "aliased", "t0", "point"])
def test_cube_matches_the_exact_sum_of_tones(sensor, case):
    if case == "fast-car":  # 30 m/s: the wheels spin at ~94 rad/s, strong range migration
        sc = _car_scene(sensor, 1, targets=[VehicleTarget(6.0, -2.0, 0.3, 30.0)])
    elif case == "aliased":  # beyond the maximum range: the beat frequency wraps (complex sampling)
        far = 1.3 * sensor.max_range_m
        sc = _car_scene(sensor, 2, targets=[VehicleTarget(far, 1.0, math.pi, V), PointTarget(far * 1.7, 0.0)],
                        clutter_density_per_m2=0.0)
    elif case == "t0":
        sc = _car_scene(sensor, 3)
        assert _relative_error(sensor, sc, t0=0.37) < 2e-3
        return
    else:  # a single point at the first range bin
        sc = _car_scene(sensor, 4, targets=[PointTarget(0.05, 0.0, 1.0)], clutter_density_per_m2=0.0)
    assert _relative_error(sensor, sc) < 2e-3


@pytest.mark.parametrize("ns", [128, 256, 512])
def test_spreading_kernel_polynomials_follow_the_exponential_of_semicircle(ns):
    """The spreading's per-tap polynomials, evaluated as the kernel does (float32 Horner), stay within 1e-5 of
    psi (peak 1) over each tap's whole piece, out to the support's edges (psi = e^-beta there)."""
    _, beta, _ = cube_mod._nufft_plan(ns)
    w = cube_mod.NUFFT_KERNEL_WIDTH
    coef = cube_mod._kernel_polynomials(w, beta)
    assert coef.dtype == np.float32 and coef.shape == (cube_mod.KERNEL_DEGREE + 1, w)
    u = np.linspace(-0.5, 0.5, 50001).astype(np.float32)
    for tap in range(w):
        value = np.full(u.shape, coef[0, tap], np.float32)
        for c in coef[1:, tap]:
            value = value * u + c
        exact = cube_mod._es_kernel(u.astype(np.float64) + 0.5 - 0.5 * w + tap, w, beta)
        assert np.abs(value - exact).max() < 1e-5


def test_cube_without_scatterers_in_view_is_noise_only_or_zero():
    sc = build_scene([PointTarget(-5.0, 0.0)], SceneConfig(clutter_density_per_m2=0.0), np.random.default_rng(0))
    assert len(sc) > 0  # behind the sensor: the radar equation gives every scatterer amplitude 0
    zero = synthesize_cube(SMALL_RDL, sc, LINK, np.random.default_rng(0), noise=False)
    assert not zero.any()
    noisy = synthesize_cube(SMALL_RDL, sc, LINK, np.random.default_rng(0))
    assert 0.9 < np.mean(np.abs(noisy) ** 2) < 1.1


def test_noise_is_circular_complex_gaussian_with_unit_variance():
    sc = _car_scene(RDL, 0)
    cube = synthesize_cube(RDL, sc, LINK, np.random.default_rng(7), sensor_z=0.3)
    signal = synthesize_cube(RDL, sc, LINK, np.random.default_rng(7), sensor_z=0.3, noise=False)
    z = (cube - signal).reshape(-1).astype(np.complex128)  # the noise alone, 2M samples
    n = z.size
    assert abs(np.mean(z)) < 5 / math.sqrt(n)
    assert np.mean(np.abs(z) ** 2) == pytest.approx(1.0, abs=5 * math.sqrt(1 / n))
    assert np.var(z.real) == pytest.approx(0.5, abs=5 * math.sqrt(0.5 / n))
    assert np.var(z.imag) == pytest.approx(0.5, abs=5 * math.sqrt(0.5 / n))
    # circular: E[z^2] = 0 (I and Q uncorrelated and of equal power); white: no correlation between neighbours
    assert abs(np.mean(z * z)) < 5 / math.sqrt(n)
    assert abs(np.mean(z.real * z.imag)) < 5 * 0.5 / math.sqrt(n)
    for lag in (1, 16, 2 * RDL.n_chirps * RDL.n_virtual):
        assert abs(np.mean(z[lag:] * np.conj(z[:-lag]))) < 5 / math.sqrt(n)
    # Gaussian: |z|^2 ~ Exp(1), tail included; I alone ~ N(0, 1/2)
    power = np.abs(z) ** 2
    for x in (0.1, 1.0, 3.0, 8.0):
        p = math.exp(-x)
        assert np.mean(power > x) == pytest.approx(p, abs=5 * math.sqrt(p * (1 - p) / n))
    i = z.real * math.sqrt(2)
    assert np.mean(i**4) == pytest.approx(3.0, abs=0.02)  # normal kurtosis
    assert np.mean(np.abs(i) > 3.0) == pytest.approx(0.0026998, abs=5 * math.sqrt(0.0027 / n))


def test_circular_gaussian_noise_fills_any_contiguous_complex64_array():
    out = np.empty((7, 3, 5), np.complex64)
    assert circular_gaussian_noise(np.random.default_rng(0), out) is out
    assert np.all(np.isfinite(out)) and len(np.unique(out)) == out.size
    a = circular_gaussian_noise(np.random.default_rng(3), np.empty(1000, np.complex64))
    b = circular_gaussian_noise(np.random.default_rng(3), np.empty(1000, np.complex64))
    np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError):
        circular_gaussian_noise(np.random.default_rng(0), np.empty((4, 4), np.complex64)[:, ::2])
    with pytest.raises(ValueError):
        circular_gaussian_noise(np.random.default_rng(0), np.empty(4, np.complex128))


def test_same_seed_same_cube_whatever_the_threads(monkeypatch):
    sc = _car_scene(SMALL_SRR, 5)
    cubes = []
    for threads in (1, 2, 3):
        monkeypatch.setattr(parallel, "THREADS", threads)
        cubes.append(synthesize_cube(SMALL_SRR, sc, LINK, np.random.default_rng(11), sensor_z=0.3))
    for c in cubes[1:]:
        np.testing.assert_array_equal(c, cubes[0])
    other = synthesize_cube(SMALL_SRR, sc, LINK, np.random.default_rng(12), sensor_z=0.3)
    assert not np.array_equal(other, cubes[0])
    # the generator advances: two cubes in a row differ
    rng = np.random.default_rng(11)
    first = synthesize_cube(SMALL_SRR, sc, LINK, rng, sensor_z=0.3)
    np.testing.assert_array_equal(first, cubes[0])
    assert not np.array_equal(synthesize_cube(SMALL_SRR, sc, LINK, rng, sensor_z=0.3), first)


def test_a_failing_block_is_raised_in_the_caller(monkeypatch):
    sc = _car_scene(SMALL_RDL, 0)

    def boom(self, b0, b1, ws):
        raise RuntimeError("block failed")

    monkeypatch.setattr(cube_mod._CubeJob, "_fast_time_sums", boom)
    monkeypatch.setattr(parallel, "THREADS", 2)
    with pytest.raises(RuntimeError, match="block failed"):
        synthesize_cube(SMALL_RDL, sc, LINK, np.random.default_rng(0), sensor_z=0.3)


def test_bad_method():
    with pytest.raises(ValueError, match="method"):
        synthesize_cube(RDL, _car_scene(RDL, 0), LINK, np.random.default_rng(0), method="fast")


@pytest.mark.parametrize("window", ["hann", "rect"])
def test_fused_range_doppler_synthesis_equals_the_ffts_of_the_if_cube(window):
    """synthesize_range_doppler (both windows and the range FFT per block, one Doppler FFT in place) is
    the range and Doppler FFT of the IF cube drawn from the same generator state."""
    from perception.radar import dsp
    from perception.radar.cube import synthesize_range_doppler

    sc = _car_scene(SMALL_RDL, 4)
    want = dsp.doppler_fft(dsp.range_fft(synthesize_cube(SMALL_RDL, sc, LINK, np.random.default_rng(5), sensor_z=0.3),
                                         window=window), window=window)
    got = synthesize_range_doppler(SMALL_RDL, sc, LINK, np.random.default_rng(5), sensor_z=0.3, window=window)
    assert got.shape == want.shape and got.dtype == np.complex64
    np.testing.assert_allclose(got, want, rtol=0, atol=2e-6 * np.abs(want).max())


@pytest.mark.parametrize("sensor", [SMALL_RDL, RDL])
def test_range_doppler_power_is_the_whole_cube_doppler_fft_and_its_noncoherent_power(sensor):
    """The fused path (Doppler FFT and antenna integration per block of range rows, in threads) gives, bit for
    bit, the cube one Doppler FFT over the whole range-transformed cube gives, and its `noncoherent_power`."""
    import scipy.fft

    from perception.radar import dsp
    from perception.radar.cube import (
        _CubeJob,
        _in_view,
        fft_weights,
        range_doppler_power,
    )

    sc = _car_scene(sensor, 4)
    rd, power = range_doppler_power(sensor, sc, LINK, np.random.default_rng(5), sensor_z=0.3)
    # the former path: the same blocks of chirps, then one in-place Doppler FFT of the whole cube
    w_r, _ = fft_weights("hann", sensor.n_samples, sensor.n_samples, False)
    w_d, _ = fft_weights("hann", sensor.n_chirps, sensor.n_chirps, True)
    cube = np.empty((sensor.n_samples, sensor.n_chirps, sensor.n_virtual), np.complex64)
    job = _CubeJob(sensor, cube, _in_view(sensor, sc, LINK, 0.0, 0.3), np.random.default_rng(5),
                   weights=np.outer(w_r, w_d).astype(np.float32))
    parallel.share(job.n_blocks, job.block)
    want = scipy.fft.fft(cube, axis=1, overwrite_x=True, workers=-1)
    assert np.array_equal(rd, want)
    assert power.shape == rd.shape[:2] and np.array_equal(power, dsp.noncoherent_power(want))


def test_range_doppler_power_with_an_odd_chirp_count_shifts_after_the_fft():
    """An odd chirp count cannot fold the fftshift into the window: the shifted spectrum still matches the
    FFTs of the IF cube, and the power map is that cube's."""
    from perception.radar import dsp
    from perception.radar.cube import range_doppler_power

    odd = dataclasses.replace(SMALL_RDL, n_chirps=95)
    sc = _car_scene(odd, 4)
    rd, power = range_doppler_power(odd, sc, LINK, np.random.default_rng(5), sensor_z=0.3)
    want = dsp.doppler_fft(dsp.range_fft(synthesize_cube(odd, sc, LINK, np.random.default_rng(5), sensor_z=0.3)))
    np.testing.assert_allclose(rd, want, rtol=0, atol=2e-6 * np.abs(want).max())
    assert np.array_equal(power, dsp.noncoherent_power(rd))


def test_dense_model_with_every_scatterer_out_of_view_gives_only_false_alarms():
    """A car wholly behind the sensor has scatterers but no cell in view: only false alarms, no crash."""
    from perception.radar import RadarSimulator

    pc = RadarSimulator(RDL, "detection", seed=0).scan([VehicleTarget(-8.0, 0.0, 0.0, 5.0)])
    assert np.all(pc.part == int(Part.CLUTTER))


def test_share_runs_every_task_once_and_reraises_a_worker_error(monkeypatch):
    import threading

    monkeypatch.setattr(parallel, "THREADS", 4)  # helper threads whatever this machine's core count
    seen, lock = [], threading.Lock()

    def task(i, ws):
        with lock:
            seen.append(i)

    parallel.share(9, task)
    assert sorted(seen) == list(range(9))

    def failing_in_a_helper(i, ws):
        if threading.current_thread().name.startswith("radar-helper-"):
            raise ValueError("a helper's task failed")
        threading.Event().wait(0.01)  # the calling thread is slow: helpers take tasks too

    with pytest.raises(ValueError, match="a helper's task failed"):
        parallel.share(50, failing_in_a_helper)

    def failing_here(i, ws):
        if threading.current_thread() is threading.main_thread():
            raise KeyError("the caller's task failed")
        threading.Event().wait(0.01)

    with pytest.raises(KeyError):
        parallel.share(50, failing_here)
    parallel.share(0, task)  # nothing to do: no thread, no error


def _share_in_a_child(queue) -> None:
    seen = []
    parallel.share(6, lambda i, ws: seen.append(i))
    queue.put(sorted(seen))


def test_share_keeps_its_helpers_nests_serves_concurrent_callers_and_survives_a_fork(monkeypatch):
    import multiprocessing
    import threading

    monkeypatch.setattr(parallel, "THREADS", 2)
    parallel.share(4, lambda i, ws: None)
    threads = threading.active_count()
    for _ in range(5):  # the helpers wait for the next job: no thread is started again
        parallel.share(4, lambda i, ws: threading.Event().wait(0.002))
    assert threading.active_count() == threads

    pairs, lock = [], threading.Lock()

    def outer(i, ws):  # a task that shares work itself finishes (the inner caller does what no helper takes)
        def inner(j, ws2):
            with lock:
                pairs.append((i, j))
        parallel.share(3, inner)

    parallel.share(4, outer)
    assert sorted(pairs) == [(i, j) for i in range(4) for j in range(3)]

    results = {}

    def caller(name):
        seen = []
        parallel.share(20, lambda i, ws: (seen.append(i), threading.Event().wait(0.001)))
        results[name] = sorted(seen)

    callers = [threading.Thread(target=caller, args=(k,)) for k in range(3)]
    for t in callers:
        t.start()
    for t in callers:
        t.join(timeout=30)
    assert results == {k: list(range(20)) for k in range(3)}

    ctx = multiprocessing.get_context("fork")
    q = ctx.Queue()
    child = ctx.Process(target=_share_in_a_child, args=(q,))
    child.start()
    assert q.get(timeout=30) == list(range(6))
    child.join(timeout=30)
    assert child.exitcode == 0
