"""Independent reference solution for a planar serial chain of flexible
(Timoshenko) links joined by revolute hinges, with EXACT rotation of each link's
floating frame by the tip section rotation of its predecessor (pure numpy/scipy;
written from the physics below, not from dolfmb).

Conventions (SI units)
----------------------
Motion in the inertial x-y plane, rotations about z, angles in rad.
A(phi) = [[cos, -sin], [sin, cos]] is the 2x2 rotation (columns = body axes in
inertial components), E = A(pi/2) = [[0, -1], [1, 0]], so dA/dphi = A E and
A E E = -A.

* Link i (0-based, i = 0..N-1): length ``l`` (m), mass per length ``mu = rho A``
  (kg/m), section rotary inertia per length ``J = rho I_z`` (kg m), bending
  rigidity ``EI`` (N m^2), shear rigidity ``kGA = k_y G A`` (N).
* Floating frame of link i: origin O_i at its root, x_i along the undeformed
  link, attitude phi_i.  Elastic fields in body axes: transverse displacement
  v_i(x) (m, along y_i) and section rotation psi_i(x) (rad), x in [0, l_i],
  clamped in the own frame: v_i(0) = psi_i(0) = 0.  No axial dof: the material
  point x stays at body coordinate x along the axis.
* Material point: R_i(x) = O_i + A(phi_i) [x, v_i(x)]^T; absolute section angle
  Phi_i(x) = phi_i + psi_i(x).
* Joints: O_0 = 0, phi_0 = base_angle + theta_0;
  O_{i+1} = R_i(l_i) = O_i + A(phi_i) [l_i, v_i(l_i)]   (displaced tip),
  phi_{i+1} = phi_i + psi_i(l_i) + theta_{i+1}          (exact tip rotation).
  Hence phi_i = base + sum_{k<=i} theta_k + sum_{k<i} psi_k(l_k) is LINEAR in
  the coordinates (the rotation itself, A(phi_i), is exact, not linearised).
  A linearised ("paper"-style) tip frame is NOT offered: the brief left it
  optional and only the exact planar rotation is well defined here.
* Hinge torque tau_k (N m) acts on link k and its reaction on link k-1: it is
  the generalized force of theta_k.  Optional hinge spring/damper
  -k_k (theta_k - ref_k) - d_k thetadot_k.  Joints may be free, locked (held at
  their initial angle) or prescribed (theta_k(t) with its two derivatives).

Energies::

    T   = sum_i int_0^l 1/2 mu |dR_i/dt|^2 + 1/2 J (dPhi_i/dt)^2 dx
    U   = sum_i int_0^l 1/2 EI psi_i'^2 + 1/2 kGA (v_i' - psi_i)^2 dx
    V_g = -sum_i int_0^l mu g . R_i dx        (g inertial, e.g. (0, -9.81))
    U_h = sum_k 1/2 k_k (theta_k - ref_k)^2

Discretisation
--------------
v_i and psi_i: the same continuous Lagrange polynomials of degree p on
``cells`` equal cells (Gauss-Lobatto-Legendre nodes per cell), the root node
removed.  Link dofs e_i = (v at nodes 1..n, psi at nodes 1..n), n = cells p,
nodes in increasing x, so v_i(l) = e_i[n-1], psi_i(l) = e_i[2n-1].  Full
coordinates q = (theta_0..theta_{N-1}, e_0, e_1, ...).  All integrals use
p + 1 Gauss points per cell, which is EXACT: A(phi_i), O_i and their
q-derivatives do not depend on x, so every integrand (M, c, T, U, V_g, Q_g) is
a polynomial in x of degree <= 2p.  The discrete model is therefore a Ritz
model of the continuum with exactly evaluated energies; the only discretisation
error is the polynomial subspace.  Equal-order interpolation locks mildly in
shear for slender links at low p (the first frequency of a clamped link with
L/r = 100 has error 2.8e-4 with one P4 cell); use p >= 6 or more cells.
A ``rigid=True`` link has no elastic dofs (2 Gauss points, exact for x^2).

Refinement (clamped link, Huang's exact Timoshenko frequencies, L = 1.3 m,
steel, rL = r/L = 0.05, k = 5/6; relative errors of modes 1..5)::

    cells x p   dofs   mode 1   mode 2   mode 3   mode 4   mode 5
    1 x 4         8    1.0e-4   4.9e-3   2.3e-1   4.6e-1   1.1e+0
    1 x 8        16    1.3e-13  6.1e-9   3.2e-5   7.2e-4   2.2e-2
    1 x 12       24    6e-13    2e-14    5.6e-11  2.1e-8   8.4e-6
    2 x 4        16    4.9e-7   1.4e-4   1.2e-3   1.1e-2   7.1e-2
    4 x 4        32    2.1e-9   5.6e-7   1.3e-5   1.3e-4   3.3e-4
    8 x 4        64    8.9e-12  2.2e-9   5.4e-8   5.0e-7   2.8e-6
    2 x 8        32    2e-13    6e-13    3.5e-10  5.3e-8   3.3e-6
    3 x 8        48    1e-13    3e-14    1.4e-12  8.5e-11  4.7e-9

(h-rate at p = 4 -> h^8 = h^2p; p-convergence exponential.  For rL = 0.01,
3 x 8 gives 7e-11 .. 4.4e-8; the first mode floors at ~1e-10 from the
conditioning of kGA/EI ~ 1e4.)

Dynamic response (single hinged link l = 1, mu = 2, J = 0.02, EI = 20,
kGA = 1000, from rest, tau = 0.5 (1 - cos 6t)^3, one cell, errors of theta,
v(l), psi(l) at t = 0.5 s against p = 10): p = 3 1.2e-3, 4 3.3e-5, 5 7e-7,
6 6e-9, 7 5e-11 (integrator floor, rtol 1e-11).  With the rougher start
tau = 2 (1 - cos 6t) (tau'' (0) != 0) the same errors stall at ~1e-6 for
p = 5..8: a non-smooth start excites the high (shear) modes, which converge
slowly.  For ~1e-8 references start smoothly (torques with several vanishing
derivatives at t = 0, or from equilibrium) or refine generously.

Equations of motion
-------------------
d'Alembert / Lagrange for the scleronomic full coordinates q:

    sum_i int mu J_R^T Rdd + J J_Phi^T Phidd dx = Q_tau + Q_h - K q + Q_g (+ lambda)

with J_R = dR/dq (2 x nF), J_Phi = dPhi/dq (constant, since Phi is linear in
q), Rdd = J_R qdd + gamma.  Hence M(q) qdd = Q - c - K q + Q_g with

    M = sum_i int mu J_R^T J_R + J J_Phi^T J_Phi dx,   c = sum_i int mu J_R^T gamma dx,
    Q_g = sum_i int mu J_R^T g dx,  K = block-diag of the link stiffnesses.

Analytic kinematics (r = [x, v(x)], rd = [0, vdot(x)], a_i = dphi_i/dq):

    J_R     = J_O + (A E r) a_i^T + A e_y N_v(x)            (N_v: v shape row)
    gamma   = gamma_O - A r phidot^2 + 2 phidot A E rd
    J_Phi   = a_i + N_psi(x)
    root of link i+1: (O, J_O, gamma_O) = the above at x = l_i,
    a_{i+1} = a_i + e_{theta_{i+1}} + e_{psi_i(l_i)}.

Lagrange's velocity terms Mdot qd - dT/dq equal c (checked by complex-step
differentiation of M).  Locked/prescribed joints: the full system is
partitioned into free (f) and driven (p) coordinates,
M_ff qdd_f = F_f - M_fp qdd_p, the drive reaction lambda_p =
M_pf qdd_f + M_pp qdd_p - F_p (F: all forces minus c).  Along with the state
the ODE integrates the torque work W = int tau . thetadot dt, the drive work
int lambda . thetadot_p dt and the damper dissipation int d thetadot^2 dt, so
E(t) - E(0) = W + W_drive - D with E = T + U + V_g + U_h.

Linearisation (``linearized``): M(q0) and K = K + diag(k_h) + d^2 V_g/dq^2 at
q0, zero velocity (c is quadratic in qd); the gravity Hessian by complex-step
differentiation of Q_g (exact to round-off).  ``frequencies`` solves
K x = om^2 M x.

Time integration
----------------
``scipy.integrate.solve_ivp``; default DOP853, rtol = 1e-10, atol = 1e-12.
The shear modes (om ~ sqrt(kGA/J) and the FE shear-wave modes) make the system
stiff, but in an energy/oracle run they are physically excited and must be
resolved anyway, so an explicit 8th-order method is the efficient choice (its
step is set by accuracy at ~h om_max ~ 0.4, not stability), and it conserves
energy to ~1e-12 at these tolerances.  ``method="Radau"`` (Newton matrix from
the stiff linear part, -M^-1 (K + K_h)) pays off when the elastic modes are
NOT excited (very stiff links, smooth start): at rtol = 1e-8 it follows a
2-link chain with EI, kGA x 1e3..1e5 over 1 s in 1200..4800 evaluations
(2-3 s).  Do not use Radau at rtol <~ 1e-10 (it then resolves residual stiff
vibrations: 4e5 evaluations measured) nor for energy checks (L-stable damping).
Costs measured on a loaded 2-core machine (~0.5 ms per right-hand side,
vectorised over all Gauss points): 2 links x (1 cell P3), om_max = 560 rad/s,
0.5 s: 8.7e3 evaluations, 4.5 s; 2 links x (2 cells P3), om_max = 1055 rad/s,
1 s: 3.7e4 evaluations, 19 s (cost ~ om_max x duration).

Not included: axial dofs (EA), tip masses, J = 0 (M would be singular: the
interior psi dofs would carry no inertia).

Checks (tests/test_reference_planar_chain.py)
---------------------------------------------
1. free motion with gravity, hinge rates and an elastic initial state: relative
   energy drift 2.9e-12 (tolerance 1e-9, rtol = 1e-9);
2. work-energy balance with sinusoidal torques, hinge spring and damper:
   1.7e-11 (tol 1e-9); with a prescribed joint (drive work): 3e-13;
3. rigid links vs rigid_chain: angles 2.8e-12, rates 1.3e-11; stiffened links
   (x 1e3, x 1e4; Radau): error x s = 0.07061 / 0.07061 (first order in the
   compliance), Richardson extrapolation in 1/s matches the rigid chain to
   6.5e-10 (tol 3e-8);
4. clamped link vs Huang: 5 modes to <= 4.4e-8 (tol 1e-6), h-/p-convergence;
   hanging stiff link: compound-pendulum frequency (gravity Hessian);
5. M symmetric (7e-17) positive definite; c vs complex-step Mdot qd - dT/dq:
   8e-16 (tol 1e-10); gamma vs finite differences; J_R, J_Phi vs complex-step
   derivatives of the definition-level positions (``frames``/``positions``,
   which build the exact tip frames independently of the Jacobian recursion);
   Q_g = -dV_g/dq;
6. exact tip frame: with psi_0(l) = 0.3 rad, A_1 is orthonormal to 1e-15 and
   equals A(theta_0 + psi_0(l) + theta_1) = A_0 A(psi_0(l)) A(theta_1), its
   origin is R_0(l) (a linearised I + psi E frame misses orthonormality by
   0.09); also along a simulated trajectory.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numpy.polynomial import legendre as npleg
import scipy.linalg as sla
from scipy.integrate import solve_ivp

__all__ = [
    "Link",
    "Chain",
    "rot",
    "gll_nodes",
    "lagrange_basis",
    "node_coordinates",
    "interpolate",
    "pack",
    "unpack",
    "frames",
    "fields",
    "positions",
    "tip_state",
    "mass_matrix",
    "velocity_terms",
    "gravity_forces",
    "gravity_potential",
    "quadrature_kinematics",
    "stiffness_matrix",
    "energy",
    "linearized",
    "frequencies",
    "simulate",
]

_E = np.array([[0.0, -1.0], [1.0, 0.0]])     # rotation by +90 deg: A'(phi) = A(phi) E


def rot(phi):
    """2x2 rotation by angle phi (columns = rotated x, y axes); complex-step safe."""
    c, s = np.cos(phi), np.sin(phi)
    return np.array([[c, -s], [s, c]])


# --------------------------------------------------------------------------- FE basis
def gll_nodes(p):
    """Gauss-Lobatto-Legendre nodes on [-1, 1] (p + 1 of them, ends included)."""
    if p == 1:
        return np.array([-1.0, 1.0])
    c = np.zeros(p + 1)
    c[-1] = 1.0
    inner = np.sort(np.real(npleg.legroots(npleg.legder(c))))
    return np.concatenate([[-1.0], inner, [1.0]])


def lagrange_basis(nodes, x):
    """Values ``V[q, a]`` and derivatives ``D[q, a]`` of the Lagrange basis on ``nodes`` at the points
    ``x`` (product formula)."""
    n = nodes.size
    x = np.asarray(x, dtype=float)
    V = np.ones((x.size, n))
    D = np.zeros((x.size, n))
    for a in range(n):
        others = np.delete(nodes, a)
        den = np.prod(nodes[a] - others)
        V[:, a] = np.prod(x[:, None] - others[None, :], axis=1) / den
        for m in range(n - 1):
            D[:, a] += np.prod(x[:, None] - np.delete(others, m)[None, :], axis=1)
        D[:, a] /= den
    return V, D


class _LinkData:
    """Basis, quadrature and stiffness of one link (internal)."""

    def __init__(self, link: "Link", off: int):
        self.link = link
        self.l = float(link.length)
        self.mu = float(link.mu)
        self.J = float(link.J)
        self.off = off
        if link.rigid:
            self.n = 0
            xg, wg = npleg.leggauss(2)
            self.x = 0.5 * self.l * (xg + 1.0)
            self.w = 0.5 * self.l * wg
            self.N = np.zeros((2, 0))
            self.K = np.zeros((0, 0))
            self.nodes = np.zeros(0)
            self.X = np.stack([self.x, 0.0 * self.x], axis=1)
            return
        p, nc = int(link.degree), int(link.cells)
        self.p, self.nc = p, nc
        self.h = self.l / nc
        self.n = nc * p                      # nodes per field, root removed
        xi = gll_nodes(p)
        # Lagrange basis on the reference cell in Legendre coefficients:
        # L_j(xi) = sum_b P_b(xi) C[b, j]
        self.C = np.linalg.inv(npleg.legvander(xi, p))
        D = np.zeros((p + 1, p + 1))
        for b in range(p + 1):
            e = np.zeros(p + 1)
            e[b] = 1.0
            d = npleg.legder(e)
            D[: d.size, b] = d
        self.DC = D @ self.C
        self.nodes = (np.arange(nc)[:, None] * self.h
                      + 0.5 * self.h * (xi[None, 1:] + 1.0)).reshape(-1)
        # Gauss-Legendre, p + 1 points per cell: exact for every integrand
        xg, wg = npleg.leggauss(p + 1)
        self.x = (np.arange(nc)[:, None] * self.h + 0.5 * self.h * (xg[None, :] + 1.0)).reshape(-1)
        self.w = np.tile(0.5 * self.h * wg, nc)
        self.N, self.dN = self.basis(self.x)
        self.X = np.stack([self.x, 0.0 * self.x], axis=1)
        B = np.hstack([self.dN, -self.N])           # shear strain v' - psi
        P = np.hstack([np.zeros_like(self.dN), self.dN])   # curvature psi'
        W = self.w[:, None]
        self.K = link.EI * P.T @ (W * P) + link.kGA * B.T @ (W * B)

    def basis(self, x):
        """Values and x-derivatives (len(x), n) of the nodal basis (root removed).
        A point on an interior cell boundary is taken in the cell to its right
        (values are continuous; derivatives there are one-sided)."""
        x = np.atleast_1d(np.asarray(x, dtype=float))
        if np.any(x < -1e-12 * self.l) or np.any(x > self.l * (1 + 1e-12)):
            raise ValueError("x outside [0, l]")
        p, h = self.p, self.h
        cell = np.clip(np.floor(x / h).astype(int), 0, self.nc - 1)
        xi = 2.0 * (x - cell * h) / h - 1.0
        V = npleg.legvander(xi, p)
        Lv, dLv = V @ self.C, V @ self.DC * (2.0 / h)
        Nf = np.zeros((x.size, self.n + 1))
        dNf = np.zeros((x.size, self.n + 1))
        cols = cell[:, None] * p + np.arange(p + 1)[None, :]
        rows = np.broadcast_to(np.arange(x.size)[:, None], cols.shape)
        Nf[rows, cols] = Lv
        dNf[rows, cols] = dLv
        return Nf[:, 1:], dNf[:, 1:]


# --------------------------------------------------------------------------- model
@dataclass(frozen=True, eq=False)
class Link:
    """One flexible (or rigid) link; SI units.

    length (m), mu = rho A (kg/m), J = rho I_z (kg m, section rotary inertia per
    length; > 0 for a flexible link), EI (N m^2), kGA (N).  The fields v, psi
    are Lagrange polynomials of ``degree`` on ``cells`` equal cells (GLL nodes).
    ``rigid=True``: no elastic dofs (v = psi = 0); EI, kGA, cells, degree unused.
    """

    length: float
    mu: float
    J: float
    EI: float = 0.0
    kGA: float = 0.0
    cells: int = 2
    degree: int = 4
    rigid: bool = False

    def __post_init__(self):
        if not self.length > 0 or not self.mu > 0 or not self.J >= 0:
            raise ValueError("need length > 0, mu > 0, J >= 0")
        if not self.rigid:
            if not (self.J > 0 and self.EI > 0 and self.kGA > 0):
                raise ValueError("a flexible link needs J > 0 (else M is singular), EI > 0, kGA > 0")
            if int(self.cells) < 1 or int(self.degree) < 1:
                raise ValueError("cells, degree >= 1")

    @property
    def ndof(self):
        return 0 if self.rigid else 2 * int(self.cells) * int(self.degree)


def _per_joint(x, N, name):
    a = np.broadcast_to(np.asarray(x, dtype=float), (N,)).copy()
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite")
    return a


@dataclass(frozen=True, eq=False)
class Chain:
    """Serial chain of ``links`` (SI units).

    gravity          inertial 2-vector g (m/s^2), e.g. (0, -9.81)
    locked           joint indices held at their initial angle (not dofs)
    prescribed       {joint: f(t) -> (theta, thetadot, thetaddot)} rheonomic joints
    torques          None | f(t) -> array(N) | sequence of N entries, each
                     None, a number or f(t) -> float (N m)
    hinge_stiffness  k_k (N m/rad), hinge_damping d_k (N m s/rad),
    hinge_reference  theta_ref_k (rad): hinge torque -k (theta - ref) - d thetadot
    base_angle       constant attitude of the ground hinge (rad): phi_0 = base + theta_0
    """

    links: tuple
    gravity: tuple = (0.0, 0.0)
    locked: tuple = ()
    prescribed: dict | None = None
    torques: object = None
    hinge_stiffness: object = 0.0
    hinge_damping: object = 0.0
    hinge_reference: object = 0.0
    base_angle: float = 0.0

    def __post_init__(self):
        links = tuple(self.links)
        if not links or not all(isinstance(L, Link) for L in links):
            raise ValueError("links must be a non-empty sequence of Link")
        object.__setattr__(self, "links", links)
        N = len(links)
        locked = list(self.locked)
        if locked and all(isinstance(b, (bool, np.bool_)) for b in locked):
            if len(locked) != N:
                raise ValueError("a boolean 'locked' mask needs one entry per joint")
            locked = [k for k, b in enumerate(locked) if b]
        locked = sorted({int(k) for k in locked})
        presc = dict(self.prescribed or {})
        for k in list(locked) + list(presc):
            if not 0 <= int(k) < N:
                raise ValueError(f"joint index {k} out of range")
        if set(locked) & set(presc):
            raise ValueError("a joint cannot be both locked and prescribed")
        object.__setattr__(self, "locked", tuple(locked))
        object.__setattr__(self, "prescribed", {int(k): f for k, f in presc.items()})
        g = np.asarray(self.gravity, dtype=float).reshape(2)
        object.__setattr__(self, "gravity", tuple(g))
        offs, o = [], N
        for L in links:
            offs.append(o)
            o += L.ndof
        data = [_LinkData(L, off) for L, off in zip(links, offs)]
        fixed = sorted(set(locked) | set(self.prescribed))
        free = np.array([k for k in range(o) if k not in fixed], dtype=int)
        K = np.zeros((o, o))
        for d in data:
            sl = slice(d.off, d.off + d.n * 2)
            K[sl, sl] = d.K
        object.__setattr__(self, "_data", data)
        # quadrature weights stacked over links: mu w (twice: x, y rows), J w
        object.__setattr__(self, "_W2", np.concatenate([np.repeat(d.mu * d.w, 2) for d in data]))
        object.__setattr__(self, "_WJ", np.concatenate([d.J * d.w for d in data]))
        object.__setattr__(self, "_g", g)
        object.__setattr__(self, "_nF", o)
        object.__setattr__(self, "_free", free)
        object.__setattr__(self, "_fixed", np.array(fixed, dtype=int))
        object.__setattr__(self, "_K", K)
        object.__setattr__(self, "_kh", _per_joint(self.hinge_stiffness, N, "hinge_stiffness"))
        object.__setattr__(self, "_dh", _per_joint(self.hinge_damping, N, "hinge_damping"))
        object.__setattr__(self, "_rh", _per_joint(self.hinge_reference, N, "hinge_reference"))

    # layout helpers
    @property
    def njoints(self):
        return len(self.links)

    @property
    def ndof(self):
        """Length of the full coordinate vector q = (theta_0..theta_{N-1}, e_0, e_1, ...)."""
        return self._nF

    @property
    def free(self):
        """Indices of the free (integrated) coordinates in the full vector."""
        return self._free.copy()

    def elastic_slice(self, i):
        d = self._data[i]
        return slice(d.off, d.off + 2 * d.n)

    def torque(self, t):
        """Applied hinge torques tau(t), shape (N,)."""
        N = self.njoints
        tq = self.torques
        if tq is None:
            return np.zeros(N)
        if callable(tq):
            return np.asarray(tq(t), dtype=float).reshape(N)
        tq = list(tq)
        if len(tq) != N:
            raise ValueError("torques needs one entry per joint")
        return np.array([0.0 if f is None else float(f(t)) if callable(f) else float(f)
                         for f in tq])


# --------------------------------------------------------------------------- dofs
def node_coordinates(link_or_chain, i=None):
    """x of the elastic nodes (root excluded) of a link (same for v and psi)."""
    d = link_or_chain._data[i] if i is not None else _LinkData(link_or_chain, 0)
    return d.nodes.copy()


def interpolate(chain, i, v=None, psi=None):
    """Elastic dof vector of link i (length 2n) interpolating the callables
    v(x) (m) and psi(x) (rad) at the nodes.  The root values are ignored (the
    root is clamped in the link frame), so v, psi should vanish at x = 0."""
    d = chain._data[i]
    e = np.zeros(2 * d.n)
    if d.n:
        if v is not None:
            e[: d.n] = np.asarray(v(d.nodes), dtype=float) * np.ones(d.n)
        if psi is not None:
            e[d.n:] = np.asarray(psi(d.nodes), dtype=float) * np.ones(d.n)
    return e


def _elastic_vector(chain, elastic):
    out = np.zeros(chain.ndof - chain.njoints)
    if elastic is None:
        return out
    elastic = list(elastic)
    if len(elastic) != chain.njoints:
        raise ValueError("need one elastic entry per link (None, dofs, or (v, psi) callables)")
    for i, e in enumerate(elastic):
        sl = chain.elastic_slice(i)
        sl = slice(sl.start - chain.njoints, sl.stop - chain.njoints)
        if e is None:
            continue
        if isinstance(e, (tuple, list)) and len(e) == 2 and (callable(e[0]) or callable(e[1])
                                                             or e[0] is None or e[1] is None):
            out[sl] = interpolate(chain, i, e[0], e[1])
        else:
            e = np.asarray(e, dtype=float).reshape(-1)
            if e.size != sl.stop - sl.start:
                raise ValueError(f"link {i}: expected {sl.stop - sl.start} elastic dofs")
            out[sl] = e
    return out


def pack(chain, theta, elastic=None):
    """Full coordinate vector q from hinge angles (N,) and per-link elastic
    states (None | dof array | (v, psi) callables, see :func:`interpolate`)."""
    theta = np.asarray(theta, dtype=float).reshape(chain.njoints)
    return np.concatenate([theta, _elastic_vector(chain, elastic)])


def unpack(chain, q):
    """(theta (N,), [elastic dofs of link i]) from a full vector q."""
    q = np.asarray(q)
    return q[: chain.njoints], [q[chain.elastic_slice(i)] for i in range(chain.njoints)]


# --------------------------------------------------------------------------- kinematics
def frames(chain, q):
    """Link frames straight from the definitions (not from the Jacobian
    recursion): O_0 = 0, phi_0 = base + theta_0, O_{i+1} = O_i + A(phi_i)
    [l_i, v_i(l_i)], phi_{i+1} = phi_i + psi_i(l_i) + theta_{i+1}.
    Returns O (N, 2), phi (N,), A (N, 2, 2)."""
    q = np.asarray(q)
    N = chain.njoints
    O = np.zeros((N, 2), dtype=q.dtype if np.iscomplexobj(q) else float)
    phi = np.zeros(N, dtype=O.dtype)
    A = np.zeros((N, 2, 2), dtype=O.dtype)
    o = np.zeros(2, dtype=O.dtype)
    ph = chain.base_angle
    for i, d in enumerate(chain._data):
        if i > 0:
            dp = chain._data[i - 1]
            vt = q[dp.off + dp.n - 1] if dp.n else 0.0
            pt = q[dp.off + 2 * dp.n - 1] if dp.n else 0.0
            o = o + rot(phi[i - 1]) @ np.array([dp.l, vt])
            ph = phi[i - 1] + pt
        ph = ph + q[i]
        O[i], phi[i], A[i] = o, ph, rot(ph)
    return O, phi, A


def fields(chain, q, i, x):
    """v_i(x) (m) and psi_i(x) (rad) of link i at points x (body frame)."""
    d = chain._data[i]
    x = np.atleast_1d(np.asarray(x, dtype=float))
    if d.n == 0:
        return np.zeros(x.size), np.zeros(x.size)
    N, _ = d.basis(x)
    q = np.asarray(q)
    return N @ q[d.off: d.off + d.n], N @ q[d.off + d.n: d.off + 2 * d.n]


def positions(chain, q, i, x):
    """Inertial positions R_i(x) = O_i + A(phi_i) [x, v_i(x)], shape (len(x), 2)."""
    O, _, A = frames(chain, q)
    x = np.atleast_1d(np.asarray(x, dtype=float))
    v, _ = fields(chain, q, i, x)
    return O[i][None, :] + np.stack([x, v], axis=1) @ A[i].T


def tip_state(chain, q):
    """Tip v_i(l_i), psi_i(l_i) (link frames) and inertial tip R_i(l_i) (N, 2)."""
    q = np.asarray(q)
    N = chain.njoints
    vt, pt, Rt = np.zeros(N), np.zeros(N), np.zeros((N, 2))
    O, _, A = frames(chain, q)
    for i, d in enumerate(chain._data):
        if d.n:
            vt[i], pt[i] = q[d.off + d.n - 1], q[d.off + 2 * d.n - 1]
        Rt[i] = O[i] + A[i] @ np.array([d.l, vt[i]])
    return vt, pt, Rt


def _kin(chain, q, qd=None):
    """Stacked over all links' quadrature points (ng = total): R (ng, 2),
    J_R = dR/dq (ng, 2, nF), J_Phi = d(phi + psi)/dq (ng, nF) and, if qd is
    given, the velocity-product part gamma of the point accelerations
    (Rdd = J_R qdd + gamma), (ng, 2).  Recursion over the links: the root
    quantities (O, J_O, gamma_O) of link i+1 are those of the tip of link i."""
    q = np.asarray(q)
    cplx = np.iscomplexobj(q)
    dt = complex if cplx else float
    nF = chain.ndof
    a = np.zeros(nF)                       # d phi_i / dq (constant)
    O = np.zeros(2, dt)
    JO = np.zeros((2, nF), dt)
    gO = np.zeros(2, dt)
    Rs, JRs, JPs, gs = [], [], [], []
    for i, d in enumerate(chain._data):
        a[i] = 1.0
        phi = chain.base_angle + a @ q
        c, s = np.cos(phi), np.sin(phi)
        A = np.array([[c, -s], [s, c]])
        AE = np.array([[-s, -c], [c, -s]])          # A E = dA/dphi
        n = d.n
        r = d.X.astype(dt) if cplx else d.X.copy()  # [x, v(x)] at the points
        if n:
            sv = slice(d.off, d.off + n)
            r[:, 1] = d.N @ q[sv]
        Ar = r @ A.T
        Rs.append(O + Ar)
        JR = JO + (r @ AE.T)[:, :, None] * a
        JP = np.repeat(a[None, :], d.x.size, axis=0)
        if n:
            JR[:, :, sv] += A[:, 1][None, :, None] * d.N[:, None, :]
            JP[:, d.off + n: d.off + 2 * n] += d.N
        JRs.append(JR)
        JPs.append(JP)
        vt = q[d.off + n - 1] if n else 0.0
        rt = np.array([d.l, vt])
        Art = A @ rt
        if qd is not None:
            phid = a @ qd
            p2 = phid * phid
            if n:
                vd = d.N @ qd[sv]
                gs.append(gO - Ar * p2 + (2.0 * phid) * vd[:, None] * AE[:, 1])
                gO = gO - Art * p2 + (2.0 * phid * qd[d.off + n - 1]) * AE[:, 1]
            else:
                gs.append(gO - Ar * p2)
                gO = gO - Art * p2
        JO = JO + np.outer(AE @ rt, a)
        if n:
            JO[:, d.off + n - 1] += A[:, 1]
            a[d.off + 2 * n - 1] = 1.0      # exact tip-frame rotation: + psi_i(l_i)
        O = O + Art
    R = np.concatenate(Rs)
    JR = np.concatenate(JRs)
    JP = np.concatenate(JPs)
    gam = np.concatenate(gs) if qd is not None else None
    return R, JR, JP, gam


def _assemble(chain, q, qd=None):
    """M, c (velocity products; zeros without qd), Q_g, V_g at (q, qd)."""
    R, JR, JP, gam = _kin(chain, q, qd)
    nF = chain.ndof
    W2, WJ = chain._W2, chain._WJ
    Jr = JR.reshape(-1, nF)
    M = Jr.T @ (W2[:, None] * Jr) + JP.T @ (WJ[:, None] * JP)
    c = Jr.T @ (W2 * gam.reshape(-1)) if gam is not None else np.zeros(nF)
    g = chain._g
    if g.any():
        Qg = (W2 * np.tile(g, R.shape[0])) @ Jr
        Vg = -(W2 * np.tile(g, R.shape[0])) @ R.reshape(-1)
    else:
        Qg, Vg = np.zeros(nF), 0.0
    return M, c, Qg, Vg


def mass_matrix(chain, q):
    """M(q) = sum_i int mu J_R^T J_R + J J_Phi^T J_Phi dx (full coordinates)."""
    return _assemble(chain, q)[0]


def velocity_terms(chain, q, qd):
    """Analytic velocity-product vector c(q, qd) = sum_i int mu J_R^T gamma dx
    (= Mdot qd - dT/dq), full coordinates."""
    return _assemble(chain, np.asarray(q, float), np.asarray(qd, float))[1]


def gravity_forces(chain, q):
    """Generalized gravity force Q_g = -dV_g/dq = sum_i int mu J_R^T g dx."""
    return _assemble(chain, q)[2]


def gravity_potential(chain, q):
    """V_g(q) = -sum_i int mu g . R_i dx (J); complex-step safe."""
    return _assemble(chain, q)[3]


def quadrature_kinematics(chain, q, qd=None):
    """The kinematic arrays the dynamics is built from, stacked over all
    links' Gauss points: dict(link (ng,), x (ng,), w (ng,), R (ng, 2),
    J_R (ng, 2, nF), J_Phi (ng, nF), gamma (ng, 2) or None)."""
    R, JR, JP, gam = _kin(chain, q, qd)
    link = np.concatenate([np.full(d.x.size, i) for i, d in enumerate(chain._data)])
    x = np.concatenate([d.x for d in chain._data])
    w = np.concatenate([d.w for d in chain._data])
    return dict(link=link, x=x, w=w, R=R, J_R=JR, J_Phi=JP, gamma=gam)


def stiffness_matrix(chain):
    """Constant elastic stiffness (full coordinates): U = 1/2 q^T K q."""
    return chain._K.copy()


def energy(chain, q, qd):
    """dict(T, U, Vg, Uh, E): kinetic, strain, gravity potential, hinge-spring
    energy and their sum (J) at one state (full coordinates)."""
    q = np.asarray(q, float)
    qd = np.asarray(qd, float)
    M, _, _, Vg = _assemble(chain, q)
    T = 0.5 * qd @ M @ qd
    U = 0.5 * q @ chain._K @ q
    th = q[: chain.njoints]
    Uh = 0.5 * np.sum(chain._kh * (th - chain._rh) ** 2)
    return dict(T=T, U=U, Vg=float(Vg), Uh=Uh, E=T + U + Vg + Uh)


def linearized(chain, q0=None):
    """(M, K) of the free coordinates at the configuration q0 (full vector,
    default 0) and zero velocity: M = M(q0), K = d^2(U + V_g + U_h)/dq^2 with
    the gravity part by complex-step differentiation of Q_g (exact to round-off).
    Locked and prescribed joints are held at their q0 values."""
    nF = chain.ndof
    q0 = np.zeros(nF) if q0 is None else np.asarray(q0, dtype=float).reshape(nF)
    M = mass_matrix(chain, q0)
    K = chain._K.copy()
    K[: chain.njoints, : chain.njoints] += np.diag(chain._kh)
    if np.any(chain.gravity):
        h = 1e-30
        Kg = np.zeros((nF, nF))
        for j in chain._free:
            qc = q0.astype(complex)
            qc[j] += 1j * h
            Kg[:, j] = -np.imag(gravity_forces(chain, qc)) / h
        Kg = 0.5 * (Kg + Kg.T)
        K += Kg
    f = chain._free
    return M[np.ix_(f, f)], K[np.ix_(f, f)]


def frequencies(chain, q0=None, n=None):
    """Natural angular frequencies (rad/s, ascending) of the linearisation at
    q0 (generalized eigenproblem K x = om^2 M x).  Negative eigenvalues
    (unstable equilibria) are returned as negative numbers -sqrt(|lam|)."""
    M, K = linearized(chain, q0)
    lam = np.sort(sla.eigh(K, M, eigvals_only=True))
    om = np.sign(lam) * np.sqrt(np.abs(lam))
    return om if n is None else om[: int(n)]


# --------------------------------------------------------------------------- dynamics
def _drives(chain, t, theta0):
    """Values, rates and accelerations of the fixed (locked/prescribed) joints."""
    fx = chain._fixed
    val, vel, acc = np.zeros(fx.size), np.zeros(fx.size), np.zeros(fx.size)
    for j, k in enumerate(fx):
        if k in chain.prescribed:
            val[j], vel[j], acc[j] = (float(x) for x in chain.prescribed[k](t))
        else:
            val[j] = theta0[k]
    return val, vel, acc


def simulate(chain, t_end, theta0, theta_rate0=None, elastic0=None, elastic_rate0=None,
             t_eval=None, t0=0.0, rtol=1e-10, atol=1e-12, method="DOP853", max_step=np.inf):
    """Integrate the chain from t0 to t_end.

    theta0, theta_rate0  hinge angles (rad) / rates (rad/s), shape (N,); the
                         entries of locked joints give their fixed angle (rates
                         ignored), those of prescribed joints are ignored.
    elastic0, elastic_rate0  per link: None | dof array | (v, psi) callables
                         (interpolated at the nodes, see :func:`interpolate`).
    t_eval               sample times (default 201 uniform samples).
    Returns a dict of arrays over the samples: t, q, qd (full coordinates),
    theta, theta_rate (T, N), tip_v, tip_psi (T, N, link frames), tip_pos
    (T, N, 2), T, U, Vg, Uh, energy (T + U + Vg + Uh), work (int tau . thetadot),
    work_drives (int lambda . thetadot of the prescribed joints' reaction
    torques lambda), dissipation (int d thetadot^2), balance (energy - energy[0]
    - work - work_drives + dissipation, = 0 exactly), plus nfev, wall_time (s).
    """
    N, nF = chain.njoints, chain.ndof
    free, fx = chain._free, chain._fixed
    theta0 = np.asarray(theta0, dtype=float).reshape(N)
    thd0 = np.zeros(N) if theta_rate0 is None else np.asarray(theta_rate0, float).reshape(N)
    q0 = pack(chain, theta0, elastic0)
    qd0 = pack(chain, thd0, elastic_rate0)
    nf = free.size
    K = chain._K
    kh, dh, rh = chain._kh, chain._dh, chain._rh

    def full(t, y):
        q = np.empty(nF)
        qd = np.empty(nF)
        q[free], qd[free] = y[:nf], y[nf:2 * nf]
        val, vel, acc = _drives(chain, t, theta0)
        q[fx], qd[fx] = val, vel
        return q, qd, acc

    def accel(t, y):
        q, qd, acc = full(t, y)
        M, c, Qg, _ = _assemble(chain, q, qd)
        tau = chain.torque(t)
        th, thd = q[:N], qd[:N]
        F = Qg - c - K @ q
        F[:N] += tau - kh * (th - rh) - dh * thd
        rhs = F[free] - M[np.ix_(free, fx)] @ acc
        qdd = np.linalg.solve(M[np.ix_(free, free)], rhs)
        lam = M[np.ix_(fx, free)] @ qdd + M[np.ix_(fx, fx)] @ acc - F[fx]
        return qd, qdd, lam, tau

    def rhs(t, y):
        qd, qdd, lam, tau = accel(t, y)
        thd = qd[:N]
        return np.concatenate([qd[free], qdd, [tau @ thd, lam @ qd[fx], dh @ thd ** 2]])

    def jac(t, y):
        # Newton matrix for implicit methods: the stiff linear part only,
        # d qdd/dq ~ -M^-1 (K + K_h), d qdd/dqd ~ -M^-1 D_h (velocity, gravity and
        # geometric terms are O(slow frequencies^2) and left out).
        q, _, _ = full(t, y)
        Mff = mass_matrix(chain, q)[np.ix_(free, free)]
        Jm = np.zeros((2 * nf + 3, 2 * nf + 3))
        Jm[:nf, nf:2 * nf] = np.eye(nf)
        Jm[nf:2 * nf, :nf] = -np.linalg.solve(Mff, Keff)
        if Deff.any():
            Jm[nf:2 * nf, nf:2 * nf] = -np.linalg.solve(Mff, Deff)
        return Jm

    Kfull = K.copy()
    Kfull[:N, :N] += np.diag(kh)
    Keff = Kfull[np.ix_(free, free)]
    Dfull = np.zeros((nF, nF))
    Dfull[:N, :N] = np.diag(dh)
    Deff = Dfull[np.ix_(free, free)]
    implicit = method in ("Radau", "BDF", "LSODA")
    extra = dict(jac=jac) if implicit and method != "LSODA" else {}
    y0 = np.concatenate([q0[free], qd0[free], np.zeros(3)])
    t_eval = np.linspace(t0, t_end, 201) if t_eval is None else np.asarray(t_eval, float)
    tic = time.perf_counter()
    if t_end == t0:
        Y, nfev = np.tile(y0, (t_eval.size, 1)), 0
    else:
        sol = solve_ivp(rhs, (t0, t_end), y0, method=method, t_eval=t_eval, rtol=rtol,
                        atol=atol, max_step=max_step, **extra)
        if not sol.success:
            raise RuntimeError(sol.message)
        Y, nfev = sol.y.T, sol.nfev
    wall = time.perf_counter() - tic
    nt = t_eval.size
    out = dict(t=t_eval, q=np.zeros((nt, nF)), qd=np.zeros((nt, nF)),
               theta=np.zeros((nt, N)), theta_rate=np.zeros((nt, N)),
               tip_v=np.zeros((nt, N)), tip_psi=np.zeros((nt, N)), tip_pos=np.zeros((nt, N, 2)),
               T=np.zeros(nt), U=np.zeros(nt), Vg=np.zeros(nt), Uh=np.zeros(nt),
               energy=np.zeros(nt))
    for s, (t, y) in enumerate(zip(t_eval, Y)):
        q, qd, _ = full(t, y)
        out["q"][s], out["qd"][s] = q, qd
        out["theta"][s], out["theta_rate"][s] = q[:N], qd[:N]
        out["tip_v"][s], out["tip_psi"][s], out["tip_pos"][s] = tip_state(chain, q)
        en = energy(chain, q, qd)
        for key in ("T", "U", "Vg", "Uh"):
            out[key][s] = en[key]
        out["energy"][s] = en["E"]
    out["work"], out["work_drives"], out["dissipation"] = Y[:, -3], Y[:, -2], Y[:, -1]
    out["balance"] = (out["energy"] - out["energy"][0] - out["work"] - out["work_drives"]
                      + out["dissipation"])
    out["nfev"], out["wall_time"] = nfev, wall
    return out
