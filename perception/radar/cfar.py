"""Two-dimensional CFAR detectors on square-law range-Doppler maps.

Input map: ``(n_range, n_doppler)`` real, **square-law (power)**: either ``|X|^2`` of one
channel (exponential noise, ``n_integrated=1``) or the mean of ``|X|^2`` over L
antennas (`perception.radar.dsp.noncoherent_power`; a mean of L exponentials, i.e.
Gamma(L) noise, ``n_integrated=L``). The thresholds are exact for independent cells of
that distribution; `noncoherent_integration` (mean of magnitudes) is *not* such a map,
so run the CFAR on the power map and pick peaks on whichever map you like.

Geometry: ``guard=(g_r, g_d)`` and ``train=(t_r, t_d)`` cells on each side along
(range, Doppler). The training ring is the ``(2(g_r+t_r)+1) x (2(g_d+t_d)+1)`` window minus
the ``(2g_r+1) x (2g_d+1)`` guard block that holds the cell under test (CUT); with the
defaults N = 21*21 - 5*5 = 416 cells.

Edges: the Doppler axis is circular (it is an FFT axis), so the ring wraps around it.
The range axis is not: near the first / last range bins the ring keeps only the cells
that exist ("valid" handling, no reflection, no zero padding), and the threshold factor
is computed for the actual number of training cells of that row, so the design Pfa holds
on every row.

Threshold factors:
  * CA (cell averaging), noise estimate Z = mean of the N ring cells, threshold alpha * Z.
    For Gamma(L) cells (CUT and each training cell a sum of L unit exponentials),
    ``Pfa = sum_{k=0}^{L-1} C(NL+k-1, k) (alpha/N)^k (1+alpha/N)^-(NL+k)``
    (`ca_pfa`), which for L = 1 is ``(1 + alpha/N)^-N``, i.e. ``alpha = N (Pfa^(-1/N) - 1)``.
  * OS (ordered statistic), threshold alpha * X_(k) with X_(k) the k-th smallest ring cell,
    k = round(k_fraction * N). For exponential cells ``Pfa = prod_{i=0}^{k-1} (N-i)/(N-i+alpha)``;
    for Gamma(L) cells Pfa = E[Q(L, alpha X_(k))] is integrated numerically (`os_pfa`).
  Both are solved for alpha with `scipy.optimize.brentq` (closed form for CA with L = 1).

Independence: windowed FFTs correlate neighbouring cells (Hann: adjacent-bin noise
correlation ~0.67), which lowers the effective number of training cells. On white noise
through Hann range + Doppler FFTs and a 16-antenna `noncoherent_power` map the measured
false-alarm rate is ~1.15-1.2x the design Pfa (1e-3 and 1e-4, CA and OS, 256 x 512).
"""

from __future__ import annotations

import math
import os
import threading
from concurrent.futures import ThreadPoolExecutor
from functools import lru_cache

import numpy as np
import scipy.optimize
import scipy.special
import scipy.stats
from numpy.lib.stride_tricks import sliding_window_view
from numpy.typing import NDArray
from scipy import integrate

from perception.jit import compiled_calls
from perception.radar import kernels

__all__ = [
    "ca_cfar_2d",
    "ca_pfa",
    "os_cfar_2d",
    "os_noise_scale",
    "os_pfa",
    "os_threshold_factor",
    "pfa_threshold_factor",
    "training_cell_counts",
]

CfarResult = tuple[NDArray[np.bool_], NDArray[np.float64], NDArray[np.float64]]


# --------------------------------------------------------------------------- validation and geometry
def _pair(value: tuple[int, int] | int, name: str) -> tuple[int, int]:
    pair = (value, value) if isinstance(value, (int, np.integer)) else tuple(value)
    if len(pair) != 2 or any(int(v) != v or int(v) < 0 for v in pair):
        raise ValueError(f"{name} must be a pair of non-negative integers (range, doppler), got {value!r}")
    return int(pair[0]), int(pair[1])


