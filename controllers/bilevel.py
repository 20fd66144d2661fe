"""Records of the bilevel controller (stackelberg.py): its objective, the warm start one step
hands the next, the walk's intermediate results, and the certification of the human's best
responses (``Certifier``)."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from . import qp
from .av import AVQP, AVInstant
from .human import HumanPlan, HumanPlanner
from .model import LongitudinalModel
from .piece_qp import PieceCost
from .pieces import BestResponsePieces, HumanInstant, Pattern, PieceMaps, Region


def bilevel_objective(svo: float, tracking_cost: float, v_human: np.ndarray,
                      speed_limit_mps: float) -> float:
    """The AV's cost, eq. 7: cos(phi) C_e + sin(phi) C_c with C_c = sum (v_L - v_H[k])^2 over
    the human's speeds v_H[1..N], given C_e (``AVQP.tracking_cost``)."""
    c_c = float(np.sum((speed_limit_mps - v_human) ** 2))
    return float(np.cos(svo) * tracking_cost + np.sin(svo) * c_c)


H_CACHE = 1024     # piece Hessians kept (BilevelCost)


class BilevelCost:
    """The AV's cost (eq. 7) at angle phi, as a number and, on a piece where the human's
    speeds are affine in u (v_H = vh0 + Vh u), as a QP in u. ``factor``: also build the
    factor W with W'W = H/2 of each piece QP (the cvxpy backend's sum-of-squares form)."""

    def __init__(self, svo: float, avqp: AVQP, speed_limit_mps: float, factor: bool) -> None:
        self.svo, self.avqp, self.speed_limit_mps, self.factor = (svo, avqp, speed_limit_mps,
                                                                  factor)
        n = avqp.model.horizon
        # W'W = H/2 factors: H = L L', egoistic W = [L'/sqrt(2); 0]
        lt = np.linalg.cholesky(avqp.H).T
        self.w_egoistic = np.vstack([lt / np.sqrt(2.0), np.zeros((n, n))])
        self._w_c = np.sqrt(np.cos(svo) / 2.0) * lt
        self._no_factor = np.zeros((0, n))
        self._cos, self._sin = float(np.cos(svo)), float(np.sin(svo))
        self._re, self._input_weight = avqp.Re, float(avqp.params.input_weight)
        self._h_c = np.cos(svo) * avqp.H
        self._q_ce = np.cos(svo) * 2.0 * avqp.Re.T
        # H of a piece depends on its Vh alone, which pieces.PieceForm keeps per pattern: H by
        # the identity of Vh (the array itself kept, so an id is never reused while cached)
        self._h_cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def total(self, ce: np.ndarray, u: np.ndarray, v_human: np.ndarray) -> float:
        """cos(phi) C_e + sin(phi) C_c for inputs u (CTH residual at u = 0: ce) and the
        human's speeds v_H[1..N]."""
        # bilevel_objective and AVQP.tracking_cost_from in one (the walk's most frequent call)
        r = self._re @ u + ce
        d = self.speed_limit_mps - v_human
        return float(self._cos * (r @ r + self._input_weight * (u @ u)) + self._sin * (d @ d))

    def _piece_h(self, vh: np.ndarray, s: float) -> np.ndarray:
        """cos(phi) H_e + 2 sin(phi) Vh'Vh, cached by Vh (read-only arrays only)."""
        hit = self._h_cache.get(id(vh))
        if hit is not None and hit[0] is vh:
            return hit[1]
        h = self._h_c + 2.0 * s * (vh.T @ vh)
        if not vh.flags.writeable:
            if len(self._h_cache) >= H_CACHE:
                self._h_cache.clear()
            h.setflags(write=False)
            self._h_cache[id(vh)] = (vh, h)
        return h

    def piece(self, vh0: np.ndarray, vh: np.ndarray, ce: np.ndarray) -> PieceCost:
        """cos(phi) C_e + sin(phi) C_c in u on a piece with v_H = vh0 + Vh u (eq. 7)."""
        s = np.sin(self.svo)
        h = self._h_c
        q = self._q_ce @ ce
        if s > 0:
            h = self._piece_h(vh, s)
            q = q - 2.0 * s * (vh.T @ (self.speed_limit_mps - vh0))
        w = np.vstack([self._w_c, np.sqrt(s) * vh]) if self.factor else self._no_factor
        return PieceCost(h=h, q=q, w=w)


