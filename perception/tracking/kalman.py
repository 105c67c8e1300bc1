"""Linear(ised) Kalman update, batched over leading dimensions, with its log-likelihood."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["kalman_update", "symmetrise"]


def symmetrise(P: np.ndarray) -> np.ndarray:
    return 0.5 * (P + np.swapaxes(P, -1, -2))


def kalman_update(x: np.ndarray, P: np.ndarray, z: np.ndarray, H: np.ndarray, R: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Update states x (..., n), P (..., n, n) with measurement z (..., m) = H x + noise R (..., m, m).

    Returns (x, P, loglik (...,), S) where loglik = log N(z; H x, S). Joseph form keeps P SPD.
    """
    Ht = np.swapaxes(H, -1, -2)
    eps = z - (H @ x[..., None])[..., 0]
    S = symmetrise(H @ P @ Ht + R)
    L = np.linalg.cholesky(S)
    # K = P H' S^-1 via two triangular solves on the Cholesky factor
    PHt = P @ Ht
    K = np.swapaxes(np.linalg.solve(S, np.swapaxes(PHt, -1, -2)), -1, -2)
    x = x + (K @ eps[..., None])[..., 0]
    IKH = np.eye(P.shape[-1]) - K @ H
    P = symmetrise(IKH @ P @ np.swapaxes(IKH, -1, -2) + K @ R @ np.swapaxes(K, -1, -2))
    w = np.linalg.solve(L, eps[..., None])[..., 0]
    m = z.shape[-1]
    loglik = -0.5 * np.sum(w * w, axis=-1) - np.sum(np.log(np.diagonal(L, axis1=-2, axis2=-1)), axis=-1) \
        - 0.5 * m * math.log(2.0 * math.pi)
    return x, P, loglik, S
