"""Self-checks of the independent reference solutions in tests/reference/.

Timoshenko: Euler-Bernoulli limit against the published roots of
1 + cos cosh = 0; exact frequencies against an independent spectral-element
(Lobatto, p = 16) eigen solve of the same weak form, including modes above the
second-spectrum cut-off; Rayleigh / EB limits against a global Legendre Galerkin
solve; slenderness limit.

Rigid chain: closed-form checks, conservation laws, work-energy theorem, and a
brute-force Lagrangian (material-point kinematics + complex-step derivatives,
numerical Hessian for M and finite-difference Christoffel terms for c).

Rigid tree: the chain written as a tree; M and c of a branched tree with mount
offsets, mount rotations and a general rigid body against a body-level
Lagrangian; conservation and work; mirror symmetry of two children; poses and
tips against hand-written rotations; input validation.
"""

import warnings

import numpy as np
import pytest
import scipy.linalg as sla
from numpy.polynomial import legendre as npleg

from tests.reference import rigid_chain as rc
from tests.reference.planar_chain import gll_nodes, lagrange_basis
from tests.reference import timoshenko as tb

# ============================================================================ Timoshenko
E_OVER_G = 2.6
KAPPA = 5.0 / 6.0


def _beam(rL, L=1.3, E=2.1e11, rho=7850.0, A=3.0e-3):
    G = E / E_OVER_G
    I = (rL * L) ** 2 * A
    return dict(L=L, E=E, G=G, A=A, I=I, rho=rho, k=KAPPA)


def _wref(p):
    return np.sqrt(p["E"] * p["I"] / (p["rho"] * p["A"] * p["L"] ** 4))


def fe_timoshenko(L, E, G, A, I, rho, k, nmodes, nel=16, p=16, rotatory_inertia=True):
    """Independent spectral-element solve of the Timoshenko cantilever (weak form
    int EI phi'^2 + kGA (w'-phi)^2 = om^2 int rhoA w^2 + rhoI phi^2, w = phi = 0
    at x = 0).  Eigenvalues are refined by one inverse-iteration step and a
    Rayleigh quotient evaluated in factored form (strains at quadrature points),
    which avoids the cancellation in the assembled shear stiffness."""
    nodes = gll_nodes(p)
    xq, wq = npleg.leggauss(p + 3)
    V, D = lagrange_basis(nodes, xq)
    jac = L / nel / 2.0
    ndof = 2 * (nel * p + 1)
    nq = nel * xq.size
    Bw, Bdw, Bp, Bdp = (np.zeros((nq, ndof)) for _ in range(4))
    W = np.zeros(nq)
    for e in range(nel):
        idx = e * p + np.arange(p + 1)
        rows = e * xq.size + np.arange(xq.size)
        Bw[np.ix_(rows, 2 * idx)] = V
        Bdw[np.ix_(rows, 2 * idx)] = D / jac
        Bp[np.ix_(rows, 2 * idx + 1)] = V
        Bdp[np.ix_(rows, 2 * idx + 1)] = D / jac
        W[rows] = wq * jac
    keep = np.arange(2, ndof)                       # clamp w(0), phi(0)
    Bw, Bdw, Bp, Bdp = (B[:, keep] for B in (Bw, Bdw, Bp, Bdp))
    Bs = Bdw - Bp
    EI, KGA, rA = E * I, k * G * A, rho * A
    rI = rho * I if rotatory_inertia else 0.0
    K = EI * (Bdp.T * W) @ Bdp + KGA * (Bs.T * W) @ Bs
    M = rA * (Bw.T * W) @ Bw + rI * (Bp.T * W) @ Bp
    n = K.shape[0]
    # eigh(M, K): 1/om^2, largest first; works also when M is singular (rI = 0)
    mu, X = sla.eigh(M, K, subset_by_index=[n - nmodes, n - 1])
    out = []
    for j in range(nmodes - 1, -1, -1):
        lam, x = 1.0 / mu[j], X[:, j]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            y = sla.solve(K - lam * M, M @ x)
        x = y / np.linalg.norm(y)
        num = np.sum(W * (EI * (Bdp @ x) ** 2 + KGA * (Bs @ x) ** 2))
        den = np.sum(W * (rA * (Bw @ x) ** 2 + rI * (Bp @ x) ** 2))
        out.append(num / den)
    return np.sqrt(np.array(out))


def galerkin_shear_rigid(L, E, I, rho, A, nmodes, rotatory_inertia=True, nb=32):
    """Independent Legendre-Galerkin solve of the shear-rigid (Rayleigh / EB)
    cantilever: w'' = sum c_j P_j(xi), w, w' obtained by integration from the
    clamp, so w(0) = w'(0) = 0 exactly; free-end conditions are natural."""
    xq, wq = npleg.leggauss(nb + 8)
    h = L / 2.0
    W = wq * h
    B2, B1, B0 = (np.zeros((xq.size, nb)) for _ in range(3))
    for j in range(nb):
        c = np.zeros(j + 1)
        c[j] = 1.0
        c1 = npleg.legint(c, lbnd=-1, scl=h)
        c0 = npleg.legint(c1, lbnd=-1, scl=h)
        B2[:, j] = npleg.legval(xq, c)
        B1[:, j] = npleg.legval(xq, c1)
        B0[:, j] = npleg.legval(xq, c0)
    rI = rho * I if rotatory_inertia else 0.0
    K = E * I * (B2.T * W) @ B2
    M = rho * A * (B0.T * W) @ B0 + rI * (B1.T * W) @ B1
    ev, X = sla.eigh(K, M, subset_by_index=[0, nmodes - 1])
    out = []
    for j in range(nmodes):
        x = X[:, j]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            y = sla.solve(K - ev[j] * M, M @ x)
        x = y / np.linalg.norm(y)
        out.append(np.sum(W * E * I * (B2 @ x) ** 2)
                   / np.sum(W * (rho * A * (B0 @ x) ** 2 + rI * (B1 @ x) ** 2)))
    return np.sqrt(np.array(out))


