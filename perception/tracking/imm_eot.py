"""IMM-EOT tracker: IMM over CV / CA / CT, random-matrix extent, HTG pseudo-measurements, Doppler.

Per frame and track: IMM mixing (log weights, extent mixed too) -> per-mode prediction
(CT rotates the extent by omega dt; alpha forgets with time constant `tau`) ->
association of DBSCAN clusters (`perception.tracking.management`) -> HTG augmentation of
the cluster (`perception.tracking.htg`, bounds from this and the two previous frames in
object coordinates) -> RMM update of every mode (`perception.tracking.rmm`) -> Doppler
update of every mode (median Doppler = its line of sight . (v - v_ego)) -> posterior
log mode weights from the centroid and Doppler likelihoods -> output of the mixture:
centre, relative velocity, heading from the velocity, length and width 2 sqrt of the
extent along and across the heading.

State [x, y, vx, vy, ax, ay, omega] in the sensor frame: position relative to the sensor,
velocity and acceleration over ground in sensor axes (the sensor's own motion from
`ego_motion`, see `perception.tracking.base`; without it the sensor stands still).
Extent in m^2, half-axes sqrt(eig).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from perception.sensors import RadarSensor
from perception.tracking.base import EgoMotion, EgoStep, TrackerBase
from perception.tracking.htg import (
    augment_with_pseudo_measurements,
    em_edge_clusters,
    halley_truncation_bound,
)
from perception.tracking.imm import (
    imm_combine,
    imm_mix,
    imm_posterior_log_weights,
    logsumexp,
    transition_matrix,
)
from perception.tracking.kalman import kalman_update
from perception.tracking.management import ManagementConfig, TrackCounters
from perception.tracking.measurement import Cluster, ClusterConfig, ground_radial_velocity, summarise
from perception.tracking.models import IW, CAModel, CTModel, CVModel, MotionModel
from perception.tracking.rmm import clamp_extent, rmm_predict_extent, rmm_update
from perception.types import ObjectEstimate

__all__ = ["IMMEOTConfig", "IMMEOTTracker"]


@dataclass(frozen=True)
class IMMEOTConfig:
    models: tuple[MotionModel, ...] = field(default_factory=lambda: (CVModel(), CAModel(), CTModel()))
    initial_mode_probabilities: tuple[float, ...] = (0.6, 0.2, 0.2)
    stay_probability: float = 0.98  # 50 ms cycles: evidence for a mode change builds over ~1 s
    # spread factor: Y = z X + R. 1/3 is a uniform rectangle (perception.tracking.rmm); the
    # simulated SRR puts its detections near the corners: measured side-view variance along
    # the length 0.56 (L/2)^2 on paper-srr passing runs, hence 0.5 from `for_sensor`.
    z_spread: float = 1.0 / 3.0
    tau: float = 0.5  # s, extent forgetting time constant (REFERENCE: tau = 10 cycles; 10 SRR cycles)
    initial_alpha: float = 6.0
    initial_half_extent: tuple[float, float] = (2.2, 0.9)  # m: a car
    min_half_extent: float = 0.15
    max_half_extent: float = 4.0
    init_position_sigma: float = 1.0
    init_radial_velocity_sigma: float = 1.5
    init_tangential_velocity_sigma: float = 6.0
    init_accel_sigma: float = 2.0
    init_omega_sigma: float = 0.3
    gate_extent_fraction: float = 1.0  # share of the extent matrix in the association gate
    use_htg: bool = True
    htg_history_frames: int = 3  # current + two previous
    htg_min_edge_points: int = 2
    htg_max_points_per_frame: int = 96  # detections per frame kept for the edge EM (dense RDL frames are thinned)
    htg_max_layer_m: float = 0.6  # thickest scattering layer behind an edge (paper: ~0.3 m penetration)
    htg_min_detection_mass: float = 0.25  # lower bound of c_D: at most 3 pseudo-measurements per detection
    use_doppler: bool = True
    doppler_model_sigma: float = 0.3  # m/s, wheels and rotation make the mean Doppler deviate from los . v
    min_speed_for_heading: float = 1.0  # m/s
    heading_gain: float = 1.0  # per update, of the gap between the smoothed heading and the velocity's
    # an axis is truncated only if every mount that saw the object lies beyond the same edge
    per_mount_truncation: bool = True
    # sparse sensors: a moving track's measurement drops static-looking detections whose radial velocity
    # over ground misses its predicted one (clutter next to a car seen from a moving ego); dense ones keep
    # them all, their wheels spread 0..2v like clutter at the contact point (`for_sensor`)
    point_doppler_gate: bool = False
    point_gate_chi2: float = 10.8  # 1 dof, 99.9 %
    point_gate_sigma: float = 0.5  # m/s, wheels and rotation
    point_gate_min_speed: float = 1.0  # m/s over ground: slower tracks cannot be told from clutter

    @classmethod
    def for_sensor(cls, sensor: RadarSensor | None, **overrides) -> IMMEOTConfig:
        """Defaults for a sensor set-up: the sparse corner SRR gets z_spread 0.5 (see above) and the
        per-detection Doppler gate."""
        if sensor is not None and not isinstance(sensor, RadarSensor):
            raise TypeError(f"sensor must be a perception.sensors.RadarSensor or None, got {type(sensor).__name__}")
        sparse = sensor is not None and sensor.range_resolution_m >= 0.3
        base = {"z_spread": 0.5, "point_doppler_gate": True} if sparse else {}
        return cls(**{**base, **overrides})

    def __post_init__(self) -> None:
        if len(self.models) < 1 or len(self.initial_mode_probabilities) != len(self.models):
            raise ValueError("initial_mode_probabilities needs one entry per model")
        p = np.asarray(self.initial_mode_probabilities, dtype=float)
        if np.any(p <= 0) or not math.isclose(p.sum(), 1.0, rel_tol=1e-9):
            raise ValueError(f"initial_mode_probabilities must be > 0 and sum to 1, got {self.initial_mode_probabilities}")
        if not 0.0 < self.htg_min_detection_mass <= 1.0:
            raise ValueError("htg_min_detection_mass must be in (0, 1]")
        if self.tau <= 0 or self.z_spread <= 0:
            raise ValueError("tau and z_spread must be > 0")


@dataclass
class _Track:
    counters: TrackCounters
    log_mu: np.ndarray  # (M,)
    x: np.ndarray  # (M, 7)
    P: np.ndarray  # (M, 7, 7)
    X: np.ndarray  # (M, 2, 2)
    alpha: np.ndarray  # (M,)
    heading: float
    history: deque  # object-frame points (k, 2) of recent frames
    log_c: np.ndarray | None = None
    combined: tuple | None = None  # (x (7,), P (7, 7), X (2, 2)) of the mixture, refreshed per step

    def combine(self) -> tuple:
        self.combined = imm_combine(self.log_mu, self.x, self.P, self.X)
        return self.combined


def _thin(points: np.ndarray, limit: int) -> np.ndarray:
    """Every k-th point so that at most `limit` remain (the edge EM needs the shape, not all ~700 points)."""
    step = -(-len(points) // limit)
    return points[::step] if step > 1 else points


def _rot(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s], [s, c]])


class IMMEOTTracker(TrackerBase):
    """Extended-object IMM tracker (random matrices + HTG); a `perception.types.Perceiver`."""

    def __init__(self, sensor: RadarSensor | None = None, config: IMMEOTConfig | None = None,
                 clustering: ClusterConfig | None = None, management: ManagementConfig | None = None,
                 max_dt: float = 1.0, ego_motion: EgoMotion | None = None) -> None:
        config = IMMEOTConfig.for_sensor(sensor) if config is None else config
        if not isinstance(config, IMMEOTConfig):
            raise TypeError("config must be an IMMEOTConfig")
        self.config = config
        self.log_T = np.log(transition_matrix(len(config.models), config.stay_probability))
        super().__init__(sensor, clustering, management, max_dt, ego_motion)

    @property
    def mode_names(self) -> list[str]:
        return [m.name for m in self.config.models]

    # --- track life --------------------------------------------------------------------
    def _new_track(self, cl: Cluster, counters: TrackCounters) -> _Track:
        cfg = self.config
        M = len(cfg.models)
        los = cl.los / max(np.linalg.norm(cl.los), 1e-9)
        x = np.zeros(7)
        x[:2] = cl.zbar
        radial = cl.doppler + float(los @ self.ego_velocity)  # over ground
        if cfg.use_doppler:
            x[2:4] = radial * los
        heading = math.atan2(x[3], x[2]) if abs(radial) > cfg.min_speed_for_heading else math.atan2(los[1], los[0])
        Rv = _rot(math.atan2(los[1], los[0]))
        Pv = Rv @ np.diag([cfg.init_radial_velocity_sigma ** 2, cfg.init_tangential_velocity_sigma ** 2]) @ Rv.T
        if not cfg.use_doppler:
            Pv = np.eye(2) * cfg.init_tangential_velocity_sigma ** 2
        P = np.zeros((7, 7))
        P[:2, :2] = cl.R + np.eye(2) * cfg.init_position_sigma ** 2
        P[2:4, 2:4] = Pv
        P[4, 4] = P[5, 5] = cfg.init_accel_sigma ** 2
        P[IW, IW] = cfg.init_omega_sigma ** 2
        Rh = _rot(heading)
        X = Rh @ np.diag(np.square(cfg.initial_half_extent)) @ Rh.T
        tr = _Track(counters, np.log(np.asarray(cfg.initial_mode_probabilities, dtype=float)),
                    np.repeat(x[None], M, axis=0), np.repeat(P[None], M, axis=0), np.repeat(X[None], M, axis=0),
                    np.full(M, cfg.initial_alpha), heading, deque(maxlen=cfg.htg_history_frames))
        tr.combine()
        self._remember(tr, cl.points)
        return tr

    def _predict(self, tr: _Track, dt: float, ego: EgoStep) -> None:
        cfg = self.config
        log_c, x0, P0, X0, a0 = imm_mix(tr.log_mu, self.log_T, tr.x, tr.P, tr.X, tr.alpha)
        for j, model in enumerate(cfg.models):
            x0[j], P0[j] = model.predict(x0[j], P0[j], dt)
        rot = None
        if any(isinstance(m, CTModel) for m in cfg.models):
            w = np.array([x0[j, IW] * dt if isinstance(m, CTModel) else 0.0 for j, m in enumerate(cfg.models)])
            c, s = np.cos(w), np.sin(w)
            rot = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)
        X0, a0 = rmm_predict_extent(X0, a0, dt, cfg.tau, rot)
        if ego.moving:
            x0[:, :2] -= ego.shift
        if ego.rot is not None:  # into the new sensor axes
            G = np.eye(7)
            for k in (0, 2, 4):
                G[k:k + 2, k:k + 2] = ego.rot
            x0 = x0 @ G.T
            P0 = G @ P0 @ G.T
            X0 = ego.rot @ X0 @ ego.rot.T
            tr.heading -= ego.theta
        tr.x, tr.P, tr.X, tr.alpha, tr.log_c = x0, P0, X0, a0, log_c
        tr.log_mu = log_c  # stays the prior if the track gets no measurement
        tr.combine()

    def _velocity(self, tr: _Track) -> tuple[np.ndarray, np.ndarray] | None:
        if not self.config.use_doppler:
            return None
        xc, Pc, _ = tr.combined
        return xc[2:4], Pc[2:4, 2:4]

    def _gate_params(self, tr: _Track) -> tuple[np.ndarray, np.ndarray]:
        xc, Pc, Xc = tr.combined
        # the centroid of a partial view sits off the centre by up to the half extent
        return xc[:2], Pc[:2, :2] + self.config.gate_extent_fraction * Xc + 0.25 * np.eye(2)

    def _gate_points(self, tr: _Track, cl: Cluster) -> Cluster:
        """`cl` without the static-looking detections (radial velocity over ground ~0) whose radial velocity
        misses the track's prediction los . v (a moving track only; unchanged when none or all would go)."""
        cfg = self.config
        xc, Pc, _ = tr.combined
        v = xc[2:4]
        if not cfg.point_doppler_gate or cl.point_doppler is None or math.hypot(*v) < cfg.point_gate_min_speed:
            return cl
        g, los = ground_radial_velocity(cl.points, cl.point_doppler, cl.point_sensor, self.geometry,
                                        self.ego_velocity)
        var0 = self.geometry.doppler_sigma ** 2 + cfg.point_gate_sigma ** 2
        var = var0 + np.einsum("ni,ij,nj->n", los, Pc[2:4, 2:4], los)
        # only static-looking detections go: a manoeuvre shifts the Doppler of the car's own detections
        # away from the prediction, and that is the evidence the IMM needs
        static = g ** 2 <= cfg.point_gate_chi2 * var0
        keep = ~static | ((g - los @ v) ** 2 <= cfg.point_gate_chi2 * var)
        if keep.all() or not keep.any():
            return cl
        return summarise(cl.points[keep], cl.point_doppler[keep], cl.point_sensor[keep],
                         np.zeros(int(keep.sum()), dtype=np.int64), self.geometry)[0]

    def _update(self, tr: _Track, cl: Cluster) -> None:
        cfg = self.config
        cl = self._gate_points(tr, cl)
        xc, _, Xc = tr.combined
        heading = self._heading(tr, xc)
        zbar, Z, n, proj = cl.zbar, cl.scatter, float(cl.n), None
        if cfg.use_htg:
            zbar, Z, n, proj = self._htg(tr, cl, xc[:2], heading, Xc)
        x, P, X, alpha, loglik = rmm_update(tr.x, tr.P, tr.X, tr.alpha, zbar, Z, n, cl.R, cfg.z_spread, proj)
        if cfg.use_doppler:
            los = cl.los
            H = np.zeros((1, 7))
            H[0, 2:4] = los
            Rd = np.array([[cl.doppler_var + cfg.doppler_model_sigma ** 2]])
            z = cl.doppler + float(los @ self.ego_velocity)  # Doppler = los . (v - v_ego)
            x, P, ll_d, _ = kalman_update(x, P, np.full((x.shape[0], 1), z), H, Rd)
            loglik = loglik + ll_d
        tr.x, tr.P = x, P
        tr.X = clamp_extent(X, cfg.min_half_extent, cfg.max_half_extent)
        tr.alpha = alpha
        tr.log_mu = imm_posterior_log_weights(tr.log_c, loglik)
        xc, _, _ = tr.combine()
        tr.heading = self._heading(tr, xc)
        self._remember(tr, cl.points, xc[:2])

    # --- HTG ---------------------------------------------------------------------------------
    def _remember(self, tr: _Track, points: np.ndarray, centre: np.ndarray | None = None) -> None:
        if centre is None:
            centre = tr.x[0, :2]
        tr.history.append((_thin(points, self.config.htg_max_points_per_frame) - centre) @ _rot(tr.heading))

    def _htg(self, tr: _Track, cl: Cluster, centre: np.ndarray, heading: float, Xc: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
        """Augmented (zbar, scatter, n) and the projector onto the untruncated axes (for N_hat)."""
        cfg = self.config
        Rh = _rot(heading)
        X_obj = Rh.T @ Xc @ Rh
        half = np.sqrt(np.maximum(np.diag(X_obj), cfg.min_half_extent ** 2))
        if cfg.per_mount_truncation and cl.mounts_seen is not None and len(cl.mounts_seen):
            # an axis is truncated only if every mount that saw the object lies beyond the same
            # edge: the mean mount of a car seen by a front and a rear corner radar flips sides
            views = (cl.mounts_seen - centre) @ Rh
            side = np.where(np.abs(views) > half, np.sign(views), 0.0)
            sgn = np.where(np.all(side == side[:1], axis=0), side[0], 0.0)
        else:
            view = Rh.T @ (cl.viewpoint - centre)
            sgn = np.where(np.abs(view) > half, np.sign(view), 0.0)
        # an axis seen edge-on carries no information on its own extent: the model takes the
        # prior half extent there (and the augmented spread pulls X towards it)
        half = np.where(sgn != 0, np.asarray(cfg.initial_half_extent), half)
        sigma = math.sqrt(cfg.z_spread) * half
        alpha = np.zeros(2)
        edge_mean = Rh.T @ cl.zbar
        if np.any(sgn != 0):
            now = (_thin(cl.points, cfg.htg_max_points_per_frame) - centre) @ Rh
            u = np.concatenate([*tr.history, now])
            labels = em_edge_clusters(u, half)
            now_labels = labels[-len(now):]
            m = np.ones(2)
            view_sgn = sgn.copy()
            for k in range(2):
                if sgn[k] == 0:
                    continue
                edge = (0 if sgn[k] > 0 else 1) if k == 0 else (2 if sgn[k] > 0 else 3)
                vals = u[labels == edge, k]
                current = now[now_labels == edge, k]
                if vals.size < cfg.htg_min_edge_points or current.size == 0:
                    if view_sgn[1 - k] != 0:
                        # L-shaped view: the points lie on the other facing edge
                        sgn[k] = 0.0
                        continue
                    # only this edge faces the sensor but the EM found no points on it (few
                    # detections, heading still off): all of this frame's points stand for it
                    current, thickness = now[:, k], 0.5 * cfg.htg_max_layer_m
                else:
                    # a uniform layer of that spread, sensor noise across the edge removed
                    r_kk = float(Rh[:, k] @ cl.R @ Rh[:, k])
                    thickness = min(math.sqrt(12.0 * max(float(vals.var()) - r_kk, 0.0)), cfg.htg_max_layer_m)
                m[k] = max(half[k] - 0.5 * thickness, 0.3 * half[k]) / sigma[k]
                edge_mean[k] = float((Rh.T @ centre)[k] + current.mean())
            if np.any(sgn != 0):
                alpha = np.where(sgn != 0, halley_truncation_bound(m), 0.0)
        zbar, Z, n, _ = augment_with_pseudo_measurements(cl.zbar, cl.scatter, cl.n, cl.R, heading, sigma, sgn,
                                                         alpha, cfg.htg_min_detection_mass, edge_mean)
        free = Rh[:, sgn == 0]
        # the pseudo-measurements reshape the detection distribution but add no information:
        # the update counts the real detections (keeps S = HPH' + Y/n and alpha honest)
        return zbar, Z * (cl.n / n), float(cl.n), free @ free.T

    def _heading(self, tr: _Track, xc: np.ndarray) -> float:
        """Heading from the velocity once it is moving and its direction is known (speed > 2 sigma)."""
        v = xc[2:4]
        speed = math.hypot(v[0], v[1])
        sigma_v = math.sqrt(0.5 * float(np.trace(tr.combined[1][2:4, 2:4])))
        if speed > max(self.config.min_speed_for_heading, 2.0 * sigma_v):
            # first-order smoothing: the object frame of the HTG must not follow every wobble of
            # the velocity (a 20 deg swing moves the implied centre by h sin 20 deg sideways)
            d = (math.atan2(v[1], v[0]) - tr.heading + math.pi) % (2.0 * math.pi) - math.pi
            return tr.heading + self.config.heading_gain * d
        return tr.heading

    # --- output ------------------------------------------------------------------------------
    def _position_sigma(self, tr: _Track) -> float:
        _, Pc, _ = tr.combined
        return math.sqrt(max(Pc[0, 0], Pc[1, 1]))

    def mode_probabilities(self, track_index: int = 0) -> np.ndarray:
        """Mode probabilities (M,) of a live track (order of `mode_names`)."""
        tr = self.tracks[track_index]
        return np.exp(tr.log_mu - logsumexp(tr.log_mu))

    def _estimate(self, tr: _Track) -> ObjectEstimate:
        xc, _, Xc = tr.combined
        Rh = _rot(tr.heading)
        X_obj = Rh.T @ Xc @ Rh
        half_l, half_w = math.sqrt(max(X_obj[0, 0], 0.0)), math.sqrt(max(X_obj[1, 1], 0.0))
        vx, vy = float(xc[2]), float(xc[3])
        ex, ey = self.ego_velocity
        return ObjectEstimate(float(xc[0]), float(xc[1]), vx - float(ex), vy - float(ey), tr.heading,
                              2 * half_l, 2 * half_w, math.hypot(vx, vy), 1.0, tr.counters.track_id)
