"""Scenario families: documented parameter ranges, seeded sampling, exact scripted trajectories.

World frame: the ego's box centre starts at the origin heading +x (ISO 8855,
y left). Every parameter is drawn from its documented sampling range unless
`config["scenario"]` gives it: a number fixes it (one exact case), a
`[low, high]` pair narrows the range, a string picks a choice. Values
outside the hard limits raise ValueError naming the key.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np
from scipy.optimize import brentq

from perception.sensors import RadarSensor
from precrash_env.collision import box_distance, first_contact
from precrash_env.world import ScriptedVehicle, Segment, Trajectory, World, make_road

KMH = 1.0 / 3.6
# A swerve or turn needing more lateral acceleration than dry-asphalt tyre friction (~0.8 g)
# gives is not a car manoeuvre: such draws are redrawn (the unbounded two-arc swerve reached 3 g).
MAX_LATERAL_ACCEL_MPS2 = 8.0


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


@dataclass(frozen=True)
class Param:
    """One scenario parameter: sampling range or choices, hard limits, unit, meaning."""

    name: str
    unit: str
    sample: tuple[float, float] | tuple[str, ...]
    limits: tuple[float, float] | None
    doc: str

    @property
    def is_choice(self) -> bool:
        return isinstance(self.sample[0], str)

    def check_given(self, given: Any) -> None:
        """Raise ValueError unless `given` is a value this parameter accepts: one of its choices, or a
        number or a [low, high] range within its limits (bools are not numbers here)."""
        if self.is_choice:
            if given not in self.sample:
                raise ValueError(f"scenario[{self.name!r}] must be one of {list(self.sample)}, got {given!r}")
        elif isinstance(given, (list, tuple)):
            if (len(given) != 2 or not all(_is_number(g) for g in given) or given[0] > given[1]):
                raise ValueError(f"scenario[{self.name!r}] as a range must be [low, high] numbers, got {given!r}")
            self._check(float(given[0]))
            self._check(float(given[1]))
        elif _is_number(given):
            self._check(float(given))
        else:
            raise ValueError(f"scenario[{self.name!r}] must be a number or [low, high], got {given!r}")

    def draw(self, rng: np.random.Generator, given: Any) -> Any:
        if given is not None:
            self.check_given(given)
        if self.is_choice:
            return self.sample[int(rng.integers(len(self.sample)))] if given is None else given
        lo, hi = self.sample
        if isinstance(given, (list, tuple)):
            lo, hi = float(given[0]), float(given[1])
        elif given is not None:
            return float(given)
        return float(lo if lo == hi else rng.uniform(lo, hi))

    def _check(self, v: float) -> None:
        lo, hi = self.limits  # type: ignore[misc]
        if not (math.isfinite(v) and lo <= v <= hi):
            raise ValueError(f"scenario[{self.name!r}] = {v} {self.unit} is outside the allowed [{lo}, {hi}] {self.unit}")


COMMON = (
    Param("ego_speed_kmh", "km/h", (0.0, 0.0), (0.0, 50.0),
          "ego speed, constant; 0 is the paper's stationary radar set-up"),
    Param("target_length_m", "m", (4.0, 5.0), (2.5, 12.0), "target box length"),
    Param("target_width_m", "m", (1.7, 2.0), (1.0, 3.0), "target box width"),
)
_SPEED = Param("target_speed_kmh", "km/h", (10.0, 50.0), (1.0, 80.0), "target speed at the start")
_TTC = Param("time_to_contact_s", "s", (2.5, 4.0), (0.5, 15.0),
             "time from the start to the nominal contact (or pass) if nobody reacts")

FAMILY_PARAMS: dict[str, tuple[Param, ...]] = {
    "overlap": COMMON + (
        _SPEED, _TTC,
        Param("overlap_pct", "%", (-100.0, 100.0), (-100.0, 100.0),
              "Euro NCAP overlap: share of the ego width overlapped, sign = target offset to the left (+) or right (-)"),
        Param("approach", "", ("front", "rear"), None,
              "front: oncoming into the ego front; rear: from behind into the ego rear"),
    ),
    "passing": COMMON + (
        _SPEED, _TTC,
        Param("clearance_m", "m", (0.2, 2.0), (0.05, 20.0), "lateral gap between the two box sides while passing"),
        Param("side", "", ("left", "right"), None, "side of the ego the target passes on"),
        Param("direction", "", ("oncoming", "same"), None, "oncoming or overtaking from behind"),
    ),
    "crossing": COMMON + (
        _SPEED, _TTC,
        Param("angle_deg", "deg", (30.0, 90.0), (10.0, 170.0),
              "angle between target and ego headings (90: perpendicular; < 90: target moving forward)"),
        Param("impact_position", "1", (-0.35, 0.35), (-0.5, 0.5),
              "where the target's front centre line meets the ego side, as a fraction of the ego length from its centre"),
        Param("side", "", ("left", "right"), None, "ego side that is struck"),
    ),
    "sudden": (
        Param("ego_speed_kmh", "km/h", (15.0, 40.0), (3.0, 50.0),
              "ego speed; the ego drives past the parked occluder"),
        *COMMON[1:],
        Param("occluder_length_m", "m", (5.0, 7.0), (3.0, 12.0), "parked occluder (a van) length"),
        Param("occluder_width_m", "m", (2.1, 2.5), (1.5, 3.0), "parked occluder width"),
        Param("occluder_lateral_gap_m", "m", (0.3, 1.0), (0.1, 3.0), "gap from the ego side line to the occluder's inner side"),
        Param("target_gap_m", "m", (0.5, 1.5), (0.2, 5.0), "gap from the occluder's front to the parked target's rear"),
        Param("approach_time_s", "s", (0.5, 1.5), (0.1, 5.0), "time from the start until the target pulls out"),
        Param("pullout_distance_m", "m", (5.0, 9.0), (1.0, 9.5), "ego front to the target's rear when the target pulls out"),
        Param("target_accel_mps2", "m/s^2", (2.5, 4.0), (0.5, 8.0), "acceleration of the target pulling out from standstill"),
        Param("turn_angle_deg", "deg", (25.0, 45.0), (5.0, 80.0), "heading change of the target into the ego's lane, over 1 s"),
        Param("side", "", ("left", "right"), None, "side of the road the occluder is parked on"),
    ),
    "evasive": COMMON + (
        _SPEED, _TTC,
        Param("overlap_pct", "%", (-100.0, 100.0), (-100.0, 100.0), "overlap of the nominal impact (see overlap)"),
        Param("approach", "", ("front", "rear"), None, "as in overlap"),
        Param("manoeuvre", "", ("brake", "swerve", "turn"), None,
              "the target's evasive manoeuvre: brake, swerve (lane change) or turn away (constant yaw rate)"),
        Param("manoeuvre_lead_s", "s", (0.05, 0.85), (0.0, 5.0), "manoeuvre start, seconds before the nominal contact"),
        Param("decel_mps2", "m/s^2", (4.0, 9.0), (0.5, 12.0), "braking deceleration (manoeuvre = brake)"),
        Param("swerve_offset_m", "m", (1.0, 3.5), (0.1, 6.0), "lateral displacement of the swerve (manoeuvre = swerve)"),
        Param("swerve_duration_s", "s", (0.6, 1.5), (0.3, 3.0), "duration of the swerve (manoeuvre = swerve)"),
        Param("turn_rate_dps", "deg/s", (20.0, 45.0), (1.0, 90.0), "yaw rate of the turn away (manoeuvre = turn)"),
    ),
}
FAMILIES = tuple(FAMILY_PARAMS)
MIXED_WEIGHTS = {"overlap": 0.15, "passing": 0.35, "crossing": 0.15, "sudden": 0.1, "evasive": 0.25}
EGO_LENGTH_DEFAULT, EGO_WIDTH_DEFAULT = 4.5, 1.8
OCCLUDER_LENGTH, OCCLUDER_WIDTH = 4.5, 1.8
HORIZON_AFTER_CONTACT_S = 1.0  # the episode runs this long past the nominal contact / pass


@dataclass
class Scenario:
    """One sampled case: resolved parameters and the world it builds."""

    family: str
    params: dict[str, Any]
    ego: tuple[Trajectory, float, float]
    target: tuple[Trajectory, float, float]
    horizon_s: float
    occluder: tuple[Trajectory, float, float] | None = None
    notes: dict[str, float] = field(default_factory=dict)

    def build_world(self) -> World:
        road = make_road(crossing=self.family == "crossing")
        ego = ScriptedVehicle(road, self.ego[0], self.ego[1], self.ego[2], kind="ego")
        others = [ScriptedVehicle(road, self.target[0], self.target[1], self.target[2], kind="target")]
        if self.occluder is not None:
            others.append(ScriptedVehicle(road, self.occluder[0], self.occluder[1], self.occluder[2], kind="occluder"))
        return World(road, ego, others)


def family_of(name: str) -> tuple[Param, ...]:
    try:
        return FAMILY_PARAMS[name]
    except KeyError:
        raise ValueError(f"unknown scenario family {name!r}; known: {list(FAMILIES) + ['mixed']}") from None


def validate_scenario_config(family: str, given: Mapping[str, Any]) -> None:
    """Raise ValueError for keys this family does not know and for values outside a parameter's limits."""
    if not isinstance(given, Mapping):
        raise ValueError(f"config['scenario'] must be a dict, got {type(given).__name__}")
    if family == "mixed":
        allowed = {"weights"} | {p.name for p in COMMON}
        weights = given.get("weights", MIXED_WEIGHTS)
        if not isinstance(weights, Mapping) or not weights:
            raise ValueError("scenario['weights'] must be a non-empty dict family -> weight")
        for k, w in weights.items():
            family_of(k)
            if not (_is_number(w) and math.isfinite(w) and w >= 0):
                raise ValueError(f"scenario['weights'][{k!r}] must be a number >= 0, got {w!r}")
        if sum(weights.values()) <= 0:
            raise ValueError("scenario['weights'] must have a positive sum")
    else:
        allowed = {p.name for p in family_of(family)}
    unknown = set(given) - allowed
    if unknown:
        raise ValueError(f"unknown scenario keys {sorted(unknown)} for family {family!r}; allowed: {sorted(allowed)}")
    params = {p.name: p for p in (COMMON if family == "mixed" else family_of(family))}
    for key, value in given.items():
        if key in params and value is not None:
            params[key].check_given(value)


