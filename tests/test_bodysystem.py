"""The body-local residual (:mod:`dolfmb.bodysystem`) against the whole-chain Lagrangian of :mod:`dolfmb.system`.

Both differentiate the same Lagrangian: the old system with the chain's
kinematics inside every body's UFL integrand, the new one by the chain rule
through each body's port (frame motion, tip values, gravity in body axes)
with the chain in numpy. At random states, rates and time data (so that no
term vanishes by symmetry) the four residual blocks must agree to
round-off, for every scene kind: free, hinged, prescribed and clamped bases,
rigid bodies, revolute, universal, spherical and fixed joints, both time
rates (midpoint's momentum difference and alpha's directional derivative),
distributed loads, stiffening, the axial field, gravity, Rayleigh damping,
hinge springs and dampers. Measured: at most 2.2e-16 of each block's
largest entry; tolerance 1e-13. The same holds for the Jacobian blocks
``dF/dY + shift dF/d(dY/dt)`` (at most 6.1e-16).

The new forms are body-local: their UFL signatures do not depend on the
number of bodies, so a chain of 30 compiles nothing that a chain of 1 did
not.
"""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import dolfmb  # noqa: F401  (loads the wheel's PETSc before dolfinx)
from dolfinx import fem
from dolfinx.fem import petsc as fem_petsc

from dolfmb import jitcache
from dolfmb.bodies import end_dofs
from dolfmb.bodysystem import JACOBIAN_JIT_OPTIONS, BodySystem
from dolfmb.scene import Base, Joint, Scene, Solver
from dolfmb.system import JIT_OPTIONS, System

import scenes
from test_chain import mixed_chain

ROOT = Path(__file__).resolve().parents[1]

sys.path.insert(0, str(Path(__file__).parent / "reference"))
from make_golden import golden_scenes  # noqa: E402


def paper_frames(scene: Scene) -> Scene:
    """The scene with the paper's tip frames: the whole-chain system has no others."""
    scene.model.tip_frames = "paper"
    return scene


def hub_with_gravity() -> Scene:
    scene = scenes.hub_with_appendage(1e-3, 1e-3)
    scene.model = dataclasses.replace(scene.model, gravity=(0.3, -9.81, 1.0), geometric_stiffening=True)
    return scene


CASES = {  # (scene, midpoint?): the midpoint cases share their old forms with tests/test_switches.py
    "free_chain": (lambda: golden_scenes()["free_chain"], True),
    "loaded_arm": (lambda: golden_scenes()["loaded_arm"], True),
    "hub": (lambda: golden_scenes()["hub"], True),
    "all_terms": (lambda: paper_frames(scenes.loaded_arm_all_terms(1e-3, 1e-3)), True),
    "stiff_chain": (lambda: golden_scenes()["stiff_chain"], False),
    "spin": (lambda: golden_scenes()["spin"], False),
    "hub_gravity": (hub_with_gravity, False),
    "mixed": (lambda: paper_frames(mixed_chain()), False),
    # trees (issue 11): a free rigid hub with three appendages and a tip mass; a flexible trunk forking
    "free_tree": (lambda: scenes.free_tree(1e-3, 1e-3, tip_frames="paper", full=False), True),
    "fork": (lambda: scenes.fork(1e-3, 1e-3, full=False), False),
}


_PAIRS: dict[str, tuple[System, BodySystem]] = {}


def loaded_pair(name: str) -> tuple[System, BodySystem]:
    """Old and new system of a case at one random state, rates and time data (built once per module)."""
    if name not in _PAIRS:
        _PAIRS[name] = random_pair(name)
    return _PAIRS[name]


def random_pair(name: str) -> tuple[System, BodySystem]:
    """Old and new system of a case, built now, at the random state, rates and time data of the case."""
    make, midpoint = CASES[name]
    scene = make()
    old, new = System(scene, conservative=midpoint), BodySystem(scene, conservative=midpoint)
    rng = np.random.default_rng(11)
    dt, t = 7e-3, 0.37
    for system in (old, new):
        system.dt.value, system.inv_dt.value = dt, 1.0 / dt
        system.update_loads(t)
    old.time.value = t
    for k in range(4):
        for f_old, f_new in ((old.u.state[k], new.state[k]), (old.u.rates[k], new.rates[k])):
            values = rng.normal(size=f_old.x.array.size) * 0.2
            if k < 2:  # interior fields vanish at the ends (boundary rows)
                values.reshape(-1, old.bm.n_fields)[end_dofs(f_old.function_space, old.bm, scene)] = 0.0
            f_old.x.array[:] = f_new.x.array[:] = values
    data = [rng.normal(size=18) for _ in range(4)]
    for values, f in zip(data, (old.u.gp, old.u.gp_rate, old.u.gp_minus, old.u.gp_plus)):
        f.x.array[:] = values
    new.prescribed, new.prescribed_rate, new.prescribed_minus, new.prescribed_plus = data
    return old, new


@pytest.mark.parametrize("name", list(CASES))
def test_residual_equals_the_whole_chain_lagrangian(name):
    old, new = loaded_pair(name)
    expected = [fem.assemble_vector(form).array for form in old.F_form]
    got = new.residual_blocks()
    sizes = {2: old.layout.nq, 3: old.layout.nw}
    for k, (a, b) in enumerate(zip(expected, got)):
        n = sizes.get(k, a.size)
        scale = np.max(np.abs(a[:n]))
        assert scale > 0
        assert np.max(np.abs(a[:n] - b[:n])) <= 1e-13 * scale, f"block {k}"


