"""Hand-checked physics, the human QP against independent solves, and properties (issue 2)."""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp
from socialav.controllers import (
    DEFAULT_HUMAN_WEIGHTS,
    AVParams,
    EgoisticController,
    HumanParams,
    HumanPlanner,
    HumanWeights,
    IDMParams,
    LongitudinalModel,
    VehicleParams,
)
from socialav.controllers.features import feature_values, residuals
from socialav.controllers.idm import (
    idm_acceleration,
    idm_advance,
    idm_equilibrium_gap,
    idm_scalar_acceleration,
    idm_scalar_advance,
    idm_step,
)
from socialav.controllers.model import continuous_matrices

MODEL = LongitudinalModel()
N = MODEL.horizon


def test_zoh_matches_fine_integration_of_eq2() -> None:
    """ZOH step vs an RK45 integration of eq. 2-3 at tight tolerance (<= 1e-6)."""
    a, b, d = continuous_matrices(0.45)
    x0 = np.array([20.0, 15.0, -0.7])
    u, v_p = 1.3, 16.5
    sol = solve_ivp(lambda _t, x: a @ x + b * u + d * v_p, (0.0, 0.1), x0, rtol=1e-12,
                    atol=1e-12)
    assert np.max(np.abs(sol.y[:, -1] - MODEL.step(x0, u, v_p))) <= 1e-6


def test_horizon_prediction_equals_repeated_steps() -> None:
    rng = np.random.default_rng(0)
    x0 = np.array([25.0, 20.0, 0.5])
    u = rng.normal(0, 1, N)
    vp = 20 + rng.normal(0, 1, N)
    x = x0.copy()
    pred = MODEL.predict(x0, u, vp)
    for k in range(N):
        x = MODEL.step(x, u[k], vp[k])
        assert np.allclose(pred[k + 1], x, atol=1e-10)


def test_car_at_constant_speed() -> None:
    """A car at 20 m/s behind a leader at 20 m/s keeps its gap; at 20 m/s vs 0 it closes 40 m
    in 2 s (paper eq. 2: d' = v_P - v)."""
    x = np.array([50.0, 20.0, 0.0])
    for _ in range(20):
        x = MODEL.step(x, 0.0, 20.0)
    assert x == pytest.approx([50.0, 20.0, 0.0], abs=1e-9)
    x = np.array([50.0, 20.0, 0.0])
    for _ in range(20):
        x = MODEL.step(x, 0.0, 0.0)
    assert x[0] == pytest.approx(10.0, abs=1e-9)


def test_lag_inversion_recovers_inputs() -> None:
    u = np.linspace(-2, 2, N)
    states = MODEL.predict(np.array([30.0, 10.0, 0.2]), u, np.full(N, 10.0))
    assert np.allclose(MODEL.inputs_from_accelerations(states[:, 2]), u, atol=1e-10)


def test_idm_equilibrium_gap_gives_zero_acceleration() -> None:
    p = IDMParams(desired_speed_mps=30.0)
    for v in (0.0, 5.0, 15.0, 25.0):
        s = idm_equilibrium_gap(p, v)
        assert idm_acceleration(p, s, v, v) == pytest.approx(0.0, abs=1e-12)
    # at v = 0 the equilibrium gap is the standstill gap s0 (Table I: 3 m)
    assert idm_equilibrium_gap(p, 0.0) == pytest.approx(3.0)
    # free road: a = a_max (1 - (v/v_s)^4)
    assert idm_acceleration(p, 1e6, 15.0, 15.0) == pytest.approx(2.0 * (1 - 0.5**4), rel=1e-6)


def test_the_scalar_idm_is_the_array_idm() -> None:
    """The loop's one-vehicle IDM (floats) against the array form, stops included."""
    p = IDMParams(desired_speed_mps=25.0)
    rng = np.random.default_rng(0)
    gap = rng.uniform(0.5, 80.0, 400)
    v = rng.uniform(0.0, 30.0, 400)
    lead = rng.uniform(0.0, 30.0, 400)
    acc = idm_acceleration(p, gap, v, lead)
    g1, v1, a1 = idm_advance(gap, v, acc, lead, 0.1)
    stops = 0
    for i in range(400):
        a_i = idm_scalar_acceleration(p, gap[i], v[i], lead[i])
        assert a_i == pytest.approx(acc[i], abs=1e-12)
        out = idm_scalar_advance(gap[i], v[i], a_i, lead[i], 0.1)
        assert out == pytest.approx((g1[i], v1[i], a1[i]), abs=1e-12)
        stops += out[1] == 0.0
    assert stops > 10            # the stop-within-the-step rule is exercised


def test_idm_step_never_reverses() -> None:
    p = IDMParams(desired_speed_mps=30.0)
    # too close to a stopped leader: IDM asks for about -23 m/s^2, the car stops exactly
    gap, v, acc = idm_step(p, np.array([1.0]), np.array([0.5]), np.array([0.0]), 0.1)
    assert v[0] == 0.0
    assert acc[0] == pytest.approx(-5.0)
    assert gap[0] == pytest.approx(1.0 - 0.5**2 / (2 * 22.99), abs=2e-3)