def test_euler_bernoulli_limit_published_roots():
    p = _beam(0.05)
    w = tb.clamped_free_frequencies(**p, n=4, rotatory_inertia=False, shear=False)
    betaL = np.sqrt(w / _wref(p))
    published = [1.8751040687, 4.6940911330, 7.8547574382, 10.9955407349]
    np.testing.assert_allclose(betaL, published, rtol=0, atol=1e-9)
    # more modes against the asymptotic roots (2j-1) pi/2 (error ~ 2 e^{-x})
    w = tb.clamped_free_frequencies(**p, n=12, rotatory_inertia=False, shear=False)
    bl = np.sqrt(w / _wref(p))
    asym = (2 * np.arange(1, 13) - 1) * np.pi / 2
    assert np.all(np.abs(bl[6:] - asym[6:]) < 1e-8)
    np.testing.assert_allclose(bl[:6], tb.EB_BETA_L, rtol=1e-13)


@pytest.mark.parametrize("rL", [0.02, 0.08])
def test_timoshenko_against_spectral_elements(rL):
    p = _beam(rL)
    n = 40 if rL == 0.02 else 14
    exact = tb.clamped_free_frequencies(**p, n=n)
    wc = tb.cutoff_frequency(p["E"], p["G"], p["A"], p["I"], p["rho"], p["k"])
    nel = 16 if rL == 0.02 else 6
    fe = fe_timoshenko(**p, nmodes=n, nel=nel)
    np.testing.assert_allclose(exact, fe, rtol=1e-8)
    assert np.max(np.abs(exact / fe - 1)) < 1e-12          # observed ~1e-14
    assert np.sum(exact > wc) >= 5                         # second spectrum covered
    assert np.all(np.diff(exact) > 0)
    # residual of the frequency equation at the roots
    F = tb.frequency_function(exact, **p)
    assert np.max(np.abs(F)) < 1e-9


def test_timoshenko_lower_than_euler_bernoulli():
    p = _beam(0.08)
    t = tb.clamped_free_frequencies(**p, n=6)
    r = tb.clamped_free_frequencies(**p, n=6, shear=False)
    s = tb.clamped_free_frequencies(**p, n=6, rotatory_inertia=False)
    eb = tb.clamped_free_frequencies(**p, n=6, shear=False, rotatory_inertia=False)
    assert np.all(t < r) and np.all(t < s) and np.all(r < eb) and np.all(s < eb)


def test_rayleigh_limit_against_galerkin():
    p = _beam(0.08)
    exact = tb.clamped_free_frequencies(**p, n=8, shear=False)
    gal = galerkin_shear_rigid(p["L"], p["E"], p["I"], p["rho"], p["A"], 8)
    np.testing.assert_allclose(exact, gal, rtol=1e-11)
    eb = tb.clamped_free_frequencies(**p, n=8, shear=False, rotatory_inertia=False)
    gal = galerkin_shear_rigid(p["L"], p["E"], p["I"], p["rho"], p["A"], 8,
                               rotatory_inertia=False)
    np.testing.assert_allclose(eb, gal, rtol=1e-11)
    # continuity: Timoshenko with a nearly rigid shear modulus -> Rayleigh
    q = dict(p, G=p["G"] * 1e7)
    np.testing.assert_allclose(tb.clamped_free_frequencies(**q, n=8), exact, rtol=1e-7)


def test_shear_beam_limit_against_spectral_elements():
    p = _beam(0.08)
    exact = tb.clamped_free_frequencies(**p, n=10, rotatory_inertia=False)
    fe = fe_timoshenko(**p, nmodes=10, nel=6, rotatory_inertia=False)
    np.testing.assert_allclose(exact, fe, rtol=1e-11)
    assert np.max(np.abs(tb.frequency_function(exact, **p, rotatory_inertia=False))) < 1e-9


def _eb_perturbation_coefficients(L, nmodes, E_over_kG):
    """First-order slenderness correction om/om_EB = 1 - c_n (r/L)^2, from the
    Rayleigh quotient with the exact EB cantilever mode shapes:
    c_n = L^2/2 [int (w')^2 / int w^2  +  E/(kG) int (w''')^2 / int (w'')^2]
    (rotatory inertia adds kinetic energy rhoI w'^2, shear adds the
    complementary energy Q^2/(2kGA) with Q = -EI w''')."""
    xq, wq = npleg.leggauss(80)
    x, w = (xq + 1) / 2 * L, wq * L / 2
    out = []
    for bl in tb.EB_BETA_L[:nmodes]:
        b = bl / L
        s = (np.cosh(bl) + np.cos(bl)) / (np.sinh(bl) + np.sin(bl))
        ch, c, sh, sn = np.cosh(b * x), np.cos(b * x), np.sinh(b * x), np.sin(b * x)
        W0 = ch - c - s * (sh - sn)
        W1 = b * (sh + sn - s * (ch - c))
        W2 = b ** 2 * (ch + c - s * (sh + sn))
        W3 = b ** 3 * (sh - sn - s * (ch + c))
        out.append(0.5 * L ** 2 * (w @ W1 ** 2 / (w @ W0 ** 2)
                                   + E_over_kG * (w @ W3 ** 2) / (w @ W2 ** 2)))
    return np.array(out)


