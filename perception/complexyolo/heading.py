"""Heading direction from the Doppler of the detections inside a box (180-degree flip fix).

The network's E-RPN heading is axial in practice: a car's BEV footprint looks nearly the
same from front and back, so the detector sometimes answers heading + pi. A moving car's
heading agrees with its direction of motion, and the radar measures that motion: every
detection i of a rigid body moving at (vx, vy) relative to the sensor has the Doppler
(positive receding)

    d_i = vx cos(phi_i) + vy sin(phi_i),

phi_i the line of sight (azimuth plus the detecting sensor's mount yaw,
`perception.microdoppler.line_of_sight_angle`). Wheel detections spread between 0 and
twice the body's radial velocity, so on average they agree with it and an ordinary least
squares fit stays unbiased enough for the sign test below.

`box_velocities` fits (vx, vy) per box by least squares on the detections inside the box
(plus `BOX_MARGIN_M`), all boxes at once from the 2 x 2 normal equations (a small ridge
keeps them solvable when the angular spread is tiny). `resolve_heading` then projects the
fit on the heading's unit vector u, s = v . u, with standard error
se = sigma sqrt(u^T (A^T A)^-1 u), and turns the heading by pi only when all of

1. s < -max(min_speed, z * se): the box clearly moves against its heading;
2. |v| <= max_speed: the fit is plausible. On recorded RDL frames the tangential part of the
   fit is sometimes far off (|v| of 20-30 m/s for a 5.6 m/s car in a swerve, with small
   residuals), which would flip correct headings;
3. where the radial direction is informative, |cos(h - phi_bar)| >= min_radial (phi_bar the
   mean line of sight of the box's detections), the mean Doppler agrees:
   mean(d) / cos(h - phi_bar) < -min_speed. The mean Doppler is the robust part of the
   measurement; the tangential part only decides for motion across the line of sight. For a car
   beside the sensor, whose visible end spans few lines of sight, the tangential part of the fit
   can be off by several m/s with small residuals: the mean Doppler has the last word down to
   |cos| = 0.2 (78 deg between the heading and the line of sight).

Boxes with fewer than `min_points` detections, stationary boxes and ambiguous fits keep
the network's heading. Measured on 12 held-out signal-fidelity runs with an intermediate
DIL-3 small model (epoch 27): heading RMSE 37.4 deg (network, 4.6 % flips, mostly passing
cars) -> 17.9 deg (rule 1 alone) -> 11.5 deg (rules 1-3, 0.5 % flips); the shipped model
on all 30 runs: 19.2 -> 11.4 deg.

Assumption: the fitted velocity is relative to the sensor, which equals the object's
velocity for a stationary sensor (the paper's RDL set-up). For a moving sensor pass its
velocity in the sensor frame as `sensor_velocity`: the object's velocity over ground is
the fit plus that velocity (rotation of the sensor neglected), or first turn the cloud's
Doppler into Doppler over ground with `ego_compensated`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from perception.complexyolo.velocity import (
    BOX_MARGIN_M,
    check_settings,
    points_in_boxes,
    snr_weights,
)
from perception.microdoppler import line_of_sight_angle
from perception.sensors import RadarSensor
from perception.types import PointCloud

__all__ = ["HeadingConfig", "HeadingRefinement", "box_velocities", "ego_compensated", "ego_compensated_frames",
           "refine_headings", "resolve_heading"]

_RIDGE = 1e-6  # regularises A^T A (per detection count) when the angular spread is ~0
_ANNEAL = 4.0  # the biweight's scale shrinks from 4 x tukey_mps to tukey_mps: a prior heading some degrees off
# puts the body's detections tenths of a m/s off the starting profile, outside the final scale


class HeadingConfig:
    """Parameters of `resolve_heading`.

    min_speed: m/s, the projected speed must exceed it (against the heading) to flip;
    z: how many standard errors the projected speed must clear;
    min_points: detections a box needs for a fit;
    sigma_floor: m/s, lower bound of the residual standard deviation (a perfect fit on a
    few points must not look infinitely certain);
    max_speed: m/s, fits faster than this are not trusted (default 20 m/s = 72 km/h, above
    the target speeds of the paper catalogues);
    min_radial: |cos(heading - mean line of sight)| from which the mean Doppler must agree (0.2, chosen on
    the validation runs of the training recordings: with 0.5 two of the shipped weights' three flips there
    were wrong, cars beside the sensor whose fit's tangential part was far off; heading RMSE 5.14 -> 3.13
    deg, the same from 0.1 to 0.25).
    """

    __slots__ = ("max_speed", "min_points", "min_radial", "min_speed", "sigma_floor", "z")

    def __init__(self, min_speed: float = 0.5, z: float = 2.0, min_points: int = 3, sigma_floor: float = 0.1,
                 max_speed: float = 20.0, min_radial: float = 0.2) -> None:
        for name, v in (("min_speed", min_speed), ("z", z), ("sigma_floor", sigma_floor), ("max_speed", max_speed)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
        if not (isinstance(min_points, (int, np.integer)) and min_points >= 2):
            raise ValueError(f"min_points must be an integer >= 2, got {min_points!r}")
        if not (isinstance(min_radial, (int, float)) and 0.0 <= min_radial <= 1.0):
            raise ValueError(f"min_radial must be in [0, 1], got {min_radial!r}")
        self.min_speed, self.z, self.min_points, self.sigma_floor = float(min_speed), float(z), int(min_points), float(sigma_floor)
        self.max_speed, self.min_radial = float(max_speed), float(min_radial)


def box_velocities(pc: PointCloud, boxes: np.ndarray, sensor: RadarSensor | None = None,
                   margin: float = BOX_MARGIN_M, sigma_floor: float = 0.1
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares velocity relative to the sensor of the detections inside each box.

    Args:
        pc: the frame (sensor / fusion frame; `pc.sensor` selects the mount yaw when
            `sensor` is given).
        boxes: (K, 5) x, y, length, width, heading (m, rad).
        sensor: the set-up for multi-sensor clouds; None for one radar.

    Returns:
        velocity (K, 2) m/s, covariance (K, 2, 2) (m/s)^2, count (K,) detections used,
        residual sigma (K,) m/s. Boxes with fewer than 2 detections get velocity 0 and an
        infinite covariance.
    """
    v, cov, n, sigma, _md, _phi = _fit(pc, boxes, sensor, margin, sigma_floor)
    return v, cov, n, sigma


