"""The human driver's planner: the IRL-cost MPC of eq. 19 as a convex QP.

    min_u  sum_{k=1..N} w_a f_a + w_ds f_ds + w_rs f_rs + w_rd f_rd      (features.py)
    s.t.   x_H[k+1] = A x_H[k] + B u[k] + D v_AV[k]                      (model.py)
           d_H[k] >= d_s,  v_min <= v_H[k] <= v_max,  k = 1..N

The |.| of f_rd is exact through a slack s >= |r_rd|. The problem is condensed onto
z = [u (N), s (N)]: P and A are fixed, q and the bounds are affine in (x_H[0], v_AV), so the
solver is set up once and re-solved each step with new vectors. The same data drive a raw OSQP
backend (fast) and a cvxpy backend built once with Parameters (DPP).
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from typing import Literal

import cvxpy as cp
import numpy as np

from . import qp
from .features import (
    ABS_FEATURE,
    SQUARED,
    residual_jacobians,
    residual_matrix,
    residual_offsets,
)
from .model import LongitudinalModel
from .params import HumanParams


@dataclass(frozen=True)
class HumanPlan:
    """A best response: inputs u (N,), states (N+1, 3) with row 0 the current state.

    ``status`` is "solved", "solved-soft" (the gap constraint had to be softened), or the
    solver's failure status."""

    u: np.ndarray
    states: np.ndarray
    status: str
    solve_time_s: float
    iterations: int
    cost: float
    kkt_residual: float = float("nan")
    duals: np.ndarray | None = field(default=None, repr=False)  # (4N,) OSQP sign convention


@dataclass(frozen=True)
class KKTCheck:
    """The KKT conditions of the full human QP (eq. 19, z = [u, s]) at a given primal-dual
    pair: z with s = |r_rd|, duals y (4N, OSQP convention), the QP's q, lo, hi for the
    (clamped) lead speeds, A z, the stationarity residual P z + q + A'y (2N,), and
    ``residual``, the inf-norm of all four conditions (as ``qp.kkt_residual``; a multiplier
    on an infinite bound counts as a sign violation, not as infinite complementarity)."""

    x0: np.ndarray
    lead: np.ndarray
    z: np.ndarray
    y: np.ndarray
    q: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    az: np.ndarray
    stationarity: np.ndarray
    residual: float
    constant_cost: float = float("nan")     # the cost's constant (HumanQP.vectors_and_constant)

    @property
    def scale(self) -> float:
        """1 + max |q|: the scale of the residual tolerances (as ``qp.polish``)."""
        return 1.0 + float(np.abs(self.q).max(initial=0.0))


@dataclass(frozen=True)
class HumanRows:
    """Layout of the human QP for horizon N: the 4N rows of A (and of the bounds and duals)
    and the 2N columns of z = [u, s]."""

    horizon: int

    @property
    def slack_up(self) -> slice:
        """s >= r_rd at k = 1..N."""
        return slice(0, self.horizon)

    @property
    def slack_dn(self) -> slice:
        """s >= -r_rd at k = 1..N."""
        return slice(self.horizon, 2 * self.horizon)

    @property
    def slacks(self) -> slice:
        """Both slack rows: slack_up then slack_dn."""
        return slice(0, 2 * self.horizon)

    @property
    def gap(self) -> slice:
        """d_H >= d_s at k = 1..N."""
        return slice(2 * self.horizon, 3 * self.horizon)

    @property
    def speed(self) -> slice:
        """v_min <= v_H <= v_max at k = 1..N."""
        return slice(3 * self.horizon, 4 * self.horizon)

    @property
    def count(self) -> int:
        return 4 * self.horizon

    @property
    def z_u(self) -> slice:
        """The inputs u in z."""
        return slice(0, self.horizon)

    @property
    def z_s(self) -> slice:
        """The |.| slacks s in z."""
        return slice(self.horizon, 2 * self.horizon)


