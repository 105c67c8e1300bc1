"""Hierarchical truncated Gaussian (HTG) measurement model (after Xia et al. 2020/2021), as pseudo-measurements.

Radar detections of a car concentrate on the edges that face the sensor. Model: in object
coordinates (u1 along the heading, u2 to the left, origin at the centre) the detection
source is Gaussian N(0, diag(s1^2, s2^2)), s_k^2 = z X_kk, truncated to the visible part.
For each axis k whose near edge faces the sensor (the sensor lies beyond the half extent
h_k on that axis, on side sgn_k), the visible part starts at sgn_k u_k >= a_k; the cut-out
(hidden) region is the product of the per-axis hidden intervals {sgn_k u_k < a_k} (an
untruncated axis contributes the whole line), so the visible region is an L-shape or a
band. Its probability mass is c_D = 1 - prod_k Phi(a_k / s_k).

Bounds a_k come from the detections of the current and the two previous frames in object
coordinates: an EM fit of four edge clusters (front, back, left, right; fixed shapes,
means and weights estimated) picks the points of the visible edge of each axis (an axis
whose facing edge has too few points stays untruncated) and their spread across the edge
gives the thickness t_k of the scattering layer. The visible part must have its mean on
that layer, h_k - t_k / 2 from the centre (h_k the half extent): a_k solves the
truncated-normal mean equation s_k * lambda(a_k / s_k) = h_k - t_k / 2 (lambda: inverse
Mills ratio) by Halley's method. Anchoring the bound to the extent, not to where the
points lie relative to the current centre estimate, is what makes the centre observable.

The n detections are then augmented by n_p = n (1 - c_D) / c_D pseudo-measurements of the
hidden region, in moment form (their mean and covariance from the truncated-normal
moments per axis; placement in `augment_with_pseudo_measurements`): the RMM update then
sees the full Gaussian and its centroid is no longer pulled to the visible edge.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import log_ndtr, ndtr

__all__ = [
    "augment_with_pseudo_measurements",
    "em_edge_clusters",
    "halley_truncation_bound",
    "hidden_moments",
    "inverse_mills",
    "visible_moments",
]

_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


def inverse_mills(alpha: np.ndarray) -> np.ndarray:
    """lambda(alpha) = phi(alpha) / (1 - Phi(alpha)) = E[t | t > alpha] for t ~ N(0, 1), computed in logs."""
    alpha = np.asarray(alpha, dtype=np.float64)
    return np.exp(-0.5 * alpha * alpha - _LOG_SQRT_2PI - log_ndtr(-alpha))


def halley_truncation_bound(mean: np.ndarray, iterations: int = 4) -> np.ndarray:
    """Solve lambda(alpha) = mean (mean > 0, normalised by sigma) for alpha, vectorised Halley iterations.

    f = lambda - m, f' = lambda (lambda - alpha), f'' = lambda (lambda - alpha)(2 lambda - alpha) - lambda.
    From the asymptotic start below, 3 iterations already reach 1e-13 over m in [0.02, 8]
    (cubic convergence); 4 are run.
    """
    m = np.asarray(mean, dtype=np.float64)
    if np.any(~(m > 0)):
        raise ValueError("mean must be > 0 (a truncated standard normal has a positive upper-tail mean)")
    # start: large m -> alpha ~ m - 1/m; small m -> lower tail lambda ~ phi(alpha)
    far = np.sqrt(np.maximum(-2.0 * (np.log(m) + _LOG_SQRT_2PI), 0.0))
    a = np.where(m > 0.9, m - 1.0 / np.maximum(m, 1e-9), -far)
    for _ in range(iterations):
        lam = inverse_mills(a)
        f = lam - m
        d1 = lam * (lam - a)
        d2 = d1 * (2.0 * lam - a) - lam
        step = 2.0 * f * d1 / (2.0 * d1 * d1 - f * d2)
        a = a - np.clip(step, -2.0, 2.0)
    return a


def hidden_moments(alpha: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(P, mean, var) of t ~ N(0, 1) restricted to t < alpha (per entry; alpha = +inf: the whole line)."""
    alpha = np.asarray(alpha, dtype=np.float64)
    p = ndtr(alpha)
    finite = np.isfinite(alpha)
    a = np.where(finite, alpha, 0.0)
    # phi(a) / Phi(a) in logs
    r = np.where(finite, np.exp(-0.5 * a * a - _LOG_SQRT_2PI - log_ndtr(a)), 0.0)
    mean = -r
    var = 1.0 - a * r - r * r
    return p, mean, np.maximum(var, 1e-9)


