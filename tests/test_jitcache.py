"""The process's memory of loaded JIT modules (:mod:`dolfmb.jitcache`)."""

from __future__ import annotations

import dolfmb.system  # noqa: F401  (puts the memory in place, as every run does)
import ffcx.codegeneration.jit as ffcx_jit
import numpy as np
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


def test_a_module_found_once_comes_from_memory():
    """Two forms of one signature on two meshes: the second gets the module object the first loaded (FFCx
    alone loads the extension again: another module object), and each assembles its own value."""
    assert remember_loaded_modules()
    first, second = _mass_form(8, 2.0), _mass_form(16, 3.0)  # the first may compile, the second finds it
    third = _mass_form(4, 1.0)
    assert second.module is third.module
    memory = ffcx_jit.get_cached_module._dolfmb_memory
    assert any(found[1] is third.module for found in memory.values())
    x = np.linspace(0.0, 1.0, 20001)
    exact = np.trapezoid(x**6 * np.sin(x**2), x)  # u = x^2 is exact in P2
    for form, density in ((first, 2.0), (second, 3.0), (third, 1.0)):
        assert abs(fem.assemble_scalar(form) - density * exact) < 1e-6 * density * exact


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
