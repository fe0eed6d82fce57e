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
:class:`SolverError`; the caller keeps the results written so far. A load
that is not a finite number names its source and time: a time law of a
hinge torque, base load or actuator signal, a distributed load expression
(:meth:`Integrator.explain_nonfinite`), or a callback ``f(t, state)`` that
raised or returned something other than a finite real number
(:class:`CallbackError`).
"""

from __future__ import annotations

import math
import numbers

import numpy as np
import scipy.linalg
from dolfinx import fem
from dolfinx.fem import petsc as fem_petsc
from mpi4py import MPI
from petsc4py import PETSc

from . import statics
from .bodies import FIELD_NAMES, N_FIELDS
from .coupling import active_fields
from .rotations import quaternion_from_dcm, quaternion_from_rotation_vector
from .bodysystem import BodySystem
from .scene import FlexibleBody, Scene, SceneError
from .schur import SchurComplement
from .system import System


JACOBIAN_LAG = 20
#: The tip correction of the lagged Newton iteration (body-local system, ``solver.tip_correction``):
#: once an update of a step shrinks by less than this factor from the one before, every further
#: update of that step is followed by one residual evaluation and a block solve for the tips'
#: rotations psi(l) and their rates with the lagged Jacobian's block of those rows and columns
#: (nonlinear block Gauss-Seidel). The tips' torsion is light (the outboard chain's polar inertia)
#: and coupled to the bending rates of the tips and hinges, so the lagged Jacobian goes stale there
#: first (benchmarks/NOTES.md, "Why the lagged Jacobian goes stale"). Measured on the chain of
#: benchmarks/step_cost.py (generalized-alpha, dt = 1 ms): 20 bodies x 20 P2 cells 19.5 -> 10.1
#: Newton iterations and 1.9 -> 0.5 Jacobians per step (436 -> 132 ms), 10 bodies x 20 cells
#: 10.0 -> 7.9 iterations (27 -> 19 ms), 3 bodies unchanged (5.1 iterations, +0.1 residual
#: evaluations per step); with 0.25 instead: 3 bodies +0.6 residual evaluations per step.
TIP_CORRECTION_RATIO = 0.5
#: A step's first tip correction pays for its residual evaluation if it shrinks the residual norm by
#: this factor at least (the residual after it against the one it corrected); else there is none for
#: the rest of the step nor in the next 1, 2, 4, ... TIP_CORRECTION_BACKOFF steps (doubling while the
#: first ones do not pay, reset when one does). Where the stale part of the Jacobian is not
#: on the tips (the planar two-link arm of benchmarks/peer_exudyn.py: the residual after a correction
#: is 0.99-1.0 of the one before, on the chains of step_cost.py ~0.03) it then costs ~nothing.
TIP_CORRECTION_GAIN = 0.9
TIP_CORRECTION_BACKOFF = 64
#: The column refresh of the lagged Newton iteration (Schur complement solve, dolfmb.schur): when an
#: update of a step shrank by less than this factor from the one before, the next iteration first
#: replaces the lagged Jacobian's columns of the tips' torsion psi_x(l) and its rate (2 per carrying
#: body) by their values at the current iterate (BodySystem.fresh_columns: the chain's part by
#: complex step, the FE factors kept), factors the Schur complement again and makes the tip
#: correction's block again from the refreshed Jacobian; not in the iteration right after a refresh
#: (judged by the update after it). The columns stay until the next Jacobian. Dense emulations at
#: 10 and 20 bodies x 4 P2 cells (benchmarks/NOTES.md, "Why the lagged Jacobian goes stale"): the radius of
#: J_a^-1 J_b - I one step apart 0.25 -> 1.8e-3 and 1.40 -> 5.3e-3. A refresh costs ~13 ms at 30
#: bodies x 20 P2 cells, a Newton iteration ~3 ms, hence only where the iteration is slow. Measured
#: on benchmarks/step_cost.py's chain (alpha, dt = 1 ms, README "Time integration"), per step,
#: without -> with: 30 bodies x 20 P2 cells 312-323 -> 152-163 ms (19.9 -> 6.5 iterations, 1.0 ->
#: 0.4 Jacobians), 20 x 20 90-102 -> 72-77 ms, 16 x 20 63-65 -> 54 ms, 10 x 20 29 -> 27 ms; in every
#: lagged iteration or with 0.1 instead: more refreshes, slower.
COLUMN_REFRESH_RATIO = 0.25
#: The form refresh of the lagged Newton iteration (the LU of the body-local system): when an update of
#: a step shrank by less than this factor from the one before, the next iteration first assembles the
#: Newton matrix again from the body forms' factors at the current iterate (FE blocks, the borders' FE
#: factors, the resultants' derivatives: compiled assemblies) and the chain's factors of the lagged
#: Jacobian (the complex-step sweeps of the port data and the global rows by the resultants: the
#: costly part; BodySystem.jacobian_parts with ``chain_of``), and factors it; not in the iteration
#: right after a refresh. The refreshed matrix stays until the next Jacobian. Where the lagged
#: Jacobian goes stale in the body forms (geometric stiffening: the membrane coupling E A u' of the
#: bending and axial fields turns with the deflection), that is most of its staleness: the planar
#: two-link arm of benchmarks/peer_exudyn.py (4 P2 cells per link, dt = 5 ms), radius of
#: J_a^-1 J_b - I one step apart 0.152 lagged, 0.0059 refreshed (0.0011 with the global rows by the
#: resultants made again too: not worth their cost); on the chains of benchmarks/step_cost.py, which
#: go stale in the chain (the tips' torsion), a refresh does not help (3 bodies x 20 P2: 0.021).
FORM_REFRESH_RATIO = COLUMN_REFRESH_RATIO
#: A form refresh is judged by the update of its iteration: it paid if that update differs from the
#: lagged matrix's update of the same residual (one more solve with the lagged factors, before the
#: refresh) by this fraction at least (scaled max norms: the lagged iteration's contraction in the
#: direction Newton goes). A refresh costs ~2 Newton iterations on the two-link arm (4 P2 cells per
#: link), ~5 on the 3-body chain (20 P2 cells per body); the lagged iteration at a contraction of 0.05
#: takes ~2 more iterations to Newton's tolerance than a refreshed one (~0.005). A refresh that paid
#: makes the next step start with one (at its first iteration); one that did not ends the refreshes
#: for the rest of the step and the next 1, 2, 4, ... FORM_REFRESH_BACKOFF steps (doubling while they
#: do not pay; reset when one at a step's start pays). Measured (generalized-alpha, per step: Newton
#: iterations, form refreshes): the two-link arm (dt = 5 ms, 0.5 s) 7.38 -> 3.13 iterations with 0.77
#: refreshes (the first updates' differences 0.5-65: every step starts with one); the chain of
#: 3 bodies x 20 P2 (dt = 1 ms, 60 steps) 4.95 -> 4.98 iterations with 0.08 refreshes (differences at
#: a step's start ~1e-4: backing off); the arm of tests/scenes.py (stiffened_arm, dt = 5 ms, 0.3 s)
#: 11.98 -> 6.68 iterations with 0.82 refreshes (0.1 instead: 8.35 and 0.60, 0.25: 9.32).
FORM_REFRESH_MOVE = 0.05
FORM_REFRESH_BACKOFF = 64
#: Newton's starting point of a step (``solver.predictor = "extrapolate"``): the polynomial through the
#: states at the end of the last steps of the same size, up to this many (the state at the step's start
#: among them): the quadratic X_1 = 3 X_0 - 3 X_-1 + X_-2 from three on, the line 2 X_0 - X_-1 with two,
#: X_0 after a start or a change of the step size. Generalized-alpha solves for X_1; the midpoint rule
#: for its stage, (X_0 + X_1) / 2. Measured (Newton iterations per step, none -> extrapolated):
#: benchmarks/peer_exudyn.py's pendulum (8 P2, dt = 0.625 ms) 6.41 -> 5.37, its spin-up (4 P2,
#: dt = 20 ms) 4.58 -> 3.39, its two-link arm (4 P2 per link, dt = 5 ms) 8.38 -> 7.38; the chains of
#: benchmarks/step_cost.py (20 P2 per body, dt = 1 ms) 3 bodies 5.08 -> 4.95, 10 bodies 6.47 -> 6.23;
#: the line through two states instead: 6.04, 3.99, 7.75; X_0 + dt V_0 (V generalized-alpha's rate):
#: 5.90, 3.84, 7.74.
PREDICTOR_STATES = 3
#: the names of the predictor's earlier states in a continuation (X_-1, X_-2)
PREVIOUS_STATES = ("previous_state", "previous_state_2")
#: Step halving (``solver.max_step_halvings``): a step whose Newton iteration fails twice (lagged, then
#: with a fresh Jacobian in every iteration) is taken again as two half steps, each of which may be
#: halved again; the steps that follow keep the finest size reached for this many steps of
#: ``solver.dt``, then try twice that size (after generalized-alpha's first step; not when the Newton
#: matrix is singular or a load is not finite). A failed attempt costs several steps (both attempts,
#: the second with a new Jacobian in every iteration), and failures come in stretches: the 50-body
#: chain of benchmarks/step_cost.py (20 P2 cells per body, dt = 1 ms), whose step from t = 0.094 s
#: failed without halving, halves 15 times up to t = 0.44 s, at times down to dt / 4.
STEP_HALVING_HOLD = 16


def next_backoff(backoff: int, longest: int) -> int:
    """The steps a device that did not pay now waits (the tip correction, TIP_CORRECTION_BACKOFF; the
    form refresh, FORM_REFRESH_BACKOFF): 1, 2, 4, ... up to ``longest``, doubling while it does not pay."""
    return min(max(2 * backoff, 1), longest)


def check_halving_state(level: int, wait: int, max_step_halvings: int) -> None:
    """ValueError unless ``level`` and ``wait`` (steps) are a state the step halving leaves: the steps are
    made of 2^level parts, ``level`` from 0 to ``max_step_halvings``, for ``wait`` more steps, 1 to
    :data:`STEP_HALVING_HOLD` (0 at level 0)."""
    if not 0 <= level <= max_step_halvings:
        raise ValueError(f"halving_level = {level}: allowed 0 to solver.max_step_halvings = {max_step_halvings}")
    if not (wait == 0 if level == 0 else 1 <= wait <= STEP_HALVING_HOLD):
        allowed = "0 at halving_level = 0" if level == 0 else f"1 to STEP_HALVING_HOLD = {STEP_HALVING_HOLD}"
        raise ValueError(f"halving_wait = {wait} (steps) at halving_level = {level}: allowed {allowed}")


class SolverError(RuntimeError):
    """The time integration could not continue."""


class CallbackError(SolverError):
    """A load callback ``f(t, state)`` (hinge torque or actuator signal) raised, or returned something
    other than a finite real number. The message names the callback, what it drives and the time; an
    exception the callback raised is kept as ``__cause__``. Attributes: ``source`` (e.g.
    ``"hinge torque joint1.torque1 (base.torques[0])"``), ``time`` (s), ``callback``."""

    def __init__(self, message: str, source: str = "", time: float = math.nan, callback=None):
        super().__init__(message)
        self.source, self.time, self.callback = source, time, callback

    def __reduce__(self):
        return (type(self), (str(self), self.source, self.time, None))


# --- loads: sources, values, checks ---------------------------------------------


def load_source(name: str, scene: Scene) -> tuple[str, str]:
    """``(description, unit)`` of the load input ``name`` of :meth:`System.inputs`.

    ``"joint2.torque1"`` -> ``"hinge torque joint2.torque1 (hinges[0].torques[0])"`` (tree form:
    ``bodies[1].joint.torques[0]``),
    ``"base.force_x"`` -> ``"base load base.force_x (base.force[0])"``, ``"actuator.u"`` ->
    ``"actuator 'u' (actuators[k].signal)"``: the input name and the scene path it comes from.
    """
    head, _, tail = name.partition(".")
    if head == "base":
        kind, _, axis = tail.partition("_")
        return f"base load {name} (base.{kind}[{'xyz'.index(axis)}])", "N" if kind == "force" else "N m"
    if head == "actuator":
        k = next((k for k, a in enumerate(scene.actuators) if a.name == tail), None)
        return f"actuator '{tail}' (actuators[{k}].signal)", "the actuator's input u"
    joint, dof = int(head.removeprefix("joint")), int(tail.removeprefix("torque"))
    path = "base.torques" if joint == 1 else f"{scene.hinge_path(joint - 2)}.torques"
    return f"hinge torque {name} ({path}[{dof - 1}])", "N m"


def _show_law(law) -> str:
    from .laws import LAW_KEYS

    return f"{law.law} law (" + ", ".join(f"{k} = {getattr(law, k):g}" for k in LAW_KEYS[law.law]) + ")"


def _callback_name(law) -> str:
    return getattr(law, "__qualname__", None) or getattr(type(law), "__qualname__", "callable")


def law_value(law, t: float, source: str) -> float:
    """A time law's value at ``t``; :class:`SolverError` naming ``source`` unless it is finite."""
    try:
        with np.errstate(all="ignore"):  # reported below, not as numpy's RuntimeWarnings
            value = float(law.value_at(t))
    except ArithmeticError as exc:  # Python float arithmetic raises OverflowError where numpy gives inf
        value, why = math.nan, f" ({exc.args[-1] if exc.args else type(exc).__name__})"
    else:
        why = ""
    if not math.isfinite(value):
        raise SolverError(f"{source} is {value!r}{why} at t = {t:.6g} s: its {_show_law(law)} does not give a "
                          "finite number there")
    return value


