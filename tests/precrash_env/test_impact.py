"""resolve_impact against closed-form rigid-body impact mechanics."""

import math

import pytest

from precrash_env.impact import BodyState, ImpactParams, ImpactResult, resolve_impact

L, W = 4.5, 1.8  # m, mid-size car footprint


def _ego(vx: float = 0.0) -> BodyState:
    return BodyState(x=0.0, y=0.0, heading=0.0, vx=vx, vy=0.0, yaw_rate=0.0, length=L, width=W)


def _head_on_target(v: float) -> BodyState:
    """Target in front, facing the ego, front bumpers touching, driving at v towards it."""
    return BodyState(x=L, y=0.0, heading=math.pi, vx=-v, vy=0.0, yaw_rate=0.0, length=L, width=W)


def _oblique_target(v: float = 10.0, angle_deg: float = 30.0, offset: float = 0.5) -> BodyState:
    """Target rotated angle_deg off head-on, moving along its heading at v; its
    foremost corner touches the ego's front face at lateral offset `offset`."""
    h = math.pi + math.radians(angle_deg)
    u = (math.cos(h), math.sin(h))
    w = (-math.sin(h), math.cos(h))
    # Corner +L/2*u - W/2*w has the smallest x for this heading (the one facing the ego).
    corner = (L / 2 * u[0] - W / 2 * w[0], L / 2 * u[1] - W / 2 * w[1])
    assert corner[0] == min(sx * L / 2 * u[0] + sy * W / 2 * w[0] for sx in (1, -1) for sy in (1, -1))
    return BodyState(
        x=L / 2 - corner[0], y=offset - corner[1], heading=h,
        vx=v * u[0], vy=v * u[1], yaw_rate=0.0, length=L, width=W,
    )


@pytest.mark.parametrize("e", [0.0, 0.2, 0.5])
@pytest.mark.parametrize("m_e,m_t", [(1500.0, 1500.0), (1000.0, 2000.0)])
def test_central_head_on_matches_analytic(e, m_e, m_t):
    v = 10.0
    r = resolve_impact(_ego(), _head_on_target(v), ImpactParams(m_e, m_t, restitution=e))
    expected = (1 + e) * m_t / (m_e + m_t) * v
    assert r.delta_v == pytest.approx(expected, rel=0.03)
    assert r.ego_delta_v[0] < 0  # pushed backwards
    assert abs(r.ego_delta_v[1]) < 1e-3 * expected
    assert r.closing_speed == pytest.approx(v)
    assert r.impulse == pytest.approx(m_e * r.delta_v, rel=1e-6)  # impulse-momentum theorem


@pytest.mark.parametrize("friction", [0.0, 0.6])
def test_oblique_impact_conserves_momentum(friction):
    m_e, m_t, v = 1500.0, 1200.0, 10.0
    r = resolve_impact(_ego(vx=5.0), _oblique_target(v), ImpactParams(m_e, m_t, 0.2, friction))
    assert r.delta_v > 1.0  # a real impact happened
    px = m_e * r.ego_delta_v[0] + m_t * r.target_delta_v[0]
    py = m_e * r.ego_delta_v[1] + m_t * r.target_delta_v[1]
    assert math.hypot(px, py) < 0.01 * m_t * v


def test_oblique_frictionless_matches_point_impulse():
    # Single-point impact, Newton restitution along the ego's face normal (-x):
    # j = (1+e) v_n / (1/m_e + 1/m_t + (r_e x n)^2/I_e + (r_t x n)^2/I_t).
    m_e, m_t, e, v = 1500.0, 1500.0, 0.2, 10.0
    tgt = _oblique_target(v, offset=0.5)
    inertia = lambda m: m * (L**2 + W**2) / 12
    p = (L / 2, 0.5)
    n = (-1.0, 0.0)
    r_e, r_t = p, (p[0] - tgt.x, p[1] - tgt.y)
    cross_n = lambda r: r[0] * n[1] - r[1] * n[0]
    v_n = -((0.0 - tgt.vx) * n[0] + (0.0 - tgt.vy) * n[1])  # -(v_ego - v_target).n, no rotation
    k = 1 / m_e + 1 / m_t + cross_n(r_e) ** 2 / inertia(m_e) + cross_n(r_t) ** 2 / inertia(m_t)
    dv_expected = (1 + e) * v_n / k / m_e
    r = resolve_impact(_ego(), tgt, ImpactParams(m_e, m_t, e, friction=0.0))
    assert r.closing_speed == pytest.approx(v_n)
    assert r.ego_delta_v[0] == pytest.approx(-dv_expected, rel=0.01)
    assert abs(r.ego_delta_v[1]) < 0.01 * dv_expected


