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
* ``A_i = C*_i A_p``, ``R_oi = R_op + A_p^T (r + u)_p(l)`` (3).

The frame speeds ``s_i = (V_oi, Omega_ri)`` are linear in the global speeds
``w`` (38, 62): ``s_i = T_i(q) w``. The sweep returns ``T_i`` and, with
``derivatives=True``, the derivatives with respect to the global
coordinates ``z = (q, pi)`` - the coordinates ``gq`` and the virtual
rotations ``pi`` of 3-axis rotations (always zero, see
:mod:`dolfmb.coupling`) - at fixed ``w``: ``Z_i = ds_i/dz``, ``dA_i/dz`` and
``dR_oi/dz``. :func:`rate_sweep` gives the time rate ``dT_i/dt`` along a
coordinate rate ``dz/dt`` (the bias term of (63)).

The global unknowns keep the layout of :func:`dolfmb.coupling.build_layout`;
bodies are indexed as in ``scene.bodies`` and ``parent[i] = i - 1`` for a
chain (body 0 sits on the base). Everything is vectorised over the columns
of ``T`` and ``Z``: a sweep costs a few small matrix products per body.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .bodies import U_X
from .coupling import Layout, Slot
from .scene import FlexibleBody, Scene

I3 = np.eye(3)


def skew(a: np.ndarray) -> np.ndarray:
    """``skew(a) b = a x b`` (5); ``a`` of shape (3,) or (3, n) -> (3, 3) or (3, 3, n)."""
    if a.ndim == 1:
        x, y, z = a
        return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]], dtype=np.result_type(a, float))
    z = np.zeros_like(a[0])
    return np.array([[z, -a[2], a[1]], [a[2], z, -a[0]], [-a[1], a[0], z]])


def revolute_dcm(axis: np.ndarray, angle: float) -> tuple[np.ndarray, np.ndarray]:
    """``C = cos I - sin skew(a) + (1 - cos) a a^T`` and ``dC/dtheta``."""
    c, s = np.cos(angle), np.sin(angle)
    K, P = skew(axis), np.outer(axis, axis)
    return c * I3 - s * K + (1 - c) * P, -s * I3 - c * K + s * P


