"""Scene model: what a high-resolution radar sees of a car, as point scatterers.

A vehicle becomes
- body scatterers on the edges that face the sensor (self-occlusion), denser
  near the corners, up to `penetration_m` inside the contour (the paper: radar
  penetrates ~0.3 m into the body), with Swerling-1 amplitude fluctuation;
- wheel scatterers on the visible wheels, each rotating in its wheel plane
  (rolling: 0 at the road contact, 2v at the top), so their radial velocity
  spreads over [0, 2v] projected and changes during the coherent interval;
- multipath ghosts: a mirror image behind a reflecting line (guard rail,
  wall) and the target-ego double bounce at about twice the range and twice
  the radial velocity;
plus static clutter. Scatterers hidden behind another object's box are removed.

Frame: the sensor's, x forward (boresight), y left, z up from the road; the
sensor sits at (0, 0, sensor height). All [EST] values are documented,
configurable defaults of `SceneConfig`.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from perception.jit import (
    F8,
    F8_1D,
    F8_1D_C,
    F8_1D_RO,
    F8_2D_C,
    GENERATOR,
    I1_1D,
    I1_1D_C,
    I4_1D,
    I4_1D_C,
    I4_1D_RO,
    I8,
    I8_1D,
    compiled_calls,
    kernel,
    list_of,
)
from perception.memo import by_identity
from perception.types import Part


@dataclass(frozen=True)
class PointTarget:
    """A point scatterer (a corner reflector) in the sensor frame."""

    x: float
    y: float
    vx: float = 0.0
    vy: float = 0.0
    rcs_dbsm: float = 10.0
    object_id: int = 0


@dataclass(frozen=True)
class VehicleTarget:
    """A car: box centre (x, y) in the sensor frame, heading (rad), speed over ground along the heading (m/s)."""

    x: float
    y: float
    heading: float
    speed: float
    length: float = 4.5
    width: float = 1.8
    yaw_rate: float = 0.0
    object_id: int = 0

    def __post_init__(self) -> None:
        for name in ("x", "y", "heading", "speed", "length", "width", "yaw_rate"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"VehicleTarget.{name} must be finite, got {getattr(self, name)!r}")
        if self.length <= 0 or self.width <= 0:
            raise ValueError(f"VehicleTarget length and width must be > 0, got {self.length}, {self.width}")


@dataclass(frozen=True)
class SceneConfig:
    """Scattering model parameters (all [EST] unless noted)."""

    body_points_per_m: float = 30.0  # scatterers per metre of visible contour
    corner_share: float = 0.35  # share of body scatterers concentrated near the corners
    corner_spread_m: float = 0.25  # e-folding distance of the corner concentration
    penetration_m: float = 0.3  # depth of the scattering layer (paper: ~0.3 m)
    body_rcs_dbsm: float = 14.0  # total body RCS of a car, spread over its scatterers (calibrated, see README)
    body_height_m: float = 0.5  # height of the body scattering centres
    wheel_radius_m: float = 0.32
    wheelbase_fraction: float = 0.6  # wheelbase / length
    wheel_inset_m: float = 0.1  # wheel plane inside the body side
    wheel_points: int = 60  # scatterers per visible wheel
    wheel_rcs_dbsm: float = -12.0  # total RCS of one fully visible wheel (calibrated: wheels under 10 % of a car's
    # detections beyond ~15 m, the paper's ~14 m; 5-12 m wheel share ~65 %, the paper's 67 %)
    wheel_arch_attenuation: float = 0.5  # amplitude factor for points in the upper half (inside the arch)
    end_on_wheel_visibility: float = 0.2  # wheel visibility seen from the front or rear
    mirror_line_y: float | None = None  # reflecting line y = const (guard rail / wall); None: no mirror ghosts
    mirror_reflection_db: float = -6.0  # one-way loss of the mirror path
    double_bounce_db: float = -12.0  # extra loss of the target-ego-target double bounce
    double_bounce_points: int = 5  # strongest specular body points that double-bounce
    clutter_density_per_m2: float = 0.002  # static ground clutter scatterers per m^2 of field of view
    clutter_rcs_dbsm: float = -20.0
    clutter_range_m: float = 25.0

    def __post_init__(self) -> None:
        for name in ("body_points_per_m", "penetration_m", "wheel_radius_m", "corner_spread_m", "clutter_range_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"SceneConfig.{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("corner_share", "wheel_arch_attenuation", "end_on_wheel_visibility", "wheelbase_fraction"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"SceneConfig.{name} must be in [0, 1], got {getattr(self, name)!r}")
        if self.wheel_points < 1 or self.double_bounce_points < 0:
            raise ValueError("SceneConfig.wheel_points must be >= 1 and double_bounce_points >= 0")
        if self.clutter_density_per_m2 < 0:
            raise ValueError("SceneConfig.clutter_density_per_m2 must be >= 0")


_FIELDS = ("x", "y", "z", "vx", "vy", "ux", "uy", "rho", "phi0", "omega", "amplitude", "phase")
_MOTION = ("x", "y", "z", "vx", "vy", "ux", "uy", "rho", "phi0", "omega", "path_factor")
# the part codes as plain ints, constants in the kernels
_BODY, _WHEEL, _GHOST, _CLUTTER = int(Part.BODY), int(Part.WHEEL), int(Part.GHOST), int(Part.CLUTTER)


@dataclass(frozen=True)
class Scatterers:
    """N point scatterers. A point's horizontal position at time t is
    (x, y) + (vx, vy) t + (ux, uy) rho cos(phi0 - omega t), its height
    z + rho sin(phi0 - omega t): body points have rho = 0, wheel points rotate
    about their hub (x, y, z) in the vertical plane along (ux, uy).
    `amplitude` is sqrt(RCS / m^2) including path losses; `phase` the initial phase."""

    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    ux: np.ndarray
    uy: np.ndarray
    rho: np.ndarray
    phi0: np.ndarray
    omega: np.ndarray
    amplitude: np.ndarray
    phase: np.ndarray
    object_id: np.ndarray
    part: np.ndarray
    wheel_index: np.ndarray
    path_factor: np.ndarray  # 1 for direct returns, 2 for the double bounce (range and Doppler doubled)

    def __len__(self) -> int:
        return self.x.shape[0]

    def positions(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """x, y, z at times t: shapes (N,) for a scalar t, (N, T) for an array."""
        t = np.asarray(t, dtype=float)
        tt = t[None, :] if t.ndim else t
        col = (lambda a: a[:, None]) if t.ndim else (lambda a: a)
        rot = np.flatnonzero(self.rho)
        if t.ndim == 0 or len(rot) == len(self):
            phi = col(self.phi0) - col(self.omega) * tt
            c = col(self.rho) * np.cos(phi)
            return (col(self.x) + col(self.vx) * tt + col(self.ux) * c,
                    col(self.y) + col(self.vy) * tt + col(self.uy) * c,
                    col(self.z) + col(self.rho) * np.sin(phi))
        # many times, some points fixed to the body: the rotation terms only where rho != 0 (the same
        # values: a body point's rotation term is 0)
        x, y = self.x[:, None] + self.vx[:, None] * tt, self.y[:, None] + self.vy[:, None] * tt
        z = np.repeat(self.z[:, None].astype(float), tt.shape[1], axis=1)
        if len(rot):
            phi = self.phi0[rot, None] - self.omega[rot, None] * tt
            rho = self.rho[rot, None]
            c = rho * np.cos(phi)
            x[rot] += self.ux[rot, None] * c
            y[rot] += self.uy[rot, None] * c
            z[rot] += rho * np.sin(phi)
        return x, y, z

    def velocities(self, t: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Horizontal velocity of every point at time t (m/s)."""
        s = self.rho * self.omega * np.sin(self.phi0 - self.omega * t)
        return self.vx + self.ux * s, self.vy + self.uy * s

    def radial_velocity(self, t: float = 0.0, sensor_z: float = 0.0) -> np.ndarray:
        """Line-of-sight velocity (m/s, positive receding), times the path factor."""
        x, y, z = self.positions(t)
        vx, vy = self.velocities(t)
        r = np.sqrt(x * x + y * y + (z - sensor_z) ** 2)
        return self.path_factor * (x * vx + y * vy) / np.maximum(r, 1e-9)

    def ranges(self, t: np.ndarray | float, sensor_z: float = 0.0) -> np.ndarray:
        """Path range (m): the one-way distance times the path factor."""
        x, y, z = self.positions(t)
        r = np.multiply(x, x, out=x)  # in place: x, y, z are this call's own arrays
        r += np.multiply(y, y, out=y)
        z -= sensor_z
        r += np.multiply(z, z, out=z)
        np.sqrt(r, out=r)
        if np.any(self.path_factor != 1.0):
            r *= self.path_factor[:, None] if np.ndim(t) else self.path_factor
        return r

    def motion_arrays(self) -> tuple[np.ndarray, ...]:
        """The motion model's fields as float64 arrays, in the order the compiled kernels take them
        (`perception.radar.kernels.kinematics`): x, y, z, vx, vy, ux, uy, rho, phi0, omega, path_factor."""
        return tuple(np.asarray(getattr(self, k), np.float64) for k in _MOTION)

    def azimuth(self, t: float = 0.0) -> np.ndarray:
        x, y, _ = self.positions(t)
        return np.arctan2(y, x)

    def as_set(self) -> tuple[np.ndarray, ...]:
        """The kernels' scatterer set, own arrays: (the float fields as the rows of one (12, N) array, in
        x, y, z, vx, vy, ux, uy, rho, phi0, omega, amplitude, phase order; object_id int32, part int8,
        wheel_index int8, path_factor)."""
        return _pack(self)

    @staticmethod
    def from_set(scatter_set: tuple[np.ndarray, ...]) -> "Scatterers":
        """The Scatterers of a kernels' set (`as_set`, `scene_set`), viewing its arrays."""
        return _unpack(*scatter_set)

    def select(self, mask: np.ndarray) -> "Scatterers":
        return Scatterers(**{k: getattr(self, k)[mask] for k in self.__dataclass_fields__})

    @staticmethod
    def concat(parts: Sequence["Scatterers"]) -> "Scatterers":
        parts = [p for p in parts if len(p)]
        if not parts:
            return empty_scatterers()
        if len(parts) == 1:  # immutable: share it
            return parts[0]
        return Scatterers(**{k: np.concatenate([getattr(p, k) for p in parts]) for k in Scatterers.__dataclass_fields__})


