"""The socially compatible AV: a bilevel (Stackelberg) MPC (paper Sections III-IV, eq. 5-7, 20).

The AV (leader) minimizes cos(phi) C_e + sin(phi) C_c, C_c = sum_k (v_L - v_H[k])^2, subject to
its own constraints and to the human (follower) playing the best response of eq. 19 to the AV's
plan. The human's QP is replaced by its KKT conditions and the problem is solved as a sequence of
QPs over pieces of the best response:

* A piece is a complementarity pattern W of the human QP (which rows are active, and on which
  side). For fixed W the KKT conditions are linear equalities, so eliminating them makes the
  human's solution z_H = z0 + Z u and its multipliers y = y0 + Y u affine in the AV's inputs u.
  The piece is valid where the inactive rows stay feasible and the active rows' multipliers keep
  their sign: affine inequalities in u (the piece's region).
* In a piece the bilevel problem is a small QP in u (N variables): the AV's cost with v_H(u)
  substituted, the AV's bounds, and the region rows. It is solved with DAQP.
* If region rows bind at the piece's optimum, the optimum wants to cross into a neighbouring
  piece: binding inactive rows join W, binding multiplier-sign rows leave it. The old optimum
  lies on the common boundary, so it is feasible in the new piece and the cost never rises.
  Stop when no region row binds: the plan is then a local optimum of the bilevel problem.
* Degenerate (biactive) rows are handled on purpose: the |.| slack's two rows are both active at
  zero headway error, which is a piece of its own (r_rd = 0 held as an equality, valid while both
  multipliers are non-positive); a gap row active with zero multiplier sits on a boundary that a
  flip crosses without changing the plan.
* Warm start: the previous step's final pattern, shifted one step. If that piece is empty, the
  pattern of the human's best response to the egoistic plan (which lies in its own piece by
  construction).
* Every plan is certified by an independent re-solve of the human's QP (HumanPlanner, DAQP with
  an exact polish) for the chosen AV plan; br_error is the inf-norm difference of the human
  inputs. Fallback ladder (never an exception): AV state bounds softened -> previous plan
  shifted -> egoistic plan.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from . import qp
from .av import AVPlan, AVQP, EgoisticController, solve_av_qp, speed_cap
from .human import HumanPlan, HumanPlanner, HumanQP
from .model import LongitudinalModel
from .params import AVParams, HumanParams, HumanWeights

MAX_PIECE_ITERATIONS = 12
DUAL_TOL = 1e-9      # |y| above this marks a human row active
BIND_TOL = 1e-9      # a region-row multiplier above this (relative) binds


@dataclass(frozen=True)
class PieceMaps:
    """Affine maps of one piece: z_H = z0 + Z u, y = y0 + Y u, v_H = vh0 + Vh u."""

    z0: np.ndarray
    Z: np.ndarray
    y0: np.ndarray
    Y: np.ndarray
    vh0: np.ndarray
    Vh: np.ndarray


class StackelbergController:
    """Bilevel Stackelberg MPC of the socially compatible AV (public API, DESIGN.md)."""

    def __init__(self, weights: HumanWeights, svo: float, tau_h: float, speed_limit: float,
                 av_params: AVParams | None = None, model: LongitudinalModel | None = None,
                 standstill_gap_m: float = 5.0, certify: bool = True) -> None:
        if not (np.isfinite(svo) and -1e-12 <= svo <= np.pi / 4 + 1e-12):
            raise ValueError(f"svo must be an angle in [0, pi/4] radians, got {svo!r}")
        self.svo = float(min(max(svo, 0.0), np.pi / 4))
        self.model = model if model is not None else LongitudinalModel()
        self.params = av_params if av_params is not None else AVParams()
        self.human_params = HumanParams(weights=weights, tau_h_s=tau_h,
                                        standstill_gap_m=standstill_gap_m,
                                        speed_limit_mps=speed_limit)
        self.certify = certify
        self.egoistic = EgoisticController(self.params, self.model,
                                           v_max_mps=speed_cap(self.params,
                                                               np.array([speed_limit])))
        self.avqp: AVQP = self.egoistic.qp
        self.human = HumanPlanner(self.human_params, self.model)
        self.hqp: HumanQP = self.human.qp
        n = self.model.horizon
        self._gv_av = self.model.selector(1)[1]           # v_AV[1..N] = Gv u + free
        self._phi_v_h, self._gam_v_h, self._lam_v_h = self.model.selector(1)
        # The human's q, l, u are affine in lead = v_AV[0..N]: exact Jacobians from unit vectors.
        zero = np.zeros(3)
        base = self.hqp.vectors(zero, np.zeros(n + 1))
        cols = [self.hqp.vectors(zero, e) for e in np.eye(n + 1)]
        with np.errstate(invalid="ignore"):
            jac = [np.nan_to_num(np.column_stack([c[i] - base[i] for c in cols]), nan=0.0)
                   for i in range(3)]
        self._jq, self._jlo, self._jhi = jac
        self._pattern: np.ndarray | None = None
        self._previous: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the warm start (previous pattern and plan)."""
        self._pattern = None
        self._previous = None

    # ------------------------------------------------------------------ pieces
    def _lead(self, av_x0: np.ndarray, pv_speed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """lead = l0 + Lu u: the AV's speeds v_AV[0..N] as an affine function of u."""
        n = self.model.horizon
        free_v = self.avqp.free_response(av_x0, pv_speed)[:, 1]
        l0 = np.concatenate([[av_x0[1]], free_v])
        lu = np.vstack([np.zeros((1, n)), self._gv_av])
        return l0, lu

    def _piece(self, side: np.ndarray, h_x0: np.ndarray, l0: np.ndarray, lu: np.ndarray,
               hvec: tuple[np.ndarray, np.ndarray, np.ndarray]) -> PieceMaps | None:
        n = self.model.horizon
        q0, lo0, hi0 = hvec
        act = side != 0
        b0 = np.where(side > 0, hi0, lo0)[act]
        jb = np.where((side > 0)[:, None], self._jhi, self._jlo)[act] @ lu
        p, a = self.hqp.P, self.hqp.A
        nz, m = p.shape[0], int(act.sum())
        kkt = np.zeros((nz + m, nz + m))
        kkt[:nz, :nz] = p
        kkt[:nz, nz:] = a[act].T
        kkt[nz:, :nz] = a[act]
        rhs = np.zeros((nz + m, 1 + n))
        rhs[:nz, 0] = -q0
        rhs[:nz, 1:] = -self._jq @ lu
        rhs[nz:, 0] = b0
        rhs[nz:, 1:] = jb
        try:
            sol = np.linalg.solve(kkt, rhs)
        except np.linalg.LinAlgError:
            return None
        if not np.all(np.isfinite(sol)):
            return None
        y0 = np.zeros(4 * n)
        y_u = np.zeros((4 * n, n))
        y0[act] = sol[nz:, 0]
        y_u[act] = sol[nz:, 1:]
        z0, z_u = sol[:nz, 0], sol[:nz, 1:]
        # v_H = Phi_v x0 + Gam_v u_H + Lam_v lead[:N]
        vh0 = self._phi_v_h @ h_x0 + self._gam_v_h @ z0[:n] + self._lam_v_h @ l0[:n]
        vh_u = self._gam_v_h @ z_u[:n] + self._lam_v_h @ lu[:n]
        return PieceMaps(z0=z0, Z=z_u, y0=y0, Y=y_u, vh0=vh0, Vh=vh_u)

    def _region(self, side: np.ndarray, maps: PieceMaps, lu: np.ndarray,
                hvec: tuple[np.ndarray, np.ndarray, np.ndarray]
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Rows R, bounds lo, hi of the piece's region in u, and each row's human index
        (encoded: +i+1 for a primal row of inactive i, -(i+1) for a multiplier row of active i)."""
        _, lo0, hi0 = hvec
        a = self.hqp.A
        inactive = side == 0
        az0 = a[inactive] @ maps.z0
        az_u = a[inactive] @ maps.Z
        # lo(u) <= A z(u) <= hi(u), with lo(u) = lo0 + Jlo Lu u (same for hi)
        rows_lo = az_u - (self._jlo[inactive] @ lu)
        rows_hi = az_u - (self._jhi[inactive] @ lu)
        lo_fin = np.isfinite(lo0[inactive])
        hi_fin = np.isfinite(hi0[inactive])
        idx_in = np.flatnonzero(inactive)
        blocks = [rows_lo[lo_fin], rows_hi[hi_fin]]
        lows = [lo0[inactive][lo_fin] - az0[lo_fin], np.full(int(hi_fin.sum()), -np.inf)]
        highs = [np.full(int(lo_fin.sum()), np.inf), hi0[inactive][hi_fin] - az0[hi_fin]]
        tags = [idx_in[lo_fin] + 1, idx_in[hi_fin] + 1]
        # multiplier signs: lower-active y <= 0, upper-active y >= 0
        low_act = np.flatnonzero(side < 0)
        up_act = np.flatnonzero(side > 0)
        blocks += [maps.Y[low_act], maps.Y[up_act]]
        lows += [np.full(low_act.size, -np.inf), -maps.y0[up_act]]
        highs += [-maps.y0[low_act], np.full(up_act.size, np.inf)]
        tags += [-(low_act + 1), -(up_act + 1)]
        return (np.vstack(blocks), np.concatenate(lows), np.concatenate(highs),
                np.concatenate(tags))

    def _upper_cost(self, maps: PieceMaps, ce: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Hessian and linear term of cos(phi) C_e + sin(phi) C_c in u for this piece."""
        c, s = np.cos(self.svo), np.sin(self.svo)
        h = c * self.avqp.H
        q = c * 2.0 * self.avqp.Re.T @ ce
        if s > 0:
            resid0 = self.human_params.speed_limit_mps - maps.vh0
            h = h + 2.0 * s * maps.Vh.T @ maps.Vh
            q = q - 2.0 * s * maps.Vh.T @ resid0
        return h, q

    def _side_from_duals(self, y: np.ndarray) -> np.ndarray:
        scale = 1.0 + self.human_params.weights.as_array().max()
        return np.where(y > DUAL_TOL * scale, 1, np.where(y < -DUAL_TOL * scale, -1, 0))

    def bilevel_cost(self, av_x0: np.ndarray, u_av: np.ndarray, v_human: np.ndarray) -> float:
        """cos(phi) C_e + sin(phi) C_c for AV inputs and the human's speeds v_H[1..N]."""
        c_e = self.avqp.tracking_cost(av_x0, self._last_pv, u_av)
        c_c = float(np.sum((self.human_params.speed_limit_mps - v_human) ** 2))
        return float(np.cos(self.svo) * c_e + np.sin(self.svo) * c_c)

    # ------------------------------------------------------------------ planning
    def _solve_from(self, side: np.ndarray, av_x0: np.ndarray, h_x0: np.ndarray,
                    pv: np.ndarray) -> tuple[np.ndarray, np.ndarray, PieceMaps, int, bool] | None:
        """Walk pieces from ``side``. Returns (u, side, maps, iterations, softened) or None."""
        l0, lu = self._lead(av_x0, pv)
        q_e, lo_e, hi_e = self.avqp.vectors(av_x0, pv)
        ce = self.avqp.tracking_constant(av_x0, pv)
        hvec = self.hqp.vectors(h_x0, l0)
        softened = False
        best: tuple[np.ndarray, np.ndarray, PieceMaps] | None = None
        best_cost = np.inf
        visited = {side.tobytes()}
        for it in range(1, MAX_PIECE_ITERATIONS + 1):
            maps = self._piece(side, h_x0, l0, lu, hvec)
            if maps is None:
                return None if best is None else (*best, it, softened)
            rows, rlo, rhi, tags = self._region(side, maps, lu, hvec)
            h, q = self._upper_cost(maps, ce)
            res, soft = solve_av_qp(self.avqp, h, q, lo_e, hi_e, rows, rlo, rhi)
            if not res.ok:
                return None if best is None else (*best, it, softened)
            softened = softened or soft
            h_u = 0.5 * res.x @ h @ res.x + q @ res.x + np.sin(self.svo) * float(
                np.sum((self.human_params.speed_limit_mps - maps.vh0) ** 2))
            if best is not None and h_u >= best_cost - 1e-9 * (1.0 + abs(best_cost)):
                # no descent across the boundary: the previous plan is a local optimum of the
                # pieces around it (a kink of the best response)
                return (*best, it, softened)
            best_cost = h_u
            best = (res.x.copy(), side.copy(), maps)
            n = self.model.horizon
            lam = res.y[n + 3 * n:]
            scale = 1.0 + np.abs(q).max()
            binding = np.abs(lam) > BIND_TOL * scale
            if not binding.any():
                return (*best, it, softened)
            new_side = side.copy()
            az = self.hqp.A @ (maps.z0 + maps.Z @ res.x)
            lead_u = lu @ res.x
            lo_h = hvec[1] + self._jlo @ lead_u
            hi_h = hvec[2] + self._jhi @ lead_u
            for tag in tags[binding]:
                i = abs(int(tag)) - 1
                if tag > 0:
                    # a primal row of an inactive human constraint binds: it becomes active on
                    # the side it touches (speed rows are two-sided)
                    new_side[i] = 1 if np.isfinite(hi_h[i]) and abs(az[i] - hi_h[i]) < abs(
                        az[i] - lo_h[i]) else -1
                else:
                    new_side[i] = 0
            key = new_side.tobytes()
            if key in visited:
                return (*best, it, softened)
            visited.add(key)
            side = new_side
        assert best is not None
        return (*best, MAX_PIECE_ITERATIONS, softened)

    def plan(self, av_state: np.ndarray, human_state: np.ndarray,
             pv_speed: np.ndarray) -> AVPlan:
        """One planning instant: the AV's inputs and the predicted human best response."""
        t0 = time.perf_counter()
        n = self.model.horizon
        av_x0 = np.asarray(av_state, dtype=float).reshape(3)
        h_x0 = np.asarray(human_state, dtype=float).reshape(3)
        pv = np.asarray(pv_speed, dtype=float)
        if pv.shape[0] < n:
            raise ValueError(f"pv_speed needs N = {n} values, got {pv.shape[0]}")
        self._last_pv = pv
        u_ego, _, _, _ = self.egoistic.solve_inputs(av_x0, pv)
        outcome = None
        if self._pattern is not None:
            outcome = self._solve_from(self._pattern, av_x0, h_x0, pv)
        if outcome is None:
            ego_lead = self.model.predict(av_x0, u_ego, pv)[:, 1]
            br = self.human.plan(h_x0, ego_lead)
            side = self._side_from_br(br, h_x0, ego_lead)
            outcome = self._solve_from(side, av_x0, h_x0, pv)
        fallback = ""
        if outcome is not None:
            u, side, maps, iterations, softened = outcome
            u_h = (maps.z0 + maps.Z @ u)[:n]
            fallback = "soft-bounds" if softened else ""
            status = "solved"
            self._pattern = np.concatenate([np.r_[b[1:], b[-1:]] for b in side.reshape(4, n)])
        else:
            iterations = MAX_PIECE_ITERATIONS
            self._pattern = None
            if self._previous is not None:
                u = np.r_[self._previous[1:], self._previous[-1:]]
                fallback = "previous-shifted"
            else:
                u = u_ego
                fallback = "egoistic"
            status = "fallback"
            u_h = np.full(n, np.nan)
        av_states = self.model.predict(av_x0, u, pv)
        self._previous = u.copy()
        certificate: HumanPlan | None = None
        br_error = float("nan")
        if self.certify or not np.all(np.isfinite(u_h)):
            certificate = self.human.plan(h_x0, av_states[:, 1])
            if np.all(np.isfinite(u_h)):
                br_error = float(np.max(np.abs(certificate.u - u_h)))
            else:
                u_h = certificate.u
        human_states = self.model.predict(h_x0, u_h, np.maximum(av_states[:n, 1], 0.0))
        elapsed = time.perf_counter() - t0
        cost = float(np.cos(self.svo) * self.avqp.tracking_cost(av_x0, pv, u) + np.sin(self.svo)
                     * np.sum((self.human_params.speed_limit_mps - human_states[1:, 1]) ** 2))
        return AVPlan(u_av=u, av_states=av_states, u_human=u_h, human_states=human_states,
                      status=status, iterations=iterations, solve_time_s=elapsed,
                      br_error=br_error, fallback=fallback, cost=cost, certificate=certificate)

    def _side_from_br(self, br: HumanPlan, h_x0: np.ndarray, lead: np.ndarray) -> np.ndarray:
        """The active pattern of a best response, from its duals (re-derived exactly)."""
        q, lo, hi = self.hqp.vectors(h_x0, np.maximum(lead, 0.0))
        z = np.concatenate([br.u, np.zeros(self.model.horizon)])
        n = self.model.horizon
        # recover the slack s = |r_rd| and the duals by one exact solve on primal activity
        r = self.hqp.R[3] @ br.u + self.hqp.residual_constants(h_x0, np.maximum(lead, 0.0))[3]
        z[n:] = np.abs(r)
        az = self.hqp.A @ z
        tol = 1e-7 * (1.0 + np.abs(az))
        side = np.where(np.isfinite(hi) & (np.abs(az - hi) <= tol), 1,
                        np.where(np.abs(az - lo) <= tol, -1, 0))
        guess = qp.QPResult(x=z, y=-(side < 0).astype(float) + (side > 0), status="solved",
                            iterations=0, polished=False)
        pol = qp.polish(self.hqp.P, q, self.hqp.A, lo, hi, guess)
        if pol is not None:
            return self._side_from_duals(pol.y)
        return np.asarray(side, dtype=int)
