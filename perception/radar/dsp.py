"""FMCW chirp-sequence radar signal chain: one function per processing stage over plain arrays.

OpenRadar style: every stage takes and returns numpy arrays; the sensor preset
(`perception.sensors.RadarSensor`) is only needed to turn bins into SI units.

Conventions (DESIGN.md): SI units (m, s, m/s, rad); Doppler / radial velocity
positive when the target *recedes*; azimuth positive to the *left*; the virtual
array is a lambda/2 uniform linear array whose element phase increment is
``+pi * sin(theta)`` (positive azimuth, positive increment).

IF cube, shape ``(n_samples, n_chirps, n_virtual)``, complex64. For a point
scatterer at range R, radial velocity v and azimuth theta (see
`synthesize_point_targets`)::

    s[n, m, k] = a * exp(j 2 pi f_b n / fs) * exp(j 4 pi (R + v m T_rep) / lambda) * exp(j pi k sin(theta))
    f_b = 2 S R / c

so the range FFT puts R at bin ``R / range_resolution`` (bins ``0 .. n_samples - 1``
cover ``[0, max_range)``), the (fft-shifted) Doppler FFT puts v at bin
``n_chirps // 2 + v / doppler_resolution`` (velocities beyond
``+-max_unambiguous_velocity`` wrap, as physics demands), and the (fft-shifted,
zero-padded) azimuth FFT puts ``u = sin(theta)`` on a uniform grid over ``[-1, 1)``.

Scaling: windows have coherent gain 1 (``sum(w) / n == 1``) and the range /
Doppler / azimuth FFTs divide by the transformed length n (the un-padded length when
zero-padding), so a unit-amplitude tone on a bin centre keeps magnitude 1 through
every stage.
Magnitudes are therefore amplitudes of the scatterers (``|a|``), independent of
the cube size; white noise of per-sample variance ``sigma**2`` comes out with
variance ``sigma**2 * sum(w**2) / n**2`` per transformed axis.

A typical frame::

    rd = doppler_fft(range_fft(cube))                 # (n_range, n_doppler, n_virtual)
    power = noncoherent_power(rd)                     # mean |X|^2 over antennas
    mask, noise, _ = cfar.ca_cfar_2d(power, n_integrated=rd.shape[-1])
    dets = detections_from_peaks(noncoherent_integration(rd), mask, noise, rd, sensor)
"""

from __future__ import annotations

import functools
from typing import Literal

import numpy as np
import scipy.fft
import scipy.ndimage
import scipy.signal
from numpy.typing import ArrayLike, NDArray

from perception.sensors import SPEED_OF_LIGHT, RadarSensor

__all__ = [
    "WINDOWS",
    "azimuth_axis",
    "azimuth_fft",
    "burg_ar",
    "burg_spectrum",
    "detections_from_peaks",
    "doppler_axis",
    "doppler_fft",
    "estimate_azimuth",
    "noncoherent_integration",
    "noncoherent_power",
    "parabolic_peak",
    "range_axis",
    "range_fft",
    "synthesize_point_targets",
    "window",
]

#: Window names accepted by `window` (and every FFT stage), mapped to scipy.signal names.
WINDOWS: dict[str, str] = {"hann": "hann", "hamming": "hamming", "blackman": "blackman", "rect": "boxcar"}

WindowSpec = str | NDArray[np.floating] | None


