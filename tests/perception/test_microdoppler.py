"""Micro-Doppler analysis: RANSAC velocity profile, wheel extraction, chassis velocity, variants."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.sparse.csgraph import connected_components
from scipy.spatial.distance import cdist

from perception.microdoppler import (
    VARIANTS,
    SparseBody,
    WheelConfig,
    WheelExtraction,
    chassis_velocity,
    extract_wheels,
    grid_components,
    line_of_sight_angle,
    make_variant,
    ransac_iterations,
    ransac_velocity_profile,
    thin_body,
)
from perception.microdoppler_report import edge_sides, interval_index, target_frame
from perception.radar import RadarSimulator, VehicleTarget
from perception.sensors import RDL, SRR
from perception.types import POINT_DTYPE, Part, PointCloud

V_BULK = np.array([-5.0, 1.0])  # m/s


def _profile(angle: np.ndarray, v: np.ndarray = V_BULK) -> np.ndarray:
    return v[0] * np.cos(angle) + v[1] * np.sin(angle)


def synthetic_car(seed: int = 0, labels: bool = True) -> tuple[PointCloud, np.ndarray, np.ndarray]:
    """A hand-made frame (no simulator): an L-shaped body moving at V_BULK, two wheels whose
    points spread uniformly over 0.05 .. 1.95 v_theta, and a tight ghost group at 2 v_theta.

    Returns (cloud, truth wheel number per point (-1 none), ghost mask)."""
    rng = np.random.default_rng(seed)
    # near side of a car whose centre is at (8, 3), seen from the origin: rear edge x = 5.75, right side y = 2.1
    n_side, n_rear = 80, 30
    side = np.column_stack([rng.uniform(5.75, 10.25, n_side), 2.1 + rng.uniform(0.0, 0.3, n_side)])
    rear = np.column_stack([5.75 + rng.uniform(0.0, 0.3, n_rear), rng.uniform(2.1, 3.9, n_rear)])
    body = np.vstack([side, rear])
    wheels, wheel_no = [], []
    for k, hub_x in enumerate((6.65, 9.35)):
        n = 120
        r = 0.3 * np.sqrt(rng.uniform(0.0, 1.0, n))
        phi = rng.uniform(-np.pi, np.pi, n)
        wheels.append(np.column_stack([hub_x + r * np.cos(phi), 2.2 + 0.15 * r * np.sin(phi)]))
        wheel_no.append(np.full(n, k))
    wheels_xy = np.vstack(wheels)
    ghost = np.column_stack([rng.uniform(7.9, 8.1, 12), rng.uniform(2.2, 2.3, 12)])
    xy = np.vstack([body, wheels_xy, ghost])
    az = np.arctan2(xy[:, 1], xy[:, 0])
    vt = _profile(az)
    n_b, n_w, n_g = len(body), len(wheels_xy), len(ghost)
    ratio = np.concatenate([np.ones(n_b), rng.uniform(0.05, 1.95, n_w), rng.uniform(1.99, 2.01, n_g)])
    doppler = ratio * vt + rng.normal(0.0, 0.02, xy.shape[0])
    truth = np.concatenate([np.full(n_b, -1), np.concatenate(wheel_no), np.full(n_g, -1)])
    ghost_mask = np.zeros(xy.shape[0], bool)
    ghost_mask[n_b + n_w:] = True
    fields = {"x": xy[:, 0], "y": xy[:, 1], "doppler": doppler, "rcs": np.zeros(len(xy)), "snr": np.full(len(xy), 20.0)}
    if labels:
        part = np.where(truth >= 0, int(Part.WHEEL), np.where(ghost_mask, int(Part.GHOST), int(Part.BODY)))
        fields.update(part=part, wheel_index=truth, object_id=np.ones(len(xy), np.int32))
    perm = rng.permutation(len(xy))  # no ordering to lean on
    fields = {k: np.asarray(v)[perm] for k, v in fields.items()}
    return PointCloud.from_fields(**fields), truth[perm], ghost_mask[perm]


# --- iteration formula and RANSAC ------------------------------------------------------------

@pytest.mark.parametrize("eps, s, rho", [(0.5, 2, 0.99), (0.75, 2, 0.999), (0.85, 2, 0.999), (0.3, 4, 0.95)])
def test_iteration_count_is_the_papers_formula(eps, s, rho):
    n = ransac_iterations(eps, s, rho)
    exact = math.log(1 - rho) / math.log(1 - (1 - eps) ** s)
    assert n == math.ceil(exact)
    # n draws reach the confidence, n - 1 do not
    p_good = (1 - eps) ** s
    assert 1 - (1 - p_good) ** n >= rho
    assert n == 1 or 1 - (1 - p_good) ** (n - 1) < rho


def test_iteration_count_known_value_and_bounds():
    assert ransac_iterations(0.5, 2, 0.99) == 17  # log(0.01) / log(0.75) = 16.01
    assert ransac_iterations(0.0, 2, 0.99) == 1
    for bad in ({"outlier_fraction": 1.0}, {"outlier_fraction": -0.1}, {"outlier_fraction": 0.5, "confidence": 1.0},
                {"outlier_fraction": 0.5, "sample_size": 0}, {"outlier_fraction": float("nan")}):
        with pytest.raises(ValueError):
            ransac_iterations(**bad)


def test_ransac_recovers_bulk_velocity_with_70_percent_wheel_outliers():
    rng = np.random.default_rng(1)
    n_in, n_out = 60, 140
    a = rng.uniform(0.1, 0.7, n_in + n_out)
    vt = _profile(a)
    v = vt.copy()
    v[:n_in] += rng.normal(0, 0.03, n_in)
    v[n_in:] *= rng.uniform(0.0, 2.0, n_out)
    v[n_in:] += np.where(np.abs(v[n_in:] - vt[n_in:]) < 0.2, 0.5, 0.0)  # keep outliers off the band
    prof = ransac_velocity_profile(a, v, np.random.default_rng(0), threshold=0.15, outlier_fraction=0.75)
    # oracle: least squares on the true inliers
    oracle, *_ = np.linalg.lstsq(np.column_stack([np.cos(a[:n_in]), np.sin(a[:n_in])]), v[:n_in], rcond=None)
    np.testing.assert_allclose(prof.velocity, oracle, atol=1e-9)
    np.testing.assert_allclose(prof.velocity, V_BULK, atol=0.15)
    assert prof.inlier_mask[:n_in].all() and not prof.inlier_mask[n_in:].any()
    np.testing.assert_allclose(prof.residuals, v - prof.model(a))
    assert prof.n_hypotheses == ransac_iterations(0.75, 2, 0.999)


def test_ransac_is_reproducible_and_takes_a_seed():
    rng = np.random.default_rng(5)
    a = rng.uniform(-0.5, 0.5, 100)
    v = _profile(a) * np.where(rng.random(100) < 0.5, 1.0, rng.uniform(0, 2, 100))
    p1 = ransac_velocity_profile(a, v, 3)
    p2 = ransac_velocity_profile(a, v, np.random.default_rng(3))
    np.testing.assert_array_equal(p1.velocity, p2.velocity)
    np.testing.assert_array_equal(p1.inlier_mask, p2.inlier_mask)


def test_ransac_bad_and_degenerate_input():
    with pytest.raises(ValueError, match="empty"):
        ransac_velocity_profile(np.zeros(0), np.zeros(0))
    with pytest.raises(ValueError, match="finite"):
        ransac_velocity_profile(np.array([0.1, 0.2]), np.array([1.0, np.nan]))
    with pytest.raises(ValueError, match="equal length"):
        ransac_velocity_profile(np.zeros(3), np.zeros(2))
    with pytest.raises(ValueError, match="threshold"):
        ransac_velocity_profile(np.zeros(3), np.zeros(3), threshold=0.0)
    with pytest.raises(TypeError, match="rng"):
        ransac_velocity_profile(np.array([0.1, 0.2]), np.array([1.0, 2.0]), rng="seed")
    one = ransac_velocity_profile(np.array([0.3]), np.array([-4.0]))
    assert one.degenerate and one.inlier_mask.tolist() == [True]
    np.testing.assert_allclose(one.model(np.array([0.3])), [-4.0])  # the radial component is what is known
    same = ransac_velocity_profile(np.full(5, 0.2), np.full(5, -3.0))
    assert same.degenerate and same.inlier_mask.all()


# --- wheel extraction ---------------------------------------------------------------------------

def _precision_recall(pred: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    tp = np.sum(pred & truth)
    return tp / max(pred.sum(), 1), tp / max(truth.sum(), 1)


def test_synthetic_car_wheels_bulk_and_ids_are_recovered():
    pc, truth, ghost = synthetic_car()
    ext = extract_wheels(pc, 0)
    p, r = _precision_recall(ext.wheel_mask, truth >= 0)
    assert p >= 0.95 and r >= 0.9, (p, r)
    assert not ext.wheel_mask[ghost].any()  # a tight group at 2 v_theta is not a wheel
    k = ext.cluster[np.flatnonzero(truth >= 0)[0]]
    np.testing.assert_allclose(ext.bulk_velocity[k], V_BULK, atol=0.1)
    assert ext.md_parameter[k] > ext.config.md_threshold
    # each true wheel maps to one extracted wheel id, the two ids differ
    ids = [np.unique(ext.wheel_ids[(truth == w) & ext.wheel_mask]) for w in (0, 1)]
    assert all(i.size == 1 for i in ids) and ids[0][0] != ids[1][0]
    assert ext.n_wheels == 2
    assert np.all((ext.wheel_ids >= 0) == ext.wheel_mask)
    assert not np.any(ext.wheel_mask & ext.inlier_mask)
    body = (truth < 0) & ~ghost
    assert ext.inlier_mask[body].mean() > 0.95


def test_extraction_never_reads_labels():
    labelled, _, _ = synthetic_car(seed=3)
    data = labelled.data.copy()
    data["part"], data["wheel_index"], data["object_id"] = int(Part.UNKNOWN), -1, -1
    a = extract_wheels(labelled, 7)
    b = extract_wheels(PointCloud(data), 7)
    for name in ("cluster", "inlier_mask", "wheel_mask", "wheel_ids"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    np.testing.assert_array_equal(a.bulk_velocity, b.bulk_velocity)


def test_simulated_rdl_passing_car_meets_the_accuracy_goal():
    car = VehicleTarget(x=8.0, y=3.0, heading=math.pi, speed=5.6)
    pc = RadarSimulator(RDL, fidelity="detection", seed=0).scan([car])
    ext = extract_wheels(pc, 0, sensor=RDL)
    p, r = _precision_recall(ext.wheel_mask, pc.part == int(Part.WHEEL))
    assert p >= 0.9 and r >= 0.9, (p, r)
    k = np.bincount(ext.cluster[pc.part == int(Part.WHEEL)]).argmax()
    # the car drives towards -x at 5.6 m/s; the radar stands still
    np.testing.assert_allclose(ext.bulk_velocity[k], [-5.6, 0.0], atol=0.25)


def test_signal_fidelity_rdl_frame():
    car = VehicleTarget(x=6.0, y=2.5, heading=math.pi, speed=5.6)
    pc = RadarSimulator(RDL, fidelity="signal", seed=0).scan([car])
    ext = extract_wheels(pc, 0, sensor=RDL)
    p, r = _precision_recall(ext.wheel_mask, pc.part == int(Part.WHEEL))
    assert p >= 0.9 and r >= 0.9, (p, r)


def test_srr_profile_uses_each_sensors_mount_yaw():
    car = VehicleTarget(x=4.0, y=3.5, heading=math.pi, speed=5.6)
    pc = RadarSimulator(SRR, fidelity="detection", seed=1).scan([car])
    assert len(np.unique(pc.sensor)) > 1
    with pytest.raises(ValueError, match="several sensors"):
        extract_wheels(pc, 0)
    yaw = np.array([m.yaw for m in SRR.mounts])
    np.testing.assert_allclose(line_of_sight_angle(pc, SRR), pc.azimuth + yaw[pc.sensor])
    body = pc.part == int(Part.BODY)
    ext = extract_wheels(pc, 0, sensor=SRR)
    k = np.bincount(ext.cluster[body & (ext.cluster >= 0)]).argmax()
    np.testing.assert_allclose(ext.bulk_velocity[k], [-5.6, 0.0], atol=0.3)


def test_bad_input_gives_clear_results_or_errors():
    empty = extract_wheels(PointCloud.empty(), 0)
    assert empty.wheel_mask.shape == (0,) and empty.bulk_velocity.shape == (0, 2) and empty.n_wheels == 0
    one = PointCloud.from_fields(x=[5.0], y=[1.0], doppler=[-3.0])
    e1 = extract_wheels(one, 0)
    assert e1.wheel_mask.tolist() == [False] and e1.wheel_ids.tolist() == [-1]
    few = PointCloud.from_fields(x=[5.0, 5.1, 5.2], y=[1.0, 1.0, 1.1], doppler=[-3.0, -3.0, -1.0])
    assert not extract_wheels(few, 0).wheel_mask.any()
    bad = PointCloud.from_fields(x=[5.0, 5.1], y=[1.0, 1.0], doppler=[-3.0, np.nan])
    with pytest.raises(ValueError, match="doppler"):
        extract_wheels(bad, 0)
    with pytest.raises(TypeError, match="PointCloud"):
        extract_wheels(np.zeros(3, POINT_DTYPE), 0)
    pc, _, _ = synthetic_car()
    with pytest.raises(ValueError, match="clusters"):
        extract_wheels(pc, 0, clusters=np.zeros(3, int))
    with pytest.raises(ValueError, match="inlier_threshold"):
        WheelConfig(inlier_threshold=-1.0)
    with pytest.raises(ValueError, match="mounts"):
        extract_wheels(PointCloud.from_fields(x=[1.0], y=[0.0], sensor=[7]), 0, sensor=SRR)


def test_caller_given_clusters_are_used():
    pc, truth, _ = synthetic_car()
    own = extract_wheels(pc, 0, clusters=np.zeros(len(pc), np.int64))
    assert (own.cluster == 0).all()
    p, r = _precision_recall(own.wheel_mask, truth >= 0)
    assert p >= 0.9 and r >= 0.9
    none = extract_wheels(pc, 0, clusters=np.full(len(pc), -1))
    assert not none.wheel_mask.any() and not none.inlier_mask.any()


def test_grid_components_bracket_the_exact_neighbourhood_graphs():
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 10, (300, 2))
    eps = np.array([0.4, 0.6])
    labels = grid_components(pts, eps)
    d = cdist(pts / eps, pts / eps, metric="chebyshev")
    _, exact = connected_components(d <= 1.0, directed=False)  # every pair within eps per axis linked
    _, loose = connected_components(d < 1.5, directed=False)  # links never longer than 1.5 eps per axis
    for c in np.unique(exact):
        assert np.unique(labels[exact == c]).size == 1
    for c in np.unique(labels):
        assert np.unique(loose[labels == c]).size == 1
    small = grid_components(pts, eps, min_size=5)
    sizes = np.bincount(labels)
    assert np.array_equal(small >= 0, sizes[labels] >= 5)
    assert grid_components(np.zeros((0, 2)), eps).shape == (0,)
    with pytest.raises(ValueError):
        grid_components(pts, (0.0, 1.0))


# --- chassis velocity and variants -----------------------------------------------------------

def _oracle_chassis(pc: PointCloud, ext: WheelExtraction, width: float) -> np.ndarray:
    """Brute force, one wheel point at a time: the mean inlier Doppler of its cluster's bin."""
    out = np.array(pc.doppler, dtype=float)
    for i in np.flatnonzero(ext.wheel_mask):
        k = ext.cluster[i]
        lo = ext.angle[ext.cluster == k].min()
        b = math.floor((ext.angle[i] - lo) / width)
        same = (ext.cluster == k) & ext.inlier_mask & (np.floor((ext.angle - lo) / width) == b)
        out[i] = pc.doppler[same].mean() if same.any() else ext.model_velocity[i]
    return out


