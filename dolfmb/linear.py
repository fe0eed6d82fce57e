"""Linear models from the same forms: rest matrices and steady-motion spectra.

``M = d^2 T / dv^2`` and ``K = d^2 V / du^2`` over the elastic unknowns (the
interior fields and the tip values), taken by UFL from the energies of
:mod:`dolfmb.system` at the current (rest) state. They give the natural
frequencies of a chain whose base is clamped and whose hinges are locked,
and its static response.

About a steady motion - a base that turns at a constant rate, seen in body
axes - the full residual ``F(dy/dt, y) = 0`` of :mod:`dolfmb.system` has an
equilibrium ``F(0, y0) = 0`` (:func:`operating_point`), and its linearisation
``B dy/dt + A y = 0`` with ``A = dF/dy``, ``B = dF/d(dy/dt)`` (the assembled
Jacobian at shifts 0 and 1) holds the gyroscopic, centrifugal and, when
switched on, geometric-stiffening terms exactly: :func:`steady_spectrum`.
Serial only; dense (the systems are small).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import scipy.linalg
import ufl
from dolfinx import fem
from dolfinx.fem import petsc as fem_petsc

from .bodies import end_dofs
from .coupling import active_fields
from .system import System

if TYPE_CHECKING:
    from .integrate import Integrator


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


# --- steady motion ---------------------------------------------------------------


def _dense(mat) -> np.ndarray:
    """A dense copy (``Mat.convert`` without ``out`` converts ``mat`` itself)."""
    dense = mat.copy()
    dense.convert("dense")
    array = dense.getDenseArray().copy()
    dense.destroy()
    return array


def _free_indices(system: System) -> np.ndarray:
    """Indices of the blocked state that are not Dirichlet dofs (serial)."""
    sizes = [V.dofmap.index_map.size_local * V.dofmap.index_map_bs for V in system.spaces]
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    fixed = [offsets[block] + bc.dof_indices()[0] for bc, block in zip(system.bcs, system.bc_blocks)]
    return np.setdiff1d(np.arange(offsets[-1]), np.concatenate(fixed) if fixed else [])


def _residual_and_jacobians(integrator: Integrator, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``F(0, y)``, ``A = dF/dy`` and ``B = dF/d(dy/dt)`` at the integrator's state, dense."""
    Y = integrator.ts.getSolution()
    Ydot = Y.duplicate()
    Ydot.set(0.0)
    F = Y.duplicate()
    integrator._load_state(Y, Ydot)
    integrator.set_time(t)
    integrator.assemble_residual(Y, F)
    J = integrator.J
    integrator.assemble_jacobian(0.0, J)
    A = _dense(J)
    integrator.assemble_jacobian(1.0, J)
    B = _dense(J) - A
    f = F.getArray().copy()
    for v in (Ydot, F):
        v.destroy()
    return f, A, B


def operating_point(integrator: Integrator, t: float = 0.0, tol: float = 1e-11, max_it: int = 30) -> int:
    """Newton on ``F(0, y) = 0`` at time ``t``: the steady state of a motion seen in body axes.

    Starts from the integrator's state (the scene's initial state) and leaves
    the solution there; returns the number of iterations.  ``tol`` is relative
    to the largest entry of the first residual (or absolute below 1).
    """
    Y = integrator.ts.getSolution()
    free = _free_indices(integrator.system)
    scale = None
    for it in range(max_it):
        f, A, _ = _residual_and_jacobians(integrator, t)
        norm = np.abs(f[free]).max()
        scale = max(norm, 1.0) if scale is None else scale
        if norm <= tol * scale:
            return it
        step = np.linalg.solve(A[np.ix_(free, free)], f[free])
        y = Y.getArray()
        y[free] -= step
        Y.setArray(y)
    raise RuntimeError(f"operating_point: Newton did not converge in {max_it} iterations (residual {norm:.3e})")


def steady_spectrum(integrator: Integrator, t: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eigenvalues ``lambda`` (1/s) and eigenvectors of ``(A + lambda B) y = 0`` at the current state.

    Returns ``(lambdas, vectors, free)``: the finite eigenvalues sorted by
    ``|lambda|``, their eigenvectors over the free (non-Dirichlet) unknowns
    ``free`` of the blocked state. A vibration mode is a pair ``+-i omega``;
    an unstable one has ``Re lambda > 0``.
    """
    _, A, B = _residual_and_jacobians(integrator, t)
    free = _free_indices(integrator.system)
    lam, vec = scipy.linalg.eig(A[np.ix_(free, free)], -B[np.ix_(free, free)])
    finite = np.isfinite(lam)
    lam, vec = lam[finite], vec[:, finite]
    order = np.argsort(np.abs(lam))
    return lam[order], vec[:, order], free
