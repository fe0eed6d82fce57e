"""Step halving (``solver.max_step_halvings``, :data:`dolfmb.integrate.STEP_HALVING_HOLD`).

A step whose Newton iteration fails twice (lagged, then with a fresh Jacobian in every iteration) is
taken again as two half steps; the steps that follow keep the finer size for STEP_HALVING_HOLD steps.
The mechanism is checked with Newton failures injected into every attempt at a whole step (an
Integrator whose ``_attempt`` fails at once there): the run must then be, step for step, the run with
half steps, against a reference made without any halving (the midpoint rule: a run at dt / 2; for
generalized-alpha, whose first step is never halved, one step at dt continued at dt / 2 through
``continuation``/``resume``). Newton is converged tightly in both (``newton_tol`` 1e-12, the
residual to 1e-12 of the first one, no test on the update's 2-norm), so that they agree to ~1e-11 and
not merely to Newton's default tolerance (with the default tolerances: 5e-9). The real case, the 50-body chain of
``benchmarks/step_cost.py`` that failed at t = 0.094 s, is the slow test at the end.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

import dolfmb.integrate as integrate_module
import dolfmb.simulate as simulate_module
from dolfmb import cli
from dolfmb.checkpoint import checkpoint_path, scalars
from dolfmb.integrate import Integrator, SolverError
from dolfmb.scene import SceneError, Solver
from dolfmb.simulate import build_system, simulate
from tests.scenes import loaded_arm

ROOT = Path(__file__).resolve().parents[1]
DT, STEPS = 0.01, 40


class WholeStepsFail(Integrator):
    """Newton 'fails' at once in every attempt at a whole step of ``solver.dt`` from step ``clean`` on
    (``always``: in every attempt of any size)."""

    def __init__(self, system, clean: int = 0, always: bool = False):
        self.clean, self.always, self.injected = clean, always, 0
        super().__init__(system)

    def _attempt(self):
        whole = self._dt == self.solver.dt and self.ts.getStepNumber() >= self.clean
        if whole or self.always:
            self.injected += 1
            return "Newton did not converge (injected)", True
        return super()._attempt()


def arm(method: str, dt: float = DT, **solver):
    scene = loaded_arm(dt, STEPS * DT, method=method)
    scene.solver = dataclasses.replace(scene.solver, newton_tol=1e-12, snes_rtol=1e-12, snes_atol=1e-300,
                                       snes_stol=0.0, **solver)
    return scene


def state(integrator: Integrator) -> np.ndarray:
    return integrator.ts.getSolution().getArray().copy()


def half_step_reference(method: str) -> list[np.ndarray]:
    """The states after each whole step of a run with half steps and no halving: midpoint all at
    dt / 2; alpha its first step at dt (never halved), then dt / 2 (continued by resume, with a new
    Jacobian at its first iteration)."""
    fine = Integrator(build_system(arm(method, DT / 2), MPI.COMM_WORLD, method == "midpoint"))
    states = []
    try:
        if method == "alpha":
            coarse = Integrator(build_system(arm(method), MPI.COMM_WORLD, False))
            try:
                coarse.step()
                states.append(state(coarse))
                c = coarse.continuation()
                fine.resume(c["time"], 1, 0, c["jacobian_time"], c["jacobian_shift"], c["vectors"])
            finally:
                coarse.destroy()
        while len(states) < STEPS:
            fine.step()
            fine.step()
            states.append(state(fine))
        return states
    finally:
        fine.destroy()


def scaled(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a - b).max() / np.abs(b).max())


@pytest.mark.parametrize("method", ["midpoint", "alpha"])
def test_failing_whole_steps_are_taken_as_half_steps(method):
    """Every attempt at a whole step fails: each one is halved, the next STEP_HALVING_HOLD steps are
    made of half steps at once, then a whole step is tried again (and fails again), so there is one
    halving per 1 + HOLD steps and the run is the half-step run: the same states (measured <= 1.2e-11
    of the state's largest entry over 40 steps, both methods: Newton's residual to 1e-12 and the lag's
    other phase after a change of size, where a new Jacobian is made; tolerance 1e-10). Mutations
    checked: the whole step's dt in the half steps' stage rates (alpha) fails the run at t = 0.01 s;
    the midpoint forms' dt constant not set differs by 0.096; the sum of the parts as the time (not the
    whole steps' sum) fails the exact time check."""
    clean = 1 if method == "alpha" else 0
    hold = integrate_module.STEP_HALVING_HOLD
    states = half_step_reference(method)
    integrator = WholeStepsFail(build_system(arm(method), MPI.COMM_WORLD, method == "midpoint"), clean=clean)
    try:
        worst, time = 0.0, 0.0
        for k in range(STEPS):
            time += DT  # PETSc's sum of whole steps: the time of the unhalved run, to the bit
            assert integrator.step() == time == integrator.ts.getTime()
            assert integrator.ts.getStepNumber() == k + 1
            worst = max(worst, scaled(state(integrator), states[k]))
        expected = len(range(clean, STEPS, hold + 1))  # halved at clean, clean + hold + 1, ...
        assert integrator.step_halvings == integrator.injected == expected
        assert worst < 1e-10, worst
    finally:
        integrator.destroy()


