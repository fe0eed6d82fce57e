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
import sys
from pathlib import Path

import numpy as np
import pytest

import dolfmb  # noqa: F401  (loads the wheel's PETSc before dolfinx)
from petsc4py import PETSc

from dolfmb.bodysystem import BodySystem, through_ports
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


def test_a_run_with_the_schur_complement_equals_the_lu_run(monkeypatch):
    """The ten tubes over 12 steps (tests/test_bodysystem.py's tube_chain_run), without the Schur
    path's column refresh (the same Newton matrix as the LU's): the same Newton iterations and
    Jacobians, one factorisation per Jacobian, and the same final state to Newton's tolerance
    (newton_tol = 1e-9 in update units; both runs stop at their own iterate within it). Measured:
    1.9e-15 to 2.3e-15 update units apart (other sessions' BLAS); tolerance 1e-9."""
    import dolfmb.integrate as integrate

    monkeypatch.setattr(integrate, "COLUMN_REFRESH_RATIO", np.inf)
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


#: run under mpirun -n 1 or 2: the ten tubes of benchmarks/step_cost.py (4 P2 cells) through simulate,
#: whose "auto" takes the Schur complement (SCHUR_FROM bodies) on every rank count; written beside the
#: results (OUT.npz.json): the linear solve, the column refreshes and the backward error of the Schur
#: solve of a Jacobian at the final state for a random right-hand side, against that J assembled whole
MPI_SCHUR = """\
import json, sys
sys.path.insert(0, {root!r})
sys.path.insert(0, {tests!r})
import numpy as np
import scipy.sparse
import dolfmb
from mpi4py import MPI
import dolfmb.simulate as simulate_module
from dolfmb.integrate import Integrator
from benchmarks.step_cost import chain_scene
found = {{}}

class Probe(Integrator):
    def destroy(self):
        comm, system, P = self.system.comm, self.system, self._newton_matrix
        J = system.create_matrix()
        system.assemble_jacobian(self._jacobian_shift, J)
        self.schur.prepare(system.assemble_jacobian(self._jacobian_shift, P, borders=False))
        P.assemble()
        self.schur.factor(P, self.schur.parts)
        b = np.random.default_rng(comm.rank).standard_normal(J.getLocalSize()[0])
        x = self.schur.solve(b)
        indptr, indices, values = J.getValuesCSR()
        A = scipy.sparse.csr_matrix((values, indices, indptr), shape=(J.getLocalSize()[0], J.getSize()[1]))
        whole = np.concatenate(comm.allgather(x))  # the ranks' parts in the global order
        local = float(np.max(np.abs(A @ whole - b) / (abs(A) @ np.abs(whole) + np.abs(b))))
        found.update(schur=self.schur.factorisations > 0, refreshes=self.column_refreshes,
                     backward=comm.allreduce(local, op=MPI.MAX))
        J.destroy()
        super().destroy()

simulate_module.Integrator = Probe
simulate_module.simulate(chain_scene(10, 4, 2, t_end=0.012), sys.argv[1], progress=False)
if MPI.COMM_WORLD.rank == 0:
    with open(sys.argv[1] + ".json", "w") as out:
        json.dump(found, out)
"""


@pytest.mark.mpi
def test_the_schur_complement_under_mpirun_equals_the_serial_run(tmp_path):
    """Under mpirun -n 2 ``auto`` takes the Schur complement for SCHUR_FROM bodies, as in serial: each
    rank holds its FE rows and its cells' share of the borders' factors, S is summed over the ranks and
    factored on each (:mod:`dolfmb.schur`). The twelve steps of the ten tubes give the serial channels
    to 1e-10 with the same Newton iterations and column refreshes, and the parallel Schur solve of a
    Jacobian is backward stable against that J assembled whole (|J x - b| / (|J| |x| + |b|), max norm,
    at round-off: below 1e-14, the bound of the serial solve's in test_schur_solve_is_backward_stable_like_the_lu).
    Measured: the channels 3.1e-13 apart, 16 column refreshes on either rank count, backward errors
    1.7e-16 (serial) and 3.3e-16 (2 ranks). Mutations: the refresh's global block not summed over the
    ranks: 10 refreshes instead of 16; Fr A^-1 Fp not summed: the parallel run fails."""
    from test_bodysystem import assert_channels_equal, serial_and_parallel_runs

    script = tmp_path / "schur.py"
    script.write_text(MPI_SCHUR.format(root=str(ROOT), tests=str(ROOT / "tests")))
    serial, parallel = serial_and_parallel_runs(script, tmp_path)
    probes = [json.loads((tmp_path / f"{name}.npz.json").read_text()) for name in ("serial", "parallel")]
    for probe in probes:
        assert probe["schur"] and probe["refreshes"] > 0 and probe["backward"] <= 1e-14, probe
    assert probes[0]["refreshes"] == probes[1]["refreshes"]
    assert int(serial["cost_newton_iterations"]) == int(parallel["cost_newton_iterations"])
    assert_channels_equal(serial, parallel, 1e-10)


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


