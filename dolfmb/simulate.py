"""Run a scene: build the system, step it, record and write the results."""

from __future__ import annotations

import math
import sys
import time
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from . import checkpoint as ckpt
from . import estimate
from .coupling import active_fields
from .integrate import Integrator, linear_solver_of
from .results import Recorder, on_every_rank, scene_digest, start_output
from .scene import FlexibleBody, RigidBody, Scene, SceneError
from .bodysystem import BodySystem
from .chain import exact_frames_matter
from .segments import expand, segmented
from .system import System


class Progress:
    """A one-line progress bar on stderr, shown on a terminal (stderr a tty) once a run lasts ``delay``
    seconds, never in a log (``enabled = "always"``: also when stderr is not a terminal).

    ``[####      ] 40.0%  400/1000 steps  t = 0.4/1 s  215 steps/s  eta 2.8 s``: the items done of
    ``total`` (``unit``), the simulated time when ``dt`` (s per item) is given, the rate since the bar
    was made (counted from ``done0``, the items done before: a resumed run's steps) and the time left at
    that rate; :meth:`update` may add a note (a sweep's failed cases).
    """

    def __init__(self, total: int, enabled, delay: float = 2.0, unit: str = "steps", dt: float | None = None,
                 done0: int = 0):
        self.total, self.delay, self.unit, self.dt, self.done0 = total, delay, unit, dt, done0
        self.enabled = enabled == "always" or bool(enabled) and sys.stderr.isatty()
        self.start = time.perf_counter()
        self._last = -math.inf  # the first update after the delay shows
        self._width = 0
        self.shown = False

    def line(self, done: int, elapsed: float, note: str = "") -> str:
        """The text of the bar after ``elapsed`` s with ``done`` items done."""
        frac = done / self.total if self.total else 1.0
        rate = (done - self.done0) / elapsed if elapsed > 0 else 0.0
        parts = [f"[{'#' * int(30 * frac):<30}] {100 * frac:5.1f}%", f"{done}/{self.total} {self.unit}"]
        if self.dt is not None:
            parts.append(f"t = {done * self.dt:.4g}/{self.total * self.dt:.4g} s")
        parts.append(f"{rate:.3g} {self.unit}/s")
        if note:
            parts.append(note)
        parts.append(f"eta {(self.total - done) / rate:6.1f} s" if rate > 0 else "eta -")
        return "  ".join(parts)

    def update(self, done: int, note: str = "") -> None:
        now = time.perf_counter() - self.start
        if not self.enabled or now < self.delay or (now - self._last < 0.25 and done < self.total):
            return  # at most 4 updates a second, and the last one
        self._last, self.shown = now, True
        text = self.line(done, now, note)
        sys.stderr.write(f"\r{text:<{self._width}}")
        self._width = len(text)
        sys.stderr.flush()

    def close(self) -> None:
        if self.shown:
            sys.stderr.write("\n")


@dataclass(frozen=True)
class RunCost:
    """What a run of :func:`simulate` cost, stored with the results as ``cost_<field>`` (0-d arrays).

    Wall times in s (the NPZ holds rank 0's): ``build_s`` everything before
    the first step (the System's UFL forms and their JIT compilation, the
    Integrator's PETSc set-up and initial state, the Recorder's output forms
    and the record at t = 0); ``steps_s`` the stepping loop with its
    recording (not the final write of the NPZ); ``solve_s`` the part of it in
    ``Integrator.step()`` for the completed steps. Counts: ``steps``
    completed steps; ``newton_iterations`` over all SNES solves (failed
    attempts and generalized-alpha's start-up solves included);
    ``jacobian_refreshes``, Jacobian assemblies (each with a new LU
    factorisation); ``residual_evaluations`` (the tip corrections' among them,
    :data:`dolfmb.integrate.TIP_CORRECTION_RATIO`); ``step_halvings``, steps (or parts of steps) whose
    Newton iteration failed and that were taken again as two halves (``solver.max_step_halvings``).
    """

    build_s: float
    steps_s: float
    solve_s: float
    steps: int
    newton_iterations: int
    jacobian_refreshes: int
    residual_evaluations: int
    step_halvings: int

    def arrays(self) -> dict[str, np.ndarray]:
        return {f"cost_{name}": np.array(value) for name, value in asdict(self).items()}