def empty_scatterers() -> Scatterers:
    return _unpack(np.zeros((len(_FIELDS), 0)), np.zeros(0, np.int32), np.zeros(0, np.int8), np.zeros(0, np.int8),
                   np.zeros(0))


# A scatterer set inside the kernels: the float fields as the rows of one (12, N) array (in `_FIELDS` order),
# then object_id, part, wheel_index, path_factor.
_SET = (F8_2D_C, I4_1D, I1_1D, I1_1D, F8_1D)
#: a list of the sets the kernels make (C-contiguous arrays)
SET_LIST = list_of(F8_2D_C, I4_1D_C, I1_1D_C, I1_1D_C, F8_1D_C)


def _pack(sc: Scatterers) -> tuple[np.ndarray, ...]:
    """A set of the kernels' own arrays (copies: the kernels take writable arrays, the fields may be views)."""
    return (np.stack([np.asarray(getattr(sc, k), np.float64) for k in _FIELDS]),
            np.array(sc.object_id, np.int32), np.array(sc.part, np.int8), np.array(sc.wheel_index, np.int8),
            np.array(sc.path_factor, np.float64))


def _unpack(floats: np.ndarray, object_id: np.ndarray, part: np.ndarray, wheel_index: np.ndarray,
            path_factor: np.ndarray) -> Scatterers:
    return Scatterers(*floats, object_id=object_id, part=part, wheel_index=wheel_index, path_factor=path_factor)