def test_slenderness_limit_approaches_euler_bernoulli():
    cn = _eb_perturbation_coefficients(1.3, 4, E_OVER_G / KAPPA)
    rel = []
    for rL in [1e-2, 1e-3, 1e-4]:
        p = _beam(rL)
        t = tb.clamped_free_frequencies(**p, n=4)
        eb = tb.clamped_free_frequencies(**p, n=4, shear=False, rotatory_inertia=False)
        assert np.all(t < eb)
        rel.append((1.0 - t / eb) / rL ** 2 / cn - 1.0)
    rel = np.abs(np.array(rel))
    # observed: 5e-2, 5e-4, 5e-6 (mode 4): second-order term O((r/L)^2)
    assert np.all(rel[0] < 0.06) and np.all(rel[1] < 6e-4) and np.all(rel[2] < 6e-6)
    np.testing.assert_allclose(rel[1] / rel[2], 100.0, rtol=0.02)


def test_large_frequency_range_no_overflow():
    p = _beam(0.005)                       # very slender, high beta L below cut-off
    w = tb.clamped_free_frequencies(**p, n=30)
    eb = tb.clamped_free_frequencies(**p, n=30, shear=False, rotatory_inertia=False)
    assert np.all(np.isfinite(w)) and np.all(np.diff(w) > 0) and np.all(w < eb)
    # beta L reaches ~93 here (cosh ~ 1e40): still exact to round-off
    np.testing.assert_allclose(w, fe_timoshenko(**p, nmodes=30, nel=16), rtol=1e-11)


def test_torsion_and_static():
    L, kx, G, Ix, Jxx = 2.0, 0.9, 8e10, 1e-6, 3e-2
    w = tb.torsion_frequencies(L, kx, G, Ix, Jxx, 3)
    c = np.sqrt(kx * G * Ix / Jxx)
    np.testing.assert_allclose(w, np.array([1, 3, 5]) * np.pi / (2 * L) * c, rtol=1e-15)
    # mode check: sin((2j-1) pi x/(2L)) satisfies the clamped-free BCs
    x = L
    assert abs(np.cos(w[0] / c * x)) < 1e-15
    P, E, I, k, A = 1e3, 2e11, 1e-6, 5 / 6, 1e-3
    d = tb.tip_deflection_static(P, L, E, I, k, G, A)
    assert d == pytest.approx(P * L ** 3 / (3 * E * I) + P * L / (k * G * A), rel=1e-15)
    assert tb.tip_deflection_static(P, L, E, I, k, G, A, shear=False) == pytest.approx(
        P * L ** 3 / (3 * E * I), rel=1e-15)


# ============================================================================ rigid chain
def _rod_I(l, mu, J):
    return np.diag([J[0] * l, mu * l ** 3 / 3 + J[1] * l, mu * l ** 3 / 3 + J[2] * l])


def brute_kinetic_energy(lengths, mu, Jc, axes, theta, thetadot, ngauss=3):
    """T from material-point kinematics: positions of points along each rod and
    body orientations from the Rodrigues formula; velocities by complex-step
    differentiation of positions / orientations w.r.t. theta."""
    lengths = np.asarray(lengths, float)
    N = lengths.size
    axes = np.asarray(axes, float)
    axes = axes / np.linalg.norm(axes, axis=1)[:, None]
    xg, wg = npleg.leggauss(ngauss)

    def R(a, t):                            # complex-safe Rodrigues
        K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]], dtype=complex)
        return np.eye(3) + np.sin(t) * K + (1 - np.cos(t)) * (K @ K)

    def kin(th):                            # list of (Q_i, points_i)
        Q = np.eye(3, dtype=complex)
        O = np.zeros(3, dtype=complex)
        res = []
        for i in range(N):
            if i > 0:
                O = O + Q[:, 0] * lengths[i - 1]
            Q = Q @ R(axes[i], th[i])
            s = (xg + 1) / 2 * lengths[i]
            res.append((Q, O[None, :] + s[:, None] * Q[:, 0][None, :]))
        return res

    h = 1e-30
    base = kin(np.asarray(theta, complex))
    dQ = [np.zeros((3, 3)) for _ in range(N)]
    dP = [np.zeros((ngauss, 3)) for _ in range(N)]
    for j in range(N):
        th = np.asarray(theta, complex).copy()
        th[j] += 1j * h
        pert = kin(th)
        for i in range(N):
            dQ[i] = dQ[i] + pert[i][0].imag / h * thetadot[j]
            dP[i] = dP[i] + pert[i][1].imag / h * thetadot[j]
    T = 0.0
    for i in range(N):
        Q = base[i][0].real
        Om = Q.T @ dQ[i]                    # body-axis angular-velocity tensor
        wb = np.array([Om[2, 1], Om[0, 2], Om[1, 0]])
        T += 0.5 * mu[i] * lengths[i] / 2 * np.sum(wg[:, None] * dP[i] ** 2)
        T += 0.5 * lengths[i] * wb @ (np.asarray(Jc[i]) * wb)
    return T


def polarized_hessian(T, N):
    """M_jk = (T(e_j + e_k) - T(e_j - e_k)) / 2 of a kinetic energy T(thetadot)
    (polarization: exact for quadratics)."""
    M = np.zeros((N, N))
    E = np.eye(N)
    for j in range(N):
        for k in range(j, N):
            M[j, k] = M[k, j] = 0.5 * (T(E[j] + E[k]) - T(E[j] - E[k]))
    return M


