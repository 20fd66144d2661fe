"""The socially compatible AV: a bilevel (Stackelberg) MPC (paper Sections III-IV, eq. 5-7, 20).

The AV (leader) minimizes cos(phi) C_e + sin(phi) C_c, C_c = sum_k (v_L - v_H[k])^2, subject to
its own constraints and to the human (follower) playing the best response of eq. 19 to the AV's
plan. The human's QP is replaced by its KKT conditions and the problem is solved as a sequence of
QPs over pieces of the best response (pieces.py: a piece is a complementarity pattern W of the
human QP, on which the human's solution is affine in the AV's inputs u, valid in a region of
affine inequalities in u):

* In a piece the bilevel problem is a small QP in u (N variables): the AV's cost with v_H(u)
  substituted, the AV's bounds, and the region rows (3N, pieces.Region). It is solved by the
  selected backend, ``solver="daqp" | "osqp" | "cvxpy"`` (piece_qp.py).
* Per control step (``plan``): first a fixed point over patterns (piece QP with the AV's bounds
  only, then the certified best response for that plan; stop when the piece's prediction
  equals it, which certifies the plan as the piece optimum inside its piece). At a kink of the
  best response the fixed point does not settle; then a region-constrained walk
  (``_solve_from``) runs to a local optimum within the step: binding inactive rows join W,
  binding multiplier-sign rows leave it, and since the old optimum lies on the common
  boundary the cost never rises; where crossing all binding rows does not descend, the
  single-row neighbours are tried (ADJACENT_TRIES). It stops at a piece optimum interior to
  its region, or where no tried neighbour lowers the cost by more than DESCENT_TOL
  (relative), or at MAX_PIECE_ITERATIONS (a safeguard; the next step resumes from there).
* At phi = 0 the bilevel cost is C_e alone: the plan is the egoistic QP's optimum and its
  certificate the human's best response to it (the piece of DAQP's active set, KKT-checked;
  a re-solve where the check fails: ``Certifier.by_pattern``; br_error 0 by construction).
* The warm start a step hands the next is one record (``WarmStart``): the final pattern as
  it ended, whether it came from the walk (then the next step walks first), the applied plan,
  and the pattern of the egoistic plan's best response (DAQP's next starting working set).
* Starts: the next step walks first from the last final pattern as it is (its kinks, where
  the human's headway error changes sign, at the same places in the horizon: right at
  cruise, where the optimum's kinks stay put). While speeds change (the PV's preview not
  flat, or the AV accelerating) the kinks belong to times instead, so a step that ended on a
  kink also walks from that pattern shifted one step; except that every PROBE_STEPS-th step,
  and the step after a probe won, walks instead from the pattern delayed by one of
  PROBE_DELAYS (the better optima at cruise keep the kinks a few steps later; after a loss
  the next delay in turn). One second walk a step; it stops after ALT_MAX_QPS piece QPs
  unless it is already cheaper, then resumes where it stopped (its queue and visited pieces
  kept: ``walk_pieces(resume=...)``) to convergence, and is certified only when its piece's
  predicted cost wins. A screen (``_egoistic_may_win``, every SCREEN_STEPS steps:
  the egoistic plan's cost, or its piece optimum's cost where that optimum lies inside its
  region) decides whether the search also runs from the egoistic plan (always when the warm search
  fails); the cheapest certified plan is kept. The screen takes the egoistic plan's best
  response from a walk piece whose region holds it (KKT-certified) or from DAQP without the
  exact polish (``HumanPlanner.screen``): only a screen.
* Every plan is certified (``bilevel.Certifier``): the predicting piece's primal-dual pair is
  checked against the KKT conditions of the human's full QP (real matrices and vectors:
  stationarity, primal feasibility of all rows, dual sign, complementarity), which certifies
  it as the optimum without a re-solve; only where that check fails is the human's QP
  re-solved independently (HumanPlanner with the same backend, DAQP starting from the
  piece's working set, then an exact polish). ``plan.br_error`` is the inf-norm difference
  between the certified best response and the prediction: after a KKT check the
  certificate is the prediction plus one refinement step on the full QP's residuals, so
  br_error estimates the prediction's numerical error; after a re-solve it is the distance
  to the independent answer. The certificate is ``plan.certificate`` (the loop uses it as
  HV0's response; ``certificates`` counts the two kinds). A walk result whose prediction is
  off by more than WALK_ACCEPT_TOL is rejected (counted: ``plan.rejected_walks``,
  ``rejected_walks``). Fallback ladder (never an exception): AV bounds as an exact l1 penalty
  (weight AVParams.soft_bound_weight) -> best certified iterate -> previous plan shifted ->
  egoistic plan.
* BLAS threads: ``plan`` limits BLAS to one thread (threadpoolctl, about 3 us per call), so a
  direct caller gets the timings of the closed-loop runs.
"""

