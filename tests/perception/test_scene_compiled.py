"""The compiled scene assembly (`scene.build_scene`: `scene_rows_kernel` and its pieces) against the numpy version it
replaced, frozen below: the same scatterers bit for bit and the same RNG draws, on random scenes (several cars
that occlude each other, point targets, culled cars, mirror and double-bounce ghosts, clutter, ego motion).
Ties of the double bounce's amplitudes (none in random scenes) now keep the points' order: tested on its own."""

from __future__ import annotations

import math

import numpy as np
import pytest

from perception.scene import (
    PointTarget,
    Scatterers,
    SceneConfig,
    VehicleTarget,
    build_scene,
    clutter_scatterers,
    double_bounce_ghosts,
    mirror_ghosts,
    occluded,
    out_of_view,
    point_scatterers,
    vehicle_scatterers,
)
from perception.types import Part

_FIELDS = ("x", "y", "z", "vx", "vy", "ux", "uy", "rho", "phi0", "omega", "amplitude", "phase")


# --------------------------------------------------------------------------- the numpy scene (frozen)
def _empty() -> Scatterers:
    z = np.zeros(0)
    zi = np.zeros(0, dtype=np.int32)
    return Scatterers(*(z,) * len(_FIELDS), zi, zi.astype(np.int8), zi.astype(np.int8), z)


def _make(n: int, **arrays) -> Scatterers:
    def column(value, dtype):
        value = np.asarray(value, dtype=dtype)
        return np.full(n, value, dtype=dtype) if value.ndim == 0 else value.copy()

    floats = np.zeros((len(_FIELDS), n))
    for row, k in zip(floats, _FIELDS):
        if k in arrays:
            row[:] = arrays[k]
    return Scatterers(**dict(zip(_FIELDS, floats)), object_id=np.full(n, int(arrays.get("object_id", 0)), np.int32),
                      part=column(arrays.get("part", int(Part.BODY)), np.int8),
                      wheel_index=column(arrays.get("wheel_index", -1), np.int8),
                      path_factor=column(arrays.get("path_factor", 1.0), float))


def _concat(parts) -> Scatterers:
    parts = [p for p in parts if len(p)]
    if not parts:
        return _empty()
    return Scatterers(**{k: np.concatenate([getattr(p, k) for p in parts]) for k in Scatterers.__dataclass_fields__})


def _point(t: PointTarget, rng) -> Scatterers:
    return _make(1, x=t.x, y=t.y, z=0.5, vx=t.vx, vy=t.vy, amplitude=math.sqrt(10 ** (t.rcs_dbsm / 10)),
                 phase=rng.uniform(0, 2 * np.pi), object_id=t.object_id, part=int(Part.BODY))


def _mirror(sc: Scatterers, line_y: float, loss_db: float) -> Scatterers:
    if not len(sc):
        return sc
    g = sc.select((np.sign(sc.y - line_y) == np.sign(0.0 - line_y)) & (sc.part != int(Part.GHOST)))
    k = 10 ** (loss_db / 20)
    return Scatterers(x=g.x, y=2 * line_y - g.y, z=g.z, vx=g.vx, vy=-g.vy, ux=g.ux, uy=-g.uy, rho=g.rho,
                      phi0=g.phi0, omega=g.omega, amplitude=g.amplitude * k, phase=g.phase,
                      object_id=g.object_id, part=np.full(len(g), int(Part.GHOST), np.int8),
                      wheel_index=np.full(len(g), -1, np.int8), path_factor=g.path_factor)


def _double_bounce(sc: Scatterers, n_points: int, loss_db: float) -> Scatterers:
    body = np.flatnonzero((sc.part == int(Part.BODY)) & (sc.path_factor == 1.0))
    if not len(body) or n_points == 0:
        return _empty()
    g = sc.select(body[np.argsort(-sc.amplitude[body])[:n_points]])
    k = 10 ** (loss_db / 20)
    return Scatterers(x=g.x, y=g.y, z=g.z, vx=g.vx, vy=g.vy, ux=g.ux, uy=g.uy, rho=g.rho, phi0=g.phi0,
                      omega=g.omega, amplitude=g.amplitude * k, phase=g.phase, object_id=g.object_id,
                      part=np.full(len(g), int(Part.GHOST), np.int8), wheel_index=np.full(len(g), -1, np.int8),
                      path_factor=np.full(len(g), 2.0))


