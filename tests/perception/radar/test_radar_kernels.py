"""The compiled (numba) detection model and scene against the numpy versions they replaced.

- `detection.detect`'s dense mode (`kernels.detection_frame`: kinematics, sweep, smear, ring mean, CFAR draws)
  against the numpy dense model it replaced, frozen below: the same detections, labels and RNG draws, the
  values equal to rounding (the frame's arctan2, modulus and log10 are libm's, numpy's SIMD ones round
  differently in the last bit), on random scenes (cars, point targets beyond the unambiguous velocity,
  clutter, mirror ghosts, Doppler wrap, both sensors).
- `kernels.ring_mean` against the dense map's uniform filters; the helpers against numpy's rules.
- `scene.vehicle_scatterers` (one compiled pass) against the numpy version: the same draws in the same
  order, the same points to rounding.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from perception.radar import kernels
from perception.radar.cube import LinkBudget
from perception.radar.detection import (
    _GUARD,
    _OUTER,
    _SIDE_LOBE,
    _amplitude_gain,
    _false_alarm_floor,
    _scratch_maps,
    detect,
    wrap_velocity,
)
from perception.scene import (
    PointTarget,
    Scatterers,
    SceneConfig,
    VehicleTarget,
    build_scene,
    vehicle_scatterers,
)
from perception.sensors import RDL, SRR, RadarSensor
from perception.types import Part

LINK = LinkBudget()


# --------------------------------------------------------------------------- the numpy dense model (frozen)
def _cfar_decision(rng: np.random.Generator, power: np.ndarray, ring_mean: np.ndarray, pfa: float,
                   n_virtual: int) -> tuple[np.ndarray, np.ndarray]:
    """(detected, reported SNR) of cells with the model's signal power `power` and training-ring mean
    `ring_mean` (both in the map's units: per-antenna SNR times sqrt(n_virtual)).

    The signal chain averages |X|^2 over L = n_virtual antennas: signal power S plus unit noise per
    antenna gives 1/(2L) times a non-central chi-square with 2L degrees of freedom and non-centrality
    2 L S (mean 1 + S). CA-CFAR detects it above alpha times its noise estimate, 1 plus the ring's mean
    signal power per antenna (264 cells: its own noise barely fluctuates); the SNR it reports is the
    ratio. A Swerling law is not applied again: the scatterer amplitudes already fluctuate."""
    g = math.sqrt(n_virtual)
    measured = rng.noncentral_chisquare(2 * n_virtual, 2 * n_virtual * power / g) / (2 * n_virtual)
    noise = 1.0 + ring_mean / g
    return measured > _false_alarm_floor(pfa, n_virtual) * noise, measured / noise



def _numpy_rcs_estimate(snr_db: np.ndarray, range_m: np.ndarray, azimuth: np.ndarray, sensor: RadarSensor,
                        link: LinkBudget) -> np.ndarray:
    """The RCS estimate as numpy computed it: the radar equation inverted at the reported SNR."""
    snr = 10 ** (np.asarray(snr_db, dtype=np.float64) / 10)
    unit = link.unit_snr(sensor, range_m, azimuth, sensor.n_samples * sensor.n_chirps)
    return 10 * np.log10(np.maximum(snr, 1e-12) / unit)


def _false_alarm_snr(rng: np.random.Generator, n: int, pfa: float, n_virtual: int) -> np.ndarray:
    """Reported SNR of noise cells that crossed the threshold: the threshold factor plus the exceedance
    of a mean of n_virtual exponentials (scale 1 / n_virtual)."""
    return _false_alarm_floor(pfa, n_virtual) + rng.exponential(1.0 / n_virtual, n)


def _group_max(keys: np.ndarray, values: np.ndarray, payload: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(unique keys ascending, inverse index, per key the payload of its largest value): np.unique's first two
    answers, and for ties the entry that comes first, what a stable lexsort on (-value, key) picks; one
    stable sort instead of a two-key lexsort."""
    order = np.argsort(keys, kind="stable")
    sk = keys[order]
    start = np.ones(len(sk), bool)
    start[1:] = sk[1:] != sk[:-1]
    starts = np.flatnonzero(start)
    group = np.cumsum(start) - 1
    inv = np.empty(len(keys), np.intp)
    inv[order] = group
    sv = values[order]
    best = np.maximum.reduceat(sv, starts)
    # the first (in the original order, which the stable sort keeps inside a group) entry holding the maximum
    pos = np.where(sv == best[group], np.arange(len(sv)), len(sv))
    first = np.minimum.reduceat(pos, starts)
    return sk[starts], inv, payload[order[first]]


def _circular_span(cols: np.ndarray, n: int) -> tuple[int, int]:
    """(start, length) of the shortest circular arc of 0..n-1 that holds every value of `cols`."""
    u = np.flatnonzero(np.bincount(cols, minlength=n))  # the occupied columns, ascending
    gaps = np.diff(np.append(u, u[0] + n))  # gap after each occupied column, the last one wrapping
    k = int(np.argmax(gaps))
    return int(u[(k + 1) % len(u)]), int(n - gaps[k] + 1)


def _numpy_ring_mean(cells: np.ndarray, power: np.ndarray, n_r: int, n_d: int) -> np.ndarray:
    """Mean power over the CA-CFAR training ring around each cell (zero beyond the range axis, circular in
    Doppler), by box sums on an integral image of the window that holds the cells plus the ring margin:
    the same sums a dense map's uniform filters give, at the cost of the occupied patch only."""
    if len(cells) == 0:
        return np.zeros(0)
    rows, cols = cells // n_d, cells % n_d
    r0 = int(rows.min()) - _OUTER
    c0, span = _circular_span(cols, n_d)
    c0 -= _OUTER
    h = int(rows.max()) + _OUTER + 1 - r0
    w = min(span + 2 * _OUTER, n_d)
    # the patch is zero-padded by the margin, so box sums inside it never reach past its border
    patch = np.zeros((h + 1, w + 2 * _OUTER + 1)) if w == n_d else np.zeros((h + 1, w + 1))
    pc = (cols - c0) % n_d
    if w == n_d:  # occupied all round the Doppler axis: unroll the wrap by copying the margins
        dense = np.zeros((h, n_d))
        dense[rows - r0, pc] = power
        patch[1:, 1:] = np.concatenate([dense[:, -_OUTER:], dense, dense[:, :_OUTER]], axis=1)
        pc = pc + _OUTER
    else:
        patch[rows - r0 + 1, pc + 1] = power
    sat = patch.cumsum(0).cumsum(1)
    pr = rows - r0

    def box(half: int) -> np.ndarray:
        a, b = np.clip(pr - half, 0, h), np.clip(pr + half + 1, 0, h)
        c, d = pc - half, pc + half + 1
        return sat[b, d] - sat[a, d] - sat[b, c] + sat[a, c]

    big, small = 2 * _OUTER + 1, 2 * _GUARD + 1
    return (box(_OUTER) - box(_GUARD)) / (big * big - small * small)


# main-lobe spread over the 3x3 neighbourhood (Hann: power 0.25 at +-1 bin per axis)
_OFFSETS = np.array([(a, b) for a in (-1, 0, 1) for b in (-1, 0, 1)])
_OFFSET_WEIGHT = np.array([(1.0 if a == 0 else _SIDE_LOBE) * (1.0 if b == 0 else _SIDE_LOBE) for a, b in _OFFSETS])


def _numpy_dense_model(sensor: RadarSensor, sc: Scatterers, link: LinkBudget, rng: np.random.Generator, pfa: float,
                  t0: float, sensor_z: float, window_loss_db: float) -> dict[str, np.ndarray]:
    """Every cell whose main-lobe-smeared power passes the CA-CFAR decision becomes a detection at the
    cell centre (FFT bin i sits at i cells); labels and azimuth come from its strongest contribution."""
    n_r, n_d = sensor.n_samples, sensor.n_chirps
    dr, dv, vmax = sensor.range_resolution_m, sensor.doppler_resolution_mps, sensor.max_unambiguous_velocity_mps
    tm = t0 + 0.5 * sensor.cpi_s
    hits = {"range": np.zeros(0), "azimuth": np.zeros(0), "doppler": np.zeros(0), "snr_lin": np.zeros(0),
            "power_lin": np.zeros(0),
            "object_id": np.zeros(0, np.int32), "part": np.zeros(0, np.int8), "wheel_index": np.zeros(0, np.int8)}
    if len(sc):
        r = sc.ranges(tm, sensor_z)
        v = wrap_velocity(sc.radial_velocity(tm, sensor_z), vmax)
        az = sc.azimuth(tm)
        amp = link.amplitude(sensor, sc.amplitude, r, az) * _amplitude_gain(sensor, window_loss_db)
        inside = (amp > 0) & (r < sensor.max_range_m) & (np.abs(az) <= sensor.fov_half_rad)
        idx = np.nonzero(inside)[0]
        # a rotating wheel point sweeps its Doppler during the CPI: its energy spreads over the
        # cells it crosses (power 1/n in each of n cells, as for a chirp under the Doppler FFT)
        # (the Hann window weights the middle of the CPI: count the sweep over its central half)
        v0 = sc.radial_velocity(t0 + 0.25 * sensor.cpi_s, sensor_z)[idx]
        v1 = sc.radial_velocity(t0 + 0.75 * sensor.cpi_s, sensor_z)[idx]
        n_sweep = np.maximum(1, np.ceil(np.abs(v1 - v0) / dv).astype(np.int64))
        rep = np.repeat(np.arange(len(idx)), n_sweep)
        step = np.arange(len(rep)) - np.repeat(np.cumsum(n_sweep) - n_sweep, n_sweep)
        v_rep = np.where(n_sweep[rep] > 1, np.minimum(v0, v1)[rep] + (step + 0.5) * dv, v[idx][rep])
        src_rep = idx[rep]
        ri = np.minimum(np.rint(r[src_rep] / dr).astype(np.int64), n_r - 1)
        di = np.rint((wrap_velocity(v_rep, vmax) + vmax) / dv).astype(np.int64) % n_d
        cell = ri * n_d + di
        amp_rep = amp[src_rep] / np.sqrt(n_sweep[rep])
        # coherent sum per cell
        occ, member = np.unique(cell, return_inverse=True)
        z = amp_rep * np.exp(1j * sc.phase[src_rep])
        power = np.abs(np.bincount(member, z.real, len(occ)) + 1j * np.bincount(member, z.imag, len(occ))) ** 2
        best = np.full(len(occ), -1, np.int64)
        idx = src_rep
        order = np.lexsort((-amp_rep, member))
        first = np.ones(len(order), bool)
        first[1:] = member[order][1:] != member[order][:-1]
        best[member[order][first]] = idx[order][first]  # strongest scatterer of each occupied cell
        # spread each cell over its 3x3 neighbourhood with the main-lobe weights
        orow, ocol = occ // n_d, occ % n_d
        nr = orow[:, None] + _OFFSETS[None, :, 0]
        nd = (ocol[:, None] + _OFFSETS[None, :, 1]) % n_d
        contrib = power[:, None] * _OFFSET_WEIGHT[None, :]
        valid = (nr >= 0) & (nr < n_r)
        ncell = (nr * n_d + nd)[valid]
        contrib = contrib[valid]
        source = np.broadcast_to(best[:, None], nr.shape)[valid]
        cells, inv, label_src = _group_max(ncell, contrib, source)
        smeared = np.bincount(inv, contrib, len(cells))
        # CA-CFAR on every cell: strong returns in the training ring raise the noise estimate
        hit, snr_rep = _cfar_decision(rng, smeared, _numpy_ring_mean(cells, smeared, n_r, n_d), pfa, sensor.n_virtual)
        cells, snr, src, snr_rep = cells[hit], smeared[hit], label_src[hit], snr_rep[hit]
        az_sigma = np.hypot(sensor.beamwidth_rad / (1.6 * np.sqrt(2.0 * np.maximum(snr, 1.0))),
                            math.radians(sensor.azimuth_accuracy_deg))
        hits = {"range": (cells // n_d) * dr, "azimuth": az[src] + rng.normal(0, 1, len(src)) * az_sigma,
                "doppler": (cells % n_d) * dv - vmax,
                "snr_lin": snr_rep,
                "power_lin": snr,
                "object_id": sc.object_id[src],
                "part": sc.part[src], "wheel_index": sc.wheel_index[src]}
    n_fa = int(rng.poisson(pfa * n_r * n_d))
    fa_snr = _false_alarm_snr(rng, n_fa, pfa, sensor.n_virtual)
    all_r = np.concatenate([hits["range"], rng.integers(0, n_r, n_fa) * dr])
    all_az = np.concatenate([hits["azimuth"], rng.uniform(-sensor.fov_half_rad, sensor.fov_half_rad, n_fa)])
    snr_db = 10 * np.log10(np.maximum(np.concatenate([hits["snr_lin"], fa_snr]), 1e-12))
    return {
        "power_db": 10 * np.log10(np.maximum(np.concatenate([hits["power_lin"], fa_snr]), 1e-12)),
        "range": all_r,
        "azimuth": all_az,
        "doppler": np.concatenate([hits["doppler"], rng.integers(0, n_d, n_fa) * dv - vmax]),
        "rcs": _numpy_rcs_estimate(snr_db, all_r, all_az, sensor, link),
        "snr": snr_db,
        "object_id": np.concatenate([hits["object_id"], np.full(n_fa, -1, np.int32)]),
        "part": np.concatenate([hits["part"], np.full(n_fa, int(Part.CLUTTER), np.int8)]),
        "wheel_index": np.concatenate([hits["wheel_index"], np.full(n_fa, -1, np.int8)]),
    }


# --------------------------------------------------------------------------- the numpy vehicle model (frozen)
_CORNERS = np.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]])
_NORMALS = np.array([[0.0, 1.0], [-1.0, 0.0], [0.0, -1.0], [1.0, 0.0]])


