"""A cold plan's extra starts (controllers/bilevel/starts.py ``cold_starts``): the walk from the
egoistic plan's best-response pattern and the neighbour walk over the times of its pattern's
switches; on the first plan with ``cold_first_plan``, and on the cold search after a jump.

The reference is independent of the controller's pieces: nested SLSQP on u_AV with the human's
QP re-solved in every evaluation (``nested_polish``, scipy)."""

from __future__ import annotations

import numpy as np
import pytest
from socialav.controllers import HumanModel, HumanPlanner, StackelbergController
from socialav.controllers.bilevel import StackelbergSettings
from socialav.controllers.bilevel.starts import kink_moves
from socialav.controllers.pieces import Pattern
from test_solvers_and_optimality import nested_polish  # the same SLSQP reference

N = 30
PHI = np.pi / 4
V_L = 30.0
MULTI = StackelbergSettings(cold_first_plan=True)      # the default
ONE = StackelbergSettings(cold_first_plan=False)       # one start, as before


def bench_state(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """bench/cold_starts.py's random state near car following: gaps within 6 m of their
    equilibrium, speeds 3-26 m/s, a PV preview at constant acceleration within +-1.2 m/s^2."""
    v = rng.uniform(3.0, 26.0)
    a = rng.uniform(-1.2, 1.2)
    t = np.arange(1, N + 1) * 0.1
    av = np.array([5.0 + 1.2 * v + rng.uniform(-6, 6), v, rng.uniform(-0.5, 0.5)])
    hv = np.array([5.0 + v + rng.uniform(-6, 6), v + rng.uniform(-2, 2), 0.0])
    return av, hv, np.clip(v + a * t, 0.0, None)


def fresh(settings: StackelbergSettings | None = None) -> StackelbergController:
    return StackelbergController.from_human(HumanModel(), PHI, V_L, settings=settings)


# The bench's two reset plans (seeds 1024, 1047 of its 50) that nested SLSQP from the plan
# improved by 2.2e-3 and 1.8e-2 relative: the one-start search ends on a kink of the human's
# headway error (|.|'s sign switch) at one time, cheaper local optima have it a step or more
# later.
@pytest.mark.parametrize("seed", [1024, 1047])
def test_a_cold_plan_is_not_improved_by_a_nested_polish(seed: int) -> None:
    """With the extra starts nested SLSQP from the reset plan lowers its cost by at most 1e-4
    relative; from the one-start plan by more than 1e-3 (the state is one where it matters)."""
    av, hv, pv = bench_state(np.random.default_rng(seed))
    costs = {}
    for name, settings in (("one", ONE), ("multi", MULTI)):
        ctrl = fresh(settings)
        plan = ctrl.plan(av, hv, pv)
        assert plan.status == "solved" and plan.br_error <= 1e-5 and not plan.fallback
        u, c_pol, base = nested_polish(ctrl, HumanPlanner(ctrl.human_params, ctrl.model),
                                       av, hv, pv, plan.u_av)
        assert ctrl.avqp.violation(av, pv, u) <= 1e-7
        assert abs(base - plan.cost) <= 1e-9 * abs(base)     # the certified cost is exact
        costs[name] = (base, c_pol)
    base, c_pol = costs["multi"]
    assert c_pol >= base - 1e-4 * abs(base), (c_pol - base) / base
    one, one_pol = costs["one"]
    assert one_pol < one - 1e-3 * abs(one)
    assert base < one_pol           # better than where the polish of the one-start plan ends


def test_no_extra_start_without_cold_first_plan_or_budget() -> None:
    """``cold_first_plan=False`` plans the first step from one start, as ``cold_kink_walks =
    0`` does with it: the same plan and piece QPs; the defaults take the extra starts."""
    av, hv, pv = bench_state(np.random.default_rng(1047))
    plans = [fresh(s).plan(av, hv, pv) for s in
             (StackelbergSettings(cold_first_plan=False),
              StackelbergSettings(cold_first_plan=True, cold_kink_walks=0), None)]
    assert np.array_equal(plans[0].u_av, plans[1].u_av)
    assert plans[0].iterations == plans[1].iterations
    assert plans[2].cost < plans[0].cost and plans[2].iterations > plans[0].iterations


def _slacks(rows_up: str, rows_dn: str) -> Pattern:
    """A pattern from its |.| rows (one character per k: "L" active, "." inactive); the gap
    and speed rows inactive."""
    ctrl = fresh()
    side = [-1 if c == "L" else 0 for c in rows_up + rows_dn] + [0] * (2 * N)
    return Pattern(np.array(side), ctrl.pieces.rows)


def test_kink_moves_move_bridge_and_drop_the_switches() -> None:
    """One switch of the headway error's sign at k = 10 (dn-only before, up-only after): moved
    a step later and earlier, each run dropped (all dn-only, all up-only); a run between two
    runs of the same rows is bridged; a pattern without switches has no neighbours."""
    p = _slacks("." * 10 + "L" * 20, "L" * 10 + "." * 20)
    got = {q.key() for q in kink_moves(p)}
    want = {_slacks("." * 11 + "L" * 19, "L" * 11 + "." * 19).key(),
            _slacks("." * 9 + "L" * 21, "L" * 9 + "." * 21).key(),
            _slacks("." * 30, "L" * 30).key(), _slacks("L" * 30, "." * 30).key()}
    assert got == want
    island = _slacks("L" * 12 + ".." + "L" * 16, "." * 12 + "LL" + "." * 16)
    assert _slacks("L" * 30, "." * 30).key() in {q.key() for q in kink_moves(island)}
    assert kink_moves(_slacks("." * 30, "L" * 30)) == []


def test_after_a_jump_the_cold_search_takes_the_extra_starts() -> None:
    """A controller warm from an unrelated state (bench/cold_starts.py's pairs, seeds 2019 and
    2041): the jump check's cold search takes the extra starts, so the plan is no worse than a
    reset controller's with them and better than a reset controller's one start."""
    for seed in (2019, 2041):
        rng = np.random.default_rng(seed)
        first, second = bench_state(rng), bench_state(rng)
        ctrl = fresh()
        ctrl.plan(*first)
        got = ctrl.plan(*second)
        assert ctrl.stats.stale_starts == 1 and ctrl.stats.relaxations == 0
        assert got.status == "solved" and got.br_error <= 1e-5
        multi = fresh(MULTI).plan(*second)
        one = fresh(ONE).plan(*second)
        assert got.cost <= multi.cost + 1e-9 * abs(multi.cost)
        assert got.cost < one.cost - 1e-3 * abs(one.cost)


def test_cold_kink_walks_must_not_be_negative() -> None:
    with pytest.raises(ValueError, match="cold_kink_walks"):
        StackelbergSettings(cold_kink_walks=-1)
