"""Independent reference solution for a serial chain of rigid bodies joined by
revolute hinges (pure numpy/scipy; no gravity).

Conventions (SI units)
----------------------
* Body i (i = 1..N, 0-based index i-1 in the arrays) has body axes x_i y_i z_i
  with origin at its hinge point O_i.  Body 1 is hinged to the (inertial)
  ground at the origin, body i+1 is hinged to body i at (l_i, 0, 0) in body-i
  axes.
* Mass is distributed uniformly along the segment O_i -> (l_i, 0, 0): mass per
  length ``mu_i`` (kg/m) plus cross-section mass moments per length
  ``Jc_i = (Jxx, Jyy, Jzz)`` (kg m) about the centroidal axis.  Hence
  m = mu l, first moment about O_i = (m l/2, 0, 0), inertia about O_i =
  diag(Jxx l, mu l^3/3 + Jyy l, mu l^3/3 + Jzz l).
* Hinge i has unit axis a_i (components in body-i axes, equal to those in the
  previous frame) and angle theta_i.  The direction-cosine matrix of body i
  relative to the previous frame is C_i = R(a_i, theta_i)^T
  (v_body = C_i v_prev), with R the active Rodrigues rotation.  The relative
  angular velocity is a_i thetadot_i (body-i axes).
* Hinge torque tau_i acts about a_i on body i and -tau_i on body i-1; it is the
  generalized force conjugate to theta_i.

Equations of motion: M(theta) thetaddot + c(theta, thetadot) = tau, with M from
the composite-rigid-body algorithm and c from the recursive Newton-Euler
algorithm (Featherstone, *Rigid Body Dynamics Algorithms*, 2008), spatial
vectors ordered [angular; linear], all in body coordinates.  Integration with
``scipy.integrate.solve_ivp`` (DOP853, rtol = atol = 1e-12 by default).
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

__all__ = [
    "rodrigues",
    "body_inertia",
    "mass_matrix",
    "bias_forces",
    "inverse_dynamics",
    "forward_dynamics",
    "simulate_chain",
    "energy",
    "angular_momentum",
    "body_poses",
    "tip_positions",
]


# --------------------------------------------------------------------------- basics
def _skew(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def rodrigues(a, theta):
    """Active rotation matrix R(a, theta) = I + sin K + (1 - cos) K^2 (|a| = 1)."""
    a = np.asarray(a, dtype=float)
    K = _skew(a)
    return np.eye(3) + np.sin(theta) * K + (1.0 - np.cos(theta)) * (K @ K)


def _prep(lengths, mu, Jc, axes):
    lengths = np.asarray(lengths, dtype=float).reshape(-1)
    N = lengths.size
    mu = np.broadcast_to(np.asarray(mu, dtype=float), (N,)).copy()
    Jc = np.broadcast_to(np.asarray(Jc, dtype=float), (N, 3)).copy()
    axes = np.broadcast_to(np.asarray(axes, dtype=float), (N, 3)).copy()
    nrm = np.linalg.norm(axes, axis=1)
    if np.any(nrm == 0):
        raise ValueError("hinge axes must be non-zero")
    axes = axes / nrm[:, None]
    return lengths, mu, Jc, axes


def body_inertia(l, mu, Jc):
    """Mass, first-moment vector (about O) and 3x3 inertia about O, body axes."""
    m = mu * l
    c = np.array([l / 2.0, 0.0, 0.0])
    IO = np.diag([Jc[0] * l, mu * l ** 3 / 3.0 + Jc[1] * l, mu * l ** 3 / 3.0 + Jc[2] * l])
    return m, c, IO


def _spatial_inertia(l, mu, Jc):
    m, c, IO = body_inertia(l, mu, Jc)
    cx = _skew(c)
    I6 = np.zeros((6, 6))
    I6[:3, :3] = IO
    I6[:3, 3:] = m * cx
    I6[3:, :3] = m * cx.T
    I6[3:, 3:] = m * np.eye(3)
    return I6


def _X(E, r):
    """Plucker motion transform: parent coords -> child coords, child origin at r
    (parent coords), child axes given by direction cosines E (v_child = E v_parent)."""
    X = np.zeros((6, 6))
    X[:3, :3] = E
    X[3:, 3:] = E
    X[3:, :3] = -E @ _skew(r)
    return X


def _crm(v):
    """Spatial motion cross product matrix v x."""
    w, u = v[:3], v[3:]
    M = np.zeros((6, 6))
    M[:3, :3] = _skew(w)
    M[3:, 3:] = _skew(w)
    M[3:, :3] = _skew(u)
    return M


def _crf(v):
    return -_crm(v).T


def _model(lengths, mu, Jc, axes):
    lengths, mu, Jc, axes = _prep(lengths, mu, Jc, axes)
    N = lengths.size
    Iw = [_spatial_inertia(lengths[i], mu[i], Jc[i]) for i in range(N)]
    S = [np.concatenate([axes[i], np.zeros(3)]) for i in range(N)]
    return lengths, axes, Iw, S


def _transforms(lengths, axes, theta):
    N = lengths.size
    Xs = []
    for i in range(N):
        E = rodrigues(axes[i], theta[i]).T
        r = np.zeros(3) if i == 0 else np.array([lengths[i - 1], 0.0, 0.0])
        Xs.append(_X(E, r))
    return Xs


# --------------------------------------------------------------------------- dynamics
def _rnea(model, theta, thetadot, thetaddot):
    lengths, axes, Iw, S = model
    N = lengths.size
    Xs = _transforms(lengths, axes, theta)
    v = np.zeros(6)
    a = np.zeros(6)
    f = []
    for i in range(N):
        vJ = S[i] * thetadot[i]
        v = Xs[i] @ v + vJ
        a = Xs[i] @ a + S[i] * thetaddot[i] + _crm(v) @ vJ
        f.append(Iw[i] @ a + _crf(v) @ (Iw[i] @ v))
    tau = np.zeros(N)
    for i in range(N - 1, -1, -1):
        tau[i] = S[i] @ f[i]
        if i > 0:
            f[i - 1] = f[i - 1] + Xs[i].T @ f[i]
    return tau


def inverse_dynamics(lengths, mu, Jc, axes, theta, thetadot, thetaddot):
    """Hinge torques tau = M thetaddot + c (recursive Newton-Euler)."""
    return _rnea(_model(lengths, mu, Jc, axes), np.asarray(theta, float),
                 np.asarray(thetadot, float), np.asarray(thetaddot, float))


def bias_forces(lengths, mu, Jc, axes, theta, thetadot):
    """Coriolis/centrifugal vector c(theta, thetadot)."""
    th = np.asarray(theta, float)
    return _rnea(_model(lengths, mu, Jc, axes), th, np.asarray(thetadot, float),
                 np.zeros_like(th))


def _crba(model, theta):
    lengths, axes, Iw, S = model
    N = lengths.size
    Xs = _transforms(lengths, axes, theta)
    Ic = [I.copy() for I in Iw]
    for i in range(N - 1, 0, -1):
        Ic[i - 1] = Ic[i - 1] + Xs[i].T @ Ic[i] @ Xs[i]
    M = np.zeros((N, N))
    for i in range(N):
        F = Ic[i] @ S[i]
        M[i, i] = S[i] @ F
        j = i
        while j > 0:
            F = Xs[j].T @ F
            j -= 1
            M[i, j] = M[j, i] = S[j] @ F
    return M


def mass_matrix(lengths, mu, Jc, axes, theta):
    """Joint-space mass matrix M(theta) (composite-rigid-body algorithm)."""
    return _crba(_model(lengths, mu, Jc, axes), np.asarray(theta, float))


def forward_dynamics(lengths, mu, Jc, axes, theta, thetadot, tau):
    model = _model(lengths, mu, Jc, axes)
    th = np.asarray(theta, float)
    c = _rnea(model, th, np.asarray(thetadot, float), np.zeros_like(th))
    return np.linalg.solve(_crba(model, th), np.asarray(tau, float) - c)


def simulate_chain(lengths, mu, Jc, axes, theta0, thetadot0, torque, t_eval,
                   rtol=1e-12, atol=1e-12, method="DOP853", return_work=False):
    """Integrate the chain from t_eval[0] and return (theta, thetadot), each of
    shape (len(t_eval), N).  ``torque(t) -> array(N)`` (None = no torque).
    With ``return_work=True`` also returns W(t) = int tau . thetadot dt,
    integrated along with the state."""
    model = _model(lengths, mu, Jc, axes)
    N = model[0].size
    t_eval = np.asarray(t_eval, dtype=float)
    if torque is None:
        torque = lambda t: np.zeros(N)

    def rhs(t, y):
        th, thd = y[:N], y[N:2 * N]
        tau = np.asarray(torque(t), dtype=float).reshape(N)
        c = _rnea(model, th, thd, np.zeros(N))
        thdd = np.linalg.solve(_crba(model, th), tau - c)
        return np.concatenate([thd, thdd, [tau @ thd]])

    y0 = np.concatenate([np.asarray(theta0, float).reshape(N),
                         np.asarray(thetadot0, float).reshape(N), [0.0]])
    if t_eval.size == 1 or t_eval[-1] == t_eval[0]:
        Y = np.tile(y0, (t_eval.size, 1))
    else:
        sol = solve_ivp(rhs, (t_eval[0], t_eval[-1]), y0, method=method, t_eval=t_eval,
                        rtol=rtol, atol=atol)
        if not sol.success:
            raise RuntimeError(sol.message)
        Y = sol.y.T
    out = (Y[:, :N], Y[:, N:2 * N])
    return out + (Y[:, 2 * N],) if return_work else out


# --------------------------------------------------------------------------- post-processing
def body_poses(lengths, axes, theta):
    """Inertial orientation Q_i (body -> inertial, v_inertial = Q_i v_body) and
    hinge-point positions O_i (inertial) for one configuration: (N,3,3), (N,3)."""
    lengths = np.asarray(lengths, dtype=float).reshape(-1)
    N = lengths.size
    axes = np.broadcast_to(np.asarray(axes, float), (N, 3))
    axes = axes / np.linalg.norm(axes, axis=1)[:, None]
    Q = np.eye(3)
    O = np.zeros(3)
    Qs, Os = np.zeros((N, 3, 3)), np.zeros((N, 3))
    for i in range(N):
        if i > 0:
            O = O + Q @ np.array([lengths[i - 1], 0.0, 0.0])
        Q = Q @ rodrigues(axes[i], theta[i])
        Qs[i], Os[i] = Q, O
    return Qs, Os


def tip_positions(lengths, axes, theta):
    """Inertial position of the far end (l_i, 0, 0) of every body.
    ``theta`` of shape (N,) -> (N, 3); shape (T, N) -> (T, N, 3).
    The chain tip is ``[..., -1, :]``."""
    theta = np.asarray(theta, dtype=float)
    lengths = np.asarray(lengths, dtype=float).reshape(-1)

    def one(th):
        Qs, Os = body_poses(lengths, axes, th)
        return Os + Qs[:, :, 0] * lengths[:, None]

    if theta.ndim == 1:
        return one(theta)
    return np.array([one(th) for th in theta])


def energy(lengths, mu, Jc, axes, theta, thetadot):
    """Kinetic energy 1/2 thetadot^T M(theta) thetadot (scalar, or array over
    the first axis for (T, N) inputs)."""
    model = _model(lengths, mu, Jc, axes)
    theta = np.asarray(theta, float)
    thetadot = np.asarray(thetadot, float)

    def one(th, thd):
        return 0.5 * thd @ _crba(model, th) @ thd

    if theta.ndim == 1:
        return one(theta, thetadot)
    return np.array([one(a, b) for a, b in zip(theta, thetadot)])


def angular_momentum(lengths, mu, Jc, axes, theta, thetadot):
    """Angular momentum about the inertial origin, inertial components (3,) or
    (T, 3).  Computed from body-level kinematics (not from M)."""
    lengths, mu, Jc, axes = _prep(lengths, mu, Jc, axes)
    N = lengths.size
    theta = np.asarray(theta, float)
    thetadot = np.asarray(thetadot, float)

    def one(th, thd):
        Qs, Os = body_poses(lengths, axes, th)
        H = np.zeros(3)
        w = np.zeros(3)       # inertial angular velocity of current body
        vO = np.zeros(3)      # inertial velocity of O_i
        for i in range(N):
            if i > 0:
                vO = vO + np.cross(w, Qs[i - 1] @ np.array([lengths[i - 1], 0, 0]))
            w = w + Qs[i] @ axes[i] * thd[i]
            m, c, IO = body_inertia(lengths[i], mu[i], Jc[i])
            Q = Qs[i]
            rc = Os[i] + Q @ c                # centre of mass
            vc = vO + np.cross(w, Q @ c)
            Ic = Q @ (IO - m * (c @ c * np.eye(3) - np.outer(c, c))) @ Q.T
            H += m * np.cross(rc, vc) + Ic @ w
        return H

    if theta.ndim == 1:
        return one(theta, thetadot)
    return np.array([one(a, b) for a, b in zip(theta, thetadot)])