@pytest.mark.parametrize("name", ["spin", "loaded_arm", "free_tree"])
def test_midpoint_ends_in_one_batched_sweep_equal_two_sweeps(name):
    """The residual of the midpoint rule sweeps its two ends y +- dt/2 ydot as one batch of two states
    (BodySystem.kinematics(ends_batched=True)), and so do the Jacobian's coordinate columns for their
    batch of states: the frames (A, R, s, T) equal those of two sweeps to round-off, for one state and
    for a batch, with a driven base (its motion at t -+ dt/2 a batch of its own), a chain and a tree.
    Measured <= 2e-16 of each array's largest entry; tolerance 1e-14."""
    make = {"spin": lambda: golden_scenes()["spin"], "loaded_arm": CASES["loaded_arm"][0],
            "free_tree": CASES["free_tree"][0]}[name]
    system = BodySystem(make(), conservative=True)
    rng = np.random.default_rng(5)
    q, w, q_rate, w_rate = (rng.normal(size=n) * 0.3 for n in (system.layout.nq, system.layout.nw) * 2)
    system.dt.value = 7e-3
    system.prescribed_plus, system.prescribed_minus = rng.normal(size=18), rng.normal(size=18)
    many = [x + 0.1 * rng.normal(size=(4, x.size)) for x in (q, w, q_rate, w_rate)]  # a batch of 4 states
    for state in ((q, w, q_rate, w_rate), many):
        batched = system.kinematics(*state, ends_batched=True)
        apart = system.kinematics(*state)
        for key in ("plus", "minus"):
            for field in ("A", "R", "s", "T"):
                a, b = getattr(apart[key][0], field), getattr(batched[key][0], field)
                assert a.shape == b.shape and np.max(np.abs(a - b)) <= 1e-14 * np.max(np.abs(a)), (key, field)
            assert np.array_equal(apart[key][1], batched[key][1]) and np.array_equal(apart[key][2], batched[key][2])


def _dense(form) -> np.ndarray:
    A = fem_petsc.assemble_matrix(form)
    A.assemble()
    out = A.convert("dense").getDenseArray().copy()
    A.destroy()
    return out


@pytest.mark.parametrize("name", list(CASES))
def test_jacobian_equals_the_whole_chain_lagrangian(name):
    """dF/dY + shift dF/d(dY/dt), block by block, on the dofs that are not boundary rows: measured
    <= 6.1e-16 of each block's largest entry (the coupling blocks through the ports, the numpy
    second derivatives by complex step); tolerance 1e-13."""
    old, new = loaded_pair(name)
    shift = 2.0 / float(old.dt.value)
    old.shift.value = shift
    got = new.jacobian_blocks(shift)
    n = old.bm.n_fields
    n_fe = old.spaces[0].dofmap.index_map.size_local * n
    free = np.ones(n_fe, dtype=bool)
    free[(end_dofs(old.spaces[0], old.bm, old.scene)[:, None] * n + np.arange(n)).ravel()] = False
    sizes, keep = [n_fe, n_fe, old.layout.nq, old.layout.nw], [free, free, None, None]
    for i in range(4):
        for j in range(4):
            rows = keep[i] if keep[i] is not None else np.ones(sizes[i], dtype=bool)
            cols = keep[j] if keep[j] is not None else np.ones(sizes[j], dtype=bool)
            a = (np.zeros((sizes[i], sizes[j])) if old.J_form[i][j] is None
                 else _dense(old.J_form[i][j])[:sizes[i], :sizes[j]])
            b = got[i][j]
            b = np.zeros((sizes[i], sizes[j])) if b is None else (b.toarray() if hasattr(b, "toarray") else b)
            a, b = a[np.ix_(rows, cols)], np.asarray(b)[:sizes[i], :sizes[j]][np.ix_(rows, cols)]
            scale = np.max(np.abs(a)) if a.size else 0.0
            assert np.max(np.abs(a - b), initial=0.0) <= 1e-13 * max(scale, 1e-300), f"block {i}{j}"


@pytest.mark.parametrize("name, where", [(name, "memory") for name in CASES]
                         + [(name, "disk") for name in ("free_chain", "all_terms", "fork")])
