"""Synthetic demonstrations drawn from the model's own likelihood (for recovery tests, benches).

Each window gets a random initial state and leader speed profile; its inputs are drawn from the
Laplace Gaussian N(u*, M(u*)^-1) of likelihood.py around the reward's maximizer u* (found by
damped Newton iterations on the smoothed, convex cost). Under this generator the Laplace
likelihood is exact for the three quadratic features and an approximation for f_rd.
"""

from __future__ import annotations

import numpy as np

from ..controllers.model import LongitudinalModel
from ..controllers.params import HumanWeights
from .demos import WindowSet
from .likelihood import (
    DEFAULT_ABS_SMOOTHING_M,
    DEFAULT_STANDSTILL_GAP_M,
    feature_derivatives,
)


def random_scenarios(n_windows: int, rng: np.random.Generator, *, tau_h_s: float = 1.0,
                     model: LongitudinalModel | None = None,
                     standstill_gap_m: float = DEFAULT_STANDSTILL_GAP_M) -> WindowSet:
    """Random initial states and leader speeds (inputs u = 0): speeds 5-25 m/s, the gap within
    -5..+15 m of the desired gap, leader speed changes of up to +-1.5 m/s^2, limit 30 m/s."""
    model = model if model is not None else LongitudinalModel()
    n = model.horizon
    v0 = rng.uniform(5.0, 25.0, n_windows)
    gap = standstill_gap_m + tau_h_s * v0 + rng.uniform(-5.0, 15.0, n_windows)
    a0 = rng.normal(0.0, 0.5, n_windows)
    lead_acc = rng.uniform(-1.5, 1.5, n_windows)
    t = np.arange(n + 1) * model.dt_s
    lead = np.clip(v0[:, None] + rng.normal(0.0, 1.0, n_windows)[:, None]
                   + lead_acc[:, None] * t[None, :], 0.0, 29.0)
    return WindowSet(x0=np.column_stack([gap, v0, a0]), u=np.zeros((n_windows, n)),
                     lead_speed=lead, speed_limit=np.full(n_windows, 30.0),
                     event_id=np.full(n_windows, -1, dtype=np.int64))


def optimal_inputs(windows: WindowSet, weights: HumanWeights, tau_h_s: float, *,
                   model: LongitudinalModel | None = None,
                   standstill_gap_m: float = DEFAULT_STANDSTILL_GAP_M,
                   abs_smoothing_m: float = DEFAULT_ABS_SMOOTHING_M,
                   iterations: int = 50, tol: float = 1e-9) -> np.ndarray:
    """u* (W, N): the unconstrained minimizer of the smoothed C_H per window (damped Newton,
    stopping when the largest Newton step is below ``tol`` m/s^2)."""
    model = model if model is not None else LongitudinalModel()
    w = weights.as_array()
    u = np.zeros_like(windows.u)

    def cost(x: np.ndarray) -> np.ndarray:
        d = feature_derivatives(windows, tau_h_s, model=model, u=x,
                                standstill_gap_m=standstill_gap_m,
                                abs_smoothing_m=abs_smoothing_m)
        return d.values @ w

    for _ in range(iterations):
        d = feature_derivatives(windows, tau_h_s, model=model, u=u,
                                standstill_gap_m=standstill_gap_m, abs_smoothing_m=abs_smoothing_m)
        grad = d.cost_gradient(w)
        step = np.linalg.solve(d.precision(w), grad[:, :, None])[:, :, 0]
        if float(np.max(np.abs(step))) < tol:
            break
        c0 = d.values @ w
        t = np.ones(windows.n_windows)
        for _ in range(30):
            trial = u - t[:, None] * step
            worse = cost(trial) > c0 + 1e-12
            if not np.any(worse):
                break
            t = np.where(worse, 0.5 * t, t)
        u = u - t[:, None] * step
    return u


def sample_demonstrations(weights: HumanWeights, tau_h_s: float, n_windows: int,
                          rng: np.random.Generator, *, model: LongitudinalModel | None = None,
                          standstill_gap_m: float = DEFAULT_STANDSTILL_GAP_M,
                          abs_smoothing_m: float = DEFAULT_ABS_SMOOTHING_M) -> WindowSet:
    """``n_windows`` windows with u ~ N(u*, M(u*)^-1) for the given weights (see module doc)."""
    model = model if model is not None else LongitudinalModel()
    scen = random_scenarios(n_windows, rng, tau_h_s=tau_h_s, model=model,
                            standstill_gap_m=standstill_gap_m)
    u_star = optimal_inputs(scen, weights, tau_h_s, model=model,
                            standstill_gap_m=standstill_gap_m, abs_smoothing_m=abs_smoothing_m)
    d = feature_derivatives(scen, tau_h_s, model=model, u=u_star,
                            standstill_gap_m=standstill_gap_m, abs_smoothing_m=abs_smoothing_m)
    chol = np.linalg.cholesky(d.precision(weights.as_array()))
    z = rng.standard_normal(u_star.shape)
    # u - u* = L^-T z has covariance (L L')^-1 = M^-1.
    noise = np.linalg.solve(np.swapaxes(chol, 1, 2), z[:, :, None])[:, :, 0]
    return WindowSet(x0=scen.x0, u=u_star + noise, lead_speed=scen.lead_speed,
                     speed_limit=scen.speed_limit, event_id=scen.event_id)
