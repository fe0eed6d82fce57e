"""Global unknowns and the chain kinematics (paper Sec. II, Eqs. 1-13, 62).

The global unknowns live in two real-space functions: the coordinates
``gq`` (base position R_o1 and Euler parameters, hinge angles or Euler
parameters, tip displacements and rotations of the flexible bodies) and the
speeds ``gw`` (the quasi-velocities w = (V_o1, omega_1, ..., omega_N) of (38),
hinge angle rates for 1- and 2-axis hinges, tip rates). A third real
function ``gp`` holds the prescribed base motion (V_o1, omega_1, C_1, R_o1)
when the base is driven, and ``pert`` holds virtual rotations, always zero,
that define the derivative of the Lagrangian with respect to a 3-axis
rotation at fixed quasi-velocities: ``C -> (I - skew(pi)) C`` gives
``dL/dpi = D^{-T} dL/dtheta`` of (53, 55) without any angle parameters.

:func:`chain_frames` runs the forward recursion (3, 7, 10, 13): for each body
the direction cosines relative to inertial axes, the position of its origin,
the velocity V_oi and the angular velocity Omega_ri in its own axes, all as
UFL expressions of the globals.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import ufl

from . import rotations as rot
from .bodies import FIELD_NAMES, U_X, field_count
from .scene import FlexibleBody, Joint, RigidBody, Scene, rotation_vector_dcm


@dataclass
class Slot:
    """A named range of components in ``gq`` and ``gw`` (and ``pert``)."""

    name: str
    kind: str  # "base-free", "hinge", "spherical", "tip"
    q: slice
    w: slice
    pert: slice | None = None
    body: int = -1
    components: tuple[int, ...] = ()  # tip: which of the 5 fields are active


@dataclass
class Layout:
    """The layout of the global unknowns of a scene."""

    slots: list[Slot] = field(default_factory=list)
    nq: int = 0
    nw: int = 0
    npert: int = 0

    def add(self, name: str, kind: str, nq: int, nw: int, npert: int = 0, **kw) -> Slot:
        slot = Slot(
            name,
            kind,
            slice(self.nq, self.nq + nq),
            slice(self.nw, self.nw + nw),
            slice(self.npert, self.npert + npert) if npert else None,
            **kw,
        )
        self.nq += nq
        self.nw += nw
        self.npert += npert
        self.slots.append(slot)
        return slot

    def get(self, name: str) -> Slot:
        for slot in self.slots:
            if slot.name == name:
                return slot
        raise KeyError(name)

    def has(self, name: str) -> bool:
        return any(s.name == name for s in self.slots)


def active_fields(scene: Scene) -> tuple[int, ...]:
    """Field components present in the model (torsion off drops psi_x; u_x when axial)."""
    return tuple(k for k in range(field_count(scene.model)) if scene.model.torsion or k != 2)


def build_layout(scene: Scene) -> Layout:
    """Lay out the global unknowns: base, hinges 2..N, then the tips."""
    layout = Layout()
    base = scene.base
    if base.kind == "free":
        layout.add("base", "base-free", 3 + 4, 3 + 3, 3)
    elif base.kind in ("revolute", "universal"):
        layout.add("joint1", "hinge", base.joint.dof, base.joint.dof)
    elif base.kind == "spherical":
        layout.add("joint1", "spherical", 4, 3, 3)
    for k, joint in enumerate(scene.hinges):
        name = f"joint{k + 2}"
        if joint.kind == "fixed":  # no unknowns
            continue
        if joint.kind == "spherical":
            layout.add(name, "spherical", 4, 3, 3)
        else:
            layout.add(name, "hinge", joint.dof, joint.dof)
    comps = active_fields(scene)
    for b, body in enumerate(scene.bodies):
        if isinstance(body, FlexibleBody):
            layout.add(f"tip{b + 1}", "tip", len(comps), len(comps), body=b, components=comps)
    return layout


def slot_names(slot: Slot, scene: Scene) -> tuple[list[str], list[str]]:
    """Names of a slot's coordinates and speeds, as in the results and the linear models."""
    if slot.kind == "base-free":
        return ([f"base.R_{c}" for c in "xyz"] + [f"base.q{k}" for k in range(4)],
                [f"base.V_{c}" for c in "xyz"] + [f"base.omega_{c}" for c in "xyz"])
    if slot.kind == "spherical":
        return [f"{slot.name}.q{k}" for k in range(4)], [f"{slot.name}.omega_{c}" for c in "xyz"]
    if slot.kind == "hinge":
        dof = slot.q.stop - slot.q.start
        return [f"{slot.name}.theta{k + 1}" for k in range(dof)], [f"{slot.name}.dtheta{k + 1}" for k in range(dof)]
    body = scene.bodies[slot.body].name
    return ([f"{body}.tip.{FIELD_NAMES[c]}" for c in slot.components],
            [f"{body}.tip.{FIELD_NAMES[c]}_rate" for c in slot.components])