def _fit(pc, boxes, sensor, margin, sigma_floor):
    """`box_velocities` plus the mean Doppler (K,) and the mean line of sight (K,) rad."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 5)
    k = b.shape[0]
    if k == 0 or len(pc) == 0:
        return (np.zeros((k, 2)), np.full((k, 2, 2), np.inf), np.zeros(k, dtype=np.int64), np.full(k, np.inf),
                np.zeros(k), np.zeros(k))
    w = points_in_boxes(pc, b, margin).astype(np.float64)  # (K, N)
    phi = line_of_sight_angle(pc, sensor)
    c, s, d = np.cos(phi), np.sin(phi), np.asarray(pc.doppler, dtype=np.float64)
    n = w.sum(1)
    a11, a12, a22 = w @ (c * c), w @ (c * s), w @ (s * s)
    b1, b2 = w @ (d * c), w @ (d * s)
    ridge = _RIDGE * np.maximum(n, 1.0)
    a11, a22 = a11 + ridge, a22 + ridge
    det = a11 * a22 - a12 * a12
    ok = (n >= 2) & (det > 0)
    inv = np.zeros((k, 2, 2))
    safe = np.where(ok, det, 1.0)
    inv[:, 0, 0], inv[:, 1, 1] = a22 / safe, a11 / safe
    inv[:, 0, 1] = inv[:, 1, 0] = -a12 / safe
    v = np.einsum("kij,kj->ki", inv, np.stack([b1, b2], 1))
    resid = d[None, :] - v[:, 0:1] * c[None, :] - v[:, 1:2] * s[None, :]
    dof = np.maximum(n - 2, 1.0)
    sigma = np.maximum(np.sqrt((w * resid ** 2).sum(1) / dof), sigma_floor)
    cov = inv * (sigma ** 2)[:, None, None]
    v[~ok] = 0.0
    cov[~ok] = np.inf
    sigma[~ok] = np.inf
    mean_d = (w @ d) / np.maximum(n, 1.0)
    mean_phi = np.arctan2(w @ s, w @ c)
    return v, cov, n.astype(np.int64), sigma, mean_d, mean_phi


def resolve_heading(pc: PointCloud, boxes: np.ndarray, sensor: RadarSensor | None = None,
                    config: HeadingConfig | None = None,
                    sensor_velocity: tuple[float, float] = (0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Boxes (K, 5) with each heading turned by pi where the box clearly moves against it.

    `sensor_velocity` (m/s, sensor frame) is added to the fitted relative velocity (zero:
    stationary sensor). Returns (boxes copy, flipped (K,) bool).
    """
    cfg = config or HeadingConfig()
    b = np.array(boxes, dtype=np.float64).reshape(-1, 5)
    if b.shape[0] == 0:
        return b, np.zeros(0, dtype=bool)
    v, cov, n, _sigma, mean_d, mean_phi = _fit(pc, b, sensor, BOX_MARGIN_M, cfg.sigma_floor)
    ego = np.asarray(sensor_velocity, dtype=np.float64)
    v = v + ego[None, :]
    mean_d = mean_d + ego[0] * np.cos(mean_phi) + ego[1] * np.sin(mean_phi)
    u = np.stack([np.cos(b[:, 4]), np.sin(b[:, 4])], 1)
    along = (v * u).sum(1)
    var = np.einsum("ki,kij,kj->k", u, np.where(np.isfinite(cov), cov, 0.0), u)
    se = np.sqrt(np.maximum(var, 0.0))
    fitted = (n >= cfg.min_points) & np.isfinite(cov).all((1, 2))
    plausible = np.hypot(v[:, 0], v[:, 1]) <= cfg.max_speed
    c = np.cos(b[:, 4] - mean_phi)
    radial = np.abs(c) >= max(cfg.min_radial, 1e-9)
    radial_agrees = mean_d / np.where(radial, c, 1.0) < -cfg.min_speed
    flip = (fitted & plausible & (along < -np.maximum(cfg.min_speed, cfg.z * se))
            & np.where(radial, radial_agrees, True))
    b[flip, 4] = np.arctan2(np.sin(b[flip, 4] + math.pi), np.cos(b[flip, 4] + math.pi))
    return b, flip


