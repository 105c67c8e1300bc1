"""Interacting multiple models in the log domain, with the random-matrix extent mixed too.

Mode weights are kept as log-probabilities: multi-detection likelihoods of extended
objects under- and overflow in linear scale. All functions are batched over the M modes.
"""

from __future__ import annotations

import numpy as np

from perception.tracking.kalman import symmetrise

__all__ = ["imm_combine", "imm_mix", "imm_posterior_log_weights", "logsumexp", "transition_matrix"]


def logsumexp(a: np.ndarray, axis: int | None = None) -> np.ndarray:
    """log(sum(exp(a))) along `axis`, shifted by the maximum (scipy's version costs ~0.2 ms a call)."""
    m = np.max(a, axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    out = np.log(np.sum(np.exp(a - m), axis=axis, keepdims=True)) + m
    return np.squeeze(out, axis=axis) if axis is not None else out.reshape(())


def transition_matrix(n_modes: int, stay: float) -> np.ndarray:
    """Markov mode transition matrix: `stay` on the diagonal, the rest spread evenly."""
    if not 0.0 < stay < 1.0:
        raise ValueError(f"stay probability must be in (0, 1), got {stay}")
    if n_modes == 1:
        return np.ones((1, 1))
    T = np.full((n_modes, n_modes), (1.0 - stay) / (n_modes - 1))
    np.fill_diagonal(T, stay)
    return T


def imm_mix(log_mu: np.ndarray, log_T: np.ndarray, x: np.ndarray, P: np.ndarray, X: np.ndarray, alpha: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """IMM mixing step. log_mu (M,), log_T (M, M) with T[i, j] = P(mode j | mode i).

    Returns (log_c (M,) predicted log mode weights, x0 (M, 7), P0 (M, 7, 7), X0 (M, 2, 2), alpha0 (M,)).
    The extent is mixed as a convex combination of SPD matrices (so it stays SPD).
    """
    a = log_mu[:, None] + log_T  # (i, j)
    log_c = logsumexp(a, axis=0)
    w = np.exp(a - log_c[None, :])  # mixing weights mu_{i|j}, columns sum to 1
    x0 = w.T @ x
    d = x[:, None, :] - x0[None, :, :]  # (i, j, n)
    P0 = np.einsum("ij,ikl->jkl", w, P) + np.einsum("ij,ijk,ijl->jkl", w, d, d)
    X0 = np.einsum("ij,ikl->jkl", w, X)
    alpha0 = w.T @ alpha
    return log_c, x0, symmetrise(P0), symmetrise(X0), alpha0


def imm_posterior_log_weights(log_c: np.ndarray, loglik: np.ndarray) -> np.ndarray:
    """log mu_j = log c_j + log L_j - logsumexp(...): normalised posterior log mode weights."""
    a = log_c + loglik
    return a - logsumexp(a)


def imm_combine(log_mu: np.ndarray, x: np.ndarray, P: np.ndarray, X: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Moment-matched output (x (7,), P (7, 7), X (2, 2)) of the mode mixture."""
    mu = np.exp(log_mu - logsumexp(log_mu))
    xc = mu @ x
    d = x - xc
    Pc = np.einsum("i,ikl->kl", mu, P) + np.einsum("i,ik,il->kl", mu, d, d)
    Xc = np.einsum("i,ikl->kl", mu, X)
    return xc, symmetrise(Pc), symmetrise(Xc)
