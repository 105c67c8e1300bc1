"""Random-matrix extent model (Feldmann, Fraenken, Koch 2011), batched over IMM modes.

The extent X (2x2 SPD, m^2) is the shape matrix of the object: detections spread with
covariance Y = z X + R around the centre, R the sensor noise. `z` is the spread factor:
1/4 for a uniform ellipse with semi-axes sqrt(eig(X)), 1/3 for a uniform rectangle with
half-length and half-width sqrt(eig(X)) (the default of the trackers, cars are boxes).
"""

from __future__ import annotations

import math

import numpy as np

from perception.tracking.kalman import kalman_update, symmetrise

__all__ = ["H_POS", "clamp_extent", "rmm_predict_extent", "rmm_update", "sqrtm_spd"]

H_POS = np.zeros((2, 7))
H_POS[0, 0] = H_POS[1, 1] = 1.0


def sqrtm_spd(A: np.ndarray, inverse: bool = False) -> np.ndarray:
    """Symmetric square root (or inverse square root) of SPD 2x2 matrices (..., 2, 2), in closed form.

    sqrt(A) = (A + s I) / t with s = sqrt(det A), t = sqrt(trace A + 2 s) (Cayley-Hamilton).
    """
    A = symmetrise(A)
    a, b, d = A[..., 0, 0], A[..., 0, 1], A[..., 1, 1]
    s = np.sqrt(np.maximum(a * d - b * b, 1e-24))
    t = np.sqrt(a + d + 2.0 * s)
    out = np.empty_like(A)
    if not inverse:
        out[..., 0, 0], out[..., 1, 1] = (a + s) / t, (d + s) / t
        out[..., 0, 1] = out[..., 1, 0] = b / t
        return out
    # inverse of (A + sI)/t: t (A + sI)^-1, with det(A + sI) = s * t^2
    k = 1.0 / (s * t)
    out[..., 0, 0], out[..., 1, 1] = (d + s) * k, (a + s) * k
    out[..., 0, 1] = out[..., 1, 0] = -b * k
    return out


def clamp_extent(X: np.ndarray, min_half: float, max_half: float) -> np.ndarray:
    """Clamp the eigenvalues of X into [min_half^2, max_half^2]: always SPD, never absurd."""
    w, V = np.linalg.eigh(symmetrise(X))
    w = np.clip(np.nan_to_num(w, nan=min_half ** 2), min_half ** 2, max_half ** 2)
    return (V * w[..., None, :]) @ np.swapaxes(V, -1, -2)


def rmm_predict_extent(X: np.ndarray, alpha: np.ndarray, dt: float, tau: float,
                       rotation: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """alpha = 2 + exp(-dt/tau)(alpha - 2); X kept (or rotated by `rotation` (..., 2, 2), e.g. omega dt)."""
    alpha = 2.0 + math.exp(-dt / tau) * (alpha - 2.0)
    if rotation is not None:
        X = rotation @ X @ np.swapaxes(rotation, -1, -2)
    return X, alpha


def rmm_update(x: np.ndarray, P: np.ndarray, X: np.ndarray, alpha: np.ndarray, zbar: np.ndarray, Z: np.ndarray,
               n: float, R: np.ndarray, z_spread: float, innovation_projector: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                                                 np.ndarray]:
    """Feldmann's RMM update of modes (M,) with one set of n detections (mean zbar (2,), scatter Z (2, 2)).

    x (M, 7), P (M, 7, 7), X (M, 2, 2), alpha (M,); R (2, 2) sensor noise. Returns
    (x, P, X, alpha, loglik (M,)) with loglik = log N(zbar; H x, S), S = H P H' + Y / n.
    `innovation_projector` (2, 2), if given, projects the centroid innovation before it
    enters N_hat: directions along which the centroid says nothing about the extent (the
    truncated axes of the HTG model) must not inflate it.
    """
    Y = z_spread * X + R
    x_new, P_new, loglik, S = kalman_update(x, P, np.broadcast_to(zbar, x.shape[:-1] + (2,)), H_POS, Y / n)
    eps = zbar - x[..., :2]
    if innovation_projector is not None:
        eps = eps @ innovation_projector.T
    Xh = sqrtm_spd(X)
    A = Xh @ sqrtm_spd(S, inverse=True)
    Ae = (A @ eps[..., None])[..., 0]
    N_hat = Ae[..., :, None] * Ae[..., None, :]
    B = Xh @ sqrtm_spd(Y, inverse=True)
    Z_hat = B @ Z @ np.swapaxes(B, -1, -2)
    X_new = symmetrise((alpha[..., None, None] * X + N_hat + Z_hat) / (alpha + n)[..., None, None])
    return x_new, P_new, X_new, alpha + n, loglik