def test_a_later_build_binds_the_compiled_jacobian_to_its_own_data(name, where, monkeypatch):
    """A run compiles its Jacobian blocks once per layout; a later build of the layout, in this process
    (``memory``) or in a new one (``disk``: the records beside the JIT cache), derives nothing and
    binds them to its own functions and constants by their places in UFL's count order
    (:func:`dolfmb.jitcache.compiled_derivative`). Against the same blocks made by DOLFINx from that
    build's own UFL derivatives (``dolfinx.fem.form``, which finds each coefficient of the form
    itself; which blocks vanish by :func:`dolfmb.jitcache.nonvanishing`, which knows them by the
    block's own signature), at the random state of the case (every coefficient its own values, so a
    coefficient bound in another's place would show): both systems' Jacobian blocks are identical,
    the same kernels on the same data. (Binding the first two coefficients of a space in each other's
    place fails it.)"""
    random_pair(name)[1].jacobian_blocks(1.0)  # compiled or bound: in memory, and recorded, now
    if where == "disk":
        monkeypatch.setattr(jitcache, "_DERIVED", {})

    def derived_again(form):
        raise AssertionError("a block was derived again")

    monkeypatch.setattr(jitcache, "nonvanishing", derived_again)
    bound = random_pair(name)
    shift = 2.0 / float(bound[0].dt.value)
    got = _jacobians(bound, shift)
    monkeypatch.undo()
    reference = random_pair(name)
    old, new = reference

    def own(block, options):  # DOLFINx's form of the block; None where it vanishes, by its own signature
        return None if jitcache.nonvanishing(block) is None else fem.form(block, jit_options=options)

    old.J_form = [[own(old.jacobian_block(i, j), JIT_OPTIONS) for j in range(4)] for i in range(4)]
    new._build_jacobian_forms()
    new.jacobian_forms = {(row, column): form for row in new.ufl_forms for column in new._trials
                          if (form := own(new.jacobian_block(row, column), JACOBIAN_JIT_OPTIONS)) is not None}
    expected = _jacobians(reference, shift)
    for which, (a, b) in enumerate(zip(expected, got)):
        for i in range(4):
            for j in range(4):
                assert (a[i][j] is None) == (b[i][j] is None), (which, i, j)
                if a[i][j] is not None:
                    assert np.array_equal(a[i][j], b[i][j]), f"{('System', 'BodySystem')[which]} block {i}{j}"


def _jacobians(pair: tuple[System, BodySystem], shift: float) -> list[list[list[np.ndarray | None]]]:
    """The dense Jacobian blocks of both systems of a pair at their loaded state."""
    old, new = pair
    old.shift.value = shift
    dense = [[None if form is None else _dense(form) for form in row] for row in old.J_form]
    blocks = [[None if b is None else (b.toarray() if hasattr(b, "toarray") else np.asarray(b)) for b in row]
              for row in new.jacobian_blocks(shift)]
    return [dense, blocks]


@pytest.mark.parametrize("name", list(CASES) + ["exact_arm"])
def test_jacobian_borders_vanish_outside_the_coupled_globals(name):
    """The assembled Jacobian keeps of its borders only each body's FE dofs by the globals its port
    depends on (BodySystem.coupled_globals: the joints on its path to the ground, its flexible
    ancestors' tips, its own tip) and those globals' rows by its FE dofs. At a random state every
    other border entry of the dense blocks is exactly zero, for every scene kind (chains, trees,
    rigid bodies, free, driven and clamped bases, exact tip frames); the pattern leaves entries out
    wherever a flexible body does not couple with all globals."""
    system = exact_arm() if name == "exact_arm" else loaded_pair(name)[1]
    blocks = system.jacobian_blocks(2.0 / float(system.dt.value))
    nq, nw = system.layout.nq, system.layout.nw
    left_out = 0
    for i in range(4):
        for j in range(4):
            if blocks[i][j] is None or (i < 2) == (j < 2):
                continue
            block = np.asarray(blocks[i][j])
            kept = np.zeros(block.size, dtype=bool)
            kept[system._border_pattern(i, j, block.shape)[2]] = True  # what assemble_jacobian inserts
            outside = block.ravel()[~kept]
            assert np.all(outside == 0.0), f"block {i}{j}: {np.count_nonzero(outside)} entries outside"
            left_out += outside.size
    sparse = any(q.size < nq or w.size < nw for _, _, q, w in system._borders())
    assert (left_out > 0) == sparse


def exact_arm() -> BodySystem:
    """The four-link arm (alpha) with exact tip frames at a random state (tip rotations up to ~0.6 rad)."""
    scene = scenes.four_link_arm(1e-3, 0.01)
    scene.model.tip_frames = "exact"
    return random_body_local(scene, conservative=False, seed=13)


def random_body_local(scene: Scene, conservative: bool, seed: int) -> BodySystem:
    """The body-local system of ``scene`` at a random state and rates (normal, scale 0.2; the interior
    fields' end dofs zero), dt = 7 ms, loads at t = 0.37 s."""
    system = BodySystem(scene, conservative=conservative)
    system.dt.value, system.inv_dt.value = 7e-3, 1.0 / 7e-3
    system.update_loads(0.37)
    rng = np.random.default_rng(seed)
    for k, functions in enumerate(zip(system.state, system.rates)):
        for f in functions:
            values = rng.normal(size=f.x.array.size) * 0.2
            if k < 2:
                values.reshape(-1, system.bm.n_fields)[end_dofs(f.function_space, system.bm, scene)] = 0.0
            f.x.array[:] = values
    return system


