"""Static equilibrium (issue 10, item 3): ``solver.kind = "static"`` and ``solver.initial_state = "static"``.

A static equilibrium is a state at rest that the equations of motion keep at
rest: the residual of the monolithic system at zero rates vanishes,

    F(Y, dY/dt = 0) = 0.

Its rows are those of the dynamics with every rate set to zero: the kinematic
rows (41b, 76a-d) and the fields' ``du/dt - v`` force the speeds and the
velocity fields to zero, and the rows (57) and (76h-l) become the balance of
the elastic, spring and gravity forces with the applied loads at t = 0
(``-D_q^T dL/dq - D^T f = 0``). With a prescribed base moving at t = 0 it is
the relative equilibrium in the frame of that motion (its velocity and
acceleration at t = 0 load the bodies). Nothing is written twice: the
residual and the Jacobian (at ``shift`` = 0) are the system's own, so a
dynamic run started at this state stays at rest to round-off.

Euler parameters (spherical joints) have four coordinates but three speeds:
their four kinematic rows at rest, ``-1/2 G(q)^T w``, have no component along
``q`` (``G(q) q = 0``); the static rows add ``q (|q|^2 - 1) / 2`` to them, the
unit norm, so the system is square.

Load stepping. The loads are applied in ``solver.load_steps`` increments of
the load fraction lambda by the homotopy

    G(Y; lambda) = F(Y, 0) - (1 - lambda) F(Y_0, 0),

``Y_0`` the scene's initial state: G(Y_0; 0) = 0 and G(Y; 1) = F(Y, 0). From
an unstressed initial state (springs at their neutral angles, straight
bodies) ``-F(Y_0, 0)`` is the applied load itself, so this is load stepping;
otherwise it steps the out-of-balance load. Each increment is solved by
Newton with a fresh Jacobian and a backtracking line search (SNES, options
prefix ``dolfmb_static_``; the stopping tests of the time steps,
:meth:`dolfmb.integrate.Integrator._converged`), from the previous
equilibrium extrapolated along the path; an increment that fails is retried at a quarter of its size, up to
:data:`CUTBACKS` times, after which :class:`~dolfmb.integrate.SolverError`
says how far the loads got.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from dolfinx import fem
from dolfinx.fem import petsc as fem_petsc
from petsc4py import PETSc

#: How many times an increment that fails is retried at a quarter of its size.
CUTBACKS = 6


@dataclass
class StaticReport:
    """What a static solve did: accepted load ``increments``, ``cutbacks`` (increments retried
    smaller), ``newton_iterations`` over all increments, the 2-norm of ``F(Y, 0)`` at the
    equilibrium (``residual``) and the wall time (``seconds``)."""

    increments: int
    cutbacks: int
    newton_iterations: int
    residual: float
    seconds: float

    def arrays(self) -> dict[str, np.ndarray]:
        """The report as 0-d arrays named ``static_*`` (for the results NPZ)."""
        return {f"static_{name}": np.array(value) for name, value in vars(self).items()}


def quaternion_rows(system) -> list[np.ndarray]:
    """Local indices (in the monolithic vector, this rank's owned entries) of the four Euler parameters
    of each spherical joint; empty on ranks that do not own the globals."""
    slots = [slot for slot in system.layout.slots if slot.kind == "spherical"]
    if not slots:
        return []
    markers = [fem.Function(V) for V in system.spaces]
    for k, slot in enumerate(slots):
        markers[2].x.array[slot.q] = 1.0 + 4 * k + np.arange(4)
    vec = system.create_vector()
    fem_petsc.assign(markers, vec)
    values = vec.getArray(readonly=True).copy()
    vec.destroy()
    found = np.flatnonzero(values)
    found = found[np.argsort(values[found])]
    return [group for group in found.reshape(-1, 4)] if found.size else []


class _Static:
    """The SNES callbacks of a static solve on ``integrator``'s system."""

    def __init__(self, integrator):
        self.integrator = integrator
        self.system = integrator.system
        self.lam = 1.0
        self.rest = integrator.x.duplicate()
        self.rest.zeroEntries()  # dY/dt = 0
        self.initial = integrator.x.duplicate()  # F(Y_0, 0)
        self.quaternions = quaternion_rows(self.system)
        self.start = 0  # the first global index this rank owns (solve() sets it)

    def residual(self, Y, F) -> None:
        """F(Y, 0) without the load homotopy (Dirichlet rows: Y), with the unit norm of the Euler parameters."""
        system = self.system
        system.load(Y, self.rest)
        self.integrator._set_time_in_callback(0.0)  # state feedback torques at Y; a failure stops the solve
        system.assemble_residual(Y, F)
        if self.quaternions:
            y, f = Y.getArray(readonly=True), F.getArray()
            for rows in self.quaternions:
                q = y[rows]
                f[rows] += 0.5 * q * (q @ q - 1.0)

    def function(self, snes, Y, F) -> None:
        self.residual(Y, F)
        F.axpy(-(1.0 - self.lam), self.initial)

    def jacobian(self, snes, Y, J, P) -> None:
        system = self.system
        system.load(Y, self.rest)
        self.integrator._set_time_in_callback(0.0)
        system.assemble_jacobian(0.0, J)
        if self.quaternions:
            y = Y.getArray(readonly=True)
            for rows in self.quaternions:
                q = y[rows]
                block = np.outer(q, q) + 0.5 * (q @ q - 1.0) * np.eye(4)
                index = (rows + self.start).astype(PETSc.IntType)
                J.setValues(index, index, block, addv=PETSc.InsertMode.ADD_VALUES)
            J.assemble()


def _unsprung(scene) -> list[str]:
    """The joints that only the loads can hold (no spring): the usual cause of a singular statics."""
    joints = [("base.joint", scene.base.joint)] + [(scene.hinge_path(k), h) for k, h in enumerate(scene.hinges)]
    return [f"{path} ({joint.kind})" for path, joint in joints
            if joint is not None and joint.kind != "fixed" and not any(k > 0 for k in (joint.stiffness or ()))]


def solve(integrator, prefix: str = "dolfmb_static_") -> StaticReport:
    """The static equilibrium of the integrator's system at t = 0, left in ``system.u.state`` (rates zero).

    Starts from the state the system holds (the scene's initial state) and applies the loads in
    ``solver.load_steps`` increments (module docstring). Raises
    :class:`~dolfmb.integrate.SolverError` naming the load fraction reached when an increment fails
    :data:`CUTBACKS` times, and a singular stiffness (a mechanism) with the joints that have no spring.
    """
    from .integrate import SolverError, direct_solver, _snes_reason

    started = time.perf_counter()
    system, solver = integrator.system, integrator.solver
    scene = system.scene
    static = _Static(integrator)
    Y = integrator.x.duplicate()
    fem_petsc.assign(system.u.state, Y)
    Y.ghostUpdate(PETSc.InsertMode.INSERT, PETSc.ScatterMode.FORWARD)
    static.start = Y.getOwnershipRange()[0]
    F = integrator.F
    integrator.set_time(0.0)  # the loads at t = 0 (a bad load is a SolverError here, outside PETSc)
    static.residual(Y, static.initial)
    integrator._raise_load_failure(0.0, "static solve: ")

    snes = PETSc.SNES().create(system.comm)
    snes.setOptionsPrefix(prefix)
    snes.setType(PETSc.SNES.Type.NEWTONLS)
    opts = PETSc.Options()
    if not opts.hasName(prefix + "snes_linesearch_type"):
        opts.setValue(prefix + "snes_linesearch_type", "bt")
    snes.setFunction(static.function, F)
    snes.setJacobian(static.jacobian, integrator.J, integrator.J)
    snes.setTolerances(rtol=solver.snes_rtol, atol=solver.snes_atol, stol=solver.snes_stol, max_it=solver.max_newton)
    snes.setConvergenceTest(integrator._converged)  # the time steps' tests
    direct_solver(snes.getKSP(), scene, system.comm, pivoting=True)  # at shift 0 the diagonal has zeros
    snes.setFromOptions()

    start_of_increment, previous = Y.duplicate(), Y.duplicate()
    Y.copy(previous)
    size = 1.0 / solver.load_steps
    lam = last_size = 0.0
    increments = cutbacks = iterations = 0
    failures = 0
    try:
        while lam < 1.0:
            trial = min(1.0, lam + size)
            Y.copy(start_of_increment)
            if last_size > 0.0:  # along the path: Y + (Y - Y_previous) step / last step
                Y.axpy((trial - lam) / last_size, start_of_increment)
                Y.axpy(-(trial - lam) / last_size, previous)
            static.lam = trial
            integrator._failure = None
            snes.solve(None, Y)
            integrator._raise_load_failure(0.0, "static solve: ")
            iterations += snes.getIterationNumber()
            reason = snes.getConvergedReason()
            if reason > 0:
                start_of_increment.copy(previous)
                last_size, lam = trial - lam, trial
                increments += 1
                failures = 0
                size = min(1.0 / solver.load_steps, 2.0 * size) if increments > 1 else size
                continue
            start_of_increment.copy(Y)
            if reason == PETSc.SNES.ConvergedReason.DIVERGED_LINEAR_SOLVE and lam == 0.0 and failures == 0:
                raise SolverError(
                    "static solve: the stiffness at the initial state is singular (a mechanism: a motion that "
                    "neither a spring nor the loads resist); joints without a spring: "
                    f"{', '.join(_unsprung(scene)) or 'none'}; give those joints a spring (stiffness) or start the "
                    "scene nearer its equilibrium (e.g. a pendulum at its hanging angle)")
            failures += 1
            cutbacks += 1
            if failures > CUTBACKS:
                loose = _unsprung(scene)
                loose = f" or meet a mechanism (joints without a spring: {', '.join(loose)})" if loose else ""
                raise SolverError(
                    f"static solve did not converge: the equilibrium was found up to {lam:.4g} of the loads "
                    f"(load fraction), and Newton failed from there to {trial:.4g} ({_snes_reason(reason)}, "
                    f"{snes.getIterationNumber()} iterations, residual {snes.getFunctionNorm():.3e}) after "
                    f"{CUTBACKS} cutbacks; the loads may pass a limit point (no equilibrium beyond it){loose}; "
                    f"raise solver.load_steps = {solver.load_steps} or solver.max_newton = {solver.max_newton}")
            size *= 0.25
        static.residual(Y, F)
        residual = F.norm()
        fem_petsc.assign(Y, system.u.state)
        for f in system.u.state:
            f.x.scatter_forward()
        for f in system.u.rates:
            f.x.array[:] = 0.0
    finally:
        for obj in (snes, Y, start_of_increment, previous, static.rest, static.initial):
            obj.destroy()
    return StaticReport(increments=increments, cutbacks=cutbacks, newton_iterations=iterations,
                        residual=float(residual), seconds=time.perf_counter() - started)


def summary(results) -> str:
    """One line: ``static equilibrium in 4 load increments (1 cut back), 15 Newton iterations, residual
    1.1e-13, 0.02 s``."""
    cut, increments = int(results["static_cutbacks"]), int(results["static_increments"])
    cutbacks = f" ({cut} cut back)" if cut else ""
    return (f"static equilibrium in {increments} load increment{'s' if increments != 1 else ''}{cutbacks}, "
            f"{int(results['static_newton_iterations'])} Newton iterations, residual "
            f"{float(results['static_residual']):.2g}, {float(results['static_seconds']):.2f} s")