def vec(f, s: slice):
    """Components ``s`` of the real function ``f`` as a UFL vector."""
    return ufl.as_vector([f[k] for k in range(s.start, s.stop)])


@dataclass
class Globals:
    """The UFL handles of the global unknowns (functions on the real space)."""

    layout: Layout
    gq: ufl.core.expr.Expr
    gw: ufl.core.expr.Expr
    pert: ufl.core.expr.Expr | None
    gp: ufl.core.expr.Expr | None  # prescribed base: V(3), omega(3), C(9), R(3)
    const: object = None  # value -> fem.Constant on the mesh (scene data enter the forms as constants)

    def tip_fields(self, b: int, f):
        """The tip values of body ``b`` from ``f`` (= gq or gw), zero if inactive (6 with u_x)."""
        slot = self.layout.get(f"tip{b + 1}")
        values = [0] * (U_X + 1 if U_X in slot.components else U_X)
        for i, comp in enumerate(slot.components):
            values[comp] = f[slot.q.start + i] if f is self.gq else f[slot.w.start + i]
        return values


@dataclass
class Frame:
    """Motion of the axes x_i y_i z_i of one body (all UFL)."""

    A: ufl.core.expr.Expr  # direction cosines relative to inertial axes
    R_o: ufl.core.expr.Expr  # inertial position of the origin O_i
    V_o: ufl.core.expr.Expr  # velocity of O_i in body axes (10)
    Omega_r: ufl.core.expr.Expr  # angular velocity of the axes, body axes (13)


def _joint_dcm_and_rate(joint: Joint, slot: Slot | None, g: Globals):
    """``C_i`` and ``omega_i`` of hinge ``i`` from its coordinates and speeds (fixed: constant C, no rate)."""
    if joint.kind == "fixed":
        return g.const(joint.mounting_dcm()), ufl.as_vector([0.0, 0.0, 0.0])
    if slot.kind == "spherical":
        quat = vec(g.gq, slot.q)
        pi = vec(g.pert, slot.pert)
        dcm = ufl.dot(rot.identity() - rot.skew(pi), rot.quaternion_dcm(quat))
        return dcm, vec(g.gw, slot.w)
    axes = [g.const(a) for a in joint.axes]
    angles = [g.gq[k] for k in range(slot.q.start, slot.q.stop)]
    rates = [g.gw[k] for k in range(slot.w.start, slot.w.stop)]
    return rot.hinge_dcm_and_rate(axes, angles, rates)


def base_frame(scene: Scene, g: Globals) -> Frame:
    """Motion of body-1 axes: clamped, hinged to the ground, prescribed or free.

    V_o1 and Omega_r1 are returned as ``ufl.variable``s, so that the momenta
    dT/dV_o1 and dT/dOmega_r1 of the whole chain can be taken with ``ufl.diff``.
    """
    frame = _base_frame(scene, g)
    return Frame(frame.A, frame.R_o, ufl.variable(frame.V_o), ufl.variable(frame.Omega_r))


