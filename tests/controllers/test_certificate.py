"""The best-response certificate without a re-solve (issue 12): a piece's predicted primal-dual
pair is checked against the KKT conditions of the human's full QP (eq. 19).

The reference is independent of both the piece elimination and DAQP: raw OSQP with polishing
(HumanPlanner(backend="osqp")), accepted only with a KKT residual <= 1e-8.
"""

from __future__ import annotations

import numpy as np
from socialav.controllers import DEFAULT_HUMAN_WEIGHTS, HumanPlanner, StackelbergController
from socialav.controllers.bilevel import KKT_TOL
from socialav.controllers.pieces import AT_LOWER, INACTIVE, HumanInstant, Pattern

N = 30
VMAX = 30.0


def make() -> StackelbergController:
    return StackelbergController(weights=DEFAULT_HUMAN_WEIGHTS, svo=np.pi / 4, tau_h=1.0,
                                 speed_limit=VMAX)


def states(rng: np.random.Generator, count: int
           ) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    out = []
    for _ in range(count):
        v = rng.uniform(2.0, 25.0)
        h_v = max(v + rng.uniform(-2.0, 2.0), 0.0)
        out.append((np.array([rng.uniform(8.0, 40.0), v, rng.uniform(-1.0, 1.0)]),
                    np.array([5.0 + rng.uniform(0.0, 1.5) * h_v, h_v, 0.0]),
                    np.clip(v + rng.uniform(-3.0, 3.0) + np.cumsum(rng.uniform(-0.4, 0.4, N)),
                            0.0, VMAX)))
    return out


def human_instant(ctrl: StackelbergController, av_x0: np.ndarray, h_x0: np.ndarray,
                  pv: np.ndarray) -> HumanInstant:
    """The human's data with its lead at u = 0 (the AV's free response), as the controller
    builds it."""
    free_v = ctrl.avqp.free_response(av_x0, pv)[:, 1]
    return ctrl.pieces.instant(h_x0, np.concatenate([[av_x0[1]], free_v]))


def test_a_kkt_certified_prediction_is_the_independent_best_response() -> None:
    """For random plans, the piece of the exact best response's own pattern predicts it; the
    KKT check certifies that prediction, and the certificate agrees with OSQP to 1e-9."""
    rng = np.random.default_rng(21)
    ctrl = make()
    ref = HumanPlanner(ctrl.human_params, backend="osqp")
    checked = 0
    for av_x0, h_x0, pv in states(rng, 8):
        plan = ctrl.plan(av_x0, h_x0, pv)
        exact = ref.plan(h_x0, plan.av_states[:, 1])
        assert exact.kkt_residual <= 1e-8 and exact.duals is not None
        hum = human_instant(ctrl, av_x0, h_x0, pv)
        maps = ctrl.pieces.piece(ctrl.pieces.pattern_of(exact.duals).normalized(), hum)
        assert maps is not None
        cert = ctrl.cert.kkt(maps, plan.u_av, hum, plan.av_states)
        assert cert is not None
        assert cert.status == "solved" and cert.states.shape == (N + 1, 3)
        assert cert.duals is not None and cert.duals.shape == (4 * N,)
        assert cert.kkt_residual <= 1e-9
        assert np.max(np.abs(cert.u - exact.u)) <= 1e-9
        assert np.max(np.abs(cert.states - exact.states)) <= 1e-9
        checked += 1
    assert checked == 8


def test_the_kkt_check_rejects_a_wrong_pattern_and_a_moved_prediction() -> None:
    """A piece whose pattern is not the optimal one (one single-active |.| row flipped to the
    other side) predicts a point that fails the KKT conditions; so does the right piece's
    prediction moved by 1e-4 m/s^2 on one input."""
    rng = np.random.default_rng(22)
    ctrl = make()
    ref = HumanPlanner(ctrl.human_params, backend="osqp")
    rows = ctrl.pieces.rows
    rejected = 0
    for av_x0, h_x0, pv in states(rng, 6):
        plan = ctrl.plan(av_x0, h_x0, pv)
        exact = ref.plan(h_x0, plan.av_states[:, 1])
        assert exact.duals is not None
        hum = human_instant(ctrl, av_x0, h_x0, pv)
        right = ctrl.pieces.pattern_of(exact.duals).normalized()
        single = np.flatnonzero(right.slack_up & ~right.biactive)
        if single.size:
            side = right.side.copy()
            k = int(single[0])
            side[rows.slack_up.start + k] = INACTIVE
            side[rows.slack_dn.start + k] = AT_LOWER
            wrong = ctrl.pieces.piece(Pattern(side, rows), hum)
            assert wrong is not None
            assert ctrl.cert.kkt(wrong, plan.u_av, hum, plan.av_states) is None
            rejected += 1
        maps = ctrl.pieces.piece(right, hum)
        assert maps is not None
        moved = maps.predict(plan.u_av)
        moved[0] += 1e-4
        check = ctrl.human.check_kkt(h_x0, plan.av_states[:, 1], moved,
                                     ctrl.pieces.duals(maps, plan.u_av))
        assert check.residual > KKT_TOL * check.scale
    assert rejected >= 3


def test_plans_count_their_kkt_certificates_and_reset_clears_the_counts() -> None:
    """Over a sequence of plans the KKT check certifies predictions (the rest are re-solves),
    every plan's br_error stays <= 1e-5, and reset() zeroes the counts."""
    rng = np.random.default_rng(23)
    ctrl = make()
    for av_x0, h_x0, pv in states(rng, 10):
        plan = ctrl.plan(av_x0, h_x0, pv)
        assert plan.status == "solved" and plan.br_error <= 1e-5
    counts = ctrl.certificates
    assert counts["kkt"] > 0
    ctrl.reset()
    assert ctrl.certificates == {"kkt": 0, "re-solve": 0}
