"""The process's memory of loaded JIT modules (:mod:`dolfmb.jitcache`)."""

from __future__ import annotations

import importlib.machinery
import json
import subprocess
import sys
from pathlib import Path

import dolfmb.system  # noqa: F401  (puts the memory in place, as every run does)
import ffcx.codegeneration.jit as ffcx_jit
import numpy as np
import pytest
import ufl
from dolfinx import fem, mesh
from dolfmb import jitcache
from dolfmb.jitcache import remember_loaded_modules
from mpi4py import MPI


def _mass_form(cells: int, density: float):
    msh = mesh.create_interval(MPI.COMM_SELF, cells, [0.0, 1.0])
    V = fem.functionspace(msh, ("Lagrange", 2))
    u = fem.Function(V)
    u.interpolate(lambda x: x[0] ** 2)
    rho = fem.Constant(msh, density)
    # a form no other test compiles: its module is looked up (or compiled) here
    return fem.form(rho * u**3 * ufl.sin(u) * ufl.dx)


def _finders_made(monkeypatch) -> list:
    """Every importlib FileFinder made from now on (FFCx makes one per cached-module lookup)."""
    made = []

    class CountingFinder(importlib.machinery.FileFinder):
        def __init__(self, *args, **kwargs):
            made.append(args[0])
            super().__init__(*args, **kwargs)

    monkeypatch.setattr(importlib.machinery, "FileFinder", CountingFinder)
    return made


def test_a_module_found_once_is_not_looked_for_again(monkeypatch):
    """Forms of one signature on three meshes: the first may compile or load its module, the later ones
    take it from memory, without a finder over the cache directory (FFCx alone makes one per form, whose
    listing of the directory is what cost); each form assembles its own value."""
    assert remember_loaded_modules()
    first = _mass_form(8, 2.0)
    second = _mass_form(16, 3.0)  # found by FFCx once (the first one compiled or loaded it)
    made = _finders_made(monkeypatch)
    third = _mass_form(4, 1.0)
    assert made == []
    assert third.module is second.module
    monkeypatch.setattr(ffcx_jit, "get_cached_module", ffcx_jit.get_cached_module.__wrapped__)  # FFCx's own
    _mass_form(4, 1.0)
    assert len(made) == 1  # the check can fail: without the memory, a finder again
    x = np.linspace(0.0, 1.0, 20001)
    exact = np.trapezoid(x**6 * np.sin(x**2), x)  # u = x^2 is exact in P2
    for form, density in ((first, 2.0), (second, 3.0), (third, 1.0)):
        assert abs(fem.assemble_scalar(form) - density * exact) < 1e-6 * density * exact


def test_a_module_compiled_before_is_loaded_by_its_file_name(monkeypatch):
    """A module compiled before (in another process, or here and forgotten) is loaded from its file
    by name, without a finder over the cache directory (whose listing is what cost); the form
    assembles its value. Without that, FFCx's lookup makes a finder for it (the check can fail)."""
    assert remember_loaded_modules()
    _mass_form(8, 2.0)  # compiled or loaded: on disk now, with FFCx's ready marker
    memory = ffcx_jit.get_cached_module._dolfmb_memory
    kept = dict(memory)
    try:
        memory.clear()  # as in a new process
        made = _finders_made(monkeypatch)
        form = _mass_form(4, 1.0)
        assert made == []
        x = np.linspace(0.0, 1.0, 20001)
        exact = np.trapezoid(x**6 * np.sin(x**2), x)  # u = x^2 is exact in P2
        assert abs(fem.assemble_scalar(form) - exact) < 1e-6 * exact
        memory.clear()
        monkeypatch.setattr(jitcache, "_compiled_module", lambda *args: None)
        _mass_form(4, 1.0)
        assert len(made) == 1
    finally:
        memory.update(kept)


def test_an_ffcx_of_another_lookup_is_left_alone(monkeypatch):
    """A lookup of another signature (another FFCx) is not wrapped: the memory is off, FFCx as it is."""
    def other(module_name, object_names, cache_dir):
        return None, None

    monkeypatch.setattr(ffcx_jit, "get_cached_module", other)
    assert not remember_loaded_modules()
    assert ffcx_jit.get_cached_module is other


def _derivative_forms():
    """dF/du of F = u^2 v dx (nonvanishing) and dF/dc of a coefficient c that F does not hold (vanishes)."""
    msh = mesh.create_interval(MPI.COMM_SELF, 4, [0.0, 1.0])
    V = fem.functionspace(msh, ("Lagrange", 1))
    u, c, v = fem.Function(V), fem.Function(V), ufl.TestFunction(V)
    F = u**2 * v * ufl.dx
    return ufl.derivative(F, u, ufl.TrialFunction(V)), ufl.derivative(F, c, ufl.TrialFunction(V))