def simulate(scene: Scene, output: Path | str | None = None, progress: bool | str = True,
             comm=None, *, scene_sha256: str | None = None, checkpoint_every: float | None = None,
             resume: Path | str | None = None, scene_file: Path | str | None = None) -> dict[str, np.ndarray]:
    """Integrate ``scene`` from 0 to ``scene.solver.t_end`` and return the channels.

    The NPZ file ``output`` (if given) is replaced by an incomplete marker
    before the System is built (:func:`dolfmb.results.start_output`; a
    directory or other non-regular file there is an OutputError), rewritten
    as the run goes and once more at the end (``complete = True`` only if
    the run reached t_end), also when the solver fails (then
    :class:`SolverError` is raised after writing). ``scene_sha256`` (default: the attribute of that
    name of ``output`` if it has one, as the command line's has, else
    :func:`dolfmb.results.scene_digest` of the scene) goes into the file.
    The final results carry the cost of the run
    (:class:`RunCost`), a failed run's up to the failure, and its quality
    (:func:`run_quality`); an :class:`AccuracyWarning` is issued when the
    energy balance or the momentum balance is off by more than
    :data:`QUALITY_THRESHOLD` of its scale.

    Restart (issue 9, item 3): ``checkpoint_every`` (s of simulated time, rounded to whole steps, at
    least one) writes a checkpoint (:mod:`dolfmb.checkpoint`) beside ``output``,
    :func:`~dolfmb.checkpoint.checkpoint_path` ``(output)``, at that interval and at the end of the run
    (a failed run keeps its last one); ``scene_file`` is recorded in it. ``resume``: a checkpoint of
    this scene (only ``solver.t_end`` may differ, not before the checkpoint's time) to go on from; the
    run then continues to t_end with the checkpoint's cadence unless ``checkpoint_every`` is given, and
    ``output`` gets the whole run from t = 0, the same numbers as an uninterrupted run, its cost summed
    over the parts (plus one Jacobian refresh per resumption). A bad checkpoint or ``checkpoint_every``
    is a :class:`~dolfmb.checkpoint.CheckpointError` before anything is written. A fresh run removes a
    checkpoint left beside ``output`` by an earlier run.
    """
    scene.validate()  # the scene may have been changed in place since it was built
    from mpi4py import MPI

    comm = comm or MPI.COMM_WORLD
    check_runnable(scene)
    static = scene.solver.kind == "static"
    if static and (checkpoint_every is not None or resume is not None):
        raise ckpt.CheckpointError("solver.kind = static: a static solve has no steps to checkpoint or resume")
    previous = ckpt.read_checkpoint(resume, scene, comm) if resume is not None else None
    if checkpoint_every is None and previous is not None:
        checkpoint_every = float(previous["checkpoint_every"])
    every = ckpt.checkpoint_steps(checkpoint_every, scene.solver.dt)
    if every is not None and output is None:
        raise ckpt.CheckpointError("checkpoint_every needs an output: the checkpoint is written beside it")
    for message in physics_warnings(scene):
        warnings.warn(message, PhysicsWarning, stacklevel=2)
    midpoint = scene.solver.method == "midpoint"
    digest = None
    if output is not None:  # at once, before the slow build: a killed run leaves no stale results
        if every is not None:
            ckpt.check_target(ckpt.checkpoint_path(output), comm)
        digest = scene_sha256 or getattr(output, "scene_sha256", None) or scene_digest(scene)
        output = start_output(output, digest, comm)
        if previous is None:
            ckpt.remove_stale(ckpt.checkpoint_path(output), comm)
    build_start = time.perf_counter()
    system = build_system(scene, comm, conservative=midpoint)
    integrator = Integrator(system)
    recorder = Recorder(system, output, scene_sha256=digest)
    layout = ckpt.StateLayout(system) if every is not None or previous is not None else None
    prior = {field: 0 for field in RunCost.__dataclass_fields__}  # the cost of the parts before this one
    first = 1
    last = 0 if static else integrator.n_steps  # a static solve records its equilibrium at t = 0 only
    bar = Progress(last, progress if comm.rank == 0 else False, dt=None if static else scene.solver.dt)
    too_large = False
    steps_done, solve_s = 0, 0.0
    loop_start = None
    failure = None
    try:  # from the loads at t = 0 on: a failure still writes what the run has (and its cost)
        if previous is None:
            integrator.set_time(0.0)
            recorder.accumulate_work(0.0)
            recorder.record(0.0)
        else:
            first = _resume(previous, integrator, recorder, layout, Path(resume))
            steps_done = bar.done0 = first - 1
            prior = {field: previous[f"cost_{field}"].item() if f"cost_{field}" in previous else 0 for field in prior}
            recorder.flush()  # the results of the parts before this one, at once
        loop_start = time.perf_counter()
        output_every = scene.solver.output_every
        for n in range(first, last + 1):
            # joint loads: the stages of the two steps up to a record (Recorder.stage)
            needed = scene.solver.joint_loads and (n % output_every in (0, (output_every - 1) % output_every)
                                                   or n >= last - 1)
            integrator.stage_hook = recorder.stage if needed else None
            step_start = time.perf_counter()
            t = integrator.step()
            solve_s += time.perf_counter() - step_start
            steps_done = n
            # damping forces act at the midpoint state in the midpoint rule: count the dissipation there
            mid = (integrator.at_midpoint(recorder.dissipation_rate)
                   if midpoint and system.has_dissipation else None)
            integrator.set_time(t)
            recorder.accumulate_work(t, mid)
            if n % scene.solver.output_every == 0 or n == integrator.n_steps:
                recorder.record(t)
                if not too_large:
                    too_large = _deflection_beyond_length(scene, recorder, t)
            if every is not None and (n % every == 0 or n == integrator.n_steps):
                cost = _cost(prior, build_start, loop_start, time.perf_counter(), solve_s, steps_done, integrator)
                _write_checkpoint(ckpt.checkpoint_path(output), scene, scene_file, digest, checkpoint_every,
                                  integrator, recorder, layout, cost)
            bar.update(n)
    except BaseException as exc:  # the final write says whether the run completed
        failure = exc
        raise
    finally:
        end = time.perf_counter()
        loop_start = end if loop_start is None else loop_start  # failed before the first step
        cost = _cost(prior, build_start, loop_start, end, solve_s, steps_done, integrator)
        recorder.meta.update(cost.arrays())
        if integrator.static is not None:
            recorder.meta.update(integrator.static.arrays())
        recorder.meta.update(run_quality(scene, recorder.data))
        bar.close()
        try:
            recorder.finish(failure)
        finally:
            if on_every_rank(failure, comm):  # PETSc's destroy is collective: not when this rank fails alone
                integrator.destroy()
    for message in quality_warnings(scene, recorder.meta):
        warnings.warn(message, AccuracyWarning, stacklevel=2)
    return recorder.arrays()


