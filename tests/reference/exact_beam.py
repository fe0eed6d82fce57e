"""Planar geometrically exact (Simo-Reissner) beam: finite elements for the
static tip-loaded cantilever and for the spin-up of a beam clamped to a hub
(pure numpy/scipy, nothing from dolfmb).

Conventions (SI units)
----------------------
* Beam of length L (m) along +x in the reference state, arc length s in [0, L];
  axial, shear and bending rigidities EA, GA (N; shear factor included), EI
  (N m^2); mass per length rhoA (kg/m), section rotary inertia rhoI (kg m).
* Unknowns per node: u = (u_x, u_y, u_theta), centreline r = (s + u_x, u_y),
  section angle theta = u_theta (rad, counter-clockwise).  Dof k of node i is
  3 i + k; node 0 is the clamp at s = 0.  Every function takes displacements
  u (never positions): the strains are then evaluated without cancellation
  (eps = u_x' cos + u_y' sin - 2 sin^2(theta/2)), which keeps the round-off of
  EA eps at EA * 1e-16 * |u'| instead of EA * 1e-16 (this matters for the
  stiff implicit time integration below).

Continuum model (planar Reissner / Simo-Reissner beam)
------------------------------------------------------
t = (cos, sin) theta, n = (-sin, cos) theta;  eps = r'.t - 1,
gamma = r'.n, kappa = theta';  U = 1/2 int (EA eps^2 + GA gamma^2 + EI kappa^2),
T = 1/2 int (rhoA |r_dot|^2 + rhoI theta_dot^2) (inertial velocities).
With W(r', theta, theta') the energy density, N = EA eps, V = GA gamma:
dW/dr' = N t + V n, dW/dtheta = N gamma - V (1 + eps), dW/dtheta' = EI kappa
(d eps/d theta = gamma, d gamma/d theta = -(1 + eps)), and the exact Hessian
(tangent_stiffness; checked against finite differences in the tests).

Discretisation
--------------
Uniform mesh of ``ne`` Lagrange elements of degree ``p`` (GLL nodes), the same
interpolation for u_x, u_y, theta.  The strain energy is integrated with p
Gauss points per element ("uniform reduced integration": exact for the
bending term, relaxes the shear/axial constraints, so no locking; no
spurious modes for the cantilever - all stiffness matrices used are SPD on the
free dofs).  The consistent mass is integrated exactly (p + 1 points).
Measured convergence, tip values vs the shooting solution of the same
continuum problem (elastica.reissner_shooting), alpha = P L^2/EI:

    alpha = 1,  EA = 1e3, GA = 5e2 (EI/L^2), delta_y error vs ne = 2, 4, 8, 16:
        p = 2: 4.4e-5 3.1e-6 2.0e-7 1.2e-8     (order 4 = 2p)
        p = 3: 5.4e-7 8.2e-9 1.3e-10 2.0e-12   (order 6)
        p = 4: 1.6e-10 6.1e-13 2.6e-15 ...     (order 8)
    alpha = 10: p = 3: 2.5e-4 5.1e-6 7.2e-8 1.1e-9; p = 4: 5.1e-6 1.6e-8 8.1e-11 2.5e-13

i.e. h^(2p) superconvergence of the tip values; identical errors for
EA = GA = 1e7 EI/L^2 (locking free).  With EA = GA = 1e7 EI/L^2 the tip
deflection differs from the inextensible elastica by 3.3e-7 (alpha = 1) and
1.2e-6 (alpha = 10) relative - the shear compliance ~ 3 EI/(GA L^2) of the
model, not a discretisation error (it scales like 1/GA; delta_x and the tip
rotation agree to 1e-11).  Newton's method fails to reach its 1e-12 L step
tolerance for EA = GA >~ 1e9 EI/L^2 (round-off).

Linearised frequencies (linear_frequencies): solved as the largest
eigenvalues 1/om^2 of (M, K) (accurate to ~1e-10 although K holds the stiff
shear terms).  Vs the exact Timoshenko equation with A = 1, E = EA,
I = EI/EA, G = GA, k = 1, rho = rhoA (so rho I = rhoA EI/EA, true for the
Simo-Vu-Quoc data), first 6 modes, relative error:
p = 4: ne = 4: <= 3.9e-3; ne = 8: <= 2.5e-5; ne = 16: <= 1.1e-7 (order 2p);
p = 5, ne = 8: <= 2.8e-7 (modes 1-5 <= 4e-8).

Dynamics: clamp on a hub turning about z, hub-frame coordinates
-----------------------------------------------------------------
The clamp is at the origin, its section angle is the hub angle a(t) with rate
W = a_dot and acceleration Wd.  The unknowns are the hub-frame displacements:
the nodal positions rho = X + u (X = (s, 0)) and angles beta with inertial
r = R(a) rho and theta = a + beta.  Because Lagrange interpolation commutes
with the rigid map, this is exactly the inertial-frame FE model in other
coordinates; U does not depend on a.  The inertial velocity in hub-frame
components is w = u_dot + W c with c = J q + e_theta, q = X + u, J the +90 deg
rotation of each nodal (x, y) pair (0 on theta) and e_theta = 1 on theta dofs.
T = 1/2 w^T M w.  M couples x with x and y with y by the same scalar matrix,
so M J = J M and M P = P M (P the projector on (x, y) dofs), and J^T = -J,
J^2 = -P.  Lagrange's equations for u (clamp u_0 = 0):

    M u_dd + 2 W M J u_d + Wd M c - W^2 M P q + f_int(u) = 0

(Coriolis, Euler, centrifugal terms).  The hub equation is
d/dt H = M_hub with H = dT/dW = c^T M w the angular momentum about the axis;
the power balance is dE/dt = M_hub W (E = T + U, inertial), so
E(t) - E(0) = int M_hub W dt = [H W]_0^t - int H Wd dt; the last integral is
carried along as an extra ODE state, giving an exact work identity to test.
The Jacobian -Minv K - Wd J + W^2 P, -2 W J changes slowly in the hub frame
(in inertial coordinates the stiff axial/shear directions rotate with the hub
and scipy's Radau, which reuses Jacobians, needs ~100x more work: tried,
0.400148 m at ws = 4 too, but 130 s).

Time integration: scipy solve_ivp Radau (order 5, L-stable; axial modes from
760 rad/s and the shear cut-off sqrt(GA/rhoI) ~ 1.3e5 rad/s are stiff) with
the analytic Jacobian, default rtol = 1e-8, atol = rtol L on u and u_dot,
piecewise over [0, Ts] and [Ts, t_end].  Caution: tighter tolerances
(rtol <~ 1e-9 with atol << rtol L) can make Radau stall (steps ~1e-7 s) because
the round-off of the stiff internal forces sits above the requested Newton
accuracy; rtol 1e-7 and 1e-8 already agree to ~5e-8 m in the peaks.

Spin-up benchmark (Kane, Ryan & Banerjee 1987; data of Simo & Vu-Quoc 1987,
SIMO_VU_QUOC: L = 10, EA = 2.8e7, GA = 1e7, EI = 1.4e4, rhoA = 1.2,
rhoI = 6e-4), a(t) = (ws/Ts)(t^2/2 + (Ts/2pi)^2 (cos(2 pi t/Ts) - 1)) for
t < Ts, ws (t - Ts/2) after, Ts = 15 s, 30 s simulated.  Peak |u_y| of the
hub-frame tip deflection (extremum located by an event on the tip velocity):

    ws (rad/s)  P4x4 rtol 1e-8   P4x8 1e-8     P5x4 1e-8     P4x4 1e-7    t_peak (s)
    4           0.400148190      0.400148186   --            0.400147992  6.950
    6           0.573834765      0.573834753   --            0.573834783  6.762
    10          0.858057465      0.858057483   0.858057481   0.858057445  6.450

(ws = 4 with rtol 1e-9, atol 1e-2 rtol L: 0.400148227 for P4 x 2, 4, 8, P5 x 2,
4 and P3 x 8, 16; P3 x 4: 0.400148203.)  So the peaks are 0.4001482,
0.5738348 and 0.8580575 m, each to about +-5e-8 m; 1-4 s wall per run on one
core.  The minimum hub-frame axial tip displacement (stretch minus
foreshortening) is -0.00918, -0.01882, -0.04177 m.  After the ramp the
residual vibration is a few mm.
"""