def sample_scenario(
    family: str,
    given: Mapping[str, Any],
    rng: np.random.Generator,
    sensor: RadarSensor,
    ego_length: float = EGO_LENGTH_DEFAULT,
    ego_width: float = EGO_WIDTH_DEFAULT,
) -> Scenario:
    """Draw one scenario of `family` ('mixed' draws the family first)."""
    validate_scenario_config(family, given)
    if family == "mixed":
        weights = dict(given.get("weights", MIXED_WEIGHTS))
        names = sorted(weights)
        p = np.array([weights[n] for n in names], dtype=float)
        family = names[int(rng.choice(len(names), p=p / p.sum()))]
        given = {k: v for k, v in given.items() if k != "weights"}
    builder = _BUILDERS[family]
    specs = FAMILY_PARAMS[family]
    for _attempt in range(200):
        params = {p.name: p.draw(rng, given.get(p.name)) for p in specs}
        scenario = builder(params, sensor, ego_length, ego_width)
        if scenario is not None:
            return scenario
        if all(p.name in given and not isinstance(given[p.name], (list, tuple)) for p in specs if not p.is_choice):
            break  # fully fixed parameters: resampling cannot help
    raise ValueError(f"scenario parameters {dict(given)} admit no valid {family!r} case "
                     "(see the README for the constraints of this family)")


