"""Synthetic demonstrations for recovery tests and benches, of two kinds.

``closed_loop_demonstrations``: events driven by the real ``HumanPlanner`` (the eq. 19 QP,
constraints active) in closed loop behind a random leader, with Gaussian noise on each applied
input: the honest test of recovery, since the generator is not the likelihood's own model
(receding horizon, constraints, noise on the executed input only).

``sample_demonstrations`` (a unit test of the likelihood): each window gets a random initial
state and leader speed profile; its inputs are drawn from the
Laplace Gaussian N(u*, M(u*)^-1) of likelihood.py around the reward's maximizer u* (found by
damped Newton iterations on the smoothed, convex cost). Under this generator the Laplace
likelihood is exact for the three quadratic features and an approximation for f_rd.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from threadpoolctl import threadpool_limits

from ..controllers.human import HumanPlanner
from ..controllers.loop import Ahead, Decision, HumanFollower, run_loop
from ..controllers.model import LongitudinalModel
from ..controllers.params import HumanParams, HumanWeights
from .demos import EventSamples, WindowSet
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


class NoisyFollower:
    """A human follower whose applied input is its plan's u[0] plus N(0, sigma^2) noise."""

    def __init__(self, inner: HumanFollower, noise_mps2: float, rng: np.random.Generator
                 ) -> None:
        self.inner = inner
        self.noise_mps2 = noise_mps2
        self.rng = rng

    def equilibrium_state(self, speed_mps: float) -> np.ndarray:
        return self.inner.equilibrium_state(speed_mps)

    def decide(self, state: np.ndarray, ahead: Ahead, behind: np.ndarray | None) -> Decision:
        d = self.inner.decide(state, ahead, behind)
        return replace(d, u_mps2=d.u_mps2 + self.noise_mps2 * float(self.rng.standard_normal()))

    def advance(self, state: np.ndarray, u_mps2: float, lead_speed_mps: float, dt_s: float
                ) -> tuple[np.ndarray, float]:
        return self.inner.advance(state, u_mps2, lead_speed_mps, dt_s)

    def final_accel(self, state: np.ndarray, lead_speed_mps: float) -> float:
        return self.inner.final_accel(state, lead_speed_mps)


def random_leader(n_samples: int, rng: np.random.Generator, *, dt_s: float = 0.1
                  ) -> np.ndarray:
    """A congested-freeway leader: a base speed of 6-16 m/s, three random slow waves and one
    braking episode towards standstill, speeds in [0, 25] m/s."""
    t = np.arange(n_samples) * dt_s
    v = np.full(n_samples, rng.uniform(6.0, 16.0))
    for _ in range(3):
        v += rng.uniform(1.0, 3.0) * np.sin(2 * np.pi * t / rng.uniform(15.0, 60.0)
                                            + rng.uniform(0, 2 * np.pi))
    centre, width = rng.uniform(0.3, 0.7) * t[-1], rng.uniform(4.0, 10.0)
    dip = np.exp(-0.5 * ((t - centre) / width) ** 2)
    v = v * (1.0 - rng.uniform(0.6, 1.0) * dip)
    return np.clip(v, 0.0, 25.0)


def closed_loop_demonstrations(weights: HumanWeights, tau_h_s: float, ds_m: float,
                               n_events: int, rng: np.random.Generator, *,
                               duration_s: float = 60.0, noise_mps2: float = 0.15,
                               model: LongitudinalModel | None = None) -> list[EventSamples]:
    """Events of the real ``HumanPlanner`` behind ``random_leader``s (module docstring). Each
    starts at the human's equilibrium gap d_s + tau_H v at the leader's first speed; the speed
    limit is the leader's maximum (DESIGN.md); the recorded acceleration is the model state's,
    so the windows recover the applied (noisy) inputs exactly."""
    model = model if model is not None else LongitudinalModel()
    n = int(round(duration_s / model.dt_s)) + 1
    events = []
    for i in range(n_events):
        lead = random_leader(n, rng, dt_s=model.dt_s)
        limit = float(np.max(lead))
        planner = HumanPlanner(HumanParams(weights=weights, tau_h_s=tau_h_s,
                                           standstill_gap_m=ds_m, speed_limit_mps=limit),
                               model=model)
        follower = NoisyFollower(HumanFollower(planner), noise_mps2, rng)
        x0 = np.array([[ds_m + tau_h_s * lead[0], lead[0], 0.0]])
        with threadpool_limits(1):
            trace = run_loop(lead, [("HV0", follower)], dt_s=model.dt_s,
                             horizon=model.horizon, initial=x0)
        events.append(EventSamples(
            event_id=i + 1, t_s=trace.t_s, gap_m=trace.gap_m[:, 0],
            speed_mps=trace.speed_mps[:, 0], accel_mps2=trace.accel_mps2[:, 0],
            lead_speed_mps=lead[:trace.t_s.size], speed_limit_mps=np.full(trace.t_s.size, limit)))
    return events