# --------------------------------------------------------------------------- synthesis
def synthesize_point_targets(
    sensor: RadarSensor,
    ranges: ArrayLike,
    velocities: ArrayLike,
    azimuths: ArrayLike,
    amplitudes: ArrayLike,
    noise_std: float = 0.0,
    rng: np.random.Generator | None = None,
) -> NDArray[np.complex64]:
    """IF cube of point scatterers in the project's cube convention (reference generator).

    Args:
        sensor: the radar set-up (uses n_samples, n_chirps, n_virtual, sample_rate_hz,
            slope_hz_per_s, chirp_repetition_s, wavelength_m).
        ranges: (T,) m.
        velocities: (T,) radial velocity, m/s, positive receding.
        azimuths: (T,) rad, positive to the left.
        amplitudes: (T,) complex or real amplitudes ``a`` (linear, per IF sample).
        noise_std: per-sample standard deviation of circular complex Gaussian noise
            (variance split equally between I and Q); 0 for a noise-free cube.
        rng: explicit generator; required when ``noise_std > 0``.

    Returns:
        (n_samples, n_chirps, n_virtual) complex64 cube,
        ``s[n, m, k] = sum_t a_t exp(j2pi f_b,t n/fs) exp(j4pi (R_t + v_t m T_rep)/lambda) exp(j pi k sin theta_t)``.
        Built as one (n_samples, T) x (T, n_chirps * n_virtual) matrix product.
    """
    r = np.atleast_1d(np.asarray(ranges, dtype=np.float64))
    v = np.atleast_1d(np.asarray(velocities, dtype=np.float64))
    th = np.atleast_1d(np.asarray(azimuths, dtype=np.float64))
    a = np.atleast_1d(np.asarray(amplitudes, dtype=np.complex128))
    if not (r.shape == v.shape == th.shape == a.shape) or r.ndim != 1:
        raise ValueError(
            "ranges, velocities, azimuths and amplitudes must be 1-D and of equal length, got shapes "
            f"{r.shape}, {v.shape}, {th.shape}, {a.shape}"
        )
    if noise_std < 0:
        raise ValueError(f"noise_std must be >= 0, got {noise_std}")
    if noise_std > 0 and rng is None:
        raise ValueError("noise_std > 0 needs an explicit numpy.random.Generator as rng")

    n = np.arange(sensor.n_samples, dtype=np.float64)
    m = np.arange(sensor.n_chirps, dtype=np.float64)
    k = np.arange(sensor.n_virtual, dtype=np.float64)
    lam = sensor.wavelength_m
    f_b = 2.0 * sensor.slope_hz_per_s * r / SPEED_OF_LIGHT  # (T,) Hz
    fast = np.exp(2j * np.pi * np.outer(n / sensor.sample_rate_hz, f_b))  # (N, T)
    slow = np.exp(4j * np.pi * (r[None, :] + np.outer(m * sensor.chirp_repetition_s, v)) / lam)  # (M, T)
    ant = np.exp(1j * np.pi * np.outer(np.sin(th), k))  # (T, K)
    # One (N, T) x (T, M*K) matrix product; the (T, M, K) slow-time x antenna factor is
    # smaller than an (N, M, T) one whenever K < N (16 antennas vs 256 samples for RDL).
    slow_ant = (slow.T[:, :, None] * ant[:, None, :]).reshape(r.size, sensor.n_chirps * sensor.n_virtual)  # (T, M*K)
    cube = ((fast * a[None, :]) @ slow_ant).reshape(sensor.n_samples, sensor.n_chirps, sensor.n_virtual)
    cube = cube.astype(np.complex64)
    if noise_std > 0:
        assert rng is not None
        scale = np.float32(noise_std / np.sqrt(2.0))
        noise = rng.standard_normal((*cube.shape, 2), dtype=np.float32)
        cube += scale * noise.view(np.complex64)[..., 0]
    return cube


# --------------------------------------------------------------------------- windows and FFTs
def window(name: str, n: int) -> NDArray[np.float64]:
    """Symmetric window of length n, normalised to coherent gain 1: ``sum(w) / n == 1``.

    Args:
        name: one of ``"hann"``, ``"hamming"``, ``"blackman"``, ``"rect"``.
        n: length (>= 1).

    Returns:
        (n,) float64. With coherent gain 1 and the 1/n FFT scaling a tone on a bin
        centre keeps its amplitude; the noise bandwidth (ENBW, bins) is ``mean(w**2)``
        (1 for rect, 1.5 for Hann, 1.36 for Hamming, 1.73 for Blackman, slightly more
        for short symmetric windows). Raises ValueError where the symmetric window is
        identically zero (Hann / Blackman of length 2).
    """
    if name not in WINDOWS:
        raise ValueError(f"unknown window {name!r}; allowed: {sorted(WINDOWS)}")
    if int(n) < 1:
        raise ValueError(f"window length must be >= 1, got {n}")
    n = int(n)
    if n == 1:
        return np.ones(1)
    w = np.asarray(scipy.signal.get_window(WINDOWS[name], n, fftbins=False), dtype=np.float64)
    if not w.sum() > 1e-9 * n:
        raise ValueError(f"the symmetric {name!r} window of length {n} is identically zero; use 'rect' or more samples")
    return w * (n / w.sum())


