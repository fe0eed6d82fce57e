"""State form for control design: operating points, linearisation, modes, reduced models.

The paper's purpose for the hybrid equations is a set "cast in state form,
thus making it suitable for control design". dolfmb's monolithic system is
``F(dy/dt, y, u) = 0`` (:mod:`dolfmb.system`, first order: coordinates and
speeds of the FE fields and of the globals); about an operating point
``(dy0/dt, y0, u0)`` its linearisation is the descriptor system

    E dx/dt = A_d x + B_d u,   E = dF/d(dy/dt),  A_d = -dF/dy,  B_d = -dF/du,

with ``x = y - y0`` over the unknowns that are not Dirichlet dofs, and the
state form ``dx/dt = A x + B u`` with ``A = E^-1 A_d``, ``B = E^-1 B_d``
when E is regular (it is singular only without rotatory inertia: massless
section rotations). E and A_d are the Jacobian blocks Newton uses (assembled
at shifts 0 and 1), so the gyroscopic, centrifugal and - when switched on -
geometric-stiffening terms of a steady motion are in them exactly. F is linear
in the inputs (hinge torques, base force and torque, actuator signals), so
B_d is a difference of two residuals, exact to round-off.

Operating points (:func:`operating_point`): the scene's initial rigid motion
is held - zero speeds (rest) or constant rates (a hinge or a base turning
steadily, a prescribed ``rate`` law) - and the elastic unknowns are solved
for, so that a spinning beam is linearised about its centrifugally loaded
steady state. The residual of the rigid rows there is reported as the
generalized force it takes to hold that motion (zero for a free steady
motion; not zero e.g. for a pendulum held away from its equilibrium).

Outputs ``y = C x`` (D = 0): hinge angles and rates, tip displacements and
rotations (body axes), tip positions (inertial, by central differences of the
kinematics), and the scene's sensors (a field or its rate at a point).

Modes (:func:`modes`): eigenvalues ``lambda`` of ``A_d phi = lambda E phi``
by SLEPc (Krylov-Schur, shift-and-invert about a target) or dense LAPACK,
natural frequency ``|lambda|``, damping ratio ``-Re lambda / |lambda|``;
zero roots (rigid-body modes, cyclic coordinates) are reported apart.
:func:`truncate` keeps the rigid and the k lowest vibration modes by spectral
projection (real Schur forms, so defective zero roots are fine) and bounds the
error by the static contribution of the neglected modes.

Serial only: these systems are small and dense.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
from .bodies import FIELD_NAMES
from .bodysystem import BodySystem
from .coupling import slot_names
from .integrate import Integrator
from .scene import Scene, SceneError
from . import simulate
from .system import System

#: Either monolithic system (the body-local one for long chains, :func:`dolfmb.simulate.build_system`).
Plant = System | BodySystem

ZERO_ROOT = 1e-7  # |lambda| below ZERO_ROOT * (typical |lambda|) counts as a zero root
NEUTRAL = 1e-6  # |Re lambda| below NEUTRAL * |lambda| counts as undamped (the roots' round-off is ~1e-9 |lambda|)


@dataclass
class LinearModel:
    """A linear model about an operating point; see the module docstring for the equations."""

    E: np.ndarray
    A_d: np.ndarray
    B_d: np.ndarray
    C: np.ndarray
    state_names: list[str]
    input_names: list[str]
    output_names: list[str]
    x0: np.ndarray  # the operating point (free unknowns)
    u0: np.ndarray  # the inputs there
    hold_forces: dict[str, float]  # residual of the rigid rows at the operating point
    A: np.ndarray | None = None  # state form (None if E is singular)
    B: np.ndarray | None = None
    E_condition: float = 1.0  # 2-norm condition number of E: A = E^-1 A_d loses about log10 of it in digits
    system: Plant | None = field(default=None, repr=False)  # kept for mode pictures
    free: np.ndarray | None = field(default=None, repr=False)  # free indices of the blocked state

    @property
    def D(self) -> np.ndarray:
        return np.zeros((self.C.shape[0], self.B_d.shape[1]))


# --- indexing of the blocked state (serial) ------------------------------------------


def _block_offsets(system: Plant) -> np.ndarray:
    sizes = [V.dofmap.index_map.size_local * V.dofmap.index_map_bs for V in system.spaces]
    return np.concatenate([[0], np.cumsum(sizes)])


def _free_indices(system: Plant) -> np.ndarray:
    """Indices of the blocked state that are not Dirichlet dofs."""
    off = _block_offsets(system)
    fixed = [off[block] + bc.dof_indices()[0] for bc, block in zip(system.bcs, system.bc_blocks)]
    return np.setdiff1d(np.arange(off[-1]), np.concatenate(fixed) if fixed else [])


def _dense(mat) -> np.ndarray:
    """A dense copy (``Mat.convert`` without ``out`` converts ``mat`` itself)."""
    dense = mat.copy()
    dense.convert("dense")
    array = dense.getDenseArray().copy()
    dense.destroy()
    return array


def _state_names(system: Plant) -> list[str]:
    """A name for every entry of the blocked state (fields: body.field(x), globals: slot.name)."""
    scene, lay, n = system.scene, system.layout, system.bm.n_fields
    X = system.spaces[0].tabulate_dof_coordinates()[:, 0]
    body_at = {}
    for b, x0 in system.bm.offsets.items():
        for i in np.flatnonzero((X >= x0 - 1e-12) & (X <= x0 + scene.bodies[b].length + 1e-12)):
            body_at[i] = (scene.bodies[b].name, X[i] - x0)
    fields = []
    for node in range(X.size):
        name, x = body_at.get(node, ("?", X[node]))
        fields += [f"{name}.{FIELD_NAMES[c]}({x:.6g})" for c in range(n)]
    q_names, w_names = [], []
    for slot in lay.slots:
        q, w = slot_names(slot, scene)
        q_names, w_names = q_names + q, w_names + w
    q_names += ["-"] * (lay.nq == 0)
    w_names += ["-"] * (lay.nw == 0)
    return fields + [f + "_rate" for f in fields] + q_names + w_names


def _rigid_indices(system: Plant) -> tuple[np.ndarray, np.ndarray]:
    """Blocked indices of the rigid coordinates and speeds (all globals but the tip values)."""
    off = _block_offsets(system)
    q, w = [], []
    for slot in system.layout.slots:
        if slot.kind != "tip":
            q += list(range(off[2] + slot.q.start, off[2] + slot.q.stop))
            w += list(range(off[3] + slot.w.start, off[3] + slot.w.stop))
    return np.array(q, dtype=int), np.array(w, dtype=int)


# --- operating point and Jacobians --------------------------------------------------


class _Evaluator:
    """F, dF/dy and dF/d(dy/dt) of an integrator's system at given (y, dy/dt), dense."""

    def __init__(self, integrator: Integrator):
        self.integrator = integrator
        self.Y = integrator.ts.getSolution()
        self.Ydot = self.Y.duplicate()
        self.Ydot.set(0.0)
        self.F = self.Y.duplicate()

    def residual(self) -> np.ndarray:
        self.integrator._load_state(self.Y, self.Ydot)
        self.integrator.assemble_residual(self.Y, self.F)
        return self.F.getArray().copy()

    def state_jacobian(self) -> np.ndarray:
        """dF/dy (the Jacobian at shift 0)."""
        self.integrator._load_state(self.Y, self.Ydot)
        self.integrator.assemble_jacobian(0.0, self.integrator.J)
        return _dense(self.integrator.J)

    def jacobians(self) -> tuple[np.ndarray, np.ndarray]:
        """(dF/dy, dF/d(dy/dt)) from the Jacobians ``dF/dy + shift dF/d(dy/dt)`` at shift 0 and at a
        shift that makes both terms of one size: ``J(1) - J(0)`` would lose the digits of dF/d(dy/dt)
        under a stiff dF/dy (1.6e-7 of it at E = 1e14 Pa)."""
        dy = self.state_jacobian()
        J = self.integrator.J
        self.integrator.assemble_jacobian(1.0, J)
        rough = _dense(J) - dy
        shift = max(1.0, np.abs(dy).max() / max(np.abs(rough).max(), 1e-300))
        if shift == 1.0:
            return dy, rough
        self.integrator.assemble_jacobian(shift, J)
        return dy, (_dense(J) - dy) / shift

    def destroy(self) -> None:
        for v in (self.Ydot, self.F):
            v.destroy()


