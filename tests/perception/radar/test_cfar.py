"""CFAR thresholds against closed forms, Monte Carlo and noise-only false-alarm rates."""

from __future__ import annotations

import numpy as np
import pytest

from perception.radar import cfar, dsp
from perception.sensors import RDL

SHAPE = (256, 512)


# --------------------------------------------------------------------------- threshold factors
@pytest.mark.parametrize("n, pfa", [(16, 1e-2), (416, 1e-4), (416, 1e-6), (48, 1e-3)])
def test_ca_factor_closed_form_for_exponential_noise(n, pfa):
    alpha = cfar.pfa_threshold_factor(n, pfa)
    assert alpha == pytest.approx(n * (pfa ** (-1 / n) - 1))
    assert cfar.ca_pfa(alpha, n) == pytest.approx(pfa, rel=1e-9)
    assert cfar.ca_pfa(alpha, n, 1) == pytest.approx((1 + alpha / n) ** -n, rel=1e-12)


def test_ca_factor_for_gamma_noise_matches_monte_carlo():
    n, big_l, pfa, trials = 16, 4, 1e-2, 400_000
    alpha = cfar.pfa_threshold_factor(n, pfa, big_l)
    assert cfar.ca_pfa(alpha, n, big_l) == pytest.approx(pfa, rel=1e-8)
    rng = np.random.default_rng(0)
    cut = rng.gamma(big_l, size=trials)
    train = rng.gamma(big_l, size=(trials, n)).mean(axis=1)
    assert np.mean(cut > alpha * train) == pytest.approx(pfa, rel=0.08)
    # more integration, smaller factor; L = 1 reproduces the closed form
    factors = [cfar.pfa_threshold_factor(416, 1e-4, big_l) for big_l in (16, 4, 1)]
    assert factors[0] < factors[1] < factors[2]


def test_os_factor_product_formula_and_quadrature_agree():
    n, k = 416, 312
    for alpha in (3.0, 6.0, 12.0):
        prod = cfar.os_pfa(alpha, n, k)
        i = np.arange(k)
        assert prod == pytest.approx(np.prod((n - i) / (n - i + alpha)), rel=1e-9)
        assert cfar._os_pfa_quadrature(alpha, n, k, 1) == pytest.approx(prod, rel=1e-6)
    alpha = cfar.os_threshold_factor(n, k, 1e-4)
    assert cfar.os_pfa(alpha, n, k) == pytest.approx(1e-4, rel=1e-8)
    assert cfar.os_noise_scale(n, k) == pytest.approx(np.sum(1 / (n - np.arange(k))))


def test_os_factor_and_noise_scale_for_gamma_noise_match_monte_carlo():
    n, k, big_l, pfa, trials = 16, 12, 4, 1e-2, 400_000
    alpha = cfar.os_threshold_factor(n, k, pfa, big_l)
    rng = np.random.default_rng(1)
    cut = rng.gamma(big_l, size=trials)
    kth = np.partition(rng.gamma(big_l, size=(trials, n)), k - 1, axis=1)[:, k - 1]
    assert np.mean(cut > alpha * kth) == pytest.approx(pfa, rel=0.08)
    assert cfar.os_noise_scale(n, k, big_l) == pytest.approx(np.mean(kth) / big_l, rel=0.005)


def test_training_cell_counts_handle_the_range_edges():
    counts = cfar.training_cell_counts(256, (2, 2), (8, 8))
    assert counts[128] == 21 * 21 - 5 * 5 == 416
    assert counts[0] == counts[-1] == 3 * 16 + 8 * 21
    assert np.all(counts[10:-10] == 416) and np.all(np.diff(counts[:11]) > 0)


# --------------------------------------------------------------------------- false-alarm rates on noise
def _false_alarm_rate(detector, maps: np.ndarray, rows: slice = slice(None), **kwargs) -> float:
    hits = [detector(m, **kwargs)[0][rows].mean() for m in maps]
    return float(np.mean(hits))


@pytest.mark.parametrize("detector", [cfar.ca_cfar_2d, cfar.os_cfar_2d], ids=["CA", "OS"])
def test_exponential_noise_false_alarm_rate(detector):
    rng = np.random.default_rng(2)
    maps = rng.exponential(scale=3.0, size=(3, *SHAPE))
    rate = _false_alarm_rate(detector, maps, pfa=1e-3)
    assert 0.5e-3 < rate < 2e-3
    assert rate == pytest.approx(1e-3, rel=0.25)  # ~390 expected false alarms: tighter than factor 2
    # the valid-cell handling keeps the rate on the edge rows (fewer training cells)
    edge = np.r_[0:10, SHAPE[0] - 10 : SHAPE[0]]
    edge_rate = _false_alarm_rate(detector, maps, rows=edge, pfa=1e-3)
    assert 0.5e-3 < edge_rate < 2e-3


@pytest.mark.parametrize("detector", [cfar.ca_cfar_2d, cfar.os_cfar_2d], ids=["CA", "OS"])
def test_gamma_noise_false_alarm_rate(detector):
    big_l = 16
    rng = np.random.default_rng(3)
    maps = rng.gamma(big_l, 1.0 / big_l, size=(3, *SHAPE))
    rate = _false_alarm_rate(detector, maps, pfa=1e-3, n_integrated=big_l)
    assert 0.5e-3 < rate < 2e-3
    # designing for exponential noise on an integrated map is far too conservative
    assert _false_alarm_rate(detector, maps[:1], pfa=1e-3) < 1e-5