def _window_vector(spec: WindowSpec, n: int) -> NDArray[np.float64]:
    if spec is None:
        return np.ones(n)
    if isinstance(spec, str):
        return window(spec, n)
    w = np.asarray(spec, dtype=np.float64)
    if w.shape != (n,):
        raise ValueError(f"window array must have shape ({n},), got {w.shape}")
    return w


def _shaped(w: NDArray[np.floating], ndim: int, axis: int) -> NDArray[np.floating]:
    shape = [1] * ndim
    shape[axis] = w.size
    return w.reshape(shape)


def fft_weights(spec: WindowSpec, n: int, n_fft: int, shift: bool) -> tuple[NDArray[np.float64], bool]:
    """The (n,) weights every windowed FFT here multiplies its input by: the window over n (coherent gain 1
    and 1/n scaling, so a tone keeps its amplitude), times (-1)^i when an even-length fftshift is asked
    for (the shift is then done: second value False; otherwise the caller still shifts). A named window's
    weights are computed once per (name, n, n_fft, shift) and shared, read-only (scipy's window functions
    cost ~50 us a call, three calls a signal frame)."""
    if isinstance(spec, str):
        return _named_fft_weights(spec, int(n), int(n_fft), bool(shift))
    return _fft_weights(_window_vector(spec, n), n, n_fft, shift)


@functools.lru_cache(maxsize=64)
def _named_fft_weights(name: str, n: int, n_fft: int, shift: bool) -> tuple[NDArray[np.float64], bool]:
    w, shift = _fft_weights(window(name, n), n, n_fft, shift)
    w.flags.writeable = False
    return w, shift


def _fft_weights(w: NDArray[np.float64], n: int, n_fft: int, shift: bool) -> tuple[NDArray[np.float64], bool]:
    w = w / n
    if shift and n_fft % 2 == 0:
        # An even-length fftshift is a modulation by (-1)^i of the input: fold it into the window.
        return w * np.where(np.arange(n) % 2 == 0, 1.0, -1.0), False
    return w, shift


def _windowed_fft(
    x: NDArray[np.complexfloating],
    spec: WindowSpec,
    axis: int,
    n_fft: int | None,
    shift: bool,
    workers: int = -1,
) -> NDArray[np.complexfloating]:
    x = np.asarray(x)
    if x.ndim == 0:
        raise ValueError("x must have at least one axis (the one transformed), got a scalar")
    if not np.iscomplexobj(x):
        x = x.astype(np.complex64 if x.dtype == np.float32 else np.complex128)
    axis = axis % x.ndim
    n = x.shape[axis]
    n_fft = n if n_fft is None else int(n_fft)
    if n_fft < n:
        raise ValueError(f"n_fft must be >= the axis length {n}, got {n_fft}")
    w, shift = fft_weights(spec, n, n_fft, shift)
    real_dtype = np.float32 if x.dtype == np.complex64 else np.float64
    xw = x * _shaped(w.astype(real_dtype), x.ndim, axis)
    out = scipy.fft.fft(xw, n=n_fft, axis=axis, overwrite_x=True, workers=workers)
    if shift:
        out = np.fft.fftshift(out, axes=axis)
    return out


def range_fft(
    cube: NDArray[np.complexfloating], window: WindowSpec = "hann", axis: int = 0, n_fft: int | None = None,
    workers: int = -1,
) -> NDArray[np.complexfloating]:
    """Range FFT over the fast-time (sample) axis.

    Args:
        cube: IF cube, (n_samples, n_chirps, n_virtual) complex (any shape; ``axis`` is fast time).
        window: window name (see `window`), an explicit (n_samples,) array, or None (rect).
        axis: fast-time axis.
        n_fft: FFT length (zero padding); default n_samples.
        workers: FFT threads (scipy.fft; -1 all cores).

    Returns:
        Same shape with ``axis`` of length n_fft, same complex precision; bin i is range
        ``i * max_range / n_fft`` (see `range_axis`). Not shifted: bins cover [0, max_range).
    """
    return _windowed_fft(cube, window, axis, n_fft, shift=False, workers=workers)


def doppler_fft(
    x: NDArray[np.complexfloating], window: WindowSpec = "hann", axis: int = 1, n_fft: int | None = None
) -> NDArray[np.complexfloating]:
    """Doppler FFT over the slow-time (chirp) axis, fft-shifted so the centre bin is 0 m/s.

    Args:
        x: (n_range, n_chirps, n_virtual) complex, typically `range_fft` output.
        window: window name, (n_chirps,) array or None.
        axis: slow-time axis.
        n_fft: FFT length (zero padding); default n_chirps.

    Returns:
        Same shape with ``axis`` of length n_fft; bin i is radial velocity
        ``(i - n_fft // 2) * 2 v_max / n_fft`` m/s, positive receding (see `doppler_axis`).
    """
    return _windowed_fft(x, window, axis, n_fft, shift=True)