def operating_point(ev: _Evaluator, system: Plant, tol: float = 1e-11, max_it: int = 30) -> dict[str, float]:
    """Hold the rigid motion of the current state, solve the elastic unknowns; return the hold forces.

    The rigid coordinates advance at the rates their kinematic rows give
    (``dq/dt = B(q) w``, zero at rest); all other rates are zero.
    """
    free = _free_indices(system)
    rigid_q, rigid_w = _rigid_indices(system)
    elastic = np.setdiff1d(free, np.concatenate([rigid_q, rigid_w]))
    f0 = ev.residual()  # kinematic rows at zero rates: -B(q) w
    ydot = ev.Ydot.getArray()
    ydot[rigid_q] = -f0[rigid_q]
    ev.Ydot.setArray(ydot)
    scale, step = None, np.inf
    for _ in range(max_it):
        f = ev.residual()
        norm = np.abs(f[elastic]).max() if elastic.size else 0.0
        scale = max(norm, 1.0) if scale is None else scale
        y = ev.Y.getArray()
        # converged: residual small, or the Newton step at the round-off of the state
        # (penalty terms leave a residual floor above tol * scale)
        if norm <= tol * scale or step <= 1e-13 * np.abs(y[elastic]).max(initial=0.0) + 1e-300:
            break
        dy = ev.state_jacobian()
        delta = np.linalg.solve(dy[np.ix_(elastic, elastic)], f[elastic])
        y[elastic] -= delta
        step = np.abs(delta).max()
        ev.Y.setArray(y)
    else:
        raise RuntimeError(f"operating point: Newton did not converge in {max_it} iterations (residual {norm:.3e}, "
                           f"last step {step:.3e})")
    names = _state_names(system)
    return {names[i]: float(f[i]) for i in rigid_w}