from __future__ import annotations

import time

import numpy as np
from threadpoolctl import ThreadpoolController

from . import qp
from .av import AVQP, AVInstant, AVPlan, EgoisticController, speed_cap
from .bilevel import (
    ADJACENT_TRIES,
    DESCENT_TOL,
    MAX_SHIFTED_STEPS,
    BilevelCost,
    Candidate,
    Certifier,
    Iterate,
    PieceSolution,
    WarmStart,
    bilevel_objective,
    walk_pieces,
)
from .human import HumanPlan, HumanPlanner, HumanQP
from .model import LongitudinalModel, shift_inputs
from .params import AVParams, HumanParams, HumanWeights
from .piece_qp import PieceCost, Solver, make_piece_solver
from .pieces import BestResponsePieces, HumanInstant, Pattern, PieceMaps, Region

__all__ = ["ADJACENT_TRIES", "MAX_PIECE_ITERATIONS", "StackelbergController",
           "bilevel_objective"]

# Cap on the piece QPs of one step's walk (a safeguard: the walk stops earlier, at a piece
# whose optimum is interior to its region or where no adjacent piece descends; bench/
# controller.py reports how many a step takes).
MAX_PIECE_ITERATIONS = 30
FIXED_POINT_ITERATIONS = 3
CONVERGED_TOL = 1e-7    # m/s^2: piece prediction vs the certified best response
WALK_ACCEPT_TOL = 1e-5  # m/s^2: a walk result whose prediction is off by more is rejected
# The starts (module docstring, ``_alternatives``). Measured on the pi/4 commute and the
# stop-and-go profile (bench section 3: share of commute states within 0.1% of nested SLSQP;
# piece QPs per step, commute / stop-go; issue 12's note has the whole table):
#   last pattern shifted, delays (2, 1, 3) every 2nd step (before):   96% of 49, 6.95 / 4.69
#   last pattern as it is, nothing else:      88% of 50 (procrastinates at a departure: the
#                                             AV keeps planning to go in 1 s), 4.78 / 3.75
#   as it is, one other offset every step:    98% of 50, 6.53 / 4.62
#   the same every 2nd step:                  78% of 50, 4.99 / 3.84
#   shifted walk while speeds change, probes (1, 2, 3) only at a steady cruise, second walks
#   cut at 4 QPs:                             98% of 50 and of 100, 3.77 / 3.54
#   this rule (probes also while speeds change, delay 2 first; a cut second walk that
#   wins runs on):                            98% of 50, 99% of 99 (one state +2.0%),
#                                             about 3.9 / 3.8
#   the same, the shifted pattern also among the probes: 99% of 100; SHIFT_ACCEL_TOL 0.05: 92%
#   this rule with one second walk a step (no shifted walk on a probe step): 98% of 50, 99%
#   of 100 (step 2420 +1.8%), 3.81 / 3.70, p99 of QPs 14 -> 11 / 13 -> 11
SHIFT_PV_TOL = 0.2      # m/s: the PV's preview changes by more over the horizon
SHIFT_ACCEL_TOL = 0.1   # m/s^2: the AV accelerates by more
PROBE_DELAYS = (2, 1, 3)   # 2 first: the cruise tests' better optima have kinks 2 later
PROBE_STEPS = 8
ALT_MAX_QPS = 4         # piece QPs of a second walk before it is compared
SCREEN_STEPS = 4
_BLAS = ThreadpoolController()