def _numpy_vehicle_scatterers(target: VehicleTarget, cfg: SceneConfig, rng: np.random.Generator,
                       sensor_xy: tuple[float, float] = (0.0, 0.0)) -> Scatterers:
    """Body and wheel scatterers of one car as seen from sensor_xy (sensor frame).

    All edges and wheels are drawn in one vectorised pass (no loop per edge or wheel)."""
    c, s = math.cos(target.heading), math.sin(target.heading)
    hl, hw = 0.5 * target.length, 0.5 * target.width
    corners = _CORNERS * (hl, hw)
    rot = np.array([[c, -s], [s, c]])
    centre = np.array([target.x, target.y])
    los_body = rot.T @ (np.asarray(sensor_xy, dtype=float) - centre)  # sensor position in the body frame
    v_body = np.array([target.speed * c, target.speed * s])

    # --- body: edges whose outward normal faces the sensor ---
    p0, p1 = corners, np.roll(corners, -1, axis=0)
    mid = 0.5 * (p0 + p1)
    facing = np.einsum("ij,ij->i", _NORMALS, los_body[None] - mid)
    edges = np.nonzero(facing > 0.0)[0]
    edge_len = np.linalg.norm(p1 - p0, axis=1)[edges]
    counts = np.maximum(1, rng.poisson(cfg.body_points_per_m * edge_len))
    e = np.repeat(edges, counts)
    length_e = np.repeat(edge_len, counts)
    n = len(e)
    # position along the edge: a uniform share plus a share concentrated near both corners
    near_corner = rng.random(n) < cfg.corner_share
    u = rng.random(n)
    d = np.minimum(rng.exponential(cfg.corner_spread_m, n) / length_e, 1.0)
    u = np.where(near_corner, np.where(rng.random(n) < 0.5, d, 1.0 - d), u)
    depth = np.minimum(rng.exponential(cfg.penetration_m / 3.0, n), cfg.penetration_m)
    pts = p0[e] + u[:, None] * (p1 - p0)[e] - depth[:, None] * _NORMALS[e]
    r = pts @ rot.T  # offsets from the centre in the sensor frame
    cos_inc = facing[edges] / np.maximum(np.linalg.norm(los_body[None] - mid[edges], axis=1), 1e-9)
    rcs_each = (10 ** (cfg.body_rcs_dbsm / 10) * np.repeat(cos_inc, counts)
                / max(cfg.body_points_per_m * (target.length + target.width), 1.0))
    body_amp = np.sqrt(rng.exponential(1.0, n) * rcs_each)
    body_phase = rng.uniform(0, 2 * np.pi, n)

    # --- wheels: near-side wheels face the sensor; end-on views see them faintly ---
    half_base = 0.5 * cfg.wheelbase_fraction * target.length
    hubs_body = np.array([[half_base, 1.0], [-half_base, 1.0], [-half_base, -1.0], [half_base, -1.0]])
    hubs_body[:, 1] *= hw - cfg.wheel_inset_m
    rng_dist = max(float(np.linalg.norm(los_body)), 1e-9)
    side_facing = np.sign(hubs_body[:, 1]) * los_body[1] / rng_dist  # cosine of side normal and line of sight
    visibility = np.maximum(side_facing, 0.0)
    if abs(los_body[0]) / rng_dist > 0.97:  # seen through the gap under the bumper
        visibility = np.where(visibility <= 0.0, cfg.end_on_wheel_visibility, visibility)
    wheels = np.nonzero(visibility > 0.0)[0]
    m = cfg.wheel_points * len(wheels)
    w = np.repeat(wheels, cfg.wheel_points)
    rho = cfg.wheel_radius_m * np.sqrt(rng.uniform(0.05, 1.0, m))  # uniform over the wheel disc
    phi0 = rng.uniform(-np.pi, np.pi, m)
    hubs = centre + hubs_body @ rot.T
    atten = np.where(np.sin(phi0) > 0.5, cfg.wheel_arch_attenuation, 1.0)
    wheel_amp = atten * np.sqrt(rng.exponential(1.0, m) * (10 ** (cfg.wheel_rcs_dbsm / 10) * visibility[w] / cfg.wheel_points))
    wheel_phase = rng.uniform(0, 2 * np.pi, m)

    # points rotate with the body's yaw rate: v = v_body + omega x r (hubs move with the body too)
    hub_r = hubs[w] - centre
    x = np.concatenate([centre[0] + r[:, 0], hubs[w, 0]])
    y = np.concatenate([centre[1] + r[:, 1], hubs[w, 1]])
    rx, ry = np.concatenate([r[:, 0], hub_r[:, 0]]), np.concatenate([r[:, 1], hub_r[:, 1]])
    wheel = np.concatenate([np.zeros(n, bool), np.ones(m, bool)])
    yaw = np.where(wheel, 0.0, target.yaw_rate)  # wheel hubs keep the former model: body velocity only
    return Scatterers(
        x=x, y=y, z=np.where(wheel, cfg.wheel_radius_m, cfg.body_height_m),
        vx=v_body[0] - yaw * ry, vy=v_body[1] + yaw * rx,
        ux=np.where(wheel, c, 0.0), uy=np.where(wheel, s, 0.0),
        rho=np.concatenate([np.zeros(n), rho]), phi0=np.concatenate([np.zeros(n), phi0]),
        omega=np.where(wheel, target.speed / cfg.wheel_radius_m, 0.0),  # rolling without slip
        amplitude=np.concatenate([body_amp, wheel_amp]), phase=np.concatenate([body_phase, wheel_phase]),
        object_id=np.full(n + m, target.object_id, np.int32),
        part=np.where(wheel, int(Part.WHEEL), int(Part.BODY)).astype(np.int8),
        wheel_index=np.concatenate([np.full(n, -1), w]).astype(np.int8),
        path_factor=np.ones(n + m))