def _base_frame(scene: Scene, g: Globals) -> Frame:
    base = scene.base
    ground = g.const(base.attitude)
    position = g.const(base.position)
    zero = ufl.as_vector([0.0, 0.0, 0.0])
    if base.kind == "clamped":
        return Frame(ground, position, zero, zero)
    if base.kind in ("revolute", "universal", "spherical"):
        dcm, omega = _joint_dcm_and_rate(base.joint, g.layout.get("joint1"), g)
        return Frame(ufl.dot(dcm, ground), position, zero, omega)
    if base.kind == "prescribed":
        p = g.gp
        A = ufl.as_matrix([[p[6 + 3 * i + j] for j in range(3)] for i in range(3)])
        return Frame(A, ufl.as_vector([p[15], p[16], p[17]]), ufl.as_vector([p[0], p[1], p[2]]),
                     ufl.as_vector([p[3], p[4], p[5]]))
    slot = g.layout.get("base")
    q = vec(g.gq, slot.q)
    w = vec(g.gw, slot.w)
    pi = vec(g.pert, slot.pert)
    A = ufl.dot(rot.identity() - rot.skew(pi), rot.quaternion_dcm(ufl.as_vector([q[3], q[4], q[5], q[6]])))
    return Frame(A, ufl.as_vector([q[0], q[1], q[2]]), ufl.as_vector([w[0], w[1], w[2]]),
                 ufl.as_vector([w[3], w[4], w[5]]))


def tip_offset(body, g: Globals, b: int, mount=None):
    """r_i(l_i) + u_i(l_i, t) (65a) of body ``b``: where the next hinge sits (a rigid body: ``mount``, in
    its axes, default its next_hinge)."""
    if isinstance(body, RigidBody):
        return g.const(body.next_hinge if mount is None else mount)
    u = g.tip_fields(b, g.gq)
    axial = g.const(body.length) + u[U_X] if len(u) > U_X else g.const(body.length)
    return ufl.as_vector([axial, u[0], u[1]])


def chain_frames(scene: Scene, g: Globals) -> list[Frame]:
    """Forward recursion (3, 7, 10, 13) over the chain (or tree: body ``i`` on its parent ``p``).

    ``C*_i = C_i M_i E_p(l)`` with ``E = I - skew(psi)`` (6, 7) and the mounting turn ``M_i``
    (trees; identity in a chain);
    ``V_oi = C*_i [V_op + Omega_rp x (r + u)_p(l) + v_p(l)]`` (10);
    ``Omega_ri = C*_i [Omega_rp + Omega_ep(l)] + omega_i`` (13);
    ``R_oi = R_op + A_p^T (r + u)_p(l)`` (3, inertial components).
    With the axial field, ``(r + u)(l) = (l + u_x(l), u_y(l), u_z(l))``; on a rigid parent the
    offset is the body's mount (default the parent's next_hinge).
    """
    frames = [base_frame(scene, g)]
    parents = scene.parents()
    for i in range(1, len(scene.bodies)):
        p = parents[i]
        prev, body, child = frames[p], scene.bodies[p], scene.bodies[i]
        offset = tip_offset(body, g, p, child.mount)
        if isinstance(body, FlexibleBody):
            psi = g.tip_fields(p, g.gq)
            rate = g.tip_fields(p, g.gw)
            E = rot.identity() - rot.skew(ufl.as_vector([psi[2], psi[3], psi[4]]))
            v_tip = ufl.as_vector([rate[U_X] if len(rate) > U_X else 0, rate[0], rate[1]])
            Omega_e = ufl.as_vector([rate[2], rate[3], rate[4]])
        else:
            E = rot.identity()
            v_tip = ufl.as_vector([0.0, 0.0, 0.0])
            Omega_e = ufl.as_vector([0.0, 0.0, 0.0])
        name = f"joint{i + 1}"
        slot = g.layout.get(name) if g.layout.has(name) else None
        dcm, omega = _joint_dcm_and_rate(scene.hinges[i - 1], slot, g)
        if any(child.mount_rotation):
            dcm = ufl.dot(dcm, g.const(rotation_vector_dcm(child.mount_rotation)))
        cstar = ufl.dot(dcm, E)
        V_o = ufl.dot(cstar, prev.V_o + ufl.cross(prev.Omega_r, offset) + v_tip)
        Omega_r = ufl.dot(cstar, prev.Omega_r + Omega_e) + omega
        frames.append(Frame(ufl.dot(cstar, prev.A), prev.R_o + ufl.dot(prev.A.T, offset), V_o, Omega_r))
    return frames
