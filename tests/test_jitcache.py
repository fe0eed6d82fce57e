"""The process's memory of loaded JIT modules (:mod:`dolfmb.jitcache`)."""

from __future__ import annotations

import importlib.machinery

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