@pytest.mark.parametrize("name", ["hub_gravity", "mixed", "free_tree", "fork", "exact_arm"])
def test_lagrangian_rows_are_the_backward_sweeps_of_the_unit_resultants(name):
    """The global rows' columns by the Lagrangian resultants (BodySystem._lagrangian_rows, from the sweep's
    explicit derivatives body by body) are the coordinate gradient by the backward sweep (78) of each unit
    resultant, every component (the speeds, gravity and the height, the tips' values): gravity with
    stiffening, a rigid body on a fixed joint with universal and spherical hinges, trees, exact tip frames.
    In the Jacobian they are multiplied by the resultants' derivatives, which vanish for the height (a
    constant of the body), so its comparison with the whole-chain system does not see that component.
    The same algebra in another order: measured <= 3e-16 of the largest entry; tolerance 1e-13."""
    system = exact_arm() if name == "exact_arm" else loaded_pair(name)[1]
    N, P = len(system.scene.bodies), system.port.size
    q, w, q_rate, w_rate = system._globals()
    frames = system.kinematics(q, w, q_rate, w_rate)["y"][0]
    unit = np.moveaxis(np.eye(N * P).reshape(N * P, N, P), 1, 0)  # (N, N P, P): column (b, i) = e_b e_i
    expected = system.coordinate_gradient(frames, unit, q, w, direct=False).reshape(N, P, -1)
    got = system._lagrangian_rows(frames, q, w)
    assert np.max(np.abs(got - expected)) <= 1e-13 * np.max(np.abs(expected))
    if system.scene.model.has_gravity:  # the height's rows are there
        assert np.max(np.abs(expected[:, system.port.height])) > 1e-3 * np.max(np.abs(expected))


@pytest.mark.parametrize("name", ["free_chain", "mixed", "fork", "exact_arm"])
def test_jacobian_does_not_depend_on_how_its_columns_are_batched(name, monkeypatch):
    """The complex-step columns in batches of nq, so that the speed columns come in batches of their
    own whose sweeps reuse the state's coordinates (:func:`dolfmb.chain.respeed`), give the Jacobian
    of the default batching (all columns in one batch for these scenes, the path that equals the
    whole-chain system's): midpoint with a free base, alpha with a driven base and every joint kind, a
    tree, exact tip frames. Measured identical; tolerance 1e-14 of each block's largest entry."""
    import dolfmb.bodysystem as bodysystem

    system = exact_arm() if name == "exact_arm" else loaded_pair(name)[1]
    assert system.layout.nq + system.layout.nw <= bodysystem.COLUMN_CHUNK  # one batch by default
    shift = 2.0 / float(system.dt.value)
    expected = system.jacobian_blocks(shift)
    monkeypatch.setattr(bodysystem, "COLUMN_CHUNK", system.layout.nq)
    got = system.jacobian_blocks(shift)
    for i in range(4):
        for j in range(4):
            a, b = expected[i][j], got[i][j]
            assert (a is None) == (b is None)
            if a is None:
                continue
            a, b = (x.toarray() if hasattr(x, "toarray") else np.asarray(x) for x in (a, b))
            assert np.max(np.abs(a - b), initial=0.0) <= 1e-14 * np.max(np.abs(a), initial=0.0), f"block {i}{j}"


def revolute_chain(n: int) -> Scene:
    bodies = [scenes.aluminium_bar(f"link{i + 1}", 1.0 - 0.01 * i, 4, 1e9) for i in range(n)]
    hinges = [Joint(kind="revolute", axes=((0, 0, 1),)) for _ in range(n - 1)]
    return Scene(name=f"chain of {n}", solver=Solver(t_end=1e-3, dt=1e-3),
                 base=Base(kind="revolute", joint=Joint(kind="revolute", axes=((0, 0, 1),))),
                 bodies=bodies, hinges=hinges)


@pytest.mark.parametrize("midpoint", [True, False])
def test_forms_do_not_depend_on_the_number_of_bodies(midpoint):
    signatures = [{name: form.signature() for name, form in BodySystem(revolute_chain(n), conservative=midpoint)
                   .ufl_forms.items()} for n in (1, 3, 30)]
    assert signatures[0] == signatures[1] == signatures[2]


RUN_CASES = {  # short runs through simulate(): the integrator and the results recorder on both systems
    "free_chain": lambda: golden_scenes()["free_chain"],  # midpoint, free base, spherical + universal
    "hub": lambda: golden_scenes()["hub"],
    "stiff_chain": lambda: golden_scenes()["stiff_chain"],  # alpha, hinge torques
    "spin": lambda: golden_scenes()["spin"],  # alpha, prescribed base
    "all_terms": lambda: paper_frames(scenes.loaded_arm_all_terms(1e-3, 5e-3)),  # gravity, damping, springs, loads
    "free_tree": lambda: scenes.free_tree(2e-3, 6e-3, tip_frames="paper", full=False),  # a tree: hub, appendages
    "fork": lambda: scenes.fork(2e-3, 6e-3, full=False),  # a tree on a flexible trunk, alpha
}


def on_both_systems(monkeypatch, compute) -> dict:
    """``compute()`` with simulate.build_system made to build the whole-chain, then the body-local
    system: {System: result, BodySystem: result}."""
    import dolfmb.simulate as simulate_module

    out = {}
    for cls in (System, BodySystem):
        monkeypatch.setattr(simulate_module, "build_system",
                            lambda scene, comm, conservative, cls=cls: cls(scene, comm, conservative=conservative))
        out[cls] = compute()
    return out


def assert_channels_equal(expected, got, tolerance: float) -> None:
    """Every floating-point results channel (not the cost or quality entries) within ``tolerance``
    of its largest value."""
    for key in expected:
        a = expected[key]
        if key.startswith(("cost_", "quality_")) or a.dtype.kind != "f" or not a.size:
            continue
        assert np.abs(got[key] - a).max() <= tolerance * max(np.abs(a).max(), 1e-300), key