# corner offsets in units of (half length, half width), counter-clockwise from front-left (`_vehicle_points`
# uses the same order; the edges after each corner: left, rear, right, front)
_CORNERS = ((1.0, 1.0), (-1.0, 1.0), (-1.0, -1.0), (1.0, -1.0))


def vehicle_scatterers(target: VehicleTarget, cfg: SceneConfig, rng: np.random.Generator,
                       sensor_xy: tuple[float, float] = (0.0, 0.0)) -> Scatterers:
    """Body and wheel scatterers of one car as seen from sensor_xy (sensor frame).

    One compiled pass (`_vehicle_points`), drawing from `rng` in the order of the former numpy version."""
    v, wheel_points = _vehicle_params(cfg)
    with compiled_calls():
        arrays = _vehicle_points(
            rng, float(target.x), float(target.y), float(target.heading), float(target.speed), float(target.length),
            float(target.width), float(target.yaw_rate), float(sensor_xy[0]), float(sensor_xy[1]), *v[:9],
            wheel_points, *v[9:])
    x, y, z, vx, vy, ux, uy, rho, phi0, omega, amplitude, phase, part, wheel_index = arrays
    n = len(x)
    return Scatterers(x=x, y=y, z=z, vx=vx, vy=vy, ux=ux, uy=uy, rho=rho, phi0=phi0, omega=omega,
                      amplitude=amplitude, phase=phase, object_id=np.full(n, target.object_id, np.int32),
                      part=part, wheel_index=wheel_index, path_factor=np.ones(n))