# --- outputs ------------------------------------------------------------------------


def _output_rows(system: Plant, ev: _Evaluator) -> tuple[np.ndarray, list[str]]:
    """C over the blocked state: hinge coordinates and speeds, tip values, tip positions, sensors."""
    scene, lay = system.scene, system.layout
    off = _block_offsets(system)
    size = off[-1]
    rows, names = [], []

    def unit(i):
        r = np.zeros(size)
        r[i] = 1.0
        return r

    all_names = _state_names(system)
    for slot in lay.slots:
        if slot.kind in ("hinge", "spherical"):
            for i in range(slot.q.start, slot.q.stop):
                rows.append(unit(off[2] + i))
                names.append(all_names[off[2] + i])
            for i in range(slot.w.start, slot.w.stop):
                rows.append(unit(off[3] + i))
                names.append(all_names[off[3] + i])
    for slot in lay.slots:
        if slot.kind == "tip":
            for i in range(slot.q.start, slot.q.stop):
                rows.append(unit(off[2] + i))
                names.append(all_names[off[2] + i])
    # inertial tip positions (the results' tip_position: each body's far end, a flexible body's tip or
    # a rigid body's next hinge): central differences of the kinematics in the coordinates
    outputs = system.outputs()
    gq = system.u.gq
    base = gq.x.array.copy()
    n_bodies = len(scene.bodies)
    jac = np.zeros((3 * n_bodies, size))
    h = 1e-6
    for i in range(lay.nq):
        values = []
        for sign in (1.0, -1.0):
            gq.x.array[:] = base
            gq.x.array[i] += sign * h
            values.append(outputs.points()[1].ravel())
        jac[:, off[2] + i] = (values[0] - values[1]) / (2 * h)
    gq.x.array[:] = base
    for b, body in enumerate(scene.bodies):
        for k, c in enumerate("xyz"):
            rows.append(jac[3 * b + k])
            names.append(f"{body.name}.tip.position_{c}")
    for sensor in scene.sensors:
        rows.append(_sensor_row(system, sensor, off))
        names.append(f"sensor.{sensor.name}")
    return np.array(rows).reshape(len(rows), size), names


