"""Time integration with PETSc TS (SNES inside) and initial conditions.

Methods (``scene.solver.method``):

* ``"midpoint"``: TSTHETA with theta = 1/2 (implicit midpoint rule, second
  order, symmetric) and the momentum rates in conservative difference form
  (see :mod:`dolfmb.system`): linear and angular momentum of a free chain
  are conserved to solver tolerance and unit Euler parameters stay unit;
* ``"alpha"``: TSALPHA, the first-order generalized-alpha method of Jansen,
  Whiting & Hulbert, second order, with numerical damping of the unresolved
  high-frequency modes set by ``rho_inf`` (1 = none, 0 = annihilation).

Steps are fixed (``-dolfmb_ts_adapt_type none``). A Newton failure, a
non-finite residual or a step that does not converge stops the run with a
:class:`SolverError`; the caller keeps the results written so far.
"""

from __future__ import annotations

import math

import numpy as np
from dolfinx.fem import petsc as fem_petsc
from petsc4py import PETSc

from .bodies import FIELD_NAMES, N_FIELDS
from .coupling import active_fields
from .rotations import quaternion_from_dcm, quaternion_from_rotation_vector
from .scene import FlexibleBody, Scene
from .system import System


JACOBIAN_LAG = 20


class SolverError(RuntimeError):
    """The time integration could not continue."""


# --- prescribed base motion ------------------------------------------------


def prescribed_motion(scene: Scene, t: float) -> tuple[np.ndarray, np.ndarray]:
    """``(V_o1, omega_1, C_1 (9), R_o1)`` of a driven base at ``t`` and its rate.

    Body-1 axes turn about the fixed unit axis ``a`` of the ground frame
    ``C_0 = base.attitude`` by ``theta(t)``: ``C_1 = C(a, theta) C_0``,
    ``omega_1 = a dtheta/dt``; the origin moves as ``R_o1 = R_0 + f(t)``
    (inertial) and ``V_o1 = C_1 dR_o1/dt`` (39).
    """
    C1, omega, omega_rate = scene.base.attitude_at(t)
    R, Rd, Rdd = scene.base.position_at(t)
    skew = np.array([[0, -omega[2], omega[1]], [omega[2], 0, -omega[0]], [-omega[1], omega[0], 0]])
    C1_rate = -skew @ C1  # (45)
    V = C1 @ Rd
    V_rate = C1_rate @ Rd + C1 @ Rdd
    value = np.concatenate([V, omega, C1.ravel(), R])
    rate = np.concatenate([V_rate, omega_rate, C1_rate.ravel(), Rd])
    return value, rate


# --- initial conditions -------------------------------------------------------


def set_initial_state(system: System) -> None:
    """Fields a (x/l)^2 from the scene, hinge angles and rates, base state."""
    scene, u, lay = system.scene, system.u, system.layout
    for f in u.state:
        f.x.array[:] = 0.0
    X = system.spaces[0].tabulate_dof_coordinates()[:, 0]
    for b, body in enumerate(scene.bodies):
        if not isinstance(body, FlexibleBody):
            continue
        x0 = system.bm.offsets[b]
        inside = (X >= x0 - 1e-12) & (X <= x0 + body.length + 1e-12)
        xi = (X[inside] - x0) / body.length
        phi = system.bm.tip_basis.x.array[inside]
        slot = lay.get(f"tip{b + 1}")
        for func, amplitudes, coords in ((u.fq, body.initial_displacement, slot.q),
                                         (u.fw, body.initial_velocity, slot.w)):
            values = func.x.array.reshape(-1, system.bm.n_fields)
            for k in range(N_FIELDS):  # the paper's five; u_x starts at zero
                values[inside, k] = amplitudes[k] * (xi**2 - phi)
            target = u.gq if func is u.fq else u.gw
            for i, comp in enumerate(slot.components):
                target.x.array[coords.start + i] = amplitudes[comp] if comp < N_FIELDS else 0.0
    if 2 not in active_fields(scene):
        u.fq.x.array.reshape(-1, system.bm.n_fields)[:, 2] = 0.0
        u.fw.x.array.reshape(-1, system.bm.n_fields)[:, 2] = 0.0
    for name, joint in system.joints():
        slot = lay.get(name)
        if slot.kind == "spherical":
            u.gq.x.array[slot.q] = quaternion_from_rotation_vector(joint.rotation)
            u.gw.x.array[slot.w] = joint.angular_velocity
        else:
            u.gq.x.array[slot.q] = joint.angles
            u.gw.x.array[slot.w] = joint.rates
    if scene.base.kind == "free":
        slot = lay.get("base")
        u.gq.x.array[slot.q] = np.concatenate([scene.base.position, quaternion_from_dcm(scene.base.attitude)])
        u.gw.x.array[slot.w] = np.concatenate([scene.base.velocity, scene.base.angular_velocity])
    for f in u.state:
        f.x.scatter_forward()