@pytest.mark.parametrize("name", list(RUN_CASES))
def test_runs_equal_the_whole_chain_system(name, monkeypatch):
    """Every results channel of a run (positions, energies, work, momenta, centreline) is the same
    with the body-local system as with the whole-chain one: both solve the same equations with the
    same number of Newton iterations. Each step's solution is fixed only to Newton's tolerance (rtol
    1e-10 of the step's first residual), and round-off in the two assemblies differs, so the channels
    agree to that tolerance, not to round-off. Measured, largest difference over the channels
    relative to each channel's largest value: free_chain 1.8e-10 (hinge rates), hub 1.1e-12,
    all_terms 4.9e-13, stiff_chain 2.4e-15, spin 9.7e-16; tolerance 1e-9, as for the golden file
    (tests/test_switches.py). Without the body-local system's tip correction
    (solver.tip_correction, tested in test_tip_correction_*) and form refresh
    (dolfmb.integrate.FORM_REFRESH_RATIO, tested in tests/test_form_refresh.py), which the whole-chain
    one has not."""
    import dolfmb.integrate
    from dolfmb.simulate import simulate

    monkeypatch.setattr(dolfmb.integrate, "FORM_REFRESH_RATIO", math.inf)

    def run():
        scene = RUN_CASES[name]()
        scene.solver.tip_correction = False
        return simulate(scene)

    runs = on_both_systems(monkeypatch, run)
    old, new = runs[System], runs[BodySystem]
    assert int(old["cost_newton_iterations"]) == int(new["cost_newton_iterations"])
    assert_channels_equal(old, new, 1e-9)


def long_free_chain(n: int) -> Scene:
    """A free-floating chain of ``n`` flexible bars with revolute, universal and spherical hinges in
    turn, rigid and elastic initial velocities, no load: its momenta are conserved exactly."""
    bodies = [scenes.aluminium_bar(f"bar{i + 1}", 1.0 - 0.1 * i, 2, 1e8,
                                   initial_velocity=(0.02 * (-1) ** i, 0.01, 0.0, 0.01, 0.0)) for i in range(n)]
    kinds = [Joint(kind="revolute", axes=((0, 0, 1),), angles=(0.2,), rates=(0.3,)),
             Joint(kind="universal", axes=((0, 0, 1), (0, 1, 0)), angles=(0.1, -0.2), rates=(0.2, -0.3)),
             Joint(kind="spherical", rotation=(0.1, -0.1, 0.2), angular_velocity=(0.2, 0.1, -0.3))]
    hinges = [kinds[i % 3] for i in range(n - 1)]
    base = Base(kind="free", velocity=(0.1, -0.1, 0.05), angular_velocity=(0.2, -0.3, 0.4))
    return Scene(name=f"free chain of {n}", solver=Solver(t_end=0.02, dt=2e-3, method="midpoint"),
                 base=base, bodies=bodies, hinges=hinges)


def test_a_long_chain_runs_body_local_and_conserves_its_momenta(monkeypatch):
    """Six bodies (a chain the whole-chain forms take more than 15 minutes to compile): simulate()
    builds the body-local system, and the implicit midpoint rule keeps the linear and angular momentum
    of the free chain, assembled from the backward sweep, to the Newton tolerance. Measured: 2.7e-11
    relative (linear), 2.3e-11 (angular); tolerance 1e-9 as in tests/test_stiffening.py."""
    import dolfmb.simulate as simulate_module

    built = []
    original = simulate_module.build_system

    def spy(*args, **kwargs):
        built.append(original(*args, **kwargs))
        return built[-1]

    monkeypatch.setattr(simulate_module, "build_system", spy)
    r = simulate_module.simulate(long_free_chain(6))
    assert isinstance(built[0], BodySystem)
    for key in ("linear_momentum", "angular_momentum"):
        p = r[key]
        assert np.abs(p[0]).max() > 1e-2
        assert np.abs(p - p[0]).max() <= 1e-9 * np.abs(p[0]).max(), key
    assert np.abs(r["tip_u"]).max() > 1e-5  # the bodies deform


LINEAR_CASES = {  # linear models (dolfmb.statespace) on both systems
    "free_chain": lambda: paper_frames(scenes.free_chain(1e-3, 0.01)),  # free base, three hinge kinds, momentum rows
    "hub": lambda: scenes.hub_with_appendage(1e-3, 0.01),  # rigid hub, hinge torque inputs, base loads
    "all_terms": lambda: paper_frames(scenes.loaded_arm_all_terms(1e-3, 0.01)),  # gravity, damping, springs, actuators
    "stiff_chain": lambda: golden_scenes()["stiff_chain"],  # E = 1e14 Pa: a stiff dF/dy beside dF/d(dy/dt)
    "fork": lambda: scenes.fork(1e-3, 0.01, full=False),  # a tree: torques, a spring, a load, a forking tip
}