@dataclass(frozen=True)
class HeadingRefinement:
    """Parameters of `refine_headings`.

    tukey_mps: m/s, residual scale of the biweight (body detections fit their velocity profile within
    ~2 RDL Doppler cells; the wheels' micro-Doppler falls outside and gets weight 0);
    iterations: reweighted least-squares steps; min_inliers: detections within `tukey_mps` of the fit
    it needs; min_speed: m/s, slower fits carry no direction; network_sigma_deg: the network heading's
    assumed standard error, which weighs it against the fit's; gate_deg: fits further than this from
    the network heading are not used (yawing cars, wheel-dominated fits). Defaults chosen on the
    validation runs of the training recordings (sigma_net 2 / 3 / 4 deg with a 20-deg gate: heading RMSE
    6.40 -> 5.78 / 5.84 / 5.95 deg; gates of 15 / 25 deg: 5.95 / 5.84 with sigma_net 2)."""

    tukey_mps: float = 0.15
    iterations: int = 10
    min_inliers: int = 5
    min_speed: float = 1.0
    network_sigma_deg: float = 2.0
    gate_deg: float = 20.0

    def __post_init__(self) -> None:
        check_settings(self, positive=("tukey_mps", "min_speed", "network_sigma_deg", "gate_deg"),
                       counts=("iterations", "min_inliers"))


