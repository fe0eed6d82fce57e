"""Newton's linear solve by the Schur complement of the globals (:mod:`dolfmb.schur`) against the LU of
the assembled Jacobian.

Both solve ``J x = b`` with the same ``J``: the LU from the assembled matrix (its dense borders
included), the Schur complement from the Jacobian's factors (:class:`dolfmb.bodysystem.JacobianParts`)
and its FE block. At random states and right-hand sides, for every scene kind, the Schur solution's
backward error ``|J x - b| / (|J| |x| + |b|)`` (max norms) must be at round-off, as the LU's is; the
Jacobians are ill-conditioned (entries from 1e-15 to 1e7), so the two solutions themselves agree only to
round-off times the condition. A run takes the same Newton iterations with either solve and ends on
the same state to Newton's tolerance.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import dolfmb  # noqa: F401  (loads the wheel's PETSc before dolfinx)
from petsc4py import PETSc

from dolfmb.bodysystem import BodySystem
from dolfmb.integrate import SCHUR_FROM, Integrator, SolverError, linear_solver
from dolfmb.scene import SceneError, Solver
from dolfmb.schur import SchurComplement
from dolfmb.system import System

import scenes
from test_bodysystem import random_body_local, tube_chain_run
from test_chain import mixed_chain

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from benchmarks.step_cost import chain_scene  # noqa: E402


def without_rotatory_inertia():
    """The four-link arm without rotatory inertia (alpha): the rate rows of the massless section
    rotations have no diagonal, and the FE block's LU must pivot (MUMPS)."""
    scene = scenes.four_link_arm(1e-3, 0.01)
    scene.model.rotatory_inertia = False
    scene.solver.rho_inf = 0.5
    return scene


CASES = {  # scene, midpoint?
    "free_chain": (lambda: scenes.free_chain(1e-3, 0.01), True),
    "loaded_arm_all_terms": (lambda: scenes.loaded_arm_all_terms(1e-3, 0.01), True),
    "hub": (lambda: scenes.hub_with_appendage(1e-3, 0.01), True),
    "stiff_chain": (lambda: scenes.stiff_chain(1e-3, 0.01), False),
    "mixed": (mixed_chain, False),
    "free_tree": (lambda: scenes.free_tree(1e-3, 0.01, full=False), True),
    "fork": (lambda: scenes.fork(1e-3, 0.01, full=False), False),
    "four_link_arm": (lambda: scenes.four_link_arm(1e-3, 0.01), False),
    "no_rotatory_inertia": (without_rotatory_inertia, False),
    "ten_tubes": (lambda: chain_scene(10, 4, 2), False),
}


def random_system(name: str) -> BodySystem:
    """The body-local system of a case at a random state, rates and time (tip rotations up to ~0.6 rad)."""
    make, midpoint = CASES[name]
    return random_body_local(make(), conservative=midpoint, seed=17)


def backward_error(J: PETSc.Mat, x: np.ndarray, b: np.ndarray) -> float:
    """The componentwise backward error of ``x`` (Oettli-Prager): ``max_i |J x - b|_i / (|J| |x| + |b|)_i``,
    the smallest relative change of each entry of J and b that makes x exact."""
    import scipy.sparse

    indptr, indices, values = J.getValuesCSR()
    A = scipy.sparse.csr_matrix((values, indices, indptr), shape=J.getSize())
    return float(np.max(np.abs(A @ x - b) / (abs(A) @ np.abs(x) + np.abs(b))))


