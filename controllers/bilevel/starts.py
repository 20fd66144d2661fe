"""Where a control step's searches start, besides the last step's final pattern.

* The second walk (``alternative_walk``): while speeds change (the PV's preview not flat or
  the AV accelerating), a kink of the best response belongs to a time rather than to a place
  in the horizon, so a step that ended on a kink also walks from the last pattern shifted one
  step. Every ``probe_steps``-th step, and the step after a probe won, it walks instead from
  the pattern delayed by one of ``probe_delays`` (the better optima at cruise keep their kinks
  a few steps later; after a loss the next delay in turn). The second walk stops after
  ``alt_max_qps`` piece QPs unless it is already cheaper, then resumes where it stopped to
  convergence, and is certified only when it wins.
* The egoistic start: every ``screen_steps``-th step a cheap screen (``egoistic_may_win``)
  decides whether the search also runs from the egoistic plan's best response (always when
  the warm search fails); the cheaper certified plan is kept.
* A cold search (after a jump in the state; with ``cold_first_plan`` also the first plan
  since construction or ``reset``) also walks from the egoistic plan's best-response pattern
  itself, then over the times of its pattern's switches (``cold_starts``): on random states
  the search from the egoistic plan can end on a kink whose time is one of several local
  optima, one a step or a few later or earlier cheaper.

``StartSchedule`` is the cadence, the one piece of this carried from step to step.
"""

from __future__ import annotations

import numpy as np

from ..av import AVInstant
from ..human import HumanPlan
from ..patterns import Pattern
from .records import CertifiedPlan, SearchOutcome, WarmStart
from .search import PieceSearch, StepContext
from .settings import StackelbergSettings


class StartSchedule:
    """The starts' cadence (state carried across steps): steps counted since construction or
    ``reset``, the probe delay to try next and whether the last probe won."""

    def __init__(self, settings: StackelbergSettings) -> None:
        self.settings = settings
        self.reset()

    def reset(self) -> None:
        self.step, self.probe_index, self.probe_won = 0, 0, False

    def tick(self) -> int:
        """This step's number (then counts it)."""
        step = self.step
        self.step += 1
        return step

    def offsets(self, step: int, av: AVInstant) -> tuple[int, ...]:
        """The offsets of the last pattern to walk beside it at ``step`` (``offset_pattern``):
        a probe's delay, -1 (shifted) while speeds change, or none."""
        s = self.settings
        if step % s.probe_steps == 0 or self.probe_won:
            return (s.probe_delays[self.probe_index],)
        if abs(av.pv[-1] - av.pv[0]) > s.shift_pv_tol_mps or abs(av.x0[2]) > \
                s.shift_accel_tol_mps2:
            return (-1,)
        return ()

    def record_probe(self, won: bool) -> None:
        """A probe's result: a win runs the same delay again, a loss moves to the next."""
        self.probe_won = won
        if not won:
            self.probe_index = (self.probe_index + 1) % len(self.settings.probe_delays)

    def screen_due(self, step: int) -> bool:
        return step % self.settings.screen_steps == 0


def stale(warm: WarmStart, av_x0: np.ndarray, h_x0: np.ndarray,
          settings: StackelbergSettings) -> bool:
    """Whether the observed states jumped away from what the last plan predicted for them
    (``WarmStart.expected``): a gap off by more than ``stale_gap_m`` or a speed by more than
    ``stale_speed_mps``, for the AV or the human. A warm start from an unrelated state can
    end in another local optimum than a fresh search (better or worse), so the step then also
    searches cold and keeps the cheaper plan. In the loop the prediction is exact for the AV
    and for a human that plays the certified response; a human off the AV's model drifts by
    far less per step."""
    if warm.expected is None:
        return False
    observed = np.vstack([av_x0, h_x0])
    off = np.abs(observed - warm.expected)
    return bool(np.any(off[:, 0] > settings.stale_gap_m)
                or np.any(off[:, 1] > settings.stale_speed_mps))


def offset_pattern(pattern: Pattern, d: int) -> Pattern:
    """The last step's final pattern shifted one step (d = -1: its kinks at the same times) or
    delayed by d > 0 steps (each block of N rows moved toward the horizon's end, its first row
    repeated: the inverse direction of ``Pattern.shifted``)."""
    if d < 0:
        return pattern.shifted()
    n = pattern.rows.horizon
    blocks = pattern.side.reshape(4, n)
    side = np.concatenate([blocks[:, :1].repeat(d, axis=1), blocks[:, :n - d]], axis=1)
    return Pattern(side.reshape(-1), pattern.rows)