def test_a_run_continued_inside_a_stretch_of_half_steps_continues_exactly():
    """continuation() in the middle of the half steps that follow a halving (level 1, its wait) and
    resume() in a new Integrator: the rest of the run equals the uninterrupted one exactly."""
    scene = arm("alpha")
    uninterrupted = WholeStepsFail(build_system(scene, MPI.COMM_WORLD, False), clean=1)
    resumed = WholeStepsFail(build_system(scene, MPI.COMM_WORLD, False), clean=1)
    try:
        for _ in range(6):
            uninterrupted.step()
        c = uninterrupted.continuation()
        assert c["halving_level"] == 1 and 0 < c["halving_wait"] < integrate_module.STEP_HALVING_HOLD
        resumed.resume(vectors=c["vectors"], **scalars(c))
        for _ in range(20):  # past the end of the stretch and the next halving
            assert resumed.step() == uninterrupted.step()
            assert np.array_equal(state(resumed), state(uninterrupted))
        assert resumed.step_halvings == 1 and uninterrupted.step_halvings == 2
    finally:
        uninterrupted.destroy()
        resumed.destroy()


def test_a_step_that_fails_at_every_size_names_the_halvings():
    """Failing at any size: halved solver.max_step_halvings times (2 halvings per level: the first
    half of each level fails again), then the SolverError says where, at which size, and the limit."""
    integrator = WholeStepsFail(build_system(arm("midpoint", max_step_halvings=2), MPI.COMM_WORLD, True), always=True)
    try:
        with pytest.raises(SolverError) as e:
            integrator.step()
        assert str(e.value) == ("step at t = 0 s failed (in its part of dt / 4 = 0.0025 s from t = 0 s; "
                                "solver.max_step_halvings = 2): Newton did not converge (injected)")
        assert integrator.step_halvings == 2 and integrator.injected == 3
    finally:
        integrator.destroy()


def test_no_halving_with_max_step_halvings_zero():
    integrator = WholeStepsFail(build_system(arm("midpoint", max_step_halvings=0), MPI.COMM_WORLD, True))
    try:
        with pytest.raises(SolverError) as e:
            integrator.step()
        assert str(e.value) == "step at t = 0 s failed: Newton did not converge (injected)"
        assert integrator.step_halvings == 0
    finally:
        integrator.destroy()


class HalvedRun(WholeStepsFail):
    """simulate()'s Integrator: whole steps fail from step 1 on; ``STOP``: Ctrl-C after that many steps."""

    STOP: int | None = None

    def __init__(self, system):
        super().__init__(system, clean=1)

    def step(self) -> float:
        if self.ts.getStepNumber() == self.STOP:
            raise KeyboardInterrupt
        return super().step()


def test_simulate_records_the_halvings_and_a_resumed_run_goes_on_halving_alike(tmp_path, monkeypatch):
    """The halvings are in the cost (``cost_step_halvings``); a run interrupted inside a stretch of half
    steps and resumed from its checkpoint (step 10: level 1, 8 steps to wait) gives the uninterrupted
    run's channels (measured: the same numbers, difference 0; tolerance 1e-12) and the same cost counts."""
    from tests.test_output_safety import TIME_CHANNELS

    def scene():
        return arm("alpha")

    monkeypatch.setattr(simulate_module, "Integrator", HalvedRun)
    full = simulate(scene(), tmp_path / "full.npz", progress=False)
    assert int(full["cost_step_halvings"]) == 3 and int(np.load(tmp_path / "full.npz")["cost_step_halvings"]) == 3
    out = tmp_path / "arm.npz"
    monkeypatch.setattr(HalvedRun, "STOP", 13)
    with pytest.raises(KeyboardInterrupt):
        simulate(scene(), out, progress=False, checkpoint_every=5 * DT)
    checkpoint = np.load(checkpoint_path(out))
    assert int(checkpoint["step"]) == 10 and int(checkpoint["halving_level"]) == 1
    assert int(checkpoint["halving_wait"]) == integrate_module.STEP_HALVING_HOLD - 8
    monkeypatch.setattr(HalvedRun, "STOP", None)
    resumed = simulate(scene(), out, progress=False, resume=checkpoint_path(out))
    difference = max(float(np.abs(resumed[key] - full[key]).max() / max(np.abs(full[key]).max(), 1e-300))
                     for key in TIME_CHANNELS if key in full)
    assert difference <= 1e-12, difference
    assert int(resumed["cost_step_halvings"]) == 3  # 1 before the checkpoint, 2 after it