# --------------------------------------------------------------------------- tests
def _random_scene(seed: int, sensor: RadarSensor) -> Scatterers:
    rs = np.random.default_rng(seed)
    targets = [VehicleTarget(rs.uniform(1, 30), rs.uniform(-6, 6), rs.uniform(-math.pi, math.pi), rs.uniform(0, 35),
                             yaw_rate=rs.uniform(-0.5, 0.5), object_id=i) for i in range(int(rs.integers(0, 4)))]
    # beyond the unambiguous velocity: aliased cells, and occupied Doppler columns all round the axis
    targets += [PointTarget(rs.uniform(0.3, 40), rs.uniform(-10, 10), rs.uniform(-60, 60), rs.uniform(-60, 60),
                            object_id=9)]
    cfg = SceneConfig(clutter_density_per_m2=rs.uniform(0, 0.05), mirror_line_y=rs.choice([None, 4.0]))
    return build_scene(targets, cfg, rs, sensor.fov_half_rad, ego_velocity=(rs.uniform(0, 10), 0.0))


def _assert_same_detections(got: dict, want: dict) -> None:
    """The same detections in the same order with the same labels; values equal to a few roundings (the SNR and
    RCS to 1e-5 dB: the CFAR ring's integral image turns a rounding of a strong cell into an absolute error of
    the weak rings beside it; seen: 4e-7 dB, a 103 dB point 2 cm from the sensor)."""
    assert got.keys() == want.keys()
    for k in want:
        assert got[k].dtype == want[k].dtype, k
        if k in ("snr", "rcs"):
            np.testing.assert_allclose(got[k], want[k], rtol=0, atol=1e-5, err_msg=k)
        elif got[k].dtype.kind == "f":
            np.testing.assert_allclose(got[k], want[k], rtol=1e-12, atol=1e-12, err_msg=k)
        else:
            np.testing.assert_array_equal(got[k], want[k], err_msg=k)


