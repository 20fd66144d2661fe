"""The AV behind a human that drives faster than the AV's believed speed bound v_max (issue
25): the bound is relaxed to what is observed (``controllers.bilevel.relaxation``), so the
predicted best response stays the exact QP response of a consistent model instead of the
braking that restores the violated speed rows at once (-48 m/s^2 at 0.5 m/s over a 20 m/s
bound)."""

from __future__ import annotations

import numpy as np
import pytest
from socialav.controllers import (
    DEFAULT_HUMAN_WEIGHTS,
    HumanModel,
    HumanParams,
    HumanPlanner,
    IDMParams,
    StackelbergController,
    StackelbergSettings,
)
from socialav.controllers.loop import platoon, run_loop
from threadpoolctl import threadpool_limits

N = 30
V_L = 20.0
AV = np.array([25.0, 18.0, 0.0])
PV = np.full(N, 18.0)


def test_the_believed_bound_follows_a_faster_human_by_the_documented_rule() -> None:
    """v_max 20 m/s believed. 19.9 m/s keeps it; 20.5 m/s (accel 0) takes it to 21.0 (its
    coasting speed 20.5 + the 0.1 m/s margin, rounded up to 0.5 m/s); 21.0 m/s, at that
    bound, keeps it; 21.2 m/s at 0.8 m/s^2 takes it to 22.0 (21.2 + 0.8 x rho 0.45 + 0.1 =
    21.66); a slower human never lowers it; 23 m/s to 23.5. The desired speed of f_ds and
    C_c stays 20 m/s (pinned: the paper's structure tied it to the bound); reset restores
    the believed model."""
    ctrl = StackelbergController.from_human(HumanModel(), np.pi / 4, V_L)
    for speed, accel, expect in ((19.9, 0.0, 20.0), (20.5, 0.0, 21.0), (21.0, 0.8, 21.0),
                                 (21.2, 0.8, 22.0), (15.0, 0.0, 22.0), (23.0, 0.0, 23.5)):
        plan = ctrl.plan(AV, np.array([40.0, speed, accel]), PV)
        assert ctrl.human_params.speed_limit_mps == pytest.approx(expect), speed
        assert ctrl.human_params.desired_speed == V_L
        assert plan.status == "solved" and plan.br_error <= 1e-6, speed
    assert ctrl.stats.speed_relaxations == 3 and ctrl.stats.relaxations == 0
    ctrl.reset()
    assert ctrl.human_params == ctrl.believed_params
    assert ctrl.human_params.speed_limit_mps == V_L and ctrl.stats.speed_relaxations == 0


@pytest.mark.parametrize("relax", [True, False])
def test_a_human_over_the_bound_is_not_predicted_to_brake_absurdly(relax: bool) -> None:
    """At 0.5 m/s over the believed bound the believed model's best response commands -48
    m/s^2 (measured with ``relax_speed_bound=False``); relaxed, the human brakes as the
    model does 2 m/s over its desired speed, |u_H[0]| < 10 m/s^2."""
    ctrl = StackelbergController.from_human(
        HumanModel(), np.pi / 4, V_L, settings=StackelbergSettings(relax_speed_bound=relax))
    plan = ctrl.plan(AV, np.array([40.0, 20.5, 0.0]), PV)
    assert plan.status == "solved"
    if relax:
        assert abs(plan.u_human[0]) < 10.0
    else:
        assert plan.u_human[0] < -40.0


def _closing_up(relax: bool) -> tuple[np.ndarray, StackelbergController]:
    """30 s at a constant PV speed v_L: HV0, a QP human with bound and desired speed 25 m/s,
    starts 80 m behind the AV at v_L and closes up faster than the AV believes it can."""
    pv = np.full(301, V_L)
    ctrl = StackelbergController.from_human(
        HumanModel(), np.pi / 4, V_L, settings=StackelbergSettings(relax_speed_bound=relax))
    hv0 = HumanPlanner(HumanParams(DEFAULT_HUMAN_WEIGHTS, 1.0, 5.0, 25.0,
                                   desired_speed_mps=25.0), ctrl.model)
    initial = np.array([[25.0, V_L, 0.0], [80.0, V_L, 0.0], *[[40.0, V_L, 0.0]] * 3])
    with threadpool_limits(1):
        tr = run_loop(pv, platoon(ctrl, hv0, IDMParams(desired_speed_mps=V_L)), dt_s=0.1,
                      horizon=N, initial=initial)
    assert tr.speed_mps[:, 1].max() > V_L + 0.5          # it does drive over the bound
    assert np.all(tr.gap_m > 0)
    return tr.prediction_error[np.isfinite(tr.prediction_error)], ctrl


def test_behind_a_faster_human_the_prediction_stays_bounded() -> None:
    """Relaxed, the AV's prediction of u_H[0] is off by the desired-speed mismatch only
    (about 1.6 m/s^2: the human wants 25 m/s, the AV believes 20); without the relaxation
    by a median of about 120 m/s^2 (measured)."""
    err, ctrl = _closing_up(relax=True)
    assert np.median(err) < 2.0 and err.max() < 5.0
    assert ctrl.stats.speed_relaxations >= 1
    assert ctrl.human_params.speed_limit_mps > V_L
    err_off, _ = _closing_up(relax=False)
    assert np.median(err_off) > 50.0