@dataclass(frozen=True)
class HumanQP:
    """Condensed data of eq. 19 for one (model, params): fixed P, A and affine q, l, u.

    Rows of A and columns of z as in ``HumanRows``: slack above r_rd, slack above -r_rd,
    gap >= d_s, v_min <= v <= v_max; z = [u, s].
    """

    model: LongitudinalModel
    params: HumanParams
    P: np.ndarray = field(init=False, repr=False)
    A: np.ndarray = field(init=False, repr=False)
    R: np.ndarray = field(init=False, repr=False)
    # q's u-part is 2 sum_j w_j R_j' c_j over the squared features: one product with this
    # stack [2 w_j R_j] (rows: feature j, step k) and c's squared rows flattened
    _q_stack: np.ndarray = field(init=False, repr=False)
    _e: np.ndarray = field(init=False, repr=False)       # residual_matrix(tau_H)
    # ``vectors_and_constant`` as one product: [q (2N); lo (4N); the speed rows' hi (N); c's
    # squared rows (3N)] = _affine @ [x0; lead (N+1); 1], and w_j repeated over c's rows
    _affine: np.ndarray = field(init=False, repr=False)
    _w_sq: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        n = self.model.horizon
        rows = HumanRows(n)
        u, s = rows.z_u, rows.z_s
        gd, gv, ga = (self.model.selector(c)[1] for c in range(3))
        r = residual_jacobians((gd, gv, ga), self.params.tau_h_s)   # R[j] = d r_j / d u
        w = self.params.weights.as_array()
        p = np.zeros((2 * n, 2 * n))
        for j in np.flatnonzero(SQUARED):
            p[u, u] += 2.0 * w[j] * r[j].T @ r[j]
        eye = np.eye(n)
        a = np.zeros((rows.count, 2 * n))
        a[rows.slack_up, u] = -r[ABS_FEATURE]
        a[rows.slack_up, s] = eye
        a[rows.slack_dn, u] = r[ABS_FEATURE]
        a[rows.slack_dn, s] = eye
        a[rows.gap, u] = gd
        a[rows.speed, u] = gv
        sq = np.flatnonzero(SQUARED)
        q_stack = np.concatenate([2.0 * w[j] * r[j] for j in sq])
        for name, value in (("P", p), ("A", a), ("R", r), ("_q_stack", q_stack),
                            ("_e", residual_matrix(self.params.tau_h_s))):
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        # the stack is affine in [x0 (3); lead (N+1); 1]: its matrix from the direct form at
        # the unit vectors (exact up to rounding)
        base = self._stack_direct(np.zeros(3), np.zeros(n + 1))
        cols = [self._stack_direct(e[:3], e[3:]) - base for e in np.eye(n + 4)]
        affine = np.column_stack(cols + [base])
        affine.setflags(write=False)
        object.__setattr__(self, "_affine", affine)
        w_sq = np.repeat(w[SQUARED], n)
        w_sq.setflags(write=False)
        object.__setattr__(self, "_w_sq", w_sq)

    @property
    def horizon(self) -> int:
        return self.model.horizon

    @property
    def rows(self) -> HumanRows:
        return HumanRows(self.horizon)

    def free_response(self, x0: np.ndarray, lead_speed: np.ndarray) -> np.ndarray:
        """States x_H[1..N] (N, 3) with u = 0, for v_P = lead_speed[0..N-1]."""
        n = self.horizon
        flat = self.model.Phi @ x0 + self.model.Lam @ lead_speed[:n]
        return flat.reshape(n, 3)

    def residual_constants(self, x0: np.ndarray, lead_speed: np.ndarray,
                           free: np.ndarray | None = None) -> np.ndarray:
        """c (4, N): the residuals at u = 0; r_j = R[j] u + c[j] (``free``: the free
        response, if already known)."""
        p = self.params
        if free is None:
            free = self.free_response(x0, lead_speed)
        off = residual_offsets(lead_speed[1:], p.speed_limit_mps, p.standstill_gap_m)
        return (free @ self._e.T + off).T

    def vectors(self, x0: np.ndarray, lead_speed: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q, l, u for the human state x0 and the AV speeds lead_speed = v_AV[0..N] (N+1,)."""
        q, lo, hi, _ = self.vectors_and_constant(x0, lead_speed)
        return q, lo, hi

    def vectors_and_constant(self, x0: np.ndarray, lead_speed: np.ndarray
                             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """``vectors`` and the cost's constant term (sum_j w_j c_j'c_j over the squared
        features, ``residual_constants``), all affine in (x0, lead_speed) but the constant:
        one matrix-vector product (the direct form, ``_stack_direct``, took 4x as long)."""
        n = self.horizon
        if lead_speed.shape != (n + 1,):
            raise ValueError(f"lead_speed must have shape ({n + 1},), got {lead_speed.shape}")
        v = self._affine @ np.concatenate([x0, lead_speed, [1.0]])
        hi = np.full(4 * n, np.inf)
        hi[3 * n:] = v[6 * n:7 * n]
        c_sq = v[7 * n:]
        return v[:2 * n], v[2 * n:6 * n], hi, float(self._w_sq @ (c_sq * c_sq))

    def _stack_direct(self, x0: np.ndarray, lead_speed: np.ndarray) -> np.ndarray:
        """[q (2N); lo (4N); the speed rows' hi (N); c's squared rows flattened (3N)] from
        the free response (the definition ``_affine`` is built from)."""
        n = self.horizon
        rows = self.rows
        p = self.params
        w = p.weights.as_array()
        free = self.free_response(x0, lead_speed)
        c = self.residual_constants(x0, lead_speed, free)
        q = np.empty(2 * n)
        q[rows.z_u] = self._q_stack.T @ c[SQUARED].ravel()
        q[rows.z_s] = w[ABS_FEATURE]
        lo = np.empty(rows.count)
        lo[rows.slack_up] = c[ABS_FEATURE]
        lo[rows.slack_dn] = -c[ABS_FEATURE]
        lo[rows.gap] = p.standstill_gap_m - free[:, 0]
        lo[rows.speed] = p.v_min_mps - free[:, 1]
        hi_speed = p.speed_limit_mps - free[:, 1]
        return np.concatenate([q, lo, hi_speed, c[SQUARED].ravel()])


Backend = Literal["daqp", "osqp", "cvxpy"]
# Curvature on the |.| slack so DAQP's Hessian is positive definite. It adds only
# SLACK_CURVATURE * r_rd^2 to the cost (the slack sits on |r_rd| either way), which moves u_H by
# about 1e-9 m/s^2 here; the solution is then polished exactly (curvature 0) on DAQP's active
# set when that set passes the feasibility checks. If DAQP fails at this curvature (it can on
# degenerate standstill steps), it is retried at SLACK_CURVATURE_RETRY.
SLACK_CURVATURE = 1e-6
SLACK_CURVATURE_RETRY = 1e-6
# The screen's slack curvature (HumanPlanner.screen, no polish): ten times SLACK_CURVATURE,
# which makes DAQP 2-4x faster on highway states (1.8 -> 0.5 ms) and moves u_H by about
# 1e-7 m/s^2 there, nothing for a screen that compares costs to 1e-6 relative.
SCREEN_CURVATURE = 1e-5
SOFT_GAP_WEIGHT = 1e4
# DAQP's primal tolerance for the human QP. Its default (1e-6 m) is too loose here: with the gap
# row active at k = 1, u_H[0] enters d_H[1] with a coefficient of about 3.5e-4, so a 1e-6 m
# violation moves u_H[0] by about 3e-3 m/s^2.
PRIMAL_TOL = 1e-10


class HumanPlanner:
    """The human's MPC (eq. 19), built once and re-solved each step.

    ``plan(human_state, lead_speed)`` takes the human's state [d, v, a] and the speed of the
    vehicle ahead over the horizon, v_AV[0..N] (N+1 values: v_AV[0] now, the rest the AV's
    plan). ``backend="daqp"`` (default) solves the condensed QP with the dual active-set solver
    DAQP (exact, and fast on the degenerate standstill steps where ADMM's tail is long);
    ``"osqp"`` drives OSQP directly (Clarabel when OSQP hits its iteration cap); ``"cvxpy"``
    solves the same problem through cvxpy Parameters (DPP) with OSQP. Both OSQP paths return
    duals (OSQP's sign convention) and are polished exactly on their active set, so every
    backend's certificate is an exact best response with its active pattern.
    """

    def __init__(self, params: HumanParams, model: LongitudinalModel | None = None,
                 backend: Backend = "daqp") -> None:
        if backend not in ("daqp", "osqp", "cvxpy"):
            raise ValueError(f"backend must be 'daqp', 'osqp' or 'cvxpy', got {backend!r}")
        self.model = model if model is not None else LongitudinalModel()
        self.params = params
        self.qp = HumanQP(self.model, params)
        self.backend = backend
        n = self.model.horizon
        q0, lo0, hi0 = self.qp.vectors(np.array([20.0, 10.0, 0.0]), np.full(n + 1, 10.0))
        self._h_dense = self.qp.P + np.diag(np.r_[np.zeros(n), np.full(n, SLACK_CURVATURE)])
        self._a_dense = np.array(self.qp.A)        # writable copy for DAQP
        self._h_retry = self.qp.P + np.diag(np.r_[np.zeros(n), np.full(n, SLACK_CURVATURE_RETRY)])
        self._h_screen = self.qp.P + np.diag(np.r_[np.zeros(n), np.full(n, SCREEN_CURVATURE)])
        # DAQP's workspaces of the two problems solved every step (qp.DaqpWorkspace)
        self._daqp_plan = qp.DaqpWorkspace(self._h_dense, self._a_dense, PRIMAL_TOL)
        self._daqp_screen = qp.DaqpWorkspace(self._h_screen, self._a_dense, PRIMAL_TOL)
        self._solver: qp.QPSolver | None = None
        if backend == "osqp":
            # tight tolerances so the exact polish finds the active set (the certificate)
            self._solver = qp.QPSolver(self.qp.P, self.qp.A, q0, lo0, hi0, max_iter=20000,
                                       eps_abs=1e-8, eps_rel=1e-8)
        self._cvx_problem: cp.Problem | None = None
        self._cvx_cold = False
        if backend == "cvxpy":
            self._build_cvxpy()

    def reset(self) -> None:
        """Forget the warm starts: DAQP's last working sets, OSQP's and cvxpy's iterates."""
        self._daqp_plan.reset()
        self._daqp_screen.reset()
        if self._solver is not None:
            self._solver.reset()
        self._cvx_cold = True

    def _build_cvxpy(self) -> None:
        n = self.model.horizon
        rows = self.qp.rows
        z = cp.Variable(2 * n)
        self._q_par = cp.Parameter(2 * n)
        self._lo_par = cp.Parameter(rows.count)
        self._hi_par = cp.Parameter(2 * n)  # finite upper bounds only: the speed rows
        p_half = np.linalg.cholesky(self.qp.P[rows.z_u, rows.z_u] + 1e-12 * np.eye(n)).T
        a = self.qp.A
        objective = cp.Minimize(0.5 * cp.sum_squares(p_half @ z[rows.z_u]) + self._q_par @ z)
        constraints = [a @ z >= self._lo_par, a[rows.speed] @ z <= self._hi_par[n:]]
        self._z = z
        self._cvx_problem = cp.Problem(objective, constraints)

    def _solve_soft(self, q: np.ndarray, lo: np.ndarray, hi: np.ndarray
                    ) -> tuple[np.ndarray, str, int]:
        """Fallback when the hard problem is infeasible (e.g. the gap already a hair below d_s
        behind a stopped AV): the gap rows d_H >= d_s become DAQP soft constraints.
        Returns z and status "solved-soft"."""
        rows = self.qp.rows
        soft = np.zeros(rows.count, dtype=bool)
        soft[rows.gap] = True
        res = qp.solve_dense(self._h_dense, q, self._a_dense, lo, hi, soft_rows=soft)
        ok = res.ok or res.status == qp.SOFT_OPTIMAL
        return res.x, ("solved-soft" if ok else res.status), res.iterations

    def check_kkt(self, human_state: np.ndarray, lead_speed: np.ndarray, u: np.ndarray,
                  duals: np.ndarray) -> KKTCheck:
        """The KKT conditions of the full QP (real P, A, q, l, u; the |.| slack s = |r_rd|)
        at inputs u (N,) and duals (4N,): stationarity, primal feasibility of every row, dual
        sign and complementarity. For this convex QP with a unique u_H, a pair that meets
        them (within rounding) is its optimum: a certificate without a re-solve."""
        x0 = np.asarray(human_state, dtype=float).reshape(3)
        lead = np.maximum(np.asarray(lead_speed, dtype=float), 0.0)   # as plan()
        q, lo, hi, constant = self.qp.vectors_and_constant(x0, lead)
        n = self.model.horizon
        z = np.concatenate([u, np.abs(self.qp.R[ABS_FEATURE] @ u + lo[:n])])
        a, y = self.qp.A, duals
        az = a @ z
        stat = self.qp.P @ z + q + a.T @ y
        # every lower bound is finite, the upper ones only on the speed rows (3N on;
        # vectors_and_constant): a multiplier y > 0 elsewhere is a sign violation, and
        # complementarity is checked on y < 0 at lo and y > 0 at the speed rows' hi
        sp = slice(3 * n, 4 * n)
        az_sp, y_sp = az[sp], y[sp]
        primal = max(float((lo - az).max()), float((az_sp - hi[sp]).max()), 0.0)
        sign = max(float(y[:3 * n].max()), 0.0)
        comp = max(float(np.abs(np.minimum(y, 0.0) * (az - lo)).max()),
                   float(np.abs(np.maximum(y_sp, 0.0) * (hi[sp] - az_sp)).max()))
        residual = max(float(np.abs(stat).max()), primal, sign, comp)
        if not np.isfinite(residual):       # NaN never certifies
            residual = float("inf")
        return KKTCheck(x0=x0, lead=lead, z=z, y=y, q=q, lo=lo, hi=hi, az=az,
                        stationarity=stat, residual=residual, constant_cost=constant)

    def plan_at(self, check: KKTCheck, u: np.ndarray, elapsed_s: float) -> HumanPlan:
        """The HumanPlan of inputs u whose KKT conditions ``check`` verified (status "solved",
        its duals and residual; no solver iterations)."""
        n = self.model.horizon
        rows = self.qp.rows
        z = np.concatenate([u, np.abs(self.qp.R[ABS_FEATURE] @ u + check.lo[rows.slack_up])])
        cost = float(0.5 * z @ self.qp.P @ z + check.q @ z + check.constant_cost)
        return HumanPlan(u=u.copy(), states=self.model.predict(check.x0, u, check.lead[:n]),
                         status="solved", solve_time_s=elapsed_s, iterations=0, cost=cost,
                         kkt_residual=check.residual, duals=check.y)

    def screen(self, human_state: np.ndarray, lead_speed: np.ndarray,
               active_guess: np.ndarray | None = None) -> HumanPlan:
        """A best response good enough to screen with, not to certify: with DAQP, its answer
        on the problem with slack curvature SCREEN_CURVATURE, without the exact polish (u_H
        within about 1e-7 m/s^2 of the optimum), duals included, ``kkt_residual`` NaN; where
        DAQP fails, and with the other backends, ``plan``."""
        if self.backend != "daqp":
            return self.plan(human_state, lead_speed, active_guess)
        t0 = time.perf_counter()
        x0 = np.asarray(human_state, dtype=float).reshape(3)
        n = self.model.horizon
        lead = np.maximum(np.asarray(lead_speed, dtype=float), 0.0)
        q, lo, hi, constant = self.qp.vectors_and_constant(x0, lead)
        res = self._daqp(self._daqp_screen, q, lo, hi, active_guess)
        if not res.ok:
            return self.plan(human_state, lead_speed)
        z = res.x
        u = z[self.qp.rows.z_u]
        cost = float(0.5 * z @ self.qp.P @ z + q @ z + constant)
        return HumanPlan(u=u.copy(), states=self.model.predict(x0, u, lead[:n]),
                         status="solved", solve_time_s=time.perf_counter() - t0,
                         iterations=res.iterations, cost=cost, duals=res.y)

    def _daqp(self, ws: qp.DaqpWorkspace, q: np.ndarray, lo: np.ndarray, hi: np.ndarray,
              active_guess: np.ndarray | None) -> qp.QPResult:
        """DAQP in its workspace from ``active_guess`` (a warm start; without it, from the
        last solve's working set), repeated cold when that fails."""
        res = ws.solve(q, lo, hi, active_guess)
        if not res.ok:
            res = ws.solve(q, lo, hi)       # cold: a failed solve resets the workspace
        return res

    def plan(self, human_state: np.ndarray, lead_speed: np.ndarray,
             active_guess: np.ndarray | None = None) -> HumanPlan:
        """The best response to lead_speed = v_AV[0..N]. ``active_guess`` (DAQP backend only;
        per row of ``HumanRows``: -1 lower, +1 upper, 0 inactive) starts DAQP's working set
        there; DAQP still iterates to its own certified optimum, and a failed warm solve is
        repeated cold."""
        x0 = np.asarray(human_state, dtype=float).reshape(3)
        n = self.model.horizon
        lead = np.asarray(lead_speed, dtype=float)
        if lead.shape != (n + 1,):
            raise ValueError(f"lead_speed must have N+1 = {n + 1} values, got {lead.shape}")
        # A plan's soft speed bound can dip a hair below zero; a vehicle ahead never reverses.
        lead = np.maximum(lead, 0.0)
        t0 = time.perf_counter()
        q, lo, hi, constant = self.qp.vectors_and_constant(x0, lead)
        if self.backend != "cvxpy":
            if self._solver is not None:
                res, _ = self._solver.solve(q, lo, hi)
                if res.ok:      # exact on OSQP's active set (as the DAQP path below)
                    res = qp.polish(self.qp.P, q, self.qp.A, lo, hi, res) or res
            else:
                res = self._daqp(self._daqp_plan, q, lo, hi, active_guess)
                if not res.ok:
                    res = qp.solve_dense(self._h_retry, q, self._a_dense, lo, hi,
                                         primal_tol=PRIMAL_TOL)
                if not res.ok:
                    res = qp.solve_dense(self._h_retry, q, self._a_dense, lo, hi)
                if res.ok:
                    res = qp.polish(self.qp.P, q, self.qp.A, lo, hi, res) or res
            z, y, status, iters = res.x, res.y, res.status, res.iterations
            if not res.ok:
                z, status, iters = self._solve_soft(q, lo, hi)
                y = np.full(self.qp.rows.count, np.nan)
        else:
            assert self._cvx_problem is not None
            self._q_par.value = q
            self._lo_par.value = lo
            self._hi_par.value = np.concatenate([np.zeros(n), hi[self.qp.rows.speed]])
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)  # "may be inaccurate": polished
                self._cvx_problem.solve(solver=cp.OSQP, warm_start=not self._cvx_cold,
                                        eps_abs=1e-7, eps_rel=1e-7, polishing=True,
                                        max_iter=20000)
            self._cvx_cold = False
            status = str(self._cvx_problem.status)
            status = "solved" if status == "optimal" else status
            z = np.asarray(self._z.value, dtype=float) if self._z.value is not None else \
                np.full(2 * n, np.nan)
            y = np.full(self.qp.rows.count, np.nan)
            iters = int(self._cvx_problem.solver_stats.num_iters or 0)
            lower, upper = self._cvx_problem.constraints
            if self._z.value is not None and lower.dual_value is not None:
                # OSQP's sign convention (y < 0 on an active lower bound), then exact polish
                y = -np.asarray(lower.dual_value, dtype=float)
                y[self.qp.rows.speed] += np.asarray(upper.dual_value, dtype=float)
                guess = qp.QPResult(x=z, y=y, status=status, iterations=iters, polished=False)
                pol = qp.polish(self.qp.P, q, self.qp.A, lo, hi, guess)
                if pol is not None:     # exact (primal and dual feasible): solved
                    z, y, status = pol.x, pol.y, "solved"
        elapsed = time.perf_counter() - t0
        u = z[self.qp.rows.z_u]
        states = self.model.predict(x0, u, lead[:n])
        cost = float(0.5 * z @ self.qp.P @ z + q @ z + constant)
        kkt = qp.kkt_residual(self.qp.P, q, self.qp.A, lo, hi, z, y) if np.all(
            np.isfinite(y)) else float("nan")
        return HumanPlan(u=u.copy(), states=states, status=status, solve_time_s=elapsed,
                         iterations=iters, cost=cost, kkt_residual=kkt,
                         duals=y if np.all(np.isfinite(y)) else None)