def test_signal_chain_noise_false_alarm_rate():
    """White noise through Hann range + Doppler FFTs and mean |X|^2 over 16 antennas (full RDL size)."""
    cube = dsp.synthesize_point_targets(RDL, [], [], [], [], noise_std=5.0, rng=np.random.default_rng(4))
    power = dsp.noncoherent_power(dsp.doppler_fft(dsp.range_fft(cube)))
    for detector in (cfar.ca_cfar_2d, cfar.os_cfar_2d):
        mask, noise, _ = detector(power, pfa=1e-3, n_integrated=RDL.n_virtual)
        assert 0.5e-3 < mask.mean() < 2e-3
        expected = 25.0 * np.mean(dsp.window("hann", 256) ** 2) / 256 * np.mean(dsp.window("hann", 512) ** 2) / 512
        assert np.mean(noise) == pytest.approx(expected, rel=0.02)


# --------------------------------------------------------------------------- detection behaviour
@pytest.mark.parametrize("detector", [cfar.ca_cfar_2d, cfar.os_cfar_2d], ids=["CA", "OS"])
def test_target_detected_and_noise_estimate_unbiased(detector):
    rng = np.random.default_rng(5)
    p = rng.exponential(scale=2.0, size=(128, 128))
    p[60, 70] = 2.0 * 10 ** (25 / 10)  # 25 dB above the noise
    mask, noise, threshold = detector(p, pfa=1e-4)
    assert mask[60, 70]
    assert np.mean(noise) == pytest.approx(2.0, rel=0.02)
    assert noise.shape == threshold.shape == mask.shape == p.shape
    assert np.all(threshold > noise)


def test_os_cfar_survives_interferers_in_the_training_ring():
    """Four 30 dB scatterers beside a 15 dB target mask it for CA but not for OS."""
    rng = np.random.default_rng(6)
    p = rng.exponential(size=(128, 128))
    p[64, 64] = 10**1.5
    for dr, dd in ((4, 0), (-5, 3), (0, -6), (7, 7)):
        p[64 + dr, 64 + dd] = 10**3
    assert not cfar.ca_cfar_2d(p, pfa=1e-4)[0][64, 64]
    assert cfar.os_cfar_2d(p, pfa=1e-4)[0][64, 64]


def test_doppler_axis_wraps():
    p = np.ones((64, 64))
    p[:, 0] = 1e6  # a strong column at the first Doppler bin raises the noise at the last one
    _, noise, _ = cfar.ca_cfar_2d(p, guard=(1, 1), train=(2, 2), pfa=1e-3)
    assert noise[32, 61] > 1e3 and noise[32, 30] == pytest.approx(1.0)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"pfa": 0.0}, "pfa"),
        ({"pfa": 1.5}, "pfa"),
        ({"guard": (-1, 2)}, "guard"),
        ({"train": (0, 0)}, "train"),
        ({"train": (8, 40)}, "wider"),
        ({"n_integrated": 0}, "n_integrated"),
    ],
)
def test_invalid_arguments_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        cfar.ca_cfar_2d(np.ones((64, 64)), **kwargs)
    with pytest.raises(ValueError, match=match):
        cfar.os_cfar_2d(np.ones((64, 64)), **kwargs)


def test_os_k_fraction_validation():
    with pytest.raises(ValueError, match="k_fraction"):
        cfar.os_cfar_2d(np.ones((64, 64)), k_fraction=0.0)


def test_box_sums_equal_the_uniform_filters_zero_in_range_circular_in_doppler():
    from scipy.ndimage import uniform_filter

    from perception.radar.cfar import box_sums

    rng = np.random.default_rng(3)
    for shape, sizes in (((40, 64), ((17, 17), (5, 5))), ((9, 12), ((21, 15), (3, 1))), ((256, 512), ((17, 17),))):
        p = rng.exponential(1.0, shape) * np.where(rng.random(shape) < 0.01, 1e6, 1.0)
        for got, size in zip(box_sums(p, sizes), sizes):
            want = uniform_filter(p, size=size, mode=("constant", "wrap")) * (size[0] * size[1])
            np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-6)


def test_ca_cfar_equals_its_box_sum_definition_bit_for_bit():
    """The compiled one-pass CA-CFAR gives what the ring's box sums and the numpy steps after them give."""
    from perception.radar.cfar import (
        box_sums,
        ca_cfar_2d,
        pfa_threshold_factor,
        training_cell_counts,
    )

    g = np.random.default_rng(5)
    for guard, train, shape, n_l in (((2, 2), (6, 6), (64, 96), 16), ((1, 3), (4, 2), (30, 17), 1),
                                      ((0, 1), (2, 5), (9, 40), 4)):
        p = g.gamma(n_l, 1.0 / n_l, shape).astype(np.float32)  # the mean of n_l exponentials
        p[3, 5] = 1e4  # a strong target: its ring neighbours' noise estimates rise
        mask, noise, threshold = ca_cfar_2d(p, guard, train, 1e-3, n_l)
        outer = (2 * (guard[0] + train[0]) + 1, 2 * (guard[1] + train[1]) + 1)
        inner = (2 * guard[0] + 1, 2 * guard[1] + 1)
        s_out, s_in = box_sums(p, (outer, inner))
        counts = training_cell_counts(shape[0], guard, train)
        want_noise = np.maximum(s_out - s_in, 0.0) / counts[:, None]
        alpha = np.array([pfa_threshold_factor(int(c), 1e-3, n_l) for c in counts])
        want_threshold = alpha[:, None] * want_noise
        np.testing.assert_array_equal(noise, want_noise)
        np.testing.assert_array_equal(threshold, want_threshold)
        np.testing.assert_array_equal(mask, p > want_threshold)
        assert mask[3, 5] and mask.sum() < 0.05 * mask.size