@pytest.mark.parametrize("name", list(LINEAR_CASES))
def test_linear_models_equal_the_whole_chain_system(name, monkeypatch):
    """:func:`dolfmb.statespace.linearize` builds its system through ``simulate.build_system`` (the
    body-local one from four bodies on): on both systems the descriptor matrices E, A_d, B_d, the
    operating point, the hold forces and the names are the same. E, A_d and B_d agree to round-off:
    measured at most 3.7e-16 of each matrix's largest entry (before E was taken from the Jacobians at
    a balanced shift, J(1) - J(0) lost 1.6e-7 of it on the stiff chain and 7.7e-13 on the free
    chain); tolerance 1e-13. The output rows C hold central differences (h = 1e-6) of the tip
    positions, whose round-off is 1e-16 / h: measured 9.3e-11; tolerance 1e-9."""
    from dolfmb import statespace

    models = on_both_systems(monkeypatch, lambda: statespace.linearize(LINEAR_CASES[name]()))
    old, new = models[System], models[BodySystem]
    assert isinstance(new.system, BodySystem)
    assert (old.state_names, old.input_names, old.output_names) == (new.state_names, new.input_names,
                                                                     new.output_names)
    for key, tolerance in (("E", 1e-13), ("A_d", 1e-13), ("B_d", 1e-13), ("C", 1e-9), ("x0", 1e-13),
                           ("u0", 1e-13)):
        a, b = getattr(old, key), getattr(new, key)
        assert a.shape == b.shape, key
        if a.size:
            assert np.abs(b - a).max() <= tolerance * max(np.abs(a).max(), 1e-300), key
    assert old.hold_forces.keys() == new.hold_forces.keys()
    for key, value in old.hold_forces.items():
        assert abs(new.hold_forces[key] - value) <= 1e-9 * max(1.0, abs(value)), key


def test_a_segmented_cantilever_has_the_whole_beams_frequencies():
    """The clamped Timoshenko beam of tests/test_clamped_beam.py (section "A": the two bending planes
    differ, torsion with its own constants) cut into 8 segments joined by fixed hinges, P4 x 2 cells
    each: its linear model, built body-local (8 bodies), has the natural frequencies of the whole
    beam, Huang's exact frequency equation for both planes and St Venant's torsion. At rest the
    paper's tip frames are exact to first order, so the linear model of the segments is the FE model
    of the continuous beam (16 cells P4). Measured: the 8 lowest frequencies (modes 1-4 of the x-y
    plane, 1-2 of x-z and of torsion) within 1.3e-8; tolerance 1e-7 as in test_clamped_beam (P4 x 12
    cells, <= 2.4e-8)."""
    from dolfmb import statespace
    from dolfmb.scene import FlexibleBody
    from tests.reference import timoshenko as tb
    from tests.test_clamped_beam import A, E, G, KX, KY, KZ, L, RHO, section

    segments, s = 8, section("A")
    parts = [FlexibleBody(name=f"segment{k + 1}", cells=2, degree=4, **{**s, "length": L / segments})
             for k in range(segments)]
    scene = Scene(name="segmented cantilever", base=Base(kind="clamped"), bodies=parts,
                  hinges=[Joint(kind="fixed") for _ in range(segments - 1)])
    model = statespace.linearize(scene)
    assert isinstance(model.system, BodySystem)
    exact = np.sort(np.concatenate([tb.clamped_free_frequencies(L, E, G, A, s["Iz"], RHO, KY, 4),
                                    tb.clamped_free_frequencies(L, E, G, A, s["Iy"], RHO, KZ, 4),
                                    tb.torsion_frequencies(L, KX, G, s["J"], s["Jxx"], 3)]))[:8]
    got = np.sort(statespace.modes(model, 12).frequency)[:8]
    np.testing.assert_allclose(got, exact, rtol=1e-7, atol=0)


def _mpirun() -> Path:
    mpirun = Path(sys.executable).with_name("mpirun")
    if not mpirun.exists():
        pytest.skip("no mpirun next to the Python interpreter (the MPICH wheel provides one)")
    return mpirun


def jacobian_error(system: BodySystem) -> float:
    """``|J v - central differences of F| / |differences|`` (max norms) of the body-local system at a
    random state, rate and direction (h = 1e-6, shift 37; the pinned end dofs, which stay zero in a
    run, are zero in the state). Collective: every rank returns the same number."""
    from petsc4py import PETSc

    from dolfmb.integrate import Integrator

    integrator = Integrator(system)
    integrator.set_time(0.01)
    rnd = PETSc.Random().create(system.comm)
    rnd.setSeed(7)
    Y = integrator.ts.getSolution().copy()
    Ydot, v = Y.duplicate(), Y.duplicate()
    for X, scale in ((Y, 0.3), (Ydot, 1.0), (v, 1.0)):
        X.setRandom(rnd)
        X.scale(scale)
        X.ghostUpdate(PETSc.InsertMode.INSERT, PETSc.ScatterMode.FORWARD)
        with X.localForm() as local:
            local.array[system._dirichlet_local] = 0.0
    shift, eps = 37.0, 1e-6
    system.load(Y, Ydot)
    system.assemble_jacobian(shift, integrator.J)
    Jv = Y.duplicate()
    integrator.J.mult(v, Jv)
    F = []
    for sign in (1.0, -1.0):
        Yp, Ydp = Y.copy(), Ydot.copy()
        Yp.axpy(sign * eps, v)
        Ydp.axpy(sign * eps * shift, v)
        for X in (Yp, Ydp):
            X.ghostUpdate(PETSc.InsertMode.INSERT, PETSc.ScatterMode.FORWARD)
        F.append(Y.duplicate())
        system.load(Yp, Ydp)
        system.assemble_residual(Yp, F[-1])
    fd = F[0].copy()
    fd.axpy(-1.0, F[1])
    fd.scale(0.5 / eps)
    error = fd.copy()
    error.axpy(-1.0, Jv)
    relative = error.norm(PETSc.NormType.INFINITY) / fd.norm(PETSc.NormType.INFINITY)
    integrator.destroy()
    return relative


