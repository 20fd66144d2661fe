"""Pieces of the human's best response (eq. 19): for a fixed active set, affine in the AV's plan.

* A piece is a complementarity pattern W of the human QP (which rows are active, and on which
  side; ``Pattern``). For fixed W the KKT conditions are linear equalities, so eliminating them
  makes the human's solution z_H = z0 + Z u and its multipliers y = y0 + Y u affine in the AV's
  inputs u (``PieceMaps``). The piece is valid where the inactive rows stay feasible and the
  active rows' multipliers keep their sign: affine inequalities in u (the piece's ``Region``).
* Degenerate rows are handled on purpose: the |.| slack's two rows are both active at zero
  headway error, a piece of its own (r_rd = 0 as an equality, multiplier in [-w_rd, w_rd]); a
  gap row active with zero multiplier is a boundary a flip crosses; at standstill the gap rows
  are implied by the v >= 0 rows, so a pivoted QR keeps an independent subset (LICQ repair).

Row layout of the human QP: ``HumanRows`` (human.py); ``Pattern`` and ``Region`` live in
patterns.py. Multiplier signs follow OSQP's convention
(y < 0 on an active lower bound, y > 0 on an active upper one).
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
import scipy.linalg.lapack

from .features import ABS_FEATURE
from .human import HumanQP, KKTCheck
from .model import LongitudinalModel
from .patterns import AT_LOWER, AT_UPPER, INACTIVE, Pattern, Region

__all__ = ["AT_LOWER", "AT_UPPER", "INACTIVE", "BestResponsePieces", "HumanInstant", "Pattern",
           "PieceForm", "PieceMaps", "Region"]

DUAL_TOL = 1e-9       # a dual is nonzero above this, relative to 1 + the largest weight
LICQ_PIVOT_TOL = 1e-12  # relative pivot of S = E Puu^-1 E' below which an active row is dependent
FORM_CACHE = 512      # piece forms kept per controller (about 40 KB each)
FLAT_ROW = 1e-9       # a region row of smaller norm is constant in u
FLAT_TOL = 1e-9       # a constant row holds if within this of its bounds (relative)
_potrf, _potrs, _pstrf = scipy.linalg.lapack.get_lapack_funcs(("potrf", "potrs", "pstrf"),
                                                              (np.zeros(1),))


@dataclass(frozen=True)
class HumanInstant:
    """The human's side of one planning instant: state x_H[0] (3,), the AV's speeds at u = 0
    lead0 = v_AV[0..N] (N+1,), and the human QP's q, lo, hi there (lead = lead0 + Lu u)."""

    x0: np.ndarray
    lead0: np.ndarray
    q: np.ndarray
    lo: np.ndarray
    hi: np.ndarray


@dataclass(frozen=True, eq=False)
class PieceForm:
    """The part of a piece that depends on its pattern alone (``BestResponsePieces.form``):
    the eliminated rows ``idx`` (in E_all) and the factor of their Schur complement, the maps'
    u-columns X, M, Vh, the terms of the constant column, and the region's
    unit-norm rows R with their bounds relative to the rows' values at u = 0 (lo, hi; the
    inactive speed rows, ``speed_rows`` as rows of the human QP, add the instant's speed
    bounds)."""

    pattern: Pattern
    idx: np.ndarray
    chol: np.ndarray
    X: np.ndarray
    M: np.ndarray
    Vh: np.ndarray
    e_idx: np.ndarray
    pinv_idx: np.ndarray
    sigma_term: np.ndarray
    b_sel: np.ndarray
    R: np.ndarray
    norm: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    speed_rows: np.ndarray
    flat: np.ndarray      # rows constant in u (R's row zero, norm 1): ``region`` decides them
    # ``duals``: the human rows' multipliers apart from the eliminated ones (-w_rd on a single
    # active slack row), the biactive rows' count, and the rows of the other eliminated ones
    dual_base: np.ndarray
    n_bi: int
    mu_rows: np.ndarray
    mu_upper: np.ndarray  # (len(mu_rows),) bool: a speed row active at its upper bound


@dataclass(frozen=True, eq=False)
class _InstantTerms:
    """The pattern-free terms of one instant's pieces: Puu^-1 q_u, the rows' right-hand sides
    b0_all (4N: -c3, gap lower, speed lower, speed upper), v_H's part from x_H[0] and the
    lead, and the rows' constant values c0."""

    x_free: np.ndarray
    b0_all: np.ndarray
    vh_base: np.ndarray
    c0: np.ndarray