@pytest.mark.parametrize("name", list(CASES))
def test_schur_solve_is_backward_stable_like_the_lu(name):
    """At a random state and shift 2 / dt, and three random right-hand sides: the Schur complement's
    solution of J x = b, with its one step of iterative refinement (dolfmb.schur.REFINEMENT_STEPS), is
    exact for a J and b changed by a relative 5.8e-16 at most in every entry (the componentwise
    backward error, measured over the cases; the LU's: 7.8e-15 to 3.5e-12). Without the refinement
    it is 4.1e-14 to 3.0e-9, the largest on the stiff chain (E = 1e14): the Schur complement
    subtracts ``C A^-1 B`` from the global block and ``A^-1 B y`` from ``A^-1 f``, which the LU of the
    whole matrix avoids. Tolerance 1e-14 (~45 round-offs): an unrefined solve fails it, and so does a
    factor dropped from the complement (its border product, the Dirichlet rows: O(1)). The two
    solutions agree to 1.5e-11 of the largest entry (ten tubes): their difference is the LU's error
    times the matrix's condition, which the test does not compute, so it bounds it only grossly (1e-6:
    a wrong solve differs by O(1))."""
    system = random_system(name)
    J, P = system.create_matrix(), system.create_matrix(borders=False)
    shift = 2.0 / float(system.dt.value)
    system.assemble_jacobian(shift, J)
    schur = SchurComplement(system)
    schur.factor(P, system.assemble_jacobian(shift, P, borders=False))
    ksp = PETSc.KSP().create(system.comm)
    ksp.setOperators(J)
    ksp.setType("preonly")
    ksp.getPC().setType("lu")
    ksp.getPC().setFactorSolverType("mumps")
    b, x = J.createVecLeft(), J.createVecRight()
    ksp.solve(b, x)
    rng = np.random.default_rng(3)
    worst = []
    try:
        for _ in range(3):
            rhs = rng.normal(size=b.getSize())
            b.setArray(rhs)
            ksp.solve(b, x)
            by_lu, by_schur, unrefined = x.getArray().copy(), schur.solve(rhs), schur.solve(rhs, refine=0)
            worst.append((backward_error(J, by_schur, rhs), backward_error(J, by_lu, rhs),
                          np.abs(by_schur - by_lu).max() / np.abs(by_lu).max(), backward_error(J, unrefined, rhs)))
    finally:
        schur.destroy()
        for obj in (ksp, J, P, b, x):
            obj.destroy()
    schur_error, lu_error, difference, unrefined_error = np.max(worst, axis=0)
    print(f"{name}: backward error Schur {schur_error:.2g} (unrefined {unrefined_error:.2g}), LU {lu_error:.2g}; "
          f"difference {difference:.2g}")
    assert schur_error <= 1e-14
    assert difference <= 1e-6


@pytest.mark.parametrize("name", ["mixed", "free_tree", "no_rotatory_inertia", "ten_tubes"])
def test_the_operator_without_assembled_borders_is_the_jacobian(name):
    """Newton's operator with the Schur complement (SchurComplement.operator: J assembled without its
    borders, plus the borders from their factors) multiplies as the Jacobian assembled whole.
    Measured: at most 1.6e-16 of |J| |v| (max norms); tolerance 1e-13."""
    system = random_system(name)
    shift = 2.0 / float(system.dt.value)
    whole, without = system.create_matrix(), system.create_matrix(borders=False)
    system.assemble_jacobian(shift, whole)
    schur = SchurComplement(system)
    schur.prepare(system.assemble_jacobian(shift, without, borders=False))
    operator = schur.operator(without)
    v, expected, got = whole.createVecRight(), whole.createVecLeft(), whole.createVecLeft()
    v.setArray(np.random.default_rng(5).normal(size=v.getSize()))
    try:
        whole.mult(v, expected)
        operator.mult(v, got)
        scale = whole.norm(PETSc.NormType.INFINITY) * v.norm(PETSc.NormType.INFINITY)
        error = np.abs(got.getArray() - expected.getArray()).max() / scale
        bordered = np.abs(without.getValues(range(schur.n_fe), range(schur.n_fe, v.getSize()))).max()
    finally:
        schur.destroy()
        for obj in (whole, without, operator, v, expected, got):
            obj.destroy()
    print(f"{name}: operator error {error:.2g}")
    assert bordered == 0.0  # the borders were left out of the matrix
    assert error <= 1e-13


def test_a_run_with_the_schur_complement_equals_the_lu_run():
    """The ten tubes over 12 steps (tests/test_bodysystem.py's tube_chain_run): the same Newton
    iterations and Jacobians, one factorisation per Jacobian, and the same final state to Newton's
    tolerance (newton_tol = 1e-9 in update units; both runs stop at their own iterate within it).
    Measured: 1.9e-15 update units apart; tolerance 1e-9."""
    lu, schur = tube_chain_run(linear_solver="lu"), tube_chain_run(linear_solver="schur")
    assert (schur["newton"], schur["jacobians"]) == (lu["newton"], lu["jacobians"])
    assert schur["factorisations"] == schur["jacobians"] and lu["factorisations"] == 0
    assert np.abs(schur["state"] - lu["state"]).max() <= 1e-9