# The previous-shifted rung serves at most this many steps in a row (0.5 s); then the egoistic
# plan. Without the cap an AV whose model of the human is violated by what it observes (HV0
# closer than the believed d_s, so every best response is soft) replayed a standstill plan
# forever behind a PV that drove away (found in the model-mismatch study, issue 11).
MAX_SHIFTED_STEPS = 5


@dataclass(frozen=True)
class WarmStart:
    """What one control step hands the next. ``pattern``: where the next step starts (the last
    step's final pattern), None to start from the egoistic plan's best response.
    ``on_kink``: the last solved step ended in the walk (its optimum on a kink of the best
    response), so the next step walks instead of running the fixed point; a fallback step
    keeps it. ``previous_u``: the last applied plan (the previous-shifted rung);
    ``shifted_steps``: how many steps in a row it has already been shifted (the rung is used
    for at most ``MAX_SHIFTED_STEPS``).
    ``egoistic``: the pattern of the egoistic plan's best response, shifted (DAQP's starting
    working set for the next step's egoistic best response)."""

    pattern: Pattern | None = None
    on_kink: bool = False
    previous_u: np.ndarray | None = None
    shifted_steps: int = 0
    egoistic: Pattern | None = None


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
    # where a walk stopped by its cap resumes (``walk_pieces(resume=...)``): its queue after
    # ``next_piece`` and the patterns it visited; None when the walk converged
    state: WalkState | None = field(default=None, repr=False)


@dataclass(frozen=True, eq=False)
class WalkState:
    """A capped walk's state (``walk_pieces``): the pieces still queued after its next one
    and the keys of the patterns it has visited."""

    queue: list[Pattern | tuple[Region, Pattern, np.ndarray, int]]
    visited: set[bytes]


@dataclass(frozen=True)
class Candidate:
    """A plan whose human response a piece predicts, with its certificate (the independent
    re-solve), and where the next step resumes: ``resume`` and whether that is a walk
    (``on_kink``). ``best_iterate``: the plan is the fixed point's best iterate.
    ``converged``: False when the walk stopped at its cap of piece QPs with a descending
    piece still to try (``resume``)."""

    u: np.ndarray
    predicted_u_human: np.ndarray
    av_states: np.ndarray
    certificate: HumanPlan
    softened: bool
    resume: Pattern
    on_kink: bool
    best_iterate: bool = False
    converged: bool = True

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


ADJACENT_TRIES = 1   # single-row crossings tried when crossing all binding rows does not descend
BIND_TOL = 1e-6      # a region row binds when |lambda| * |row| exceeds this (relative to q)
DESCENT_TOL = 1e-6   # relative: a next piece must lower the cost by more to be taken


