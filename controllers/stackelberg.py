"""The socially compatible AV: a bilevel (Stackelberg) MPC (paper Sections III-IV, eq. 5-7, 20).

The AV (leader) minimizes cos(phi) C_e + sin(phi) C_c, C_c = sum_k (v_L - v_H[k])^2, subject to
its own constraints and to the human (follower) playing the best response of eq. 19 to the AV's
plan. The human's QP is replaced by its KKT conditions and the problem is solved as a sequence of
QPs over pieces of the best response (pieces.py: a piece is a complementarity pattern W of the
human QP, on which the human's solution is affine in the AV's inputs u, valid in a region of
affine inequalities in u):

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
* The warm start a step hands the next is one record (``WarmStart``): the shifted pattern,
  whether it came from the walk (then the next step walks first), and the applied plan.
* Every plan is certified by an independent re-solve of the human's QP (HumanPlanner: DAQP
  with an exact polish) for the chosen AV plan; br_error is the inf-norm difference of the
  human inputs, and the re-solve is returned as ``plan.certificate`` (the loop uses it as HV0's
  response). A walk result whose prediction fails that check is rejected. Fallback ladder
  (never an exception): AV bounds softened -> best certified iterate -> previous plan shifted
  -> egoistic plan.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from . import qp
from .av import AVQP, AVInstant, AVPlan, EgoisticController, speed_cap
from .human import HumanPlan, HumanPlanner, HumanQP
from .model import LongitudinalModel, shift_inputs
from .params import AVParams, HumanParams, HumanWeights
from .pieces import BestResponsePieces, HumanInstant, Pattern, PieceMaps, Region

# Piece QPs per control step in the region-constrained walk. Measured over 1000 commute steps
# at phi = pi/4 (walk run to convergence, up to 10 pieces): the pieces after the first lower
# the bilevel cost by 7.5e-5 (median) and 2.2e-3 (max) relative, so a step stops early and
# the next step continues the walk from where this one ended (its pattern is the warm start),
# in the spirit of real-time iteration schemes. Pass a larger value for the full walk.
MAX_PIECE_ITERATIONS = 1
FIXED_POINT_ITERATIONS = 3
CONVERGED_TOL = 1e-7    # m/s^2: piece prediction vs the re-solved best response
WALK_ACCEPT_TOL = 1e-5  # m/s^2: a walk result whose prediction is off by more is rejected
BIND_TOL = 1e-6      # a region row binds when |lambda| * |row| exceeds this (relative to q)
REGION_PRIMAL_TOL = 1e-10  # DAQP primal tolerance on the (unit-norm) region rows
DESCENT_TOL = 1e-9   # relative: a next piece must lower the cost by more to be taken


def bilevel_objective(svo: float, tracking_cost: float, v_human: np.ndarray,
                      speed_limit_mps: float) -> float:
    """The AV's cost, eq. 7: cos(phi) C_e + sin(phi) C_c with C_c = sum (v_L - v_H[k])^2 over
    the human's speeds v_H[1..N], given C_e (``AVQP.tracking_cost``)."""
    c_c = float(np.sum((speed_limit_mps - v_human) ** 2))
    return float(np.cos(svo) * tracking_cost + np.sin(svo) * c_c)


@dataclass(frozen=True)
class WarmStart:
    """What one control step hands the next. ``pattern``: where the next step starts (already
    shifted), None to start from the egoistic plan's best response. ``on_kink``: the last
    solved step ended in the walk (its optimum on a kink of the best response), so the next
    step walks instead of running the fixed point; a fallback step keeps it. ``previous_u``:
    the last applied plan (the previous-shifted rung)."""

    pattern: Pattern | None = None
    on_kink: bool = False
    previous_u: np.ndarray | None = None


@dataclass(frozen=True)
class PieceSolution:
    """The walk's result: the best piece optimum u, its pattern and maps, its bilevel cost, the
    piece QPs solved, whether the AV bounds were softened, and (when the cap stopped the walk)
    the pattern it would have visited next."""

    u: np.ndarray
    pattern: Pattern
    maps: PieceMaps
    cost: float
    iterations: int
    softened: bool
    next_piece: Pattern | None = None


