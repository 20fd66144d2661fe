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
* Per control step (``plan``): first a fixed point over patterns (piece QP with the AV's bounds
  only, then an independent re-solve of the human's QP for that plan; stop when the piece's
  prediction equals it, which certifies the plan as the piece optimum inside its piece). At a
  kink of the best response the fixed point does not settle; then a region-constrained walk:
  binding inactive rows join W, binding multiplier-sign rows leave it, and since the old
  optimum lies on the common boundary the cost never rises. The walk runs
  ``max_piece_iterations`` piece QPs per step (default 1) and the next step continues it from
  the shifted pattern (real-time iteration); later pieces changed the cost by 7.5e-5 (median)
  relative on the commute.
* Degenerate rows are handled on purpose: the |.| slack's two rows are both active at zero
  headway error, a piece of its own (r_rd = 0 as an equality, multiplier in [-w_rd, w_rd]); a
  gap row active with zero multiplier is a boundary a flip crosses; at standstill the gap rows
  are implied by the v >= 0 rows, so a pivoted QR keeps an independent subset (LICQ repair).
* Every plan is certified by an independent re-solve of the human's QP (HumanPlanner: DAQP
  with an exact polish) for the chosen AV plan; br_error is the inf-norm difference of the
  human inputs, and the re-solve is returned as ``plan.certificate`` (the loop uses it as HV0's
  response). A walk result whose prediction fails that check is rejected. Fallback ladder
  (never an exception): AV bounds softened -> best certified iterate -> previous plan shifted
  -> egoistic plan.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from . import qp
from .av import AVQP, AVPlan, EgoisticController, speed_cap
from .human import HumanPlan, HumanPlanner, HumanQP
from .model import LongitudinalModel
from .params import AVParams, HumanParams, HumanWeights

# Piece QPs per control step in the region-constrained walk. Measured over 1000 commute steps
# at phi = pi/4 (walk run to convergence, up to 10 pieces): the pieces after the first lower
# the bilevel cost by 7.5e-5 (median) and 2.2e-3 (max) relative, so a step stops early and
# the next step continues the walk from where this one ended (its pattern is the warm start),
# in the spirit of real-time iteration schemes. Pass a larger value for the full walk.
MAX_PIECE_ITERATIONS = 1
LICQ_TOL = 1e-9       # relative pivot below which an active human row is dependent
FIXED_POINT_ITERATIONS = 3
CONVERGED_TOL = 1e-7    # m/s^2: piece prediction vs the re-solved best response
WALK_ACCEPT_TOL = 1e-5  # m/s^2: a walk result whose prediction is off by more is rejected
BIND_TOL = 1e-6      # a region row binds when |lambda| * |row| exceeds this (relative to q)
REGION_PRIMAL_TOL = 1e-10  # DAQP primal tolerance on the (unit-norm) region rows


@dataclass(frozen=True)
class PieceMaps:
    """Affine maps of one piece: u_H = x0 + X u, eliminated multipliers mu = mu0 + M u,
    v_H = vh0 + Vh u (eq. 19 KKT with the |.| slack eliminated)."""

    x0: np.ndarray
    X: np.ndarray
    mu0: np.ndarray
    M: np.ndarray
    vh0: np.ndarray
    Vh: np.ndarray
    side: np.ndarray  # the pattern actually used (after the LICQ repair)


