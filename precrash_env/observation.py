"""Observations: fixed-size vectors the policy sees ("objects", the default, or "pointcloud").

Layout (float32), K = observation["max_objects"] rows of 11 features, then 4 ego features:
  per object k (sorted by estimated TTC, then distance; absent rows are all zero):
    0 present (0/1)      1 x (m)     2 y (m)      3 vx (m/s)  4 vy (m/s)
    5 cos heading        6 sin heading            7 length (m) 8 width (m)
    9 score (0-1)        10 estimated TTC (s; ttc_max_s when no contact is predicted)
  ego: ego speed (m/s), reversible on (0/1), reversible readiness (0-1), irreversible fired (0/1)
Positions and velocities (relative to the ego) are in the sensor fusion frame
(RDL: front bumper centre; SRR: rear axle), x forward, y left, clipped to the box bounds.

"pointcloud": observation["max_points"] = P rows of 8 features, then the same 4 ego features:
  0 mask (1 = a detection)  1 x (m)  2 y (m)  3 range (m)  4 azimuth (rad)  5 Doppler (m/s)
  6 RCS (dBsm)  7 SNR (dB); the P nearest detections of the radar frame, padded with zeros.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from gymnasium import spaces

from perception.types import ObjectEstimate, PointCloud
from precrash_env.collision import time_to_collision

POINT_FEATURES = ("mask", "x", "y", "range", "azimuth", "doppler", "rcs", "snr")
OBJECT_FEATURES = ("present", "x", "y", "vx", "vy", "cos_h", "sin_h", "length", "width", "score", "ttc")
EGO_FEATURES = ("ego_speed", "reversible_on", "reversible_readiness", "irreversible_fired")


@dataclass(frozen=True)
class ObservationConfig:
    type: str = "objects"  # or "pointcloud"
    max_objects: int = 4
    max_points: int = 256
    range_m: float = 100.0
    max_speed_mps: float = 60.0
    ttc_max_s: float = 10.0

    def __post_init__(self) -> None:
        if self.type not in ("objects", "pointcloud"):
            raise ValueError(f"observation['type'] must be 'objects' or 'pointcloud', got {self.type!r}")
        if not (isinstance(self.max_points, int) and 1 <= self.max_points <= 8192):
            raise ValueError(f"observation['max_points'] must be an int in [1, 8192], got {self.max_points!r}")
        if not (isinstance(self.max_objects, int) and 1 <= self.max_objects <= 64):
            raise ValueError(f"observation['max_objects'] must be an int in [1, 64], got {self.max_objects!r}")
        for name in ("range_m", "max_speed_mps", "ttc_max_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"observation[{name!r}] must be a finite number > 0, got {v!r}")

    @property
    def size(self) -> int:
        if self.type == "pointcloud":
            return self.max_points * len(POINT_FEATURES) + len(EGO_FEATURES)
        return self.max_objects * len(OBJECT_FEATURES) + len(EGO_FEATURES)


def observation_space(cfg: ObservationConfig) -> spaces.Box:
    r, v, t = cfg.range_m, cfg.max_speed_mps, cfg.ttc_max_s
    if cfg.type == "pointcloud":
        lo = [0, -r, -r, 0, -math.pi, -v, -60, -20] * cfg.max_points + [0, 0, 0, 0]
        hi = [1, r, r, r, math.pi, v, 60, 120] * cfg.max_points + [v, 1, 1, 1]
        return spaces.Box(np.array(lo, dtype=np.float32), np.array(hi, dtype=np.float32), dtype=np.float32)
    lo_obj = [0, -r, -r, -v, -v, -1, -1, 0, 0, 0, 0]
    hi_obj = [1, r, r, v, v, 1, 1, 20, 5, 1, t]
    low = np.array(lo_obj * cfg.max_objects + [0, 0, 0, 0], dtype=np.float32)
    high = np.array(hi_obj * cfg.max_objects + [v, 1, 1, 1], dtype=np.float32)
    return spaces.Box(low, high, dtype=np.float32)


def estimated_ttc(estimates: list[ObjectEstimate], ego_box: np.ndarray) -> np.ndarray:
    """Box-based TTC of each estimate against the ego box (sensor frame, ego static, relative velocities)."""
    if not estimates:
        return np.zeros(0)
    boxes = np.array([[e.x, e.y, e.heading, e.length, e.width] for e in estimates])
    vel = np.array([[e.vx, e.vy] for e in estimates])
    return time_to_collision(ego_box, np.zeros(2), boxes, vel)


def build_observation(
    cfg: ObservationConfig,
    space: spaces.Box,
    estimates: list[ObjectEstimate],
    ego_box: np.ndarray,
    ego_speed: float,
    actuators: tuple[float, float, float],
) -> tuple[np.ndarray, np.ndarray]:
    """Observation vector and the estimated TTC of each estimate (unsorted, inf = none)."""
    obs = np.zeros(cfg.size, dtype=np.float32)
    ttc = estimated_ttc(estimates, ego_box)
    if estimates:
        dist = np.array([math.hypot(e.x - ego_box[0], e.y - ego_box[1]) for e in estimates])
        order = np.lexsort((dist, ttc))[: cfg.max_objects]
        nf = len(OBJECT_FEATURES)
        for row, i in enumerate(order):
            e = estimates[i]
            obs[row * nf:(row + 1) * nf] = (
                1.0, e.x, e.y, e.vx, e.vy, math.cos(e.heading), math.sin(e.heading),
                e.length, e.width, e.score, min(ttc[i], cfg.ttc_max_s),
            )
    obs[-4:] = (ego_speed, *actuators)
    np.clip(obs, space.low, space.high, out=obs)
    return obs, ttc


def build_pointcloud_observation(cfg: ObservationConfig, space: spaces.Box, pc: PointCloud, ego_speed: float,
                                 actuators: tuple[float, float, float]) -> np.ndarray:
    """The P nearest detections as rows of POINT_FEATURES, zero-padded, then the ego features."""
    obs = np.zeros(cfg.size, dtype=np.float32)
    if len(pc):
        idx = np.argsort(pc.range, kind="stable")[: cfg.max_points]
        rows = np.stack([np.ones(len(idx)), pc.x[idx], pc.y[idx], pc.range[idx], pc.azimuth[idx],
                         pc.doppler[idx], pc.rcs[idx], pc.snr[idx]], axis=1)
        obs[: rows.size] = rows.reshape(-1)
    obs[-4:] = (ego_speed, *actuators)
    np.clip(obs, space.low, space.high, out=obs)
    return obs
