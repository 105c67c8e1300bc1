"""Core data types shared by every module: one home each.

Conventions (DESIGN.md): SI units, ISO 8855 frames (x forward, y left, yaw
counter-clockwise), Doppler positive when the target recedes, azimuth positive
to the left.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import Protocol, Sequence, runtime_checkable

import numpy as np


class Part(IntEnum):
    """Ground-truth origin of a detection; `UNKNOWN` for real (unlabelled) data."""

    UNKNOWN = -1
    BODY = 0
    WHEEL = 1
    GHOST = 2
    CLUTTER = 3


POINT_DTYPE = np.dtype(
    [
        ("x", np.float64),  # m, sensor frame
        ("y", np.float64),  # m
        ("range", np.float64),  # m, from the detecting sensor
        ("azimuth", np.float64),  # rad, positive to the left, in the detecting sensor's frame
        ("doppler", np.float64),  # m/s, positive receding, seen by the detecting sensor
        ("rcs", np.float64),  # dBsm
        ("snr", np.float64),  # dB
        ("object_id", np.int32),  # -1: unknown / none
        ("part", np.int8),  # Part code
        ("wheel_index", np.int8),  # 0..3 for wheel detections, -1 otherwise
        ("sensor", np.int8),  # index of the detecting sensor of the set-up (its mount)
    ]
)

_MEASURED = ("x", "y", "range", "azimuth", "doppler", "rcs", "snr")
MAX_ABS_MEASURED = 1e6  # m, m/s, dB, rad: no radar measures more; float32 overflows near 3.4e38
_LABEL_DEFAULTS = {"object_id": -1, "part": int(Part.UNKNOWN), "wheel_index": -1, "sensor": 0}


class PointCloud:
    """One radar frame of detections: a read-only numpy structured array.

    Fields are read as attributes (`pc.range`, `pc.doppler`, ...); `len(pc)` is
    the number of detections. Label fields are -1 where unknown.
    """

    __slots__ = ("_data", "t")

    def __init__(self, data: np.ndarray, t: float = 0.0) -> None:
        if not isinstance(data, np.ndarray) or data.dtype != POINT_DTYPE:
            raise TypeError("data must be a numpy array of dtype perception.types.POINT_DTYPE")
        if data.ndim != 1:
            raise ValueError(f"data must be one-dimensional, got shape {data.shape}")
        data = data.copy() if data.flags.writeable else data
        data.flags.writeable = False
        object.__setattr__(self, "_data", data)
        object.__setattr__(self, "t", float(t))

    @classmethod
    def empty(cls, t: float = 0.0) -> "PointCloud":
        return cls(np.zeros(0, dtype=POINT_DTYPE), t)

    @classmethod
    def from_fields(cls, t: float = 0.0, **fields: Sequence[float]) -> "PointCloud":
        """Build from per-field arrays. Give either (x, y) or (range, azimuth); the other pair is derived."""
        unknown = set(fields) - set(POINT_DTYPE.names)
        if unknown:
            raise ValueError(f"unknown PointCloud fields {sorted(unknown)}; allowed: {list(POINT_DTYPE.names)}")
        arrays = {k: np.asarray(v) for k, v in fields.items()}
        if any(a.ndim != 1 for a in arrays.values()):
            raise ValueError("PointCloud fields must be one-dimensional sequences, one value per detection")
        sizes = {a.shape for a in arrays.values()}
        if len(sizes) > 1:
            raise ValueError(f"all PointCloud fields must have the same shape, got {sorted(sizes)}")
        n = next(iter(arrays.values())).shape[0] if arrays else 0
        if "x" in arrays and "y" in arrays:
            arrays.setdefault("range", np.hypot(arrays["x"], arrays["y"]))
            arrays.setdefault("azimuth", np.arctan2(arrays["y"], arrays["x"]))
        elif "range" in arrays and "azimuth" in arrays:
            arrays.setdefault("x", arrays["range"] * np.cos(arrays["azimuth"]))
            arrays.setdefault("y", arrays["range"] * np.sin(arrays["azimuth"]))
        elif n:
            raise ValueError("a PointCloud needs positions: give (x, y) or (range, azimuth)")
        data = np.zeros(n, dtype=POINT_DTYPE)
        for name, default in _LABEL_DEFAULTS.items():
            data[name] = default
        for name, values in arrays.items():
            data[name] = values
        return cls(data, t)

    @property
    def data(self) -> np.ndarray:
        return self._data

    def __len__(self) -> int:
        return self._data.shape[0]

    def __getattr__(self, name: str) -> np.ndarray:
        if name in POINT_DTYPE.names:
            return self._data[name]
        raise AttributeError(name)

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError("PointCloud is immutable")

    def __getitem__(self, index: object) -> "PointCloud":
        return PointCloud(np.atleast_1d(self._data[index]), self.t)

    def usable(self) -> "PointCloud":
        """The detections whose measured fields (x, y, range, azimuth, Doppler, RCS, SNR) are finite and at
        most `MAX_ABS_MEASURED` in magnitude: what a detector may use (a NaN, or a value that overflows the
        float32 its networks compute in, would reach its image or its estimate). Itself when all are."""
        d = self._data
        ok = np.ones(len(d), dtype=bool)
        for name in _MEASURED:
            ok &= np.abs(d[name]) <= MAX_ABS_MEASURED  # False for NaN too
        return self if ok.all() else PointCloud(d[ok], self.t)

    def __repr__(self) -> str:
        return f"PointCloud(n={len(self)}, t={self.t:.4f})"


@dataclass(frozen=True)
class VehicleState:
    """Ground truth of one rectangular object, box centre, in the frame of the caller."""

    x: float  # m
    y: float  # m
    heading: float  # rad
    speed: float  # m/s, signed along the heading
    length: float  # m
    width: float  # m
    yaw_rate: float = 0.0  # rad/s
    acceleration: float = 0.0  # m/s^2
    object_id: int = 0

    @property
    def vx(self) -> float:
        return self.speed * math.cos(self.heading)

    @property
    def vy(self) -> float:
        return self.speed * math.sin(self.heading)

    def as_dict(self) -> dict[str, float]:
        return {
            "x": self.x,
            "y": self.y,
            "heading": self.heading,
            "speed": self.speed,
            "length": self.length,
            "width": self.width,
        }


@dataclass(frozen=True)
class ObjectEstimate:
    """One perceived object in the sensor frame (box centre).

    `vx, vy` are the object's velocity relative to the sensor, expressed in the
    sensor frame (what radar measures and what a time-to-collision needs);
    `speed` is its speed over ground (the paper's velocity MLP output).
    """

    x: float
    y: float
    vx: float
    vy: float
    heading: float
    length: float
    width: float
    speed: float
    score: float = 1.0
    track_id: int = -1


@runtime_checkable
class Perceiver(Protocol):
    """Anything that turns radar frames into object estimates (detector or tracker)."""

    def reset(self) -> None: ...

    def update(self, pointcloud: PointCloud, t: float) -> list[ObjectEstimate]: ...
