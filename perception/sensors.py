"""Radar sensor presets. Derived quantities are computed from the parameters, never typed twice.

Sources: ../shared/REFERENCE.md (paper section II, INRAS RadarLog, series SRR data sheet).
[EST] marks estimates that stay configurable (`dataclasses.replace`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

SPEED_OF_LIGHT = 299_792_458.0  # m/s


# radar models: "signal" (chirps, FFTs, CFAR) or "detection" (detections drawn from the link budget)
FIDELITIES = ("signal", "detection")

@dataclass(frozen=True)
class Mount:
    """Sensor pose in the sensor set-up's fusion frame (x forward, y left, yaw CCW)."""

    x: float  # m
    y: float  # m
    yaw: float  # rad, boresight direction
    z: float = 0.5  # m above the road


@dataclass(frozen=True)
class RadarSensor:
    """An FMCW chirp-sequence radar set-up (one or several identical sensors, fused)."""

    name: str
    start_frequency_hz: float
    bandwidth_hz: float
    n_samples: int  # complex samples per chirp
    sample_rate_hz: float
    n_chirps: int
    chirp_repetition_s: float
    n_tx: int
    n_rx: int
    fov_half_deg: float  # per sensor, around its boresight
    azimuth_accuracy_deg: float
    mounts: tuple[Mount, ...]
    # Fusion-frame origin from the ego box centre, as fractions of the ego
    # length plus a metric offset (RDL: front bumper; SRR: rear axle).
    origin_length_fraction: float
    origin_offset_m: float
    cycle_time_s_override: float | None = None  # measurement cycle when longer than one CPI

    def __post_init__(self) -> None:
        for field in ("bandwidth_hz", "sample_rate_hz", "chirp_repetition_s", "start_frequency_hz"):
            if not getattr(self, field) > 0:
                raise ValueError(f"{field} must be > 0, got {getattr(self, field)}")
        for field in ("n_samples", "n_chirps", "n_tx", "n_rx"):
            if int(getattr(self, field)) < 1:
                raise ValueError(f"{field} must be >= 1, got {getattr(self, field)}")
        if not 0 < self.fov_half_deg <= 180:
            raise ValueError(f"fov_half_deg must be in (0, 180], got {self.fov_half_deg}")
        if isinstance(self.mounts, (str, bytes)) or not isinstance(self.mounts, Iterable):
            raise TypeError(f"mounts must be a sequence of Mount, got {type(self.mounts).__name__}")
        # a tuple: a list changed later would leave the simulator's per-sensor caches stale
        object.__setattr__(self, "mounts", tuple(self.mounts))
        if not self.mounts:
            raise ValueError("mounts must name at least one sensor pose")
        if not all(isinstance(m, Mount) for m in self.mounts):
            raise TypeError("mounts must be a sequence of Mount")

    # --- derived quantities ---
    @property
    def carrier_hz(self) -> float:
        """Centre frequency of the sweep."""
        return self.start_frequency_hz + 0.5 * self.bandwidth_hz

    @property
    def wavelength_m(self) -> float:
        return SPEED_OF_LIGHT / self.carrier_hz

    @property
    def chirp_duration_s(self) -> float:
        return self.n_samples / self.sample_rate_hz

    @property
    def slope_hz_per_s(self) -> float:
        return self.bandwidth_hz / self.chirp_duration_s

    @property
    def range_resolution_m(self) -> float:
        return SPEED_OF_LIGHT / (2.0 * self.bandwidth_hz)

    @property
    def max_range_m(self) -> float:
        """Complex sampling: the IF band [0, fs) maps to [0, fs c / 2S)."""
        return self.sample_rate_hz * SPEED_OF_LIGHT / (2.0 * self.slope_hz_per_s)

    @property
    def cpi_s(self) -> float:
        return self.n_chirps * self.chirp_repetition_s

    @property
    def cycle_time_s(self) -> float:
        """Time between two frames: the policy step of the environment."""
        return self.cycle_time_s_override if self.cycle_time_s_override is not None else self.cpi_s

    @property
    def doppler_resolution_mps(self) -> float:
        return self.wavelength_m / (2.0 * self.n_chirps * self.chirp_repetition_s)

    @property
    def max_unambiguous_velocity_mps(self) -> float:
        return self.wavelength_m / (4.0 * self.chirp_repetition_s)

    @property
    def n_virtual(self) -> int:
        return self.n_tx * self.n_rx

    @property
    def beamwidth_rad(self) -> float:
        """-3 dB beamwidth of a lambda/2 uniform linear virtual array at boresight (~0.886 lambda / aperture)."""
        return 0.886 * 2.0 / self.n_virtual

    @property
    def fov_half_rad(self) -> float:
        return math.radians(self.fov_half_deg)

    def frame_origin_x(self, ego_length: float) -> float:
        """x of the fusion-frame origin relative to the ego box centre."""
        return self.origin_length_fraction * ego_length + self.origin_offset_m


RDL = RadarSensor(
    name="rdl",
    start_frequency_hz=76.0e9,
    bandwidth_hz=1.5e9,
    n_samples=256,
    sample_rate_hz=5.0e6,
    n_chirps=512,
    chirp_repetition_s=60e-6,
    n_tx=1,
    n_rx=16,
    fov_half_deg=60.0,  # [EST] usable field of view of the 16-element ULA
    azimuth_accuracy_deg=0.12,
    mounts=(Mount(0.0, 0.0, 0.0, z=0.3),),
    origin_length_fraction=0.5,  # front bumper centre
    origin_offset_m=0.0,
)

# Four corner sensors fused into the rear-axle frame; pose values [EST] for a
# 4.5 m x 1.8 m car with 0.9 m overhangs.
_SRR_FRONT_X, _SRR_REAR_X, _SRR_HALF_Y = 3.6, -0.9, 0.8
SRR = RadarSensor(
    name="srr",
    start_frequency_hz=77.0e9 - 0.5 * 238e6,
    bandwidth_hz=238e6,  # 0.63 m range resolution
    n_samples=160,  # [EST] ~100 m max range
    sample_rate_hz=16e6,  # [EST]
    n_chirps=1770,  # [EST] with 11.7 us: 0.094 m/s resolution, +-300 km/h
    chirp_repetition_s=11.7e-6,  # [EST]
    n_tx=2,  # [EST]
    n_rx=4,  # [EST]
    fov_half_deg=90.0,
    azimuth_accuracy_deg=1.3,
    mounts=(
        Mount(_SRR_FRONT_X, _SRR_HALF_Y, math.radians(45.0)),
        Mount(_SRR_FRONT_X, -_SRR_HALF_Y, math.radians(-45.0)),
        Mount(_SRR_REAR_X, _SRR_HALF_Y, math.radians(135.0)),
        Mount(_SRR_REAR_X, -_SRR_HALF_Y, math.radians(-135.0)),
    ),
    origin_length_fraction=-0.5,  # rear bumper ...
    origin_offset_m=0.9,  # ... plus the rear overhang: the rear axle
    cycle_time_s_override=0.050,
)

SENSORS: dict[str, RadarSensor] = {"rdl": RDL, "srr": SRR}


def get_sensor(name: str) -> RadarSensor:
    try:
        return SENSORS[name]
    except KeyError:
        raise ValueError(f"unknown sensor {name!r}; known: {sorted(SENSORS)}") from None