# --- builders: each returns a Scenario, or None when the draw violates a constraint ---

def _ego(params: Mapping[str, Any], length: float, width: float) -> tuple[Trajectory, float, float]:
    return Trajectory(0.0, 0.0, 0.0, params["ego_speed_kmh"] * KMH), length, width


def _lateral_offset(overlap_pct: float, ego_width: float, target_width: float) -> float:
    """Target centre offset (m, +left) giving a Euro NCAP overlap of the ego width."""
    o = overlap_pct / 100.0
    return math.copysign(0.5 * (ego_width + target_width) - abs(o) * ego_width, o if o != 0 else 1.0)


def _head_on(params, ego_len, ego_w, y_offset):
    """Target on a straight line that meets the ego front or rear at the nominal time."""
    ve = params["ego_speed_kmh"] * KMH
    vt = params["target_speed_kmh"] * KMH
    tc = params["time_to_contact_s"]
    lt = params["target_length_m"]
    xe = ve * tc  # ego centre at the nominal contact
    if params["approach"] == "front":
        x0 = xe + 0.5 * (ego_len + lt) + vt * tc
        return x0, y_offset, math.pi, vt
    if vt <= ve + 1.0:
        return None  # a rear approach needs the target faster than the ego
    x0 = xe - 0.5 * (ego_len + lt) - vt * tc
    return x0, y_offset, 0.0, vt


def _build_overlap(params, sensor, ego_len, ego_w):
    y = _lateral_offset(params["overlap_pct"], ego_w, params["target_width_m"])
    start = _head_on(params, ego_len, ego_w, y)
    if start is None:
        return None
    x0, y0, h0, vt = start
    return Scenario("overlap", params, _ego(params, ego_len, ego_w),
                    (Trajectory(x0, y0, h0, vt), params["target_length_m"], params["target_width_m"]),
                    params["time_to_contact_s"] + HORIZON_AFTER_CONTACT_S)


