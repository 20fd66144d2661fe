"""The AV with online IRL (``AdaptiveAVFollower``): a loop ``Follower`` that observes HV0,
re-estimates it with ``online.OnlineIRL`` on a schedule and plans with a controller built for
the current belief."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from ..controllers.loop import Ahead, AVController, AVFollower, Decision
from ..controllers.params import HumanModel
from .online import BACKOFF_AFTER_FITS, BACKOFF_RMS_MPS2, Belief, OnlineIRL


class AdaptiveAVFollower(AVFollower):
    """The AV with online IRL: observes HV0 every step, re-fits every ``refit_every_s`` and
    plans with a controller built for the current belief (``make_controller``). A one-step
    fit that still misses its window by more than BACKOFF_RMS_MPS2 (a follower the QP human
    cannot describe, such as an IDM), BACKOFF_AFTER_FITS times in a row, doubles the interval
    to the next refit, up to ``max_refit_s``; a fit that meets it restores
    ``refit_every_s``."""

    def __init__(self, make_controller: Callable[[Belief], AVController],
                 estimator: OnlineIRL, *, refit_every_s: float = 3.0,
                 first_fit_s: float = 10.0, max_refit_s: float = 24.0) -> None:
        super().__init__(make_controller(estimator.belief))
        self.make_controller = make_controller
        self.estimator = estimator
        self.refit_every = max(int(round(refit_every_s / self.model.dt_s)), 1)
        self.first_fit = max(int(round(first_fit_s / self.model.dt_s)), self.model.horizon + 1)
        self.max_refit = max(int(round(max_refit_s / self.model.dt_s)), self.refit_every)
        self.beliefs: list[Belief] = [estimator.belief]
        self._k = 0
        self._next_fit = self.first_fit
        self._interval = self.refit_every
        self._poor = 0              # consecutive poor fits

    def restart(self, human: HumanModel) -> None:
        """A different human is now behind (a traffic simulation knows when: a vehicle merged
        in between): forget every observation and plan from ``human`` again, the estimator's
        settings kept, the first refit ``first_fit_s`` later; the new prior joins ``beliefs``
        at this follower's own time (its steps so far)."""
        prior = Belief(t_s=self._k * self.model.dt_s, human=human)
        e = self.estimator
        self.estimator = OnlineIRL(
            prior, e.speed_limit_mps, model=e.model, window_s=e.window_s, method=e.method,
            samples=e.samples, max_iterations=e.max_iterations, noise_mps2=e.noise_mps2,
            prior_sigma=e.prior_sigma, stride=e.stride, smoothing=e.smoothing)
        self.beliefs.append(prior)
        self.controller = self.make_controller(prior)
        self._next_fit = self._k + self.first_fit
        self._interval = self.refit_every
        self._poor = 0

    def decide(self, state: np.ndarray, ahead: Ahead, behind: np.ndarray | None) -> Decision:
        if behind is not None:
            self.estimator.observe(behind, float(state[1]))
        self._k += 1
        extra = 0.0
        if self._k >= self._next_fit:
            t0 = time.perf_counter()
            belief = self.estimator.update(t_s=self._k * self.model.dt_s)
            poor = belief is not None and belief.rms_mps2 > BACKOFF_RMS_MPS2
            self._poor = self._poor + 1 if poor else 0
            self._interval = min(2 * self._interval, self.max_refit) \
                if self._poor >= BACKOFF_AFTER_FITS else self.refit_every
            self._next_fit = self._k + self._interval
            if belief is not None:
                planned = self.beliefs[-1]
                self.beliefs.append(belief)
                if (belief.weights, belief.tau_h_s, belief.ds_m) != (
                        planned.weights, planned.tau_h_s, planned.ds_m):
                    # a new model: a new controller (a kept belief keeps the warm start)
                    self.controller = self.make_controller(belief)
            extra = time.perf_counter() - t0
        d = super().decide(state, ahead, behind)
        self.estimator.record_preview(d.plan_speed_mps)
        if extra and math.isfinite(extra):
            d = replace(d, solve_time_s=d.solve_time_s + extra)
        return d
