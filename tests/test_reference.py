"""Self-checks of the independent reference solutions in tests/reference/.

Timoshenko: Euler-Bernoulli limit against the published roots of
1 + cos cosh = 0; exact frequencies against an independent spectral-element
(Lobatto, p = 16) eigen solve of the same weak form, including modes above the
second-spectrum cut-off; Rayleigh / EB limits against a global Legendre Galerkin
solve; slenderness limit.

Rigid chain: closed-form checks, conservation laws, work-energy theorem, and a
brute-force Lagrangian (material-point kinematics + complex-step derivatives,
numerical Hessian for M and finite-difference Christoffel terms for c).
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


def brute_mass_matrix(lengths, mu, Jc, axes, theta):
    """Numerical Hessian of T w.r.t. thetadot (polarization: exact for quadratics)."""
    N = len(lengths)
    M = np.zeros((N, N))
    E = np.eye(N)
    for j in range(N):
        for k in range(j, N):
            M[j, k] = M[k, j] = 0.5 * (
                brute_kinetic_energy(lengths, mu, Jc, axes, theta, E[j] + E[k])
                - brute_kinetic_energy(lengths, mu, Jc, axes, theta, E[j] - E[k]))
    return M


def brute_bias(lengths, mu, Jc, axes, theta, thetadot, h=2e-3):
    """c_i = sum_jk (dM_ij/dq_k - 1/2 dM_jk/dq_i) qd_j qd_k, 4th-order FD in q."""
    N = len(lengths)
    theta = np.asarray(theta, float)
    dM = np.zeros((N, N, N))
    for k in range(N):
        e = np.zeros(N)
        e[k] = h
        Mf = [brute_mass_matrix(lengths, mu, Jc, axes, theta + s * e) for s in (-2, -1, 1, 2)]
        dM[:, :, k] = (Mf[0] - 8 * Mf[1] + 8 * Mf[2] - Mf[3]) / (12 * h)
    qd = np.asarray(thetadot, float)
    return (np.einsum("ijk,j,k->i", dM, qd, qd)
            - 0.5 * np.einsum("jki,j,k->i", dM, qd, qd))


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
