"""The monolithic system: Lagrangian -> residual and Jacobian forms.

Unknowns (four blocks): the interior elastic fields ``fq`` and their rates
``fw`` (one 5-component Lagrange space per block, cloned), and the real-space
globals ``gq`` (coordinates) and ``gw`` (speeds); see :mod:`dolfmb.coupling`.

The Lagrangian is ``L = T - V`` with T from (16, 17) and V from (25, 26), the
virtual work from (27). The equations of motion are the paper's Lagrange
equations in quasi-coordinates (57), with the elastic PDEs (34b, c) in weak
form and the end-point conditions (36c-f) = (77c-f) coming out of the tip
unknowns' rows; in one variational statement, for all test directions,

    d/dt (dT/dw . D)  +  dT/dw . D_hamel  -  dL/dq|_w . D_q  -  Q . D  =  0,

* ``D`` maps each speed to its test direction; for a free base the rows of
  V_o1 and omega_1 are combined into the inertial linear momentum
  ``P = C_1^T dT/dV_o1`` and angular momentum about the origin
  ``H = C_1^T dT/domega_1 + R_o1 x P`` (that is (76e, f) premultiplied by
  C_1^T and (39, 45) used), so that their balance is a conservation law;
* ``D_hamel`` gives ``omega~ dT/domega`` of (58) for 3-axis hinges;
* ``dL/dq|_w`` at fixed speeds, through virtual rotations for 3-axis
  rotations (``B^T dL/dq`` of (57));
* ``Q . D`` is the virtual power of the applied loads (27, 78).

Time rates ``d/dt`` of the momenta are taken in one of two ways, both from
the same forms: as the directional derivative along the state rate (any
PETSc TS method; used for generalized-alpha) or, for the implicit midpoint
rule, as the exact difference ``(Pi(y_{n+1}) - Pi(y_n)) / dt`` with
``y_{n+1,n} = y_{n+1/2} +- dt/2 ydot``. The second form conserves linear and
angular momentum of a free chain to solver tolerance.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass

import basix.ufl
import numpy as np
import ufl
import ufl.algorithms
import dolfinx.jit
from dolfinx import fem
from dolfinx.fem import petsc as fem_petsc
from mpi4py import MPI
from petsc4py import PETSc

from . import forms
from .bodies import ROOT, BodyMesh, NodalAverage, build_body_mesh, end_dofs
from .chain import exact_frames_matter
from .coupling import Globals, active_fields, build_layout, chain_frames, vec
from .jitcache import compiled_derivative, derivation, expression, remember_loaded_modules
from .rotations import quaternion_rate
from .scene import RigidBody, Scene

remember_loaded_modules()  # a JIT module found once is not looked for again in this process (dolfmb.jitcache)


# These forms are large and evaluated at a handful of quadrature points: the C
# compiler's optimiser costs far more at JIT time than it saves at run time.
# A process that finds another compiling the same form waits for it: FFCx's default of 10 s is far less
# than a large form takes (two test workers or two sweep cases building one scene failed with "JIT
# compilation timed out"). dolfmb raises DOLFINx's default once, here, for every form and expression
# (the user's own dolfinx_jit_options.json still wins); an hour, then FFCx's own error.
JIT_WAIT_S = 3600
dolfinx.jit.DOLFINX_DEFAULT_JIT_OPTIONS["timeout"] = (JIT_WAIT_S, "Timeout for JIT compilation (dolfmb: 1 h)")
JIT_OPTIONS = {"cffi_extra_compile_args": os.environ.get("DOLFMB_CFLAGS", "-O0 -g0").split()}
# The residual is evaluated several times per step, the Jacobian rarely (modified
# Newton): the residual forms are smaller and worth the optimiser.
RESIDUAL_JIT_OPTIONS = {"cffi_extra_compile_args": os.environ.get("DOLFMB_RESIDUAL_CFLAGS", "-O2 -g0").split()}


@dataclass
class Unknowns:
    """The four blocks of the state, their rates, and the prescribed motion."""

    fq: fem.Function
    fw: fem.Function
    gq: fem.Function
    gw: fem.Function
    rates: list[fem.Function]
    pert: fem.Function | None = None  # (whole-chain system only: the body-local one keeps these in numpy)
    gp: fem.Function | None = None  # prescribed base motion at the evaluation time
    gp_rate: fem.Function | None = None
    gp_minus: fem.Function | None = None  # ... at t - dt/2 and t + dt/2 (midpoint rule)
    gp_plus: fem.Function | None = None

    @property
    def state(self) -> list[fem.Function]:
        return [self.fq, self.fw, self.gq, self.gw]


def vector_pieces(functions) -> list[tuple[np.ndarray, slice]]:
    """Where the block functions' values sit in a monolithic vector's local form (the layout of
    ``fem.petsc.create_vector(spaces, kind="mpi")``: the owned dofs of each block, then the ghosts of
    each block): ``(view of a function's array, slice of the local form)`` per piece."""
    owned, ghosts = [], []
    for f in functions:
        n = f.function_space.dofmap.index_map_bs * f.function_space.dofmap.index_map.size_local
        owned.append(f.x.array[:n])
        ghosts.append(f.x.array[n:])
    pieces, start = [], 0
    for values in owned + ghosts:
        pieces.append((values, slice(start, start + values.size)))
        start += values.size
    return pieces


def load_vector(vec: PETSc.Vec, pieces: list[tuple[np.ndarray, slice]]) -> None:
    """The local form of ``vec`` (owned and ghost values) into the functions of :func:`vector_pieces`:
    what ``fem.petsc.assign(vec, functions)`` does, without its per-call set-up (~7x faster)."""
    with vec.localForm() as local:
        values = local.array_r
        for target, where in pieces:
            target[:] = values[where]


def shifted_derivative(form: ufl.Form, unknown, rate, trial, shift) -> ufl.Form:
    """dF/dU + shift dF/d(dU/dt) of ``form`` by the unknown ``unknown`` and its rate ``rate`` in the
    direction ``trial``: the Jacobian block TS asks for (``shift`` = d(dU/dt)/dU of the time scheme);
    derivatives not expanded."""
    return ufl.derivative(form, unknown, trial) + shift * ufl.derivative(form, rate, trial)


class System:
    """Forms of the monolithic hybrid system of a scene."""

    def __init__(self, scene: Scene, comm: MPI.Intracomm = MPI.COMM_WORLD, conservative: bool = True):
        if exact_frames_matter(scene):
            raise ValueError("System (the whole-chain forms) has the paper's tip frames only: this scene has "
                             "model.tip_frames = 'exact' and a flexible body that carries another; build it "
                             "with dolfmb.simulate.build_system (the body-local system) or set tip_frames = 'paper'")
        self.scene = scene
        self.comm = comm
        self.bm: BodyMesh = build_body_mesh(scene, comm)
        self.layout = build_layout(scene)
        msh = self.bm.mesh

        def real(n: int) -> fem.FunctionSpace:
            return fem.functionspace(msh, basix.ufl.real_element("interval", value_shape=(max(n, 1),)))

        self.spaces = [self.bm.field_space, self.bm.rate_space, real(self.layout.nq), real(self.layout.nw)]
        state = [fem.Function(V, name=n) for V, n in zip(self.spaces, ("fq", "fw", "gq", "gw"))]
        rates = [fem.Function(V, name=f"{n}_rate") for V, n in zip(self.spaces, ("fq", "fw", "gq", "gw"))]
        P = real(18)
        self.u = Unknowns(*state, rates, fem.Function(real(self.layout.npert), name="pert"),
                          fem.Function(P), fem.Function(P), fem.Function(P), fem.Function(P))
        self.time = fem.Constant(msh, 0.0)
        self.dt = fem.Constant(msh, 1.0)
        self.inv_dt = fem.Constant(msh, 1.0)
        self.shift = fem.Constant(msh, 1.0)
        self.conservative = conservative
        self.globals = Globals(self.layout, self.u.gq, self.u.gw, self.u.pert, self.u.gp, const=self.const)
        self._offsets = {b: self.const(x0) for b, x0 in self.bm.offsets.items()}  # body roots on the mesh
        self._build_loads()
        self._build_energies()
        self._build_residual()
        self.bcs = self._boundary_conditions()

    def const(self, value) -> fem.Constant:
        """Scene data as a ``fem.Constant``: new values need no new compiled forms."""
        return fem.Constant(self.bm.mesh, np.array(value, dtype=np.float64, order="C"))

    def constant_section(self, sec: forms.Section) -> forms.Section:
        c = self.const
        return forms.Section(c(sec.mass_per_length), tuple(c(v) for v in sec.J), c(sec.torsion_rigidity),
                             tuple(c(v) for v in sec.bending_rigidity), tuple(c(v) for v in sec.shear_rigidity),
                             c(sec.length), c(sec.axial_rigidity), c(sec.mass_damping), c(sec.stiffness_damping))

    # --- measures -------------------------------------------------------
    def dx(self, b: int, **kw):
        return ufl.Measure("dx", domain=self.bm.mesh, subdomain_data=self.bm.cell_tags, **kw)(b + 1)

    @property
    def ds_root(self):
        """A single vertex (root of the first flexible body): globals-only terms."""
        b0 = min(self.bm.offsets)
        return ufl.Measure("ds", domain=self.bm.mesh, subdomain_data=self.bm.facet_tags)(ROOT + b0)

    # --- fields of a flexible body ----------------------------------------
    def body_fields(self, b: int, interior, tip_values):
        """The fields of body ``b`` and their x-derivatives: interior + phi * tip."""
        phi = self.bm.tip_basis
        n = self.bm.n_fields
        f = [interior[k] + phi * tip_values[k] for k in range(n)]
        df = [interior[k].dx(0) + phi.dx(0) * tip_values[k] for k in range(n)]
        return f, df

    def axial(self, b: int):
        """The body coordinate x_i of body ``b`` on the shared mesh."""
        return ufl.SpatialCoordinate(self.bm.mesh)[0] - self._offsets[b]

    # --- loads ------------------------------------------------------------
    def _build_loads(self):
        """Constants for hinge torques and base loads; UFL for distributed loads."""
        msh = self.bm.mesh
        self.torque_constants: list[tuple[fem.Constant, object]] = []  # (constant, law or callable)
        self.joint_torques: dict[str, list[fem.Constant]] = {}
        for name, joint in self.joints():
            consts = []
            for law in joint.torques:
                c = fem.Constant(msh, 0.0)
                self.torque_constants.append((c, law))
                consts.append(c)
            self.joint_torques[name] = consts
        self.actuator_signals: list[tuple[str, fem.Constant]] = []  # (name, the input u)
        for actuator in self.scene.actuators:
            c = fem.Constant(msh, 0.0)
            self.torque_constants.append((c, actuator.signal))
            self.actuator_signals.append((actuator.name, c))
        self.base_loads = None
        if self.scene.base.kind == "free":
            consts = []
            for law in tuple(self.scene.base.force) + tuple(self.scene.base.torque):
                c = fem.Constant(msh, 0.0)
                self.torque_constants.append((c, law))
                consts.append(c)
            self.base_loads = consts
        from .integrate import load_source  # integrate imports this module

        names = {id(c): name for name, c in self.inputs()}
        self.load_sources = [load_source(names[id(c)], self.scene) for c, _ in self.torque_constants]

    def joints(self) -> list[tuple[str, object]]:
        """(slot name, Joint) of the ground hinge and the hinges between bodies with degrees of freedom."""
        joints = [("joint1", self.scene.base.joint)] if self.layout.has("joint1") else []
        return joints + [(f"joint{k + 2}", j) for k, j in enumerate(self.scene.hinges) if j.kind != "fixed"]

    def update_loads(self, t: float, state_callback=None, laws: bool = True):
        """Evaluate time laws at ``t`` (unless ``laws`` is False); callables get ``(t, state)``.

        A value that is not a finite number raises :class:`dolfmb.integrate.SolverError` naming the
        load (``hinge torque joint1.torque1 (base.torques[0])``, a base load, an actuator) and ``t``; a
        callable that raises or returns anything but a finite real number raises
        :class:`dolfmb.integrate.CallbackError` (:func:`dolfmb.integrate.evaluate_load`).
        """
        from .integrate import evaluate_load

        for (const, law), (source, unit) in zip(self.torque_constants, self.load_sources):
            value = evaluate_load(law, t, state_callback, source, unit, laws)
            if value is not None:
                const.value = value

    def _distributed_load(self, b: int):
        """Sum of the distributed force and torque vectors acting on body ``b`` (loads and actuators)."""
        x = self.axial(b)
        name = self.scene.bodies[b].name
        force = ufl.as_vector([0.0, 0.0, 0.0])
        torque = ufl.as_vector([0.0, 0.0, 0.0])

        def to_ufl(v):
            return float(v) if isinstance(v, (int, float)) else v.evaluate(x, self.time, ufl)

        for load in self.scene.loads:
            if load.body == name:
                force = force + ufl.as_vector([to_ufl(v) for v in load.force])
                torque = torque + ufl.as_vector([to_ufl(v) for v in load.torque])
        for actuator, (_, signal) in zip(self.scene.actuators, self.actuator_signals):
            if actuator.body == name:  # shape times the input u
                force = force + signal * ufl.as_vector([to_ufl(v) for v in actuator.force])
                torque = torque + signal * ufl.as_vector([to_ufl(v) for v in actuator.torque])
        return force, torque

    def inputs(self) -> list[tuple[str, fem.Constant]]:
        """The named inputs of the linear models: hinge torques, base loads, actuator signals."""
        out = [(f"{name}.torque{k + 1}", c) for name, consts in self.joint_torques.items()
               for k, c in enumerate(consts)]
        if self.base_loads is not None:
            out += [(f"base.{kind}_{axis}", c) for (kind, axis), c in
                    zip([(k, a) for k in ("force", "torque") for a in "xyz"], self.base_loads)]
        return out + [(f"actuator.{name}", c) for name, c in self.actuator_signals]

    # --- energies -----------------------------------------------------------
    def _build_energies(self):
        """T (16, 17, rigid bodies), V (25, 26), the power of the loads (27) and the optional terms.

        ``self.potential`` (gravity, hinge springs) and ``self.dissipation`` (the
        Rayleigh function of structural damping and hinge dampers) are None when
        the scene has none: a switch that is off adds nothing to the forms.
        """
        g, u = self.globals, self.u
        model = self.scene.model
        self.frames = chain_frames(self.scene, g)
        base = self.frames[0]
        self.base_V, self.base_Omega = base.V_o, base.Omega_r
        gravity = self.const(model.gravity) if model.has_gravity else None

        T_terms, V_form, power, potential, dissipation = [], 0, 0, [], []
        q_degree = 2 * self.bm.degree - 1  # p-point Gauss rule for the shear term (no locking)
        for b, body in enumerate(self.scene.bodies):
            fr = self.frames[b]
            if isinstance(body, RigidBody):
                mass, com = self.const(body.mass), self.const(body.com)
                rigid = forms.rigid_kinetic_energy(mass, com, self.const(body.inertia), fr.V_o, fr.Omega_r)
                T_terms.append((rigid, self.ds_root))
                if gravity is not None:
                    potential.append(forms.rigid_gravity_potential(mass, com, ufl.dot(fr.A, gravity), ufl.dot(gravity, fr.R_o))
                                     * self.ds_root)
                continue
            raw = forms.section(body, model)
            sec = self.constant_section(raw)
            x = self.axial(b)
            dx_reduced = self.dx(b, metadata={"quadrature_degree": q_degree})
            f, df = self.body_fields(b, u.fq, g.tip_fields(b, g.gq))
            r, dr = self.body_fields(b, u.fw, g.tip_fields(b, g.gw))
            T_terms.append((forms.kinetic_energy_density(sec, x, fr.V_o, fr.Omega_r, f, r, model.section_gyroscopics),
                            self.dx(b)))
            V_form += forms.bending_torsion_energy_density(sec, df) * self.dx(b)
            V_form += forms.shear_energy_density(sec, f, df) * dx_reduced
            if raw.axial_rigidity > 0:
                eps = forms.axial_strain(df, model.geometric_stiffening)
                V_form += forms.axial_energy_density(sec, eps) * dx_reduced
            force, torque = self._distributed_load(b)
            power += forms.distributed_power_density(force, torque, x, fr.V_o, fr.Omega_r, r) * self.dx(b)
            if gravity is not None:
                potential.append(forms.gravity_potential_density(sec.mass_per_length, ufl.dot(fr.A, gravity),
                                                                 ufl.dot(gravity, fr.R_o), x, f) * self.dx(b))
            if raw.mass_damping > 0:
                dissipation.append(sec.mass_damping * forms.elastic_kinetic_energy_density(sec, r) * self.dx(b))
            if raw.stiffness_damping > 0:  # beta V evaluated at the strain rates
                rate_energy = forms.bending_torsion_energy_density(sec, dr) * self.dx(b)
                rate_energy += forms.shear_energy_density(sec, r, dr) * dx_reduced
                if raw.axial_rigidity > 0:
                    eps_rate = forms.axial_strain_rate(df, dr, model.geometric_stiffening)
                    rate_energy += forms.axial_energy_density(sec, eps_rate) * dx_reduced
                dissipation.append(sec.stiffness_damping * rate_energy)
        for name, consts in self.joint_torques.items():
            slot = self.layout.get(name)
            omega = vec(g.gw, slot.w)
            power += sum(c * omega[k] for k, c in enumerate(consts)) * self.ds_root
        for name, joint in self.joints():
            slot = self.layout.get(name)
            omega = vec(g.gw, slot.w)
            for k, c in enumerate(joint.damping):
                if c > 0:  # hinge damper: Rayleigh function 1/2 c rate^2
                    dissipation.append(0.5 * self.const(c) * omega[k] ** 2 * self.ds_root)
            for k, (stiffness, neutral) in enumerate(zip(joint.stiffness or (), joint.neutral_angles or ())):
                if stiffness > 0:  # hinge spring: 1/2 k (theta - theta_0)^2
                    angle = g.gq[slot.q.start + k]
                    potential.append(0.5 * self.const(stiffness) * (angle - self.const(neutral)) ** 2 * self.ds_root)
        if self.base_loads is not None:
            F, M = ufl.as_vector(self.base_loads[:3]), ufl.as_vector(self.base_loads[3:])
            power += (ufl.dot(F, base.V_o) + ufl.dot(M, base.Omega_r)) * self.ds_root
        self.potential = sum(potential[1:], potential[0]) if potential else None
        self.dissipation = sum(dissipation[1:], dissipation[0]) if dissipation else None
        self.T_terms = T_terms
        self.T = sum(e * m for e, m in T_terms)
        self.V = V_form
        self.power = power
        # momenta (Noether): P = C_1^T dT/dV_o1, H = C_1^T dT/domega_1 + R_o1 x P
        A1, R1 = self.frames[0].A, self.frames[0].R_o
        pV = [ufl.dot(A1.T, ufl.diff(e, self.base_V)) for e, _ in T_terms]
        pW = [ufl.dot(A1.T, ufl.diff(e, self.base_Omega)) + ufl.cross(R1, ufl.dot(A1.T, ufl.diff(e, self.base_V)))
              for e, _ in T_terms]
        self.momentum_forms = [sum(p[k] * m for p, (_, m) in zip(pV, T_terms)) for k in range(3)]
        self.momentum_forms += [sum(p[k] * m for p, (_, m) in zip(pW, T_terms)) for k in range(3)]

    # --- residual -----------------------------------------------------------
    def _directions(self, tests):
        """Test directions D, D_hamel, D_q, D_pi (see the module docstring)."""
        t_fq, t_fw, t_gq, t_gw = tests
        lay, g = self.layout, self.globals
        D = [t_gw[k] for k in range(lay.nw)] or [0]
        Dh = [0] * max(lay.nw, 1)
        Dq = [0] * max(lay.nq, 1)
        Dpi = [0] * max(lay.npert, 1)
        A1, R1 = self.frames[0].A, self.frames[0].R_o
        for slot in lay.slots:
            tw = vec(t_gw, slot.w)
            if slot.kind == "base-free":
                dP, dH = ufl.as_vector([tw[0], tw[1], tw[2]]), ufl.as_vector([tw[3], tw[4], tw[5]])
                DV = ufl.dot(A1, dP + ufl.cross(dH, R1))
                DW = ufl.dot(A1, dH)
                for k in range(3):
                    D[slot.w.start + k] = DV[k]
                    D[slot.w.start + 3 + k] = DW[k]
                    Dq[slot.q.start + k] = (dP + ufl.cross(dH, R1))[k]
                    Dpi[slot.pert.start + k] = DW[k]
            elif slot.kind == "spherical":
                omega = vec(g.gw, slot.w)
                hamel = ufl.cross(tw, omega)
                for k in range(3):
                    Dh[slot.w.start + k] = hamel[k]
                    Dpi[slot.pert.start + k] = tw[k]
            else:  # hinge angles and tips: true generalized coordinates
                for k in range(slot.w.stop - slot.w.start):
                    Dq[slot.q.start + k] = tw[k]
        return [ufl.as_vector(d) for d in (D, Dh, Dq, Dpi)]

    def _kinematic_rows(self, tests):
        """dq/dt = B(q) w (41b, 76a-d) for fields and globals."""
        t_fq, _, t_gq, _ = tests
        u, g = self.u, self.globals
        fq_rate, _, gq_rate, _ = u.rates
        rows = ufl.inner(t_fq, fq_rate - u.fw) * ufl.dx(domain=self.bm.mesh)
        glob = 0
        for slot in self.layout.slots:
            tq, qd = vec(t_gq, slot.q), vec(gq_rate, slot.q)
            q, w = vec(g.gq, slot.q), vec(g.gw, slot.w)
            if slot.kind == "base-free":
                A1 = self.frames[0].A
                Rd = ufl.as_vector([qd[0], qd[1], qd[2]]) - ufl.dot(A1.T, ufl.as_vector([w[0], w[1], w[2]]))
                quat = ufl.as_vector([q[3], q[4], q[5], q[6]])
                Qd = ufl.as_vector([qd[3], qd[4], qd[5], qd[6]]) - quaternion_rate(quat, ufl.as_vector([w[3], w[4], w[5]]))
                glob += ufl.dot(ufl.as_vector([tq[0], tq[1], tq[2]]), Rd) + ufl.dot(ufl.as_vector([tq[3], tq[4], tq[5], tq[6]]), Qd)
            elif slot.kind == "spherical":
                glob += ufl.dot(tq, qd - quaternion_rate(q, w))
            else:
                glob += ufl.dot(tq, qd - w)
        return rows, glob * self.ds_root

    def _momentum_rate(self, energy, variable, direction):
        """d/dt of the derivative of ``energy`` by ``variable`` in ``direction`` (a state's momentum):
        the exact step difference (midpoint) or the directional derivative. At the ends y -+ dt/2 ydot
        the energy and the direction are taken there, then differentiated: the same form as the
        derivative's own ends, without UFL expanding derivatives to replace in them."""
        u = self.u
        if self.conservative:
            half = 0.5 * self.dt
            plus = {f: f + half * r for f, r in zip(u.state, u.rates)}
            minus = {f: f - half * r for f, r in zip(u.state, u.rates)}
            plus[u.gp], minus[u.gp] = u.gp_plus, u.gp_minus
            return self.inv_dt * (ufl.derivative(ufl.replace(energy, plus), variable, ufl.replace(direction, plus))
                                  - ufl.derivative(ufl.replace(energy, minus), variable, ufl.replace(direction, minus)))
        form = ufl.derivative(energy, variable, direction)
        out = sum(ufl.derivative(form, f, r) for f, r in zip(u.state, u.rates))
        return out + ufl.derivative(form, u.gp, u.gp_rate)

    def _build_residual(self):
        """Residual rows by block (kinematic rows, then dynamic rows) and Jacobian blocks.

        The rows are built block by block from the directions (no
        ``ufl.extract_blocks``, which costs tens of seconds on these forms);
        Jacobian blocks that vanish identically are dropped.
        """
        u = self.u
        W = ufl.MixedFunctionSpace(*self.spaces)
        tests = ufl.TestFunctions(W)
        trials = ufl.TrialFunctions(W)
        t_fw = tests[1]
        t_fw_vec = ufl.as_vector([t_fw[k] for k in range(self.bm.n_fields)])
        D, Dh, Dq, Dpi = self._directions(tests)
        L = self.T - self.V if self.potential is None else self.T - self.V - self.potential
        # generalized forces: the power of the loads (27, 78) and, with damping, minus the
        # dissipation function (its speed derivative is the damping force)
        forcing = self.power if self.dissipation is None else self.power - self.dissipation
        field_kinematics, global_kinematics = self._kinematic_rows(tests)
        field_dynamics = (self._momentum_rate(self.T, u.fw, t_fw)
                          - ufl.derivative(L, u.fq, t_fw_vec) - ufl.derivative(forcing, u.fw, t_fw))
        global_dynamics = (self._momentum_rate(self.T, u.gw, D) + ufl.derivative(self.T, u.gw, Dh)
                           - ufl.derivative(L, u.gq, Dq) - ufl.derivative(L, u.pert, Dpi)
                           - ufl.derivative(forcing, u.gw, D))
        rows = [field_kinematics, field_dynamics, global_kinematics, global_dynamics]
        self.F_ufl = rows
        self._trials = trials
        self.F_form = fem.form(self.F_ufl, jit_options=RESIDUAL_JIT_OPTIONS)
        kind = derivation(type(self).jacobian_block, helpers=(shifted_derivative,))
        self.J_form = [[compiled_derivative(F, (u.state[j], u.rates[j]), kind,
                                            lambda i=i, j=j: self.jacobian_block(i, j), (self.spaces[i], self.spaces[j]),
                                            (self.shift,), JIT_OPTIONS) for j in range(4)] for i, F in enumerate(rows)]

    def jacobian_block(self, i: int, j: int) -> ufl.Form:
        """dF_i/dU_j + shift dF_i/d(dU_j/dt) of residual row ``i`` (derivatives not expanded; it may
        vanish identically). The run compiles it once per layout in a process
        (:func:`dolfmb.jitcache.compiled_derivative`) and leaves out the blocks that vanish."""
        return shifted_derivative(self.F_ufl[i], self.u.state[j], self.u.rates[j], self._trials[j], self.shift)

    def _boundary_conditions(self) -> list[fem.DirichletBC]:
        bcs, self.bc_blocks = interior_conditions(self.spaces, self.bm, self.scene)
        return bcs

    # --- the integrator's PETSc objects ------------------------------------------
    def set_base_motion(self, value, rate, minus=None, plus=None) -> None:
        """The driven base's motion at the evaluation time, its rate and (midpoint) at ``t -+ dt/2``."""
        u = self.u
        u.gp.x.array[:], u.gp_rate.x.array[:] = value, rate
        if minus is not None:
            u.gp_minus.x.array[:], u.gp_plus.x.array[:] = minus, plus

    def create_vector(self):
        return fem_petsc.create_vector(self.spaces, kind="mpi")

    def create_matrix(self):
        return fem_petsc.create_matrix(self.J_form, kind="mpi")

    def tip_rotation_dofs(self) -> np.ndarray:
        """None: the whole-chain forms have the paper's tip frames, whose lagged Newton matrix stays
        current, so the Newton iteration's tip correction (:data:`dolfmb.integrate.TIP_CORRECTION_RATIO`)
        does not run on them."""
        return np.zeros(0, dtype=PETSc.IntType)

    def vector_pieces(self) -> tuple[list, list]:
        """:func:`vector_pieces` of the state functions and of their rates (made once)."""
        if not hasattr(self, "_pieces"):
            self._pieces = (vector_pieces(self.u.state), vector_pieces(self.u.rates))
        return self._pieces

    def load(self, Y, Ydot) -> None:
        """The state and its rate from the integrator's vectors into the block functions."""
        for v, pieces in zip((Y, Ydot), self.vector_pieces()):
            v.ghostUpdate(PETSc.InsertMode.INSERT, PETSc.ScatterMode.FORWARD)
            load_vector(v, pieces)

    def load_state(self, X) -> None:
        """The state alone from a vector into the block functions (its rates are left as they are)."""
        X.ghostUpdate(PETSc.InsertMode.INSERT, PETSc.ScatterMode.FORWARD)
        load_vector(X, self.vector_pieces()[0])

    def assemble_residual(self, Y, F) -> None:
        """F(dY/dt, Y) at the loaded state and the current time data (Dirichlet rows: Y)."""
        if not hasattr(self, "_bcs_rows"):
            self._bcs_rows = fem_petsc._bcs_by_block(fem_petsc._extract_function_spaces(self.F_form), self.bcs)
            probe = self.create_vector()
            self._vector_blocks = probe.getAttr("_blocks")
            probe.destroy()
        F.setAttr("_blocks", self._vector_blocks)
        Y.setAttr("_blocks", self._vector_blocks)
        with F.localForm() as local:
            local.set(0.0)
        fem_petsc.assemble_vector(F, self.F_form)
        F.ghostUpdate(PETSc.InsertMode.ADD, PETSc.ScatterMode.REVERSE)
        fem_petsc.set_bc(F, self._bcs_rows, x0=Y, alpha=-1.0)
        F.ghostUpdate(PETSc.InsertMode.INSERT, PETSc.ScatterMode.FORWARD)

    @property
    def has_dissipation(self) -> bool:
        """Structural damping or a hinge damper: the run dissipates energy."""
        return self.dissipation is not None

    def outputs(self) -> WholeChainOutputs:
        """The evaluator of the results channels (:class:`dolfmb.results.Recorder`)."""
        return WholeChainOutputs(self)

    def assemble_jacobian(self, shift: float, J) -> None:
        """dF/dY + shift dF/d(dY/dt) at the loaded state (Dirichlet rows: unit diagonal)."""
        self.shift.value = shift
        J.zeroEntries()
        fem_petsc.assemble_matrix(J, self.J_form, self.bcs, diag=1.0)
        J.assemble()


def interior_conditions(spaces, bm: BodyMesh, scene: Scene) -> tuple[list[fem.DirichletBC], list[int]]:
    """Interior parts vanish at roots (36a, b) and tips (tip values are globals); without the axial
    field its component is zero. Returns the conditions and the block (0 = fq, 1 = fw) of each."""
    bcs, blocks = [], []
    for block, V in enumerate(spaces[:2]):
        dofs = end_dofs(V, bm, scene)
        bcs.append(fem.dirichletbc(np.zeros(bm.n_fields), dofs, V))
        blocks.append(block)
        if 2 not in active_fields(scene):
            sub, _ = V.sub(2).collapse()
            all_dofs = fem.locate_dofs_geometrical((V.sub(2), sub), lambda x: np.full(x.shape[1], True))
            bcs.append(fem.dirichletbc(0.0, all_dofs[0], V.sub(2)))
            blocks.append(block)
    return bcs, blocks


def stacked_integrals(integrals: list[ufl.Form | None], msh) -> Callable[[], np.ndarray]:
    """One assembly for several scalar forms (cell and exterior-facet integrals; None: a component
    that is zero): the form ``sum_k integrals[k] v_k``, v a test function of the DG0 space of
    len(integrals) components, gives each cell's share of every integral, summed over this rank's
    cells and over the ranks.
    Returns the evaluator (every rank gets the sums). A record's integrals (energies, momenta) cost
    one assembly instead of eight or nine: 157 -> 61 us on one body x 20 P2 cells, the same numbers
    to 7e-16 (serial). The forms' integrals of one type must share their subdomain data (DOLFINx takes
    one per integral type), as dolfmb's cell and facet tags do."""
    k = len(integrals)
    space = fem.functionspace(msh, ("DG", 0, (k,)))
    v = ufl.TestFunction(space)
    terms, data = [], {}
    for component, form in enumerate(integrals):
        if form is None:
            continue
        if form.arguments():
            raise ValueError(f"stacked_integrals: scalar forms only; form {component} has arguments")
        for integral in form.integrals():
            kind = integral.integral_type()
            if kind not in ("cell", "exterior_facet"):
                raise ValueError(f"stacked_integrals: an {kind} integral has no cell to sum in")
            if integral.subdomain_data() is not None:  # DOLFINx takes one per integral type of a form
                if data.setdefault(kind, integral.subdomain_data()) is not integral.subdomain_data():
                    raise ValueError(f"stacked_integrals: {kind} integrals on different subdomain data")
            terms.append(integral.reconstruct(integrand=integral.integrand() * v[component]))
    form = fem.form(ufl.Form(terms))
    owned = space.dofmap.index_map.size_local
    cells = np.zeros((owned + space.dofmap.index_map.num_ghosts) * k)
    comm = msh.comm

    def evaluate() -> np.ndarray:
        cells[:] = 0.0
        fem.assemble_vector(cells, form)
        return comm.allreduce(cells.reshape(-1, k)[:owned].sum(axis=0), op=MPI.SUM)

    return evaluate


class WholeChainOutputs:
    """The results channels of a :class:`System` from its whole-chain UFL expressions (see
    :class:`dolfmb.bodysystem.BodyOutputs` for the interface)."""

    def __init__(self, system: System):
        from .coupling import tip_offset

        self.system, self.comm = system, system.comm
        scene, msh = system.scene, system.bm.mesh
        self.power_form = fem.form(system.power)
        # the dissipation function R is half the dissipated power
        self.dissipation_form = None if system.dissipation is None else fem.form(2.0 * system.dissipation)
        # a record's integrals in one assembly: kinetic, strain, potential energy, the six momenta
        self._integrals = stacked_integrals([system.T, system.V, system.potential, *system.momentum_forms], msh)
        # globals-only outputs: the bodies' origins and far ends, C1, base velocities
        frames = system.frames
        points = [fr.R_o for fr in frames]
        points += [fr.R_o + ufl.dot(fr.A.T, tip_offset(body, system.globals, b))
                   for b, (fr, body) in enumerate(zip(frames, scene.bodies))]
        items = [p[k] for p in points for k in range(3)]
        items += [fr.A[i, j] for fr in frames for i in range(3) for j in range(3)]
        items += [frames[0].V_o[k] for k in range(3)] + [frames[0].Omega_r[k] for k in range(3)]
        self._n_points = len(points)
        self.global_expr = expression(ufl.as_vector(items), np.array([[0.5]]))
        n_local = msh.topology.index_map(1).size_local
        self._eval_cells = np.array([0], dtype=np.int32) if n_local > 0 else np.array([], dtype=np.int32)
        # the section forces and moments (forms.section_resultants) at the fields' nodes (the centreline's)
        self.loads = fem.Function(fem.functionspace(msh, ("Lagrange", system.bm.degree, (6,))))
        self.loads_exprs = []
        nodes = self.loads.function_space.element.interpolation_points
        g = system.globals
        for b, body in enumerate(scene.bodies):
            if not isinstance(body, RigidBody):
                f, df = system.body_fields(b, system.u.fq, g.tip_fields(b, g.gq))
                sec = system.constant_section(forms.section(body, scene.model))
                forces, moments = forms.section_resultants(sec, f, df, scene.model.geometric_stiffening)
                self.loads_exprs.append((expression(ufl.as_vector([*forces, *moments]), nodes),
                                         system.bm.cells[b]))
        flexible = [cells for _, cells in self.loads_exprs]
        self._loads_average = NodalAverage(self.loads, np.concatenate(flexible).astype(np.int32) if flexible
                                           else np.zeros(0, dtype=np.int32))

    def _scalar(self, form) -> float:
        return self.comm.allreduce(fem.assemble_scalar(form), op=MPI.SUM)

    def integrals(self) -> tuple[float, float, float, np.ndarray]:
        """Kinetic, strain and potential energy (J) and the momenta (P, H: 6) of the state, in one
        assembly (:func:`stacked_integrals`)."""
        values = self._integrals()
        return float(values[0]), float(values[1]), float(values[2]), values[3:]

    def energies(self) -> tuple[float, float, float]:
        return self.integrals()[:3]

    def power(self) -> float:
        return self._scalar(self.power_form)

    def dissipation_rate(self) -> float:
        return 0.0 if self.dissipation_form is None else self._scalar(self.dissipation_form)

    def momenta(self) -> np.ndarray:
        return self.integrals()[3]

    def points(self):
        """(origins (N, 3), far ends (N, 3), the direction cosines A (N, 3, 3) of every body (C_1 = A[0]),
        V_o1, omega_1), or None on a rank without cells."""
        if not len(self._eval_cells):
            return None
        values = self.global_expr.eval(self.system.bm.mesh, self._eval_cells).ravel()
        n = self._n_points
        points = values[:3 * n].reshape(n, 3)
        A = values[3 * n:3 * n + 9 * (n // 2)].reshape(n // 2, 3, 3)
        rest = values[3 * n + 9 * (n // 2):]
        return points[:n // 2], points[n // 2:], A, rest[:3], rest[3:6]

    def section_loads(self) -> fem.Function:
        """Section forces and moments at the flexible bodies' nodes (see BodyOutputs.section_loads)."""
        for expr, cells in self.loads_exprs:
            self._loads_average.cellwise.interpolate(expr, cells0=cells)
        return self._loads_average()
