"""Online IRL: the AV re-estimates the human behind it from what it observes (issue 11).

The AV sees HV0's state [gap, speed, acceleration] each step and knows its own speed (HV0's
leader). Every ``refit_every_s`` it re-estimates HV0's model from a sliding window of the last
``window_s`` seconds and plans with the new estimate (``AdaptiveAVFollower``, a
``controllers.loop.Follower``):

1. d_s and tau_H by least squares of gap = d_s + tau_H v over the most recent near-equilibrium
   samples (|a_H| and |v_AV - v_H| small, speed at least ``FAST_SHARE`` of v_L; the last
   ``STEADY_SAMPLES`` of them, so a human who changes is tracked), once their speeds spread
   enough to separate the two; until then the prior's. In such an equilibrium the |.| of f_rd
   (eq. 18) holds the human exactly on this line; well below v_L the desired-speed term pulls
   the human closer than the line (measured: 6-12 m closer at 8-16 m/s), so slow samples would
   bias tau_H up and d_s down.
2. The weights by the fit-irl likelihood (``likelihood.log_likelihood_and_grad``, the same code,
   no copy) on windows cut from the observed trajectory (``demos.cut_windows``), as MAP with a
   log-normal prior centred on the prior belief (``prior_sigma`` in log space): the prior
   keeps the estimate from wandering along directions the recent window does not inform; the
   belief then moves a share ``smoothing`` of the way to each window's estimate (a tracking
   filter in log w, so one odd window does not swing the AV's plan).

The scale of the weights: the closed loop is noise-free, so the Laplace likelihood keeps rising
as the weights grow (the demonstrations look ever more deliberate) and its maximum in scale is
not identified. The scale is also irrelevant to the AV: the human's QP (eq. 19) has the same
minimizer for w and c w, c > 0. So the estimator fixes it: the geometric mean of the weights
stays that of the prior belief, and only the direction (3 degrees of freedom) is fitted.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import minimize

from ..controllers.loop import Ahead, AVController, AVFollower, Decision
from ..controllers.model import LongitudinalModel
from ..controllers.params import HumanWeights
from .demos import cut_windows
from .likelihood import feature_derivatives, log_likelihood_and_grad

LOG_WEIGHT_BOUND = 12.0          # |log w - log w_prior| stays below this (numerical guard)
EQUILIBRIUM_ACCEL_MPS2 = 0.2     # samples used for the headway regression: |a_H| below this
EQUILIBRIUM_DV_MPS = 0.3         # ... and |v_AV - v_H| below this
MIN_SPEED_SPREAD_MPS = 2.0       # the regression needs this range of speeds to separate d_s
STEADY_SAMPLES = 600             # the regression uses the last this many equilibrium samples
FAST_SHARE = 0.75                # ... at speeds of at least this share of the speed limit


@dataclass(frozen=True)
class Belief:
    """What the AV believes about HV0 at time ``t_s``: weights, tau_H [s], d_s [m]."""

    t_s: float
    weights: HumanWeights
    tau_h_s: float
    ds_m: float
    n_windows: int = 0
    fit_time_s: float = 0.0


@dataclass
class OnlineIRL:
    """Sliding-window MAP estimate of HV0's model (module docstring)."""

    prior: Belief
    speed_limit_mps: float
    model: LongitudinalModel = field(default_factory=LongitudinalModel)
    window_s: float = 120.0
    prior_sigma: float = 1.0
    stride: int = 10
    smoothing: float = 0.3
    _gap: list[float] = field(default_factory=list)
    _speed: list[float] = field(default_factory=list)
    _accel: list[float] = field(default_factory=list)
    _lead: list[float] = field(default_factory=list)
    _steady: list[tuple[float, float]] = field(default_factory=list)

    def __post_init__(self) -> None:
        if not (self.window_s > 0 and self.prior_sigma > 0 and self.stride >= 1):
            raise ValueError("OnlineIRL needs window_s > 0, prior_sigma > 0 and stride >= 1")
        self.belief = self.prior

    def observe(self, human_state: np.ndarray, lead_speed_mps: float) -> None:
        """One sample of HV0 ([gap, speed, accel]) and its leader's (the AV's) speed."""
        keep = int(round(self.window_s / self.model.dt_s)) + 1
        for buf, value in ((self._gap, human_state[0]), (self._speed, human_state[1]),
                           (self._accel, human_state[2]), (self._lead, lead_speed_mps)):
            buf.append(float(value))
            del buf[:-keep]
        gap, speed, accel = (float(x) for x in human_state)
        if (abs(accel) < EQUILIBRIUM_ACCEL_MPS2 and abs(lead_speed_mps - speed) < EQUILIBRIUM_DV_MPS
                and speed >= FAST_SHARE * self.speed_limit_mps):
            self._steady.append((speed, gap))
            del self._steady[:-STEADY_SAMPLES]

    def update(self, t_s: float) -> Belief | None:
        """Re-estimate from the window; None when it holds no full demonstration window yet."""
        t0 = time.perf_counter()
        gap, speed = np.array(self._gap), np.array(self._speed)
        accel, lead = np.array(self._accel), np.array(self._lead)
        if gap.size < self.model.horizon + 1 or not np.all(np.isfinite(gap)):
            return None
        tau, ds = self._headway()
        windows = cut_windows(gap, speed, accel, lead, self.speed_limit_mps, model=self.model,
                              stride=self.stride)
        if windows.n_windows == 0:
            return None
        deriv = feature_derivatives(windows, tau, model=self.model, standstill_gap_m=ds)
        centre = np.log(self.prior.weights.as_array())
        basis = _sum_zero_basis()
        scale = 1.0 / windows.n_windows

        def objective(z: np.ndarray) -> tuple[float, np.ndarray]:
            log_w = centre + basis @ z
            try:
                ll, grad = log_likelihood_and_grad(deriv, log_w)
            except ValueError:          # a non-PD reward Hessian: step back
                return 1e12, np.zeros_like(z)
            d = log_w - centre
            value = -ll * scale + 0.5 * float(d @ d) / self.prior_sigma**2 * scale
            g = -grad * scale + d / self.prior_sigma**2 * scale
            return value, basis.T @ g

        res = minimize(objective, np.zeros(3), jac=True, method="L-BFGS-B",
                       bounds=[(-LOG_WEIGHT_BOUND, LOG_WEIGHT_BOUND)] * 3,
                       options={"maxiter": 60})
        fitted = centre + basis @ np.asarray(res.x, dtype=float)
        if not np.all(np.isfinite(fitted)):
            return None
        # a tracking filter on log w: one window's estimate moves the belief part of the way
        last = np.log(self.belief.weights.as_array())
        weights = np.exp(last + self.smoothing * (fitted - last))
        self.belief = Belief(t_s=t_s, weights=HumanWeights.from_array(weights), tau_h_s=tau,
                             ds_m=ds, n_windows=windows.n_windows,
                             fit_time_s=time.perf_counter() - t0)
        return self.belief

    def _headway(self) -> tuple[float, float]:
        if len(self._steady) < 10:
            return self.belief.tau_h_s, self.belief.ds_m
        v, d = np.array(self._steady).T
        if float(np.ptp(v)) < MIN_SPEED_SPREAD_MPS:
            return self.belief.tau_h_s, self.belief.ds_m
        tau, ds = np.polyfit(v, d, 1)
        if not (0.2 <= tau <= 4.0 and 0.5 <= ds <= 15.0):
            return self.belief.tau_h_s, self.belief.ds_m
        return float(tau), float(ds)