@kernel(GENERATOR, *(F8,) * 18, I8, F8, F8, F8)
def _vehicle_points(rng, cx, cy, heading, speed, length, width, yaw_rate, sx, sy, points_per_m, corner_share,
                    corner_spread, penetration, body_rcs_m2, body_height, wheel_radius, wheelbase_fraction,
                    wheel_inset, wheel_points, wheel_rcs_m2, arch_attenuation, end_on_visibility):
    """The arrays of `vehicle_scatterers` (x, y, z, vx, vy, ux, uy, rho, phi0, omega, amplitude, phase, part,
    wheel_index), body points first.

    Body: on the edges whose outward normal faces the sensor, Poisson-many per edge (at least one), along
    the edge uniformly or (a `corner_share`) within an exponential distance of either corner, up to
    `penetration` inside; Swerling-1 amplitudes of the edge's share of the body RCS times the cosine of
    incidence. Wheels: near-side wheels (and all four, faintly, seen end-on through the gap under the
    bumper), points uniform over the disc, rotating without slip; the upper half attenuated in the arch."""
    c, s = np.cos(heading), np.sin(heading)
    hl, hw = 0.5 * length, 0.5 * width
    dx, dy = sx - cx, sy - cy
    lbx, lby = c * dx + s * dy, -s * dx + c * dy  # the sensor in the body frame
    # corners counter-clockwise from front-left (`_CORNERS`); the edge after corner k and its outward normal
    kx = np.array([1.0, -1.0, -1.0, 1.0]) * hl
    ky = np.array([1.0, 1.0, -1.0, -1.0]) * hw
    nx = np.array([0.0, -1.0, 0.0, 1.0])
    ny = np.array([1.0, 0.0, -1.0, 0.0])
    counts = np.zeros(4, np.int64)
    facing = np.zeros(4)
    edge_len = np.zeros(4)
    for k in range(4):
        ex, ey = kx[(k + 1) % 4] - kx[k], ky[(k + 1) % 4] - ky[k]
        facing[k] = nx[k] * (lbx - 0.5 * (kx[k] + kx[(k + 1) % 4])) + ny[k] * (lby - 0.5 * (ky[k] + ky[(k + 1) % 4]))
        edge_len[k] = np.sqrt(ex * ex + ey * ey)
    for k in range(4):  # one Poisson draw per facing edge, in edge order
        if facing[k] > 0.0:
            counts[k] = max(1, rng.poisson(points_per_m * edge_len[k]))
    n = counts.sum()
    e = np.empty(n, np.int64)
    i = 0
    for k in range(4):
        e[i:i + counts[k]] = k
        i += counts[k]
    near_corner = rng.random(n) < corner_share
    u = rng.random(n)
    d = rng.exponential(corner_spread, n)
    first_corner = rng.random(n) < 0.5
    depth = rng.exponential(penetration / 3.0, n)
    per_point = max(points_per_m * (length + width), 1.0)
    power = rng.exponential(1.0, n)
    body_phase = rng.uniform(0, 2 * np.pi, n)
    # wheels: hubs front-left, rear-left, rear-right, front-right
    half_base = 0.5 * wheelbase_fraction * length
    hub_x = np.array([half_base, -half_base, -half_base, half_base])
    hub_y = np.array([1.0, 1.0, -1.0, -1.0]) * (hw - wheel_inset)
    dist = max(np.sqrt(lbx * lbx + lby * lby), 1e-9)
    visibility = np.zeros(4)
    for k in range(4):
        visibility[k] = max(np.sign(hub_y[k]) * lby / dist, 0.0)  # cosine of the side normal and the line of sight
        if abs(lbx) / dist > 0.97 and visibility[k] <= 0.0:  # seen through the gap under the bumper
            visibility[k] = end_on_visibility
    n_wheels = 0
    for k in range(4):
        n_wheels += visibility[k] > 0.0
    m = wheel_points * n_wheels
    w = np.empty(m, np.int64)
    i = 0
    for k in range(4):
        if visibility[k] > 0.0:
            w[i:i + wheel_points] = k
            i += wheel_points
    rho_w = wheel_radius * np.sqrt(rng.uniform(0.05, 1.0, m))  # uniform over the wheel disc
    phi_w = rng.uniform(-np.pi, np.pi, m)
    wheel_power = rng.exponential(1.0, m)
    wheel_phase = rng.uniform(0, 2 * np.pi, m)

    total = n + m
    x, y, z = np.empty(total), np.empty(total), np.empty(total)
    vx, vy, ux, uy = np.empty(total), np.empty(total), np.zeros(total), np.zeros(total)
    rho, phi0, omega = np.zeros(total), np.zeros(total), np.zeros(total)
    amplitude, phase = np.empty(total), np.empty(total)
    part = np.empty(total, np.int8)
    wheel_index = np.full(total, -1, np.int8)
    vbx, vby = speed * c, speed * s
    for j in range(n):
        k = e[j]
        ex, ey = kx[(k + 1) % 4] - kx[k], ky[(k + 1) % 4] - ky[k]
        t = u[j]
        if near_corner[j]:
            dd = min(d[j] / edge_len[k], 1.0)
            t = dd if first_corner[j] else 1.0 - dd
        dep = min(depth[j], penetration)
        px = kx[k] + t * ex - dep * nx[k]
        py = ky[k] + t * ey - dep * ny[k]
        rx, ry = px * c - py * s, px * s + py * c  # offset from the centre in the sensor frame
        mx, my = lbx - 0.5 * (kx[k] + kx[(k + 1) % 4]), lby - 0.5 * (ky[k] + ky[(k + 1) % 4])
        cos_inc = facing[k] / max(np.sqrt(mx * mx + my * my), 1e-9)
        x[j], y[j], z[j] = cx + rx, cy + ry, body_height
        vx[j], vy[j] = vbx - yaw_rate * ry, vby + yaw_rate * rx  # the body's yaw: v + omega x r
        amplitude[j] = np.sqrt(power[j] * (body_rcs_m2 * cos_inc / per_point))
        phase[j] = body_phase[j]
        part[j] = _BODY
    for q in range(m):
        j, k = n + q, w[q]
        x[j] = cx + (hub_x[k] * c - hub_y[k] * s)
        y[j] = cy + (hub_x[k] * s + hub_y[k] * c)
        z[j] = wheel_radius
        vx[j], vy[j] = vbx, vby  # hubs move with the body (no yaw term)
        ux[j], uy[j] = c, s  # rotation in the wheel plane
        rho[j], phi0[j] = rho_w[q], phi_w[q]
        omega[j] = speed / wheel_radius  # rolling without slip
        atten = arch_attenuation if np.sin(phi_w[q]) > 0.5 else 1.0
        amplitude[j] = atten * np.sqrt(wheel_power[q] * (wheel_rcs_m2 * visibility[k] / wheel_points))
        phase[j] = wheel_phase[q]
        part[j] = _WHEEL
        wheel_index[j] = k
    return x, y, z, vx, vy, ux, uy, rho, phi0, omega, amplitude, phase, part, wheel_index


@by_identity
def _vehicle_params(cfg: SceneConfig) -> tuple:
    """`_vehicle_points`'s scene parameters, after the sensor position: (floats (12,), wheel_points); read-only
    (cached per configuration)."""
    v = (np.array([cfg.body_points_per_m, cfg.corner_share, cfg.corner_spread_m, cfg.penetration_m,
                      10 ** (cfg.body_rcs_dbsm / 10), cfg.body_height_m, cfg.wheel_radius_m, cfg.wheelbase_fraction,
                      cfg.wheel_inset_m, 10 ** (cfg.wheel_rcs_dbsm / 10), cfg.wheel_arch_attenuation,
                      cfg.end_on_wheel_visibility], np.float64), int(cfg.wheel_points))
    v[0].flags.writeable = False
    return v


