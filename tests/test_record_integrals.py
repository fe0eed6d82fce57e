"""A record's integrals (energies, momenta) of the whole-chain system in one assembly
(:func:`dolfmb.system.stacked_integrals`): the same numbers as each form assembled alone, serial and
under mpirun."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import dolfmb  # noqa: F401  (loads the wheel's PETSc before dolfinx)
from tests.helpers import serial_and_parallel

ROOT = Path(__file__).resolve().parents[1]


def hub_scene():
    """A free rigid hub with a flexible appendage under gravity, moving (whole-chain system)."""
    from dolfmb.scene import Model

    from tests.scenes import hub_with_appendage

    scene = hub_with_appendage(2e-3, 0.02)
    scene.model = Model(gravity=(0.0, -9.81, 0.0))
    return scene


def test_stacked_integrals_equal_each_form_assembled_alone():
    from dolfinx import fem
    from mpi4py import MPI

    from dolfmb.integrate import Integrator
    from dolfmb.simulate import build_system
    from dolfmb.system import System

    system = build_system(hub_scene(), MPI.COMM_WORLD, True)
    assert isinstance(system, System) and system.potential is not None
    integrator = Integrator(system)
    for _ in range(5):  # a state with rates, deflections and a turned hub
        integrator.step()
    kinetic, strain, potential, momenta = system.outputs().integrals()
    forms = (system.T, system.V, system.potential, *system.momentum_forms)
    alone = np.array([MPI.COMM_WORLD.allreduce(fem.assemble_scalar(fem.form(f)), op=MPI.SUM) for f in forms])
    stacked = np.array([kinetic, strain, potential, *momenta])
    # each integral to round-off of its own size (measured <= 4.4e-16; the strain energy is ~1e-7 of the
    # potential here, so one tolerance for all would not see it)
    np.testing.assert_allclose(stacked, alone, rtol=1e-12, atol=0)


def test_stacked_integrals_with_zero_components_and_what_they_refuse():
    import ufl
    from dolfinx import fem, mesh
    from mpi4py import MPI

    from dolfmb.system import stacked_integrals

    msh = mesh.create_unit_interval(MPI.COMM_WORLD, 4)
    u = fem.Function(fem.functionspace(msh, ("Lagrange", 1)))
    assert np.array_equal(stacked_integrals([None, u * ufl.dx, None], msh)(), [0.0, 0.0, 0.0])  # u = 0
    u.x.array[:] = 2.0
    assert np.allclose(stacked_integrals([None, u * ufl.dx, None], msh)(), [0.0, 2.0, 0.0], rtol=1e-14, atol=0)
    with pytest.raises(ValueError, match="an interior_facet integral has no cell to sum in"):
        stacked_integrals([u * ufl.dx, ufl.avg(u) * ufl.dS], msh)
    with pytest.raises(ValueError, match="scalar forms only"):
        stacked_integrals([u * ufl.TestFunction(u.function_space) * ufl.dx], msh)
    tags = [mesh.meshtags(msh, 1, np.arange(4, dtype=np.int32), np.full(4, k, dtype=np.int32)) for k in (1, 2)]
    with pytest.raises(ValueError, match="cell integrals on different subdomain data"):
        stacked_integrals([u * ufl.dx(1, subdomain_data=tags[0]), u * ufl.dx(2, subdomain_data=tags[1])], msh)


@pytest.mark.mpi
def test_record_integrals_under_mpirun_equal_serial(tmp_path):
    script = tmp_path / "run.py"
    script.write_text(
        "import sys\n"
        f"sys.path.insert(0, {str(ROOT)!r})\n"
        "from dolfmb.simulate import simulate\n"
        "from mpi4py import MPI\n"
        "from dolfmb.simulate import build_system\n"
        "from tests.test_record_integrals import hub_scene\n"
        "cells = build_system(hub_scene(), MPI.COMM_WORLD, True).bm.mesh.topology.index_map(1).size_local\n"
        "assert min(MPI.COMM_WORLD.allgather(cells)) > 0, 'a rank without cells'\n"
        "simulate(hub_scene(), sys.argv[1], progress=False)\n"
    )
    serial, parallel = serial_and_parallel(script, tmp_path)
    for key in ("kinetic", "strain", "potential", "linear_momentum", "angular_momentum"):
        scale = max(np.abs(serial[key]).max(), 1e-30)
        assert np.abs(serial[key]).max() > 0, key
        assert np.abs(serial[key] - parallel[key]).max() <= 1e-10 * scale, key