@pytest.mark.parametrize("width_deg", [0.5, 1.0, 3.0])
def test_chassis_velocity_keeps_other_points_and_sets_wheels_to_bin_means(width_deg):
    pc, _, _ = synthetic_car(seed=2)
    ext = extract_wheels(pc, 0)
    width = math.radians(width_deg)
    new = chassis_velocity(pc, ext, width)
    np.testing.assert_array_equal(new[~ext.wheel_mask], pc.doppler[~ext.wheel_mask])
    np.testing.assert_allclose(new, _oracle_chassis(pc, ext, width), rtol=0, atol=1e-12)
    # the chassis values lie on the bulk profile, the raw wheel velocities did not
    w = ext.wheel_mask
    assert np.abs(new[w] - ext.model_velocity[w]).max() < 0.2
    assert np.abs(pc.doppler[w] - ext.model_velocity[w]).mean() > 1.0


def test_variants_partition_native_and_chassis_changes_only_wheel_doppler():
    pc, _, _ = synthetic_car(seed=4)
    ext = extract_wheels(pc, 0)
    assert VARIANTS == ("native", "wheel", "wheelext", "chassis")
    native = make_variant(pc, "native", ext)
    np.testing.assert_array_equal(native.data, pc.data)
    wheel, rest = make_variant(pc, "wheel", ext), make_variant(pc, "wheelext", ext)
    assert len(wheel) + len(rest) == len(pc) and len(wheel) == ext.wheel_mask.sum() > 0
    both = np.sort(np.concatenate([wheel.data, rest.data]), order=["x", "y", "doppler"])
    np.testing.assert_array_equal(both, np.sort(pc.data, order=["x", "y", "doppler"]))
    chassis = make_variant(pc, "chassis", ext)
    for name in POINT_DTYPE.names:
        if name != "doppler":
            np.testing.assert_array_equal(chassis.data[name], pc.data[name])
    changed = chassis.doppler != pc.doppler
    assert changed.any() and not changed[~ext.wheel_mask].any()
    # computing the extraction inside gives the same variant
    np.testing.assert_array_equal(make_variant(pc, "wheel", rng=0).data, wheel.data)
    with pytest.raises(ValueError, match="variant"):
        make_variant(pc, "wheels", ext)
    with pytest.raises(ValueError, match="points"):
        make_variant(pc[:5], "wheel", ext)


