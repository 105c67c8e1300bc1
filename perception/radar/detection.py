"""Detection-fidelity model: the PointCloud of the signal chain, straight from the scatterers.

Per frame: every scatterer's path range, radial velocity (aliased into the
unambiguous interval, as the sensor measures it) and azimuth; coherent sum of
the scatterers that share a range-Doppler cell (random phases interfere);
cells that are local maxima of the range-Doppler power map (the signal chain's
3x3 peak search), or every cell of the smeared map in the dense mode, become
candidates. A candidate is decided as the signal chain's CA-CFAR on the
non-coherent power map decides it (`kernels.dense_detections`, `kernels.peak_detections`): its antenna-mean power
is drawn from the non-central chi-square of L antennas' signal plus unit
noise and compared with alpha (the design threshold factor) times the noise
estimate, unit noise plus the mean signal power of the training ring (so a
car's own returns mask its weaker cells); the reported SNR is the ratio of
the two, as the sensor reports it. Range, Doppler and azimuth get
interpolation noise that shrinks with SNR (Cramér-Rao form) and the sensor's
accuracy floor; false alarms are Poisson with Pfa times the number of cells.
Labels come from the cell's strongest scatterer.

The power map, its main-lobe smear and the peak test are evaluated on the
occupied cells and their neighbours only (`kernels.smeared_peaks`), with the same
floating-point operations as the dense-map filters, so a frame costs
O(scatterers) and the results equal the dense computation bit for bit
(tests/perception/test_radar_speed_equivalence.py). The cell arithmetic and the
draws run compiled (`perception.radar.kernels`, numba), in the order and with the
roundings of the numpy version they replaced (tests/perception/test_radar_kernels.py).
"""

from __future__ import annotations

import functools
import math
import threading

import numpy as np

from perception.jit import compiled_calls
from perception.memo import by_identity
from perception.radar import kernels
from perception.radar.cfar import pfa_threshold_factor
from perception.radar.cube import LinkBudget
from perception.scene import Scatterers
from perception.sensors import RadarSensor

_SIDE_LOBE = 0.25  # power of the Hann main lobe at +-1 bin, relative to the peak
# CFAR window of the signal chain's default processing: +-2 guard cells, then 6 training cells, per axis
_GUARD, _OUTER = 2, 8


_scratch = threading.local()