def _cost(prior: dict, build_start: float, loop_start: float, end: float, solve_s: float, steps: int,
          integrator: Integrator) -> RunCost:
    """The cost of the run so far: this part's plus ``prior``, the parts' before it (resumed runs)."""
    return RunCost(build_s=prior["build_s"] + loop_start - build_start,
                   steps_s=prior["steps_s"] + end - loop_start, solve_s=prior["solve_s"] + solve_s, steps=steps,
                   newton_iterations=prior["newton_iterations"] + integrator.newton_iterations_total,
                   jacobian_refreshes=prior["jacobian_refreshes"] + integrator.jacobian_refreshes,
                   residual_evaluations=prior["residual_evaluations"] + integrator.residual_evaluations,
                   step_halvings=prior["step_halvings"] + integrator.step_halvings)


def _resume(entries: dict, integrator: Integrator, recorder: Recorder, layout, path: Path) -> int:
    """Put a checkpoint's integrator and recorder state into this run; the first step to take."""
    scene = integrator.system.scene
    layout.check_keys(entries, path)
    step = int(entries["step"])
    vectors = {}
    for name in ckpt.VECTORS:
        if f"{name}_{ckpt.BLOCKS[0]}" in entries:
            vectors[name] = integrator.x.duplicate()
            layout.scatter([entries[f"{name}_{b}"] for b in ckpt.BLOCKS], vectors[name])
    try:
        integrator.resume(vectors=vectors, **ckpt.scalars(entries))
    finally:
        for vec in vectors.values():
            vec.destroy()
    integrator.set_time(float(entries["time"]))
    # a finished run's last record off the output grid: not in a run that goes on past it
    off_grid = step % scene.solver.output_every != 0 and step < integrator.n_steps
    recorder.resume(entries, drop_last=off_grid and step == int(round(float(entries["scene_t_end"]) /
                                                                        scene.solver.dt)))
    return step + 1