from __future__ import annotations

import time

import numpy as np
import scipy.linalg as sla
from numpy.polynomial import legendre as npleg
from scipy.integrate import solve_ivp

from .planar_chain import gll_nodes, lagrange_basis

__all__ = [
    "SIMO_VU_QUOC",
    "make_model",
    "reference_coordinates",
    "strains",
    "strain_energy",
    "internal_force",
    "tangent_stiffness",
    "kinetic_energy",
    "static_tip_load",
    "linear_frequencies",
    "hub_angle",
    "simulate",
    "spinup",
    "peak_deflection",
]

#: Beam data of Simo & Vu-Quoc (1987) for the spin-up benchmark (SI units).
SIMO_VU_QUOC = dict(L=10.0, EA=2.8e7, GA=1.0e7, EI=1.4e4, rhoA=1.2, rhoI=6.0e-4)


# ----------------------------------------------------------------------------- model
def make_model(L, EA, GA, EI, rhoA=0.0, rhoI=0.0, ne=8, p=4, nq_stiff=None, nq_mass=None):
    """Uniform mesh of ``ne`` Lagrange elements of degree ``p`` (GLL nodes) on
    [0, L].  Strain energy by ``nq_stiff`` Gauss points per element (default p:
    uniform reduced integration, exact for the bending term), mass by
    ``nq_mass`` points (default p + 1: exact).  Returns a dict (the "model")."""
    ne, p = int(ne), int(p)
    nq_stiff = p if nq_stiff is None else int(nq_stiff)
    nq_mass = p + 1 if nq_mass is None else int(nq_mass)
    h = L / ne
    xi = gll_nodes(p)
    nn = ne * p + 1
    s_nodes = np.concatenate([e * h + (xi[:-1] + 1.0) * h / 2.0 for e in range(ne)] + [[L]])
    conn = np.arange(ne)[:, None] * p + np.arange(p + 1)[None, :]
    edofs = (3 * conn[:, :, None] + np.arange(3)[None, None, :]).reshape(ne, -1)
    nd = 3 * (p + 1)

    def gmat(nq):
        xg, wg = npleg.leggauss(nq)
        V, D = lagrange_basis(xi, xg)
        D = D * (2.0 / h)
        G = np.zeros((nq, 4, nd))
        G[:, 0, 0::3] = D        # r'_x
        G[:, 1, 1::3] = D        # r'_y
        G[:, 2, 2::3] = V        # theta
        G[:, 3, 2::3] = D        # theta'
        return G, wg * h / 2.0, V

    Gk, wk, _ = gmat(nq_stiff)
    _, wm, Vm = gmat(nq_mass)
    Mel = np.zeros((nd, nd))
    mm = np.einsum("q,qa,qb->ab", wm, Vm, Vm)
    Mel[0::3, 0::3] = rhoA * mm
    Mel[1::3, 1::3] = rhoA * mm
    Mel[2::3, 2::3] = rhoI * mm
    n = 3 * nn
    M = np.zeros((n, n))
    for e in range(ne):
        M[np.ix_(edofs[e], edofs[e])] += Mel
    ii = np.broadcast_to(edofs[:, :, None], (ne, nd, nd)).ravel()
    jj = np.broadcast_to(edofs[:, None, :], (ne, nd, nd)).ravel()
    return dict(L=float(L), EA=float(EA), GA=float(GA), EI=float(EI), rhoA=float(rhoA),
                rhoI=float(rhoI), ne=ne, p=p, h=h, s=s_nodes, nn=nn, n=n, edofs=edofs,
                G=Gk, w=wk, M=M, _kidx=ii * n + jj)


