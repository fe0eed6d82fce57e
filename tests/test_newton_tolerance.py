"""Newton's physically scaled update test, ``solver.newton_tol`` (issue 8, item 4).

Newton stops when its last update changed no displacement by more than
``newton_tol`` times the scene's reference length, no rotation by more than
``newton_tol`` rad and no rate by more than these over the run's length
(:func:`dolfmb.integrate.update_scales`); PETSc's residual and step tests
stay. A rate error is a kick whose effect grows until the end of the run, so
the rates are measured against t_end, not dt: with rates over dt the stiff
chain of ``tests/scenes.py`` (4000 steps) let 2.1e-5 rad through at
newton_tol = 1e-9, eight times its rigid-limit error.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scenes
from dolfmb.bodysystem import BodySystem
from dolfmb.integrate import Integrator, reference_length, update_scales
from dolfmb.scene import Model, SceneError, Solver
from dolfmb.simulate import simulate
from dolfmb.system import System


def test_update_scales_are_the_length_for_displacements_and_one_for_rotations():
    """Free base, spherical and universal hinges, axial field: every kind of unknown."""
    scene = scenes.free_chain(2e-3, 0.5)
    scene.bodies[1] = dataclasses.replace(scene.bodies[1], length=2.5)
    scene.model = Model(axial=True)
    system = BodySystem(scene, conservative=False)
    L, T = reference_length(scene), scene.solver.t_end
    assert L == 2.5
    fq, fw, gq, gw = update_scales(system)
    nf = system.bm.n_fields
    assert nf == 6
    per_component = fq.reshape(-1, nf)
    for k, name in enumerate(("u_y", "u_z", "psi_x", "psi_y", "psi_z", "u_x")):
        assert np.all(per_component[:, k] == (L if name.startswith("u") else 1.0)), name
    assert np.array_equal(fw, fq / T)
    lay = system.layout
    base = lay.get("base")
    assert np.all(gq[base.q][:3] == L) and np.all(gq[base.q][3:] == 1.0)  # position, Euler parameters
    assert np.all(gw[base.w][:3] == L / T) and np.all(gw[base.w][3:] == 1.0 / T)
    for name in ("joint2", "joint3"):  # spherical (Euler parameters), universal (angles)
        assert np.all(gq[lay.get(name).q] == 1.0) and np.all(gw[lay.get(name).w] == 1.0 / T)
    tip = lay.get("tip1")
    expected = np.array([L if c in (0, 1, 5) else 1.0 for c in tip.components])
    assert np.array_equal(gq[tip.q], expected) and np.array_equal(gw[tip.w], expected / T)


def _run(scene, **solver):
    scene = dataclasses.replace(scene, solver=dataclasses.replace(scene.solver, **solver))
    return simulate(scene, progress=False)


# a start from rest: over the first steps the energy scale is near zero (the balance check warns)
@pytest.mark.filterwarnings("ignore::dolfmb.simulate.AccuracyWarning")
@pytest.mark.parametrize("method", ["alpha", "midpoint"])
def test_the_run_stays_within_newton_tol_of_a_tight_solve(method):
    """Two flexible links under hinge torques and a distributed load (E = 5e8 Pa), 100 steps of
    1 ms: newton_tol = 1e-7 against a solve to 1e-12. Each step leaves an error below newton_tol (a
    rate error below newton_tol L / t_end moves a point by less than newton_tol L by the end), so
    the run stays within steps x newton_tol; the errors measured are far below: hinge angles 2.5e-10
    (alpha) and 7.3e-10 rad (midpoint) apart, tip deflections 1.6e-10 and 4.8e-10 m, with 5.94 and
    5.67 Newton iterations per step against 7.03 and 6.78."""
    tol, steps = 1e-7, 100
    scene = scenes.loaded_arm(1e-3, steps * 1e-3, method)
    tight = _run(scene, newton_tol=1e-12)
    loose = _run(scene, newton_tol=tol)
    L = reference_length(scene)
    angles = np.max(np.abs(loose["joint_angles"] - tight["joint_angles"]))
    tips = np.max(np.abs(loose["tip_u"] - tight["tip_u"]))
    iterations = [float(r["cost_newton_iterations"] / r["cost_steps"]) for r in (loose, tight)]
    print(f"{method}: its/step {iterations[0]:.2f} vs {iterations[1]:.2f}; angles {angles:.2e} rad, tips {tips:.2e} m")
    assert angles < steps * tol and tips < steps * tol * L
    assert iterations[0] < iterations[1]  # the test is what stopped Newton


def test_rate_errors_do_not_add_up_on_the_stiff_chain():
    """Three very stiff bars (E = 1e14 Pa) under hinge torques, 500 steps of 0.5 ms: the default
    newton_tol (1e-9) against newton_tol = 0 (PETSc's tests alone). Rate errors are kicks that
    move the hinges until the end, so the rates are measured against t_end; the two runs' hinge
    angles then agree (measured: identical, PETSc's tests stop Newton first on this scene). With the
    rates over dt, as first written, they differed by 2.1e-8 rad, growing with the steps (2.1e-5 rad
    over 4000 steps, eight times the chain's rigid-limit error)."""
    scene = scenes.stiff_chain(5e-4, 0.25)
    default = _run(scene)
    assert default["cost_steps"] == 500 and scene.solver.newton_tol == 1e-9
    off = _run(scene, newton_tol=0.0)
    difference = np.max(np.abs(default["joint_angles"] - off["joint_angles"]))
    print(f"angles {difference:.2e} rad")
    assert difference < 1e-9


def test_newton_tol_is_checked():
    with pytest.raises(SceneError, match=r"newton_tol = -1e-08: must be a number >= 0"):
        Solver(newton_tol=-1e-8)


class _PassCounting(Integrator):
    """The Integrator, counting the updates that passed the scaled test before their residual."""

    def __init__(self, system):
        self.passed = 0
        super().__init__(system)

    def _update_precheck(self, X, Y):
        super()._update_precheck(X, Y)
        self.passed += self._converged_by_update


class _EveryResidual(Integrator):
    """The Integrator without the pre-check's skip: the residual after every update is evaluated (the
    pre-check's tip correction, dolfmb.integrate.TIP_CORRECTION_RATIO, still runs)."""

    def _update_precheck(self, X, Y):
        super()._update_precheck(X, Y)
        self._precheck_norm = None  # no skip: the convergence test computes the norm itself


@pytest.mark.parametrize("system_kind,method", [("body-local", "alpha"), ("body-local", "midpoint"),
                                                ("whole-chain", "alpha")])
def test_no_residual_is_evaluated_after_an_update_that_passes_the_test(system_kind, method):
    """Two flexible links under hinge torques and a distributed load, 60 steps of 1 ms: when an update
    passes the scaled test Newton stops after it whatever the residual there, so that residual is
    not evaluated (Integrator._update_precheck). Against the same run evaluating every residual: the
    same iterates (states bit for bit, the same Newton iterations), the stage the step hook sees
    (state and rates, where the joint loads are evaluated) bit for bit, and exactly one residual
    evaluation fewer per step the test ended (measured: 43 to 48 of the 60 steps)."""
    scene = scenes.loaded_arm(1e-3, 0.06, method)
    if system_kind == "whole-chain":  # its forms have the paper's tip frames only
        scene = dataclasses.replace(scene, model=dataclasses.replace(scene.model, tip_frames="paper"))
    runs = []
    for integrator_class in (_PassCounting, _EveryResidual):
        system_class = BodySystem if system_kind == "body-local" else System
        system = system_class(scene, conservative=method == "midpoint")
        integrator = integrator_class(system)
        stages = []
        functions = system.u.state + system.u.rates
        integrator.stage_hook = lambda t: stages.append(np.concatenate([f.x.array for f in functions]))
        for _ in range(60):
            integrator.step()
        runs.append((integrator.x.getArray().copy(), integrator.newton_iterations_total,
                     integrator.residual_evaluations, np.array(stages), getattr(integrator, "passed", None)))
        integrator.destroy()
    (state, newton, residuals, stages, passed), (state_ref, newton_ref, residuals_ref, stages_ref, _) = runs
    print(f"{system_kind} {method}: {passed} of 60 steps ended by the update test; residuals {residuals} vs "
          f"{residuals_ref}, Newton iterations {newton}")
    assert np.array_equal(state, state_ref) and newton == newton_ref
    assert np.array_equal(stages, stages_ref)
    assert residuals == residuals_ref - passed and passed >= 30
