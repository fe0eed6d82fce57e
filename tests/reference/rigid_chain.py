"""Independent reference solution for a tree (default: a serial chain) of rigid
bodies joined by revolute hinges (pure numpy/scipy; no gravity).

Conventions (SI units)
----------------------
* Body i (0-based index i = 0..N-1 in the arrays) has body axes x_i y_i z_i
  with origin at its hinge point O_i.  Its parent is ``parent[i]`` (default
  i - 1, the serial chain); ``parent[i] = -1`` is the inertial ground
  (always for body 0) and ``parent[i] < i`` otherwise, so the bodies are
  numbered from the root outwards (Featherstone's lambda(i) array).
* ``mounts[i]`` is O_i in the parent's body axes (inertial axes for a ground
  hinge).  Default (l_parent, 0, 0), the far end of the parent rod, and the
  origin for a ground hinge: body 0 is hinged to the ground at the origin,
  body i+1 of a chain to body i at (l_i, 0, 0).
* ``mount_rotations[i]`` = M_i (default identity) is the constant
  direction-cosine matrix of the mounted (joint) frame relative to the
  parent's axes, v_mounted = M_i v_parent.
* Hinge i has unit axis a_i (components in the mounted frame, equal to those
  in body-i axes) and angle theta_i.  The direction-cosine matrix of body i
  relative to its parent is E_i = R(a_i, theta_i)^T M_i (v_body = E_i
  v_parent), with R the active Rodrigues rotation; the inertial orientation is
  Q_i = Q_parent M_i^T R(a_i, theta_i) (v_inertial = Q_i v_body).  The
  relative angular velocity is a_i thetadot_i (body-i axes).
* By default the mass is distributed uniformly along the segment
  O_i -> (l_i, 0, 0): mass per length ``mu_i`` (kg/m) plus cross-section mass
  moments per length ``Jc_i = (Jxx, Jyy, Jzz)`` (kg m) about the centroidal
  axis.  Hence m = mu l, centre of mass (l/2, 0, 0), inertia about O_i =
  diag(Jxx l, mu l^3/3 + Jyy l, mu l^3/3 + Jzz l).  ``bodies[i]`` =
  {"mass": m (kg), "com": (3,) (m, body axes from O_i), "inertia": 3x3
  (kg m^2, about the centre of mass, body axes)} replaces the rod by a general
  rigid body (mu_i, Jc_i are then ignored; l_i still gives the far end
  (l_i, 0, 0) for ``tip_positions`` and the default mounts of its children,
  and may be 0 for a hub).
* Hinge torque tau_i acts about a_i on body i and -tau_i on its parent; it is
  the generalized force conjugate to theta_i.

Equations of motion: M(theta) thetaddot + c(theta, thetadot) = tau, with M from
the composite-rigid-body algorithm and c from the recursive Newton-Euler
algorithm in tree form (Featherstone, *Rigid Body Dynamics Algorithms*, 2008,
ch. 5-6), spatial vectors ordered [angular; linear], all in body coordinates.
Integration with ``scipy.integrate.solve_ivp`` (DOP853, rtol = atol = 1e-12 by
default).  Every public function takes the tree description as the optional
keyword arguments ``parent``, ``mounts``, ``mount_rotations`` (and, for the
mass-dependent ones, ``bodies``); without them the results are those of the
serial chain.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.integrate import solve_ivp

__all__ = [
    "rodrigues",
    "body_inertia",
    "mass_matrix",
    "bias_forces",
    "inverse_dynamics",
    "joint_wrenches",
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


def body_inertia(l, mu, Jc):
    """Uniform rod: mass (kg), centre-of-mass vector (m, from O) and 3x3 inertia
    about O (kg m^2), body axes."""
    m = mu * l
    c = np.array([l / 2.0, 0.0, 0.0])
    IO = np.diag([Jc[0] * l, mu * l ** 3 / 3.0 + Jc[1] * l, mu * l ** 3 / 3.0 + Jc[2] * l])
    return m, c, IO


def _general_inertia(i, body):
    """Mass, centre of mass and inertia about O of ``bodies[i]`` (a dict)."""
    if not isinstance(body, dict) or set(body) != {"mass", "com", "inertia"}:
        raise ValueError(f"bodies[{i}] must be None or a dict with keys 'mass', 'com', "
                         f"'inertia', got {body!r}")
    m = float(body["mass"])
    c = np.asarray(body["com"], dtype=float)
    Ic = np.asarray(body["inertia"], dtype=float)
    if not (np.isfinite(m) and m >= 0):
        raise ValueError(f"bodies[{i}]['mass'] must be finite and >= 0, got {m}")
    if c.shape != (3,) or not np.all(np.isfinite(c)):
        raise ValueError(f"bodies[{i}]['com'] must be 3 finite numbers, got {body['com']!r}")
    if (Ic.shape != (3, 3) or not np.all(np.isfinite(Ic))
            or np.max(np.abs(Ic - Ic.T)) > 1e-12 * max(1.0, np.max(np.abs(Ic)))):
        raise ValueError(f"bodies[{i}]['inertia'] must be a symmetric finite 3x3 matrix, "
                         f"got {body['inertia']!r}")
    return m, c, Ic + m * (c @ c * np.eye(3) - np.outer(c, c))


def _spatial_inertia(m, c, IO):
    """6x6 spatial inertia about O from mass, centre of mass c and inertia about O."""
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


# --------------------------------------------------------------------------- tree model
class _Tree(NamedTuple):
    lengths: np.ndarray      # (N,) m
    axes: np.ndarray         # (N, 3) unit hinge axes
    parent: np.ndarray       # (N,) int, -1 = ground
    mounts: np.ndarray       # (N, 3) O_i in parent axes, m
    mrot: np.ndarray         # (N, 3, 3) mount direction cosines M_i


def _tree(lengths, axes, parent, mounts, mount_rotations):
    """Validated kinematic description of the tree."""
    lengths = np.asarray(lengths, dtype=float).reshape(-1)
    N = lengths.size
    axes = np.broadcast_to(np.asarray(axes, dtype=float), (N, 3)).copy()
    nrm = np.linalg.norm(axes, axis=1)
    if np.any(nrm == 0):
        raise ValueError("hinge axes must be non-zero")
    axes = axes / nrm[:, None]
    if parent is None:
        par = np.arange(N) - 1
    else:
        pa = np.asarray(parent)
        if pa.shape != (N,) or not all(float(p) == int(p) for p in pa.tolist()):
            raise ValueError(f"parent must be {N} integers (one per body), got {parent!r}")
        par = pa.astype(int)
        bad = [i for i in range(N) if not -1 <= par[i] < i]
        if bad:
            i = bad[0]
            raise ValueError(f"parent[{i}] = {par[i]}: the parent of body {i} must be -1 "
                             f"(the ground) or an earlier body 0..{i - 1}")
    if mounts is None:
        mnt = np.zeros((N, 3))
        for i in range(N):
            if par[i] >= 0:
                mnt[i, 0] = lengths[par[i]]
    else:
        mnt = np.asarray(mounts, dtype=float)
        if mnt.shape != (N, 3) or not np.all(np.isfinite(mnt)):
            raise ValueError(f"mounts must be a finite ({N}, 3) array, got shape {mnt.shape}")
    if mount_rotations is None:
        mrot = np.broadcast_to(np.eye(3), (N, 3, 3))
    else:
        mrot = np.asarray(mount_rotations, dtype=float)
        if mrot.shape != (N, 3, 3) or not np.all(np.isfinite(mrot)):
            raise ValueError(f"mount_rotations must be a finite ({N}, 3, 3) array, "
                             f"got shape {mrot.shape}")
        for i in range(N):
            if (np.max(np.abs(mrot[i] @ mrot[i].T - np.eye(3))) > 1e-10
                    or np.linalg.det(mrot[i]) < 0):
                raise ValueError(f"mount_rotations[{i}] must be a proper rotation matrix "
                                 f"(orthonormal, det +1), got {mrot[i].tolist()}")
    return _Tree(lengths, axes, par, mnt, mrot)


def _inertias(tree, mu, Jc, bodies):
    """Per-body (mass, centre of mass, inertia about O), body axes."""
    N = tree.lengths.size
    mu = np.broadcast_to(np.asarray(mu, dtype=float), (N,))
    Jc = np.broadcast_to(np.asarray(Jc, dtype=float), (N, 3))
    if bodies is None:
        bodies = [None] * N
    elif len(bodies) != N:
        raise ValueError(f"bodies must have one entry (None or a dict) per body ({N}), "
                         f"got {len(bodies)}")
    return [body_inertia(tree.lengths[i], mu[i], Jc[i]) if b is None else _general_inertia(i, b)
            for i, b in enumerate(bodies)]


class _Model(NamedTuple):
    tree: _Tree
    props: list              # per body (m, c, IO)
    Iw: list                 # per body 6x6 spatial inertia about O_i
    S: list                  # per body 6-vector motion subspace


def _model(lengths, mu, Jc, axes, parent=None, mounts=None, mount_rotations=None,
           bodies=None):
    tree = _tree(lengths, axes, parent, mounts, mount_rotations)
    props = _inertias(tree, mu, Jc, bodies)
    Iw = [_spatial_inertia(*p) for p in props]
    S = [np.concatenate([a, np.zeros(3)]) for a in tree.axes]
    return _Model(tree, props, Iw, S)


def _transforms(tree, theta):
    """Parent -> body Plucker transforms X_i = X(R(a_i, theta_i)^T M_i, mount_i)."""
    return [_X(rodrigues(tree.axes[i], theta[i]).T @ tree.mrot[i], tree.mounts[i])
            for i in range(tree.lengths.size)]


# --------------------------------------------------------------------------- dynamics
def _rnea(model, theta, thetadot, thetaddot, wrenches=False):
    """Hinge torques; with ``wrenches`` the spatial forces f_i transmitted across the joints (N, 6)."""
    tree, _, Iw, S = model
    N, par = tree.lengths.size, tree.parent
    Xs = _transforms(tree, theta)
    v, a, f = [None] * N, [None] * N, [None] * N
    for i in range(N):
        vp = np.zeros(6) if par[i] < 0 else v[par[i]]
        ap = np.zeros(6) if par[i] < 0 else a[par[i]]
        vJ = S[i] * thetadot[i]
        v[i] = Xs[i] @ vp + vJ
        a[i] = Xs[i] @ ap + S[i] * thetaddot[i] + _crm(v[i]) @ vJ
        f[i] = Iw[i] @ a[i] + _crf(v[i]) @ (Iw[i] @ v[i])
    tau = np.zeros(N)
    for i in range(N - 1, -1, -1):
        tau[i] = S[i] @ f[i]
        if par[i] >= 0:
            f[par[i]] = f[par[i]] + Xs[i].T @ f[i]
    return np.array(f) if wrenches else tau


def _crba(model, theta):
    tree, _, Iw, S = model
    N, par = tree.lengths.size, tree.parent
    Xs = _transforms(tree, theta)
    Ic = [I.copy() for I in Iw]
    for i in range(N - 1, -1, -1):
        if par[i] >= 0:
            Ic[par[i]] = Ic[par[i]] + Xs[i].T @ Ic[i] @ Xs[i]
    M = np.zeros((N, N))
    for i in range(N):
        F = Ic[i] @ S[i]
        M[i, i] = S[i] @ F
        j = i
        while par[j] >= 0:
            F = Xs[j].T @ F
            j = par[j]
            M[i, j] = M[j, i] = S[j] @ F
    return M


def inverse_dynamics(lengths, mu, Jc, axes, theta, thetadot, thetaddot, *, parent=None,
                     mounts=None, mount_rotations=None, bodies=None):
    """Hinge torques tau = M thetaddot + c (recursive Newton-Euler), N m."""
    model = _model(lengths, mu, Jc, axes, parent, mounts, mount_rotations, bodies)
    return _rnea(model, np.asarray(theta, float), np.asarray(thetadot, float),
                 np.asarray(thetaddot, float))


def joint_wrenches(lengths, mu, Jc, axes, theta, thetadot, thetaddot, *, parent=None,
                   mounts=None, mount_rotations=None, bodies=None):
    """What each joint transmits (recursive Newton-Euler): (N, 6) spatial forces f_i = [moment about
    O_i; force] that the parent (the ground for body 0) exerts on body i and everything outboard of it,
    body-i axes, N m and N (Featherstone's f_i after the backward pass; tau_i = S_i . f_i)."""
    model = _model(lengths, mu, Jc, axes, parent, mounts, mount_rotations, bodies)
    return _rnea(model, np.asarray(theta, float), np.asarray(thetadot, float),
                 np.asarray(thetaddot, float), wrenches=True)


def bias_forces(lengths, mu, Jc, axes, theta, thetadot, *, parent=None, mounts=None,
                mount_rotations=None, bodies=None):
    """Coriolis/centrifugal vector c(theta, thetadot), N m."""
    model = _model(lengths, mu, Jc, axes, parent, mounts, mount_rotations, bodies)
    th = np.asarray(theta, float)
    return _rnea(model, th, np.asarray(thetadot, float), np.zeros_like(th))


def mass_matrix(lengths, mu, Jc, axes, theta, *, parent=None, mounts=None,
                mount_rotations=None, bodies=None):
    """Joint-space mass matrix M(theta) (composite-rigid-body algorithm), kg m^2."""
    model = _model(lengths, mu, Jc, axes, parent, mounts, mount_rotations, bodies)
    return _crba(model, np.asarray(theta, float))


def forward_dynamics(lengths, mu, Jc, axes, theta, thetadot, tau, *, parent=None,
                     mounts=None, mount_rotations=None, bodies=None):
    """Hinge accelerations thetaddot = M^-1 (tau - c), rad/s^2."""
    model = _model(lengths, mu, Jc, axes, parent, mounts, mount_rotations, bodies)
    th = np.asarray(theta, float)
    c = _rnea(model, th, np.asarray(thetadot, float), np.zeros_like(th))
    return np.linalg.solve(_crba(model, th), np.asarray(tau, float) - c)


def simulate_chain(lengths, mu, Jc, axes, theta0, thetadot0, torque, t_eval,
                   rtol=1e-12, atol=1e-12, method="DOP853", return_work=False, *,
                   parent=None, mounts=None, mount_rotations=None, bodies=None):
    """Integrate the chain / tree from t_eval[0] and return (theta, thetadot),
    each of shape (len(t_eval), N).  ``torque(t) -> array(N)`` (None = no
    torque).  With ``return_work=True`` also returns W(t) = int tau . thetadot
    dt, integrated along with the state."""
    model = _model(lengths, mu, Jc, axes, parent, mounts, mount_rotations, bodies)
    N = model.tree.lengths.size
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
def _poses(tree, theta):
    N, par = tree.lengths.size, tree.parent
    Qs, Os = np.zeros((N, 3, 3)), np.zeros((N, 3))
    for i in range(N):
        Qp, Op = (np.eye(3), np.zeros(3)) if par[i] < 0 else (Qs[par[i]], Os[par[i]])
        Os[i] = Op + Qp @ tree.mounts[i]
        Qs[i] = Qp @ tree.mrot[i].T @ rodrigues(tree.axes[i], theta[i])
    return Qs, Os


def body_poses(lengths, axes, theta, *, parent=None, mounts=None, mount_rotations=None):
    """Inertial orientation Q_i (body -> inertial, v_inertial = Q_i v_body) and
    hinge-point positions O_i (m, inertial) for one configuration: (N,3,3), (N,3)."""
    return _poses(_tree(lengths, axes, parent, mounts, mount_rotations),
                  np.asarray(theta, float))


def tip_positions(lengths, axes, theta, *, parent=None, mounts=None, mount_rotations=None):
    """Inertial position (m) of the far end (l_i, 0, 0) of every body.
    ``theta`` of shape (N,) -> (N, 3); shape (T, N) -> (T, N, 3).
    The chain tip is ``[..., -1, :]``."""
    tree = _tree(lengths, axes, parent, mounts, mount_rotations)
    theta = np.asarray(theta, dtype=float)

    def one(th):
        Qs, Os = _poses(tree, th)
        return Os + Qs[:, :, 0] * tree.lengths[:, None]

    if theta.ndim == 1:
        return one(theta)
    return np.array([one(th) for th in theta])


def energy(lengths, mu, Jc, axes, theta, thetadot, *, parent=None, mounts=None,
           mount_rotations=None, bodies=None):
    """Kinetic energy 1/2 thetadot^T M(theta) thetadot (J; scalar, or array over
    the first axis for (T, N) inputs)."""
    model = _model(lengths, mu, Jc, axes, parent, mounts, mount_rotations, bodies)
    theta = np.asarray(theta, float)
    thetadot = np.asarray(thetadot, float)

    def one(th, thd):
        return 0.5 * thd @ _crba(model, th) @ thd

    if theta.ndim == 1:
        return one(theta, thetadot)
    return np.array([one(a, b) for a, b in zip(theta, thetadot)])


def angular_momentum(lengths, mu, Jc, axes, theta, thetadot, *, parent=None, mounts=None,
                     mount_rotations=None, bodies=None):
    """Angular momentum about the inertial origin (kg m^2/s), inertial
    components (3,) or (T, 3).  Computed from body-level kinematics (not from M)."""
    model = _model(lengths, mu, Jc, axes, parent, mounts, mount_rotations, bodies)
    tree = model.tree
    N, par = tree.lengths.size, tree.parent
    theta = np.asarray(theta, float)
    thetadot = np.asarray(thetadot, float)

    def one(th, thd):
        Qs, Os = _poses(tree, th)
        H = np.zeros(3)
        w = np.zeros((N, 3))       # inertial angular velocity of body i
        vO = np.zeros((N, 3))      # inertial velocity of O_i
        for i in range(N):
            if par[i] >= 0:
                p = par[i]
                vO[i] = vO[p] + np.cross(w[p], Qs[p] @ tree.mounts[i])
                w[i] = w[p]
            w[i] = w[i] + Qs[i] @ tree.axes[i] * thd[i]
            m, c, IO = model.props[i]
            Q = Qs[i]
            rc = Os[i] + Q @ c                # centre of mass
            vc = vO[i] + np.cross(w[i], Q @ c)
            Ic = Q @ (IO - m * (c @ c * np.eye(3) - np.outer(c, c))) @ Q.T
            H += m * np.cross(rc, vc) + Ic @ w[i]
        return H

    if theta.ndim == 1:
        return one(theta, thetadot)
    return np.array([one(a, b) for a, b in zip(theta, thetadot)])
