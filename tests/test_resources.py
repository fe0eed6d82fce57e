"""A process can run scene after scene: a finished run frees its mesh, and with it the mesh's MPI
communicators (MPICH aborts a process that holds 2048 of them; dolfmb.compat tells how a run's forms
once kept them all, ~13 per run, until a test worker died after ~150 runs)."""

from __future__ import annotations

import functools
import gc

import scenes

import dolfmb  # noqa: F401  (loads the wheel's PETSc before dolfinx)
import dolfinx
from dolfmb.simulate import simulate


def _live_meshes() -> int:
    """Meshes alive once the collector has nothing more to free (a collection can free what makes more
    garbage, e.g. objects whose finalizers drop the last reference to others: collect to a fixed point)."""
    for _ in range(10):
        if gc.collect() == 0:
            break
    return sum(isinstance(obj, dolfinx.mesh.Mesh) for obj in gc.get_objects())


def test_a_finished_run_frees_its_mesh():
    """Two runs of a scene with the predictor and the form refresh at work leave no mesh behind
    (measured: one mesh per run was kept on CPython 3.13.0 without dolfmb.compat). Fewer meshes after
    the runs than before is no leak: in a test worker the count before holds what earlier tests left
    (a suite measured 32 before and 31 after, once)."""
    simulate(scenes.stiffened_arm(1e-3, 0.01), progress=False)  # whatever the first run loads for good
    before = _live_meshes()
    for _ in range(2):
        simulate(scenes.stiffened_arm(1e-3, 0.01), progress=False)
    assert _live_meshes() <= before


def test_no_singledispatchmethod_keeps_a_per_instance_cache():
    """UFL's traversers (made when dolfmb and UFL are imported) and any made later dispatch without
    the per-instance cache of CPython 3.13.0/3.13.1 (python/cpython#127750)."""
    later = functools.singledispatchmethod(lambda self, arg: arg)
    gc.collect()
    made = [obj for obj in gc.get_objects() if type(obj) is functools.singledispatchmethod]
    assert later in made and len(made) > 1
    assert all(getattr(obj, "_method_cache", None) is None for obj in made)