@pytest.mark.parametrize("seed", range(40))
def test_compiled_dense_model_is_the_numpy_one(seed):
    sensor = SRR if seed % 4 == 0 else RDL
    sc = _random_scene(seed, sensor)
    r1, r2 = np.random.default_rng(seed), np.random.default_rng(seed)
    got = detect(sensor, sc, LINK, r1, 1e-5, sensor_z=0.3, peaks="all")
    want = _numpy_dense_model(sensor, sc, LINK, r2, 1e-5, 0.0, 0.3, 1.76)
    assert len(want["range"]) > 0
    _assert_same_detections(got, want)
    assert r1.random() == r2.random()  # the same draws, in the same order


def test_compiled_dense_model_on_empty_and_out_of_view_scenes_and_a_small_sensor():
    small = dataclasses.replace(RDL, n_samples=64, n_chirps=36)  # a map size that is not a multiple of 8
    behind = [VehicleTarget(-8.0, 0.0, 0.0, 5.0)]
    for sensor in (RDL, small):
        for targets in ([], behind):
            sc = build_scene(targets, SceneConfig(clutter_density_per_m2=0.0), np.random.default_rng(0),
                             sensor.fov_half_rad)
            got = detect(sensor, sc, LINK, np.random.default_rng(1), 1e-3, peaks="all")
            want = _numpy_dense_model(sensor, sc, LINK, np.random.default_rng(1), 1e-3, 0.0, 0.0, 1.76)
            assert len(want["range"]) > 0  # false alarms at this Pfa
            _assert_same_detections(got, want)
            assert np.all(got["part"] == int(Part.CLUTTER))


