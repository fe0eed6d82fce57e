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

The numpy parts are batch-agnostic (leading axes, as in :mod:`dolfmb.chain`): the
Jacobian's complex-step columns, one per global unknown, are one batched evaluation of
the sweeps and the global rows, and its rows through the resultants one batched
backward sweep, its global rows by the resultants the rows of unit resultants
(:meth:`BodySystem.resultant_rows`, once per Jacobian).

Status (issue 8): residual and Jacobian equal the old system's to round-off for
every scene kind, and runs through :func:`dolfmb.simulate.simulate` give the same
channels to the Newton tolerance (``tests/test_bodysystem.py``). ``simulate`` and
the linear models (:mod:`dolfmb.statespace`) use this system for
:data:`dolfmb.simulate.BODY_LOCAL_FROM` or more bodies, serial and under MPI (each
rank assembles its share of the Jacobian).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import basix.ufl
import numpy as np
import scipy.sparse
import ufl
from dolfinx import cpp as _cpp
from dolfinx import fem, la
from dolfinx.fem import petsc as fem_petsc
from mpi4py import MPI
from petsc4py import PETSc

from . import chain, forms
from .bodies import BodyMesh, NodalAverage, build_body_mesh
from .coupling import build_layout
from .jitcache import compiled_derivative, derivation, expression
from .scene import FlexibleBody, RigidBody, Scene
from .system import RESIDUAL_JIT_OPTIONS, System, Unknowns, interior_conditions, shifted_derivative

#: Complex-step columns of the Jacobian's speeds evaluated in one batch (memory N x COLUMN_CHUNK x 6 x nw).
COLUMN_CHUNK = 64
#: Complex-step columns of the coordinates in one batch: their sweeps carry the speeds alone (no ``T``),
#: memory ~N x COORDINATE_CHUNK x 12 x 12.
COORDINATE_CHUNK = 256
#: The body-local Jacobian forms are few and the same for any number of bodies: compiled with the
#: residual forms' flags (``DOLFMB_RESIDUAL_CFLAGS``, default ``-O2``), not the whole-chain system's
#: ``-O0`` (benchmarks/NOTES.md, "Body-local system (issue 8)": their assembly ~1.6x faster, the cold build ~1 s longer).
JACOBIAN_JIT_OPTIONS = RESIDUAL_JIT_OPTIONS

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