def test_the_linear_solver_by_size_system_and_choice():
    """``auto``: the LU below SCHUR_FROM bodies, the Schur complement from there on (body-local system,
    serial), and the scene's description says which; ``schur`` on the whole-chain system is an error
    naming the key and what is allowed; a value outside the choices is an error at the scene."""
    from dolfmb.simulate import describe

    shown = {"lu": "linear solve: LU of the whole Jacobian", "schur": "linear solve: Schur complement of the globals"}
    for n, expected in ((3, "lu"), (SCHUR_FROM, "schur")):
        system = BodySystem(chain_scene(n, 1, 1), conservative=False)
        assert linear_solver(system) == expected
        assert shown[expected] in describe(system.scene)  # what dolfmb info prints
        system.scene.solver.linear_solver = "lu"
        assert linear_solver(system) == "lu"
    scene = scenes.four_link_arm(1e-3, 0.01)
    scene.model.tip_frames = "paper"
    scene.solver.linear_solver = "schur"
    with pytest.raises(SceneError, match=r"solver\.linear_solver.*whole-chain.*'auto' or 'lu'"):
        linear_solver(System(scene, conservative=False))
    with pytest.raises(SceneError, match=r"linear_solver.*must be one of auto, lu, schur"):
        Solver(linear_solver="cholesky")


#: run under mpirun -n 2: the Schur complement asked for on two ranks
MPI_SCHUR = """\
import json, sys
sys.path.insert(0, {root!r})
sys.path.insert(0, {tests!r})
import dolfmb
from mpi4py import MPI
from dolfmb.bodysystem import BodySystem
from dolfmb.integrate import Integrator, linear_solver
from dolfmb.scene import SceneError
from benchmarks.step_cost import chain_scene
scene = chain_scene({bodies}, 1, 1)
system = BodySystem(scene, conservative=False)
found = [linear_solver(system), None]
scene.solver.linear_solver = "schur"
try:
    Integrator(system)
except SceneError as error:
    found[1] = str(error)
found = MPI.COMM_WORLD.gather(found)
if MPI.COMM_WORLD.rank == 0:
    print("found", json.dumps(found), flush=True)
"""


@pytest.mark.mpi
def test_the_schur_complement_under_mpirun_is_an_error_and_auto_takes_the_lu(tmp_path):
    """On 2 ranks ``auto`` takes the LU (MUMPS) even for SCHUR_FROM bodies, and ``schur`` stops with the key,
    the rank count and what is allowed, before any PETSc object is made."""
    mpirun = Path(sys.executable).with_name("mpirun")
    if not mpirun.exists():
        pytest.skip("no mpirun next to the Python interpreter (the MPICH wheel provides one)")
    script = tmp_path / "schur.py"
    script.write_text(MPI_SCHUR.format(root=str(ROOT), tests=str(ROOT / "tests"), bodies=SCHUR_FROM))
    out = subprocess.run([str(mpirun), "-n", "2", sys.executable, str(script)], capture_output=True, text=True,
                         timeout=600, cwd=ROOT, check=True).stdout
    found = json.loads(next(line for line in out.splitlines() if line.startswith("found")).removeprefix("found"))
    assert [choice for choice, _ in found] == ["lu", "lu"], out
    for _, error in found:
        assert "solver.linear_solver" in error and "2 MPI ranks" in error and "'auto' or 'lu'" in error, out


@pytest.mark.parametrize("linear, option", [("schur", "dolfmb_schur_fe_pc_factor_mat_solver_type"),
                                            ("lu", "dolfmb_pc_factor_mat_solver_type")])
def test_a_factorisation_that_meets_a_zero_pivot_stops_the_step_naming_the_linear_solve(linear, option):
    """Without rotatory inertia the rate rows of the section rotations have no diagonal: PETSc's own LU
    (forced by an option; dolfmb chooses MUMPS there) meets a zero pivot. With either linear solve the
    step stops with a SolverError that names the linear solve, not a PETSc traceback or a NaN state;
    the Schur complement sets its PC's failed reason as PETSc's LU does."""

    scene = without_rotatory_inertia()
    scene.solver.linear_solver = linear
    options = PETSc.Options()
    options.setValue(option, "petsc")
    try:
        integrator = Integrator(BodySystem(scene, conservative=False))
    finally:
        options.delValue(option)
    try:
        with pytest.raises(SolverError, match=r"linear solve failed \(DIVERGED_LINEAR_SOLVE.*singular.*does not pivot"):
            integrator.step()
    finally:
        integrator.destroy()
