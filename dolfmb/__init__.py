"""dolfmb: hybrid (ODE + PDE) equations of motion of flexible multibody chains.

Meirovitch & Stemple, "Hybrid Equations of Motion for Flexible Multibody
Systems Using Quasicoordinates": rigid motion in quasi-coordinates, the
elastic motion of each Timoshenko body as a PDE discretised with FEniCSx.
"""

try:  # the PyPI wheel `dolfinx-solver-real` must load its PETSc before dolfinx
    import dolfinx_solver  # noqa: F401
except ImportError:  # conda, Spack or Docker DOLFINx: nothing to do
    pass

__version__ = "0.1.0"