@pytest.mark.parametrize("bad", [
    dict(acceleration=0.0, desired_speed=1, relative_speed=1, relative_distance=1),
    dict(acceleration=1, desired_speed=-1, relative_speed=1, relative_distance=1),
    dict(acceleration=1, desired_speed=1, relative_speed=float("nan"), relative_distance=1),
])
def test_weights_reject_nonpositive(bad: dict) -> None:
    with pytest.raises(ValueError, match="HumanWeights"):
        HumanWeights(**bad)


def test_records_reject_bad_values() -> None:
    with pytest.raises(ValueError, match="rho_s"):
        VehicleParams(rho_s=-1.0)
    with pytest.raises(ValueError, match="gap_min_m"):
        AVParams(gap_min_m=50.0)
    with pytest.raises(ValueError, match="tau_h_s"):
        HumanParams(tau_h_s=0.0)


def _reference_human(params: HumanParams, x0: np.ndarray, lead: np.ndarray) -> np.ndarray:
    """Eq. 19 written independently in state-space form (states as variables), Clarabel."""
    m = MODEL
    x = cp.Variable((N + 1, 3))
    u = cp.Variable(N)
    cons = [x[0] == x0]
    for k in range(N):
        cons.append(x[k + 1] == m.A @ x[k] + m.B * u[k] + m.D * lead[k])
    w = params.weights
    d, v, a = x[1:, 0], x[1:, 1], x[1:, 2]
    cost = (w.acceleration * cp.sum_squares(a)
            + w.desired_speed * cp.sum_squares(params.speed_limit_mps - v)
            + w.relative_speed * cp.sum_squares(lead[1:] - v)
            + w.relative_distance * cp.sum(cp.abs(v * params.tau_h_s + params.standstill_gap_m
                                                  - d)))
    cons += [d >= params.standstill_gap_m, v >= 0, v <= params.speed_limit_mps]
    cp.Problem(cp.Minimize(cost), cons).solve(solver=cp.CLARABEL, tol_gap_abs=1e-10,
                                              tol_gap_rel=1e-10, tol_feas=1e-10)
    return np.asarray(u.value)


CASES = [
    (np.array([30.0, 20.0, 0.0]), np.r_[np.full(11, 20.0), np.full(20, 15.0)]),
    (np.array([12.0, 8.0, 0.5]), np.linspace(8.0, 12.0, N + 1)),
    (np.array([40.0, 25.0, -0.5]), np.full(N + 1, 29.0)),
]


@pytest.mark.parametrize("backend", ["daqp", "osqp", "cvxpy"])
@pytest.mark.parametrize("case", range(len(CASES)))
def test_human_qp_against_independent_solve(backend: str, case: int) -> None:
    params = HumanParams(speed_limit_mps=30.0)
    x0, lead = CASES[case]
    plan = HumanPlanner(params, backend=backend).plan(x0, lead)  # type: ignore[arg-type]
    assert plan.status == "solved"
    ref = _reference_human(params, x0, lead)
    assert np.max(np.abs(plan.u - ref)) <= 1e-4
    if backend != "cvxpy":
        assert plan.kkt_residual <= 1e-6


def test_human_cost_uses_the_one_feature_definition() -> None:
    params = HumanParams(speed_limit_mps=30.0)
    x0, lead = CASES[0]
    plan = HumanPlanner(params).plan(x0, lead)
    f = feature_values(residuals(plan.states[1:], lead[1:], params.tau_h_s, 30.0, 5.0))
    assert plan.cost == pytest.approx(float(np.sum(f @ params.weights.as_array())), rel=1e-7)


state = st.tuples(st.floats(6.0, 60.0), st.floats(0.0, 29.0), st.floats(-2.0, 2.0))


@settings(max_examples=40, deadline=None, derandomize=True)
@given(state, st.floats(0.0, 29.0), st.floats(-0.3, 0.3))
def test_human_plan_respects_constraints(x0: tuple, lead0: float, slope: float) -> None:
    """Property: the best response never has negative speed, stays under v_max and at d >= d_s
    (when the gap constraint is satisfiable, i.e. the status is 'solved')."""
    params = HumanParams(weights=DEFAULT_HUMAN_WEIGHTS, speed_limit_mps=30.0)
    lead = np.clip(lead0 + slope * np.arange(N + 1), 0.0, 30.0)
    plan = HumanPlanner(params).plan(np.array(x0), lead)
    assert plan.status in ("solved", "solved-soft")
    assert np.all(plan.states[1:, 1] >= -1e-6)
    assert np.all(plan.states[1:, 1] <= 30.0 + 1e-6)
    if plan.status == "solved":
        assert np.all(plan.states[1:, 0] >= 5.0 - 1e-6)


@settings(max_examples=40, deadline=None, derandomize=True)
@given(state, st.floats(0.0, 29.0), st.floats(-0.3, 0.3))
def test_egoistic_plan_respects_bounds(x0: tuple, pv0: float, slope: float) -> None:
    """Property: inputs within [-4, 4]; state bounds of eq. 20 hold unless softened."""
    ctrl = EgoisticController(v_max_mps=30.0)
    pv = np.clip(pv0 + slope * np.arange(N), 0.0, 30.0)
    plan = ctrl.plan(np.array(x0), None, pv)
    assert np.all(np.abs(plan.u_av) <= 4.0 + 1e-9)
    if plan.fallback == "":
        assert ctrl.qp.violation(np.array(x0), pv, plan.u_av) <= 1e-6
