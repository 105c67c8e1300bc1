"""Parts of the trackers against independent oracles: scipy (truncnorm, newton/Halley, sqrtm),
closed-form Kalman algebra, chi-square NEES bounds, finite differences."""

import math

import numpy as np
import pytest
from scipy import stats
from scipy.linalg import sqrtm
from scipy.optimize import newton

from perception.tracking.htg import (
    augment_with_pseudo_measurements,
    em_edge_clusters,
    halley_truncation_bound,
    hidden_moments,
    inverse_mills,
    visible_moments,
)
from perception.tracking.imm import (
    imm_combine,
    imm_mix,
    imm_posterior_log_weights,
    logsumexp,
    transition_matrix,
)
from perception.tracking.kalman import kalman_update
from perception.tracking.models import CAModel, CTModel, CVModel
from perception.tracking.rmm import H_POS, clamp_extent, rmm_update, sqrtm_spd


def test_halley_bound_matches_scipy_newton_halley_and_truncnorm_mean():
    means = np.array([0.05, 0.3, 0.8, 1.2, 1.7, 3.0, 6.0])
    ours = halley_truncation_bound(means)

    def f(a, m):
        return inverse_mills(a) - m

    def f1(a, m):
        lam = inverse_mills(a)
        return lam * (lam - a)

    def f2(a, m):
        lam = inverse_mills(a)
        return lam * (lam - a) * (2 * lam - a) - lam

    ref = newton(f, np.zeros_like(means), fprime=f1, fprime2=f2, args=(means,), maxiter=100, tol=1e-12)
    np.testing.assert_allclose(ours, ref, atol=1e-8)
    # the oracle of the moment equation itself: the mean of N(0,1) truncated to [a, inf)
    np.testing.assert_allclose(stats.truncnorm.mean(ours, np.inf), means, rtol=1e-9)
    with pytest.raises(ValueError, match="mean"):
        halley_truncation_bound(np.array([0.0]))


def test_truncated_moments_match_truncnorm():
    a = np.array([-1.5, 0.0, 0.7, 2.5])
    p, m, v = hidden_moments(a)
    np.testing.assert_allclose(p, stats.norm.cdf(a))
    np.testing.assert_allclose(m, stats.truncnorm.mean(-np.inf, a), rtol=1e-9)
    np.testing.assert_allclose(v, stats.truncnorm.var(-np.inf, a), rtol=1e-7)
    mv, vv = visible_moments(a)
    np.testing.assert_allclose(mv, stats.truncnorm.mean(a, np.inf), rtol=1e-9)
    np.testing.assert_allclose(vv, stats.truncnorm.var(a, np.inf), rtol=1e-7)
    p, m, v = hidden_moments(np.array([np.inf]))
    assert p[0] == 1.0 and m[0] == 0.0 and v[0] == pytest.approx(1.0)


def test_augmentation_without_truncation_is_identity_and_with_it_recentres():
    zbar, Z = np.array([10.0, 2.0]), np.diag([1.0, 0.5])
    R = np.eye(2) * 0.01
    out = augment_with_pseudo_measurements(zbar, Z, 6, R, 0.0, np.array([1.2, 0.5]), np.zeros(2), np.zeros(2), 0.25)
    assert out[2] == 6 and out[3] == 1.0 and np.array_equal(out[0], zbar)
    # front edge (axis 0, visible side +1) of a car at heading 0: the centre lies sigma*lambda(alpha) behind it
    sigma, alpha = np.array([1.3, 0.5]), np.array([0.8, 0.0])
    zb, Za, n_aug, c_d = augment_with_pseudo_measurements(zbar, Z, 6, R, 0.0, sigma, np.array([1.0, 0.0]), alpha, 0.01)
    assert c_d == pytest.approx(1.0 - stats.norm.cdf(0.8))
    assert n_aug == pytest.approx(6 + 6 * (1 - c_d) / c_d)
    assert zb[0] == pytest.approx(10.0 - 1.3 * stats.truncnorm.mean(0.8, np.inf))
    assert zb[1] == pytest.approx(2.0)
    # along the truncated axis the augmented set has the model spread s^2 + R
    assert Za[0, 0] / n_aug == pytest.approx(1.3 ** 2 + 0.01)
    assert np.all(np.linalg.eigvalsh(Za) > 0)