def _check_common(power_map: NDArray[np.floating], guard, train, pfa: float, n_integrated: int):
    p = np.asarray(power_map, dtype=np.float64)
    if p.ndim != 2:
        raise ValueError(f"power_map must be 2-D (n_range, n_doppler), got shape {p.shape}")
    g = _pair(guard, "guard")
    t = _pair(train, "train")
    if t == (0, 0):
        raise ValueError("train must have at least one training cell along one axis, got (0, 0)")
    if not 0.0 < pfa < 1.0:
        raise ValueError(f"pfa must be in (0, 1), got {pfa}")
    if int(n_integrated) != n_integrated or n_integrated < 1:
        raise ValueError(f"n_integrated must be an integer >= 1, got {n_integrated}")
    width_d = 2 * (g[1] + t[1]) + 1
    if width_d > p.shape[1]:
        raise ValueError(f"the CFAR window ({width_d} Doppler cells) is wider than the map ({p.shape[1]} Doppler bins)")
    return p, g, t, int(n_integrated)


def training_cell_counts(n_range: int, guard: tuple[int, int], train: tuple[int, int]) -> NDArray[np.int64]:
    """Number of training-ring cells of each range row (fewer near the range edges, see module docstring).

    Returns:
        (n_range,) int.
    """
    (g_r, g_d), (t_r, t_d) = _pair(guard, "guard"), _pair(train, "train")
    h_r = g_r + t_r
    offsets = np.arange(-h_r, h_r + 1)
    full = 2 * (g_d + t_d) + 1
    per_offset = np.where(np.abs(offsets) <= g_r, full - (2 * g_d + 1), full)
    rows = np.arange(int(n_range))[:, None] + offsets[None, :]
    valid = (rows >= 0) & (rows < n_range)
    return valid.astype(np.int64) @ per_offset


def _ring_mask(guard: tuple[int, int], train: tuple[int, int]) -> NDArray[np.bool_]:
    (g_r, g_d), (t_r, t_d) = guard, train
    ring = np.ones((2 * (g_r + t_r) + 1, 2 * (g_d + t_d) + 1), dtype=bool)
    ring[t_r : t_r + 2 * g_r + 1, t_d : t_d + 2 * g_d + 1] = False
    return ring


# --------------------------------------------------------------------------- threshold factors
def ca_pfa(alpha: float, n_train: int, n_integrated: int = 1) -> float:
    """CA-CFAR false-alarm probability for threshold ``alpha * mean(training cells)``, Gamma(L) cells."""
    n, big_l = int(n_train), int(n_integrated)
    if alpha <= 0:
        return 1.0
    c = alpha / n
    nl = n * big_l
    k = np.arange(big_l)
    log_terms = (
        scipy.special.gammaln(nl + k)
        - scipy.special.gammaln(nl)
        - scipy.special.gammaln(k + 1)
        + k * math.log(c)
        - (nl + k) * math.log1p(c)
    )
    return float(np.exp(scipy.special.logsumexp(log_terms)))


def _solve_alpha(log_pfa_fn, pfa: float, lo: float = 1e-9) -> float:
    target = math.log(pfa)
    hi = 1.0
    while log_pfa_fn(hi) > target:
        hi *= 2.0
        if hi > 1e12:
            raise ValueError(f"no threshold factor reaches pfa={pfa}")
    return float(scipy.optimize.brentq(lambda a: log_pfa_fn(a) - target, lo, hi, xtol=1e-12, rtol=1e-12))


@lru_cache(maxsize=4096)
def pfa_threshold_factor(n_train: int, pfa: float, n_integrated: int = 1) -> float:
    """CA-CFAR factor alpha on the mean of N training cells that gives false-alarm probability ``pfa``.

    Exact for independent cells that are each a mean (or sum) of ``n_integrated`` = L
    i.i.d. exponentials (see `ca_pfa`); L = 1: ``alpha = N (pfa^(-1/N) - 1)``.
    """
    n, big_l = int(n_train), int(n_integrated)
    if n < 1 or big_l < 1:
        raise ValueError(f"n_train and n_integrated must be >= 1, got {n_train}, {n_integrated}")
    if not 0.0 < pfa < 1.0:
        raise ValueError(f"pfa must be in (0, 1), got {pfa}")
    if big_l == 1:
        return float(n * (pfa ** (-1.0 / n) - 1.0))
    return _solve_alpha(lambda a: math.log(max(ca_pfa(a, n, big_l), 1e-300)), pfa)


