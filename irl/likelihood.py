"""Max-entropy trajectory likelihood under the Laplace approximation (Levine & Koltun 2012).

For one window with reward r(u) = -C_H(u) (the eq. 19 objective, features.py) and its gradient
g and Hessian H with respect to the human's inputs u[0..N-1] at the demonstrated inputs,

    log P(u) = 1/2 g' H^-1 g + 1/2 log det(-H) - N/2 log(2 pi).

C_H is linear in the weights, C_H = sum_j w_j F_j(u) with F_j = sum_{k=1..N} f_j[k], so
g = -sum_j w_j G_j and -H = M = sum_j w_j H_j. The per-feature G_j (W, N) and H_j are computed
once per window set (``feature_derivatives``); each likelihood evaluation only forms M, one
batched Cholesky factorization and a few batched products. The three squared features have
Hessians 2 R_j' R_j that are the same for every window; f_rd's |r| is smoothed by the
pseudo-Huber sqrt(r^2 + w^2) - w (width ``abs_smoothing_m``, default 0.5 m, for the fit only),
whose Hessian R' diag(phi''(r)) R differs per window.

The human's constraints (d_H >= d_s, v_min <= v_H <= v_max) are ignored in the likelihood: the
Laplace approximation treats each demonstration as an unconstrained local optimum.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..controllers import features
from ..controllers.features import (
    ABS_FEATURE,
    SQUARED,
    feature_values,
    residual_matrix,
    residual_offsets,
)
from ..controllers.model import LongitudinalModel
from ..controllers.params import DEFAULT_STANDSTILL_GAP_M
from .demos import WindowSet

DEFAULT_ABS_SMOOTHING_M = 0.5
_SQ = np.flatnonzero(SQUARED)


def residual_jacobians(model: LongitudinalModel, tau_h_s: float) -> np.ndarray:
    """R (4, N, N): d r_j[k] / d u[i] (features.residual_jacobians for this model)."""
    gd, gv, ga = (model.selector(c)[1] for c in range(3))
    return features.residual_jacobians((gd, gv, ga), tau_h_s)


def window_residuals(
    windows: WindowSet, u: np.ndarray, tau_h_s: float, *, model: LongitudinalModel,
    standstill_gap_m: float = DEFAULT_STANDSTILL_GAP_M,
) -> np.ndarray:
    """Residuals (W, N, 4) at k = 1..N for inputs u (W, N), predicted with the exact model."""
    n = model.horizon
    if windows.horizon != n:
        raise ValueError(f"windows have horizon {windows.horizon}, the model {n}")
    flat = windows.x0 @ model.Phi.T + u @ model.Gamma.T + windows.lead_speed[:, :n] @ model.Lam.T
    states = flat.reshape(-1, n, 3)
    offsets = np.empty((windows.n_windows, n, 4))
    # residual_offsets takes one speed limit: call it once per distinct limit (one per event).
    limits, group = np.unique(windows.speed_limit, return_inverse=True)
    for i, limit in enumerate(limits):
        rows = np.flatnonzero(group == i)
        lead = windows.lead_speed[rows, 1:].reshape(-1)
        offsets[rows] = residual_offsets(lead, float(limit), standstill_gap_m).reshape(-1, n, 4)
    return states @ residual_matrix(tau_h_s).T + offsets


@dataclass(frozen=True)
class FeatureDerivatives:
    """Per-feature derivatives of F_j = sum_k f_j[k] w.r.t. u at given inputs, for W windows.

    grad (W, 4, N): dF_j/du; hess_sq (3, N, N): the constant Hessians of the squared features;
    r_abs (N, N): d r_rd / du; curv_abs (W, N): the pseudo-Huber phi''(r_rd[k]), so that
    the Hessian of F_rd is r_abs' diag(curv_abs) r_abs; values (W, 4): F_j themselves.
    """

    grad: np.ndarray
    hess_sq: np.ndarray
    r_abs: np.ndarray
    curv_abs: np.ndarray
    values: np.ndarray

    def __post_init__(self) -> None:
        w, four, n = self.grad.shape
        if four != 4 or self.hess_sq.shape != (3, n, n) or self.r_abs.shape != (n, n) \
                or self.curv_abs.shape != (w, n) or self.values.shape != (w, 4):
            raise ValueError("FeatureDerivatives arrays have inconsistent shapes")

    @property
    def n_windows(self) -> int:
        return int(self.grad.shape[0])

    @property
    def horizon(self) -> int:
        return int(self.grad.shape[2])

    def precision(self, weights: np.ndarray) -> np.ndarray:
        """M = -H = sum_j w_j H_j, shape (W, N, N)."""
        w = np.asarray(weights, dtype=float)
        const = np.tensordot(w[_SQ], self.hess_sq, axes=1)
        n = self.horizon
        # r_abs' diag(c) r_abs = sum_k c_k R[k] R[k]': one GEMM over all windows.
        outer = (self.r_abs[:, :, None] * self.r_abs[:, None, :]).reshape(n, n * n)
        return const[None, :, :] + (w[ABS_FEATURE] * self.curv_abs @ outer).reshape(-1, n, n)

    def cost_gradient(self, weights: np.ndarray) -> np.ndarray:
        """dC_H/du = -g, shape (W, N)."""
        return np.einsum("j,wjn->wn", np.asarray(weights, dtype=float), self.grad)


def feature_derivatives(
    windows: WindowSet, tau_h_s: float, *, model: LongitudinalModel | None = None,
    u: np.ndarray | None = None, standstill_gap_m: float = DEFAULT_STANDSTILL_GAP_M,
    abs_smoothing_m: float = DEFAULT_ABS_SMOOTHING_M,
) -> FeatureDerivatives:
    """Derivatives of the four feature sums at ``u`` (default: the demonstrated inputs)."""
    if not (math.isfinite(tau_h_s) and tau_h_s > 0):
        raise ValueError(f"tau_h_s must be a finite positive number, got {tau_h_s!r}")
    if not (math.isfinite(abs_smoothing_m) and abs_smoothing_m > 0):
        raise ValueError(f"abs_smoothing_m must be positive, got {abs_smoothing_m!r}")
    model = model if model is not None else LongitudinalModel()
    u = windows.u if u is None else np.asarray(u, dtype=float)
    res = window_residuals(windows, u, tau_h_s, model=model, standstill_gap_m=standstill_gap_m)
    rj = residual_jacobians(model, tau_h_s)
    n = model.horizon
    grad = np.empty((windows.n_windows, 4, n))
    for j in _SQ:
        grad[:, j] = 2.0 * res[:, :, j] @ rj[j]
    r = res[:, :, ABS_FEATURE]
    root = np.sqrt(r**2 + abs_smoothing_m**2)
    grad[:, ABS_FEATURE] = (r / root) @ rj[ABS_FEATURE]
    curv = abs_smoothing_m**2 / root**3
    hess_sq = np.stack([2.0 * rj[j].T @ rj[j] for j in _SQ])
    values = feature_values(res.reshape(-1, 4), abs_smoothing_m).reshape(res.shape).sum(axis=1)
    return FeatureDerivatives(grad=grad, hess_sq=hess_sq, r_abs=rj[ABS_FEATURE].copy(),
                              curv_abs=curv, values=values)


def _factor(m: np.ndarray) -> np.ndarray:
    try:
        return np.linalg.cholesky(m)
    except np.linalg.LinAlgError as exc:
        raise ValueError("the reward Hessian is not negative definite for these weights") from exc


def window_log_likelihood(deriv: FeatureDerivatives, weights: np.ndarray) -> np.ndarray:
    """log P per window (W,) for positive weights (4,) in the order of features.py."""
    w = np.asarray(weights, dtype=float)
    m = deriv.precision(w)
    chol = _factor(m)
    gc = deriv.cost_gradient(w)
    z = np.linalg.solve(chol, gc[:, :, None])[:, :, 0]
    logdet = 2.0 * np.sum(np.log(np.diagonal(chol, axis1=1, axis2=2)), axis=1)
    n = deriv.horizon
    return -0.5 * np.sum(z**2, axis=1) + 0.5 * logdet - 0.5 * n * math.log(2.0 * math.pi)


def log_likelihood_and_grad(deriv: FeatureDerivatives, log_weights: np.ndarray
                            ) -> tuple[float, np.ndarray]:
    """Total log-likelihood over the windows and its gradient w.r.t. log w (4,).

    With M = sum_j w_j H_j, G = sum_j w_j G_j and y = M^-1 G:
    d/dw_j [-1/2 G' M^-1 G] = -G_j' y + 1/2 y' H_j y and d/dw_j [1/2 log det M] =
    1/2 tr(M^-1 H_j); the chain rule to log w multiplies by w_j.
    """
    w = np.exp(np.asarray(log_weights, dtype=float))
    m = deriv.precision(w)
    chol = _factor(m)
    n = deriv.horizon
    m_inv = np.linalg.inv(m)
    gc = deriv.cost_gradient(w)
    y = np.einsum("wij,wj->wi", m_inv, gc)
    logdet = 2.0 * np.sum(np.log(np.diagonal(chol, axis1=1, axis2=2)), axis=1)
    total = float(np.sum(-0.5 * np.sum(gc * y, axis=1) + 0.5 * logdet)
                  - 0.5 * deriv.n_windows * n * math.log(2.0 * math.pi))
    grad_w = np.empty(4)
    lin = np.einsum("wjn,wn->j", deriv.grad, y)
    for i, j in enumerate(_SQ):
        h = deriv.hess_sq[i]
        quad = np.einsum("wi,ij,wj->", y, h, y)
        trace = float(np.sum(m_inv * h[None]))
        grad_w[j] = -lin[j] + 0.5 * quad + 0.5 * trace
    ry = y @ deriv.r_abs.T
    quad_abs = float(np.sum(deriv.curv_abs * ry**2))
    # (R M^-1 R')_kk per window through one GEMM on the stacked inverses.
    m_inv_rt = (m_inv.reshape(-1, n) @ deriv.r_abs.T).reshape(-1, n, n)
    rmr = np.sum(m_inv_rt * deriv.r_abs.T[None], axis=1)
    trace_abs = float(np.sum(deriv.curv_abs * rmr))
    grad_w[ABS_FEATURE] = -lin[ABS_FEATURE] + 0.5 * quad_abs + 0.5 * trace_abs
    return total, grad_w * w