def lagrange_bias(mass, theta, thetadot, h=2e-3):
    """c = Mdot qd - dT/dq, i.e. c_i = sum_jk (dM_ij/dq_k - 1/2 dM_jk/dq_i) qd_j qd_k,
    from a mass-matrix function ``mass(q)`` by 4th-order central differences in q."""
    theta = np.asarray(theta, float)
    N = theta.size
    dM = np.zeros((N, N, N))
    for k in range(N):
        e = np.zeros(N)
        e[k] = h
        Mf = [mass(theta + s * e) for s in (-2, -1, 1, 2)]
        dM[:, :, k] = (Mf[0] - 8 * Mf[1] + 8 * Mf[2] - Mf[3]) / (12 * h)
    qd = np.asarray(thetadot, float)
    return (np.einsum("ijk,j,k->i", dM, qd, qd)
            - 0.5 * np.einsum("jki,j,k->i", dM, qd, qd))


def brute_mass_matrix(lengths, mu, Jc, axes, theta):
    """Numerical Hessian of the material-point T w.r.t. thetadot."""
    return polarized_hessian(
        lambda qd: brute_kinetic_energy(lengths, mu, Jc, axes, theta, qd), len(lengths))


def brute_bias(lengths, mu, Jc, axes, theta, thetadot, h=2e-3):
    return lagrange_bias(lambda q: brute_mass_matrix(lengths, mu, Jc, axes, q), theta,
                         thetadot, h)


CHAIN3 = dict(lengths=[1.2, 0.7, 0.9], mu=[2.0, 3.5, 1.5],
              Jc=[[0.02, 0.01, 0.03], [0.05, 0.04, 0.02], [0.01, 0.03, 0.02]],
              axes=[[0, 0, 1], [0, 1, 0], [1, 0, 0]])
CHAIN3_SKEW = dict(CHAIN3, axes=[[0.3, -0.2, 1.0], [0.1, 1.0, 0.4], [1.0, 0.5, -0.3]])


