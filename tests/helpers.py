"""Small shared builders for the FE tests of single clamped beams.

``cantilever`` builds the :class:`dolfmb.system.System` of one clamped-free
flexible body; ``modes`` classifies the eigenmodes of its rest matrices by the
fields that carry their kinetic energy; ``tip_response`` applies a tip load.
``serial_and_parallel`` runs a script that writes a results file on 1 and on 2 MPI ranks.

Elastic dofs (see :mod:`dolfmb.linear`): the interior field dofs, interleaved
per node in the order (u_y, u_z, psi_x, psi_y, psi_z), then the tip values of
the active fields in the same order (psi_x is dropped when torsion is off).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

import dolfmb  # noqa: F401  (loads the wheel's PETSc before dolfinx)
from dolfmb.coupling import active_fields
from dolfmb.linear import rest_matrices, static_response
from dolfmb.scene import Base, FlexibleBody, Model, Scene
from dolfmb.system import System

#: fields of each motion group: bending in x-y (u_y, psi_z), in x-z (u_z, psi_y), torsion (psi_x),
#: axial (u_x, when the model has it)
GROUPS = {"xy": (0, 4), "xz": (1, 3), "torsion": (2,), "axial": (5,)}


def cantilever(model: Model | None = None, **body) -> System:
    """System of one flexible body (keyword arguments of FlexibleBody), clamped at x = 0."""
    scene = Scene(name="cantilever", model=model or Model(), base=Base(kind="clamped"),
                  bodies=[FlexibleBody(name="beam", **body)])
    return System(scene)


def components(system: System) -> np.ndarray:
    """Field component (0..4, 5 = u_x) of every elastic dof."""
    n_nodes = system.spaces[0].dofmap.index_map.size_local
    return np.concatenate([np.tile(np.arange(system.bm.n_fields), n_nodes), active_fields(system.scene)])


def modes(system: System, n: int = 24, share: float = 1.0 - 1e-9) -> dict[str, np.ndarray]:
    """The ``n`` lowest natural frequencies (rad/s), split by group of ``GROUPS``.

    Solved as ``K x = omega^2 M x``; when M is singular (no rotatory inertia)
    as ``M x = mu K x``, mu = 1/omega^2 (K is positive definite for a clamped
    beam), dropping the massless modes mu = 0.  Each eigenvector goes to the
    group that holds more than ``share`` of its kinetic energy x^T M x; one
    that no group dominates (planes or torsion coupled) raises AssertionError.
    """
    M, K, free = rest_matrices(system)
    Mf, Kf = M[np.ix_(free, free)], K[np.ix_(free, free)]
    n = min(n, free.size)
    try:
        lam, X = scipy.linalg.eigh(Kf, Mf, subset_by_index=[0, n - 1])
    except np.linalg.LinAlgError:
        mu, X = scipy.linalg.eigh(Mf, Kf)
        keep = np.flatnonzero(mu > 1e-9 * mu.max())[::-1][:n]
        lam, X = 1.0 / mu[keep], X[:, keep]
    comp = components(system)[free]
    out: dict[str, list[float]] = {g: [] for g in GROUPS}
    for j in range(lam.size):
        x = X[:, j]
        total = x @ Mf @ x
        for g, comps in GROUPS.items():
            sel = np.isin(comp, comps)
            if x[sel] @ Mf[np.ix_(sel, sel)] @ x[sel] > share * total:
                out[g].append(np.sqrt(lam[j]))
                break
        else:
            raise AssertionError(f"mode {j} (omega^2 = {lam[j]:.6g}) is not confined to one group")
    return {g: np.array(v) for g, v in out.items()}


def tip_response(system: System, component: int, P: float) -> np.ndarray:
    """Tip values {field component: value} under a tip load P on field ``component``."""
    comp = components(system)
    tips = np.arange(comp.size - len(active_fields(system.scene)), comp.size)
    load = np.zeros(comp.size)
    load[tips[comp[tips] == component]] = P
    x = static_response(system, load)
    return {int(c): float(x[i]) for i, c in zip(tips, comp[tips])}


def serial_and_parallel(script: Path, tmp_path: Path) -> tuple:
    """The results NPZ that ``script`` (its argument: the file to write) writes under ``mpirun -n 1`` and
    ``-n 2`` (skips without the mpirun of the MPICH wheel next to the interpreter)."""
    mpirun = Path(sys.executable).with_name("mpirun")
    if not mpirun.exists():
        pytest.skip("no mpirun next to the Python interpreter (the MPICH wheel provides one)")
    root = Path(__file__).resolve().parents[1]
    for n, name in ((1, "serial.npz"), (2, "parallel.npz")):
        cmd = [str(mpirun), "-n", str(n), sys.executable, str(script), str(tmp_path / name)]
        subprocess.run(cmd, check=True, timeout=600, cwd=root)
    return np.load(tmp_path / "serial.npz"), np.load(tmp_path / "parallel.npz")