def _build_passing(params, sensor, ego_len, ego_w):
    ve = params["ego_speed_kmh"] * KMH
    vt = params["target_speed_kmh"] * KMH
    tc = params["time_to_contact_s"]
    lt, wt = params["target_length_m"], params["target_width_m"]
    y = math.copysign(0.5 * (ego_w + wt) + params["clearance_m"], 1.0 if params["side"] == "left" else -1.0)
    xe = ve * tc
    if params["direction"] == "oncoming":
        x0, h0 = xe + vt * tc, math.pi
    else:
        if vt <= ve + 1.0:
            return None
        x0, h0 = xe - vt * tc, 0.0
    # tc is when the centres are abreast; the pass lasts (ego_len + lt) / relative speed more
    horizon = tc + 0.5 * (ego_len + lt) / max(abs(vt - ve) if h0 == 0.0 else vt + ve, 0.1) + HORIZON_AFTER_CONTACT_S
    return Scenario("passing", params, _ego(params, ego_len, ego_w), (Trajectory(x0, y, h0, vt), lt, wt), horizon)


def _build_crossing(params, sensor, ego_len, ego_w):
    ve = params["ego_speed_kmh"] * KMH
    vt = params["target_speed_kmh"] * KMH
    tc = params["time_to_contact_s"]
    lt, wt = params["target_length_m"], params["target_width_m"]
    sign = 1.0 if params["side"] == "left" else -1.0
    heading = -sign * math.radians(params["angle_deg"])  # from the left the target moves toward -y
    ux, uy = math.cos(heading), math.sin(heading)
    # nose meets the struck side at the impact point when the ego is at ve * tc
    px, py = ve * tc + params["impact_position"] * ego_len, sign * 0.5 * ego_w
    cx, cy = px - 0.5 * lt * ux, py - 0.5 * lt * uy
    x0, y0 = cx - ux * vt * tc, cy - uy * vt * tc
    return Scenario("crossing", params, _ego(params, ego_len, ego_w),
                    (Trajectory(x0, y0, heading, vt), lt, wt), tc + HORIZON_AFTER_CONTACT_S)


def _s_curve(speed: float, duration: float, offset: float) -> tuple[float, float] | None:
    """Yaw rate and half duration of a two-arc lane change moving `offset` (m, +left)."""
    s = speed * duration
    ratio = abs(offset) / max(s, 1e-9)
    if ratio >= 0.72:  # (1 - cos t) / t peaks at 0.7246: the offset is not reachable
        return None
    theta = brentq(lambda t: (1.0 - math.cos(t)) / t - ratio, 1e-9, 2.33)
    return math.copysign(theta / (0.5 * duration), offset), 0.5 * duration


def _emergence_time(world: World, sensor: RadarSensor, obj: ScriptedVehicle, t_end: float,
                    scan_s: float = 0.01, tol_s: float = 1e-4) -> float | None:
    """First time obj becomes visible: a 10 ms scan, then bisection to 0.1 ms."""
    prev = 0.0
    for t in np.arange(0.0, t_end, scan_s):
        world.set_time(float(t))
        if world.visible_fraction(sensor, obj) > 0.0:
            if t == 0.0:
                return 0.0
            lo, hi = prev, float(t)
            while hi - lo > tol_s:
                mid = 0.5 * (lo + hi)
                world.set_time(mid)
                lo, hi = (lo, mid) if world.visible_fraction(sensor, obj) > 0.0 else (mid, hi)
            return hi
        prev = float(t)
    return None


PULLOUT_TURN_S = 1.0  # duration of the target's turn into the lane
PULLOUT_TOP_SPEED_KMH = 25.0


