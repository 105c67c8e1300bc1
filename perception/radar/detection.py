"""Detection-fidelity model: the PointCloud of the signal chain, straight from the scatterers.

Per frame: every scatterer's path range, radial velocity (aliased into the
unambiguous interval, as the sensor measures it) and azimuth; coherent sum of
the scatterers that share a range-Doppler cell (random phases interfere);
cells that are local maxima of the range-Doppler power map (the signal chain's
3x3 peak search), or every cell of the smeared map in the dense mode, become
candidates. A candidate is decided as the signal chain's CA-CFAR on the
non-coherent power map decides it (`_cfar_decision`): its antenna-mean power
is drawn from the non-central chi-square of L antennas' signal plus unit
noise and compared with alpha (the design threshold factor) times the noise
estimate, unit noise plus the mean signal power of the training ring (so a
car's own returns mask its weaker cells); the reported SNR is the ratio of
the two, as the sensor reports it. Range, Doppler and azimuth get
interpolation noise that shrinks with SNR (Cramér-Rao form) and the sensor's
accuracy floor; false alarms are Poisson with Pfa times the number of cells.
Labels come from the cell's strongest scatterer.

The power map, its main-lobe smear and the peak test are evaluated on the
occupied cells and their neighbours only (`_smeared_peaks`), with the same
floating-point operations as the dense-map filters, so a frame costs
O(scatterers) and the results equal the dense computation bit for bit
(tests/perception/test_radar_speed_equivalence.py).
"""

from __future__ import annotations

import functools
import math
import threading

import numpy as np

from perception.jit import compiled_calls
from perception.radar import kernels
from perception.radar.cfar import pfa_threshold_factor
from perception.radar.cube import LinkBudget
from perception.scene import Scatterers
from perception.sensors import RadarSensor
from perception.types import Part

_SIDE_LOBE = 0.25  # power of the Hann main lobe at +-1 bin, relative to the peak
_OFF3 = np.arange(-1, 2)
_OFF5 = np.arange(-2, 3)
# CFAR window of the signal chain's default processing: +-2 guard cells, then 6 training cells, per axis
_GUARD, _OUTER = 2, 8


_scratch = threading.local()


def _zeros(n_r: int, n_d: int) -> tuple[np.ndarray, np.ndarray]:
    """Two all-zero (n_r + 2) * n_d float64 maps (one zero row above and below), reused between calls
    (per thread): the caller writes a sparse set of cells and must zero them again."""
    maps = getattr(_scratch, "maps", None)
    if maps is None:
        maps = _scratch.maps = {}
    if (n_r, n_d) not in maps:
        maps[(n_r, n_d)] = (np.zeros((n_r + 2) * n_d), np.zeros((n_r + 2) * n_d))
    return maps[(n_r, n_d)]