@kernel(I8)
def _new_set(n):
    """An uninitialised set of n scatterers, zero rotation (ux, uy, rho, phi0, omega), path factor 1."""
    floats = np.empty((12, n))
    floats[5:10] = 0.0
    return floats, np.empty(n, np.int32), np.empty(n, np.int8), np.full(n, -1, np.int8), np.ones(n)


@kernel(*_SET, I8_1D)
def _take(floats, object_id, part, wheel_index, path_factor, idx):
    """The scatterers at `idx`, in that order."""
    n = len(idx)
    f, o, p, w, pf = _new_set(n)
    for j in range(n):
        k = idx[j]
        for row in range(12):
            f[row, j] = floats[row, k]
        o[j], p[j], w[j], pf[j] = object_id[k], part[k], wheel_index[k], path_factor[k]
    return f, o, p, w, pf


@kernel(SET_LIST)
def _concat(sets):
    """The sets one after another, in one allocation."""
    n = 0
    for q in sets:
        n += len(q[1])
    f, o, p, w, pf = _new_set(n)
    i = 0
    for q in sets:
        m = len(q[1])
        f[:, i:i + m] = q[0]
        o[i:i + m], p[i:i + m], w[i:i + m], pf[i:i + m] = q[1], q[2], q[3], q[4]
        i += m
    return f, o, p, w, pf


@kernel(GENERATOR, F8, F8, F8, F8, F8, F8, I8)
def _point(rng, x, y, z, vx, vy, amplitude, object_id):
    """One point scatterer (a corner reflector), its phase drawn from `rng`."""
    f, o, p, w, pf = _new_set(1)
    f[0, 0], f[1, 0], f[2, 0], f[3, 0], f[4, 0] = x, y, z, vx, vy
    f[10, 0], f[11, 0] = amplitude, rng.uniform(0, 2 * np.pi)
    o[0], p[0] = object_id, _BODY
    return f, o, p, w, pf


def point_scatterers(target: PointTarget, rng: np.random.Generator, z: float = 0.5) -> Scatterers:
    with compiled_calls():
        return _unpack(*_point(rng, float(target.x), float(target.y), float(z), float(target.vx), float(target.vy),
                               math.sqrt(10 ** (target.rcs_dbsm / 10)), int(target.object_id)))


@kernel(*_SET, F8, F8)
def _mirror(floats, object_id, part, wheel_index, path_factor, line_y, gain):
    """`mirror_ghosts`: the images of the non-ghost points on the sensor's side of y = line_y."""
    side = np.sign(0.0 - line_y)
    idx = np.flatnonzero((np.sign(floats[1] - line_y) == side) & (part != _GHOST))
    f, o, p, w, pf = _take(floats, object_id, part, wheel_index, path_factor, idx)
    f[1] = 2 * line_y - f[1]
    f[4] = -f[4]
    f[6] = -f[6]
    f[10] = f[10] * gain
    p[:] = _GHOST
    w[:] = -1
    return f, o, p, w, pf


def mirror_ghosts(sc: Scatterers, line_y: float, loss_db: float) -> Scatterers:
    """Images of the scatterers behind the reflecting line y = line_y (one-way reflection loss applied once
    for the out-and-back image path: the sensor sees the image through the mirror)."""
    if not len(sc):
        return sc
    with compiled_calls():
        return _unpack(*_mirror(*_pack(sc), float(line_y), 10 ** (loss_db / 20)))


@kernel(F8_1D, I8_1D, I8)
def _strongest(amplitude, idx, n):
    """The first n of `idx` by descending amplitude, ties in their order and nan last (what a stable argsort of
    -amplitude[idx] gives), by insertion into the n best so far."""
    k = min(n, len(idx))
    top = np.empty(k, np.int64)
    m = 0
    for j in idx:
        x = amplitude[j]
        pos = m
        while pos > 0:  # behind every entry at least as strong (ties keep their order; nan is never stronger)
            y = amplitude[top[pos - 1]]
            if not (x > y or (np.isnan(y) and not np.isnan(x))):
                break
            pos -= 1
        if pos < k:
            for q in range(min(m, k - 1), pos, -1):
                top[q] = top[q - 1]
            top[pos] = j
            m = min(m + 1, k)
    return top


@kernel(*_SET, I8, F8)
def _double_bounce(floats, object_id, part, wheel_index, path_factor, n_points, gain):
    """`double_bounce_ghosts`: the n_points strongest direct body returns, at twice the path; equal amplitudes
    in the points' order (a stable sort: numpy's default sort orders ties differently from machine to
    machine)."""
    body = np.flatnonzero((part == _BODY) & (path_factor == 1.0))
    if n_points == 0:
        body = body[:0]
    if n_points > 32:
        top = body[np.argsort(-floats[10][body], kind="mergesort")[:n_points]]
    else:  # the few strongest by insertion: a sort of all a car's body points cost more than the rest of the scene
        top = _strongest(floats[10], body, n_points)
    f, o, p, w, pf = _take(floats, object_id, part, wheel_index, path_factor, top)
    f[10] = f[10] * gain  # the longer path's spreading comes from the radar equation at 2R
    p[:] = _GHOST
    w[:] = -1
    pf[:] = 2.0
    return f, o, p, w, pf