def _clutter(cfg: SceneConfig, rng, fov_half_rad: float, ego_velocity) -> Scatterers:
    n = int(rng.poisson(cfg.clutter_density_per_m2 * fov_half_rad * cfg.clutter_range_m ** 2))
    if n == 0:
        return _empty()
    r = cfg.clutter_range_m * np.sqrt(rng.random(n))
    a = rng.uniform(-fov_half_rad, fov_half_rad, n)
    return _make(n, x=r * np.cos(a), y=r * np.sin(a), z=0.0, vx=-ego_velocity[0], vy=-ego_velocity[1],
                 amplitude=np.sqrt(rng.exponential(1.0, n) * 10 ** (cfg.clutter_rcs_dbsm / 10)),
                 phase=rng.uniform(0, 2 * np.pi, n), object_id=-1, part=int(Part.CLUTTER))


def _occluded(sc: Scatterers, boxes: np.ndarray, box_ids: np.ndarray, sensor_xy=(0.0, 0.0)) -> np.ndarray:
    n = len(sc)
    hidden = np.zeros(n, dtype=bool)
    if n == 0 or len(boxes) == 0:
        return hidden
    sx, sy = sensor_xy
    for (bx, by, bh, bl, bw), bid in zip(boxes, box_ids):
        if not np.any(sc.object_id != bid):
            continue
        c, s = math.cos(bh), math.sin(bh)
        ox, oy = c * (sx - bx) + s * (sy - by), -s * (sx - bx) + c * (sy - by)
        px, py = c * (sc.x - bx) + s * (sc.y - by), -s * (sc.x - bx) + c * (sc.y - by)
        dx, dy = px - ox, py - oy
        t0, t1 = np.zeros(n), np.ones(n) * (1.0 - 1e-6)
        for o, d, h in ((ox, dx, 0.5 * bl), (oy, dy, 0.5 * bw)):
            with np.errstate(divide="ignore", invalid="ignore"):
                ta, tb = (-h - o) / d, (h - o) / d
            lo, hi = np.minimum(ta, tb), np.maximum(ta, tb)
            parallel = np.abs(d) < 1e-12
            inside = np.abs(o) <= h
            lo = np.where(parallel, np.where(inside, -np.inf, np.inf), lo)
            hi = np.where(parallel, np.where(inside, np.inf, -np.inf), hi)
            t0, t1 = np.maximum(t0, lo), np.minimum(t1, hi)
        hidden |= (t0 < t1) & (sc.object_id != bid)
    return hidden


def _numpy_build_scene(targets, cfg, rng, fov_half_rad=math.pi / 2, sensor_z=0.3, ego_velocity=(0.0, 0.0),
                       cull_half_angle_rad=None, cull_range_m=None, cull_horizon_s=0.1) -> Scatterers:
    cull = (cull_half_angle_rad is not None or cull_range_m is not None) and cfg.mirror_line_y is None
    half = math.pi if cull_half_angle_rad is None else cull_half_angle_rad
    direct, boxes, ids = [], [], []
    for tgt in targets:
        if isinstance(tgt, VehicleTarget):
            if not (cull and out_of_view(tgt, half, cull_range_m, 0.1 + cull_horizon_s * (
                    abs(tgt.speed) + math.hypot(*ego_velocity) + abs(tgt.yaw_rate) * tgt.length))):
                direct.append(vehicle_scatterers(tgt, cfg, rng))  # (compiled since, checked in test_radar_kernels)
            boxes.append((tgt.x, tgt.y, tgt.heading, tgt.length, tgt.width))
            ids.append(tgt.object_id)
        else:
            direct.append(_point(tgt, rng))
    sc = _concat(direct)
    if len(sc):
        hidden = _occluded(sc, np.array(boxes).reshape(-1, 5), np.array(ids, dtype=np.int32))
        if hidden.any():
            sc = sc.select(~hidden)
    ghosts = [_double_bounce(sc, cfg.double_bounce_points, cfg.double_bounce_db)]
    if cfg.mirror_line_y is not None:
        ghosts.append(_mirror(sc, cfg.mirror_line_y, cfg.mirror_reflection_db))
    sc = _concat([sc, *ghosts, _clutter(cfg, rng, fov_half_rad, ego_velocity)])
    if ego_velocity != (0.0, 0.0) and len(sc):
        moving = sc.part != int(Part.CLUTTER)
        sc = Scatterers(**{**{k: getattr(sc, k) for k in sc.__dataclass_fields__},
                           "vx": np.where(moving, sc.vx - ego_velocity[0], sc.vx),
                           "vy": np.where(moving, sc.vy - ego_velocity[1], sc.vy)})
    return sc


