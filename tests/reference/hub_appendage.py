"""Independent oracle: free vibration of a pinned rigid hub carrying a clamped
Euler-Bernoulli appendage (pure numpy/scipy, nothing from dolfmb).

A rigid hub (inertia ``J_h`` about the fixed axis z) turns by theta; a uniform
beam (length L, EI, rho A) is clamped to it at radius r, radial along x, and
bends in the plane normal to z.  Total transverse displacement
``y(x, t) = (r + x) theta + w(x, t)``, w(0) = w'(0) = 0; small motions, no
gravity, no spin.  With J_h = half the hub inertia this is also the
antisymmetric family of a hub with two symmetric appendages.

Hub equation (energy method).  L = 1/2 J_h thetadot^2 + 1/2 int rho A ydot^2
- 1/2 int EI y''^2 with the constraints y(0) = r theta, y'(0) = theta.  Two
integrations by parts of int EI y'' dy'' leave the natural conditions
y''(L) = y'''(L) = 0 and, at the root, -EI y''(0) dtheta + r EI y'''(0) dtheta,
so the theta-equation is ``J_h thetaddot - EI y''(0) + r EI y'''(0) = 0``, i.e.
for harmonic motion ``-om^2 J_h theta - EI y''(0) + r EI y'''(0) = 0``.

Frequency equation.  Units L = EI = rho A = 1: lam = beta L, om^2 = lam^4,
j = J_h/(rho A L^3), s = r/L.  Write y with Krylov functions of z = lam x,
S1 = (ch + c)/2, S2 = (sh + s)/2, S3 = (ch - c)/2, S4 = (sh - sin)/2, from its
root data (y0, y1, y2, y3) = (s theta, theta, y''(0), y'''(0)).  The two tip
conditions give y2, y3 (determinant S1^2 - S2 S4 = (1 + cos cosh)/2, the
clamped-free one); inserting them in the hub equation and using
ch^2 - sh^2 = 1 = c^2 + sin^2 gives, with c, sn, ch, sh of lam,

    G(lam) = j lam^3 (1 + c ch) + 2 s lam sn sh + (ch sn - c sh)
             + s^2 lam^2 (ch sn + c sh) = 0,         om_n = lam_n^2 sqrt(EI/(rho A L^4)).

Checks: j -> inf gives 1 + cos cosh = 0 (clamped-free, lam = 1.8751040687,
4.6940911330, 7.8547574382, 10.9955407349); j = s = 0 gives tan = tanh
(pinned-free, lam = 3.9266023120, 7.0685827456, 10.2101761228).  For lam -> 0,
G = 2 lam^3 (j + j_beam) + O(lam^7) with j_beam = ((1 + s)^3 - s^3)/3 the
beam's rigid inertia about the axis: the triple root lam = 0 is the rigid
rotation (om = 0), present whenever J_h is finite; it is never returned.  With
the opposite sign of the r EI y''' term the lam^3 coefficient would be
j + 1/3 - s^2 instead, not the total inertia - this (and the FE check below,
built from the energies directly) confirms the sign.

Evaluation and bracketing.  G grows like cosh(lam) lam^3; it is evaluated as
G / (cosh(lam) (1 + 2 s lam + s^2 lam^2 + j lam^3)), which is O(1), has the same
zeros and no poles (j = inf -> cos + 1/cosh).  Clamping theta = 0 is one linear
constraint, so by Rayleigh's interlacing theorem the n-th nonzero coupled
frequency lies between the n-th and (n+1)-th clamped-free ones:
lam_cf[n] <= lam_n <= lam_cf[n+1].  Each root is therefore bracketed exactly in
[lam_cf[n], lam_cf[n+1]] and refined by brentq (exactly one per bracket, none
missed, none spurious).  The ends are never roots for r >= 0: a coupled mode at
lam_cf has theta = 0, so it needs zero root torque, r y'''(0) = y''(0), but the
clamped-free modes have y''(0)/y'''(0) = -L/(sigma_n lam_n) < 0 with
sigma_n = (cosh + cos)/(sinh + sin) > 0; the inequalities are strict (r < 0 is
refused).  The self-check also counts sign changes on a fine grid
and cross-checks a bounded-basis 5x5 determinant and a Hermite FE model.
"""

from __future__ import annotations

import itertools

import numpy as np
import scipy.linalg
from scipy.optimize import brentq

__all__ = ["CLAMPED_FREE_BETA_L", "PINNED_FREE_BETA_L", "clamped_free_lam", "fe_frequencies",
           "frequency_function", "hub_appendage_frequencies"]