def test_which_derivative_forms_vanish_is_kept_on_disk(tmp_path, monkeypatch):
    """The answer of the first expansion is written beside the JIT cache; a new process (memory cleared) reads
    it without expanding again; a damaged record is expanded and written again."""
    monkeypatch.setattr(jitcache, "_vanishing_directory", lambda: tmp_path)
    monkeypatch.setattr(jitcache, "_VANISHES", {})
    nonzero, zero = _derivative_forms()
    assert jitcache.nonvanishing(nonzero) is nonzero and jitcache.nonvanishing(zero) is None
    assert (tmp_path / nonzero.signature()).read_text() == "nonvanishing"
    assert (tmp_path / zero.signature()).read_text() == "vanishes"
    assert not list(tmp_path.glob(".tmp-*"))

    def no_expansion(form):
        raise AssertionError("expanded again")

    monkeypatch.setattr(jitcache, "_VANISHES", {})
    monkeypatch.setattr(jitcache.ufl.algorithms, "expand_derivatives", no_expansion)
    nonzero, zero = _derivative_forms()  # a new run's forms: the same signatures
    assert jitcache.nonvanishing(nonzero) is nonzero and jitcache.nonvanishing(zero) is None
    monkeypatch.undo()

    monkeypatch.setattr(jitcache, "_vanishing_directory", lambda: tmp_path)
    monkeypatch.setattr(jitcache, "_VANISHES", {})
    (tmp_path / zero.signature()).write_text("vanish")  # cut short
    assert jitcache.nonvanishing(zero) is None
    assert (tmp_path / zero.signature()).read_text() == "vanishes"


def test_an_unwritable_record_directory_is_only_not_used(tmp_path, monkeypatch):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setattr(jitcache, "_vanishing_directory", lambda: blocker / "records")  # cannot be made
    monkeypatch.setattr(jitcache, "_VANISHES", {})
    nonzero, zero = _derivative_forms()
    assert jitcache.nonvanishing(nonzero) is nonzero and jitcache.nonvanishing(zero) is None


def _residual(cells: int, scale: float, order: str, comm=MPI.COMM_SELF):
    """F = (rho u^3 v + sin(w) u) phi dx on P2 over ``cells`` cells, coefficients made in ``order`` (UFL
    numbers them in that order), each its own function of x, and rho; with the constant shift."""
    msh = mesh.create_interval(comm, cells, [0.0, 1.0])
    V = fem.functionspace(msh, ("Lagrange", 2))
    made = {name: fem.Function(V, name=name) for name in order}
    for k, name in enumerate("uvw"):
        made[name].interpolate(lambda x, k=k: scale * (1.0 + k + x[0]) ** (k + 1))
    rho, shift = fem.Constant(msh, 2.0 * scale), fem.Constant(msh, 7.0 + scale)
    u, v, w = (made[name] for name in "uvw")
    F = (rho * u**3 * v + ufl.sin(w) * u) * ufl.TestFunction(V) * ufl.dx
    return F, V, (u, v, w), shift


def test_a_compiled_derivative_is_bound_to_each_forms_own_coefficients(monkeypatch):
    """dF/du + shift dF/dv (and dF/dv alone) through compiled_derivative against DOLFINx's own form of
    the same derivative: on a later form of the same signature (another mesh and data) nothing is
    derived again and the compiled kernel takes that form's coefficients and constants; a form whose
    coefficients were made in another order has another signature, and a derivative by another
    variable another key: both are derived afresh. Every matrix equals DOLFINx's to round-off."""
    monkeypatch.setattr(jitcache, "_DERIVED", {})
    derived = []

    def check(cells, scale, order, by_v_alone=False):
        F, V, (u, v, w), shift = _residual(cells, scale, order)
        trial = ufl.TrialFunction(V)

        def derive():
            derived.append(order)
            if by_v_alone:
                return ufl.derivative(F, v, trial)
            return ufl.derivative(F, u, trial) + shift * ufl.derivative(F, v, trial)

        variables, extra = ((v,), ()) if by_v_alone else ((u, v), (shift,))
        got = jitcache.compiled_derivative(F, variables, ("test: d/du + shift d/dv", None), derive, (V, V), extra)
        expected = fem.form(derive())
        derived.pop()  # the reference's own derive() call
        a, b = (fem.assemble_matrix(form).to_dense() for form in (got, expected))
        assert np.max(np.abs(a - b)) <= 1e-13 * np.max(np.abs(b))

    check(4, 1.0, "uvw")
    assert derived == ["uvw"]
    check(7, 0.5, "uvw")  # the same signature: bound, not derived
    assert derived == ["uvw"]
    check(7, 0.5, "wvu")  # another count order: another signature
    assert derived == ["uvw", "wvu"]
    check(5, 0.3, "uvw", by_v_alone=True)  # by another variable
    assert derived == ["uvw", "wvu", "uvw"]


