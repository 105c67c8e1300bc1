"""Vehicle-to-vehicle impact resolution (crash severity as ego delta-v).

The caller supplies both vehicles' states at the instant of first contact
(oriented rectangles touching, gap ~0). The impact is resolved by pymunk's
(Chipmunk2D) impulse solver over a few sub-millisecond steps; the result is
the change of each centre-of-mass velocity. Frame: ISO 8855 (x forward,
y left, yaw CCW positive), which matches pymunk's right-handed axes.
Units: m, s, kg, rad.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import pymunk

from precrash_env.collision import corner_points, point_box_distance

# Solver settings. DT is small so the pre-impact motion integrated during the
# first step (which creates the overlap pymunk needs to see a contact) is
# negligible. MAX_STEPS caps the contact phase at 0.1 s, about a car crash
# pulse: with e = 0 bodies may stay in contact (moving together, or a corner
# kept pressed on a face by the post-impact rotation); such sustained contact
# is integrated up to the cap and then cut off.
_DT = 5e-4  # s
_MAX_STEPS = 200
_ITERATIONS = 30
_SLOP = 1e-4  # m, allowed penetration before position correction kicks in
# Gap [m] up to which the boxes count as "touching"; a gap below it is closed
# by moving the target along the contact normal so contact forms in step 1.
_CONTACT_TOL = 0.05
# Vertices within this distance [m] of the closest one are contact candidates
# (face-to-face contact has two equally close corners).
_FEATURE_TOL = 1e-4


def _check_finite(obj: object) -> None:
    for f in fields(obj):  # type: ignore[arg-type]
        v = getattr(obj, f.name)
        if not math.isfinite(v):
            raise ValueError(f"{f.name} must be finite, got {v!r}")


@dataclass(frozen=True)
class ImpactParams:
    """Collision parameters (all [EST]: typical values, not measured)."""

    ego_mass_kg: float = 1500.0  # [EST] mid-size car
    target_mass_kg: float = 1500.0  # [EST]
    restitution: float = 0.2  # [EST] car-to-car COR, typically 0.1-0.3 at low speed
    friction: float = 0.6  # [EST] sheet-metal/bumper tangential friction coefficient

    def __post_init__(self) -> None:
        _check_finite(self)
        for name in ("ego_mass_kg", "target_mass_kg"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if not 0.0 <= self.restitution <= 1.0:
            raise ValueError(f"restitution must be in [0, 1], got {self.restitution!r}")
        if self.friction < 0:
            raise ValueError(f"friction must be >= 0, got {self.friction!r}")


@dataclass(frozen=True)
class BodyState:
    """Rigid box state at contact: centre [m], heading [rad], centre velocity
    [m/s], yaw rate [rad/s], length/width [m]."""

    x: float
    y: float
    heading: float
    vx: float
    vy: float
    yaw_rate: float
    length: float
    width: float

    def __post_init__(self) -> None:
        _check_finite(self)
        for name in ("length", "width"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")


@dataclass(frozen=True)
class ImpactResult:
    """Impact outcome; velocities in m/s, impulse in N*s."""

    ego_delta_v: tuple[float, float]
    target_delta_v: tuple[float, float]
    delta_v: float  # |ego_delta_v|, crash severity
    target_delta_v_abs: float
    closing_speed: float  # normal approach speed at contact before impact (> 0 approaching, <= 0 no impact)
    ego_velocity_after: tuple[float, float]
    target_velocity_after: tuple[float, float]
    impulse: float  # |total impulse on the ego|


def _make_body(s: BodyState, mass: float, params: ImpactParams) -> tuple[pymunk.Body, pymunk.Poly]:
    body = pymunk.Body(mass, pymunk.moment_for_box(mass, (s.length, s.width)))
    body.position = (s.x, s.y)
    body.angle = s.heading
    body.velocity = (s.vx, s.vy)
    body.angular_velocity = s.yaw_rate
    shape = pymunk.Poly.create_box(body, (s.length, s.width), radius=0.0)
    # Chipmunk combines per-shape coefficients by multiplication
    # (e = e_a * e_b, mu = mu_a * mu_b), so give each shape the square root to
    # make the pair's effective values equal the requested ones.
    shape.elasticity = math.sqrt(params.restitution)
    shape.friction = math.sqrt(params.friction)
    return body, shape


def _box(s: BodyState) -> tuple[float, float, float, float, float]:
    return s.x, s.y, s.heading, s.length, s.width


def _corners(s: BodyState) -> list[tuple[float, float]]:
    return corner_points(_box(s))


def _point_velocity(s: BodyState, p: tuple[float, float]) -> tuple[float, float]:
    return s.vx - s.yaw_rate * (p[1] - s.y), s.vy + s.yaw_rate * (p[0] - s.x)


def _contact(ego: BodyState, tgt: BodyState) -> tuple[float, tuple[float, float], float]:
    """Contact between two touching boxes.

    Returns (separation [m], unit normal pointing from target to ego, closing
    speed [m/s], > 0 approaching). The normal is the separating axis of
    least penetration (SAT), which stays well defined when corners coincide
    (e.g. aligned equal-width boxes), unlike a closest-point gradient. The
    closing speed is the largest over the corners touching the other box, so
    rotation that closes one end of a face-to-face contact counts.
    """
    best = (-math.inf, (1.0, 0.0))
    dx, dy = ego.x - tgt.x, ego.y - tgt.y
    for s in (ego, tgt):
        c, sn = math.cos(s.heading), math.sin(s.heading)
        for ax in ((c, sn), (-sn, c)):
            d = dx * ax[0] + dy * ax[1]
            radius = 0.0
            for b in (ego, tgt):
                cb, sb = math.cos(b.heading), math.sin(b.heading)
                radius += b.length / 2 * abs(cb * ax[0] + sb * ax[1]) + b.width / 2 * abs(-sb * ax[0] + cb * ax[1])
            sep = abs(d) - radius
            if sep > best[0]:
                sign = 1.0 if d >= 0 else -1.0
                best = (sep, (ax[0] * sign, ax[1] * sign))
    sep, n = best
    touching = [(p, point_box_distance(p, _box(tgt))) for p in _corners(ego)]
    touching += [(p, point_box_distance(p, _box(ego))) for p in _corners(tgt)]
    d_min = min(d for _, d in touching)
    closing = -math.inf
    for p, d in touching:
        if d <= d_min + _FEATURE_TOL:
            ve, vt = _point_velocity(ego, p), _point_velocity(tgt, p)
            closing = max(closing, -((ve[0] - vt[0]) * n[0] + (ve[1] - vt[1]) * n[1]))
    return sep, n, closing


def resolve_impact(ego: BodyState, target: BodyState, params: ImpactParams = ImpactParams()) -> ImpactResult:
    """Resolve the ego/target impact starting at first contact.

    Returns zero delta-v (closing_speed <= 0) if the boxes are not approaching.
    Raises ValueError if the boxes are more than 5 cm apart (not in contact).
    """
    gap, normal, closing = _contact(ego, target)
    if gap > _CONTACT_TOL:
        raise ValueError(f"ego and target are not in contact (gap {gap:.3f} m)")
    if closing <= 0.0:  # touching but not approaching: no impact
        zero = (0.0, 0.0)
        v_e, v_t = (float(ego.vx), float(ego.vy)), (float(target.vx), float(target.vy))
        return ImpactResult(zero, zero, 0.0, 0.0, closing, v_e, v_t, 0.0)
    if gap > 0.0:
        # Close a residual gap (the caller's contact-time tolerance) so that
        # the first step already creates the contact.
        target = replace(target, x=target.x + normal[0] * gap, y=target.y + normal[1] * gap)

    space = pymunk.Space()  # gravity (0, 0) and damping 1 (none) by default
    space.iterations = _ITERATIONS
    space.collision_slop = _SLOP
    eb, es = _make_body(ego, params.ego_mass_kg, params)
    tb, ts = _make_body(target, params.target_mass_kg, params)
    space.add(eb, es, tb, ts)
    v_e0, v_t0 = eb.velocity, tb.velocity

    impulse = pymunk.Vec2d(0.0, 0.0)
    started = False
    for _ in range(_MAX_STEPS):
        space.step(_DT)
        step = {"j": pymunk.Vec2d(0.0, 0.0), "n": 0, "approaching": False}

        def collect(arb: pymunk.Arbiter) -> None:
            # each_arbiter orients the arbiter so shapes[0] is the ego's
            # shape: total_impulse is then the impulse applied to the ego.
            step["j"] += arb.total_impulse
            step["n"] += 1
            cps = arb.contact_point_set
            for cp in cps.points:  # normal points ego -> target
                rel = tb.velocity_at_world_point(cp.point_b) - eb.velocity_at_world_point(cp.point_a)
                if rel.dot(cps.normal) < -1e-9:
                    step["approaching"] = True

        eb.each_arbiter(collect)
        impulse += step["j"]
        started = started or step["n"] > 0
        # Resolved once contact has happened and either it is gone or the
        # solver no longer exchanges impulse and nothing still approaches
        # (restitution 0: bodies keep touching while moving together).
        if started and (
            step["n"] == 0
            or (not step["approaching"] and step["j"].length <= 1e-9 * params.ego_mass_kg * closing)
        ):
            break

    dve = eb.velocity - v_e0
    dvt = tb.velocity - v_t0
    return ImpactResult(
        ego_delta_v=(dve.x, dve.y),
        target_delta_v=(dvt.x, dvt.y),
        delta_v=dve.length,
        target_delta_v_abs=dvt.length,
        closing_speed=closing,
        ego_velocity_after=(eb.velocity.x, eb.velocity.y),
        target_velocity_after=(tb.velocity.x, tb.velocity.y),
        impulse=impulse.length,
    )