def test_single_rod_constant_torque():
    l, mu, J = 1.5, 2.0, [0.01, 0.02, 0.03]
    for ax, col in [([0, 0, 1], 2), ([0, 1, 0], 1)]:
        tau = 0.7
        t = np.linspace(0, 2, 11)
        th, thd = rc.simulate_chain([l], [mu], [J], [ax], [0.1], [0.0],
                                    lambda t: np.array([tau]), t)
        Iax = _rod_I(l, mu, J)[col, col]
        np.testing.assert_allclose(th[:, 0], 0.1 + tau * t ** 2 / (2 * Iax), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(thd[:, 0], tau * t / Iax, rtol=1e-12, atol=1e-12)


def test_planar_two_link_closed_form_mass_matrix_and_tips():
    l1, l2, m1, m2 = 1.2, 0.8, 2.0, 1.5
    mu = [m1 / l1, m2 / l2]
    J = [[0.01, 0.02, 0.03], [0.02, 0.01, 0.04]]
    ax = [[0, 0, 1], [0, 0, 1]]
    th = np.array([0.4, -1.1])
    I1 = mu[0] * l1 ** 3 / 3 + J[0][2] * l1
    I2 = mu[1] * l2 ** 3 / 3 + J[1][2] * l2
    c2 = np.cos(th[1])
    Mref = np.array([[I1 + I2 + m2 * l1 ** 2 + m2 * l1 * l2 * c2, I2 + m2 * l1 * l2 / 2 * c2],
                     [I2 + m2 * l1 * l2 / 2 * c2, I2]])
    np.testing.assert_allclose(rc.mass_matrix([l1, l2], mu, J, ax, th), Mref, rtol=1e-14)
    tips = rc.tip_positions([l1, l2], ax, th)
    p1 = l1 * np.array([np.cos(th[0]), np.sin(th[0]), 0])
    p2 = p1 + l2 * np.array([np.cos(th.sum()), np.sin(th.sum()), 0])
    np.testing.assert_allclose(tips, [p1, p2], atol=1e-15)
    # direction-cosine convention: v_body = C v_prev, C = R(a, theta)^T
    C = rc.rodrigues([0, 0, 1], th[0]).T
    np.testing.assert_allclose(C @ p1, [l1, 0, 0], atol=1e-15)


def test_planar_two_link_conservation():
    p = dict(lengths=[1.2, 0.8], mu=[2.0, 1.5], Jc=[[0.01, 0.02, 0.03], [0.02, 0.01, 0.04]],
             axes=[[0, 0, 1], [0, 0, 1]])
    t = np.linspace(0, 5, 51)
    th, thd = rc.simulate_chain(**p, theta0=[0.3, 1.0], thetadot0=[2.0, -3.0], torque=None,
                                t_eval=t)
    T = rc.energy(**p, theta=th, thetadot=thd)
    H = rc.angular_momentum(**p, theta=th, thetadot=thd)
    assert np.max(np.abs(T / T[0] - 1)) < 1e-10
    assert np.max(np.abs(H - H[0])) < 1e-10 * np.abs(H[0, 2])
    np.testing.assert_allclose(H[:, :2], 0, atol=1e-14)
    assert np.ptp(thd[:, 1]) > 1.0                       # genuinely nonlinear motion


@pytest.mark.parametrize("chain", [CHAIN3, CHAIN3_SKEW])
def test_3d_chain_energy_and_axial_momentum(chain):
    t = np.linspace(0, 4, 41)
    th, thd = rc.simulate_chain(**chain, theta0=[0.2, -0.5, 0.9], thetadot0=[1.5, -2.0, 3.0],
                                torque=None, t_eval=t)
    T = rc.energy(**chain, theta=th, thetadot=thd)
    assert np.max(np.abs(T / T[0] - 1)) < 1e-10
    # the ground hinge transmits no torque about a_1 -> H . a_1 conserved
    a1 = np.asarray(chain["axes"][0], float)
    a1 /= np.linalg.norm(a1)
    Ha = rc.angular_momentum(**chain, theta=th, thetadot=thd) @ a1
    assert np.max(np.abs(Ha - Ha[0])) < 1e-10 * np.max(np.abs(Ha))
    # angular momentum about the origin = sum of the a_1-row of M qdot
    M0 = rc.mass_matrix(**chain, theta=th[7])
    assert Ha[7] == pytest.approx((M0 @ thd[7])[0], rel=1e-12)


def test_work_energy_theorem():
    torque = lambda t: np.array([0.8 * np.sin(2 * t), -0.5 + 0.3 * t, 0.4 * np.cos(3 * t)])
    t = np.linspace(0, 3, 31)
    th, thd, W = rc.simulate_chain(**CHAIN3_SKEW, theta0=[0.1, 0.2, -0.3],
                                   thetadot0=[0.5, -0.4, 1.0], torque=torque, t_eval=t,
                                   return_work=True)
    T = rc.energy(**CHAIN3_SKEW, theta=th, thetadot=thd)
    assert np.max(np.abs(T - T[0] - W)) < 1e-9 * max(1.0, np.max(T))
    assert np.max(np.abs(W)) > 0.5
    # and by quadrature of tau . thetadot on a fine grid
    tf = np.linspace(0, 3, 3001)
    th2, thd2 = rc.simulate_chain(**CHAIN3_SKEW, theta0=[0.1, 0.2, -0.3],
                                  thetadot0=[0.5, -0.4, 1.0], torque=torque, t_eval=tf)
    pw = np.array([torque(s) @ q for s, q in zip(tf, thd2)])
    from scipy.integrate import simpson
    assert simpson(pw, x=tf) == pytest.approx(W[-1], abs=1e-8)


@pytest.mark.parametrize("chain", [CHAIN3, CHAIN3_SKEW])
def test_mass_matrix_and_bias_against_brute_force_lagrangian(chain):
    rng = np.random.default_rng(1)
    for _ in range(3):
        th = rng.uniform(-np.pi, np.pi, 3)
        thd = rng.normal(size=3)
        M = rc.mass_matrix(**chain, theta=th)
        Mb = brute_mass_matrix(chain["lengths"], chain["mu"], chain["Jc"], chain["axes"], th)
        np.testing.assert_allclose(M, Mb, rtol=0, atol=1e-12 * np.max(np.abs(M)))
        assert np.all(np.linalg.eigvalsh(M) > 0)
        T = rc.energy(**chain, theta=th, thetadot=thd)
        Tb = brute_kinetic_energy(chain["lengths"], chain["mu"], chain["Jc"], chain["axes"],
                                  th, thd)
        assert T == pytest.approx(Tb, rel=1e-13)
        c = rc.bias_forces(**chain, theta=th, thetadot=thd)
        cb = brute_bias(chain["lengths"], chain["mu"], chain["Jc"], chain["axes"], th, thd)
        np.testing.assert_allclose(c, cb, rtol=0, atol=1e-8 * np.max(np.abs(M)) * thd @ thd)
        qdd = rng.normal(size=3)
        np.testing.assert_allclose(rc.inverse_dynamics(**chain, theta=th, thetadot=thd,
                                                       thetaddot=qdd), M @ qdd + c, atol=1e-12)


def test_angular_momentum_matches_energy_gradient():
    # H . a_1 = dT/d(thetadot_1)   (momentum conjugate to the ground-hinge angle)
    th, thd = np.array([0.3, -0.7, 1.1]), np.array([0.4, 1.2, -0.8])
    a1 = np.asarray(CHAIN3_SKEW["axes"][0], float)
    a1 /= np.linalg.norm(a1)
    H = rc.angular_momentum(**CHAIN3_SKEW, theta=th, thetadot=thd)
    M = rc.mass_matrix(**CHAIN3_SKEW, theta=th)
    assert H @ a1 == pytest.approx((M @ thd)[0], rel=1e-13)


# ============================================================================ rigid tree
def _Rz(t):
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _Ry(t):
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _Rx(t):
    c, s = np.cos(t), np.sin(t)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


# hub rod on a ground z hinge; child 1 on a skew hinge, child 2 turned 120 deg
# about z at its mount, grandchild (a general rigid body with a full inertia
# tensor and an off-axis centre of mass) on child 1, turned 35 deg about (1,1,0)
_K110 = np.array([[0, 0, 1], [0, 0, -1], [-1, 1, 0]]) / np.sqrt(2)
_M3 = (np.eye(3) + np.sin(0.61) * _K110 + (1 - np.cos(0.61)) * _K110 @ _K110).T
TREE4 = dict(lengths=[0.8, 0.7, 0.6, 0.4], mu=[2.5, 1.8, 2.2, 0.0],
             Jc=[[0.03, 0.02, 0.04], [0.01, 0.02, 0.015], [0.02, 0.01, 0.03], [0, 0, 0]],
             axes=[[0, 0, 1], [0.2, 1.0, 0.3], [0.3, -0.4, 1.0], [1.0, 0.2, 0.1]],
             parent=[-1, 0, 0, 1],
             mounts=[[0, 0, 0], [0.5, 0.1, 0.0], [0.3, -0.2, 0.05], [0.7, 0, 0]],
             mount_rotations=[np.eye(3), np.eye(3), _Rz(2 * np.pi / 3).T, _M3],
             bodies=[None, None, None,
                     {"mass": 0.9, "com": [0.2, 0.05, -0.03],
                      "inertia": [[0.02, 0.003, -0.001], [0.003, 0.015, 0.002],
                                  [-0.001, 0.002, 0.01]]}])
TREE4_RELATED = np.array([[1, 1, 1, 1], [1, 1, 0, 1], [1, 0, 1, 0], [1, 1, 0, 1]], bool)


def tree_kinetic_energy(tree, theta, thetadot):
    """T = sum_i 1/2 m_i |v_ci|^2 + 1/2 w_i . Ic_i w_i from body-level kinematics
    (Q_i = Q_p M_i^T R_i, O_i = O_p + Q_p r_i), with velocities by complex-step
    differentiation of O_i + Q_i c_i and Q_i w.r.t. theta."""
    N = len(tree["lengths"])
    axes = np.asarray(tree["axes"], float)
    axes = axes / np.linalg.norm(axes, axis=1)[:, None]
    props = []                              # (m, com, inertia about com)
    for i in range(N):
        b, l, mu, J = tree["bodies"][i], tree["lengths"][i], tree["mu"][i], tree["Jc"][i]
        if b is None:
            props.append((mu * l, np.array([l / 2, 0, 0]),
                          np.diag([J[0] * l, mu * l ** 3 / 12 + J[1] * l,
                                   mu * l ** 3 / 12 + J[2] * l])))
        else:
            props.append((b["mass"], np.asarray(b["com"], float), np.asarray(b["inertia"])))

    def R(a, t):                            # complex-safe Rodrigues
        K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]], dtype=complex)
        return np.eye(3) + np.sin(t) * K + (1 - np.cos(t)) * (K @ K)

    def kin(th):                            # per body (Q_i, centre of mass)
        Q, O = [], []
        for i in range(N):
            p = tree["parent"][i]
            Qp, Op = (np.eye(3), np.zeros(3)) if p < 0 else (Q[p], O[p])
            O.append(Op + Qp @ np.asarray(tree["mounts"][i], float))
            Q.append(Qp @ np.asarray(tree["mount_rotations"][i], float).T @ R(axes[i], th[i]))
        return [(Q[i], O[i] + Q[i] @ props[i][1]) for i in range(N)]

    h = 1e-30
    base = kin(np.asarray(theta, complex))
    dQ, dC = np.zeros((N, 3, 3)), np.zeros((N, 3))
    for j in range(N):
        th = np.asarray(theta, complex).copy()
        th[j] += 1j * h
        for i, (Q, C) in enumerate(kin(th)):
            dQ[i] += Q.imag / h * thetadot[j]
            dC[i] += C.imag / h * thetadot[j]
    T = 0.0
    for i in range(N):
        Om = base[i][0].real.T @ dQ[i]      # body-axis angular-velocity tensor
        wb = np.array([Om[2, 1], Om[0, 2], Om[1, 0]])
        m, _, Ic = props[i]
        T += 0.5 * m * dC[i] @ dC[i] + 0.5 * wb @ Ic @ wb
    return T