def reference_coordinates(model):
    """Straight reference configuration (x_i, y_i, theta_i) = (s_i, 0, 0)."""
    q = np.zeros(model["n"])
    q[0::3] = model["s"]
    return q


def _z(model, u):
    """(u'_x, u'_y, theta, theta') at the stiffness quadrature points, (ne, nq, 4)."""
    return np.einsum("qkd,ed->eqk", model["G"], u[model["edofs"]])


def _kin(z):
    """cos, sin, eps, gamma from z = (u'_x, u'_y, theta, theta'), r' = e_x + u',
    written without the cancellation in r'.t - 1 (1 - cos = 2 sin^2(theta/2))."""
    ux, uy, th = z[..., 0], z[..., 1], z[..., 2]
    c, sn = np.cos(th), np.sin(th)
    eps = ux * c + uy * sn - 2.0 * np.sin(0.5 * th) ** 2
    gam = uy * c - sn * (1.0 + ux)
    return c, sn, eps, gam


def strains(model, u):
    """eps = r'.t - 1, gamma = r'.n, kappa = theta' at the stiffness Gauss points
    (shape (ne, nq) each) for the displacement vector ``u``."""
    z = _z(model, u)
    _, _, eps, gam = _kin(z)
    return eps, gam, z[..., 3]