def _write_checkpoint(path: Path, scene: Scene, scene_file, digest: str | None, checkpoint_every: float,
                      integrator: Integrator, recorder: Recorder, layout, cost: RunCost) -> None:
    state = integrator.continuation()
    entries = {"scene_fingerprint": np.array(ckpt.scene_fingerprint(scene)),
               "scene_t_end": np.array(scene.solver.t_end), "scene_sha256": np.array(digest or ""),
               "scene_file": np.array(str(Path(scene_file).resolve()) if scene_file is not None else ""),
               "checkpoint_every": np.array(float(checkpoint_every)),
               **{key: np.array(state[key]) for key in ckpt.SCALARS},
               **recorder.continuation(), **cost.arrays()}
    for name, vec in state["vectors"].items():
        blocks = layout.gather(vec)
        if blocks is not None:
            entries.update({f"{name}_{b}": values for b, values in zip(ckpt.BLOCKS, blocks)})
    if integrator.system.comm.rank == 0:
        entries.update({f"key_{b}": keys for b, keys in zip(ckpt.BLOCKS, layout.keys)})
    ckpt.write_checkpoint(path, entries, integrator.system.comm)


#: From this many bodies on, a run uses the body-local system (issue 8): its build takes seconds at any
#: size, where the whole-chain system's grows with the square of the chain (minutes cold from three
#: bodies on, more than 15 minutes from five); below it the whole-chain system, once compiled, steps
#: ~3-4.5 times faster (1 and 2 bodies: README, "Speed" and "Progress and cost estimates").
BODY_LOCAL_FROM = 4


def build_system(scene: Scene, comm, conservative: bool):
    """The monolithic system of a run: the body-local :class:`~dolfmb.bodysystem.BodySystem` for
    :data:`BODY_LOCAL_FROM` or more bodies, else the whole-chain :class:`~dolfmb.system.System`
    (serial and under MPI alike). Both give the same residual and Jacobian to round-off
    (``tests/test_bodysystem.py``). Exact tip frames (``model.tip_frames = "exact"``) are in the
    body-local system only: a scene that needs them runs on it at any size, and so does one that asks for
    its joint loads (``solver.joint_loads``: they come from its backward sweep). A scene with segmented
    bodies runs its expanded scene (:func:`dolfmb.segments.expand`) on the body-local system, which
    then carries the map back to the scene's bodies as ``system.segments``."""
    if segmented(scene):  # sub-structuring: the segments are bodies of the body-local system
        expanded, segments = expand(scene)
        system = BodySystem(expanded, comm, conservative=conservative)
        system.segments = segments
        return system
    return (BodySystem if body_local(scene) else System)(scene, comm, conservative=conservative)


