"""Micro-Doppler analysis (paper, section II-C/D): velocity-profile RANSAC, wheel extraction,
the chassis velocity algorithm and the database variants Native / Wheel / WheelExt / Chassis
(and `SparseBody`: any of them on a car body that returns fewer points).

Model. Every point of a rigid body moving at (vx, vy) relative to a radar is seen at the
radial velocity (positive receding, ISO 8855, azimuth positive left)

    v_theta(phi) = vx cos(phi) + vy sin(phi),

phi being the direction of the line of sight in a common frame: the detection's azimuth
plus the yaw of the sensor that measured it (`PointCloud.sensor` indexes
`RadarSensor.mounts`), so the four fused corner radars of SRR share one profile. A
rolling wheel adds its rotation: its top moves at twice the body velocity, its contact
point stands still, so every wheel detection lies between 0 and 2 v_theta.

Pipeline of `extract_wheels` (it never reads the label fields, so it runs on real data):

1. object clusters: grid single-linkage components in the x-y plane (or caller-given cluster
   labels, e.g. `perception.clustering.cluster_two_planes`);
2. per cluster, RANSAC on (phi, Doppler) with `ransac_iterations` hypotheses evaluated as
   one matrix operation; the model of lowest cumulative (truncated squared) error wins and
   is refitted by least squares on its inliers: the bulk velocity and the chassis points;
3. wheel candidates: outliers whose velocity ratio v / v_theta lies in [0, 2] (plus a
   margin for RDL, minus one for the sparse SRR peaks) and whose normalised deviation
   |v - v_theta| / |v_theta| is significant;
4. md parameter of the cluster, sqrt(mean_i ((v_i - v_theta,i) / v_theta,i)^2) over the
   candidates: a cluster below `md_threshold` shows no micro-Doppler and keeps no wheels;
5. two-stage clustering of the candidates: components in the angle-range plane (cross-range
   in metres), dropping points isolated in the velocity-range plane; then a sequential RANSAC
   in the angle-velocity plane (a wheel is a vertical band: one azimuth, velocities
   spread over 0 .. 2 v_theta) assigns each point to one wheel or rejects it.

The paper's md equation is written sqrt(sum), its text says the squared deviations are
averaged; we use the mean so that the threshold does not depend on the point count.
The paper's iteration formula names s "the number of detections"; s is the minimal
sample of the model (2 for (vx, vy)), the usual RANSAC reading.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from perception.sensors import RadarSensor
from perception.types import Part, PointCloud

__all__ = [
    "SparseBody",
    "VARIANTS",
    "VelocityProfile",
    "WheelConfig",
    "WheelExtraction",
    "chassis_velocity",
    "default_config",
    "extract_wheels",
    "grid_components",
    "line_of_sight_angle",
    "make_variant",
    "ransac_iterations",
    "ransac_velocity_profile",
    "thin_body",
]

VARIANTS = ("native", "wheel", "wheelext", "chassis")
_FIELDS_CHECKED = ("x", "y", "range", "azimuth", "doppler")


# --- 1. velocity-profile RANSAC ------------------------------------------------------------

def ransac_iterations(outlier_fraction: float, sample_size: int = 2, confidence: float = 0.99) -> int:
    """Paper eq. (1): n = log(1 - rho) / log(1 - (1 - eps)^s), rounded up, at least 1.

    Args:
        outlier_fraction: eps in [0, 1), expected share of points off the model.
        sample_size: s >= 1, points per hypothesis (2 for the velocity profile).
        confidence: rho in (0, 1), wanted probability that one hypothesis is outlier-free.
    """
    if isinstance(outlier_fraction, bool) or not isinstance(outlier_fraction, numbers.Real) or not (
            0.0 <= float(outlier_fraction) < 1.0):
        raise ValueError(f"outlier_fraction must be in [0, 1), got {outlier_fraction!r}")
    if isinstance(sample_size, bool) or not isinstance(sample_size, numbers.Integral) or sample_size < 1:
        raise ValueError(f"sample_size must be an integer >= 1, got {sample_size!r}")
    if isinstance(confidence, bool) or not isinstance(confidence, numbers.Real) or not 0.0 < float(confidence) < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    p_good = (1.0 - float(outlier_fraction)) ** int(sample_size)
    if p_good >= 1.0:
        return 1
    return max(1, math.ceil(math.log(1.0 - float(confidence)) / math.log(1.0 - p_good)))


@dataclass(frozen=True)
class VelocityProfile:
    """Result of `ransac_velocity_profile` for N points.

    velocity: (vx, vy) in m/s, shape (2,), in the frame of the angles given;
    inlier_mask: bool (N,); residuals: measured minus model radial velocity, m/s, (N,);
    cost: cumulative truncated squared error of the chosen model (m^2/s^2);
    n_hypotheses: hypotheses evaluated (drawn pairs, or all pairs of a small set);
    degenerate: True when the angles span too little
    to fix both components (velocity is then the minimum-norm solution along the mean
    line of sight).
    """

    velocity: np.ndarray
    inlier_mask: np.ndarray
    residuals: np.ndarray
    cost: float
    n_hypotheses: int
    degenerate: bool = False

    def model(self, angle: np.ndarray) -> np.ndarray:
        """Bulk radial velocity v_theta (m/s) at line-of-sight angles `angle` (rad)."""
        a = np.asarray(angle, dtype=np.float64)
        return self.velocity[0] * np.cos(a) + self.velocity[1] * np.sin(a)


def _as_rng(rng: np.random.Generator | int) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    if isinstance(rng, numbers.Integral) and not isinstance(rng, bool):
        return np.random.default_rng(int(rng))
    raise TypeError(f"rng must be a numpy.random.Generator or an integer seed, got {type(rng).__name__}")


def _check_positive(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)


def ransac_velocity_profile(
    angle: np.ndarray,
    doppler: np.ndarray,
    rng: np.random.Generator | int = 0,
    *,
    threshold: float = 0.15,
    outlier_fraction: float = 0.75,
    confidence: float = 0.999,
    min_angle_span: float = 1e-3,
    max_speed: float = 60.0,
    band_penalty: float = 1.0,
    band_margin: float = 0.1,
    refine: bool = True,
) -> VelocityProfile:
    """Fit the bulk velocity profile v = vx cos(angle) + vy sin(angle) by RANSAC.

    All `ransac_iterations(outlier_fraction, 2, confidence)` two-point hypotheses (every
    pair when there are no more pairs than that) are solved in closed form and scored at
    once as a (hypotheses x points) matrix; the cost of a hypothesis is the cumulative
    truncated squared error sum_i min(r_i^2, threshold^2) (inliers count their error,
    each outlier the threshold), and the lowest cost wins (the paper's "lowest cumulative
    error"). An outlier that is not even a possible wheel
    point (v / v_theta outside [-band_margin, 2 + band_margin]) costs `band_penalty`
    threshold^2 more: head-on, the body is < 10 % of a car's detections and a steep line
    through the wheels' Doppler spread would otherwise gather as many inliers as the body,
    while it leaves many wheel points physically impossible. `band_penalty=0` is plain
    MSAC. With `refine`, the winner is refitted by least squares on its inliers and kept
    when its cost is not higher.

    Args:
        angle: line-of-sight angles (rad), shape (N,), finite.
        doppler: radial velocities (m/s, positive receding), shape (N,), finite.
        rng: generator (or seed) drawing the hypotheses.
        threshold: inlier band |residual| <= threshold, m/s.
        outlier_fraction: eps of the iteration formula (expected share of outliers).
        confidence: rho of the iteration formula (probability that at least one sample is all inliers).
        min_angle_span: pairs closer than this (rad) are degenerate and not used.
        max_speed: hypotheses faster than this (m/s) are physically implausible and not used
            (two close angles turn Doppler noise into huge cross-range velocities).
        band_penalty: extra cost (units of threshold^2) of a point outside the wheel band, >= 0.
        band_margin: tolerance of the wheel band on v / v_theta, >= 0.
        refine: least-squares refit on the inliers.

    Raises:
        ValueError: shapes differ, not 1-D, non-finite values, bad parameters, N == 0.
    """
    a = np.asarray(angle, dtype=np.float64)
    v = np.asarray(doppler, dtype=np.float64)
    if a.ndim != 1 or v.shape != a.shape:
        raise ValueError(f"angle and doppler must be 1-D of equal length, got shapes {a.shape} and {v.shape}")
    if a.size == 0:
        raise ValueError("angle/doppler are empty: a velocity profile needs at least one point")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(v))):
        raise ValueError("angle and doppler must be finite (no NaN or inf)")
    threshold = _check_positive("threshold", threshold)
    min_angle_span = _check_positive("min_angle_span", min_angle_span)
    max_speed = _check_positive("max_speed", max_speed)
    for name, value in (("band_penalty", band_penalty), ("band_margin", band_margin)):
        if isinstance(value, bool) or not isinstance(value, numbers.Real) or not value >= 0:
            raise ValueError(f"{name} must be a number >= 0, got {value!r}")
    gen = _as_rng(rng)
    n_hyp = ransac_iterations(outlier_fraction, 2, confidence)
    c, s = np.cos(a), np.sin(a)
    def costs(mod: np.ndarray) -> np.ndarray:
        # v / mod outside [-m, 2 + m]  <=>  |v - mod| > (1 + m) |mod|: no division needed
        r = np.abs(v - mod)
        base = np.minimum(r, threshold) ** 2
        if band_penalty > 0:
            base += (band_penalty * threshold * threshold) * (r > (1.0 + band_margin) * np.abs(mod))
        return base.sum(axis=-1)

    n = a.size
    span = float(np.ptp(np.unwrap(np.sort(a)))) if n > 1 else 0.0
    if n < 2 or span < min_angle_span:
        # one line of sight: only the radial component is observable
        u = np.array([np.cos(a.mean()), np.sin(a.mean())])
        vr = float(np.median(v))
        vel = vr * u
        res = v - (vel[0] * c + vel[1] * s)
        inl = np.abs(res) <= threshold
        return VelocityProfile(vel, inl, res, float(costs(vel[0] * c + vel[1] * s)), 0, True)
    if n * (n - 1) // 2 <= n_hyp:
        i, j = np.triu_indices(n, 1)  # few points: every pair, no need to draw
    else:
        i = gen.integers(0, n, n_hyp)
        j = (i + gen.integers(1, n, n_hyp)) % n  # j != i
    det = c[i] * s[j] - s[i] * c[j]  # sin(a_j - a_i)
    ok = np.abs(det) >= math.sin(min_angle_span)
    safe = np.where(ok, det, 1.0)
    vx = (v[i] * s[j] - v[j] * s[i]) / safe
    vy = (c[i] * v[j] - c[j] * v[i]) / safe
    ok &= vx * vx + vy * vy <= max_speed * max_speed
    # all hypotheses at once: (hypotheses x 2) @ (2 x points), single precision is plenty
    # for a choice among hypotheses (the winner is re-scored in double precision)
    hyp = np.column_stack([vx, vy]).astype(np.float32)
    mod = hyp @ np.vstack([c, s]).astype(np.float32)
    r = np.abs(v.astype(np.float32)[None, :] - mod)
    cost = np.minimum(r, np.float32(threshold)) ** 2
    if band_penalty > 0:
        cost += np.float32(band_penalty * threshold * threshold) * (r > np.float32(1.0 + band_margin) * np.abs(mod))
    cost = np.where(ok, cost.sum(axis=1, dtype=np.float64), np.inf)
    if not np.isfinite(cost).any():
        # every drawn pair degenerate: fall back on all points at once
        sol, *_ = np.linalg.lstsq(np.column_stack([c, s]), v, rcond=None)
        vel = sol
    else:
        best = int(np.argmin(cost))
        vel = np.array([vx[best], vy[best]])
    res = v - (vel[0] * c + vel[1] * s)
    inl = np.abs(res) <= threshold
    if refine and inl.sum() >= 2:
        design = np.column_stack([c[inl], s[inl]])
        if np.linalg.matrix_rank(design) == 2:
            sol, *_ = np.linalg.lstsq(design, v[inl], rcond=None)
            res2 = v - (sol[0] * c + sol[1] * s)
            if costs(sol[0] * c + sol[1] * s) <= costs(vel[0] * c + vel[1] * s):
                vel, res, inl = sol, res2, np.abs(res2) <= threshold
    total = float(costs(vel[0] * c + vel[1] * s))
    return VelocityProfile(np.asarray(vel, dtype=np.float64), inl, res, total, int(i.size), False)


def grid_components(points: np.ndarray, eps: Sequence[float], min_size: int = 1) -> np.ndarray:
    """Single-linkage clusters on a grid: every pair of points within `eps` is linked.

    Points are binned in cells of eps / 2 per dimension; occupied cells whose indices
    differ by at most 2 in every dimension are linked, and the connected components of
    the cell graph are the clusters. So two points closer than eps_d in every dimension d
    always share a cluster, and linked neighbours are never more than 1.5 eps_d apart in
    any dimension. Components of fewer than `min_size` points are noise (-1); clusters are
    numbered 0, 1, ... in the order of their first point. The cost grows with the occupied
    cells, not with the point pairs: a dense car of 700 detections costs well under a
    millisecond, where an exact radius graph (or a DBSCAN) lists ~10^5 pairs.

    Args:
        points: (N, D) finite coordinates; eps: D positive values (same units); min_size >= 1.
    """
    pts = np.asarray(points, dtype=np.float64)
    e = np.asarray(eps, dtype=np.float64)
    if pts.ndim != 2 or e.shape != (pts.shape[1],) or not np.all(e > 0):
        raise ValueError(f"points must be (N, D) and eps D values > 0, got shapes {pts.shape} and {e.shape}")
    if isinstance(min_size, bool) or not isinstance(min_size, numbers.Integral) or min_size < 1:
        raise ValueError(f"min_size must be an integer >= 1, got {min_size!r}")
    n, dim = pts.shape
    if n == 0:
        return np.zeros(0, np.int64)
    cell = np.floor(pts / (0.5 * e)).astype(np.int64)
    cell -= cell.min(axis=0)
    span = cell.max(axis=0) + 5  # room for offsets of +-2 without collisions
    strides = np.cumprod(np.concatenate([[1], span[:-1]]))
    key = (cell + 2) @ strides
    cells, point_cell = np.unique(key, return_inverse=True)
    point_cell = point_cell.ravel()
    grids = np.meshgrid(*[np.arange(-2, 3)] * dim, indexing="ij")
    offsets = np.stack([g.ravel() for g in grids], axis=1) @ strides  # (5^D,)
    probe = cells[:, None] + offsets[None, :]
    pos = np.minimum(np.searchsorted(cells, probe), cells.size - 1)
    hit = cells[pos] == probe
    rows = np.broadcast_to(np.arange(cells.size)[:, None], probe.shape)[hit]
    cols = pos[hit]
    # components of the cell graph: every cell takes the smallest label among its
    # neighbours, with pointer jumping, until nothing changes (a few sweeps: cells are few)
    comp_of_cell = np.arange(cells.size)
    while True:
        nxt = comp_of_cell.copy()
        np.minimum.at(nxt, rows, comp_of_cell[cols])
        nxt = nxt[nxt]
        if np.array_equal(nxt, comp_of_cell):
            break
        comp_of_cell = nxt
    comp = comp_of_cell[point_cell]
    # renumber by first appearance, drop small components
    _, first, inverse, counts = np.unique(comp, return_index=True, return_inverse=True, return_counts=True)
    rank = np.empty(first.size, np.int64)
    rank[np.argsort(first, kind="stable")] = np.arange(first.size)
    big = counts >= min_size
    new_id = np.full(first.size, -1, np.int64)
    new_id[big] = np.searchsorted(np.sort(rank[big]), rank[big])
    return new_id[inverse.ravel()]

# --- 2. wheel extraction -------------------------------------------------------------------

@dataclass(frozen=True)
class WheelConfig:
    """Parameters of `extract_wheels` (defaults for RDL; `default_config(SRR)` for series radar).

    Velocities in m/s, lengths in m, angles in rad.
    """

    # object clustering in x-y (`grid_components`): wide enough to join wheels seen end-on
    # through the gap under the bumper to the visible front edge (~2.4 m apart, nothing between)
    cluster_eps_xy: tuple[float, float] = (2.0, 2.0)
    cluster_min_samples: int = 3  # smallest object component
    min_cluster_points: int = 4  # smaller clusters get no profile (their points stay unassigned)
    inlier_threshold: float = 0.15  # RANSAC band around the profile (RDL: ~2.5 Doppler cells)
    outlier_fraction: float = 0.85  # eps of the iteration formula (wheels are ~70 % of RDL detections, more head-on)
    confidence: float = 0.999  # rho
    max_speed: float = 60.0  # m/s, fastest plausible bulk velocity of a RANSAC hypothesis
    min_bulk_speed: float = 0.5  # a cluster slower than this is static: no micro-Doppler
    min_model_velocity: float = 0.2  # |v_theta| below this: wheel and body indistinguishable
    # wheel band of v / v_theta: [0, 2] plus a margin (RDL: the Doppler sweep of a rotating
    # point within one CPI blurs the band edges)
    ratio_min: float = -0.1
    ratio_max: float = 2.1
    min_normalised_deviation: float = 0.03  # |v - v_theta| / |v_theta| a wheel point must exceed
    md_threshold: float = 0.1  # cluster md parameter below this: no micro-Doppler
    wheel_eps_angle_range: tuple[float, float] = (0.3, 0.3)  # (range, cross-range) clustering of candidates
    wheel_eps_velocity_range: tuple[float, float] = (0.5, 0.8)  # (range m, normalised velocity v / v_theta)
    wheel_min_samples: int = 2  # smallest angle-range / velocity-range group
    wheel_half_width: float = 0.6  # half-width (m, cross-range) of one wheel's band in the angle-velocity RANSAC
    min_wheel_points: int = 2  # a wheel needs at least this many points
    # a wheel's points spread over 0 .. 2 v_theta; a tight group at one velocity ratio is a
    # ghost (double bounce: ratio ~2) or clutter (ratio ~0). Checked for wheels of at
    # least `spread_min_points` points on their 10-90 % ratio spread.
    min_ratio_spread: float = 0.25
    spread_min_points: int = 6
    max_wheels: int = 4  # per object

    def __post_init__(self) -> None:
        for name in ("inlier_threshold", "wheel_half_width", "max_speed"):
            _check_positive(name, getattr(self, name))
        if not self.ratio_min < 1.0 < self.ratio_max:
            raise ValueError(f"WheelConfig needs ratio_min < 1 < ratio_max, got {self.ratio_min!r}, {self.ratio_max!r}")
        for name in ("min_bulk_speed", "min_model_velocity", "min_normalised_deviation",
                     "md_threshold", "min_ratio_spread"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Real) or not value >= 0:
                raise ValueError(f"WheelConfig.{name} must be a number >= 0, got {value!r}")
        for name in ("cluster_min_samples", "min_cluster_points", "wheel_min_samples", "min_wheel_points",
                     "max_wheels", "spread_min_points"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
                raise ValueError(f"WheelConfig.{name} must be an integer >= 1, got {value!r}")
        for name in ("cluster_eps_xy", "wheel_eps_angle_range", "wheel_eps_velocity_range"):
            value = getattr(self, name)
            if len(value) != 2 or not all(isinstance(e, numbers.Real) and e > 0 for e in value):
                raise ValueError(f"WheelConfig.{name} must be two numbers > 0, got {value!r}")
        if not 0.0 <= self.outlier_fraction < 1.0:
            raise ValueError(f"WheelConfig.outlier_fraction must be in [0, 1), got {self.outlier_fraction!r}")
        if not 0.0 < self.confidence < 1.0:
            raise ValueError(f"WheelConfig.confidence must be in (0, 1), got {self.confidence!r}")


def default_config(sensor: RadarSensor | None = None) -> WheelConfig:
    """Defaults per set-up: RDL (dense, fine Doppler) or SRR (sparse: single points count).

    The inlier band scales with the Doppler resolution and the azimuth accuracy.
    """
    if sensor is None or sensor.name == "rdl":
        return WheelConfig()
    band = max(2.5 * sensor.doppler_resolution_mps, 0.15)
    # sparse peaks: a lone detection at v_theta * 2 is a double-bounce ghost far more often
    # than a wheel top, one at 0 static clutter rather than a contact point (SRR data)
    return WheelConfig(cluster_eps_xy=(1.5, 1.5), cluster_min_samples=1, min_cluster_points=3,
                       inlier_threshold=band, outlier_fraction=0.5, min_normalised_deviation=0.05,
                       ratio_min=0.05, ratio_max=1.95,
                       wheel_eps_angle_range=(0.7, 0.7), wheel_min_samples=1, min_wheel_points=1)


@dataclass(frozen=True)
class WheelExtraction:
    """Result of `extract_wheels` on a frame of N points with K object clusters.

    Per point (shape (N,)): `cluster` (object cluster, -1 noise / unprocessed),
    `inlier_mask` (chassis points: on their cluster's velocity profile), `wheel_mask`,
    `wheel_ids` (wheel number unique in the frame, -1 for non-wheel points),
    `model_velocity` (v_theta of the point's cluster at its line of sight, m/s, NaN where
    the cluster has no profile), `angle` (line-of-sight angle in the common frame, rad).
    Per cluster (shape (K,) / (K, 2)): `bulk_velocity` (vx, vy in m/s, fusion frame, NaN
    where the cluster was too small), `md_parameter` (NaN where undefined: no candidates).
    """

    cluster: np.ndarray
    inlier_mask: np.ndarray
    wheel_mask: np.ndarray
    wheel_ids: np.ndarray
    model_velocity: np.ndarray
    angle: np.ndarray
    bulk_velocity: np.ndarray
    md_parameter: np.ndarray
    config: WheelConfig = field(default_factory=WheelConfig)

    @property
    def n_wheels(self) -> int:
        return int(self.wheel_ids.max()) + 1 if self.wheel_ids.size and self.wheel_ids.max() >= 0 else 0


def line_of_sight_angle(pc: PointCloud, sensor: RadarSensor | None = None) -> np.ndarray:
    """Line-of-sight angle (rad) of each detection in the fusion frame: azimuth + mount yaw.

    `sensor` None means every azimuth is already in one frame (a single radar); then the
    `sensor` field must be one value throughout.
    """
    az = np.asarray(pc.azimuth, dtype=np.float64)
    idx = np.asarray(pc.sensor)
    if sensor is None:
        if idx.size and np.any(idx != idx[0]):
            raise ValueError("pc holds detections of several sensors (pc.sensor differs): pass sensor= "
                             "(a RadarSensor whose mounts give each sensor's yaw)")
        return az.copy()
    if not isinstance(sensor, RadarSensor):
        raise TypeError(f"sensor must be a perception.sensors.RadarSensor or None, got {type(sensor).__name__}")
    if idx.size and (idx.min() < 0 or idx.max() >= len(sensor.mounts)):
        raise ValueError(f"pc.sensor indexes {idx.min()}..{idx.max()}, but {sensor.name} has "
                         f"{len(sensor.mounts)} mounts")
    yaw = np.array([m.yaw for m in sensor.mounts], dtype=np.float64)
    return az + yaw[idx]


def _check_pc(pc: PointCloud) -> None:
    if not isinstance(pc, PointCloud):
        raise TypeError(f"pc must be a perception.types.PointCloud, got {type(pc).__name__}")
    bad = [f for f in _FIELDS_CHECKED if not np.all(np.isfinite(pc.data[f]))]
    if bad:
        raise ValueError(f"pc: fields {bad} contain NaN or infinite values; drop those detections first")


def _empty_extraction(n: int, angle: np.ndarray, cluster: np.ndarray, config: WheelConfig, k: int = 0
                      ) -> WheelExtraction:
    return WheelExtraction(cluster=cluster, inlier_mask=np.zeros(n, bool), wheel_mask=np.zeros(n, bool),
                           wheel_ids=np.full(n, -1, np.int64), model_velocity=np.full(n, np.nan),
                           angle=angle, bulk_velocity=np.full((k, 2), np.nan), md_parameter=np.full(k, np.nan),
                           config=config)


def _wheel_bands(cross: np.ndarray, half_width: float, min_points: int, max_wheels: int) -> np.ndarray:
    """Sequential RANSAC in the angle-velocity plane: each wheel a band |cross - c| <= half_width.

    `cross` is the cross-range coordinate (m) of the candidates of one stage-1 cluster.
    Every point is a hypothesis centre; the band of lowest cumulative error (most points,
    then smallest summed offset) wins, its points form a wheel, repeat. Returns the wheel
    number per point (0, 1, ...), -1 for points on no band of >= min_points.
    """
    n = cross.size
    out = np.full(n, -1, np.int64)
    free = np.ones(n, bool)
    for w in range(max_wheels):
        score = _band_scores(cross, free, half_width)
        best = int(np.argmax(score))
        members = (np.abs(cross - cross[best]) <= half_width) & free
        if members.sum() < min_points:
            break
        out[members] = w
        free &= ~members
        if not free.any():
            break
    return out


_BAND_BLOCK_ELEMENTS = 1 << 21  # hypotheses x points per block: memory stays ~50 MB for any n


def _band_scores(cross: np.ndarray, free: np.ndarray, half_width: float) -> np.ndarray:
    """Score of each hypothesis band (free points in it, less their summed offset / (half_width (n + 1))),
    -1 for taken centres; computed in blocks of hypotheses, so memory is O(n) and each row's sums are
    the same numbers as over the whole (hypotheses, points) matrix at once."""
    n = cross.size
    score = np.full(n, -1.0)
    step = max(1, _BAND_BLOCK_ELEMENTS // max(n, 1))
    for lo in range(0, n, step):
        d = np.abs(cross[lo:lo + step, None] - cross[None, :])
        within = d <= half_width
        block = (within & free[None, :]).sum(axis=1) - (np.where(within, d, 0.0) * free[None, :]).sum(axis=1) / (
            half_width * (n + 1))
        score[lo:lo + step] = np.where(free[lo:lo + step], block, -1.0)
    return score


def extract_wheels(
    pc: PointCloud,
    rng: np.random.Generator | int = 0,
    *,
    sensor: RadarSensor | None = None,
    config: WheelConfig | None = None,
    clusters: np.ndarray | None = None,
) -> WheelExtraction:
    """Find the wheel (micro-Doppler) detections of every moving object of a frame.

    Reads only measured fields (x, y, range, azimuth, doppler, sensor), never the labels.

    Args:
        pc: one radar frame (fusion frame x, y; azimuth and Doppler per detecting sensor).
        rng: generator (or seed) of the RANSAC hypotheses.
        sensor: the set-up (mount yaws for multi-sensor clouds); None for one radar.
        config: parameters; default `default_config(sensor)`.
        clusters: optional object labels per point (-1 noise) instead of the x-y components.

    Returns:
        `WheelExtraction`. An empty cloud gives empty arrays; a cluster with fewer than
        `config.min_cluster_points` points gets no profile and no wheels.

    Raises:
        TypeError: pc not a PointCloud, bad rng/sensor.
        ValueError: NaN/inf fields, bad `clusters`, a multi-sensor cloud without `sensor`.
    """
    _check_pc(pc)
    cfg = default_config(sensor) if config is None else config
    if not isinstance(cfg, WheelConfig):
        raise TypeError(f"config must be a WheelConfig, got {type(cfg).__name__}")
    gen = _as_rng(rng)
    n = len(pc)
    angle = line_of_sight_angle(pc, sensor)
    if clusters is not None:
        labels = np.asarray(clusters)
        if labels.shape != (n,) or not np.issubdtype(labels.dtype, np.integer):
            raise ValueError(f"clusters must be integer labels of shape ({n},), got {labels.dtype} {labels.shape}")
        labels = labels.astype(np.int64)
    elif n:
        labels = grid_components(np.column_stack([pc.x, pc.y]), cfg.cluster_eps_xy, cfg.cluster_min_samples)
    else:
        labels = np.zeros(0, np.int64)
    if n == 0:
        return _empty_extraction(0, angle, labels, cfg)
    ids, compact = np.unique(labels, return_inverse=True)
    k_max = int(labels.max()) + 1 if labels.max() >= 0 else 0
    out = _empty_extraction(n, angle, labels, cfg, k_max)
    inlier, wheel, wheel_ids = out.inlier_mask.copy(), out.wheel_mask.copy(), out.wheel_ids.copy()
    model_v, bulk, md = out.model_velocity.copy(), out.bulk_velocity.copy(), out.md_parameter.copy()
    dop = np.asarray(pc.doppler, dtype=np.float64)
    rho = np.hypot(pc.x, pc.y)
    alpha = np.arctan2(pc.y, pc.x)
    order = np.argsort(compact, kind="stable")
    bounds = np.searchsorted(compact[order], np.arange(ids.size + 1))
    next_wheel = 0
    for g, label in enumerate(ids):
        if label < 0:
            continue
        idx = order[bounds[g]:bounds[g + 1]]
        if idx.size < cfg.min_cluster_points:
            continue
        prof = ransac_velocity_profile(angle[idx], dop[idx], gen, threshold=cfg.inlier_threshold,
                                       outlier_fraction=cfg.outlier_fraction, confidence=cfg.confidence,
                                       max_speed=cfg.max_speed)
        bulk[label] = prof.velocity
        vt = prof.model(angle[idx])
        model_v[idx] = vt
        inlier[idx] = prof.inlier_mask
        if prof.degenerate or np.hypot(*prof.velocity) < cfg.min_bulk_speed:
            continue
        # physical constraint: 0 <= v / v_theta <= 2, outside the chassis band
        usable = np.abs(vt) >= cfg.min_model_velocity
        ratio = np.where(usable, dop[idx] / np.where(usable, vt, 1.0), np.nan)
        dev = ratio - 1.0
        cand = (~prof.inlier_mask & usable & (ratio >= cfg.ratio_min) & (ratio <= cfg.ratio_max)
                & (np.abs(dev) >= cfg.min_normalised_deviation))
        if not cand.any():
            continue
        md[label] = float(np.sqrt(np.mean(dev[cand] ** 2)))
        if md[label] < cfg.md_threshold:
            continue
        cidx = idx[cand]
        wlabels = _assign_wheels(rho[cidx], alpha[cidx], ratio[cand], cfg)
        keep = wlabels >= 0
        if keep.any():
            uniq, local = np.unique(wlabels[keep], return_inverse=True)
            wheel[cidx[keep]] = True
            wheel_ids[cidx[keep]] = next_wheel + local
            next_wheel += uniq.size
    return replace(out, inlier_mask=inlier, wheel_mask=wheel, wheel_ids=wheel_ids, model_velocity=model_v,
                   bulk_velocity=bulk, md_parameter=md)


def _assign_wheels(rho: np.ndarray, alpha: np.ndarray, ratio: np.ndarray, cfg: WheelConfig) -> np.ndarray:
    """Two-stage clustering of one object's wheel candidates; wheel label per point, -1 rejected.

    Stage 1: neighbourhood components in the angle-range plane (range, cross-range in m); points isolated in
    the velocity-range plane (range, v / v_theta) are dropped. Stage 2: sequential band RANSAC in the
    angle-velocity plane inside each stage-1 cluster; bands without the wheel's velocity
    spread are rejected.
    """
    m = rho.size
    a0 = float(np.angle(np.exp(1j * alpha).mean()))
    cross = rho * np.angle(np.exp(1j * (alpha - a0)))  # m, signed arc length from the mean direction
    ar = grid_components(np.column_stack([rho, cross]), cfg.wheel_eps_angle_range, cfg.wheel_min_samples)
    stage1 = np.full(m, -1, np.int64)
    member = ar >= 0
    if not member.any():
        return stage1
    # velocity-range plane, per angle-range cluster (clusters are >= 2 apart in the last
    # column): points isolated there are rejected. It does not split a cluster: the points
    # near the bulk velocity are chassis inliers, so a wheel's ratio range has a hole at 1.
    eps_r, eps_v = cfg.wheel_eps_velocity_range
    vr = grid_components(np.column_stack([rho[member], ratio[member], 2.0 * ar[member]]),
                                  (eps_r, eps_v, 1.0), cfg.wheel_min_samples)
    stage1[member] = np.where(vr >= 0, ar[member], -1)
    out = np.full(m, -1, np.int64)
    offset = 0
    for c in np.unique(stage1[stage1 >= 0]):
        sel = np.flatnonzero(stage1 == c)
        bands = _wheel_bands(cross[sel], cfg.wheel_half_width, cfg.min_wheel_points, cfg.max_wheels)
        for b in np.unique(bands[bands >= 0]):
            on = bands == b
            if on.sum() >= cfg.spread_min_points:
                lo, hi = np.percentile(ratio[sel][on], [10.0, 90.0])
                if hi - lo < cfg.min_ratio_spread:
                    bands[on] = -1
        ok = bands >= 0
        out[sel[ok]] = offset + bands[ok]
        offset += int(bands.max()) + 1 if ok.any() else 0  # band numbers may skip rejected ones
    return out


# --- 3. chassis velocity algorithm and variants --------------------------------------------

def chassis_velocity(pc: PointCloud, extraction: WheelExtraction, bin_width: float = math.radians(1.0)
                     ) -> np.ndarray:
    """Doppler with every wheel point's velocity replaced by its chassis bin value (m/s, shape (N,)).

    Per object cluster, the azimuth span (line-of-sight angle) is split into bins of
    `bin_width` rad; a bin's value is the mean Doppler of the cluster's RANSAC inliers in
    it; each wheel point takes its bin's value. Where its bin holds no inlier, the point
    takes the cluster's profile v_theta at its angle (the bulk model the bins sample).
    Non-wheel points are returned unchanged.
    """
    _check_pc(pc)
    if not isinstance(extraction, WheelExtraction):
        raise TypeError(f"extraction must be a WheelExtraction, got {type(extraction).__name__}")
    bin_width = _check_positive("bin_width", bin_width)
    n = len(pc)
    if extraction.wheel_mask.shape != (n,):
        raise ValueError(f"extraction is for {extraction.wheel_mask.shape[0]} points, pc has {n}")
    dop = np.array(pc.doppler, dtype=np.float64)
    wheel = extraction.wheel_mask
    if not wheel.any():
        return dop
    cl = extraction.cluster
    ang = extraction.angle
    involved = cl >= 0
    # per cluster: bins counted from the cluster's smallest angle
    k = int(cl.max()) + 1
    lo = np.full(k, np.inf)
    np.minimum.at(lo, cl[involved], ang[involved])
    b = np.zeros(n, np.int64)
    b[involved] = np.floor((ang[involved] - lo[cl[involved]]) / bin_width).astype(np.int64)
    n_bins = int(b.max()) + 1
    key = np.where(involved, cl * n_bins + b, -1)
    use = extraction.inlier_mask & involved
    sums = np.bincount(key[use], weights=dop[use], minlength=k * n_bins)
    counts = np.bincount(key[use], minlength=k * n_bins)
    wk = key[wheel]
    has = counts[wk] > 0
    dop[np.flatnonzero(wheel)[has]] = sums[wk[has]] / counts[wk[has]]
    fallback = np.flatnonzero(wheel)[~has]
    dop[fallback] = extraction.model_velocity[fallback]
    return dop


def make_variant(
    pc: PointCloud,
    variant: str,
    extraction: WheelExtraction | None = None,
    rng: np.random.Generator | int = 0,
    *,
    sensor: RadarSensor | None = None,
    config: WheelConfig | None = None,
    bin_width: float = math.radians(1.0),
) -> PointCloud:
    """The frame as one of the paper's databases.

    native: unchanged; wheel: the wheel detections only; wheelext: the wheel detections
    removed; chassis: all detections, wheel velocities replaced (`chassis_velocity`).
    `extraction` is computed with `extract_wheels(pc, rng, sensor=, config=)` when not given.
    """
    if variant not in VARIANTS:
        raise ValueError(f"variant must be one of {VARIANTS}, got {variant!r}")
    _check_pc(pc)
    if variant == "native":
        return PointCloud(pc.data, pc.t)
    ext = extract_wheels(pc, rng, sensor=sensor, config=config) if extraction is None else extraction
    if ext.wheel_mask.shape != (len(pc),):
        raise ValueError(f"extraction is for {ext.wheel_mask.shape[0]} points, pc has {len(pc)}")
    if variant == "wheel":
        return PointCloud(pc.data[ext.wheel_mask], pc.t)
    if variant == "wheelext":
        return PointCloud(pc.data[~ext.wheel_mask], pc.t)
    data = pc.data.copy()
    data["doppler"] = chassis_velocity(pc, ext, bin_width)
    return PointCloud(data, pc.t)


def _check_keep(keep: float) -> None:
    if isinstance(keep, bool) or not isinstance(keep, numbers.Real) or not 0.0 <= keep <= 1.0:
        raise ValueError(f"keep must be a fraction in [0, 1], got {keep!r}")


def thin_body(pc: PointCloud, keep: float, rng: np.random.Generator) -> PointCloud:
    """`pc` with each labelled body detection of a target (`Part.BODY`, object_id >= 0) kept with
    probability `keep` (one uniform draw of `rng` per detection); every other detection stays."""
    _check_pc(pc)
    _check_keep(keep)
    d = pc.data
    body = (d["object_id"] >= 0) & (d["part"] == Part.BODY)
    return PointCloud(d[~body | (rng.random(len(d)) < keep)], pc.t)


@dataclass(frozen=True)
class SparseBody:
    """A database made from a sparser car body: a callable PointCloud -> PointCloud (a detector variant).

    Each labelled body detection of a target (`Part.BODY`, object_id >= 0) is kept with probability
    `keep`, then the frame becomes `variant` (`make_variant`). The study this serves: how much the
    wheels' micro-Doppler matters when the body, a smooth and partly specular surface, returns fewer
    points than the simulation gives it (as a real near-field body may). Wheels, ghosts and clutter are untouched.
    Reproducible: the draw of a frame depends on `seed`, the frame's time and its size only. Needs the
    simulator's labels: a frame with detections and none labelled raises ValueError."""

    keep: float
    variant: str = "native"
    seed: int = 0
    sensor: RadarSensor | None = None  # the set-up of multi-sensor clouds (`extract_wheels`)

    def __post_init__(self) -> None:
        _check_keep(self.keep)
        if self.variant not in VARIANTS:
            raise ValueError(f"variant must be one of {VARIANTS}, got {self.variant!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, numbers.Integral) or self.seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {self.seed!r}")
        if self.sensor is not None and not isinstance(self.sensor, RadarSensor):
            raise TypeError(f"sensor must be a RadarSensor or None, got {type(self.sensor).__name__}")

    @property
    def __name__(self) -> str:  # the detector names its variant by it
        return f"{self.variant}-body{self.keep:g}"

    def __call__(self, pc: PointCloud) -> PointCloud:
        _check_pc(pc)
        d = pc.data
        if len(d) and np.all(d["part"] == Part.UNKNOWN):
            raise ValueError("SparseBody needs the simulator's part labels; this frame has none (real data?)")
        rng = np.random.default_rng([self.seed, int(np.float64(pc.t).view(np.uint64)), len(d)])
        return make_variant(thin_body(pc, self.keep, rng), self.variant, rng=rng, sensor=self.sensor)