def test_tree_in_chain_form_reproduces_chain():
    """parent = chain, explicit (l_parent, 0, 0) mounts, identity mount
    rotations and the rods given as general bodies give the chain results."""
    N = 3
    ch = CHAIN3_SKEW
    l, mu = np.asarray(ch["lengths"]), np.asarray(ch["mu"])
    tree = dict(parent=[-1, 0, 1], mounts=[[0, 0, 0], [l[0], 0, 0], [l[1], 0, 0]],
                mount_rotations=np.tile(np.eye(3), (N, 1, 1)),
                bodies=[{"mass": mu[i] * l[i], "com": [l[i] / 2, 0, 0],
                         "inertia": np.diag(np.array(ch["Jc"][i]) * l[i])
                         + mu[i] * l[i] ** 3 / 12 * np.diag([0, 1, 1])} for i in range(N)])
    rng = np.random.default_rng(5)
    for _ in range(5):
        th, thd, qdd = rng.uniform(-np.pi, np.pi, (3, N))
        M = rc.mass_matrix(**ch, theta=th)
        c = rc.bias_forces(**ch, theta=th, thetadot=thd)
        np.testing.assert_allclose(rc.mass_matrix(**ch, theta=th, **tree), M,
                                   rtol=0, atol=1e-14 * np.max(np.abs(M)))
        np.testing.assert_allclose(rc.bias_forces(**ch, theta=th, thetadot=thd, **tree), c,
                                   rtol=0, atol=1e-14 * np.max(np.abs(c)))
        # the default tree is the chain, operation for operation
        assert np.array_equal(rc.mass_matrix(**ch, theta=th, parent=[-1, 0, 1]), M)
        assert np.array_equal(rc.inverse_dynamics(**ch, theta=th, thetadot=thd, thetaddot=qdd,
                                                  parent=[-1, 0, 1]),
                              rc.inverse_dynamics(**ch, theta=th, thetadot=thd, thetaddot=qdd))
        np.testing.assert_allclose(rc.tip_positions(ch["lengths"], ch["axes"], th,
                                                    parent=tree["parent"],
                                                    mounts=tree["mounts"]),
                                   rc.tip_positions(ch["lengths"], ch["axes"], th), atol=1e-15)


