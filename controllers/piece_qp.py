"""The AV's QPs (egoistic start and bilevel pieces) through three interchangeable solvers.

Every QP of the controller has the form (eq. 7 on a piece, eq. 20)

    min 1/2 u'Hu + q'u   s.t.  lo <= [u; G u; R u] <= hi,

with u (N) the AV's inputs, G (3N x N) the AV's fixed state rows and R (m x N, m <= 4N) a
piece's region rows (``pieces.Region``). Multipliers follow OSQP's sign convention over
[inputs; state rows; region rows] (``AVRows``). Backends (``solver=``):

* ``"daqp"``: DAQP, dual active set on the dense problem (exact; the default, fastest).
* ``"osqp"``: raw OSQP, set up once on a fixed maximal row block (the region padded to 4N rows
  with zero rows and infinite bounds, so P and A keep one sparsity pattern and are updated in
  place), warm-started and polished.
* ``"cvxpy"``: one cvxpy Problem built once with Parameters (DPP), solved by OSQP; the cost
  enters as ||W u||^2 + q'u with W'W = H/2 (a parameter times the variable keeps it DPP).

The OSQP-based answers are then polished exactly on their active set (``qp.polish``), so the
piece walk sees exact multipliers whichever backend solved.

Soft bounds (``solve_soft``): when the AV's own rows are jointly infeasible (the PV brakes
harder than the AV can follow) the gap, acceleration and top-speed rows become an exact l1
penalty: slack t >= 0 (3N), lo - t <= G u <= hi + t (v_AV >= 0 stays hard), cost
+ w 1't + (eps/2) t't with w = ``AVParams.soft_bound_weight``. For w above the hard problem's
multipliers the penalty is exact (the hard optimum whenever one exists); eps = SOFT_CURVATURE
only makes DAQP's Hessian definite. On the 9 softened QPs of the I-80-fitted commute
(bench/soft_qps.py) eps = 1e-2 gives the pure l1 penalty's plan (Clarabel) within 1e-5; with
1e-6, 7 of the 9 ended at DAQP's iteration limit (the slacks' curvature 1e6 times below the
inputs'), which cost up to 34 ms a step and sent the step down the fallback ladder.
"""

from __future__ import annotations

import warnings
from collections import OrderedDict
from dataclasses import dataclass
from typing import Literal, Protocol

import cvxpy as cp
import numpy as np
import osqp
import scipy.sparse as sp

from . import qp

Solver = Literal["daqp", "osqp", "cvxpy"]
SOLVERS: tuple[Solver, ...] = ("daqp", "osqp", "cvxpy")
SOFT_CURVATURE = 1e-2    # on the l1 slacks t (DAQP needs a definite Hessian; module docstring)
PRIMAL_TOL = 1e-10       # DAQP primal tolerance on the (unit-norm) region rows
OSQP_EPS = 1e-7          # OSQP tolerances before the exact polish
BIG = 1e4                # |R u| <= ||u||_2 <= 22 for unit rows: a bound past BIG is infinite
WORKSPACES = 64          # DAQP workspaces kept per controller, one per piece (about 100 KB each)


@dataclass(frozen=True)
class PieceCost:
    """1/2 u'Hu + q'u with a factor W (W'W = H/2, used by the cvxpy backend). ``fixed``: H
    is the same matrix on every call (the egoistic QP's), so a backend may keep its
    factorization between calls."""

    h: np.ndarray
    q: np.ndarray
    w: np.ndarray
    fixed: bool = False


class PieceQPSolver(Protocol):
    """One of the three backends: ``solve`` the hard QP, ``solve_soft`` the l1-softened one."""

    name: str

    def solve(self, cost: PieceCost, lo: np.ndarray, hi: np.ndarray, r: np.ndarray,
              r_lo: np.ndarray, r_hi: np.ndarray) -> qp.QPResult: ...

    def solve_soft(self, cost: PieceCost, lo: np.ndarray, hi: np.ndarray) -> qp.QPResult: ...

    def reset(self) -> None: ...