def double_bounce_ghosts(sc: Scatterers, n_points: int, loss_db: float) -> Scatterers:
    """Sensor -> target -> ego -> target -> sensor: the strongest direct body returns reappear at twice
    the range and twice the radial velocity, same azimuth, attenuated by `loss_db` (the ego's reflection)."""
    if isinstance(n_points, bool) or not isinstance(n_points, numbers.Integral) or n_points < 0:
        raise ValueError(f"n_points must be an integer >= 0, got {n_points!r}")
    with compiled_calls():
        return _unpack(*_double_bounce(*_pack(sc), int(n_points), 10 ** (loss_db / 20)))


@kernel(GENERATOR, F8, F8, F8, F8, F8, F8)
def _clutter(rng, mean_count, max_range, rcs_each_m2, fov_half, ego_vx, ego_vy):
    """`clutter_scatterers`: Poisson-many points uniform over the sector, Swerling-1 amplitudes."""
    n = rng.poisson(mean_count)
    f, o, p, w, pf = _new_set(n)
    if n == 0:
        return f, o, p, w, pf
    r = max_range * np.sqrt(rng.random(n))
    a = rng.uniform(-fov_half, fov_half, n)
    f[10] = np.sqrt(rng.exponential(1.0, n) * rcs_each_m2)
    f[11] = rng.uniform(0, 2 * np.pi, n)
    f[0], f[1], f[2] = r * np.cos(a), r * np.sin(a), 0.0
    f[3], f[4] = -ego_vx, -ego_vy
    o[:], p[:] = -1, _CLUTTER
    return f, o, p, w, pf


def _clutter_constants(cfg: SceneConfig, fov_half_rad: float) -> tuple:
    """`_clutter`'s arguments before the ego velocity."""
    area = fov_half_rad * cfg.clutter_range_m ** 2
    return (float(cfg.clutter_density_per_m2 * area), float(cfg.clutter_range_m), 10 ** (cfg.clutter_rcs_dbsm / 10),
            float(fov_half_rad))


def clutter_scatterers(cfg: SceneConfig, rng: np.random.Generator, fov_half_rad: float,
                       ego_velocity: tuple[float, float] = (0.0, 0.0)) -> Scatterers:
    """Static ground clutter inside the field of view (moves at minus the ego velocity in the sensor frame)."""
    with compiled_calls():
        return _unpack(*_clutter(rng, *_clutter_constants(cfg, fov_half_rad), float(ego_velocity[0]),
                                 float(ego_velocity[1])))


@kernel(F8_1D_RO, F8_1D_RO, I4_1D_RO, F8_2D_C, I4_1D, F8, F8)
def _occluded_mask(x, y, object_id, boxes, box_ids, sx, sy):
    """`occluded` on the points' positions and ids: a slab test of each sensor-to-point segment in each box's
    frame, for the points that are not the box's own."""
    n = len(x)
    hidden = np.zeros(n, np.bool_)
    for b in range(boxes.shape[0]):
        bx, by, bh, bl, bw = boxes[b, 0], boxes[b, 1], boxes[b, 2], boxes[b, 3], boxes[b, 4]
        bid = box_ids[b]
        c, s = np.cos(bh), np.sin(bh)
        ox, oy = c * (sx - bx) + s * (sy - by), -s * (sx - bx) + c * (sy - by)
        for i in range(n):
            if object_id[i] == bid:
                continue
            px, py = c * (x[i] - bx) + s * (y[i] - by), -s * (x[i] - bx) + c * (y[i] - by)
            t0, t1 = 0.0, 1.0 - 1e-6
            for axis in range(2):
                o, d, h = (ox, px - ox, 0.5 * bl) if axis == 0 else (oy, py - oy, 0.5 * bw)
                if abs(d) < 1e-12:  # parallel to the slab: inside it for good, or never
                    lo, hi = (-np.inf, np.inf) if abs(o) <= h else (np.inf, -np.inf)
                else:
                    ta, tb = (-h - o) / d, (h - o) / d
                    lo, hi = min(ta, tb), max(ta, tb)
                t0, t1 = max(t0, lo), min(t1, hi)
            hidden[i] |= t0 < t1
    return hidden