def _density(model, u, order):
    z = _z(model, u)
    EA, GA, EI = model["EA"], model["GA"], model["EI"]
    kap = z[..., 3]
    c, sn, eps, gam = _kin(z)
    if order == 0:
        return 0.5 * (EA * eps ** 2 + GA * gam ** 2 + EI * kap ** 2)
    N, V = EA * eps, GA * gam
    g = np.empty(z.shape)
    g[..., 0] = N * c - V * sn               # d/dr' : N t + V n
    g[..., 1] = N * sn + V * c
    g[..., 2] = N * gam - V * (1.0 + eps)    # d eps/d theta = gamma, d gamma/d theta = -(1 + eps)
    g[..., 3] = EI * kap
    if order == 1:
        return g
    H = np.zeros(z.shape + (4,))
    H[..., 0, 0] = EA * c * c + GA * sn * sn
    H[..., 0, 1] = H[..., 1, 0] = (EA - GA) * c * sn
    H[..., 1, 1] = EA * sn * sn + GA * c * c
    a = EA * gam - V                      # coefficient of t
    b = N - GA * (1.0 + eps)              # coefficient of n
    H[..., 0, 2] = H[..., 2, 0] = a * c - b * sn
    H[..., 1, 2] = H[..., 2, 1] = a * sn + b * c
    H[..., 2, 2] = EA * gam ** 2 - N * (1.0 + eps) + GA * (1.0 + eps) ** 2 - V * gam
    H[..., 3, 3] = EI
    return g, H


def strain_energy(model, u):
    """U = 1/2 int (EA eps^2 + GA gamma^2 + EI kappa^2) ds (J)."""
    return float(np.einsum("q,eq->", model["w"], _density(model, u, 0)))


def internal_force(model, u):
    """f_int = dU/du (length n)."""
    g = _density(model, u, 1)
    fe = np.einsum("q,qkd,eqk->ed", model["w"], model["G"], g)
    return np.bincount(model["edofs"].ravel(), weights=fe.ravel(), minlength=model["n"])


def tangent_stiffness(model, u, with_force=False):
    """K = d^2 U/du^2 (dense n x n); optionally also f_int."""
    g, H = _density(model, u, 2)
    G, w = model["G"], model["w"]
    HG = np.einsum("eqkl,qlm->eqkm", H, G)
    Ke = np.einsum("q,qkd,eqkm->edm", w, G, HG)
    n = model["n"]
    K = np.bincount(model["_kidx"], weights=Ke.ravel(), minlength=n * n).reshape(n, n)
    if with_force:
        fe = np.einsum("q,qkd,eqk->ed", w, G, g)
        f = np.bincount(model["edofs"].ravel(), weights=fe.ravel(), minlength=n)
        return K, f
    return K


def kinetic_energy(model, v):
    """T = 1/2 v^T M v (inertial-frame velocities of all dofs)."""
    return 0.5 * float(v @ model["M"] @ v)


# ----------------------------------------------------------------------------- statics
def static_tip_load(P, L, EA, GA, EI, ne=8, p=4, steps=None, tol=1e-12, maxit=40,
                    return_model=False, **kw):
    """Cantilever clamped at s = 0 (r = 0, theta = 0) under the dead tip force
    (0, -P) N.  Newton's method with ``steps`` equal load increments.

    Returns dict(tip_rotation (clockwise, rad), delta_x = L - x_tip,
    delta_y = -y_tip, u (displacements of all dofs), s (node arc lengths),
    newton (total iterations)) and the model if ``return_model``."""
    model = make_model(L, EA, GA, EI, ne=ne, p=p, **kw)
    n = model["n"]
    free = np.arange(3, n)
    q = np.zeros(n)
    alpha = abs(P) * L * L / EI
    if steps is None:
        steps = max(1, int(np.ceil(2.0 * alpha)))
    fext = np.zeros(n)
    iters = 0
    scale = max(abs(P), EI / L ** 2)
    for lam in np.linspace(0.0, 1.0, steps + 1)[1:]:
        fext[n - 2] = -lam * P
        for it in range(maxit):
            K, f = tangent_stiffness(model, q, with_force=True)
            r = (f - fext)[free]
            dq = np.linalg.solve(K[np.ix_(free, free)], -r)
            q[free] += dq
            iters += 1
            if np.max(np.abs(dq)) < tol * L and np.max(np.abs(r)) < 1e-6 * scale:
                break
        else:
            raise RuntimeError(f"Newton did not converge at load factor {lam}")
    out = dict(tip_rotation=-q[n - 1], delta_x=-q[n - 3], delta_y=-q[n - 2], u=q,
               s=model["s"], newton=iters)
    if return_model:
        out["model"] = model
    return out