def _relative(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-300))


def _move(system: BodySystem, seed: int) -> None:
    """Another state and rates: every value scaled by 1 + 0.2 N(0, 1) (the fields' zero end dofs stay zero)."""
    rng = np.random.default_rng(seed)
    for f in list(system.state) + list(system.rates):
        f.x.array[:] *= 1.0 + 0.2 * rng.normal(size=f.x.array.size)


@pytest.mark.parametrize("name", ["ten_tubes", "free_chain", "fork"])
def test_fresh_columns_are_the_chain_part_of_a_new_jacobians_columns(name):
    """BodySystem.fresh_columns (the column refresh of dolfmb.integrate.COLUMN_REFRESH_RATIO) at the
    state of the Jacobian it is given equals that Jacobian's columns, and at another state the new
    Jacobian's columns of ``ports_by_globals`` and of the global block but for the part through the
    ports, ``rows_by_resultants @ resultants_by_ports @ ports_by_globals`` (bodysystem.through_ports),
    which it takes with the given Jacobian's factors. Columns: the tips' torsion and 7 others (alpha
    and midpoint, a tree). Measured: at most 1e-19 of the block (complex steps in other batches);
    tolerance 1e-12. The other state moves the port columns by 5-18 %, the global ones by 7e-6 to
    3e-4 and the kept factors' part by 4e-6 to 1.3e-4 of the block, so a refresh that ignored either
    fails."""
    system = random_system(name)
    shift = 2.0 / float(system.dt.value)
    nq, n = system.layout.nq, system.layout.nq + system.layout.nw
    columns = np.unique(np.r_[system.tip_torsion_globals(), np.random.default_rng(2).choice(n, 7, replace=False)])
    old = system.jacobian_parts(shift)
    St, G = system.fresh_columns(old, columns, shift)
    same = max(_relative(St, old.ports_by_globals[:, columns]), _relative(G, old.global_block[:, columns]))
    _move(system, 23)
    new = system.jacobian_parts(shift)
    St, G = system.fresh_columns(old, columns, shift)
    expected_St = new.ports_by_globals[:, columns]
    kept = through_ports(old, expected_St) - through_ports(new, expected_St)
    expected_G = new.global_block[:, columns].copy()
    expected_G[nq:] += kept
    moved = (_relative(new.ports_by_globals[:, columns], old.ports_by_globals[:, columns]),
             _relative(new.global_block[:, columns], old.global_block[:, columns]),
             float(np.abs(kept).max() / np.abs(expected_G).max()))
    print(f"{name}: same state {same:.1e}; another: ports {_relative(St, expected_St):.1e}, "
          f"global {_relative(G, expected_G):.1e}; moved {moved[0]:.1e}, {moved[1]:.1e}, kept factors {moved[2]:.1e}")
    assert same <= 1e-12
    assert _relative(St, expected_St) <= 1e-12 and _relative(G, expected_G) <= 1e-12
    assert min(moved) > 1e-8  # so that a refresh ignoring either would fail the tolerance by 1e4