def occluded(sc: Scatterers, boxes: np.ndarray, box_ids: np.ndarray, sensor_xy: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """True for scatterers whose line of sight from the sensor crosses another object's box.

    boxes: (B, 5) [x, y, heading, length, width]; box_ids: (B,) object ids (a point never hides behind its
    own box: self-occlusion is handled by the edge selection). Slab test in each box frame, compiled.
    """
    boxes = np.array(boxes, np.float64).reshape(-1, 5)  # (own copies: the kernel takes writable arrays)
    with compiled_calls():
        return _occluded_mask(np.asarray(sc.x, np.float64), np.asarray(sc.y, np.float64),
                              np.asarray(sc.object_id, np.int32), boxes, np.array(box_ids, np.int32).reshape(-1),
                              float(sensor_xy[0]), float(sensor_xy[1]))


def out_of_view(target: VehicleTarget, half_angle_rad: float, max_range_m: float | None = None,
                margin_m: float = 0.1) -> bool:
    """True when no point of the car's box (grown by `margin_m`; every scatterer of the car lies in it) is
    within +-half_angle_rad of the sensor's boresight (+x) and within max_range_m of the sensor (origin).
    Conservative: False whenever it cannot tell."""
    return _box_out_of_view(target.x, target.y, target.heading, target.length, target.width, half_angle_rad,
                            max_range_m, margin_m)


def _box_out_of_view(x: float, y: float, heading: float, length: float, width: float, half_angle_rad: float,
                     max_range_m: float | None, margin_m: float) -> bool:
    """`out_of_view` of the car box at (x, y), heading, length x width."""
    c, s = math.cos(heading), math.sin(heading)
    hl, hw = 0.5 * length + margin_m, 0.5 * width + margin_m
    if max_range_m is not None:  # distance from the origin to the box, in the box frame
        ox, oy = -(c * x + s * y), s * x - c * y
        if math.hypot(max(abs(ox) - hl, 0.0), max(abs(oy) - hw, 0.0)) > max_range_m:
            return True
    if half_angle_rad > 0.5 * math.pi:  # a view wider than a half-plane is not convex: no angular test
        return False
    ca, sa = math.cos(half_angle_rad), math.sin(half_angle_rad)
    left = right = True  # every corner beyond the view's left / right edge
    for kx, ky in _CORNERS:  # (plain floats: four corners are cheaper than array calls)
        cx = x + c * hl * kx - s * hw * ky
        cy = y + s * hl * kx + c * hw * ky
        left &= cy * ca - cx * sa > 0.0
        right &= -cy * ca - cx * sa > 0.0
    # the view is the intersection of two half-planes; a convex box outside one of them is outside it
    return bool(left or right)


# columns of `scene_rows_kernel`'s target rows: kind, x, y, then per kind (vehicle: heading, speed, length, width, yaw rate;
# point: z, vx, vy, amplitude), object id
_VEHICLE, _VEHICLE_CULLED, _POINT = 0, 1, 2

#: `scene_rows_kernel`'s arguments between the target rows and the ego velocity (`scene_constants`)
SCENE_CONSTANTS = (F8_1D_RO, I8, I8, F8, I8, F8, F8, F8, F8, F8, F8)


def target_rows(targets: Sequence[PointTarget | VehicleTarget], pose: tuple[float, ...] | None, cull: bool,
                half_angle_rad: float, max_range_m: float | None, horizon_s: float,
                ego_speed: float) -> list[tuple]:
    """`scene_rows_kernel`'s target rows of targets given in a frame where the sensor sits at pose (x, y, yaw, cos yaw,
    sin yaw; None: at the origin, looking along +x): positions, headings and point velocities in the sensor's
    frame. With `cull`, a car `out_of_view` (half_angle_rad, max_range_m; its box grown by what it moves
    relative to the sensor, at ego_speed, in horizon_s) is marked culled."""
    rows = []
    for tgt in targets:
        if isinstance(tgt, VehicleTarget):
            x, y, heading = tgt.x, tgt.y, tgt.heading
            if pose is not None:
                dx, dy = x - pose[0], y - pose[1]
                c, s = pose[3], pose[4]
                x, y, heading = c * dx + s * dy, -s * dx + c * dy, heading - pose[2]
            culled = cull and _box_out_of_view(x, y, heading, tgt.length, tgt.width, half_angle_rad, max_range_m,
                                               0.1 + horizon_s * (abs(tgt.speed) + ego_speed
                                                                  + abs(tgt.yaw_rate) * tgt.length))
            rows.append((_VEHICLE_CULLED if culled else _VEHICLE, x, y, heading, tgt.speed, tgt.length, tgt.width,
                         tgt.yaw_rate, tgt.object_id))
        elif isinstance(tgt, PointTarget):
            x, y, vx, vy = tgt.x, tgt.y, tgt.vx, tgt.vy
            if pose is not None:
                dx, dy = x - pose[0], y - pose[1]
                c, s = pose[3], pose[4]
                x, y, vx, vy = c * dx + s * dy, -s * dx + c * dy, c * vx + s * vy, -s * vx + c * vy
            rows.append((_POINT, x, y, 0.5, vx, vy, math.sqrt(10 ** (tgt.rcs_dbsm / 10)), 0.0, tgt.object_id))
        else:
            raise TypeError(f"targets must be PointTarget or VehicleTarget, got {type(tgt).__name__}")
    return rows


@kernel(GENERATOR, F8_2D_C, *SCENE_CONSTANTS, F8, F8)
def scene_rows_kernel(rng, targets, vehicle, wheel_points, n_bounce, bounce_gain, mirror, mirror_y, mirror_gain, clutter_mean,
           clutter_range, clutter_rcs_m2, fov_half, ego_vx, ego_vy):
    """`build_scene` on target rows: the direct returns of the targets in order (culled cars have none, but
    their boxes occlude), minus the occluded ones; their double-bounce (and, if `mirror`, mirror) ghosts;
    the clutter; the ego's velocity taken off the moving points. Draws in that order."""
    n_t = targets.shape[0]
    parts = [_new_set(0)]
    n_boxes = 0
    for i in range(n_t):
        t = targets[i]
        kind = int(t[0])
        if kind == _VEHICLE:
            x, y, z, vx, vy, ux, uy, rho, phi0, omega, amp, phase, part, wheel = _vehicle_points(
                rng, t[1], t[2], t[3], t[4], t[5], t[6], t[7], 0.0, 0.0, vehicle[0], vehicle[1], vehicle[2],
                vehicle[3], vehicle[4], vehicle[5], vehicle[6], vehicle[7], vehicle[8], wheel_points, vehicle[9],
                vehicle[10], vehicle[11])
            g, go, gp, gw, gpf = _new_set(len(x))
            g[0], g[1], g[2], g[3], g[4], g[5], g[6] = x, y, z, vx, vy, ux, uy
            g[7], g[8], g[9], g[10], g[11] = rho, phi0, omega, amp, phase
            go[:], gp[:], gw[:] = int(t[8]), part, wheel
            parts.append((g, go, gp, gw, gpf))
        elif kind == _POINT:
            parts.append(_point(rng, t[1], t[2], t[3], t[4], t[5], t[6], int(t[8])))
        if kind != _POINT:
            n_boxes += 1
    f, o, p, w, pf = parts[1] if len(parts) == 2 else _concat(parts)
    if len(o):
        boxes = np.empty((n_boxes, 5))
        ids = np.empty(n_boxes, np.int32)
        j = 0
        for i in range(n_t):
            if targets[i, 0] != _POINT:
                boxes[j, 0], boxes[j, 1], boxes[j, 2] = targets[i, 1], targets[i, 2], targets[i, 3]
                boxes[j, 3], boxes[j, 4] = targets[i, 5], targets[i, 6]  # (length, width)
                ids[j] = int(targets[i, 8])
                j += 1
        hidden = _occluded_mask(f[0], f[1], o, boxes, ids, 0.0, 0.0)
        if hidden.any():
            f, o, p, w, pf = _take(f, o, p, w, pf, np.flatnonzero(~hidden))
    direct = (f, o, p, w, pf)
    parts = [direct, _double_bounce(*direct, n_bounce, bounce_gain)]
    if mirror and len(o):
        parts.append(_mirror(*direct, mirror_y, mirror_gain))
    parts.append(_clutter(rng, clutter_mean, clutter_range, clutter_rcs_m2, fov_half, ego_vx, ego_vy))
    f, o, p, w, pf = _concat(parts)
    if ego_vx != 0.0 or ego_vy != 0.0:
        for j in range(len(o)):
            if p[j] != _CLUTTER:  # static
                f[3, j] -= ego_vx
                f[4, j] -= ego_vy
    return f, o, p, w, pf


def build_scene(targets: Sequence[PointTarget | VehicleTarget], cfg: SceneConfig, rng: np.random.Generator,
                fov_half_rad: float = math.pi / 2,
                ego_velocity: tuple[float, float] = (0.0, 0.0), cull_half_angle_rad: float | None = None,
                cull_range_m: float | None = None, cull_horizon_s: float = 0.1) -> Scatterers:
    """All scatterers of a scene seen from a sensor at the origin: direct returns (minus occluded ones),
    ghosts and clutter. Target velocities are over ground; the sensor moves at ego_velocity.

    cull_half_angle_rad / cull_range_m: cars wholly outside that view (`out_of_view`) get no scatterers
    (they still occlude); for a sensor that cannot see there, it saves their cost. The box is grown by what
    the car moves relative to the sensor in cull_horizon_s (at least the coherent interval the scatterers are
    evaluated over). Not with mirror ghosts, whose images may fall in view. One compiled pass (`scene_rows_kernel`)."""
    return _unpack(*scene_set(targets, cfg, rng, fov_half_rad, ego_velocity, cull_half_angle_rad,
                              cull_range_m, cull_horizon_s))


def scene_set(targets: Sequence[PointTarget | VehicleTarget], cfg: SceneConfig, rng: np.random.Generator,
              fov_half_rad: float = math.pi / 2,
              ego_velocity: tuple[float, float] = (0.0, 0.0), cull_half_angle_rad: float | None = None,
              cull_range_m: float | None = None, cull_horizon_s: float = 0.1) -> tuple[np.ndarray, ...]:
    """`build_scene` as the kernels' scatterer set (`Scatterers.as_set`), without the Scatterers object: what a
    compiled consumer of the scene takes (the detection model's frame)."""
    cull = (cull_half_angle_rad is not None or cull_range_m is not None) and cfg.mirror_line_y is None
    half = math.pi if cull_half_angle_rad is None else cull_half_angle_rad
    rows = target_rows(targets, None, cull, half, cull_range_m, cull_horizon_s, math.hypot(*ego_velocity))
    return rows_scene_set(rows, cfg, rng, fov_half_rad, ego_velocity)


def rows_scene_set(rows: list[tuple], cfg: SceneConfig, rng: np.random.Generator, fov_half_rad: float,
                   ego_velocity: tuple[float, float]) -> tuple[np.ndarray, ...]:
    """`scene_set` of `target_rows` (the ego velocity in the sensor's frame)."""
    with compiled_calls():
        return scene_rows_kernel(rng, np.array(rows, np.float64).reshape(-1, 9), *scene_constants(cfg, fov_half_rad),
                      float(ego_velocity[0]), float(ego_velocity[1]))


@by_identity
def scene_constants(cfg: SceneConfig, fov_half_rad: float) -> tuple:
    """`scene_rows_kernel`'s arguments between the target rows and the ego velocity (`SCENE_CONSTANTS`; kept per
    configuration object and field of view)."""
    vehicle, wheel_points = _vehicle_params(cfg)
    mirror = cfg.mirror_line_y is not None
    return (vehicle, wheel_points, int(cfg.double_bounce_points), 10 ** (cfg.double_bounce_db / 20), int(mirror),
            float(cfg.mirror_line_y or 0.0), 10 ** (cfg.mirror_reflection_db / 20),
            *_clutter_constants(cfg, fov_half_rad))
