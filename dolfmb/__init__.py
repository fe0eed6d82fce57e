"""dolfmb: hybrid (ODE + PDE) equations of motion of flexible multibody chains.

Meirovitch & Stemple, "Hybrid Equations of Motion for Flexible Multibody
Systems Using Quasicoordinates": rigid motion in quasi-coordinates, the
elastic motion of each Timoshenko body as a PDE discretised with FEniCSx.
"""

import os
import sys

# One BLAS thread per process unless the environment says otherwise. A process holds four OpenBLAS
# copies (numpy's, scipy's, PETSc's and basix's), each with a pool of one thread per core; a pool that has just
# worked spins on the cores the next one needs (README, "Speed", "One BLAS thread"). The variable is
# read when a library loads: it acts on those loaded after dolfmb. The OpenBLAS pools loaded before
# (numpy or scipy imported first) get the one thread through threadpoolctl.
if "OPENBLAS_NUM_THREADS" not in os.environ:
    os.environ["OPENBLAS_NUM_THREADS"] = "1"
    if "numpy" in sys.modules or "scipy" in sys.modules:
        try:
            from threadpoolctl import threadpool_info, threadpool_limits

            openblas = {pool["prefix"] for pool in threadpool_info() if pool["internal_api"] == "openblas"}
            threadpool_limits(limits=dict.fromkeys(openblas, 1))  # as the variable: OpenBLAS's, not MKL's
        except Exception as exc:  # noqa: BLE001 (a failure here must not stop the import)
            import warnings

            warnings.warn(f"dolfmb: numpy was imported before dolfmb and its OpenBLAS threads could not be "
                          f"limited to one ({exc}); import dolfmb first or set OPENBLAS_NUM_THREADS=1 "
                          f"(README, \"Speed\", \"One BLAS thread\")", RuntimeWarning, stacklevel=2)

try:  # the PyPI wheel `dolfinx-solver-real` must load its PETSc before dolfinx
    import dolfinx_solver  # noqa: F401
except ImportError:  # conda, Spack or Docker DOLFINx: nothing to do
    pass

from .compat import drop_singledispatch_caches  # noqa: E402

drop_singledispatch_caches()  # before UFL makes its traversers (dolfmb.compat)

__version__ = "0.1.0"