def alternative_walk(search: PieceSearch, ctx: StepContext, start: Pattern, first: Pattern,
                     plan: CertifiedPlan) -> SearchOutcome:
    """A second walk from ``start``, compared with ``plan`` (the walk from ``first``).

    At most ``alt_max_qps`` piece QPs, then, if already cheaper, resumed where it stopped (its
    queue and visited pieces kept) to convergence. Only a walk that beats ``plan`` at its
    piece's predicted cost is certified (a losing one is dropped uncertified: where the
    prediction holds, which the certificate checks, it is the true cost). The outcome's plan
    is the winner, or None."""
    if start.normalized().key() == first.normalized().key():
        return SearchOutcome(None, 0)   # an offset that moves no kink walks the same way
    s = search.settings
    sol = search.walk_from(ctx, start, min(s.max_piece_iterations, s.alt_max_qps))
    if sol is None:
        return SearchOutcome(None, 1)
    iterations = sol.iterations
    if sol.cost >= plan.cost:
        return SearchOutcome(None, iterations)
    sols = [sol]
    if sol.next_piece is not None:
        more = search.walk_from(ctx, sol.next_piece, resume=sol)
        iterations += 1 if more is None else more.iterations
        if more is not None and more.cost < sol.cost:
            sols.insert(0, more)
    for candidate in sols:          # the resumed walk first; if it fails, where it was cut
        alt = search.certified(ctx, candidate)
        if alt is not None:
            return SearchOutcome(alt if alt.cost < plan.cost else None, iterations)
    return SearchOutcome(None, iterations)


def egoistic_may_win(search: PieceSearch, ctx: StepContext, plan: CertifiedPlan) -> bool:
    """A cheap screen for the egoistic start: the egoistic plan, or the optimum of its best
    response's piece (AV bounds only; inside that piece's region, so its predicted cost is the
    true one), is cheaper than ``plan``. The egoistic plan's response comes from a walked
    piece whose region holds it (KKT-certified) or from DAQP without the exact polish
    (``HumanPlanner.screen``): only a screen, the plan kept is chosen on certified costs."""
    av, hum = ctx.av, ctx.hum
    u_ego = search.egoistic_inputs(ctx)
    br: HumanPlan | None = (ctx.egoistic.response if ctx.egoistic is not None
                            else search.cert.in_pieces(u_ego, av, hum, ctx.pieces))
    if br is None:
        av_states = search.model.predict(av.x0, u_ego, av.pv)
        start = ctx.warm.egoistic if ctx.warm.egoistic is not None else ctx.warm.pattern
        br = search.cert.human.screen(hum.x0, av_states[:, 1],
                                      None if start is None else start.side)
        ctx.screen_duals = br.duals
    if br.status != "solved" or br.duals is None:
        return False
    bar = plan.cost - search.settings.descent_tol * (1.0 + abs(plan.cost))
    if search.plan_cost(ctx, u_ego, br) < bar:
        return True
    maps = search.pieces.piece(search.pieces.pattern_of(br.duals).normalized(), hum)
    if maps is None:
        return False
    res = search.solve_piece_qp(search.costs.piece(maps, av.ce), search.no_region).result
    if not res.ok or search.costs.total(av.ce, res.x, maps.human_speeds(res.x)) >= bar:
        return False
    region = search.pieces.region(maps, hum)
    return region.contains(res.x, search.settings.region_tol)


def kink_moves(pattern: Pattern) -> list[Pattern]:
    """The patterns next to ``pattern`` in time, in one group of rows (the |.| slack's two
    rows together, the gap rows, the speed rows), in this order: the runs of equal rows
    between two runs of the same rows filled with them; where the rows of k + 1 differ from
    those of k (a switch), the switch moved one step later (k + 1 takes k's rows) or earlier
    (k takes k + 1's); each run dropped (filled with the rows before it, or after it).
    Normalized, each once, ``pattern`` left out."""
    n = pattern.rows.horizon
    blocks = pattern.side.reshape(4, n)
    seen = {pattern.normalized().key()}
    moves: list[Pattern] = []
    bridges: list[Pattern] = []
    drops: list[Pattern] = []

    def add(out: list[Pattern], group: slice, cols: slice, src: int) -> None:
        side = blocks.copy()
        side[group, cols] = blocks[group, src:src + 1]
        candidate = Pattern(side.reshape(-1), pattern.rows).normalized()
        if candidate.key() not in seen:
            seen.add(candidate.key())
            out.append(candidate)

    for group in (slice(0, 2), slice(2, 3), slice(3, 4)):
        rows = blocks[group]
        switches = np.flatnonzero(np.any(rows[:, 1:] != rows[:, :-1], axis=0)).tolist()
        for k in switches:
            add(moves, group, slice(k + 1, k + 2), k)
            add(moves, group, slice(k, k + 1), k + 1)
        edges = [0, *(k + 1 for k in switches), n]
        runs = list(zip(edges[:-1], edges[1:], strict=True))
        for i, (a, b) in enumerate(runs):
            if a > 0:
                add(drops, group, slice(a, b), a - 1)
            if b < n:
                add(drops, group, slice(a, b), b)
            # the runs up to the next one with these rows, filled with them
            same = [c for c, _ in runs[i + 2:] if np.array_equal(rows[:, c], rows[:, a])]
            if same:
                add(bridges, group, slice(b, same[0]), a)
    return bridges + moves + drops


