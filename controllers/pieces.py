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

Row layout of the human QP: ``HumanRows`` (human.py). Multiplier signs follow OSQP's convention
(y < 0 on an active lower bound, y > 0 on an active upper one).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
import scipy.linalg.lapack

from .features import ABS_FEATURE
from .human import HumanQP, HumanRows, KKTCheck
from .model import LongitudinalModel, shift_inputs

# Per-row values of a pattern: the row is inactive, or active at its lower / upper bound.
INACTIVE = 0
AT_LOWER = -1
AT_UPPER = 1
DUAL_TOL = 1e-9       # a dual is nonzero above this, relative to 1 + the largest weight
LICQ_PIVOT_TOL = 1e-12  # relative pivot of S = E Puu^-1 E' below which an active row is dependent
_potrf, _potrs, _pstrf = scipy.linalg.lapack.get_lapack_funcs(("potrf", "potrs", "pstrf"),
                                                              (np.zeros(1),))


@dataclass(frozen=True, eq=False)
class Pattern:
    """A complementarity pattern W: per row of the human QP (``HumanRows``), INACTIVE, AT_LOWER
    or AT_UPPER. The slack rows have lower bounds only, the gap rows too."""

    side: np.ndarray  # (4N,) int, read-only
    rows: HumanRows

    def __post_init__(self) -> None:
        side = np.array(self.side, dtype=int)
        if side.shape != (self.rows.count,):
            raise ValueError(f"a pattern needs {self.rows.count} rows, got {side.shape}")
        side.setflags(write=False)
        object.__setattr__(self, "side", side)

    @classmethod
    def from_duals(cls, duals: np.ndarray, tol: float, rows: HumanRows) -> Pattern:
        """The active pattern of a best response: rows with a nonzero dual are active."""
        return cls(np.where(duals > tol, AT_UPPER, np.where(duals < -tol, AT_LOWER, INACTIVE)),
                   rows)

    @property
    def slack_up(self) -> np.ndarray:
        """(N,) bool: s >= r_rd active."""
        return self.side[self.rows.slack_up] == AT_LOWER

    @property
    def slack_dn(self) -> np.ndarray:
        """(N,) bool: s >= -r_rd active."""
        return self.side[self.rows.slack_dn] == AT_LOWER

    @property
    def biactive(self) -> np.ndarray:
        """(N,) bool: both slack rows active (r_rd = 0)."""
        return self.slack_up & self.slack_dn

    @property
    def gap_active(self) -> np.ndarray:
        """(N,) bool: d_H = d_s."""
        return self.side[self.rows.gap] == AT_LOWER

    @property
    def speed_side(self) -> np.ndarray:
        """(N,) int: INACTIVE, AT_LOWER (v_H = v_min) or AT_UPPER (v_H = v_max)."""
        return self.side[self.rows.speed]

    def normalized(self) -> Pattern:
        """Every |.| slack needs at least one of its two rows active (w_rd > 0), and the slack
        rows have lower bounds only."""
        side = self.side.copy()
        up, slacks = side[self.rows.slack_up], side[self.rows.slacks]   # views
        up[(up == INACTIVE) & (side[self.rows.slack_dn] == INACTIVE)] = AT_LOWER
        slacks[slacks > 0] = AT_LOWER
        return Pattern(side, self.rows)

    def shifted(self) -> Pattern:
        """The pattern one step on (each block of N rows as ``shift_inputs``): the next control
        step's warm start."""
        n = self.rows.horizon
        return Pattern(np.concatenate([shift_inputs(b) for b in self.side.reshape(4, n)]),
                       self.rows)

    def without(self, rows: np.ndarray) -> Pattern:
        """The pattern with the given rows made inactive."""
        side = self.side.copy()
        side[rows] = INACTIVE
        return Pattern(side, self.rows)

    def key(self) -> bytes:
        """Hashable identity (the walk's visited set)."""
        return self.side.tobytes()


@dataclass(frozen=True)
class HumanInstant:
    """The human's side of one planning instant: state x_H[0] (3,), the AV's speeds at u = 0
    lead0 = v_AV[0..N] (N+1,), and the human QP's q, lo, hi there (lead = lead0 + Lu u)."""

    x0: np.ndarray
    lead0: np.ndarray
    q: np.ndarray
    lo: np.ndarray
    hi: np.ndarray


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

    def predict(self, u: np.ndarray) -> np.ndarray:
        """The human's inputs u_H (N,) for AV inputs u."""
        return self.x0 + self.X @ u

    def human_speeds(self, u: np.ndarray) -> np.ndarray:
        """The human's speeds v_H[1..N] for AV inputs u."""
        return self.vh0 + self.Vh @ u


