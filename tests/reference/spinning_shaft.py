"""Independent oracle: whirl frequencies of a spinning Timoshenko cantilever shaft (numpy/scipy only).

A uniform shaft along the inertial X axis, clamped at X = 0 to a hub that
spins it at the constant rate Omega about X, free at X = L. Inertial
coordinates (nothing rotates with the shaft): transverse displacements
u_Y(X), u_Z(X) and section rotations psi_Y(X), psi_Z(X) (rad, about Y and Z),
torsion and axial motion left out (they decouple). Energies, the classical
rotor model (Nelson & McVaugh 1976; Genta, Dynamics of Rotating Systems,
2005, ch. 4):

    T = int 1/2 rho A (u_Y'^2 + u_Z'^2) + 1/2 J_d (psi_Y'^2 + psi_Z'^2)
            - 1/2 J_p Omega (psi_Y psi_Z' - psi_Z psi_Y') dX           (' on u, psi: time rates)
    V = int 1/2 E I (psi_Y,X^2 + psi_Z,X^2) + 1/2 k G A ((u_Y,X - psi_Z)^2 + (u_Z,X + psi_Y)^2) dX

The gyroscopic term is the section's spin about its own tilted axis,
``Omega - 1/2 (tau x tau')_X`` for the tilt rotation vector tau = (0, psi_Y,
psi_Z) (the body angular velocity of exp(skew(tau)) is tau' - tau x tau'/2),
times J_p Omega. Lagrange's equations give M q'' + G q' + K q = 0 with the
skew gyroscopic matrix G (J_p Omega couples psi_Y and psi_Z). Discretised by
continuous Lagrange polynomials of degree p on equal cells (GLL nodes of
``tests/reference/planar_chain.py``, the root node removed) with p + 1 Gauss
points per cell: exact for these polynomial integrands, a Ritz model.

Whirl. A root lambda = i omega (omega > 0) of the first-order form is a
forward whirl (the shaft's centre turns with the spin, u_Y + i u_Z ~ e^{i omega t})
when its eigenvector has Im(conj(q_Y) q_Z) < 0 at the tip, else a backward whirl.
At rest forward and backward coincide; the spin splits them (the forward
whirl stiffens). Seen from axes that turn with the shaft, a forward whirl of
frequency omega has the frequency |omega - Omega|, a backward one
omega + Omega: :func:`rotating_frame_frequencies`.

Check (``tests/test_section_gyroscopics.py``): at Omega = 0 the frequencies
are Huang's exact clamped Timoshenko frequencies (``tests/reference/
timoshenko.py``), each twice.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from .planar_chain import gll_nodes, lagrange_basis


def matrices(L: float, rhoA: float, Jd: float, Jp: float, EI: float, kGA: float, Omega: float,
             cells: int = 4, p: int = 8) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(M, G, K) of the coordinates (u_Y, u_Z, psi_Y, psi_Z) at the nodes 1..n (root removed), n = cells p."""
    n = cells * p
    ref_nodes = gll_nodes(p)
    xg, wg = np.polynomial.legendre.leggauss(p + 1)
    V_ref, D_ref = lagrange_basis(ref_nodes, xg)
    h = L / cells
    # global basis at all Gauss points: value and X-derivative, (points, n + 1 nodes incl. the root)
    points = cells * (p + 1)
    B = np.zeros((points, n + 1))
    dB = np.zeros((points, n + 1))
    w = np.zeros(points)
    for c in range(cells):
        rows = slice(c * (p + 1), (c + 1) * (p + 1))
        cols = slice(c * p, c * p + p + 1)
        B[rows, cols] = V_ref
        dB[rows, cols] = D_ref * (2.0 / h)
        w[rows] = wg * h / 2.0
    B, dB = B[:, 1:], dB[:, 1:]  # clamped root: u = psi = 0 at X = 0
    mass = B.T @ (w[:, None] * B)
    mixed = B.T @ (w[:, None] * dB)  # int phi_i phi_j'
    stiff = dB.T @ (w[:, None] * dB)
    uY, uZ, pY, pZ = (slice(k * n, (k + 1) * n) for k in range(4))
    M = np.zeros((4 * n, 4 * n))
    G = np.zeros_like(M)
    K = np.zeros_like(M)
    M[uY, uY] = M[uZ, uZ] = rhoA * mass
    M[pY, pY] = M[pZ, pZ] = Jd * mass
    # T_gyro = -1/2 Jp Omega (psi_Y psi_Z' - psi_Z psi_Y'): d/dt dT/dpsi' - dT/dpsi = G psi'
    G[pY, pZ] = Jp * Omega * mass
    G[pZ, pY] = -Jp * Omega * mass
    K[pY, pY] = K[pZ, pZ] = EI * stiff
    # 1/2 kGA (u_Y' - psi_Z)^2
    K[uY, uY] += kGA * stiff
    K[uY, pZ] += -kGA * mixed.T
    K[pZ, uY] += -kGA * mixed
    K[pZ, pZ] += kGA * mass
    # 1/2 kGA (u_Z' + psi_Y)^2
    K[uZ, uZ] += kGA * stiff
    K[uZ, pY] += kGA * mixed.T
    K[pY, uZ] += kGA * mixed
    K[pY, pY] += kGA * mass
    return M, G, K


def _roots(L, rhoA, Jd, Jp, EI, kGA, Omega, cells, p):
    """Roots i omega (omega > 0) of M q'' + G q' + K q = 0 and their eigenvectors (columns), and n."""
    M, G, K = matrices(L, rhoA, Jd, Jp, EI, kGA, Omega, cells, p)
    m = M.shape[0]
    A = np.block([[np.zeros((m, m)), np.eye(m)], [-K, -G]])
    B = np.block([[np.eye(m), np.zeros((m, m))], [np.zeros((m, m)), M]])
    lam, vec = scipy.linalg.eig(A, B)
    keep = np.isfinite(lam) & (lam.imag > 1e-9)
    return lam[keep], vec[:, keep], m // 4


def frequencies(L, rhoA, Jd, Jp, EI, kGA, Omega, count=6, cells=4, p=8) -> np.ndarray:
    """The ``count`` lowest whirl frequencies (rad/s, inertial), forward and backward together."""
    return np.sort(_roots(L, rhoA, Jd, Jp, EI, kGA, Omega, cells, p)[0].imag)[:count]


def whirl(L, rhoA, Jd, Jp, EI, kGA, Omega, count=6, cells=4, p=8) -> dict[str, np.ndarray]:
    """The ``count`` lowest forward and backward whirl frequencies (rad/s, inertial); Omega > 0 (at rest
    the two coincide and the split of a double root is arbitrary)."""
    lam, vec, n = _roots(L, rhoA, Jd, Jp, EI, kGA, Omega, cells, p)
    forward, backward = [], []
    for value, v in zip(lam, vec.T):
        tip_y, tip_z = v[n - 1], v[2 * n - 1]
        (forward if (np.conj(tip_y) * tip_z).imag < 0 else backward).append(value.imag)
    return {"forward": np.sort(forward)[:count], "backward": np.sort(backward)[:count]}


def rotating_frame_frequencies(whirls: dict[str, np.ndarray], Omega: float) -> np.ndarray:
    """The same motions seen from axes that turn with the shaft: |omega_f - Omega| and omega_b + Omega."""
    return np.sort(np.concatenate([np.abs(whirls["forward"] - Omega), whirls["backward"] + Omega]))
