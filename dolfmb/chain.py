"""The chain kinematics in numpy: forward sweep with its velocity transformation.

This is the recursion of :func:`dolfmb.coupling.chain_frames` (3, 7, 10, 13,
62) written over a parent array with plain numbers instead of UFL, together
with its derivatives, so that body forms can take each body's frame motion
as data (issue 8, DESIGN section 6). For body ``i`` with parent ``p``, joint
``C_i(theta)``, ``omega_i`` and the tip of ``p`` (flexible: tip displacement
``u(l)``, rotation ``psi(l)`` and their rates; rigid: the constant offset of
the next hinge):

* ``C*_i = C_i E_p``, ``E_p = I - skew(psi_p(l))`` (6, 7);
* ``V_oi = C*_i [V_op + Omega_rp x (r + u)_p(l) + v_p(l)]`` (10);
* ``Omega_ri = C*_i [Omega_rp + Omega_ep(l)] + omega_i`` (13);
  with exact tip frames (``model.tip_frames = "exact"``, issue 10, DESIGN section 7)
  ``E_p = exp(-skew(psi_p(l)))``, the rotation by the tip rotation vector
  (Rodrigues), and ``Omega_ep(l)`` becomes its angular velocity ``J(psi) dpsi/dt``
  with the tangent map ``J`` (:func:`tip_rotation`): the same frames to first
  order in psi, orthonormal at any psi;
* ``A_i = C*_i A_p``, ``R_oi = R_op + A_p^T (r + u)_p(l)`` (3).

The frame speeds ``s_i = (V_oi, Omega_ri)`` are linear in the global speeds
``w`` (38, 62): ``s_i = T_i(q) w``. The sweep returns ``T_i``, with a coordinate
rate and a speed rate also ``dT_i/dt`` and ``ds_i/dt`` (the bias term of (63)), and,
with ``derivatives=True``, the derivatives with respect to the global
coordinates ``z = (q, pi)`` - the coordinates ``gq`` and the virtual
rotations ``pi`` of 3-axis rotations (always zero, see
:mod:`dolfmb.coupling`) - at fixed ``w``: ``Z_i = ds_i/dz``, ``dA_i/dz`` and
``dR_oi/dz`` (explicit, O(N^2); the system uses the O(N) backward sweep
:func:`pullback` instead, and the tests check one against the other).

The global unknowns keep the layout of :func:`dolfmb.coupling.build_layout`;
bodies are indexed as in ``scene.bodies``, ``parent[i] = i - 1`` for a
chain and ``scene.parents()`` for a tree (issue 11: parents come before
their children, body 0 sits on the base; a body on a rigid parent sits at
its ``mount``, and its joint frame may be turned by ``mount_rotation``,
``C_i = C_i(theta) M_i``). Everything is vectorised over the columns
of ``T`` and ``Z``, and what a link (a body on its parent) needs of its own
joint and of its parent's tip is computed for all links at once
(:class:`_Links`: the 6 x 6 transfers ``s_i = X_i s_p + Y_i w``), so that the
recursion itself costs a few small matrix products per body, forward in the
sweep and backward in the pullback.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .bodies import U_X
from .coupling import Layout, Slot
from .scene import FlexibleBody, Scene, rotation_vector_dcm

I3 = np.eye(3)


def skew(a: np.ndarray) -> np.ndarray:
    """``skew(a) b = a x b`` (5); ``a`` of shape (3,) or (3, n) -> (3, 3) or (3, 3, n)."""
    if a.ndim == 1:
        x, y, z = a
        return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]], dtype=np.result_type(a, float))
    z = np.zeros_like(a[0])
    return np.array([[z, -a[2], a[1]], [a[2], z, -a[0]], [-a[1], a[0], z]])


# --- batch-agnostic small algebra ----------------------------------------------------
# The sweep and its pullback take inputs with leading batch axes (q of shape (..., nq)): the
# Jacobian evaluates all its complex-step columns in one call. Vectors are (..., 3), matrices
# (..., 3, 3); per-body arrays are (N, ..., components).


def hat(a: np.ndarray) -> np.ndarray:
    """``skew`` of vectors (..., 3) -> (..., 3, 3): one product with the map of (x, y, z) to the
    row-major places of +-x, +-y, +-z (each entry is one component times +-1 plus zeros: exact)."""
    if a.ndim == 1:
        return skew(a)
    return (a @ _HAT_MAP).reshape(a.shape + (3,))


_HAT_MAP = np.zeros((3, 9))
_HAT_MAP[[0, 1, 2], [7, 2, 3]], _HAT_MAP[[0, 1, 2], [5, 6, 1]] = 1.0, -1.0


def batch_shape(*shapes: tuple) -> tuple:
    """``np.broadcast_shapes`` of batch shapes, without its cost when they are all the same (one state)."""
    first = shapes[0]
    return first if all(x == first for x in shapes[1:]) else np.broadcast_shapes(*shapes)


def spread(x: np.ndarray, shape: tuple) -> np.ndarray:
    """``np.broadcast_to(x, shape)``, or ``x`` itself when it has that shape already."""
    return x if x.shape == shape else np.broadcast_to(x, shape)


def mv(M: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``M v`` over leading axes: M (..., m, n), v (..., n) -> (..., m). Where the vectors along the last
    batch axis share one matrix (M has size 1 there), they are the rows of one matrix product
    ``v M^T`` per matrix (a batch of complex-step columns, of bodies: numpy's batched matmul of single
    vectors does not use BLAS)."""
    if M.ndim == 2:
        return M @ v if v.ndim == 1 else v @ M.T
    batch = max(M.ndim - 2, v.ndim - 1)
    M_batch = (1,) * (batch - M.ndim + 2) + M.shape[:-2]
    v_batch = (1,) * (batch - v.ndim + 1) + v.shape[:-1]
    if M_batch[-1] == 1 and v_batch[-1] > 1:
        return np.matmul(v.reshape(v_batch + v.shape[-1:]), M.reshape(M_batch[:-1] + M.shape[-2:]).mT)
    return np.matmul(M, v[..., None])[..., 0]


def tr(M: np.ndarray) -> np.ndarray:
    """Transpose of the last two axes."""
    return M.mT


def outer(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., :, None] * b[..., None, :]


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a x b`` of 3-vectors (..., 3) (``np.cross`` costs several times more on one pair)."""
    c = (a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1], a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
         a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0])
    return _components(c)


def _components(c: tuple) -> np.ndarray:
    """Three arrays of one shape (...) -> their stack (..., 3) (``np.stack`` costs more on small arrays)."""
    if np.ndim(c[0]) == 0:
        return np.array(c)
    out = np.empty(c[0].shape + (3,), dtype=np.result_type(*c))
    out[..., 0], out[..., 1], out[..., 2] = c
    return out


def _scale(x) -> np.ndarray:
    """A scalar or a batch of scalars (...,) to multiply matrices (..., 3, 3) with."""
    x = np.asarray(x)
    return x if x.ndim == 0 else x[..., None, None]


def revolute_dcm(angle, K: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``C = cos I - sin skew(a) + (1 - cos) a a^T`` and ``dC/dtheta`` from ``K = skew(a)`` and
    ``P = a a^T`` (constants of a joint, or stacks of them); ``angle`` a scalar or a batch."""
    c, s = _scale(np.cos(angle)), _scale(np.sin(angle))
    return c * I3 - s * K + (1 - c) * P, -s * I3 - c * K + s * P


def _quaternion_coefficients() -> np.ndarray:
    """``Q`` (4, 4, 3, 3), symmetric in its first two axes, with ``C(q) = sum_ab q_a q_b Q_ab`` for
    ``C = R(q)^T = (q0^2 - qv.qv) I + 2 qv qv^T - 2 q0 skew(qv)``: entries 0, +-1, +-2 (exact)."""
    Q = np.zeros((4, 4, 3, 3))
    Q[0, 0] = I3
    for k in range(1, 4):
        e = I3[k - 1]
        Q[0, k] = Q[k, 0] = -skew(e)
        for m in range(1, 4):
            Q[k, m] = np.outer(e, I3[m - 1]) + np.outer(I3[m - 1], e)
        Q[k, k] -= I3
    return Q


_QUATERNION = _quaternion_coefficients()
_QUATERNION_QUADRATIC = _QUATERNION.reshape(16, 9)  # C = (q q^T) . Q, row-major
_QUATERNION_GRADIENT = 2 * np.moveaxis(_QUATERNION, 0, -1).reshape(4, 36)  # [b, (i, j, c)] = 2 Q_cb,ij


def quaternion_dcm(q: np.ndarray, derivative: bool = True):
    """``C = R(q)^T`` of Euler parameters ``q`` (..., 4) (not normalised, as in the UFL) and ``dC/dq``
    (..., 3, 3, 4); with ``derivative=False`` only C. ``C`` is quadratic in ``q``: ``dC/dq_c =
    2 sum_b Q_cb q_b`` is one product with a constant table and ``C = dC/dq q / 2`` (Euler's theorem)."""
    batch = q.shape[:-1]
    if not derivative:
        return ((q[..., :, None] * q[..., None, :]).reshape(batch + (16,)) @ _QUATERNION_QUADRATIC).reshape(batch + (3, 3))
    dC = (q @ _QUATERNION_GRADIENT).reshape(batch + (3, 3, 4))
    return 0.5 * (dC @ q[..., None, :, None])[..., 0], dC


_SKEW_E = [skew(e) for e in I3]


# --- exact tip frames: the rotation exp(-skew(psi)) of a tip rotation vector and its tangent map ---------
# Coefficients of exp(K) = I + alpha K + beta K^2 and J = I + beta K + gamma K^2 (K = skew(psi),
# theta = |psi|, s = theta^2 = psi . psi): alpha = sin(theta)/theta, beta = (1 - cos)/theta^2,
# gamma = (theta - sin)/theta^3, and the s-derivatives of beta and gamma. Below s = 1 their Taylor
# series in s (which have no cancellation); every form is analytic in s, so complex-step derivatives
# of the sweep stay exact.
_SERIES_TERMS = 14
_ALPHA = np.array([(-1) ** k / math.factorial(2 * k + 1) for k in range(_SERIES_TERMS)])
_BETA = np.array([(-1) ** k / math.factorial(2 * k + 2) for k in range(_SERIES_TERMS)])
_GAMMA = np.array([(-1) ** k / math.factorial(2 * k + 3) for k in range(_SERIES_TERMS)])
_DBETA = np.array([(k + 1) * _BETA[k + 1] for k in range(_SERIES_TERMS - 1)])
_DGAMMA = np.array([(k + 1) * _GAMMA[k + 1] for k in range(_SERIES_TERMS - 1)])


