"""The Laplace max-entropy likelihood: analytic gradient, exactness for a quadratic reward,
demonstration windows."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import multivariate_normal
from socialav.controllers.model import LongitudinalModel
from socialav.irl.demos import WindowSet, cut_windows
from socialav.irl.likelihood import (
    feature_derivatives,
    log_likelihood_and_grad,
    window_log_likelihood,
)
from socialav.irl.synthetic import random_scenarios


def _noisy_windows(n: int, seed: int) -> WindowSet:
    rng = np.random.default_rng(seed)
    scen = random_scenarios(n, rng)
    return WindowSet(x0=scen.x0, u=rng.normal(0.0, 1.0, scen.u.shape),
                     lead_speed=scen.lead_speed, speed_limit=scen.speed_limit,
                     event_id=scen.event_id)


def test_gradient_matches_finite_differences() -> None:
    deriv = feature_derivatives(_noisy_windows(40, 1), tau_h_s=1.2, abs_smoothing_m=0.5)
    log_w = np.log(np.array([3.0, 0.2, 1.5, 0.7]))
    _, grad = log_likelihood_and_grad(deriv, log_w)
    eps = 1e-5
    fd = np.array([
        (log_likelihood_and_grad(deriv, log_w + eps * e)[0]
         - log_likelihood_and_grad(deriv, log_w - eps * e)[0]) / (2 * eps)
        for e in np.eye(4)
    ])
    np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-6 * np.max(np.abs(fd)))


def test_total_matches_per_window_sum() -> None:
    deriv = feature_derivatives(_noisy_windows(10, 2), tau_h_s=1.0)
    w = np.array([2.0, 0.1, 0.5, 0.3])
    total, _ = log_likelihood_and_grad(deriv, np.log(w))
    assert total == pytest.approx(float(np.sum(window_log_likelihood(deriv, w))), rel=1e-10)


def test_laplace_is_the_exact_gaussian_for_quadratic_features() -> None:
    # With w_rd = 0 the reward is quadratic in u, so the Laplace approximation is exact:
    # log P(u) = log N(u; u*, M^-1) with M = -H and u* = -M^-1 b, b = dC/du at u = 0.
    windows = _noisy_windows(5, 3)
    w = np.array([2.0, 0.3, 1.0, 0.0])
    laplace = window_log_likelihood(feature_derivatives(windows, 1.0), w)
    at_zero = feature_derivatives(windows, 1.0, u=np.zeros_like(windows.u))
    m = at_zero.precision(w)
    b = at_zero.cost_gradient(w)
    for i in range(windows.n_windows):
        u_star = -np.linalg.solve(m[i], b[i])
        exact = multivariate_normal(mean=u_star, cov=np.linalg.inv(m[i])).logpdf(windows.u[i])
        assert laplace[i] == pytest.approx(exact, rel=1e-8, abs=1e-8)


def test_windows_invert_the_actuation_lag() -> None:
    model = LongitudinalModel()
    rng = np.random.default_rng(4)
    n_samples = 95
    u_true = rng.normal(0.0, 0.5, n_samples - 1)
    lead = 15.0 + np.cumsum(rng.normal(0.0, 0.05, n_samples))
    x = np.array([25.0, 15.0, 0.0])
    states = [x]
    for k in range(n_samples - 1):
        x = model.step(x, u_true[k], lead[k])
        states.append(x)
    s = np.array(states)
    win = cut_windows(s[:, 0], s[:, 1], s[:, 2], lead, 30.0, model=model, event_id=7)
    # Non-overlapping (stride N = 30): starts 0, 30, 60; a 4th window would need sample 120.
    assert win.n_windows == 3
    np.testing.assert_allclose(win.u[1], u_true[30:60], atol=1e-9)
    np.testing.assert_allclose(win.x0[2], s[60], atol=1e-12)
    assert cut_windows(s[:, 0], s[:, 1], s[:, 2], lead, 30.0, stride=15).n_windows == 5
    assert set(win.event_id.tolist()) == {7}


def test_nan_samples_are_rejected_with_a_clear_error() -> None:
    gap = np.full(40, 20.0)
    gap[12] = math.nan
    with pytest.raises(ValueError, match="event 3: gap_m has 1 NaN"):
        cut_windows(gap, np.full(40, 10.0), np.zeros(40), np.full(40, 10.0), 20.0, event_id=3)
    good = _noisy_windows(2, 5)
    u = good.u.copy()
    u[1, 4] = math.inf
    with pytest.raises(ValueError, match="NaN or inf"):
        WindowSet(x0=good.x0, u=u, lead_speed=good.lead_speed, speed_limit=good.speed_limit,
                  event_id=good.event_id)


def test_non_positive_tau_is_rejected() -> None:
    with pytest.raises(ValueError, match="tau_h_s"):
        feature_derivatives(_noisy_windows(2, 6), tau_h_s=0.0)