def _sum_zero_basis() -> np.ndarray:
    """An orthonormal basis (4, 3) of the log-weight directions that keep the geometric mean."""
    q, _ = np.linalg.qr(np.eye(4) - 0.25)
    return q[:, :3]


def cosine(a: HumanWeights, b: HumanWeights) -> float:
    """Cosine of the angle between two weight vectors (scale-free agreement of two humans)."""
    x, y = a.as_array(), b.as_array()
    return float(x @ y / (np.linalg.norm(x) * np.linalg.norm(y)))


class AdaptiveAVFollower(AVFollower):
    """The AV with online IRL: observes HV0 every step, re-fits every ``refit_every_s`` and
    plans with a controller built for the current belief (``make_controller``)."""

    def __init__(self, make_controller: Callable[[Belief], AVController],
                 estimator: OnlineIRL, *, refit_every_s: float = 3.0,
                 first_fit_s: float = 10.0) -> None:
        super().__init__(make_controller(estimator.belief))
        self.make_controller = make_controller
        self.estimator = estimator
        self.refit_every = max(int(round(refit_every_s / self.model.dt_s)), 1)
        self.first_fit = max(int(round(first_fit_s / self.model.dt_s)), self.model.horizon + 1)
        self.beliefs: list[Belief] = [estimator.belief]
        self._k = 0

    def decide(self, state: np.ndarray, ahead: Ahead, behind: np.ndarray | None) -> Decision:
        if behind is not None:
            self.estimator.observe(behind, float(state[1]))
        self._k += 1
        extra = 0.0
        if self._k >= self.first_fit and (self._k - self.first_fit) % self.refit_every == 0:
            t0 = time.perf_counter()
            belief = self.estimator.update(t_s=self._k * self.model.dt_s)
            if belief is not None:
                self.beliefs.append(belief)
                self.controller = self.make_controller(belief)
                self.human_params = getattr(self.controller, "human_params", None)
            extra = time.perf_counter() - t0
        d = super().decide(state, ahead, behind)
        if extra and math.isfinite(extra):
            d = replace(d, solve_time_s=d.solve_time_s + extra)
        return d