def test_variants_of_an_empty_frame():
    e = PointCloud.empty(t=1.5)
    for v in VARIANTS:
        out = make_variant(e, v)
        assert len(out) == 0 and out.t == 1.5


def test_sparse_body_keeps_the_given_share_of_body_points_only():
    frames = [synthetic_car(seed=s)[0] for s in range(20)]
    parts = np.concatenate([f.part for f in frames])
    for f in frames:  # full body: the native frame; no body: every other point stays
        np.testing.assert_array_equal(SparseBody(1.0)(f).data, f.data)
        none = SparseBody(0.0)(f)
        assert not np.any(none.part == Part.BODY)
        np.testing.assert_array_equal(none.data, f.data[f.part != Part.BODY])
    kept = np.concatenate([SparseBody(0.3, seed=1)(f).part for f in frames])
    n_body = int(np.sum(parts == Part.BODY))
    share = np.sum(kept == Part.BODY) / n_body  # binomial: sd sqrt(0.3 * 0.7 / 2200) ~ 0.01
    assert n_body == 2200 and 0.26 < share < 0.34
    assert np.sum(kept != Part.BODY) == np.sum(parts != Part.BODY)


def test_sparse_body_is_reproducible_and_thins_before_the_variant():
    pc = synthetic_car(seed=3)[0]
    a, b = SparseBody(0.5, seed=2)(pc), SparseBody(0.5, seed=2)(pc)
    np.testing.assert_array_equal(a.data, b.data)
    assert not np.array_equal(SparseBody(0.5, seed=3)(pc).data, a.data)
    later = PointCloud(pc.data, pc.t + 0.05)  # another frame draws again
    assert not np.array_equal(SparseBody(0.5, seed=2)(later).x, a.x)
    # the same points thinned, then the database made of them
    chassis = SparseBody(0.5, "chassis", seed=2)(pc)
    np.testing.assert_array_equal(chassis.x, a.x)
    assert np.any(chassis.doppler != a.doppler)
    assert len(SparseBody(0.5, "wheelext", seed=2)(pc)) < len(a)
    assert SparseBody(0.2, "chassis").__name__ == "chassis-body0.2"