def _sensor_row(system: Plant, sensor, off: np.ndarray) -> np.ndarray:
    """Coefficients of one field (or its rate) at a point: interior part + tip basis times the tip value."""
    scene = system.scene
    b = next(k for k, body in enumerate(scene.bodies) if body.name == sensor.body)
    X = system.bm.offsets[b] + sensor.x
    comp = FIELD_NAMES.index(sensor.quantity)
    V = system.spaces[0]
    n = system.bm.n_fields
    msh = system.bm.mesh
    cells = system.bm.cells[b]
    geom = msh.geometry
    row = np.zeros(off[-1])
    for cell in cells:
        nodes = geom.x[geom.dofmaps[0][cell], 0]
        lo, hi = nodes.min(), nodes.max()
        if lo - 1e-12 <= X <= hi + 1e-12:
            break
    xi = np.array([[(X - nodes[0]) / (nodes[1] - nodes[0])]])
    basis = V.element.basix_element.tabulate(0, xi)[0, 0, :, 0]
    dofs = V.dofmap.cell_dofs(cell)
    tip_values = system.bm.tip_basis.x.array[system.bm.tip_basis.function_space.dofmap.cell_dofs(cell)]
    phi = float(basis @ tip_values)  # the tip basis function at the point
    block = 1 if sensor.rate else 0
    for coefficient, dof in zip(basis, dofs):
        row[off[block] + n * dof + comp] += coefficient
    slot = system.layout.get(f"tip{b + 1}")
    if comp in slot.components:
        i = slot.components.index(comp)
        row[off[3] + slot.w.start + i if sensor.rate else off[2] + slot.q.start + i] += phi
    return row


# --- linearisation --------------------------------------------------------------------


def linearize(scene: Scene, t: float = 0.0) -> LinearModel:
    """The linear model of ``scene`` about its operating point at time ``t`` (serial)."""
    from mpi4py import MPI

    if MPI.COMM_WORLD.size > 1:
        raise SceneError("", "linearize and modes run in serial (the systems are small): run without mpirun")
    system = simulate.build_system(scene, MPI.COMM_SELF, conservative=False)
    integrator = Integrator(system)
    ev = _Evaluator(integrator)
    try:
        integrator.set_time(t)  # laws and prescribed motion at t; callbacks at the initial state
        hold = operating_point(ev, system)
        f0 = ev.residual()
        dy, dydot = ev.jacobians()
        inputs = system.inputs()
        F_u = np.zeros((f0.size, len(inputs)))
        u0 = np.array([float(c.value) for _, c in inputs])
        for j, (_, const) in enumerate(inputs):  # F is linear in the inputs
            const.value = u0[j] + 1.0
            F_u[:, j] = ev.residual() - f0
            const.value = u0[j]
        C_full, output_names = _output_rows(system, ev)
        y0 = ev.Y.getArray().copy()
    finally:
        ev.destroy()
        integrator.destroy()
    free = _free_indices(system)
    names = _state_names(system)
    E, A_d = dydot[np.ix_(free, free)], -dy[np.ix_(free, free)]
    model = LinearModel(E=E, A_d=A_d, B_d=-F_u[free], C=C_full[:, free], state_names=[names[i] for i in free],
                        input_names=[n for n, _ in inputs], output_names=output_names, x0=y0[free], u0=u0,
                        hold_forces=hold, system=system, free=free)
    model.E_condition = float(np.linalg.cond(E))
    if model.E_condition < 1e13:
        model.A = np.linalg.solve(E, A_d)
        model.B = np.linalg.solve(E, model.B_d)
    return model


# --- modes ----------------------------------------------------------------------------


@dataclass
class Modes:
    """Roots of a linear model: vibration modes (one per conjugate pair), real roots, zero roots."""

    eigenvalues: np.ndarray  # complex, one per vibration mode (Im > 0) then real roots, sorted by |lambda|
    vectors: np.ndarray  # (n, k) complex right eigenvectors, columns as eigenvalues
    zero_roots: int  # rigid-body modes and cyclic coordinates (|lambda| ~ 0)

    @property
    def frequency(self) -> np.ndarray:
        """Undamped natural frequencies |lambda| (rad/s)."""
        return np.abs(self.eigenvalues)

    @property
    def damping_ratio(self) -> np.ndarray:
        return -self.eigenvalues.real / np.abs(self.eigenvalues)

    @property
    def unstable(self) -> np.ndarray:
        """Roots with Re lambda > NEUTRAL |lambda| (growth faster than round-off can explain)."""
        return self.eigenvalues.real > NEUTRAL * np.abs(self.eigenvalues)