def linear_frequencies(L, EA, GA, EI, rhoA, rhoI, ne=8, p=4, count=4, which="bending", **kw):
    """Natural angular frequencies (rad/s) of the cantilever linearised about the
    straight, unloaded state.  ``which``: 'bending' (y, theta), 'axial' (x) or
    'all'."""
    model = make_model(L, EA, GA, EI, rhoA, rhoI, ne=ne, p=p, **kw)
    K = tangent_stiffness(model, np.zeros(model["n"]))
    M = model["M"]
    n = model["n"]
    d = np.arange(3, n)
    if which == "bending":
        d = d[d % 3 != 0]
    elif which == "axial":
        d = d[d % 3 == 0]
    elif which != "all":
        raise ValueError(which)
    # eigenvalues mu = 1/om^2 of (M, K): the low modes are the largest mu, which
    # the symmetric solver gets to eps * mu_max (K itself holds the stiff shear
    # and axial terms, ~1e10 times the first bending eigenvalue)
    m = min(count, d.size)
    mu = sla.eigh(M[np.ix_(d, d)], K[np.ix_(d, d)], eigvals_only=True,
                  subset_by_index=[d.size - m, d.size - 1])
    return np.sort(1.0 / np.sqrt(mu))


# ----------------------------------------------------------------------------- dynamics
def hub_angle(t, ws, Ts=15.0):
    """Kane-Ryan-Banerjee spin-up law: (angle, rate, acceleration) at time t."""
    t = np.asarray(t, dtype=float)
    w = 2.0 * np.pi / Ts
    ramp = t < Ts
    ang = np.where(ramp, ws / Ts * (t * t / 2.0 + (np.cos(w * t) - 1.0) / (w * w)),
                   ws * (t - Ts / 2.0))
    rate = np.where(ramp, ws / Ts * (t - np.sin(w * t) / w), ws)
    acc = np.where(ramp, ws / Ts * (1.0 - np.cos(w * t)), 0.0)
    return ang, rate, acc


def _hub_ops(model):
    """J (rotation by +90 deg of every nodal (x, y) pair, 0 on theta), the
    projector P on the (x, y) dofs and e_theta (1 on the theta dofs)."""
    n = model["n"]
    J = np.zeros((n, n))
    i = np.arange(0, n, 3)
    J[i + 1, i] = 1.0
    J[i, i + 1] = -1.0
    Pxy = np.zeros(n)
    Pxy[i] = Pxy[i + 1] = 1.0
    eth = np.zeros(n)
    eth[i + 2] = 1.0
    return J, Pxy, eth