def _build_sudden(params, sensor, ego_len, ego_w):
    """A parked van beside the ego's lane hides a car parked just ahead of it, which pulls
    out into the ego's lane when the ego is close. Rejects draws where the target is seen
    before it moves, is never hit, or emerges 10 m or more from the ego."""
    ve = params["ego_speed_kmh"] * KMH
    lt, wt = params["target_length_m"], params["target_width_m"]
    lo, wo = params["occluder_length_m"], params["occluder_width_m"]
    sign = 1.0 if params["side"] == "left" else -1.0
    t_go = params["approach_time_s"]
    # at t_go the ego front is pullout_distance_m behind the target's rear
    x_rear = ve * t_go + 0.5 * ego_len + params["pullout_distance_m"]
    tx = x_rear + 0.5 * lt
    ox = x_rear - params["target_gap_m"] - 0.5 * lo
    y_inner = sign * (0.5 * ego_w + params["occluder_lateral_gap_m"])
    occluder = (Trajectory(ox, y_inner + sign * 0.5 * wo, 0.0, 0.0), lo, wo)
    w = -sign * math.radians(params["turn_angle_deg"]) / PULLOUT_TURN_S
    acc = params["target_accel_mps2"]
    t_top = t_go + PULLOUT_TOP_SPEED_KMH * KMH / acc
    segments = [Segment(t_go, acc, w), Segment(t_go + PULLOUT_TURN_S, acc, 0.0),
                Segment(max(t_top, t_go + PULLOUT_TURN_S), 0.0, 0.0)]
    # parked beyond the occluder's band centre, pushed outwards until hidden when the ego is closest
    ty = y_inner + sign * 0.5 * wo
    probe = Scenario("sudden", params, _ego(params, ego_len, ego_w),
                     (Trajectory(tx, ty, 0.0, 0.0), lt, wt), 0.0, occluder).build_world()
    for _ in range(40):
        probe.target.trajectory = Trajectory(tx, ty, 0.0, 0.0)
        probe.set_time(t_go)
        if probe.visible_fraction(sensor, probe.target) == 0.0:
            break
        ty += sign * 0.1
    else:
        return None
    target = Trajectory(tx, ty, 0.0, 0.0, segments)
    scenario = Scenario("sudden", params, _ego(params, ego_len, ego_w), (target, lt, wt), 0.0, occluder)
    world = scenario.build_world()
    tgt, occ = world.target, world.others[1]
    bound = ve + PULLOUT_TOP_SPEED_KMH * KMH + abs(w) * 0.5 * math.hypot(lt, wt) + 1e-6
    horizon = t_go + 6.0
    if first_contact(tgt.trajectory.pose, (lt, wt), occ.trajectory.pose, (lo, wo), 0.0, horizon, bound) is not None:
        return None
    t_hit = first_contact(world.ego.trajectory.pose, (ego_len, ego_w), tgt.trajectory.pose, (lt, wt),
                          0.0, horizon, bound)
    if t_hit is None or t_hit <= t_go:
        return None
    t_emerge = _emergence_time(world, sensor, tgt, t_hit)
    if t_emerge is None or t_emerge < t_go:
        return None  # seen before it moved: not hidden
    world.set_time(t_emerge)
    d_emerge = box_distance(world.ego.box(), tgt.box())
    if d_emerge >= 10.0:
        return None
    scenario.horizon_s = t_hit + HORIZON_AFTER_CONTACT_S
    scenario.notes = {"emergence_time_s": t_emerge, "emergence_distance_m": d_emerge, "nominal_contact_s": t_hit}
    return scenario


def _build_evasive(params, sensor, ego_len, ego_w):
    y = _lateral_offset(params["overlap_pct"], ego_w, params["target_width_m"])
    start = _head_on(params, ego_len, ego_w, y)
    if start is None:
        return None
    x0, y0, h0, vt = start
    t_man = max(0.0, params["time_to_contact_s"] - params["manoeuvre_lead_s"])
    if params["manoeuvre"] == "brake":
        segments: Sequence[Segment] = [Segment(t_man, -params["decel_mps2"], 0.0)]
    elif params["manoeuvre"] == "turn":
        # turn away from the ego side the target overlaps (left turn = +yaw for heading 0)
        away = (1.0 if y >= 0 else -1.0) * (1.0 if h0 == 0.0 else -1.0)
        if math.radians(params["turn_rate_dps"]) * vt > MAX_LATERAL_ACCEL_MPS2:
            return None
        segments = [Segment(t_man, 0.0, away * math.radians(params["turn_rate_dps"]))]
    else:
        # swerve away from the ego side the target overlaps
        direction = 1.0 if y >= 0 else -1.0
        offset = direction * params["swerve_offset_m"] * (1.0 if h0 == 0.0 else -1.0)
        arc = _s_curve(vt, params["swerve_duration_s"], offset)
        if arc is None:
            return None
        w, half = arc
        if abs(w) * vt > MAX_LATERAL_ACCEL_MPS2:
            return None
        segments = [Segment(t_man, 0.0, w), Segment(t_man + half, 0.0, -w), Segment(t_man + 2 * half, 0.0, 0.0)]
    return Scenario("evasive", params, _ego(params, ego_len, ego_w),
                    (Trajectory(x0, y0, h0, vt, segments), params["target_length_m"], params["target_width_m"]),
                    params["time_to_contact_s"] + HORIZON_AFTER_CONTACT_S)


_BUILDERS: dict[str, Callable[..., Scenario | None]] = {
    "overlap": _build_overlap,
    "passing": _build_passing,
    "crossing": _build_crossing,
    "sudden": _build_sudden,
    "evasive": _build_evasive,
}
