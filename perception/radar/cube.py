"""IF cube synthesis: every scatterer's beat signal over (samples, chirps, virtual antennas), plus thermal noise.

For a scatterer at path range R(t) (one-way equivalent), azimuth theta:
  s[n, m, k] = a exp(j 2 pi f_b(t_m) n / fs) exp(j (phi0 + 4 pi R(t_m) f_start / c)) exp(j pi k sin theta)
with f_b = 2 S R / c (the convention `perception.radar.dsp` processes); every chirp m uses every
scatterer's exact range R(t_m), in the slow-time phase (wheel rotation and Doppler during the CPI) and
in the beat frequency (range migration). The sum over scatterers is a type-1 non-uniform FFT over fast
time (`_CubeJob`): per block of chirps the tones are spread onto an oversampled grid with a compact
exponential-of-semicircle kernel and summed by one FFT, so the cost grows with scatterers x chirps x
antennas x kernel width, not with scatterers x cube size; the relative error of the noise-free cube is
about 5e-4 (tests/perception/radar/test_radar_speed_equivalence.py checks it against the exact sum).
`method="blocks"` keeps the former matrix-product synthesis as a reference.
Amplitudes come from the radar equation, normalised so the noise has unit
variance per complex sample.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import scipy.fft

from perception.jit import (
    compiled_calls,
)
from perception.memo import by_identity
from perception.radar import kernels
from perception.radar.dsp import WindowSpec, fft_weights, noncoherent_power
from perception.radar.parallel import Workspace, share
from perception.scene import Scatterers
from perception.sensors import SPEED_OF_LIGHT, RadarSensor

BOLTZMANN = 1.380649e-23


@dataclass(frozen=True)
class LinkBudget:
    """Radar-equation parameters (all [EST]; typical 77 GHz MMIC front ends)."""

    tx_power_dbm: float = 12.0
    antenna_gain_dbi: float = 7.0  # each way, at boresight; calibrated so wheels fade by ~14 m (paper)
    noise_figure_db: float = 12.0
    system_loss_db: float = 3.0
    temperature_k: float = 290.0

    def noise_power_w(self, sensor: RadarSensor) -> float:
        """Thermal noise power per complex sample (bandwidth = the complex sampling rate)."""
        return BOLTZMANN * self.temperature_k * sensor.sample_rate_hz * 10 ** (self.noise_figure_db / 10)

    def amplitude(self, sensor: RadarSensor, rcs_amplitude: np.ndarray, path_range: np.ndarray,
                  azimuth: np.ndarray) -> np.ndarray:
        """Per-sample signal amplitude relative to the noise std: sqrt(P_r / P_noise).

        P_r = P_t G_t G_r lambda^2 sigma / ((4 pi)^3 R^4 L), with a cos(theta) element pattern
        on each way (amplitude cos(theta)); zero outside +-90 deg. Arrays broadcast together (scalars give
        a float64 scalar)."""
        rcs, r, az = (np.asarray(v, np.float64) for v in (rcs_amplitude, path_range, azimuth))
        if not (rcs.ndim == 1 and rcs.shape == r.shape == az.shape):  # (the common case needs no broadcast)
            rcs, r, az = (np.array(v) for v in np.broadcast_arrays(rcs, r, az))  # (copies: broadcast views warn)
        factor = amplitude_factor(self, sensor)
        with compiled_calls():
            out = kernels.received_amplitude(rcs.reshape(-1), r.reshape(-1), az.reshape(-1), factor)
        return out.reshape(rcs.shape)[()] if rcs.ndim != 1 else out

    def unit_snr(self, sensor: RadarSensor, range_m: np.ndarray, azimuth: np.ndarray, gain: float) -> np.ndarray:
        """The SNR of a 1 m^2 target at (range_m, azimuth) after a coherent `gain`: amplitude(1 m^2)^2 gain,
        at least 1e-30 (1-D float64 arrays; the inverse of the radar equation divides by it)."""
        r, az = np.asarray(range_m, np.float64), np.asarray(azimuth, np.float64)
        with compiled_calls():
            return kernels.unit_snr(r, az, amplitude_factor(self, sensor), float(gain))


@by_identity
def amplitude_factor(link: LinkBudget, sensor: RadarSensor) -> float:
    """sqrt(P_t G_t G_r lambda^2 / ((4 pi)^3 L) / P_noise): the amplitude of 1 m^2 at 1 m on boresight (kept per
    (link, sensor) object)."""
    pt = 10 ** ((link.tx_power_dbm - 30) / 10)
    g = 10 ** (link.antenna_gain_dbi / 10)
    k = pt * g * g * sensor.wavelength_m ** 2 / ((4 * math.pi) ** 3 * 10 ** (link.system_loss_db / 10))
    return float(np.sqrt(k / link.noise_power_w(sensor)))


def chirp_times(sensor: RadarSensor) -> np.ndarray:
    return np.arange(sensor.n_chirps) * sensor.chirp_repetition_s


#: Non-uniform FFT over fast time: grid oversampling and kernel width (grid points per tone).
NUFFT_OVERSAMPLING = 1.25
NUFFT_KERNEL_WIDTH = 6
#: Chirps per block: sized by the block's spreading grid (grid points x chirps x antennas, complex64), large
#: enough that the per-block Python overhead stays small, small enough to stay in the cache (RDL: 6 blocks).
_BLOCK_BYTES = 4 << 20


def circular_gaussian_noise(rng: np.random.Generator, out: np.ndarray) -> np.ndarray:
    """Fill the C-contiguous complex64 array `out` with i.i.d. circular complex Gaussian samples of unit
    variance (variance 1/2 in I and in Q); returns `out`. The same generator state gives the same samples.

    The interleaved (I, Q) floats come from `kernels.fill_normal` (Philox4x32-10 and Box-Muller, vectorised:
    1.5-2x torch's normal sampler here, 4-6x numpy's float32 one), keyed by one draw from `rng`. The departure
    from the exact law is that of a 24-bit uniform: |z|^2 ~ Exp(1) takes the values -ln(k / 2^24), k = 1 .. 2^24
    (a CDF off by at most 2^-24; the tail cut at 24 ln 2 = 16.6, probability 6e-8 per sample, and the last gap
    above 15.9), far beyond what a CFAR threshold at Pfa >= 1e-7 over integrated cells reaches.
    """
    if out.dtype != np.complex64 or not out.flags.c_contiguous:
        raise ValueError("out must be a C-contiguous complex64 array")
    with compiled_calls():
        kernels.fill_normal(out.reshape(-1).view(np.float32), int(rng.integers(0, 2**63)), math.sqrt(0.5))
    return out


def synthesize_cube(sensor: RadarSensor, sc: Scatterers, link: LinkBudget, rng: np.random.Generator,
                    t0: float = 0.0, sensor_z: float = 0.0, block_chirps: int = 32,
                    noise: bool = True, method: str = "nufft") -> np.ndarray:
    """(n_samples, n_chirps, n_virtual) complex64 cube, noise std 1 per complex sample.

    The cube is built in blocks of chirps, shared by up to `parallel.THREADS` threads; each block is written once:
    its noise (`circular_gaussian_noise` from a generator of its own, spawned from `rng`, so the cube does not
    depend on the scheduling and the same `rng` state gives the same cube) plus its signal.
    method "nufft" (default): the non-uniform FFT (module docstring). method "blocks": the former reference,
    matrix products per block of `block_chirps` chirps with the fast-time frequency at the block's mid range
    plus a first-order correction (slower; exact with block_chirps=1).
    """
    if method not in ("nufft", "blocks"):
        raise ValueError(f"method must be 'nufft' or 'blocks', got {method!r}")
    ns, nm, nk = sensor.n_samples, sensor.n_chirps, sensor.n_virtual
    view = _in_view(sensor, sc, link, t0, sensor_z)
    if method == "blocks":
        cube = np.zeros((ns, nm, nk), dtype=np.complex64) if view is None else _blocks(sensor, *view, block_chirps)
        if noise:
            cube += circular_gaussian_noise(rng, np.empty_like(cube))
        return cube
    cube = np.empty((ns, nm, nk), dtype=np.complex64)
    job = _CubeJob(sensor, cube, view, rng if noise else None)
    share(job.n_blocks, job.block)
    return cube


def synthesize_range_doppler(sensor: RadarSensor, sc: Scatterers, link: LinkBudget, rng: np.random.Generator,
                             t0: float = 0.0, sensor_z: float = 0.0, window: WindowSpec = "hann") -> np.ndarray:
    """(n_samples, n_chirps, n_virtual) complex64 range-Doppler cube of one frame: what
    `dsp.doppler_fft(dsp.range_fft(synthesize_cube(...), window), window)` gives for the same `rng` state
    (to float32 rounding), in fewer passes over memory (`range_doppler_power`, without the power map)."""
    return _range_doppler(sensor, sc, link, rng, t0, sensor_z, window, with_power=False)[0]


def range_doppler_power(sensor: RadarSensor, sc: Scatterers, link: LinkBudget, rng: np.random.Generator,
                        t0: float = 0.0, sensor_z: float = 0.0, window: WindowSpec = "hann"
                        ) -> tuple[np.ndarray, np.ndarray]:
    """(`synthesize_range_doppler`'s cube, its `dsp.noncoherent_power` map), equal to those two calls bit for bit.

    Each block of chirps is weighted by both windows and range-transformed while in the cache; then each
    block of range rows is Doppler-transformed in place and integrated over the antennas while in the
    cache; both stages are shared by up to `parallel.THREADS` threads."""
    return _range_doppler(sensor, sc, link, rng, t0, sensor_z, window, with_power=True)


def _range_doppler(sensor: RadarSensor, sc: Scatterers, link: LinkBudget, rng: np.random.Generator, t0: float,
                   sensor_z: float, window: WindowSpec, with_power: bool) -> tuple[np.ndarray, np.ndarray | None]:
    ns, nm, nk = sensor.n_samples, sensor.n_chirps, sensor.n_virtual
    weights, shift = (_named_range_doppler_weights(window, ns, nm) if isinstance(window, str)
                      else _range_doppler_weights(window, ns, nm))
    cube = np.empty((ns, nm, nk), dtype=np.complex64)
    job = _CubeJob(sensor, cube, _in_view(sensor, sc, link, t0, sensor_z), rng, weights=weights)
    share(job.n_blocks, job.block)
    if shift:  # an odd chirp count: the shift could not be folded into the window
        cube = np.fft.fftshift(scipy.fft.fft(cube, axis=1, overwrite_x=True, workers=-1), axes=1)
        return cube, noncoherent_power(cube) if with_power else None
    power = np.empty((ns, nm), dtype=np.float32) if with_power else None
    rows = max(1, _BLOCK_BYTES // (4 * nm * nk * 8))  # range rows per task: a quarter of a cube block

    def doppler_rows(i: int, ws: Workspace) -> None:
        part = cube[i * rows:(i + 1) * rows]
        out = scipy.fft.fft(part, axis=1, overwrite_x=True, workers=1)
        if not np.shares_memory(out, part):  # pragma: no cover - scipy transforms a contiguous block in place
            part[...] = out
        if power is not None:
            power[i * rows:(i + 1) * rows] = noncoherent_power(part)

    share(-(-ns // rows), doppler_rows)
    return cube, power


def _range_doppler_weights(window: WindowSpec, ns: int, nm: int) -> tuple[np.ndarray, bool]:
    """(ns, nm) float32 input weights of the range and Doppler FFTs (`dsp.fft_weights`' outer product), and
    whether the Doppler axis still needs its fftshift."""
    w_range, _ = fft_weights(window, ns, ns, False)
    w_doppler, shift = fft_weights(window, nm, nm, True)
    return np.outer(w_range, w_doppler).astype(np.float32), shift


@functools.lru_cache(maxsize=16)
def _named_range_doppler_weights(window: str, ns: int, nm: int) -> tuple[np.ndarray, bool]:
    """`_range_doppler_weights` of a named window, once per shape (0.2 ms a frame otherwise); shared, so never
    written (left writable: the compiled kernels take writable arrays)."""
    return _range_doppler_weights(window, ns, nm)


def _in_view(sensor: RadarSensor, sc: Scatterers, link: LinkBudget, t0: float, sensor_z: float):
    """(scatterers with a non-zero amplitude, their amplitudes, mid-CPI azimuths, chirp times, sensor_z),
    or None if there are none. Amplitudes from the radar equation at the range of the middle chirp."""
    if len(sc) == 0:
        return None
    tm = t0 + chirp_times(sensor)
    mid = sensor.n_chirps // 2
    az = sc.azimuth(t0 + 0.5 * sensor.cpi_s)
    amp = link.amplitude(sensor, sc.amplitude, sc.ranges(tm[mid:mid + 1], sensor_z)[:, 0], az)
    keep = amp > 0
    if not keep.any():
        return None
    return sc.select(keep), amp[keep], az[keep], tm, sensor_z


def _wave(sensor: RadarSensor) -> tuple[float, float]:
    """Wavelength of the slow-time phase, beat cycles per sample per metre of path range."""
    # the chirp starts at the start frequency; with the fast-time sweep the phase progresses at the
    # centre frequency on average, the one the Doppler axis uses
    lam = SPEED_OF_LIGHT / sensor.start_frequency_hz
    return lam, 2.0 * sensor.slope_hz_per_s / SPEED_OF_LIGHT / sensor.sample_rate_hz


def _antenna(sensor: RadarSensor, az: np.ndarray) -> np.ndarray:
    """(N, K) complex64 phases of the virtual array, C-contiguous."""
    return np.exp(1j * np.pi * np.arange(sensor.n_virtual)[None, :] * np.sin(az)[:, None]).astype(np.complex64)


def _blocks(sensor: RadarSensor, sc: Scatterers, amp: np.ndarray, az: np.ndarray, tm: np.ndarray,
            sensor_z: float, block_chirps: int) -> np.ndarray:
    """Reference: (N x samples)^T @ (N x chirps*antennas) per block of chirps, the fast-time frequency at
    the block's mid range plus a first-order term in the range change inside the block. With
    block_chirps=1 every chirp has its exact range (the correction vanishes): the exact sum of tones."""
    ns, nm, nk = sensor.n_samples, sensor.n_chirps, sensor.n_virtual
    lam, beat = _wave(sensor)
    r_all = sc.ranges(tm, sensor_z)  # (N, M) path ranges of every chirp
    ant = _antenna(sensor, az)
    out = np.empty((ns, nm, nk), dtype=np.complex64)
    slow = (amp[:, None] * np.exp(1j * (sc.phase[:, None] + 4 * np.pi / lam * r_all))).astype(np.complex64)  # (N, M)
    n = np.arange(ns)
    for b0 in range(0, nm, block_chirps):
        b1 = min(b0 + block_chirps, nm)
        r_mid = r_all[:, (b0 + b1) // 2]
        fast = np.exp(2j * np.pi * beat * r_mid[:, None] * n[None, :]).astype(np.complex64)  # (N, ns)
        b = slow[:, b0:b1, None] * ant[:, None, :]  # (N, Bc, K)
        # first-order correction of the beat frequency for the range change inside the block
        # (exp(j x) ~ 1 + j x): keeps range migration smooth across blocks
        dr = (r_all[:, b0:b1] - r_mid[:, None]).astype(np.float32)
        fast_n = fast * (2j * np.pi * beat * n[None, :]).astype(np.complex64)
        out[:, b0:b1, :] = (fast.T @ b.reshape(len(amp), -1)
                            + fast_n.T @ (b * dr[:, :, None]).reshape(len(amp), -1)).reshape(ns, b1 - b0, nk)
    return out


def _es_kernel(d: np.ndarray, width: int, beta: float) -> np.ndarray:
    """Exponential of semicircle, psi(d) = exp(beta (sqrt(1 - (2d/w)^2) - 1)) on |d| <= w/2, 0 outside."""
    z = 2.0 * d / width
    return np.where(np.abs(z) <= 1.0, np.exp(beta * (np.sqrt(np.maximum(1.0 - z * z, 0.0)) - 1.0)), 0.0)


@functools.lru_cache(maxsize=16)
def _nufft_plan(ns: int) -> tuple[int, float, np.ndarray]:
    """Grid size L, kernel shape beta and the deconvolution 1 / Psi(n'/L), n' = n - ns // 2 (float32), for
    ns fast-time samples; Psi(xi) = integral of psi(d) cos(2 pi d xi) dd (psi is even), by Gauss-Legendre
    quadrature on each unit piece of the support."""
    w = NUFFT_KERNEL_WIDTH
    grid = scipy.fft.next_fast_len(math.ceil(NUFFT_OVERSAMPLING * ns))
    beta = 0.97 * math.pi * w * (1.0 - 0.5 * ns / grid)  # FINUFFT's shape for this oversampling
    xq, wq = np.polynomial.legendre.leggauss(48)
    d = (np.arange(w)[:, None] - 0.5 * w + 0.5 * (xq[None, :] + 1.0)).reshape(-1)
    weights = np.tile(0.5 * wq, w) * _es_kernel(d, w, beta)
    n_prime = np.arange(ns) - ns // 2
    big_psi = weights @ np.cos(2 * np.pi * np.outer(d, n_prime) / grid)
    return grid, beta, (1.0 / big_psi).astype(np.float32)


class _CubeJob:
    """One cube, block of chirps by block of chirps: `block(b, workspace)` writes block b, and several threads
    may write different blocks at once (`parallel.share`).

    Signal, a type-1 non-uniform FFT over fast time: s[n, m, k] = sum_i c_i[m] a_i[k] exp(j 2 pi nu_i[m] n),
    nu = beat * R_i(t_m) cycles per sample, c the amplitude and slow-time phase, a the antenna phases. With
    n = n' + ns/2, c_i[m] exp(j 2 pi nu ns/2) is spread with the kernel psi onto an L-point periodic grid at
    x = L frac(nu): g[u, m, :] = sum_i psi(u - x) c a; then sum_u g[u] exp(j 2 pi u n'/L) / Psi(n'/L) is the
    sum of tones to the kernel's accuracy (Poisson summation; the aliased terms are what the width and the
    oversampling control). Per block the spreading is one compiled pass (`kernels.spread_tones`) and the sum
    one FFT, in the cache.
    """

    def __init__(self, sensor: RadarSensor, cube: np.ndarray, view, rng: np.random.Generator | None,
                 weights: np.ndarray | None = None) -> None:
        # weights: None (the IF cube), or (samples, chirps) float32 input weights of a range FFT done per
        # block (range window times Doppler window, for `synthesize_range_doppler`)
        self.sensor, self.cube, self.weights = sensor, cube, weights
        ns, nm, nk = sensor.n_samples, sensor.n_chirps, sensor.n_virtual
        self.grid, self.beta, self.deconv = _nufft_plan(ns)
        self.n_ext = self.grid + 2 * NUFFT_KERNEL_WIDTH  # w extra grid points on each side, folded back
        bc = max(1, min(nm, _BLOCK_BYTES // (self.n_ext * nk * 8)))
        n_blocks = -(-nm // bc)
        # an even number of blocks (balanced on two threads); never the thread count, which would make the
        # noise (one generator per block) depend on the machine
        n_blocks = min(nm, n_blocks + n_blocks % 2)
        self.bc = -(-nm // n_blocks)
        self.n_blocks = -(-nm // self.bc)
        self.signal = view is not None
        if self.signal:
            self.sc, amp, az, self.tm, self.sensor_z = view
            self.amp = amp.astype(np.float32)
            pairs = _antenna(sensor, az).view(np.float32).reshape(len(az), -1)  # (re, im) per antenna
            turned = np.empty_like(pairs)  # j times the phases: (-im, re)
            turned[:, 0::2], turned[:, 1::2] = -pairs[:, 1::2], pairs[:, 0::2]
            self.ant_pairs, self.ant_turned = np.ascontiguousarray(pairs), turned
            self.lam, self.beat = _wave(sensor)
            self.motion = tuple(np.ascontiguousarray(a) for a in self.sc.motion_arrays())  # the kernel's types
            self.phase0 = np.ascontiguousarray(self.sc.phase, np.float64)
            self.kernel_poly = _kernel_polynomials(NUFFT_KERNEL_WIDTH, self.beta)
        self.rngs = None
        if rng is not None:  # one generator per block, so that threads need not draw in order
            seed = np.random.SeedSequence([int(v) for v in rng.integers(0, 2**63, size=2)])
            self.rngs = [np.random.Generator(np.random.PCG64(s)) for s in seed.spawn(self.n_blocks)]

    def block(self, b: int, ws: Workspace) -> None:
        """Write block `b` of chirps into the cube."""
        ns, nm, nk = self.sensor.n_samples, self.sensor.n_chirps, self.sensor.n_virtual
        b0, b1 = b * self.bc, min((b + 1) * self.bc, nm)
        buf = ws.flat("cube-block", ns * (b1 - b0) * nk, np.complex64).reshape(ns, b1 - b0, nk)
        if self.rngs is not None:
            circular_gaussian_noise(self.rngs[b], buf)
        else:
            buf.fill(0)
        weights = self.weights[:, b0:b1] if self.weights is not None else np.ones((ns, 0), np.float32)
        if self.signal:
            f = self._fast_time_sums(b0, b1, ws)
            with compiled_calls():
                kernels.add_block_signal(buf.view(np.float32), f.view(np.float32), self.deconv, self.grid, weights)
        elif self.weights is not None:
            buf *= weights[:, :, None]
        if self.weights is None:
            self.cube[:, b0:b1] = buf
        else:
            self.cube[:, b0:b1] = scipy.fft.fft(buf, axis=0, overwrite_x=True, workers=1)

    def _fast_time_sums(self, b0: int, b1: int, ws: Workspace) -> np.ndarray:
        """sum_u g[u] exp(j 2 pi u n'/L) for the chirps b0 .. b1 - 1: (L, B, K), before the deconvolution."""
        nk, w, grid, bc = self.sensor.n_virtual, NUFFT_KERNEL_WIDTH, self.grid, b1 - b0
        ext = ws.flat("nufft-grid", self.n_ext * bc * nk, np.complex64)
        ext.fill(0)
        with compiled_calls():
            kernels.spread_tones(*self.motion, self.amp, self.phase0, self.ant_pairs, self.ant_turned,
                    np.ascontiguousarray(self.tm[b0:b1]), float(self.sensor_z), float(self.beat),
                    4 * np.pi / self.lam, self.sensor.n_samples // 2, grid, self.kernel_poly,
                    ext.view(np.float32).reshape(-1, 2 * nk), bc)
        ext = ext.reshape(self.n_ext, bc, nk)
        g = ext[w:w + grid]
        g[:w] += ext[grid + w:]  # grid points L .. L + w - 1 are 0 .. w - 1
        g[grid - w:] += ext[:w]  # grid points -w .. -1 are L - w .. L - 1
        return scipy.fft.ifft(g, axis=0, norm="forward", overwrite_x=True, workers=1)


#: degree of the polynomials of the spreading kernel: within 1e-5 of psi (its peak is 1; the NUFFT's error is 5e-4)
KERNEL_DEGREE = 9


@functools.lru_cache(maxsize=32)
def _kernel_polynomials(w: int, beta: float, degree: int = KERNEL_DEGREE) -> np.ndarray:
    """(degree + 1, w) float32: per tap t, psi(s - w/2 + t) as a polynomial in u = s - 1/2, highest power first,
    s in [0, 1) (the tone's distance to the first grid point of its support, `kernels.spread_tones`): Chebyshev
    least squares on 4001 points of each piece, in the power basis of u (coefficients below 1: float32 Horner
    loses nothing). A polynomial needs no exp or sqrt, so the spreading vectorises (FINUFFT spreads with the
    same device)."""
    u = np.linspace(-0.5, 0.5, 4001)
    coef = np.empty((degree + 1, w))
    for tap in range(w):
        fit = np.polynomial.Chebyshev.fit(u, _es_kernel(u + 0.5 - 0.5 * w + tap, w, beta), degree, domain=[-0.5, 0.5])
        coef[:, tap] = fit.convert(kind=np.polynomial.Polynomial, domain=[-0.5, 0.5], window=[-0.5, 0.5]).coef[::-1]
    return coef.astype(np.float32)