def body_local(scene: Scene) -> bool:
    """Whether :func:`build_system` builds the body-local system for ``scene`` (else the whole-chain one)."""
    return (segmented(scene) or len(scene.bodies) >= BODY_LOCAL_FROM or exact_frames_matter(scene)
            or scene.solver.joint_loads)


class PhysicsWarning(UserWarning):
    """A scene that runs but whose model misses a term the motion needs."""


class AccuracyWarning(UserWarning):
    """A run whose own balances (energy, momentum) show that its results are inaccurate: the time step
    is too large for the motion. See :func:`run_quality`."""


#: Relative energy (or momentum) residual of :func:`run_quality` above which :func:`simulate` warns.
#: Measured (README, "Time integration"): the two-link demo 3.0e-5 at its dt = 2 ms, 2.3e-2 at 50 ms,
#: 0.14 at dt = 0.5 s (every step recorded).
QUALITY_THRESHOLD = 1e-2


def _zero_law(law) -> bool:
    """True for a time law that is zero at every time (a callable never is)."""
    from .laws import TimeLaw

    if not isinstance(law, TimeLaw):
        return False
    return {"constant": law.value == 0, "rate": law.value == 0 and law.rate == 0, "ramp": law.value == 0,
            "sinusoid": law.amplitude == 0 and law.offset == 0, "spinup": law.rate == 0}[law.law]


def momentum_conserved(scene: Scene) -> bool:
    """A free base with no external loads: no gravity, no distributed loads, zero base force and torque
    laws, zero actuator signals (hinge torques, springs and dampers and structural damping are internal)."""
    base = scene.base
    return (base.kind == "free" and not scene.model.has_gravity and not scene.loads
            and all(_zero_law(law) for law in tuple(base.force) + tuple(base.torque))
            and all(_zero_law(a.signal) for a in scene.actuators))


def run_quality(scene: Scene, channels) -> dict[str, np.ndarray]:
    """The quality of a run from its recorded channels (the output times), as 0-d arrays.

    ``quality_energy_residual``: with E = kinetic + strain + potential - work + dissipated,
    max_t |E(t) - E(0)| / max(max_t |kinetic|, max_t |strain|, max_t |potential|, max_t |work|);
    NaN if that scale is 0 (nothing moves), fewer than two times were recorded or the base is prescribed (its
    driving does work that no channel records), inf if a recorded energy or the work is not finite.

    ``quality_momentum_residual`` (only where momentum is conserved, see :func:`momentum_conserved`;
    NaN otherwise): max(max_t |P(t) - P(0)| / s_P, max_t |H(t) - H(0)| / s_H) with the scales
    s_P = max(max_t |P|, sqrt(2 m T_max)) and s_H = max(max_t |H|, r_max sqrt(2 m T_max)): m the
    total mass, T_max the largest kinetic energy, r_max the largest distance of a centreline point
    from the origin (the momenta the run's kinetic energy allows at its size); NaN if s_P is 0, inf
    if a recorded momentum is not finite.
    """
    out = {"quality_energy_residual": np.array(np.nan), "quality_momentum_residual": np.array(np.nan)}
    if len(channels.get("t", ())) < 2:  # a balance needs two times (a static solve records one)
        return out
    T, V, P, W, D = (np.asarray(channels[k], dtype=float) for k in ("kinetic", "strain", "potential", "work",
                                                                     "dissipated"))
    if scene.base.kind == "prescribed":
        pass  # the driven base does work on the system that no channel records: no balance to check
    elif not all(np.all(np.isfinite(x)) for x in (T, V, P, W, D)):
        out["quality_energy_residual"] = np.array(np.inf)
    else:
        E = T + V + P - W + D
        scale = max(float(np.max(np.abs(x))) for x in (T, V, P, W))
        if scale > 0:
            out["quality_energy_residual"] = np.array(float(np.max(np.abs(E - E[0]))) / scale)
    if momentum_conserved(scene):
        Pm, Hm, centre = (np.asarray(channels[k], dtype=float) for k in ("linear_momentum", "angular_momentum",
                                                                          "centreline"))
        if not all(np.all(np.isfinite(x)) for x in (Pm, Hm, centre, T)):
            out["quality_momentum_residual"] = np.array(np.inf)
        else:
            mass = sum(b.mass if isinstance(b, RigidBody) else b.rho * b.A * b.length for b in scene.bodies)
            p_kin = math.sqrt(2 * mass * max(float(np.max(T)), 0.0))
            r_max = float(np.max(np.linalg.norm(centre, axis=-1)))
            s_P = max(float(np.max(np.linalg.norm(Pm, axis=1))), p_kin)
            s_H = max(float(np.max(np.linalg.norm(Hm, axis=1))), r_max * p_kin)
            if s_P > 0:
                dP = float(np.max(np.linalg.norm(Pm - Pm[0], axis=1))) / s_P
                dH = float(np.max(np.linalg.norm(Hm - Hm[0], axis=1))) / s_H if s_H > 0 else 0.0
                out["quality_momentum_residual"] = np.array(max(dP, dH))
    return out