#: run under mpirun: :func:`jacobian_error` of two scenes, in parallel
JACOBIAN_CHECK = """\
import sys
sys.path.insert(0, {root!r})
sys.path.insert(0, {tests!r})
import dolfmb
from mpi4py import MPI
from dolfmb.bodysystem import BodySystem
from test_bodysystem import jacobian_error
import scenes
for make, conservative in ((scenes.four_link_arm, False), (scenes.free_chain, True)):
    relative = jacobian_error(BodySystem(make(1e-3, 0.01), MPI.COMM_WORLD, conservative=conservative))
    if MPI.COMM_WORLD.rank == 0:
        print("relative", make.__name__, relative, flush=True)
"""


@pytest.mark.parametrize("frames", ["paper", "exact"])
@pytest.mark.parametrize("case", ["four_link_arm", "free_chain"])
def test_body_local_jacobian_matches_central_differences(case, frames):
    """Serial, with either kind of tip frame, at a random state (tip rotations up to 0.3 rad, where the exact
    frames' rotation and tangent map are far from the paper's linear ones): J v against central
    differences of the residual. Measured 6.3e-11 / 6.0e-11 (four-link arm, paper / exact) and
    4.8e-11 / 6.1e-11 (free chain); tolerance 1e-9."""
    make, conservative = {"four_link_arm": (scenes.four_link_arm, False), "free_chain": (scenes.free_chain, True)}[case]
    scene = make(1e-3, 0.01)
    scene.model.tip_frames = frames
    assert jacobian_error(BodySystem(scene, conservative=conservative)) <= 1e-9


@pytest.mark.mpi
def test_body_local_jacobian_under_mpirun_matches_central_differences(tmp_path):
    """On 2 ranks each rank assembles its share of the body-local Jacobian (its FE rows, its cells'
    part of the global rows, the chain's replicated terms once): J v equals central differences of
    the parallel residual (h = 1e-6) for the four-link arm (alpha rate) and the free chain (midpoint
    rate). Measured 5.7e-11 and 7.8e-11 of the largest entry (serial: 3.4e-11, 5.5e-11), the
    truncation and round-off of the difference quotient; tolerance 1e-9."""
    script = tmp_path / "jacobian.py"
    script.write_text(JACOBIAN_CHECK.format(root=str(ROOT), tests=str(ROOT / "tests")))
    out = subprocess.run([str(_mpirun()), "-n", "2", sys.executable, str(script)], capture_output=True, text=True,
                         timeout=600, cwd=ROOT, check=True).stdout
    found = [line.split() for line in out.splitlines() if line.startswith("relative")]
    assert [name for _, name, _ in found] == ["four_link_arm", "free_chain"], out
    for _, name, relative in found:
        assert float(relative) <= 1e-9, (name, relative)


def serial_and_parallel_runs(script: Path, tmp_path: Path) -> tuple:
    """The results of ``script OUT.npz`` (a run that writes its results to its first argument) under
    mpirun -n 1 and -n 2, both complete."""
    for n, name in ((1, "serial.npz"), (2, "parallel.npz")):
        subprocess.run([str(_mpirun()), "-n", str(n), sys.executable, str(script), str(tmp_path / name)],
                       check=True, timeout=600, cwd=ROOT, capture_output=True)
    serial, parallel = np.load(tmp_path / "serial.npz"), np.load(tmp_path / "parallel.npz")
    assert bool(serial["complete"]) and bool(parallel["complete"])
    return serial, parallel


def scene_runs_serial_and_parallel(scene: str, tmp_path: Path) -> tuple:
    """The results of ``simulate(scenes.<scene>)`` (a call of ``tests/scenes.py``, as text) under
    mpirun -n 1 and -n 2 (:func:`serial_and_parallel_runs`)."""
    script = tmp_path / "run.py"
    script.write_text(f"import sys\nsys.path.insert(0, {str(ROOT)!r})\nsys.path.insert(0, {str(ROOT / 'tests')!r})\n"
                      "from dolfmb.simulate import simulate\nimport scenes\n"
                      f"simulate(scenes.{scene}, sys.argv[1], progress=False)\n")
    return serial_and_parallel_runs(script, tmp_path)


@pytest.mark.mpi
def test_body_local_run_under_mpirun_equals_serial(tmp_path):
    """A four-body run (simulate builds the body-local system on every rank count) under mpirun -n 2
    gives the serial channels to 1e-10, as the whole-chain system does (tests/test_dynamics.py).
    Measured: 9.2e-12 of the channel's scale (base angular velocity), the same Newton iterations."""
    serial, parallel = scene_runs_serial_and_parallel("four_link_arm(5e-4, 0.01)", tmp_path)
    assert int(serial["cost_newton_iterations"]) == int(parallel["cost_newton_iterations"])
    assert_channels_equal(serial, parallel, 1e-10)