def callback_value(law, t: float, state_callback, source: str, unit: str = "") -> float:
    """``law(t, state_callback())`` as a float; :class:`CallbackError` naming the callback, ``source``
    and ``t`` if it raises or returns anything but a finite real number.

    Accepted: int, float, numpy integer and floating scalars and 0-d arrays of them; rejected: bool,
    str, complex, None, arrays with a dimension (even of one element), NaN and inf.
    """
    who = f"callback {_callback_name(law)} for {source}"
    try:
        value = law(t, state_callback())
    except Exception as exc:
        raise CallbackError(f"{who} raised {type(exc).__name__} at t = {t:.6g} s: {exc}", source, t, law) from exc
    if isinstance(value, np.ndarray) and value.ndim == 0:
        value = value[()]
    if not (isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))):
        from .expressions import show

        shape = f" of shape {value.shape}" if isinstance(value, np.ndarray) else ""
        raise CallbackError(f"{who} returned {show(value)} ({type(value).__name__}{shape}) at t = {t:.6g} s: it must "
                            f"return a finite real number" + (f" ({unit})" if unit else ""), source, t, law)
    value = float(value)
    if not math.isfinite(value):
        raise CallbackError(f"{who} returned {value!r} at t = {t:.6g} s: it must return a finite real number"
                            + (f" ({unit})" if unit else ""), source, t, law)
    return value


def evaluate_load(law, t: float, state_callback, source: str, unit: str, laws: bool = True) -> float | None:
    """The value of one load input at ``t``: a time law (unless ``laws`` is False: it was evaluated at
    this time already) through :func:`law_value`, a callable ``f(t, state)`` through
    :func:`callback_value` (when ``state_callback`` is given); None when there is nothing to evaluate."""
    from .laws import TimeLaw

    if isinstance(law, TimeLaw):
        return law_value(law, t, source) if laws else None
    if callable(law) and state_callback is not None:
        return callback_value(law, t, state_callback, source, unit)
    return None


def _with_prefix(exc: BaseException, prefix: str) -> BaseException:
    """``exc`` again, its message prefixed (SolverErrors; other exceptions are returned as they are)."""
    if not isinstance(exc, SolverError):
        return exc
    if isinstance(exc, CallbackError):
        new = CallbackError(prefix + str(exc), exc.source, exc.time, exc.callback)
    else:
        new = type(exc)(prefix + str(exc))
    new.__cause__ = exc.__cause__
    return new


def nonfinite_distributed_load(scene: Scene, t: float) -> str | None:
    """The first distributed load or actuator shape that is not finite on its body at time ``t``.

    Each expression is evaluated with numpy at the Gauss points of 1 to 16 points of every cell of
    its body and the cell ends (the forms integrate at some of these), at ``t``. Returns a
    description (field path, expression, body, value, x, t) or None if all are finite.
    """
    bodies = {b.name: b for b in scene.bodies}
    groups = [(f"loads[{k}]", "distributed load", ld) for k, ld in enumerate(scene.loads)]
    groups += [(f"actuators[{k}]", f"load shape of actuator '{a.name}'", a) for k, a in enumerate(scene.actuators)]
    for path, what, item in groups:
        body = bodies.get(item.body)
        if body is None or not isinstance(body, FlexibleBody):
            continue
        edges = np.linspace(0.0, body.length, body.cells + 1)
        points = [edges]
        for n in range(1, 17):
            xi = (np.polynomial.legendre.leggauss(n)[0] + 1.0) / 2.0
            points.append((edges[:-1, None] + np.diff(edges)[:, None] * xi[None, :]).ravel())
        x = np.unique(np.concatenate(points))
        for kind in ("force", "torque"):
            for i, component in enumerate(getattr(item, kind)):
                if not hasattr(component, "evaluate"):
                    continue
                try:
                    with np.errstate(all="ignore"):
                        values = np.broadcast_to(np.asarray(component.evaluate(x, t, np)), x.shape)
                except (ArithmeticError, ValueError, TypeError) as exc:
                    return (f"{what} {path}.{kind}[{i}] = {component.text!r} on body '{body.name}' cannot be "
                            f"evaluated at t = {t:.6g} s ({exc})")
                bad = ~np.isfinite(values) if not np.iscomplexobj(values) else np.ones(x.shape, bool)
                if bad.any():
                    j = int(np.argmax(bad))
                    return (f"{what} {path}.{kind}[{i}] = {component.text!r} on body '{body.name}' is "
                            f"{complex(values[j]) if np.iscomplexobj(values) else float(values[j])!r} at "
                            f"x = {x[j]:.6g} m, t = {t:.6g} s")
    return None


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


