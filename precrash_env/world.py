"""The 2D world: highway-env road and kinematic vehicles following exact scripted trajectories.

A trajectory is piecewise constant in acceleration and yaw rate, so its state
has a closed form at any time: vehicles are exact between policy steps and the
first contact is found in continuous time (`collision.first_contact`), never
at the coarse sub-steps highway-env uses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from highway_env.road.lane import LineType, StraightLane
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.kinematics import Vehicle

from perception.sensors import RadarSensor
from perception.types import VehicleState
from precrash_env.collision import first_contact

_STRAIGHT_YAW = 1e-9  # rad/s: below this a segment is integrated as a straight line


@dataclass(frozen=True)
class Segment:
    """From `t_start` on (s): constant `acceleration` (m/s^2) and `yaw_rate` (rad/s)."""

    t_start: float
    acceleration: float = 0.0
    yaw_rate: float = 0.0


@dataclass(frozen=True)
class _Knot:
    t: float
    x: float
    y: float
    heading: float
    speed: float
    acceleration: float
    yaw_rate: float
    auto_stop: bool = False  # inserted where a braking piece reaches zero speed


def _advance(k: _Knot, tau: float) -> tuple[float, float, float, float]:
    """Closed-form state after `tau` seconds of constant acceleration and yaw rate."""
    a, w = k.acceleration, k.yaw_rate
    v = k.speed + a * tau
    h = k.heading + w * tau
    if abs(w) < _STRAIGHT_YAW:
        s = k.speed * tau + 0.5 * a * tau * tau
        return k.x + s * math.cos(k.heading), k.y + s * math.sin(k.heading), h, v
    sh0, ch0, sh, ch = math.sin(k.heading), math.cos(k.heading), math.sin(h), math.cos(h)
    # integral of (v0 + a t)(cos, sin)(h0 + w t) dt, by parts
    x = k.x + (v * sh - k.speed * sh0) / w + a * (ch - ch0) / (w * w)
    y = k.y + (-v * ch + k.speed * ch0) / w + a * (sh - sh0) / (w * w)
    return x, y, h, v


class Trajectory:
    """Exact piecewise-analytic motion of a box centre; a vehicle that brakes to a stop stays stopped."""

    def __init__(
        self,
        x: float,
        y: float,
        heading: float,
        speed: float,
        segments: Sequence[Segment] = (),
    ) -> None:
        if speed < 0:
            raise ValueError(f"speed must be >= 0, got {speed}")
        segs = sorted(segments, key=lambda s: s.t_start)
        knots = [_Knot(0.0, x, y, heading, speed, 0.0, 0.0)]
        for seg in segs:
            self._append(knots, seg.t_start, seg.acceleration, seg.yaw_rate)
        self._knots = knots
        self._times = [k.t for k in knots]

    @staticmethod
    def _append(knots: list[_Knot], t: float, accel: float, yaw_rate: float) -> None:
        if knots[-1].auto_stop and knots[-1].t > t:
            knots.pop()  # the new piece starts before the predicted stop
        last = knots[-1]
        t = max(t, last.t)
        x, y, h, v = _advance(last, t - last.t)
        if v <= 0.0 and accel <= 0.0:
            accel, yaw_rate, v = 0.0, 0.0, 0.0
        if t == last.t:
            knots[-1] = _Knot(t, last.x, last.y, last.heading, last.speed, accel, yaw_rate)
        else:
            knots.append(_Knot(t, x, y, h, max(v, 0.0), accel, yaw_rate))
        last = knots[-1]
        if last.acceleration < 0:  # a braking vehicle stops and stays stopped
            t_stop = last.t - last.speed / last.acceleration
            x, y, h, _ = _advance(last, t_stop - last.t)
            knots.append(_Knot(t_stop, x, y, h, 0.0, 0.0, 0.0, auto_stop=True))

    def _knot(self, t: float) -> _Knot:
        i = 0
        times = self._times
        n = len(times)
        while i + 1 < n and times[i + 1] <= t:
            i += 1
        return self._knots[i]

    def state(self, t: float) -> tuple[float, float, float, float, float, float]:
        """(x, y, heading, speed, acceleration, yaw_rate) at time t >= 0."""
        k = self._knot(t)
        x, y, h, v = _advance(k, t - k.t)
        return x, y, h, v, k.acceleration, k.yaw_rate

    def pose(self, t: float) -> tuple[float, float, float]:
        x, y, h, _, _, _ = self.state(t)
        return x, y, h

    def velocity(self, t: float) -> tuple[float, float]:
        _, _, h, v, _, _ = self.state(t)
        return v * math.cos(h), v * math.sin(h)

    def motion_bounds(self, t0: float, t1: float) -> tuple[float, float, float]:
        """(max speed, max |acceleration|, max |yaw rate|) over [t0, t1]."""
        ks = [k for k in self._knots if t0 < k.t < t1] + [self._knot(t0)]
        speeds = [abs(self.state(t0)[3]), abs(self.state(t1)[3])] + [abs(k.speed) for k in ks]
        return max(speeds), max(abs(k.acceleration) for k in ks), max(abs(k.yaw_rate) for k in ks)


class ScriptedVehicle(Vehicle):
    """A highway-env kinematic vehicle whose state follows a `Trajectory` exactly.

    `action` carries the equivalent bicycle-model inputs (steering from the yaw
    rate), so highway-env tools that read it keep working.
    """

    def __init__(
        self,
        road: Road | None,
        trajectory: Trajectory,
        length: float,
        width: float,
        kind: str = "target",
    ) -> None:
        x, y, h, v, _, _ = trajectory.state(0.0)
        super().__init__(road, [x, y], h, v)
        self.LENGTH = float(length)
        self.WIDTH = float(width)
        self.diagonal = math.hypot(self.LENGTH, self.WIDTH)
        self.trajectory = trajectory
        self.kind = kind
        self.time = 0.0
        self.yaw_rate = 0.0
        self.acceleration = 0.0

    def set_time(self, t: float) -> None:
        x, y, h, v, a, w = self.trajectory.state(t)
        self.time = t
        self.position[0] = x
        self.position[1] = y
        self.heading, self.speed, self.acceleration, self.yaw_rate = h, v, a, w
        self.action["acceleration"] = a
        if v > 1e-6:
            beta = math.asin(max(-1.0, min(1.0, w * self.LENGTH / (2.0 * v))))
            self.action["steering"] = math.atan(2.0 * math.tan(beta))
        else:
            self.action["steering"] = 0.0

    def step(self, dt: float) -> None:  # highway-env API; exact, no Euler drift
        self.set_time(self.time + dt)

    def box(self) -> np.ndarray:
        return np.array([self.position[0], self.position[1], self.heading, self.LENGTH, self.WIDTH])

    def truth(self, object_id: int = 0) -> VehicleState:
        return VehicleState(
            float(self.position[0]), float(self.position[1]), float(self.heading), float(self.speed),
            self.LENGTH, self.WIDTH, self.yaw_rate, self.acceleration, object_id,
        )


def make_road(lane_width: float = 3.5, n_lanes: int = 3, half_length: float = 150.0,
              crossing: bool = False) -> Road:
    """A straight road along x, the ego in the middle lane at y = 0; optionally a crossing road along y."""
    net = RoadNetwork()
    y0 = -(n_lanes // 2) * lane_width
    for i in range(n_lanes):
        y = y0 + i * lane_width
        lines = (
            LineType.CONTINUOUS_LINE if i == 0 else LineType.STRIPED,
            LineType.CONTINUOUS_LINE if i == n_lanes - 1 else LineType.NONE,
        )
        net.add_lane("w", "e", StraightLane([-half_length, y], [half_length, y], lane_width, lines))
    if crossing:
        # lanes heading +y: side 0 (lateral -w/2) is the +x side
        lines_x = ((LineType.STRIPED, LineType.CONTINUOUS_LINE), (LineType.CONTINUOUS_LINE, LineType.NONE))
        for x, lines in zip((-0.5 * lane_width, 0.5 * lane_width), lines_x):
            net.add_lane("s", "n", StraightLane([x, -half_length], [x, half_length], lane_width, lines))
    return Road(network=net, record_history=False)


class World:
    """Ego plus other objects (target, parked occluder), advanced exactly in time."""

    def __init__(self, road: Road, ego: ScriptedVehicle, others: Sequence[ScriptedVehicle]) -> None:
        self.road = road
        self.ego = ego
        self.others = list(others)
        road.vehicles = [ego, *self.others]
        self.time = 0.0
        self.set_time(0.0)

    @property
    def target(self) -> ScriptedVehicle:
        return next(o for o in self.others if o.kind == "target")

    def set_time(self, t: float) -> None:
        self.time = t
        for v in self.road.vehicles:
            v.set_time(t)

    def _speed_bound(self, other: ScriptedVehicle, t0: float, t1: float) -> float:
        """Bound of any point's speed of `other` relative to the ego over [t0, t1] (conservative)."""
        dt = t1 - t0
        bound = 0.0
        vx0, vy0 = self.ego.trajectory.velocity(t0)
        wx0, wy0 = other.trajectory.velocity(t0)
        bound += math.hypot(wx0 - vx0, wy0 - vy0)
        for veh in (self.ego, other):
            vmax, amax, wmax = veh.trajectory.motion_bounds(t0, t1)
            # velocity change within the interval plus rotation of the corners
            bound += (amax + vmax * wmax) * dt + wmax * 0.5 * veh.diagonal
        return bound + 1e-9

    def advance(self, t1: float) -> ScriptedVehicle | None:
        """Move to t1, or stop at the first ego contact in between; returns the object hit."""
        t0 = self.time
        best_t, hit = None, None
        dims_e = (self.ego.LENGTH, self.ego.WIDTH)
        for other in self.others:
            t_c = first_contact(
                self.ego.trajectory.pose, dims_e,
                other.trajectory.pose, (other.LENGTH, other.WIDTH),
                t0, t1, self._speed_bound(other, t0, t1),
            )
            if t_c is not None and (best_t is None or t_c < best_t):
                best_t, hit = t_c, other
        self.set_time(t1 if best_t is None else best_t)
        return hit

    # --- sensor frame -------------------------------------------------
    def sensor_origin(self, sensor: RadarSensor) -> tuple[float, float, float]:
        """World pose (x, y, heading) of the sensor set-up's fusion frame."""
        e = self.ego
        off = sensor.frame_origin_x(e.LENGTH)
        c, s = math.cos(e.heading), math.sin(e.heading)
        return e.position[0] + c * off, e.position[1] + s * off, e.heading

    def to_sensor_frame(self, sensor: RadarSensor, obj: ScriptedVehicle, object_id: int) -> VehicleState:
        """Object truth in the fusion frame; speed over ground, velocity taken relative in `relative_velocity`."""
        ox, oy, oh = self.sensor_origin(sensor)
        c, s = math.cos(oh), math.sin(oh)
        dx, dy = obj.position[0] - ox, obj.position[1] - oy
        return VehicleState(
            c * dx + s * dy, -s * dx + c * dy, _wrap(obj.heading - oh), float(obj.speed),
            obj.LENGTH, obj.WIDTH, obj.yaw_rate, obj.acceleration, object_id,
        )

    def relative_velocity(self, sensor: RadarSensor, obj: ScriptedVehicle) -> tuple[float, float]:
        """Velocity of obj minus the ego's, in the fusion frame (ego yaw rate neglected)."""
        oh = self.ego.heading
        c, s = math.cos(oh), math.sin(oh)
        dvx, dvy = obj.velocity - self.ego.velocity
        return c * dvx + s * dvy, -s * dvx + c * dvy

    def visible_fraction(self, sensor: RadarSensor, obj: ScriptedVehicle) -> float:
        """Largest fraction, over the sensors of the set-up, of obj's angular extent that is in the
        field of view, within range and not hidden behind a nearer object."""
        ox, oy, oh = self.sensor_origin(sensor)
        c, s = math.cos(oh), math.sin(oh)
        blockers = [b for b in self.others if b is not obj]
        best = 0.0
        for m in sensor.mounts:
            mx, my = ox + c * m.x - s * m.y, oy + s * m.x + c * m.y
            boresight = oh + m.yaw
            lo, hi, rng = _angular_extent(obj.box(), mx, my, boresight)
            if hi <= lo or rng > sensor.max_range_m:
                continue
            f = sensor.fov_half_rad
            intervals = [(max(lo, -f), min(hi, f))]
            d_obj = math.hypot(obj.position[0] - mx, obj.position[1] - my)
            for b in blockers:
                if math.hypot(b.position[0] - mx, b.position[1] - my) >= d_obj:
                    continue
                blo, bhi, _ = _angular_extent(b.box(), mx, my, boresight)
                intervals = _subtract(intervals, blo, bhi)
            seen = sum(max(0.0, b - a) for a, b in intervals)
            best = max(best, seen / (hi - lo))
        return best


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _angular_extent(box: np.ndarray, sx: float, sy: float, boresight: float) -> tuple[float, float, float]:
    """Azimuth interval (rad, relative to the boresight) a box subtends from (sx, sy), and its nearest corner range."""
    x, y, h, l, w = box
    centre = math.atan2(y - sy, x - sx)
    c, s = math.cos(h), math.sin(h)
    lo, hi, rng = math.inf, -math.inf, math.inf
    for a, b in ((0.5 * l, 0.5 * w), (0.5 * l, -0.5 * w), (-0.5 * l, 0.5 * w), (-0.5 * l, -0.5 * w)):
        px, py = x + c * a - s * b - sx, y + s * a + c * b - sy
        ang = _wrap(math.atan2(py, px) - centre)
        lo, hi = min(lo, ang), max(hi, ang)
        rng = min(rng, math.hypot(px, py))
    off = _wrap(centre - boresight)
    return lo + off, hi + off, rng


def _subtract(intervals: list[tuple[float, float]], lo: float, hi: float) -> list[tuple[float, float]]:
    out = []
    for a, b in intervals:
        if hi <= a or lo >= b:
            out.append((a, b))
            continue
        if a < lo:
            out.append((a, lo))
        if hi < b:
            out.append((hi, b))
    return out