@dataclass
class JacobianParts:
    """The body-local Jacobian ``[[A, B], [C, G]]`` by its factors (:meth:`BodySystem.jacobian_parts`).

    ``A = fe`` (the 2 x 2 FE blocks, sparse; ``None`` where zero), the borders ``B = fe_by_ports @
    ports_by_globals`` (FE rows by the globals gq, gw) and ``C = rows_by_resultants @ resultants_by_fe``
    (the global rows (57) by the FE dofs; zero in the kinematic rows), ``G = global_block``. Each body's
    FE rows depend on the globals through its own port only: ``fe_by_ports[k]`` (FE rows of block k by
    the N x ``port_width`` stacked port data, sparse, nonzero in the body's own columns) and
    ``ports_by_globals`` (N ``port_width`` x (nq + nw), dense); and the global rows on its FE dofs through
    its own resultants only: ``resultants_by_fe[k]`` (N x ``resultant_width`` by the FE dofs of block k,
    sparse) and ``rows_by_resultants`` (nw x N ``resultant_width``). The borders are low rank per body."""

    fe: list[list[object]]
    fe_by_ports: list[object]
    ports_by_globals: np.ndarray
    rows_by_resultants: np.ndarray
    resultants_by_fe: list[object]
    global_block: np.ndarray
    port_width: int
    resultant_width: int
    #: (N, resultant_width, port_width): each body's resultants by its port data (its cells' sum), of
    #: which the global block's part through the ports is ``rows_by_resultants @ (resultants_by_ports @
    #: ports_by_globals)`` body by body (:func:`through_ports`); None where the resultants do not depend
    #: on the port data
    resultants_by_ports: np.ndarray | None = None
    #: the chain's part of ``global_block`` (the kinematic rows, and the dynamic rows at fixed resultants):
    #: ``global_block`` less its part through the ports
    chain_block: np.ndarray | None = None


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
        self.u = Unknowns(*self.state, self.rates)
        self.bcs, self.bc_blocks = interior_conditions(self.spaces, self.bm, scene)
        self._dirichlet_block = [np.concatenate([np.zeros(0, dtype=np.int32)] + [
            bc.dof_indices()[0] for bc, block in zip(self.bcs, self.bc_blocks) if block == k]) for k in range(2)]
        self._dirichlet_local = self._monolithic_local(self._dirichlet_block)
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

        self.flexible = [b for b, body in enumerate(scene.bodies) if isinstance(body, FlexibleBody)]
        self.rigid = [b for b, body in enumerate(scene.bodies) if isinstance(body, RigidBody)]
        n_local = msh.topology.index_map(1).size_local + msh.topology.index_map(1).num_ghosts
        self.body_of_cell = np.full(n_local, -1, dtype=np.int64)
        tags = self.bm.cell_tags
        self.body_of_cell[tags.indices] = tags.values - 1
        self._body_cells = np.flatnonzero(self.body_of_cell >= 0)  # cells of the bodies, and their body
        self._cell_bodies = self.body_of_cell[self._body_cells]
        self._views = {}  # cellwise (cells, port size) views of the port functions' arrays
        self._ports_key = None  # what the port data on the cells were set from (set_ports), None: unknown
        # driven base: (V_o1, omega_1, C_1, R_o1) at t, its rate, and at t -+ dt/2 (set by the integrator)
        self.prescribed = self.prescribed_rate = self.prescribed_minus = self.prescribed_plus = np.zeros(18)
        self._set_section()
        self._build_forms()
        self._build_global_loads()
        self._build_row_data()
        self._cells_to_bodies = self._cell_sum()
        # the columns of a DG0 trial space come in the global numbering: every rank's cells
        self._all_cells_to_bodies = self._cell_sum(all_ranks=True) if comm.size > 1 else self._cells_to_bodies
        self._owns_globals = self.spaces[2].dofmap.index_map.size_local > 0  # the globals' rows and columns

    @property
    def dirichlet_dofs(self) -> np.ndarray:
        """Positions in a monolithic vector's local form of the interior fields' Dirichlet dofs (their
        rows of the Jacobian are unit rows; the borders vanish there)."""
        return self._dirichlet_local

    def _monolithic_local(self, block_indices: list[np.ndarray]) -> np.ndarray:
        """Positions in a monolithic vector's local form (owned dofs of all blocks, then their ghosts) of
        local dof indices of the FE blocks."""
        owned = [V.dofmap.index_map_bs * V.dofmap.index_map.size_local for V in self.spaces]
        total = [V.dofmap.index_map_bs * (V.dofmap.index_map.size_local + V.dofmap.index_map.num_ghosts)
                 for V in self.spaces]
        out = []
        for k, idx in enumerate(block_indices):
            idx = np.asarray(idx, dtype=np.int64)
            own = idx < owned[k]
            out.append(sum(owned[:k]) + idx[own])
            out.append(sum(owned) + sum(t - o for t, o in zip(total[:k], owned[:k])) + idx[~own] - owned[k])
        return np.concatenate(out).astype(np.int64)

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
        T = forms.kinetic_energy_density(sec, x, V_o, Omega, f, r, model.section_gyroscopics) * dx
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
        T, V, potential, dissipation = self._energies(fq, fw, port)
        L = T - V if potential is None else T - V - potential
        forcing = None if dissipation is None else -dissipation
        loads = self._load_power(fw, port)
        self.energy_forms = {"kinetic": T, "strain": V, "potential": potential, "dissipation": dissipation,
                             "power": loads}  # of the flexible bodies, for the results (BodyOutputs)
        forcing = loads if forcing is None else (forcing if loads is None else forcing + loads)

        # d/dt of the momenta dT/d(fw), dT/d(port): midpoint's exact step difference between the ends
        # y -+ dt/2 ydot, where T is taken and then differentiated (the same form as the derivative's
        # own ends, without UFL expanding derivatives to replace in them), or alpha's directional derivative
        half = 0.5 * self.dt
        ends = {key: (ufl.replace(T, {fq: fq + sign * half * fq_rate, fw: fw + sign * half * fw_rate, port: function}),
                      function) for key, sign, function in (("plus", 1, self.port_plus), ("minus", -1, self.port_minus))
                if self.conservative}

        def rate(form):
            return (ufl.derivative(form, fq, fq_rate) + ufl.derivative(form, fw, fw_rate)
                    + ufl.derivative(form, port, self.port_rate))

        field_kinematics = ufl.inner(t_fq, fq_rate - fw) * ufl.dx(domain=self.bm.mesh)
        if self.conservative:
            field_momentum_rate = self.inv_dt * (ufl.derivative(ends["plus"][0], fw, t_fw)
                                                 - ufl.derivative(ends["minus"][0], fw, t_fw))
        else:
            field_momentum_rate = rate(ufl.derivative(T, fw, t_fw))
        field_dynamics = field_momentum_rate - ufl.derivative(L, fq, t_fw_vec)
        if forcing is not None:
            field_dynamics -= ufl.derivative(forcing, fw, t_fw)
        # the port resultants (dL/dport, the forcing, dT/dport and its rate or its values at the ends)
        # in one form over a stacked DG0 test space: one assembly per residual. Each is a derivative in
        # the direction of its slice of the stacked test function, taken there directly: replacing a
        # test function afterwards would make UFL expand the derivatives at build time
        self.resultant_names = ["lagrangian", *(["forcing"] if forcing is not None else []), "momentum",
                                *(["momentum_plus", "momentum_minus"] if self.conservative else ["momentum_rate"])]
        P = self.port.size
        self.resultant_space = _dg0(self.bm.mesh, len(self.resultant_names) * P)
        test = ufl.TestFunction(self.resultant_space)
        slices = {name: ufl.as_vector([test[k * P + i] for i in range(P)]) for k, name in enumerate(self.resultant_names)}
        resultants = ufl.derivative(L, port, slices["lagrangian"]) + ufl.derivative(T, port, slices["momentum"])
        if forcing is not None:
            resultants += ufl.derivative(forcing, port, slices["forcing"])
        if self.conservative:
            for key, (energy, function) in ends.items():
                resultants += ufl.derivative(energy, function, slices[f"momentum_{key}"])
        else:
            resultants += rate(ufl.derivative(T, port, slices["momentum_rate"]))
        self.ufl_forms = {"field_kinematics": field_kinematics, "field_dynamics": field_dynamics,
                          "resultants": resultants}
        self.forms = {name: fem.form(form, jit_options=RESIDUAL_JIT_OPTIONS) for name, form in self.ufl_forms.items()}
        self._resultant_vector = fem.Function(self.resultant_space).x
        self._field_rows = [fem.Function(V).x for V in self.spaces[:2]]  # work vectors of residual_blocks
        self._rigid_mass = {b: _rigid_mass_matrix(self.scene.bodies[b]) for b in self.rigid}
        self._rigid_gravity = {b: _rigid_gravity_gradient(self.scene.bodies[b]) for b in self.rigid}

    # --- port data and resultants -----------------------------------------------
    def _port_rows(self, frames: chain.Frames, gq: np.ndarray, gw: np.ndarray) -> np.ndarray:
        """(N, ..., port size) port data of every body from a sweep and the globals."""
        lay = self.port
        rows = np.zeros(frames.s.shape[:-1] + (lay.size,), dtype=np.result_type(frames.s, gq, gw))
        rows[..., :6] = frames.s
        if self.scene.model.has_gravity:
            rows[..., lay.gravity] = chain.mv(frames.A, self._gravity)
            rows[..., lay.height] = frames.R @ self._gravity
        tip, batch = self._tip, rows.shape[1:-1]  # the globals broadcast over the sweep's batch
        gq, gw = (chain.spread(g, batch + g.shape[-1:]) for g in (gq, gw))
        rows[tip["body"], ..., tip["port_q"]] = chain._first(gq[..., tip["q"]])
        rows[tip["body"], ..., tip["port_w"]] = chain._first(gw[..., tip["w"]])
        return rows

    def _set_port(self, function: fem.Function, rows: np.ndarray) -> None:
        values = self._views.get(id(function))
        if values is None:
            values = self._views[id(function)] = function.x.array.reshape(-1, self.port.size)
        values[self._body_cells] = rows[self._cell_bodies]

    def _cell_sum(self, all_ranks: bool = False):
        """(N, owned cells) sparse matrix summing cellwise values per body; with ``all_ranks``
        (N, all cells) over the global numbering of the cells (a DG0 dof is its cell)."""
        n_owned = self.port_space.dofmap.index_map.size_local
        owners = self.body_of_cell[:n_owned]
        if all_ranks:
            owners = np.concatenate(self.comm.allgather(owners))  # ranks own consecutive ranges
        cells = np.flatnonzero(owners >= 0)
        return scipy.sparse.csr_matrix((np.ones(cells.size), (owners[cells], cells)),
                                       shape=(len(self.scene.bodies), owners.size))

    # --- loads of the global rows -------------------------------------------------
    def _build_global_loads(self) -> None:
        """Hinge torques, base loads and actuator signals: values set by :meth:`update_loads`."""
        from .integrate import load_source  # integrate imports the systems

        self.load_laws: list[tuple[np.ndarray, int, object]] = []  # (target, index, law or callable)
        self.joint_torque = {}  # views of one flat array (the rows in direct_force)
        self._torques = np.zeros(sum(len(joint.torques) for _, joint in self.joints()))
        start = 0
        for name, joint in self.joints():
            values = self._torques[start:start + len(joint.torques)]
            start += len(joint.torques)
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

    def inputs(self) -> list[tuple[str, object]]:
        """The named inputs of the linear models (as :meth:`dolfmb.system.System.inputs`, same names and
        order): hinge torques (N m), base force (N) and torque (N m), actuator signals; each with a
        settable ``value``."""
        out = [(f"{name}.torque{k + 1}", _Entry(values, k)) for name, values in self.joint_torque.items()
               for k in range(values.size)]
        if self.base_load is not None:
            out += [(f"base.{kind}_{axis}", _Entry(self.base_load, 3 * i + a))
                    for i, kind in enumerate(("force", "torque")) for a, axis in enumerate("xyz")]
        return out + [(f"actuator.{name}", c) for name, c in self.actuator_signals]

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

    # --- the global rows: index data ---------------------------------------------------
    def _build_row_data(self) -> None:
        """Index arrays and stacked constants of the global rows (built once): the rows are then a
        few vectorised numpy operations over all bodies, plus the O(N) sweeps."""
        lay, port = self.layout, self.port
        self._flex = np.array(self.flexible, dtype=int)
        self._rig = np.array(self.rigid, dtype=int)
        tq, tw, body, pq, pw = [], [], [], [], []
        for b in self.flexible:
            slot = lay.get(f"tip{b + 1}")
            for i, comp in enumerate(slot.components):
                tq.append(slot.q.start + i)
                tw.append(slot.w.start + i)
                body.append(b)
                pq.append(port.tip_q.start + comp)
                pw.append(port.tip_w.start + comp)
        self._tip = {"q": np.array(tq, dtype=int), "w": np.array(tw, dtype=int), "body": np.array(body, dtype=int),
                     "port_q": np.array(pq, dtype=int), "port_w": np.array(pw, dtype=int)}
        # slots whose coordinates are true generalized coordinates of their speeds (hinge angles, tips)
        same = [(slot.q, slot.w) for slot in lay.slots if slot.kind in ("hinge", "tip")]
        self._plain_q = np.array([i for qs, _ in same for i in range(qs.start, qs.stop)], dtype=int)
        self._plain_w = np.array([i for _, ws in same for i in range(ws.start, ws.stop)], dtype=int)
        self._free = [slot for slot in lay.slots if slot.kind == "base-free"]
        self._spherical = [slot for slot in lay.slots if slot.kind == "spherical"]
        self._rigid_masses = np.array([self._rigid_mass[b] for b in self.rigid]).reshape(-1, 6, 6)
        self._rigid_gravities = np.array([self._rigid_gravity[b] for b in self.rigid]).reshape(-1, 4)
        self._gravity = np.asarray(self.scene.model.gravity, dtype=float)
        springs = [(self.layout.get(name).q.start + k, stiffness, neutral) for name, joint in self.joints()
                   for k, (stiffness, neutral) in enumerate(zip(joint.stiffness or (), joint.neutral_angles or ()))
                   if stiffness > 0]
        self._springs = tuple(np.array(col, dtype=int if k == 0 else float).reshape(-1)
                              for k, col in enumerate(zip(*springs) if springs else ((), (), ())))
        dampers = [(self.layout.get(name).w.start + k, c) for name, joint in self.joints()
                   for k, c in enumerate(joint.damping) if c > 0]
        self._dampers = (np.array([i for i, _ in dampers], dtype=int), np.array([c for _, c in dampers], dtype=float))
        # hinge torques: one flat array, joint_torque[name] are views of it
        rows = [self.layout.get(name).w.start + k for name, values in self.joint_torque.items()
                for k in range(len(values))]
        self._torque_rows = np.array(rows, dtype=int)

    # --- the global rows: test directions (57) ---------------------------------------
    # Batch-agnostic like dolfmb.chain: global vectors (..., n), per-body arrays (N, ..., components);
    # the Jacobian evaluates many states (complex-step columns) or many resultants in one call.
    def _base_attitude(self, slot, q):
        qs = q[..., slot.q]
        return chain.quaternion_dcm(qs[..., 3:7], derivative=False), chain.hat(qs[..., :3])

    @staticmethod
    def _like(x: np.ndarray, *others: np.ndarray) -> np.ndarray:
        """A writable copy of the global vector(s) ``x`` broadcast over the batch axes of ``others``."""
        batch = chain.batch_shape(x.shape[:-1], *(o.shape[:-1] for o in others))
        return np.array(chain.spread(x, batch + x.shape[-1:]), dtype=np.result_type(x, *others))

    def directions_transposed(self, q: np.ndarray, x: np.ndarray) -> np.ndarray:
        """``D^T x``: the speed rows of a speed-conjugate ``x`` (..., nw). ``D`` is the identity but for a
        free base, whose rows are its inertial momentum and moment about the origin:
        ``D_V = A1 (dP + dH x R1)``, ``D_W = A1 dH`` (:meth:`dolfmb.system.System._directions`). Without
        a free base ``x`` itself, not a copy."""
        if not self._free:
            return x
        out = self._like(x, q)
        for slot in self._free:
            A1, KR = self._base_attitude(slot, q)
            w0 = slot.w.start
            xV, xW = x[..., w0:w0 + 3], x[..., w0 + 3:w0 + 6]
            out[..., w0:w0 + 3] = chain.mv(chain.tr(A1), xV)
            out[..., w0 + 3:w0 + 6] = chain.mv(KR @ chain.tr(A1), xV) + chain.mv(chain.tr(A1), xW)
        return out

    def direction_rate_transposed(self, q: np.ndarray, q_rate: np.ndarray, x: np.ndarray) -> np.ndarray:
        """``(dD/dt)^T x`` along the coordinate rate (only a free base's directions depend on the state)."""
        out = np.zeros_like(self._like(x, q, q_rate))
        for slot in self._free:
            w0 = slot.w.start
            qs, qd = q[..., slot.q], q_rate[..., slot.q]
            A1, dA1 = chain.quaternion_dcm(qs[..., 3:7])
            A1_rate = np.einsum("...ijk,...k->...ij", dA1, qd[..., 3:7])
            KR, KR_rate = chain.hat(qs[..., :3]), chain.hat(qd[..., :3])
            xV, xW = x[..., w0:w0 + 3], x[..., w0 + 3:w0 + 6]
            out[..., w0:w0 + 3] = chain.mv(chain.tr(A1_rate), xV)
            out[..., w0 + 3:w0 + 6] = (chain.mv(KR @ chain.tr(A1_rate) + KR_rate @ chain.tr(A1), xV)
                                       + chain.mv(chain.tr(A1_rate), xW))
        return out

    def hamel_transposed(self, w: np.ndarray, m: np.ndarray) -> np.ndarray:
        """``D_h^T m``: ``omega x dT/domega`` of the 3-axis hinges (58), zero elsewhere."""
        out = np.zeros_like(self._like(m, w))
        for slot in self._spherical:
            out[..., slot.w] = chain.cross(w[..., slot.w], m[..., slot.w])
        return out

    def coordinate_rows(self, q: np.ndarray, ell: np.ndarray) -> np.ndarray:
        """``D_q^T l_q + D_pi^T l_pi`` of a coordinate gradient ``ell`` (..., nz): to the speed rows, with
        the virtual rotations of 3-axis rotations (``B^T dL/dq`` of (57))."""
        nq = self.layout.nq
        batch = chain.batch_shape(q.shape[:-1], ell.shape[:-1])
        out = np.zeros(batch + (self.layout.nw,), dtype=np.result_type(q, ell))
        out[..., self._plain_w] = ell[..., self._plain_q]
        for slot in self._free:
            A1, KR = self._base_attitude(slot, q)
            w0, q0 = slot.w.start, slot.q.start
            out[..., w0:w0 + 3] += ell[..., q0:q0 + 3]
            out[..., w0 + 3:w0 + 6] += (chain.mv(KR, ell[..., q0:q0 + 3])
                                        + chain.mv(chain.tr(A1), ell[..., nq + slot.pert.start:nq + slot.pert.stop]))
        for slot in self._spherical:
            out[..., slot.w] += ell[..., nq + slot.pert.start:nq + slot.pert.stop]
        return out

    def kinematic_rows(self, q, w, q_rate) -> np.ndarray:
        """``dq/dt - B(q) w`` (41b, 76a-d) of the globals."""
        out = self._like(q_rate, q, w)
        out[..., self._plain_q] = q_rate[..., self._plain_q] - w[..., self._plain_w]
        for slot in self._free:
            qs, ws, qd = q[..., slot.q], w[..., slot.w], q_rate[..., slot.q]
            A1 = chain.quaternion_dcm(qs[..., 3:7], derivative=False)
            out[..., slot.q.start:slot.q.start + 3] = qd[..., :3] - chain.mv(chain.tr(A1), ws[..., :3])
            out[..., slot.q.start + 3:slot.q.stop] = qd[..., 3:7] - _quaternion_rate(qs[..., 3:7], ws[..., 3:6])
        for slot in self._spherical:
            out[..., slot.q] = q_rate[..., slot.q] - _quaternion_rate(q[..., slot.q], w[..., slot.w])
        return out

    # --- the global rows: resultants through the chain -------------------------------
    def speeds_conjugate(self, frames: chain.Frames, w: np.ndarray, cot: np.ndarray,
                         cot_rate: np.ndarray | None = None) -> np.ndarray:
        """``sum_b T_b^T cot_b`` (and ``+ T_rate_b^T cot_rate_b``) (..., nw) of cotangents (N, ..., 6) on the
        frame speeds (:meth:`speed_cotangent`): by the sweep's ``T`` (one state), or for a sweep of the
        speeds alone (no ``T``: many states, the Jacobian's coordinate columns) by the transposed
        recursion :func:`dolfmb.chain.speeds_pullback`, O(N) per state."""
        if frames.T is None:
            return chain.speeds_pullback(self.topology, frames, w, cot, cot_rate)
        out = np.einsum("n...ij,n...i->...j", frames.T, cot)
        return out if cot_rate is None else out + np.einsum("n...ij,n...i->...j", frames.T_rate, cot_rate)

    def speed_cotangent(self, resultant: np.ndarray, rigid_speeds: np.ndarray | None = None) -> np.ndarray:
        """Cotangents on the frame speeds (N, ..., 6): a speed-conjugate resultant's (N, ..., P) of the flexible
        bodies and, with ``rigid_speeds`` (N, ..., 6), the rigid bodies' momenta ``M_b s_b``
        (forms.rigid_kinetic_energy)."""
        F, R = self._flex, self._rig
        batch = resultant.shape[1:-1]
        if rigid_speeds is not None:
            batch = chain.batch_shape(batch, rigid_speeds.shape[1:-1])
        cot = np.zeros((len(self.scene.bodies),) + batch + (6,),
                       dtype=np.result_type(resultant, *(() if rigid_speeds is None else (rigid_speeds,))))
        cot[F] = chain._lift(resultant[F, ..., :6], len(batch), 1)  # over the speeds' batch
        if rigid_speeds is not None:
            cot[R] = np.einsum("nij,n...j->n...i", self._rigid_masses, rigid_speeds[R])
        return cot

    def _tip_speeds(self, x: np.ndarray, resultant: np.ndarray) -> np.ndarray:
        """``x`` plus the tip rates' components of a speed-conjugate resultant (N, ..., P) at their speeds:
        with :meth:`speeds_conjugate`, ``sum_b Tp_b^T r_b`` (:meth:`speed_map`)."""
        return self._add_tips(x, resultant, self._tip["port_w"], self._tip["w"])

    def speed_map(self, T: np.ndarray, tips: bool = True) -> np.ndarray:
        """``Tp_b = dsigma_b/dw`` (N, ..., P, nw) of every body's port (zero for rigid bodies and the
        components that are not speeds): ``sum_b Tp_b^T r_b`` is :meth:`speeds_conjugate` of
        :meth:`speed_cotangent` plus :meth:`_tip_speeds` (``tips=False``: without the tips, as for a rate)."""
        out = np.zeros(T.shape[:-2] + (self.port.size, T.shape[-1]), dtype=T.dtype)
        out[self._flex, ..., :6, :] = T[self._flex]
        if tips:
            tip = self._tip
            out[tip["body"], ..., tip["port_w"], tip["w"]] = 1.0
        return out

    def _add_tips(self, out: np.ndarray, per_body: np.ndarray, ports: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """A new global vector ``out`` (..., n) plus the tips' port components of a per-body array (N, ..., P)
        at its indices ``rows`` (one each): added in place unless the dtypes differ."""
        out = out.astype(np.result_type(out, per_body), copy=False)
        out[..., rows] += chain._last(per_body[self._tip["body"], ..., ports])
        return out

    def coordinate_gradient(self, frames: chain.Frames, lagrangian: np.ndarray, q: np.ndarray, w: np.ndarray,
                            direct: bool = True) -> np.ndarray:
        """``l = dL/dz`` at fixed w (..., nz): through the port speeds, the tip values and gravity, by the
        backward sweep (78) of :func:`dolfmb.chain.pullback`, O(N); with ``direct`` also the rigid bodies
        and the hinge springs (terms that need no resultant)."""
        cot_s, cot_A, cot_R = self._frame_cotangents(frames, lagrangian, q, direct)
        out = chain.pullback(self.topology, frames, w, cot_s, cot_A, cot_R)[1]
        return self._direct_coordinate_terms(out, lagrangian, q, direct)

    def _frame_cotangents(self, frames: chain.Frames, lagrangian: np.ndarray, q: np.ndarray, direct: bool):
        """What :meth:`coordinate_gradient` carries back through the chain: cotangents on the frame speeds
        (N, ..., 6), and with gravity on the attitudes (N, ..., 3, 3) and origins (N, ..., 3) (else None)."""
        lay, F, R = self.port, self._flex, self._rig
        g = self._gravity
        gravity = self.scene.model.has_gravity
        n = len(self.scene.bodies)
        batch = chain.batch_shape(frames.s.shape[1:-1], lagrangian.shape[1:-1], q.shape[:-1])
        dtype = np.result_type(lagrangian, frames.s, q)

        def bodies(x, tail):  # (n', [batch], *tail) -> (n', *batch, *tail)
            x = x.reshape(x.shape[:1] + (1,) * (len(batch) + 1 + len(tail) - x.ndim) + x.shape[1:])
            return chain.spread(x, x.shape[:1] + batch + tail)

        cot_s = np.zeros((n,) + batch + (6,), dtype=dtype)
        cot_s[F] = bodies(lagrangian[F, ..., :6], (6,))
        cot_A = np.zeros((n,) + batch + (3, 3), dtype=dtype) if gravity else None
        cot_R = np.zeros((n,) + batch + (3,), dtype=dtype) if gravity else None
        if gravity:  # d(A g)/dA and d(g . R_o)/dR_o
            cot_A[F] = bodies(lagrangian[F, ..., lay.gravity][..., :, None] * g, (3, 3))
            cot_R[F] = bodies(lagrangian[F, ..., lay.height][..., None] * g, (3,))
        if direct and R.size:  # rigid: L = T - P, P linear in (A g, g . R_o)
            cot_s[R] += bodies(np.einsum("nij,n...j->n...i", self._rigid_masses, frames.s[R]), (6,))
            if gravity:
                dP = self._rigid_gravities
                cot_A[R] -= bodies(dP[:, :3, None] * g, (3, 3))
                cot_R[R] -= bodies(dP[:, 3:4] * g, (3,))
        return cot_s, cot_A, cot_R

    def _direct_coordinate_terms(self, out: np.ndarray, lagrangian: np.ndarray, q: np.ndarray,
                                 direct: bool) -> np.ndarray:
        """:meth:`coordinate_gradient`'s terms that do not go through the chain: the tip values'
        components of ``lagrangian`` at their coordinates, and with ``direct`` the hinge springs."""
        tip = self._tip
        out = self._add_tips(out, lagrangian, tip["port_q"], tip["q"])
        if direct and self._springs[0].size:
            index, stiffness, neutral = self._springs
            out[..., index] -= stiffness * (q[..., index] - neutral)
        return out

    def direct_force(self, frames: chain.Frames, w: np.ndarray) -> np.ndarray:
        """Generalized forces that need no resultant: hinge torques and dampers, base loads (27)."""
        base_T = frames.records.base_T if frames.T is None else frames.T[0]
        f = np.zeros(frames.s.shape[1:-1] + (self.layout.nw,), dtype=np.result_type(w, base_T))
        f[..., self._torque_rows] += self._torques
        index, damping = self._dampers
        f[..., index] -= damping * w[..., index]
        if self.base_load is not None:
            f += chain.mv(chain.tr(base_T), self.base_load)
        return f

    # --- kinematics, ports and resultants of a state ----------------------------------
    def _globals(self):
        """Copies of (gq, gw) and their rates."""
        if not hasattr(self, "_global_views"):
            lay = self.layout
            self._global_views = (self.state[2].x.array[:lay.nq], self.state[3].x.array[:lay.nw],
                                  self.rates[2].x.array[:lay.nq], self.rates[3].x.array[:lay.nw])
        return tuple(v.copy() for v in self._global_views)

    def kinematics(self, q, w, q_rate, w_rate, at: dict | None = None, ends_batched: bool = False,
                   speeds_only: bool = False) -> dict:
        """The sweeps of a state (or of a batch of states, leading axes): ``"y"`` (for alpha with its
        rates); for the midpoint rule also ``"plus"`` and ``"minus"`` at ``y +- dt/2 ydot``. Values:
        (frames, q, w). ``at``: the kinematics of the same coordinates and coordinate rate (one
        state), of which only the speeds change (:func:`dolfmb.chain.respeed`). ``ends_batched``: the
        two ends in one batched sweep, their frames without the records that
        :func:`dolfmb.chain.respeed` needs (the residual's kinematics). ``speeds_only``: sweeps without
        ``T`` (:func:`dolfmb.chain.sweep`; many states: the Jacobian's coordinate columns), each end apart."""
        top = self.topology

        def sweep(key, qs, ws, data, **rates):
            if at is None:
                return chain.sweep(top, qs, ws, data, speeds_only=speeds_only, **rates)
            return chain.respeed(top, at[key][0], ws, rates.get("w_rate"))

        if not self.conservative:
            frames = sweep("y", q, w, self.prescribed, q_rate=q_rate, w_rate=w_rate,
                           prescribed_rate=self.prescribed_rate)
            return {"y": (frames, q, w)}
        kin = {"y": (sweep("y", q, w, self.prescribed), q, w)}
        h = 0.5 * float(self.dt.value)
        if ends_batched and at is None and not speeds_only:  # one more leading axis: the two ends (before a batch of states)
            batch = np.broadcast_shapes(q.shape[:-1], w.shape[:-1], q_rate.shape[:-1], w_rate.shape[:-1])
            qs = np.stack([np.broadcast_to(q + sign * h * q_rate, batch + q.shape[-1:]) for sign in (1, -1)])
            ws = np.stack([np.broadcast_to(w + sign * h * w_rate, batch + w.shape[-1:]) for sign in (1, -1)])
            data = np.stack([self.prescribed_plus, self.prescribed_minus]).reshape((2,) + (1,) * len(batch) + (18,))
            ends = chain.sweep(top, qs, ws, data)
            for k, key in enumerate(("plus", "minus")):
                kin[key] = (chain.batch_item(ends, k), qs[k], ws[k])
            return kin
        for key, sign, data in (("plus", 1, self.prescribed_plus), ("minus", -1, self.prescribed_minus)):
            qs, ws = q + sign * h * q_rate, w + sign * h * w_rate
            kin[key] = (sweep(key, qs, ws, data), qs, ws)
        return kin

    def port_rate_rows(self, frames: chain.Frames, q_rate: np.ndarray, w_rate: np.ndarray) -> np.ndarray:
        """(N, ..., port size) rates of the port data (alpha): ds/dt, the tip rates; gravity terms need none."""
        rows = np.zeros(frames.s_rate.shape[:-1] + (self.port.size,),
                        dtype=np.result_type(frames.s_rate, q_rate, w_rate))
        rows[..., :6] = frames.s_rate
        tip = self._tip
        rows[tip["body"], ..., tip["port_q"]] = chain._first(q_rate[..., tip["q"]])
        rows[tip["body"], ..., tip["port_w"]] = chain._first(w_rate[..., tip["w"]])
        return rows

    def set_ports(self, kin: dict, q_rate: np.ndarray, w_rate: np.ndarray) -> None:
        """Port data of the state (and of its rate, or of the ends y +- dt/2 ydot) on the body cells."""
        frames, q, w = kin["y"]
        self._ports_key = self._port_key(q, w, q_rate, w_rate)
        self._set_port(self.port_values, self._port_rows(frames, q, w))
        if self.conservative:
            for key, function in (("plus", self.port_plus), ("minus", self.port_minus)):
                fr, qs, ws = kin[key]
                self._set_port(function, self._port_rows(fr, qs, ws))
        else:
            self._set_port(self.port_rate, self.port_rate_rows(frames, q_rate, w_rate))

    def _port_key(self, q, w, q_rate, w_rate) -> tuple:
        """What the port data depend on: the globals and their rates, the step size (the midpoint rule's
        ends) and the driven base's motion (arrays that :meth:`set_base_motion` replaces)."""
        return (np.concatenate([q, w, q_rate, w_rate]), float(self.dt.value), self.prescribed,
                self.prescribed_rate, self.prescribed_minus, self.prescribed_plus)

    def _ports_at(self, q, w, q_rate, w_rate) -> bool:
        """The port data on the body cells are those of these globals (:meth:`set_ports`, at the same
        step size and base motion)."""
        key, now = self._ports_key, self._port_key(q, w, q_rate, w_rate)
        return (key is not None and np.array_equal(key[0], now[0]) and key[1] == now[1]
                and all(a is b for a, b in zip(key[2:], now[2:])))

    def resultants(self) -> dict[str, np.ndarray]:
        """Port resultants summed per body, (N, port size) each: ``lagrangian`` dL/dport, ``forcing``,
        and ``momentum`` dT/dport with ``momentum_rate`` (alpha) or ``momentum_plus``/``_minus`` at
        ``y +- dt/2 ydot`` (midpoint). One assembly of the stacked form, one sum over all ranks."""
        vec = self._resultant_vector
        vec.array[:] = 0.0
        fem.assemble_vector(vec.array, self.forms["resultants"])
        vec.scatter_reverse(la.InsertMode.add)
        n_owned = self.port_space.dofmap.index_map.size_local
        k, P = len(self.resultant_names), self.port.size
        sums = self._cells_to_bodies @ vec.array[:n_owned * k * P].reshape(n_owned, k * P)
        if self.comm.size > 1:
            sums = self.comm.allreduce(sums, op=MPI.SUM)
        return {name: sums[:, j * P:(j + 1) * P] for j, name in enumerate(self.resultant_names)}

    # --- the global rows ---------------------------------------------------------------
    def global_dynamics(self, kin: dict, q_rate: np.ndarray, res: dict, direct: bool = True) -> np.ndarray:
        """Rows (57) of the speeds: ``d/dt (D^T m) + D_h^T m - D_q^T l_q - D_pi^T l_pi - D^T f``.

        Linear in the resultants ``res`` (arrays (N, P)); with
        ``direct`` the terms that need no resultant are added (rigid bodies, springs, hinge loads).
        """
        return self._speed_rows(kin, q_rate, self._conjugates(kin, res, direct))

    def _conjugates(self, kin: dict, res: dict, direct: bool) -> dict:
        """What the rows (57) take of the resultants, mapped to the globals: ``m`` = dT/dw, its rate
        ``m_rate`` (alpha) or its values ``m_plus``, ``m_minus`` at ``y +- dt/2 ydot`` (midpoint), all
        (..., nw); ``ell`` = dL/dz (..., nz); ``f`` the generalized forces (..., nw) or None."""
        frames, q, w = kin["y"]
        rigid = bool(direct and self._rig.size)  # the rigid bodies' momenta M s: no resultant

        def momentum(fr, ws, r, r_rate=None):  # sum_b Tp_b^T r_b (+ T_rate_b^T r_b + T_b^T r_rate_b)
            if r_rate is None:
                return self._tip_speeds(self.speeds_conjugate(fr, ws, self.speed_cotangent(r, fr.s if rigid else None)), r)
            pulled = self.speeds_conjugate(fr, ws, self.speed_cotangent(r_rate, fr.s_rate if rigid else None),
                                           self.speed_cotangent(r, fr.s if rigid else None))
            return self._tip_speeds(pulled, r_rate)

        out = {"m": momentum(frames, w, res["momentum"])}
        if self.conservative:
            for key in ("plus", "minus"):
                fr, _, ws = kin[key]
                out[f"m_{key}"] = momentum(fr, ws, res[f"momentum_{key}"])
        else:
            out["m_rate"] = momentum(frames, w, res["momentum"], res["momentum_rate"])
        out["ell"] = self.coordinate_gradient(frames, res["lagrangian"], q, w, direct)
        f = None
        if "forcing" in res:
            r = res["forcing"]
            f = self._tip_speeds(self.speeds_conjugate(frames, w, self.speed_cotangent(r)), r)
        if direct:
            f = self.direct_force(frames, w) if f is None else f + self.direct_force(frames, w)
        out["f"] = f
        return out

    def _speed_rows(self, kin: dict, q_rate: np.ndarray, c: dict) -> np.ndarray:
        """The rows (57) from the conjugates ``c`` of :meth:`_conjugates` (linear in them)."""
        _, q, w = kin["y"]
        if self.conservative:
            rate = 0.0
            for key, sign in (("plus", 1), ("minus", -1)):
                rate = rate + sign * self.directions_transposed(kin[key][1], c[f"m_{key}"])
            rate = rate * float(self.inv_dt.value)
        else:
            rate = self.direction_rate_transposed(q, q_rate, c["m"]) + self.directions_transposed(q, c["m_rate"])
        out = rate + self.hamel_transposed(w, c["m"]) - self.coordinate_rows(q, c["ell"])
        return out if c["f"] is None else out - self.directions_transposed(q, c["f"])

    # --- the whole residual --------------------------------------------------------
    def residual_blocks(self) -> list[np.ndarray]:
        """The four residual blocks at the loaded state, rates and time data (no boundary rows).

        FE blocks as local arrays of the owned and ghost dofs (ghost contributions
        not yet summed), global blocks as numpy vectors (every rank).
        """
        with np.errstate(over="ignore", invalid="ignore"):  # a diverged state: the integrator reports it
            return self._residual_blocks()

    def _residual_blocks(self) -> list[np.ndarray]:
        q, w, q_rate, w_rate = self._globals()
        kin = self.kinematics(q, w, q_rate, w_rate, ends_batched=True)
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

    def jacobian_block(self, row: str, column: str) -> ufl.Form:
        """The Jacobian block of residual form ``row`` (``field_kinematics``, ``field_dynamics`` or
        ``resultants``) by ``column``: a field (``fq``, ``fw``: dF/dU + shift dF/d(dU/dt)), or ``ports``,
        all port data at once (a stacked DG0 trial function: one matrix per row block). Derivatives not
        expanded; it may vanish identically. A run compiles each once per layout in a process
        (:func:`dolfmb.jitcache.compiled_derivative`) and leaves out the blocks that vanish."""
        form = self.ufl_forms[row]
        trial = self._trials[column]
        if column == "ports":
            P = self.port.size
            return sum(ufl.derivative(form, function, ufl.as_vector([trial[j * P + i] for i in range(P)]))
                       for j, function in enumerate(self.port_functions().values()))
        k = ("fq", "fw").index(column)
        return shifted_derivative(form, self.state[k], self.rates[k], trial, self.shift)

    def _build_jacobian_forms(self) -> None:
        """The compiled Jacobian blocks (:meth:`jacobian_block`) that do not vanish, and the FE x FE
        blocks of the monolithic Jacobian."""
        self.shift = fem.Constant(self.bm.mesh, 1.0)
        ports = list(self.port_functions().values())
        self._trials = {"fq": ufl.TrialFunction(self.spaces[0]), "fw": ufl.TrialFunction(self.spaces[1]),
                        "ports": ufl.TrialFunction(_dg0(self.bm.mesh, len(ports) * self.port.size))}
        variables = {"fq": (self.state[0], self.rates[0]), "fw": (self.state[1], self.rates[1]), "ports": ports}
        kinds = {column: derivation(type(self).jacobian_block, "ports" if column == "ports" else "field",
                                    (shifted_derivative,)) for column in self._trials}
        self.jacobian_forms = {}
        for row, form in self.ufl_forms.items():
            for column, trial in self._trials.items():
                block = compiled_derivative(
                    form, variables[column], kinds[column], lambda row=row, column=column: self.jacobian_block(row, column),
                    (form.arguments()[0].ufl_function_space(), trial.ufl_function_space()),
                    (self.shift,) if column != "ports" else (), JACOBIAN_JIT_OPTIONS)
                if block is not None:
                    self.jacobian_forms[row, column] = block
        # the FE x FE blocks DOLFINx assembles into the monolithic Jacobian; a zero diagonal block still
        # carries the Dirichlet diagonal (and names the spaces). The globals' zero blocks integrate over no
        # cell: over every cell, each would add a dense nq x nq (nw x nw) block per cell for nothing (at 30
        # bodies x 20 cells, 2 x 30 ms of a 0.57 s Jacobian); their values come from :meth:`jacobian_blocks`
        fe = {(i, j): self.jacobian_forms.get((row, col)) for i, row in enumerate(("field_kinematics", "field_dynamics"))
              for j, col in enumerate(("fq", "fw"))}
        self._fe_forms = [[fe.get((i, j)) for j in range(4)] for i in range(4)]
        zero = fem.Constant(self.bm.mesh, 0.0)  # a literal zero would drop the form
        no_cells = ufl.Measure("dx", domain=self.bm.mesh, subdomain_data=[(1, np.zeros(0, dtype=np.int32))])(1)
        for i, V in enumerate(self.spaces):
            if self._fe_forms[i][i] is None:
                dx = ufl.dx(domain=self.bm.mesh) if i < 2 else no_cells
                self._fe_forms[i][i] = fem.form(zero * ufl.TestFunction(V)[0] * ufl.TrialFunction(V)[0] * dx,
                                                jit_options=JACOBIAN_JIT_OPTIONS)

    def _body_sum(self, width: int, columns: bool = False):
        """(N width) x (cells width) sparse matrix: per-body sums of cellwise vectors of ``width`` over
        this rank's owned cells (the rows of a DG0 test space), or with ``columns`` over all cells in
        the global numbering (the columns of a DG0 trial space); made once per width."""
        if not hasattr(self, "_body_sums"):
            self._body_sums = {}
        key = (width, columns)
        if key not in self._body_sums:
            cells_to_bodies = self._all_cells_to_bodies if columns else self._cells_to_bodies
            self._body_sums[key] = scipy.sparse.kron(cells_to_bodies, scipy.sparse.identity(width), format="csr")
        return self._body_sums[key]

    def _field_columns(self, block: int) -> np.ndarray:
        """Global indices of field block ``block``'s local dofs (owned, then ghosts), unrolled: the
        columns a rank's cells couple to, in the order of its local numbering."""
        if not hasattr(self, "_field_column_cache"):
            self._field_column_cache = {}
        if block not in self._field_column_cache:
            V = self.spaces[block]
            im, bs = V.dofmap.index_map, V.dofmap.index_map_bs
            nodes = im.local_to_global(np.arange(im.size_local + im.num_ghosts, dtype=np.int32))
            self._field_column_cache[block] = (nodes[:, None] * bs + np.arange(bs)).ravel()
        return self._field_column_cache[block]

    def _cell_blocks_by_body(self, key, rows: int, columns: int) -> np.ndarray:
        """(N, rows, columns): a DG0 x DG0 Jacobian form's cell blocks (each cell couples with itself
        only: a row holds its cell's ``columns`` entries, in order) summed per body over this rank's
        owned cells, the body-diagonal blocks of ``to_bodies @ A @ body_sum(columns).T``."""
        A = self._assembled(key)
        indptr, _, values = A.getValuesCSR()
        n_cells = A.getLocalSize()[0] // rows
        assert indptr[-1] == n_cells * rows * columns, key  # the whole cell block in every row
        by_cell = values.reshape(n_cells, rows * columns)
        return np.asarray(self._cells_to_bodies @ by_cell).reshape(-1, rows, columns)

    def _assembled(self, key) -> PETSc.Mat:
        """A Jacobian form assembled through PETSc (blocks of unequal block size), its matrix kept."""
        if not hasattr(self, "_matrices"):
            self._matrices = {}
        A = self._matrices.get(key)
        if A is None:  # the sparsity pattern once
            A = self._matrices[key] = fem_petsc.create_matrix(self.jacobian_forms[key])
        A.zeroEntries()
        fem_petsc.assemble_matrix(A, self.jacobian_forms[key])
        A.assemble()
        return A

    def _matrix(self, key) -> object:
        """A Jacobian form assembled through PETSc (blocks of unequal block size), as scipy CSR: this
        rank's owned rows, global columns."""
        A = self._assembled(key)
        indptr, indices, values = A.getValuesCSR()  # the owned rows, global columns
        return scipy.sparse.csr_matrix((values.copy(), indices.copy(), indptr.copy()),
                                       shape=(A.getLocalSize()[0], A.getSize()[1]))

    def port_derivatives(self, kin: dict, q_rate, w_rate, shift: float, only: np.ndarray | None = None):
        """d(port data)/d(gq, gw) + shift d/d(dgq/dt, dgw/dt), (N, P, nq + nw) per port function,
        and the columns of the global rows at fixed resultants: by complex step (exact to round-off: no
        subtraction), the columns in batched evaluations, at the state's kinematics ``kin``. The
        coordinate columns (:data:`COORDINATE_CHUNK` at a time) sweep the speeds alone, without ``T``, and
        contract with :func:`dolfmb.chain.speeds_pullback` (O(N) per column, where carrying ``T`` and
        ``T_rate`` through the complex step cost O(N^2) per column: 0.31 of a 0.46 s Jacobian at 30
        bodies). The speed columns (:data:`COLUMN_CHUNK` at a time: a batch holds N x chunk x 6 x nw
        numbers) leave the coordinates as they are: their sweeps reuse the coordinates' part of ``kin``
        (joints, tips, ``T``) and evaluate only the speeds. ``only``: these columns alone (indices into
        (gq, gw), increasing), the last axis of every array then theirs."""
        _, q, w = kin["y"]
        nq, nw = self.layout.nq, self.layout.nw
        n_columns = nq + nw
        wanted = np.arange(n_columns) if only is None else np.asarray(only)
        h = 1e-30
        res = self.resultants()
        names = list(self.port_functions())
        N, P = len(self.scene.bodies), self.port.size
        columns = {name: np.zeros((N, P, wanted.size)) for name in names}
        kinematic, dynamic = np.zeros((nq, wanted.size)), np.zeros((nw, wanted.size))
        # the coordinate columns (sweeps of the speeds alone), then the speed columns (at the state's T):
        # positions in ``wanted``
        n_coordinates = int(np.searchsorted(wanted, nq))
        chunks = ([np.arange(start, min(start + COORDINATE_CHUNK, n_coordinates))
                   for start in range(0, n_coordinates, COORDINATE_CHUNK)]
                  + [np.arange(start, min(start + COLUMN_CHUNK, wanted.size))
                     for start in range(n_coordinates, wanted.size, COLUMN_CHUNK)])
        for chunk in chunks:
            e = _unit_rows(wanted[chunk], n_columns, 1j * h)  # one row per column of the Jacobian
            qc, wc = q + e[:, :nq], w + e[:, nq:]
            qrc, wrc = q_rate + shift * e[:, :nq], w_rate + shift * e[:, nq:]
            speeds = chunk[0] >= n_coordinates
            batch = (self.kinematics(q, wc, q_rate, wrc, at=kin) if speeds
                     else self.kinematics(qc, wc, qrc, wrc, speeds_only=True))
            frames = batch["y"][0]
            rows = {"port": self._port_rows(frames, qc, wc)}
            if self.conservative:
                for key in ("plus", "minus"):
                    fr, qs, ws = batch[key]
                    rows[f"port_{key}"] = self._port_rows(fr, qs, ws)
            else:
                rows["port_rate"] = self.port_rate_rows(frames, qrc, wrc)
            for name in names:  # (N, chunk, P) -> (N, P, chunk)
                columns[name][:, :, chunk] = np.moveaxis(rows[name].imag / h, 1, 2)
            kinematic[:, chunk] = (self.kinematic_rows(qc, wc, qrc).imag / h).T
            dyn = self.global_dynamics(batch, q_rate if speeds else qrc, res)
            dynamic[:, chunk] = (np.broadcast_to(dyn, (e.shape[0], nw)).imag / h).T
        return columns, kinematic, dynamic

    def resultant_rows(self, kin: dict, q_rate: np.ndarray) -> np.ndarray:
        """d(global dynamic rows)/d(resultants) at fixed kinematics, (nw, N k P) over the bodies' stacked
        resultants: the rows (57) are linear in the resultants, so their columns are the rows of unit
        resultants. Their conjugates (:meth:`_conjugates`) are rows of the speed maps ``Tp_b``
        (:meth:`speed_map`: no sum over the bodies) and, for the Lagrangian's, the sweep's explicit
        derivatives (:meth:`_lagrangian_rows`)."""
        names = self.resultant_names
        N, k, P = len(self.scene.bodies), len(names), self.port.size
        frames, q, w = kin["y"]
        nw, nz = self.layout.nw, self.topology.nz
        j = names.index
        speeds = self.speed_map(frames.T)
        c = {"m": np.zeros((N, k, P, nw)), "ell": np.zeros((N, k, P, nz)),
             "f": np.zeros((N, k, P, nw)) if "forcing" in names else None}
        c["m"][:, j("momentum")] = speeds
        if self.conservative:
            for key in ("plus", "minus"):
                c[f"m_{key}"] = np.zeros((N, k, P, nw))
                c[f"m_{key}"][:, j(f"momentum_{key}")] = self.speed_map(kin[key][0].T)
        else:
            c["m_rate"] = np.zeros((N, k, P, nw))
            c["m_rate"][:, j("momentum")] = self.speed_map(frames.T_rate, tips=False)
            c["m_rate"][:, j("momentum_rate")] = speeds
        if c["f"] is not None:
            c["f"][:, j("forcing")] = speeds
        c["ell"][:, j("lagrangian")] = self._lagrangian_rows(frames, q, w)
        flat = {key: None if v is None else v.reshape(N * k * P, -1) for key, v in c.items()}
        return self._speed_rows(kin, q_rate, flat).T

    def _lagrangian_rows(self, frames: chain.Frames, q: np.ndarray, w: np.ndarray) -> np.ndarray:
        """(N, P, nz): :meth:`coordinate_gradient` (without the direct terms) of each body's unit Lagrangian
        resultants, the columns of ``l = dL/dz`` by the resultants. Unit resultants carry cotangents on their
        own body's frame only, so these are their contractions with the sweep's explicit derivatives
        ``Z_b``, ``dA_b``, ``dR_b`` (:func:`dolfmb.chain.sweep` with ``derivatives``: O(N^2) numbers once,
        the size of the result) body by body, which is the backward sweep's value of each
        (``tests/test_bodysystem.py``), without a backward sweep of all N P of them at once (O(N) each: at
        30 bodies 21 of a 90 ms Jacobian). ``frames``: a sweep of one state at ``q``, ``w``; the
        derivatives are put into it."""
        N, P = len(self.scene.bodies), self.port.size
        chain._derivatives(self.topology, frames, w)
        unit = np.moveaxis(np.eye(N * P).reshape(N * P, N, P), 1, 0)  # (N, N P, P): column (b, i) = e_b e_i
        cot_s, cot_A, cot_R = self._frame_cotangents(frames, unit, q, direct=False)

        def own(x):  # (N, N P, *tail) -> (N, P, *tail): the body's cotangents of its own unit resultants
            x = x.reshape((N, N, P) + x.shape[2:])
            return x[np.arange(N), np.arange(N)]

        rows = np.einsum("bpi,biz->bpz", own(cot_s), frames.Z)
        if cot_A is not None:
            rows += np.einsum("bpcd,bcdz->bpz", own(cot_A), frames.dA) + np.einsum("bpc,bcz->bpz", own(cot_R), frames.dR)
        return self._direct_coordinate_terms(rows.reshape(N * P, -1), unit, q, direct=False).reshape(N, P, -1)

    def jacobian_blocks(self, shift: float, fe_blocks: bool = True) -> list[list[object]]:
        """dF/dY + shift dF/d(dY/dt) at the loaded state by the chain rule (no boundary rows).

        FE x FE blocks sparse (scipy CSR; only with ``fe_blocks``, serial), the others dense: rows and
        columns of the globals are the coordinates gq and the speeds gw in the layout's order. Under MPI
        each rank gives its share, to be added: the FE rows it owns (columns: all globals), the global
        rows' columns of its local FE dofs (owned, then ghosts) and its cells' part of the global block;
        what every rank computes alike (the chain at fixed resultants) only on the globals' owner.
        """
        return self._blocks(self.jacobian_parts(shift, fe_blocks))

    def jacobian_parts(self, shift: float, fe_blocks: bool = False,
                       chain_of: JacobianParts | None = None) -> JacobianParts:
        """The Jacobian's factors (:class:`JacobianParts`), of which :meth:`jacobian_blocks` are the
        products; the FE x FE blocks only with ``fe_blocks`` (serial). With ``chain_of`` (an earlier
        Jacobian's factors) the chain's factors (``ports_by_globals``, ``chain_block``: the complex-step
        sweeps of :meth:`port_derivatives`; ``rows_by_resultants``) are taken from it and only the body
        forms' factors are made at the loaded state, on the port data of the last residual if that was
        at this state (:meth:`set_ports`): the Newton iteration's form refresh
        (:data:`dolfmb.integrate.FORM_REFRESH_RATIO`)."""
        with np.errstate(over="ignore", invalid="ignore"):  # a diverged state: the residual reports it
            return self._jacobian_parts(shift, fe_blocks, chain_of)

    def _blocks(self, parts: JacobianParts, borders: bool = True) -> list[list[object]]:
        nq = self.layout.nq
        blocks = [[None] * 4 for _ in range(4)]
        for row in range(2):
            for col in range(2):
                blocks[row][col] = parts.fe[row][col]
            if borders and parts.fe_by_ports[row] is not None:
                border = parts.fe_by_ports[row] @ parts.ports_by_globals
                blocks[row][2], blocks[row][3] = border[:, :nq], border[:, nq:]
        for col in range(2):
            if borders and parts.resultants_by_fe[col] is not None:
                by_field = parts.resultants_by_fe[col]  # sparse (N k P, global dofs)
                blocks[3][col] = np.asarray((by_field.T @ parts.rows_by_resultants.T).T)[:, self._field_columns(col)]
        blocks[2][2], blocks[2][3] = parts.global_block[:nq, :nq], parts.global_block[:nq, nq:]
        blocks[3][2], blocks[3][3] = parts.global_block[nq:, :nq], parts.global_block[nq:, nq:]
        return blocks

    def _jacobian_parts(self, shift: float, fe_blocks: bool, chain_of: JacobianParts | None) -> JacobianParts:
        if not hasattr(self, "jacobian_forms"):
            self._build_jacobian_forms()
        self.shift.value = shift
        nq, nw = self.layout.nq, self.layout.nw
        N, P = len(self.scene.bodies), self.port.size
        names = self.resultant_names
        q, w, q_rate, w_rate = self._globals()
        if chain_of is None or not self._ports_at(q, w, q_rate, w_rate):
            kin = self.kinematics(q, w, q_rate, w_rate)
            self.set_ports(kin, q_rate, w_rate)
        kp = len(self.port_functions())
        if chain_of is None:
            dport, kinematic, dynamic = self.port_derivatives(kin, q_rate, w_rate, shift)
            # d(port data)/d(globals) of all port functions, body by body: (N kp P, nq + nw)
            stacked = np.stack(list(dport.values()), axis=1).reshape(N * kp * P, nq + nw)
            if not self._owns_globals:  # computed alike on every rank: counted once
                kinematic, dynamic = np.zeros_like(kinematic), np.zeros_like(dynamic)
            chain_block = np.vstack([kinematic, dynamic])
        else:
            stacked, chain_block = chain_of.ports_by_globals, chain_of.chain_block
        fe = [[None] * 2 for _ in range(2)]
        fe_by_ports = [None, None]
        for row, name in ((0, "field_kinematics"), (1, "field_dynamics")):
            for col, field in ((0, "fq"), (1, "fw")):
                if fe_blocks and (name, field) in self.jacobian_forms:
                    fe[row][col] = self._matrix((name, field))
            if (name, "ports") in self.jacobian_forms:
                fe_by_ports[row] = (self._matrix((name, "ports")) @ self._body_sum(kp * P, columns=True).T).tocsr()

        # global rows: linear in the resultants (through them), plus the chain itself at fixed resultants
        to_bodies = self._body_sum(len(names) * P)
        by_resultants = self.resultant_rows(kin, q_rate) if chain_of is None else chain_of.rows_by_resultants
        resultants_by_fe = [to_bodies @ self._matrix(("resultants", field))  # sparse (N k P, global dofs)
                            if ("resultants", field) in self.jacobian_forms else None for field in ("fq", "fw")]
        blocks_by_body = None
        if ("resultants", "ports") in self.jacobian_forms:
            blocks_by_body = self._cell_blocks_by_body(("resultants", "ports"), len(names) * P, kp * P)
        parts = JacobianParts(fe, fe_by_ports, stacked, by_resultants, resultants_by_fe, None, kp * P,
                              len(names) * P, blocks_by_body, chain_block)
        parts.global_block = chain_block.copy()
        parts.global_block[nq:] += through_ports(parts, stacked)
        return parts

    def fresh_columns(self, parts: JacobianParts, only: np.ndarray, shift: float) -> tuple[np.ndarray, np.ndarray]:
        """Columns ``only`` (indices into (gq, gw)) of the Jacobian's ``ports_by_globals`` and
        ``global_block`` at the loaded state, the FE factors (``resultants_by_ports``) and the rows by
        the resultants kept from ``parts`` (an earlier Jacobian's): what the chain contributes to those
        columns, by complex step (:meth:`port_derivatives`). The Newton iteration's column refresh of the
        tips' torsion (:data:`dolfmb.integrate.COLUMN_REFRESH_RATIO`)."""
        with np.errstate(over="ignore", invalid="ignore"):  # a diverged state: the residual reports it
            self.shift.value = shift
            q, w, q_rate, w_rate = self._globals()
            kin = self.kinematics(q, w, q_rate, w_rate)
            self.set_ports(kin, q_rate, w_rate)
            dport, kinematic, dynamic = self.port_derivatives(kin, q_rate, w_rate, shift, only)
            N, P = len(self.scene.bodies), self.port.size
            stacked = np.stack(list(dport.values()), axis=1).reshape(N * len(dport) * P, len(only))
            if not self._owns_globals:
                kinematic, dynamic = np.zeros_like(kinematic), np.zeros_like(dynamic)
            return stacked, np.vstack([kinematic, dynamic + through_ports(parts, stacked)])

    # --- the integrator's PETSc objects ------------------------------------------------------
    def set_base_motion(self, value: np.ndarray, rate: np.ndarray, minus: np.ndarray | None = None,
                        plus: np.ndarray | None = None) -> None:
        """The driven base's motion ``(V_o1, omega_1, C_1, R_o1)`` at the evaluation time, its rate, and
        (midpoint rule) its values at ``t -+ dt/2`` (:func:`dolfmb.integrate.prescribed_motion`)."""
        self.prescribed, self.prescribed_rate = np.array(value, dtype=float), np.array(rate, dtype=float)
        if minus is not None:
            self.prescribed_minus, self.prescribed_plus = np.array(minus, dtype=float), np.array(plus, dtype=float)

    @property
    def has_dissipation(self) -> bool:
        """Structural damping or a hinge damper: the run dissipates energy."""
        return self.energy_forms["dissipation"] is not None or self._dampers[0].size > 0

    def outputs(self) -> BodyOutputs:
        """The evaluator of the results channels (:class:`dolfmb.results.Recorder`)."""
        return BodyOutputs(self)

    def create_vector(self) -> PETSc.Vec:
        """A monolithic vector of the four blocks (owned dofs of each block, then the ghosts)."""
        return fem_petsc.create_vector(self.spaces, kind="mpi")

    def _index_sets(self):
        if not hasattr(self, "_is"):
            self._is = _cpp.la.petsc.create_index_sets([(V.dofmap.index_map, V.dofmap.index_map_bs)
                                                        for V in self.spaces])
        return self._is

    def tip_rotation_dofs(self) -> np.ndarray:
        """Positions in a monolithic vector's local form of the tips' rotations psi(l) and their rates
        (the gq and gw entries of every flexible body that carries another), on the rank that owns the
        globals, empty elsewhere: the unknowns of the Newton iteration's tip correction
        (:data:`dolfmb.integrate.TIP_CORRECTION_RATIO`)."""
        if not self._owns_globals:
            return np.zeros(0, dtype=PETSc.IntType)
        pieces = dict(zip((f.name for f in self.state), (where for _, where in self.vector_pieces()[0])))
        rotations = slice(3, 6)  # (u_x, u_y, u_z, psi_x, psi_y, psi_z): chain.Topology.tip_q, tip_w
        out = [pieces[name].start + index[rotations][index[rotations] >= 0]
               for name, tips in (("gq", self.topology.tip_q), ("gw", self.topology.tip_w))
               for index in tips if index is not None]
        return np.concatenate(out + [np.zeros(0, dtype=int)]).astype(PETSc.IntType)

    def tip_torsion_globals(self) -> np.ndarray:
        """Indices into the globals (gq, gw) of the tips' torsion psi_x(l) and its rate, of every flexible
        body that carries another (increasing): the columns of the Newton iteration's column refresh
        (:data:`dolfmb.integrate.COLUMN_REFRESH_RATIO`)."""
        top, nq = self.topology, self.layout.nq
        q = [int(t[3]) for t in top.tip_q if t is not None and t[3] >= 0]
        w = [nq + int(t[3]) for t in top.tip_w if t is not None and t[3] >= 0]
        return np.array(sorted(q) + sorted(w), dtype=int)

    def coupled_globals(self, b: int) -> tuple[np.ndarray, np.ndarray]:
        """Indices in gq and gw of the globals body ``b``'s port depends on (62)-(65): the joints on its
        path to the ground (a free base's slot among them), the tips of its flexible ancestors and its
        own tip, whole slots. Its FE rows couple with these globals only, and these globals' rows with
        its FE dofs only (the rows (57) are the port's pullback): the Jacobian's borders are sparse."""
        top, lay = self.topology, self.layout
        slots = []
        a = b
        while a >= 0:
            slots.append(top.joints[a].slot)
            a = int(top.parent[a])
            if a >= 0 and a in self.flexible:
                slots.append(lay.get(f"tip{a + 1}"))
        if b in self.flexible:
            slots.append(lay.get(f"tip{b + 1}"))
        slots = [slot for slot in slots if slot is not None]
        q = np.unique(np.concatenate([np.arange(slot.q.start, slot.q.stop) for slot in slots] + [np.zeros(0, int)]))
        w = np.unique(np.concatenate([np.arange(slot.w.start, slot.w.stop) for slot in slots] + [np.zeros(0, int)]))
        return q.astype(PETSc.IntType), w.astype(PETSc.IntType)

    def _borders(self) -> list[tuple[list[np.ndarray], list[np.ndarray], np.ndarray, np.ndarray]]:
        """Per flexible body: ``(rows, columns, q, w)`` with its dofs in each FE block as this rank's
        owned rows and as local columns (owned, then ghosts), and :meth:`coupled_globals` (made once)."""
        if not hasattr(self, "_border_data"):
            self._border_data = []
            for b in self.flexible:
                cells = np.flatnonzero(self.body_of_cell == b)
                rows, columns = [], []
                for V in self.spaces[:2]:
                    bs, n_owned = V.dofmap.index_map_bs, V.dofmap.index_map_bs * V.dofmap.index_map.size_local
                    nodes = np.unique(V.dofmap.list[cells])
                    dofs = (nodes[:, None] * bs + np.arange(bs)).ravel().astype(PETSc.IntType)
                    rows.append(dofs[dofs < n_owned])
                    columns.append(dofs)
                self._border_data.append((rows, columns, *self.coupled_globals(b)))
        return self._border_data

    def _border_pattern(self, i: int, j: int, shape: tuple[int, int]) -> tuple[np.ndarray, ...]:
        """The kept entries of the border block (i, j) of :meth:`jacobian_blocks` (FE rows by globals or
        global rows by FE columns, local numbering) from :meth:`_borders`, as CSR ``(indptr, indices)`` and
        their positions in the dense block's flat array (made once per block)."""
        if not hasattr(self, "_border_patterns"):
            self._border_patterns = {}
        if (i, j) not in self._border_patterns:
            keep = np.zeros(shape, dtype=bool)
            for rows, columns, q, w in self._borders():
                if i < 2:
                    keep[np.ix_(rows[i], (q, w)[j - 2])] = True
                else:
                    keep[np.ix_((q, w)[i - 2], columns[j])] = True
            r, c = np.nonzero(keep)  # row-major: CSR order
            indptr = np.concatenate([[0], np.cumsum(np.bincount(r, minlength=shape[0]))]).astype(PETSc.IntType)
            self._border_patterns[i, j] = (indptr, c.astype(PETSc.IntType), r * shape[1] + c)
        return self._border_patterns[i, j]

    def create_matrix(self, borders: bool = True) -> PETSc.Mat:
        """The Jacobian's matrix: FE x FE blocks with the pattern of the body forms, borders to and from
        the globals preallocated dense; :meth:`assemble_jacobian` inserts only each body's dofs by its
        :meth:`coupled_globals`, and PETSc squeezes out the rest at the first assembly. Without
        ``borders`` their blocks have no entries: the matrix of ``assemble_jacobian(..., borders=False)``
        (the Schur complement solve, :mod:`dolfmb.schur`)."""
        if not hasattr(self, "jacobian_forms"):
            self._build_jacobian_forms()
        test = [ufl.TestFunction(V) for V in self.spaces]
        trial = [ufl.TrialFunction(V) for V in self.spaces]
        dx = ufl.dx(domain=self.bm.mesh)
        # the globals' dense block from one cell per rank: over every cell, each cell would add the whole
        # (nq + nw)^2 block to the pattern (50 bodies x 20 cells: 7 s of the cold build)
        first = np.arange(min(1, self.bm.mesh.topology.index_map(1).size_local), dtype=np.int32)
        one_cell = ufl.Measure("dx", domain=self.bm.mesh, subdomain_data=[(1, first)])(1)

        def pattern(i: int, j: int):
            if i < 2 and j < 2 and self._fe_forms[i][j] is not None:
                return self._fe_forms[i][j]
            if not borders and (i < 2) != (j < 2):
                return None
            return fem.form(test[i][0] * trial[j][0] * (one_cell if i >= 2 and j >= 2 else dx),
                            jit_options=JACOBIAN_JIT_OPTIONS)

        return fem_petsc.create_matrix([[pattern(i, j) for j in range(4)] for i in range(4)], kind="mpi")

    vector_pieces, load, load_state = System.vector_pieces, System.load, System.load_state  # the same copies

    def assemble_residual(self, Y: PETSc.Vec, F: PETSc.Vec) -> None:
        """F(dY/dt, Y) at the loaded state and the current time data (Dirichlet rows: Y)."""
        blocks = self.residual_blocks()
        if not hasattr(self, "_residual_slices"):  # (owned, ghosts) of each block in F's local form
            pieces = [where for _, where in self.vector_pieces()[0]]
            self._residual_slices = list(zip(pieces[:4], pieces[4:]))
        with F.localForm() as local:
            out = local.array_w
            for k, (values, (owned, ghosts)) in enumerate(zip(blocks, self._residual_slices)):
                n = owned.stop - owned.start
                if k >= 2:  # the globals, computed alike on every rank: only the owner's copy counts
                    out[owned] = 0.0
                    out[ghosts] = 0.0
                    m = min(values.size, n)
                    out[owned.start:owned.start + m] = values[:m]
                else:
                    out[owned] = values[:n]
                    out[ghosts] = values[n:n + ghosts.stop - ghosts.start]
        F.ghostUpdate(PETSc.InsertMode.ADD, PETSc.ScatterMode.REVERSE)
        with F.localForm() as local, Y.localForm() as y:
            local.array[self._dirichlet_local] = y.array[self._dirichlet_local]  # Y - 0
        F.ghostUpdate(PETSc.InsertMode.INSERT, PETSc.ScatterMode.FORWARD)

    def assemble_jacobian(self, shift: float, J: PETSc.Mat, borders: bool = True,
                          chain_of: JacobianParts | None = None) -> JacobianParts:
        """dF/dY + shift dF/d(dY/dt) at the loaded state (Dirichlet rows: unit diagonal): the FE x FE
        blocks assembled into ``J`` by DOLFINx, the borders and the global block from
        :meth:`jacobian_blocks` (each rank adds its share). Without ``borders`` the border blocks stay
        zero: the Schur complement solve (:mod:`dolfmb.schur`) takes them from their factors, the
        :class:`JacobianParts` returned. ``chain_of``: the chain's factors of that earlier Jacobian
        (:meth:`jacobian_parts`)."""
        self.shift.value = shift
        parts = self.jacobian_parts(shift, chain_of=chain_of)
        blocks = self._blocks(parts, borders)
        J.zeroEntries()
        fem_petsc.assemble_matrix(J, self._fe_forms, self.bcs, diag=1.0)
        J.assemble(PETSc.Mat.AssemblyType.FLUSH)
        iss = self._index_sets()
        # rows: the owned FE dofs; columns: the local FE dofs (owned, then ghosts); the globals' layout
        rows = [V.dofmap.index_map_bs * V.dofmap.index_map.size_local for V in self.spaces[:2]]
        columns = [V.dofmap.index_map_bs * (V.dofmap.index_map.size_local + V.dofmap.index_map.num_ghosts)
                   for V in self.spaces[:2]]
        rows += [self.layout.nq, self.layout.nw]
        columns += [self.layout.nq, self.layout.nw]
        for i in range(4):
            for j in range(4):
                block = blocks[i][j]
                if block is None or (i < 2 and j < 2):
                    continue
                block = np.array(block, dtype=float, order="C")  # petsc4py reads the buffer in C order
                assert block.shape == (rows[i], columns[j]), (i, j, block.shape)
                if i < 2:
                    dirichlet = self._dirichlet_block[i]
                    block[dirichlet[dirichlet < rows[i]]] = 0.0
                if j < 2:
                    block[:, self._dirichlet_block[j]] = 0.0
                sub = J.getLocalSubMatrix(iss[i], iss[j])
                if i >= 2 and j >= 2:  # the global block: dense
                    sub.setValuesLocal(np.arange(rows[i], dtype=PETSc.IntType),
                                       np.arange(columns[j], dtype=PETSc.IntType), block, addv=PETSc.InsertMode.ADD_VALUES)
                else:  # a border: each body's dofs with its coupled globals only
                    indptr, indices, flat = self._border_pattern(i, j, block.shape)
                    sub.setValuesLocalCSR(indptr, indices, block.ravel()[flat], addv=PETSc.InsertMode.ADD_VALUES)
                J.restoreLocalSubMatrix(iss[i], iss[j], sub)
        J.assemble()
        return parts


def through_ports(parts: JacobianParts, ports_by_globals: np.ndarray) -> np.ndarray | float:
    """The global dynamic rows' part through the port data, ``rows_by_resultants @ resultants_by_ports
    @ ports_by_globals`` body by body, from ``parts``' factors and ``ports_by_globals`` (N port_width,
    columns); 0 where the resultants do not depend on the port data."""
    if parts.resultants_by_ports is None:
        return 0.0
    N, _, width = parts.resultants_by_ports.shape
    n = ports_by_globals.shape[-1]
    by_ports = np.matmul(parts.resultants_by_ports, ports_by_globals.reshape(N, width, n)).reshape(-1, n)
    return parts.rows_by_resultants @ by_ports


def _unit_rows(index: np.ndarray, n: int, value: complex) -> np.ndarray:
    """Rows ``index`` of ``value`` times the n x n identity (without making the identity)."""
    out = np.zeros((index.size, n), dtype=np.result_type(value, float))
    out[np.arange(index.size), index] = value
    return out


class _Entry:
    """One entry of a load array, with the ``value`` attribute of a :class:`dolfinx.fem.Constant`."""

    def __init__(self, array: np.ndarray, index: int):
        self.array, self.index = array, index

    @property
    def value(self) -> float:
        return float(self.array[self.index])

    @value.setter
    def value(self, value: float) -> None:
        self.array[self.index] = value


def _quaternion_rate_table() -> np.ndarray:
    """``W`` (12, 4) with ``1/2 q (x) (0, omega) = (q omega^T).flat @ W`` (entries 0, +-1/2: exact)."""
    W = np.zeros((4, 3, 4))
    for c in range(3):
        e = np.eye(3)[c]
        W[0, c, 1:] = 0.5 * e  # q0 omega / 2
        for b in range(3):  # (qv x omega) / 2 and -(qv . omega) / 2
            W[b + 1, c, 1:] = 0.5 * np.cross(np.eye(3)[b], e)
            W[b + 1, c, 0] = -0.5 * (b == c)
    return W.reshape(12, 4)


_QUATERNION_RATE = _quaternion_rate_table()


def _quaternion_rate(q: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """``dq/dt = 1/2 q (x) (0, omega)``, omega in body axes (:func:`dolfmb.rotations.quaternion_rate`);
    q (..., 4), omega (..., 3): bilinear, one product of ``q omega^T`` with a constant table."""
    batch = chain.batch_shape(q.shape[:-1], omega.shape[:-1])
    return (q[..., :, None] * omega[..., None, :]).reshape(batch + (12,)) @ _QUATERNION_RATE


def _constant_values(expr, shape: tuple[int, ...]) -> np.ndarray:
    """The values of a UFL tensor expression of literals (no coefficients) of ``shape``: its derivatives
    expanded once, then each entry evaluated by UFL's own expression evaluator."""
    from ufl.algorithms import expand_derivatives
    from ufl.algorithms.apply_algebra_lowering import apply_algebra_lowering

    expanded = expand_derivatives(apply_algebra_lowering(expr))
    values = np.array([float(expanded[index]) for index in np.ndindex(*shape)]).reshape(shape)
    values.flags.writeable = False  # kept for every build of the same body (the callers' caches)
    return values


def _rigid_gravity_gradient(body: RigidBody) -> np.ndarray:
    """``dP/d(A g)`` (3) and ``dP/d(g . R_o)`` of :func:`dolfmb.forms.rigid_gravity_potential` (constants)."""
    return _rigid_gravity_gradient_of(float(body.mass), tuple(float(c) for c in body.com))


@functools.lru_cache(maxsize=256)
def _rigid_gravity_gradient_of(mass: float, com: tuple[float, ...]) -> np.ndarray:
    port = ufl.variable(ufl.as_vector([ufl.constantvalue.FloatValue(0.0)] * 4))
    P = forms.rigid_gravity_potential(ufl.as_ufl(mass), ufl.as_vector(com),
                                      ufl.as_vector([port[k] for k in range(3)]), port[3])
    return _constant_values(ufl.diff(P, port), (4,))


def _rigid_mass_matrix(body: RigidBody) -> np.ndarray:
    """The 6 x 6 mass matrix about the hinge point: the Hessian of :func:`dolfmb.forms.rigid_kinetic_energy`.

    T is quadratic in (V_o, Omega_r); its Hessian is taken by UFL on constants and
    evaluated by UFL's own expression evaluator, so the physics stays in forms.py
    (once per body data in a process: ~0.1 s).
    """
    return _rigid_mass_matrix_of(float(body.mass), tuple(float(c) for c in body.com),
                                 tuple(tuple(float(v) for v in row) for row in body.inertia))


@functools.lru_cache(maxsize=256)
def _rigid_mass_matrix_of(mass: float, com: tuple[float, ...], inertia: tuple[tuple[float, ...], ...]) -> np.ndarray:
    speeds = ufl.variable(ufl.as_vector([ufl.constantvalue.FloatValue(0.0)] * 6))
    T = forms.rigid_kinetic_energy(ufl.as_ufl(mass), ufl.as_vector(com), ufl.as_matrix(inertia),
                                   ufl.as_vector([speeds[k] for k in range(3)]),
                                   ufl.as_vector([speeds[k] for k in range(3, 6)]))
    return _constant_values(ufl.diff(ufl.diff(T, speeds), speeds), (6, 6))


class BodyOutputs:
    """The results channels of a :class:`BodySystem` at its current state: energies, power and
    dissipation from the body forms of :mod:`dolfmb.forms` on the port data plus the rigid bodies and
    hinges in numpy; the base's momenta from the backward sweep; positions from the forward sweep.

    Every method evaluates at the state in ``system.u`` (and the loads and base motion last set)."""

    def __init__(self, system: BodySystem):
        self.system, self.comm = system, system.comm
        msh = system.bm.mesh
        self.forms = {name: None if form is None else fem.form((2.0 if name == "dissipation" else 1.0) * form,
                                                               jit_options=RESIDUAL_JIT_OPTIONS)
                      for name, form in system.energy_forms.items()}
        self._flex_cells = np.flatnonzero(system.body_of_cell >= 0).astype(np.int32)
        # section forces and moments (forms.section_resultants), at the fields' nodes (the centreline's)
        self.loads = fem.Function(fem.functionspace(msh, ("Lagrange", system.bm.degree, (6,))))
        lay, port = system.port, system.port_values
        f, df = system._fields(system.u.fq, [port[k] for k in range(lay.tip_q.start, lay.tip_q.stop)])
        forces, moments = forms.section_resultants(system._sec(), f, df, system.scene.model.geometric_stiffening)
        self._loads_expr = expression(ufl.as_vector([*forces, *moments]),
                                      self.loads.function_space.element.interpolation_points)
        self._loads_average = NodalAverage(self.loads, self._flex_cells)  # one rule at the nodes cells share
        #: the joints' speeds in gw, in the order of the joint_rates channel (joint_loads)
        self._joint_speeds = np.array([i for slot in system.layout.slots if slot.kind in ("hinge", "spherical")
                                       for i in range(slot.w.start, slot.w.stop)], dtype=int)
        self._state_id = None

    def _sweep(self):
        """Sweep at the state, once per state (a record asks for several channels): (frames, q, w)."""
        system = self.system
        q, w, _, _ = system._globals()
        key = (q.tobytes(), w.tobytes(), system.prescribed.tobytes())
        if key != self._state_id:
            self._frames, self._state_id = chain.sweep(system.topology, q, w, system.prescribed), key
        return self._frames, q, w

    def _refresh(self):
        """:meth:`_sweep` and the port data of the state (always: residual evaluations in between
        overwrite it); the frames of the sweep."""
        system = self.system
        frames, q, w = self._sweep()
        system._set_port(system.port_values, system._port_rows(frames, q, w))
        system._ports_key = None  # the port rates are not set: not the ports of a state (set_ports)
        return frames, q, w

    def _scalar(self, name: str) -> float:
        form = self.forms[name]
        return 0.0 if form is None else self.comm.allreduce(fem.assemble_scalar(form), op=MPI.SUM)

    def energies(self) -> tuple[float, float, float]:
        """Kinetic, strain and potential energy (J); hinge springs count as potential."""
        system = self.system
        frames, q, _ = self._refresh()
        R, M = system._rig, system._rigid_masses
        s = frames.s[R]
        kinetic = self._scalar("kinetic") + 0.5 * float(np.einsum("ni,nij,nj->", s, M, s))
        potential = self._scalar("potential")
        if system.scene.model.has_gravity and R.size:
            g = system._gravity
            dP = system._rigid_gravities
            potential += float(np.einsum("ni,nij,j->", dP[:, :3], frames.A[R], g) + dP[:, 3] @ (frames.R[R] @ g))
        index, stiffness, neutral = system._springs
        potential += 0.5 * float(stiffness @ (q[index] - neutral) ** 2)
        return kinetic, self._scalar("strain"), potential

    def integrals(self) -> tuple[float, float, float, np.ndarray]:
        """Kinetic, strain and potential energy (J) and the momenta (P, H: 6) of the state
        (:meth:`energies`, :meth:`momenta`)."""
        return (*self.energies(), self.momenta())

    def _speeds(self, needs_frames: bool) -> tuple[chain.Frames | None, np.ndarray]:
        """(frames, w) of the state: the sweep and its port data (:meth:`_refresh`) only if
        ``needs_frames`` (a body form or a base load), else (None, the speeds): without distributed loads,
        actuators, structural damping and base loads the work and dissipation that a run accumulates
        after every step (:meth:`dolfmb.results.Recorder.accumulate_work`) need no sweep."""
        if needs_frames:
            frames, _, w = self._refresh()
            return frames, w
        return None, self.system._globals()[1]

    def power(self) -> float:
        """Power of the applied loads (W): distributed loads and actuators, hinge torques, base loads."""
        system = self.system
        frames, w = self._speeds(self.forms["power"] is not None or system.base_load is not None)
        out = self._scalar("power") + float(system._torques @ w[system._torque_rows])
        if system.base_load is not None:
            out += float(system.base_load @ frames.s[0])
        return out

    def dissipation_rate(self) -> float:
        """2 R: the power taken by structural damping and hinge dampers (W)."""
        system = self.system
        _, w = self._speeds(self.forms["dissipation"] is not None)
        index, damping = system._dampers
        return self._scalar("dissipation") + float(damping @ w[index] ** 2)

    def momenta(self) -> np.ndarray:
        """Linear and angular momentum ``P = C_1^T dT/dV_o1``, ``H = C_1^T dT/domega_1 + R_o1 x P`` (the
        conjugates of the base frame's speeds, carried from every body by the backward sweep (78))."""
        system = self.system
        frames, _, w = self._refresh()
        cot = np.zeros((len(system.scene.bodies), 6))
        cot[system._flex] = system.resultants()["momentum"][system._flex, :6]
        if system._rig.size:
            cot[system._rig] = np.einsum("nij,nj->ni", system._rigid_masses, frames.s[system._rig])
        base = chain.pullback(system.topology, frames, w, cot, base=True)[2]
        A1, R1 = frames.A[0], frames.R[0]
        P = A1.T @ base[:3]
        return np.concatenate([P, A1.T @ base[3:] + chain.cross(R1, P)])

    def joint_loads(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What every joint transmits, from the balance of the bodies outboard of it (issue 12, item 1),
        at the loaded state, rates (``system.u``) and time data: where the integrator's last residual
        was evaluated, a step's stage, the equations hold there exactly (:mod:`dolfmb.results` takes
        them to the records' times). Each body's wrench at its origin O in its own axes is its
        Newton-Euler balance in quasi-coordinates (the rows (76a, b) of a free frame) minus the loads
        on it: ``dp/dt + Omega x p - F`` and ``dh/dt + Omega x h + V_o x p - M_O`` with ``p = dT/dV_o``,
        ``h = dT/dOmega`` (the momentum resultants, their rates from the body forms: the rate
        resultant for alpha, the difference at y +- dt/2 ydot for the midpoint rule; rigid bodies
        M s), ``F``, ``M_O`` the distributed loads and actuators (the forcing resultants) and gravity
        (``m A g`` at the centre of mass ``S / m``, ``S = dL/d(A g)``). The backward sweep (78) sums
        these over each body's subtree at its joint (:func:`dolfmb.chain.pullback`).

        Returns ``force`` (N, 3) N and ``moment`` (N, 3) N m: the wrench the parent (the ground or
        the driven base for body 1) exerts on the subtree through the body's joint, at O, in the
        body's axes (NaN for a free base: no joint), and ``torque`` (speeds of the joints, N m): each
        joint speed's generalized force, the moment about the hinge axes (a spherical joint's moment in
        body axes), in the order of ``joint_rates``.
        """
        system = self.system
        q, w, q_rate, w_rate = system._globals()
        kin = system.kinematics(q, w, q_rate, w_rate)
        system.set_ports(kin, q_rate, w_rate)
        res = system.resultants()
        frames = kin["y"][0]
        F, R, n = system._flex, system._rig, len(system.scene.bodies)
        momentum, momentum_rate, applied = np.zeros((n, 6)), np.zeros((n, 6)), np.zeros((n, 6))
        inv_dt = float(system.inv_dt.value)
        momentum[F] = res["momentum"][F, :6]
        if system.conservative:
            momentum_rate[F] = (res["momentum_plus"][F, :6] - res["momentum_minus"][F, :6]) * inv_dt
            s_rate = (kin["plus"][0].s - kin["minus"][0].s) * inv_dt
        else:
            momentum_rate[F] = res["momentum_rate"][F, :6]
            s_rate = frames.s_rate
        if "forcing" in res:
            applied[F] = res["forcing"][F, :6]
        if R.size:
            momentum[R] = np.einsum("nij,nj->ni", system._rigid_masses, frames.s[R])
            momentum_rate[R] = np.einsum("nij,nj->ni", system._rigid_masses, s_rate[R])
        if system.scene.model.has_gravity:
            g_body = frames.A @ system._gravity
            mass, first_moment = np.zeros(n), np.zeros((n, 3))
            lay = system.port
            mass[F], first_moment[F] = res["lagrangian"][F, lay.height], res["lagrangian"][F, lay.gravity]
            if R.size:
                mass[R], first_moment[R] = -system._rigid_gravities[:, 3], -system._rigid_gravities[:, :3]
            applied[:, :3] += mass[:, None] * g_body
            applied[:, 3:] += chain.cross(first_moment, g_body)
        V, Omega = frames.s[:, :3], frames.s[:, 3:]
        p, h = momentum[:, :3], momentum[:, 3:]
        wrench = np.concatenate([momentum_rate[:, :3] + chain.cross(Omega, p),
                                 momentum_rate[:, 3:] + chain.cross(Omega, h) + chain.cross(V, p)], axis=1) - applied
        generalized, _, subtree = chain.pullback(system.topology, frames, w, wrench, subtrees=True)
        if system.scene.base.kind == "free":
            subtree[0] = np.nan
        return subtree[:, :3].copy(), subtree[:, 3:].copy(), generalized[self._joint_speeds]

    def points(self):
        """(origins (N, 3), far ends (N, 3): tips, or next hinges of rigid bodies, the direction cosines A
        (N, 3, 3) of every body (C_1 = A[0]), V_o1, omega_1)."""
        frames, q, _ = self._sweep()
        top = self.system.topology
        offsets = np.array([chain._tip(top, b, q) if top.tip_select[b] is not None else top.next_hinge[b]
                            for b in range(len(top.parent))])
        ends = frames.R + np.einsum("nji,nj->ni", frames.A, offsets)
        return frames.R.copy(), ends, frames.A.copy(), frames.s[0, :3].copy(), frames.s[0, 3:].copy()

    def section_loads(self) -> fem.Function:
        """Section forces (N, Q_y, Q_z) and moments (T, M_y, M_z) at the flexible bodies' nodes (body axes;
        a 6-vector Lagrange function with the centreline's nodes)."""
        self._refresh()  # the port data of the state (the tip values)
        if self._flex_cells.size:
            self._loads_average.cellwise.interpolate(self._loads_expr, cells0=self._flex_cells)
        return self._loads_average()

    def frames(self) -> tuple[np.ndarray, np.ndarray]:
        """Origins ``R_o`` (N, 3, inertial axes) and direction cosines ``A`` (N, 3, 3) of the body frames."""
        frames, _, _ = self._sweep()
        return frames.R.copy(), frames.A.copy()