def _order_stat_logpdf(x: NDArray[np.float64], n: int, k: int, big_l: int) -> NDArray[np.float64]:
    """log density of the k-th smallest of n i.i.d. Gamma(L, scale 1) variables."""
    with np.errstate(divide="ignore"):
        log_f_cdf = np.log(scipy.special.gammainc(big_l, x))
        log_s = np.log(scipy.special.gammaincc(big_l, x))
        log_pdf = (big_l - 1) * np.log(x) - x - scipy.special.gammaln(big_l)
    log_c = scipy.special.gammaln(n + 1) - scipy.special.gammaln(k) - scipy.special.gammaln(n - k + 1)
    return log_c + (k - 1) * log_f_cdf + (n - k) * log_s + log_pdf


def _order_stat_support(n: int, k: int, big_l: int) -> tuple[float, float, float]:
    """(lower, typical, upper) x of the k-th order statistic of n Gamma(L, 1) variables."""
    u_lo, u_mid, u_hi = scipy.stats.beta.ppf([1e-15, 0.5, 1.0 - 1e-12], k, n - k + 1)
    x = scipy.special.gammaincinv(big_l, np.array([u_lo, u_mid, u_hi]))
    return float(x[0]), float(x[1]), float(x[2])


def os_pfa(alpha: float, n_train: int, k: int, n_integrated: int = 1) -> float:
    """OS-CFAR false-alarm probability for threshold ``alpha * X_(k)`` (k-th smallest of N), Gamma(L) cells.

    L = 1: ``prod_{i=0}^{k-1} (N-i)/(N-i+alpha)``; L > 1: ``E[Q(L, alpha X_(k))]`` by quadrature
    over the order-statistic density (Q the regularised upper incomplete gamma function).
    """
    n, k, big_l = int(n_train), int(k), int(n_integrated)
    if not 1 <= k <= n:
        raise ValueError(f"k must be in [1, n_train] = [1, {n}], got {k}")
    if alpha <= 0:
        return 1.0
    if big_l == 1:
        i = np.arange(k)
        return float(np.exp(np.sum(np.log(n - i) - np.log(n - i + alpha))))
    return _os_pfa_quadrature(alpha, n, k, big_l)


def _os_pfa_quadrature(alpha: float, n: int, k: int, big_l: int) -> float:
    """``E[Q(L, alpha X_(k))]`` by adaptive quadrature over the order-statistic density (any L)."""
    x_lo, x_mid, x_hi = _order_stat_support(n, k, big_l)

    def integrand(x: float) -> float:
        if x <= 0:
            return 0.0
        log_tail = np.log(scipy.special.gammaincc(big_l, alpha * x))
        return float(np.exp(_order_stat_logpdf(np.array(x), n, k, big_l) + log_tail))

    val, _ = integrate.quad(integrand, 0.0, x_hi, points=[x_lo, x_mid], epsabs=0.0, epsrel=1e-10, limit=400)
    return float(val)


@lru_cache(maxsize=4096)
def os_threshold_factor(n_train: int, k: int, pfa: float, n_integrated: int = 1) -> float:
    """OS-CFAR factor alpha on the k-th smallest of N training cells giving false-alarm probability ``pfa``."""
    if not 0.0 < pfa < 1.0:
        raise ValueError(f"pfa must be in (0, 1), got {pfa}")
    return _solve_alpha(lambda a: math.log(max(os_pfa(a, n_train, k, n_integrated), 1e-300)), pfa)