def _scratch_maps(n_r: int, n_d: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The detection model's per-thread scratch for `kernels`: the cell table's int32 slots and uint8 touched
    flags (all 0; the flags in whole 8-byte words: the kernels scan them a word at a time) and the ring
    mean's integral-image buffer (any content)."""
    dense = getattr(_scratch, "dense", None)
    if dense is None:
        dense = _scratch.dense = {}
    if (n_r, n_d) not in dense:
        n = n_r * n_d
        dense[(n_r, n_d)] = (np.zeros(n, np.int32), np.zeros(-(-n // 8) * 8, np.uint8),
                             np.zeros((n_r + 2 * _OUTER + 1) * (n_d + 2 * _OUTER + 1)))
    return dense[(n_r, n_d)]


def coherent_gain_db(sensor: RadarSensor, window_loss_db: float = 1.76) -> float:
    """SNR gain of the model's power map: coherent over samples and chirps (minus the Hann processing
    loss of both FFTs) for one antenna, plus sqrt(n_virtual) for the antennas, the effective gain the
    interpolation noise is calibrated with. The CFAR decision divides that antenna term out again
    (the CFAR decision works on the per-antenna power, as the signal chain's antenna-mean map)."""
    return (10 * math.log10(sensor.n_samples * sensor.n_chirps) - 2 * window_loss_db
            + 5 * math.log10(sensor.n_virtual))


@by_identity
def _amplitude_gain(sensor: RadarSensor, window_loss_db: float) -> float:
    """The model's amplitude gain, 10^(coherent_gain_db / 20)."""
    return 10 ** (coherent_gain_db(sensor, window_loss_db) / 20)


def rcs_estimate(snr_db: np.ndarray, range_m: np.ndarray, azimuth: np.ndarray, sensor: RadarSensor,
                 link: LinkBudget) -> np.ndarray:
    """RCS (dBsm) from the radar equation inverted at the measured range and azimuth and the reported SNR.

    One home for both fidelities. The SNR is the CFAR's (cell power over its noise estimate), so a cell
    whose training ring holds the target's own returns reports a lower SNR and RCS, as the sensor does."""
    snr = 10 ** (np.asarray(snr_db, dtype=np.float64) / 10)
    unit = link.unit_snr(sensor, range_m, azimuth, sensor.n_samples * sensor.n_chirps)
    return 10 * np.log10(np.maximum(snr, 1e-12) / unit)


@functools.lru_cache(maxsize=16)
def _false_alarm_floor(pfa: float, n_virtual: int) -> float:
    """CA-CFAR threshold factor of the default window: the least SNR a false alarm reports."""
    big, small = 2 * _OUTER + 1, 2 * _GUARD + 1
    return pfa_threshold_factor(big * big - small * small, pfa, n_virtual)


def wrap_velocity(v: np.ndarray, v_max: float) -> np.ndarray:
    """Alias radial velocities into [-v_max, v_max)."""
    return (v + v_max) % (2 * v_max) - v_max


def _in_view(sc: Scatterers, sensor: RadarSensor, link: LinkBudget, times: np.ndarray, sensor_z: float,
             window_loss_db: float):
    """The scatterers the model sees, at times[0] (mid-CPI): (path range, aliased radial velocity, azimuth,
    amplitude in the map's units, exp(j phase) as real and imaginary parts, radial velocity (N, T) at every
    one of `times`, object_id, part, wheel_index). The kinematics are the Scatterers methods' values bit for
    bit, from one compiled pass."""
    with compiled_calls():
        ranges, px, py, vr = kernels.kinematics(*sc.motion_arrays(), np.asarray(times, np.float64), float(sensor_z))
        r = ranges[:, 0]
        az = np.arctan2(py, px)
        amp = link.amplitude(sensor, sc.amplitude, r, az) * _amplitude_gain(sensor, window_loss_db)
        return kernels.visible(r, vr, az, amp, np.asarray(sc.phase, np.float64), np.asarray(sc.object_id, np.int32),
                               np.asarray(sc.part, np.int8), np.asarray(sc.wheel_index, np.int8),
                               float(sensor.max_range_m), float(sensor.fov_half_rad),
                               float(sensor.max_unambiguous_velocity_mps))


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
    slots, touched, buf = _scratch_maps(n_r, n_d)
    with compiled_calls():  # (signal handlers wait for its end)
        r, v, az, amp, e_re, e_im, _, object_id, part, wheel_index = _in_view(
            sc, sensor, link, np.array([t0 + 0.5 * sensor.cpi_s]), sensor_z, window_loss_db)
        # coherent sum per cell, and the strongest member for labels and azimuth
        occ, f_re, f_im, best = kernels.point_cells(r, v, amp, e_re, e_im, n_r, n_d, float(dr), float(dv),
                                                    float(vmax), slots, touched)
        power = np.abs(f_re + 1j * f_im) ** 2  # relative to the noise power of one cell
        # 3x3 peaks of the smeared map; the CFAR ring over the smeared map: the smear keeps the ring's total
        # power times (1 + 2 side lobes)^2, and the mean over 264 cells barely changes with where it sits;
        # interpolation noise (Cramér-Rao form, std = cell / sqrt(2 SNR) / 1.8) plus the accuracy floor;
        # false alarms: noise above the CFAR threshold, anywhere in the map
        rng_m, az_m, dop, snr_lin, power_lin, oid, part, wheel = kernels.peak_detections(
            rng, occ, power, best, r, v, az, object_id, part, wheel_index, n_r, n_d, _SIDE_LOBE,
            _GUARD, _OUTER, sensor.n_virtual, _false_alarm_floor(pfa, sensor.n_virtual), dr, dv, vmax,
            sensor.beamwidth_rad, math.radians(sensor.azimuth_accuracy_deg), sensor.fov_half_rad, pfa * n_r * n_d,
            slots, buf)
    return _as_detections(rng_m, az_m, dop, snr_lin, power_lin, oid, part, wheel, sensor, link)


def _as_detections(rng_m, az_m, dop, snr_lin, power_lin, oid, part, wheel, sensor: RadarSensor,
                   link: LinkBudget) -> dict[str, np.ndarray]:
    """The kernels' outputs as `detect`'s dict (SNR and power in dB, the RCS estimate)."""
    snr_db = 10 * np.log10(np.maximum(snr_lin, 1e-12))
    return {"power_db": 10 * np.log10(np.maximum(power_lin, 1e-12)), "range": rng_m, "azimuth": az_m, "doppler": dop,
            "rcs": rcs_estimate(snr_db, rng_m, az_m, sensor, link), "snr": snr_db,
            "object_id": oid, "part": part, "wheel_index": wheel}


def _detect_dense(sensor: RadarSensor, sc: Scatterers, link: LinkBudget, rng: np.random.Generator, pfa: float,
                  t0: float, sensor_z: float, window_loss_db: float) -> dict[str, np.ndarray]:
    """Every cell whose main-lobe-smeared power passes the CA-CFAR decision becomes a detection at the
    cell centre (FFT bin i sits at i cells); labels and azimuth come from its strongest contribution.
    The cell arithmetic and the draws run compiled (`kernels`); numpy keeps the transcendental functions
    whose SIMD roundings libm does not reproduce (arctan2, the complex modulus, log10)."""
    n_r, n_d = sensor.n_samples, sensor.n_chirps
    dr, dv, vmax = sensor.range_resolution_m, sensor.doppler_resolution_mps, sensor.max_unambiguous_velocity_mps
    slots, touched, buf = _scratch_maps(n_r, n_d)
    # a rotating wheel point sweeps its Doppler during the CPI: its energy spreads over the
    # cells it crosses (power 1/n in each of n cells, as for a chirp under the Doppler FFT)
    # (the Hann window weights the middle of the CPI: count the sweep over its central half)
    with compiled_calls():  # (signal handlers wait for its end)
        r, v, az, amp, e_re, e_im, vr, object_id, part, wheel_index = _in_view(
            sc, sensor, link, t0 + np.array([0.5, 0.25, 0.75]) * sensor.cpi_s, sensor_z, window_loss_db)
        occ, f_re, f_im, best = kernels.sweep_cells(r, v, vr[:, 1], vr[:, 2], amp, e_re, e_im, n_r, n_d,
                                                    float(dr), float(dv), float(vmax), slots, touched)
        power = np.abs(f_re + 1j * f_im) ** 2  # coherent sum per cell
        # smear, CA-CFAR on every smeared cell (strong returns in the training ring raise the noise estimate),
        # azimuth noise, false alarms
        rng_m, az_m, dop, snr_lin, power_lin, oid, part, wheel = kernels.dense_detections(
            rng, occ, power, best, az, object_id, part, wheel_index, n_r, n_d, _SIDE_LOBE, _GUARD,
            _OUTER, sensor.n_virtual, _false_alarm_floor(pfa, sensor.n_virtual), dr, dv, vmax, sensor.beamwidth_rad,
            math.radians(sensor.azimuth_accuracy_deg), sensor.fov_half_rad, pfa * n_r * n_d, buf)
    return _as_detections(rng_m, az_m, dop, snr_lin, power_lin, oid, part, wheel, sensor, link)
