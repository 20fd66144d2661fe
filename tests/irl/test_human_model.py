"""The human model's parts: d_s / tau_H estimators by hand, the replay previews, constraint
windows, the trajectory stage, CV folds, and recovery from closed-loop HumanPlanner demos."""

from __future__ import annotations

import numpy as np
import pytest
from socialav.controllers.params import DEFAULT_HUMAN_WEIGHTS, HumanWeights
from socialav.irl.demos import EventSamples, windows_from_events
from socialav.irl.human_model import (
    HumanFitOptions,
    active_windows,
    estimate_ds,
    estimate_tau,
    fit_human,
    fold_of,
)
from socialav.irl.refine import RefineOptions, refine_events, refine_human
from socialav.irl.synthetic import closed_loop_demonstrations
from socialav.irl.validate import ReplayOptions, replay_human


def _event(event_id: int, gap: np.ndarray, speed: np.ndarray, lead: np.ndarray | None = None
           ) -> EventSamples:
    n = gap.size
    lead = speed.copy() if lead is None else lead
    return EventSamples(event_id, np.arange(n) * 0.1, gap, speed, np.zeros(n), lead,
                        np.full(n, float(np.max(lead)) + 1.0))


def test_ds_is_the_first_percentile_of_gaps_and_tau_the_median_line() -> None:
    # 101 samples with gaps 2..22 m (step 0.2 m), the first 25 at 1 m/s (the driver slows
    # down, so d_s is observable), the other 76 at 10 m/s: p1 of the gaps is 2.2 m; the median
    # of (gap - d_s) / v over the 76 fast samples (gaps 7..22 m) is (14.5 - 2.2) / 10 = 1.23 s.
    gap = np.linspace(2.0, 22.0, 101)
    event = _event(1, gap, np.r_[np.full(25, 1.0), np.full(76, 10.0)])
    ds = estimate_ds([event])
    assert ds == pytest.approx(2.2)
    assert estimate_tau([event], ds) == pytest.approx(1.23)
    assert estimate_ds([event], "table-i") == 5.0  # Table I's d_s
    # p5 of gap / v over the fast samples: 0.70 + 0.05 * 75 * 0.02 = 0.775 s
    assert estimate_tau([event], ds, "percentile") == pytest.approx(0.775)
    with pytest.raises(ValueError, match="1 m/s"):
        estimate_tau([_event(2, gap, np.zeros(101))], ds)


def test_extrapolated_previews_equal_the_perfect_one_where_they_are_exact() -> None:
    n = 120
    steady = _event(1, np.full(n, 17.0), np.full(n, 12.0))
    perfect = replay_human(steady, DEFAULT_HUMAN_WEIGHTS, 1.0)
    held = replay_human(steady, DEFAULT_HUMAN_WEIGHTS, 1.0,
                        options=ReplayOptions(preview="constant-speed"))
    np.testing.assert_allclose(held.gap_m, perfect.gap_m, atol=1e-9)
    # A leader accelerating at 0.5 m/s^2: the constant-acceleration preview is its future
    # (the speed limit sits far above), the constant-speed one is not.
    ramp = 8.0 + 0.05 * np.arange(n)
    event = EventSamples(2, np.arange(n) * 0.1, np.full(n, 13.0), np.full(n, 8.0), np.zeros(n),
                         ramp, np.full(n, 40.0))
    perfect = replay_human(event, DEFAULT_HUMAN_WEIGHTS, 1.0)
    accel = replay_human(event, DEFAULT_HUMAN_WEIGHTS, 1.0,
                         options=ReplayOptions(preview="constant-accel"))
    speed = replay_human(event, DEFAULT_HUMAN_WEIGHTS, 1.0,
                         options=ReplayOptions(preview="constant-speed"))
    # Compared before the perfect preview reaches the padded end of the event; the first step
    # has no history (constant speed), so the two differ slightly.
    m = n - 31
    err_accel = np.max(np.abs(accel.gap_m[:m] - perfect.gap_m[:m]))
    err_speed = np.max(np.abs(speed.gap_m[:m] - perfect.gap_m[:m]))
    assert err_accel < 0.06 and err_speed > 3 * err_accel
    with pytest.raises(ValueError, match="preview"):
        ReplayOptions(preview="psychic")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="speed_limit_scale"):
        ReplayOptions(speed_limit_scale=0.0)


