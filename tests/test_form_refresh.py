"""The form refresh of the lagged Newton iteration (:data:`dolfmb.integrate.FORM_REFRESH_RATIO`).

On the LU of the body-local system, a Newton iteration whose update shrank slowly first assembles
the Newton matrix again from the body forms' factors at the current iterate and the chain's factors
(the complex-step sweeps of the port data and the global rows by the resultants) of the lagged
Jacobian: :meth:`dolfmb.bodysystem.BodySystem.jacobian_parts` with ``chain_of``. These tests check
that matrix against an independent assembly, why it pays where the body forms go stale (geometric
stiffening), that runs with it give the same solution in fewer iterations, and that it backs off
where it does not pay. ``tests/test_restart.py`` checks that a checkpoint resumes it exactly.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scenes
from mpi4py import MPI

import dolfmb.integrate as integrate
from dolfmb.bodysystem import BodySystem
from dolfmb.integrate import Integrator
from dolfmb.simulate import build_system


def dense(matrix) -> np.ndarray:
    import scipy.sparse

    indptr, indices, values = matrix.getValuesCSR()
    return scipy.sparse.csr_matrix((values, indices, indptr), shape=matrix.getSize()).toarray()


def states(steps: tuple[int, ...]):
    """The stiffened arm (generalized-alpha, dt = 5 ms) after each of ``steps`` steps: (state,
    generalized-alpha's rate), and its system."""
    system = build_system(scenes.stiffened_arm(5e-3, 0.5), MPI.COMM_WORLD, False)
    assert isinstance(system, BodySystem)
    integrator = Integrator(system)
    out = []
    for _ in range(max(steps)):
        integrator.step()
        if integrator.ts.getStepNumber() in steps:
            out.append((integrator.x.copy(), integrator._rate.copy()))
    return system, integrator, out


SHIFT = 2.0 / 5e-3


def test_a_form_refresh_is_the_jacobian_with_the_chain_factors_of_the_lagged_one(monkeypatch):
    """At a state b, after a Jacobian at a state a four steps before: the refresh's matrix equals the
    whole Jacobian at b assembled with the chain's factors of a put in place of its own
    (``port_derivatives`` and ``resultant_rows`` returning a's values), to round-off, whether the port
    data at b come from a residual there or are made anew; at a itself it is a's Jacobian. Measured:
    0 (the same numbers in the same order). Mutation checked: the port data on the cells reused
    whatever the state fails at a (1e6 apart)."""
    system, integrator, ((Ya, Va), (Yb, Vb)) = states((20, 24))
    try:
        kept = {}
        for name in ("port_derivatives", "resultant_rows"):
            original = getattr(BodySystem, name)

            def capture(self, *args, _name=name, _original=original, **kwargs):
                kept[_name] = _original(self, *args, **kwargs)
                return kept[_name]

            monkeypatch.setattr(BodySystem, name, capture)
        M = system.create_matrix()
        system.load(Ya, Va)
        parts_a = system.assemble_jacobian(SHIFT, M)
        Ja = dense(M)
        for name in ("port_derivatives", "resultant_rows"):
            monkeypatch.setattr(BodySystem, name, lambda self, *args, _name=name, **kwargs: kept[_name])
        system.load(Yb, Vb)
        system.assemble_jacobian(SHIFT, M)
        expected = dense(M)
        monkeypatch.undo()
        scale = np.abs(expected).max()
        system.load(Yb, Vb)  # a fresh load: the port data are those of the last assembly at b
        system.assemble_jacobian(SHIFT, M, chain_of=parts_a)
        assert np.abs(dense(M) - expected).max() <= 1e-14 * scale
        system.assemble_residual(Yb, integrator.F)  # the port data from a residual at b
        system.assemble_jacobian(SHIFT, M, chain_of=parts_a)
        assert np.abs(dense(M) - expected).max() <= 1e-14 * scale
        system.load(Ya, Va)
        system.assemble_jacobian(SHIFT, M, chain_of=parts_a)
        assert np.abs(dense(M) - Ja).max() <= 1e-14 * np.abs(Ja).max()
        assert np.abs(expected - Ja).max() > 1e-6 * scale  # the two states' forms differ
        M.destroy()
    finally:
        integrator.destroy()


def test_a_form_refresh_takes_out_the_staleness_of_geometric_stiffening():
    """The stiffened arm's Newton matrix one step apart (steps 40 and 41 of 5 ms): the spectral
    radius of J_a^-1 J_b - I, by which the lagged iteration contracts, against that of the refreshed
    matrix (a's chain factors, b's forms). Measured: 0.22 lagged, 0.011 refreshed."""
    system, integrator, ((Ya, Va), (Yb, Vb)) = states((40, 41))
    try:
        M = system.create_matrix()
        system.load(Ya, Va)
        parts_a = system.assemble_jacobian(SHIFT, M)
        Ja = dense(M)
        system.load(Yb, Vb)
        system.assemble_jacobian(SHIFT, M)
        Jb = dense(M)
        system.assemble_jacobian(SHIFT, M, chain_of=parts_a)
        refreshed = dense(M)
        M.destroy()
    finally:
        integrator.destroy()

    def radius(J):
        return float(np.abs(np.linalg.eigvals(np.linalg.solve(J, Jb) - np.eye(Jb.shape[0]))).max())

    lagged, fresh = radius(Ja), radius(refreshed)
    print(f"radius of J^-1 J_b - I: lagged {lagged:.3g}, refreshed {fresh:.3g}")
    assert lagged > 0.1 and fresh < 0.02


def run(scene, refresh: bool, monkeypatch) -> dict:
    """A run through an Integrator: the final state in Newton's update scales, iterations, refreshes."""
    with monkeypatch.context() as patch:
        if not refresh:
            patch.setattr(integrate, "FORM_REFRESH_RATIO", math.inf)
        integrator = Integrator(build_system(scene, MPI.COMM_WORLD, scene.solver.method == "midpoint"))
        try:
            for _ in range(integrator.n_steps):
                integrator.step()
            return {"state": integrator.x.getArray() * integrator._update_weights.getArray(),
                    "newton": integrator.newton_iterations_total, "refreshes": integrator.form_refreshes,
                    "steps": integrator.n_steps}
        finally:
            integrator.destroy()


def test_form_refresh_same_solution_fewer_newton_iterations(monkeypatch):
    """The stiffened arm over 0.3 s (60 steps of 5 ms): with the form refresh Newton takes far fewer
    iterations to the same solution. Both runs solve the same equations to Newton's tolerance
    (newton_tol 1e-9 of each unknown's update scale), so their states agree to that over the run, not
    to round-off. Measured: 719 -> 401 iterations with 49 refreshes; largest state difference 1.4e-9
    update scales; tolerance 6e-8 (60 steps x the Newton tolerance)."""
    scene = scenes.stiffened_arm(5e-3, 0.3)
    off, on = run(scene, False, monkeypatch), run(scene, True, monkeypatch)
    difference = float(np.abs(on["state"] - off["state"]).max())
    print(f"Newton iterations {off['newton']} -> {on['newton']}, {on['refreshes']} refreshes, "
          f"state difference {difference:.2g} update scales")
    assert off["refreshes"] == 0 and on["refreshes"] > 0
    assert on["newton"] <= 0.7 * off["newton"]
    assert difference <= on["steps"] * scene.solver.newton_tol


@pytest.mark.parametrize("name", ["loaded_arm", "free_chain"])
def test_form_refresh_backs_off_where_it_does_not_pay(name, monkeypatch):
    """Where the lagged matrix goes stale in the chain, not in the body forms (no geometric
    stiffening), a refresh moves Newton's update little: each one that did not pay keeps the next
    1, 2, 4, ... steps from refreshing (FORM_REFRESH_BACKOFF), so over 100 steps of 1 ms there are
    few, and the iterations are those of the run without them. Measured: 10 and 7 refreshes,
    6.49 and 9.62 iterations per step (9.82 without: free_chain). With the verdict always "paid"
    (every step starts with a refresh): 193 and 304 refreshes for 6.39 and 9.33 iterations per step."""
    make, method = {"loaded_arm": (scenes.loaded_arm, "alpha"), "free_chain": (scenes.free_chain, "midpoint")}[name]
    scene = make(1e-3, 0.1, method)
    off, on = run(scene, False, monkeypatch), run(scene, True, monkeypatch)
    print(f"{name}: {on['refreshes']} refreshes; iterations {off['newton']} -> {on['newton']}")
    assert 0 < on["refreshes"] <= 15
    assert on["newton"] <= off["newton"]


@pytest.mark.mpi
def test_form_refreshes_under_mpirun_give_the_serial_solution(tmp_path):
    """The stiffened arm (50 steps of 5 ms) under mpirun -n 2 (MUMPS; each rank assembles its FE rows
    of the refreshed matrix, the probe solve with the lagged factors is parallel) against mpirun -n 1.
    MUMPS on 2 ranks is not reproducible bit for bit from run to run (1 run in 8 of this scene differs
    at round-off, with the code before the form refresh too), and a refresh's verdict or the lag's
    phase can then flip: the runs take the serial iteration path or another one, and agree to
    Newton's tolerance. Measured over 16 runs: 14 on the serial path (332 iterations, channels
    1.9e-11 of their scale apart), 2 on another (338, 6.2e-9); tolerance 5e-8 (50 steps x newton_tol)
    and 5 % of the iterations."""
    from test_bodysystem import assert_channels_equal, scene_runs_serial_and_parallel

    serial, parallel = scene_runs_serial_and_parallel("stiffened_arm(5e-3, 0.25)", tmp_path)
    iterations = int(serial["cost_newton_iterations"]), int(parallel["cost_newton_iterations"])
    print(f"Newton iterations serial {iterations[0]}, on 2 ranks {iterations[1]}")
    assert abs(iterations[1] - iterations[0]) <= 0.05 * iterations[0]
    assert_channels_equal(serial, parallel, 50 * scenes.stiffened_arm(5e-3, 0.25).solver.newton_tol)
