"""The process's memory of loaded JIT modules (:mod:`dolfmb.jitcache`)."""

from __future__ import annotations

import dolfmb.system  # noqa: F401  (puts the memory in place, as every run does)
import ffcx.codegeneration.jit as ffcx_jit
import numpy as np
import ufl
from dolfinx import fem, mesh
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
