"""The socially compatible AV: a bilevel (Stackelberg) MPC (paper Sections III-IV, eq. 5-7, 20).

The AV (leader) minimizes cos(phi) C_e + sin(phi) C_c, C_c = sum_k (v_L - v_H[k])^2, subject to
its own constraints and to the human (follower) playing the best response of eq. 19 to the
AV's plan. The human's QP is replaced by its KKT conditions and the problem is solved as a
sequence of QPs over pieces of the best response (pieces.py: on a complementarity pattern W of
the human QP the human's solution is affine in the AV's inputs u, valid in a region of affine
inequalities in u). In a piece the bilevel problem is a small QP in u (``BilevelCost.piece``),
solved by the selected backend (``solver="daqp" | "osqp" | "cvxpy"``, piece_qp).

One control step (``plan``):

1. From the last step's final pattern (``WarmStart``): the fixed point over patterns
   (``PieceSearch.fixed_point``), or, where the last optimum sat on a kink of the best
   response, the region-constrained piece walk (``walk.walk_pieces``), which only descends
   and stops at a local optimum within the step.
2. Second starts (``starts``): the last pattern shifted or delayed, and on a cadence the
   egoistic plan's best response; after a jump in the state the cold search with more starts
   (``starts.cold_starts``); the cheapest certified plan is kept.
3. Every plan is certified (``Certifier``): the predicting piece's primal-dual pair checked
   against the KKT conditions of the human's full QP, else the QP re-solved independently;
   ``plan.br_error`` is the inf-norm difference between certificate and prediction.
4. Fallback ladder, never an exception: AV bounds as an exact l1 penalty -> best certified
   iterate -> previous plan shifted (at most ``max_shifted_steps`` in a row) -> egoistic plan.

At phi = 0 the bilevel cost is C_e alone: the plan is the egoistic QP's optimum and its
certificate the human's best response to it (``Certifier.by_pattern``; br_error 0 by
construction). Every tuning knob is a field of ``StackelbergSettings``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np
from threadpoolctl import ThreadpoolController

from ..av import AVQP, AVPlan, EgoisticController, speed_cap
from ..human import HumanPlanner, HumanQP
from ..model import LongitudinalModel, shift_inputs
from ..params import AVParams, HumanModel, HumanParams, HumanWeights
from ..piece_qp import Solver, make_piece_solver
from ..pieces import BestResponsePieces
from .certifier import Certifier
from .cost import BilevelCost, bilevel_objective
from .records import ControllerStats, WarmStart
from .relaxation import relaxed_params
from .search import PieceSearch, StepContext
from .settings import StackelbergSettings
from .starts import StartSchedule, best_plan, stale

_BLAS = ThreadpoolController()


@dataclass(frozen=True)
class StepClock:
    """When a plan() call started, on the wall clock and the thread's CPU clock."""

    wall_s: float
    cpu_s: float

    @classmethod
    def start(cls) -> StepClock:
        return cls(time.perf_counter(), time.thread_time())

    def wall_elapsed_s(self) -> float:
        return time.perf_counter() - self.wall_s

    def cpu_elapsed_s(self) -> float:
        return time.thread_time() - self.cpu_s