def test_plastic_impact_ends_at_common_velocity():
    m_e, m_t = 1000.0, 2000.0
    r = resolve_impact(_ego(vx=5.0), _head_on_target(10.0), ImpactParams(m_e, m_t, restitution=0.0))
    v_common = (m_e * 5.0 + m_t * -10.0) / (m_e + m_t)
    assert r.ego_velocity_after[0] == pytest.approx(v_common, rel=0.03)
    assert r.target_velocity_after[0] == pytest.approx(v_common, rel=0.03)
    assert r.ego_delta_v[0] == pytest.approx(v_common - 5.0, rel=0.03)


@pytest.mark.parametrize(
    "target",
    [
        # in front, driving away
        BodyState(x=L, y=0.0, heading=math.pi, vx=5.0, vy=0.0, yaw_rate=0.0, length=L, width=W),
        # side by side, sliding past (no normal approach)
        BodyState(x=0.0, y=W, heading=0.0, vx=10.0, vy=0.0, yaw_rate=0.0, length=L, width=W),
    ],
    ids=["moving-apart", "sliding-past"],
)
def test_not_approaching_gives_zero_delta_v(target):
    r = resolve_impact(_ego(), target)
    assert r.delta_v == 0.0
    assert r.ego_delta_v == (0.0, 0.0) and r.target_delta_v == (0.0, 0.0)
    assert r.impulse == 0.0
    assert r.closing_speed <= 0.0
    assert r.target_velocity_after == (target.vx, target.vy)


def test_rear_end_pushes_ego_forward():
    e, m, v = 0.2, 1500.0, 10.0
    target = BodyState(x=-L, y=0.0, heading=0.0, vx=v, vy=0.0, yaw_rate=0.0, length=L, width=W)
    r = resolve_impact(_ego(), target, ImpactParams(m, m, restitution=e))
    assert r.ego_delta_v[0] > 0
    assert abs(r.ego_delta_v[1]) < 1e-3 * r.delta_v
    assert r.delta_v == pytest.approx((1 + e) * v / 2, rel=0.03)


@pytest.mark.parametrize(
    "kwargs,field",
    [
        ({"restitution": 1.5}, "restitution"),
        ({"restitution": -0.1}, "restitution"),
        ({"ego_mass_kg": -1.0}, "ego_mass_kg"),
        ({"target_mass_kg": 0.0}, "target_mass_kg"),
        ({"friction": -0.1}, "friction"),
        ({"ego_mass_kg": math.nan}, "ego_mass_kg"),
    ],
)
def test_bad_params_raise(kwargs, field):
    with pytest.raises(ValueError, match=field):
        ImpactParams(**kwargs)


@pytest.mark.parametrize(
    "kwargs,field",
    [({"length": 0.0}, "length"), ({"width": -1.0}, "width"), ({"x": math.nan}, "x"), ({"vx": math.inf}, "vx")],
)
def test_bad_body_state_raises(kwargs, field):
    base = dict(x=0.0, y=0.0, heading=0.0, vx=0.0, vy=0.0, yaw_rate=0.0, length=L, width=W)
    with pytest.raises(ValueError, match=field):
        BodyState(**{**base, **kwargs})


def test_far_apart_raises():
    far = BodyState(x=L + 1.0, y=0.0, heading=math.pi, vx=-10.0, vy=0.0, yaw_rate=0.0, length=L, width=W)
    with pytest.raises(ValueError, match="contact"):
        resolve_impact(_ego(), far)


def test_deterministic():
    args = (_ego(vx=3.0), _oblique_target(12.0), ImpactParams(1400.0, 1700.0, 0.3, 0.6))
    a, b = resolve_impact(*args), resolve_impact(*args)
    assert isinstance(a, ImpactResult)
    assert repr(a) == repr(b)  # repr round-trips floats exactly: bit-identical