def simulate(model, t_span, hub=None, u0=None, v0=None, t_eval=None, method="Radau",
             rtol=1e-8, atol=None, breaks=(), events=None):
    """Integrate the semi-discrete beam with node 0 clamped to a hub at the
    origin that turns by the prescribed angle ``hub(t) -> (angle, rate, acc)``
    (None: hub at rest).  Unknowns: hub-frame displacements u (nodal positions
    rho = (s, 0) + (u_x, u_y) and section angles beta = u_theta relative to the
    hub; inertial r = R(angle) rho, theta = angle + beta), clamp u[0:3] = 0:

        M udd + 2 W M J ud + Wd M c - W^2 M P q + f_int(u) = 0,
        q = X + u,  c = J q + e_theta,

    with W, Wd the hub rate and acceleration, X the reference coordinates; M is
    constant and commutes with J and P (module docstring).  ``u0``, ``v0``
    (hub frame, all n dofs; default straight, at rest).

    State y = (u_free, v_free, Z) with Z = int H Wd dt (H the angular momentum
    about the axis), so that the clamp work is [H W]_0^t - Z.  Integrates
    piecewise between ``breaks``.  Returns dict(t, u, v (hub frame, (nt, n)),
    E (inertial-frame T + U), H, work (clamp moment work), hub_moment
    (= dH/dt), nfev, njev, nlu, sol, time (wall s))."""
    n = model["n"]
    M = model["M"]
    free = np.arange(3, n)
    nf = free.size
    Mff = M[np.ix_(free, free)]
    Minv = sla.cho_solve(sla.cho_factor(Mff), np.eye(nf))
    J, Pxy, eth = _hub_ops(model)
    X = reference_coordinates(model)
    Jf = J[np.ix_(free, free)]
    Pf = Pxy[free]
    Xf = X[free]
    JXf = Jf @ Xf
    # Euler term: Minv (M c)_free = J_f q_f + Minv (M e_theta)_free (node 0 is at the origin)
    e_eu = Minv @ (M[free] @ eth)
    if hub is None:
        hub = lambda t: (0.0, 0.0, 0.0)
    u0 = np.zeros(n) if u0 is None else np.asarray(u0, dtype=float).copy()
    v0 = np.zeros(n) if v0 is None else np.asarray(v0, dtype=float).copy()
    if np.any(u0[:3] != 0.0) or np.any(v0[:3] != 0.0):
        raise ValueError("the clamp dofs u[0:3] must be zero (hub frame)")
    ufull = np.zeros(n)

    def full(uf):
        ufull[3:] = uf
        return ufull

    def ang_mom(uf, vf, W):
        vv = np.zeros(n)
        vv[3:] = vf
        c = J @ (X + full(uf)) + eth
        return float(c @ (M @ (vv + W * c)))

    def accel(t, uf, vf):
        _, W, Wd = hub(t)
        f = internal_force(model, full(uf))[free]
        return (-Minv @ f - 2.0 * W * (Jf @ vf) - Wd * (JXf + Jf @ uf + e_eu)
                + W * W * Pf * (Xf + uf))

    def rhs(t, y):
        uf, vf = y[:nf], y[nf:2 * nf]
        _, W, Wd = hub(t)
        a = accel(t, uf, vf)
        dZ = ang_mom(uf, vf, W) * Wd if Wd != 0.0 else 0.0
        return np.concatenate([vf, a, [dZ]])

    def jac(t, y):
        _, W, Wd = hub(t)
        K = tangent_stiffness(model, full(y[:nf]))[np.ix_(free, free)]
        Jm = np.zeros((2 * nf + 1, 2 * nf + 1))
        Jm[:nf, nf:2 * nf] = np.eye(nf)
        Jm[nf:2 * nf, :nf] = -Minv @ K - Wd * Jf + np.diag(W * W * Pf)
        Jm[nf:2 * nf, nf:2 * nf] = -2.0 * W * Jf
        return Jm            # (the Z row is left out: Z does not feed back)

    y0 = np.concatenate([u0[free], v0[free], [0.0]])
    t0, t1 = map(float, t_span)
    cuts = [t0] + [b for b in sorted(breaks) if t0 < b < t1] + [t1]
    if atol is None:
        atol = rtol * model["L"]
    atol = np.broadcast_to(np.asarray(atol, dtype=float), (2 * nf,))
    atol = np.concatenate([atol, [1e300]])   # Z: no error control
    if t_eval is None:
        t_eval = np.linspace(t0, t1, 301)
    t_eval = np.asarray(t_eval, dtype=float)
    opts = dict(method=method, rtol=rtol, atol=atol)
    if method in ("Radau", "BDF", "LSODA"):
        opts["jac"] = jac
    sols, ts, ys = [], [], []
    tic = time.perf_counter()
    y = y0
    for a, b in zip(cuts[:-1], cuts[1:]):
        last = b == cuts[-1]
        want = t_eval[(t_eval >= a) & ((t_eval < b) | (last & (t_eval <= b)))]
        te = np.union1d(want, [b])          # always end exactly at b
        sol = solve_ivp(rhs, (a, b), y, t_eval=te, events=events, **opts)
        if sol.status != 0:
            raise RuntimeError(sol.message)
        sols.append(sol)
        keep = np.isin(sol.t, want)
        ts.append(sol.t[keep])
        ys.append(sol.y[:, keep])
        y = sol.y[:, -1]
    wall = time.perf_counter() - tic
    t = np.concatenate(ts)
    Y = np.concatenate(ys, axis=1)
    nt = t.size
    U = np.zeros((nt, n))
    Vv = np.zeros((nt, n))
    E = np.zeros(nt)
    H = np.zeros(nt)
    Mh = np.zeros(nt)
    Wt = np.zeros(nt)
    for i in range(nt):
        _, W, Wd = hub(t[i])
        uf, vf = Y[:nf, i], Y[nf:2 * nf, i]
        U[i, 3:] = uf
        Vv[i, 3:] = vf
        c = J @ (X + U[i]) + eth
        w = Vv[i] + W * c                   # inertial velocity, hub-frame components
        E[i] = 0.5 * float(w @ M @ w) + strain_energy(model, U[i])
        H[i] = float(c @ M @ w)
        Wt[i] = W
        af = np.zeros(n)
        af[3:] = accel(t[i], uf, vf)
        wdot = af + Wd * c + W * (J @ Vv[i])
        Mh[i] = float((J @ Vv[i]) @ M @ w + c @ M @ wdot)
    work = H * Wt - H[0] * Wt[0] - Y[2 * nf]
    if t.size == 0 or t[0] != t0:
        work = work + np.nan      # the integration constant needs the state at t0
    return dict(t=t, u=U, v=Vv, E=E, H=H, work=work, hub_moment=Mh,
                nfev=sum(s.nfev for s in sols), njev=sum(s.njev for s in sols),
                nlu=sum(s.nlu for s in sols), sol=sols, time=wall)