def _balanced(A: np.ndarray, E: np.ndarray, sweeps: int = 4) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Row and column scaling by powers of 2 of the pencil (A, E): same roots, better QZ accuracy.

    Returns ``(Dr A Dc, Dr E Dc, diag(Dc))``; eigenvectors of the scaled pencil times Dc
    are those of the original (penalty terms leave entries spread over many decades).
    """
    rows, cols = np.ones(A.shape[0]), np.ones(A.shape[1])
    size = np.abs(A) + np.abs(E)
    for _ in range(sweeps):
        scaled = rows[:, None] * size * cols[None, :]
        rows *= 2.0 ** -np.round(np.log2(np.maximum(scaled.max(axis=1), 1e-300)))
        scaled = rows[:, None] * size * cols[None, :]
        cols *= 2.0 ** -np.round(np.log2(np.maximum(scaled.max(axis=0), 1e-300)))
    return rows[:, None] * A * cols[None, :], rows[:, None] * E * cols[None, :], cols


def _refined(model: LinearModel, found: Modes, steps: int = 3) -> Modes:
    """Shifted inverse iteration on each root: QZ of a penalised pencil leaves absolute errors
    of ~1e-6 that would make slow roots look damped or unstable; three steps of
    (A_d - lambda E)^-1 E and the residual-minimising quotient recover them to ~1e-9."""
    lam, vec = found.eigenvalues.copy(), found.vectors.copy()
    for k, sigma in enumerate(found.eigenvalues):
        lu = scipy.linalg.lu_factor(model.A_d - sigma * model.E)
        x = vec[:, k] / np.linalg.norm(vec[:, k])
        for _ in range(steps):
            x = scipy.linalg.lu_solve(lu, model.E @ x)
            x /= np.linalg.norm(x)
        Ex = model.E @ x
        lam[k] = np.vdot(Ex, model.A_d @ x) / np.vdot(Ex, Ex)
        vec[:, k] = x
    return Modes(lam, vec, found.zero_roots)


def _classify(lam: np.ndarray, vec: np.ndarray, count: int) -> Modes:
    scale = np.median(np.abs(lam)) if lam.size else 1.0
    zero = np.abs(lam) <= ZERO_ROOT * max(scale, 1.0)
    pick = ~zero & ((lam.imag > ZERO_ROOT * np.abs(lam)) | (np.abs(lam.imag) <= ZERO_ROOT * np.abs(lam)))
    lam, vec = lam[pick], vec[:, pick]
    order = np.argsort(np.abs(lam))[:count]
    return Modes(lam[order], vec[:, order], int(zero.sum()))


def modes(model: LinearModel, count: int = 10, target: float = 0.0, solver: str = "slepc") -> Modes:
    """The ``count`` lowest modes about the operating point (``solver`` "slepc" or "dense").

    SLEPc: generalized non-Hermitian problem ``A_d phi = lambda E phi``,
    Krylov-Schur with shift-and-invert about ``target`` (1/s), which finds
    the roots nearest to it (a target of exactly 0 is moved to -1e-6 of the
    system's largest frequency scale, so that zero roots do not make the
    shifted operator singular); "dense": all roots by LAPACK (QZ on the pencil
    balanced by powers of 2), the ``count`` returned ones refined by inverse iteration.
    """
    if count < 1:
        raise ValueError(f"count = {count}: must be >= 1")
    n = model.E.shape[0]
    if solver == "dense" or n < 12:
        A, E, right = _balanced(model.A_d, model.E)
        lam, vec = scipy.linalg.eig(A, E)
        finite = np.isfinite(lam)
        found = _classify(lam[finite], right[:, None] * vec[:, finite], count)
        return _refined(model, found)
    if solver != "slepc":
        raise ValueError(f"solver = {solver!r}: must be 'slepc' or 'dense'")
    from petsc4py import PETSc
    from slepc4py import SLEPc

    def petsc_dense(a):
        m = PETSc.Mat().createDense(a.shape, array=np.ascontiguousarray(a), comm=PETSc.COMM_SELF)
        m.assemble()
        return m

    if target == 0.0:  # rigid-body modes make A_d singular: shift off zero, by 1e-6 of the frequency scale
        target = -1e-6 * np.sqrt(np.abs(model.A_d).sum(axis=0).max() / max(np.abs(model.E).sum(axis=0).max(), 1e-300))
    A, E = petsc_dense(model.A_d), petsc_dense(model.E)
    eps = SLEPc.EPS().create(PETSc.COMM_SELF)
    eps.setOptionsPrefix("dolfmb_modes_")
    eps.setOperators(A, E)
    eps.setProblemType(SLEPc.EPS.ProblemType.GNHEP)
    eps.setType(SLEPc.EPS.Type.KRYLOVSCHUR)
    eps.setDimensions(min(2 * count + 12, n - 2))
    eps.setTarget(target)
    eps.setWhichEigenpairs(SLEPc.EPS.Which.TARGET_MAGNITUDE)
    st = eps.getST()
    st.setType(SLEPc.ST.Type.SINVERT)
    ksp = st.getKSP()
    ksp.setType("preonly")
    ksp.getPC().setType("lu")
    eps.setTolerances(1e-12, 500)
    eps.setFromOptions()
    try:
        eps.solve()
        vr, vi = A.createVecs()[0], A.createVecs()[0]
        lam, vec = [], []
        for i in range(eps.getConverged()):
            value = eps.getEigenpair(i, vr, vi)
            lam.append(complex(value))
            vec.append(vr.getArray() + 1j * vi.getArray())
    finally:
        for obj in (eps, A, E):
            obj.destroy()
    return _classify(np.array(lam), np.array(vec).T.reshape(n, -1), count)


def mode_shape_results(model: LinearModel, mode_vectors: np.ndarray, fraction: float = 0.1) -> dict:
    """Results channels (as from a run) with the operating point at t = 0 and each mode at t = 1, 2, ...

    Each mode is the real part of its eigenvector, scaled so that its
    largest centreline displacement is ``fraction`` of the chain's extent;
    :func:`dolfmb.viz.render_chain` draws frame k against frame 0.
    """
    from .results import Recorder

    system = model.system
    off = _block_offsets(system)
    funcs = system.u.state

    def load(vector):
        full = np.zeros(off[-1])
        full[model.free] = vector
        for k, f in enumerate(funcs):
            f.x.array[:] = full[off[k]:off[k + 1]]
            f.x.scatter_forward()

    recorder = Recorder(system, None)
    load(model.x0)
    recorder.record(0.0)
    rest = recorder.data["centreline"][-1]
    extent = float(np.ptp(rest, axis=0).max()) or 1.0
    position = (model.free < off[1]) | ((model.free >= off[2]) & (model.free < off[3]))  # fq and gq entries
    for k in range(mode_vectors.shape[1]):
        vector = mode_vectors[:, k]
        largest = vector[position][np.argmax(np.abs(vector[position]))]
        shape = (vector * np.conj(largest) / abs(largest)).real  # the phase in which the displacements peak
        # scale from a small probe (the kinematics are nonlinear, the probe keeps them near linear)
        probe = 1e-3 / max(np.abs(shape).max(), 1e-300)
        load(model.x0 + probe * shape)
        recorder.record(float(k + 1))
        moved = np.abs(recorder.data["centreline"][-1] - rest).max()
        for channel in recorder.data.values():
            channel.pop()
        load(model.x0 + probe * fraction * extent / max(moved, 1e-300) * shape)
        recorder.record(float(k + 1))
    load(model.x0)
    return recorder.arrays()


# --- modal truncation ---------------------------------------------------------------------


def truncate(model: LinearModel, k: int) -> tuple[LinearModel, float]:
    """Keep the zero roots and the ``k`` lowest modes; return the reduced model and its error bound.

    Modes of equal frequency (to 1e-6) are kept or dropped together, so the
    reduced model may hold more than k modes.

    Spectral projection: V spans the right invariant subspace of the kept
    roots, W the left one, ``A_r = (W^T V)^-1 W^T A V`` etc. The bound is
    the 2-norm of the neglected modes' static contribution ``C_n A_n^-1 B_n``
    (the reduced model misses exactly that at zero frequency).
    """
    if model.A is None:
        raise ValueError("truncate needs the state form: E is singular (model.rotatory_inertia = false)")
    lam = np.linalg.eigvals(model.A)
    scale = max(np.median(np.abs(lam)), 1.0)
    zero = np.abs(lam) <= ZERO_ROOT * scale
    # one entry per mode: a conjugate pair counts once, a real root once
    moving = np.sort(np.abs(lam[~zero & (lam.imag >= -ZERO_ROOT * np.abs(lam))]))
    if k < 0 or k > moving.size:
        raise ValueError(f"k = {k}: must be in [0, {moving.size}] (the modes of the model)")
    if k == 0:
        cutoff = ZERO_ROOT * scale
    else:
        # never split a group of equal frequencies (symmetric sections): keep the whole group
        last = moving[k - 1]
        above = moving[moving > last * (1 + 1e-6)]
        cutoff = 0.5 * (last + above[0]) if above.size else 2 * last

    def kept(re, im=0.0):
        return abs(complex(re, im)) <= cutoff

    def dropped(re, im=0.0):
        return not kept(re, im)

    def subspaces(select):
        T, V, m = scipy.linalg.schur(model.A, output="real", sort=select)
        _, W, _ = scipy.linalg.schur(model.A.T, output="real", sort=select)
        return V[:, :m], W[:, :m]

    def project(V, W):
        G = W.T @ V
        return (np.linalg.solve(G, W.T @ model.A @ V), np.linalg.solve(G, W.T @ model.B), model.C @ V)

    Ar, Br, Cr = project(*subspaces(kept))
    An, Bn, Cn = project(*subspaces(dropped))
    bound = float(np.linalg.norm(Cn @ np.linalg.solve(An, Bn), 2)) if An.size else 0.0
    names = [f"modal{i}" for i in range(Ar.shape[0])]
    reduced = LinearModel(E=np.eye(Ar.shape[0]), A_d=Ar, B_d=Br, C=Cr, state_names=names,
                          input_names=model.input_names, output_names=model.output_names,
                          x0=np.zeros(Ar.shape[0]), u0=model.u0, hold_forces=model.hold_forces, A=Ar, B=Br)
    return reduced, bound


# --- files ---------------------------------------------------------------------------------


def save(model: LinearModel, path, sparse: bool = False, reduced: tuple[LinearModel, float] | None = None) -> None:
    """Write the model to NPZ: A, B, C, D (state form), E, A_d, B_d (descriptor), names, x0, u0.

    ``sparse``: E, A_d, B_d as CSR triplets (``E_data``, ``E_indices``,
    ``E_indptr``, ``E_shape``) and no dense state form. ``reduced``: also
    ``Ar, Br, Cr`` and ``truncation_bound``.
    """
    import scipy.sparse

    out = {"C": model.C, "D": model.D, "state_names": np.array(model.state_names),
           "input_names": np.array(model.input_names), "output_names": np.array(model.output_names),
           "x0": model.x0, "u0": model.u0, "E_condition": model.E_condition,
           "hold_names": np.array(list(model.hold_forces)), "hold_forces": np.array(list(model.hold_forces.values()))}
    if sparse:
        for key in ("E", "A_d", "B_d"):
            m = scipy.sparse.csr_matrix(getattr(model, key))
            out.update({f"{key}_data": m.data, f"{key}_indices": m.indices, f"{key}_indptr": m.indptr,
                        f"{key}_shape": np.array(m.shape)})
    else:
        out.update(E=model.E, A_d=model.A_d, B_d=model.B_d)
        if model.A is not None:
            out.update(A=model.A, B=model.B)
    if reduced is not None:
        r, bound = reduced
        out.update(Ar=r.A, Br=r.B, Cr=r.C, truncation_bound=bound)
    np.savez(path, **out)