# --------------------------------------------------------------------------- random scenes
def _random_scene(g: np.random.Generator):
    targets = [VehicleTarget(float(g.uniform(-5, 40)), float(g.uniform(-15, 15)), float(g.uniform(-4, 4)),
                             float(g.uniform(-2, 15)), float(g.uniform(3.5, 5.5)), float(g.uniform(1.5, 2.1)),
                             float(g.uniform(-0.5, 0.5)) if g.random() < 0.3 else 0.0, object_id=i + 1)
               for i in range(int(g.integers(0, 4)))]
    targets += [PointTarget(float(g.uniform(1, 30)), float(g.uniform(-10, 10)), float(g.normal()), float(g.normal()),
                            float(g.uniform(-10, 20)), object_id=10 + i) for i in range(int(g.integers(0, 3)))]
    targets = [targets[j] for j in g.permutation(len(targets))]
    ego = (0.0, 0.0) if g.random() < 0.5 else (float(g.uniform(0, 10)), float(g.uniform(-1, 1)))
    cfg = SceneConfig(mirror_line_y=float(g.uniform(-8, 8)) if g.random() < 0.3 else None,
                      double_bounce_points=int(g.integers(0, 8)), clutter_density_per_m2=float(g.uniform(0, 0.02)))
    cull = dict(cull_half_angle_rad=0.6, cull_range_m=30.0) if g.random() < 0.5 else {}
    return targets, ego, cfg, cull


def _assert_same(got: Scatterers, want: Scatterers) -> None:
    for k in Scatterers.__dataclass_fields__:
        a, b = getattr(got, k), getattr(want, k)
        assert a.dtype == b.dtype and a.shape == b.shape, k
        np.testing.assert_array_equal(a, b, err_msg=k)


def test_build_scene_equals_the_numpy_version_bit_for_bit():
    g = np.random.default_rng(7)
    kinds = {"mirror": 0, "culled": 0, "point": 0}
    for case in range(150):
        targets, ego, cfg, cull = _random_scene(g)
        a, b = np.random.default_rng(case), np.random.default_rng(case)
        got = build_scene(targets, cfg, a, 0.7, ego, **cull)
        want = _numpy_build_scene(targets, cfg, b, 0.7, 0.3, ego, **cull)
        _assert_same(got, want)
        assert a.bit_generator.state == b.bit_generator.state  # the same draws
        cars = [t for t in targets if isinstance(t, VehicleTarget)]
        kinds["mirror"] += bool(np.any(got.part == Part.GHOST) and cfg.mirror_line_y is not None)
        kinds["point"] += any(isinstance(t, PointTarget) for t in targets)
        kinds["culled"] += bool(cull) and any(out_of_view(t, 0.6, 30.0) for t in cars)
    assert kinds["mirror"] > 10 and kinds["point"] > 30 and kinds["culled"] > 10  # the cases were exercised


def test_the_pieces_equal_the_numpy_versions():
    g = np.random.default_rng(8)
    n_hidden = 0
    for case in range(60):
        cars = [VehicleTarget(float(g.uniform(3, 30)), float(g.uniform(-6, 6)), float(g.uniform(-4, 4)),
                              float(g.uniform(0, 10)), object_id=i) for i in range(3)]
        rng = np.random.default_rng(case)
        sc = Scatterers.concat([vehicle_scatterers(c, SceneConfig(), rng) for c in cars])
        boxes = np.array([(c.x, c.y, c.heading, c.length, c.width) for c in cars])
        ids = np.array([c.object_id for c in cars], np.int32)
        sensor = (float(g.uniform(-1, 1)), float(g.uniform(-1, 1)))
        hidden = occluded(sc, boxes, ids, sensor)
        np.testing.assert_array_equal(hidden, _occluded(sc, boxes, ids, sensor))
        n_hidden += hidden.sum()
        line = float(g.uniform(-8, 8))
        _assert_same(mirror_ghosts(sc, line, -6.0), _mirror(sc, line, -6.0))
        k = int(g.integers(0, 9))
        _assert_same(double_bounce_ghosts(sc, k, -12.0), _double_bounce(sc, k, -12.0))
        cfg = SceneConfig(clutter_density_per_m2=float(g.uniform(0, 0.05)))
        ego = (float(g.uniform(0, 5)), 0.0)
        a, b = np.random.default_rng(case), np.random.default_rng(case)
        _assert_same(clutter_scatterers(cfg, a, 0.7, ego), _clutter(cfg, b, 0.7, ego))
        t = PointTarget(5.0, 1.0, 1.0, -2.0, 3.0, object_id=4)
        _assert_same(point_scatterers(t, a), _point(t, b))
        assert a.bit_generator.state == b.bit_generator.state
    assert n_hidden > 100  # the occlusion test really hid points