class StackelbergController:
    """Bilevel Stackelberg MPC of the socially compatible AV (public API, DESIGN.md)."""

    def __init__(self, weights: HumanWeights, svo: float, tau_h: float, speed_limit: float,
                 av_params: AVParams | None = None, model: LongitudinalModel | None = None,
                 standstill_gap_m: float = 5.0, certify: bool = True,
                 max_piece_iterations: int = MAX_PIECE_ITERATIONS) -> None:
        if max_piece_iterations < 1:
            raise ValueError("max_piece_iterations must be at least 1")
        self.max_piece_iterations = int(max_piece_iterations)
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
        # Condensed human blocks in u_H: Puu, the |.| residual rows R3 (r = R3 u_H + c3), the
        # gap rows Gd and speed rows Gv (human.py row layout).
        self._puu = self.hqp.P[:n, :n].copy()
        self._r3 = self.hqp.R[3].copy()
        self._gd_h = self.hqp.A[2 * n:3 * n, :n].copy()
        self._gvh = self.hqp.A[3 * n:, :n].copy()
        self._w_rd = float(self.human_params.weights.relative_distance)
        self._lu = np.vstack([np.zeros((1, n)), self._gv_av])   # lead = l0 + Lu u
        # Jacobians in u of the human's vectors (lead = l0 + Lu u): q_u, c3, gap lo, v lo/hi
        self._jq_u = self._jq[:n] @ self._lu
        self._jc3_u = self._jlo[:n] @ self._lu
        self._jgap_u = self._jlo[2 * n:3 * n] @ self._lu
        self._jvlo_u = self._jlo[3 * n:] @ self._lu
        self._jvhi_u = self._jhi[3 * n:] @ self._lu
        self._lam_lu = self._lam_v_h @ self._lu[:n]
        self._pattern: np.ndarray | None = None
        self._walked = False
        self._walk_next: np.ndarray | None = None
        self.rejected_walks = 0     # walk results rejected by their certificate (diagnostic)
        self._previous: np.ndarray | None = None
        self._last_pv = np.zeros(n)

    def reset(self) -> None:
        """Forget the warm start (previous pattern and plan)."""
        self._pattern = None
        self._previous = None

    # ------------------------------------------------------------------ pieces
    def _lead0(self, av_x0: np.ndarray, pv_speed: np.ndarray) -> np.ndarray:
        """l0 of lead = l0 + Lu u: the AV's speeds v_AV[0..N] at u = 0."""
        free_v = self.avqp.free_response(av_x0, pv_speed)[:, 1]
        return np.concatenate([[av_x0[1]], free_v])

    @staticmethod
    def _normalize(side: np.ndarray, n: int) -> np.ndarray:
        """Every |.| slack needs at least one of its two rows active (w_rd > 0)."""
        side = side.copy()
        none = (side[:n] == 0) & (side[n:2 * n] == 0)
        side[:n][none] = -1
        side[:2 * n][side[:2 * n] > 0] = -1     # the slack rows have lower bounds only
        return side

    def _piece(self, side: np.ndarray, h_x0: np.ndarray, l0: np.ndarray,
               hvec: tuple[np.ndarray, np.ndarray, np.ndarray]) -> PieceMaps | None:
        """Eliminate the human's KKT equalities for the pattern ``side`` (eq. 19).

        With the slack s eliminated (s = r on row k, s = -r on row N+k, r = 0 when both are
        active), the piece's problem in u_H is min 1/2 x'Puu x + (q_u + w_rd sum sigma_k R3[k])'x
        s.t. E x = b, with E the biactive |.| rows, the active gap and speed rows. Its KKT
        system [Puu E'; E 0][x; mu] = [-q; b] is solved once for the constant and all N
        columns of u (q and b are affine in u through the AV's speeds)."""
        n = self.model.horizon
        q0, lo0, hi0 = hvec
        a_up = side[:n] < 0
        a_dn = side[n:2 * n] < 0
        bi = a_up & a_dn
        sigma = np.where(bi, 0.0, np.where(a_up, 1.0, -1.0))
        gap = side[2 * n:3 * n] < 0
        vs = side[3 * n:]
        v_act = vs != 0
        c3 = lo0[:n]
        qlin0 = q0[:n] + self._w_rd * (sigma @ self._r3)
        qlin_u = self._jq_u
        e = np.vstack([self._r3[bi], self._gd_h[gap], self._gvh[v_act]])
        if e.shape[0] > 1 and v_act.any() and (gap.any() or bi.any()):
            # LICQ repair: at standstill the gap rows are implied by the v >= 0 rows (and
            # r_rd = 0 by both); keep a linearly independent subset of the active rows and
            # let the dropped ones become inactive rows whose feasibility the region keeps
            _, r_fac, piv = scipy.linalg.qr(e.T, mode="economic", pivoting=True)
            diag = np.abs(np.diag(r_fac))
            rank = int(np.sum(diag > LICQ_TOL * max(diag[0], 1e-300)))
            if rank < e.shape[0]:
                owners = np.concatenate([n + np.flatnonzero(bi), 2 * n + np.flatnonzero(gap),
                                         3 * n + np.flatnonzero(v_act)])
                reduced = side.copy()
                reduced[owners[piv[rank:]]] = 0
                return self._piece(reduced, h_x0, l0, hvec)
        vb0 = np.where(vs > 0, hi0[3 * n:], lo0[3 * n:])[v_act]
        vbu = np.where((vs > 0)[:, None], self._jvhi_u, self._jvlo_u)[v_act]
        b0 = np.concatenate([-c3[bi], lo0[2 * n:3 * n][gap], vb0])
        bu = np.vstack([-self._jc3_u[bi], self._jgap_u[gap], vbu])
        m = e.shape[0]
        kkt = np.zeros((n + m, n + m))
        kkt[:n, :n] = self._puu
        kkt[:n, n:] = e.T
        kkt[n:, :n] = e
        rhs = np.empty((n + m, 1 + n))
        rhs[:n, 0] = -qlin0
        rhs[:n, 1:] = -qlin_u
        rhs[n:, 0] = b0
        rhs[n:, 1:] = bu
        try:
            sol = np.linalg.solve(kkt, rhs)
        except np.linalg.LinAlgError:
            return None
        if not np.all(np.isfinite(sol)):
            return None
        x0, x_u = sol[:n, 0], sol[:n, 1:]
        # v_H = Phi_v x0 + Gam_v u_H + Lam_v lead[:N]
        vh0 = self._phi_v_h @ h_x0 + self._gam_v_h @ x0 + self._lam_v_h @ l0[:n]
        vh_u = self._gam_v_h @ x_u + self._lam_lu
        return PieceMaps(x0=x0, X=x_u, mu0=sol[n:, 0], M=sol[n:, 1:], vh0=vh0, Vh=vh_u,
                         side=side)

    def _region(self, side: np.ndarray, maps: PieceMaps,
                hvec: tuple[np.ndarray, np.ndarray, np.ndarray]
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The piece's region lo <= R u <= hi (unit-norm rows): inactive rows feasible and
        eliminated multipliers of the right sign. Returns R, lo, hi and, per row, the human row
        index and the new side of that row when the lower / upper end binds (``flip_lo``,
        ``flip_hi`` packed as columns [index, side_lo, side_hi])."""
        n = self.model.horizon
        _, lo0, hi0 = hvec
        a_up = side[:n] < 0
        a_dn = side[n:2 * n] < 0
        bi = a_up & a_dn
        gap = side[2 * n:3 * n] < 0
        vs = side[3 * n:]
        v_act = vs != 0
        ks = np.arange(n)
        inf = np.inf
        rows: list[np.ndarray] = []
        los: list[np.ndarray] = []
        his: list[np.ndarray] = []
        tags: list[np.ndarray] = []

        def add(r: np.ndarray, lo: np.ndarray, hi: np.ndarray, idx: np.ndarray,
                s_lo: np.ndarray | int, s_hi: np.ndarray | int) -> None:
            if r.shape[0]:
                rows.append(r)
                los.append(lo)
                his.append(hi)
                tags.append(np.column_stack([idx, np.broadcast_to(s_lo, idx.shape),
                                             np.broadcast_to(s_hi, idx.shape)]))

        # |.| residual r = R3 x + c3 at single-active k: s = r needs r >= 0, s = -r needs r <= 0
        r0 = self._r3 @ maps.x0 + lo0[:n]
        r_u = self._r3 @ maps.X + self._jc3_u
        up1 = a_up & ~bi
        dn1 = a_dn & ~bi
        # binding r >= 0 on row k's piece: row N+k joins (biactive)
        add(r_u[up1], -r0[up1], np.full(int(up1.sum()), inf), n + ks[up1], -1, 0)
        add(r_u[dn1], np.full(int(dn1.sum()), -inf), -r0[dn1], ks[dn1], 0, -1)
        # eliminated multipliers: order of E = [biactive |.|, active gap, active speed]
        nb, ng = int(bi.sum()), int(gap.sum())
        w = self._w_rd
        # biactive: -w_rd <= mu <= w_rd; mu = w_rd drops row N+k, mu = -w_rd drops row k
        add(maps.M[:nb], -w - maps.mu0[:nb], w - maps.mu0[:nb], ks[bi], 0, 0)
        # which row leaves is told by the side that binds: encode as negative index marker
        tags_bi = len(tags) - 1 if nb else -1
        # gap: inactive d_H >= d_s; active mu <= 0
        gi = ~gap
        d0 = self._gd_h[gi] @ maps.x0 - lo0[2 * n:3 * n][gi]
        d_u = self._gd_h[gi] @ maps.X - self._jgap_u[gi]
        add(d_u, -d0, np.full(d0.shape[0], inf), 2 * n + ks[gi], -1, 0)
        add(maps.M[nb:nb + ng], np.full(ng, -inf), -maps.mu0[nb:nb + ng], 2 * n + ks[gap], 0,
            0)
        # speed: inactive v_min <= v <= v_max; active lower mu <= 0, active upper mu >= 0
        vi = ~v_act
        v0 = self._gvh[vi] @ maps.x0
        v_u = self._gvh[vi] @ maps.X
        add(v_u - self._jvlo_u[vi], lo0[3 * n:][vi] - v0, np.full(v0.shape[0], inf),
            3 * n + ks[vi], -1, 0)
        add(v_u - self._jvhi_u[vi], np.full(v0.shape[0], -inf), hi0[3 * n:][vi] - v0,
            3 * n + ks[vi], 0, 1)
        mv = maps.M[nb + ng:]
        mv0 = maps.mu0[nb + ng:]
        vsa = vs[v_act]
        add(mv, np.where(vsa > 0, -mv0, -inf), np.where(vsa > 0, inf, -mv0),
            3 * n + ks[v_act], 0, 0)
        r = np.vstack(rows)
        lo = np.concatenate(los)
        hi = np.concatenate(his)
        tag = np.vstack(tags).astype(int)
        if tags_bi >= 0:
            # biactive rows: lower end binding (mu = -w_rd) -> row k leaves (tag index k),
            # upper end (mu = w_rd) -> row N+k leaves; mark with side 0 on the right row
            first = sum(t.shape[0] for t in tags[:tags_bi])
            sl = slice(first, first + nb)
            tag[sl, 0] = ks[bi]
            tag[sl, 1] = 0
            tag[sl, 2] = 2      # special: upper binding clears row N+k
        norm = np.maximum(np.linalg.norm(r, axis=1), 1e-300)
        return r / norm[:, None], lo / norm, hi / norm, tag, norm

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

    def _piece_cost(self, maps: PieceMaps, ce: np.ndarray, u: np.ndarray) -> float:
        """The bilevel cost (eq. 7) at u inside a piece, constants included."""
        r = self.avqp.Re @ u + ce
        c_e = float(r @ r + self.params.input_weight * u @ u)
        vh = maps.vh0 + maps.Vh @ u
        c_c = float(np.sum((self.human_params.speed_limit_mps - vh) ** 2))
        return float(np.cos(self.svo) * c_e + np.sin(self.svo) * c_c)

    def bilevel_cost(self, av_x0: np.ndarray, u_av: np.ndarray, v_human: np.ndarray) -> float:
        """cos(phi) C_e + sin(phi) C_c for AV inputs and the human's speeds v_H[1..N]."""
        c_e = self.avqp.tracking_cost(av_x0, self._last_pv, u_av)
        c_c = float(np.sum((self.human_params.speed_limit_mps - v_human) ** 2))
        return float(np.cos(self.svo) * c_e + np.sin(self.svo) * c_c)

    # ------------------------------------------------------------------ planning
    def _solve_piece_qp(self, h: np.ndarray, q: np.ndarray, lo_e: np.ndarray, hi_e: np.ndarray,
                        rows: np.ndarray, rlo: np.ndarray, rhi: np.ndarray
                        ) -> tuple[qp.QPResult, bool]:
        """The piece QP: hard AV bounds; if infeasible, the AV's gap, acceleration and top
        speed rows soft (v_AV >= 0 stays hard, so the human's lead never reverses)."""
        n = self.model.horizon
        g = np.vstack([self.avqp.G, rows])
        lo = np.concatenate([lo_e, rlo])
        hi = np.concatenate([hi_e, rhi])
        res = qp.solve_dense(h, q, g, lo, hi, n_simple=n, primal_tol=REGION_PRIMAL_TOL)
        if res.ok or rows.shape[0]:
            # with region rows, an empty intersection means this piece is of no use: the AV
            # does not give up its own bounds to stay in a piece of the human's response
            return res, False
        gv = self.avqp.G[n:2 * n]
        g2 = np.vstack([self.avqp.G, rows, gv])
        lo2 = np.concatenate([lo_e[:2 * n], np.full(n, -np.inf), lo_e[3 * n:], rlo,
                              lo_e[2 * n:3 * n]])
        hi2 = np.concatenate([hi, np.full(n, np.inf)])
        soft = np.zeros(g2.shape[0], dtype=bool)
        soft[:3 * n] = True
        res = qp.solve_dense(h, q, g2, lo2, hi2, n_simple=n, soft_rows=soft,
                             primal_tol=REGION_PRIMAL_TOL)
        if res.ok:
            return qp.QPResult(x=res.x, y=res.y[:n + g.shape[0]], status=res.status,
                               iterations=res.iterations, polished=False), True
        return res, True

    def _solve_from(self, side: np.ndarray, av_x0: np.ndarray, h_x0: np.ndarray,
                    pv: np.ndarray, l0: np.ndarray,
                    hvec: tuple[np.ndarray, np.ndarray, np.ndarray],
                    avvec: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
                    ) -> tuple[np.ndarray, np.ndarray, PieceMaps, int, bool] | None:
        """Walk pieces from ``side``. Returns (u, side, maps, iterations, softened) or None."""
        n = self.model.horizon
        _, lo_e, hi_e, ce = avvec
        side = self._normalize(side, n)
        self._walk_next = None
        softened = False
        best: tuple[np.ndarray, np.ndarray, PieceMaps] | None = None
        best_cost = np.inf
        visited = {side.tobytes()}
        for it in range(1, self.max_piece_iterations + 1):
            maps = self._piece(side, h_x0, l0, hvec)
            if maps is None:
                return None if best is None else (*best, it, softened)
            side = maps.side
            rows, rlo, rhi, tags, _ = self._region(side, maps, hvec)
            h, q = self._upper_cost(maps, ce)
            res, soft = self._solve_piece_qp(h, q, lo_e, hi_e, rows, rlo, rhi)
            if not res.ok:
                return None if best is None else (*best, it, softened)
            cost = self._piece_cost(maps, ce, res.x)
            if best is not None and cost >= best_cost - 1e-9 * (1.0 + abs(best_cost)):
                # no descent across the boundary: the previous plan is a local optimum of the
                # pieces around it (a kink of the best response)
                return (*best, it, softened)
            softened = soft
            best_cost = cost
            best = (res.x.copy(), side.copy(), maps)
            lam = res.y[4 * n:]
            scale = 1.0 + float(np.abs(q).max())
            binding = np.abs(lam) > BIND_TOL * scale
            if not binding.any():
                return (*best, it, softened)
            new_side = side.copy()
            for (i, s_lo, s_hi), lm in zip(tags[binding], lam[binding], strict=True):
                if s_hi == 2:       # biactive |.| pair: one of its rows leaves
                    new_side[i + n if lm > 0 else i] = 0
                else:
                    new_side[i] = s_hi if lm > 0 else s_lo
            new_side = self._normalize(new_side, n)
            key = new_side.tobytes()
            if key in visited:
                return (*best, it, softened)
            visited.add(key)
            side = new_side
        assert best is not None
        # stopped by the cap: the next step continues the walk from the next piece
        self._walk_next = side
        return (*best, self.max_piece_iterations, softened)

    def _side_from_br(self, z: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The active pattern of a best response: rows with a nonzero dual are active."""
        scale = 1.0 + self.human_params.weights.as_array().max()
        tol = 1e-9 * scale
        return np.where(y > tol, 1, np.where(y < -tol, -1, 0)).astype(int)

    def _walk(self, side: np.ndarray, av_x0: np.ndarray, h_x0: np.ndarray, pv: np.ndarray,
              l0: np.ndarray, hvec: tuple[np.ndarray, np.ndarray, np.ndarray],
              avvec: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
              ) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray, HumanPlan, bool] | None, int]:
        """The region-constrained piece walk from ``side``, certified by a best response."""
        walk = self._solve_from(side, av_x0, h_x0, pv, l0, hvec, avvec)
        if walk is None:
            return None, 1
        u, side_w, maps, it_w, soft = walk
        av_states, br = self._certify(h_x0, u, av_x0, pv)
        if br.status not in ("solved", "solved-soft"):
            return None, it_w
        pred = maps.x0 + maps.X @ u
        if float(np.max(np.abs(pred - br.u))) > WALK_ACCEPT_TOL:
            # The piece's prediction disagrees with the re-solved best response although the
            # plan satisfies the piece's region rows (seen on a few I-80 steps with d_H within
            # 1e-5 m of d_s; cause not yet understood). Reject the walk; the step goes on down
            # the ladder (fixed point, best iterate), which predicts from a verified piece.
            self.rejected_walks += 1
            return None, it_w
        self._pattern = side_w if self._walk_next is None else self._walk_next
        self._walked = True
        return (u, maps.x0 + maps.X @ u, av_states, br, soft), it_w

    def _certify(self, h_x0: np.ndarray, u: np.ndarray, av_x0: np.ndarray, pv: np.ndarray
                 ) -> tuple[np.ndarray, HumanPlan]:
        """The AV's states for inputs u and the independent best response to them."""
        av_states = self.model.predict(av_x0, u, pv)
        return av_states, self.human.plan(h_x0, av_states[:, 1])

    def _true_cost(self, av_x0: np.ndarray, pv: np.ndarray, u: np.ndarray,
                   br: HumanPlan) -> float:
        return self.bilevel_cost(av_x0, u, br.states[1:, 1])

    def plan(self, av_state: np.ndarray, human_state: np.ndarray,
             pv_speed: np.ndarray) -> AVPlan:
        """One planning instant: the AV's inputs and the predicted human best response.

        1. Fixed point over patterns: solve the piece QP of pattern W (AV bounds only), re-solve
           the human's QP for the resulting plan (independently, HumanPlanner), and stop when
           the piece's KKT prediction equals that best response (then the plan is the piece
           optimum and lies inside the piece: a certified local solution). Otherwise take the
           best response's pattern and repeat, at most FIXED_POINT_ITERATIONS times.
        2. If that does not settle, start the region-constrained piece walk (``_solve_from``)
           from the pattern of the best certified iterate, which lies in its own piece by
           construction, so the walk can only lower the bilevel cost.
        3. Fallbacks: previous plan shifted, then the egoistic plan.
        """
        t0 = time.perf_counter()
        n = self.model.horizon
        av_x0 = np.asarray(av_state, dtype=float).reshape(3)
        h_x0 = np.asarray(human_state, dtype=float).reshape(3)
        pv = np.asarray(pv_speed, dtype=float)
        if pv.shape[0] < n:
            raise ValueError(f"pv_speed needs N = {n} values, got {pv.shape[0]}")
        self._last_pv = pv
        l0 = self._lead0(av_x0, pv)
        hvec = self.hqp.vectors(h_x0, l0)
        q_e, lo_e, hi_e = self.avqp.vectors(av_x0, pv)
        ce = self.avqp.tracking_constant(av_x0, pv)
        avvec = (q_e, lo_e, hi_e, ce)
        no_rows = np.zeros((0, n))
        empty = np.zeros(0)

        side: np.ndarray | None = self._pattern
        iterations = 0
        best_iterate = False
        # In the kink regime (the last step's optimum was on a piece boundary) the fixed point
        # does not settle, so a failed warm walk restarts the walk, not the fixed point.
        kink = self._walked
        best: tuple[float, np.ndarray, np.ndarray, HumanPlan, bool] | None = None
        result: tuple[np.ndarray, np.ndarray, np.ndarray, HumanPlan, bool] | None = None
        if side is not None and self._walked:
            # the last step's optimum sat on a kink of the best response: walk from its pattern
            result, it_w = self._walk(side, av_x0, h_x0, pv, l0, hvec, avvec)
            iterations += it_w
            if result is None:
                side = None
        if result is None and side is None:
            u_ego, _, _, _ = self.egoistic.solve_inputs(av_x0, pv)
            av_states, br = self._certify(h_x0, u_ego, av_x0, pv)
            iterations += 1
            if br.status == "solved" and br.duals is not None:
                side = self._side_from_br(br.u, br.duals)
                best = (self._true_cost(av_x0, pv, u_ego, br), u_ego, av_states, br, False)
        fixed_point = side is not None and result is None and not kink
        for _ in range(FIXED_POINT_ITERATIONS if fixed_point else 0):
            assert side is not None
            side = self._normalize(side, n)
            maps = self._piece(side, h_x0, l0, hvec)
            if maps is None:
                break
            side = maps.side
            h, q = self._upper_cost(maps, ce)
            res, soft = self._solve_piece_qp(h, q, lo_e, hi_e, no_rows, empty, empty)
            iterations += 1
            if not res.ok:
                break
            u = res.x.copy()
            if best is not None and np.array_equal(u, best[1]):
                # same plan as before (always so at phi = 0, where the piece does not enter
                # the cost): its best response is already known
                _, _, av_states, br, _ = best
            else:
                av_states, br = self._certify(h_x0, u, av_x0, pv)
            if br.status != "solved" or br.duals is None:
                break
            pred = maps.x0 + maps.X @ u
            cost = self._true_cost(av_x0, pv, u, br)
            if best is None or cost < best[0]:
                best = (cost, u, av_states, br, soft)
            if float(np.max(np.abs(pred - br.u))) <= CONVERGED_TOL:
                result = (u, pred, av_states, br, soft)
                self._pattern = side
                self._walked = False
                break
            side = self._side_from_br(br.u, br.duals)
        if result is None and best is not None:
            _, u_b, _, br_b, _ = best
            assert br_b.duals is not None
            side_b = self._side_from_br(br_b.u, br_b.duals)
            result, it_w = self._walk(side_b, av_x0, h_x0, pv, l0, hvec, avvec)
            iterations += it_w
            if result is None:
                # the walk found no piece QP (degenerate standstill steps): keep the best
                # iterate, whose best response is known; predict it from that response's own
                # piece, which passes through the plan, and certify as usual
                maps_b = self._piece(self._normalize(side_b, n), h_x0, l0, hvec)
                if maps_b is not None:
                    _, _, av_b, _, soft_b = best
                    result = (u_b, maps_b.x0 + maps_b.X @ u_b, av_b, br_b, soft_b)
                    best_iterate = True
                    self._pattern = maps_b.side
                    self._walked = False
        fallback = ""
        status = "solved"
        if result is not None:
            u, u_h, av_states, certificate, soft = result
            fallback = "best-iterate" if best_iterate else ("soft-bounds" if soft else "")
            br_error = float(np.max(np.abs(certificate.u - u_h)))
            assert self._pattern is not None
            self._pattern = np.concatenate(
                [np.r_[b[1:], b[-1:]] for b in self._pattern.reshape(4, n)])
        else:
            self._pattern = None
            status = "fallback"
            if self._previous is not None:
                u = np.r_[self._previous[1:], self._previous[-1:]]
                fallback = "previous-shifted"
            else:
                u, _, _, _ = self.egoistic.solve_inputs(av_x0, pv)
                fallback = "egoistic"
            av_states, certificate = self._certify(h_x0, u, av_x0, pv)
            u_h = certificate.u          # no KKT prediction: the plan is not certified
            br_error = float("nan")
        self._previous = u.copy()
        human_states = self.model.predict(h_x0, u_h, np.maximum(av_states[:n, 1], 0.0))
        elapsed = time.perf_counter() - t0
        cost = self.bilevel_cost(av_x0, u, human_states[1:, 1])
        return AVPlan(u_av=u, av_states=av_states, u_human=u_h, human_states=human_states,
                      status=status, iterations=iterations, solve_time_s=elapsed,
                      br_error=br_error, fallback=fallback, cost=cost, certificate=certificate)
