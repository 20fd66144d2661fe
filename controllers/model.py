"""Third-order longitudinal vehicle model (paper eq. 2-3), exact ZOH discretization.

State x = [d, v, a] (net gap, speed, acceleration); input u (commanded acceleration);
disturbance v_P (preceding vehicle's speed). d' = v_P - v, v' = a, a' = (u - a) / rho.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import expm

from .params import VehicleParams


def shift_inputs(u: np.ndarray) -> np.ndarray:
    """A plan over the horizon moved one step on: u[1:], then its last value held."""
    return np.concatenate([u[1:], u[-1:]])


def continuous_matrices(rho_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A, B, D of eq. 2-3 in continuous time."""
    a = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0 / rho_s]])
    b = np.array([0.0, 0.0, 1.0 / rho_s])
    d = np.array([1.0, 0.0, 0.0])
    return a, b, d


def zoh(rho_s: float, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretization with u and v_P held over the step: A', B', D'."""
    a, b, d = continuous_matrices(rho_s)
    m = np.zeros((5, 5))
    m[:3, :3] = a
    m[:3, 3] = b
    m[:3, 4] = d
    e = expm(m * dt_s)
    return e[:3, :3], e[:3, 3].copy(), e[:3, 4].copy()


@dataclass(frozen=True)
class LongitudinalModel:
    """Discrete model x[k+1] = A x[k] + B u[k] + D v_P[k] and its horizon prediction matrices.

    Stacked prediction over k = 1..N (row block k-1 holds x[k]):
    X = Phi x0 + Gamma u + Lam v_P, with X of shape (N, 3) when reshaped.
    """

    params: VehicleParams = field(default_factory=VehicleParams)
    A: np.ndarray = field(init=False, repr=False)
    B: np.ndarray = field(init=False, repr=False)
    D: np.ndarray = field(init=False, repr=False)
    Phi: np.ndarray = field(init=False, repr=False)
    Gamma: np.ndarray = field(init=False, repr=False)
    Lam: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        a, b, d = zoh(self.params.rho_s, self.params.dt_s)
        n = self.params.horizon
        phi = np.zeros((3 * n, 3))
        gamma = np.zeros((3 * n, n))
        lam = np.zeros((3 * n, n))
        powers = [np.eye(3)]
        for _ in range(n):
            powers.append(powers[-1] @ a)
        for k in range(1, n + 1):
            rows = slice(3 * (k - 1), 3 * k)
            phi[rows] = powers[k]
            for j in range(k):
                gamma[rows, j] = powers[k - 1 - j] @ b
                lam[rows, j] = powers[k - 1 - j] @ d
        for name, value in (("A", a), ("B", b), ("D", d), ("Phi", phi), ("Gamma", gamma),
                            ("Lam", lam)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    @property
    def horizon(self) -> int:
        return self.params.horizon

    @property
    def dt_s(self) -> float:
        return self.params.dt_s

    def step(self, x: np.ndarray, u: float, v_p: float) -> np.ndarray:
        """One exact step of eq. 2-3."""
        return self.A @ x + self.B * u + self.D * v_p

    def predict(self, x0: np.ndarray, u: np.ndarray, v_p: np.ndarray) -> np.ndarray:
        """States x[0..N] as an (N+1, 3) array for inputs u[0..N-1] and preview v_P[0..N-1]."""
        out = np.empty((self.horizon + 1, 3))
        out[0] = x0
        out[1:] = (self.Phi @ x0 + self.Gamma @ u + self.Lam @ v_p[: self.horizon]).reshape(
            self.horizon, 3)
        return out

    def selector(self, component: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Rows of (Phi, Gamma, Lam) that give one state component (0 d, 1 v, 2 a) at k=1..N."""
        idx = np.arange(self.horizon) * 3 + component
        return self.Phi[idx], self.Gamma[idx], self.Lam[idx]

    def inputs_from_accelerations(self, accel: np.ndarray) -> np.ndarray:
        """Invert the discrete actuation lag: u[k] from a[k], a[k+1] (a has N+1 samples)."""
        alpha = float(self.A[2, 2])
        return (accel[1:] - alpha * accel[:-1]) / (1.0 - alpha)