def test_em_edge_clusters_separate_the_four_edges():
    rng = np.random.default_rng(0)
    h = np.array([2.25, 0.9])
    front = np.column_stack([rng.normal(2.2, 0.05, 20), rng.uniform(-0.9, 0.9, 20)])
    right = np.column_stack([rng.uniform(-2.2, 2.2, 20), rng.normal(-0.85, 0.05, 20)])
    labels = em_edge_clusters(np.concatenate([front, right]), h)
    assert np.mean(labels[:20] == 0) >= 0.85 and np.mean(labels[20:] == 3) >= 0.85


def test_sqrtm_closed_form_against_scipy():
    rng = np.random.default_rng(1)
    for _ in range(20):
        B = rng.normal(size=(2, 2))
        A = B @ B.T + 0.1 * np.eye(2)
        np.testing.assert_allclose(sqrtm_spd(A), sqrtm(A).real, atol=1e-10)
        np.testing.assert_allclose(sqrtm_spd(A, inverse=True), np.linalg.inv(sqrtm(A).real), atol=1e-9)


def test_kalman_update_equals_information_form():
    rng = np.random.default_rng(2)
    B = rng.normal(size=(7, 7))
    P = B @ B.T + np.eye(7)
    x = rng.normal(size=7)
    R = np.array([[0.3, 0.05], [0.05, 0.2]])
    z = rng.normal(size=2)
    xn, Pn, ll, _ = kalman_update(x, P, z, H_POS, R)
    info = np.linalg.inv(P) + H_POS.T @ np.linalg.inv(R) @ H_POS
    P_ref = np.linalg.inv(info)
    x_ref = P_ref @ (np.linalg.inv(P) @ x + H_POS.T @ np.linalg.inv(R) @ z)
    np.testing.assert_allclose(Pn, P_ref, atol=1e-10)
    np.testing.assert_allclose(xn, x_ref, atol=1e-10)
    assert ll == pytest.approx(stats.multivariate_normal(H_POS @ x, H_POS @ P @ H_POS.T + R).logpdf(z))


def test_ct_model_jacobian_and_limit():
    x = np.array([1.0, 2.0, 4.0, -1.0, 0.3, 0.1, 0.4])
    dt = 0.1
    m = CTModel()
    fx, F = m.transition(x, dt)
    eps = 1e-6
    num = np.column_stack([(m.transition(x + eps * e, dt)[0] - m.transition(x - eps * e, dt)[0]) / (2 * eps)
                           for e in np.eye(7)])
    np.testing.assert_allclose(F, num, atol=1e-6)
    # exact circular motion: speed kept, velocity rotated by omega dt
    assert np.hypot(*fx[2:4]) == pytest.approx(np.hypot(*x[2:4]))
    assert math.atan2(fx[3], fx[2]) - math.atan2(x[3], x[2]) == pytest.approx(0.4 * dt)
    x0 = x.copy()
    x0[6] = 0.0
    np.testing.assert_allclose(CTModel().transition(x0, dt)[0][:4], CVModel().transition(x0, dt)[0][:4], atol=1e-12)
    with pytest.raises(ValueError, match="dt"):
        CVModel().predict(x, np.eye(7), -1.0)


def test_ca_model_integrates_constant_acceleration_exactly():
    x = np.array([0.0, 0.0, 2.0, 1.0, 0.5, -0.4, 0.0])
    fx, _ = CAModel().transition(x, 2.0)
    assert fx[0] == pytest.approx(0 + 2 * 2 + 0.5 * 0.5 * 4)
    assert fx[3] == pytest.approx(1 - 0.4 * 2)


def test_cv_filter_nees_within_chi_square_bounds_over_monte_carlo_runs():
    """50 Monte-Carlo runs of a point target simulated with the CV model's own noise: the average
    NEES of (x, y, vx, vy) must lie inside the two-sided 95 % chi-square bounds."""
    rng = np.random.default_rng(5)
    model, dt, K, N = CVModel(q_accel=1.0), 0.05, 60, 50
    Q = model.noise(dt)[:4, :4]
    F = model.transition(np.zeros(7), dt)[1][:4, :4]
    R = np.diag([0.2 ** 2, 0.2 ** 2])
    nees = np.zeros((N, K))
    for r in range(N):
        truth = np.array([10.0, 2.0, -3.0, 0.5])
        P0 = np.diag([1.0, 1.0, 4.0, 4.0])
        x = np.zeros(7)
        x[:4] = truth + rng.multivariate_normal(np.zeros(4), P0)
        P = np.eye(7) * 1e-6
        P[:4, :4] = P0
        for k in range(K):
            truth = F @ truth + rng.multivariate_normal(np.zeros(4), Q)
            x, P = model.predict(x, P, dt)
            z = truth[:2] + rng.multivariate_normal(np.zeros(2), R)
            x, P, _, _ = kalman_update(x, P, z, H_POS, R)
            e = x[:4] - truth
            nees[r, k] = e @ np.linalg.solve(P[:4, :4], e)
    # ANEES per time step over the N runs: chi2(4 N) / N, 95 % two-sided (NEES of one run is
    # correlated in time, so the bound is applied per step, and to the time average as a whole)
    per_step = nees.mean(axis=0)
    lo_k, hi_k = stats.chi2.ppf([0.025, 0.975], 4 * N) / N
    assert lo_k <= per_step.mean() <= hi_k
    assert np.mean((per_step >= lo_k) & (per_step <= hi_k)) >= 0.9


