"""`RadarSimulator`: targets in, a labelled PointCloud out, at signal or detection fidelity."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from perception.jit import compiled_calls
from perception.memo import by_identity
from perception.radar import dsp, kernels
from perception.radar.cfar import ca_cfar_2d, os_cfar_2d
from perception.radar.cube import LinkBudget, range_doppler_power
from perception.radar.detection import mounts_points, rcs_estimate
from perception.scene import (
    PointTarget,
    Scatterers,
    SceneConfig,
    VehicleTarget,
    rows_scene_set,
    target_rows,
)
from perception.sensors import FIDELITIES, Mount, RadarSensor
from perception.types import POINT_DTYPE, Part, PointCloud



@dataclass(frozen=True)
class ProcessingConfig:
    """Signal-chain settings (signal fidelity) and the design false-alarm rate (both fidelities)."""

    window: str = "hann"
    azimuth_method: str = "fft"  # or "burg"
    azimuth_fft: int = 64
    burg_order: int = 4
    cfar: str = "ca"  # or "os"
    peaks: str = "all"  # "all": every CFAR cell is a detection (dense, like the paper's RDL); "local-max": 3x3 peaks
    max_detections: int | None = None  # per sensor and frame, strongest first (series radars' output lists)
    pfa: float = 1e-5
    guard: tuple[int, int] = (2, 2)
    train: tuple[int, int] = (6, 6)

    def __post_init__(self) -> None:
        if self.azimuth_method not in ("fft", "burg"):
            raise ValueError(f"azimuth_method must be 'fft' or 'burg', got {self.azimuth_method!r}")
        if self.peaks not in ("all", "local-max"):
            raise ValueError(f"peaks must be 'all' or 'local-max', got {self.peaks!r}")
        if self.cfar not in ("ca", "os"):
            raise ValueError(f"cfar must be 'ca' or 'os', got {self.cfar!r}")
        if self.max_detections is not None and not (isinstance(self.max_detections, int) and self.max_detections >= 1):
            raise ValueError(f"max_detections must be None or an int >= 1, got {self.max_detections!r}")
        if not 0 < self.pfa < 0.1:
            raise ValueError(f"pfa must be in (0, 0.1), got {self.pfa!r}")


# Per set-up defaults: the research radar reports every CFAR cell (~700 detections on a near car, as
# the paper's RDL database); the series radar reports a short list of peaks (~10 per fused frame). [EST]
DEFAULT_PROCESSING = {"rdl": ProcessingConfig(peaks="all"), "srr": ProcessingConfig(peaks="local-max", max_detections=4, pfa=1e-6)}


def default_processing(sensor: RadarSensor) -> ProcessingConfig:
    return DEFAULT_PROCESSING.get(sensor.name, ProcessingConfig())


def _mount_frame(m: Mount) -> tuple[tuple[float, ...] | None, float, float]:
    """The mount's pose for `scene.target_rows` (None where it is the set-up's frame: the RDL), cos yaw, sin yaw."""
    c, s = math.cos(m.yaw), math.sin(m.yaw)
    return None if m.x == 0.0 and m.y == 0.0 and m.yaw == 0.0 else (m.x, m.y, m.yaw, c, s), c, s


@by_identity
def _views(sensor: RadarSensor, fidelity: str) -> tuple:
    """The mounts' `_mount_frame`s, then the culling view (half angle, range, horizon), kept per sensor.

    Cars the mount cannot see get no scatterers: the fast model keeps only returns inside the field of view
    and range; the signal chain also hears the antenna pattern's rest up to +-90 deg and aliased ranges, so
    there only cars wholly behind the mount are dropped."""
    frames = tuple(_mount_frame(m) for m in sensor.mounts)
    if fidelity == "detection":
        return frames, sensor.fov_half_rad, sensor.max_range_m, sensor.cpi_s
    return frames, 0.5 * math.pi, None, sensor.cpi_s


class RadarSimulator:
    """FMCW radar simulator for one sensor set-up (all mounts, fused into the set-up's frame).

    `scan(targets, t)` takes targets in the fusion frame (RDL: sensor at the origin looking
    along +x) with velocities over ground, the ego moving at `ego_velocity`, and returns
    the PointCloud of one frame: x, y in the fusion frame; range, azimuth and Doppler as
    the detecting sensor measured them; ground-truth labels object_id, part, wheel_index.
    """

    def __init__(self, sensor: RadarSensor, fidelity: str = "signal", seed: int | np.random.Generator = 0,
                 scene: SceneConfig = SceneConfig(), link: LinkBudget = LinkBudget(),
                 processing: ProcessingConfig | None = None) -> None:
        if fidelity not in FIDELITIES:
            raise ValueError(f"fidelity must be one of {FIDELITIES}, got {fidelity!r}")
        if not isinstance(sensor, RadarSensor):
            raise TypeError(f"sensor must be a RadarSensor (perception.sensors.RDL or SRR), got {type(sensor).__name__}")
        self.sensor, self.fidelity = sensor, fidelity
        self.scene, self.link = scene, link
        self.processing = default_processing(sensor) if processing is None else processing
        self.rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)

    def scatterers(self, targets: Sequence[PointTarget | VehicleTarget], mount: Mount,
                   ego_velocity: tuple[float, float] = (0.0, 0.0)) -> Scatterers:
        """The scene seen from one mount, in that mount's frame."""
        rows, ev = self._rows(targets, *_mount_frame(mount), ego_velocity)
        return Scatterers.from_set(rows_scene_set(rows, self.scene, self.rng, self.sensor.fov_half_rad, ev))

    def _rows(self, targets: Sequence[PointTarget | VehicleTarget], pose: tuple[float, ...] | None, c: float,
              s: float, ego_velocity: tuple[float, float]) -> tuple[list[tuple], tuple[float, float]]:
        """One mount's target rows (`scene.target_rows`) and the ego velocity in its frame."""
        ev = (c * ego_velocity[0] + s * ego_velocity[1], -s * ego_velocity[0] + c * ego_velocity[1])
        _, half, max_range, horizon = _views(self.sensor, self.fidelity)
        return target_rows(targets, pose, self.scene.mirror_line_y is None, half, max_range, horizon,
                           math.hypot(*ev)), ev

    def scan(self, targets: Sequence[PointTarget | VehicleTarget], t: float = 0.0,
             ego_velocity: tuple[float, float] = (0.0, 0.0)) -> PointCloud:
        targets = tuple(targets)  # (an iterator would be spent on the first mount)
        if self.fidelity == "detection":  # (all mounts' scenes straight into their frames: one compiled call)
            rows, ego = zip(*(self._rows(targets, *frame, ego_velocity)
                              for frame in _views(self.sensor, self.fidelity)[0]))
            rows = np.array(rows, np.float64).reshape(len(rows), len(rows[0]), 9)
            p = self.processing
            data = mounts_points(self.sensor, self.scene, rows, np.array(ego, np.float64), self.link, self.rng, p.pfa,
                                 p.peaks, p.max_detections)
        else:
            chunks = [_fuse(_strongest(self._signal(self.scatterers(targets, m, ego_velocity), m),
                                       self.processing.max_detections), m, k)
                      for k, m in enumerate(self.sensor.mounts)]
            # (joined as bytes: numpy's concatenate of structured arrays promotes their fields, ~20 us a frame)
            data = chunks[0] if len(chunks) == 1 else np.concatenate(
                [c.view(np.uint8) for c in chunks]).view(POINT_DTYPE)
        data.flags.writeable = False  # this frame's own array: PointCloud keeps it without a copy
        return PointCloud(data, t)

    def _signal(self, sc: Scatterers, mount: Mount) -> dict[str, np.ndarray]:
        p = self.processing
        rd, power = range_doppler_power(self.sensor, sc, self.link, self.rng, sensor_z=mount.z, window=p.window)
        cfar = ca_cfar_2d if p.cfar == "ca" else os_cfar_2d
        mask, noise, _ = cfar(power, guard=p.guard, train=p.train, pfa=p.pfa, n_integrated=self.sensor.n_virtual)
        det = dsp.detections_from_peaks(power, mask, noise, rd, self.sensor, method=p.azimuth_method,
                                        n_fft=p.azimuth_fft, order=p.burg_order, peaks=p.peaks)
        inside = np.abs(det["azimuth"]) <= self.sensor.fov_half_rad
        det = {"range": det["range"][inside], "azimuth": det["azimuth"][inside],
               "doppler": det["doppler"][inside], "snr": det["snr_db"][inside], "power_db": det["power_db"][inside]}
        det.update(_labels(det, sc, self.sensor, self.link, mount.z))
        return det


def _strongest(det: dict[str, np.ndarray], n: int | None) -> dict[str, np.ndarray]:
    """The n most powerful detections (a series radar's output list), in their original order."""
    if n is None or len(det["power_db"]) <= n:
        return det
    keep = np.sort(np.argsort(-det["power_db"], kind="stable")[:n])
    return {k: v[keep] for k, v in det.items()}


def _labels(det: dict[str, np.ndarray], sc: Scatterers, sensor: RadarSensor, link: LinkBudget,
            sensor_z: float) -> dict[str, np.ndarray]:
    """Ground truth of each detection: the scatterer contributing most at its (range, Doppler, azimuth)."""
    n = len(det["range"])
    out = {"object_id": np.full(n, -1, np.int32), "part": np.full(n, int(Part.CLUTTER), np.int8),
           "wheel_index": np.full(n, -1, np.int8)}
    if n == 0 or len(sc) == 0:
        out["rcs"] = rcs_estimate(det["snr"], det["range"], det["azimuth"], sensor, link)
        return out
    # a rotating wheel point sweeps range and Doppler during the CPI: use its interval over the frame (the
    # middle instant first: the azimuth and the radar equation's range are taken there)
    tk = np.linspace(0.0, sensor.cpi_s, 9)[[4, 0, 1, 2, 3, 5, 6, 7, 8]]
    with compiled_calls():
        r_k, xs, ys, v_k = kernels.kinematics(*sc.motion_arrays(), tk, float(sensor_z))
        az = np.arctan2(ys, xs)
        amp = link.amplitude(sensor, sc.amplitude, r_k[:, 0], az)
        best, explained = kernels.label_detections(
            *(np.asarray(det[k], np.float64) for k in ("range", "doppler", "azimuth")), r_k, v_k, az,
            np.log(np.maximum(amp, 1e-30)).astype(np.float32), float(sensor.range_resolution_m),
            float(sensor.doppler_resolution_mps), float(sensor.beamwidth_rad),
            float(sensor.max_unambiguous_velocity_mps))
    # a detection is explained by a scatterer if that one lies within ~2 cells in range and Doppler
    out["object_id"] = np.where(explained, sc.object_id[best], -1).astype(np.int32)
    out["part"] = np.where(explained, sc.part[best], int(Part.CLUTTER)).astype(np.int8)
    out["wheel_index"] = np.where(explained, sc.wheel_index[best], -1).astype(np.int8)
    out["rcs"] = rcs_estimate(det["snr"], det["range"], det["azimuth"], sensor, link)
    return out


def _fuse(det: dict[str, np.ndarray], m: Mount, index: int) -> np.ndarray:
    """One sensor's detections as PointCloud records in the set-up's frame (`kernels.fused_points`)."""
    with compiled_calls():
        floats = (np.asarray(det[k], np.float64) for k in ("range", "azimuth", "doppler", "rcs", "snr"))
        return kernels.fused_points(*floats, np.asarray(det["object_id"], np.int32), np.asarray(det["part"], np.int8),
                                    np.asarray(det["wheel_index"], np.int8), float(m.x), float(m.y),
                                    math.cos(m.yaw), math.sin(m.yaw), int(index))