def walk_pieces(pieces: BestResponsePieces, hum: HumanInstant, pattern: Pattern,
                solve: Callable[[PieceMaps, Region],
                                tuple[PieceCost, qp.QPResult, bool]],
                cost: Callable[[np.ndarray, PieceMaps], float], region_rows: slice,
                max_iterations: int, seen: list[tuple[PieceMaps, Region]],
                resume: PieceSolution | None = None) -> PieceSolution | None:
    """Walk pieces from ``pattern`` to a local optimum of the bilevel cost, at most
    ``max_iterations`` piece QPs; None if no piece QP has a solution.

    Each piece QP (``solve``: its cost, result and whether the AV bounds were softened) is
    the bilevel problem restricted to the piece's region (AV bounds and region rows, whose
    multipliers are ``region_rows`` of the result's duals). Its optimum on a region boundary
    (binding rows) is also a point of the adjacent pieces, so their optima can only be
    lower: the walk crosses all binding rows at once, and if that piece does not descend,
    each of the (up to ADJACENT_TRIES) single binding rows in turn. It stops at an optimum
    interior to its piece or where no tried adjacent piece descends: a local optimum of the
    bilevel cost (``cost``: the bilevel cost of u on a piece). Every piece visited is
    appended to ``seen`` with its region.

    ``resume``: the result of a walk that its cap stopped (``next_piece`` set): the walk goes
    on from there, with its best piece, its queue and the pieces it visited (``pattern`` is
    then unused), as if it had not been stopped; ``iterations`` counts this call's QPs."""
    best: PieceSolution | None = None
    # the pieces to try next, in order: a pattern, or a single-row crossing not yet made
    # (its pattern is needed only where crossing all binding rows does not descend)
    queue: list[Pattern | tuple[Region, Pattern, np.ndarray, int]]
    if resume is not None and resume.state is not None and resume.next_piece is not None:
        best = resume
        queue = [resume.next_piece, *resume.state.queue]
        visited = set(resume.state.visited)     # ``resume`` itself stays as it was
    else:
        start = pattern.normalized()
        queue = [start]
        visited = {start.key()}
    it = 0

    def take() -> Pattern | None:
        """The next unvisited piece of the queue (popped), None when there is none."""
        while queue:
            item = queue.pop(0)
            if isinstance(item, Pattern):
                return item
            region, crossing, lam, i = item
            one = np.zeros(lam.shape[0], dtype=bool)
            one[i] = True
            p = region.crossed(crossing, lam, one)
            if p.key() not in visited:
                visited.add(p.key())
                return p
        return None

    while it < max_iterations and (nxt := take()) is not None:
        maps = pieces.piece(nxt, hum)
        it += 1
        if maps is None:
            continue
        region = pieces.region(maps, hum)
        seen.append((maps, region))
        cost_qp, res, soft = solve(maps, region)
        if not res.ok:
            continue
        c = cost(res.x, maps)
        if best is not None and c >= best.cost - DESCENT_TOL * (1.0 + abs(best.cost)):
            continue        # no descent across this boundary: try the next neighbour
        best = PieceSolution(u=res.x.copy(), pattern=maps.pattern, maps=maps, cost=c,
                             iterations=it, softened=soft)
        lam = res.y[region_rows]                   # the region rows' multipliers
        binding = np.abs(lam) > BIND_TOL * (1.0 + float(np.abs(cost_qp.q).max()))
        queue = []
        if not binding.any():
            break           # interior to its piece: the piece optimum is a local optimum
        across = region.crossed(maps.pattern, lam, binding)
        if across.key() not in visited:
            visited.add(across.key())
            queue.append(across)
        idx = np.flatnonzero(binding)
        if idx.size > 1:
            for i in idx[np.argsort(-np.abs(lam[idx]))][:ADJACENT_TRIES].tolist():
                queue.append((region, maps.pattern, lam, i))
    if best is None:
        return None
    nxt = take()
    return PieceSolution(u=best.u, pattern=best.pattern, maps=best.maps, cost=best.cost,
                         iterations=it, softened=best.softened, next_piece=nxt,
                         state=None if nxt is None else WalkState(queue, visited))


KKT_TOL = 1e-9       # relative KKT residual up to which a piece's prediction is certified
REGION_TOL = 1e-9    # slack of a region test (unit-norm rows)