CLAMPED_FREE_BETA_L = np.array([1.8751040687119611, 4.6940911329741746, 7.8547574382376126,
                                10.995540734875467])          # 1 + cos cosh = 0
PINNED_FREE_BETA_L = np.array([3.9266023120479185, 7.068582745628732, 10.21017612281303])  # tan = tanh


def clamped_free_lam(n: int) -> np.ndarray:
    """First n roots of cos(lam) + 1/cosh(lam) = 0 (one in each [(k-1) pi, k pi])."""
    f = lambda x: np.cos(x) + 1.0 / np.cosh(x)
    return np.array([brentq(f, (k - 1) * np.pi + 1e-9, k * np.pi, xtol=1e-15, rtol=1e-15)
                     for k in range(1, n + 1)])


def frequency_function(lam, j: float, s: float):
    """Scaled G(lam)/(cosh(lam) (1 + 2 s lam + s^2 lam^2 + j lam^3)); j = inf allowed."""
    lam = np.asarray(lam, dtype=float)
    c, sn, th, sech = np.cos(lam), np.sin(lam), np.tanh(lam), 1.0 / np.cosh(lam)
    if np.isinf(j):
        return c + sech
    g = (j * lam**3 * (sech + c) + 2.0 * s * lam * sn * th + (sn - c * th)
         + s * s * lam**2 * (sn + c * th))
    return g / (1.0 + 2.0 * s * lam + s * s * lam**2 + j * lam**3)


def _lam_roots(j: float, s: float, count: int) -> np.ndarray:
    cf = clamped_free_lam(count + 1)
    if np.isinf(j):
        return cf[:count]
    f = lambda x: float(frequency_function(x, j, s))
    roots = []
    for a, b in itertools.pairwise(cf):
        if f(a) * f(b) >= 0:                # impossible for s >= 0 (see module docstring)
            raise RuntimeError(f"no sign change in [{a}, {b}] (j={j}, s={s})")
        roots.append(brentq(f, a, b, xtol=1e-15, rtol=4 * np.finfo(float).eps, maxiter=200))
    return np.array(roots)


def hub_appendage_frequencies(J_h, r, L, EI, rhoA, count=4) -> np.ndarray:
    """The ``count`` lowest positive natural frequencies (rad/s) of the hub-beam
    system (exact frequency equation).  J_h = np.inf gives the clamped-free beam.
    The rigid rotation om = 0 (finite J_h) is not returned."""
    if r < 0 or J_h < 0:
        raise ValueError("need r >= 0 and J_h >= 0")
    j, s = J_h / (rhoA * L**3), r / L
    lam = _lam_roots(j, s, int(count))
    return lam**2 * np.sqrt(EI / (rhoA * L**4))


def fe_frequencies(J_h, r, L, EI, rhoA, count=4, cells=40) -> np.ndarray:
    """Same frequencies (rad/s) from Hermite-cubic beam elements with the hub
    angle theta as an extra dof (y(0) = r theta, y'(0) = theta, J_h on theta);
    J_h = np.inf clamps theta.  The zero rigid mode is skipped.

    Nodal dofs (y_i, h y'_i).  K = EI h/2 C^T C with C the curvatures at the
    two Gauss points of each element (exact for the linear y'').  eigh's
    lowest eigenvalues carry a round-off ~ eps cond(K) (1e-8 at 40 cells,
    1e-6 at 160), so each is recomputed as the Rayleigh quotient
    EI h/2 |C q|^2 / q^T M q of its eigenvector, which is free of that
    cancellation (error quadratic in the eigenvector's)."""
    h = L / cells
    Me = rhoA * h / 420 * np.array([[156, 22, 54, -13], [22, 4, 13, -3],
                                    [54, 13, 156, -22], [-13, -3, -22, 4]], float)
    xg = 0.5 + np.array([-0.5, 0.5]) / np.sqrt(3.0)           # Gauss points / h
    Be = np.array([[12 * x - 6, 6 * x - 4, 6 - 12 * x, 6 * x - 2] for x in xg]) / h**2
    n = 2 * (cells + 1)
    C, M = np.zeros((2 * cells, n)), np.zeros((n, n))
    for e in range(cells):
        C[2 * e:2 * e + 2, 2 * e:2 * e + 4] = Be
        M[2 * e:2 * e + 4, 2 * e:2 * e + 4] += Me
    # reduced dofs q = (theta, y_1, h y'_1, ..., y_N, h y'_N); full = T q
    T = np.zeros((n, n - 1))
    T[0, 0], T[1, 0] = r, h
    T[2:, 1:] = np.eye(n - 2)
    C, M = C @ T, T.T @ M @ T
    M[0, 0] += 0.0 if np.isinf(J_h) else J_h
    if np.isinf(J_h):
        C, M = C[:, 1:], M[1:, 1:]
    skip = 0 if np.isinf(J_h) else 1
    K = 0.5 * EI * h * (C.T @ C)
    _, V = scipy.linalg.eigh(K, M, subset_by_index=[0, skip + count - 1])
    V = V[:, skip:]
    w2 = 0.5 * EI * h * np.sum((C @ V) ** 2, axis=0) / np.einsum("ik,ij,jk->k", V, M, V)
    return np.sqrt(np.sort(w2))


