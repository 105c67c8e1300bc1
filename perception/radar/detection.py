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
        r = sc.ranges(tm, sensor_z)
        v = wrap_velocity(sc.radial_velocity(tm, sensor_z), vmax)
        az = sc.azimuth(tm)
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
    ring = _ring_mean(occupied, power, n_r, n_d)[is_peak] * (1.0 + 2.0 * _SIDE_LOBE) ** 2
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


def _group_max(keys: np.ndarray, values: np.ndarray, payload: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(unique keys ascending, inverse index, per key the payload of its largest value): np.unique's first two
    answers, and for ties the entry that comes first, what a stable lexsort on (-value, key) picks; one
    stable sort instead of a two-key lexsort."""
    order = np.argsort(keys, kind="stable")
    sk = keys[order]
    start = np.ones(len(sk), bool)
    start[1:] = sk[1:] != sk[:-1]
    starts = np.flatnonzero(start)
    group = np.cumsum(start) - 1
    inv = np.empty(len(keys), np.intp)
    inv[order] = group
    sv = values[order]
    best = np.maximum.reduceat(sv, starts)
    # the first (in the original order, which the stable sort keeps inside a group) entry holding the maximum
    pos = np.where(sv == best[group], np.arange(len(sv)), len(sv))
    first = np.minimum.reduceat(pos, starts)
    return sk[starts], inv, payload[order[first]]


def _circular_span(cols: np.ndarray, n: int) -> tuple[int, int]:
    """(start, length) of the shortest circular arc of 0..n-1 that holds every value of `cols`."""
    u = np.flatnonzero(np.bincount(cols, minlength=n))  # the occupied columns, ascending
    gaps = np.diff(np.append(u, u[0] + n))  # gap after each occupied column, the last one wrapping
    k = int(np.argmax(gaps))
    return int(u[(k + 1) % len(u)]), int(n - gaps[k] + 1)


def _ring_mean(cells: np.ndarray, power: np.ndarray, n_r: int, n_d: int) -> np.ndarray:
    """Mean power over the CA-CFAR training ring around each cell (zero beyond the range axis, circular in
    Doppler), by box sums on an integral image of the window that holds the cells plus the ring margin:
    the same sums a dense map's uniform filters give, at the cost of the occupied patch only."""
    if len(cells) == 0:
        return np.zeros(0)
    rows, cols = cells // n_d, cells % n_d
    r0 = int(rows.min()) - _OUTER
    c0, span = _circular_span(cols, n_d)
    c0 -= _OUTER
    h = int(rows.max()) + _OUTER + 1 - r0
    w = min(span + 2 * _OUTER, n_d)
    # the patch is zero-padded by the margin, so box sums inside it never reach past its border
    patch = np.zeros((h + 1, w + 2 * _OUTER + 1)) if w == n_d else np.zeros((h + 1, w + 1))
    pc = (cols - c0) % n_d
    if w == n_d:  # occupied all round the Doppler axis: unroll the wrap by copying the margins
        dense = np.zeros((h, n_d))
        dense[rows - r0, pc] = power
        patch[1:, 1:] = np.concatenate([dense[:, -_OUTER:], dense, dense[:, :_OUTER]], axis=1)
        pc = pc + _OUTER
    else:
        patch[rows - r0 + 1, pc + 1] = power
    sat = patch.cumsum(0).cumsum(1)
    pr = rows - r0

    def box(half: int) -> np.ndarray:
        a, b = np.clip(pr - half, 0, h), np.clip(pr + half + 1, 0, h)
        c, d = pc - half, pc + half + 1
        return sat[b, d] - sat[a, d] - sat[b, c] + sat[a, c]

    big, small = 2 * _OUTER + 1, 2 * _GUARD + 1
    return (box(_OUTER) - box(_GUARD)) / (big * big - small * small)


# main-lobe spread over the 3x3 neighbourhood (Hann: power 0.25 at +-1 bin per axis)
_OFFSETS = np.array([(a, b) for a in (-1, 0, 1) for b in (-1, 0, 1)])
_OFFSET_WEIGHT = np.array([(1.0 if a == 0 else _SIDE_LOBE) * (1.0 if b == 0 else _SIDE_LOBE) for a, b in _OFFSETS])


def _detect_dense(sensor: RadarSensor, sc: Scatterers, link: LinkBudget, rng: np.random.Generator, pfa: float,
                  t0: float, sensor_z: float, window_loss_db: float) -> dict[str, np.ndarray]:
    """Every cell whose main-lobe-smeared power passes the CA-CFAR decision becomes a detection at the
    cell centre (FFT bin i sits at i cells); labels and azimuth come from its strongest contribution."""
    n_r, n_d = sensor.n_samples, sensor.n_chirps
    dr, dv, vmax = sensor.range_resolution_m, sensor.doppler_resolution_mps, sensor.max_unambiguous_velocity_mps
    tm = t0 + 0.5 * sensor.cpi_s
    hits = {"range": np.zeros(0), "azimuth": np.zeros(0), "doppler": np.zeros(0), "snr_lin": np.zeros(0),
            "power_lin": np.zeros(0),
            "object_id": np.zeros(0, np.int32), "part": np.zeros(0, np.int8), "wheel_index": np.zeros(0, np.int8)}
    if len(sc):
        r = sc.ranges(tm, sensor_z)
        v = wrap_velocity(sc.radial_velocity(tm, sensor_z), vmax)
        az = sc.azimuth(tm)
        amp = link.amplitude(sensor, sc.amplitude, r, az) * _amplitude_gain(sensor, window_loss_db)
        inside = (amp > 0) & (r < sensor.max_range_m) & (np.abs(az) <= sensor.fov_half_rad)
        idx = np.nonzero(inside)[0]
        # a rotating wheel point sweeps its Doppler during the CPI: its energy spreads over the
        # cells it crosses (power 1/n in each of n cells, as for a chirp under the Doppler FFT)
        # (the Hann window weights the middle of the CPI: count the sweep over its central half)
        v0 = sc.radial_velocity(t0 + 0.25 * sensor.cpi_s, sensor_z)[idx]
        v1 = sc.radial_velocity(t0 + 0.75 * sensor.cpi_s, sensor_z)[idx]
        n_sweep = np.maximum(1, np.ceil(np.abs(v1 - v0) / dv).astype(np.int64))
        rep = np.repeat(np.arange(len(idx)), n_sweep)
        step = np.arange(len(rep)) - np.repeat(np.cumsum(n_sweep) - n_sweep, n_sweep)
        v_rep = np.where(n_sweep[rep] > 1, np.minimum(v0, v1)[rep] + (step + 0.5) * dv, v[idx][rep])
        src_rep = idx[rep]
        ri = np.minimum(np.rint(r[src_rep] / dr).astype(np.int64), n_r - 1)
        di = np.rint((wrap_velocity(v_rep, vmax) + vmax) / dv).astype(np.int64) % n_d
        cell = ri * n_d + di
        amp_rep = amp[src_rep] / np.sqrt(n_sweep[rep])
        # coherent sum per cell
        occ, member = np.unique(cell, return_inverse=True)
        z = amp_rep * np.exp(1j * sc.phase[src_rep])
        power = np.abs(np.bincount(member, z.real, len(occ)) + 1j * np.bincount(member, z.imag, len(occ))) ** 2
        best = np.full(len(occ), -1, np.int64)
        idx = src_rep
        order = np.lexsort((-amp_rep, member))
        first = np.ones(len(order), bool)
        first[1:] = member[order][1:] != member[order][:-1]
        best[member[order][first]] = idx[order][first]  # strongest scatterer of each occupied cell
        # spread each cell over its 3x3 neighbourhood with the main-lobe weights
        orow, ocol = occ // n_d, occ % n_d
        nr = orow[:, None] + _OFFSETS[None, :, 0]
        nd = (ocol[:, None] + _OFFSETS[None, :, 1]) % n_d
        contrib = power[:, None] * _OFFSET_WEIGHT[None, :]
        valid = (nr >= 0) & (nr < n_r)
        ncell = (nr * n_d + nd)[valid]
        contrib = contrib[valid]
        source = np.broadcast_to(best[:, None], nr.shape)[valid]
        cells, inv, label_src = _group_max(ncell, contrib, source)
        smeared = np.bincount(inv, contrib, len(cells))
        # CA-CFAR on every cell: strong returns in the training ring raise the noise estimate
        hit, snr_rep = _cfar_decision(rng, smeared, _ring_mean(cells, smeared, n_r, n_d), pfa, sensor.n_virtual)
        cells, snr, src, snr_rep = cells[hit], smeared[hit], label_src[hit], snr_rep[hit]
        az_sigma = np.hypot(sensor.beamwidth_rad / (1.6 * np.sqrt(2.0 * np.maximum(snr, 1.0))),
                            math.radians(sensor.azimuth_accuracy_deg))
        hits = {"range": (cells // n_d) * dr, "azimuth": az[src] + rng.normal(0, 1, len(src)) * az_sigma,
                "doppler": (cells % n_d) * dv - vmax,
                "snr_lin": snr_rep,
                "power_lin": snr,
                "object_id": sc.object_id[src],
                "part": sc.part[src], "wheel_index": sc.wheel_index[src]}
    n_fa = int(rng.poisson(pfa * n_r * n_d))
    fa_snr = _false_alarm_snr(rng, n_fa, pfa, sensor.n_virtual)
    all_r = np.concatenate([hits["range"], rng.integers(0, n_r, n_fa) * dr])
    all_az = np.concatenate([hits["azimuth"], rng.uniform(-sensor.fov_half_rad, sensor.fov_half_rad, n_fa)])
    snr_db = 10 * np.log10(np.maximum(np.concatenate([hits["snr_lin"], fa_snr]), 1e-12))
    return {
        "power_db": 10 * np.log10(np.maximum(np.concatenate([hits["power_lin"], fa_snr]), 1e-12)),
        "range": all_r,
        "azimuth": all_az,
        "doppler": np.concatenate([hits["doppler"], rng.integers(0, n_d, n_fa) * dv - vmax]),
        "rcs": rcs_estimate(snr_db, all_r, all_az, sensor, link),
        "snr": snr_db,
        "object_id": np.concatenate([hits["object_id"], np.full(n_fa, -1, np.int32)]),
        "part": np.concatenate([hits["part"], np.full(n_fa, int(Part.CLUTTER), np.int8)]),
        "wheel_index": np.concatenate([hits["wheel_index"], np.full(n_fa, -1, np.int8)]),
    }