def test_tree_mass_matrix_and_bias_against_body_level_lagrangian():
    N = 4
    rng = np.random.default_rng(2)
    for _ in range(3):
        th = rng.uniform(-np.pi, np.pi, N)
        thd = rng.normal(size=N)
        M = rc.mass_matrix(**TREE4, theta=th)
        Mb = polarized_hessian(lambda qd: tree_kinetic_energy(TREE4, th, qd), N)
        assert np.max(np.abs(M - Mb)) < 1e-10 * np.max(np.abs(M))      # observed ~1e-16
        assert np.all(np.linalg.eigvalsh(M) > 0)
        # coupled exactly along the branches: M_ij = 0 iff neither is an ancestor
        related = np.abs(Mb) > 1e-3 * np.max(np.abs(M))
        np.testing.assert_array_equal(related, TREE4_RELATED)
        assert np.all(M[~related] == 0) and np.all(np.abs(Mb[~related]) < 1e-14)
        T = rc.energy(**TREE4, theta=th, thetadot=thd)
        assert T == pytest.approx(tree_kinetic_energy(TREE4, th, thd), rel=1e-13)
        c = rc.bias_forces(**TREE4, theta=th, thetadot=thd)
        cb = lagrange_bias(lambda q: polarized_hessian(
            lambda qd: tree_kinetic_energy(TREE4, q, qd), N), th, thd)
        assert np.max(np.abs(c - cb)) < 1e-7 * np.max(np.abs(cb))        # FD error ~1e-10
        qdd = rng.normal(size=N)
        tau = rc.inverse_dynamics(**TREE4, theta=th, thetadot=thd, thetaddot=qdd)
        np.testing.assert_allclose(tau, M @ qdd + c, rtol=0, atol=1e-13 * np.max(np.abs(tau)))
        np.testing.assert_allclose(rc.forward_dynamics(**TREE4, theta=th, thetadot=thd, tau=tau),
                                   qdd, rtol=0, atol=1e-11)


def test_tree_conservation_and_work():
    t = np.linspace(0, 2, 21)
    th0, thd0 = [0.3, -0.6, 1.0, 0.4], [1.2, -2.0, 2.5, 3.0]
    th, thd = rc.simulate_chain(**TREE4, theta0=th0, thetadot0=thd0, torque=None, t_eval=t)
    T = rc.energy(**TREE4, theta=th, thetadot=thd)
    assert np.max(np.abs(T / T[0] - 1)) < 1e-10
    # the ground hinge (axis z through the origin) transmits no torque about z
    H = rc.angular_momentum(**TREE4, theta=th, thetadot=thd)
    assert np.max(np.abs(H[:, 2] - H[0, 2])) < 1e-10 * np.max(np.abs(H))
    assert np.ptp(H[:, 0]) > 0.1 * np.max(np.abs(H))        # x, y are not conserved
    # H_z is the momentum conjugate to theta_0: (M thetadot)_0
    assert H[9, 2] == pytest.approx((rc.mass_matrix(**TREE4, theta=th[9]) @ thd[9])[0],
                                    rel=1e-12)
    assert np.min(np.ptp(thd, axis=0)) > 0.5                 # genuinely nonlinear motion
    torque = lambda s: np.array([0.5 * np.sin(2 * s), -0.3 + 0.2 * s, 0.4 * np.cos(3 * s),
                                 0.1 * s])
    th, thd, W = rc.simulate_chain(**TREE4, theta0=th0, thetadot0=thd0, torque=torque,
                                   t_eval=t, return_work=True)
    T = rc.energy(**TREE4, theta=th, thetadot=thd)
    assert np.max(np.abs(T - T[0] - W)) < 1e-9 * max(1.0, np.max(T))
    assert np.max(np.abs(W)) > 0.1 * np.max(T)


def test_tree_symmetric_children_stay_symmetric():
    r = 0.4
    tree = dict(lengths=[0.0, 0.9, 0.9], mu=[0.0, 1.6, 1.6],
                Jc=[[0, 0, 0], [0.01, 0.02, 0.03], [0.01, 0.02, 0.03]],
                axes=[[0, 0, 1]] * 3, parent=[-1, 0, 0],
                mounts=[[0, 0, 0], [r, 0, 0], [-r, 0, 0]],
                mount_rotations=[np.eye(3), np.eye(3), _Rz(np.pi).T],
                bodies=[{"mass": 2.0, "com": [0, 0, 0],
                         "inertia": [[0.3, 0.02, 0], [0.02, 0.4, 0], [0, 0, 0.5]]}, None, None])
    t = np.linspace(0, 3, 31)
    th, thd = rc.simulate_chain(**tree, theta0=[0.3, 0.5, 0.5], thetadot0=[1.0, -2.0, -2.0],
                                torque=lambda s: np.array([np.sin(s), 0, 0]), t_eval=t)
    assert np.max(np.abs(th[:, 1] - th[:, 2])) < 1e-10
    assert np.max(np.abs(thd[:, 1] - thd[:, 2])) < 1e-10
    assert np.ptp(th[:, 1]) > 1.0 and np.ptp(th[:, 0]) > 0.5
    tips = rc.tip_positions(tree["lengths"], tree["axes"], th, parent=tree["parent"],
                            mounts=tree["mounts"], mount_rotations=tree["mount_rotations"])
    np.testing.assert_allclose(tips[:, 2], tips[:, 1] * [-1, -1, 1], atol=1e-10)
    # without the half turn the second child points the same way: no symmetry
    tree["mount_rotations"] = None
    th, _ = rc.simulate_chain(**tree, theta0=[0.3, 0.5, 0.5], thetadot0=[1.0, -2.0, -2.0],
                              torque=lambda s: np.array([np.sin(s), 0, 0]), t_eval=t)
    assert np.max(np.abs(th[:, 1] - th[:, 2])) > 0.1


