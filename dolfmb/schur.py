"""Newton's linear solve through the Schur complement of the global unknowns (serial and under MPI).

The body-local Jacobian (:class:`dolfmb.bodysystem.JacobianParts`) is, over the FE dofs ``x`` of all
bodies and the ``n_g = nq + nw`` globals ``y``,

    J = [[A, B], [C, G]],   B = Fp St,   C = Rr Fr,

with ``A`` the FE block, block diagonal (the bodies are disjoint intervals of one mesh, so one block per
flexible body), ``G`` the dense block of the globals, and borders that are low rank per body: body b's
FE rows see the globals only through its port data, ``B_b = Fp_b St_b`` (rank at most the port width
W), and the global rows (57) see its FE dofs only through its resultants, ``C_b = Rr_b Fr_b`` (rank at
most the resultant width R). So the Schur complement of ``A``,

    S = G - C A^-1 B = G - sum_b Rr_b (Fr_b A_b^-1 Fp_b) St_b,

takes ``A^-1`` on W columns only (every body's at once: their columns have disjoint rows), and a solve

    a = A^-1 f,   S y = g - Rr Fr a,   x = a - A^-1 Fp St y

two sparse solves with ``A`` and a dense one with ``S``, followed by one step of iterative refinement
(:data:`REFINEMENT_STEPS`). The monolithic LU of ``J`` instead fills the
dense borders, each body's FE rows by all its inboard globals: at 30 bodies 2.5 M of its 2.9 M
entries (benchmarks/NOTES.md, "The Schur complement of the globals").

Under MPI each rank holds its owned FE rows of ``A``, ``Fp`` and of the vectors, and its cells' share
of ``Fr`` (columns in each FE block's global numbering) and of ``G``; ``St`` and ``Rr`` (the chain) are
alike on every rank. ``A`` is factored in parallel (MUMPS), ``Fr`` applies to the whole FE vector
(gathered from every rank: a few thousand numbers per body), its products and ``G`` are summed over the
ranks, and ``S`` (n_g x n_g) is made and factored alike on every rank; the globals' values of a
vector live on the rank that owns them and are broadcast from there.

:class:`SchurComplement` is a PETSc python preconditioner (``PC.Type.PYTHON``): with ``KSPPREONLY`` it is
the direct solve of Newton's linear system, the same solution as the LU's to round-off. It factors when
PETSc sets the preconditioner up, i.e. when the Jacobian was assembled again (the lagged Newton keeps
the factors in between, as it keeps an LU's).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
import scipy.sparse
from mpi4py import MPI
from petsc4py import PETSc


#: Steps of iterative refinement after each solve (one product with J through its factors and one more
#: solve): the Schur complement's subtractions leave a componentwise backward error up to ~3e-9 where the
#: LU's is ~1e-12, one step brings it to ~6e-16 (tests/test_schur.py). Without it the 50-body chain of
#: benchmarks/step_cost.py (20 P2 cells) fails at its 47th step; with it it takes the LU's iterations
#: step for step (README, "Time integration", "Linear solve"). It costs ~1 ms per solve at 30 bodies.
REFINEMENT_STEPS = 1


class SchurComplement:
    """The direct solve of the body-local Jacobian by the Schur complement of the globals (module
    docstring), serial or under MPI; a PETSc python PC context (``pc.setPythonContext``). The integrator assembles
    the Jacobian without its borders (``BodySystem.assemble_jacobian(..., borders=False)`` into a
    ``create_matrix(borders=False)``) and hands over its factors with :meth:`prepare`; the set-up takes
    the FE block ``A`` from that matrix and factors it with the LU :func:`dolfmb.integrate.direct_solver`
    chooses for the scene (options prefix ``prefix``).
    ``factorisations`` counts its set-ups. A
    factorisation that fails (a zero pivot, a singular or non-finite Schur complement) sets the PC's
    failed reason, so that Newton stops with DIVERGED_LINEAR_SOLVE as when an LU fails, and makes
    every solve NaN until the next."""

    def __init__(self, system, prefix: str = "dolfmb_schur_fe_"):
        from .integrate import direct_solver  # integrate imports this module

        comm = self.comm = system.comm
        sizes = [V.dofmap.index_map_bs * V.dofmap.index_map.size_local for V in system.spaces[:2]]
        #: this rank's FE rows: the first ``n_fe`` of its part of a monolithic vector (fq, then fw), then
        #: the globals on the rank that owns them
        self.n_fq, self.n_fe, self.nq = sizes[0], sum(sizes), system.layout.nq
        self._block_sizes = sizes
        self._fe_columns = [comm.allreduce(n) for n in sizes]  # every rank's FE dofs of each block: Fr's columns
        self.n_bodies = len(system.scene.bodies)
        self._owner = bool(system._owns_globals)
        self._root = comm.allreduce(comm.rank if self._owner else -1, op=MPI.MAX)
        start = system.create_vector()
        first = start.getOwnershipRange()[0]
        start.destroy()
        dirichlet = system.dirichlet_dofs
        keep = np.ones(self.n_fe)  # the borders vanish in the Dirichlet rows and columns (as in J)
        keep[dirichlet[dirichlet < self.n_fe]] = 0.0  # this rank's owned FE dofs come first
        self._keep = scipy.sparse.diags(keep)  # Fp's rows
        self._keep_columns = scipy.sparse.diags(self._gathered(keep))  # Fr's columns: every rank's FE dofs
        self._fe_is = PETSc.IS().createStride(self.n_fe, first, 1, comm=comm)
        self._fe_matrix = None  # the operator's FE block, kept for the next set-up (the same pattern)
        ksp = self._fe_ksp = PETSc.KSP().create(comm)
        ksp.setOptionsPrefix(prefix)
        direct_solver(ksp, system.scene, comm)
        ksp.setFromOptions()
        self._f = self._a = None  # work vectors of the FE block (made with it)
        self._ok = False
        self._parts = None  # the JacobianParts whose border factors are kept
        self._global_update = None  # refresh_columns: (columns, new - old columns of G)
        self._factored = None  # the JacobianParts of the last factorisation that reached S
        self._P = self._x = self._y = None  # the matrix factored, and work vectors of its products
        self._G = None  # the global block of the Jacobian prepared: every rank's share summed
        self.factorisations = 0

    # -- the ranks' shares -----------------------------------------------------------------
    def _gathered(self, local: np.ndarray) -> np.ndarray:
        """This rank's FE rows (n_fe, ...) -> the whole FE vector (or block of columns) of every rank, in
        the FE blocks' global numbering (fq, then fw): the columns of ``Fr``. Serial: ``local`` itself."""
        if self.comm.size == 1:
            return local
        parts, start = [], 0
        for n in self._block_sizes:
            parts.append(np.concatenate(self.comm.allgather(np.ascontiguousarray(local[start:start + n])), axis=0))
            start += n
        return np.concatenate(parts, axis=0)

    def _summed(self, x: np.ndarray) -> np.ndarray:
        """The sum over the ranks of their shares ``x`` (serial: ``x``)."""
        return x if self.comm.size == 1 else self.comm.allreduce(np.asarray(x), op=MPI.SUM)

    def _globals_of(self, local: np.ndarray) -> np.ndarray:
        """The globals' part of a monolithic vector's local array, on every rank (from their owner)."""
        if self.comm.size == 1:
            return local[self.n_fe:]
        return self.comm.bcast(local[self.n_fe:] if self._owner else None, root=self._root)

    # -- PETSc's python PC interface -----------------------------------------------------
    def setUp(self, pc: PETSc.PC) -> None:
        _, P = pc.getOperators()  # the matrix assembled without its borders
        self.factor(P, self._parts)
        if not self._ok:  # Newton then stops with DIVERGED_LINEAR_SOLVE, as after a failed LU
            fe_reason = self._fe_ksp.getPC().getFailedReason()
            pc.setFailedReason(fe_reason if fe_reason != 0 else PETSc.PC.FailedReason.FACTOR_NUMERIC_ZEROPIVOT)

    def apply(self, pc: PETSc.PC, x: PETSc.Vec, y: PETSc.Vec) -> None:
        y.setArray(self.solve(x.getArray(readonly=True)))

    def destroy(self, pc: PETSc.PC | None = None) -> None:
        for obj in (self._fe_is, self._fe_matrix, self._fe_ksp, self._f, self._a, self._x, self._y):
            if obj is not None:
                obj.destroy()
        self._fe_is = self._fe_matrix = self._fe_ksp = self._f = self._a = self._P = self._x = self._y = None

    @property
    def parts(self):
        """The :class:`dolfmb.bodysystem.JacobianParts` of the Jacobian factored (None before the first)."""
        return self._parts

    # -- the factorisation and the solve ---------------------------------------------------
    def prepare(self, parts) -> None:
        """The borders' factors of the Jacobian just assembled (:class:`JacobianParts` ``parts``), for the
        next set-up and for :meth:`operator`: zero in the Dirichlet rows and columns (as in J), and only
        the port data and the resultants that the FE dofs see."""
        if parts is self._parts:
            return
        n_fe, n_fq, N = self.n_fe, self.n_fq, self.n_bodies
        W, R = parts.port_width, parts.resultant_width
        keep = self._keep
        zero = scipy.sparse.csr_matrix
        Fp = scipy.sparse.vstack([p if p is not None else zero(shape) for p, shape in
                                  zip(parts.fe_by_ports, [(n_fq, N * W), (n_fe - n_fq, N * W)])])
        Fr = scipy.sparse.hstack([p if p is not None else zero((N * R, n)) for p, n in
                                  zip(parts.resultants_by_fe, self._fe_columns)])
        Fp, Fr = (keep @ Fp).tocsr(), (Fr @ self._keep_columns).tocsr()
        # the port data and resultants that any rank's FE dofs see (every rank keeps the same ones)
        ports = np.flatnonzero(self._summed(abs(Fp).max(axis=0).toarray().reshape(N, W).max(axis=0)))
        resultants = np.flatnonzero(self._summed(abs(Fr).max(axis=1).toarray().reshape(N, R).max(axis=0)))
        port_columns = (np.arange(N)[:, None] * W + ports).ravel()
        resultant_rows = (np.arange(N)[:, None] * R + resultants).ravel()
        self._Fp, self._Fr = Fp[:, port_columns], Fr[resultant_rows]
        self._port_columns = port_columns
        self._St = parts.ports_by_globals[port_columns]  # a copy: refresh_columns changes it
        self._Rr = np.ascontiguousarray(parts.rows_by_resultants[:, resultant_rows])
        self._widths = ports.size, resultants.size
        self._G = self._summed(parts.global_block)
        self._parts = parts
        self._global_update = None

    def factor(self, P: PETSc.Mat, parts) -> None:
        """Factor J given ``P``, J assembled without its borders (Dirichlet rows: unit diagonal), and its
        :class:`JacobianParts` ``parts``."""
        N = self.n_bodies
        self.factorisations += 1
        self._ok = False
        if self._P is not P:
            self._P = P
            for v in (self._x, self._y):
                if v is not None:
                    v.destroy()
            self._x, self._y = P.createVecs()
        self._fe_matrix = P.createSubMatrix(self._fe_is, self._fe_is, submat=self._fe_matrix)
        if self._f is None:
            self._f, self._a = self._fe_matrix.createVecs()
        self._fe_ksp.setOperators(self._fe_matrix)
        self._fe_ksp.setUp()
        if self._fe_ksp.getPC().getFailedReason() != 0:
            return
        self.prepare(parts)
        self._St = parts.ports_by_globals[self._port_columns]  # without an earlier refresh_columns
        w, r = self._widths
        # A^-1 Fp for all bodies at once: each body's w columns summed into one group (disjoint rows)
        grouped = np.asarray((self._Fp @ scipy.sparse.kron(np.ones((N, 1)), scipy.sparse.identity(w))).todense())
        rhs = PETSc.Mat().createDense([[self.n_fe, None], [None, w]], array=np.asfortranarray(grouped),
                                      comm=self.comm)
        rhs.assemble()
        solved = rhs.duplicate()
        self._fe_ksp.getPC().getFactorMatrix().matSolve(rhs, solved)
        # Fr_b A_b^-1 Fp_b, body by body (each rank's cells' share, summed)
        M = self._summed(self._Fr @ self._gathered(solved.getDenseArray())).reshape(N, r, w)
        rhs.destroy(), solved.destroy()
        self._M, self._global_update = M, None
        self._schur = self._G.copy()
        self._schur[self.nq:] -= self._through_fe(self._St)
        self._factor_schur()
        self._factored = parts

    def _through_fe(self, St: np.ndarray) -> np.ndarray:
        """``C A^-1 B`` on the columns of ``St`` (rows of the speeds): ``sum_b Rr_b M_b St_b``."""
        N, (w, r) = self.n_bodies, self._widths
        return self._Rr @ np.matmul(self._M, St.reshape(N, w, -1)).reshape(N * r, -1)

    def _factor_schur(self) -> None:
        S = self._schur
        regular = bool(np.all(np.isfinite(S)))
        if regular:
            self._S = scipy.linalg.lu_factor(S, check_finite=False)
            regular = bool(np.all(np.diag(self._S[0]) != 0.0))
        # S is alike on every rank; decided by all of them all the same (Newton's reasons must agree)
        self._ok = regular if self.comm.size == 1 else self.comm.allreduce(regular, op=MPI.LAND)

    def refresh_columns(self, columns: np.ndarray, ports_by_globals: np.ndarray, global_block: np.ndarray) -> None:
        """Replace the columns ``columns`` (indices into the globals (gq, gw)) of the Jacobian factored by
        newer ones: ``ports_by_globals`` and ``global_block`` of :meth:`BodySystem.fresh_columns` (the FE
        factors ``A``, ``Fp``, ``Fr`` and the rows stay). Only ``St``'s and ``G``'s columns change, so only
        the columns of ``S`` do: they are made again and ``S`` factored again (n_g x n_g dense). Newton's
        operator (:meth:`operator`) then is the refreshed J. Replaces an earlier refresh's columns; a
        new Jacobian (:meth:`factor`) drops them. A non-finite or singular ``S`` makes every solve NaN, as
        does a failed factorisation (then nothing is refreshed)."""
        if self._factored is not self._parts:
            if self._fe_ksp.getPC().getFailedReason() != 0:
                return  # the FE block's LU failed: every solve is NaN until the next Jacobian
            raise RuntimeError("SchurComplement.refresh_columns: the Jacobian prepared is not factored yet")
        St = ports_by_globals[self._port_columns]
        global_block = self._summed(global_block)  # every rank's share (ports_by_globals is alike on all)
        self._St[:, columns] = St
        self._schur[:, columns] = global_block
        self._schur[self.nq:, columns] -= self._through_fe(St)
        self._global_update = (columns, global_block - self._G[:, columns])
        self._factor_schur()

    def refreshed_entries(self, rows: np.ndarray, columns: np.ndarray) -> np.ndarray:
        """What :meth:`refresh_columns` changed in the global block at ``rows`` x ``columns`` (indices
        into the globals), dense; zero without a refresh."""
        out = np.zeros((len(rows), len(columns)))
        if self._global_update is not None:
            refreshed, update = self._global_update
            where = np.searchsorted(refreshed, columns)
            hit = (where < refreshed.size) & (refreshed[np.minimum(where, refreshed.size - 1)] == columns)
            out[:, hit] = update[np.asarray(rows)][:, where[hit]]
        return out

    def operator(self, P: PETSc.Mat) -> PETSc.Mat:
        """Newton's matrix J as a python Mat: ``P`` (J assembled without its borders, which this
        preconditioner factors) plus the borders' products from the factors of :meth:`prepare`. Exact,
        for a KSP other than ``preonly`` or a monitor; Newton's direct solve does not multiply."""
        A = PETSc.Mat().createPython(P.getSizes(), comm=P.getComm())
        A.setPythonContext(_Operator(self, P))
        A.setUp()
        return A

    def add_borders(self, x: np.ndarray, Px: np.ndarray) -> np.ndarray:
        """J x from ``Px`` = P x (this rank's parts of monolithic vectors): the borders' products added
        (P has none). Collective."""
        out = Px.copy()
        y = self._globals_of(x)
        out[:self.n_fe] += self._Fp @ (self._St @ y)
        by_fe = self._summed(self._Fr @ self._gathered(x[:self.n_fe]))  # collective
        if self._owner:
            out[self.n_fe + self.nq:] += self._Rr @ by_fe
            if self._global_update is not None:  # refresh_columns: G's columns (P holds the old ones)
                columns, update = self._global_update
                out[self.n_fe:] += update @ y[columns]
        return out

    def _fe_solve(self, f: np.ndarray) -> np.ndarray:
        self._f.setArray(f)
        self._fe_ksp.getPC().getFactorMatrix().solve(self._f, self._a)
        return self._a.getArray().copy()

    def solve(self, rhs: np.ndarray, refine: int = REFINEMENT_STEPS) -> np.ndarray:
        """J^-1 rhs, over this rank's part of the monolithic layout (its FE dofs, then gq, gw on the rank
        that owns them), with ``refine`` steps of iterative refinement (:data:`REFINEMENT_STEPS`); NaN if
        the factorisation failed. Collective."""
        if not self._ok:
            return np.full(rhs.shape, np.nan)
        x = self._solve(rhs)
        for _ in range(refine):
            x += self._solve(rhs - self.multiply(x))
        return x

    def multiply(self, x: np.ndarray) -> np.ndarray:
        """J x, from the matrix factored (J without its borders) and the borders' factors."""
        self._x.setArray(x)
        self._P.mult(self._x, self._y)
        return self.add_borders(x, self._y.getArray(readonly=True))

    def _solve(self, rhs: np.ndarray) -> np.ndarray:
        a = self._fe_solve(rhs[:self.n_fe])
        g = self._globals_of(rhs).copy()
        g[self.nq:] -= self._Rr @ self._summed(self._Fr @ self._gathered(a))
        y = scipy.linalg.lu_solve(self._S, g, check_finite=False)  # alike on every rank
        x = a - self._fe_solve(self._Fp @ (self._St @ y))
        return np.concatenate([x, y]) if self._owner else x


class _Operator:
    """The python Mat context of :meth:`SchurComplement.operator`."""

    def __init__(self, schur: SchurComplement, P: PETSc.Mat):
        self.schur, self.P = schur, P

    def mult(self, mat: PETSc.Mat, x: PETSc.Vec, y: PETSc.Vec) -> None:
        self.P.mult(x, y)
        y.setArray(self.schur.add_borders(x.getArray(readonly=True), y.getArray(readonly=True)))