@pytest.mark.parametrize("name", ["ten_tubes", "free_chain", "no_rotatory_inertia"])
def test_refreshed_columns_give_the_solve_and_the_operator_of_the_refreshed_jacobian(name):
    """SchurComplement.refresh_columns: with the tips' torsion columns of the Jacobian factored at one
    state replaced by BodySystem.fresh_columns at another (the borders' columns ``Fp St_new``, zero in
    the Dirichlet rows; the global block's columns), the solve has a componentwise backward error at
    round-off against that refreshed J (dense here) and the operator multiplies as it;
    ``refreshed_entries`` (the tip correction's block after a refresh) is its change in the global
    block; a new factorisation drops the refresh. Measured: backward error <= 7e-16 (tolerance 1e-14, as for the
    plain solve), operator <= 3.3e-16 of |J| |v| (tolerance 1e-13). Refreshed columns without their
    ``C A^-1 B`` part in S fail the solve (backward error 0.13-0.16), the operator without the new
    columns of G both (1e-5 to 5e-2)."""
    import scipy.sparse

    system = random_system(name)
    shift = 2.0 / float(system.dt.value)
    whole, without = system.create_matrix(), system.create_matrix(borders=False)
    system.assemble_jacobian(shift, whole)
    indptr, indices, values = whole.getValuesCSR()
    J = scipy.sparse.csr_matrix((values, indices, indptr), shape=whole.getSize()).toarray()
    schur = SchurComplement(system)
    schur.factor(without, system.assemble_jacobian(shift, without, borders=False))
    columns = system.tip_torsion_globals()
    assert columns.size
    _move(system, 29)
    St, G = system.fresh_columns(schur.parts, columns, shift)
    n_fe = schur.n_fe
    refreshed = J.copy()
    by_ports = [p if p is not None else np.zeros((rows, St.shape[0])) for p, rows in
                zip(schur.parts.fe_by_ports, (schur.n_fq, n_fe - schur.n_fq))]
    border = np.vstack([p @ St for p in by_ports])
    border[system.dirichlet_dofs] = 0.0
    refreshed[:n_fe, n_fe + columns] = border
    refreshed[n_fe:, n_fe + columns] = G
    rng = np.random.default_rng(7)
    try:
        schur.refresh_columns(columns, St, G)
        errors = []
        for _ in range(3):
            rhs, v = rng.normal(size=J.shape[0]), rng.normal(size=J.shape[0])
            x = schur.solve(rhs)
            errors.append((float(np.max(np.abs(refreshed @ x - rhs) / (np.abs(refreshed) @ np.abs(x) + np.abs(rhs)))),
                           float(np.abs(schur.multiply(v) - refreshed @ v).max() / (np.abs(refreshed) @ np.abs(v)).max())))
        everything = np.arange(J.shape[0] - n_fe)  # the globals: what the tip correction's block reads
        entries = float(np.abs(schur.refreshed_entries(everything, everything)
                               - (refreshed - J)[n_fe:, n_fe:]).max() / np.abs(J).max())
        schur.factor(without, schur.parts)  # a new factorisation: the Jacobian as assembled
        dropped = float(np.abs(schur.multiply(v) - J @ v).max() / (np.abs(J) @ np.abs(v)).max())
        changed = float(np.abs(refreshed - J).max() / np.abs(J).max())
    finally:
        schur.destroy()
        whole.destroy(), without.destroy()
    solve_error, operator_error = np.max(errors, axis=0)
    print(f"{name}: refreshed J: backward error {solve_error:.1e}, operator {operator_error:.1e}; "
          f"after a new factorisation {dropped:.1e}; the refresh changed J by {changed:.1e}")
    assert solve_error <= 1e-14 and operator_error <= 1e-13 and dropped <= 1e-13
    assert changed > 1e-6 and entries == 0.0  # refreshed_entries: the same numbers, copied


def test_the_column_refresh_takes_fewer_iterations_to_the_same_solution(monkeypatch):
    """The ten tubes over 12 steps with the Schur complement and without the tip correction: the column
    refresh (dolfmb.integrate.COLUMN_REFRESH_RATIO) takes fewer Newton iterations and Jacobians to the
    same solution (both to Newton's tolerance, 1e-9 of the update scales per step). Measured: 128 -> 87
    iterations, 7 -> 5 Jacobians, 18 refreshes; states 7.6e-10 update scales apart; tolerance 1.2e-8
    (12 steps x the tolerance). (With the tip correction both take 87: on this chain the two do the
    same work; from 16 bodies on the refresh saves time: README, "Time integration".)"""
    import dolfmb.integrate as integrate

    on = tube_chain_run(linear_solver="schur", tip_correction=False)
    monkeypatch.setattr(integrate, "COLUMN_REFRESH_RATIO", np.inf)
    off = tube_chain_run(linear_solver="schur", tip_correction=False)
    print(f"without -> with the refresh: {off['newton']} -> {on['newton']} iterations, {off['jacobians']} -> "
          f"{on['jacobians']} Jacobians, {on['refreshes']} refreshes; "
          f"{np.abs(on['state'] - off['state']).max():.1e} update scales apart")
    assert off["refreshes"] == 0 and on["refreshes"] > 0
    assert on["newton"] < off["newton"] and on["jacobians"] <= off["jacobians"]
    assert np.abs(on["state"] - off["state"]).max() <= 12 * 1e-9