def spinup(ws, Ts=15.0, t_end=30.0, ne=8, p=4, rtol=1e-8, n_out=601, beam=None,
           method="Radau", events=None):
    """Spin-up of the Simo-Vu-Quoc beam (or ``beam`` dict with L, EA, GA, EI,
    rhoA, rhoI) clamped to a hub at the origin driven by the Kane-Ryan-Banerjee
    law with final rate ``ws`` (rad/s) and ramp time ``Ts`` (s).

    Returns the ``simulate`` dict plus tip_uy, tip_ux (hub-frame tip
    deflections, m: R(-theta_hub) r_tip - (L, 0)), theta_hub and model."""
    b = dict(SIMO_VU_QUOC if beam is None else beam)
    model = make_model(b["L"], b["EA"], b["GA"], b["EI"], b["rhoA"], b["rhoI"], ne=ne, p=p)
    hub = lambda t: tuple(float(x) for x in hub_angle(t, ws, Ts))
    t_eval = np.linspace(0.0, t_end, n_out)
    res = simulate(model, (0.0, t_end), hub=hub, t_eval=t_eval, method=method, rtol=rtol,
                   breaks=(Ts,), events=events)
    res.update(tip_ux=res["u"][:, -3], tip_uy=res["u"][:, -2],
               theta_hub=hub_angle(res["t"], ws, Ts)[0], model=model)
    return res


def peak_deflection(ws, Ts=15.0, t_end=30.0, ne=8, p=4, rtol=1e-8, beam=None, method="Radau"):
    """Largest |u_y(t)| (m) of the hub-frame tip deflection over [0, t_end]
    and its time (s).  Extrema are located with an event on the tip's hub-frame
    transverse velocity (root finding on the dense output).

    Returns dict(peak, t_peak, run (the spinup result))."""
    nf = 3 * (int(ne) * int(p) + 1) - 3
    duy = lambda t, y: y[2 * nf - 2]      # v_free[-2]: tip y velocity (hub frame)
    run = spinup(ws, Ts, t_end, ne, p, rtol, beam=beam, method=method, events=duy)
    cand_t = [run["t"][np.argmax(np.abs(run["tip_uy"]))]]
    cand_u = [np.max(np.abs(run["tip_uy"]))]
    for sol in run["sol"]:
        for te, ye in zip(sol.t_events[0], sol.y_events[0]):
            cand_t.append(te)
            cand_u.append(abs(ye[nf - 2]))
    i = int(np.argmax(cand_u))
    return dict(peak=float(cand_u[i]), t_peak=float(cand_t[i]), run=run)