def validated_inputs(av_state: np.ndarray, human_state: np.ndarray, pv_speed: np.ndarray,
                     horizon: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``plan``'s inputs as float arrays; ValueError unless the states have shape (3,), the
    preview (N,), and all are finite."""
    av_x0 = np.asarray(av_state, dtype=float)
    h_x0 = np.asarray(human_state, dtype=float)
    pv = np.asarray(pv_speed, dtype=float)
    for name, value, shape in (("av_state", av_x0, (3,)), ("human_state", h_x0, (3,)),
                               ("pv_speed", pv, (horizon,))):
        if value.shape != shape:
            raise ValueError(f"{name} must have shape {shape} ([gap m, speed m/s, accel "
                             f"m/s^2] or the PV's N speeds), got {value.shape}")
        if not np.all(np.isfinite(value)):
            raise ValueError(f"{name} must be finite, got {value!r}")
    return av_x0, h_x0, pv


def from_human(human: HumanModel, svo: float, speed_limit: float, *,
               av_params: AVParams | None = None, model: LongitudinalModel | None = None,
               solver: Solver = "daqp", settings: StackelbergSettings | None = None
               ) -> StackelbergController:
    """The controller planning against the human model ``human``: its weights, tau_H, d_s, and
    its speed bound and desired speed for the speed limit v_L ``speed_limit``
    (``HumanModel.speeds``; the AV's own speed cap stays v_L's); the other arguments as the
    constructor's. Also ``StackelbergController.from_human``."""
    bound, desired = human.speeds(speed_limit)
    return StackelbergController(
        weights=human.weights, svo=svo, tau_h=human.tau_h_s, speed_limit=speed_limit,
        av_params=av_params, model=model, standstill_gap_m=human.ds_m, solver=solver,
        settings=settings, desired_speed=desired, human_speed_limit=bound)


class StackelbergController:
    """Bilevel Stackelberg MPC of the socially compatible AV (public API, DESIGN.md).

    Parameters
    ----------
    weights, svo, tau_h, speed_limit
        The human's cost weights, the SVO angle phi in [0, pi/4] (radians), the human's
        time headway tau_H (s) and the speed limit v_L (m/s).
    av_params, model
        The AV's parameters (Table I) and the vehicle model (defaults: the paper's).
    standstill_gap_m, desired_speed, human_speed_limit
        The human's d_s (m), desired speed of f_ds (m/s; None: its bound, the paper's), C_c's
        too, and speed bound v_max (m/s; None: v_L, the paper's).
    solver
        ``"daqp"`` (default), ``"osqp"`` or ``"cvxpy"``: the piece QPs' and the
        certificate's backend.
    max_piece_iterations, limit_blas_threads
        Shortcuts for the fields of ``settings`` of the same name.
    settings
        Every tuning knob (``StackelbergSettings``).

    Notes
    -----
    Carried across steps: ``warm`` (``WarmStart``), ``schedule`` (``StartSchedule``), the
    backends' starts and ``stats``; the rest of a step lives in its ``StepContext``."""

    def __init__(self, weights: HumanWeights, svo: float, tau_h: float, speed_limit: float,
                 av_params: AVParams | None = None, model: LongitudinalModel | None = None,
                 standstill_gap_m: float = 5.0, solver: Solver = "daqp",
                 max_piece_iterations: int | None = None,
                 limit_blas_threads: bool | None = None,
                 settings: StackelbergSettings | None = None,
                 desired_speed: float | None = None,
                 human_speed_limit: float | None = None) -> None:
        settings = settings if settings is not None else StackelbergSettings()
        if max_piece_iterations is not None:
            settings = replace(settings, max_piece_iterations=int(max_piece_iterations))
        if limit_blas_threads is not None:
            settings = replace(settings, limit_blas_threads=bool(limit_blas_threads))
        self.settings = settings
        if not (np.isfinite(svo) and -1e-12 <= svo <= np.pi / 4 + 1e-12):
            raise ValueError(f"svo must be an angle in [0, pi/4] radians, got {svo!r}")
        self.svo = float(min(max(svo, 0.0), np.pi / 4))
        self.model = model if model is not None else LongitudinalModel()
        self.params = av_params if av_params is not None else AVParams()
        self.human_params = HumanParams(
            weights, tau_h, standstill_gap_m,
            speed_limit if human_speed_limit is None else human_speed_limit,
            desired_speed_mps=desired_speed)
        self.egoistic = EgoisticController(self.params, self.model,
                                           v_max_mps=speed_cap(self.params,
                                                               np.array([speed_limit])))
        self.avqp: AVQP = self.egoistic.qp
        self.solver: Solver = solver
        self.backend = make_piece_solver(solver, self.avqp.G, self.model.horizon,
                                         self.params.soft_bound_weight)
        self.costs = BilevelCost(self.svo, self.avqp, self.human_params.desired_speed,
                                 factor=solver == "cvxpy", cache_size=settings.hessian_cache)
        self.stats = ControllerStats()
        self.believed_params = self.human_params
        self._build_human_side(self.human_params)
        self.schedule = StartSchedule(settings)
        self.warm = WarmStart()

    def _build_human_side(self, params: HumanParams) -> None:
        """The parts that hold the human's QP (eq. 19) for ``params``: planner, pieces,
        certifier and search. The pieces' pattern-only parts, the piece Hessians and the
        backends' starts do not depend on d_s, so they stay valid across a relaxation."""
        self.human_params = params
        self.human = HumanPlanner(params, self.model, backend=self.solver)
        self.hqp: HumanQP = self.human.qp
        self.pieces = BestResponsePieces(self.hqp, self.model)
        self.cert = Certifier(self.human, self.pieces, self.model, self.settings,
                              self.stats.certificates)
        self.search = PieceSearch(self.avqp, self.costs, self.pieces, self.backend, self.cert,
                                  self.egoistic, self.model, self.settings, self.stats)

    def _relax_model(self, human_state: np.ndarray) -> None:
        """The believed d_s and v_max relaxed to what the human is observed doing
        (``relaxation``)."""
        relaxed = relaxed_params(self.human_params, human_state, self.model.params.rho_s,
                                 self.settings)
        if relaxed is not None:
            params, gaps, speeds = relaxed
            self._build_human_side(params)
            self.stats.relaxations += gaps
            self.stats.speed_relaxations += speeds

    from_human = staticmethod(from_human)

    @property
    def believed_ds_m(self) -> float:
        """The d_s the controller was built with (a relaxed one is ``human_model.ds_m``)."""
        return self.believed_params.standstill_gap_m

    @property
    def human_model(self) -> HumanModel:
        """The human model this controller plans against."""
        p = self.human_params
        return HumanModel(weights=p.weights, tau_h_s=p.tau_h_s, ds_m=p.standstill_gap_m)

    @property
    def plans(self) -> int:
        """Plans since construction or ``reset()``."""
        return self.stats.plans

    @property
    def rejected_walks(self) -> int:
        """Walk results rejected by their certificate since construction or ``reset()``."""
        return self.stats.rejected_walks

    @property
    def certificates(self) -> dict[str, int]:
        """Certified best responses by kind: ``kkt`` (a KKT check) and ``re-solve``."""
        return self.stats.certificates

    def reset(self) -> None:
        """Forget every warm start, the starts' cadence, the counters and a relaxed d_s or
        v_max: the controller then plans as a fresh one."""
        self.warm = WarmStart()
        self.schedule.reset()
        self.stats.reset()
        self.backend.reset()
        if self.human_params != self.believed_params:
            self._build_human_side(self.believed_params)
        self.human.reset()

    def bilevel_cost(self, av_x0: np.ndarray, pv_speed: np.ndarray, u_av: np.ndarray,
                     v_human: np.ndarray) -> float:
        """cos(phi) C_e + sin(phi) C_c for AV inputs (PV preview pv_speed) and the human's
        speeds v_H[1..N] (eq. 7)."""
        return bilevel_objective(self.svo, self.avqp.tracking_cost(av_x0, pv_speed, u_av),
                                 v_human, self.human_params.desired_speed)

    def plan(self, av_state: np.ndarray, human_state: np.ndarray,
             pv_speed: np.ndarray) -> AVPlan:
        """One planning instant: the AV's inputs and the predicted human best response.

        Parameters
        ----------
        av_state, human_state : ndarray, shape (3,)
            [gap m, speed m/s, accel m/s^2] of the AV and of the human behind it.
        pv_speed : ndarray, shape (N,)
            The PV's speed preview.

        Returns
        -------
        AVPlan
            The plan, the certified human response and the step's solver statistics.

        Raises
        ------
        ValueError
            Unless the inputs have these shapes and are finite.
        """
        clock = StepClock.start()
        av_x0, h_x0, pv = validated_inputs(av_state, human_state, pv_speed, self.model.horizon)
        self._relax_model(h_x0)
        if self.settings.limit_blas_threads:
            with _BLAS.limit(limits=1, user_api="blas"):
                return self._plan(av_x0, h_x0, pv, clock)
        return self._plan(av_x0, h_x0, pv, clock)

    def step_context(self, av_x0: np.ndarray, h_x0: np.ndarray, pv: np.ndarray) -> StepContext:
        """A new control step's scratch for validated states (``plan`` makes one a call;
        tools that run parts of ``self.search`` make their own); the backends are told."""
        av = self.avqp.instant(av_x0, pv)
        free_v = self.avqp.free_response(av_x0, pv)[:, 1]
        hum = self.pieces.instant(h_x0, np.concatenate([[av_x0[1]], free_v]))
        self.backend.begin_step(av.lo, av.hi)
        warm, jumped = self.warm, stale(self.warm, av_x0, h_x0, self.settings)
        if jumped:      # the last plan is of another state: no fallback to it
            warm = replace(warm, previous_u=None, shifted_steps=0)
            self.stats.stale_starts += 1
        return StepContext(av=av, hum=hum, warm=warm, compare_cold=jumped)

    def _plan_egoistic(self, ctx: StepContext, clock: StepClock) -> AVPlan | None:
        """phi = 0: the egoistic QP's optimum and the human's best response to it; None when
        either fails (then the usual search and its ladder)."""
        av, n = ctx.av, self.model.horizon
        solved = self.search.solve_piece_qp(self.costs.egoistic(av.q), self.search.no_region)
        res, soft = solved.result, solved.softened
        if not res.ok:
            return None
        u = res.x.copy()
        checked = self.cert.by_pattern(u, av, ctx.hum)
        av_states, certificate = checked.av_states, checked.response
        if certificate.status != "solved":
            return None
        human_states = self.model.predict(ctx.hum.x0, certificate.u,
                                          np.maximum(av_states[:n, 1], 0.0))
        self.warm = WarmStart(previous_u=u.copy(),
                              expected=np.vstack([av_states[1], human_states[1]]))
        self.stats.plans += 1
        return AVPlan(u_av=u, av_states=av_states, u_human=certificate.u.copy(),
                      human_states=human_states, status="solved", iterations=1,
                      solve_time_s=clock.wall_elapsed_s(), br_error=0.0,
                      fallback="soft-bounds" if soft else "",
                      cost=self.bilevel_cost(av.x0, av.pv, u, human_states[1:, 1]),
                      certificate=certificate, rejected_walks=0,
                      cpu_time_s=clock.cpu_elapsed_s())

    def _plan(self, av_x0: np.ndarray, h_x0: np.ndarray, pv: np.ndarray,
              clock: StepClock) -> AVPlan:
        """``plan`` on validated inputs."""
        n = self.model.horizon
        rejected0 = self.stats.rejected_walks
        ctx = self.step_context(av_x0, h_x0, pv)
        if self.svo == 0.0:
            egoistic = self._plan_egoistic(ctx, clock)
            if egoistic is not None:
                return egoistic
        found = best_plan(self.search, self.schedule, ctx)
        plan, iterations = found.plan, found.piece_qps
        warm = ctx.warm
        if plan is not None and plan.predicted_u_human is not None:
            u, u_h, av_states, certificate = (plan.u, plan.predicted_u_human, plan.av_states,
                                              plan.certificate)
            status, fallback = "solved", plan.fallback
            br_error = float(np.max(np.abs(certificate.u - u_h)))
            self.warm = WarmStart(pattern=plan.next_start, on_kink=plan.on_kink,
                                  previous_u=u.copy(), egoistic=self.search.egoistic_hint(ctx))
        else:
            status = "fallback"
            shifted = 0
            if warm.previous_u is not None and \
                    warm.shifted_steps < self.settings.max_shifted_steps:
                u = shift_inputs(warm.previous_u)
                fallback = "previous-shifted"
                shifted = warm.shifted_steps + 1
            else:
                u = self.egoistic.solve_inputs(av_x0, pv)
                fallback = "egoistic"
            resolved = self.cert.resolve(u, ctx.av, ctx.hum, None)
            av_states, certificate = resolved.av_states, resolved.response
            u_h = certificate.u          # no KKT prediction: the plan is not certified
            br_error = float("nan")
            self.warm = WarmStart(pattern=None, on_kink=warm.on_kink, previous_u=u.copy(),
                                  shifted_steps=shifted,
                                  egoistic=self.search.egoistic_hint(ctx))
        human_states = self.model.predict(h_x0, u_h, np.maximum(av_states[:n, 1], 0.0))
        self.warm = replace(self.warm, expected=np.vstack([av_states[1], human_states[1]]))
        cost = self.bilevel_cost(av_x0, pv, u, human_states[1:, 1])
        self.stats.plans += 1
        return AVPlan(u_av=u, av_states=av_states, u_human=u_h, human_states=human_states,
                      status=status, iterations=iterations,
                      solve_time_s=clock.wall_elapsed_s(), br_error=br_error,
                      fallback=fallback, cost=cost, certificate=certificate,
                      rejected_walks=self.stats.rejected_walks - rejected0,
                      cpu_time_s=clock.cpu_elapsed_s())