def quality_warnings(scene: Scene, quality) -> list[str]:
    """Messages for the residuals of :func:`run_quality` above :data:`QUALITY_THRESHOLD` (inf: not finite)."""
    out = []
    dt = scene.solver.dt
    energy = float(quality.get("quality_energy_residual", np.nan))
    if energy == math.inf:
        out.append("the recorded energies or work are not finite (NaN/Inf): the energy balance cannot be checked "
                   "and the results are not usable")
    elif energy > QUALITY_THRESHOLD:
        out.append(f"the energy balance is off by {energy:.2g} of the energy scale (above {QUALITY_THRESHOLD:g}): "
                   f"solver.dt = {dt:g} s is too large for this motion and the results are inaccurate; reduce "
                   "solver.dt (the residual falls as dt^2)")
    momentum = float(quality.get("quality_momentum_residual", np.nan))
    if momentum == math.inf:
        out.append("the recorded momenta are not finite (NaN/Inf): the momentum balance cannot be checked")
    elif momentum > QUALITY_THRESHOLD:
        out.append(f"the momentum balance of the free chain is off by {momentum:.2g} of its scale (above "
                   f"{QUALITY_THRESHOLD:g}): solver.dt = {dt:g} s is too large for this motion; reduce solver.dt")
    return out


def quality_summary(results) -> str:
    """One line: ``energy balance 2.1e-05 of the energy scale[, momentum 1e-10 of its scale], 2.3 Newton its/step``
    (``energy balance n/a`` where the residual is NaN, the momentum part only where it applies)."""
    energy = float(results.get("quality_energy_residual", np.nan))
    parts = ["energy balance n/a" if math.isnan(energy) else f"energy balance {energy:.2g} of the energy scale"]
    momentum = float(results.get("quality_momentum_residual", np.nan))
    if not math.isnan(momentum):
        parts.append(f"momentum {momentum:.2g} of its scale")
    steps = int(results.get("cost_steps", 0))
    if steps > 0:
        parts.append(f"{float(results['cost_newton_iterations']) / steps:.1f} Newton its/step")
    return ", ".join(parts)


CLAMPED_FREE_ROOT = 1.8751040687  # first root of cos(b) cosh(b) = -1


def first_bending_frequency(body: FlexibleBody) -> float:
    """Clamped-free Euler-Bernoulli estimate of the lowest bending frequency (rad/s)."""
    stiffness = body.E * min(body.Iy, body.Iz)
    return CLAMPED_FREE_ROOT**2 * math.sqrt(stiffness / (body.rho * body.A * body.length**4))