def test_active_windows_flag_samples_at_the_bounds() -> None:
    n = 62
    free = _event(1, np.full(n, 20.0), np.full(n, 10.0))
    at_floor = _event(2, np.full(n, 3.05), np.full(n, 10.0))
    stopped = _event(3, np.full(n, 8.0), np.zeros(n))
    flags = active_windows(windows_from_events([free, at_floor, stopped]), 3.0)
    assert flags.tolist() == [False, False, True, True, True, True]


def test_cv_folds_and_refine_event_choice_are_deterministic() -> None:
    assert fold_of([5, 1, 3, 2, 4], 2) == [0, 0, 0, 1, 1]  # positions in id order mod 2
    events = [_event(i, np.full(40, 20.0), np.full(40, 10.0)) for i in range(10, 0, -1)]
    assert [e.event_id for e in refine_events(events, 4)] == [1, 4, 7, 10]


@pytest.fixture(scope="module")
def demos() -> list[EventSamples]:
    """Closed-loop demonstrations of the real HumanPlanner (constraints active, input noise
    0.15 m/s^2) with w = (1, 0.05, 0.5, 0.3), tau_H = 1.2 s, d_s = 3 m."""
    return closed_loop_demonstrations(HumanWeights(1.0, 0.05, 0.5, 0.3), 1.2, 3.0, 6,
                                      np.random.default_rng(0), duration_s=40.0)


def test_closed_loop_demos_hit_the_constraints(demos: list[EventSamples]) -> None:
    gaps = np.concatenate([e.gap_m for e in demos])
    assert gaps.min() >= 3.0 - 1e-6  # the hard floor d_H >= d_s holds ...
    assert np.mean(gaps < 3.05) > 0.005  # ... and is active on part of the samples


def test_recovery_of_ds_and_tau_from_closed_loop_demos(demos: list[EventSamples]) -> None:
    """d_s and tau_H come back within 10% from closed-loop HumanPlanner demos (the honest
    generator, not the likelihood's own sampler). The weights do not (see the next test)."""
    fit = fit_human(demos)
    assert fit.ds_m == pytest.approx(3.0, rel=0.10)
    assert fit.tau_h_s == pytest.approx(1.2, rel=0.10)


def test_irl_weights_from_closed_loop_demos_are_biased(demos: list[EventSamples]) -> None:
    """What the pure max-ent fit does NOT recover from receding-horizon demos: the ratios of
    the weights within 10% (bench/irl.py --recovery has the numbers; each ratio to w_a comes
    out 1.3-2.3 times too large, the scale about 9 times). Each window's inputs are a chain of
    replanned first inputs with noise, not a noisy sample around one open-loop optimum as the
    Laplace model assumes. This test pins the known bias so that removing it is noticed."""
    fit = fit_human(demos, HumanFitOptions(tau_h_s=1.2, ds_m=3.0))
    w = fit.weights.as_array()
    ratio = (w / w[0]) / np.array([1.0, 0.05, 0.5, 0.3])
    assert np.all(ratio[1:] > 1.1)  # every ratio to w_a is overestimated


def test_refine_never_worsens_the_training_replay(demos: list[EventSamples]) -> None:
    start = HumanWeights(1.0, 0.05, 1.0, 0.6)  # ratios twice the truth
    res = refine_human(demos[:2], start, 1.2, 3.0,
                       options=RefineOptions(max_evaluations=8, workers=1, max_steps=150,
                                             fit_ds=False))
    assert res.final_rmse_m <= res.start_rmse_m
    assert res.ds_m == 3.0 and res.weights.acceleration == 1.0  # pinned d_s, kept scale
    assert res.n_evaluations <= 9


def test_d_s_is_not_read_from_events_that_never_slow_down() -> None:
    """d_s is the standstill gap: drivers at 12-22 m/s (the bundled simulator demos' case)
    keep Table I's 5 m instead of the bottom of their gap cloud (which would be ~12 m)."""
    from socialav.irl.demos import EventSamples
    from socialav.irl.human_model import estimate_ds

    t = np.arange(600) * 0.1
    speed = 17.0 + 5.0 * np.sin(t / 8.0)
    cruising = EventSamples(1, t, 5.0 + 1.0 * speed, speed, np.zeros_like(t), speed,
                            np.full_like(t, 22.0))
    assert estimate_ds([cruising]) == 5.0
    stop = np.clip(speed - 15.0, 0.0, None)          # a third of the samples at standstill
    stopping = EventSamples(2, t, 2.0 + 1.0 * stop, stop, np.zeros_like(t), stop,
                            np.full_like(t, 22.0))
    assert estimate_ds([stopping]) == pytest.approx(2.0, abs=1e-9)