def test_empty_scene_and_an_occluder_that_hides_everything():
    cfg = SceneConfig(clutter_density_per_m2=0.0)
    sc = build_scene([], cfg, np.random.default_rng(0))
    assert len(sc) == 0 and sc.object_id.dtype == np.int32 and sc.part.dtype == np.int8
    # a wide truck right in front hides the car behind it
    truck = VehicleTarget(4.0, 0.0, 0.0, 0.0, length=2.0, width=6.0, object_id=1)
    car = VehicleTarget(15.0, 0.0, math.pi, 5.0, object_id=2)
    sc = build_scene([truck, car], cfg, np.random.default_rng(0))
    assert len(sc) > 0 and not np.any(sc.object_id == 2)
    with pytest.raises(TypeError, match="PointTarget or VehicleTarget"):
        build_scene([object()], cfg, np.random.default_rng(0))


def test_double_bounce_ties_go_to_the_earlier_point():
    """Equal amplitudes (posts of one RCS) keep the points' order: a stable sort, the same on every machine
    (numpy's default sort orders ties differently with the SIMD extensions it finds)."""
    posts = [PointTarget(10.0 + k, 0.0, 0.0, 0.0, rcs_dbsm=(0.0, 5.0, 10.0)[k % 3], object_id=100 + k)
             for k in range(40)]
    cfg = SceneConfig(clutter_density_per_m2=0.0, double_bounce_points=8)
    a, b = np.random.default_rng(0), np.random.default_rng(0)
    got = build_scene(posts, cfg, a)
    direct = _concat([_point(t, b) for t in posts])
    body = np.flatnonzero(direct.part == Part.BODY)
    want = direct.object_id[body[np.argsort(-direct.amplitude[body], kind="stable")[:8]]]
    ghosts = got.object_id[got.part == Part.GHOST]
    np.testing.assert_array_equal(ghosts, want)
    assert list(ghosts[:3]) == [102, 105, 108]  # the 10 dBsm posts, in order


def test_the_public_pieces_take_read_only_arrays():
    from perception.radar.cube import LinkBudget
    from perception.sensors import RDL

    sc = vehicle_scatterers(VehicleTarget(10.0, 1.0, 0.5, 5.0), SceneConfig(), np.random.default_rng(0))
    frozen = Scatterers(**{k: getattr(sc, k).copy() for k in Scatterers.__dataclass_fields__})
    for k in Scatterers.__dataclass_fields__:
        getattr(frozen, k).flags.writeable = False
    boxes = np.array([[5.0, 0.0, 0.0, 1.0, 3.0]])
    boxes.flags.writeable = False
    ids = np.array([9], np.int64)  # another integer type than the kernel's
    np.testing.assert_array_equal(occluded(frozen, boxes, ids), _occluded(sc, boxes, ids))
    _assert_same(mirror_ghosts(frozen, 4.0, -6.0), _mirror(sc, 4.0, -6.0))
    _assert_same(double_bounce_ghosts(frozen, 5, -12.0), _double_bounce(sc, 5, -12.0))
    link = LinkBudget()
    got = link.amplitude(RDL, frozen.amplitude, frozen.x, frozen.y)  # (positions as range and azimuth: any values)
    np.testing.assert_array_equal(got, link.amplitude(RDL, sc.amplitude.copy(), sc.x.copy(), sc.y.copy()))
    assert got.max() > 0
    scalar = link.amplitude(RDL, 1.0, 5.0, 0.1)
    assert isinstance(scalar, np.float64) and scalar > 0


def test_double_bounce_ghosts_rejects_a_bad_count():
    sc = vehicle_scatterers(VehicleTarget(10.0, 1.0, 0.5, 5.0), SceneConfig(), np.random.default_rng(0))
    for bad in (-2, 2.5, True):
        with pytest.raises(ValueError, match="n_points"):
            double_bounce_ghosts(sc, bad, -12.0)
    assert len(double_bounce_ghosts(sc, np.int64(3), -12.0).x) == 3