def test_the_command_line_prints_the_halvings_with_the_cost(tmp_path, capsys, monkeypatch):
    from tests.test_cost_records import one_bar

    monkeypatch.setattr(simulate_module, "Integrator", HalvedRun)
    out = tmp_path / "r.npz"
    assert cli.main(["run", str(one_bar(tmp_path)), "-o", str(out), "--no-progress"]) == 0
    (line,) = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("dolfmb: cost:")]
    assert line.endswith(" residual evaluations, 1 step halving"), line  # 10 steps: halved at step 1
    assert int(np.load(out)["cost_step_halvings"]) == 1


@pytest.mark.mpi
def test_halved_run_under_mpirun_equals_serial(tmp_path):
    """The halved run of simulate (whole steps fail from step 1 on: 3 halvings in 40 steps) under
    mpirun -n 2 gives the serial channels to 1e-10 with the same halvings: the decisions to halve are
    the same on every rank (SNES's reasons are global). Measured: 4.1e-12 of a channel's scale (Newton
    iterations 827 and 826: the tight tolerances meet round-off at a different iterate)."""
    from test_bodysystem import assert_channels_equal, serial_and_parallel_runs

    script = tmp_path / "run.py"
    script.write_text(f"import sys\nsys.path.insert(0, {str(ROOT)!r})\n"
                      "import dolfmb.simulate as simulate_module\n"
                      "from tests.test_step_halving import HalvedRun, arm\n"
                      "simulate_module.Integrator = HalvedRun\n"
                      "simulate_module.simulate(arm('alpha'), sys.argv[1], progress=False)\n")
    serial, parallel = serial_and_parallel_runs(script, tmp_path)
    assert int(serial["cost_step_halvings"]) == int(parallel["cost_step_halvings"]) == 3
    assert_channels_equal(serial, parallel, 1e-10)


def test_a_singular_newton_matrix_is_not_halved():
    """A zero pivot (no rotatory inertia, PETSc's LU forced: tests/test_schur.py) stops the first step of
    the midpoint rule, which could be halved, at once: a shorter step has the same singular matrix."""
    from petsc4py import PETSc

    from dolfmb.bodysystem import BodySystem
    from tests.test_schur import without_rotatory_inertia

    scene = without_rotatory_inertia()
    scene.solver.method = "midpoint"
    options = PETSc.Options()
    options.setValue("dolfmb_pc_factor_mat_solver_type", "petsc")
    try:
        integrator = Integrator(BodySystem(scene, MPI.COMM_WORLD, conservative=True))
    finally:
        options.delValue("dolfmb_pc_factor_mat_solver_type")
    try:
        with pytest.raises(SolverError, match=r"^step at t = 0 s failed: Newton's linear solve failed"):
            integrator.step()
        assert integrator.step_halvings == 0
    finally:
        integrator.destroy()


@pytest.mark.parametrize("value, message", [
    (-1, "must be an integer >= 0 (halvings)"),
    (1.5, "must be an integer >= 0 (halvings)"),
    (True, "must be an integer >= 0 (halvings)"),
    (21, "must be <= 20 (steps down to dt / 2^20, a millionth of dt)"),
])
def test_max_step_halvings_is_checked(value, message):
    with pytest.raises(SceneError) as e:
        Solver(max_step_halvings=value)
    assert "max_step_halvings" in str(e.value) and message in str(e.value) and repr(value) in str(e.value)


@pytest.mark.slow
def test_the_fifty_body_chain_runs_past_the_step_that_failed():
    """The 50 tubes x 20 P2 cells of benchmarks/step_cost.py (generalized-alpha, dt = 1 ms): without
    halving the step from t = 0.094 s fails (DIVERGED_DTOL in the retry with a fresh Jacobian in every
    iteration); with it the run goes on past t = 0.1 s with at least one halving, its kinetic plus strain
    energy conserved as in the steps before (1277.080 J: measured 4e-7 relative at t = 0.1 s and up to
    t = 0.44 s within 3e-7; tolerance 1e-5: generalized-alpha's numerical damping of the unresolved
    modes). ~2 minutes."""
    from benchmarks.step_cost import chain_scene

    scene = chain_scene(50, 20, 2, t_end=0.1)
    system = build_system(scene, MPI.COMM_WORLD, False)
    integrator = Integrator(system)
    outputs = system.outputs()
    try:
        start = sum(outputs.energies())
        for _ in range(100):
            integrator.step()
        assert integrator.step_halvings >= 1
        assert abs(sum(outputs.energies()) - start) <= 1e-5 * start
    finally:
        integrator.destroy()
