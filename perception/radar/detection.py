"""Detection-fidelity model: the PointCloud of the signal chain, straight from the scatterers.

Per frame: every scatterer's path range, radial velocity (aliased into the
unambiguous interval, as the sensor measures it) and azimuth; coherent sum of
the scatterers that share a range-Doppler cell (random phases interfere);
cells that are local maxima of the range-Doppler power map (the signal chain's
3x3 peak search) become candidates; a candidate is detected with the
Swerling-1 probability Pd = Pfa^(1 / (1 + SNR)) of a CFAR detector at the
design Pfa; range, Doppler and azimuth get interpolation noise that shrinks
with SNR (Cramér-Rao form) and the sensor's accuracy floor; false alarms are
Poisson with Pfa times the number of cells. Labels come from the cell's
strongest scatterer.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.ndimage import convolve1d, maximum_filter

from perception.radar.cube import LinkBudget
from perception.scene import Scatterers
from perception.sensors import RadarSensor
from perception.types import Part


_MAIN_LOBE = np.array([0.25, 1.0, 0.25])


def coherent_gain_db(sensor: RadarSensor, window_loss_db: float = 1.76) -> float:
    """Effective SNR gain of the signal chain: coherent over samples and chirps (minus the Hann
    processing loss of both FFTs), non-coherent over the antennas. The non-coherent gain is taken
    as sqrt(n_virtual), calibrated against the signal fidelity (tests/perception/test_radar.py)."""
    return (10 * math.log10(sensor.n_samples * sensor.n_chirps) - 2 * window_loss_db
            + 5 * math.log10(sensor.n_virtual))


def wrap_velocity(v: np.ndarray, v_max: float) -> np.ndarray:
    """Alias radial velocities into [-v_max, v_max)."""
    return (v + v_max) % (2 * v_max) - v_max


def detect(sensor: RadarSensor, sc: Scatterers, link: LinkBudget, rng: np.random.Generator, pfa: float,
           t0: float = 0.0, sensor_z: float = 0.0, window_loss_db: float = 1.76) -> dict[str, np.ndarray]:
    """Detections as arrays: range, azimuth, doppler, rcs (dBsm estimate), snr (dB), object_id, part, wheel_index."""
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
    # coherent sum per cell, and the strongest member for labels and azimuth
    field = np.zeros(n_r * n_d, dtype=np.complex128)
    np.add.at(field, cell, amp * np.exp(1j * phase))
    power = np.abs(field) ** 2  # relative to the noise power of one cell
    order = np.lexsort((-amp, cell))
    first = np.ones(len(order), dtype=bool)
    first[1:] = cell[order][1:] != cell[order][:-1]
    strongest = order[first]  # index of the strongest scatterer of each occupied cell
    # the Hann main lobe spreads every return over neighbouring cells (power 0.25 at +-1 bin):
    # smear the map the same way so that close returns merge into one peak as in the signal chain
    pmap = convolve1d(convolve1d(power.reshape(n_r, n_d), _MAIN_LOBE, axis=0, mode="constant"),
                      _MAIN_LOBE, axis=1, mode="wrap")
    power = pmap.reshape(-1)
    peaks = (pmap == maximum_filter(pmap, size=3, mode=("nearest", "wrap"))) & (pmap > 0)
    cand = strongest[peaks.reshape(-1)[cell[strongest]]]
    snr = power[cell[cand]]
    pd = pfa ** (1.0 / (1.0 + snr))
    hit = cand[rng.random(len(cand)) < pd]
    snr = power[cell[hit]]
    # interpolation noise (Cramér-Rao form, std = cell / sqrt(2 SNR) / 1.8) plus the accuracy floor
    s = 1.0 / np.sqrt(2.0 * np.maximum(snr, 1.0))
    rng_meas = r[hit] + rng.normal(0, 1, len(hit)) * dr * s / 1.8
    dop_meas = wrap_velocity(v[hit] + rng.normal(0, 1, len(hit)) * dv * s / 1.8, vmax)
    az_sigma = np.hypot(sensor.beamwidth_rad * s / 1.6, math.radians(sensor.azimuth_accuracy_deg))
    az_meas = az[hit] + rng.normal(0, 1, len(hit)) * az_sigma
    # false alarms: exponential noise above the CFAR threshold, anywhere in the map
    n_fa = int(rng.poisson(pfa * n_r * n_d))
    fa_r = (rng.integers(0, n_r, n_fa) + rng.random(n_fa)) * dr
    fa_v = (rng.integers(0, n_d, n_fa) + rng.random(n_fa)) * dv - vmax
    fa_az = rng.uniform(-sensor.fov_half_rad, sensor.fov_half_rad, n_fa)
    fa_snr = -math.log(pfa) + rng.exponential(1.0, n_fa)  # exceedance of an exponential over the threshold
    # RCS estimate from the radar equation inverted at the measured range
    gain = link.amplitude(sensor, np.ones(1), np.ones(1), np.zeros(1))[0] * 10 ** (coherent_gain_db(sensor, window_loss_db) / 20)
    all_r = np.concatenate([rng_meas, fa_r])
    all_snr = np.concatenate([snr, fa_snr])
    all_az = np.concatenate([az_meas, fa_az])
    pattern = np.clip(np.cos(all_az), 1e-3, None)
    rcs = 10 * np.log10(np.maximum(all_snr, 1e-12) * np.maximum(all_r, 0.1) ** 4 / (gain * pattern) ** 2)
    oid, part, wheel, _ = labels
    return {
        "range": all_r,
        "azimuth": all_az,
        "doppler": np.concatenate([dop_meas, fa_v]),
        "rcs": rcs,
        "snr": 10 * np.log10(np.maximum(all_snr, 1e-12)),
        "object_id": np.concatenate([oid[hit], np.full(n_fa, -1, np.int32)]),
        "part": np.concatenate([part[hit], np.full(n_fa, int(Part.CLUTTER), np.int8)]),
        "wheel_index": np.concatenate([wheel[hit], np.full(n_fa, -1, np.int8)]),
    }