@dataclass(frozen=True)
class Candidate:
    """A plan whose human response a piece predicts, with its certificate (the independent
    re-solve), and where the next step resumes: ``resume`` (before the shift) and whether that
    is a walk (``on_kink``). ``best_iterate``: the plan is the fixed point's best iterate."""

    u: np.ndarray
    predicted_u_human: np.ndarray
    av_states: np.ndarray
    certificate: HumanPlan
    softened: bool
    resume: Pattern
    on_kink: bool
    best_iterate: bool = False

    @property
    def fallback(self) -> str:
        return "best-iterate" if self.best_iterate else ("soft-bounds" if self.softened else "")


@dataclass(frozen=True)
class Iterate:
    """A plan with its certified best response and its bilevel cost at that response."""

    cost: float
    u: np.ndarray
    av_states: np.ndarray
    certificate: HumanPlan
    softened: bool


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
        self.pieces = BestResponsePieces(self.hqp, self.model)
        self._warm = WarmStart()
        self.rejected_walks = 0     # walk results rejected by their certificate (diagnostic)

    def reset(self) -> None:
        """Forget the warm start (pattern, kink flag, previous plan) and the rejected-walk
        count: the controller then plans as a fresh one."""
        self._warm = WarmStart()
        self.rejected_walks = 0

    # ------------------------------------------------------------------ costs
    def bilevel_cost(self, av_x0: np.ndarray, pv_speed: np.ndarray, u_av: np.ndarray,
                     v_human: np.ndarray) -> float:
        """cos(phi) C_e + sin(phi) C_c for AV inputs (PV preview pv_speed) and the human's
        speeds v_H[1..N] (eq. 7)."""
        return bilevel_objective(self.svo, self.avqp.tracking_cost(av_x0, pv_speed, u_av),
                                 v_human, self.human_params.speed_limit_mps)

    def _cost(self, av: AVInstant, u: np.ndarray, v_human: np.ndarray) -> float:
        return bilevel_objective(self.svo, self.avqp.tracking_cost_from(av.ce, u), v_human,
                                 self.human_params.speed_limit_mps)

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

    # ------------------------------------------------------------------ pieces
    def _human_instant(self, av_x0: np.ndarray, h_x0: np.ndarray, pv: np.ndarray
                       ) -> HumanInstant:
        """The human's data with its lead at u = 0: the AV's speeds v_AV[0..N]."""
        free_v = self.avqp.free_response(av_x0, pv)[:, 1]
        return self.pieces.instant(h_x0, np.concatenate([[av_x0[1]], free_v]))

    def _solve_piece_qp(self, h: np.ndarray, q: np.ndarray, av: AVInstant, region: Region
                        ) -> tuple[qp.QPResult, bool]:
        """The piece QP: hard AV bounds; if infeasible, the AV's gap, acceleration and top
        speed rows soft (v_AV >= 0 stays hard, so the human's lead never reverses)."""
        n = self.model.horizon
        rows = self.avqp.rows
        g = np.vstack([self.avqp.G, region.R])
        lo = np.concatenate([av.lo, region.lo])
        hi = np.concatenate([av.hi, region.hi])
        res = qp.solve_dense(h, q, g, lo, hi, n_simple=n, primal_tol=REGION_PRIMAL_TOL)
        if res.ok or region.size:
            # with region rows, an empty intersection means this piece is of no use: the AV
            # does not give up its own bounds to stay in a piece of the human's response
            return res, False
        # the soft speed rows keep their top only; a hard copy keeps v_AV >= 0
        g2 = np.vstack([self.avqp.G, region.R, self.avqp.G[rows.in_g(rows.speed)]])
        lo_top = av.lo.copy()
        lo_top[rows.speed] = -np.inf
        lo2 = np.concatenate([lo_top, region.lo, av.lo[rows.speed]])
        hi2 = np.concatenate([hi, np.full(n, np.inf)])
        soft = np.zeros(g2.shape[0], dtype=bool)
        soft[rows.in_g(rows.states)] = True
        res = qp.solve_dense(h, q, g2, lo2, hi2, n_simple=n, soft_rows=soft,
                             primal_tol=REGION_PRIMAL_TOL)
        if res.ok:
            return qp.QPResult(x=res.x, y=res.y[:n + g.shape[0]], status=res.status,
                               iterations=res.iterations, polished=False), True
        return res, True

    def _solve_from(self, pattern: Pattern, av: AVInstant, hum: HumanInstant
                    ) -> PieceSolution | None:
        """Walk pieces from ``pattern``, at most ``max_piece_iterations`` piece QPs; None if
        the first piece has no QP solution."""
        pattern = pattern.normalized()
        best: PieceSolution | None = None
        visited = {pattern.key()}
        for it in range(1, self.max_piece_iterations + 1):
            maps = self.pieces.piece(pattern, hum)
            if maps is None:
                return None if best is None else replace(best, iterations=it)
            pattern = maps.pattern
            region = self.pieces.region(maps, hum)
            h, q = self._upper_cost(maps, av.ce)
            res, soft = self._solve_piece_qp(h, q, av, region)
            if not res.ok:
                return None if best is None else replace(best, iterations=it)
            cost = self._cost(av, res.x, maps.human_speeds(res.x))
            if best is not None and cost >= best.cost - DESCENT_TOL * (1.0 + abs(best.cost)):
                # no descent across the boundary: the previous plan is a local optimum of the
                # pieces around it (a kink of the best response)
                return replace(best, iterations=it)
            best = PieceSolution(u=res.x.copy(), pattern=pattern, maps=maps, cost=cost,
                                 iterations=it, softened=soft)
            lam = res.y[self.avqp.rows.extra]          # the region rows' multipliers
            binding = np.abs(lam) > BIND_TOL * (1.0 + float(np.abs(q).max()))
            if not binding.any():
                return best
            pattern = region.crossed(pattern, lam, binding)
            if pattern.key() in visited:
                return best
            visited.add(pattern.key())
        assert best is not None
        # stopped by the cap: the next step continues the walk from the next piece
        return replace(best, iterations=self.max_piece_iterations, next_piece=pattern)

    def _walk(self, pattern: Pattern, av: AVInstant, hum: HumanInstant
              ) -> tuple[Candidate | None, int]:
        """The region-constrained piece walk from ``pattern``, certified by a best response.
        Returns the candidate (None when the walk fails) and the piece QPs it took."""
        sol = self._solve_from(pattern, av, hum)
        if sol is None:
            return None, 1
        av_states, br = self._certify(hum.x0, sol.u, av.x0, av.pv)
        if br.status not in ("solved", "solved-soft"):
            return None, sol.iterations
        pred = sol.maps.predict(sol.u)
        if float(np.max(np.abs(pred - br.u))) > WALK_ACCEPT_TOL:
            # The piece's prediction disagrees with the re-solved best response although the
            # plan satisfies the piece's region rows (seen on a few I-80 steps with d_H within
            # 1e-5 m of d_s; cause not yet understood). Reject the walk; the step goes on down
            # the ladder (fixed point, best iterate), which predicts from a verified piece.
            self.rejected_walks += 1
            return None, sol.iterations
        resume = sol.pattern if sol.next_piece is None else sol.next_piece
        return Candidate(u=sol.u, predicted_u_human=pred, av_states=av_states, certificate=br,
                         softened=sol.softened, resume=resume, on_kink=True), sol.iterations

    def _certify(self, h_x0: np.ndarray, u: np.ndarray, av_x0: np.ndarray, pv: np.ndarray
                 ) -> tuple[np.ndarray, HumanPlan]:
        """The AV's states for inputs u and the independent best response to them."""
        av_states = self.model.predict(av_x0, u, pv)
        return av_states, self.human.plan(h_x0, av_states[:, 1])

    def _iterate(self, av: AVInstant, u: np.ndarray, av_states: np.ndarray, br: HumanPlan,
                 softened: bool) -> Iterate:
        return Iterate(cost=self._cost(av, u, br.states[1:, 1]), u=u, av_states=av_states,
                       certificate=br, softened=softened)

    # ------------------------------------------------------------------ planning
    def _fixed_point(self, pattern: Pattern, av: AVInstant, hum: HumanInstant,
                     best: Iterate | None) -> tuple[Candidate | None, Iterate | None, int]:
        """Step 1 of ``plan``: piece QP of W (AV bounds only), re-solve, next W; returns the
        converged candidate (or None), the best certified iterate and the piece QPs solved."""
        no_region = Region.empty(self.model.horizon)
        iterations = 0
        for _ in range(FIXED_POINT_ITERATIONS):
            pattern = pattern.normalized()
            maps = self.pieces.piece(pattern, hum)
            if maps is None:
                break
            pattern = maps.pattern
            h, q = self._upper_cost(maps, av.ce)
            res, soft = self._solve_piece_qp(h, q, av, no_region)
            iterations += 1
            if not res.ok:
                break
            u = res.x.copy()
            if best is not None and np.array_equal(u, best.u):
                # same plan as before (always so at phi = 0, where the piece does not enter
                # the cost): its best response is already known
                av_states, br = best.av_states, best.certificate
            else:
                av_states, br = self._certify(hum.x0, u, av.x0, av.pv)
            if br.status != "solved" or br.duals is None:
                break
            pred = maps.predict(u)
            it = self._iterate(av, u, av_states, br, soft)
            if best is None or it.cost < best.cost:
                best = it
            if float(np.max(np.abs(pred - br.u))) <= CONVERGED_TOL:
                return Candidate(u=u, predicted_u_human=pred, av_states=av_states,
                                 certificate=br, softened=soft, resume=pattern,
                                 on_kink=False), best, iterations
            pattern = self.pieces.pattern_of(br.duals)
        return None, best, iterations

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
        for name, value in (("av_state", av_x0), ("human_state", h_x0), ("pv_speed", pv)):
            if not np.all(np.isfinite(value)):
                raise ValueError(f"{name} must be finite, got {value!r}")
        av, hum = self.avqp.instant(av_x0, pv), self._human_instant(av_x0, h_x0, pv)
        warm = self._warm
        pattern = warm.pattern
        iterations = 0
        best: Iterate | None = None
        cand: Candidate | None = None
        if pattern is not None and warm.on_kink:
            # the last step's optimum sat on a kink of the best response: walk from its pattern
            cand, it_w = self._walk(pattern, av, hum)
            iterations += it_w
            if cand is None:
                pattern = None
        if cand is None and pattern is None:
            u_ego, _, _, _ = self.egoistic.solve_inputs(av_x0, pv)
            av_states, br = self._certify(h_x0, u_ego, av_x0, pv)
            iterations += 1
            if br.status == "solved" and br.duals is not None:
                pattern = self.pieces.pattern_of(br.duals)
                best = self._iterate(av, u_ego, av_states, br, False)
        # In the kink regime (the last step's optimum was on a piece boundary) the fixed point
        # does not settle, so a failed warm walk restarts the walk, not the fixed point.
        if cand is None and pattern is not None and not warm.on_kink:
            cand, best, it_f = self._fixed_point(pattern, av, hum, best)
            iterations += it_f
        if cand is None and best is not None:
            assert best.certificate.duals is not None
            pattern_b = self.pieces.pattern_of(best.certificate.duals)
            cand, it_w = self._walk(pattern_b, av, hum)
            iterations += it_w
            if cand is None:
                # the walk found no piece QP (degenerate standstill steps): keep the best
                # iterate, whose best response is known; predict it from that response's own
                # piece, which passes through the plan, and certify as usual
                maps_b = self.pieces.piece(pattern_b.normalized(), hum)
                if maps_b is not None:
                    cand = Candidate(u=best.u, predicted_u_human=maps_b.predict(best.u),
                                     av_states=best.av_states, certificate=best.certificate,
                                     softened=best.softened, resume=maps_b.pattern,
                                     on_kink=False, best_iterate=True)
        if cand is not None:
            u, u_h, av_states, certificate = (cand.u, cand.predicted_u_human, cand.av_states,
                                              cand.certificate)
            status, fallback = "solved", cand.fallback
            br_error = float(np.max(np.abs(certificate.u - u_h)))
            self._warm = WarmStart(pattern=cand.resume.shifted(), on_kink=cand.on_kink,
                                   previous_u=u.copy())
        else:
            status = "fallback"
            if warm.previous_u is not None:
                u = shift_inputs(warm.previous_u)
                fallback = "previous-shifted"
            else:
                u, _, _, _ = self.egoistic.solve_inputs(av_x0, pv)
                fallback = "egoistic"
            av_states, certificate = self._certify(h_x0, u, av_x0, pv)
            u_h = certificate.u          # no KKT prediction: the plan is not certified
            br_error = float("nan")
            self._warm = WarmStart(pattern=None, on_kink=warm.on_kink, previous_u=u.copy())
        human_states = self.model.predict(h_x0, u_h, np.maximum(av_states[:n, 1], 0.0))
        elapsed = time.perf_counter() - t0
        cost = self.bilevel_cost(av_x0, pv, u, human_states[1:, 1])
        return AVPlan(u_av=u, av_states=av_states, u_human=u_h, human_states=human_states,
                      status=status, iterations=iterations, solve_time_s=elapsed,
                      br_error=br_error, fallback=fallback, cost=cost, certificate=certificate)