def test_imm_mixing_and_log_weights():
    T = transition_matrix(3, 0.9)
    np.testing.assert_allclose(T.sum(axis=1), 1.0)
    log_mu = np.log(np.array([0.7, 0.2, 0.1]))
    x = np.random.default_rng(0).normal(size=(3, 7))
    P = np.repeat(np.eye(7)[None], 3, axis=0)
    X = np.repeat(np.diag([4.0, 1.0])[None], 3, axis=0)
    log_c, x0, P0, X0, _ = imm_mix(log_mu, np.log(T), x, P, X, np.array([5.0, 6.0, 7.0]))
    np.testing.assert_allclose(np.exp(log_c), np.exp(log_mu) @ T)
    w = (np.exp(log_mu)[:, None] * T) / np.exp(log_c)[None, :]
    np.testing.assert_allclose(x0, w.T @ x)
    assert np.all(np.linalg.eigvalsh(P0) > 0) and np.all(np.linalg.eigvalsh(X0) > 0)
    # likelihoods far below float range still give a valid distribution in the log domain
    post = imm_posterior_log_weights(log_c, np.array([-2000.0, -2010.0, -5000.0]))
    assert np.exp(post).sum() == pytest.approx(1.0) and np.exp(post)[0] > 0.99
    assert logsumexp(np.array([-1000.0, -1000.0])) == pytest.approx(-1000 + math.log(2))
    xc, _, _ = imm_combine(log_mu, x, P, X)
    np.testing.assert_allclose(xc, np.exp(log_mu) @ x)


def test_rmm_extent_converges_to_rectangle_and_stays_spd():
    """Uniform detections on a 4 m x 2 m rectangle: with z = 1/3, X -> diag(2^2, 1^2)."""
    rng = np.random.default_rng(3)
    x = np.zeros((1, 7))
    P = np.eye(7)[None] * 0.5
    X = np.diag([1.0, 1.0])[None]
    alpha = np.array([5.0])
    R = np.eye(2) * 1e-4
    for _ in range(300):
        pts = np.column_stack([rng.uniform(-2, 2, 30), rng.uniform(-1, 1, 30)])
        zbar = pts.mean(axis=0)
        d = pts - zbar
        x, P, X, alpha, ll = rmm_update(x, P, X, alpha, zbar, d.T @ d, 30, R, 1.0 / 3.0)
        alpha = 2 + math.exp(-0.5) * (alpha - 2)
        assert np.all(np.linalg.eigvalsh(X[0]) > 0) and np.isfinite(ll).all()
    np.testing.assert_allclose(X[0], np.diag([4.0, 1.0]), atol=0.35)
    Xc = clamp_extent(np.array([[1e9, 0.0], [0.0, -5.0]]), 0.1, 4.0)
    np.testing.assert_allclose(np.linalg.eigvalsh(Xc), [0.01, 16.0])


def test_single_linkage_equals_dbscan_with_one_sample():
    """The small-frame clustering of the trackers against perception.clustering.dbscan (scikit-learn)."""
    from perception.clustering import dbscan
    from perception.tracking.measurement import single_linkage_labels

    rng = np.random.default_rng(3)
    for _ in range(200):
        n = int(rng.integers(1, 80))
        xy = rng.uniform(-20, 20, (n, 2)) * rng.uniform(0.05, 1.0)
        eps = (float(rng.uniform(0.3, 3.0)), float(rng.uniform(0.3, 3.0)))
        np.testing.assert_array_equal(single_linkage_labels(xy, eps), dbscan(xy, eps, 1))
