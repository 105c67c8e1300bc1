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
O(scatterers) and the results equal the dense computation to rounding
(tests/perception/radar/test_radar_speed_equivalence.py). A sensor's whole frame is one
compiled call (`kernels.detection_frame`, numba), and so is the simulator's frame of
all mounts, their scenes included (`mounts_points`): per-call overhead was most of a
series radar's frame. It draws in the order of the numpy version it replaced and
gives its values to rounding (libm's arctan2, modulus and log10 round differently
from numpy's SIMD ones in the last bit; tests/perception/radar/test_radar_kernels.py).
"""

from __future__ import annotations

import functools
import math
import threading

import numpy as np
from numba import types

from perception.jit import F8_2D_C, GENERATOR, compiled_calls, kernel
from perception.memo import by_identity
from perception.radar import kernels
from perception.radar.cfar import pfa_threshold_factor
from perception.radar.cube import LinkBudget, amplitude_factor
from perception.scene import (
    SCENE_CONSTANTS,
    Scatterers,
    SceneConfig,
    scene_rows_kernel,
    scene_constants,
)
from perception.sensors import Mount, RadarSensor
from perception.types import POINT_DTYPE

_SIDE_LOBE = 0.25  # power of the Hann main lobe at +-1 bin, relative to the peak
# CFAR window of the signal chain's default processing: +-2 guard cells, then 6 training cells, per axis
_GUARD, _OUTER = 2, 8
_HANN_LOSS_DB = 1.76  # processing loss of the Hann window over both FFTs (the signal chain's default windows)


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


def coherent_gain_db(sensor: RadarSensor, window_loss_db: float = _HANN_LOSS_DB) -> float:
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

    One home for both fidelities (`kernels.rcs_estimate`). The SNR is the CFAR's (cell power over its noise
    estimate), so a cell whose training ring holds the target's own returns reports a lower SNR and RCS, as the
    sensor does."""
    snr_db, range_m, azimuth = np.broadcast_arrays(*(np.asarray(v, np.float64) for v in (snr_db, range_m, azimuth)))
    with compiled_calls():
        out = kernels.rcs_estimate(*(np.ascontiguousarray(v).reshape(-1) for v in (snr_db, range_m, azimuth)),
                                   amplitude_factor(link, sensor), float(sensor.n_samples * sensor.n_chirps))
    return out.reshape(snr_db.shape)


@functools.lru_cache(maxsize=16)
def _false_alarm_floor(pfa: float, n_virtual: int) -> float:
    """CA-CFAR threshold factor of the default window: the least SNR a false alarm reports."""
    big, small = 2 * _OUTER + 1, 2 * _GUARD + 1
    return pfa_threshold_factor(big * big - small * small, pfa, n_virtual)


def wrap_velocity(v: np.ndarray, v_max: float) -> np.ndarray:
    """Alias radial velocities into [-v_max, v_max)."""
    return (v + v_max) % (2 * v_max) - v_max


def detect(sensor: RadarSensor, sc: Scatterers, link: LinkBudget, rng: np.random.Generator, pfa: float,
           t0: float = 0.0, sensor_z: float = 0.0, window_loss_db: float = _HANN_LOSS_DB,
           peaks: str = "local-max", max_detections: int | None = None) -> dict[str, np.ndarray]:
    """Detections as arrays: range, azimuth, doppler, rcs (dBsm estimate), snr (dB, the CFAR's: over its noise
    estimate), power_db (cell power over the thermal noise, dB: what ranks a sensor's output list),
    object_id, part, wheel_index.

    peaks="local-max" models the 3x3 peak search of the signal chain; peaks="all" models its
    dense mode, where every cell above the CFAR threshold is a detection at its cell centre.
    max_detections: keep the strongest that many (by cell power, in their original order), as a series
    radar's output list.

    One compiled call (`kernels.detection_frame`). The dense mode: a rotating wheel point sweeps its Doppler
    during the CPI, so its energy spreads over the cells it crosses (power 1/n in each of n cells, as for a chirp
    under the Doppler FFT; the Hann window weights the middle of the CPI: the sweep over its central half
    counts), then the smear, CA-CFAR on every smeared cell, azimuth noise and false alarms. The peak mode: 3x3
    peaks of the smeared map, the CFAR ring over the smeared map (the smear keeps the ring's total power times
    (1 + 2 side lobes)^2, and the mean over 264 cells barely changes with where it sits), interpolation noise
    (Cramér-Rao form, std = cell / sqrt(2 SNR) / 1.8) plus the accuracy floor, and false alarms anywhere in the
    map."""
    with compiled_calls():  # (signal handlers wait for its end)
        out = kernels.detection_frame(*_frame_args(sensor, sc.as_set(), link, rng, pfa, t0, sensor_z, window_loss_db,
                                                   peaks, max_detections))
    return dict(zip(_DETECTION_KEYS, out))


def detect_points(sensor: RadarSensor, scatter_set: tuple[np.ndarray, ...], link: LinkBudget,
                  rng: np.random.Generator, pfa: float, mount: Mount, sensor_index: int, t0: float = 0.0,
                  window_loss_db: float = _HANN_LOSS_DB, peaks: str = "local-max",
                  max_detections: int | None = None) -> np.ndarray:
    """`detect` from the mount's pose (sensor height mount.z) as PointCloud records (`perception.types.
    POINT_DTYPE`) in the set-up's frame, `sensor` field `sensor_index`: one mount's frame (what `mounts_points`
    computes for each mount of the simulator's scan). The scatterers as the kernels' set (`perception.scene.scene_set`, `Scatterers.as_set`)."""
    with compiled_calls():
        return kernels.detection_points(*_frame_args(sensor, scatter_set, link, rng, pfa, t0, mount.z, window_loss_db,
                                                     peaks, max_detections), *_mount_pose(mount), int(sensor_index))


def mounts_points(sensor: RadarSensor, scene: SceneConfig, rows: np.ndarray, ego: np.ndarray, link: LinkBudget,
                  rng: np.random.Generator, pfa: float, peaks: str = "local-max",
                  max_detections: int | None = None) -> np.ndarray:
    """The simulator's frame of all mounts in one compiled call: for each mount k in turn, `detect_points` (t0 = 0,
    sensor index k) of `scene.rows_scene_set` of its target rows rows[k] (`scene.target_rows`, (mounts, targets, 9)
    float64) and ego velocity ego[k] ((mounts, 2)), both in the mount's frame; the records one mount after
    another. Draws as those calls in that order."""
    scene_args, poses, frame = _mounts_constants(sensor, scene, link, pfa, peaks, max_detections)
    rows, ego = np.ascontiguousarray(rows, np.float64), np.ascontiguousarray(ego, np.float64)
    # (the compiled loop does not check bounds)
    if rows.ndim != 3 or rows.shape[0] != len(poses) or rows.shape[2] != 9:
        raise ValueError(f"rows must be (mounts={len(poses)}, targets, 9), got shape {rows.shape}")
    if ego.shape != (len(poses), 2):
        raise ValueError(f"ego must be (mounts={len(poses)}, 2), got shape {ego.shape}")
    with compiled_calls():
        return _mounts_points(rng, rows, ego, scene_args, poses, frame + _scratch_maps(sensor.n_samples,
                                                                                      sensor.n_chirps))


@by_identity
def _mounts_constants(sensor: RadarSensor, scene: SceneConfig, link: LinkBudget, pfa: float, peaks: str,
                      max_detections: int | None) -> tuple:
    """`_mounts_points`' scene constants, mount poses (z, x, y, cos yaw, sin yaw) and frame constants (those of
    `kernels.detection_frame` up to the scratch), kept per set-up."""
    _check(peaks, max_detections)
    poses = np.array([(float(m.z), *_mount_pose(m)) for m in sensor.mounts], np.float64)
    return (scene_constants(scene, sensor.fov_half_rad), poses,
            (*_frame_constants(sensor, link, pfa, _HANN_LOSS_DB), int(peaks == "all"), max_detections or 0))


@kernel(GENERATOR, types.float64[:, :, ::1], F8_2D_C, types.Tuple(SCENE_CONSTANTS), F8_2D_C,
        types.Tuple(kernels._FRAME_TAIL))
def _mounts_points(rng, rows, ego, scene_args, poses, frame):
    """`mounts_points`: each mount's scene (`scene.scene_rows_kernel`) straight into its frame (`kernels.detection_points`)."""
    parts = []
    n = 0
    for k in range(rows.shape[0]):
        f, o, p, w, pf = scene_rows_kernel(rng, rows[k], *scene_args, ego[k, 0], ego[k, 1])
        parts.append(kernels.detection_points(rng, f, o, p, w, pf, 0.0, poses[k, 0], *frame, poses[k, 1],
                                              poses[k, 2], poses[k, 3], poses[k, 4], k))
        n += len(parts[-1])
    if len(parts) == 1:
        return parts[0]
    out = np.zeros(n, POINT_DTYPE)
    i = 0
    for q in parts:
        out[i:i + len(q)] = q
        i += len(q)
    return out


def _check(peaks: str, max_detections: int | None) -> None:
    if peaks not in ("all", "local-max"):
        raise ValueError(f"peaks must be 'all' or 'local-max', got {peaks!r}")
    if max_detections is not None and not (isinstance(max_detections, int) and max_detections >= 1):
        raise ValueError(f"max_detections must be None or an int >= 1, got {max_detections!r}")


def _frame_args(sensor: RadarSensor, scatter_set: tuple[np.ndarray, ...], link: LinkBudget, rng: np.random.Generator,
                pfa: float, t0: float, sensor_z: float, window_loss_db: float, peaks: str,
                max_detections: int | None) -> tuple:
    """`kernels.detection_frame`'s arguments."""
    _check(peaks, max_detections)
    return (rng, *scatter_set, float(t0), float(sensor_z), *_frame_constants(sensor, link, pfa, window_loss_db),
            int(peaks == "all"), max_detections or 0, *_scratch_maps(sensor.n_samples, sensor.n_chirps))


@by_identity
def _frame_constants(sensor: RadarSensor, link: LinkBudget, pfa: float, window_loss_db: float) -> tuple:
    """The sensor's and the model's constants in `kernels.detection_frame`'s order, from the CPI to the CFAR
    window (kept per (sensor, link) object)."""
    n_r, n_d = sensor.n_samples, sensor.n_chirps
    return (float(sensor.cpi_s), amplitude_factor(link, sensor), _amplitude_gain(sensor, window_loss_db), n_r, n_d,
            float(sensor.range_resolution_m), float(sensor.doppler_resolution_mps),
            float(sensor.max_unambiguous_velocity_mps), float(sensor.max_range_m), float(sensor.fov_half_rad),
            float(sensor.beamwidth_rad), math.radians(sensor.azimuth_accuracy_deg), int(sensor.n_virtual),
            _false_alarm_floor(pfa, sensor.n_virtual), pfa * n_r * n_d, _SIDE_LOBE, _GUARD, _OUTER)


@by_identity
def _mount_pose(m: Mount) -> tuple[float, float, float, float]:
    """(x, y, cos yaw, sin yaw) of a mount."""
    return float(m.x), float(m.y), math.cos(m.yaw), math.sin(m.yaw)


_DETECTION_KEYS = ("range", "azimuth", "doppler", "rcs", "snr", "power_db", "object_id", "part", "wheel_index")