def _det5_sigma(lam: float, j: float, s: float) -> float:
    """sigma_min/sigma_max of the row/column-scaled 5x5 system in the bounded
    basis cos, sin, e^{-lam x}, e^{lam (x - 1)}; unknowns (a, b, c, d, theta/lam)."""
    c, sn, E = np.cos(lam), np.sin(lam), np.exp(-lam)
    sc = 1.0 + s * lam + j * lam**3
    A = np.array([[1, 0, 1, E, -s * lam / sc],            # y(0) = r theta
                  [0, 1, -1, E, -1 / sc],                  # y'(0)/lam = theta/lam
                  [-c, -sn, E, 1, 0],                      # y''(1)/lam^2 = 0
                  [sn, -c, -E, 1, 0],                      # y'''(1)/lam^3 = 0
                  [1 / sc, -s * lam / sc, (-1 - s * lam) / sc, (-E + s * lam * E) / sc,
                   -j * lam**3 / sc**2]])                  # hub / (lam^2 sc)
    sv = np.linalg.svd(A, compute_uv=False)
    return sv[-1] / sv[0]


if __name__ == "__main__":
    cf = clamped_free_lam(4)
    assert np.allclose(cf, CLAMPED_FREE_BETA_L, atol=1e-12, rtol=0)
    pf = np.sqrt(hub_appendage_frequencies(0.0, 0.0, 1.0, 1.0, 1.0, count=3))
    assert np.allclose(pf, PINNED_FREE_BETA_L, atol=1e-12, rtol=0), pf
    print("clamped-free beta L:", " ".join(f"{x:.10f}" for x in cf))
    print("pinned-free  beta L:", " ".join(f"{x:.10f}" for x in pf))
    worst = 0.0
    print(f"{'r/L':>4} {'J_h/J_b':>7} {'n':>2} {'exact':>17} {'FE (40 cells)':>17} {'rel diff':>9}"
          f" {'FE 80 rel':>9} {'5x5 smin':>9}")
    for s in (0.0, 0.2):
        jb = ((1 + s) ** 3 - s**3) / 3.0
        for ratio in (0.0, 1.0, 10.0, np.inf):
            j = ratio * jb if np.isfinite(ratio) else np.inf
            ex = hub_appendage_frequencies(j, s, 1.0, 1.0, 1.0, count=4)
            fe = fe_frequencies(j, s, 1.0, 1.0, 1.0, count=4, cells=40)
            fe80 = fe_frequencies(j, s, 1.0, 1.0, 1.0, count=4, cells=80)
            # independent root count: sign changes of the scaled G on a fine grid
            grid = np.linspace(1e-3, np.sqrt(ex[-1]) + 0.5 * (np.sqrt(ex[-1]) - np.sqrt(ex[-2])), 200001)
            g = frequency_function(grid, j, s)
            assert np.count_nonzero(np.sign(g[:-1]) != np.sign(g[1:])) == 4
            for n in range(4):
                rel = abs(fe[n] - ex[n]) / ex[n]
                sig = _det5_sigma(np.sqrt(ex[n]), j, s) if np.isfinite(j) else np.nan   # ~1e-16 at roots,
                assert not sig > 1e-12                                         # 1e-4..0.3 between
                worst = max(worst, rel) if n == 0 else worst
                print(f"{s:4.1f} {ratio:7.1f} {n + 1:2d} {ex[n]:#17.10g} {fe[n]:#17.10g} {rel:9.1e}"
                      f" {abs(fe80[n] - ex[n]) / ex[n]:9.1e} {sig:9.1e}")
                assert rel < 1e-5 and fe[n] >= ex[n] * (1 - 1e-12)   # FE is an upper bound
    print(f"worst mode-1 relative FE(40)/exact difference: {worst:.1e}")