@dataclass(frozen=True)
class Region:
    """A piece's region lo <= R u <= hi (unit-norm rows; 3N rows in a fixed layout, see
    ``BestResponsePieces.region``, or none). ``pattern``: the piece's pattern, from which
    ``crossed`` reads the adjacent piece across either end of a row."""

    R: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    pattern: Pattern | None = None

    @classmethod
    def empty(cls, horizon: int) -> Region:
        """No rows (the AV's bounds only)."""
        return cls(R=np.zeros((0, horizon)), lo=np.zeros(0), hi=np.zeros(0))

    @property
    def size(self) -> int:
        return int(self.R.shape[0])

    def contains(self, u: np.ndarray, tol: float) -> bool:
        """Whether AV inputs u lie in the region (within ``tol`` on each unit-norm row)."""
        ru = self.R @ u
        return bool(np.all(ru >= self.lo - tol) and np.all(ru <= self.hi + tol))

    def crossed(self, pattern: Pattern, duals: np.ndarray, binding: np.ndarray) -> Pattern:
        """The pattern across the binding rows (duals > 0: upper end), normalized.

        Row k of block 0 (the |.| row): a biactive k leaves row k at its lower end (mu =
        -w_rd) and row N+k at its upper end; s = r (r >= 0) binds below, row N+k joins;
        s = -r (r <= 0) binds above, row k joins. Block 1 (gap): inactive, it joins; active,
        it leaves. Block 2 (speed): inactive, the bound at that end joins; active, it leaves.
        """
        rows = pattern.rows
        n = rows.horizon
        side = pattern.side.copy()
        bi = pattern.biactive
        for i in np.flatnonzero(binding):       # a few rows: a loop is cheaper than masks
            block, k = divmod(int(i), n)
            upper = bool(duals[i] > 0)
            if block == 0:
                if bi[k]:
                    side[(rows.slack_dn if upper else rows.slack_up).start + k] = INACTIVE
                elif upper:
                    side[rows.slack_up.start + k] = AT_LOWER
                else:
                    side[rows.slack_dn.start + k] = AT_LOWER
            elif block == 1:
                j = rows.gap.start + k
                side[j] = INACTIVE if side[j] != INACTIVE else AT_LOWER
            else:
                j = rows.speed.start + k
                if side[j] != INACTIVE:
                    side[j] = INACTIVE
                else:
                    side[j] = AT_UPPER if upper else AT_LOWER
        return Pattern(side, rows).normalized()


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
        # the region's inactive rows in u: E_all X + J_all, and at u = 0 E_all x0 + c_sign *
        # at.lo[c_rows] (r_rd = R3 x + c3, d_H - d_s = Gd x - lo_gap, v_H = Gv x - lo_v + 0)
        self._j_all = np.vstack([self._jc3_u, -self._jgap_u, -self._jvlo_u])
        if not np.array_equal(self._jvlo_u, self._jvhi_u):
            raise ValueError("the speed rows' two bounds must move alike with the lead")
        self._bu_all = -self._j_all          # the rows' right-hand sides in u
        self._c_rows = np.concatenate([np.arange(rows.slack_up.start, rows.slack_up.stop),
                                       np.arange(rows.gap.start, rows.gap.stop),
                                       np.arange(rows.speed.start, rows.speed.stop)])
        self._c_sign = np.concatenate([np.ones(n), -np.ones(n), np.zeros(n)])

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

    def piece(self, pattern: Pattern, at: HumanInstant, independent: bool = False
              ) -> PieceMaps | None:
        """Eliminate the human's KKT equalities for ``pattern`` (eq. 19).

        With the slack s eliminated (s = r on row k, s = -r on row N+k, r = 0 when both are
        active), the piece's problem in u_H is min 1/2 x'Puu x + (q_u + w_rd sum sigma_k R3[k])'x
        s.t. E x = b, with E the biactive |.| rows, the active gap and speed rows. Its KKT
        system [Puu E'; E 0][x; mu] = [-q; b] is solved once for the constant and all N
        columns of u (q and b are affine in u through the AV's speeds), by the Schur
        complement S = E Puu^-1 E' (Puu is fixed: Puu^-1 E_all' and E_all Puu^-1 E_all' of
        all 3N candidate rows are precomputed, so S is a submatrix and one Cholesky).
        ``independent``: the active rows are known to be linearly independent (the LICQ
        repair's own second call)."""
        rows = self.rows
        n = rows.horizon
        bi = pattern.biactive
        sigma = np.where(bi, 0.0, np.where(pattern.slack_up, 1.0, -1.0))
        gap = pattern.gap_active
        vs = pattern.speed_side
        v_act = vs != INACTIVE
        idx = np.concatenate([np.flatnonzero(bi), n + np.flatnonzero(gap),
                              2 * n + np.flatnonzero(v_act)])
        m = idx.size
        s_mat = self._k_all[idx][:, idx]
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
                return self.piece(pattern.without(owners[piv[rank:] - 1]), at,
                                  independent=True)
        # x_free = -Puu^-1 q (constant and u columns): the solution without the rows
        x_free = np.empty((n, 1 + n))
        x_free[:, 0] = -(self._puu_solve(at.q[rows.z_u])
                         + self._w_rd * (self._pinv_e[:, :n] @ sigma))
        x_free[:, 1:] = self._x_free_u
        if m:
            # the rows' right-hand sides: -c3 (r_rd = 0), the gap's and the speed's bound
            b0_all = np.concatenate([-at.lo[rows.slack_up], at.lo[rows.gap],
                                     np.where(vs == AT_UPPER, at.hi[rows.speed],
                                              at.lo[rows.speed])])
            b = np.empty((m, 1 + n))
            b[:, 0] = b0_all[idx]
            b[:, 1:] = self._bu_all[idx]
            chol, info = _potrf(s_mat, lower=False, overwrite_a=True, clean=True)
            if info != 0:
                return None
            # E x = b with x = x_free - Puu^-1 E' mu: S mu = E x_free - b
            mu, info = _potrs(chol, self._e_all[idx] @ x_free - b, lower=False)
            if info != 0:
                return None
            x = x_free - self._pinv_e[:, idx] @ mu
        else:
            chol, mu = np.zeros((0, 0)), np.zeros((0, 1 + n))
            x = x_free
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(mu))):
            return None
        x0, x_u = x[:, 0], x[:, 1:]
        # v_H = Phi_v x0 + Gam_v u_H + Lam_v lead[:N]
        vh0 = self._phi_v_h @ at.x0 + self._gam_v_h @ x0 + self._lam_v_h @ at.lead0[:n]
        vh_u = self._gam_v_h @ x_u + self._lam_lu
        return PieceMaps(x0=x0, X=x_u, mu0=mu[:, 0], M=mu[:, 1:], vh0=vh0, Vh=vh_u,
                         pattern=pattern, kkt=(chol, idx))

    def duals(self, maps: PieceMaps, u: np.ndarray) -> np.ndarray:
        """The piece's multipliers of all 4N human rows at AV inputs u (OSQP's convention,
        ``HumanRows`` order): the eliminated rows' mu = mu0 + M u, the slack rows' from the
        slack's stationarity w_rd + y_up + y_dn = 0 (one active row carries -w_rd; both
        active: y_dn - y_up = mu, the biactive multiplier), zero on inactive rows."""
        rows = self.rows
        pattern = maps.pattern
        bi, gap = pattern.biactive, pattern.gap_active
        v_act = pattern.speed_side != INACTIVE
        mu = maps.mu0 + maps.M @ u
        nb, ng = int(bi.sum()), int(gap.sum())
        w = self._w_rd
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
        v_H <= v_max when inactive, two-sided; the multiplier's sign when active)."""
        rows = self.rows
        n = rows.horizon
        pattern = maps.pattern
        if maps.kkt is None:
            raise ValueError("these piece maps carry no row indices")
        idx = maps.kkt[1]                                   # the eliminated rows, in E_all
        # inactive rows: the residual r_rd = R3 x + c3, the gap d_H - d_s, the speed v_H
        r = self._e_all @ maps.X + self._j_all
        val0 = self._e_all @ maps.x0 + self._c_sign * at.lo[self._c_rows]
        inf = np.inf
        up1 = pattern.slack_up & ~pattern.biactive
        lo = np.concatenate([np.where(up1, -val0[:n], -inf), -val0[n:2 * n],
                             at.lo[rows.speed] - val0[2 * n:]])
        hi = np.concatenate([np.where(up1, inf, -val0[:n]), np.full(n, inf),
                             at.hi[rows.speed] - val0[2 * n:]])
        # eliminated rows: their multipliers mu = mu0 + M u, with the bounds of their sign
        r[idx] = maps.M
        block = idx // n
        at_upper = pattern.side[rows.speed.start + idx % n] == AT_UPPER
        w = self._w_rd
        lo[idx] = np.where(block == 0, -w, np.where((block == 2) & at_upper, 0.0, -inf)) \
            - maps.mu0
        hi[idx] = np.where(block == 0, w, np.where((block == 2) & at_upper, inf, 0.0)) \
            - maps.mu0
        norm = np.maximum(np.sqrt(np.einsum("ij,ij->i", r, r)), 1e-300)
        return Region(R=r / norm[:, None], lo=lo / norm, hi=hi / norm, pattern=pattern)