def azimuth_fft(
    x: NDArray[np.complexfloating], n_fft: int = 64, window: WindowSpec = "hann", axis: int = -1
) -> NDArray[np.complexfloating]:
    """Zero-padded, fft-shifted FFT over the (virtual) antenna axis.

    Args:
        x: (..., n_antennas) complex snapshots.
        n_fft: FFT length >= n_antennas.
        window: window name, (n_antennas,) array or None.
        axis: antenna axis.

    Returns:
        (..., n_fft) complex; bin i is ``u = sin(theta) = 2 (i - n_fft // 2) / n_fft``
        (see `azimuth_axis`).
    """
    # a frame's few hundred snapshots: scipy's worker threads would cost more than the transform (2x)
    small = np.ndim(x) == 0 or np.size(x) // max(np.shape(x)[axis], 1) * int(n_fft) < 1 << 16
    return _windowed_fft(x, window, axis, n_fft, shift=True, workers=1 if small else -1)


# --------------------------------------------------------------------------- axes
def range_axis(sensor: RadarSensor, n_fft: int | None = None) -> NDArray[np.float64]:
    """Range of each range bin, m: ``i * max_range / n_fft`` for i in 0..n_fft-1 (n_fft default n_samples)."""
    n = sensor.n_samples if n_fft is None else int(n_fft)
    return np.arange(n) * (sensor.max_range_m / n)