class StackelbergController:
    """Bilevel Stackelberg MPC of the socially compatible AV (public API, DESIGN.md).

    ``solver``: "daqp" (default), "osqp" or "cvxpy" for the piece QPs and the certificate
    (piece_qp.py, HumanPlanner's backend). ``limit_blas_threads``: plan() runs with one BLAS
    thread (threadpoolctl), as the closed-loop runs do; the matrices are 30-120 wide, where
    OpenBLAS threads only add wake-up latency (TOOLS.md: p99 24 ms -> 6.3 ms)."""

    def __init__(self, weights: HumanWeights, svo: float, tau_h: float, speed_limit: float,
                 av_params: AVParams | None = None, model: LongitudinalModel | None = None,
                 standstill_gap_m: float = 5.0, solver: Solver = "daqp",
                 max_piece_iterations: int = MAX_PIECE_ITERATIONS,
                 limit_blas_threads: bool = True) -> None:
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
        self.egoistic = EgoisticController(self.params, self.model,
                                           v_max_mps=speed_cap(self.params,
                                                               np.array([speed_limit])))
        self.avqp: AVQP = self.egoistic.qp
        self.solver: Solver = solver
        n = self.model.horizon
        self._qp = make_piece_solver(solver, self.avqp.G, n, self.params.soft_bound_weight)
        self.human = HumanPlanner(self.human_params, self.model, backend=solver)
        self.hqp: HumanQP = self.human.qp
        self.pieces = BestResponsePieces(self.hqp, self.model)
        self.limit_blas_threads = bool(limit_blas_threads)
        self.costs = BilevelCost(self.svo, self.avqp, speed_limit, factor=solver == "cvxpy")
        self._no_region = Region.empty(n)
        self._warm = WarmStart()
        self._step_ego: tuple[np.ndarray, np.ndarray, HumanPlan] | None = None
        self._step_pieces: list[tuple[PieceMaps, Region]] = []   # this step's walk pieces
        self._step_u_ego: np.ndarray | None = None       # this step's egoistic plan
        self._screen_duals: np.ndarray | None = None     # ... its screened response's duals
        self.rejected_walks = 0     # walk results rejected by their certificate (diagnostic)
        self.plans = 0              # plans since construction or reset()
        self._step_count = 0        # steps since construction or reset() (the starts' cadence)
        self._probe_index = 0       # the delay (PROBE_DELAYS) the next probe tries
        self._probe_won = False     # the last probe won (then it runs again)
        self.cert = Certifier(self.human, self.pieces, self.model)
        # certified best responses: by the KKT check of a prediction, or by a re-solve
        self.certificates = self.cert.counts

    def reset(self) -> None:
        """Forget the warm start (pattern, kink flag, previous plan, egoistic hint, the OSQP /
        cvxpy solvers' primal-dual warm starts) and the counters: the controller then plans
        as a fresh one."""
        self._warm = WarmStart()
        self._step_ego, self._step_u_ego, self._screen_duals = None, None, None
        self._step_pieces = []
        self.rejected_walks = 0
        self.plans = 0
        self._step_count = 0
        self._probe_index = 0
        self._probe_won = False
        self.cert.reset()
        self._qp.reset()
        self.human.reset()

    # ------------------------------------------------------------------ costs
    def bilevel_cost(self, av_x0: np.ndarray, pv_speed: np.ndarray, u_av: np.ndarray,
                     v_human: np.ndarray) -> float:
        """cos(phi) C_e + sin(phi) C_c for AV inputs (PV preview pv_speed) and the human's
        speeds v_H[1..N] (eq. 7)."""
        return bilevel_objective(self.svo, self.avqp.tracking_cost(av_x0, pv_speed, u_av),
                                 v_human, self.human_params.speed_limit_mps)

    # ------------------------------------------------------------------ pieces
    def _human_instant(self, av_x0: np.ndarray, h_x0: np.ndarray, pv: np.ndarray
                       ) -> HumanInstant:
        """The human's data with its lead at u = 0: the AV's speeds v_AV[0..N]."""
        free_v = self.avqp.free_response(av_x0, pv)[:, 1]
        return self.pieces.instant(h_x0, np.concatenate([[av_x0[1]], free_v]))

    def _solve_piece_qp(self, cost: PieceCost, av: AVInstant, region: Region
                        ) -> tuple[qp.QPResult, bool]:
        """The piece QP: hard AV bounds; if infeasible and without region rows, the AV's gap,
        acceleration and top speed rows as an exact l1 penalty (piece_qp.SoftBounds)."""
        res = self._qp.solve(cost, av.lo, av.hi, region.R, region.lo, region.hi)
        if res.ok or region.size:
            # with region rows, an empty intersection means this piece is of no use: the AV
            # does not give up its own bounds to stay in a piece of the human's response
            return res, False
        return self._qp.solve_soft(cost, av.lo, av.hi), True

    def _egoistic_inputs(self, av: AVInstant) -> np.ndarray:
        """The egoistic plan (phi = 0) through the selected backend, DAQP if it fails; once
        per step."""
        if self._step_u_ego is None:
            self._step_u_ego = self._egoistic_qp(av)
        return self._step_u_ego

    def _egoistic_qp(self, av: AVInstant) -> np.ndarray:
        """The egoistic QP (phi = 0) solved."""
        cost = PieceCost(h=self.avqp.H, q=av.q, w=self.costs.w_egoistic, fixed=True)
        res, _ = self._solve_piece_qp(cost, av, self._no_region)
        if res.ok:
            return res.x.copy()
        u, _, _, _ = self.egoistic.solve_inputs(av.x0, av.pv)
        return u

    def _solve_from(self, pattern: Pattern, av: AVInstant, hum: HumanInstant,
                    limit: int | None = None, resume: PieceSolution | None = None
                    ) -> PieceSolution | None:
        """The piece walk from ``pattern`` (``bilevel.walk_pieces``), at most ``limit``
        (default ``max_piece_iterations``) piece QPs, or a capped walk ``resume`` continued;
        its pieces are kept for this step."""

        def solve(maps: PieceMaps, region: Region) -> tuple[PieceCost, qp.QPResult, bool]:
            cost_qp = self.costs.piece(maps.vh0, maps.Vh, av.ce)
            res, soft = self._solve_piece_qp(cost_qp, av, region)
            return cost_qp, res, soft

        return walk_pieces(self.pieces, hum, pattern, solve,
                           lambda u, maps: self.costs.total(av.ce, u, maps.human_speeds(u)),
                           self.avqp.rows.extra,
                           self.max_piece_iterations if limit is None else limit,
                           self._step_pieces, resume)

    def _walk(self, pattern: Pattern, av: AVInstant, hum: HumanInstant,
              limit: int | None = None) -> tuple[Candidate | None, int]:
        """The region-constrained piece walk from ``pattern`` (at most ``limit`` piece QPs,
        ``_solve_from``), certified by a best response. Returns the candidate (None when the
        walk fails) and the piece QPs it took."""
        sol = self._solve_from(pattern, av, hum, limit)
        if sol is None:
            return None, 1
        return self._certified(sol, av, hum), sol.iterations

    def _certified(self, sol: PieceSolution, av: AVInstant, hum: HumanInstant
                   ) -> Candidate | None:
        """A walk's result certified by a best response (``Certifier.piece``); None when the
        certificate fails or disagrees with the piece's prediction."""
        av_states, br, pred = self.cert.piece(sol.maps, sol.u, hum, av)
        if br.status not in ("solved", "solved-soft"):
            return None
        if float(np.max(np.abs(pred - br.u))) > WALK_ACCEPT_TOL:
            # The piece's prediction disagrees with the certified best response although the
            # plan satisfies the piece's region rows (seen on a few I-80 steps with d_H within
            # 1e-5 m of d_s; cause not yet understood). Reject the walk; the step goes on down
            # the ladder (fixed point, best iterate), which predicts from a verified piece.
            self.rejected_walks += 1
            return None
        resume = sol.pattern if sol.next_piece is None else sol.next_piece
        return Candidate(u=sol.u, predicted_u_human=pred, av_states=av_states, certificate=br,
                         softened=sol.softened, resume=resume, on_kink=True,
                         converged=sol.next_piece is None)

    def _egoistic_hint(self) -> Pattern | None:
        """The pattern of this step's egoistic best response, shifted (the next step's hint),
        or the last hint shifted when this step did not compute it."""
        duals = self._step_ego[2].duals if self._step_ego is not None else self._screen_duals
        if self._step_ego is not None or self._screen_duals is not None:
            return None if duals is None else self.pieces.pattern_of(duals).shifted()
        return None if self._warm.egoistic is None else self._warm.egoistic.shifted()

    def _egoistic_response(self, av: AVInstant, hum: HumanInstant
                           ) -> tuple[np.ndarray, np.ndarray, HumanPlan]:
        """The egoistic plan, its states and its best response (re-solved, DAQP starting
        from the last step's egoistic response pattern, shifted), once per step."""
        if self._step_ego is not None:
            return self._step_ego
        u_ego = self._egoistic_inputs(av)
        av_states = self.model.predict(av.x0, u_ego, av.pv)
        br = self.cert.in_pieces(u_ego, av, hum, self._step_pieces)
        if br is None:
            start = self._warm.egoistic if self._warm.egoistic is not None else \
                self._warm.pattern
            av_states, br = self.cert.resolve(u_ego, av, hum, start)
        self._step_ego = (u_ego, av_states, br)
        return self._step_ego

    def _iterate(self, av: AVInstant, u: np.ndarray, av_states: np.ndarray, br: HumanPlan,
                 softened: bool) -> Iterate:
        return Iterate(cost=self.costs.total(av.ce, u, br.states[1:, 1]), u=u, av_states=av_states,
                       certificate=br, softened=softened)

    # ------------------------------------------------------------------ planning
    def _fixed_point(self, pattern: Pattern, av: AVInstant, hum: HumanInstant,
                     best: Iterate | None) -> tuple[Candidate | None, Iterate | None, int]:
        """Step 1 of ``plan``: piece QP of W (AV bounds only), re-solve, next W; returns the
        converged candidate (or None), the best certified iterate and the piece QPs solved."""
        iterations = 0
        for _ in range(FIXED_POINT_ITERATIONS):
            pattern = pattern.normalized()
            maps = self.pieces.piece(pattern, hum)
            if maps is None:
                break
            pattern = maps.pattern
            res, soft = self._solve_piece_qp(self.costs.piece(maps.vh0, maps.Vh, av.ce), av,
                                             self._no_region)
            iterations += 1
            if not res.ok:
                break
            u = res.x.copy()
            if best is not None and np.array_equal(u, best.u):
                # same plan as before (always so at phi = 0, where the piece does not enter
                # the cost): its best response is already known
                av_states, br = best.av_states, best.certificate
            else:
                av_states, br, _ = self.cert.piece(maps, u, hum, av)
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

    def _cand_cost(self, av: AVInstant, cand: Candidate) -> float:
        """A candidate's bilevel cost at its certified best response (eq. 7)."""
        return self.costs.total(av.ce, cand.u, cand.certificate.states[1:, 1])

    def _egoistic_may_win(self, av: AVInstant, hum: HumanInstant, cand: Candidate) -> bool:
        """A cheap screen for the second start: the egoistic plan, or the optimum of its best
        response's piece (AV bounds only; inside that piece's region, so its predicted cost is
        the true one), is cheaper than ``cand``. Only a screen: the plan kept is chosen on
        certified costs."""
        u_ego = self._egoistic_inputs(av)
        br: HumanPlan | None = None
        if self._step_ego is not None:
            br = self._step_ego[2]
        else:
            br = self.cert.in_pieces(u_ego, av, hum, self._step_pieces)
        if br is None:
            # DAQP's answer without the exact polish is enough to screen with (the plan kept
            # is chosen on certified costs); it also gives the next step's hint
            av_states = self.model.predict(av.x0, u_ego, av.pv)
            start = self._warm.egoistic if self._warm.egoistic is not None else \
                self._warm.pattern
            br = self.human.screen(hum.x0, av_states[:, 1],
                                   None if start is None else start.side)
            self._screen_duals = br.duals
        if br.status != "solved" or br.duals is None:
            return False
        c_cand = self._cand_cost(av, cand)
        bar = c_cand - DESCENT_TOL * (1.0 + abs(c_cand))
        if self.costs.total(av.ce, u_ego, br.states[1:, 1]) < bar:
            return True
        maps = self.pieces.piece(self.pieces.pattern_of(br.duals).normalized(), hum)
        if maps is None:
            return False
        res, _ = self._solve_piece_qp(self.costs.piece(maps.vh0, maps.Vh, av.ce), av,
                                      self._no_region)
        if not res.ok or self.costs.total(av.ce, res.x, maps.human_speeds(res.x)) >= bar:
            return False
        # the piece's cost is the true one only inside its region
        region = self.pieces.region(maps, hum)
        ru = region.R @ res.x
        return bool(np.all(ru >= region.lo - 1e-9) and np.all(ru <= region.hi + 1e-9))

    def _alternatives(self, av: AVInstant, step: int) -> tuple[int, ...]:
        """The offset of the last pattern (``_offset_pattern``) walked beside it, one per
        step: every PROBE_STEPS-th step and after a probe won, delayed by one of
        PROBE_DELAYS (the next one after a loss); otherwise shifted (-1) while speeds change
        (the PV's preview not flat or the AV accelerating: kinks tied to times, not to
        horizon positions). A probe step used to walk the shifted pattern too: such steps
        were 38 of the commute's 60 slowest (11 of 12 on stop-and-go); without that second
        walk the p99 of piece QPs per step is 11 instead of 14, bench section 3 unchanged."""
        if step % PROBE_STEPS == 0 or self._probe_won:
            # also while speeds change: a cruise that decelerates gently (|a| > 0.1 m/s^2)
            # keeps worse optima for 40 steps without it (commute steps 3491-3527: +0.9%)
            return (PROBE_DELAYS[self._probe_index],)
        if abs(av.pv[-1] - av.pv[0]) > SHIFT_PV_TOL or abs(av.x0[2]) > SHIFT_ACCEL_TOL:
            return (-1,)
        return ()

    def _offset_pattern(self, pattern: Pattern, d: int) -> Pattern:
        """The last step's final pattern shifted one step (d = -1: its kinks at the same
        times) or delayed by d > 0 steps."""
        return pattern.shifted() if d < 0 else self._delayed(pattern, d)

    def _delayed(self, pattern: Pattern, d: int) -> Pattern:
        """``pattern`` d steps later: each block of N rows moved toward the horizon's end, its
        first row repeated (the inverse direction of ``Pattern.shifted``)."""
        n = self.model.horizon
        blocks = pattern.side.reshape(4, n)
        side = np.concatenate([blocks[:, :1].repeat(d, axis=1), blocks[:, :n - d]], axis=1)
        return Pattern(side.reshape(-1), pattern.rows)

    def _search(self, start: Pattern | None, on_kink: bool, av: AVInstant, hum: HumanInstant
                ) -> tuple[Candidate | None, int]:
        """Steps 1-2 of ``plan`` from one start: the pattern ``start`` (walk first when
        ``on_kink``) or, for None, the egoistic plan's best response. Returns the candidate
        (None: go down the fallback ladder) and the piece QPs solved."""
        pattern = start
        iterations = 0
        best: Iterate | None = None
        cand: Candidate | None = None
        if pattern is not None and on_kink:
            # the last step's optimum sat on a kink of the best response: walk from its pattern
            cand, it_w = self._walk(pattern, av, hum)
            iterations += it_w
            if cand is None:
                pattern = None
        if cand is None and pattern is None:
            u_ego, av_states, br = self._egoistic_response(av, hum)
            iterations += 1
            if br.status == "solved" and br.duals is not None:
                pattern = self.pieces.pattern_of(br.duals)
                best = self._iterate(av, u_ego, av_states, br, False)
        # In the kink regime (the last step's optimum was on a piece boundary) the fixed point
        # does not settle, so a failed warm walk restarts the walk, not the fixed point.
        if cand is None and pattern is not None and not on_kink:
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
        return cand, iterations

    def _alternative_walk(self, start: Pattern, first: Pattern, cand: Candidate,
                          av: AVInstant, hum: HumanInstant) -> tuple[Candidate | None, int]:
        """A second walk, from ``start``: at most ALT_MAX_QPS piece QPs, then, if it is
        already cheaper than ``cand`` (the walk from ``first``), resumed to convergence (a
        fresh walk from its next piece, as before, re-solved the pieces around its best one:
        commute steps of 10 or more piece QPs 224 -> 97, stop-and-go 59 -> 11). Returns
        the candidate if it beats ``cand`` (else None) and the piece QPs solved. Only a walk
        that beats ``cand`` at its piece's predicted cost is certified (a losing one is
        dropped uncertified: where the prediction holds, which the certificate checks to
        WALK_ACCEPT_TOL, it is the true cost)."""
        if start.normalized().key() == first.normalized().key():
            return None, 0          # an offset that moves no kink would walk the same way
        sol = self._solve_from(start, av, hum, min(self.max_piece_iterations, ALT_MAX_QPS))
        if sol is None:
            return None, 1
        iterations = sol.iterations
        c_cand = self._cand_cost(av, cand)
        if sol.cost >= c_cand:
            return None, iterations
        sols = [sol]
        if sol.next_piece is not None:
            # the cut walk resumed where it stopped (its queue and visited pieces kept)
            more = self._solve_from(sol.next_piece, av, hum, resume=sol)
            iterations += 1 if more is None else more.iterations
            if more is not None and more.cost < sol.cost:
                sols.insert(0, more)
        for s in sols:              # the walk run on first; if it fails, where it was cut
            alt = self._certified(s, av, hum)
            if alt is not None:
                return (alt if self._cand_cost(av, alt) < c_cand else None), iterations
        return None, iterations

    def plan(self, av_state: np.ndarray, human_state: np.ndarray,
             pv_speed: np.ndarray) -> AVPlan:
        """One planning instant: the AV's inputs and the predicted human best response.

        1. Fixed point over patterns: solve the piece QP of pattern W (AV bounds only),
           certify the human's best response to the resulting plan (the full QP's KKT
           conditions at the prediction, else a re-solve: ``bilevel.Certifier``), and stop
           when the piece's prediction equals it (then the plan is the piece optimum and lies
           inside the piece: a certified local solution). Otherwise take the best response's
           pattern and repeat, at most FIXED_POINT_ITERATIONS times.
        2. If that does not settle, start the region-constrained piece walk (``_solve_from``)
           from the pattern of the best certified iterate, which lies in its own piece by
           construction, so the walk can only lower the bilevel cost.
        Steps 1-2 run from the warm start (the last step's final pattern) and, where due,
        from that pattern shifted or delayed and from the egoistic plan's best response
        (module docstring, ``_alternatives``, ``SCREEN_STEPS``); the cheapest certified plan
        is kept.
        3. Fallbacks: previous plan shifted, then the egoistic plan.

        Raises ValueError unless av_state and human_state have shape (3,) and pv_speed (N,),
        all finite.
        """
        t0 = (time.perf_counter(), time.thread_time())
        n = self.model.horizon
        av_x0 = np.asarray(av_state, dtype=float)
        h_x0 = np.asarray(human_state, dtype=float)
        pv = np.asarray(pv_speed, dtype=float)
        for name, value, shape in (("av_state", av_x0, (3,)), ("human_state", h_x0, (3,)),
                                   ("pv_speed", pv, (n,))):
            if value.shape != shape:
                raise ValueError(f"{name} must have shape {shape} ([gap m, speed m/s, accel "
                                 f"m/s^2] or the PV's N speeds), got {value.shape}")
            if not np.all(np.isfinite(value)):
                raise ValueError(f"{name} must be finite, got {value!r}")
        if self.limit_blas_threads:
            with _BLAS.limit(limits=1, user_api="blas"):
                return self._plan(av_x0, h_x0, pv, t0)
        return self._plan(av_x0, h_x0, pv, t0)

    def _plan_egoistic(self, av: AVInstant, hum: HumanInstant, h_x0: np.ndarray,
                       t0: tuple[float, float]) -> AVPlan | None:
        """phi = 0: the bilevel cost is C_e alone, so the plan is the egoistic QP's optimum
        and the human's best response to it (``Certifier.by_pattern``: no walk; br_error 0 by
        construction). None when either QP fails (then the usual search and its ladder)."""
        n = self.model.horizon
        cost = PieceCost(h=self.avqp.H, q=av.q, w=self.costs.w_egoistic, fixed=True)
        res, soft = self._solve_piece_qp(cost, av, self._no_region)
        if not res.ok:
            return None
        u = res.x.copy()
        # DAQP starts from the last step's working set (its workspace, qp.DaqpWorkspace), its
        # active set's piece certified by a KKT check (Certifier.by_pattern)
        av_states, certificate = self.cert.by_pattern(u, av, hum)
        if certificate.status != "solved":
            return None
        self._warm = WarmStart(previous_u=u.copy())
        human_states = self.model.predict(h_x0, certificate.u,
                                          np.maximum(av_states[:n, 1], 0.0))
        self.plans += 1
        return AVPlan(u_av=u, av_states=av_states, u_human=certificate.u.copy(),
                      human_states=human_states, status="solved", iterations=1,
                      solve_time_s=time.perf_counter() - t0[0], br_error=0.0,
                      fallback="soft-bounds" if soft else "",
                      cost=self.bilevel_cost(av.x0, av.pv, u, human_states[1:, 1]),
                      certificate=certificate, rejected_walks=0,
                      cpu_time_s=time.thread_time() - t0[1])

    def _plan(self, av_x0: np.ndarray, h_x0: np.ndarray, pv: np.ndarray,
              t0: tuple[float, float]) -> AVPlan:
        """``plan`` on validated inputs (t0: when the call started, wall and thread CPU
        clocks)."""
        n = self.model.horizon
        rejected0 = self.rejected_walks
        self._step_ego = None
        self._step_u_ego = None
        self._screen_duals = None
        self._step_pieces = []
        av, hum = self.avqp.instant(av_x0, pv), self._human_instant(av_x0, h_x0, pv)
        if self.svo == 0.0:
            egoistic = self._plan_egoistic(av, hum, h_x0, t0)
            if egoistic is not None:
                return egoistic
        warm = self._warm
        cand, iterations = self._search(warm.pattern, warm.on_kink, av, hum)
        step = self._step_count
        self._step_count += 1
        for d in self._alternatives(av, step):
            if warm.pattern is None or cand is None or not cand.on_kink:
                break
            alt, it_d = self._alternative_walk(self._offset_pattern(warm.pattern, d),
                                               warm.pattern, cand, av, hum)
            iterations += it_d
            if d > 0:
                self._probe_won = alt is not None
                if alt is None:
                    self._probe_index = (self._probe_index + 1) % len(PROBE_DELAYS)
            if alt is not None:
                cand = alt
        if warm.pattern is not None and (cand is None or (
                step % SCREEN_STEPS == 0 and self._egoistic_may_win(av, hum, cand))):
            # two starts, the better kept: the warm start (the last pattern) can end in a
            # worse local optimum than the egoistic plan's piece (measured on the commute:
            # up to 0.7% above a nested SLSQP from the egoistic plan)
            alt, it_e = self._search(None, False, av, hum)
            iterations += it_e
            if alt is not None and (cand is None or self._cand_cost(av, alt)
                                    < self._cand_cost(av, cand)):
                cand = alt
        if cand is not None:
            u, u_h, av_states, certificate = (cand.u, cand.predicted_u_human, cand.av_states,
                                              cand.certificate)
            status, fallback = "solved", cand.fallback
            br_error = float(np.max(np.abs(certificate.u - u_h)))
            self._warm = WarmStart(pattern=cand.resume, on_kink=cand.on_kink,
                                   previous_u=u.copy(), egoistic=self._egoistic_hint())
        else:
            status = "fallback"
            shifted = 0
            if warm.previous_u is not None and warm.shifted_steps < MAX_SHIFTED_STEPS:
                u = shift_inputs(warm.previous_u)
                fallback = "previous-shifted"
                shifted = warm.shifted_steps + 1
            else:
                u, _, _, _ = self.egoistic.solve_inputs(av_x0, pv)
                fallback = "egoistic"
            av_states, certificate = self.cert.resolve(u, av, hum, None)
            u_h = certificate.u          # no KKT prediction: the plan is not certified
            br_error = float("nan")
            self._warm = WarmStart(pattern=None, on_kink=warm.on_kink, previous_u=u.copy(),
                                   shifted_steps=shifted, egoistic=self._egoistic_hint())
        human_states = self.model.predict(h_x0, u_h, np.maximum(av_states[:n, 1], 0.0))
        elapsed, cpu = time.perf_counter() - t0[0], time.thread_time() - t0[1]
        cost = self.bilevel_cost(av_x0, pv, u, human_states[1:, 1])
        self.plans += 1
        return AVPlan(u_av=u, av_states=av_states, u_human=u_h, human_states=human_states,
                      status=status, iterations=iterations, solve_time_s=elapsed,
                      br_error=br_error, fallback=fallback, cost=cost, certificate=certificate,
                      rejected_walks=self.rejected_walks - rejected0, cpu_time_s=cpu)
