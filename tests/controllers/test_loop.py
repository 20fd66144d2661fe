"""The closed loop written once: preview rule, equilibria, chains of any followers (issue 9)."""

from __future__ import annotations

import numpy as np
import pytest
from socialav.controllers import EgoisticController, HumanParams, HumanPlanner, IDMParams
from socialav.controllers.idm import idm_acceleration, idm_step
from socialav.controllers.loop import (
    HumanFollower,
    IDMFollower,
    preview,
    run_loop,
    simulate,
)
from socialav.controllers.params import AVParams


def test_initial_state_is_each_vehicles_equilibrium() -> None:
    """Row 0 of a platoon run: every follower at the PV's speed, at its own equilibrium."""
    trace = simulate(np.full(2, 20.0), EgoisticController(AVParams()),
                     HumanPlanner(HumanParams()), IDMParams())
    gaps, speeds = trace.gap_m[0], trace.speed_mps[0]
    assert gaps[0] == 5.0 + 1.2 * 20.0         # CTH policy, Table I
    assert gaps[1] == 5.0 + 1.0 * 20.0         # d_s + tau_H v
    assert np.all(speeds == 20.0)
    # IDM equilibrium (eq. 21 with a = 0, dv = 0): s = (s0 + v T) / sqrt(1 - (v/v_s)^4)
    assert gaps[2] == pytest.approx((3.0 + 20.0) / np.sqrt(1 - (20.0 / 30.0) ** 4), rel=1e-12)


def test_preview_is_the_future_with_the_last_value_held() -> None:
    profile = np.array([1.0, 2.0, 3.0])
    assert np.array_equal(preview(profile, 0, 2), [1.0, 2.0])
    assert np.array_equal(preview(profile, 1, 4), [2.0, 3.0, 3.0, 3.0])
    assert np.array_equal(preview(profile, 2, 3), [3.0, 3.0, 3.0])


def test_idm_chain_equals_a_vectorized_idm_integration() -> None:
    """Three IDM followers in the loop (scalar arithmetic) against an independent batch
    integration (idm_step, numpy arrays): equal up to rounding (the two evaluate powers and
    square roots differently), over 400 steps with a hard brake."""
    idm = IDMParams(desired_speed_mps=25.0)
    t = np.arange(400) * 0.1
    lead = np.clip(15.0 + 8.0 * np.sin(t / 6.0), 0.0, None)
    lead[150:220] = np.maximum(lead[150] - 3.0 * (t[150:220] - t[150]), 0.0)
    chain = [(f"HV{i}", IDMFollower(idm)) for i in range(1, 4)]
    trace = run_loop(lead, chain, dt_s=0.1, horizon=30)
    g = np.array([IDMFollower(idm).equilibrium_state(lead[0])[0]] * 3)
    v = np.full(3, lead[0])
    for k in range(lead.size - 1):
        leaders = np.r_[lead[k], v[:2]]
        g, v, a = idm_step(idm, g, v, leaders, 0.1)
        np.testing.assert_allclose(trace.gap_m[k + 1], g, rtol=0, atol=1e-9)
        np.testing.assert_allclose(trace.speed_mps[k + 1], v, rtol=0, atol=1e-9)
        np.testing.assert_allclose(trace.input_mps2[k], a, rtol=0, atol=1e-9)
    final = idm_acceleration(idm, g, v, np.r_[lead[-1], v[:2]])
    np.testing.assert_allclose(trace.accel_mps2[-1], final, rtol=0, atol=1e-9)
    assert np.all(trace.gap_m > 0) and np.all(trace.speed_mps >= 0)


def test_human_at_equilibrium_behind_a_steady_leader_stays_there() -> None:
    """At d = d_s + tau_H v, v = v_L = v_lead and a = 0 every feature is zero: u = 0 is the
    best response, so the replayed human keeps its gap and speed exactly (to solver accuracy)."""
    params = HumanParams(tau_h_s=1.2, speed_limit_mps=20.0)
    follower = HumanFollower(HumanPlanner(params))
    x0 = follower.equilibrium_state(20.0)
    trace = run_loop(np.full(101, 20.0), [("HV0", follower)], dt_s=0.1, horizon=30,
                     initial=x0[None])
    assert trace.names == ("HV0",)
    assert np.allclose(trace.gap_m[:, 0], 5.0 + 1.2 * 20.0, atol=1e-6)
    assert np.allclose(trace.speed_mps[:, 0], 20.0, atol=1e-7)
    assert trace.human_status_ok.all()
    assert not trace.fallback_by.any()
    with pytest.raises(KeyError, match="no vehicle 'AV'"):
        _ = trace.av_step_s


def test_steps_caps_the_run_but_keeps_the_preview_of_the_whole_profile() -> None:
    """A capped replay sees the leader's real future past the cap, not a padded one."""
    lead = np.r_[np.full(40, 15.0), np.full(40, 5.0)]
    params = HumanParams(speed_limit_mps=15.0)
    x0 = HumanFollower(HumanPlanner(params)).equilibrium_state(15.0)[None]
    capped = run_loop(lead, [("HV0", HumanFollower(HumanPlanner(params)))], dt_s=0.1,
                      horizon=30, initial=x0, steps=20)
    full = run_loop(lead, [("HV0", HumanFollower(HumanPlanner(params)))], dt_s=0.1,
                    horizon=30, initial=x0)
    assert capped.n_steps == 20
    assert np.array_equal(capped.gap_m[:, 0], full.gap_m[:21, 0])
    assert capped.speed_mps[-1, 0] < 15.0 - 1e-3   # it already brakes for the slower leader


def test_a_plan_reports_its_cpu_time_beside_its_wall_time() -> None:
    """The AV's per-step thread CPU time (time.thread_time) is measured and never exceeds
    the step's wall time; the IDM vehicles, which measure nothing, stay NaN. A thread that
    sleeps inside the step (as if preempted) adds to the wall time only."""
    import time

    from socialav.controllers import DEFAULT_HUMAN_WEIGHTS, StackelbergController

    class Preempted(StackelbergController):
        def _plan(self, *args, **kwargs):  # type: ignore[no-untyped-def]
            time.sleep(0.02 if self.plans == 5 else 0.0)
            return super()._plan(*args, **kwargs)

    lead = np.r_[np.full(20, 12.0), np.linspace(12.0, 6.0, 20)]
    av = Preempted(weights=DEFAULT_HUMAN_WEIGHTS, svo=np.pi / 4, tau_h=1.0, speed_limit=15.0)
    tr = simulate(lead, av, HumanPlanner(av.human_params, av.model), IDMParams())
    wall, cpu = tr.av_step_s, tr.av_step_cpu_s
    assert np.all(np.isfinite(cpu)) and np.all(cpu > 0)
    assert np.all(cpu <= wall + 1e-4)
    assert wall[5] >= 0.02 and cpu[5] < 0.015
    assert np.all(np.isnan(tr.step_cpu_s[:, tr.column("HV1")]))
