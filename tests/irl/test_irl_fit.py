"""Fitting: recovery of known weights from the model's own likelihood, tau_H estimation."""

from __future__ import annotations

import numpy as np
import pytest
from socialav.controllers.params import HumanWeights
from socialav.irl.demos import EventSamples
from socialav.irl.fit import FitOptions, estimate_tau_h, fit_weights
from socialav.irl.synthetic import sample_demonstrations

TRUE = HumanWeights(acceleration=10.0, desired_speed=0.5, relative_speed=5.0,
                    relative_distance=3.0)


def test_recovers_known_weights_within_10_percent() -> None:
    # 300 windows drawn from N(u*, M(u*)^-1) (irl.synthetic) with known weights and tau_H.
    windows = sample_demonstrations(TRUE, 1.0, 300, np.random.default_rng(2026))
    result = fit_weights(windows, 1.0)
    assert result.converged
    assert result.n_windows == 300
    for name, true in TRUE.as_dict().items():
        got = result.weights.as_dict()[name]
        assert abs(got - true) / true < 0.10, (name, got, true)
    assert result.at_bound == ()


def test_fit_rejects_bad_tau() -> None:
    windows = sample_demonstrations(TRUE, 1.0, 5, np.random.default_rng(1))
    with pytest.raises(ValueError, match="tau_h_s"):
        fit_weights(windows, -1.0)


def _event(gap: np.ndarray, speed: np.ndarray) -> EventSamples:
    z = np.zeros_like(gap)
    return EventSamples(1, np.arange(gap.size) * 0.1, gap, speed, z, speed, speed)


def test_tau_h_is_a_low_percentile_of_time_headway() -> None:
    speed = np.full(100, 10.0)
    gap = np.linspace(10.0, 30.0, 100)  # time headways 1.0 .. 3.0 s
    tau = estimate_tau_h([_event(gap, speed)])
    assert tau == pytest.approx(np.percentile(gap / speed, 5.0))
    # slow samples (<= 5 m/s) are ignored while faster ones exist
    slow = _event(np.full(10, 1.0), np.full(10, 2.0))
    assert estimate_tau_h([_event(gap, speed), slow]) == pytest.approx(tau)
    with pytest.raises(ValueError, match="1 m/s"):
        estimate_tau_h([_event(np.full(5, 3.0), np.zeros(5))])


def test_multiple_starts_reach_the_same_optimum() -> None:
    windows = sample_demonstrations(TRUE, 1.0, 60, np.random.default_rng(3))
    one = fit_weights(windows, 1.0)
    starts = ((0.0, 0.0, 0.0, 0.0), (3.0, -2.0, 1.0, 1.0))
    many = fit_weights(windows, 1.0, options=FitOptions(starts=starts))
    assert many.n_starts == 2
    np.testing.assert_allclose(many.weights.as_array(), one.weights.as_array(), rtol=1e-3)
    assert many.log_likelihood >= one.log_likelihood - 1e-6 * abs(one.log_likelihood)
    with pytest.raises(ValueError, match="starts"):
        FitOptions(starts=((0.0, 0.0, 0.0),))  # type: ignore[arg-type]


def test_an_undefined_likelihood_is_a_wall_not_an_abort() -> None:
    """Issue 13: a start (or a trial point) where the reward Hessian is not negative definite
    used to raise from inside L-BFGS-B and abort the fit."""
    windows = sample_demonstrations(TRUE, 1.0, 20, np.random.default_rng(3))
    wide = (-800.0, 800.0)
    undefined = (-750.0, -750.0, -750.0, -750.0)     # exp(-750) = 0: M is singular
    good = tuple(float(x) for x in np.log([10.0, 0.5, 5.0, 3.0]))
    fit = fit_weights(windows, 1.0, options=FitOptions(log_weight_bounds=wide,
                                                       starts=(undefined, good)))
    reference = fit_weights(windows, 1.0, options=FitOptions(starts=(good,)))
    assert fit.converged and np.all(np.isfinite(fit.weights.as_array()))
    assert fit.log_likelihood == pytest.approx(reference.log_likelihood, rel=1e-6)
    with pytest.raises(ValueError, match="not defined at any of the 1 start"):
        fit_weights(windows, 1.0, options=FitOptions(log_weight_bounds=wide,
                                                     starts=(undefined,)))