def base_rotation_rate(scene: Scene) -> float:
    """The largest rate (rad/s) at which body 1 is turned about an axis normal to it, as far as the
    scene says: the prescribed law over [0, t_end], or the initial rates of a hinge or free base."""
    base, e_x = scene.base, np.array([1.0, 0.0, 0.0])
    if base.kind == "prescribed" and base.attitude_law is not None:
        times = np.linspace(0.0, scene.solver.t_end, 2001)
        rate = float(np.max(np.abs(base.attitude_law.rate_at(times))))
        omega = rate * np.array(base.attitude_axis)
    elif base.kind in ("revolute", "universal"):
        omega = sum(r * np.array(a) for r, a in zip(base.joint.rates, base.joint.axes))
    elif base.kind == "spherical":
        omega = np.array(base.joint.angular_velocity)
    elif base.kind == "free":
        omega = np.array(base.angular_velocity)
    else:
        return 0.0
    return float(np.linalg.norm(np.cross(omega, e_x)))


def physics_warnings(scene: Scene) -> list[str]:
    """Terms the scene's motion needs but its model has switched off.

    Without geometric stiffening, a beam turned at a rate Omega about an axis
    normal to it bends in the plane of rotation with omega^2 = omega_0^2 -
    Omega^2 (Kane, Ryan & Banerjee 1987): the model diverges once Omega passes
    omega_0, the real beam does not. Warn from 10 % below.
    """
    out = []
    body = scene.bodies[0]
    if not scene.model.geometric_stiffening and isinstance(body, FlexibleBody):
        rate, omega_0 = base_rotation_rate(scene), first_bending_frequency(body)
        if rate >= 0.9 * omega_0:
            out.append(
                f"the base turns body 1 '{body.name}' at up to {rate:.4g} rad/s, within 10 % of or above its first "
                f"bending frequency (about {omega_0:.4g} rad/s, clamped Euler-Bernoulli estimate): without geometric "
                "stiffening its bending in the plane of rotation softens as omega^2 - Omega^2 and diverges once "
                "Omega passes omega_0; set model.geometric_stiffening = true")
    return out


def _deflection_beyond_length(scene: Scene, recorder: Recorder, t: float) -> bool:
    """Warn (once) when an elastic tip displacement exceeds its body's length: the small-deflection
    model is then far outside its range (typically a divergence, e.g. a spin above the first
    bending frequency without geometric stiffening). True if it warned."""
    if "tip_u" not in recorder.data:  # ranks other than 0 hold no channels
        return False
    tips = recorder.data["tip_u"][-1]
    for b, body in enumerate(scene.bodies):
        if isinstance(body, FlexibleBody) and np.linalg.norm(tips[b]) > body.length:
            warnings.warn(f"at t = {t:.6g} s the elastic tip displacement of body '{body.name}' is "
                          f"{np.linalg.norm(tips[b]):.3g} m, more than its length {body.length:g} m: far outside the "
                          "small-deflection model (a divergence?); the results from here on are not physical",
                          PhysicsWarning, stacklevel=3)
            return True
    return False


def check_runnable(scene: Scene) -> None:
    """Combinations the solver cannot treat correctly are errors, not wrong numbers."""
    if not scene.model.rotatory_inertia and scene.solver.method == "midpoint":
        raise SceneError(
            "model.rotatory_inertia",
            "with solver.method = 'midpoint' the section rotations become algebraic unknowns, which the "
            "midpoint rule does not control; use solver.method = 'alpha' with solver.rho_inf < 1",
            False,
        )
    degrees = {body.degree for body in scene.bodies if isinstance(body, FlexibleBody)}
    if len(degrees) > 1:
        first = next(b for b in scene.bodies if isinstance(b, FlexibleBody))
        k, odd = next((k, b) for k, b in enumerate(scene.bodies) if isinstance(b, FlexibleBody) and b.degree != first.degree)
        raise SceneError(f"bodies[{k}].degree", f"all flexible bodies must share one element degree for now "
                         f"(the first has {first.degree})", odd.degree)


_LINEAR_SOLVES = {"lu": "LU of the whole Jacobian", "schur": "Schur complement of the globals",
                  "error": "none: 'schur' needs the body-local system"}