def test_a_vanishing_derivative_is_none_and_remembered(monkeypatch):
    """A derivative by a coefficient the form does not hold vanishes: None, and not derived again."""
    monkeypatch.setattr(jitcache, "_DERIVED", {})
    derived = []
    for cells in (3, 6):
        F, V, (u, v, w), shift = _residual(cells, 1.0, "uvw")
        other = fem.Function(V)
        block = jitcache.compiled_derivative(F, (other,), ("test: d/dother", None), lambda: derived.append(1) or
                                             ufl.derivative(F, other, ufl.TrialFunction(V)), (V, V))
        assert block is None
    assert derived == [1]


def test_a_compiled_derivative_is_found_on_disk_by_a_new_process(tmp_path, monkeypatch):
    """The record beside the JIT cache (its module, form object, the places of its coefficients and
    constants) lets a new process (memory cleared) bind the compiled derivative without deriving it;
    its matrix equals DOLFINx's form of the same derivative. A damaged record, or one whose module
    is not in the cache or holds no such form, is derived again and written anew; a vanishing one
    is recorded as such."""
    real = jitcache._derivative_record
    monkeypatch.setattr(jitcache, "_derivative_record", lambda key, options: (tmp_path, real(key, options)[1]))
    derived = []

    def check(cells, scale, by_v_alone=False):
        monkeypatch.setattr(jitcache, "_DERIVED", {})  # a new process
        F, V, (u, v, w), shift = _residual(cells, scale, "uvw")
        trial = ufl.TrialFunction(V)

        def derive():
            derived.append(cells)
            return ufl.derivative(F, v, trial) if by_v_alone else (ufl.derivative(F, u, trial)
                                                                   + shift * ufl.derivative(F, v, trial))

        variables, extra = ((v,), ()) if by_v_alone else ((u, v), (shift,))
        got = jitcache.compiled_derivative(F, variables, ("test: d/du + shift d/dv", "source"), derive, (V, V), extra)
        expected = fem.form(derive())
        derived.pop()
        a, b = (fem.assemble_matrix(form).to_dense() for form in (got, expected))
        assert np.max(np.abs(a - b)) <= 1e-13 * np.max(np.abs(b))

    check(4, 1.0)
    (path,) = [p for p in tmp_path.iterdir() if not p.name.startswith(".tmp")]
    assert derived == [4] and json.loads(path.read_text())["coefficients"]
    check(6, 0.7)  # from the record
    assert derived == [4]
    path.write_text('{"module": "libffcx_forms_')  # cut short
    check(6, 0.7)
    assert derived == [4, 6] and "form" in json.loads(path.read_text())
    record = json.loads(path.read_text())
    path.write_text(json.dumps({**record, "module": "libffcx_forms_not_compiled"}))
    check(5, 0.4)
    assert derived == [4, 6, 5] and json.loads(path.read_text()) == record
    path.write_text(json.dumps({**record, "form": "form_not_in_the_module"}))
    check(5, 0.4)
    assert derived == [4, 6, 5, 5] and json.loads(path.read_text()) == record

    monkeypatch.setattr(jitcache, "_DERIVED", {})
    F, V, _, _ = _residual(3, 1.0, "uvw")
    other = fem.Function(V)
    assert jitcache.compiled_derivative(F, (other,), ("test: d/dother", "source"),
                                        lambda: ufl.derivative(F, other, ufl.TrialFunction(V)), (V, V)) is None
    (vanishing,) = [p for p in tmp_path.iterdir() if p != path and not p.name.startswith(".tmp")]
    assert json.loads(vanishing.read_text()) == {"vanishes": True}
    assert not list(tmp_path.glob(".tmp-*"))


def test_a_derivation_is_named_by_its_source():
    """Two derivations of other source, or of other helpers' source, have other kinds: a record made by
    other code is not taken."""
    def first(form):
        return 2 * form

    def second(form):
        return 3 * form

    assert jitcache.derivation(first)[1] != jitcache.derivation(second)[1]
    assert jitcache.derivation(first, "a")[0] != jitcache.derivation(first, "b")[0]
    assert len({jitcache.derivation(first)[1], jitcache.derivation(first, helpers=(first,))[1],
                jitcache.derivation(first, helpers=(second,))[1]}) == 3
    assert jitcache.derivation(len)[1] is None  # no source to read: in memory only
    assert jitcache.derivation(first, helpers=(len,))[1] is None


