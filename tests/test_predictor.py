"""Newton's starting point of a step, ``solver.predictor`` (issue 8, item 4).

With ``"extrapolate"`` (the default) Newton starts a step from the polynomial through the states at
the end of the last steps of the same size (:data:`dolfmb.integrate.PREDICTOR_STATES`), with
``"none"`` from the state at the step's start. Both solve the same equations to Newton's tolerance,
so their runs differ by what that tolerance lets through, not by round-off: these tests compare
both with a tight solve, check the extrapolation itself exactly, and check what the predictor keeps
(the resumed runs of ``tests/test_restart.py`` and ``tests/test_step_halving.py`` check that a
checkpoint carries its states: they equal the uninterrupted runs to round-off).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import scenes
from dolfmb.integrate import Integrator, reference_length
from dolfmb.scene import SceneError, Solver, load_scene
from dolfmb.simulate import build_system, simulate
from mpi4py import MPI


def _run(scene, **solver):
    scene = dataclasses.replace(scene, solver=dataclasses.replace(scene.solver, **solver))
    return simulate(scene, progress=False)


def _stays_near(run, tight, scene) -> tuple[float, float]:
    """Hinge angle (rad) and tip deflection (m) differences, within steps x newton_tol (and x L)."""
    steps, L, tol = int(run["cost_steps"]), reference_length(scene), scene.solver.newton_tol
    angles = float(np.max(np.abs(run["joint_angles"] - tight["joint_angles"]))) if run["joint_angles"].size else 0.0
    tips = float(np.max(np.abs(run["tip_u"] - tight["tip_u"])))
    assert angles < steps * tol and tips < steps * tol * L
    return angles, tips


# a start from rest: over the first steps the energy scale is near zero (the balance check warns)
@pytest.mark.filterwarnings("ignore::dolfmb.simulate.AccuracyWarning")
@pytest.mark.parametrize("method", ["alpha", "midpoint"])
def test_either_start_gives_the_solution_to_newton_tol(method):
    """The two flexible links of ``tests/scenes.py`` under hinge torques and a distributed load, 100
    steps of 1 ms, at the default newton_tol = 1e-9 with either predictor, against a solve to 1e-12
    from the step's start: both runs stay within steps x newton_tol of it (the bound of
    ``tests/test_newton_tolerance.py``). Measured: hinge angles 3.7e-12 (alpha) and 7.8e-12 rad
    (midpoint) from the tight run with the predictor, 2.3e-12 and 7.9e-12 without; tip deflections
    2.5e-12 and 5.2e-12 m, 1.5e-12 and 3.1e-12 m; 6.49 and 6.42 Newton iterations per step against
    6.75 and 6.42 (the predictor saves little on this scene; the spin-up below is one where it saves
    more)."""
    scene = scenes.loaded_arm(1e-3, 0.1, method)
    tight = _run(scene, newton_tol=1e-12, predictor="none")
    for predictor in ("extrapolate", "none"):
        angles, tips = _stays_near(_run(scene, predictor=predictor), tight, scene)
        print(f"{method}, {predictor}: angles {angles:.2e} rad, tips {tips:.2e} m")


def test_the_extrapolated_start_takes_fewer_iterations_on_the_spin_up():
    """``demos/spinup.toml`` (Kane, Ryan & Banerjee's spin-up, 4 P2 cells, dt = 20 ms,
    generalized-alpha) over the first 4 s of the ramp: 5.21 instead of 6.80 Newton iterations per
    step (measured), the tip deflection 2.9e-11 m (7.5e-12 m without the predictor) from a tight
    solve, within steps x newton_tol x L = 2e-6 m."""
    scene = load_scene(Path(__file__).parents[1] / "demos" / "spinup.toml")
    scene.solver = dataclasses.replace(scene.solver, t_end=4.0)
    tight = _run(scene, newton_tol=1e-12, predictor="none")
    iterations = {}
    for predictor in ("extrapolate", "none"):
        run = _run(scene, predictor=predictor)
        _stays_near(run, tight, scene)
        iterations[predictor] = float(run["cost_newton_iterations"] / run["cost_steps"])
    print(f"spin-up: {iterations['extrapolate']:.2f} vs {iterations['none']:.2f} Newton iterations per step")
    assert iterations["extrapolate"] < 0.85 * iterations["none"]


@pytest.mark.parametrize("method", ["alpha", "midpoint"])
def test_the_initial_guess_is_the_polynomial_through_the_last_states(method):
    """:meth:`Integrator._initial_guess` with 0, 1 and 2 earlier states: X_0 as given, 2 X_0 - X_-1,
    3 X_0 - 3 X_-1 + X_-2 at the step's end (generalized-alpha) or half-way there (the midpoint
    rule's stage), to round-off."""
    scene = scenes.loaded_arm(1e-3, 1e-2, method)
    integrator = Integrator(build_system(scene, MPI.COMM_WORLD, method == "midpoint"))
    try:
        rng = np.random.default_rng(7)
        start, minus_1, minus_2, given = (rng.standard_normal(integrator.x.getLocalSize()) for _ in range(4))
        integrator._saved.setArray(start)
        integrator._previous[0].setArray(minus_1)
        integrator._previous[1].setArray(minus_2)
        x = integrator.x.duplicate()
        for n, end in ((1, 2 * start - minus_1), (2, 3 * start - 3 * minus_1 + minus_2)):
            integrator._n_previous = n
            x.setArray(given)
            integrator._initial_guess(integrator.ts.getSNES(), x)
            expected = end if method == "alpha" else 0.5 * (start + end)
            assert np.allclose(x.getArray(), expected, rtol=0.0, atol=1e-14 * np.abs(expected).max()), n
        integrator._n_previous = 0
        x.setArray(given)
        integrator._initial_guess(integrator.ts.getSNES(), x)
        assert np.array_equal(x.getArray(), given)  # as TS gave it: X_0
        x.destroy()
    finally:
        integrator.destroy()


def test_the_predictor_keeps_the_states_of_the_current_step_size():
    """The earlier states are those of accepted steps of the current size: one more per step up to
    PREDICTOR_STATES - 1, none after a change of the step size (a step halving), none with
    ``predictor = "none"``; a continuation carries those it holds."""
    scene = scenes.loaded_arm(1e-3, 1e-2, "alpha")
    integrator = Integrator(build_system(scene, MPI.COMM_WORLD, False))
    try:
        held = []
        for _ in range(4):
            before = integrator.ts.getSolution().getArray().copy()
            integrator.step()
            held.append(integrator._n_previous)
        assert held == [1, 2, 2, 2]
        assert np.array_equal(integrator._previous[0].getArray(), before)  # the last step's start
        assert set(integrator.continuation()["vectors"]) >= {"previous_state", "previous_state_2"}
        integrator._set_step_size(scene.solver.dt / 2)
        assert integrator._n_previous == 0
        assert not {"previous_state", "previous_state_2"} & set(integrator.continuation()["vectors"])
    finally:
        integrator.destroy()
    off = dataclasses.replace(scene, solver=dataclasses.replace(scene.solver, predictor="none"))
    integrator = Integrator(build_system(off, MPI.COMM_WORLD, False))
    try:
        integrator.step()
        assert integrator._previous == [] and integrator._n_previous == 0
    finally:
        integrator.destroy()


def test_a_bad_predictor_is_refused_naming_the_choices():
    with pytest.raises(SceneError) as info:
        Solver(predictor="quadratic")
    message = str(info.value)
    assert "predictor" in message and "quadratic" in message and "extrapolate" in message and "none" in message