def em_edge_clusters(u: np.ndarray, half: np.ndarray, iterations: int = 5, edge_sigma: float = 0.3) -> np.ndarray:
    """EM of four edge clusters (0 front +u1, 1 back -u1, 2 left +u2, 3 right -u2) on object-frame points u (m, 2).

    Components have fixed diagonal shapes (thin across their edge, uniform-like along it);
    their means and weights are estimated. Returns the hard label (argmax responsibility) per point.
    """
    h1, h2 = float(half[0]), float(half[1])
    mu = np.array([[h1, 0.0], [-h1, 0.0], [0.0, h2], [0.0, -h2]])
    along1, along2 = max(h2, 0.2) ** 2 / 3.0, max(h1, 0.2) ** 2 / 3.0
    var = np.array([[edge_sigma ** 2, along1], [edge_sigma ** 2, along1],
                    [along2, edge_sigma ** 2], [along2, edge_sigma ** 2]])
    logw = np.full(4, -math.log(4.0))
    for _ in range(iterations):
        d = u[:, None, :] - mu[None, :, :]
        ll = logw - 0.5 * np.sum(d * d / var + np.log(var), axis=-1)
        ll -= ll.max(axis=1, keepdims=True)
        resp = np.exp(ll)
        resp /= resp.sum(axis=1, keepdims=True)
        nk = resp.sum(axis=0) + 1e-9
        mu = (resp.T @ u) / nk[:, None]
        logw = np.log(nk / nk.sum())
    d = u[:, None, :] - mu[None, :, :]
    return np.argmax(logw - 0.5 * np.sum(d * d / var + np.log(var), axis=-1), axis=1)


def visible_moments(alpha: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(mean, var) of t ~ N(0, 1) restricted to t >= alpha."""
    lam = inverse_mills(alpha)
    return lam, np.maximum(1.0 + alpha * lam - lam * lam, 1e-9)


def augment_with_pseudo_measurements(zbar: np.ndarray, Z: np.ndarray, n: int, R: np.ndarray, heading: float,
                                     sigma: np.ndarray, sgn: np.ndarray, alpha: np.ndarray, min_cd: float,
                                     edge_mean: np.ndarray | None = None
                                     ) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Augment (n detections: mean zbar, scatter Z, sensor noise R) with the hidden-region pseudo-measurements.

    heading: object orientation (rad); sigma (2,): s_k; sgn (2,): visible side per axis
    (+-1) or 0 for an untruncated axis; alpha (2,): normalised bounds a_k / s_k; min_cd:
    lower bound of c_D (caps n_p at n (1 - min_cd) / min_cd); edge_mean (2,): per truncated
    axis, the mean coordinate of this frame's detections on the facing edge, in the world
    frame rotated by -heading (default: the mean of all detections, right for a band).
    Returns (zbar_aug, Z_aug, n_aug, c_D).

    Placement: the truncated Gaussian is located where it explains the visible edge (along a
    truncated axis its centre is edge_mean_k - sgn_k s_k lambda(alpha_k), the one-step
    maximum-likelihood location), and the hidden part's mean is set so that the augmented
    set has that centre: the pseudo-measurements carry the edge offset instead of pulling
    the centroid back to the prediction; along an untruncated axis they follow
    the detections (same mean and spread). Along a truncated axis the detections' own spread
    says nothing about the extent (a thin edge layer), so the visible part takes the model
    variance s_k^2 var_visible + R_kk and the hidden part s_k^2 var_hidden + R_kk:
    pseudo-measurements are measurements, sensor noise included.
    """
    truncated = sgn != 0
    if not truncated.any() or n < 1:
        return zbar, Z, float(n), 1.0
    a = np.where(truncated, alpha, np.inf)
    p_hidden, _, v_hidden = hidden_moments(a)
    c_d = max(1.0 - float(np.prod(p_hidden)), min_cd)
    n_p = n * (1.0 - c_d) / c_d
    c, s = math.cos(heading), math.sin(heading)
    rot = np.array([[c, -s], [s, c]])
    zo = rot.T @ zbar
    Zo = rot.T @ Z @ rot
    Ro = np.diag(rot.T @ R @ rot)
    m_vis, v_vis = visible_moments(np.where(truncated, alpha, 0.0))
    sg = np.where(truncated, sgn, 1.0)
    edge = zo if edge_mean is None else np.asarray(edge_mean, dtype=np.float64)
    # the hidden part's mean follows from "augmented mean = centre"; for a band view without the
    # c_D floor it equals centre + sgn s E[t | t < alpha] (truncated-normal mean of the cut-out)
    centre = np.where(truncated, edge - sg * sigma * m_vis, zo)
    n_aug = n + n_p
    mean_out = np.where(truncated, (n_aug * centre - n * zo) / n_p, zo)
    var_out = np.where(truncated, sigma ** 2 * v_hidden + Ro, np.diag(Zo) / n)
    for k in np.flatnonzero(truncated):
        Zo[k, :] = Zo[:, k] = 0.0
        Zo[k, k] = n * (sigma[k] ** 2 * v_vis[k] + Ro[k])
    mean = (n * zo + n_p * mean_out) / n_aug
    d_obs, d_out = zo - mean, mean_out - mean
    Zo_aug = Zo + n * np.outer(d_obs, d_obs) + n_p * (np.diag(var_out) + np.outer(d_out, d_out))
    return rot @ mean, rot @ Zo_aug @ rot.T, float(n_aug), c_d