def test_scratch_maps_are_left_clean():
    """The kernels leave the cell table's slots and touched flags zero: a frame does not see the cells of the
    one before."""
    for peaks in ("all", "local-max"):
        sc = _random_scene(3, RDL)
        pc = detect(RDL, sc, LINK, np.random.default_rng(0), 1e-5, sensor_z=0.3, peaks=peaks)
        assert len(pc["range"]) > 10  # the table was used
        slots, touched, _ = _scratch_maps(RDL.n_samples, RDL.n_chirps)
        assert not touched.any() and not slots.any()


def test_kinematics_equal_the_scatterer_methods_bit_for_bit():
    sc = _random_scene(5, RDL)
    times = np.array([0.5, 0.25, 0.75]) * RDL.cpi_s
    r, x, y, vr = kernels.kinematics(sc.x, sc.y, sc.z, sc.vx, sc.vy, sc.ux, sc.uy, sc.rho, sc.phi0, sc.omega,
                                     sc.path_factor, times, 0.3)
    assert np.any(sc.rho > 0) and np.any(sc.path_factor == 2.0)  # wheels and double-bounce ghosts
    np.testing.assert_array_equal(r[:, 0], sc.ranges(times[0], 0.3))
    np.testing.assert_array_equal(r, sc.ranges(times, 0.3))
    px, py, _ = sc.positions(times[0])
    np.testing.assert_array_equal(x, px)
    np.testing.assert_array_equal(y, py)
    for k, t in enumerate(times):
        np.testing.assert_array_equal(vr[:, k], sc.radial_velocity(t, 0.3))