class Certifier:
    """The human's best response (eq. 19) to an AV plan, certified, in one of two ways:

    * ``kkt``: a piece's prediction verified by the KKT conditions of the full human QP at
      the predicted primal-dual pair (``HumanPlanner.check_kkt``: the real P, A, q, l, u;
      stationarity, primal feasibility of every row, dual sign, complementarity). Within
      KKT_TOL (relative to 1 + max |q|, the tolerance the exact polish accepts its own answers
      with) the pair is the optimum of the QP, whose u_H is unique. This verifies, it does not
      re-solve. The certificate is the prediction corrected by one refinement step on the full
      QP's residuals, so br_error, their inf-norm difference, estimates the prediction's
      numerical error.
    * ``resolve``: the human's QP re-solved independently by the selected backend (DAQP,
      OSQP or cvxpy, each polished exactly on its active set).

    ``counts``: how many of each (a diagnostic; the bench reports the shares)."""

    def __init__(self, human: HumanPlanner, pieces: BestResponsePieces,
                 model: LongitudinalModel) -> None:
        self.human, self.pieces, self.model = human, pieces, model
        self.counts = {"kkt": 0, "re-solve": 0}

    def reset(self) -> None:
        """Zero the counts (in place: the controller's ``certificates`` is this dict)."""
        self.counts.update({"kkt": 0, "re-solve": 0})

    def resolve(self, u: np.ndarray, av: AVInstant, hum: HumanInstant,
                guess: Pattern | None) -> tuple[np.ndarray, HumanPlan]:
        """The AV's states for inputs u and the human's QP re-solved for them (with DAQP,
        ``guess`` is only its starting working set: it changes the path, not the optimum)."""
        self.counts["re-solve"] += 1
        av_states = self.model.predict(av.x0, u, av.pv)
        return av_states, self.human.plan(hum.x0, av_states[:, 1],
                                          None if guess is None else guess.side)

    def by_pattern(self, u: np.ndarray, av: AVInstant, hum: HumanInstant
                   ) -> tuple[np.ndarray, HumanPlan]:
        """The AV's states for u and the certified best response: the piece of DAQP's active
        set (``HumanPlanner.screen``, no exact polish) certified by ``kkt``; else
        ``resolve``. For the phi = 0 plans, whose one best response per step is all there is
        to certify: the piece's form is cached by pattern, so a repeated active set costs a
        look-up and a KKT check instead of the polish's dense KKT solve."""
        av_states = self.model.predict(av.x0, u, av.pv)
        if self.human.backend == "daqp":
            br = self.human.screen(hum.x0, av_states[:, 1])
            if br.status == "solved" and br.duals is not None:
                maps = self.pieces.piece(self.pieces.pattern_of(br.duals).normalized(), hum)
                if maps is not None:
                    cert = self.kkt(maps, u, hum, av_states)
                    if cert is not None:
                        return av_states, cert
        return self.resolve(u, av, hum, None)

    def piece(self, maps: PieceMaps, u: np.ndarray, hum: HumanInstant, av: AVInstant
              ) -> tuple[np.ndarray, HumanPlan, np.ndarray]:
        """The AV's states for u, the certified best response and the piece's prediction
        of it: ``kkt`` of the piece, else ``resolve`` from the piece's pattern."""
        av_states = self.model.predict(av.x0, u, av.pv)
        pred = maps.predict(u)
        br = self.kkt(maps, u, hum, av_states)
        if br is None:
            av_states, br = self.resolve(u, av, hum, maps.pattern)
        return av_states, br, pred

    def in_pieces(self, u: np.ndarray, av: AVInstant, hum: HumanInstant,
                  pieces: list[tuple[PieceMaps, Region]]) -> HumanPlan | None:
        """The best response to u predicted by one of ``pieces`` whose region holds u
        (latest first), certified by ``kkt``; None if there is none."""
        for maps, region in reversed(pieces):
            if region.contains(u, REGION_TOL):
                br = self.kkt(maps, u, hum, self.model.predict(av.x0, u, av.pv))
                if br is not None:
                    return br
        return None

    def kkt(self, maps: PieceMaps, u: np.ndarray, hum: HumanInstant, av_states: np.ndarray
            ) -> HumanPlan | None:
        """The piece's prediction at u certified by the full QP's KKT conditions, or None.
        Where active rows are nearly dependent (the last gap rows, standstills) their
        multipliers are not unique; rows whose multiplier has the wrong sign are then dropped
        once and the smaller piece checked."""
        t0 = time.perf_counter()
        lead = av_states[:, 1]
        check = self.human.check_kkt(hum.x0, lead, maps.predict(u), self.pieces.duals(maps, u))
        if check.residual > KKT_TOL * check.scale:
            wrong = np.flatnonzero((((check.y > 0) & ~np.isfinite(check.hi))
                                    | ((check.y < 0) & ~np.isfinite(check.lo)))
                                   & (maps.pattern.side != 0))
            alt = self.pieces.piece(maps.pattern.without(wrong), hum) if wrong.size else None
            if alt is None:
                return None
            maps = alt
            check = self.human.check_kkt(hum.x0, lead, maps.predict(u),
                                         self.pieces.duals(maps, u))
            if check.residual > KKT_TOL * check.scale:
                return None
        self.counts["kkt"] += 1
        u_h = check.z[:self.model.horizon] + self.pieces.refinement(maps, check)
        return self.human.plan_at(check, u_h, time.perf_counter() - t0)