def _strain_force(cells: int):
    """d/de (1/2 k e^2) at e = u' (a ufl.variable, as forms.section_resultants differentiates), P2
    nodes of an interval of ``cells`` cells, u = x^2 (exact in P2)."""
    msh = mesh.create_interval(MPI.COMM_SELF, cells, [0.0, 1.0])
    V = fem.functionspace(msh, ("Lagrange", 2))
    u = fem.Function(V)
    u.interpolate(lambda x: x[0] ** 2)
    stiffness = fem.Constant(msh, 3.0)
    strain = ufl.variable(u.dx(0))
    return ufl.diff(0.5 * stiffness * strain**2, strain), V, msh


def test_an_expression_with_variables_has_one_name_in_every_build():
    """FFCx names an expression's module with its variables' process-wide labels, so every build of
    an expression with a ufl.variable compiled anew. Two builds of the same expression: its name
    through jitcache.expression is the same both times (FFCx's own, of the expression as given, is
    not), and its values are the exact 2 k x at the nodes."""
    import ffcx.naming

    names, raw = [], []
    for cells in (3, 5):
        expr, V, msh = _strain_force(cells)
        points = V.element.interpolation_points
        compiled = jitcache.expression(expr, points)
        names.append(ffcx.naming.expression_name((compiled.ufl_expression, points), "dolfmb"))
        raw.append(ffcx.naming.expression_name((expr, points), "dolfmb"))
        values = compiled.eval(msh, np.arange(cells, dtype=np.int32)).ravel()
        x = fem.Function(V)
        x.interpolate(lambda x: x[0])
        nodes = x.x.array[V.dofmap.list].ravel()
        assert np.max(np.abs(values - 6.0 * nodes)) <= 1e-12 * 6.0
    assert names[0] == names[1]
    assert raw[0] != raw[1]  # the check can fail: without resolving the variables, another name


#: run under mpirun -n 2: rank 1 alone has compiled the derivative (a build on its own communicator),
#: then both ranks build it on theirs; the matrix against DOLFINx's own form of the derivative
RANKS_DISAGREE = """\
import sys
sys.path.insert(0, {tests!r})
import dolfmb
import ufl
from dolfinx import fem
from dolfinx.fem import petsc as fem_petsc
from mpi4py import MPI
from dolfmb import jitcache
from test_jitcache import _residual

def block(cells, comm):
    F, V, (u, v, w), shift = _residual(cells, 1.0 + comm.size, "uvw", comm)
    trial = ufl.TrialFunction(V)
    derive = lambda: ufl.derivative(F, u, trial) + shift * ufl.derivative(F, v, trial)
    return jitcache.compiled_derivative(F, (u, v), ("test: ranks", None), derive, (V, V), (shift,)), derive

world = MPI.COMM_WORLD
if world.rank == 1:
    block(4, MPI.COMM_SELF)
got, derive = block(8, world)
norms = []
for form in (got, fem.form(derive())):
    A = fem_petsc.assemble_matrix(form)
    A.assemble()
    norms.append(A.norm())
    A.destroy()
if world.rank == 0:
    print("norms", *norms)
"""


@pytest.mark.mpi
def test_ranks_that_know_a_derivative_and_ranks_that_do_not_compile_it_together(tmp_path):
    """Under mpirun -n 2, rank 1 alone has the compiled derivative in memory (a build on its own
    communicator); a build on both ranks then compiles it on both (DOLFINx's JIT is collective: a rank
    binding while the other compiles would hang) and its matrix is DOLFINx's own (Frobenius norms to
    round-off)."""
    mpirun = Path(sys.executable).with_name("mpirun")
    if not mpirun.exists():
        pytest.skip("no mpirun next to the Python interpreter (the MPICH wheel provides one)")
    script = tmp_path / "ranks.py"
    script.write_text(RANKS_DISAGREE.format(tests=str(Path(__file__).parent)))
    out = subprocess.run([str(mpirun), "-n", "2", sys.executable, str(script)], capture_output=True, text=True,
                         timeout=120, check=True).stdout
    (line,) = [line.split() for line in out.splitlines() if line.startswith("norms")]
    got, expected = float(line[1]), float(line[2])
    assert abs(got - expected) <= 1e-13 * expected, out
