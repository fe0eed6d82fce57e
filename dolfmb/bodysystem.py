"""The body-local hybrid system (issue 8, DESIGN section 6): physics in UFL once, the chain in numpy.

The unknowns and their layout are those of :class:`dolfmb.system.System`:
interior fields ``fq``, ``fw`` and the real-space globals ``gq``, ``gw``
(:mod:`dolfmb.coupling`). What changes is where the chain sits. In
:class:`~dolfmb.system.System` the frames of all bodies are UFL
expressions of the globals, so that body i's integrand holds the whole
chain up to i. Here every flexible body sees only its own *port*: cellwise
(DG0) data on its cells,

    port = (V_o (3), Omega_r (3), tip values (n_f), tip rates (n_f), A g (3), g . R_o (1)),

the frame motion (10, 13), the tip values of its fields (the tip basis
function times them completes the interior fields, as in the old system),
gravity in body axes and the height term of the potential. Section data are
DG0 fields too. The body forms - the field rows (76h-l) and the *port
resultants*, the derivatives of the body's kinetic energy, Lagrangian and
forcing with respect to its port - have one signature for all flexible
bodies of a scene, whatever their number and their place in the chain.

:mod:`dolfmb.chain` gives the port speeds ``s_i = T_i(q) w``, their
derivatives ``Z_i = ds_i/dz`` at fixed ``w`` and the rate ``dT_i/dt``; the
global rows of (57) are then assembled in numpy from the per-body
resultants, in the same variational statement as the old system,

    d/dt (D^T m) + D_h^T m - D_q^T l_q - D_pi^T l_pi - D^T f = 0,

with ``m = dT/dw = sum_i Tp_i^T dT_i/dsigma_i`` (``sigma_i`` = port speeds and
tip rates, ``Tp_i = dsigma_i/dw``), ``l = dL/dz|_w`` and ``f`` the
generalized forces (27, 78). This is the same Lagrangian differentiated
the same way, only by the chain rule: the old system is its oracle.

The Jacobian ``dF/dY + shift dF/d(dY/dt)`` follows the same path: the FE
blocks from UFL derivatives of the body forms; the couplings through the
ports as (FE x DG0) and (DG0 x DG0) UFL derivatives times the derivatives
of the port data by the globals; the derivatives of the numpy chain itself
(its second derivatives) by complex step, which is exact to round-off
(:func:`dolfmb.chain.sweep` takes complex coordinates).

Status (issue 8, first stage): residual and Jacobian equal the old
system's to round-off for every scene kind (``tests/test_bodysystem.py``);
the integrator, the recorder and the linear models still run on
:class:`dolfmb.system.System`. The Jacobian is serial and returns scipy
matrices, and the complex-step columns cost one sweep per global unknown.
"""

from __future__ import annotations

from dataclasses import dataclass

import basix.ufl
import numpy as np
import ufl
from dolfinx import fem, la
from dolfinx.fem import petsc as fem_petsc
from mpi4py import MPI

from . import chain, forms
from .bodies import BodyMesh, build_body_mesh
from .coupling import build_layout
from .scene import FlexibleBody, RigidBody, Scene
from .system import JIT_OPTIONS, RESIDUAL_JIT_OPTIONS

SECTION = ("mass_per_length", "Jxx", "Jyy", "Jzz", "torsion_rigidity", "EIy", "EIz", "kGAy", "kGAz",
           "axial_rigidity", "mass_damping", "stiffness_damping", "origin")


@dataclass
class PortLayout:
    """Components of the DG0 port data of a flexible body (n_f fields)."""

    n_fields: int

    @property
    def V(self) -> slice:
        return slice(0, 3)

    @property
    def Omega(self) -> slice:
        return slice(3, 6)

    @property
    def tip_q(self) -> slice:
        return slice(6, 6 + self.n_fields)

    @property
    def tip_w(self) -> slice:
        return slice(6 + self.n_fields, 6 + 2 * self.n_fields)

    @property
    def gravity(self) -> slice:
        return slice(6 + 2 * self.n_fields, 9 + 2 * self.n_fields)

    @property
    def height(self) -> int:
        return 9 + 2 * self.n_fields

    @property
    def size(self) -> int:
        return 10 + 2 * self.n_fields


def _dg0(msh, n: int) -> fem.FunctionSpace:
    return fem.functionspace(msh, basix.ufl.element("DG", "interval", 0, shape=(n,)))