def _scratch_maps(n_r: int, n_d: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The detection model's per-thread scratch for `kernels`: an (n_r * n_d, 4) float64 map (any content), its
    touched flags (uint8, all 0, in whole 8-byte words: the kernels scan them a word at a time) and the ring
    mean's integral-image buffer."""
    dense = getattr(_scratch, "dense", None)
    if dense is None:
        dense = _scratch.dense = {}
    if (n_r, n_d) not in dense:
        n = n_r * n_d
        dense[(n_r, n_d)] = (np.zeros((n, 4)), np.zeros(-(-n // 8) * 8, np.uint8),
                             np.zeros((n_r + 2 * _OUTER + 1) * (n_d + 2 * _OUTER + 1)))
    return dense[(n_r, n_d)]


def _smeared_peaks(occupied: np.ndarray, power: np.ndarray, n_r: int, n_d: int) -> tuple[np.ndarray, np.ndarray]:
    """The main-lobe smear and the 3x3 peak test of a sparse range-Doppler power map.

    `occupied`: unique cell ids (range bin * n_d + Doppler bin) holding `power`; every other cell is 0.
    Returns, at the occupied cells, the smeared power (the map convolved with [0.25, 1, 0.25] along range,
    zero outside, then along Doppler, wrapping) and whether it is a positive local maximum of the smeared map
    over its 3x3 neighbourhood (range neighbours clipped at the edges, Doppler neighbours wrapping): the dense
    `convolve1d(convolve1d(p, k, 0, mode="constant"), k, 1, mode="wrap")` and
    `maximum_filter(size=3, mode=("nearest", "wrap"))`, evaluated only where they can differ from 0, with the
    same floating-point operations (x * 1 + (x[-1] + x[+1]) * 0.25 per axis), so the results are identical.
    The cost is O(occupied cells), independent of the map size.
    """
    n = len(occupied)
    if n == 0:
        return np.zeros(0), np.zeros(0, dtype=bool)
    p_map, q_map = _zeros(n_r, n_d)  # padded by one zero row on each side: range neighbours need no test
    row, col = occupied // n_d + 1, occupied % n_d
    at = row * n_d + col
    # rows of the 3x3 neighbourhoods, clipped to the map: a range neighbour beyond the edge is the edge cell
    # itself (mode "nearest", which cannot change a maximum); Doppler columns -2..2, wrapping
    rows = np.minimum(np.maximum(row[:, None] + _OFF3[None, :], 1), n_r) * n_d  # (n, 3)
    cols = (col[:, None] + _OFF5[None, :]) % n_d  # (n, 5)
    # the cells within +-1 range bin of an occupied cell: the only ones the range smear makes non-zero
    a = (rows + cols[:, 2:3]).reshape(-1)
    try:
        p_map[at] = power
        q_map[a] = p_map[a] * 1.0 + (p_map[a - n_d] + p_map[a + n_d]) * _SIDE_LOBE
        # Doppler smear on the 3x3 neighbourhood of every occupied cell, from the range-smeared map on the
        # 3 x 5 cells around it
        q = q_map[rows[:, :, None] + cols[:, None, :]]  # (n, 3, 5)
    finally:
        p_map[at] = 0.0
        q_map[a] = 0.0
    smeared = q[:, :, 1:4] * 1.0 + (q[:, :, 0:3] + q[:, :, 2:5]) * _SIDE_LOBE
    smeared = smeared.reshape(n, 9)
    here = smeared[:, 4]
    return here, (here == smeared.max(axis=1)) & (here > 0)


def coherent_gain_db(sensor: RadarSensor, window_loss_db: float = 1.76) -> float:
    """SNR gain of the model's power map: coherent over samples and chirps (minus the Hann processing
    loss of both FFTs) for one antenna, plus sqrt(n_virtual) for the antennas, the effective gain the
    interpolation noise is calibrated with. The CFAR decision divides that antenna term out again
    (`_cfar_decision` works on the per-antenna power, as the signal chain's antenna-mean map)."""
    return (10 * math.log10(sensor.n_samples * sensor.n_chirps) - 2 * window_loss_db
            + 5 * math.log10(sensor.n_virtual))


@functools.lru_cache(maxsize=64)
def _amplitude_gain(sensor: RadarSensor, window_loss_db: float) -> float:
    """The model's amplitude gain, 10^(coherent_gain_db / 20)."""
    return 10 ** (coherent_gain_db(sensor, window_loss_db) / 20)


def rcs_estimate(snr_db: np.ndarray, range_m: np.ndarray, azimuth: np.ndarray, sensor: RadarSensor,
                 link: LinkBudget) -> np.ndarray:
    """RCS (dBsm) from the radar equation inverted at the measured range and azimuth and the reported SNR.

    One home for both fidelities. The SNR is the CFAR's (cell power over its noise estimate), so a cell
    whose training ring holds the target's own returns reports a lower SNR and RCS, as the sensor does."""
    snr = 10 ** (np.asarray(snr_db, dtype=np.float64) / 10)
    unit = link.amplitude(sensor, np.ones_like(range_m, dtype=np.float64), np.maximum(range_m, 0.1), azimuth)
    gain = sensor.n_samples * sensor.n_chirps
    return 10 * np.log10(np.maximum(snr, 1e-12) / np.maximum(unit ** 2 * gain, 1e-30))


def _cfar_decision(rng: np.random.Generator, power: np.ndarray, ring_mean: np.ndarray, pfa: float,
                   n_virtual: int) -> tuple[np.ndarray, np.ndarray]:
    """(detected, reported SNR) of cells with the model's signal power `power` and training-ring mean
    `ring_mean` (both in the map's units: per-antenna SNR times sqrt(n_virtual)).

    The signal chain averages |X|^2 over L = n_virtual antennas: signal power S plus unit noise per
    antenna gives 1/(2L) times a non-central chi-square with 2L degrees of freedom and non-centrality
    2 L S (mean 1 + S). CA-CFAR detects it above alpha times its noise estimate, 1 plus the ring's mean
    signal power per antenna (264 cells: its own noise barely fluctuates); the SNR it reports is the
    ratio. A Swerling law is not applied again: the scatterer amplitudes already fluctuate."""
    g = math.sqrt(n_virtual)
    measured = rng.noncentral_chisquare(2 * n_virtual, 2 * n_virtual * power / g) / (2 * n_virtual)
    noise = 1.0 + ring_mean / g
    return measured > _false_alarm_floor(pfa, n_virtual) * noise, measured / noise


@functools.lru_cache(maxsize=16)
def _false_alarm_floor(pfa: float, n_virtual: int) -> float:
    """CA-CFAR threshold factor of the default window: the least SNR a false alarm reports."""
    big, small = 2 * _OUTER + 1, 2 * _GUARD + 1
    return pfa_threshold_factor(big * big - small * small, pfa, n_virtual)


def _false_alarm_snr(rng: np.random.Generator, n: int, pfa: float, n_virtual: int) -> np.ndarray:
    """Reported SNR of noise cells that crossed the threshold: the threshold factor plus the exceedance
    of a mean of n_virtual exponentials (scale 1 / n_virtual)."""
    return _false_alarm_floor(pfa, n_virtual) + rng.exponential(1.0 / n_virtual, n)


def wrap_velocity(v: np.ndarray, v_max: float) -> np.ndarray:
    """Alias radial velocities into [-v_max, v_max)."""
    return (v + v_max) % (2 * v_max) - v_max


def _scatterer_state(sc: Scatterers, times: np.ndarray, sensor_z: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(path range and azimuth at times[0], radial velocity (N, T) at `times`) of every scatterer: the
    Scatterers methods' values bit for bit, in one compiled pass."""
    fields = (sc.x, sc.y, sc.z, sc.vx, sc.vy, sc.ux, sc.uy, sc.rho, sc.phi0, sc.omega, sc.path_factor)
    with compiled_calls():
        r, px, py, vr = kernels.kinematics(*(np.asarray(f, np.float64) for f in fields),
                                           np.asarray(times, np.float64), float(sensor_z))
    return r, np.arctan2(py, px), vr


def detect(sensor: RadarSensor, sc: Scatterers, link: LinkBudget, rng: np.random.Generator, pfa: float,
           t0: float = 0.0, sensor_z: float = 0.0, window_loss_db: float = 1.76,
           peaks: str = "local-max") -> dict[str, np.ndarray]:
    """Detections as arrays: range, azimuth, doppler, rcs (dBsm estimate), snr (dB, the CFAR's: over its noise
    estimate), power_db (cell power over the thermal noise, dB: what ranks a sensor's output list),
    object_id, part, wheel_index.

    peaks="local-max" models the 3x3 peak search of the signal chain; peaks="all" models its
    dense mode, where every cell above the CFAR threshold is a detection at its cell centre."""
    if peaks == "all":
        return _detect_dense(sensor, sc, link, rng, pfa, t0, sensor_z, window_loss_db)
    n_r, n_d = sensor.n_samples, sensor.n_chirps
    dr, dv, vmax = sensor.range_resolution_m, sensor.doppler_resolution_mps, sensor.max_unambiguous_velocity_mps
    tm = t0 + 0.5 * sensor.cpi_s
    if len(sc):
        r, az, vr = _scatterer_state(sc, np.array([tm]), sensor_z)
        v = wrap_velocity(vr[:, 0], vmax)
        amp = link.amplitude(sensor, sc.amplitude, r, az) * _amplitude_gain(sensor, window_loss_db)
        inside = (amp > 0) & (r < sensor.max_range_m) & (np.abs(az) <= sensor.fov_half_rad)
        r, v, az, amp = r[inside], v[inside], az[inside], amp[inside]
        phase = sc.phase[inside]
        labels = (sc.object_id[inside], sc.part[inside], sc.wheel_index[inside], sc.amplitude[inside])
    else:
        r = v = az = amp = phase = np.zeros(0)
        labels = (np.zeros(0, np.int32), np.zeros(0, np.int8), np.zeros(0, np.int8), np.zeros(0))
    ri = np.minimum(np.floor(r / dr).astype(np.int64), n_r - 1)  # r < max range: the clip only catches rounding
    di = np.floor((v + vmax) / dv).astype(np.int64) % n_d
    cell = ri * n_d + di
    # coherent sum per cell, and the strongest member for labels and azimuth
    order = np.lexsort((-amp, cell))
    first = np.ones(len(order), dtype=bool)
    first[1:] = cell[order][1:] != cell[order][:-1]
    strongest = order[first]  # index of the strongest scatterer of each occupied cell, cells ascending
    occupied = cell[strongest]  # the sorted occupied cells
    # (bincount sums every cell's members in scatterer order, as a dense np.add.at would)
    member = np.empty(len(cell), dtype=np.intp)
    member[order] = np.cumsum(first) - 1
    z = amp * np.exp(1j * phase)
    field = np.empty(len(occupied), dtype=np.complex128)
    field.real = np.bincount(member, z.real, len(occupied))
    field.imag = np.bincount(member, z.imag, len(occupied))
    power = np.abs(field) ** 2  # relative to the noise power of one cell
    peak_power, is_peak = _smeared_peaks(occupied, power, n_r, n_d)
    cand = strongest[is_peak]
    snr = peak_power[is_peak]
    # the CFAR ring over the smeared map: the smear keeps the ring's total power times
    # (1 + 2 side lobes)^2, and the mean over 264 cells barely changes with where it sits
    with compiled_calls():
        ring = kernels.ring_mean(occupied, power, n_r, n_d, _GUARD, _OUTER, _scratch_maps(n_r, n_d)[2])
    ring = ring[is_peak] * (1.0 + 2.0 * _SIDE_LOBE) ** 2
    hit_sel, snr_rep = _cfar_decision(rng, snr, ring, pfa, sensor.n_virtual)
    hit, snr, snr_rep = cand[hit_sel], snr[hit_sel], snr_rep[hit_sel]
    # interpolation noise (Cramér-Rao form, std = cell / sqrt(2 SNR) / 1.8) plus the accuracy floor
    s = 1.0 / np.sqrt(2.0 * np.maximum(snr, 1.0))
    rng_meas = r[hit] + rng.normal(0, 1, len(hit)) * dr * s / 1.8
    dop_meas = wrap_velocity(v[hit] + rng.normal(0, 1, len(hit)) * dv * s / 1.8, vmax)
    az_sigma = np.hypot(sensor.beamwidth_rad * s / 1.6, math.radians(sensor.azimuth_accuracy_deg))
    az_meas = az[hit] + rng.normal(0, 1, len(hit)) * az_sigma
    # false alarms: noise above the CFAR threshold, anywhere in the map
    n_fa = int(rng.poisson(pfa * n_r * n_d))
    fa_r = (rng.integers(0, n_r, n_fa) + rng.random(n_fa)) * dr
    fa_v = (rng.integers(0, n_d, n_fa) + rng.random(n_fa)) * dv - vmax
    fa_az = rng.uniform(-sensor.fov_half_rad, sensor.fov_half_rad, n_fa)
    fa_snr = _false_alarm_snr(rng, n_fa, pfa, sensor.n_virtual)
    all_r = np.concatenate([rng_meas, fa_r])
    all_az = np.concatenate([az_meas, fa_az])
    snr_db = 10 * np.log10(np.maximum(np.concatenate([snr_rep, fa_snr]), 1e-12))
    power_db = 10 * np.log10(np.maximum(np.concatenate([snr, fa_snr]), 1e-12))
    oid, part, wheel, _ = labels
    return {
        "power_db": power_db,
        "range": all_r,
        "azimuth": all_az,
        "doppler": np.concatenate([dop_meas, fa_v]),
        "rcs": rcs_estimate(snr_db, all_r, all_az, sensor, link),
        "snr": snr_db,
        "object_id": np.concatenate([oid[hit], np.full(n_fa, -1, np.int32)]),
        "part": np.concatenate([part[hit], np.full(n_fa, int(Part.CLUTTER), np.int8)]),
        "wheel_index": np.concatenate([wheel[hit], np.full(n_fa, -1, np.int8)]),
    }


def _detect_dense(sensor: RadarSensor, sc: Scatterers, link: LinkBudget, rng: np.random.Generator, pfa: float,
                  t0: float, sensor_z: float, window_loss_db: float) -> dict[str, np.ndarray]:
    """Every cell whose main-lobe-smeared power passes the CA-CFAR decision becomes a detection at the
    cell centre (FFT bin i sits at i cells); labels and azimuth come from its strongest contribution.
    The cell arithmetic and the draws run compiled (`kernels`); numpy keeps the transcendental functions
    whose SIMD roundings libm does not reproduce (arctan2, the complex modulus, log10)."""
    n_r, n_d = sensor.n_samples, sensor.n_chirps
    dr, dv, vmax = sensor.range_resolution_m, sensor.doppler_resolution_mps, sensor.max_unambiguous_velocity_mps
    scratch, touched, buf = _scratch_maps(n_r, n_d)
    # a rotating wheel point sweeps its Doppler during the CPI: its energy spreads over the
    # cells it crosses (power 1/n in each of n cells, as for a chirp under the Doppler FFT)
    # (the Hann window weights the middle of the CPI: count the sweep over its central half)
    with compiled_calls():  # (signal handlers wait for its end)
        r, az, vr = _scatterer_state(sc, t0 + np.array([0.5, 0.25, 0.75]) * sensor.cpi_s, sensor_z)
        v = wrap_velocity(vr[:, 0], vmax)
        amp = link.amplitude(sensor, sc.amplitude, r, az) * _amplitude_gain(sensor, window_loss_db)
        idx = np.flatnonzero((amp > 0) & (r < sensor.max_range_m) & (np.abs(az) <= sensor.fov_half_rad))
        e = np.exp(1j * sc.phase[idx])
        occ, f_re, f_im, best = kernels.sweep_cells(r[idx], v[idx], vr[idx, 1], vr[idx, 2], amp[idx], e.real.copy(),
                                                    e.imag.copy(), n_r, n_d, float(dr), float(dv), float(vmax),
                                                    scratch, touched)
        power = np.abs(f_re + 1j * f_im) ** 2  # coherent sum per cell
        # smear, CA-CFAR on every smeared cell (strong returns in the training ring raise the noise estimate),
        # azimuth noise, false alarms
        rng_m, az_m, dop, snr_lin, power_lin, oid, part, wheel = kernels.dense_detections(
            rng, occ, power, idx[best], az, np.asarray(sc.object_id, np.int32), np.asarray(sc.part, np.int8),
            np.asarray(sc.wheel_index, np.int8), n_r, n_d, _SIDE_LOBE, _GUARD,
            _OUTER, sensor.n_virtual, _false_alarm_floor(pfa, sensor.n_virtual), dr, dv, vmax, sensor.beamwidth_rad,
            math.radians(sensor.azimuth_accuracy_deg), sensor.fov_half_rad, pfa * n_r * n_d, scratch, touched, buf)
    snr_db = 10 * np.log10(np.maximum(snr_lin, 1e-12))
    return {"power_db": 10 * np.log10(np.maximum(power_lin, 1e-12)), "range": rng_m, "azimuth": az_m, "doppler": dop,
            "rcs": rcs_estimate(snr_db, rng_m, az_m, sensor, link), "snr": snr_db,
            "object_id": oid, "part": part, "wheel_index": wheel}