@dataclass(frozen=True)
class PieceMaps:
    """Affine maps of one piece: u_H = x0 + X u, eliminated multipliers mu = mu0 + M u,
    v_H = vh0 + Vh u (eq. 19 KKT with the |.| slack eliminated). Multipliers in the order of
    the eliminated rows: biactive |.| rows, active gap rows, active speed rows."""

    x0: np.ndarray
    X: np.ndarray
    mu0: np.ndarray
    M: np.ndarray
    vh0: np.ndarray
    Vh: np.ndarray
    pattern: Pattern  # the pattern actually used (after the LICQ repair)
    kkt: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)
    # (Cholesky factor of the Schur complement S, the eliminated rows' indices in E_all)
    form: PieceForm | None = field(default=None, repr=False)   # the instant-free part

    def predict(self, u: np.ndarray) -> np.ndarray:
        """The human's inputs u_H (N,) for AV inputs u."""
        return self.x0 + self.X @ u

    def human_speeds(self, u: np.ndarray) -> np.ndarray:
        """The human's speeds v_H[1..N] for AV inputs u."""
        return self.vh0 + self.Vh @ u


class BestResponsePieces:
    """The human's QP (eq. 19) piece by piece, for AV plans u: lead = v_AV[0..N] = lead0 + Lu u.

    Holds the exact Jacobians in u of the human's q and bounds (they are affine in the lead
    speeds) and the condensed blocks of the human's problem in u_H."""

    def __init__(self, hqp: HumanQP, model: LongitudinalModel) -> None:
        n = model.horizon
        self.hqp = hqp
        self.rows = hqp.rows
        rows = self.rows
        self._phi_v_h, self._gam_v_h, self._lam_v_h = model.selector(1)
        # The human's q, l, u are affine in lead = v_AV[0..N]: exact Jacobians from unit vectors.
        zero = np.zeros(3)
        base = hqp.vectors(zero, np.zeros(n + 1))
        cols = [hqp.vectors(zero, e) for e in np.eye(n + 1)]
        with np.errstate(invalid="ignore"):
            jq, jlo, jhi = [np.nan_to_num(np.column_stack([c[i] - base[i] for c in cols]),
                                          nan=0.0) for i in range(3)]
        # Condensed human blocks in u_H: Puu, the |.| residual rows R3 (r = R3 u_H + c3), the
        # gap rows Gd and speed rows Gv.
        self._puu = hqp.P[rows.z_u, rows.z_u].copy()
        self._r3 = hqp.R[ABS_FEATURE].copy()
        self._gd_h = hqp.A[rows.gap, rows.z_u].copy()
        self._gvh = hqp.A[rows.speed, rows.z_u].copy()
        self._w_rd = float(hqp.params.weights.relative_distance)
        self._dual_tol = DUAL_TOL * (1.0 + hqp.params.weights.as_array().max())
        gv_av = model.selector(1)[1]                            # v_AV[1..N] = Gv u + free
        lu = np.vstack([np.zeros((1, n)), gv_av])               # lead = lead0 + Lu u
        # Jacobians in u of the human's vectors: q_u, c3, gap lo, v lo/hi
        self._jq_u = jq[rows.z_u] @ lu
        self._jc3_u = jlo[rows.slack_up] @ lu
        self._jgap_u = jlo[rows.gap] @ lu
        self._jvlo_u = jlo[rows.speed] @ lu
        self._jvhi_u = jhi[rows.speed] @ lu
        self._lam_lu = self._lam_v_h @ lu[:n]
        # Schur-complement data of the piece KKT systems: all 3N candidate rows E_all =
        # [R3; Gd; Gv], Puu^-1 E_all', E_all Puu^-1 E_all', and Puu^-1 of the u columns of q
        self._puu_cho = scipy.linalg.cho_factor(self._puu)
        self._e_all = np.vstack([self._r3, self._gd_h, self._gvh])
        self._pinv_e = scipy.linalg.cho_solve(self._puu_cho, self._e_all.T)
        self._k_all = self._e_all @ self._pinv_e
        self._x_free_u = -scipy.linalg.cho_solve(self._puu_cho, self._jq_u)
        self._ex_free_u = self._e_all @ self._x_free_u
        # the region's inactive rows in u: E_all X + J_all, and at u = 0 E_all x0 + c_sign *
        # at.lo[c_rows] (r_rd = R3 x + c3, d_H - d_s = Gd x - lo_gap, v_H = Gv x - lo_v + 0)
        self._j_all = np.vstack([self._jc3_u, -self._jgap_u, -self._jvlo_u])
        if not np.array_equal(self._jvlo_u, self._jvhi_u):
            raise ValueError("the speed rows' two bounds must move alike with the lead")
        # the rows' right-hand sides in u are Bu = -J_all; S M = E X_free - Bu on each piece
        self._rhs_u = self._ex_free_u + self._j_all
        self._c_rows = np.concatenate([np.arange(rows.slack_up.start, rows.slack_up.stop),
                                       np.arange(rows.gap.start, rows.gap.stop),
                                       np.arange(rows.speed.start, rows.speed.stop)])
        self._c_sign = np.concatenate([np.ones(n), -np.ones(n), np.zeros(n)])
        # region bound templates (``_build_form``): inactive rows with no slack row at its
        # lower end (r_rd <= 0), d_H >= d_s, speed offsets 0; eliminated rows by kind
        inf = np.inf
        self._lo_inactive = np.concatenate([np.full(n, -inf), np.zeros(2 * n)])
        self._hi_inactive = np.concatenate([np.zeros(n), np.full(n, inf), np.zeros(n)])
        self._elim_lo = np.array([-self._w_rd, -inf, -inf, 0.0])
        self._elim_hi = np.array([self._w_rd, 0.0, 0.0, inf])
        self._row_block = np.arange(3 * n) // n        # E_all's rows: |.| 0, gap 1, speed 2
        self._forms: OrderedDict[bytes, PieceForm | None] = OrderedDict()
        self.form_counts = {"hit": 0, "miss": 0}      # the cache's use (a diagnostic)
        self._last_instant: tuple[HumanInstant, _InstantTerms] | None = None

    def _puu_solve(self, b: np.ndarray) -> np.ndarray:
        """Puu^-1 b by its Cholesky factor (LAPACK potrs: scipy's cho_solve wrapper costs
        more than the solve at this size)."""
        x, _ = _potrs(self._puu_cho[0], b, lower=self._puu_cho[1])
        return np.asarray(x)

    def instant(self, x0: np.ndarray, lead0: np.ndarray) -> HumanInstant:
        q, lo, hi = self.hqp.vectors(x0, lead0)
        return HumanInstant(x0=x0, lead0=lead0, q=q, lo=lo, hi=hi)

    def pattern_of(self, duals: np.ndarray) -> Pattern:
        """The active pattern of a best response with these duals."""
        return Pattern.from_duals(duals, self._dual_tol, self.rows)

    def piece(self, pattern: Pattern, at: HumanInstant) -> PieceMaps | None:
        """Eliminate the human's KKT equalities for ``pattern`` (eq. 19).

        With the slack s eliminated (s = r on row k, s = -r on row N+k, r = 0 when both are
        active), the piece's problem in u_H is min 1/2 x'Puu x + (q_u + w_rd sum sigma_k R3[k])'x
        s.t. E x = b, with E the biactive |.| rows, the active gap and speed rows. Its KKT
        system [Puu E'; E 0][x; mu] = [-q; b] is solved for the constant and all N columns of
        u (q and b are affine in u through the AV's speeds) by the Schur complement S = E
        Puu^-1 E'. Everything but the constant column depends on the pattern alone (Puu, E
        and the u-columns of q and b are fixed), so that part (``PieceForm``: S's factor, the
        maps' u-columns, the region's rows) is computed once per pattern and kept
        (FORM_CACHE patterns, least recently used dropped); an instant costs a few
        matrix-vector products."""
        form = self.form(pattern)
        if form is None:
            return None
        inst = self._instant_terms(at)
        m = form.idx.size
        x0 = -(inst.x_free + form.sigma_term)
        if m:
            mu0, info = _potrs(form.chol, form.e_idx @ x0 - inst.b0_all[form.b_sel], lower=False)
            if info != 0:
                return None
            mu0 = np.asarray(mu0)
            x0 = x0 - form.pinv_idx @ mu0
        else:
            mu0 = np.zeros(0)
        if not math.isfinite(x0.sum() + mu0.sum()):     # a NaN or inf anywhere
            return None
        vh0 = inst.vh_base + self._gam_v_h @ x0
        return PieceMaps(x0=x0, X=form.X, mu0=mu0, M=form.M, vh0=vh0, Vh=form.Vh,
                         pattern=form.pattern, kkt=(form.chol, form.idx), form=form)

    def form(self, pattern: Pattern) -> PieceForm | None:
        """The instant-free part of ``pattern``'s piece (cached; None when its KKT system is
        singular)."""
        key = pattern.key()
        cache = self._forms
        if key in cache:
            cache.move_to_end(key)
            self.form_counts["hit"] += 1
            return cache[key]
        self.form_counts["miss"] += 1
        form = self._build_form(pattern)
        cache[key] = form
        if len(cache) > FORM_CACHE:
            cache.popitem(last=False)
        return form

    def _build_form(self, pattern: Pattern, independent: bool = False) -> PieceForm | None:
        """``form`` computed. ``independent``: the active rows are known to be linearly
        independent (the LICQ repair's own second call)."""
        rows = self.rows
        n = rows.horizon
        side = pattern.side
        low = side == AT_LOWER          # (4N,): slack_up, slack_dn, gap, speed (HumanRows)
        up = low[:n]
        bi = up & low[n:2 * n]
        sigma = np.where(up, 1.0, -1.0)
        sigma[bi] = 0.0
        gap = low[2 * n:3 * n]
        vs = side[3 * n:]
        v_act = vs != INACTIVE
        idx = np.concatenate([bi, gap, v_act]).nonzero()[0]     # rows of E_all, in order
        m = idx.size
        s_mat = self._k_all.take(idx, 0).take(idx, 1)
        if independent is False and m > 1 and v_act.any() and (gap.any() or bi.any()):
            # LICQ repair: at standstill the gap rows are implied by the v >= 0 rows (and
            # r_rd = 0 by both); keep a linearly independent subset of the active rows (a
            # pivoted Cholesky of S, rows in the order it picks them) and let the dropped
            # ones become inactive rows whose feasibility the region keeps
            tol = LICQ_PIVOT_TOL * float(np.max(np.diag(s_mat)))
            _, piv, rank, _ = _pstrf(s_mat, tol=tol)
            if rank < m:
                owners = np.concatenate([rows.slack_dn.start + np.flatnonzero(bi),
                                         rows.gap.start + np.flatnonzero(gap),
                                         rows.speed.start + np.flatnonzero(v_act)])
                return self._build_form(pattern.without(owners[piv[rank:] - 1]),
                                        independent=True)
        sigma_term = self._w_rd * (self._pinv_e[:, :n] @ sigma)
        # the eliminated rows' kinds: |.|, gap, speed at its lower / upper bound (0-3); the
        # speed rows come last in idx
        kind = self._row_block.take(idx)
        n_v = int(np.count_nonzero(v_act))
        if n_v:
            kind[m - n_v:] += vs[v_act] == AT_UPPER
        # the rows' right-hand sides in the instant's b0_all (4N: -c3, the gap's lower bound,
        # the speed's lower and upper bounds): which entry each eliminated row takes
        b_sel = idx + n * (kind == 3)
        if m:
            chol, info = _potrf(s_mat, lower=False, overwrite_a=True, clean=True)
            if info != 0:
                return None
            e_idx = self._e_all.take(idx, 0)
            pinv_idx = self._pinv_e.take(idx, 1)
            # E X = Bu with X = X_free - Puu^-1 E' M: S M = E X_free - Bu
            mu_u, info = _potrs(chol, self._rhs_u.take(idx, 0), lower=False)
            if info != 0:
                return None
            x_u = self._x_free_u - pinv_idx @ mu_u
        else:
            chol, mu_u = np.zeros((0, 0)), np.zeros((0, n))
            e_idx, pinv_idx = np.zeros((0, n)), np.zeros((n, 0))
            x_u = self._x_free_u
        if not math.isfinite(x_u.sum() + mu_u.sum()):     # a NaN or inf anywhere
            return None
        vh_u = self._gam_v_h @ x_u + self._lam_lu
        # the region's rows (``region``): inactive rows E_all X + J_all, eliminated rows M;
        # their bounds relative to the instant's values (row value at u = 0), unit-norm rows
        r = self._e_all @ x_u + self._j_all
        r[idx] = mu_u
        norm = np.sqrt(np.einsum("ij,ij->i", r, r))
        # rows constant in u (a k = 0 row where u_H[0] does not depend on u, norms 1e-20 to
        # 1e-11 against 1e-6 and up): normalized, rounding noise would become a row
        flat = np.flatnonzero(norm < FLAT_ROW)
        if flat.size:
            r[flat] = 0.0
            norm[flat] = 1.0
        # bounds of the inactive rows (the |.| row's side by its active slack row: r_rd >= 0
        # with s = r, else <= 0; d_H >= d_s; the speed rows' offsets come with the instant)
        # and of the eliminated ones by kind (_elim_lo/_elim_hi: |.|, gap, speed at its
        # lower / upper bound)
        up1 = up ^ bi                  # a single active slack row (bi is within both)
        lo = self._lo_inactive.copy()
        hi = self._hi_inactive.copy()
        lo[:n][up1] = 0.0
        hi[:n][up1] = np.inf
        lo[idx] = self._elim_lo[kind]
        hi[idx] = self._elim_hi[kind]
        speed_rows = (~v_act).nonzero()[0] + 3 * n     # inactive speed rows (human QP rows)
        r /= norm[:, None]                     # unit rows
        # the multipliers' layout (``duals``): E_all's gap and speed rows k are the human
        # rows N + k on (HumanRows: gap from 2N, speed from 3N)
        dual_base = np.zeros(rows.count)
        dual_base[:n][up1] = -self._w_rd
        dual_base[n:2 * n][low[n:2 * n] ^ bi] = -self._w_rd
        n_bi = int(np.count_nonzero(bi))
        mu_rows = idx[n_bi:] + n
        mu_upper = kind[n_bi:] == 3         # a speed row active at its upper bound
        for a in (x_u, mu_u, vh_u, r, norm, lo, hi, dual_base, mu_rows, mu_upper):
            a.setflags(write=False)
        return PieceForm(pattern=pattern, idx=idx, chol=chol, X=x_u, M=mu_u, Vh=vh_u,
                         e_idx=e_idx, pinv_idx=pinv_idx,
                         sigma_term=sigma_term, b_sel=b_sel, R=r, norm=norm,
                         lo=lo, hi=hi, speed_rows=speed_rows, flat=flat,
                         dual_base=dual_base, n_bi=n_bi, mu_rows=mu_rows, mu_upper=mu_upper)

    def _instant_terms(self, at: HumanInstant) -> _InstantTerms:
        """The pattern-free terms of an instant's pieces, once per instant."""
        if self._last_instant is not None and self._last_instant[0] is at:
            return self._last_instant[1]
        rows = self.rows
        n = rows.horizon
        terms = _InstantTerms(
            x_free=self._puu_solve(at.q[rows.z_u]),
            b0_all=np.concatenate([-at.lo[rows.slack_up], at.lo[rows.gap], at.lo[rows.speed],
                                   at.hi[rows.speed]]),
            vh_base=self._phi_v_h @ at.x0 + self._lam_v_h @ at.lead0[:n],
            c0=self._c_sign * at.lo[self._c_rows])
        self._last_instant = (at, terms)
        return terms

    def duals(self, maps: PieceMaps, u: np.ndarray) -> np.ndarray:
        """The piece's multipliers of all 4N human rows at AV inputs u (OSQP's convention,
        ``HumanRows`` order): the eliminated rows' mu = mu0 + M u, the slack rows' from the
        slack's stationarity w_rd + y_up + y_dn = 0 (one active row carries -w_rd; both
        active: y_dn - y_up = mu, the biactive multiplier), zero on inactive rows."""
        mu = maps.mu0 + maps.M @ u
        w = self._w_rd
        form = maps.form
        if form is not None:            # the layout kept with the piece's form
            n, nb = self.rows.horizon, form.n_bi
            y = form.dual_base.copy()
            k_bi = form.idx[:nb]
            y[k_bi] = (-w - mu[:nb]) / 2.0
            y[n + k_bi] = (mu[:nb] - w) / 2.0
            y[form.mu_rows] = mu[nb:]
            return y
        rows = self.rows
        pattern = maps.pattern
        bi, gap = pattern.biactive, pattern.gap_active
        v_act = pattern.speed_side != INACTIVE
        nb, ng = int(bi.sum()), int(gap.sum())
        y = np.zeros(rows.count)
        y_up, y_dn = y[rows.slack_up], y[rows.slack_dn]        # views
        y_up[pattern.slack_up] = -w
        y_dn[pattern.slack_dn] = -w
        y_up[bi] = (-w - mu[:nb]) / 2.0
        y_dn[bi] = (mu[:nb] - w) / 2.0
        y[rows.gap.start + np.flatnonzero(gap)] = mu[nb:nb + ng]
        y[rows.speed.start + np.flatnonzero(v_act)] = mu[nb + ng:]
        return y

    def refinement(self, maps: PieceMaps, check: KKTCheck) -> np.ndarray:
        """One step of iterative refinement of the piece's KKT solution from residuals
        measured on the full human QP (``HumanPlanner.check_kkt``): the correction (N,) of u_H
        that solves the piece's KKT system for the u-block of the full stationarity residual
        and the eliminated rows' residuals (r_rd on biactive |.| rows, A z - bound on active
        gap and speed rows). Its size estimates how far the prediction is from the exact
        solution on its pattern."""
        if maps.kkt is None:
            raise ValueError("these piece maps carry no KKT factorization")
        form = maps.form
        if form is not None:            # the rows' layout kept with the form (``duals``)
            n, nb = self.rows.horizon, form.n_bi
            pa = self._puu_solve(-check.stationarity[:n])
            if form.idx.size == 0:
                return pa
            az = check.az
            slack = az[:2 * n] - check.lo[:2 * n]
            k_bi = form.idx[:nb]
            rows_mu = form.mu_rows
            bound = np.where(form.mu_upper, check.hi[rows_mu], check.lo[rows_mu])
            rhs = form.e_idx @ pa + np.concatenate([(slack[n + k_bi] - slack[k_bi]) / 2.0,
                                                    az[rows_mu] - bound])
            dmu, _ = _potrs(form.chol, rhs, lower=False)
            return np.asarray(pa - form.pinv_idx @ dmu)
        rows = self.rows
        pattern = maps.pattern
        bi = pattern.biactive
        az = check.az
        slack = az - check.lo          # s - r on slack_up rows, s + r on slack_dn rows
        r_bi = (slack[rows.slack_dn][bi] - slack[rows.slack_up][bi]) / 2.0
        gap = az[rows.gap][pattern.gap_active] - check.lo[rows.gap][pattern.gap_active]
        vs = pattern.speed_side
        bound = np.where(vs == AT_UPPER, check.hi[rows.speed], check.lo[rows.speed])
        speed = (az[rows.speed] - bound)[vs != INACTIVE]
        # K [dx; dmu] = -[r_u; r_rows]: dx = Puu^-1 a - Puu^-1 E' dmu, S dmu = E Puu^-1 a - b
        a = -check.stationarity[rows.z_u]
        pa = self._puu_solve(a)
        chol, idx = maps.kkt
        if idx.size == 0:
            return pa
        rhs = self._e_all[idx] @ pa + np.concatenate([r_bi, gap, speed])
        dmu, _ = _potrs(chol, rhs, lower=False)
        return np.asarray(pa - self._pinv_e[:, idx] @ dmu)

    def region(self, maps: PieceMaps, at: HumanInstant) -> Region:
        """The region of the piece ``maps``: its inactive rows feasible and its eliminated
        multipliers of the right sign (``Region.crossed``: the pattern change across either
        end of each row).

        Three rows per k (3N, a fixed layout, the row order of E_all): the |.| row (r_rd >= 0
        or <= 0 on a single active slack row; -w_rd <= mu <= w_rd when both are active), the
        gap row (d_H >= d_s when inactive; mu <= 0 when active) and the speed row (v_min <=
        v_H <= v_max when inactive, two-sided; the multiplier's sign when active). The rows
        are the pattern's (``PieceForm``); the instant moves their bounds."""
        form = maps.form
        if form is None:
            raise ValueError("these piece maps carry no piece form")
        n = self.rows.horizon
        # the rows' values at u = 0: r_rd = R3 x0 + c3, d_H - d_s, v_H (inactive rows), and
        # the eliminated rows' multipliers mu0
        val0 = self._e_all @ maps.x0 + self._instant_terms(at).c0
        val0[form.idx] = maps.mu0
        lo = form.lo - val0
        hi = form.hi - val0
        k = form.speed_rows                 # the human QP's rows 3N + k
        j = k - n                           # their region rows 2N + k
        lo[j] += at.lo.take(k)
        hi[j] += at.hi.take(k)
        if form.flat.size:
            # a row constant in u holds everywhere (no row) or nowhere (lo > hi: no region)
            f = form.flat
            holds = (lo[f] <= FLAT_TOL * (1.0 + np.abs(val0[f])))
            holds &= (hi[f] >= -FLAT_TOL * (1.0 + np.abs(val0[f])))
            lo[f] = np.where(holds, -np.inf, 1.0)
            hi[f] = np.where(holds, np.inf, 0.0)
        lo /= form.norm
        hi /= form.norm
        return Region(R=form.R, lo=lo, hi=hi, pattern=form.pattern)