_COEFFICIENTS = np.zeros((_SERIES_TERMS, 5))  # columns: the series of alpha, beta, gamma, dbeta, dgamma
for _j, _c in enumerate((_ALPHA, _BETA, _GAMMA, _DBETA, _DGAMMA)):
    _COEFFICIENTS[:_c.size, _j] = _c


def _series(s: np.ndarray) -> tuple[np.ndarray, ...]:
    """The five series at once: the powers s^0 .. s^13 times the coefficient table (s < 1: no
    cancellation)."""
    powers = np.empty(s.shape + (_SERIES_TERMS - 1,), dtype=s.dtype)
    powers[...] = s[..., None]
    values = np.cumprod(powers, axis=-1, out=powers) @ _COEFFICIENTS[1:] + _COEFFICIENTS[0]
    return tuple(values[..., j] for j in range(_COEFFICIENTS.shape[1]))


def rotation_coefficients(s: np.ndarray) -> tuple[np.ndarray, ...]:
    """``(alpha, beta, gamma, dbeta/ds, dgamma/ds)`` at ``s = |psi|^2`` (any shape; real or complex)."""
    s = np.asarray(s, dtype=np.result_type(s, float))
    small = s.real < 1.0
    if small.all():
        return _series(s)
    series = _series(np.where(small, s, 0.0))  # no overflow in the branch that is not taken
    big = np.where(small, 4.0, s)  # no 0/0 in the branch that is not taken
    theta = np.sqrt(big)
    sin, one_minus_cos = np.sin(theta), 1.0 - np.cos(theta)
    exact = (sin / theta, one_minus_cos / big, (theta - sin) / (big * theta),
             (theta * sin - 2.0 * one_minus_cos) / (2.0 * big**2),
             (one_minus_cos * theta - 3.0 * (theta - sin)) / (2.0 * big**2 * theta))
    return tuple(np.where(small, a, b) for a, b in zip(series, exact))