# --- the integrator ------------------------------------------------------------


class Integrator:
    """PETSc TS over the monolithic system of a scene (options prefix ``dolfmb_``).

    Work done so far, for the cost of a run: ``residual_evaluations`` (calls
    of the residual callback), ``jacobian_refreshes`` (calls of the Jacobian
    callback; the lagged Newton reuses the factorised Jacobian in between) and
    :attr:`newton_iterations_total`.
    """

    def __init__(self, system: System, prefix: str = "dolfmb_"):
        self.residual_evaluations: int = 0
        self.jacobian_refreshes: int = 0
        self.system = system
        scene = system.scene
        self.solver = scene.solver
        comm = system.comm
        self.x = fem_petsc.create_vector(system.spaces, kind="mpi")
        self.F = fem_petsc.create_vector(system.spaces, kind="mpi")
        self.blocks = self.F.getAttr("_blocks")
        self.J = fem_petsc.create_matrix(system.J_form, kind="mpi")
        self.bcs_rows = fem_petsc._bcs_by_block(fem_petsc._extract_function_spaces(system.F_form), system.bcs)
        system.dt.value = self.solver.dt
        system.inv_dt.value = 1.0 / self.solver.dt
        # feedback torques f(t, state) see the state being solved for (the stage state)
        self.callback_state = lambda: self.joint_state(float(system.time.value))
        self._data_time: float | None = None  # the time the laws and prescribed motion were evaluated at

        ts = PETSc.TS().create(comm)
        ts.setOptionsPrefix(prefix)
        if self.solver.method == "midpoint":
            ts.setType(PETSc.TS.Type.THETA)
            ts.setTheta(0.5)
        else:
            ts.setType(PETSc.TS.Type.ALPHA)
            ts.setAlphaRadius(self.solver.rho_inf)
        ts.setEquationType(PETSc.TS.EquationType.IMPLICIT)
        ts.setIFunction(self._ifunction, self.F)
        ts.setIJacobian(self._ijacobian, self.J, self.J)
        ts.setTime(0.0)
        ts.setTimeStep(self.solver.dt)
        ts.setMaxSteps(10**9)
        ts.setMaxTime(self.solver.t_end + 10 * self.solver.dt)  # steps are counted by the caller
        ts.setExactFinalTime(PETSc.TS.ExactFinalTime.STEPOVER)
        PETSc.Options().setValue(f"{prefix}ts_adapt_type", "none")
        ts.setMaxSNESFailures(1)
        ts.setErrorIfStepFails(False)
        # modified Newton: keep the factorised Jacobian over iterations and steps,
        # refresh it every JACOBIAN_LAG iterations, and after a failed step
        opts = PETSc.Options()
        for key, value in (("snes_linesearch_type", "basic"), ("snes_lag_jacobian", JACOBIAN_LAG),
                           ("snes_lag_jacobian_persists", "true")):
            if not opts.hasName(prefix + key):
                opts.setValue(prefix + key, value)
        self.prefix = prefix
        snes = ts.getSNES()
        snes.setTolerances(rtol=self.solver.snes_rtol, atol=self.solver.snes_atol, max_it=self.solver.max_newton)
        ksp = snes.getKSP()
        ksp.setType("preonly")
        pc = ksp.getPC()
        pc.setType("lu")
        # PETSc's own LU (fastest in serial) does not pivot: massless section rotations
        # (rotatory inertia off) leave zeros on the diagonal of their rate rows; MUMPS pivots
        pivoting = comm.size > 1 or not scene.model.rotatory_inertia
        pc.setFactorSolverType("mumps" if pivoting else "petsc")
        ts.setFromOptions()
        self.ts = ts

        set_initial_state(system)
        fem_petsc.assign(system.u.state, self.x)
        self.x.ghostUpdate(PETSc.InsertMode.INSERT, PETSc.ScatterMode.FORWARD)
        ts.setSolution(self.x)
        ts.setUp()
        self._saved = self.x.duplicate()
        self._mid = self.x.duplicate()  # work vector of at_midpoint

    # -- callbacks -------------------------------------------------------------
    def _load_state(self, Y, Ydot):
        u = self.system.u
        for v in (Y, Ydot):
            v.ghostUpdate(PETSc.InsertMode.INSERT, PETSc.ScatterMode.FORWARD)
        fem_petsc.assign(Y, u.state)
        fem_petsc.assign(Ydot, u.rates)

    def set_time(self, t: float) -> None:
        """Time-dependent data at the evaluation time ``t``.

        Newton evaluates the residual several times at one stage time: the
        time laws and the prescribed motion are recomputed only when ``t``
        changes; state feedback callbacks every time.
        """
        system = self.system
        new_time = t != self._data_time
        self._data_time = t
        system.time.value = t
        system.update_loads(t, self.callback_state, laws=new_time)
        if system.scene.base.kind == "prescribed" and new_time:
            u = system.u
            value, rate = prescribed_motion(system.scene, t)
            u.gp.x.array[:], u.gp_rate.x.array[:] = value, rate
            if system.conservative:  # the midpoint rule's momentum difference needs t -+ dt/2
                h = 0.5 * self.solver.dt
                u.gp_minus.x.array[:] = prescribed_motion(system.scene, t - h)[0]
                u.gp_plus.x.array[:] = prescribed_motion(system.scene, t + h)[0]

    def _ifunction(self, ts, t, Y, Ydot, F):
        self.residual_evaluations += 1
        self._load_state(Y, Ydot)
        self.set_time(t)
        self.assemble_residual(Y, F)

    def assemble_residual(self, Y, F) -> None:
        """F(dY/dt, Y) at the loaded state and the current time data (Dirichlet rows: Y)."""
        F.setAttr("_blocks", self.blocks)
        Y.setAttr("_blocks", self.blocks)
        with F.localForm() as local:
            local.set(0.0)
        fem_petsc.assemble_vector(F, self.system.F_form)
        F.ghostUpdate(PETSc.InsertMode.ADD, PETSc.ScatterMode.REVERSE)
        fem_petsc.set_bc(F, self.bcs_rows, x0=Y, alpha=-1.0)
        F.ghostUpdate(PETSc.InsertMode.INSERT, PETSc.ScatterMode.FORWARD)

    def _ijacobian(self, ts, t, Y, Ydot, shift, J, P):
        self.jacobian_refreshes += 1
        self._load_state(Y, Ydot)
        self.set_time(t)
        self.assemble_jacobian(shift, J)

    def assemble_jacobian(self, shift: float, J) -> None:
        """dF/dY + shift dF/d(dY/dt) at the loaded state (Dirichlet rows: unit diagonal)."""
        self.system.shift.value = shift
        J.zeroEntries()
        fem_petsc.assemble_matrix(J, self.system.J_form, self.system.bcs, diag=1.0)
        J.assemble()

    # -- stepping --------------------------------------------------------------
    @property
    def n_steps(self) -> int:
        return int(round(self.solver.t_end / self.solver.dt))

    def step(self) -> float:
        """Advance one step; the state functions then hold the new state."""
        ts = self.ts
        t0 = ts.getTime()
        saved = self._saved  # the step start, to retry from after a failed step
        ts.getSolution().copy(saved)
        ts.setTimeStep(self.solver.dt)
        ts.step()
        snes = ts.getSNES()
        reason = snes.getConvergedReason()
        t = ts.getTime()
        if reason < 0 or t <= t0:  # retry once with a fresh Jacobian in every iteration
            saved.copy(ts.getSolution())
            ts.setTime(t0)
            ts.setConvergedReason(PETSc.TS.ConvergedReason.ITERATING)
            self._set_lag(1)
            ts.step()
            self._set_lag(JACOBIAN_LAG)
            reason = snes.getConvergedReason()
            t = ts.getTime()
        if reason < 0 or t <= t0:
            fnorm = snes.getFunctionNorm()
            why = "residual is not finite (NaN/Inf)" if not math.isfinite(fnorm) else (
                f"Newton did not converge ({_snes_reason(reason)}, {snes.getIterationNumber()} iterations, "
                f"residual {fnorm:.3e}); reduce solver.dt = {self.solver.dt:g} s or raise solver.max_newton")
            raise SolverError(f"step at t = {t0:.6g} s failed: {why}")
        u = self.system.u
        X = ts.getSolution()
        X.ghostUpdate(PETSc.InsertMode.INSERT, PETSc.ScatterMode.FORWARD)
        fem_petsc.assign(X, u.state)
        if not all(np.all(np.isfinite(f.x.array)) for f in u.state):
            raise SolverError(f"step at t = {t0:.6g} s produced a non-finite state")
        return t

    def at_midpoint(self, evaluate):
        """``evaluate()`` with the state at the last step's midpoint (y_n + y_n+1)/2, then restore.

        That is the state at which the implicit midpoint rule evaluates its forces.
        """
        u, mid = self.system.u, self._mid
        ends = [f.x.array.copy() for f in u.state]
        self.ts.getSolution().copy(mid)
        mid.axpby(0.5, 0.5, self._saved)  # mid = (X + saved) / 2
        mid.ghostUpdate(PETSc.InsertMode.INSERT, PETSc.ScatterMode.FORWARD)
        fem_petsc.assign(mid, u.state)
        try:
            return evaluate()
        finally:
            for f, values in zip(u.state, ends):
                f.x.array[:] = values

    def joint_state(self, t: float) -> dict[str, np.ndarray]:
        """What a feedback torque ``f(t, state)`` sees, by slot name.

        ``state["jointK"] = {"angles", "rates"}`` for the hinges (Euler parameters
        and body-axis angular velocity for spherical ones), ``state["tipK"] =
        {"values", "rates"}`` for the tip of flexible body K: the active fields
        in the order (u_y, u_z, psi_x, psi_y, psi_z[, u_x]) of ``state["tipK"]["fields"]``
        (m, rad; per second), body axes - what sensors at the tips would measure.
        """
        u, state = self.system.u, {"t": t}
        for slot in self.system.layout.slots:
            if slot.kind in ("hinge", "spherical"):
                state[slot.name] = {"angles": u.gq.x.array[slot.q].copy(), "rates": u.gw.x.array[slot.w].copy()}
            elif slot.kind == "tip":
                state[slot.name] = {"values": u.gq.x.array[slot.q].copy(), "rates": u.gw.x.array[slot.w].copy(),
                                    "fields": tuple(FIELD_NAMES[c] for c in slot.components)}
        return state

    def _set_lag(self, lag: int) -> None:
        PETSc.Options().setValue(self.prefix + "snes_lag_jacobian", lag)
        self.ts.getSNES().setFromOptions()

    def newton_iterations(self) -> int:
        return self.ts.getSNES().getIterationNumber()

    @property
    def newton_iterations_total(self) -> int:
        """Newton iterations of all steps so far: every SNES solve, also the failed first attempt of a
        retried step and the start-up solves of generalized-alpha in its first step."""
        return self.ts.getSNESIterations()

    def destroy(self) -> None:
        for obj in (self.ts, self.J, self.F, self.x, self._saved, self._mid):
            obj.destroy()


def _snes_reason(reason: int) -> str:
    names = {v: k for k, v in vars(PETSc.SNES.ConvergedReason).items() if isinstance(v, int)}
    return names.get(reason, str(reason))