def test_tree_poses_hand_computed():
    """Hub (z hinge) with child 1 on a y hinge at (l0, 0, 0), child 2 on a z
    hinge in a frame turned +90 deg about x at m2, grandchild on an x hinge at
    the far end of child 2."""
    l = [1.0, 0.6, 0.5, 0.3]
    axes = [[0, 0, 1], [0, 1, 0], [0, 0, 1], [1, 0, 0]]
    parent = [-1, 0, 0, 2]
    m1, m2 = np.array([1.0, 0, 0]), np.array([0.3, 0.2, -0.1])
    mounts = [[0, 0, 0], m1, m2, [l[2], 0, 0]]
    mrot = [np.eye(3), np.eye(3), _Rx(np.pi / 2).T, np.eye(3)]
    t0, t1, t2, t3 = th = np.array([0.7, -0.4, 1.1, 0.9])
    Q, O = rc.body_poses(l, axes, th, parent=parent, mounts=mounts, mount_rotations=mrot)
    Qref = [_Rz(t0), _Rz(t0) @ _Ry(t1), _Rz(t0) @ _Rx(np.pi / 2) @ _Rz(t2),
            _Rz(t0) @ _Rx(np.pi / 2) @ _Rz(t2) @ _Rx(t3)]
    np.testing.assert_allclose(Q, Qref, atol=1e-15)
    c0, s0, c1, s1, c2, s2 = np.cos(t0), np.sin(t0), np.cos(t1), np.sin(t1), np.cos(t2), np.sin(t2)
    O2 = np.array([0.3 * c0 - 0.2 * s0, 0.3 * s0 + 0.2 * c0, -0.1])
    x2 = np.array([c0 * c2, s0 * c2, s2])                # body-2 x axis = Rz Rx90 (c2, s2, 0)
    tips_ref = [l[0] * np.array([c0, s0, 0]),
                np.array([c0, s0, 0]) + l[1] * np.array([c0 * c1, s0 * c1, -s1]),
                O2 + l[2] * x2,
                O2 + (l[2] + l[3]) * x2]                 # x hinge: grandchild stays along x2
    np.testing.assert_allclose(O, [[0, 0, 0], [c0, s0, 0], O2, O2 + l[2] * x2], atol=1e-15)
    tips = rc.tip_positions(l, axes, th, parent=parent, mounts=mounts, mount_rotations=mrot)
    np.testing.assert_allclose(tips, tips_ref, atol=1e-15)
    # default mounts: (l_parent, 0, 0), the ground hinge at the origin
    tips = rc.tip_positions(l, axes, np.array([th, 2 * th]), parent=parent)
    for k, s in enumerate((1, 2)):
        Qs = [_Rz(s * t0), _Rz(s * t0) @ _Ry(s * t1), _Rz(s * t0) @ _Rz(s * t2)]
        tip0 = l[0] * Qs[0][:, 0]
        tip2 = tip0 + l[2] * Qs[2][:, 0]
        ref = [tip0, tip0 + l[1] * Qs[1][:, 0], tip2, tip2 + l[3] * Qs[2][:, 0]]
        np.testing.assert_allclose(tips[k], ref, atol=1e-15)


@pytest.mark.parametrize("kw, match", [
    (dict(parent=[-1, 0, 2]), r"parent\[2\] = 2"),
    (dict(parent=[0, 0, 1]), r"parent\[0\] = 0"),
    (dict(parent=[-1, 0]), "parent must be 3 integers"),
    (dict(parent=[-1, 0.5, 1]), "parent must be 3 integers"),
    (dict(mounts=[[0, 0, 0], [1, 0, 0]]), r"mounts must be a finite \(3, 3\) array"),
    (dict(mount_rotations=np.eye(3)), r"mount_rotations must be a finite \(3, 3, 3\)"),
    (dict(mount_rotations=[np.eye(3), 2 * np.eye(3), np.eye(3)]), r"mount_rotations\[1\]"),
    (dict(mount_rotations=[np.eye(3), np.diag([1, 1, -1]), np.eye(3)]), r"mount_rotations\[1\]"),
    (dict(bodies=[None, None]), "bodies must have one entry"),
    (dict(bodies=[None, {"mass": 1.0, "com": [0, 0, 0]}, None]), r"bodies\[1\] must be None"),
    (dict(bodies=[None, None, {"mass": -1.0, "com": [0, 0, 0], "inertia": np.eye(3)}]),
     r"bodies\[2\]\['mass'\]"),
    (dict(bodies=[None, None, {"mass": 1.0, "com": [0, 0], "inertia": np.eye(3)}]),
     r"bodies\[2\]\['com'\]"),
    (dict(bodies=[{"mass": 1.0, "com": [0, 0, 0], "inertia": [[1, 2, 0], [0, 1, 0], [0, 0, 1]]},
                  None, None]), r"bodies\[0\]\['inertia'\]"),
])
def test_tree_input_validation(kw, match):
    with pytest.raises(ValueError, match=match):
        rc.mass_matrix(**CHAIN3, theta=np.zeros(3), **kw)