class BodySystem:
    """Residual of the monolithic hybrid system from body-local forms and the numpy chain."""

    def __init__(self, scene: Scene, comm: MPI.Intracomm = MPI.COMM_WORLD, conservative: bool = True):
        self.scene, self.comm, self.conservative = scene, comm, conservative
        self.bm: BodyMesh = build_body_mesh(scene, comm)
        self.layout = build_layout(scene)
        self.topology = chain.topology(scene, self.layout)
        msh = self.bm.mesh
        nf = self.bm.n_fields
        self.port = PortLayout(nf)

        def real(n: int) -> fem.FunctionSpace:
            return fem.functionspace(msh, basix.ufl.real_element("interval", value_shape=(max(n, 1),)))

        self.spaces = [self.bm.field_space, self.bm.rate_space, real(self.layout.nq), real(self.layout.nw)]
        self.state = [fem.Function(V, name=n) for V, n in zip(self.spaces, ("fq", "fw", "gq", "gw"))]
        self.rates = [fem.Function(V, name=f"{n}_rate") for V, n in zip(self.spaces, ("fq", "fw", "gq", "gw"))]
        P = _dg0(msh, self.port.size)
        self.port_space = P
        self.port_values = fem.Function(P, name="port")
        self.port_rate = fem.Function(P, name="port_rate")
        self.port_plus = fem.Function(P, name="port_plus")
        self.port_minus = fem.Function(P, name="port_minus")
        self.section = fem.Function(_dg0(msh, len(SECTION)), name="section")
        self.dt = fem.Constant(msh, 1.0)
        self.inv_dt = fem.Constant(msh, 1.0)
        self.time = fem.Constant(msh, 0.0)
        self.sign = fem.Constant(msh, 1.0)  # +1 / -1: the momentum resultants at y + sign dt/2 ydot

        self.flexible = [b for b, body in enumerate(scene.bodies) if isinstance(body, FlexibleBody)]
        self.rigid = [b for b, body in enumerate(scene.bodies) if isinstance(body, RigidBody)]
        n_local = msh.topology.index_map(1).size_local + msh.topology.index_map(1).num_ghosts
        self.body_of_cell = np.full(n_local, -1, dtype=np.int64)
        tags = self.bm.cell_tags
        self.body_of_cell[tags.indices] = tags.values - 1
        # driven base: (V_o1, omega_1, C_1, R_o1) at t, its rate, and at t -+ dt/2 (set by the integrator)
        self.prescribed = self.prescribed_rate = self.prescribed_minus = self.prescribed_plus = np.zeros(18)
        self._set_section()
        self._build_forms()
        self._build_global_loads()

    # --- data --------------------------------------------------------------------
    def _set_section(self) -> None:
        values = self.section.x.array.reshape(-1, len(SECTION))
        for b in self.flexible:
            sec = forms.section(self.scene.bodies[b], self.scene.model)
            row = [sec.mass_per_length, *sec.J, sec.torsion_rigidity, *sec.bending_rigidity, *sec.shear_rigidity,
                   sec.axial_rigidity, sec.mass_damping, sec.stiffness_damping, self.bm.offsets[b]]
            values[self.body_of_cell == b] = row
        self.section.x.scatter_forward()

    def _sec(self) -> forms.Section:
        c = {name: self.section[k] for k, name in enumerate(SECTION)}
        return forms.Section(c["mass_per_length"], (c["Jxx"], c["Jyy"], c["Jzz"]), c["torsion_rigidity"],
                             (c["EIy"], c["EIz"]), (c["kGAy"], c["kGAz"]), 0.0, c["axial_rigidity"],
                             c["mass_damping"], c["stiffness_damping"])

    # --- forms -------------------------------------------------------------------
    def _fields(self, interior, tip):
        """Body fields and x-derivatives: interior + phi * tip (tip values from the port)."""
        phi = self.bm.tip_basis
        f = [interior[k] + phi * tip[k] for k in range(self.bm.n_fields)]
        df = [interior[k].dx(0) + phi.dx(0) * tip[k] for k in range(self.bm.n_fields)]
        return f, df

    def _energies(self, fq, fw, port):
        """T, V, gravity potential and the dissipation function of all flexible bodies (densities x measure)."""
        sec, lay, model = self._sec(), self.port, self.scene.model
        x = ufl.SpatialCoordinate(self.bm.mesh)[0] - self.section[SECTION.index("origin")]
        f, df = self._fields(fq, [port[k] for k in range(lay.tip_q.start, lay.tip_q.stop)])
        r, dr = self._fields(fw, [port[k] for k in range(lay.tip_w.start, lay.tip_w.stop)])
        V_o = ufl.as_vector([port[k] for k in range(lay.V.start, lay.V.stop)])
        Omega = ufl.as_vector([port[k] for k in range(lay.Omega.start, lay.Omega.stop)])
        dx = ufl.dx(domain=self.bm.mesh)
        dx_reduced = ufl.dx(domain=self.bm.mesh, metadata={"quadrature_degree": 2 * self.bm.degree - 1})
        raw = [forms.section(self.scene.bodies[b], model) for b in self.flexible]
        T = forms.kinetic_energy_density(sec, x, V_o, Omega, f, r) * dx
        V = forms.bending_torsion_energy_density(sec, df) * dx + forms.shear_energy_density(sec, f, df) * dx_reduced
        if any(s.axial_rigidity > 0 for s in raw):
            V += forms.axial_energy_density(sec, forms.axial_strain(df, model.geometric_stiffening)) * dx_reduced
        potential = None
        if model.has_gravity:
            gravity = ufl.as_vector([port[k] for k in range(lay.gravity.start, lay.gravity.stop)])
            potential = forms.gravity_potential_density(sec.mass_per_length, gravity, port[lay.height], x, f) * dx
        dissipation = []
        if any(s.mass_damping > 0 for s in raw):
            dissipation.append(sec.mass_damping * forms.elastic_kinetic_energy_density(sec, r) * dx)
        if any(s.stiffness_damping > 0 for s in raw):  # beta V evaluated at the strain rates
            beta = sec.stiffness_damping
            rate_energy = beta * forms.bending_torsion_energy_density(sec, dr) * dx
            rate_energy += beta * forms.shear_energy_density(sec, r, dr) * dx_reduced
            if any(s.axial_rigidity > 0 for s in raw):
                eps_rate = forms.axial_strain_rate(df, dr, model.geometric_stiffening)
                rate_energy += beta * forms.axial_energy_density(sec, eps_rate) * dx_reduced
            dissipation.append(rate_energy)
        return T, V, potential, (sum(dissipation[1:], dissipation[0]) if dissipation else None)

    def _load_power(self, fw, port):
        """Power of the distributed loads and actuators (27), body by body; None without loads."""
        lay = self.port
        x = ufl.SpatialCoordinate(self.bm.mesh)[0] - self.section[SECTION.index("origin")]
        r, _ = self._fields(fw, [port[k] for k in range(lay.tip_w.start, lay.tip_w.stop)])
        V_o = ufl.as_vector([port[k] for k in range(lay.V.start, lay.V.stop)])
        Omega = ufl.as_vector([port[k] for k in range(lay.Omega.start, lay.Omega.stop)])
        self.actuator_signals = [(a.name, fem.Constant(self.bm.mesh, 0.0)) for a in self.scene.actuators]
        power = None
        for b in self.flexible:
            name = self.scene.bodies[b].name
            pieces = [(ld.force, ld.torque, None) for ld in self.scene.loads if ld.body == name]
            pieces += [(a.force, a.torque, c) for a, (_, c) in zip(self.scene.actuators, self.actuator_signals)
                       if a.body == name]
            if not pieces:
                continue

            def to_ufl(v):
                return float(v) if isinstance(v, (int, float)) else v.evaluate(x, self.time, ufl)

            force = sum((ufl.as_vector([to_ufl(v) for v in fo]) * (1 if c is None else c) for fo, _, c in pieces),
                        ufl.as_vector([0.0, 0.0, 0.0]))
            torque = sum((ufl.as_vector([to_ufl(v) for v in to]) * (1 if c is None else c) for _, to, c in pieces),
                         ufl.as_vector([0.0, 0.0, 0.0]))
            measure = ufl.Measure("dx", domain=self.bm.mesh, subdomain_data=self.bm.cell_tags)(b + 1)
            term = forms.distributed_power_density(force, torque, x, V_o, Omega, r) * measure
            power = term if power is None else power + term
        return power

    def _build_forms(self):
        fq, fw, _, _ = self.state
        fq_rate, fw_rate, _, _ = self.rates
        port = self.port_values
        nf = self.bm.n_fields
        t_fq = ufl.TestFunction(self.spaces[0])
        t_fw = ufl.TestFunction(self.spaces[1])
        t_fw_vec = ufl.as_vector([t_fw[k] for k in range(nf)])
        zeta = ufl.TestFunction(self.port_space)
        T, V, potential, dissipation = self._energies(fq, fw, port)
        L = T - V if potential is None else T - V - potential
        forcing = None if dissipation is None else -dissipation
        loads = self._load_power(fw, port)
        forcing = loads if forcing is None else (forcing if loads is None else forcing + loads)

        def rate(form):
            if self.conservative:
                half = 0.5 * self.dt
                plus = {fq: fq + half * fq_rate, fw: fw + half * fw_rate, port: self.port_plus}
                minus = {fq: fq - half * fq_rate, fw: fw - half * fw_rate, port: self.port_minus}
                return self.inv_dt * (ufl.replace(form, plus) - ufl.replace(form, minus))
            return (ufl.derivative(form, fq, fq_rate) + ufl.derivative(form, fw, fw_rate)
                    + ufl.derivative(form, port, self.port_rate))

        field_kinematics = ufl.inner(t_fq, fq_rate - fw) * ufl.dx(domain=self.bm.mesh)
        field_dynamics = rate(ufl.derivative(T, fw, t_fw)) - ufl.derivative(L, fq, t_fw_vec)
        if forcing is not None:
            field_dynamics -= ufl.derivative(forcing, fw, t_fw)
        half = 0.5 * self.dt
        self._port_shift = fem.Function(self.port_space, name="port_shift")
        shifted = {fq: fq + self.sign * half * fq_rate, fw: fw + self.sign * half * fw_rate, port: self._port_shift}
        momentum = ufl.derivative(T, port, zeta)
        self.ufl_forms = {"field_kinematics": field_kinematics, "field_dynamics": field_dynamics,
                          "lagrangian": ufl.derivative(L, port, zeta)}
        if self.conservative:  # momentum resultants at y + sign dt/2 ydot (the port of that state in _port_shift)
            self.ufl_forms["momentum_shifted"] = ufl.replace(momentum, shifted)
        else:
            self.ufl_forms["momentum"] = momentum
            self.ufl_forms["momentum_rate"] = rate(momentum)
        if forcing is not None:
            self.ufl_forms["forcing"] = ufl.derivative(forcing, port, zeta)
        self.forms = {name: fem.form(form, jit_options=RESIDUAL_JIT_OPTIONS) for name, form in self.ufl_forms.items()}
        self._port_vector = fem.Function(self.port_space)
        self._field_rows = [fem.Function(V).x for V in self.spaces[:2]]  # work vectors of residual_blocks
        self._rigid_mass = {b: _rigid_mass_matrix(self.scene.bodies[b]) for b in self.rigid}
        self._rigid_gravity = {b: _rigid_gravity_gradient(self.scene.bodies[b]) for b in self.rigid}

    # --- port data and resultants -----------------------------------------------
    def _port_rows(self, frames: chain.Frames, gq: np.ndarray, gw: np.ndarray) -> np.ndarray:
        """(N, port size) port data of every body from a sweep and the globals."""
        lay = self.port
        rows = np.zeros((len(self.scene.bodies), lay.size), dtype=np.result_type(frames.s, gq, gw))
        rows[:, :6] = frames.s
        g = np.asarray(self.scene.model.gravity, dtype=float)
        rows[:, lay.gravity] = frames.A @ g
        rows[:, lay.height] = frames.R @ g
        for b in self.flexible:
            slot = self.layout.get(f"tip{b + 1}")
            comps = list(slot.components)
            rows[b, lay.tip_q.start + np.array(comps)] = gq[slot.q]
            rows[b, lay.tip_w.start + np.array(comps)] = gw[slot.w]
        return rows

    def _set_port(self, function: fem.Function, rows: np.ndarray) -> None:
        values = function.x.array.reshape(-1, self.port.size)
        inside = self.body_of_cell >= 0
        values[inside] = rows[self.body_of_cell[inside]]

    def _resultants(self, form) -> np.ndarray:
        """Assemble a port-resultant form and sum it per body: (N, port size)."""
        vec = self._port_vector.x
        vec.array[:] = 0.0
        fem.assemble_vector(vec.array, form)
        vec.scatter_reverse(la.InsertMode.add)
        n_owned = self.port_space.dofmap.index_map.size_local
        cells = vec.array.reshape(-1, self.port.size)[:n_owned]
        owners = self.body_of_cell[:n_owned]
        out = np.zeros((len(self.scene.bodies), self.port.size))
        np.add.at(out, owners[owners >= 0], cells[owners >= 0])
        return self.comm.allreduce(out, op=MPI.SUM)

    # --- loads of the global rows -------------------------------------------------
    def _build_global_loads(self) -> None:
        """Hinge torques, base loads and actuator signals: values set by :meth:`update_loads`."""
        from .integrate import load_source  # integrate imports the systems

        self.load_laws: list[tuple[np.ndarray, int, object]] = []  # (target, index, law or callable)
        self.joint_torque = {}
        for name, joint in self.joints():
            values = np.zeros(len(joint.torques))
            self.joint_torque[name] = values
            self.load_laws += [(values, k, law) for k, law in enumerate(joint.torques)]
        self.base_load = None
        if self.scene.base.kind == "free":
            self.base_load = np.zeros(6)
            laws = tuple(self.scene.base.force) + tuple(self.scene.base.torque)
            self.load_laws += [(self.base_load, k, law) for k, law in enumerate(laws)]
        names = {id(values): name for name, values in self.joint_torque.items()}
        axes = [f"{kind}_{axis}" for kind in ("force", "torque") for axis in "xyz"]
        self.load_sources = [load_source(f"base.{axes[k]}" if target is self.base_load
                                         else f"{names[id(target)]}.torque{k + 1}", self.scene)
                             for target, k, _ in self.load_laws]
        self.actuator_sources = [load_source(f"actuator.{name}", self.scene) for name, _ in self.actuator_signals]

    def joints(self) -> list[tuple[str, object]]:
        """(slot name, Joint) of the ground hinge and the hinges between bodies with degrees of freedom."""
        joints = [("joint1", self.scene.base.joint)] if self.layout.has("joint1") else []
        return joints + [(f"joint{k + 2}", j) for k, j in enumerate(self.scene.hinges) if j.kind != "fixed"]

    def update_loads(self, t: float, state_callback=None, laws: bool = True) -> None:
        """Evaluate time laws at ``t`` (unless ``laws`` is False); callables get ``(t, state)``, with the
        checks of :func:`dolfmb.integrate.evaluate_load` (as :meth:`dolfmb.system.System.update_loads`)."""
        from .integrate import evaluate_load

        self.time.value = t
        for (target, k, law), (source, unit) in zip(self.load_laws, self.load_sources):
            value = evaluate_load(law, t, state_callback, source, unit, laws)
            if value is not None:
                target[k] = value
        for (_, const), actuator, (source, unit) in zip(self.actuator_signals, self.scene.actuators,
                                                        self.actuator_sources):
            value = evaluate_load(actuator.signal, t, state_callback, source, unit, laws)
            if value is not None:
                const.value = value

    # --- the global rows -------------------------------------------------------------
    def directions(self, q: np.ndarray, w: np.ndarray):
        """Test directions as matrices over the speed tests: ``D``, ``D_h`` (nw x nw), ``D_q`` (nq x nw),
        ``D_pi`` (npert x nw) - :meth:`dolfmb.system.System._directions` in numpy."""
        lay = self.layout
        dtype = np.result_type(q, w)  # complex for complex-step derivatives
        D = np.eye(lay.nw, dtype=dtype)
        Dh = np.zeros((lay.nw, lay.nw), dtype=dtype)
        Dq = np.zeros((lay.nq, lay.nw), dtype=dtype)
        Dpi = np.zeros((lay.npert, lay.nw), dtype=dtype)
        for slot in lay.slots:
            w0 = slot.w.start
            if slot.kind == "base-free":
                qs = q[slot.q]
                A1 = chain.quaternion_dcm(qs[3:7])[0]
                KR = chain.skew(qs[:3])
                D[w0:w0 + 3, w0:w0 + 3] = A1  # D_V = A1 (dP + dH x R1), D_W = A1 dH
                D[w0:w0 + 3, w0 + 3:w0 + 6] = -A1 @ KR
                D[w0 + 3:w0 + 6, w0:w0 + 3] = 0.0
                D[w0 + 3:w0 + 6, w0 + 3:w0 + 6] = A1
                Dq[slot.q.start:slot.q.start + 3, w0:w0 + 3] = np.eye(3)
                Dq[slot.q.start:slot.q.start + 3, w0 + 3:w0 + 6] = -KR
                Dpi[slot.pert, w0 + 3:w0 + 6] = A1
            elif slot.kind == "spherical":
                Dh[slot.w, slot.w] = -chain.skew(w[slot.w])  # t x omega
                Dpi[slot.pert, slot.w] = np.eye(3)
            else:
                n = slot.w.stop - slot.w.start
                Dq[slot.q, slot.w] = np.eye(n)
        return D, Dh, Dq, Dpi

    def direction_rate(self, q: np.ndarray, q_rate: np.ndarray) -> np.ndarray:
        """``dD/dt`` along the coordinate rate (only the free base's directions depend on the state)."""
        out = np.zeros((self.layout.nw, self.layout.nw), dtype=np.result_type(q, q_rate))
        for slot in self.layout.slots:
            if slot.kind == "base-free":
                w0 = slot.w.start
                qs, qd = q[slot.q], q_rate[slot.q]
                A1, dA1 = chain.quaternion_dcm(qs[3:7])
                A1_rate = dA1 @ qd[3:7]
                KR, KR_rate = chain.skew(qs[:3]), chain.skew(qd[:3])
                out[w0:w0 + 3, w0:w0 + 3] = A1_rate
                out[w0:w0 + 3, w0 + 3:w0 + 6] = -A1_rate @ KR - A1 @ KR_rate
                out[w0 + 3:w0 + 6, w0 + 3:w0 + 6] = A1_rate
        return out

    def kinematic_rows(self, q, w, q_rate) -> np.ndarray:
        """``dq/dt - B(q) w`` (41b, 76a-d) of the globals."""
        out = np.empty(self.layout.nq, dtype=np.result_type(q, w, q_rate))
        for slot in self.layout.slots:
            qs, ws, qd = q[slot.q], w[slot.w], q_rate[slot.q]
            if slot.kind == "base-free":
                A1 = chain.quaternion_dcm(qs[3:7])[0]
                out[slot.q.start:slot.q.start + 3] = qd[:3] - A1.T @ ws[:3]
                out[slot.q.start + 3:slot.q.stop] = qd[3:7] - _quaternion_rate(qs[3:7], ws[3:6])
            elif slot.kind == "spherical":
                out[slot.q] = qd - _quaternion_rate(qs, ws)
            else:
                out[slot.q] = qd - ws
        return out

    def _sigma(self) -> np.ndarray:
        """Port components that are speeds: V_o, Omega_r and the tip rates."""
        return np.r_[0:6, self.port.tip_w.start:self.port.tip_w.stop]

    def speed_map(self, T: np.ndarray, b: int, tips: bool = True) -> np.ndarray:
        """``Tp_b = dsigma_b/dw`` (6 + n_f, nw): frame speeds, then the tip rates of flexible body ``b``.

        With ``tips=False`` the (constant) tip rows are left zero: the map of a rate ``dT/dt``.
        """
        out = np.zeros((6 + self.bm.n_fields, self.layout.nw), dtype=T.dtype)
        out[:6] = T[b]
        if tips:
            slot = self.layout.get(f"tip{b + 1}")
            for i, comp in enumerate(slot.components):
                out[6 + comp, slot.w.start + i] = 1.0
        return out

    def _through_speeds(self, T: np.ndarray, resultant: np.ndarray, tips: bool = True) -> np.ndarray:
        """``sum_b Tp_b^T r_b[sigma]``: a speed-conjugate resultant mapped to the global speeds."""
        sigma = self._sigma()
        out = 0.0
        for b in self.flexible:
            out = out + np.tensordot(self.speed_map(T, b, tips), resultant[b, sigma], axes=(0, 0))
        return out

    def _rigid_momentum(self, frames: chain.Frames) -> np.ndarray:
        """``sum_b T_b^T M_b s_b`` of the rigid bodies (forms.rigid_kinetic_energy)."""
        out = np.zeros(self.layout.nw, dtype=frames.T.dtype)
        for b in self.rigid:
            out = out + frames.T[b].T @ (self._rigid_mass[b] @ frames.s[b])
        return out

    def coordinate_gradient(self, frames: chain.Frames, lagrangian: np.ndarray, q: np.ndarray,
                            direct: bool = True) -> np.ndarray:
        """``l = dL/dz`` at fixed w (nz, ...): through the port speeds, the tip values and gravity; with
        ``direct`` also the rigid bodies and the hinge springs (terms that need no resultant)."""
        lay = self.port
        g = np.asarray(self.scene.model.gravity, dtype=float)
        out = 0.0
        for b in self.flexible:
            out = out + np.tensordot(frames.Z[b], lagrangian[b, :6], axes=(0, 0))
            out = out + np.tensordot(np.einsum("ijk,j->ik", frames.dA[b], g), lagrangian[b, lay.gravity], axes=(0, 0))
            out = out + np.tensordot(g @ frames.dR[b], lagrangian[b, lay.height], axes=0)
            slot = self.layout.get(f"tip{b + 1}")
            tip = np.zeros((self.topology.nz,) + lagrangian.shape[2:], dtype=lagrangian.dtype)
            tip[slot.q] = lagrangian[b, lay.tip_q.start + np.array(slot.components)]
            out = out + tip
        if direct:
            for b in self.rigid:
                out = out + frames.Z[b].T @ (self._rigid_mass[b] @ frames.s[b])
                # L = T - P with P(A g, g . R_o) of forms.rigid_gravity_potential (linear in both)
                dP = self._rigid_gravity[b]
                out = out - (np.einsum("ijk,j->ik", frames.dA[b], g).T @ dP[:3] + (g @ frames.dR[b]) * dP[3])
            springs = np.zeros(self.topology.nz, dtype=q.dtype)
            for name, joint in self.joints():
                slot = self.layout.get(name)
                for k, (stiffness, neutral) in enumerate(zip(joint.stiffness or (), joint.neutral_angles or ())):
                    springs[slot.q.start + k] -= stiffness * (q[slot.q.start + k] - neutral)
            out = out + springs
        return out

    def direct_force(self, frames: chain.Frames, w: np.ndarray) -> np.ndarray:
        """Generalized forces that need no resultant: hinge torques and dampers, base loads (27)."""
        f = np.zeros(self.layout.nw, dtype=np.result_type(w, frames.T))
        for name, joint in self.joints():
            slot = self.layout.get(name)
            f[slot.w.start:slot.w.start + len(self.joint_torque[name])] += self.joint_torque[name]
            for k, c in enumerate(joint.damping):
                f[slot.w.start + k] -= c * w[slot.w.start + k]
        if self.base_load is not None:
            f += frames.T[0].T @ self.base_load
        return f

    # --- kinematics, ports and resultants of a state ----------------------------------
    def _globals(self):
        lay = self.layout
        gq, gw = self.state[2].x.array[:lay.nq], self.state[3].x.array[:lay.nw]
        gq_rate, gw_rate = self.rates[2].x.array[:lay.nq], self.rates[3].x.array[:lay.nw]
        return gq.copy(), gw.copy(), gq_rate.copy(), gw_rate.copy()

    def kinematics(self, q, w, q_rate, w_rate, end_derivatives: bool = False) -> dict:
        """The sweeps the residual needs: ``"y"`` with its z-derivatives (and, for alpha, its rates);
        for the midpoint rule also ``"plus"`` and ``"minus"`` at ``y +- dt/2 ydot``. Values: (frames, q, w)."""
        top = self.topology
        if not self.conservative:
            frames = chain.sweep(top, q, w, self.prescribed, derivatives=True, q_rate=q_rate, w_rate=w_rate,
                                 prescribed_rate=self.prescribed_rate)
            return {"y": (frames, q, w)}
        kin = {"y": (chain.sweep(top, q, w, self.prescribed, derivatives=True), q, w)}
        h = 0.5 * float(self.dt.value)
        for key, sign, data in (("plus", 1, self.prescribed_plus), ("minus", -1, self.prescribed_minus)):
            qs, ws = q + sign * h * q_rate, w + sign * h * w_rate
            kin[key] = (chain.sweep(top, qs, ws, data, derivatives=end_derivatives), qs, ws)
        return kin

    def port_rate_rows(self, frames: chain.Frames, q_rate: np.ndarray, w_rate: np.ndarray) -> np.ndarray:
        """(N, port size) rates of the port data (alpha): ds/dt, the tip rates; gravity terms need none."""
        rows = np.zeros((len(self.scene.bodies), self.port.size), dtype=np.result_type(frames.s_rate, q_rate, w_rate))
        rows[:, :6] = frames.s_rate
        for b in self.flexible:
            slot = self.layout.get(f"tip{b + 1}")
            comps = np.array(slot.components)
            rows[b, self.port.tip_q.start + comps] = q_rate[slot.q]
            rows[b, self.port.tip_w.start + comps] = w_rate[slot.w]
        return rows

    def set_ports(self, kin: dict, q_rate: np.ndarray, w_rate: np.ndarray) -> None:
        """Port data of the state (and of its rate, or of the ends y +- dt/2 ydot) on the body cells."""
        frames, q, w = kin["y"]
        self._set_port(self.port_values, self._port_rows(frames, q, w))
        if self.conservative:
            for key, function in (("plus", self.port_plus), ("minus", self.port_minus)):
                fr, qs, ws = kin[key]
                self._set_port(function, self._port_rows(fr, qs, ws))
        else:
            self._set_port(self.port_rate, self.port_rate_rows(frames, q_rate, w_rate))

    def resultants(self) -> dict[str, np.ndarray]:
        """Port resultants summed per body, (N, port size) each: ``lagrangian`` dL/dport, ``forcing``,
        and ``momentum`` dT/dport with ``momentum_rate`` (alpha) or ``momentum_plus``/``_minus`` at
        ``y +- dt/2 ydot`` (midpoint)."""
        res = {"lagrangian": self._resultants(self.forms["lagrangian"])}
        if "forcing" in self.forms:
            res["forcing"] = self._resultants(self.forms["forcing"])
        if self.conservative:
            for key, sign, function in (("momentum", 0, self.port_values), ("momentum_plus", 1, self.port_plus),
                                        ("momentum_minus", -1, self.port_minus)):
                self.sign.value = float(sign)
                self._port_shift.x.array[:] = function.x.array
                res[key] = self._resultants(self.forms["momentum_shifted"])
        else:
            res["momentum"] = self._resultants(self.forms["momentum"])
            res["momentum_rate"] = self._resultants(self.forms["momentum_rate"])
        return res

    # --- the global rows ---------------------------------------------------------------
    def global_dynamics(self, kin: dict, q_rate: np.ndarray, res: dict, direct: bool = True) -> np.ndarray:
        """Rows (57) of the speeds: ``d/dt (D^T m) + D_h^T m - D_q^T l_q - D_pi^T l_pi - D^T f``.

        Linear in the resultants ``res`` (arrays (N, P) or (N, P, k) -> rows (nw,) or (nw, k)); with
        ``direct`` the terms that need no resultant are added (rigid bodies, springs, hinge loads).
        """
        frames, q, w = kin["y"]
        nq = self.layout.nq
        D, Dh, Dq, Dpi = self.directions(q, w)
        m = self._through_speeds(frames.T, res["momentum"]) + (self._rigid_momentum(frames) if direct else 0.0)
        if self.conservative:
            rate = 0.0
            for key, sign in (("plus", 1), ("minus", -1)):
                fr, qs, ws = kin[key]
                ms = self._through_speeds(fr.T, res[f"momentum_{key}"]) + (self._rigid_momentum(fr) if direct else 0.0)
                rate = rate + sign * (self.directions(qs, ws)[0].T @ ms)
            rate = rate * float(self.inv_dt.value)
        else:
            m_rate = (self._through_speeds(frames.T_rate, res["momentum"], tips=False)
                      + self._through_speeds(frames.T, res["momentum_rate"]))
            if direct:
                for b in self.rigid:
                    M = self._rigid_mass[b]
                    m_rate = m_rate + frames.T_rate[b].T @ (M @ frames.s[b]) + frames.T[b].T @ (M @ frames.s_rate[b])
            rate = self.direction_rate(q, q_rate).T @ m + D.T @ m_rate
        ell = self.coordinate_gradient(frames, res["lagrangian"], q, direct)
        f = self._through_speeds(frames.T, res["forcing"]) if "forcing" in res else 0.0
        if direct:
            f = f + self.direct_force(frames, w)
        forces = 0.0 if np.isscalar(f) else D.T @ f  # no loads, damping or hinge loads on these rows
        return rate + Dh.T @ m - Dq.T @ ell[:nq] - Dpi.T @ ell[nq:] - forces

    # --- the whole residual --------------------------------------------------------
    def residual_blocks(self) -> list[np.ndarray]:
        """The four residual blocks at the loaded state, rates and time data (no boundary rows).

        FE blocks as local arrays of the owned and ghost dofs (ghost contributions
        not yet summed), global blocks as numpy vectors (every rank).
        """
        q, w, q_rate, w_rate = self._globals()
        kin = self.kinematics(q, w, q_rate, w_rate)
        self.set_ports(kin, q_rate, w_rate)
        blocks = []
        for name, vec in zip(("field_kinematics", "field_dynamics"), self._field_rows):
            vec.array[:] = 0.0
            fem.assemble_vector(vec.array, self.forms[name])
            blocks.append(vec.array.copy())
        res = self.resultants()
        blocks += [self.kinematic_rows(q, w, q_rate), self.global_dynamics(kin, q_rate, res)]
        return blocks


    # --- the Jacobian -------------------------------------------------------------------
    def port_functions(self) -> dict[str, fem.Function]:
        """The port data a state's residual depends on, by name."""
        if self.conservative:
            return {"port": self.port_values, "port_plus": self.port_plus, "port_minus": self.port_minus}
        return {"port": self.port_values, "port_rate": self.port_rate}

    def _build_jacobian_forms(self) -> None:
        """dF/dU + shift dF/d(dU/dt) of every residual and resultant form: by the fields (UFL), and by
        the port data (DG0 trial functions), dropping what vanishes identically."""
        from ufl.algorithms import expand_derivatives

        self.shift = fem.Constant(self.bm.mesh, 1.0)
        fq, fw, _, _ = self.state
        fq_rate, fw_rate, _, _ = self.rates
        trials = {"fq": ufl.TrialFunction(self.spaces[0]), "fw": ufl.TrialFunction(self.spaces[1])}
        port_trial = ufl.TrialFunction(self.port_space)
        ports = dict(self.port_functions(), port_shift=self._port_shift)
        self.jacobian_forms = {}
        for name, form in self.ufl_forms.items():
            for field, f, rate in (("fq", fq, fq_rate), ("fw", fw, fw_rate)):
                block = expand_derivatives(ufl.derivative(form, f, trials[field])
                                           + self.shift * ufl.derivative(form, rate, trials[field]))
                if not block.empty():
                    self.jacobian_forms[name, field] = fem.form(block, jit_options=JIT_OPTIONS)
            for key, function in ports.items():
                block = expand_derivatives(ufl.derivative(form, function, port_trial))
                if not block.empty():
                    self.jacobian_forms[name, key] = fem.form(block, jit_options=JIT_OPTIONS)
        n_owned = self.port_space.dofmap.index_map.size_local
        owners = self.body_of_cell[:n_owned]
        P, n = self.port.size, len(self.scene.bodies)
        cells = np.flatnonzero(owners >= 0)
        rows = (owners[cells][:, None] * P + np.arange(P)).ravel()
        cols = (cells[:, None] * P + np.arange(P)).ravel()
        import scipy.sparse

        # per-body sums of the cellwise port dofs: (N P) x (cells P)
        self._body_sum = scipy.sparse.csr_matrix((np.ones(rows.size), (rows, cols)), shape=(n * P, n_owned * P))

    def _matrix(self, key) -> object:
        """A Jacobian form assembled through PETSc (blocks of unequal block size), as scipy CSR (serial)."""
        import scipy.sparse

        A = fem_petsc.assemble_matrix(self.jacobian_forms[key])
        A.assemble()
        indptr, indices, values = A.getValuesCSR()
        out = scipy.sparse.csr_matrix((values.copy(), indices.copy(), indptr.copy()), shape=A.getSize())
        A.destroy()
        return out

    def port_derivatives(self, q, w, q_rate, w_rate, shift: float):
        """d(port data)/d(gq, gw) + shift d/d(dgq/dt, dgw/dt), (N, P, nq + nw) per port function,
        and the complex-step columns of the global rows at fixed resultants."""
        nq, nw = self.layout.nq, self.layout.nw
        h = 1e-30
        res = self.resultants()
        columns = {name: np.zeros((len(self.scene.bodies), self.port.size, nq + nw)) for name in self.port_functions()}
        kinematic = np.zeros((nq, nq + nw))
        dynamic = np.zeros((nw, nq + nw))
        for k in range(nq + nw):
            e = np.zeros(nq + nw, dtype=complex)
            e[k] = 1j * h
            qc, wc = q + e[:nq], w + e[nq:]
            qrc, wrc = q_rate + shift * e[:nq], w_rate + shift * e[nq:]
            kin = self.kinematics(qc, wc, qrc, wrc)
            frames = kin["y"][0]
            columns["port"][:, :, k] = self._port_rows(frames, qc, wc).imag / h
            if self.conservative:
                for key in ("plus", "minus"):
                    fr, qs, ws = kin[key]
                    columns[f"port_{key}"][:, :, k] = self._port_rows(fr, qs, ws).imag / h
            else:
                columns["port_rate"][:, :, k] = self.port_rate_rows(frames, qrc, wrc).imag / h
            kinematic[:, k] = self.kinematic_rows(qc, wc, qrc).imag / h
            dynamic[:, k] = self.global_dynamics(kin, qrc, res).imag / h
        return columns, kinematic, dynamic

    def jacobian_blocks(self, shift: float) -> list[list[object]]:
        """dF/dY + shift dF/d(dY/dt) at the loaded state by the chain rule (serial; no boundary rows).

        FE x FE blocks sparse (scipy CSR), the others dense: rows and columns of the globals are the
        coordinates gq and the speeds gw in the layout's order.
        """
        if not hasattr(self, "jacobian_forms"):
            self._build_jacobian_forms()
        self.shift.value = shift
        nq, nw = self.layout.nq, self.layout.nw
        N, P = len(self.scene.bodies), self.port.size
        q, w, q_rate, w_rate = self._globals()
        kin = self.kinematics(q, w, q_rate, w_rate, end_derivatives=True)
        self.set_ports(kin, q_rate, w_rate)
        dport, kinematic, dynamic = self.port_derivatives(q, w, q_rate, w_rate, shift)
        S = self._body_sum
        blocks = [[None] * 4 for _ in range(4)]
        for row, name in ((0, "field_kinematics"), (1, "field_dynamics")):
            for col, field in ((0, "fq"), (1, "fw")):
                if (name, field) in self.jacobian_forms:
                    blocks[row][col] = self._matrix((name, field))
            border = 0.0
            for key, columns in dport.items():
                if (name, key) in self.jacobian_forms:
                    border = border + (self._matrix((name, key)) @ S.T) @ columns.reshape(N * P, nq + nw)
            if not np.isscalar(border):
                blocks[row][2], blocks[row][3] = border[:, :nq], border[:, nq:]
        blocks[2][2], blocks[2][3] = kinematic[:, :nq], kinematic[:, nq:]

        # global rows: through the resultants (linear) and directly (complex step at fixed resultants)
        by_fields, by_ports = {}, {}
        for res_name, sign, port_key in self._resultant_sources():
            form_name = "momentum_shifted" if sign is not None else res_name
            if sign is not None:
                self.sign.value = float(sign)
                self._port_shift.x.array[:] = self.port_functions()[port_key].x.array
            for field in ("fq", "fw"):
                if (form_name, field) in self.jacobian_forms:
                    n_field = self.spaces[0 if field == "fq" else 1].dofmap.index_map.size_local * self.bm.n_fields
                    mat = (S @ self._matrix((form_name, field))).toarray()[:, :n_field]
                    by_fields.setdefault(field, {})[res_name] = mat.reshape(N, P, -1)
            total = np.zeros((N * P, nq + nw))
            keys = [("port_shift", port_key)] if sign is not None else [(k, k) for k in dport]
            for form_key, data_key in keys:
                if (form_name, form_key) in self.jacobian_forms:
                    total += (S @ self._matrix((form_name, form_key)) @ S.T) @ dport[data_key].reshape(N * P, -1)
            by_ports[res_name] = total.reshape(N, P, -1)
        names = [r for r, _, _ in self._resultant_sources()]
        for col, field in ((0, "fq"), (1, "fw")):
            parts = by_fields.get(field, {})
            if parts:
                n_field = next(iter(parts.values())).shape[2]
                full = {r: parts.get(r, np.zeros((N, P, n_field))) for r in names}
                blocks[3][col] = self.global_dynamics(kin, q_rate, full, direct=False)
        through_ports = self.global_dynamics(kin, q_rate, by_ports, direct=False)
        blocks[3][2] = dynamic[:, :nq] + through_ports[:, :nq]
        blocks[3][3] = dynamic[:, nq:] + through_ports[:, nq:]
        return blocks

    def _resultant_sources(self) -> list[tuple[str, int | None, str]]:
        """(resultant, sign of the shifted momentum form or None, the port data it is evaluated on)."""
        out = [("lagrangian", None, "port")]
        if "forcing" in self.forms:
            out.append(("forcing", None, "port"))
        if self.conservative:
            out += [("momentum", 0, "port"), ("momentum_plus", 1, "port_plus"), ("momentum_minus", -1, "port_minus")]
        else:
            out += [("momentum", None, "port"), ("momentum_rate", None, "port")]
        return out