@lru_cache(maxsize=4096)
def os_noise_scale(n_train: int, k: int, n_integrated: int = 1) -> float:
    """E[X_(k)] for unit-mean cells (mean of L exponentials): divides X_(k) into a mean-noise estimate.

    L = 1: ``sum_{i=0}^{k-1} 1/(N-i)`` (Renyi); L > 1 by quadrature.
    """
    n, k, big_l = int(n_train), int(k), int(n_integrated)
    if big_l == 1:
        return float(np.sum(1.0 / (n - np.arange(k))))
    x_lo, x_mid, x_hi = _order_stat_support(n, k, big_l)

    def integrand(x: float) -> float:
        return 0.0 if x <= 0 else float(x * np.exp(_order_stat_logpdf(np.array(x), n, k, big_l)))

    val, _ = integrate.quad(integrand, 0.0, x_hi, points=[x_lo, x_mid], epsabs=0.0, epsrel=1e-10, limit=400)
    return float(val) / big_l


# --------------------------------------------------------------------------- detectors
_scratch = threading.local()  # the integral image's buffer, per thread


def box_sums(p: NDArray[np.floating], sizes: tuple[tuple[int, int], ...]) -> tuple[NDArray[np.float64], ...]:
    """Sum of `p` over a centred (odd rows x odd cols) box around every cell, one map per size: zero beyond
    the first (range) axis, circular along the second (Doppler). All sizes from one float64 integral image
    of the map padded by the largest half-size (`kernels.box_sums`, compiled)."""
    p = np.ascontiguousarray(p, dtype=np.float64)
    n_r, n_d = p.shape
    table = np.array(sizes, dtype=np.int64).reshape(-1, 2)
    hr, hd = int(table[:, 0].max()) // 2, int(table[:, 1].max()) // 2
    with compiled_calls():
        out = kernels.box_sums(p, table, _box_buffer(n_r, n_d, hr, hd))
    return tuple(out)


def _box_buffer(n_r: int, n_d: int, hr: int, hd: int) -> np.ndarray:
    """This thread's scratch for the padded integral image (a fresh one per call would cost page faults)."""
    need = (n_r + 2 * hr + 1) * (n_d + 2 * hd + 1)
    buf = getattr(_scratch, "buf", None)
    if buf is None or buf.size < need:
        buf = _scratch.buf = np.zeros(need)
    return buf


def ca_cfar_2d(
    power_map: NDArray[np.floating],
    guard: tuple[int, int] = (2, 2),
    train: tuple[int, int] = (8, 8),
    pfa: float = 1e-4,
    n_integrated: int = 1,
) -> CfarResult:
    """Cell-averaging CFAR on a square-law (n_range, n_doppler) map.

    Ring sums are two box sums (zero outside the range axis, circular over Doppler) minus each other,
    from one integral image, with the noise estimate, threshold and decision in the same compiled pass
    (`kernels.ca_cfar`; the values `box_sums` and the numpy steps after it give); the number of existing
    training cells per range row sets the per-row threshold factor (see module docstring).

    Args:
        power_map: (n_range, n_doppler) power, noise exponential (L = 1) or mean of L exponentials.
        guard: guard cells on each side of the cell under test along (range, Doppler).
        train: training cells on each side, beyond the guard cells, along (range, Doppler).
        pfa: design false-alarm probability per cell.
        n_integrated: L, number of exponentials averaged per cell (antennas of `noncoherent_power`).

    Returns:
        mask: (n_range, n_doppler) bool, ``power_map > threshold``;
        noise_estimate: (n_range, n_doppler) mean of the ring cells (power units);
        threshold: (n_range, n_doppler) ``alpha * noise_estimate``.
    """
    p, g, t, big_l = _check_common(power_map, guard, train, pfa, n_integrated)
    p = np.ascontiguousarray(p, dtype=np.float64)
    n_r, n_d = p.shape
    counts = training_cell_counts(n_r, g, t)
    uniq, inv = np.unique(counts, return_inverse=True)
    alpha = np.array([pfa_threshold_factor(int(c), float(pfa), big_l) for c in uniq])[inv]
    hr, hd = g[0] + t[0], g[1] + t[1]
    with compiled_calls():  # ring sums from one integral image, then noise, threshold and decision per cell
        mask, noise, threshold = kernels.ca_cfar(p, hr, hd, g[0], g[1], counts.astype(np.float64),
                                                 alpha.astype(np.float64), _box_buffer(n_r, n_d, hr, hd))
    return mask, noise, threshold


