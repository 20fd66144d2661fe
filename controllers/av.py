"""The AV's own planning problem (eq. 7-10, 20) and the egoistic controller (phi = 0).

The AV's cost is the constant-time-headway tracking error
C_e = sum_{k=1..N} (d_s + tau_R v_AV[k] - d_AV[k])^2 (eq. 8-9) plus a small input
regularization (AVParams.input_weight). Its constraints (eq. 20, Table I): input bounds hard,
gap/speed/acceleration bounds soft with an exact l1 penalty (AVParams.soft_bound_weight), so the
QP is feasible even when the PV brakes harder than the AV can follow. Decision vector
z = [u (N), s_d (N), s_v (N), s_a (N)], slacks >= 0.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from . import qp
from .model import LongitudinalModel
from .params import AVParams


@dataclass(frozen=True)
class AVPlan:
    """One planning instant. Inputs (N,), states (N+1, 3) = [gap, speed, accel], row 0 now.

    ``u_human``/``human_states`` are the predicted human best response (NaN for a controller
    that does not model the human). ``br_error`` is the inf-norm difference between the
    predicted human inputs and an independent re-solve of the human's QP (NaN if not certified).
    ``fallback`` is "" when the primary method succeeded, else the rung of the ladder used.
    """

    u_av: np.ndarray
    av_states: np.ndarray
    u_human: np.ndarray
    human_states: np.ndarray
    status: str
    iterations: int
    solve_time_s: float
    br_error: float = float("nan")
    fallback: str = ""
    cost: float = float("nan")


@dataclass(frozen=True)
class AVQP:
    """Condensed data of the AV's QP for one model, parameter set and speed cap."""

    model: LongitudinalModel
    params: AVParams
    v_max_mps: float
    H: np.ndarray = field(init=False, repr=False)    # Hessian of 1/2 z'Hz in z
    A: np.ndarray = field(init=False, repr=False)    # constraint rows
    Re: np.ndarray = field(init=False, repr=False)   # d r_e / d u

    def __post_init__(self) -> None:
        n = self.model.horizon
        p = self.params
        gd, gv, ga = (self.model.selector(c)[1] for c in range(3))
        re = p.tau_r_s * gv - gd
        h = np.zeros((4 * n, 4 * n))
        h[:n, :n] = 2.0 * (re.T @ re + p.input_weight * np.eye(n))
        eye = np.eye(n)
        zero = np.zeros((n, n))
        rows = [
            np.hstack([eye, zero, zero, zero]),            # input bounds
            np.hstack([gd, eye, zero, zero]),              # d + s_d >= gap_min
            np.hstack([gd, -eye, zero, zero]),             # d - s_d <= gap_max
            np.hstack([gv, zero, eye, zero]),              # v + s_v >= 0
            np.hstack([gv, zero, -eye, zero]),             # v - s_v <= v_max
            np.hstack([ga, zero, zero, eye]),              # a + s_a >= a_min
            np.hstack([ga, zero, zero, -eye]),             # a - s_a <= a_max
            np.hstack([np.zeros((3 * n, n)), np.eye(3 * n)]),  # slacks >= 0
        ]
        a = np.vstack(rows)
        for name, value in (("H", h), ("A", a), ("Re", re)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    @property
    def n_vars(self) -> int:
        return 4 * self.model.horizon

    def free_response(self, x0: np.ndarray, pv_speed: np.ndarray) -> np.ndarray:
        n = self.model.horizon
        return (self.model.Phi @ x0 + self.model.Lam @ pv_speed[:n]).reshape(n, 3)

    def tracking_constant(self, x0: np.ndarray, pv_speed: np.ndarray) -> np.ndarray:
        """c_e (N,): the CTH residual at u = 0; r_e = Re u + c_e."""
        free = self.free_response(x0, pv_speed)
        return self.params.standstill_gap_m + self.params.tau_r_s * free[:, 1] - free[:, 0]

    def vectors(self, x0: np.ndarray, pv_speed: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q, l, u of the egoistic QP (the cos(phi) weight is applied by the caller)."""
        n = self.model.horizon
        p = self.params
        free = self.free_response(x0, pv_speed)
        c = self.tracking_constant(x0, pv_speed)
        q = np.zeros(4 * n)
        q[:n] = 2.0 * self.Re.T @ c
        q[n:] = p.soft_bound_weight
        inf = np.full(n, np.inf)
        lo = np.concatenate([
            np.full(n, p.input_min_mps2), p.gap_min_m - free[:, 0], -inf,
            0.0 - free[:, 1], -inf, p.accel_min_mps2 - free[:, 2], -inf, np.zeros(3 * n)])
        hi = np.concatenate([
            np.full(n, p.input_max_mps2), inf, p.gap_max_m - free[:, 0],
            inf, self.v_max_mps - free[:, 1], inf, p.accel_max_mps2 - free[:, 2],
            np.full(3 * n, np.inf)])
        return q, lo, hi

    def tracking_cost(self, x0: np.ndarray, pv_speed: np.ndarray, u: np.ndarray) -> float:
        """C_e for inputs u, with the input regularization."""
        r = self.Re @ u + self.tracking_constant(x0, pv_speed)
        return float(r @ r + self.params.input_weight * u @ u)

    def violation(self, x0: np.ndarray, pv_speed: np.ndarray, u: np.ndarray) -> float:
        """Largest violation of the AV's state and input bounds (m, m/s, m/s^2) for inputs u."""
        _, lo, hi = self.vectors(x0, pv_speed)
        n = self.model.horizon
        z = np.concatenate([u, np.zeros(3 * n)])
        az = self.A @ z
        return float(np.maximum(np.maximum(lo - az, az - hi), 0.0)[: 7 * n].max())


def speed_cap(params: AVParams, pv_speed: np.ndarray) -> float:
    """v_max of the AV: the configured cap, else max of the PV preview (Table I)."""
    return params.v_max_mps if params.v_max_mps is not None else float(np.max(pv_speed))


class EgoisticController:
    """The egoistic AV (phi = 0, no human term): the CTH MPC of eq. 8-9 under eq. 20."""

    models_human = False

    def __init__(self, params: AVParams | None = None, model: LongitudinalModel | None = None,
                 v_max_mps: float = 30.0) -> None:
        self.model = model if model is not None else LongitudinalModel()
        self.params = params if params is not None else AVParams()
        self.qp = AVQP(self.model, self.params, speed_cap(self.params, np.array([v_max_mps])))
        n = self.model.horizon
        q0, lo0, hi0 = self.qp.vectors(np.array([20.0, 10.0, 0.0]), np.full(n, 10.0))
        self._solver = qp.QPSolver(self.qp.H, self.qp.A, q0, lo0, hi0)

    def solve_inputs(self, av_state: np.ndarray, pv_speed: np.ndarray
                     ) -> tuple[np.ndarray, str, int]:
        q, lo, hi = self.qp.vectors(av_state, pv_speed)
        res, _ = self._solver.solve(q, lo, hi)
        n = self.model.horizon
        return res.x[:n].copy(), res.status, res.iterations

    def plan(self, av_state: np.ndarray, human_state: np.ndarray | None = None,
             pv_speed: np.ndarray | None = None) -> AVPlan:
        if pv_speed is None:
            raise ValueError("pv_speed (the PV's speed preview, N values) is required")
        x0 = np.asarray(av_state, dtype=float).reshape(3)
        pv = np.asarray(pv_speed, dtype=float)
        t0 = time.perf_counter()
        u, status, iters = self.solve_inputs(x0, pv)
        elapsed = time.perf_counter() - t0
        n = self.model.horizon
        if status != "solved":
            u = np.clip(np.nan_to_num(u), self.params.input_min_mps2, self.params.input_max_mps2)
        nan_u = np.full(n, np.nan)
        return AVPlan(u_av=u, av_states=self.model.predict(x0, u, pv), u_human=nan_u,
                      human_states=np.full((n + 1, 3), np.nan), status=status,
                      iterations=iters, solve_time_s=elapsed,
                      fallback="" if status == "solved" else "clipped-inaccurate",
                      cost=self.qp.tracking_cost(x0, pv, u))