@dataclass
class TipRotation:
    """The exact frame of a tip section (issue 10): ``E = exp(-skew(psi))`` and the tangent map ``J``.

    ``E`` maps components in the parent body's axes to the tip section's axes (``E = I - skew(psi)``
    to first order, the paper's (6)); the section turns, in parent axes, with the angular velocity
    ``J(psi) dpsi/dt``, ``J = I + beta K + gamma K^2`` (the left Jacobian of SO(3)); ``dE = -E
    skew(J dpsi)``. ``psi`` (..., 3) may carry batch axes.
    """

    psi: np.ndarray
    s: np.ndarray
    K: np.ndarray
    coefficients: tuple
    E: np.ndarray
    J: np.ndarray

    @classmethod
    def of(cls, psi: np.ndarray) -> "TipRotation":
        s = np.asarray((psi * psi).sum(axis=-1))
        c = rotation_coefficients(s)
        K = hat(psi)
        K2 = K @ K
        alpha, beta, gamma = (_scale(x) for x in c[:3])
        return cls(psi, s, K, c, I3 - alpha * K + beta * K2, I3 + beta * K + gamma * K2)

    def rate(self, psi_rate: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``dE/dt = -E skew(J dpsi/dt)`` and ``dJ/dt`` along the rate ``psi_rate`` (..., 3)."""
        _, beta, gamma, dbeta, dgamma = self.coefficients
        K, H = self.K, hat(psi_rate)
        sdot = 2.0 * (self.psi * psi_rate).sum(axis=-1)
        J_rate = (_scale(sdot) * (_scale(dbeta) * K + _scale(dgamma) * (K @ K)) + _scale(beta) * H
                  + _scale(gamma) * (H @ K + K @ H))
        return -self.E @ hat(mv(self.J, psi_rate)), J_rate

    def tangent_derivative(self, v: np.ndarray) -> np.ndarray:
        """``d(J(psi) v)/dpsi`` (..., 3, 3) at fixed ``v`` (..., 3)."""
        _, beta, gamma, dbeta, dgamma = self.coefficients
        psi, s = self.psi, self.s
        if v.ndim > psi.ndim:  # v has more batch axes (a sweep whose speeds alone carry a batch)
            nb = v.ndim - 2
            psi = _lift(psi, nb, 1)
            s, beta, gamma, dbeta, dgamma = (_lift(np.asarray(x), nb, 0) for x in (s, beta, gamma, dbeta, dgamma))
        pv = (psi * v).sum(axis=-1)
        tail = (np.asarray(dbeta)[..., None] * cross(psi, v)
                + np.asarray(dgamma)[..., None] * (psi * pv[..., None] - v * s[..., None]))
        return (-_scale(beta) * hat(v) + _scale(gamma) * (_scale(pv) * I3 + outer(psi, v) - 2.0 * outer(v, psi))
                + 2.0 * outer(tail, psi))

    def tangent_gradient(self, v: np.ndarray, b: np.ndarray) -> np.ndarray:
        """``(d(J(psi) v)/dpsi)^T b``, the gradient in ``psi`` of ``b . J(psi) v`` at fixed ``v`` and
        ``b`` (..., 3), without forming :meth:`tangent_derivative`: with ``J v = v + beta psi x v +
        gamma (psi (psi . v) - s v)``,

            beta v x b + gamma ((psi . b) v + (psi . v) b - 2 (v . b) psi)
            + 2 (beta' psi . (v x b) + gamma' ((psi . v)(psi . b) - s (v . b))) psi

        (primes: d/ds). Per-tip arrays with a leading axis over the tips, as in :func:`pullback`:
        ``v`` (f, ..., 3) like ``psi``, ``b`` (f, ..., 3) may carry more batch axes."""
        _, beta, gamma, dbeta, dgamma = self.coefficients
        nb = b.ndim - 2
        psi, v = _lift(self.psi, nb, 1), _lift(v, nb, 1)
        s, beta, gamma, dbeta, dgamma = (_lift(np.asarray(x), nb, 0)[..., None]
                                         for x in (self.s, beta, gamma, dbeta, dgamma))
        vb = cross(v, b)
        pv, pb = (psi * v).sum(axis=-1, keepdims=True), (psi * b).sum(axis=-1, keepdims=True)
        vdotb, pvb = (v * b).sum(axis=-1, keepdims=True), (psi * vb).sum(axis=-1, keepdims=True)
        return (beta * vb + gamma * (pb * v + pv * b - 2.0 * vdotb * psi)
                + 2.0 * (dbeta * pvb + dgamma * (pv * pb - s * vdotb)) * psi)


@dataclass
class JointMap:
    """The joint of one body with its parent (or the ground): kind, constant data, slot."""

    kind: str  # "clamped", "revolute", "universal", "spherical", "fixed", "prescribed", "free"
    axes: np.ndarray | None = None  # (n, 3) unit axes (revolute, universal)
    constant: np.ndarray | None = None  # fixed joint: the mounting DCM
    slot: Slot | None = None
    mount: np.ndarray | None = None  # the turn of the joint frame from the parent's axes (trees): C = C(theta) M


@dataclass
class Topology:
    """What the sweep needs of a scene: parents, joints, tips, offsets, base data."""

    parent: np.ndarray  # (N,) parent body index, -1 for the body on the base
    joints: list[JointMap]  # per body: its joint with the parent (body 0: the base)
    tip_q: list[np.ndarray | None]  # per flexible body: gq index of (u_x, u_y, u_z, psi_x, psi_y, psi_z), -1 = absent
    tip_w: list[np.ndarray | None]  # same in gw
    length: np.ndarray  # (N,) body length (flexible) [m]
    next_hinge: list[np.ndarray | None]  # per rigid body: the offset of the next hinge [m]
    mount: list[np.ndarray | None]  # per body on a rigid parent: its hinge in the parent's axes [m]
    tip_select: list[tuple | None]  # per flexible body: selection of its tip (Sq (6, nq), Sw (6, nw), present)
    ground: np.ndarray  # base attitude (3, 3)
    position: np.ndarray  # base position (3,) [m]
    nq: int
    nw: int
    npert: int
    exact: bool = False  # exact tip frames (model.tip_frames = "exact"), else the paper's E = I - skew(psi)

    @property
    def nz(self) -> int:
        return self.nq + self.npert

    def pert(self, slot: Slot) -> np.ndarray:
        """Column indices in z of a slot's virtual rotations."""
        return self.nq + np.arange(slot.pert.start, slot.pert.stop)


# order of the six tip components in Topology.tip_q / tip_w: the paper's fields are
# (u_y, u_z, psi_x, psi_y, psi_z) = 0..4 and u_x = U_X
TIP_ORDER = (U_X, 0, 1, 2, 3, 4)


def exact_frames_matter(scene: Scene) -> bool:
    """True when the scene asks for exact tip frames and some flexible body carries another body
    (only there do the two kinds of tip frame differ)."""
    parents = set(scene.parents()[1:])
    return scene.model.tip_frames == "exact" and any(isinstance(scene.bodies[p], FlexibleBody) for p in parents)


def topology(scene: Scene, layout: Layout) -> Topology:
    """The static data of the sweep for a scene: a chain (``parent[i] = i - 1``) or a tree."""
    joints = []
    base = scene.base
    if base.kind == "clamped":
        joints.append(JointMap("clamped"))
    elif base.kind in ("revolute", "universal", "spherical"):
        joints.append(_joint_map(base.joint, layout.get("joint1")))
    elif base.kind == "prescribed":
        joints.append(JointMap("prescribed"))
    else:
        joints.append(JointMap("free", slot=layout.get("base")))
    parent = np.array(scene.parents())
    mount = [None]
    for k, joint in enumerate(scene.hinges):
        name, body = f"joint{k + 2}", scene.bodies[k + 1]
        jm = _joint_map(joint, layout.get(name) if layout.has(name) else None)
        if any(body.mount_rotation):
            jm.mount = rotation_vector_dcm(body.mount_rotation)
        joints.append(jm)
        carrier = scene.bodies[parent[k + 1]]
        mount.append(None if isinstance(carrier, FlexibleBody) else
                     np.asarray(carrier.next_hinge if body.mount is None else body.mount, dtype=float))
    tip_q, tip_w, next_hinge = [], [], []
    for b, body in enumerate(scene.bodies):
        if isinstance(body, FlexibleBody):
            slot = layout.get(f"tip{b + 1}")
            iq, iw = -np.ones(6, dtype=int), -np.ones(6, dtype=int)
            for i, comp in enumerate(slot.components):
                pos = TIP_ORDER.index(comp)
                iq[pos], iw[pos] = slot.q.start + i, slot.w.start + i
            tip_q.append(iq)
            tip_w.append(iw)
            next_hinge.append(None)
        else:
            tip_q.append(None)
            tip_w.append(None)
            next_hinge.append(np.asarray(body.next_hinge, dtype=float))
    length = np.array([getattr(b, "length", 0.0) for b in scene.bodies])
    tip_select = []
    for iq, iw in zip(tip_q, tip_w):
        if iq is None:
            tip_select.append(None)
            continue
        Sq, Sw = np.zeros((6, layout.nq)), np.zeros((6, layout.nw))
        present = iq >= 0
        Sq[np.flatnonzero(present), iq[present]] = 1.0
        Sw[np.flatnonzero(present), iw[present]] = 1.0
        tip_select.append((Sq, Sw, present))
    return Topology(parent, joints, tip_q, tip_w, length, next_hinge, mount, tip_select,
                    np.asarray(base.attitude, float), np.asarray(base.position, float), layout.nq, layout.nw,
                    layout.npert, scene.model.tip_frames == "exact")


def _joint_map(joint, slot: Slot | None) -> JointMap:
    if joint.kind == "fixed":
        return JointMap("fixed", constant=joint.mounting_dcm())
    if joint.kind == "spherical":
        return JointMap("spherical", slot=slot)
    axes = np.asarray(joint.axes, dtype=float)
    return JointMap(joint.kind, axes=axes, slot=slot)


@dataclass
class Frames:
    """Result of a sweep: frame motion of every body, with ``T`` and (optionally) z-derivatives.

    Shapes (N bodies): ``A`` (N, 3, 3), ``R`` (N, 3), ``s`` (N, 6) = (V_o, Omega_r);
    ``T`` (N, 6, nw); ``Z`` (N, 6, nz), ``dA`` (N, 3, 3, nz), ``dR`` (N, 3, nz).
    """

    A: np.ndarray
    R: np.ndarray
    s: np.ndarray
    T: np.ndarray
    Z: np.ndarray | None = None
    dA: np.ndarray | None = None
    dR: np.ndarray | None = None
    T_rate: np.ndarray | None = None  # (N, 6, nw): dT/dt along the coordinate rate
    s_rate: np.ndarray | None = None  # (N, 6): ds/dt = T dw/dt + dT/dt w (+ the prescribed base's part)
    records: "_Forward | None" = None  # what :func:`pullback` needs of the forward recursion


# --- the joints: C(theta) and omega = Tw w, batched over joints and states ---------------------------
@dataclass
class _JointPlan:
    """Constant data of a list of joints, grouped by kind (made once per topology), and the index
    arrays of their partials: ``z`` (z index) and ``joint`` of each ``dC/dz`` in the order
    :func:`_joints` gives them, ``Tz``, ``Tjoint`` of the universal joints' ``dTw/dz``."""

    count: int
    Tw: np.ndarray  # (k, 3, nw): the constant part of domega/dw
    revolute: tuple  # (members, q index, K = skew(a), P = a a^T)
    universal: tuple  # (members, q1, q2, w1, K1, P1, K2, P2, a1)
    spherical: tuple  # (members, q indices (s, 4), virtual-rotation z indices (s, 3))
    fixed: tuple  # (members, C (f, 3, 3))
    z: np.ndarray
    joint: np.ndarray
    Tz: np.ndarray
    Tjoint: np.ndarray
    only_revolute: bool  # all joints revolute, in order: one partial each
    mount: np.ndarray | None = None  # (k, 3, 3) the joints' mounting turns M (C = C(theta) M), None: none turned
    mount_partials: np.ndarray | None = None  # (K, 3, 3) M of the joint of each partial dC/dz (plan.joint)


def _joint_plan(top: "Topology", joints: list[JointMap]) -> _JointPlan:
    k = len(joints)
    Tw = np.zeros((k, 3, top.nw))
    groups = {"revolute": [], "universal": [], "spherical": [], "fixed": []}
    for j, jm in enumerate(joints):
        groups[jm.kind].append(j)
        if jm.kind == "revolute":
            Tw[j, :, jm.slot.w.start] = jm.axes[0]
        elif jm.kind == "universal":
            Tw[j, :, jm.slot.w.start + 1] = jm.axes[1]
        elif jm.kind == "spherical":
            Tw[j, :, jm.slot.w] = I3
    rev, uni, sph, fix = (np.array(groups[kind], dtype=int) for kind in ("revolute", "universal", "spherical", "fixed"))

    def axes(members, n):
        a = np.array([joints[j].axes[n] for j in members]).reshape(-1, 3)
        return (hat(a) if a.shape[0] else np.zeros((0, 3, 3))), np.einsum("ki,kj->kij", a, a), a

    def first(members, offset):  # q (or w) index of each member's coordinate ``offset``
        return np.array([joints[j].slot.q.start + offset for j in members], dtype=int)

    K, P, _ = axes(rev, 0)
    K1, P1, a1 = axes(uni, 0)
    K2, P2, _ = axes(uni, 1)
    q_sph = np.array([np.arange(joints[j].slot.q.start, joints[j].slot.q.stop) for j in sph], dtype=int).reshape(-1, 4)
    pert = np.array([top.pert(joints[j].slot) for j in sph], dtype=int).reshape(-1, 3)
    z = np.concatenate([first(rev, 0), first(uni, 0), first(uni, 1)] + [q_sph[:, c] for c in range(4)]
                       + [pert[:, c] for c in range(3)]).astype(int)
    joint = np.concatenate([rev, uni, uni] + [sph] * 7).astype(int)
    return _JointPlan(
        k, Tw, (rev, first(rev, 0), K, P),
        (uni, first(uni, 0), first(uni, 1), np.array([joints[j].slot.w.start for j in uni], dtype=int),
         K1, P1, K2, P2, a1),
        (sph, q_sph, pert), (fix, np.array([joints[j].constant for j in fix]).reshape(-1, 3, 3)),
        z, joint, first(uni, 1), uni, bool(rev.size == k and np.all(rev == np.arange(k))), *_mounts(joints, joint))


def _mounts(joints: list[JointMap], partial_joint: np.ndarray) -> tuple:
    """The mounting turns of the joints (k, 3, 3) and of each partial's joint, or (None, None) when none is
    turned."""
    if all(jm.mount is None for jm in joints):
        return None, None
    M = np.array([I3 if jm.mount is None else jm.mount for jm in joints])
    return M, M[partial_joint]


def _move_axis(x: np.ndarray, source: int, destination: int) -> np.ndarray:
    """``np.moveaxis`` of one axis, without its argument checks (5 of its ~6 us on small arrays, and
    the sweep and its pullback move axes a few times per residual)."""
    order = list(range(x.ndim))
    order.insert(destination % x.ndim, order.pop(source % x.ndim))
    return x.transpose(order)


def _last(x: np.ndarray) -> np.ndarray:
    """Move the leading (joint or link) axis of x (k, ...) to the end: the inverse of :func:`_first`."""
    return x if x.ndim == 1 else _move_axis(x, 0, -1)


def _first(x: np.ndarray, tail: int = 0) -> np.ndarray:
    """Move the joint (or link) axis of a gather ``q[..., index]`` (..., k, *tail) to the front."""
    return x if x.ndim == 1 + tail else _move_axis(x, -1 - tail, 0)


@dataclass
class _Joints:
    """``C`` (k, ..., 3, 3) and ``domega/dw`` ``Tw`` (k, ..., 3, nw) of k joints, and their partials
    in the joints' own coordinates: ``dC/dz`` (K, ..., 3, 3) at ``plan.z`` of ``plan.joint``, and
    the universal joints' ``dTw/dz`` at ``plan.Tz`` (``Tw`` of the other kinds is constant)."""

    plan: _JointPlan
    C: np.ndarray
    Tw: np.ndarray
    dC: np.ndarray
    dTw: np.ndarray | None

    def rates(self, z_rate: np.ndarray) -> tuple[np.ndarray, np.ndarray | float]:
        """``dC/dt`` and ``dTw/dt`` along the coordinate rate ``z_rate`` (..., nz)."""
        plan = self.plan
        weighted = self.dC * _scale(_first(z_rate[..., plan.z]))
        if plan.only_revolute:
            C_rate = weighted
        else:
            C_rate = np.zeros(np.broadcast_shapes(self.C.shape, (plan.count,) + z_rate.shape[:-1] + (3, 3)),
                              dtype=np.result_type(self.C, z_rate))
            np.add.at(C_rate, plan.joint, weighted)
        if self.dTw is None:
            return C_rate, 0.0
        Tw_rate = np.zeros(C_rate.shape[:-1] + self.Tw.shape[-1:], dtype=C_rate.dtype)
        np.add.at(Tw_rate, plan.Tjoint, self.dTw * _scale(_first(z_rate[..., plan.Tz])))
        return C_rate, Tw_rate

    def derivatives(self, j: int, w: np.ndarray, nz: int) -> tuple[np.ndarray, np.ndarray]:
        """``dC/dz`` (3, 3, nz) and ``domega/dz`` at fixed w (3, nz) of joint ``j`` (one state)."""
        plan = self.plan
        dC = np.zeros((3, 3, nz), dtype=np.result_type(self.dC, w))
        dom = np.zeros((3, nz), dtype=dC.dtype)
        mine = plan.joint == j
        dC[:, :, plan.z[mine]] = _move_axis(self.dC[mine], 0, -1)
        if self.dTw is not None:
            mine = plan.Tjoint == j
            dom[:, plan.Tz[mine]] = _move_axis(self.dTw[mine] @ w, 0, -1)
        return dC, dom


def _joints(plan: _JointPlan, q: np.ndarray, dtype) -> _Joints:
    """The joints of ``plan`` at the coordinates ``q`` (..., nq), batched (revolute_dcm, quaternion_dcm)."""
    batch = q.shape[:-1]
    ones = (1,) * len(batch)

    def stack(x):  # constants (k, ...) of the joints -> (k, 1.., ...): broadcast over the batch
        return x.reshape(x.shape[:1] + ones + x.shape[1:])

    Tw, dTw = stack(plan.Tw), None
    members, qi, K, P = plan.revolute
    if plan.only_revolute:
        C, dC = revolute_dcm(_first(q[..., qi]), stack(K), stack(P))
        return _mounted(_Joints(plan, C, Tw, dC, None), stack)
    C = np.empty((plan.count,) + batch + (3, 3), dtype=dtype)
    dC = []
    if members.size:
        C[members], d = revolute_dcm(_first(q[..., qi]), stack(K), stack(P))
        dC.append(d)
    members, q1, q2, w1, K1, P1, K2, P2, a1 = plan.universal
    C2 = dC2 = C1 = dC1 = None
    if members.size:  # C = C2 C1, omega = C2 a1 rate1 + a2 rate2
        C1, dC1 = revolute_dcm(_first(q[..., q1]), stack(K1), stack(P1))
        C2, dC2 = revolute_dcm(_first(q[..., q2]), stack(K2), stack(P2))
        C[members] = C2 @ C1
        Tw = np.array(np.broadcast_to(Tw, (plan.count,) + batch + Tw.shape[-2:]), dtype=dtype)
        dTw = np.zeros((members.size,) + batch + Tw.shape[-2:], dtype=dtype)
        for u, (j, col) in enumerate(zip(members, w1)):
            Tw[j, ..., :, col] = mv(C2[u], a1[u])
            dTw[u, ..., :, col] = mv(dC2[u], a1[u])
        dC.append(C2 @ dC1)
    members_sph, qi, _ = plan.spherical
    if members.size:  # the second angles' partials come after the first ones' (plan.z)
        dC.append(dC2 @ C1)
    if members_sph.size:
        Cs, dCq = quaternion_dcm(_first(q[..., qi], 1))
        C[members_sph] = Cs
        dC += [dCq[..., k] for k in range(4)] + [-_SKEW_E[k] @ Cs for k in range(3)]  # d/dpi_k of (I - skew(pi)) C
    members, constant = plan.fixed
    if members.size:
        C[members] = stack(constant)
    dC = np.concatenate(dC) if dC else np.zeros((0,) + batch + (3, 3), dtype=dtype)
    return _mounted(_Joints(plan, C, Tw, dC, dTw), stack)


def _mounted(joints: _Joints, stack) -> _Joints:
    """The joints turned by their mounts (trees): ``C M`` and ``dC/dz M``; omega and ``Tw`` are those of
    ``C`` (M is constant: ``d(C M)/dt (C M)^T = dC/dt C^T``)."""
    M = joints.plan.mount
    if M is not None:
        joints.C = joints.C @ stack(M)
        joints.dC = joints.dC @ stack(joints.plan.mount_partials)
    return joints


# --- the links: joint and parent's tip of every body but the first --------------------------------
@dataclass
class _LinkPlan:
    """Constant data of the links (body ``i`` >= 1 on its parent ``p``), made once per topology."""

    body: np.ndarray  # (m,) the bodies 1..N-1
    parent: np.ndarray  # (m,)
    joints: _JointPlan
    flexible: np.ndarray  # link indices whose parent is flexible
    Sq: np.ndarray  # (f, 6, nq) its tip selection (u, psi) in q
    Sw: np.ndarray  # (f, 6, nw) in w
    tip_index: np.ndarray  # (f, 6): q index of each tip component (0 where absent)
    tip_w_index: np.ndarray  # (f, 6): w index of each tip component (0 where absent)
    tip_present: np.ndarray  # (f, 6): 1.0 where the component is present
    tip_length: np.ndarray  # (f, 3): (l, 0, 0)
    rigid: np.ndarray  # link indices whose parent is rigid
    rigid_offset: np.ndarray  # (r, 3): the link's hinge in the parent's axes (its mount)
    Sw_all: np.ndarray  # (m, 6, nw): the tip selection of every link (zero rows on rigid parents)
    pairs: list[tuple[int, int]]  # (body, parent) of every link as Python ints: the recursions' loops

    @property
    def all_flexible(self) -> bool:
        return self.flexible.size == self.body.size


def _link_plan(top: "Topology") -> _LinkPlan | None:
    """The links' constant data (cached on the topology); None for a single body."""
    if len(top.parent) < 2:
        return None
    plan = top.__dict__.get("_link_plan")
    if plan is None:
        body = np.arange(1, len(top.parent))
        parent = top.parent[body]
        flexible = np.array([k for k, p in enumerate(parent) if top.tip_select[p] is not None], dtype=int)
        rigid = np.array([k for k, p in enumerate(parent) if top.tip_select[p] is None], dtype=int)
        Sq = np.array([top.tip_select[parent[k]][0] for k in flexible]).reshape(-1, 6, top.nq)
        Sw = np.array([top.tip_select[parent[k]][1] for k in flexible]).reshape(-1, 6, top.nw)
        index = np.array([top.tip_q[parent[k]] for k in flexible], dtype=int).reshape(-1, 6)
        w_index = np.array([top.tip_w[parent[k]] for k in flexible], dtype=int).reshape(-1, 6)
        Sw_all = np.zeros((body.size, 6, top.nw))
        Sw_all[flexible] = Sw
        length = np.zeros((flexible.size, 3))
        length[:, 0] = top.length[parent[flexible]]
        plan = top.__dict__["_link_plan"] = _LinkPlan(
            body, parent, _joint_plan(top, [top.joints[i] for i in body]), flexible, Sq, Sw,
            np.maximum(index, 0), np.maximum(w_index, 0), (index >= 0).astype(float), length, rigid,
            np.array([top.mount[body[k]] for k in rigid]).reshape(-1, 3), Sw_all,
            list(zip(body.tolist(), parent.tolist())))
    return plan


@dataclass
class _Links:
    """Everything of the links that does not depend on the parents' motion, batched over the links
    (m, ..., ...): the joint, the parent's tip frame and the 6 x 6 transfer of the parents' speeds,

        s_i = X_i s_p + Y_i w,   X = [[C*, -C* skew(offset)], [0, C*]],   Y = [[C* S_u], [C* J S_psi + Tw]]

    (10, 13 with C* = C E), and with a coordinate rate their rates. The sweep carries ``T``, ``T_rate``
    and the driven base's speeds ``extra``, ``extra_rate`` at once, as the columns of one array per body
    ``S = [[T, extra], [T_rate, extra_rate]]`` (12, nw + 1), by one product per link ``S_i = B_i S_p + W_i``:
    ``B = [[X, 0], [X_rate, X]]``, ``W = [[Y, 0], [Y_rate, 0]]`` (without a rate the top rows alone);
    ``X`` is a view of ``B``. Without ``W`` (a sweep of the speeds alone, :func:`sweep`'s
    ``speeds_only``) the rates of the pieces of ``Y`` are kept instead: :func:`_link_speeds` gives
    ``Y w`` and ``Y_rate w + Y w_rate`` from them, :func:`speeds_pullback` the transposes."""

    plan: _LinkPlan
    joints: _Joints
    E: np.ndarray
    Cs: np.ndarray
    offset: np.ndarray
    tip: TipRotation | None  # exact frames: the flexible parents' tip rotations (f, ...)
    X: np.ndarray  # (m, ..., 6, 6), a view of B
    B: np.ndarray  # (m, ..., 12, 12) with a coordinate rate, else (m, ..., 6, 6)
    W: np.ndarray | None  # (m, ..., 12 or 6, nw + 1); None without the matrices
    Cs_rate: np.ndarray | None = None  # with a coordinate rate: dC*/dt (m, ..., 3, 3)
    J_rate: np.ndarray | None = None  # exact frames with a rate: dJ/dt of the flexible parents' tips (f, ...)
    Tw_rate: np.ndarray | float = 0.0  # d Tw/dt of the joints (universal), else 0


def _links(top: "Topology", q: np.ndarray, z_rate: np.ndarray | None, dtype, matrices: bool = True) -> _Links | None:
    """The links' joints, tip frames and transfers at ``q`` (and their rates along ``z_rate``); without
    ``matrices`` not ``W`` (``Y`` and ``Y_rate``: (m, ..., 6, nw) each), only the pieces of their products."""
    plan = _link_plan(top)
    if plan is None:
        return None
    m, batch = plan.body.size, q.shape[:-1]
    ones = (1,) * len(batch)
    joints = _joints(plan.joints, q, dtype)
    f = plan.flexible
    tip = None  # exact frames: the TipRotation of the flexible parents' tips
    if f.size:
        values = _first(q[..., plan.tip_index], 1) * plan.tip_present.reshape((-1,) + ones + (6,))  # (u, psi)(l)
        tip_offset = values[..., :3] + plan.tip_length.reshape((-1,) + ones + (3,))
        psi = values[..., 3:]
        Spsi = plan.Sw[:, 3:].reshape((-1,) + ones + (3, top.nw))
        if top.exact:
            tip = TipRotation.of(psi)
            tip_E = tip.E
            tip_JS = tip.J @ Spsi if matrices else None  # Omega_e(l) = J dpsi/dt
        else:
            tip_E, tip_JS = I3 - hat(psi), Spsi
    JS = None
    if plan.all_flexible:
        E, offset, JS = tip_E, tip_offset, tip_JS
    else:
        E = np.array(np.broadcast_to(I3, (m,) + batch + (3, 3)), dtype=dtype)
        offset = np.empty((m,) + batch + (3,), dtype=dtype)
        offset[plan.rigid] = plan.rigid_offset.reshape((-1,) + ones + (3,))
        if matrices:
            JS = np.zeros((m,) + batch + (3, top.nw), dtype=dtype)  # d Omega_e(l)/dw (the tip's rate)
        if f.size:
            E[f], offset[f] = tip_E, tip_offset
            if matrices:
                JS[f] = tip_JS
    Cs = joints.C @ E
    # the sweep's stacked transfer (:class:`_Links`): X, Y (and X_rate, Y_rate) are its blocks
    width = 6 if z_rate is None else 12
    B = np.zeros(Cs.shape[:-2] + (width, width), dtype=dtype)
    X = B[..., :6, :6]
    X[..., :3, :3] = X[..., 3:, 3:] = Cs
    K_offset = hat(offset)
    X[..., :3, 3:] = -Cs @ K_offset
    W = Su = None
    if matrices:
        W = np.zeros(Cs.shape[:-2] + (width, top.nw + 1), dtype=dtype)
        Y = W[..., :6, :-1]
        Su = plan.Sw_all[:, :3].reshape((m,) + ones + (3, top.nw))
        Y[..., :3, :] = Cs @ Su
        Y[..., 3:, :] = Cs @ JS + joints.Tw
    links = _Links(plan, joints, E, Cs, offset, tip, X, B, W)
    if z_rate is None:
        return links
    C_rate, Tw_rate = joints.rates(z_rate)
    Cs_rate = C_rate @ E
    offset_rate = np.zeros_like(offset)
    dJS = 0.0  # C* dJ/dt S_psi (exact frames)
    if f.size:
        rates = _first(z_rate[..., plan.tip_index], 1) * plan.tip_present.reshape((-1,) + ones + (6,))
        offset_rate[f] = rates[..., :3]
        if top.exact:
            E_rate, J_rate = tip.rate(rates[..., 3:])
            Cs_rate[f] += joints.C[f] @ E_rate
            links.J_rate = J_rate
            if matrices:
                dJS = np.zeros_like(JS)
                dJS[f] = J_rate @ Spsi
                dJS = Cs @ dJS
        else:
            Cs_rate[f] -= joints.C[f] @ hat(rates[..., 3:])
    links.Cs_rate, links.Tw_rate = Cs_rate, Tw_rate
    B[..., 6:, 6:] = X
    X_rate = B[..., 6:, :6]
    X_rate[..., :3, :3] = X_rate[..., 3:, 3:] = Cs_rate
    X_rate[..., :3, 3:] = -Cs_rate @ K_offset - Cs @ hat(offset_rate)
    if matrices:
        Y_rate = W[..., 6:, :-1]
        Y_rate[..., :3, :] = Cs_rate @ Su
        Y_rate[..., 3:, :] = Cs_rate @ JS + dJS + Tw_rate
    return links


def _link_inputs(plan: _LinkPlan, nq: int) -> np.ndarray:
    """(m, nq) boolean: the coordinates each link's joint and its parent's tip depend on (cached on the
    plan): a link's data (:func:`_links`) depend on these coordinates and their rates alone."""
    inputs = plan.__dict__.get("_inputs")
    if inputs is None:
        jp = plan.joints
        inputs = np.zeros((plan.body.size, nq), dtype=bool)
        partial = jp.z < nq  # the virtual rotations are not among the coordinates
        inputs[jp.joint[partial], jp.z[partial]] = True
        present = plan.tip_present > 0
        for f, k in enumerate(plan.flexible):
            inputs[k, plan.tip_index[f][present[f]]] = True
        plan.__dict__["_inputs"] = inputs
    return inputs


def _input_colours(plan: _LinkPlan, nq: int) -> np.ndarray:
    """(nq,) a colour per coordinate such that no link depends on two coordinates of one colour (greedy;
    cached on the plan): a state perturbed in all coordinates of a colour at once perturbs each link in
    one of them at most."""
    colours = plan.__dict__.get("_colours")
    if colours is None:
        inputs = _link_inputs(plan, nq)
        colours = np.full(nq, -1)
        used = []  # per colour: the links it perturbs
        for j in range(nq):
            links = inputs[:, j]
            colours[j] = next((c for c, u in enumerate(used) if not (u & links).any()), len(used))
            if colours[j] == len(used):
                used.append(np.zeros_like(links))
            used[colours[j]] |= links
        plan.__dict__["_colours"] = colours
    return colours


def _column_links(top: "Topology", q: np.ndarray, z_rate: np.ndarray | None, dtype) -> "_Links | None":
    """:func:`_links` without ``W`` of a batch of complex-step columns (B, nq): states that perturb one
    coordinate j_r each (and its rate, by the imaginary parts of q and z_rate) of one real state, as the
    Jacobian's coordinate columns do. A link's data depend on its own joint's coordinates and its parent's
    tip only (:func:`_link_inputs`), so they are computed for a few states that perturb all coordinates
    of a colour at once (:func:`_input_colours`) and taken for each column from the state of its colour
    where the link depends on j_r, else from the unperturbed one: the same numbers as the links of every
    column (O(N) links x columns made from O(N) links x colours). Other batches: :func:`_links`."""
    plan = _link_plan(top)
    if plan is None or q.ndim != 2 or not np.iscomplexobj(q) or q.shape[0] < 2:
        return _links(top, q, z_rate, dtype, matrices=False)
    nq = q.shape[-1]
    perturbed = q.imag != 0.0
    rows = np.flatnonzero(perturbed.any(axis=-1))
    j = perturbed.argmax(axis=-1)
    rate_ok = True
    if z_rate is not None:
        rate_perturbed = z_rate.imag != 0.0
        rate_ok = (not rate_perturbed[:, nq:].any() and not (rate_perturbed[:, :nq] & ~perturbed).any()
                   and np.array_equal(z_rate.real, np.broadcast_to(z_rate.real[0], z_rate.shape)))
    columns = j[rows]
    if (not rate_ok or perturbed.sum(axis=-1).max() > 1 or np.unique(columns).size != columns.size
            or not np.array_equal(q.real, np.broadcast_to(q.real[0], q.shape))):
        return _links(top, q, z_rate, dtype, matrices=False)
    colour = _input_colours(plan, nq)[columns]
    # row 0: unperturbed; two rows at least, so that what depends on the states has their axis (constants
    # keep a singleton one) even where no state is perturbed (the midpoint rule's start of the step)
    n_colours = max(int(colour.max()) + 1 if rows.size else 0, 1)
    states = np.broadcast_to(q.real[0], (n_colours + 1, nq)).astype(q.dtype)
    states[1 + colour, columns] += 1j * q.imag[rows, columns]
    rates = None
    if z_rate is not None:
        rates = np.broadcast_to(z_rate.real[0], (n_colours + 1, z_rate.shape[-1])).astype(states.dtype)
        rates[1 + colour, columns] += 1j * z_rate.imag[rows, columns]
    coloured = _links(top, states, rates, np.result_type(dtype, states), matrices=False)
    # the state of each (link, column): its colour's where the link depends on the column's coordinate
    pick = np.zeros((plan.body.size, q.shape[0]), dtype=int)
    pick[:, rows] = np.where(_link_inputs(plan, nq)[:, columns], 1 + colour, 0)

    def gather(x, link_of):  # (k, colours + 1, ...) -> (k, B, ...); constants (k, 1, ...) as they are
        if not isinstance(x, np.ndarray) or x.ndim < 2 or x.shape[1] == 1:
            return x
        return x[np.arange(x.shape[0])[:, None], pick[link_of]]

    every, jp = np.arange(plan.body.size), plan.joints
    joints = _Joints(jp, gather(coloured.joints.C, every), gather(coloured.joints.Tw, every),
                     gather(coloured.joints.dC, jp.joint),
                     None if coloured.joints.dTw is None else gather(coloured.joints.dTw, jp.universal[0]))
    tip = coloured.tip
    if tip is not None:
        f = plan.flexible
        tip = TipRotation(gather(tip.psi, f), gather(tip.s, f), gather(tip.K, f),
                          tuple(gather(c, f) for c in tip.coefficients), gather(tip.E, f), gather(tip.J, f))
    B = gather(coloured.B, every)
    links = _Links(plan, joints, gather(coloured.E, every), gather(coloured.Cs, every),
                   gather(coloured.offset, every), tip, B[..., :6, :6], B, None)
    if coloured.Cs_rate is not None:
        links.Cs_rate = gather(coloured.Cs_rate, every)
        links.J_rate = None if coloured.J_rate is None else gather(coloured.J_rate, plan.flexible)
        links.Tw_rate = gather(coloured.Tw_rate, every)
    return links


@dataclass
class _Forward:
    """What :func:`pullback` needs of a sweep: the links, the base joint (or the free base's
    ``(C, dC/dquat)``) and, per link, the parent's tip motion ``a = V_op + Omega_rp x offset + v(l)``,
    ``b = Omega_rp + Omega_e(l)`` and the tip's ``dpsi/dt`` from the speeds; for :func:`respeed` the
    driven base's speeds carried through the links and their rate (``extra``, ``extra_rate``)."""

    links: _Links
    base: object
    a: np.ndarray | None = None
    b: np.ndarray | None = None
    psi_rate: np.ndarray | None = None
    extra: np.ndarray | None = None
    extra_rate: np.ndarray | None = None
    base_T: np.ndarray | None = None  # a sweep of the speeds alone: T_1 (..., 6, nw), the base's
    base_T_rate: np.ndarray | None = None  # and its rate, or None


def _link_speeds(links: _Links, w: np.ndarray, w_rate: np.ndarray | None = None):
    """``Y_i w`` of every link (m, ..., 6) and, with ``w_rate``, also ``Y_rate_i w + Y_i w_rate``, without
    ``Y`` (:class:`_Links`): the parent's tip velocity ``v(l)`` and angular velocity ``Omega_e(l) = J
    dpsi/dt`` and the joint's ``Tw w``, turned by ``C*`` (10, 13). ``w`` and ``w_rate`` (..., nw) carry
    the links' batch."""
    plan, joints, Cs = links.plan, links.joints, links.Cs
    f = plan.flexible
    present = plan.tip_present.reshape((-1,) + (1,) * (w.ndim - 1) + (6,))

    def tip(x):  # (v, dpsi/dt)(l) of the flexible parents' tips (f, ..., 6)
        return _first(x[..., plan.tip_w_index], 1) * present

    dtype = np.result_type(Cs, w, *(() if w_rate is None else (w_rate,)))
    out = np.zeros(Cs.shape[:-2] + (6,), dtype=dtype)
    out[..., 3:] = mv(joints.Tw, w)
    if f.size:
        tip_w = tip(w)
        omega = tip_w[..., 3:] if links.tip is None else mv(links.tip.J, tip_w[..., 3:])
        out[f, ..., :3] = mv(Cs[f], tip_w[..., :3])
        out[f, ..., 3:] += mv(Cs[f], omega)
    if w_rate is None:
        return out
    rate = np.zeros_like(out)
    rate[..., 3:] = mv(joints.Tw, w_rate)
    if not np.isscalar(links.Tw_rate):
        rate[..., 3:] += mv(links.Tw_rate, w)
    if f.size:
        tip_rate, Cs_rate = tip(w_rate), links.Cs_rate[f]
        omega_rate = tip_rate[..., 3:]
        if links.tip is not None:
            omega_rate = mv(links.tip.J, omega_rate) + mv(links.J_rate, tip_w[..., 3:])
        rate[f, ..., :3] = mv(Cs_rate, tip_w[..., :3]) + mv(Cs[f], tip_rate[..., :3])
        rate[f, ..., 3:] += mv(Cs_rate, omega) + mv(Cs[f], omega_rate)
    return out, rate


def _speeds_sweep(top: "Topology", q, w, prescribed, q_rate, w_rate, prescribed_rate) -> "Frames":
    """:func:`sweep` with ``speeds_only``: the frame speeds ``s_i`` (and ``s_rate_i``) by the recursion
    of the vectors ``[s; s_rate]_i = B_i [s; s_rate]_p + [Y_i w; Y_rate_i w + Y_i w_rate]``
    (:func:`_link_speeds`), O(N) per state, instead of the matrices ``T_i`` (6, nw), O(N^2) per state:
    for many states at once (the Jacobian's complex-step columns of the coordinates). ``T`` and
    ``T_rate`` are None but for the base's (in the records); contract with :func:`speeds_pullback`."""
    n, nw = len(top.parent), top.nw
    rates = q_rate is not None
    batch = batch_shape(q.shape[:-1], w.shape[:-1], *(x.shape[:-1] for x in (q_rate, w_rate) if x is not None))
    dt = np.result_type(q, w, float, *(x for x in (prescribed, q_rate, w_rate, prescribed_rate) if x is not None))
    q, w = spread(q, batch + q.shape[-1:]), spread(w, batch + (nw,))
    z_rate = None
    if rates:
        q_rate, w_rate = spread(q_rate, batch + q_rate.shape[-1:]), spread(w_rate, batch + (nw,))
        z_rate = np.concatenate([q_rate, np.zeros(batch + (top.npert,))], axis=-1)
    A = np.empty((n,) + batch + (3, 3), dtype=dt)
    R = np.empty((n,) + batch + (3,), dtype=dt)
    S0 = np.zeros((1,) + batch + (12 if rates else 6, nw + 1), dtype=dt)  # the base's, as in sweep
    T0, extra0 = S0[..., :6, :nw], S0[..., :6, nw]
    T0_rate, extra0_rate = (S0[..., 6:, :nw], S0[..., 6:, nw]) if rates else (None, np.zeros((1,) + batch + (6,), dtype=dt))
    base = _base(top, q, prescribed, prescribed_rate, z_rate, A, R, T0, T0_rate, extra0, extra0_rate, dt)
    V = np.zeros((n,) + batch + (12 if rates else 6,), dtype=dt)
    V[0, ..., :6] = mv(T0[0], w) + extra0[0]
    if rates:
        V[0, ..., 6:] = mv(T0[0], w_rate) + mv(T0_rate[0], w) + extra0_rate[0]
    links = _column_links(top, q, z_rate, dt)
    if links is not None:
        own = _link_speeds(links, w, w_rate) if rates else _link_speeds(links, w)
        own = np.concatenate(own, axis=-1) if rates else own
        B, Cs, offset = links.B, links.Cs, links.offset
        for k, (i, p) in enumerate(links.plan.pairs):  # parents before children
            V[i] = mv(B[k], V[p]) + own[k]
            A[i] = Cs[k] @ A[p]
            R[i] = R[p] + mv(tr(A[p]), offset[k])
    record = _Forward(links, base, base_T=T0[0], base_T_rate=None if T0_rate is None else T0_rate[0])
    return _framed(top, record, A, R, V[..., :6], None, None, V[..., 6:] if rates else None, w, len(batch))


def speeds_pullback(top: "Topology", frames: "Frames", w: np.ndarray, cot_s: np.ndarray,
                    cot_rate: np.ndarray | None = None) -> np.ndarray:
    """``sum_i T_i^T cot_s_i`` (with ``cot_rate`` also ``+ T_rate_i^T cot_rate_i``) (..., nw) in O(N), for
    a sweep of the speeds alone (:func:`sweep`'s ``speeds_only``, of which ``T`` is not formed): the
    gradient in ``w`` of ``sum_i cot_s_i . s_i + cot_rate_i . s_rate_i`` at fixed ``w_rate``, by the
    transposed recursion of :func:`_speeds_sweep` (``B_i^T`` from the children to the parents), then
    each link's ``Y_i^T``, ``Y_rate_i^T`` (:func:`_link_speeds`) and the base's ``T_1^T``, ``T_rate_1^T``.
    The speeds' part of :func:`pullback` (which has no rates); cotangents (N, ..., 6)."""
    n = len(top.parent)
    forward = frames.records
    links = forward.links
    rates = cot_rate is not None
    batch = batch_shape(frames.s.shape[1:-1], cot_s.shape[1:-1], w.shape[:-1],
                        *((cot_rate.shape[1:-1],) if rates else ()))
    nb = len(batch)
    dtype = np.result_type(frames.s, w, cot_s, *((cot_rate,) if rates else ()))
    Sb = np.zeros((n,) + batch + (12 if rates else 6,), dtype=dtype)
    Sb[..., :6] = _lift(cot_s, nb, 1)
    if rates:
        Sb[..., 6:] = _lift(cot_rate, nb, 1)
    w_bar = np.zeros(batch + (top.nw,), dtype=dtype)
    if links is not None:
        plan = links.plan
        B = links.B if rates else links.X
        for k in reversed(range(plan.body.size)):  # children before parents
            i, p = plan.pairs[k]
            Sb[p] += mv(B[k].mT, Sb[i])
        body, f = plan.body, plan.flexible
        Cs, joints = links.Cs, links.joints
        Vi, Wi = Sb[body, ..., :3], Sb[body, ..., 3:6]
        a_bar, b_bar = mv(Cs.mT, Vi), mv(Cs.mT, Wi)  # on C* v(l) and on C* Omega_e(l) (and the joint's)
        w_bar += _link_sum(Wi, joints.Tw)
        omega_rate_bar = None
        if rates:
            Ui, Uw = Sb[body, ..., 6:9], Sb[body, ..., 9:]
            a_bar = a_bar + mv(links.Cs_rate.mT, Ui)
            b_bar = b_bar + mv(links.Cs_rate.mT, Uw)
            if not np.isscalar(links.Tw_rate):
                w_bar += _link_sum(Uw, links.Tw_rate)
            omega_rate_bar = mv(Cs[f].mT, Uw[f])  # on C* dOmega_e(l)/dt = C* (J_rate dpsi/dt + J d2psi/dt2)
        if f.size:
            rate_bar = b_bar[f]
            if links.tip is not None:
                rate_bar = mv(links.tip.J.mT, rate_bar)
                if rates:
                    rate_bar = rate_bar + mv(links.J_rate.mT, omega_rate_bar)
            w_bar += _link_sum(np.concatenate([a_bar[f], rate_bar], axis=-1), plan.Sw)
    w_bar += np.einsum("...ij,...i->...j", forward.base_T, Sb[0, ..., :6])
    if rates:
        w_bar += np.einsum("...ij,...i->...j", forward.base_T_rate, Sb[0, ..., 6:])
    return w_bar


def _tip(top: Topology, p: int, q: np.ndarray) -> np.ndarray:
    """The offset ``(r + u)(l)`` of flexible body ``p``'s tip (..., 3)."""
    return q @ top.tip_select[p][0][:3].T + np.array([top.length[p], 0.0, 0.0])


def sweep(top: Topology, q: np.ndarray, w: np.ndarray, prescribed: np.ndarray | None = None,
          derivatives: bool = False, q_rate: np.ndarray | None = None, w_rate: np.ndarray | None = None,
          prescribed_rate: np.ndarray | None = None, speeds_only: bool = False) -> Frames:
    """Forward recursion (3, 7, 10, 13, 62) at coordinates ``q`` and speeds ``w``.

    ``prescribed`` is the driven base motion ``(V_o1, omega_1, C_1 (9), R_o1)``
    (18 numbers, as in :func:`dolfmb.integrate.prescribed_motion`), and
    ``prescribed_rate`` its time rate. With ``derivatives`` the z-derivatives
    ``Z``, ``dA``, ``dR`` are returned; with ``q_rate`` and ``w_rate`` the time
    rates ``T_rate`` and ``s_rate`` (63): the virtual rotations have no rate.

    ``q``, ``w`` and the rates may carry leading batch axes (..., nq): then every per-body
    output is (N, ..., components) - many states in one sweep (not with ``derivatives``). When only
    the speeds carry them (``q`` and ``q_rate`` one state), what depends on the coordinates alone
    (joints, tips, ``A``, ``R``, ``T``, ``T_rate``) is computed once, real, and returned with
    singleton batch axes that broadcast against the speeds' (``s``, ``s_rate``).

    What does not depend on the parents' motion (joints, tip frames, the 6 x 6 transfers X_i and
    Y_i of :class:`_Links`) is computed for all links at once; the recursion itself is
    ``T_i = X_i T_p + Y_i``, ``A_i = C*_i A_p``, ``R_oi = R_op + A_p^T offset_i`` and their rates.

    With ``speeds_only`` not ``T`` and ``T_rate`` (None), only the speeds and their rates, in O(N) per
    state (:func:`_speeds_sweep`; not with ``derivatives``).
    """
    if speeds_only:
        if derivatives:
            raise ValueError("sweep: speeds_only=True has no derivatives")
        return _speeds_sweep(top, q, w, prescribed, q_rate, w_rate, prescribed_rate)
    n, nw = len(top.parent), top.nw
    rates = q_rate is not None
    # the coordinates' batch (joints, tips, A, R, T) and the whole batch (the speeds)
    geometry = batch_shape(q.shape[:-1], *((q_rate.shape[:-1],) if rates else ()))
    batch = batch_shape(geometry, w.shape[:-1], *((w_rate.shape[:-1],) if w_rate is not None else ()))
    if derivatives and batch:
        raise ValueError("sweep: derivatives=True takes one state, not a batch")
    # complex inputs give complex outputs (complex-step derivatives of the sweep)
    dt = np.result_type(q, float, *(x for x in (prescribed, q_rate, prescribed_rate) if x is not None))
    if q.shape[:-1] != geometry:
        q = np.broadcast_to(q, geometry + q.shape[-1:])
    z_rate = np.concatenate([spread(q_rate, geometry + q_rate.shape[-1:]),
                             np.zeros(geometry + (top.npert,))], axis=-1) if rates else None
    A = np.empty((n,) + geometry + (3, 3), dtype=dt)
    R = np.empty((n,) + geometry + (3,), dtype=dt)
    # T (and T_rate) and the prescribed base's speeds, data, not a part of T w: carried apart (and their
    # rate), as the columns of one array per body (:class:`_Links`)
    S = np.zeros((n,) + geometry + (12 if rates else 6, nw + 1), dtype=dt)
    T, extra = S[..., :6, :nw], S[..., :6, nw]
    T_rate, extra_rate = (S[..., 6:, :nw], S[..., 6:, nw]) if rates else (None, np.zeros((n,) + geometry + (6,), dtype=dt))
    base = _base(top, q, prescribed, prescribed_rate, z_rate, A, R, T, T_rate, extra, extra_rate, dt)
    links = _links(top, q, z_rate, dt)
    if links is not None:
        B, W, Cs, offset = links.B, links.W, links.Cs, links.offset
        for k, (i, p) in enumerate(links.plan.pairs):  # parents before children
            S[i] = B[k] @ S[p] + W[k]  # T, T_rate, extra, extra_rate
            A[i] = Cs[k] @ A[p]
            R[i] = R[p] + mv(tr(A[p]), offset[k])
    record = _Forward(links, base, extra=extra, extra_rate=extra_rate if rates else None)
    frames = _speeds(top, record, A, R, T, T_rate, w, w_rate)
    if derivatives:
        _derivatives(top, frames, w)
    return frames


def batch_item(frames: Frames, k: int) -> Frames:
    """State ``k`` of a sweep over one batch axis (``A``, ``R``, ``s``, ``T``; without the records, so
    not for :func:`pullback` or :func:`respeed`)."""
    return Frames(A=frames.A[:, k], R=frames.R[:, k], s=frames.s[:, k], T=frames.T[:, k])


def respeed(top: Topology, frames: Frames, w: np.ndarray, w_rate: np.ndarray | None = None) -> Frames:
    """:func:`sweep` at the coordinates (coordinate rate, driven base motion) of ``frames`` and the
    speeds ``w`` (and ``w_rate``, with a coordinate rate), which may carry batch axes: the coordinates'
    part of the sweep (joints, tips, ``A``, ``R``, ``T``, ``T_rate``) is taken from ``frames``."""
    return _speeds(top, frames.records, frames.A, frames.R, frames.T, frames.T_rate, w, w_rate)


def _speeds(top: Topology, record: _Forward, A, R, T, T_rate, w: np.ndarray, w_rate: np.ndarray | None) -> Frames:
    """The speeds' part of a sweep: ``s``, ``s_rate`` and the pullback's records from the coordinates'
    part; the coordinates' arrays get singleton axes for a batch of the speeds alone."""
    batch = batch_shape(A.shape[1:-2], w.shape[:-1], *((w_rate.shape[:-1],) if w_rate is not None else ()))
    nb = len(batch)
    A, R, T = _lift(A, nb, 2), _lift(R, nb, 1), _lift(T, nb, 2)
    s = mv(T, w) + _lift(record.extra, nb, 1)
    s_rate = None
    if T_rate is not None:
        T_rate = _lift(T_rate, nb, 2)
        s_rate = (mv(T, w_rate) + mv(T_rate, w)
                  + _lift(record.extra_rate, nb, 1))
    return _framed(top, record, A, R, s, T, T_rate, s_rate, w, nb)


def _framed(top: Topology, record: _Forward, A, R, s, T, T_rate, s_rate, w: np.ndarray, nb: int) -> Frames:
    """The :class:`Frames` of a sweep from its speeds ``s``, with the pullback's records (the parents'
    tip motion of every link, for ``nb`` batch axes)."""
    links, nw = record.links, top.nw
    a = b = psi_rate = None
    if links is not None:  # the parents' tip motion of every link, for the pullback (10, 13)
        plan = links.plan
        sp = s[plan.parent]
        tip_w = mv(plan.Sw_all.reshape((-1,) + (1,) * nb + (6, nw)), w)  # (v, dpsi/dt)(l)
        offset = _lift(links.offset, nb, 1)
        a = sp[..., :3] + cross(sp[..., 3:], offset) + tip_w[..., :3]  # V_op + Omega_rp x offset + v(l)
        b = sp[..., 3:] + tip_w[..., 3:]  # Omega_rp + Omega_e(l)
        if links.tip is not None:
            psi_rate = tip_w[plan.flexible, ..., 3:]
            b[plan.flexible] = sp[plan.flexible, ..., 3:] + mv(_lift(links.tip.J, nb, 2), psi_rate)
    return Frames(A, R, s, T, T_rate=T_rate, s_rate=s_rate,
                  records=_Forward(links, record.base, a, b, psi_rate, record.extra, record.extra_rate,
                                   record.base_T, record.base_T_rate))


def _lift(x: np.ndarray, batch: int, tail: int) -> np.ndarray:
    """A per-body or per-link array (k, [sweep batch], *tail) with singleton axes for ``batch``
    batch axes: the sweep's arrays broadcast against the cotangents' batch."""
    missing = batch + 1 + tail - x.ndim
    return x if missing == 0 else x.reshape(x.shape[:1] + (1,) * missing + x.shape[1:])


def _base(top, q, prescribed, prescribed_rate, z_rate, A, R, T, T_rate, extra, extra_rate, dtype):
    """Body-1 frame: clamped, hinged to the ground, prescribed or free (cf. coupling._base_frame).

    Returns what :func:`pullback` needs: None (clamped, prescribed), ``(C, dC/dquat)`` (free) or the
    :class:`_Joints` of the hinge."""
    jm = top.joints[0]
    R[0] = top.position
    if jm.kind == "clamped":
        A[0] = top.ground
        return None
    if jm.kind == "prescribed":  # the motion of one state, or one per state of the batch (..., 18)
        extra[0] = prescribed[..., :6]
        A[0] = prescribed[..., 6:15].reshape(prescribed.shape[:-1] + (3, 3))
        R[0] = prescribed[..., 15:18]
        if prescribed_rate is not None:
            extra_rate[0] = prescribed_rate[:6]
        return None
    if jm.kind == "free":
        slot = jm.slot
        qs = q[..., slot.q]
        C, dCq = quaternion_dcm(qs[..., 3:7])
        A[0] = C
        R[0] = qs[..., :3]
        T[0, ..., :, slot.w] = np.eye(6)
        return C, dCq
    plan = top.__dict__.get("_base_plan")
    if plan is None:
        plan = top.__dict__["_base_plan"] = _joint_plan(top, [jm])
    joint = _joints(plan, q, dtype)
    A[0] = joint.C[0] @ top.ground
    T[0, ..., 3:, :] = joint.Tw[0]
    if z_rate is not None:
        Tw_rate = joint.rates(z_rate)[1]
        if not isinstance(Tw_rate, float):
            T_rate[0, ..., 3:, :] = Tw_rate[0]
    return joint


def _derivatives(top: Topology, frames: Frames, w: np.ndarray) -> None:
    """The explicit z-derivatives ``Z``, ``dA``, ``dR`` of a sweep of one state into ``frames``
    (O(N^2) numbers; :func:`pullback` gives their contractions in O(N), and the tests check one
    against the other)."""
    n, nz, nq = len(top.parent), top.nz, top.nq
    forward, A, s = frames.records, frames.A, frames.s
    links = forward.links
    dt = A.dtype
    Z, dA, dR = np.zeros((n, 6, nz), dtype=dt), np.zeros((n, 3, 3, nz), dtype=dt), np.zeros((n, 3, nz), dtype=dt)
    jm = top.joints[0]
    if jm.kind == "free":
        C, dCq = forward.base
        slot = jm.slot
        dA[0][:, :, slot.q.start + 3:slot.q.start + 7] = dCq
        dA[0][:, :, top.pert(slot)] = -np.einsum("ijk,jl->ilk", skew(I3), C)
        dR[0][:, slot.q.start:slot.q.start + 3] = I3
    elif isinstance(forward.base, _Joints):
        dC, dom = forward.base.derivatives(0, w, nz)
        dA[0] = np.einsum("ijk,jl->ilk", dC, top.ground)
        Z[0, 3:] = dom
    if links is None:
        frames.Z, frames.dA, frames.dR = Z, dA, dR
        return
    plan = links.plan
    tips = {int(k): f for f, k in enumerate(plan.flexible)}
    tangent = None if links.tip is None else links.tip.tangent_derivative(forward.psi_rate)
    for k, (i, p) in enumerate(zip(plan.body, plan.parent)):
        C, E, Cs, offset, a, b = links.joints.C[k], links.E[k], links.Cs[k], links.offset[k], forward.a[k], forward.b[k]
        dC, dom = links.joints.derivatives(k, w, nz)
        dpsi, doff = np.zeros((3, nz)), np.zeros((3, nz))  # psi and the offset depend on q only
        db = np.zeros((3, nz))
        dCs = np.einsum("ijk,jl->ilk", dC, E)
        if k in tips:
            f = tips[k]
            dpsi[:, :nq], doff[:, :nq] = plan.Sq[f, 3:], plan.Sq[f, :3]
            if links.tip is None:  # dE = -skew(dpsi)
                dCs = dCs - np.einsum("ij,jlk->ilk", C, skew(dpsi))
            else:  # dE = -E skew(J dpsi), and b holds J(psi) dpsi/dt
                dCs = dCs - np.einsum("ij,jlk->ilk", Cs, skew(links.tip.J[f] @ dpsi))
                db = tangent[f] @ dpsi
        Ko = skew(offset)
        da = Z[p, :3] - Ko @ Z[p, 3:] + skew(s[p, 3:]) @ doff  # d(V_op + Omega_rp x offset)
        Z[i, :3] = np.einsum("ijk,j->ik", dCs, a) + Cs @ da
        Z[i, 3:] = np.einsum("ijk,j->ik", dCs, b) + Cs @ (Z[p, 3:] + db) + dom
        dA[i] = np.einsum("ijk,jl->ilk", dCs, A[p]) + np.einsum("ij,jlk->ilk", Cs, dA[p])
        dR[i] = dR[p] + np.einsum("jik,j->ik", dA[p], offset) + A[p].T @ doff
    frames.Z, frames.dA, frames.dR = Z, dA, dR


def pullback(top: Topology, frames: Frames, w: np.ndarray, cot_s: np.ndarray, cot_A: np.ndarray | None = None,
             cot_R: np.ndarray | None = None, base: bool = False, subtrees: bool = False):
    """The backward recursion (78): vector-Jacobian products of a :func:`sweep` in O(N).

    With cotangents ``cot_s`` (N, ..., 6) on the frame speeds ``s_i = (V_oi, Omega_ri)``
    and, optionally, ``cot_A`` (N, ..., 3, 3) and ``cot_R`` (N, ..., 3) on the attitudes and
    origins, returns ``(w_bar, z_bar)`` ((..., nw), (..., nz)):

        w_bar = sum_i T_i^T cot_s_i
        z_bar = sum_i Z_i^T cot_s_i + dA_i/dz : cot_A_i + dR_i/dz . cot_R_i

    (with ``base``, also the cotangent carried to the base frame's speeds ``(V_o1, Omega_r1)``: for
    the kinetic energy's speed derivatives, the system's momenta in base axes; with ``subtrees``, that of
    every body (N, ..., 6): ``cot_s`` summed over the body's subtree, each carried to the body's frame -
    for per-body wrenches (force, moment about O_i, body axes) the wrench of each subtree at its joint,
    (78)), the same numbers as
    contracting the sweep's ``T``, ``Z``, ``dA``, ``dR`` (which it does not
    need: ``frames`` may come from a sweep without derivatives), without forming them: the
    cotangents travel from the tips to the base as a force and a moment do through the hinges (a
    force ``a`` at the next hinge adds ``offset x a`` to the moment of the parent); then each link's
    share of ``w_bar`` and ``z_bar`` (its joint, its parent's tip) is taken for all links at once.
    Batch axes (...) of the sweep and of the cotangents broadcast.
    """
    n, nw, nq = len(top.parent), top.nw, top.nq
    A, s, forward = frames.A, frames.s, frames.records
    links = forward.links
    batch = batch_shape(A.shape[1:-2], cot_s.shape[1:-1], w.shape[:-1])
    nb = len(batch)
    dtype = np.result_type(A, w, cot_s, float)

    def per_body(x, tail):  # (N, [batch], *tail) -> a writable (N, *batch, *tail) copy
        return np.array(spread(_lift(x, nb, len(tail)), (n,) + batch + tail), dtype=dtype)

    Sb = per_body(cot_s, (6,))  # the cotangents of (V_o, Omega_r), carried to the parents
    # without cotangents on the attitudes and origins (no gravity, no rigid body) theirs stay zero: left out
    positions = cot_A is not None or cot_R is not None
    Ab = Rb = None
    if positions:
        Ab = np.zeros((n,) + batch + (3, 3), dtype=dtype) if cot_A is None else per_body(cot_A, (3, 3))
        Rb = np.zeros((n,) + batch + (3,), dtype=dtype) if cot_R is None else per_body(cot_R, (3,))
    w_bar = np.zeros(batch + (nw,), dtype=dtype)
    z_bar = np.zeros(batch + (top.nz,), dtype=dtype)
    if links is not None:
        plan = links.plan
        Cs, offset, X = _lift(links.Cs, nb, 2), _lift(links.offset, nb, 1), _lift(links.X, nb, 2)
        for k in reversed(range(plan.body.size)):  # children before parents
            i, p = plan.pairs[k]
            # s_i = X_i s_p + ...: (V_op, Omega_rp) get X^T of the child's (a force at the next hinge
            # adds offset x force to the parent's moment); A_i = C* A_p, R_oi = R_op + A_p^T offset
            Sb[p] += mv(X[k].mT, Sb[i])
            if positions:
                Ab[p] += Cs[k].mT @ Ab[i] + outer(offset[k], Rb[i])
                Rb[p] += Rb[i]
        # each link's own terms, with the final cotangents of its body
        body, parent = plan.body, plan.parent
        Vi, Wi = Sb[body, ..., :3], Sb[body, ..., 3:]
        joints = links.joints
        a_bar, b_bar = mv(Cs.mT, Vi), mv(Cs.mT, Wi)
        w_bar += _link_sum(Wi, joints.Tw)
        Cs_bar = outer(Wi, _lift(forward.b, nb, 1)) + outer(Vi, _lift(forward.a, nb, 1))
        if positions:
            Cs_bar = Cs_bar + Ab[body] @ tr(_lift(A[parent], nb, 2))
        C_bar = Cs_bar @ tr(_lift(links.E, nb, 2))  # C* = C E
        jp = joints.plan
        if jp.z.size:
            z_bar[..., jp.z] += _last((C_bar[jp.joint] * _lift(joints.dC, nb, 2)).sum(axis=(-2, -1)))
        if jp.Tz.size:
            z_bar[..., jp.Tz] += _last((Wi[jp.Tjoint] * mv(_lift(joints.dTw, nb, 2), w)).sum(axis=-1))
        f = plan.flexible
        if f.size:  # the flexible parents' tips: offset (r + u)(l), rotation psi(l) and their rates
            offset_bar = cross(a_bar[f], _lift(s[parent[f]][..., 3:], nb, 1))
            if positions:
                offset_bar = mv(_lift(A[parent[f]], nb, 2), Rb[body[f]]) + offset_bar
            E_bar = tr(_lift(joints.C[f], nb, 2)) @ Cs_bar[f]
            if links.tip is None:  # E = I - skew(psi): psi_bar = -vee-part of E_bar
                psi_bar, rate_bar = -_axial(E_bar), b_bar[f]
            else:  # dE = -E skew(J dpsi), and b holds J(psi) dpsi/dt
                tip = links.tip
                J = tr(_lift(tip.J, nb, 2))
                psi_bar = -mv(J, _axial(tr(_lift(tip.E, nb, 2)) @ E_bar)) + tip.tangent_gradient(forward.psi_rate, b_bar[f])
                rate_bar = mv(J, b_bar[f])
            z_bar[..., :nq] += _link_sum(np.concatenate([offset_bar, psi_bar], axis=-1), plan.Sq)
            w_bar += _link_sum(np.concatenate([a_bar[f], rate_bar], axis=-1), plan.Sw)
    Ab0, Rb0 = (Ab[0], Rb[0]) if positions else (None, None)
    _base_pullback(top, w, forward.base, Sb[0, ..., :3], Sb[0, ..., 3:], Ab0, Rb0, w_bar, z_bar, nb)
    if subtrees:
        return w_bar, z_bar, Sb
    return (w_bar, z_bar, Sb[0]) if base else (w_bar, z_bar)


def _link_sum(x: np.ndarray, S: np.ndarray) -> np.ndarray:
    """``sum_k S_k^T x_k`` over the links' (or tips') leading axis: ``x`` (k, ..., c) and ``S`` (k, [1, ...,]
    c, n) -> (..., n); one matrix product where ``S`` is the same for the whole batch (a selection or a
    joint's constant axes; ``np.einsum`` does not use BLAS here and costs ~10x more at 30 bodies)."""
    if any(d != 1 for d in S.shape[1:-2]):  # S varies over the batch (a universal joint's Tw)
        return np.einsum("k...c,k...cn->...n", x, S)
    k, c, n = S.shape[0], S.shape[-2], S.shape[-1]
    return _move_axis(x, 0, -2).reshape(x.shape[1:-1] + (k * c,)) @ S.reshape(k * c, n)


def _axial(M: np.ndarray) -> np.ndarray:
    """``v`` with ``sum(M * skew(x)) = v . x`` for every x: the axial vector of ``M - M^T`` (..., 3)."""
    return _components((M[..., 2, 1] - M[..., 1, 2], M[..., 0, 2] - M[..., 2, 0], M[..., 1, 0] - M[..., 0, 1]))


def _base_pullback(top, w, record, Vb, Wb, Ab, Rb, w_bar, z_bar, nb):
    """The base frame's share of :func:`pullback` (``Ab``, ``Rb`` None: no cotangents on A_1 and R_o1)."""
    jm = top.joints[0]
    if jm.kind in ("clamped", "prescribed"):
        return
    if jm.kind == "free":
        slot = jm.slot
        C, dCq = record
        w_bar[..., slot.w] += np.concatenate([Vb, Wb], axis=-1)
        if Ab is None:
            return
        z_bar[..., slot.q.start:slot.q.start + 3] += Rb
        z_bar[..., slot.q.start + 3:slot.q.start + 7] += np.einsum("...ij,...ijk->...k", Ab, dCq)
        for k, z in enumerate(top.pert(slot)):  # A = (I - skew(pi)) C at pi = 0
            z_bar[..., z] += np.sum(Ab * (-skew(I3[k]) @ C), axis=(-2, -1))
        return
    joint = record
    w_bar += mv(tr(joint.Tw[0]), Wb)
    jp = joint.plan
    if jp.z.size and Ab is not None:
        C_bar = Ab @ top.ground.T
        z_bar[..., jp.z] += _last((C_bar * _lift(joint.dC, nb, 2)).sum(axis=(-2, -1)))
    if jp.Tz.size:
        z_bar[..., jp.Tz] += _last((Wb * mv(_lift(joint.dTw, nb, 2), w)).sum(axis=-1))