def _linear_solve(scene: Scene) -> str:
    """What :func:`dolfmb.integrate.linear_solver` chooses for a run of ``scene``."""
    runs = expand(scene)[0] if segmented(scene) else scene  # the bodies the run has
    try:
        return linear_solver_of(runs, body_local(scene))
    except SceneError:
        return "error"


def describe(scene: Scene) -> str:
    """A human-readable summary of the model: bodies, unknowns, switches."""
    from .coupling import build_layout

    lay = build_layout(scene)
    lines = [f"scene: {scene.name}"]
    m = scene.model
    lines.append(f"model: shear={m.shear} rotatory_inertia={m.rotatory_inertia} torsion={m.torsion} "
                 f"axial={m.axial} geometric_stiffening={m.geometric_stiffening} gravity={list(m.gravity)} m/s^2")
    s = scene.solver
    if s.kind == "static":
        lines.append(f"solver: static equilibrium at t = 0 in {s.load_steps} load increment(s)")
    else:
        lines.append(f"solver: method={s.method} dt={s.dt:g} s t_end={s.t_end:g} s "
                     f"({int(round(s.t_end / s.dt))} steps)" + (f" rho_inf={s.rho_inf:g}" if s.method == "alpha" else "")
                     + (f", from the static equilibrium ({s.load_steps} load increment(s))"
                        if s.initial_state == "static" else "")
                     + (", joint loads recorded (body-local system)" if s.joint_loads else ""))
        lines.append(f"linear solve: {_LINEAR_SOLVES[_linear_solve(scene)]} (solver.linear_solver = {s.linear_solver})")
    lines.append(f"base: {scene.base.kind}")
    parents, tree = scene.parents(), not scene.is_chain()
    n_field = 0
    for b, body in enumerate(scene.bodies):
        if isinstance(body, FlexibleBody):
            nodes = body.cells * body.degree - 1
            n_field += 2 * nodes * len(active_fields(scene))
            cut = f" in {body.segments} segments" if body.segments > 1 else ""
            lines.append(f"  body {b + 1} '{body.name}': flexible, l={body.length:g} m, {body.cells} cells P{body.degree}{cut}, "
                         f"rho A={body.rho * body.A:g} kg/m, EI=({body.E * body.Iy:g}, {body.E * body.Iz:g}) N m^2, "
                         f"first bending ~{first_bending_frequency(body):.4g} rad/s"
                         + (f", damping alpha={body.mass_damping:g} 1/s beta={body.stiffness_damping:g} s"
                            if body.mass_damping or body.stiffness_damping else ""))
        else:
            lines.append(f"  body {b + 1} '{body.name}': rigid, m={body.mass:g} kg")
        if b < len(scene.hinges):
            joint = scene.hinges[b]
            extras = [f"{name}={list(getattr(joint, name))}" for name in ("stiffness", "damping")
                      if any(getattr(joint, name) or ())]
            if not tree:
                where = ""
            else:  # a tree: where the joint of body b + 2 sits
                child, carrier = scene.bodies[b + 1], scene.bodies[parents[b + 1]]
                place = ("tip" if isinstance(carrier, FlexibleBody) else
                         f"{list(carrier.next_hinge if child.mount is None else child.mount)} m")
                turned = f", turned by {list(child.mount_rotation)} rad" if any(child.mount_rotation) else ""
                where = f" of body {b + 2} '{child.name}' on '{carrier.name}' at {place}{turned}"
            lines.append(f"  hinge {b + 2}: {joint.kind}{where}" + (" " + " ".join(extras) if extras else ""))
    lines.append(f"unknowns: {n_field} interior field values + {lay.nq} global coordinates + {lay.nw} global speeds")
    for slot in lay.slots:
        lines.append(f"  {slot.name}: {slot.kind}, {slot.q.stop - slot.q.start} coordinates, {slot.w.stop - slot.w.start} speeds")
    lines.append(f"memory: ~{scene.estimate_memory() / 2**20:.3g} MiB estimated")
    lines.append(f"cost: {estimate.summary(scene)}")
    return "\n".join(lines)
