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

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from .features import ABS_FEATURE
from .human import HumanQP, HumanRows
from .model import LongitudinalModel, shift_inputs

# Per-row values of a pattern: the row is inactive, or active at its lower / upper bound.
INACTIVE = 0
AT_LOWER = -1
AT_UPPER = 1
LICQ_TOL = 1e-9       # relative pivot below which an active human row is dependent
DUAL_TOL = 1e-9       # a dual is nonzero above this, relative to 1 + the largest weight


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

    def predict(self, u: np.ndarray) -> np.ndarray:
        """The human's inputs u_H (N,) for AV inputs u."""
        return self.x0 + self.X @ u

    def human_speeds(self, u: np.ndarray) -> np.ndarray:
        """The human's speeds v_H[1..N] for AV inputs u."""
        return self.vh0 + self.Vh @ u


@dataclass(frozen=True)
class Region:
    """A piece's region lo <= R u <= hi (unit-norm rows). Row i, when its lower end binds,
    sets human row ``lower_row[i]`` of the pattern to ``lower_to[i]``; when its upper end binds,
    row ``upper_row[i]`` to ``upper_to[i]`` (the adjacent piece across that boundary)."""

    R: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    lower_row: np.ndarray
    lower_to: np.ndarray
    upper_row: np.ndarray
    upper_to: np.ndarray

    @classmethod
    def empty(cls, horizon: int) -> Region:
        """No rows (the AV's bounds only)."""
        none = np.zeros(0, dtype=int)
        return cls(R=np.zeros((0, horizon)), lo=np.zeros(0), hi=np.zeros(0), lower_row=none,
                   lower_to=none, upper_row=none, upper_to=none)

    @property
    def size(self) -> int:
        return int(self.R.shape[0])

    def crossed(self, pattern: Pattern, duals: np.ndarray, binding: np.ndarray) -> Pattern:
        """The pattern across the binding rows (duals > 0: upper end), normalized."""
        side = pattern.side.copy()
        for i in np.flatnonzero(binding):
            if duals[i] > 0:
                side[self.upper_row[i]] = self.upper_to[i]
            else:
                side[self.lower_row[i]] = self.lower_to[i]
        return Pattern(side, pattern.rows).normalized()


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
        system [Puu E'; E 0][x; mu] = [-q; b] is solved once for the constant and all N
        columns of u (q and b are affine in u through the AV's speeds)."""
        rows = self.rows
        n = rows.horizon
        bi = pattern.biactive
        sigma = np.where(bi, 0.0, np.where(pattern.slack_up, 1.0, -1.0))
        gap = pattern.gap_active
        vs = pattern.speed_side
        v_act = vs != INACTIVE
        c3 = at.lo[rows.slack_up]
        qlin0 = at.q[rows.z_u] + self._w_rd * (sigma @ self._r3)
        e = np.vstack([self._r3[bi], self._gd_h[gap], self._gvh[v_act]])
        if e.shape[0] > 1 and v_act.any() and (gap.any() or bi.any()):
            # LICQ repair: at standstill the gap rows are implied by the v >= 0 rows (and
            # r_rd = 0 by both); keep a linearly independent subset of the active rows and
            # let the dropped ones become inactive rows whose feasibility the region keeps
            _, r_fac, piv = scipy.linalg.qr(e.T, mode="economic", pivoting=True)
            diag = np.abs(np.diag(r_fac))
            rank = int(np.sum(diag > LICQ_TOL * max(diag[0], 1e-300)))
            if rank < e.shape[0]:
                owners = np.concatenate([rows.slack_dn.start + np.flatnonzero(bi),
                                         rows.gap.start + np.flatnonzero(gap),
                                         rows.speed.start + np.flatnonzero(v_act)])
                return self.piece(pattern.without(owners[piv[rank:]]), at)
        upper = vs == AT_UPPER
        vb0 = np.where(upper, at.hi[rows.speed], at.lo[rows.speed])[v_act]
        vbu = np.where(upper[:, None], self._jvhi_u, self._jvlo_u)[v_act]
        b0 = np.concatenate([-c3[bi], at.lo[rows.gap][gap], vb0])
        bu = np.vstack([-self._jc3_u[bi], self._jgap_u[gap], vbu])
        m = e.shape[0]
        kkt = np.zeros((n + m, n + m))
        kkt[:n, :n] = self._puu
        kkt[:n, n:] = e.T
        kkt[n:, :n] = e
        rhs = np.empty((n + m, 1 + n))
        rhs[:n, 0] = -qlin0
        rhs[:n, 1:] = -self._jq_u
        rhs[n:, 0] = b0
        rhs[n:, 1:] = bu
        try:
            sol = np.linalg.solve(kkt, rhs)
        except np.linalg.LinAlgError:
            return None
        if not np.all(np.isfinite(sol)):
            return None
        x0, x_u = sol[:n, 0], sol[:n, 1:]
        # v_H = Phi_v x0 + Gam_v u_H + Lam_v lead[:N]
        vh0 = self._phi_v_h @ at.x0 + self._gam_v_h @ x0 + self._lam_v_h @ at.lead0[:n]
        vh_u = self._gam_v_h @ x_u + self._lam_lu
        return PieceMaps(x0=x0, X=x_u, mu0=sol[n:, 0], M=sol[n:, 1:], vh0=vh0, Vh=vh_u,
                         pattern=pattern)

    def region(self, maps: PieceMaps, at: HumanInstant) -> Region:
        """The region of the piece ``maps``: its inactive rows feasible and its eliminated
        multipliers of the right sign, each row with the pattern change across either end.

        Three rows per k (3N, a fixed layout): the |.| row (r_rd >= 0 or <= 0 on a single
        active slack row; -w_rd <= mu <= w_rd when both are active), the gap row (d_H >= d_s
        when inactive; mu <= 0 when active) and the speed row (v_min <= v_H <= v_max when
        inactive, two-sided; the multiplier's sign when active)."""
        rows = self.rows
        n = rows.horizon
        pattern = maps.pattern
        bi = pattern.biactive
        gap = pattern.gap_active
        vs = pattern.speed_side
        v_act = vs != INACTIVE
        up1 = pattern.slack_up & ~bi
        inf = np.inf
        ks = np.arange(n)
        k_up, k_dn = rows.slack_up.start + ks, rows.slack_dn.start + ks
        k_gap, k_v = rows.gap.start + ks, rows.speed.start + ks
        nb, ng = int(bi.sum()), int(gap.sum())
        # the eliminated multipliers (order of PieceMaps: biactive, gap, speed) spread over k
        mu_u = np.zeros((3, n, n))
        mu_0 = np.zeros((3, n))
        for j, (mask, start) in enumerate(((bi, 0), (gap, nb), (v_act, nb + ng))):
            cnt = int(mask.sum())
            mu_u[j, mask] = maps.M[start:start + cnt]
            mu_0[j, mask] = maps.mu0[start:start + cnt]
        r = np.empty((3 * n, n))
        lo = np.empty(3 * n)
        hi = np.empty(3 * n)
        lower_row = np.empty(3 * n, dtype=int)
        lower_to = np.empty(3 * n, dtype=int)
        upper_row = np.empty(3 * n, dtype=int)
        upper_to = np.empty(3 * n, dtype=int)
        a_, b_, c_ = slice(0, n), slice(n, 2 * n), slice(2 * n, 3 * n)
        # |.| residual r = R3 x + c3: s = r needs r >= 0 (binding: row N+k joins), s = -r
        # needs r <= 0 (binding: row k joins); biactive mu = -w_rd drops row k, w_rd row N+k
        r0 = self._r3 @ maps.x0 + at.lo[rows.slack_up]
        w = self._w_rd
        r[a_] = np.where(bi[:, None], mu_u[0], self._r3 @ maps.X + self._jc3_u)
        lo[a_] = np.where(bi, -w - mu_0[0], np.where(up1, -r0, -inf))
        hi[a_] = np.where(bi, w - mu_0[0], np.where(up1, inf, -r0))
        lower_row[a_] = np.where(bi, k_up, np.where(up1, k_dn, k_up))
        lower_to[a_] = np.where(bi | ~up1, INACTIVE, AT_LOWER)
        upper_row[a_] = np.where(bi, k_dn, np.where(up1, k_dn, k_up))
        upper_to[a_] = np.where(bi | up1, INACTIVE, AT_LOWER)
        # gap: inactive d_H >= d_s (binding: joins); active mu <= 0 (binding: leaves)
        d0 = self._gd_h @ maps.x0 - at.lo[rows.gap]
        r[b_] = np.where(gap[:, None], mu_u[1], self._gd_h @ maps.X - self._jgap_u)
        lo[b_] = np.where(gap, -inf, -d0)
        hi[b_] = np.where(gap, -mu_0[1], inf)
        lower_row[b_] = upper_row[b_] = k_gap
        lower_to[b_] = np.where(gap, INACTIVE, AT_LOWER)
        upper_to[b_] = INACTIVE
        # speed: inactive v_min <= v <= v_max (binding: that side joins); active lower
        # mu <= 0, active upper mu >= 0 (binding: leaves)
        v0 = self._gvh @ maps.x0
        upper = vs == AT_UPPER
        r[c_] = np.where(v_act[:, None], mu_u[2], self._gvh @ maps.X - self._jvlo_u)
        lo[c_] = np.where(v_act, np.where(upper, -mu_0[2], -inf), at.lo[rows.speed] - v0)
        hi[c_] = np.where(v_act, np.where(upper, inf, -mu_0[2]), at.hi[rows.speed] - v0)
        lower_row[c_] = upper_row[c_] = k_v
        lower_to[c_] = np.where(v_act, INACTIVE, AT_LOWER)
        upper_to[c_] = np.where(v_act, INACTIVE, AT_UPPER)
        norm = np.maximum(np.sqrt(np.einsum("ij,ij->i", r, r)), 1e-300)
        return Region(R=r / norm[:, None], lo=lo / norm, hi=hi / norm, lower_row=lower_row,
                      lower_to=lower_to, upper_row=upper_row, upper_to=upper_to)