def test_sparse_body_bad_input():
    for kw, name in (({"keep": 1.5}, "keep"), ({"keep": True}, "keep"), ({"keep": 0.5, "variant": "wheels"},
                      "variant"), ({"keep": 0.5, "seed": -1}, "seed")):
        with pytest.raises(ValueError, match=name):
            SparseBody(**kw)
    with pytest.raises(ValueError, match="labels"):
        SparseBody(0.5)(synthetic_car(seed=0, labels=False)[0])
    assert len(SparseBody(0.5)(PointCloud.empty(t=2.0))) == 0
    with pytest.raises(TypeError, match="sensor"):
        SparseBody(0.5, sensor="srr")
    with pytest.raises(ValueError, match="keep"):
        thin_body(synthetic_car(seed=0)[0], -0.1, np.random.default_rng(0))


# --- report geometry -----------------------------------------------------------------------

def test_edge_sides_and_target_frame():
    length, width = 4.0, 2.0
    u = np.array([1.9, -1.9, 0.0, 0.0, 0.0, 2.1, 2.3, 1.5])
    w = np.array([0.0, 0.0, 0.9, -0.95, 0.0, 0.0, 0.0, 0.0])
    # front, back, left, right, centre (no edge), 0.1 m outside the front, 0.3 m outside, 0.5 m inside
    np.testing.assert_array_equal(edge_sides(u, w, length, width), [0, 1, 2, 3, -1, 0, -1, -1])
    truth = {"x": 10.0, "y": 2.0, "heading": math.pi / 2}
    pc = PointCloud.from_fields(x=[10.0, 9.0], y=[4.0, 2.0])
    fu, fw = target_frame(pc, truth)
    np.testing.assert_allclose(fu, [2.0, 0.0], atol=1e-12)  # ahead of a target heading +y
    np.testing.assert_allclose(fw, [0.0, 1.0], atol=1e-12)  # x = 9 is on its left
    np.testing.assert_array_equal(interval_index(np.array([20.0, 12.0, 11.9, 5.0, 4.9, np.nan])), [0, 0, 1, 1, 2, -1])


