"""Signal chain against analytic truth: point targets synthesised in the IF-cube convention."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from perception.radar import cfar, dsp
from perception.sensors import RDL, SPEED_OF_LIGHT, RadarSensor

SMALL = dataclasses.replace(RDL, n_samples=64, n_chirps=64)  # 16 RX kept: same array


def _detect(sensor: RadarSensor, cube: np.ndarray, pfa: float = 1e-6, **kwargs) -> dict[str, np.ndarray]:
    """range FFT -> Doppler FFT -> CA-CFAR on mean |X|^2 -> peaks on mean |X| (REFERENCE)."""
    rd = dsp.doppler_fft(dsp.range_fft(cube))
    mask, noise, _ = cfar.ca_cfar_2d(dsp.noncoherent_power(rd), pfa=pfa, n_integrated=rd.shape[-1])
    return dsp.detections_from_peaks(dsp.noncoherent_integration(rd), mask, noise, rd, sensor, **kwargs)


def _processing_snr_db(sensor: RadarSensor, amplitude: float, noise_std: float) -> float:
    """Per-cell SNR after Hann range + Doppler FFTs (coherent gain 1, 1/n scaling)."""
    enbw_r = np.mean(dsp.window("hann", sensor.n_samples) ** 2)
    enbw_d = np.mean(dsp.window("hann", sensor.n_chirps) ** 2)
    noise_power = noise_std**2 * enbw_r / sensor.n_samples * enbw_d / sensor.n_chirps
    return 10 * math.log10(amplitude**2 / noise_power)


# --------------------------------------------------------------------------- windows, FFTs, axes
@pytest.mark.parametrize("name", ["hann", "hamming", "blackman", "rect"])
@pytest.mark.parametrize("n", [1, 3, 16, 63, 256])
def test_window_has_coherent_gain_one(name, n):
    w = dsp.window(name, n)
    assert w.shape == (n,)
    assert np.sum(w) / n == pytest.approx(1.0, abs=1e-12)
    assert np.all(w >= -1e-12)
    np.testing.assert_allclose(w, w[::-1], atol=1e-12)  # symmetric


def test_window_rect_is_ones_and_unknown_name_raises():
    np.testing.assert_array_equal(dsp.window("rect", 8), np.ones(8))
    with pytest.raises(ValueError, match="allowed"):
        dsp.window("kaiser", 8)
    with pytest.raises(ValueError, match="identically zero"):
        dsp.window("hann", 2)


def test_synthesis_matches_the_cube_formula():
    s = dataclasses.replace(RDL, n_samples=8, n_chirps=6, n_rx=4)
    r, v, th, a = np.array([1.3, 7.7]), np.array([2.0, -11.0]), np.array([0.3, -0.7]), np.array([1.0, 0.5j])
    cube = dsp.synthesize_point_targets(s, r, v, th, a)
    n, m, k = np.meshgrid(np.arange(8), np.arange(6), np.arange(4), indexing="ij")
    fb = 2 * s.slope_hz_per_s * r / SPEED_OF_LIGHT
    ref = sum(
        a[t]
        * np.exp(2j * np.pi * fb[t] * n / s.sample_rate_hz)
        * np.exp(4j * np.pi * (r[t] + v[t] * m * s.chirp_repetition_s) / s.wavelength_m)
        * np.exp(1j * np.pi * k * np.sin(th[t]))
        for t in range(2)
    )
    assert cube.dtype == np.complex64 and cube.shape == (8, 6, 4)
    np.testing.assert_allclose(cube, ref, atol=2e-6)


def test_synthesis_noise_is_circular_with_the_given_std():
    cube = dsp.synthesize_point_targets(SMALL, [], [], [], [], noise_std=3.0, rng=np.random.default_rng(0))
    assert np.std(cube) == pytest.approx(3.0, rel=0.01)
    assert np.var(cube.real) == pytest.approx(np.var(cube.imag), rel=0.02)
    assert abs(np.mean(cube.real * cube.imag)) < 0.05
    with pytest.raises(ValueError, match="Generator"):
        dsp.synthesize_point_targets(SMALL, [1.0], [0.0], [0.0], [1.0], noise_std=1.0)


def test_axes_match_the_sensor():
    r = dsp.range_axis(SMALL)
    assert r.shape == (64,) and r[0] == 0 and r[1] == pytest.approx(SMALL.range_resolution_m)
    assert r[-1] + SMALL.range_resolution_m == pytest.approx(SMALL.max_range_m)
    v = dsp.doppler_axis(SMALL)
    assert v[32] == 0 and v[1] - v[0] == pytest.approx(SMALL.doppler_resolution_mps)
    assert v[0] == pytest.approx(-SMALL.max_unambiguous_velocity_mps)
    th = dsp.azimuth_axis(64)
    np.testing.assert_allclose(np.diff(np.sin(th)), 2 / 64, atol=1e-12)
    assert th[0] == pytest.approx(-np.pi / 2) and th[32] == 0


@pytest.mark.parametrize("window", ["hann", "rect", "blackman"])
def test_on_bin_target_keeps_its_amplitude_at_the_right_bins(window):
    rb, db = 17, -9  # range bin, Doppler bin (relative to the centre)
    k = 4 / 64 * 2  # u on an azimuth-FFT bin of n_fft=64: bin 32 + 4
    cube = dsp.synthesize_point_targets(
        SMALL, [rb * SMALL.range_resolution_m], [db * SMALL.doppler_resolution_mps], [np.arcsin(k)], [0.7]
    )
    rd = dsp.doppler_fft(dsp.range_fft(cube, window=window), window=window)
    assert rd.dtype == np.complex64
    mag = dsp.noncoherent_integration(rd)
    i, j = np.unravel_index(np.argmax(mag), mag.shape)
    assert (i, j) == (rb, 32 + db)
    assert mag[i, j] == pytest.approx(0.7, rel=1e-4)
    az = np.abs(dsp.azimuth_fft(rd[i, j], n_fft=64, window=window))
    assert np.argmax(az) == 36 and az[36] == pytest.approx(0.7, rel=1e-4)
    assert dsp.doppler_axis(SMALL)[j] == pytest.approx(db * SMALL.doppler_resolution_mps)


@pytest.mark.parametrize("n", [16, 15])
def test_fft_stages_equal_the_textbook_definitions(n):
    """Windowed, 1/n-scaled FFTs; Doppler and azimuth fft-shifted (even lengths via modulation)."""
    rng = np.random.default_rng(0)
    x = (rng.standard_normal((n, n, 4)) + 1j * rng.standard_normal((n, n, 4))).astype(np.complex64)
    w = dsp.window("hann", n)
    ref_r = np.fft.fft(x * w[:, None, None], axis=0) / n
    ref_d = np.fft.fftshift(np.fft.fft(x * w[None, :, None], axis=1) / n, axes=1)
    np.testing.assert_allclose(dsp.range_fft(x), ref_r, atol=1e-5)
    np.testing.assert_allclose(dsp.doppler_fft(x), ref_d, atol=1e-5)
    wa = dsp.window("hann", 4)
    for n_fft in (64, 33):
        ref_a = np.fft.fftshift(np.fft.fft(x * wa, n=n_fft, axis=-1) / 4, axes=-1)
        np.testing.assert_allclose(dsp.azimuth_fft(x, n_fft=n_fft), ref_a, atol=1e-5)
    assert dsp.range_fft(x).dtype == np.complex64
    assert dsp.range_fft(x.astype(np.complex128)).dtype == np.complex128


def test_noncoherent_integration_is_the_mean_magnitude_over_antennas():
    x = np.random.default_rng(1).standard_normal((5, 7, 16)) + 1j
    np.testing.assert_allclose(dsp.noncoherent_integration(x), np.abs(x).mean(axis=-1))
    np.testing.assert_allclose(dsp.noncoherent_power(x), (np.abs(x) ** 2).mean(axis=-1))


# --------------------------------------------------------------------------- point targets through the chain
TARGETS = [  # (range m, radial velocity m/s, azimuth rad)
    (2.345, 3.21, 0.30),
    (4.87, -7.77, -0.45),
    (1.11, -0.30, 0.05),
    (5.50, 12.90, -0.90),
    (3.03, -15.70, 0.85),
]


@pytest.mark.parametrize("r, v, th", TARGETS)
@pytest.mark.parametrize("method", ["fft", "burg"])
def test_single_point_target_is_one_accurate_detection(r, v, th, method):
    rng = np.random.default_rng(7)
    cube = dsp.synthesize_point_targets(SMALL, [r], [v], [th], [np.exp(1j)], noise_std=2.0, rng=rng)
    det = _detect(SMALL, cube, method=method)
    assert len(det["range"]) == 1
    assert set(det) == {"range", "azimuth", "doppler", "power_db", "snr_db"}
    # the brief: within one resolution cell and 1 degree ...
    assert abs(det["range"][0] - r) < SMALL.range_resolution_m
    assert abs(det["doppler"][0] - v) < SMALL.doppler_resolution_mps
    assert abs(det["azimuth"][0] - th) < math.radians(1.0)
    # ... the parabolic refinement does much better (measured: <= 0.035 cell, <= 0.33 deg at 26.5 dB)
    assert abs(det["range"][0] - r) < 0.06 * SMALL.range_resolution_m
    assert abs(det["doppler"][0] - v) < 0.06 * SMALL.doppler_resolution_mps
    assert abs(det["azimuth"][0] - th) < math.radians(0.5)
    # SNR and power follow the processing gain (parabola in dB overshoots <= 0.3 dB for Hann)
    assert det["snr_db"][0] == pytest.approx(_processing_snr_db(SMALL, 1.0, 2.0), abs=1.0)
    assert det["power_db"][0] == pytest.approx(0.0, abs=0.5)


def test_full_rdl_cube_point_target():
    rng = np.random.default_rng(11)
    r, v, th = 17.321, -4.44, -0.2
    cube = dsp.synthesize_point_targets(RDL, [r], [v], [th], [1.0], noise_std=12.0, rng=rng)
    assert cube.shape == (256, 512, 16)
    det = _detect(RDL, cube, pfa=1e-8)
    assert len(det["range"]) == 1
    assert abs(det["range"][0] - r) < 0.05 * RDL.range_resolution_m
    assert abs(det["doppler"][0] - v) < 0.05 * RDL.doppler_resolution_mps
    assert abs(det["azimuth"][0] - th) < math.radians(0.5)
    assert det["snr_db"][0] == pytest.approx(_processing_snr_db(RDL, 1.0, 12.0), abs=1.0)


def test_velocity_beyond_vmax_aliases_to_v_minus_2vmax():
    v_max = SMALL.max_unambiguous_velocity_mps
    v = v_max + 3.3 * SMALL.doppler_resolution_mps
    cube = dsp.synthesize_point_targets(SMALL, [3.0], [v], [0.1], [1.0], noise_std=2.0, rng=np.random.default_rng(2))
    det = _detect(SMALL, cube)
    assert len(det["doppler"]) == 1
    assert abs(det["doppler"][0] - (v - 2 * v_max)) < SMALL.doppler_resolution_mps
    assert -v_max <= det["doppler"][0] < v_max


def _amplitudes_with_centre_phase(sensor: RadarSensor, ranges: np.ndarray, phase: float) -> np.ndarray:
    """Amplitudes giving the second target a relative phase `phase` at the range-window centre."""
    fb = 2 * sensor.slope_hz_per_s * ranges / SPEED_OF_LIGHT
    own = 2 * np.pi * fb * (sensor.n_samples - 1) / 2 / sensor.sample_rate_hz + 4 * np.pi * ranges / sensor.wavelength_m
    return np.exp(1j * (np.array([0.0, phase]) - own))


@pytest.mark.parametrize("first_bin", [20.0, 20.25, 20.5, 20.75])
def test_two_targets_1p5_cells_apart_are_resolved(first_bin):
    """Anti-phase pair 1.5 range cells apart (same v, theta): two detections near the truth.

    Resolution of a 1.5-cell pair under the Hann window depends on the relative phase: the
    pair is resolved for phases around pi (for about 7 of 16 phases at a favourable grid
    placement) and merges when in phase (next test) -- the Hann main lobe is 2 bins wide at -6 dB.
    """
    dr = SMALL.range_resolution_m
    ranges = np.array([first_bin, first_bin + 1.5]) * dr
    amps = _amplitudes_with_centre_phase(SMALL, ranges, np.pi)
    rng = np.random.default_rng(5)
    cube = dsp.synthesize_point_targets(SMALL, ranges, [3.0, 3.0], [0.1, 0.1], amps, noise_std=2.0, rng=rng)
    det = _detect(SMALL, cube)
    assert len(det["range"]) == 2
    np.testing.assert_allclose(np.sort(det["range"]), ranges, atol=0.6 * dr)
    np.testing.assert_allclose(det["doppler"], 3.0, atol=SMALL.doppler_resolution_mps)


def test_in_phase_pair_1p5_cells_apart_merges_under_hann():
    dr = SMALL.range_resolution_m
    ranges = np.array([20.25, 21.75]) * dr
    amps = _amplitudes_with_centre_phase(SMALL, ranges, 0.0)
    rng = np.random.default_rng(5)
    cube = dsp.synthesize_point_targets(SMALL, ranges, [3.0, 3.0], [0.1, 0.1], amps, noise_std=2.0, rng=rng)
    det = _detect(SMALL, cube)
    assert len(det["range"]) == 1
    assert abs(det["range"][0] - ranges.mean()) < 0.25 * dr


def test_no_detection_gives_empty_arrays():
    rd = np.zeros((64, 64, 16), np.complex64) + 1
    det = dsp.detections_from_peaks(np.ones((64, 64)), np.zeros((64, 64), bool), np.ones((64, 64)), rd, SMALL)
    assert set(det) == {"range", "azimuth", "doppler", "power_db", "snr_db"}
    assert all(a.shape == (0,) for a in det.values())


def test_plateau_yields_a_single_peak():
    m = np.ones((8, 8))
    m[3, 3] = m[3, 4] = m[4, 3] = 5.0
    rd = np.ones((8, 8, 4), np.complex64)
    det = dsp.detections_from_peaks(m, m > 2, np.ones((8, 8)), rd, SMALL)
    assert len(det["range"]) == 1


# --------------------------------------------------------------------------- azimuth: FFT and Burg
def _ula(u: np.ndarray, n: int = 16) -> np.ndarray:
    return np.exp(1j * np.pi * np.outer(u, np.arange(n)))


def test_azimuth_estimates_are_accurate_and_left_positive():
    th = np.radians(np.linspace(-60, 60, 121))
    rng = np.random.default_rng(3)
    x = _ula(np.sin(th))
    x_noisy = x + 10 ** (-30 / 20) / np.sqrt(2) * (rng.standard_normal(x.shape) + 1j * rng.standard_normal(x.shape))
    assert np.max(np.abs(dsp.estimate_azimuth(x, "fft", n_fft=256) - th)) < math.radians(0.001)
    for method, n_fft in (("fft", 256), ("fft", 64), ("burg", 256), ("burg", 64)):
        # Burg: pole candidates + exact refinement, so a coarse grid does not pick a wrong lobe
        err = dsp.estimate_azimuth(x_noisy, method, n_fft=n_fft, order=8) - th
        assert np.max(np.abs(err)) < math.radians(0.3)
    assert np.max(np.abs(dsp.estimate_azimuth(x, "burg", n_fft=64, order=4) - th)) < math.radians(0.01)
    assert dsp.estimate_azimuth(_ula(np.array([0.5])), "burg", order=1)[0] == pytest.approx(math.asin(0.5), abs=1e-6)
    with pytest.raises(ValueError, match="allowed"):
        dsp.estimate_azimuth(x, "music")


def test_burg_ar1_of_a_tone_is_exact():
    """A complex exponential is an AR(1) process with pole e^{j pi u}: k_1 = -e^{j pi u}."""
    a, sigma2 = dsp.burg_ar(_ula(np.array([0.3, -0.6])), order=1)
    np.testing.assert_allclose(a[:, 1], -np.exp(1j * np.pi * np.array([0.3, -0.6])), atol=1e-12)
    np.testing.assert_allclose(sigma2, 0.0, atol=1e-12)
    spec = dsp.burg_spectrum(_ula(np.array([0.25])), order=1, n_fft=64)
    assert np.argmax(spec[0]) == 32 + 8


def test_burg_spectrum_of_white_noise_is_flat_on_average():
    rng = np.random.default_rng(4)
    x = (rng.standard_normal((4000, 16)) + 1j * rng.standard_normal((4000, 16))) / np.sqrt(2)
    spec = dsp.burg_spectrum(x, order=4, n_fft=64).mean(axis=0)
    assert np.max(spec) / np.min(spec) < 1.3
    assert np.mean(spec) == pytest.approx(1.0, rel=0.15)


def _resolved(spec: np.ndarray, u_true: tuple[float, float], sep: float) -> np.ndarray:
    """Per row: the two highest local maxima lie within sep/2 of the truths with a >= 3 dB dip between."""
    n = spec.shape[-1]
    u = (np.arange(n) - n // 2) * 2 / n
    db = 10 * np.log10(spec)
    is_max = (db > np.roll(db, 1, -1)) & (db >= np.roll(db, -1, -1))
    score = np.where(is_max, db, -np.inf)
    top = np.argsort(score, axis=-1)[:, -2:]
    top.sort(axis=-1)
    ok = np.isfinite(np.take_along_axis(score, top, -1)).all(-1)
    ok &= (np.abs(u[top[:, 0]] - u_true[0]) < sep / 2) & (np.abs(u[top[:, 1]] - u_true[1]) < sep / 2)
    idx = np.arange(n)
    between = (idx >= top[:, :1]) & (idx <= top[:, 1:])
    dip = np.where(between, db, np.inf).min(-1)
    ok &= np.take_along_axis(db, top, -1).min(-1) - dip > 3.0
    return ok


def _two_sources(n_cells: int, phase: np.ndarray, sep: float, snr_db: float, rng) -> np.ndarray:
    kc = np.arange(16) - 7.5  # phases referenced to the array centre
    x = np.exp(-1j * np.pi * kc * sep / 2)[None, :] + np.exp(1j * (np.pi * kc * sep / 2)[None, :] + 1j * phase[:, None])
    sigma = 10 ** (-snr_db / 20)
    return x + sigma / np.sqrt(2) * (rng.standard_normal((n_cells, 16)) + 1j * rng.standard_normal((n_cells, 16)))


def test_burg_resolves_two_sources_that_the_fft_merges():
    """Equal-power pair 0.6 beamwidths apart, 30 dB per element, one snapshot per cell.

    With random relative phases Burg (order 10) resolves ~80 % of the cells, the Hann FFT none.
    Coherent single-snapshot pairs in phase at the array centre stay unresolved (phase-dependence
    of Burg); in quadrature they are resolved almost always.
    """
    rng = np.random.default_rng(8)
    sep = 0.6 * SMALL.beamwidth_rad
    u_true = (-sep / 2, sep / 2)
    x = _two_sources(400, rng.uniform(0, 2 * np.pi, 400), sep, 30.0, rng)
    fft_spec = np.abs(dsp.azimuth_fft(x, n_fft=1024)) ** 2
    assert not _resolved(fft_spec, u_true, sep).any()
    assert _resolved(dsp.burg_spectrum(x, order=10, n_fft=1024), u_true, sep).mean() > 0.7
    x_q = _two_sources(100, np.full(100, np.pi / 2), sep, 30.0, rng)
    assert _resolved(dsp.burg_spectrum(x_q, order=10, n_fft=1024), u_true, sep).mean() > 0.95
    assert not _resolved(np.abs(dsp.azimuth_fft(x_q, n_fft=1024)) ** 2, u_true, sep).any()


def test_burg_order_validation():
    with pytest.raises(ValueError, match="order"):
        dsp.burg_spectrum(np.ones((2, 16), complex), order=16)


def test_named_window_weights_are_shared_read_only_and_equal_an_array_window():
    w, shift = dsp.fft_weights("hann", 64, 64, True)
    again, _ = dsp.fft_weights("hann", 64, 64, True)
    assert again is w and not w.flags.writeable and shift is False
    with pytest.raises(ValueError):
        w[0] = 1.0
    same, _ = dsp.fft_weights(dsp.window("hann", 64), 64, 64, True)  # an array: computed, writable
    assert np.array_equal(same, w) and same.flags.writeable
    with pytest.raises(ValueError, match="unknown window"):
        dsp.fft_weights("hanning-ish", 64, 64, False)


def test_azimuth_fft_of_few_and_many_snapshots_agree_and_a_scalar_is_refused():
    rng = np.random.default_rng(0)
    many = (rng.standard_normal((4096, 16)) + 1j * rng.standard_normal((4096, 16))).astype(np.complex64)
    whole = dsp.azimuth_fft(many, n_fft=64)  # threaded
    np.testing.assert_array_equal(dsp.azimuth_fft(many[:100], n_fft=64), whole[:100])  # one thread
    with pytest.raises(ValueError, match="at least one axis"):
        dsp.azimuth_fft(np.ones((), np.complex64))
