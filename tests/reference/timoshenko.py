"""Exact reference solutions for a uniform Timoshenko cantilever (pure numpy/scipy).

All quantities are in SI units:

    L    length (m)                   E, G  Young's / shear modulus (Pa)
    A    cross-section area (m^2)     I     second moment of area (m^4)
    rho  density (kg/m^3)             k     shear correction factor (-)

Bending model (Timoshenko 1921, frequency equation of Huang 1961)::

    rho A w_tt - [k G A (w' - phi)]'             = 0
    rho I phi_tt - E I phi'' - k G A (w' - phi)  = 0

    clamped at x = 0:  w = phi = 0
    free at x = L:     E I phi' = 0,  k G A (w' - phi) = 0

Derivation of the frequency equation used here
----------------------------------------------
Write ``eps = 1/(kGA)`` (shear compliance; 0 for a shear-rigid beam) and
``Jr = rho I`` (0 without rotatory inertia).  Harmonic motion
``(w, phi) ~ (W, Phi) e^{i w t}`` with ``(W, Phi) ~ e^{s x}`` gives, for
``lam = s^2``::

    E I lam^2 + (rho A E I eps + Jr) om^2 lam + rho A om^2 (Jr eps om^2 - 1) = 0

The discriminant equals ``om^4 (rho A E I eps - Jr)^2 + 4 E I rho A om^2 > 0``,
so the roots lam1 > lam2 are real and distinct; lam2 < 0 always, lam1 > 0 below
and lam1 < 0 above the second-spectrum cut-off ``om_c = sqrt(kGA/(rho I))``.

For each root use the entire functions of lam

    C(x) = cosh(sqrt(lam) x)        (= cos(sqrt(-lam) x) for lam < 0)
    S(x) = sinh(sqrt(lam) x)/sqrt(lam)   (= x at lam = 0)

(C' = lam S, S' = C, C^2 - lam S^2 = 1).  With q = rho A om^2 eps and
g = q + lam the two independent solutions per root are
``(W, Phi) = (C, g S)`` and ``(lam S, g C)`` (first equation:
W'' - Phi' = -q W).  Imposing w(0) = phi(0) = 0 leaves a 2x2 system at x = L
(phi'(L) = 0 and (W'(L) - Phi(L))/(-q) = sum of C/S terms = 0; the latter form
stays valid for eps = 0), whose determinant times g2 is

    F(om) = 2 g1 g2 - (g1^2 + g2^2) C1 C2 + g1 g2 (lam1 + lam2) S1 S2

with C_i, S_i evaluated at x = L.  It is an entire function of lam1, lam2, so
it is continuous through the cut-off and has no poles; g1, g2 never vanish for
om > 0.  In the Euler-Bernoulli limit (eps = Jr = 0, lam = +-beta^2, g = lam) it
reduces to ``-2 beta^4 (1 + cos(beta L) cosh(beta L))``.  For evaluation it is
divided by the positive factor ``(g1^2 + g2^2) cosh(sqrt(lam1) L)`` (the cosh
only when lam1 > 0) so that it is O(1) and free of overflow.  The shear-rigid
and/or rotatory-inertia-free limits are exact (eps = 0 and/or Jr = 0 in the
same formulas), not approximations by large moduli.

Roots are bracketed on a fine uniform grid in the flexural wavenumber
``beta2 L = sqrt(-lam2) L`` (the larger of the two wavenumbers, so both waves
are resolved), then refined with ``scipy.optimize.brentq``.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import brentq

__all__ = [
    "clamped_free_frequencies",
    "frequency_function",
    "cutoff_frequency",
    "torsion_frequencies",
    "tip_deflection_static",
    "EB_BETA_L",
]

#: Euler-Bernoulli clamped-free roots of 1 + cos(x) cosh(x) = 0.
EB_BETA_L = np.array([1.8751040687119611, 4.6940911329741746,
                      7.8547574382376126, 10.995540734875467,
                      14.137168391046471, 17.278759532088237])


def _params(E, G, A, I, rho, k, rotatory_inertia, shear):
    EI = E * I
    rA = rho * A
    Jr = rho * I if rotatory_inertia else 0.0
    eps = 1.0 / (k * G * A) if shear else 0.0
    return EI, rA, Jr, eps


def _lams(om, EI, rA, Jr, eps):
    """Roots lam1 >= lam2 of the dispersion relation (numerically stable)."""
    om2 = om * om
    a = EI
    b = (rA * EI * eps + Jr) * om2
    c = rA * om2 * (Jr * eps * om2 - 1.0)
    disc = np.sqrt(om2 * om2 * (rA * EI * eps - Jr) ** 2 + 4.0 * EI * rA * om2)
    lam2 = (-b - disc) / (2.0 * a)          # most negative root, no cancellation
    lam1 = c / (a * lam2)                    # Vieta
    return lam1, lam2


def _CS(lam, L):
    """C = cosh(sqrt(lam) L), S = sinh(sqrt(lam) L)/sqrt(lam), and the
    overflow scale factor 1/cosh for lam > 0 (returns C*sc, S*sc, sc)."""
    lam = np.asarray(lam, dtype=float)
    z = np.sqrt(np.abs(lam)) * L
    pos = lam > 0
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        # positive: scaled by sech -> C*sc = 1, S*sc = tanh(z)/sqrt(lam)
        tanh_over = np.where(z > 1e-8, np.tanh(z) / np.where(z > 0, z, 1.0), 1.0 - z * z / 3.0)
        sin_over = np.where(z > 1e-8, np.sin(z) / np.where(z > 0, z, 1.0), 1.0 - z * z / 6.0)
        sech = np.where(pos, 1.0 / np.cosh(np.minimum(z, 700.0)), 1.0)
    Csc = np.where(pos, 1.0, np.cos(z))
    Ssc = L * np.where(pos, tanh_over, sin_over)
    return Csc, Ssc, sech


def _F(om, L, EI, rA, Jr, eps):
    lam1, lam2 = _lams(om, EI, rA, Jr, eps)
    q = rA * om * om * eps
    g1 = q + lam1
    g2 = q + lam2
    C1, S1, sc1 = _CS(lam1, L)          # scaled by sc1 = sech (lam1 > 0) or 1
    C2, S2, _ = _CS(lam2, L)            # lam2 < 0 always: sc = 1
    norm = g1 * g1 + g2 * g2
    return (2.0 * g1 * g2 * sc1 - norm * C1 * C2
            + g1 * g2 * (lam1 + lam2) * S1 * S2) / norm


def frequency_function(om, L, E, G, A, I, rho, k, rotatory_inertia=True, shear=True):
    """Scaled characteristic function F(om) (dimensionless, O(1)); its zeros in
    om > 0 are the bending natural angular frequencies of the cantilever."""
    EI, rA, Jr, eps = _params(E, G, A, I, rho, k, rotatory_inertia, shear)
    return _F(np.asarray(om, dtype=float), L, EI, rA, Jr, eps)


def cutoff_frequency(E, G, A, I, rho, k, rotatory_inertia=True, shear=True):
    """Second-spectrum cut-off om_c = sqrt(kGA/(rho I)) (inf if the model has none)."""
    if not (rotatory_inertia and shear):
        return np.inf
    return np.sqrt(k * G * A / (rho * I))


def _omega_of_beta(beta, EI, rA, Jr, eps):
    """Lower (flexural) branch om(beta) for which lam2(om) = -beta^2."""
    b2 = beta * beta
    B = (rA * EI * eps + Jr) * b2 + rA
    P = rA * Jr * eps
    num = 2.0 * EI * b2 * b2
    om2 = num / (B + np.sqrt(B * B - 4.0 * P * EI * b2 * b2))
    return np.sqrt(om2)


def clamped_free_frequencies(L, E, G, A, I, rho, k, n, rotatory_inertia=True, shear=True):
    """First ``n`` bending angular natural frequencies (rad/s), ascending, of a
    uniform clamped-free Timoshenko beam (exact frequency equation).

    ``shear=False`` -> shear-rigid (Rayleigh beam if ``rotatory_inertia``),
    ``rotatory_inertia=False`` -> no rho*I*phi_tt term ("shear beam");
    both False -> Euler-Bernoulli, om = (beta L)^2 sqrt(EI/(rho A L^4)).
    Modes above the cut-off (second spectrum) are included in the ordering.
    """
    n = int(n)
    if n <= 0:
        return np.zeros(0)
    EI, rA, Jr, eps = _params(E, G, A, I, rho, k, rotatory_inertia, shear)
    f = lambda w: float(_F(w, L, EI, rA, Jr, eps))

    roots: list[float] = []
    h = 2e-3                      # grid step in beta2*L (roots are ~>0.5 apart)
    x0 = 0.05                     # beta2*L: well below the first root (1.875 EB)
    chunk = 4000
    while len(roots) < n:
        x = x0 + h * np.arange(chunk + 1)
        om = _omega_of_beta(x / L, EI, rA, Jr, eps)
        Fv = _F(om, L, EI, rA, Jr, eps)
        s = np.sign(Fv)
        for j in np.nonzero(s[:-1] * s[1:] <= 0)[0]:
            a, b = om[j], om[j + 1]
            if Fv[j] == 0.0:
                r = a
            elif Fv[j + 1] == 0.0:
                continue          # picked up as the left end of the next interval
            else:
                r = brentq(f, a, b, xtol=1e-15 * b, rtol=4 * np.finfo(float).eps,
                           maxiter=200)
            # F is continuous (no poles); still reject anything that is not a zero
            scale = max(abs(Fv[j]), abs(Fv[j + 1]), 1e-300)
            if abs(f(r)) > 1e-6 * scale and abs(f(r)) > 1e-10:
                continue
            roots.append(r)
            if len(roots) == n:
                break
        x0 = x[-1]
    return np.array(roots[:n])


def torsion_frequencies(L, kx, G, Ix, Jxx, n):
    """Clamped-free torsion (St Venant) angular frequencies (rad/s):
    (2j-1) pi/(2L) sqrt(kx G Ix / Jxx), j = 1..n.
    ``Ix`` torsion constant (m^4), ``kx`` its correction factor, ``Jxx`` polar
    mass moment per length (kg m)."""
    j = np.arange(1, int(n) + 1)
    return (2 * j - 1) * np.pi / (2.0 * L) * np.sqrt(kx * G * Ix / Jxx)


def tip_deflection_static(P, L, E, I, k, G, A, shear=True):
    """Tip deflection (m) of a cantilever under a tip load P (N):
    P L^3/(3EI) + P L/(kGA) (shear term only if ``shear``)."""
    d = P * L ** 3 / (3.0 * E * I)
    if shear:
        d = d + P * L / (k * G * A)
    return d
