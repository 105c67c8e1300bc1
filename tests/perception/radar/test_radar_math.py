"""The vectorisable math of perception.radar.kernels against libm, Random123's known answers and the normal law."""

import math

import numpy as np
import pytest
import scipy.stats

from perception.radar import kernels


def test_sincos_is_within_1e_15_of_libm():
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.uniform(-1.6e6, 1.6e6, 20000), rng.uniform(-7, 7, 20000),
                        np.arange(-64, 65) * (math.pi / 4), np.arange(-64, 65) * (math.pi / 4) + 1e-9, [0.0, -0.0]])
    got = np.array([kernels.sincos(float(v)) for v in x])
    np.testing.assert_allclose(got[:, 0], np.sin(x), rtol=0, atol=1e-15)
    np.testing.assert_allclose(got[:, 1], np.cos(x), rtol=0, atol=1e-15)


@pytest.mark.parametrize("counter, key, expected", [
    # Random123's kat_vectors: philox4x32 10, counter (4 words), key (2 words) -> output (4 words)
    ((0, 0, 0, 0), (0, 0), (0x6627e8d5, 0xe169c58d, 0xbc57ac4c, 0x9b00dbd8)),
    ((0xffffffff,) * 4, (0xffffffff,) * 2, (0x408f276d, 0x41c83b0e, 0xa20bc7c6, 0x6d5451fd)),
    ((0x243f6a88, 0x85a308d3, 0x13198a2e, 0x03707344), (0xa4093822, 0x299f31d0),
     (0xd16cfe09, 0x94fdcceb, 0x5001e420, 0x24126ea1)),
])
def test_philox4x32_10_known_answers(counter, key, expected):
    words = kernels.philox4x32(*(np.uint64(v) for v in counter + key))
    assert tuple(int(v) for v in words) == expected


def _normals(n, key, std=1.0):
    out = np.empty(n, np.float32)
    kernels.fill_normal(out, key, std)
    return out


def test_fill_normal_follows_the_normal_law():
    z = _normals(2_000_000, 12345).astype(np.float64)
    n = z.size
    assert abs(z.mean()) < 5 / math.sqrt(n)
    assert z.var() == pytest.approx(1.0, abs=5 * math.sqrt(2 / n))
    assert np.mean(z**4) == pytest.approx(3.0, abs=0.03)
    assert scipy.stats.kstest(z, "norm").pvalue > 1e-3
    for t in (1.0, 3.0, 4.5):  # both tails, out to where a CFAR threshold lives
        p = 2 * scipy.stats.norm.sf(t)
        assert np.mean(np.abs(z) > t) == pytest.approx(p, abs=5 * math.sqrt(p / n) + 1 / n)
    # the two samples of a pair, and neighbours across counters, are uncorrelated; a pair's |z|^2 ~ Exp(1/2)
    pairs = z.reshape(-1, 2)
    assert abs(np.mean(pairs[:, 0] * pairs[:, 1])) < 5 / math.sqrt(n / 2)
    quads = z.reshape(-1, 4)  # the two pairs of one counter are independent too
    for i, j in ((0, 2), (1, 3), (0, 3)):
        assert abs(np.mean(quads[:, i] * quads[:, j])) < 5 / math.sqrt(n / 4)
        assert abs(np.mean(quads[:, i] ** 2 * quads[:, j] ** 2) - 1.0) < 5 * math.sqrt(8 / (n / 4))
    assert abs(np.mean(z[4:] * z[:-4])) < 5 / math.sqrt(n)
    radius2 = (pairs**2).sum(1)
    for t in (1.0, 5.0, 15.0):
        p = math.exp(-t / 2)
        assert np.mean(radius2 > t) == pytest.approx(p, abs=5 * math.sqrt(p / (n / 2)))
    assert radius2.max() <= 2 * 24 * math.log(2) * (1 + 1e-6)  # the documented cut of the tail


def test_fill_normal_is_keyed_and_reproducible():
    a, b = _normals(1001, 7), _normals(1001, 7)
    np.testing.assert_array_equal(a, b)
    assert np.mean(_normals(1001, 8) == a) < 0.01
    assert np.mean(_normals(1001, 7 + (1 << 40)) == a) < 0.01  # the key's upper word counts too
    for n in (1, 2, 3, 5, 6, 7):  # any length: a prefix of the longer stream
        np.testing.assert_array_equal(_normals(n, 7), a[:n])
    np.testing.assert_allclose(_normals(1001, 7, 0.5), 0.5 * a, rtol=1e-6)
    assert np.all(np.isfinite(_normals(4096, 2**63 - 1)))