class SoftBounds:
    """The exact l1 softening of the AV's state rows (module docstring), as one dense QP in
    [u (N); t (3N)]: rows [G u + t >= lo (gap, accel); G u - t <= hi; Gv u >= lo_v (hard)]."""

    def __init__(self, g: np.ndarray, horizon: int, weight: float) -> None:
        n = horizon
        m = g.shape[0]          # 3N state rows: gap, speed, accel
        self.n, self.m, self.weight = n, m, float(weight)
        eye = np.eye(m)
        gv = g[n:2 * n]
        self.a = np.vstack([np.hstack([g, eye]), np.hstack([g, -eye]),
                            np.hstack([gv, np.zeros((n, m))])])
        self._speed = slice(n, 2 * n)

    def data(self, cost: PieceCost, lo: np.ndarray, hi: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """H, q, lo, hi of the softened QP; lo/hi include the N + 3N simple bounds first."""
        n, m = self.n, self.m
        h = np.zeros((n + m, n + m))
        h[:n, :n] = cost.h
        h[n:, n:] = SOFT_CURVATURE * np.eye(m)
        f = np.concatenate([cost.q, np.full(m, self.weight)])
        lo_s, hi_s = lo[n:], hi[n:]
        lo1 = lo_s.copy()
        lo1[self._speed] = -np.inf          # the speed rows' bottom stays hard (third block)
        lo_all = np.concatenate([lo[:n], np.zeros(m), lo1, np.full(m, -np.inf),
                                 lo_s[self._speed]])
        hi_all = np.concatenate([hi[:n], np.full(m, np.inf), np.full(m, np.inf), hi_s,
                                 np.full(n, np.inf)])
        return h, f, lo_all, hi_all

    def result(self, x: np.ndarray, y: np.ndarray, status: str, iterations: int
               ) -> qp.QPResult:
        """Back to the layout of the hard QP: x = u, y over [inputs; state rows]."""
        n, m = self.n, self.m
        rows = y[n + m:]
        y_g = rows[:m] + rows[m:2 * m]
        y_g[self._speed] += rows[2 * m:]
        return qp.QPResult(x=x[:n].copy(), y=np.concatenate([y[:n], y_g]), status=status,
                           iterations=iterations, polished=False)

    def l1_reference(self, cost: PieceCost, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """u of the softened QP with the pure l1 penalty (no curvature on the slacks t), by
        Clarabel's interior point through cvxpy: an independent solver of the same rows, the
        reference for the backends' answers (tests, bench/soft_qps.py)."""
        h, f, lo_s, hi_s = self.data(cost, lo, hi)
        n, nv = self.n, h.shape[0]
        a = np.vstack([np.eye(nv), self.a])
        x = cp.Variable(nv)
        chol = np.linalg.cholesky(h[:n, :n])
        lo_ok, hi_ok = np.isfinite(lo_s), np.isfinite(hi_s)
        problem = cp.Problem(cp.Minimize(0.5 * cp.sum_squares(chol.T @ x[:n]) + f @ x),
                             [a[lo_ok] @ x >= lo_s[lo_ok], a[hi_ok] @ x <= hi_s[hi_ok]])
        problem.solve(solver="CLARABEL", tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
        if problem.status != "optimal" or x.value is None:
            raise RuntimeError(f"Clarabel on the l1-softened QP: {problem.status}")
        return np.asarray(x.value[:n])


class DaqpPieceQP:
    """DAQP on the dense QP (``qp.solve_dense``); a soft-optimal exit is not "solved"."""

    name = "daqp"

    def __init__(self, g: np.ndarray, horizon: int, soft_weight: float) -> None:
        self.g, self.n = g, horizon
        self.soft = SoftBounds(g, horizon, soft_weight)
        # DAQP's starting working sets: this step's solves (active sets) and the last step's
        self._step_lo: np.ndarray | None = None
        self._prev: list[np.ndarray] = []
        self._cur: list[np.ndarray] = []
        # [G; R] for a full region (3N rows), G written once; the step's AV bounds made finite
        self._a_full = np.vstack([g, np.zeros((3 * horizon, horizon))])
        self._g = np.array(g, dtype=float, order="C")      # writable (DAQP needs that)
        self._av_lo = self._av_hi = np.zeros(0)
        # a fixed H without region rows (the egoistic QP): DAQP's workspace, set up once
        self._fixed: tuple[np.ndarray, qp.DaqpWorkspace] | None = None
        # a piece's H and region rows are its pattern's (the same read-only arrays while
        # pieces.py and bilevel.py cache them): a piece solved a second time gets a DAQP
        # workspace (H factorized and the rows transformed once); least recently used
        # dropped, keyed by the arrays' identity (kept, so an id is not reused meanwhile)
        self._pieces: OrderedDict[
            tuple[int, int], tuple[np.ndarray, np.ndarray, qp.DaqpWorkspace | None]] = \
            OrderedDict()

    def solve(self, cost: PieceCost, lo: np.ndarray, hi: np.ndarray, r: np.ndarray,
              r_lo: np.ndarray, r_hi: np.ndarray) -> qp.QPResult:
        # DAQP starts from the working set of the same call one step before (by its place in
        # the step: the steps' walks repeat). Measured against a cold start on 600 commute
        # piece QPs: 53-71 us instead of 103-179 us with the right set (1 iteration instead
        # of 42-75); on the commute 81% of the AV-bounds-only QPs had the same active set as
        # one step before. Tried and dropped (issue 12 note): the last QP's active set (a
        # walk's successive pieces differ in 15 of about 19 active rows) or the rows at their
        # bound at its optimum; the equality QP on a guessed set with a KKT check, in numpy
        # (63-69 us) or compiled with numba (41 us, right on 21-42% of the QPs: slower
        # overall); leaving out rows that cannot bind in the input box (DAQP cold 123 -> 85
        # us, but 116 -> 134 us a call with the warm start and the test's own cost).
        m = r.shape[0]
        if lo is not self._step_lo:          # a new control step (AVInstant's bounds)
            self._step_lo, self._prev, self._cur = lo, self._cur, []
            self._av_lo, self._av_hi = np.maximum(lo, -qp.DAQP_INF), np.minimum(hi, qp.DAQP_INF)
        if cost.fixed and m == 0:
            return self._solve_fixed(cost)
        if (r_lo > r_hi).any():        # a region row that holds nowhere (pieces.FLAT_ROW)
            self._cur.append(np.zeros(0, dtype=np.int8))
            return _empty(cost.q.shape[0], lo.shape[0] + m)
        i = len(self._cur)
        n_all = lo.shape[0] + m
        guess = self._prev[i] if i < len(self._prev) and self._prev[i].shape[0] == n_all \
            else None
        key = (id(cost.h), id(r))
        kept = self._pieces.get(key)
        if kept is not None and kept[0] is cost.h and kept[1] is r:
            self._pieces.move_to_end(key)
            ws = kept[2]
            if ws is None:          # the second solve of this piece: from now on in a workspace
                ws = qp.DaqpWorkspace(cost.h.copy(), np.vstack([self.g, r]), PRIMAL_TOL,
                                      n_simple=self.n, copy=False)
                self._pieces[key] = (cost.h, r, ws)
            # the same start as a one-shot solve (the guess, else cold): the workspace saves
            # the setup only. Starting from the piece's own last working set instead (often
            # many steps old) raised stop-and-go's p99 (issue 12 note)
            res = ws.solve(cost.q, np.concatenate([self._av_lo, r_lo]),
                           np.concatenate([self._av_hi, r_hi]),
                           np.zeros(n_all, dtype=np.int8) if guess is None else guess)
        else:
            res = self._solve_once(cost, r, r_lo, r_hi, guess)
            if not cost.h.flags.writeable and not r.flags.writeable:
                self._pieces[key] = (cost.h, r, None)
                if len(self._pieces) > WORKSPACES:
                    self._pieces.popitem(last=False)
        self._cur.append(side_of(res.y) if res.ok else np.zeros(0, dtype=np.int8))
        return res

    def _solve_once(self, cost: PieceCost, r: np.ndarray, r_lo: np.ndarray, r_hi: np.ndarray,
                    guess: np.ndarray | None) -> qp.QPResult:
        """A piece QP in one ``daqp.solve`` (its data set up for this call only)."""
        m = r.shape[0]
        n_all = self._av_lo.shape[0] + m
        if m == self._a_full.shape[0] - self.g.shape[0]:
            a = self._a_full
            a[self.g.shape[0]:] = r
        else:
            a = np.vstack([self.g, r]) if m else self._g
        h = cost.h if cost.h.flags.writeable else cost.h.copy()   # DAQP wants writable
        return qp.daqp_solve(
            h, np.ascontiguousarray(cost.q, dtype=float), a,
            np.concatenate([self._av_lo, np.maximum(r_lo, -qp.DAQP_INF)]),
            np.concatenate([self._av_hi, np.minimum(r_hi, qp.DAQP_INF)]),
            np.zeros(n_all, dtype=np.int32) if guess is None else qp.daqp_sense(guess),
            PRIMAL_TOL)

    def _solve_fixed(self, cost: PieceCost) -> qp.QPResult:
        """A region-free QP whose H does not change (``PieceCost.fixed``) in its workspace:
        from the last such solve's working set, without refactorizing H (35 -> about 10 us
        on the egoistic QP)."""
        if self._fixed is None or self._fixed[0] is not cost.h:
            self._fixed = (cost.h, qp.DaqpWorkspace(cost.h, self._g, PRIMAL_TOL,
                                                    n_simple=self.n))
        return self._fixed[1].solve(cost.q, self._av_lo, self._av_hi)

    def solve_soft(self, cost: PieceCost, lo: np.ndarray, hi: np.ndarray) -> qp.QPResult:
        h, f, lo_s, hi_s = self.soft.data(cost, lo, hi)
        res = qp.solve_dense(h, f, self.soft.a, lo_s, hi_s, n_simple=h.shape[0],
                             primal_tol=PRIMAL_TOL)
        return self.soft.result(res.x, res.y, res.status, res.iterations)

    def reset(self) -> None:
        """Forget the last active sets (the guesses) and the fixed QP's working set."""
        self._step_lo, self._prev, self._cur = None, [], []
        if self._fixed is not None:
            self._fixed[1].reset()
        for _, _, ws in self._pieces.values():
            if ws is not None:
                ws.reset()


def side_of(y: np.ndarray) -> np.ndarray:
    """The active set of a solution with multipliers y: -1 at a lower bound, +1 at an upper
    one, 0 inactive (OSQP's sign convention; DAQP's starting working set)."""
    return np.sign(y).astype(np.int8)


def _empty(n: int, m: int) -> qp.QPResult:
    """The result of a QP whose bounds cross (lo > hi): infeasible, not solved."""
    return qp.QPResult(x=np.full(n, np.nan), y=np.zeros(m), status="infeasible", iterations=0,
                       polished=False)


def _polished(h: np.ndarray, q: np.ndarray, a: np.ndarray, lo: np.ndarray, hi: np.ndarray,
              res: qp.QPResult) -> qp.QPResult:
    """An OSQP answer polished exactly on its active set (rows with simple bounds in ``a``).
    An inaccurate or iteration-capped answer counts as solved only if the polish succeeds
    (the polish checks primal and dual feasibility, so it is then the exact optimum)."""
    pol = qp.polish(h, q, a, lo, hi, res)
    return res if pol is None else pol


class _FixedOsqp:
    """Raw OSQP on a fixed structure: dense P (upper), A = [I; G; dense block of ``m_var``
    rows] whose dense block and P are updated in place; ``a_full`` mirrors A densely."""

    def __init__(self, g: np.ndarray, n_var: int, m_var: int, n_simple: int) -> None:
        n_g = g.shape[0]
        self.a_full = np.zeros((n_simple + n_g + m_var, n_var))
        self.a_full[:n_simple, :n_simple] = np.eye(n_simple)
        self.a_full[n_simple:n_simple + n_g] = g
        mask = self.a_full != 0
        mask[n_simple + n_g:] = True
        self._mask_t = mask.T                         # column-major order of CSC data
        self._var = slice(n_simple + n_g, None)
        # the pattern from the mask (ones), so the dense block's zeros stay structural
        rows_idx, cols_idx = np.nonzero(mask)
        a = sp.csc_matrix((np.ones(rows_idx.size), (rows_idx, cols_idx)), shape=mask.shape)
        a.sort_indices()
        a.data[:] = self.a_full.T[self._mask_t]
        self._triu = np.triu_indices(n_var)
        p = sp.csc_matrix((np.ones(self._triu[0].size), self._triu), shape=(n_var, n_var))
        self._p_order = np.lexsort((self._triu[0], self._triu[1]))   # CSC order of triu data
        self.solver = osqp.OSQP()
        m = self.a_full.shape[0]
        opts = dict(qp.OSQP_SETTINGS)
        opts.update(eps_abs=OSQP_EPS, eps_rel=OSQP_EPS, max_iter=20000)
        self.solver.setup(P=qp.csc32(p), q=np.zeros(n_var), A=qp.csc32(a),
                          l=np.full(m, -np.inf), u=np.full(m, np.inf), **opts)

    def run(self, h: np.ndarray, f: np.ndarray, block: np.ndarray, lo: np.ndarray,
            hi: np.ndarray) -> qp.QPResult:
        if np.any(lo > hi):     # OSQP rejects such data; DAQP reports it infeasible
            return qp.QPResult(x=np.full(f.shape[0], np.nan), y=np.zeros(lo.shape[0]),
                               status="infeasible", iterations=0, polished=False)
        self.a_full[self._var] = block
        px = h[self._triu][self._p_order]
        self.solver.update(Px=px, Ax=self.a_full.T[self._mask_t], q=f,
                           l=np.maximum(lo, -BIG * 1e3), u=np.minimum(hi, BIG * 1e3))
        return qp.solve(self.solver)

    def reset(self) -> None:
        n, m = self.a_full.shape[1], self.a_full.shape[0]
        self.solver.warm_start(x=np.zeros(n), y=np.zeros(m))


class OsqpPieceQP:
    """Raw OSQP, built once per shape (hard: region padded to 4N rows; soft: fixed)."""

    name = "osqp"

    def __init__(self, g: np.ndarray, horizon: int, soft_weight: float) -> None:
        n = horizon
        self.g, self.n, self.m_max = g, n, 4 * n
        self.soft = SoftBounds(g, n, soft_weight)
        self._hard = _FixedOsqp(g, n, self.m_max, n)
        self._soft = _FixedOsqp(self.soft.a, n + g.shape[0], 0, n + g.shape[0])

    def solve(self, cost: PieceCost, lo: np.ndarray, hi: np.ndarray, r: np.ndarray,
              r_lo: np.ndarray, r_hi: np.ndarray) -> qp.QPResult:
        m = r.shape[0]
        if m > self.m_max:
            raise ValueError(f"a region has at most {self.m_max} rows, got {m}")
        block = np.zeros((self.m_max, self.n))
        block[:m] = r
        pad = self.m_max - m
        lo_all = np.concatenate([lo, r_lo, np.full(pad, -np.inf)])
        hi_all = np.concatenate([hi, r_hi, np.full(pad, np.inf)])
        res = self._hard.run(cost.h, cost.q, block, lo_all, hi_all)
        a = self._hard.a_full
        res = _polished(cost.h, cost.q, a, lo_all, hi_all, res)
        k = lo.shape[0] + m
        return qp.QPResult(x=res.x, y=res.y[:k], status=res.status, iterations=res.iterations,
                           polished=res.polished)

    def solve_soft(self, cost: PieceCost, lo: np.ndarray, hi: np.ndarray) -> qp.QPResult:
        h, f, lo_s, hi_s = self.soft.data(cost, lo, hi)
        res = self._soft.run(h, f, np.zeros((0, h.shape[0])), lo_s, hi_s)
        res = _polished(h, f, self._soft.a_full, lo_s, hi_s, res)
        return self.soft.result(res.x, res.y, res.status, res.iterations)

    def reset(self) -> None:
        """Forget OSQP's warm start (the previous primal and dual)."""
        self._hard.reset()
        self._soft.reset()


class CvxpyPieceQP:
    """One cvxpy Problem (DPP, built once) per shape, solved by OSQP, then polished exactly."""

    name = "cvxpy"

    def __init__(self, g: np.ndarray, horizon: int, soft_weight: float) -> None:
        n = horizon
        self.g, self.n, self.m_max = g, n, 4 * n
        self.soft = SoftBounds(g, n, soft_weight)
        self._hard = _CvxpyQP(g, n, self.m_max, 2 * n)
        nv = n + g.shape[0]
        self._soft = _CvxpyQP(self.soft.a, nv, 0, 2 * n + g.shape[0])
        self._a_hard = np.vstack([np.eye(n), g, np.zeros((self.m_max, n))])
        self._a_soft = np.vstack([np.eye(nv), self.soft.a])

    def solve(self, cost: PieceCost, lo: np.ndarray, hi: np.ndarray, r: np.ndarray,
              r_lo: np.ndarray, r_hi: np.ndarray) -> qp.QPResult:
        m = r.shape[0]
        if m > self.m_max:
            raise ValueError(f"a region has at most {self.m_max} rows, got {m}")
        if np.any(r_lo > r_hi):
            return _empty(cost.q.shape[0], lo.shape[0] + m)
        n_fixed = self._a_hard.shape[0] - self.m_max
        self._a_hard[n_fixed:] = 0.0
        self._a_hard[n_fixed:n_fixed + m] = r
        pad = self.m_max - m
        lo_all = np.concatenate([lo, r_lo, np.full(pad, -np.inf)])
        hi_all = np.concatenate([hi, r_hi, np.full(pad, np.inf)])
        res = self._hard.run(cost.w, cost.q, self._a_hard[n_fixed:], lo_all, hi_all)
        res = _polished(cost.h, cost.q, self._a_hard, lo_all, hi_all, res)
        k = lo.shape[0] + m
        return qp.QPResult(x=res.x, y=res.y[:k], status=res.status, iterations=res.iterations,
                           polished=res.polished)

    def solve_soft(self, cost: PieceCost, lo: np.ndarray, hi: np.ndarray) -> qp.QPResult:
        h, f, lo_s, hi_s = self.soft.data(cost, lo, hi)
        nv, n = h.shape[0], self.n
        k = cost.w.shape[0]
        w = np.zeros((k + nv - n, nv))      # ||W [u; t]||^2 = 1/2 u'Hu + eps/2 t't
        w[:k, :n] = cost.w
        w[k:, n:] = np.sqrt(SOFT_CURVATURE / 2) * np.eye(nv - n)
        res = self._soft.run(w, f, np.zeros((0, nv)), lo_s, hi_s)
        res = _polished(h, f, self._a_soft, lo_s, hi_s, res)
        return self.soft.result(res.x, res.y, res.status, res.iterations)

    def reset(self) -> None:
        """The next solves start cold (no cvxpy/OSQP warm start)."""
        self._hard.cold = self._soft.cold = True


class _CvxpyQP:
    """min ||W x||^2 + f'x s.t. lo <= [x; A x; R x] <= hi, A fixed, W (w_rows x n) and R
    (m_var rows) parameters."""

    def __init__(self, a_fix: np.ndarray, n_var: int, m_var: int, w_rows: int) -> None:
        n_simple, n_fix = n_var, a_fix.shape[0]
        self.w_rows = w_rows
        x = cp.Variable(n_var)
        self._w = cp.Parameter((self.w_rows, n_var))
        self._f = cp.Parameter(n_var)
        m = n_simple + n_fix + m_var
        self._lo = cp.Parameter(m)
        self._hi = cp.Parameter(m)
        ax: list[cp.Expression] = [x[:n_simple], a_fix @ x]
        if m_var:
            self._r = cp.Parameter((m_var, n_var))
            ax.append(self._r @ x)
        stacked = cp.hstack(ax)
        self._cons = [stacked >= self._lo, stacked <= self._hi]
        self._x = x
        self._m_var = m_var
        self.cold = False
        self.problem = cp.Problem(cp.Minimize(cp.sum_squares(self._w @ x) + self._f @ x),
                                  self._cons)

    def run(self, w: np.ndarray, f: np.ndarray, r: np.ndarray,
            lo: np.ndarray, hi: np.ndarray) -> qp.QPResult:
        wp = np.zeros((self.w_rows, w.shape[1]))
        wp[:w.shape[0]] = w
        self._w.value = wp
        self._f.value = f
        if self._m_var:
            self._r.value = r
        self._lo.value = np.clip(lo, -BIG * 1e3, BIG * 1e3)
        self._hi.value = np.clip(hi, -BIG * 1e3, BIG * 1e3)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)   # "may be inaccurate": polished below
            try:
                self.problem.solve(solver=cp.OSQP, warm_start=not self.cold,
                                   eps_abs=OSQP_EPS, eps_rel=OSQP_EPS, polishing=True,
                                   max_iter=20000)
                self.cold = False
            except cp.error.SolverError:
                return qp.QPResult(x=np.full(f.shape[0], np.nan), y=np.zeros(lo.shape[0]),
                                   status="solver-error", iterations=0, polished=False)
        status = "solved" if self.problem.status == "optimal" else str(self.problem.status)
        if self._x.value is None or self._cons[0].dual_value is None:
            return qp.QPResult(x=np.full(f.shape[0], np.nan), y=np.zeros(lo.shape[0]),
                               status=status, iterations=0, polished=False)
        y = np.asarray(self._cons[1].dual_value) - np.asarray(self._cons[0].dual_value)
        return qp.QPResult(x=np.asarray(self._x.value, dtype=float), y=y, status=status,
                           iterations=int(self.problem.solver_stats.num_iters or 0),
                           polished=False)


def make_piece_solver(solver: str, g: np.ndarray, horizon: int, soft_weight: float
                      ) -> PieceQPSolver:
    """The backend named ``solver`` for the AV's state rows g."""
    if solver == "daqp":
        return DaqpPieceQP(g, horizon, soft_weight)
    if solver == "osqp":
        return OsqpPieceQP(g, horizon, soft_weight)
    if solver == "cvxpy":
        return CvxpyPieceQP(g, horizon, soft_weight)
    raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