def doppler_axis(sensor: RadarSensor, n_fft: int | None = None) -> NDArray[np.float64]:
    """Radial velocity of each (shifted) Doppler bin, m/s, positive receding: ``(i - n//2) * 2 v_max / n``."""
    n = sensor.n_chirps if n_fft is None else int(n_fft)
    return (np.arange(n) - n // 2) * (2.0 * sensor.max_unambiguous_velocity_mps / n)


def azimuth_axis(n_fft: int) -> NDArray[np.float64]:
    """Azimuth of each shifted azimuth-FFT bin, rad: ``arcsin(u)``, u uniform on [-1, 1) in steps 2/n_fft."""
    u = (np.arange(int(n_fft)) - int(n_fft) // 2) * (2.0 / int(n_fft))
    return np.arcsin(u)


def _u_axis(n_fft: int) -> NDArray[np.float64]:
    return (np.arange(n_fft) - n_fft // 2) * (2.0 / n_fft)


# --------------------------------------------------------------------------- integration
def noncoherent_integration(rd_cube: NDArray[np.complexfloating], axis: int = -1) -> NDArray[np.floating]:
    """Non-coherent integration (REFERENCE): mean of |X| over the antenna axis.

    Args:
        rd_cube: (n_range, n_doppler, n_antennas) complex.

    Returns:
        (n_range, n_doppler) real magnitude map (amplitude units). Not a square-law map:
        run the CFAR on `noncoherent_power` (or on the square of a single channel).
    """
    return np.abs(rd_cube).mean(axis=axis)


def noncoherent_power(rd_cube: NDArray[np.complexfloating], axis: int = -1) -> NDArray[np.floating]:
    """Square-law non-coherent integration: mean of |X|^2 over the antenna axis.

    For white noise this is a Gamma(L) variable scaled by 1/L per cell (L = number of
    antennas), the distribution `perception.radar.cfar` designs its thresholds for
    (``n_integrated=L``).

    Returns:
        (n_range, n_doppler) real power map (amplitude^2 units).
    """
    x = np.asarray(rd_cube)
    if axis % max(x.ndim, 1) == x.ndim - 1 and x.dtype in (np.complex64, np.complex128) and x.flags.c_contiguous:
        # sum of squares of the interleaved (re, im) floats in one pass, without |x|^2 temporaries
        v = x.view(np.float32 if x.dtype == np.complex64 else np.float64)
        return np.einsum("...k,...k->...", v, v) / x.shape[-1]
    return (x.real**2 + x.imag**2).mean(axis=axis)


# --------------------------------------------------------------------------- Burg
def burg_ar(snapshots: NDArray[np.complexfloating], order: int) -> tuple[NDArray[np.complex128], NDArray[np.float64]]:
    """Burg's (maximum-entropy) AR estimate for many snapshots at once.

    Reflection coefficients from the forward / backward prediction errors,
    ``k_m = -2 sum f_{m-1}(n) b*_{m-1}(n-1) / sum(|f_{m-1}(n)|^2 + |b_{m-1}(n-1)|^2)``,
    Levinson update ``a_m[i] = a_{m-1}[i] + k_m conj(a_{m-1}[m - i])``. Vectorised over
    cells; the loop runs over the model order only.

    Args:
        snapshots: (n_cells, n_antennas) complex.
        order: AR order p, 1 <= p < n_antennas.

    Returns:
        a: (n_cells, p + 1) complex AR polynomial ``A(z) = sum_i a[i] z^-i`` with a[:, 0] = 1;
        sigma2: (n_cells,) prediction-error power.
    """
    x = np.atleast_2d(np.asarray(snapshots, dtype=np.complex128))
    n_cells, n_ant = x.shape
    order = int(order)
    if not 1 <= order < n_ant:
        raise ValueError(f"order must be in [1, n_antennas - 1] = [1, {n_ant - 1}], got {order}")
    f = x.copy()
    b = x.copy()
    a = np.zeros((n_cells, order + 1), dtype=np.complex128)
    a[:, 0] = 1.0
    sigma2 = np.mean(np.abs(x) ** 2, axis=1)
    tiny = np.finfo(np.float64).tiny
    for m in range(1, order + 1):
        fp = f[:, 1:]
        bp = b[:, :-1]
        num = -2.0 * np.sum(fp * bp.conj(), axis=1)
        den = np.sum(fp.real**2 + fp.imag**2 + bp.real**2 + bp.imag**2, axis=1)
        k = num / np.maximum(den, tiny)
        f = fp + k[:, None] * bp
        b = bp + k.conj()[:, None] * fp
        a[:, : m + 1] = a[:, : m + 1] + k[:, None] * a[:, m::-1].conj()
        sigma2 = sigma2 * (1.0 - np.abs(k) ** 2)
    return a, sigma2


def burg_spectrum(snapshots: NDArray[np.complexfloating], order: int, n_fft: int = 256) -> NDArray[np.float64]:
    """Burg AR power spectral density over the antenna axis on the `azimuth_axis(n_fft)` grid.

    ``P(u) = sigma2 / |A(e^{j pi u})|^2`` with A from `burg_ar`; u = sin(theta) uniform on
    [-1, 1) in the same shifted order as `azimuth_fft`.

    Args:
        snapshots: (n_cells, n_antennas) complex (a single (n_antennas,) snapshot is accepted).
        order: AR order, 1 <= order < n_antennas.
        n_fft: number of grid points (>= order + 1).

    Returns:
        (n_cells, n_fft) float64 PSD (amplitude^2 per unit normalised frequency).
    """
    if int(n_fft) < int(order) + 1:
        raise ValueError(f"n_fft must be >= order + 1 = {int(order) + 1}, got {n_fft}")
    a, sigma2 = _burg_fit(snapshots, order)
    return _ar_psd_grid(a, sigma2, int(n_fft))


def _burg_fit(snapshots: NDArray[np.complexfloating], order: int) -> tuple[NDArray[np.complex128], NDArray[np.float64]]:
    x = np.atleast_2d(np.asarray(snapshots))
    a, sigma2 = burg_ar(x, order)
    # A noise-free sum of <= order tones drives sigma2 to 0 (|k| = 1): keep the 1/|A|^2 shape.
    p0 = np.mean(np.abs(x) ** 2, axis=-1)
    return a, np.maximum(sigma2, 1e-12 * p0 + np.finfo(np.float64).tiny)


def _ar_psd_grid(a: NDArray[np.complex128], sigma2: NDArray[np.float64], n_fft: int) -> NDArray[np.float64]:
    big_a = np.fft.fftshift(scipy.fft.fft(a, n=n_fft, axis=-1), axes=-1)  # A(e^{j pi u}) on the u grid
    return sigma2[:, None] / np.maximum(big_a.real**2 + big_a.imag**2, np.finfo(np.float64).tiny)


# --------------------------------------------------------------------------- peaks
def parabolic_peak(
    y_minus: NDArray[np.floating], y0: NDArray[np.floating], y_plus: NDArray[np.floating]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Vertex of the parabola through (-1, y_minus), (0, y0), (1, y_plus), elementwise.

    Returns:
        (offset in bins, clipped to [-0.5, 0.5]; 0 where the points are not concave,
        vertex height).
    """
    ym, y0_, yp = (np.asarray(v, dtype=np.float64) for v in (y_minus, y0, y_plus))
    den = ym - 2.0 * y0_ + yp
    ok = den < 0
    delta = np.where(ok, 0.5 * (ym - yp) / np.where(ok, den, -1.0), 0.0)
    delta = np.clip(delta, -0.5, 0.5)
    height = y0_ - 0.25 * (ym - yp) * delta
    return delta, height


def _db(x: NDArray[np.floating]) -> NDArray[np.float64]:
    return 10.0 * np.log10(np.maximum(np.asarray(x, dtype=np.float64), 1e-300))


def _ar_psd_at(a: NDArray[np.complex128], sigma2: NDArray[np.float64], u: NDArray[np.float64]) -> NDArray[np.float64]:
    """Exact AR PSD ``sigma2 / |A(e^{j pi u})|^2`` at arbitrary u: a (C, p+1), sigma2 (C,), u (C, J) -> (C, J)."""
    i = np.arange(a.shape[1])
    big_a = np.einsum("ci,cji->cj", a, np.exp(-1j * np.pi * u[:, :, None] * i[None, None, :]))
    return sigma2[:, None] / np.maximum(big_a.real**2 + big_a.imag**2, np.finfo(np.float64).tiny)


def _burg_peak_u(x: NDArray[np.complexfloating], order: int, n_fft: int) -> NDArray[np.float64]:
    """u of the highest Burg-spectrum peak: grid maximum and AR pole angles as candidates, exact refinement."""
    if n_fft < order + 1:
        raise ValueError(f"n_fft must be >= order + 1 = {order + 1}, got {n_fft}")
    a, sigma2 = _burg_fit(x, order)
    spec = _ar_psd_grid(a, sigma2, n_fft)
    n_cells = a.shape[0]
    # Pole angles: eigenvalues of the companion matrices of A(z) (batched LAPACK, no Python loop).
    comp = np.zeros((n_cells, order, order), dtype=np.complex128)
    comp[:, 0, :] = -a[:, 1:]
    comp[:, np.arange(1, order), np.arange(order - 1)] = 1.0
    poles = np.linalg.eigvals(comp)
    u_grid = _u_axis(n_fft)[np.argmax(spec, axis=-1)]
    cand = np.concatenate([u_grid[:, None], np.angle(poles) / np.pi], axis=1)  # (C, order + 1)
    u = cand[np.arange(n_cells), np.argmax(_ar_psd_at(a, sigma2, cand), axis=1)]
    # Near the peak |A|^2 = sigma2 / P is close to a parabola in u: two vertex steps on exact values.
    h = 0.05 * 2.0 / n_fft
    for _ in range(2):
        y = -1.0 / _ar_psd_at(a, sigma2, u[:, None] + h * np.arange(-1, 2)[None, :])
        delta, _ = parabolic_peak(y[:, 0], y[:, 1], y[:, 2])
        u = u + delta * h
        h *= 0.5
    return u


def estimate_azimuth(
    snapshots: NDArray[np.complexfloating],
    method: Literal["fft", "burg"] = "fft",
    n_fft: int = 256,
    order: int = 8,
    window: WindowSpec = "hann",
) -> NDArray[np.float64]:
    """Azimuth of the strongest spectral peak of each snapshot, with parabolic refinement.

    ``"fft"``: |azimuth_fft|^2 on the uniform u = sin(theta) grid; the grid maximum is
    refined by a parabola through it and its two (circular) neighbours in dB (a windowed
    main lobe is nearly parabolic in dB; bias < 0.001 deg noise-free with n_fft = 256).

    ``"burg"``: the Burg peak is far narrower than a grid step, so the grid maximum alone
    can land on the wrong lobe. Candidates are the grid maximum and the angles of the AR
    poles; the exact PSD (polynomial evaluation) picks the highest, and a parabola in 1/P
    (near a pole |A|^2 is nearly quadratic in frequency) through exact PSD values at
    +-0.05 grid steps refines it (twice). theta = arcsin(u) in both cases.

    Args:
        snapshots: (n_cells, n_antennas) complex (or a single (n_antennas,) snapshot).
        method: ``"fft"`` (windowed, zero-padded) or ``"burg"``.
        n_fft: grid size.
        order: AR order (Burg only), 1 <= order < n_antennas.
        window: antenna window (FFT only).

    Returns:
        (n_cells,) azimuth, rad, positive to the left.
    """
    x = np.atleast_2d(np.asarray(snapshots))
    if x.shape[0] == 0:
        return np.zeros(0)
    n_fft = int(n_fft)
    if method == "fft":
        spec = np.abs(azimuth_fft(x, n_fft=n_fft, window=window)) ** 2
        i = np.argmax(spec, axis=-1)
        rows = np.arange(x.shape[0])
        trio = _db(spec[rows[:, None], (i[:, None] + np.arange(-1, 2)[None, :]) % n_fft])  # (n_cells, 3)
        delta, _ = parabolic_peak(trio[:, 0], trio[:, 1], trio[:, 2])
        u = _u_axis(n_fft)[i] + delta * (2.0 / n_fft)
    elif method == "burg":
        u = _burg_peak_u(x, int(order), n_fft)
    else:
        raise ValueError(f"unknown azimuth method {method!r}; allowed: ['burg', 'fft']")
    u = (u + 1.0) % 2.0 - 1.0  # the u grid is periodic (phase pi*u)
    return np.arcsin(u)


def _masked_local_maxima(m: NDArray[np.float64], mask: NDArray[np.bool_]) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """(rows, cols) of the cells of ``mask`` that are 3x3 local maxima of m.

    Range axis: edge cells compare to themselves; Doppler axis: circular. Plateaus keep a
    single cell: a candidate is dropped when a neighbour with a smaller linear index (C
    order, after the Doppler wrap) has the same value and is itself a masked maximum.
    """
    n_r, n_d = m.shape
    peak = (m >= scipy.ndimage.maximum_filter(m, size=3, mode=("nearest", "wrap"))) & mask
    r, d = np.divmod(np.flatnonzero(peak), n_d)
    keep = np.ones(r.size, dtype=bool)
    here = r * n_d + d
    for dr in (-1, 0, 1):  # eight neighbours, vectorised over the candidates
        for dd in (-1, 0, 1):
            if dr == dd == 0:
                continue
            rr, dw = r + dr, (d + dd) % n_d
            inside = (rr >= 0) & (rr < n_r)
            rc = np.clip(rr, 0, n_r - 1)
            tie = inside & (rc * n_d + dw < here) & peak[rc, dw] & (m[rc, dw] == m[r, d])
            keep &= ~tie
    return r[keep], d[keep]


def detections_from_peaks(
    integrated_map: NDArray[np.floating],
    mask: NDArray[np.bool_],
    noise_estimate: NDArray[np.floating],
    rd_cube: NDArray[np.complexfloating],
    sensor: RadarSensor,
    *,
    method: Literal["fft", "burg"] = "fft",
    n_fft: int = 256,
    order: int = 8,
    window: WindowSpec = "hann",
    peaks: Literal["local-max", "all"] = "local-max",
) -> dict[str, NDArray[np.float64]]:
    """Point detections from the CFAR-masked local maxima of an integrated range-Doppler map.

    With ``peaks="all"`` every CFAR cell is a detection at its cell centre (no refinement):
    the dense detection lists of high-resolution research radars such as the paper's RDL.

    Peaks are the cells of ``mask`` that are maxima of ``integrated_map`` over their 3x3
    neighbourhood (`scipy.ndimage.maximum_filter`; Doppler circular, range clamped; a
    plateau keeps one cell). Range and Doppler are refined by a parabola **in dB** through
    the peak and its two neighbours along each axis, on the antenna-mean power
    ``mean(|rd_cube|^2)`` of those cells (so the result does not depend on whether
    ``integrated_map`` holds mean |X| or mean |X|^2; for a Hann window the bias is below
    0.016 bin and the vertex height overshoots by <= 0.3 dB). No range refinement at the
    first / last range bin; Doppler neighbours wrap. Azimuth comes from `estimate_azimuth`
    on the antenna snapshot ``rd_cube[r, d, :]`` of each peak.

    Bin widths come from the sensor and the map shape (``max_range / n_range``,
    ``2 v_max / n_doppler``), so zero-padded range / Doppler FFTs are handled.

    Args:
        integrated_map: (n_range, n_doppler) non-negative map, e.g. `noncoherent_integration`
            (REFERENCE) or `noncoherent_power`.
        mask: (n_range, n_doppler) bool CFAR detections.
        noise_estimate: (n_range, n_doppler) CFAR noise level in power units of
            ``mean(|X|^2)`` over antennas, i.e. from a CFAR on `noncoherent_power(rd_cube)`.
        rd_cube: (n_range, n_doppler, n_antennas) complex range-Doppler cube.
        sensor: the radar set-up.
        method: azimuth estimation method, see `estimate_azimuth`.
        n_fft: azimuth grid size, see `estimate_azimuth`.
        order: AR order (Burg only), see `estimate_azimuth`.
        window: antenna window (FFT only), see `estimate_azimuth`.

    Returns:
        dict of (n_det,) float64 arrays, in C order of the peak cells:
        ``range`` (m), ``azimuth`` (rad, left positive), ``doppler`` (m/s, receding positive,
        in [-v_max, v_max)), ``power_db`` (10 log10 of the antenna-mean power at the refined
        peak: the parabola vertex heights added along both axes; dB re amplitude^2 of the IF
        cube, i.e. ``20 log10 |a|`` for a point target), ``snr_db`` (``power_db`` minus
        10 log10 of the noise estimate of the peak cell).
    """
    m = np.asarray(integrated_map)
    if m.ndim != 2:
        raise ValueError(f"integrated_map must be 2-D (n_range, n_doppler), got shape {m.shape}")
    for name, arr in (("mask", mask), ("noise_estimate", noise_estimate)):
        if np.shape(arr) != m.shape:
            raise ValueError(f"{name} must have the shape of integrated_map {m.shape}, got {np.shape(arr)}")
    if np.ndim(rd_cube) != 3 or np.shape(rd_cube)[:2] != m.shape:
        raise ValueError(
            f"rd_cube must be (n_range, n_doppler, n_antennas) with {m.shape} leading, got {np.shape(rd_cube)}"
        )
    if peaks not in ("local-max", "all"):
        raise ValueError(f"peaks must be 'local-max' or 'all', got {peaks!r}")
    n_r, n_d = m.shape
    if peaks == "all":  # (numpy's 2-D nonzero takes 10x the flat one and a divmod)
        r, d = np.divmod(np.flatnonzero(np.asarray(mask, dtype=bool)), n_d)
    else:
        r, d = _masked_local_maxima(m.astype(np.float64, copy=False), np.asarray(mask, dtype=bool))
    if r.size == 0:
        return {k: np.zeros(0) for k in ("range", "azimuth", "doppler", "power_db", "snr_db")}

    cube = np.asarray(rd_cube)

    def power_db_at(ri: NDArray[np.intp], di: NDArray[np.intp]) -> NDArray[np.float64]:
        x = cube[ri, di, :]
        return _db((x.real.astype(np.float64) ** 2 + x.imag.astype(np.float64) ** 2).mean(axis=-1))

    y0 = power_db_at(r, d)
    if peaks == "all":  # every cell at its centre: no neighbours to fit
        dr, dd, hr, hd = np.zeros(r.shape), np.zeros(r.shape), y0, y0
    else:
        edge = (r == 0) | (r == n_r - 1)
        dr, hr = parabolic_peak(power_db_at(np.maximum(r - 1, 0), d), y0,
                                power_db_at(np.minimum(r + 1, n_r - 1), d))
        dr = np.where(edge, 0.0, dr)
        hr = np.where(edge, y0, hr)
        dd, hd = parabolic_peak(power_db_at(r, (d - 1) % n_d), y0, power_db_at(r, (d + 1) % n_d))

    v_max = sensor.max_unambiguous_velocity_mps
    rng_m = (r + dr) * (sensor.max_range_m / n_r)
    dop = (d - n_d // 2 + dd) * (2.0 * v_max / n_d)
    dop = (dop + v_max) % (2.0 * v_max) - v_max

    az = estimate_azimuth(cube[r, d, :], method=method, n_fft=n_fft, order=order, window=window)
    power_db = hr + hd - y0  # separable vertex-height correction along range and Doppler
    snr_db = power_db - _db(np.asarray(noise_estimate)[r, d])
    return {"range": rng_m, "azimuth": az, "doppler": dop, "power_db": power_db, "snr_db": snr_db}