def test_wrap_follows_numpy_remainder_at_every_branch():
    vmax = 16.25
    v = np.concatenate([np.array([-vmax, vmax, 3 * vmax, -3 * vmax, 5 * vmax, -1e-17 - vmax, 1e3, -1e3, 0.0]),
                        np.random.default_rng(0).uniform(-100, 100, 2000)])
    want = wrap_velocity(v, vmax)
    got = np.array([kernels._wrap(x, vmax) for x in v])
    np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("spread", [1, 7, 100_000])
def test_ascending_lists_the_flagged_cells_in_order(spread):
    rng = np.random.default_rng(spread)
    cells = np.unique(rng.integers(1000, 1000 + 50 * spread, 50))
    cells = rng.permutation(cells)
    touched = np.zeros(-(-(1000 + 50 * spread) // 8) * 8, np.uint8)  # whole 8-byte words, as the kernels scan them
    touched[cells] = 1
    np.testing.assert_array_equal(kernels._ascending(cells.astype(np.int64), touched), np.sort(cells))


def _filtered_ring_mean(cells, power, n_r, n_d):
    """The CA-CFAR ring mean of a sparse map at its cells, from the dense map's box filters (zero beyond the
    range axis, circular in Doppler)."""
    from scipy.ndimage import uniform_filter

    big, small = 2 * _OUTER + 1, 2 * _GUARD + 1
    dense = np.zeros((n_r, n_d))
    dense.reshape(-1)[cells] = power
    ring = (uniform_filter(dense, big, mode=("constant", "wrap")) * big * big
            - uniform_filter(dense, small, mode=("constant", "wrap")) * small * small)
    return ring.reshape(-1)[cells] / (big * big - small * small)


@pytest.mark.parametrize("seed", range(3))
def test_ring_mean_on_the_occupied_patch_equals_the_dense_uniform_filters(seed):
    """The CA-CFAR ring mean of the dense model, from an integral image of the occupied patch, equals the
    dense map's box filters (zero beyond the range axis, circular in Doppler), also when the cells wrap."""
    rng = np.random.default_rng(seed)
    for trial in range(100):
        n_r, n_d = int(rng.choice([20, 64, 256])), int(rng.choice([16, 40, 512]))
        k = int(rng.integers(1, 200))
        if trial % 3 == 0:  # anywhere
            cells = rng.choice(n_r * n_d, size=min(k, n_r * n_d), replace=False)
        else:  # a patch, across the Doppler wrap on every third trial
            start = n_d - 4 if trial % 3 == 1 else int(rng.integers(0, n_d))
            cells = np.unique(rng.integers(0, n_r, k) * n_d + (rng.integers(0, 8, k) + start) % n_d)
        cells = np.sort(cells).astype(np.int64)
        power = rng.random(len(cells))
        got = kernels.ring_mean(cells, power, n_r, n_d, _GUARD, _OUTER, _scratch_maps(n_r, n_d)[2])
        np.testing.assert_allclose(got, _filtered_ring_mean(cells, power, n_r, n_d), rtol=1e-9, atol=1e-12)
        np.testing.assert_array_equal(got, _numpy_ring_mean(cells, power, n_r, n_d))  # the former integral image


def test_ring_mean_wraps_a_doppler_axis_shorter_than_the_ring():
    """Fewer Doppler bins than the ring is wide: the ring goes round the axis more than once, as the dense
    map's circular box filters do (the numpy version it replaced could not take such a map)."""
    rng = np.random.default_rng(7)
    for n_d in (1, 3, 5, 7, 8):
        n_r = 30
        cells = np.sort(rng.choice(n_r * n_d, size=min(12, n_r * n_d), replace=False)).astype(np.int64)
        power = rng.random(len(cells))
        got = kernels.ring_mean(cells, power, n_r, n_d, _GUARD, _OUTER, _scratch_maps(n_r, n_d)[2])
        np.testing.assert_allclose(got, _filtered_ring_mean(cells, power, n_r, n_d), rtol=1e-9, atol=1e-12,
                                   err_msg=str(n_d))


def _random_car(rs: np.random.Generator) -> VehicleTarget:
    return VehicleTarget(rs.uniform(-30, 30), rs.uniform(-15, 15), rs.uniform(-4, 4), rs.uniform(0, 20),
                         rs.uniform(3.5, 5.5), rs.uniform(1.6, 2.1), rs.uniform(-0.5, 0.5), object_id=3)


@pytest.mark.parametrize("seed", range(60))
def test_compiled_vehicle_scatterers_equal_the_numpy_version(seed):
    """The same draws in the same order and the same points; positions and amplitudes to rounding (BLAS's
    2 x 2 products and the compiled loop round differently), labels and counts exactly."""
    rs = np.random.default_rng(seed)
    car = _random_car(rs)
    if seed % 5 == 0:  # seen end-on: the wheels through the gap under the bumper
        car = dataclasses.replace(car, x=10.0, y=0.0, heading=0.0 if seed % 2 else math.pi)
    sensor_xy = (0.0, 0.0) if seed % 3 else (rs.uniform(-2, 2), rs.uniform(-1, 1))
    r1, r2 = np.random.default_rng(seed), np.random.default_rng(seed)
    got = vehicle_scatterers(car, SceneConfig(), r1, sensor_xy)
    want = _numpy_vehicle_scatterers(car, SceneConfig(), r2, sensor_xy)
    assert r1.random() == r2.random()
    for k in Scatterers.__dataclass_fields__:
        a, b = getattr(got, k), getattr(want, k)
        assert a.dtype == b.dtype and a.shape == b.shape, k
        if a.dtype.kind == "f":
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12, err_msg=k)
        else:
            np.testing.assert_array_equal(a, b, err_msg=k)


def _numpy_amplitude(link: LinkBudget, sensor: RadarSensor, rcs_amplitude, path_range, azimuth):
    """The radar equation as numpy computed it before it was compiled (frozen)."""
    pt = 10 ** ((link.tx_power_dbm - 30) / 10)
    g = 10 ** (link.antenna_gain_dbi / 10)
    k = pt * g * g * sensor.wavelength_m ** 2 / ((4 * math.pi) ** 3 * 10 ** (link.system_loss_db / 10))
    pattern = np.maximum(np.cos(azimuth), 0.0)
    return rcs_amplitude * pattern * np.sqrt(k / link.noise_power_w(sensor)) / np.maximum(path_range, 0.1) ** 2


def test_radar_equation_equals_the_numpy_version_bit_for_bit():
    g = np.random.default_rng(11)
    for sensor in (RDL, SRR):
        for link in (LINK, LinkBudget(tx_power_dbm=5.0, antenna_gain_dbi=10.0, system_loss_db=1.0)):
            rcs, r, az = g.exponential(1.0, 3000), g.uniform(0.0, 80.0, 3000), g.uniform(-3.2, 3.2, 3000)
            r[:20] = g.uniform(0.0, 0.1, 20)  # inside the 0.1 m floor
            np.testing.assert_array_equal(link.amplitude(sensor, rcs, r, az), _numpy_amplitude(link, sensor, rcs, r, az))
    # broadcasting, as numpy's: a scalar range against azimuths
    az = np.array([0.0, 1.0, 2.0])
    got = LINK.amplitude(RDL, 2.0, 5.0, az)
    assert got.shape == (3,) and got[2] == 0.0  # behind the antenna
    np.testing.assert_array_equal(got, _numpy_amplitude(LINK, RDL, 2.0, 5.0, az))


def _numpy_labels(det, sc: Scatterers, sensor: RadarSensor, link: LinkBudget, sensor_z: float):
    """The signal chain's ground-truth labels as numpy computed them before they were compiled (frozen):
    (best scatterer per detection, explained)."""
    tk = np.linspace(0.0, sensor.cpi_s, 9)
    vmax = sensor.max_unambiguous_velocity_mps
    xs, ys, _ = sc.positions(tk)
    r_k = sc.ranges(tk, sensor_z)
    v_k = np.stack([sc.radial_velocity(t, sensor_z) for t in tk], axis=1)
    v_k = (v_k + vmax) % (2 * vmax) - vmax
    az = np.arctan2(ys[:, 4], xs[:, 4])
    amp = link.amplitude(sensor, sc.amplitude, r_k[:, 4], az)

    def gap2(value, lo, hi, cell):
        v = (value / cell).astype(np.float32)[:, None]
        g = np.maximum((lo / cell).astype(np.float32)[None] - v, v - (hi / cell).astype(np.float32)[None])
        np.maximum(g, np.float32(0.0), out=g)
        return np.square(g, out=g)

    d2 = gap2(det["range"], r_k.min(1), r_k.max(1), sensor.range_resolution_m)
    d2 += gap2(det["doppler"], v_k.min(1), v_k.max(1), sensor.doppler_resolution_mps)
    da = ((det["azimuth"] / sensor.beamwidth_rad).astype(np.float32)[:, None]
          - (az / sensor.beamwidth_rad).astype(np.float32)[None])
    cost = np.square(da, out=da)
    cost += d2
    cost *= np.float32(-0.5)
    cost += np.log(np.maximum(amp, 1e-30)).astype(np.float32)[None]
    best = np.argmax(cost, axis=1)
    return best, d2[np.arange(len(best)), best] < 8.0


def test_signal_chain_labels_equal_the_numpy_version():
    from perception.radar.simulator import _labels

    g = np.random.default_rng(12)
    n_explained = 0
    for case in range(12):
        sensor = RDL if case % 2 else SRR
        sc = _random_scene(100 + case, sensor)
        n = int(g.integers(2, 300))
        det = {"range": g.uniform(0, sensor.max_range_m, n), "doppler": g.uniform(-20, 20, n),
               "azimuth": g.uniform(-1, 1, n), "snr": g.uniform(10, 40, n)}
        near = g.integers(0, len(sc), n // 2)  # half of them on scatterers, so that most of those are explained
        t = 0.5 * sensor.cpi_s
        det["range"][: n // 2] = sc.ranges(t, 0.3)[near] + g.normal(0, 0.05, n // 2)
        det["doppler"][: n // 2] = wrap_velocity(sc.radial_velocity(t, 0.3)[near], sensor.max_unambiguous_velocity_mps)
        det["azimuth"][: n // 2] = sc.azimuth(t)[near]
        best, explained = _numpy_labels(det, sc, sensor, LINK, 0.3)
        got = _labels(det, sc, sensor, LINK, 0.3)
        np.testing.assert_array_equal(got["object_id"], np.where(explained, sc.object_id[best], -1))
        np.testing.assert_array_equal(got["part"], np.where(explained, sc.part[best], int(Part.CLUTTER)))
        np.testing.assert_array_equal(got["wheel_index"], np.where(explained, sc.wheel_index[best], -1))
        n_explained += explained.sum()
    assert n_explained > 300  # the scored match was exercised, not only the clutter label