def quaternion_dcm(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``C = R(q)^T`` of Euler parameters ``q`` (not normalised, as in the UFL) and ``dC/dq`` (3, 3, 4)."""
    q0, qv = q[0], q[1:]
    R = (q0 * q0 - qv @ qv) * I3 + 2 * np.outer(qv, qv) + 2 * q0 * skew(qv)
    dR = np.empty((3, 3, 4), dtype=np.result_type(q, float))
    dR[:, :, 0] = 2 * q0 * I3 + 2 * skew(qv)
    for k in range(3):
        e = I3[k]
        dR[:, :, k + 1] = -2 * qv[k] * I3 + 2 * (np.outer(e, qv) + np.outer(qv, e)) + 2 * q0 * skew(e)
    return R.T, dR.transpose(1, 0, 2)


@dataclass
class JointMap:
    """The joint of one body with its parent (or the ground): kind, constant data, slot."""

    kind: str  # "clamped", "revolute", "universal", "spherical", "fixed", "prescribed", "free"
    axes: np.ndarray | None = None  # (n, 3) unit axes (revolute, universal)
    constant: np.ndarray | None = None  # fixed joint: mounting DCM
    slot: Slot | None = None


@dataclass
class Topology:
    """What the sweep needs of a scene: parents, joints, tips, offsets, base data."""

    parent: np.ndarray  # (N,) parent body index, -1 for the body on the base
    joints: list[JointMap]  # per body: its joint with the parent (body 0: the base)
    tip_q: list[np.ndarray | None]  # per flexible body: gq index of (u_x, u_y, u_z, psi_x, psi_y, psi_z), -1 = absent
    tip_w: list[np.ndarray | None]  # same in gw
    length: np.ndarray  # (N,) body length (flexible) [m]
    next_hinge: list[np.ndarray | None]  # per rigid body: the offset of the next hinge [m]
    ground: np.ndarray  # base attitude (3, 3)
    position: np.ndarray  # base position (3,) [m]
    nq: int
    nw: int
    npert: int

    @property
    def nz(self) -> int:
        return self.nq + self.npert

    def pert(self, slot: Slot) -> np.ndarray:
        """Column indices in z of a slot's virtual rotations."""
        return self.nq + np.arange(slot.pert.start, slot.pert.stop)


# order of the six tip components in Topology.tip_q / tip_w: the paper's fields are
# (u_y, u_z, psi_x, psi_y, psi_z) = 0..4 and u_x = U_X
TIP_ORDER = (U_X, 0, 1, 2, 3, 4)


def topology(scene: Scene, layout: Layout) -> Topology:
    """The static data of the sweep for a chain scene (``parent[i] = i - 1``)."""
    n = len(scene.bodies)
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
    for k, joint in enumerate(scene.hinges):
        name = f"joint{k + 2}"
        joints.append(_joint_map(joint, layout.get(name) if layout.has(name) else None))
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
    return Topology(np.arange(n) - 1, joints, tip_q, tip_w, length, next_hinge, np.asarray(base.attitude, float),
                    np.asarray(base.position, float), layout.nq, layout.nw, layout.npert)


def _joint_map(joint, slot: Slot | None) -> JointMap:
    if joint.kind == "fixed":
        return JointMap("fixed", constant=joint.mounting_dcm())
    if joint.kind == "spherical":
        return JointMap("spherical", slot=slot)
    return JointMap(joint.kind, axes=np.asarray(joint.axes, dtype=float), slot=slot)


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
    records: list | None = None  # per body, what :func:`pullback` needs of the forward recursion


def _joint(top: Topology, jm: JointMap, q: np.ndarray, w: np.ndarray):
    """``C``, ``domega/dw`` (3, nw) and the partials of both in the joint's own coordinates.

    ``omega = Tw @ w``; ``partials`` is a list of ``(z index, dC/dz_k, dTw/dz_k or None)``
    over the joint's coordinates (angles, Euler parameters, virtual rotations).
    """
    Tw = np.zeros((3, top.nw), dtype=np.result_type(q, w))
    if jm.kind == "fixed":
        return jm.constant, Tw, []
    slot = jm.slot
    if jm.kind == "spherical":
        C, dCq = quaternion_dcm(q[slot.q])
        Tw[:, slot.w] = I3
        partials = [(slot.q.start + k, dCq[:, :, k], None) for k in range(4)]
        # d/dpi_k of (I - skew(pi)) C at pi = 0
        partials += [(int(z), -skew(I3[k]) @ C, None) for k, z in enumerate(top.pert(slot))]
        return C, Tw, partials
    angles = q[slot.q]
    a1 = jm.axes[0]
    C1, dC1 = revolute_dcm(a1, angles[0])
    if jm.kind == "revolute":
        Tw[:, slot.w.start] = a1
        return C1, Tw, [(slot.q.start, dC1, None)]
    a2 = jm.axes[1]  # universal: C = C2 C1, omega = C2 a1 rate1 + a2 rate2
    C2, dC2 = revolute_dcm(a2, angles[1])
    Tw[:, slot.w.start] = C2 @ a1
    Tw[:, slot.w.start + 1] = a2
    dTw = np.zeros((3, top.nw), dtype=Tw.dtype)
    dTw[:, slot.w.start] = dC2 @ a1
    return C2 @ C1, Tw, [(slot.q.start, C2 @ dC1, None), (slot.q.start + 1, dC2 @ C1, dTw)]


def _joint_derivatives(top: Topology, partials, w: np.ndarray):
    """``dC/dz`` (3, 3, nz) and ``domega/dz`` at fixed w (3, nz) from a joint's partials."""
    dtype = np.result_type(w, *(p[1] for p in partials))
    dC, dom = np.zeros((3, 3, top.nz), dtype=dtype), np.zeros((3, top.nz), dtype=dtype)
    for k, dCk, dTk in partials:
        dC[:, :, k] = dCk
        if dTk is not None:
            dom[:, k] = dTk @ w
    return dC, dom


def _joint_rates(top: Topology, partials, z_rate: np.ndarray):
    """``dC/dt`` and ``d(domega/dw)/dt`` along the coordinate rate ``z_rate``."""
    dtype = np.result_type(z_rate, *(p[1] for p in partials))
    C_rate, Tw_rate = np.zeros((3, 3), dtype=dtype), np.zeros((3, top.nw), dtype=dtype)
    for k, dCk, dTk in partials:
        C_rate += dCk * z_rate[k]
        if dTk is not None:
            Tw_rate += dTk * z_rate[k]
    return C_rate, Tw_rate


def _tip(top: Topology, p: int, q: np.ndarray, w: np.ndarray):
    """Offset ``(r + u)(l)``, tip rotation, their selection matrices, and the tip rates of parent ``p``.

    Returns ``offset`` (3,), ``psi`` (3,), ``Sq_u`` (3, nq) = d offset/dq, ``Sq_psi`` (3, nq),
    ``Sw_u`` (3, nw) = d v(l)/dw, ``Sw_psi`` (3, nw) = d Omega_e(l)/dw.
    """
    iq, iw = top.tip_q[p], top.tip_w[p]
    Sq, Sw = np.zeros((6, top.nq)), np.zeros((6, top.nw))
    for k in range(6):
        if iq[k] >= 0:
            Sq[k, iq[k]] = 1.0
            Sw[k, iw[k]] = 1.0
    values = Sq @ q
    offset = values[:3] + np.array([top.length[p], 0.0, 0.0])
    return offset, values[3:], Sq[:3], Sq[3:], Sw[:3], Sw[3:]


def sweep(top: Topology, q: np.ndarray, w: np.ndarray, prescribed: np.ndarray | None = None,
          derivatives: bool = False, q_rate: np.ndarray | None = None, w_rate: np.ndarray | None = None,
          prescribed_rate: np.ndarray | None = None) -> Frames:
    """Forward recursion (3, 7, 10, 13, 62) at coordinates ``q`` and speeds ``w``.

    ``prescribed`` is the driven base motion ``(V_o1, omega_1, C_1 (9), R_o1)``
    (18 numbers, as in :func:`dolfmb.integrate.prescribed_motion`), and
    ``prescribed_rate`` its time rate. With ``derivatives`` the z-derivatives
    ``Z``, ``dA``, ``dR`` are returned; with ``q_rate`` and ``w_rate`` the time
    rates ``T_rate`` and ``s_rate`` (63): the virtual rotations have no rate.
    """
    n, nz, nw, nq = len(top.parent), top.nz, top.nw, top.nq
    rates = q_rate is not None
    # complex inputs give complex outputs (complex-step derivatives of the sweep)
    dt = np.result_type(q, w, float, *(x for x in (prescribed, q_rate, w_rate, prescribed_rate) if x is not None))
    z_rate = np.concatenate([q_rate, np.zeros(top.npert)]) if rates else None
    A = np.empty((n, 3, 3), dtype=dt)
    R = np.empty((n, 3), dtype=dt)
    T = np.zeros((n, 6, nw), dtype=dt)
    Z = np.zeros((n, 6, nz), dtype=dt) if derivatives else None
    dA = np.zeros((n, 3, 3, nz), dtype=dt) if derivatives else None
    dR = np.zeros((n, 3, nz), dtype=dt) if derivatives else None
    T_rate = np.zeros((n, 6, nw), dtype=dt) if rates else None
    # the prescribed base's speeds are data, not a part of T w: carried apart (and their rate)
    s_extra = np.zeros((n, 6), dtype=dt)
    s_extra_rate = np.zeros((n, 6), dtype=dt)
    records = [None] * n
    for i in range(n):
        jm, p = top.joints[i], top.parent[i]
        if p < 0:
            records[i] = _base(top, jm, q, w, prescribed, prescribed_rate, z_rate, i, A, R, T, Z, dA, dR, T_rate,
                               s_extra, s_extra_rate, derivatives)
            continue
        C, Tom, partials = _joint(top, jm, q, w)
        if top.tip_q[p] is not None:
            offset, psi, Squ, Sqpsi, Swu, Swpsi = _tip(top, p, q, w)
            E = I3 - skew(psi)
        else:
            offset, E = top.next_hinge[p], I3
            Squ = Sqpsi = np.zeros((3, nq))
            Swu = Swpsi = np.zeros((3, nw))
        Cs = C @ E
        Ko = skew(offset)
        TV = T[p, :3] - Ko @ T[p, 3:] + Swu  # d/dw of V_op + Omega_rp x (r + u)(l) + v(l)
        TW = T[p, 3:] + Swpsi  # d/dw of Omega_rp + Omega_e(l)
        T[i, :3] = Cs @ TV
        T[i, 3:] = Cs @ TW + Tom
        eV = s_extra[p, :3] - Ko @ s_extra[p, 3:]
        s_extra[i, :3] = Cs @ eV
        s_extra[i, 3:] = Cs @ s_extra[p, 3:]
        A[i] = Cs @ A[p]
        R[i] = R[p] + A[p].T @ offset
        a = TV @ w + eV  # V_op + Omega_rp x (r + u)(l) + v(l)
        b = TW @ w + s_extra[p, 3:]  # Omega_rp + Omega_e(l)
        records[i] = (C, Tom, partials, E, Cs, offset, a, b)
        if derivatives:
            # dC* = dC E + C dE, dE = -skew(dpsi); psi and the offset depend on q only
            dC, dom = _joint_derivatives(top, partials, w)
            dpsi = np.zeros((3, nz))
            dpsi[:, :nq] = Sqpsi
            doff = np.zeros((3, nz))
            doff[:, :nq] = Squ
            dCs = np.einsum("ijk,jl->ilk", dC, E) - np.einsum("ij,jlk->ilk", C, skew(dpsi))
            Wp = T[p, 3:] @ w + s_extra[p, 3:]
            da = Z[p, :3] - Ko @ Z[p, 3:] + skew(Wp) @ doff  # d(V_op + Omega_rp x offset)
            Z[i, :3] = np.einsum("ijk,j->ik", dCs, a) + Cs @ da
            Z[i, 3:] = np.einsum("ijk,j->ik", dCs, b) + Cs @ Z[p, 3:] + dom
            dA[i] = np.einsum("ijk,jl->ilk", dCs, A[p]) + np.einsum("ij,jlk->ilk", Cs, dA[p])
            dR[i] = dR[p] + np.einsum("jik,j->ik", dA[p], offset) + A[p].T @ doff
        if rates:
            C_rate, Tom_rate = _joint_rates(top, partials, z_rate)
            Cs_rate = C_rate @ E - C @ skew(Sqpsi @ q_rate)
            Ko_rate = skew(Squ @ q_rate)
            TV_rate = T_rate[p, :3] - Ko_rate @ T[p, 3:] - Ko @ T_rate[p, 3:]
            T_rate[i, :3] = Cs_rate @ TV + Cs @ TV_rate
            T_rate[i, 3:] = Cs_rate @ TW + Cs @ T_rate[p, 3:] + Tom_rate
            eV_rate = s_extra_rate[p, :3] - Ko_rate @ s_extra[p, 3:] - Ko @ s_extra_rate[p, 3:]
            s_extra_rate[i, :3] = Cs_rate @ eV + Cs @ eV_rate
            s_extra_rate[i, 3:] = Cs_rate @ s_extra[p, 3:] + Cs @ s_extra_rate[p, 3:]
    s = np.einsum("nij,j->ni", T, w) + s_extra
    s_rate = None
    if rates:
        s_rate = np.einsum("nij,j->ni", T, w_rate) + np.einsum("nij,j->ni", T_rate, w) + s_extra_rate
    return Frames(A, R, s, T, Z, dA, dR, T_rate, s_rate, records)


def _base(top, jm, q, w, prescribed, prescribed_rate, z_rate, i, A, R, T, Z, dA, dR, T_rate, s_extra,
          s_extra_rate, derivatives):
    """Body-1 frame: clamped, hinged to the ground, prescribed or free (cf. coupling._base_frame).

    Returns the record :func:`pullback` needs: None (clamped, prescribed), ``(C, dC/dquat)`` (free) or
    ``(C, domega/dw, partials)`` (hinged)."""
    R[i] = top.position
    if jm.kind == "clamped":
        A[i] = top.ground
        return None
    if jm.kind == "prescribed":
        s_extra[i] = prescribed[:6]
        A[i] = prescribed[6:15].reshape(3, 3)
        R[i] = prescribed[15:18]
        if prescribed_rate is not None:
            s_extra_rate[i] = prescribed_rate[:6]
        return None
    if jm.kind == "free":
        slot = jm.slot
        qs = q[slot.q]
        C, dCq = quaternion_dcm(qs[3:7])
        A[i] = C
        R[i] = qs[:3]
        T[i, :, slot.w] = np.eye(6)
        if derivatives:
            dA[i][:, :, slot.q.start + 3:slot.q.start + 7] = dCq
            dA[i][:, :, top.pert(slot)] = -np.einsum("ijk,jl->ilk", skew(I3), C)
            dR[i][:, slot.q.start:slot.q.start + 3] = I3
        return C, dCq
    C, Tom, partials = _joint(top, jm, q, w)
    A[i] = C @ top.ground
    T[i, 3:] = Tom
    if derivatives:
        dC, dom = _joint_derivatives(top, partials, w)
        dA[i] = np.einsum("ijk,jl->ilk", dC, top.ground)
        Z[i, 3:] = dom
    if z_rate is not None:
        T_rate[i, 3:] = _joint_rates(top, partials, z_rate)[1]
    return C, Tom, partials


def pullback(top: Topology, frames: Frames, w: np.ndarray, cot_s: np.ndarray, cot_A: np.ndarray | None = None,
             cot_R: np.ndarray | None = None):
    """The backward recursion (78): vector-Jacobian products of a :func:`sweep` in O(N).

    With cotangents ``cot_s`` (N, 6) on the frame speeds ``s_i = (V_oi, Omega_ri)``
    and, optionally, ``cot_A`` (N, 3, 3) and ``cot_R`` (N, 3) on the attitudes and
    origins, returns ``(w_bar, z_bar)``:

        w_bar = sum_i T_i^T cot_s_i                                   (nw)
        z_bar = sum_i Z_i^T cot_s_i + dA_i/dz : cot_A_i + dR_i/dz . cot_R_i   (nz)

    the same numbers as contracting the sweep's ``T``, ``Z``, ``dA``, ``dR`` (which it does not
    need: ``frames`` may come from a sweep without derivatives), without forming them: the
    cotangents travel from the tips to the base as a force and a moment do through the hinges (a
    force ``a`` at the next hinge adds ``offset x a`` to the moment of the parent).
    """
    n, nz, nw = len(top.parent), top.nz, top.nw
    A, s, records = frames.A, frames.s, frames.records
    dtype = np.result_type(A, w, cot_s, float)
    Vb = np.array(cot_s[:, :3], dtype=dtype)
    Wb = np.array(cot_s[:, 3:], dtype=dtype)
    Ab = np.zeros((n, 3, 3), dtype=dtype) if cot_A is None else np.array(cot_A, dtype=dtype)
    Rb = np.zeros((n, 3), dtype=dtype) if cot_R is None else np.array(cot_R, dtype=dtype)
    w_bar = np.zeros(nw, dtype=dtype)
    z_bar = np.zeros(nz, dtype=dtype)
    for i in reversed(range(n)):  # backward: children before parents
        jm, p = top.joints[i], top.parent[i]
        if p < 0:
            _base_pullback(top, jm, w, records[i], Vb[i], Wb[i], Ab[i], Rb[i], w_bar, z_bar)
            continue
        C, Tw, partials, E, Cs, offset, a, b = records[i]
        w_bar += Tw.T @ Wb[i]  # Omega_ri = C* b + omega_i
        Cs_bar = np.outer(Wb[i], b) + np.outer(Vb[i], a) + Ab[i] @ A[p].T  # V_oi = C* a, A_i = C* A_p
        a_bar, b_bar = Cs.T @ Vb[i], Cs.T @ Wb[i]
        Ab[p] += Cs.T @ Ab[i] + np.outer(offset, Rb[i])  # R_oi = R_op + A_p^T offset
        Rb[p] += Rb[i]
        offset_bar = A[p] @ Rb[i] + np.cross(a_bar, s[p, 3:])  # a = V_op + Omega_rp x offset + v(l)
        Vb[p] += a_bar
        Wb[p] += np.cross(offset, a_bar) + b_bar  # b = Omega_rp + Omega_e(l)
        C_bar, E_bar = Cs_bar @ E.T, C.T @ Cs_bar  # C* = C E
        for k, dCk, dTk in partials:
            z_bar[k] += np.sum(C_bar * dCk)
            if dTk is not None:
                z_bar[k] += Wb[i] @ (dTk @ w)
        if top.tip_q[p] is not None:  # E = I - skew(psi): psi_bar = -vee-part of E_bar
            psi_bar = np.array([E_bar[1, 2] - E_bar[2, 1], E_bar[2, 0] - E_bar[0, 2], E_bar[0, 1] - E_bar[1, 0]])
            tip_bar = np.concatenate([offset_bar, psi_bar])
            iq, iw = top.tip_q[p], top.tip_w[p]
            present = iq >= 0
            np.add.at(z_bar, iq[present], tip_bar[present])
            np.add.at(w_bar, iw[present], np.concatenate([a_bar, b_bar])[present])
    return w_bar, z_bar


def _base_pullback(top, jm, w, record, Vb, Wb, Ab, Rb, w_bar, z_bar):
    if jm.kind in ("clamped", "prescribed"):
        return
    if jm.kind == "free":
        slot = jm.slot
        C, dCq = record
        w_bar[slot.w] += np.concatenate([Vb, Wb])
        z_bar[slot.q.start:slot.q.start + 3] += Rb
        z_bar[slot.q.start + 3:slot.q.start + 7] += np.einsum("ij,ijk->k", Ab, dCq)
        for k, z in enumerate(top.pert(slot)):  # A = (I - skew(pi)) C at pi = 0
            z_bar[z] += np.sum(Ab * (-skew(I3[k]) @ C))
        return
    C, Tw, partials = record
    w_bar += Tw.T @ Wb
    C_bar = Ab @ top.ground.T
    for k, dCk, dTk in partials:
        z_bar[k] += np.sum(C_bar * dCk)
        if dTk is not None:
            z_bar[k] += Wb @ (dTk @ w)