def tube_chain_run(steps: int = 12, **solver) -> dict:
    """``steps`` steps of the chain of ten tubes of benchmarks/step_cost.py (4 P2 cells per tube, exact
    tip frames, generalized-alpha, dt = 1 ms; ``solver``: fields of its Solver): the final state
    (monolithic vector) in units of Newton's update scales (dolfmb.integrate.update_scales), Newton
    iterations, tip corrections, Jacobians, the Schur complement's factorisations and column refreshes."""
    from benchmarks.step_cost import chain_scene
    from dolfmb.integrate import Integrator

    scene = chain_scene(10, 4, 2, t_end=steps * 1e-3)
    scene.solver = dataclasses.replace(scene.solver, **solver)
    integrator = Integrator(BodySystem(scene, conservative=False))
    try:
        for _ in range(steps):
            integrator.step()
        return {"state": integrator.x.getArray() * integrator._update_weights.getArray(),
                "newton": integrator.newton_iterations_total, "corrections": integrator.tip_corrections,
                "jacobians": integrator.jacobian_refreshes,
                "factorisations": 0 if integrator.schur is None else integrator.schur.factorisations,
                "refreshes": integrator.column_refreshes}
    finally:
        integrator.destroy()


def test_tip_correction_same_solution_fewer_newton_iterations():
    """The ten-tube chain, whose lagged Newton iteration slows down through the tips' torsion: with
    the tip correction (dolfmb.integrate.TIP_CORRECTION_RATIO) Newton takes fewer iterations to the
    same solution. Both runs solve the same discrete equations to Newton's tolerance (newton_tol 1e-9:
    each step's last update moved no unknown by more than 1e-9 of its update scale), so their states
    agree to that, in those scales, over 12 steps, not to round-off. Measured: 128 -> 87 Newton
    iterations (0.68), 0 -> 34 corrections; largest state difference 5.1e-10 update scales; tolerance
    1.2e-8 (12 steps x the Newton tolerance). With the LU: the Schur complement's column refresh
    (dolfmb.integrate.COLUMN_REFRESH_RATIO) alone takes this chain to 87 iterations too."""
    off = tube_chain_run(tip_correction=False, linear_solver="lu")
    on = tube_chain_run(tip_correction=True, linear_solver="lu")
    state_off, newton_off, corrections_off = off["state"], off["newton"], off["corrections"]
    state_on, newton_on, corrections_on = on["state"], on["newton"], on["corrections"]
    difference = np.abs(state_on - state_off).max()
    print(f"Newton iterations {newton_off} -> {newton_on}, corrections {corrections_off} -> {corrections_on}, "
          f"state difference {difference:.2g} update scales")
    assert corrections_off == 0 and corrections_on > 0
    assert newton_on <= 0.85 * newton_off
    assert difference <= 12 * 1e-9


def test_tip_correction_backs_off_where_it_does_not_pay():
    """The planar two-link arm of demos/two_link_arm.toml with generalized-alpha: its lagged Newton
    goes stale in the fields' in-plane section rotation rates, not at the tip, so the tip correction
    does not shrink the residual (measured: 1.00 of the residual before it, against ~0.03 on the tube
    chains) and backs off (TIP_CORRECTION_BACKOFF): a step's first correction at most in steps 1, 3,
    6, 11, 20, 37 (waits of 1, 2, 4, 8, 16 steps), so at most 6 corrections over 40 steps (measured:
    1; without the backoff 6 per step); the Newton iterations of the run without it, up to one (a
    correction that did not pay still moved its iterate, which can end that step's Newton one
    iteration later; measured: the same); the same states to the Newton tolerance (in update scales,
    as in test_tip_correction_same_solution_fewer_newton_iterations). The backoff is part of the
    Integrator's continuation, so a resumed run backs off alike."""
    import dataclasses

    from dolfmb.integrate import Integrator
    from dolfmb.scene import load_scene

    runs = {}
    for tip_correction in (False, True):
        scene = load_scene(ROOT / "demos" / "two_link_arm.toml")
        scene.solver = dataclasses.replace(scene.solver, method="alpha", t_end=0.08, tip_correction=tip_correction)
        integrator = Integrator(BodySystem(scene, conservative=False))
        for _ in range(40):
            integrator.step()
        runs[tip_correction] = (integrator.x.getArray() * integrator._update_weights.getArray(),
                                integrator.newton_iterations_total, integrator.tip_corrections,
                                integrator.continuation())
        if tip_correction:
            state = runs[True][3]
            resumed = Integrator(BodySystem(scene, conservative=False))
            resumed.resume(state["time"], state["step"], state["jacobian_calls"], state["jacobian_time"],
                           state["jacobian_shift"], state["vectors"], state["tip_backoff"], state["tip_wait"])
            assert (resumed._tip_backoff, resumed._tip_wait) == (state["tip_backoff"], state["tip_wait"])
            resumed.destroy()
        integrator.destroy()
    (state_off, newton_off, corrections_off, _), (state_on, newton_on, corrections_on, kept) = runs[False], runs[True]
    print(f"corrections {corrections_on}, backoff {kept['tip_backoff']}, Newton iterations {newton_off} -> "
          f"{newton_on}, state difference {np.abs(state_on - state_off).max():.2g} update scales")
    assert corrections_off == 0 and 1 <= corrections_on <= 6 and kept["tip_backoff"] >= 1
    assert newton_on <= newton_off + 1
    assert np.abs(state_on - state_off).max() <= 40 * 1e-9