def os_cfar_2d(
    power_map: NDArray[np.floating],
    guard: tuple[int, int] = (2, 2),
    train: tuple[int, int] = (8, 8),
    pfa: float = 1e-4,
    k_fraction: float = 0.75,
    n_integrated: int = 1,
) -> CfarResult:
    """Ordered-statistic CFAR on a square-law (n_range, n_doppler) map.

    The ring cells of every CUT are gathered from a `sliding_window_view` (cells beyond the
    range edges set to +inf so they sort last, Doppler circular) in blocks of range rows,
    and the k-th smallest is selected with `np.partition` (blocks in parallel threads);
    k = round(k_fraction * N_row). This costs O(N) per cell (~0.3-0.6 s for 256 x 512 with
    N = 416 on two cores); CA-CFAR is ~100x cheaper.

    Args:
        power_map: as in `ca_cfar_2d`.
        guard: as in `ca_cfar_2d`.
        train: as in `ca_cfar_2d`.
        pfa: as in `ca_cfar_2d`.
        n_integrated: as in `ca_cfar_2d`.
        k_fraction: rank of the order statistic as a fraction of the training cells, in (0, 1].

    Returns:
        mask: ``power_map > threshold``;
        noise_estimate: ``X_(k) / E[X_(k)]`` for unit-mean noise (`os_noise_scale`), an
            unbiased mean-noise estimate comparable with the CA one;
        threshold: ``alpha * X_(k)``.
    """
    p, g, t, big_l = _check_common(power_map, guard, train, pfa, n_integrated)
    if not 0.0 < k_fraction <= 1.0:
        raise ValueError(f"k_fraction must be in (0, 1], got {k_fraction}")
    n_r, n_d = p.shape
    ring = _ring_mask(g, t)
    h_r, h_d = g[0] + t[0], g[1] + t[1]
    counts = training_cell_counts(n_r, g, t)
    ks = np.clip(np.floor(k_fraction * counts + 0.5).astype(np.int64), 1, counts)

    # float32 selection: the k-th value is exact up to float32 rounding (6e-8 relative), twice as fast to gather.
    padded = np.pad(p.astype(np.float32), ((h_r, h_r), (0, 0)), mode="constant", constant_values=np.inf)
    padded = np.pad(padded, ((0, 0), (h_d, h_d)), mode="wrap")
    windows = sliding_window_view(padded, ring.shape)  # (n_r, n_d, w_r, w_d), no copy
    n_ring = int(ring.sum())
    kth = np.empty((n_r, n_d))
    rows_per_block = max(1, 2_000_000 // (n_d * n_ring))  # bounds each gathered copy (~8 MB)

    def select(r0: int) -> None:
        r1 = min(r0 + rows_per_block, n_r)
        vals = windows[r0:r1][..., ring]  # (rows, n_d, n_ring) copy
        idx = ks[r0:r1] - 1
        vals.partition(np.unique(idx), axis=-1)
        kth[r0:r1] = np.take_along_axis(vals, np.broadcast_to(idx[:, None, None], (r1 - r0, n_d, 1)), axis=-1)[..., 0]

    starts = range(0, n_r, rows_per_block)
    workers = min(len(starts), os.cpu_count() or 1)
    if workers > 1:  # np.partition releases the GIL: blocks of rows run in parallel threads
        with ThreadPoolExecutor(workers) as pool:
            list(pool.map(select, starts))
    else:
        for r0 in starts:
            select(r0)

    pairs = np.stack([counts, ks], axis=1)
    uniq, inv = np.unique(pairs, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    alpha = np.array([os_threshold_factor(int(n), int(k), float(pfa), big_l) for n, k in uniq])[inv]
    scale = np.array([os_noise_scale(int(n), int(k), big_l) for n, k in uniq])[inv]
    threshold = alpha[:, None] * kth
    noise = kth / scale[:, None]
    return p > threshold, noise, threshold