def refine_headings(pc: PointCloud, boxes: np.ndarray, speeds: np.ndarray, sensor: RadarSensor | None = None,
                    config: HeadingRefinement | None = None) -> np.ndarray:
    """Boxes (K, 5) with each heading moved towards the direction of the chassis's velocity.

    The rigid body's detections satisfy d_i = vx cos(phi_i) + vy sin(phi_i) exactly (module
    docstring); the wheels do not. Per box, a Tukey-biweight fit of (vx, vy), SNR-weighted, starts at
    speeds[k] (m/s along the heading, e.g. `velocity.refine_speeds`) times the heading's unit vector,
    so it locks on the body's profile, not on a wheel's. Its direction h_v (turned by pi where the
    speed is negative) has the standard error sigma_v = sqrt(n^T C n) / |v| (C the inliers' least-squares
    covariance, n normal to v). Where |v| >= min_speed and h_v lies within the gate, the heading becomes
    the inverse-variance mean of the two: h + wrap(h_v - h) / (1 + sigma_v^2 / sigma_net^2) (C is that of
    the unweighted inliers, an approximation of the weighted fit's). Boxes with fewer than `min_inliers`
    body detections or without a finite speed keep their heading. The fit is the velocity relative to
    the sensor; a heading follows the velocity over ground, so for a moving sensor pass the Doppler
    over ground (`ego_compensated`). `config` None: `HeadingRefinement()`."""
    b = np.array(boxes, dtype=np.float64).reshape(-1, 5)
    s0 = np.asarray(speeds, dtype=np.float64).reshape(-1)
    if s0.shape != (b.shape[0],):
        raise ValueError(f"speeds must have one value per box ({b.shape[0]},), got shape {s0.shape}")
    if not b.shape[0] or len(pc) == 0:
        return b
    cfg = HeadingRefinement() if config is None else config
    if not isinstance(cfg, HeadingRefinement):
        raise TypeError(f"config must be a HeadingRefinement or None, got {type(cfg).__name__}")
    inside = points_in_boxes(pc, b, BOX_MARGIN_M)
    phi = line_of_sight_angle(pc, sensor)
    a_all = np.stack([np.cos(phi), np.sin(phi)], 1)
    d_all = np.asarray(pc.doppler, dtype=np.float64)
    snr = np.asarray(pc.snr, dtype=np.float64)
    var_net = math.radians(cfg.network_sigma_deg) ** 2
    for k in np.flatnonzero((inside.sum(1) >= cfg.min_inliers) & np.isfinite(s0)):
        a, d, w0 = a_all[inside[k]], d_all[inside[k]], snr_weights(snr[inside[k]])
        w0 = np.where(np.isfinite(d), w0, 0.0)
        d = np.where(np.isfinite(d), d, 0.0)
        v = s0[k] * np.array([math.cos(b[k, 4]), math.sin(b[k, 4])])
        for scale in cfg.tukey_mps * _ANNEAL ** np.linspace(1.0, 0.0, cfg.iterations):
            u = (d - a @ v) / scale
            w = w0 * np.where(np.abs(u) < 1.0, (1.0 - u * u) ** 2, 0.0)
            if np.count_nonzero(w) < cfg.min_inliers:
                break
            v = np.linalg.solve(a.T @ (a * w[:, None]) + _RIDGE * w.sum() * np.eye(2), a.T @ (w * d))
        r = d - a @ v
        inl = (np.abs(r) < cfg.tukey_mps) & (w0 > 0)
        speed = math.hypot(v[0], v[1])
        if inl.sum() < cfg.min_inliers or speed < cfg.min_speed:
            continue
        ai = a[inl]
        normal = ai.T @ ai
        if np.linalg.det(normal) <= 0:
            continue
        sigma = max(float(np.sqrt(np.mean(r[inl] ** 2))), 0.02)  # floor: a few exact points are not certainty
        cov = sigma ** 2 * np.linalg.inv(normal)
        hv = math.atan2(v[1], v[0]) + (math.pi if s0[k] < 0 else 0.0)
        n = np.array([-v[1], v[0]]) / speed
        var_v = float(n @ cov @ n) / speed ** 2
        dh = (hv - b[k, 4] + math.pi) % (2 * math.pi) - math.pi
        if abs(dh) <= math.radians(cfg.gate_deg):
            h = b[k, 4] + dh * var_net / (var_net + var_v)
            b[k, 4] = (h + math.pi) % (2 * math.pi) - math.pi
    return b


def ego_compensated(pc: PointCloud, sensor_velocity: tuple[float, float], sensor: RadarSensor | None = None
                    ) -> PointCloud:
    """`pc` with each Doppler turned into the radial velocity over ground:
    d + vx cos(phi) + vy sin(phi), (vx, vy) the sensor's velocity over ground (m/s, sensor
    frame), phi the line of sight. A static point then has Doppler 0, as for the standing
    sensor of the training data (rotation of the sensor neglected)."""
    v = np.asarray(sensor_velocity, dtype=np.float64).reshape(-1)
    if v.shape != (2,) or not np.all(np.isfinite(v)):
        raise ValueError(f"sensor_velocity must be two finite numbers (vx, vy) in m/s, got {sensor_velocity!r}")
    if len(pc) == 0 or not v.any():
        return pc
    phi = line_of_sight_angle(pc, sensor)
    d = pc.data.copy()
    d["doppler"] = d["doppler"] + v[0] * np.cos(phi) + v[1] * np.sin(phi)
    return PointCloud(d, pc.t)


def ego_compensated_frames(pcs: list[PointCloud], ego_motion: np.ndarray | None,
                           sensor: RadarSensor | None = None) -> list[PointCloud]:
    """`ego_compensated` of each frame with its row of `ego_motion` ((n_frames, 3) vx, vy m/s, yaw
    rate rad/s, as `Run.ego_motion`; None: a standing sensor, the frames as they are)."""
    if ego_motion is None:
        return list(pcs)
    ego = np.asarray(ego_motion, dtype=np.float64)
    if ego.shape != (len(pcs), 3):
        raise ValueError(f"ego_motion must be None or an (n_frames, 3) = ({len(pcs)}, 3) array, got shape {ego.shape}")
    return [ego_compensated(pc, (float(e[0]), float(e[1])), sensor) for pc, e in zip(pcs, ego)]