@pytest.mark.parametrize("n", [1, 7, 300, 2500])
def test_wheel_bands_in_blocks_equal_the_whole_matrix(n, monkeypatch):
    import perception.microdoppler as md

    rng = np.random.default_rng(n)
    cross = np.concatenate([rng.normal(c, 0.15, n // 3 + 1) for c in (-0.8, 0.0, 0.9)])[:n]
    monkeypatch.setattr(md, "_BAND_BLOCK_ELEMENTS", 10**12)  # one block: the whole (hypotheses, points) matrix
    whole = md._wheel_bands(cross, 0.25, 3, 4)
    monkeypatch.setattr(md, "_BAND_BLOCK_ELEMENTS", 5000)  # many blocks
    assert np.array_equal(md._wheel_bands(cross, 0.25, 3, 4), whole)
    assert (whole >= 0).any() or n < 3  # bands were found: the comparison is not of two empty results


def test_extraction_memory_grows_linearly_not_quadratically():
    import tracemalloc

    rng = np.random.default_rng(0)
    peaks = []
    for n in (3000, 12000):  # one dense object of wheel-like scatter; the whole matrix would take 2.3 GB at 12k
        pc = PointCloud.from_fields(x=10 + rng.normal(0, 1.0, n), y=rng.normal(0, 1.0, n),
                                    doppler=-10 + rng.normal(0, 5, n), rcs=np.zeros(n), snr=np.full(n, 20.0))
        tracemalloc.start()
        extract_wheels(pc)
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
    assert peaks[1] < 250e6 and peaks[1] < 8 * peaks[0]  # 4x the points: well under 16x the memory
