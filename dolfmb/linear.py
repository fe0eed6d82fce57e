"""Rest matrices of clamped chains from the same energies: natural frequencies, statics.

``M = d^2 T / dv^2`` and ``K = d^2 V / du^2`` over the elastic unknowns (the
interior fields and the tip values), taken by UFL from the energies of
:mod:`dolfmb.system` at the current (rest) state. They give the natural
frequencies of a chain whose base is clamped and whose hinges are locked,
and its static response.

Linear models about general operating points (steady motions, inputs,
outputs) are :mod:`dolfmb.statespace`. Serial only; dense (the systems are small).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
import ufl
from dolfinx import fem
from dolfinx.fem import petsc as fem_petsc

from .bodies import end_dofs
from .coupling import active_fields
from .system import System


def rest_matrices(system: System) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Dense ``(M, K, free)``: mass and stiffness matrices and the free dofs.

    Only for serial runs of scenes with a clamped base and no hinges (the
    unknowns of the global speeds are then exactly the tip values).
    """
    scene = system.scene
    if scene.base.kind != "clamped" or scene.hinges:
        raise ValueError(f"base.kind = {scene.base.kind!r}: rest_matrices needs a clamped base and no hinges")
    if system.comm.size > 1:
        raise ValueError("rest_matrices runs in serial only")
    u = system.u
    W = ufl.MixedFunctionSpace(*system.spaces)
    tests, trials = ufl.TestFunctions(W), ufl.TrialFunctions(W)

    def hessian(energy, funcs, t_idx):
        first = sum(ufl.derivative(energy, f, tests[i]) for f, i in zip(funcs, t_idx))
        second = sum(ufl.derivative(first, f, trials[i]) for f, i in zip(funcs, t_idx))
        blocks = ufl.extract_blocks(second)
        rows = [[blocks[i][j] for j in t_idx] for i in t_idx]
        A = fem_petsc.assemble_matrix(fem.form(rows), kind="mpi")
        A.assemble()
        return A.convert("dense").getDenseArray().copy()

    # kinetic energy in the speeds (fw, gw); strain energy in the coordinates (fq, gq)
    M = hessian(system.T, [u.fw, u.gw], [1, 3])
    K = hessian(system.V, [u.fq, u.gq], [0, 2])
    V = system.spaces[0]
    n_nodes = V.dofmap.index_map.size_local
    ends = end_dofs(V, system.bm, scene)
    fixed = np.zeros((n_nodes, system.bm.n_fields), dtype=bool)
    fixed[ends, :] = True
    if 2 not in active_fields(scene):
        fixed[:, 2] = True
    free = np.concatenate([np.flatnonzero(~fixed.ravel()), np.arange(fixed.size, M.shape[0])])
    return M, K, free


def natural_frequencies(system: System, n: int) -> np.ndarray:
    """The ``n`` lowest natural frequencies (rad/s) of the clamped chain at rest."""
    M, K, free = rest_matrices(system)
    Mf, Kf = M[np.ix_(free, free)], K[np.ix_(free, free)]
    # K is positive definite (clamped); M is singular when rotatory inertia is off:
    # solve M x = mu K x, omega^2 = 1 / mu, largest mu first
    mu = scipy.linalg.eigh(Mf, Kf, eigvals_only=True, subset_by_index=[len(free) - n, len(free) - 1])[::-1]
    return 1.0 / np.sqrt(mu)


def static_response(system: System, load: np.ndarray) -> np.ndarray:
    """Solve ``K x = load`` on the free dofs (``load`` over all elastic dofs)."""
    _, K, free = rest_matrices(system)
    x = np.zeros(K.shape[0])
    x[free] = np.linalg.solve(K[np.ix_(free, free)], load[free])
    return x