def _quaternion_rate(q: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """``dq/dt = 1/2 q (x) (0, omega)``, omega in body axes (:func:`dolfmb.rotations.quaternion_rate`)."""
    q0, qv = q[0], q[1:]
    return np.concatenate([[-0.5 * qv @ omega], 0.5 * (q0 * omega + np.cross(qv, omega))])


def _constant_value(expr) -> float:
    """The value of a UFL expression of literals (no coefficients)."""
    from ufl.algorithms import expand_derivatives
    from ufl.algorithms.apply_algebra_lowering import apply_algebra_lowering

    return float(expand_derivatives(apply_algebra_lowering(expr)))


def _rigid_gravity_gradient(body: RigidBody) -> np.ndarray:
    """``dP/d(A g)`` (3) and ``dP/d(g . R_o)`` of :func:`dolfmb.forms.rigid_gravity_potential` (constants)."""
    port = ufl.variable(ufl.as_vector([ufl.constantvalue.FloatValue(0.0)] * 4))
    P = forms.rigid_gravity_potential(ufl.as_ufl(float(body.mass)), ufl.as_vector([float(c) for c in body.com]),
                                      ufl.as_vector([port[k] for k in range(3)]), port[3])
    grad = ufl.diff(P, port)
    return np.array([_constant_value(grad[k]) for k in range(4)])


def _rigid_mass_matrix(body: RigidBody) -> np.ndarray:
    """The 6 x 6 mass matrix about the hinge point: the Hessian of :func:`dolfmb.forms.rigid_kinetic_energy`.

    T is quadratic in (V_o, Omega_r); its Hessian is taken by UFL on constants and
    evaluated by UFL's own expression evaluator, so the physics stays in forms.py.
    """
    speeds = ufl.variable(ufl.as_vector([ufl.constantvalue.FloatValue(0.0)] * 6))
    T = forms.rigid_kinetic_energy(ufl.as_ufl(float(body.mass)), ufl.as_vector([float(c) for c in body.com]),
                                   ufl.as_matrix([[float(v) for v in row] for row in body.inertia]),
                                   ufl.as_vector([speeds[k] for k in range(3)]),
                                   ufl.as_vector([speeds[k] for k in range(3, 6)]))
    H = ufl.diff(ufl.diff(T, speeds), speeds)
    return np.array([[_constant_value(H[i, j]) for j in range(6)] for i in range(6)])