def cold_starts(search: PieceSearch, ctx: StepContext, found: SearchOutcome) -> SearchOutcome:
    """More starts for a cold search's plan (``found``, from ``search.search(ctx, None,
    False)``): the walk from the egoistic plan's best-response pattern (the search itself runs
    the fixed point from it first), then a neighbour walk over the switches' times: from the
    cheapest plan's final pattern, walks from it delayed and advanced by one step (all its
    switches, ``offset_pattern``) and from each of its ``kink_moves`` (one switch moved or one
    run dropped) until one wins, then again from the winner's, at most ``cold_kink_walks``
    walks in all. Every walk is
    ``alternative_walk``: certified only when it wins."""
    plan, iterations = found.plan, found.piece_qps
    budget = search.settings.cold_kink_walks
    if plan is None or plan.next_start is None or budget == 0:
        return found
    tried: set[bytes] = set()
    ego = ctx.egoistic
    if ego is not None and ego.response.duals is not None:
        start = search.pieces.pattern_of(ego.response.duals)
        tried.add(start.normalized().key())
        alt = alternative_walk(search, ctx, start, plan.next_start, plan)
        iterations += alt.piece_qps
        plan = alt.plan if alt.plan is not None else plan
    won = True
    while won and budget > 0 and plan.next_start is not None:
        won = False
        last = plan.next_start
        for start in [offset_pattern(last, 1).normalized(),
                      last.shifted().normalized(), *kink_moves(last)]:
            if budget == 0:
                break
            if start.key() in tried:
                continue
            tried.add(start.key())
            budget -= 1
            alt = alternative_walk(search, ctx, start, last, plan)
            iterations += alt.piece_qps
            if alt.plan is not None:
                plan, won = alt.plan, True
                break
    return SearchOutcome(plan, iterations)


def best_plan(search: PieceSearch, schedule: StartSchedule, ctx: StepContext) -> SearchOutcome:
    """Steps 1-2 of ``StackelbergController.plan``: the search from the warm start, the second
    walk where the schedule asks for one, the egoistic start where due (always when the warm
    search fails), with ``cold_starts`` for the cold search after a jump and, where
    ``cold_first_plan``, for the first plan; the cheapest certified plan (None: the fallback
    ladder) and the piece QPs solved."""
    warm = ctx.warm
    # no plan yet (first since construction or reset), or the state jumped
    cold = ctx.compare_cold or (warm.expected is None and search.settings.cold_first_plan)
    found = search.search(ctx, warm.pattern, warm.on_kink)
    if cold and warm.pattern is None:
        found = cold_starts(search, ctx, found)
    plan, iterations = found.plan, found.piece_qps
    step = schedule.tick()
    for d in schedule.offsets(step, ctx.av):
        if warm.pattern is None or plan is None or not plan.on_kink:
            break
        alt = alternative_walk(search, ctx, offset_pattern(warm.pattern, d), warm.pattern, plan)
        iterations += alt.piece_qps
        if d > 0:
            schedule.record_probe(alt.plan is not None)
        if alt.plan is not None:
            plan = alt.plan
    if warm.pattern is not None and (plan is None or ctx.compare_cold or (
            schedule.screen_due(step) and egoistic_may_win(search, ctx, plan))):
        alt_e = search.search(ctx, None, False)
        if cold:
            alt_e = cold_starts(search, ctx, alt_e)
        iterations += alt_e.piece_qps
        if alt_e.plan is not None and (plan is None or alt_e.plan.cost < plan.cost):
            plan = alt_e.plan
    return SearchOutcome(plan, iterations)
