"""Independent oracle: bending frequencies of a rotating Euler-Bernoulli cantilever.

Zero hub radius, uniform beam, spin Omega about an axis normal to it. In the
units rho A = E I = L = 1 the out-of-plane (flapwise) deflection w obeys

    w'''' - (N w')' = lambda^2 w,   N(x) = gamma^2 (1 - x^2) / 2,

with w(0) = w'(0) = 0, w''(1) = w'''(1) = 0 and gamma = Omega sqrt(rho A L^4/(E I)).
Solved by Chebyshev collocation (numpy only, nothing from dolfmb). At
gamma = 6 it gives 7.360373, 26.809081, 66.683914 (N = 40 and 60 agree to
1e-8 relative), the classical table values 7.3604, 26.8091, 66.6840.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg


def _chebyshev(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Differentiation matrix and points of Trefethen's cheb(n) on [-1, 1]."""
    t = np.cos(np.pi * np.arange(n + 1) / n)
    c = np.r_[2.0, np.ones(n - 1), 2.0] * (-1.0) ** np.arange(n + 1)
    T = np.tile(t, (n + 1, 1)).T
    D = np.outer(c, 1.0 / c) / (T - T.T + np.eye(n + 1))
    return D - np.diag(D.sum(axis=1)), t


def flapwise_frequencies(gamma: float, count: int = 3, n: int = 48) -> np.ndarray:
    """The ``count`` lowest flapwise frequencies in units of sqrt(E I/(rho A L^4))."""
    D, t = _chebyshev(n)
    x, D = (t + 1.0) / 2.0, 2.0 * D  # map to [0, 1]
    eye = np.eye(n + 1)
    D2 = D @ D
    D3, D4 = D2 @ D, D2 @ D2
    L = D4 - (np.diag(-gamma**2 * x) @ D + np.diag(0.5 * gamma**2 * (1.0 - x**2)) @ D2)
    M = eye.copy()
    # x = 0 is the last point, x = 1 the first: replace four rows by the boundary conditions
    for row, condition in ((n, eye[n]), (n - 1, D[n]), (0, D2[0]), (1, D3[0])):
        L[row], M[row] = condition, 0.0
    lam = scipy.linalg.eig(L, M, right=False)
    lam = np.sort(lam[np.isfinite(lam) & (lam.real > 0)].real)
    return np.sqrt(lam[:count])