def reference_length(scene: Scene) -> float:
    """The scene's length scale (m) for Newton's update test: the longest flexible body or rigid
    hinge-to-hinge offset (1 m if there is none)."""
    sizes = [b.length if isinstance(b, FlexibleBody) else float(np.linalg.norm(b.next_hinge)) for b in scene.bodies]
    return max(sizes + [0.0]) or 1.0


def update_scales(system: System) -> list[np.ndarray]:
    """The size of a change that matters, per unknown, for Newton's update test (``solver.newton_tol``):
    the reference length L (:func:`reference_length`, m) for displacements and positions, 1 for
    rotations (rad) and Euler parameters, and these over the run's length t_end for the rates: a rate
    error is a kick that moves a point until the end of the run (over one step, dt, the errors of
    the steps add up: measured on the stiff chain of ``tests/scenes.py``, 4000 steps, rates over dt
    let 2.1e-5 rad through at newton_tol = 1e-9). Arrays of the four blocks (fq, fw, gq, gw) in
    local numbering."""
    scene, layout = system.scene, system.layout
    L = reference_length(scene)
    length_like = (0, 1, FIELD_NAMES.index("u_x"))  # u_y, u_z, u_x; the others are rotations
    fq, fw, gq, gw = (np.ones(f.x.array.size) for f in system.u.state)
    n_fields = system.bm.n_fields
    for k in range(n_fields):
        if k in length_like:
            fq.reshape(-1, n_fields)[:, k] = L
    for slot in layout.slots:
        if slot.kind == "base-free":  # position, Euler parameters; velocity, angular velocity
            gq[slot.q.start:slot.q.start + 3] = L
            gw[slot.w.start:slot.w.start + 3] = L
        elif slot.kind == "tip":
            for i, component in enumerate(slot.components):
                if component in length_like:
                    gq[slot.q.start + i] = gw[slot.w.start + i] = L
    fw[:] = fq / scene.solver.t_end
    return [fq, fw, gq, gw / scene.solver.t_end]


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

    Work done so far, for the cost of a run: ``residual_evaluations``
    (residuals evaluated: the residual callback's calls but those after an
    update that passed Newton's scaled test, which only load the state),
    ``jacobian_refreshes`` (Jacobian assemblies;
    the lagged Newton reuses the factorised Jacobian in between),
    ``step_halvings`` (steps, or parts of steps, taken again as two halves,
    ``solver.max_step_halvings``) and :attr:`newton_iterations_total`.

    Everything a step depends on beyond the state is kept here, not inside
    PETSc, so that :meth:`continuation` and :meth:`resume` can continue a run
    in a new process exactly (issue 9, "Restart"): the modified Newton's lag
    (the Jacobian callback is asked at every iteration and refreshes the
    matrix every ``lag`` calls, counted over the run as PETSc's persistent lag
    counts them; an unchanged matrix keeps its LU factors) with the point the
    matrix was assembled at, and for generalized-alpha the rate vector V of
    the method (TSALPHA keeps it internally and cannot set it: after the
    first step the stage rate V_a = alpha_m/(alpha_f gamma dt) (Y - X0) +
    (1 - alpha_m/gamma) V0 is computed here from the tracked V0 and passed to
    the system instead of PETSc's own, the same numbers to round-off).
    """

    def __init__(self, system: System, prefix: str = "dolfmb_"):
        use_schur = linear_solver(system) == "schur"  # before any PETSc object: it may raise
        self.residual_evaluations: int = 0
        self.jacobian_refreshes: int = 0
        self.step_halvings: int = 0
        self.system = system
        scene = system.scene
        self.solver = scene.solver
        comm = system.comm
        self.x = system.create_vector()
        self.F = system.create_vector()
        #: the Schur complement solve (solver.linear_solver), else None: Newton's solve is an LU of J
        self.schur: SchurComplement | None = None
        # the matrix Newton's solve factors, and Newton's operator: J; with the Schur complement J without
        # its borders, and that plus their products (the whole J is then made only if asked for: self.J)
        self._J = None
        if use_schur:
            self.schur = SchurComplement(system, prefix + "schur_fe_")
            self._newton_matrix = system.create_matrix(borders=False)
            self._operator = self.schur.operator(self._newton_matrix)
        else:
            self._J = self._newton_matrix = self._operator = system.create_matrix()
        # the step size of the next (part of a) step; a step of solver.dt is made of 2^_halving_level
        # parts, for _halving_wait more steps (STEP_HALVING_HOLD)
        self._dt = self.solver.dt
        self._halving_level = self._halving_wait = 0
        self._step_time = 0.0  # the start of the step of solver.dt being made (its failure's time)
        system.dt.value = self.solver.dt
        system.inv_dt.value = 1.0 / self.solver.dt
        # feedback torques f(t, state) see the state being solved for (the stage state)
        self.callback_state = lambda: self.joint_state(float(system.time.value))
        self._data_time: float | None = None  # the time the laws and prescribed motion were evaluated at
        self._failure: BaseException | None = None  # a load failure inside a PETSc callback, raised by step()
        self._nonfinite_time: float | None = None  # the first time of this step with a non-finite residual
        self._jacobian_calls = 0  # Jacobian callbacks so far: the lag's phase
        #: called after a step with the time of its stage (alpha: t_n + alpha_f dt; midpoint: t_n + dt/2),
        #: while the system holds the stage's state and rates, where the discrete equations hold
        self.stage_hook = None

        ts = PETSc.TS().create(comm)
        ts.setOptionsPrefix(prefix)
        if self.solver.method == "midpoint":
            ts.setType(PETSc.TS.Type.THETA)
            ts.setTheta(0.5)
        else:
            ts.setType(PETSc.TS.Type.ALPHA)
            ts.setAlphaRadius(self.solver.rho_inf)
        ts.setEquationType(PETSc.TS.EquationType.IMPLICIT)
        ts.setIFunction(self._residual_callback, self.F)
        ts.setIJacobian(self._jacobian_callback, self._operator, self._newton_matrix)
        ts.setTime(0.0)
        ts.setTimeStep(self.solver.dt)
        ts.setMaxSteps(10**9)
        ts.setMaxTime(self.solver.t_end + 10 * self.solver.dt)  # steps are counted by the caller
        ts.setExactFinalTime(PETSc.TS.ExactFinalTime.STEPOVER)
        PETSc.Options().setValue(f"{prefix}ts_adapt_type", "none")
        ts.setMaxSNESFailures(1)
        ts.setErrorIfStepFails(False)
        # modified Newton: keep the factorised Jacobian over iterations and steps, refresh it every
        # self.lag iterations (-dolfmb_snes_lag_jacobian, default JACOBIAN_LAG), and in every iteration
        # of a retried step; the lag is applied by _jacobian_callback (PETSc asks at every iteration)
        opts = PETSc.Options()
        if not opts.hasName(prefix + "snes_linesearch_type"):
            opts.setValue(prefix + "snes_linesearch_type", "basic")
        lag_key = prefix + "snes_lag_jacobian"
        given = opts.getString(lag_key) if opts.hasName(lag_key) else None
        self.lag = self._default_lag = JACOBIAN_LAG if given is None else int(given)
        opts.setValue(lag_key, 1)  # for setFromOptions below; the user's value is put back after it
        snes = ts.getSNES()
        snes.setTolerances(rtol=self.solver.snes_rtol, atol=self.solver.snes_atol, stol=self.solver.snes_stol,
                           max_it=self.solver.max_newton)
        snes.setConvergenceTest(self._converged)
        self._fnorm0 = math.nan
        self._static = False  # a static solve (dolfmb.statics) runs Newton: the scaled update test applies
        self._update_weights = system.create_vector()  # 1 / update_scales: Newton's scaled update test
        self._scaled_update = system.create_vector()
        self._precheck_norm: float | None = None  # the pre-check's scaled norm of this iteration's update
        # the tip correction (TIP_CORRECTION_RATIO): the tips' rotations and rates, global indices
        tips = system.tip_rotation_dofs() if self.solver.tip_correction else np.zeros(0, dtype=PETSc.IntType)
        self._tip_dofs = (tips + self.x.getOwnershipRange()[0]).astype(PETSc.IntType)
        self._tips_on = comm.allreduce(self._tip_dofs.size > 0, op=MPI.LOR)  # a decision of all ranks
        self._tip_lu = None  # LU factors of the lagged Jacobian's tip block (owner of the globals)
        self._tip_block_ok = False  # every rank: the block of the last Jacobian is regular
        self._tip_point = self.x.duplicate() if self._tips_on else None  # X - Y
        self._tip_residual = self.x.duplicate() if self._tips_on else None  # F(X - Y)
        self._last_update_norm: float | None = None  # this step's previous scaled update norm
        # this step's tip correction: "watch" (none yet; it starts when an update shrinks slowly),
        # "first" (started, its first correction to come), "judge" (the first one is judged at the next
        # iteration), "on" (it paid: every update), "off" (it did not pay, or the steps back off)
        self._tip_mode = "watch"
        self._tip_fnorm = math.nan  # the residual norm before the step's first correction ("judge")
        self._tip_backoff = self._tip_wait = 0  # steps: TIP_CORRECTION_BACKOFF (continuation() keeps them)
        #: tip corrections so far (each one residual evaluation, counted in residual_evaluations too)
        self.tip_corrections: int = 0
        # the column refresh (COLUMN_REFRESH_RATIO): with the Schur complement, the tips' torsion columns
        self._refreshed_columns = system.tip_torsion_globals() if use_schur else np.zeros(0, dtype=int)
        # the form refresh (FORM_REFRESH_RATIO): the LU of the body-local system, from the chain's factors
        # of the last Jacobian (self._parts)
        self._form_refresh = not use_schur and isinstance(system, BodySystem)
        self._parts = None
        self._form_judge: str | bool = False  # a form refresh ("start": at a step's start; "step") waits for its update
        self._form_probe = self.x.duplicate() if self._form_refresh else None  # the lagged matrix's update
        self._form_start = False  # the next step starts with a form refresh (the last one paid)
        self._form_off = False  # no more form refreshes in this step (one did not pay, or backing off)
        self._form_backoff = self._form_wait = 0  # steps: FORM_REFRESH_BACKOFF (continuation() keeps them)
        refreshes = self._form_refresh or self._refreshed_columns.size > 0
        self._slow_update = False  # this step's last update shrank by less than the refresh ratio
        self._just_refreshed = False  # this iteration's Jacobian call refreshed
        # the point of the last refresh since the last Jacobian (time NaN: none), for continuation()
        self._refresh_state = self.x.duplicate() if refreshes else None
        self._refresh_rate = self.x.duplicate() if refreshes else None
        self._refresh_time = self._refresh_shift = math.nan
        #: column refreshes so far (lagged Newton iterations whose Jacobian's tip torsion columns were new)
        self.column_refreshes: int = 0
        #: form refreshes so far (lagged Newton iterations whose matrix's body forms were new)
        self.form_refreshes: int = 0
        # the predictor (PREDICTOR_STATES): the states at the end of the steps before the current one, of
        # the current step size, newest first (self._n_previous of them hold one)
        self._extrapolate = self.solver.predictor == "extrapolate"
        self._previous = [self.x.duplicate() for _ in range(PREDICTOR_STATES - 1)] if self._extrapolate else []
        self._n_previous = 0
        direct_solver(snes.getKSP(), scene, comm)
        if use_schur:
            pc = snes.getKSP().getPC()
            pc.setType(PETSc.PC.Type.PYTHON)
            pc.setPythonContext(self.schur)
        ts.setFromOptions()
        if snes.getType() == PETSc.SNES.Type.NEWTONLS and snes.getLineSearch().getType() == "basic":
            snes.setLineSearchPreCheck(self._update_precheck)
        if self._extrapolate:
            snes.setInitialGuess(self._initial_guess)
        if given is None:
            opts.delValue(lag_key)
        else:
            opts.setValue(lag_key, given)
        self.ts = ts
        self.alpha = None  # generalized-alpha: (alpha_m, alpha_f, gamma)
        self._rate = self._last_rate = self._stage_rate = None
        if self.solver.method != "midpoint":
            self.alpha = ts.getAlphaParams()  # self._rate, V at the step start, is known after the first step
            self._last_rate = self.x.duplicate()  # the rate of the last residual evaluation of the first step
            self._stage_rate = self.x.duplicate()  # the stage rate passed to the system

        set_initial_state(system)
        weights = [fem.Function(f.function_space) for f in system.u.state]
        for f, scale in zip(weights, update_scales(system)):
            f.x.array[:] = 1.0 / scale
        fem_petsc.assign(weights, self._update_weights)
        fem_petsc.assign(system.u.state, self.x)
        self.x.ghostUpdate(PETSc.InsertMode.INSERT, PETSc.ScatterMode.FORWARD)
        ts.setSolution(self.x)
        ts.setUp()
        self._saved = self.x.duplicate()
        self._mid = self.x.duplicate()  # work vector of at_midpoint
        self._jacobian_state = self.x.duplicate()  # where the Jacobian was last assembled: Y, dY/dt, t, shift
        self._jacobian_rate = self.x.duplicate()
        self._jacobian_time = self._jacobian_shift = math.nan
        #: the static solve that made the initial state (solver.kind or initial_state "static"), else None
        self.static: statics.StaticReport | None = None
        if self.solver.kind == "static" or self.solver.initial_state == "static":
            self._static = True  # Newton's scaled update test in the static solve too
            try:
                self.static = statics.solve(self)
            except BaseException:
                self.destroy()
                raise
            finally:
                self._static = False
            fem_petsc.assign(system.u.state, self.x)
            self.x.ghostUpdate(PETSc.InsertMode.INSERT, PETSc.ScatterMode.FORWARD)

    @property
    def J(self) -> PETSc.Mat:
        """The Jacobian's matrix, whole (its borders included): what the static solve and the linear
        models assemble into with :meth:`assemble_jacobian`. Without the Schur complement it is also
        the matrix Newton's LU factors."""
        if self._J is None:
            self._J = self.system.create_matrix()
        return self._J

    # -- callbacks -------------------------------------------------------------
    def _load_state(self, Y, Ydot):
        self.system.load(Y, Ydot)

    def set_time(self, t: float) -> None:
        """Time-dependent data at the evaluation time ``t``.

        Newton evaluates the residual several times at one stage time: the
        time laws and the prescribed motion are recomputed only when ``t``
        changes; state feedback callbacks every time. A load that is not a
        finite number raises :class:`SolverError` (a callback's failure
        :class:`CallbackError`) naming it and ``t``.
        """
        system = self.system
        new_time = t != self._data_time
        system.time.value = t
        system.update_loads(t, self.callback_state, laws=new_time)
        if system.scene.base.kind == "prescribed" and new_time:
            value, rate = prescribed_motion(system.scene, t)
            ends = (None, None)
            if system.conservative:  # the midpoint rule's momentum difference needs t -+ dt/2
                h = 0.5 * self._dt
                ends = (prescribed_motion(system.scene, t - h)[0], prescribed_motion(system.scene, t + h)[0])
            system.set_base_motion(value, rate, *ends)
        self._data_time = t  # only once everything at t was evaluated: a failure is met again at t

    def _set_time_in_callback(self, t) -> bool:
        """set_time inside a PETSc callback: an exception cannot pass through PETSc (it would come out as
        a bare PETSc error), so it is kept for :meth:`step` to raise. False if it failed."""
        try:
            self.set_time(t)
        except Exception as exc:
            if self._failure is None:
                self._failure = exc
            return False
        return True

    def _alpha_rate(self, Y, Ydot):
        """The stage rate generalized-alpha needs from the tracked V0 (once it is known), else PETSc's."""
        if self._rate is None:
            return Ydot
        alpha_m, alpha_f, gamma = self.alpha
        rate = self._stage_rate
        Y.copy(rate)
        rate.axpy(-1.0, self._saved)  # X_a - X0 = alpha_f (X1 - X0)
        rate.axpby(1.0 - alpha_m / gamma, alpha_m / (alpha_f * gamma * self._dt), self._rate)
        return rate

    def _residual_callback(self, ts, t, Y, Ydot, F):
        """PETSc's residual callback: :meth:`_ifunction` with generalized-alpha's stage rate; after an
        update that passed Newton's scaled test (:meth:`_update_precheck`) only the state, its rate and
        the time data are loaded (the step's stage, for :attr:`stage_hook`) and F is zero."""
        if self._converged_by_update:
            if self.alpha is not None:
                Ydot = self._alpha_rate(Y, Ydot)
            self._load_state(Y, Ydot)
            self._set_time_in_callback(t)  # a failure here was met at this time already, and is kept
            F.zeroEntries()
            return
        if self.alpha is not None:
            if self._rate is not None and ts.getAlphaParams() == (1.0, 1.0, 1.0):
                # TSALPHA's start-up (two backward-Euler half steps that estimate V0, with its parameters
                # set to 1) in the first step of a resumed TS: V0 is known, the start-up is made void (its
                # solves converge at once) and leaves no trace but PETSc's internal V0, not used here
                F.zeroEntries()
                return
            if self._rate is None:
                Ydot.copy(self._last_rate)
            Ydot = self._alpha_rate(Y, Ydot)
        self._ifunction(ts, t, Y, Ydot, F)

    def _ifunction(self, ts, t, Y, Ydot, F):
        self.residual_evaluations += 1
        self._load_state(Y, Ydot)
        if not self._set_time_in_callback(t):
            F.set(math.nan)  # stops Newton (DIVERGED_FUNCTION_NANORINF); step() raises the failure
            return
        self.assemble_residual(Y, F)
        if self._nonfinite_time is None and not math.isfinite(F.norm()):
            self._nonfinite_time = float(t)

    def _update_test_applies(self) -> bool:
        """Newton's scaled update test is on (``solver.newton_tol`` > 0) and applies to this solve."""
        return self.solver.newton_tol > 0 and (self._static or not (self.alpha is not None and self._rate is None))

    def _scaled_update_norm(self, update) -> float:
        """The largest change of ``update`` relative to :func:`update_scales` (the update test's measure)."""
        self._scaled_update.pointwiseMult(update, self._update_weights)
        return self._scaled_update.norm(PETSc.NormType.INFINITY)

    def _update_precheck(self, X, Y) -> None:
        """SNES's line-search pre-check, after each linear solve (the basic line search: the update ``Y``
        is taken whole, X - Y): if ``Y`` passes the scaled update test, Newton stops after it whatever the
        residual there (:meth:`_converged`), so the residual at X - Y is not evaluated
        (:meth:`_residual_callback`): one residual evaluation less per step, the same iterates. The norm is
        kept for :meth:`_converged` of the same iteration (the basic line search's update is ``Y``).
        Otherwise it notes whether the update shrank slowly (the column refresh,
        :data:`COLUMN_REFRESH_RATIO`), and the tip correction (:data:`TIP_CORRECTION_RATIO`) may change ``Y``."""
        applies = self._update_test_applies()
        self._precheck_norm = norm = self._scaled_update_norm(Y) if applies else None
        if self._form_judge:  # how far the refresh moved Newton's update
            self._form_probe.axpy(-1.0, Y)
            moved = self._scaled_update_norm(self._form_probe)
            norm = self._scaled_update_norm(Y) if norm is None else norm
            self._judge_form_refresh(moved > FORM_REFRESH_MOVE * norm)
        if self._converged_by_update or not (self._tips_on or self._refreshed_columns.size or self._form_refresh):
            return
        norm = self._scaled_update_norm(Y) if norm is None else norm
        previous, self._last_update_norm = self._last_update_norm, norm
        ratio = FORM_REFRESH_RATIO if self._form_refresh else COLUMN_REFRESH_RATIO
        self._slow_update = previous is not None and norm > ratio * previous
        if not self._tips_on:
            return
        if self._tip_mode == "judge":  # did the step's first correction shrink the residual enough?
            paid = self.ts.getSNES().getFunctionNorm() <= TIP_CORRECTION_GAIN * self._tip_fnorm
            self._tip_mode = "on" if paid else "off"
            self._tip_backoff = 0 if paid else next_backoff(self._tip_backoff, TIP_CORRECTION_BACKOFF)
            self._tip_wait = self._tip_backoff
        elif self._tip_mode == "watch" and previous is not None and norm > TIP_CORRECTION_RATIO * previous:
            self._tip_mode = "first"
        if self._tip_mode in ("first", "on") and self._tip_block_ok:
            self._correct_tips(X, Y)
            if applies:
                self._precheck_norm = self._scaled_update_norm(Y)

    def _judge_form_refresh(self, paid: bool) -> None:
        """The verdict on the last form refresh (:data:`FORM_REFRESH_RATIO`): if it paid, the next step
        starts with one (and one at a step's start that paid ends the backoff); else none for the rest
        of this step, and the next steps back off."""
        at_start, self._form_judge = self._form_judge == "start", False
        self._form_start, self._form_off = paid, not paid
        if paid and at_start:
            self._form_backoff = 0
        elif not paid:
            self._form_backoff = self._form_wait = next_backoff(self._form_backoff, FORM_REFRESH_BACKOFF)

    def _correct_tips(self, X, Y) -> None:
        """The tip correction of Newton's update ``Y`` (:data:`TIP_CORRECTION_RATIO`): at W = X - Y the
        tips' rotations and rates move by ``-B^-1 F_tips(W)``, B the lagged Jacobian's block of their rows
        and columns; ``Y`` takes that move (X - Y becomes the corrected W). One residual evaluation."""
        X.copy(self._tip_point)
        self._tip_point.axpy(-1.0, Y)
        self.ts.getSNES().computeFunction(self._tip_point, self._tip_residual)
        if self._tip_mode == "first":  # judged at the next iteration
            self._tip_mode, self._tip_fnorm = "judge", self._tip_residual.norm()
        self.tip_corrections += 1
        if self._tip_dofs.size:
            move = scipy.linalg.lu_solve(self._tip_lu, self._tip_residual.getValues(self._tip_dofs),
                                         check_finite=False)
            Y.setValues(self._tip_dofs, move, addv=PETSc.InsertMode.ADD_VALUES)
        Y.assemble()

    @property
    def _converged_by_update(self) -> bool:
        """This iteration's update passed the scaled test in the pre-check: its residual is not needed."""
        return self._precheck_norm is not None and self._precheck_norm <= self.solver.newton_tol

    def _converged(self, snes, iteration: int, norms) -> int:
        """Newton's stopping test: PETSc's tests (the residual below ``solver.snes_atol`` or below
        ``snes_rtol`` of the first one; the update's 2-norm below ``solver.snes_stol`` of the state's,
        default 1e-8; divergence: the residual above ``snes_divtol``, 1e4, times the first one)
        and the physically scaled update test: the last update changed no displacement by more than
        ``newton_tol`` times the reference length, no rotation by more than ``newton_tol`` rad and no
        rate by more than these over the run's length (:func:`update_scales`); not in
        generalized-alpha's first step, whose start-up estimates the initial rates from its
        backward-Euler half steps (their errors divided by dt/2). An update that passed the scaled test
        already before its residual was asked for (:meth:`_update_precheck`) ends Newton at once, without
        that residual. Also the test of a static solve (:mod:`dolfmb.statics`)."""
        reason = PETSc.SNES.ConvergedReason
        update_norm, passed = self._precheck_norm, self._converged_by_update  # this iteration's pre-check
        self._precheck_norm = None
        if passed:  # the update test passed before the residual (_update_precheck)
            return reason.CONVERGED_SNORM_RELATIVE
        fnorm = norms[2]
        if not math.isfinite(fnorm):
            return reason.DIVERGED_FNORM_NAN
        if iteration == 0:
            self._fnorm0 = fnorm
        if fnorm < self.solver.snes_atol:
            return reason.CONVERGED_FNORM_ABS
        if iteration == 0:
            return reason.ITERATING
        if fnorm <= self.solver.snes_rtol * self._fnorm0:
            return reason.CONVERGED_FNORM_RELATIVE
        if norms[1] < snes.getTolerances()[2] * norms[0]:
            return reason.CONVERGED_SNORM_RELATIVE
        divergence = snes.getDivergenceTolerance()
        if divergence > 0 and fnorm > divergence * self._fnorm0:
            return reason.DIVERGED_DTOL
        if update_norm is None and self._update_test_applies():
            update_norm = self._scaled_update_norm(snes.getSolutionUpdate())
        if update_norm is not None and update_norm <= self.solver.newton_tol:
            return reason.CONVERGED_SNORM_RELATIVE
        if iteration >= self.solver.max_newton:
            return reason.DIVERGED_MAX_IT
        return reason.ITERATING

    def assemble_residual(self, Y, F) -> None:
        """F(dY/dt, Y) at the loaded state and the current time data (Dirichlet rows: Y)."""
        self.system.assemble_residual(Y, F)

    def _jacobian_callback(self, ts, t, Y, Ydot, shift, J, P):
        """PETSc's Jacobian callback, asked at every Newton iteration: :meth:`_ijacobian` (with
        generalized-alpha's stage rate) every ``lag`` calls, else J is left as it is and PETSc keeps its
        LU factors."""
        calls, self._jacobian_calls = self._jacobian_calls, self._jacobian_calls + 1
        if calls > 0 and (self.lag < 1 or calls % self.lag):
            due = self._slow_update and not self._just_refreshed  # a refresh is judged by the next update
            self._just_refreshed = False
            if due and self._refreshed_columns.size:
                self._refresh(t, Y, Ydot, shift)
                self._just_refreshed = True
            elif due and self._form_refresh and not self._form_off:
                snes = ts.getSNES()  # the lagged matrix's update, to judge the refresh by
                snes.getKSP().solve(snes.getFunction()[0], self._form_probe)
                self._refresh(t, Y, Ydot, shift)
                self._just_refreshed = True
                self._form_judge = "start" if self._last_update_norm is None else "step"
            return
        if self.alpha is not None:
            Ydot = self._alpha_rate(Y, Ydot)
        Y.copy(self._jacobian_state)
        Ydot.copy(self._jacobian_rate)
        self._jacobian_time, self._jacobian_shift = float(t), float(shift)
        self._ijacobian(ts, t, Y, Ydot, shift, J, P)

    def _ijacobian(self, ts, t, Y, Ydot, shift, J, P):
        self.jacobian_refreshes += 1
        self._refresh_time, self._just_refreshed = math.nan, False  # a new Jacobian has no refreshed columns
        self._load_state(Y, Ydot)
        self._set_time_in_callback(t)  # on failure the Jacobian is still assembled; the residual stops Newton
        if self.schur is None:  # the body-local system's factors are kept for the form refresh
            self._parts = self.system.assemble_jacobian(shift, P)
        else:  # the borders stay in their factors (dolfmb.schur): P is J without them
            self.schur.prepare(self.system.assemble_jacobian(shift, P, borders=False))
            J.assemble()  # the operator's state: PETSc factors again
        self._factor_tip_block(P)  # in the global block: no border

    def _factor_tip_block(self, P, refreshed: bool = False) -> None:
        """LU factors of the tip correction's block of Newton's matrix ``P`` (on the rank that owns the
        globals), with ``refreshed`` the column refresh's change of it added; :attr:`_tip_block_ok`, decided
        by all ranks, False if it is not finite or singular (the correction then waits for the next
        Jacobian)."""
        if not self._tips_on:
            return
        regular = True
        if self._tip_dofs.size:
            block = P.getValues(self._tip_dofs, self._tip_dofs)
            if refreshed:  # their places among the globals, which follow this rank's FE rows
                tips = self._tip_dofs - self.x.getOwnershipRange()[0] - self.schur.n_fe
                block = block + self.schur.refreshed_entries(tips, tips)
            regular = bool(np.all(np.isfinite(block)))
            if regular:
                self._tip_lu = scipy.linalg.lu_factor(block, check_finite=False)
                regular = bool(np.all(np.diag(self._tip_lu[0]) != 0.0))
        self._tip_block_ok = self.system.comm.allreduce(regular, op=MPI.LAND)

    def _refresh(self, t, Y, Ydot, shift) -> None:
        """The column refresh (:data:`COLUMN_REFRESH_RATIO`) or the form refresh
        (:data:`FORM_REFRESH_RATIO`) of the lagged Jacobian at this iterate, its point kept for
        :meth:`continuation` (the refreshed matrix stays until the next Jacobian)."""
        if self.alpha is not None:
            Ydot = self._alpha_rate(Y, Ydot)
        Y.copy(self._refresh_state)
        Ydot.copy(self._refresh_rate)
        self._refresh_time, self._refresh_shift = float(t), float(shift)
        self._refresh_at_point()

    def _refresh_at_point(self) -> None:
        """The column or form refresh at the kept point (``_refresh_state``, ``_refresh_rate``, time,
        shift)."""
        self._load_state(self._refresh_state, self._refresh_rate)
        if not self._set_time_in_callback(self._refresh_time):
            return  # the residual at this time stops Newton
        if self._form_refresh:
            self.system.assemble_jacobian(self._refresh_shift, self._newton_matrix, chain_of=self._parts)
            self.form_refreshes += 1
            self._factor_tip_block(self._newton_matrix)
            return
        columns = self._refreshed_columns
        self.schur.refresh_columns(columns, *self.system.fresh_columns(self.schur.parts, columns, self._refresh_shift))
        self.column_refreshes += 1
        self._factor_tip_block(self._newton_matrix, refreshed=True)

    def assemble_jacobian(self, shift: float, J) -> None:
        """dF/dY + shift dF/d(dY/dt) at the loaded state (Dirichlet rows: unit diagonal)."""
        self.system.assemble_jacobian(shift, J)

    # -- stepping --------------------------------------------------------------
    @property
    def n_steps(self) -> int:
        return int(round(self.solver.t_end / self.solver.dt))

    def step(self) -> float:
        """Advance one step of ``solver.dt``; the state functions then hold the new state.

        A step whose Newton iteration fails twice (lagged, then with a fresh Jacobian in every
        iteration) is taken again as two half steps, each of which may be halved again, down to
        ``solver.dt / 2^solver.max_step_halvings``; the steps that follow are made of parts of the finest
        size reached for :data:`STEP_HALVING_HOLD` steps, then of twice that size, and so on (not in
        generalized-alpha's first step, whose start-up estimates the initial rates; not when the Newton
        matrix is singular or a load is not finite). Each halving counts in :attr:`step_halvings`.
        A step that still fails raises :class:`SolverError`."""
        ts = self.ts
        self._step_time, step = ts.getTime(), ts.getStepNumber()
        level = self._halving_level
        finest = level
        for _ in range(2**level):
            finest = max(finest, self._part(self.solver.dt / 2**level, level))
        if finest:  # the time PETSc's sum of whole steps gives (the parts' sum may differ by an ulp)
            ts.setTime(self._step_time + self.solver.dt)
        ts.setStepNumber(step + 1)
        if finest > level:
            self._halving_level, self._halving_wait = finest, STEP_HALVING_HOLD
        elif level:
            self._halving_wait -= 1
            if self._halving_wait == 0:
                self._halving_level -= 1
                self._halving_wait = STEP_HALVING_HOLD if self._halving_level else 0
        self._set_step_size(self.solver.dt / 2**self._halving_level)  # for the next step (and continuation)
        return ts.getTime()

    def _set_step_size(self, dt: float) -> None:
        """Make the next step (or part of one) ``dt`` long: a new size needs a new Jacobian (its shift)."""
        if dt != self._dt:  # after a failed attempt the last Jacobian is also at its last (failed) iterate
            self._jacobian_calls = 0  # the next Jacobian callback assembles
            self._n_previous = 0  # the predictor's states are of the other size
            self._use_step_size(dt)

    def _use_step_size(self, dt: float) -> None:
        self._dt = dt
        self.system.dt.value = dt
        self.system.inv_dt.value = 1.0 / dt

    def _part(self, dt: float, level: int) -> int:
        """One part of a step, ``dt`` = solver.dt / 2^level long, from the current state: halved while
        Newton fails (up to ``solver.max_step_halvings``). Returns the finest level it took."""
        self._set_step_size(dt)
        failure = self._attempt()
        if failure is None:
            return level
        why, halvable = failure
        limit = self.solver.max_step_halvings
        if not halvable or level >= limit or self._rate is None and self.alpha is not None:
            where = ""
            if level:
                where = (f" (in its part of dt / {2**level} = {dt:g} s from t = {self.ts.getTime():.6g} s; "
                         f"solver.max_step_halvings = {limit})")
            raise SolverError(f"step at t = {self._step_time:.6g} s failed{where}: {why}")
        self.step_halvings += 1
        finest = level + 1
        for _ in range(2):
            finest = max(finest, self._part(dt / 2, level + 1))
        return finest

    def _attempt(self) -> tuple[str, bool] | None:
        """Newton for the next ``self._dt`` from the current state, lagged, then (if that fails) with a
        fresh Jacobian in every iteration. None if it converged (the state functions then hold the new
        state); else why not and whether a shorter step may converge, with the state, time and
        generalized-alpha's rate back at the start."""
        ts = self.ts
        t0 = ts.getTime()
        saved = self._saved  # the start, to retry from after a failed attempt
        ts.getSolution().copy(saved)
        ts.setTimeStep(self._dt)
        self._failure, self._nonfinite_time = None, None
        self._start_attempt(backing_off=self._tip_wait > 0)
        self._tip_wait = max(self._tip_wait - 1, 0)
        self._form_wait = max(self._form_wait - 1, 0)
        ts.step()
        snes = ts.getSNES()
        reason = snes.getConvergedReason()
        t = ts.getTime()
        self._raise_load_failure(self._step_time)
        if reason < 0 or t <= t0:  # retry once with a fresh Jacobian in every iteration
            self._back_to(t0)
            self.lag = 1
            self._start_attempt(backing_off=False)
            ts.step()
            self.lag = self._default_lag
            reason = snes.getConvergedReason()
            t = ts.getTime()
            self._raise_load_failure(self._step_time)
        if reason < 0 or t <= t0:
            failure = self._newton_failure(reason, t0)
            self._back_to(t0)
            self.system.load_state(saved)
            return failure
        if self.stage_hook is not None:  # the last residual's state, rates and time: the step's stage
            self.stage_hook(float(self.system.time.value))
        u = self.system.u
        X = ts.getSolution()
        self.system.load_state(X)
        finite = all(np.all(np.isfinite(f.x.array)) for f in u.state)
        if not self.system.comm.allreduce(finite, op=MPI.LAND):  # every rank raises, or none
            raise SolverError(f"step at t = {self._step_time:.6g} s produced a non-finite state")
        if self.alpha is not None:
            self._advance_rate(X)
        if self._extrapolate:  # the step's start becomes the predictor's newest earlier state
            self._previous.insert(0, self._previous.pop())
            saved.copy(self._previous[0])
            self._n_previous = min(self._n_previous + 1, len(self._previous))
        return None

    def _initial_guess(self, snes, x) -> None:
        """SNES's initial guess of a step (``solver.predictor = "extrapolate"``, :data:`PREDICTOR_STATES`):
        the polynomial through the step's start ``self._saved`` and the :attr:`_n_previous` states before
        it at the next end, or for the midpoint rule at its stage (half-way there)."""
        n = self._n_previous
        if n == 0:
            return
        start = self._saved
        x.waxpy(-1.0, self._previous[0], start)  # X_0 - X_-1
        if n == 1:  # 2 X_0 - X_-1
            x.axpy(1.0, start)
        else:  # 3 X_0 - 3 X_-1 + X_-2
            x.scale(3.0)
            x.axpy(1.0, self._previous[1])
        if self.alpha is None:  # the stage (X_0 + X_1) / 2
            x.axpby(0.5, 0.5, start)

    def _back_to(self, t0: float) -> None:
        """The TS back at the start ``t0`` of a failed attempt (state ``self._saved``)."""
        self._saved.copy(self.ts.getSolution())
        self.ts.setTime(t0)
        self.ts.setConvergedReason(PETSc.TS.ConvergedReason.ITERATING)

    def _newton_failure(self, reason: int, t0: float) -> tuple[str, bool]:
        """Why Newton failed in an attempt from ``t0``, and whether a
        shorter step may converge: not for a singular Newton matrix, nor for a load that is not finite."""
        snes = self.ts.getSNES()
        fnorm = snes.getFunctionNorm()
        if reason == PETSc.SNES.ConvergedReason.DIVERGED_LINEAR_SOLVE:
            solve = "the Schur complement's LU" if self.schur is not None else "the LU"
            return (f"Newton's linear solve failed (DIVERGED_LINEAR_SOLVE, after {snes.getIterationNumber()} "
                    f"iterations): {solve} found the Newton matrix singular (a zero pivot: a motion the scene leaves "
                    f"without stiffness or inertia), or a PETSc option chose a solver that does not pivot or did not "
                    f"converge"), False
        if self._nonfinite_time is not None or not math.isfinite(fnorm):
            at = self._nonfinite_time if self._nonfinite_time is not None else t0
            load = self._nonfinite_load(at)
            return self.explain_nonfinite(at), load is None
        return (f"Newton did not converge ({_snes_reason(reason)}, {snes.getIterationNumber()} iterations, "
                f"residual {fnorm:.3e}); reduce solver.dt = {self.solver.dt:g} s or raise solver.max_newton"), True

    def _start_attempt(self, backing_off: bool) -> None:
        """Reset the per-step state of Newton's pre-check before an attempt at a step: no kept update
        norm, the tip correction watching (or off while it backs off); a form refresh at the first
        iteration if the last one paid (:data:`FORM_REFRESH_RATIO`), unless they back off."""
        self._precheck_norm = self._last_update_norm = None
        self._tip_mode = "off" if backing_off else "watch"
        self._form_off = self._form_wait > 0
        self._slow_update = self._form_start and not self._form_off
        self._just_refreshed = self._form_judge = False

    def _advance_rate(self, X) -> None:
        """V1 = (X1 - X0)/(gamma dt) + (1 - 1/gamma) V0 after a step of generalized-alpha (TSALPHA's
        update). After the first step V0 comes from the stage rate of its last residual evaluation (at
        the converged state), V_a = alpha_m (X1 - X0)/(gamma dt) + (1 - alpha_m/gamma) V0, as TSALPHA's
        start-up estimated it; with alpha_m = gamma (rho_inf = 1) V0 does not enter V_a and is taken 0."""
        alpha_m, _, gamma = self.alpha
        dt = self._dt
        if self._rate is None:
            self._rate = self.x.duplicate()
            self._rate.zeroEntries()
            if abs(1.0 - alpha_m / gamma) > 1e-12:
                self._last_rate.copy(self._rate)
                self._rate.axpy(-alpha_m / (gamma * dt), X)
                self._rate.axpy(alpha_m / (gamma * dt), self._saved)
                self._rate.scale(1.0 / (1.0 - alpha_m / gamma))
        step = self._stage_rate  # work vector
        X.copy(step)
        step.axpy(-1.0, self._saved)
        self._rate.axpby(1.0 / (gamma * dt), 1.0 - 1.0 / gamma, step)

    def continuation(self) -> dict:
        """What :meth:`resume` needs to continue this run from the last step exactly (issue 9, "Restart"):
        ``time`` (s, PETSc's sum of the steps), ``step`` (steps done), ``jacobian_calls`` (the lag's
        phase), ``jacobian_time`` and ``jacobian_shift`` (1/s) of the last Jacobian assembly, and the
        monolithic vectors ``state``, ``jacobian_state``, ``jacobian_rate`` (where the Jacobian was
        assembled) and, for generalized-alpha, ``alpha_rate`` (V; PETSc vectors of this Integrator,
        to be copied before the next step); ``tip_backoff`` and ``tip_wait`` (steps) of the tip
        correction (:data:`TIP_CORRECTION_BACKOFF`); ``refresh_time`` and ``refresh_shift`` (NaN if none)
        of the column refresh made since that Jacobian (:data:`COLUMN_REFRESH_RATIO`), and then its
        vectors ``refresh_state`` and ``refresh_rate``; ``halving_level`` and ``halving_wait`` (steps) of
        the step halving (:data:`STEP_HALVING_HOLD`: the next steps are made of 2^halving_level parts);
        the predictor's earlier states (:data:`PREDICTOR_STATES`), the vectors ``previous_state`` and
        ``previous_state_2`` as far as it holds them; ``form_start`` (the next step starts with a form
        refresh), ``form_backoff`` and ``form_wait`` (steps) of the form refresh
        (:data:`FORM_REFRESH_RATIO`)."""
        vectors = {"state": self.ts.getSolution(), "jacobian_state": self._jacobian_state,
                   "jacobian_rate": self._jacobian_rate}
        if math.isfinite(self._refresh_time):
            vectors.update(refresh_state=self._refresh_state, refresh_rate=self._refresh_rate)
        vectors.update(zip(PREVIOUS_STATES, self._previous[:self._n_previous]))
        if self.alpha is not None:
            if self._rate is None:
                raise ValueError("generalized-alpha is continued only after its first step")
            vectors["alpha_rate"] = self._rate
        return {"time": self.ts.getTime(), "step": self.ts.getStepNumber(), "jacobian_calls": self._jacobian_calls,
                "jacobian_time": self._jacobian_time, "jacobian_shift": self._jacobian_shift,
                "tip_backoff": self._tip_backoff, "tip_wait": self._tip_wait,
                "refresh_time": self._refresh_time, "refresh_shift": self._refresh_shift,
                "halving_level": self._halving_level, "halving_wait": self._halving_wait,
                "form_start": int(self._form_start), "form_backoff": self._form_backoff,
                "form_wait": self._form_wait, "vectors": vectors}

    def resume(self, time: float, step: int, jacobian_calls: int, jacobian_time: float, jacobian_shift: float,
               vectors: dict, tip_backoff: int = 0, tip_wait: int = 0, refresh_time: float = math.nan,
               refresh_shift: float = math.nan, halving_level: int = 0, halving_wait: int = 0,
               form_start: int = 0, form_backoff: int = 0, form_wait: int = 0) -> None:
        """Continue from a :meth:`continuation` of another Integrator of the same scene (``vectors``:
        PETSc vectors of this Integrator's layout): the state, time and step, the lag's phase, the
        Jacobian assembled again where that run assembled it (so the same LU factors) and its columns
        refreshed again where that run refreshed them, V, the tip correction's backoff, the step
        halving's level, the predictor's earlier states, the form refresh's state."""
        check_halving_state(halving_level, halving_wait, self.solver.max_step_halvings)
        self._halving_level, self._halving_wait = halving_level, halving_wait
        self._use_step_size(self.solver.dt / 2**halving_level)
        vectors["state"].copy(self.x)
        self.x.ghostUpdate(PETSc.InsertMode.INSERT, PETSc.ScatterMode.FORWARD)
        self.ts.setSolution(self.x)
        self.ts.setTime(time)
        self.ts.setStepNumber(step)
        self.system.load_state(self.x)
        if self.alpha is not None:
            self._rate = vectors["alpha_rate"].copy()
        self._jacobian_calls = jacobian_calls
        self._tip_backoff, self._tip_wait = tip_backoff, tip_wait
        self._form_start, self._form_backoff, self._form_wait = bool(form_start), form_backoff, form_wait
        self._n_previous = 0
        for name, previous in zip(PREVIOUS_STATES, self._previous):
            if name not in vectors:
                break
            vectors[name].copy(previous)
            self._n_previous += 1
        vectors["jacobian_state"].copy(self._jacobian_state)
        vectors["jacobian_rate"].copy(self._jacobian_rate)
        self._jacobian_time, self._jacobian_shift = jacobian_time, jacobian_shift
        self._ijacobian(self.ts, jacobian_time, self._jacobian_state, self._jacobian_rate, jacobian_shift,
                        self._operator, self._newton_matrix)
        if math.isfinite(refresh_time) and self._refresh_state is not None and "refresh_state" in vectors:
            ksp = self.ts.getSNES().getKSP()  # factored now (as at the next solve), so that the refresh has factors
            ksp.setOperators(self._operator, self._newton_matrix)
            ksp.setUp()
            vectors["refresh_state"].copy(self._refresh_state)
            vectors["refresh_rate"].copy(self._refresh_rate)
            self._refresh_time, self._refresh_shift = refresh_time, refresh_shift
            self._refresh_at_point()
        self._raise_load_failure(time)
        self.system.load_state(self.x)  # the Jacobian's state was loaded: the state again

    def _raise_load_failure(self, t0: float, what: str | None = None) -> None:
        """Raise the failure a callback kept, prefixed with ``what`` (default: the step at ``t0`` failed)."""
        failure, self._failure = self._failure, None
        if failure is not None:
            raise _with_prefix(failure, what or f"step at t = {t0:.6g} s failed: ") from failure.__cause__

    def _nonfinite_load(self, t: float) -> str | None:
        """The distributed load (or actuator shape) or prescribed base motion not finite at ``t``, else None."""
        scene = self.system.scene
        load = nonfinite_distributed_load(scene, t)
        if load is None and scene.base.kind == "prescribed":
            value, rate = prescribed_motion(scene, t)
            if not (np.all(np.isfinite(value)) and np.all(np.isfinite(rate))):
                load = (f"the prescribed base motion (base.attitude_law, base.position_laws) is not finite at "
                        f"t = {t:.6g} s")
        return load

    def explain_nonfinite(self, t: float) -> str:
        """Why the residual is not finite at ``t``: the distributed load (or actuator shape) that is not
        finite there, else a diverged state (the point loads are checked when they are evaluated)."""
        load = self._nonfinite_load(t)
        if load is not None:
            return f"the residual is not finite (NaN/Inf): {load}"
        return (f"the residual is not finite (NaN/Inf) at t = {t:.6g} s, with all loads finite there: the state "
                f"diverged in Newton; reduce solver.dt = {self.solver.dt:g} s")

    def at_midpoint(self, evaluate):
        """``evaluate()`` with the state at the last step's midpoint (y_n + y_n+1)/2, then restore.

        That is the state at which the implicit midpoint rule evaluates its forces.
        """
        u, mid = self.system.u, self._mid
        ends = [f.x.array.copy() for f in u.state]
        self.ts.getSolution().copy(mid)
        mid.axpby(0.5, 0.5, self._saved)  # mid = (X + saved) / 2
        self.system.load_state(mid)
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
        (m, rad; per second), body axes - what sensors at the tips would measure; a free base's
        ``state["base"] = {"position", "attitude", "velocity", "angular_velocity"}``: R_o1 (m, inertial
        axes), the Euler parameters of C_1, V_o1 (m/s) and omega_1 (rad/s) in body-1 axes.
        """
        u, state = self.system.u, {"t": t}
        for slot in self.system.layout.slots:
            if slot.kind == "base-free":
                q, w = u.gq.x.array[slot.q], u.gw.x.array[slot.w]
                state["base"] = {"position": q[:3].copy(), "attitude": q[3:7].copy(), "velocity": w[:3].copy(),
                                 "angular_velocity": w[3:].copy()}
            elif slot.kind in ("hinge", "spherical"):
                state[slot.name] = {"angles": u.gq.x.array[slot.q].copy(), "rates": u.gw.x.array[slot.w].copy()}
            elif slot.kind == "tip":
                state[slot.name] = {"values": u.gq.x.array[slot.q].copy(), "rates": u.gw.x.array[slot.w].copy(),
                                    "fields": tuple(FIELD_NAMES[c] for c in slot.components)}
        return state

    def newton_iterations(self) -> int:
        return self.ts.getSNES().getIterationNumber()

    @property
    def newton_iterations_total(self) -> int:
        """Newton iterations of all steps so far: every SNES solve, also the failed first attempt of a
        retried step and the start-up solves of generalized-alpha in its first step."""
        return self.ts.getSNESIterations()

    def destroy(self) -> None:
        for obj in (self.ts, self._J, self.F, self.x, self._saved, self._mid, self._jacobian_state,
                    self._refresh_state, self._refresh_rate,
                    self._jacobian_rate, self._rate, self._last_rate, self._stage_rate, self._update_weights,
                    self._scaled_update, self._tip_point, self._tip_residual, self._form_probe, *self._previous):
            if obj is not None:
                obj.destroy()
        if self.schur is not None:
            self._operator.destroy()
            self._newton_matrix.destroy()
            self.schur.destroy()


#: ``solver.linear_solver = "auto"`` takes the Schur complement of the globals (:mod:`dolfmb.schur`) from this
#: many bodies on (body-local system; serial and under MPI). Measured on the chain of benchmarks/step_cost.py, 20 P2
#: cells per body (benchmarks/NOTES.md, "The Schur complement of the globals"), LU -> Schur (with its
#: refinement) per step: 8 bodies 15.8-16.3 -> 17.1-17.9 ms, 10 bodies 19.7-20.4 -> 19.4 ms, 12 bodies
#: 29.2-29.5 -> 25.4-26.9 ms, 16 bodies 57.8-60.0 -> 45.7-46.2 ms, 30 bodies 2x faster.
SCHUR_FROM = 10


def linear_solver(system) -> str:
    """Newton's linear solve for ``system``: ``"schur"`` or ``"lu"`` (:func:`linear_solver_of`)."""
    return linear_solver_of(system.scene, isinstance(system, BodySystem))


def linear_solver_of(scene: Scene, body_local: bool) -> str:
    """Newton's linear solve for ``scene`` on the body-local system or not:
    ``"schur"`` or ``"lu"`` (``solver.linear_solver``; ``"auto"``: the Schur complement on the body-local
    system from :data:`SCHUR_FROM` bodies on, serial and under MPI alike). A ``"schur"`` that the run
    cannot use is a :class:`SceneError`."""
    choice = scene.solver.linear_solver
    if choice == "schur" and not body_local:
        raise SceneError("solver.linear_solver", "the Schur complement of the globals needs the body-local system, "
                         "and this run uses the whole-chain system (dolfmb.simulate.body_local); use 'auto' or 'lu'",
                         choice)
    if choice == "auto":
        return "schur" if body_local and len(scene.bodies) >= SCHUR_FROM else "lu"
    return choice


def direct_solver(ksp: PETSc.KSP, scene: Scene, comm, pivoting: bool = False) -> None:
    """One LU solve per Newton iteration: PETSc's own LU in serial (the fastest here), MUMPS under MPI
    and where the Jacobian has zeros on its diagonal (PETSc's LU does not pivot; ``pivoting``):
    without rotatory inertia the rate rows of the massless section rotations have none."""
    ksp.setType("preonly")
    pc = ksp.getPC()
    pc.setType("lu")
    pivoting = pivoting or comm.size > 1 or not scene.model.rotatory_inertia
    pc.setFactorSolverType("mumps" if pivoting else "petsc")


def _snes_reason(reason: int) -> str:
    names = {v: k for k, v in vars(PETSc.SNES.ConvergedReason).items() if isinstance(v, int)}
    return names.get(reason, str(reason))
