"""Test-session environment: off-screen rendering without a display, one BLAS thread."""

import os

# VTK through EGL (no X server), pyvista off screen, matplotlib without a GUI.
# Set before anything imports vtk/pyvista/matplotlib; a value already set wins.
os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")
os.environ.setdefault("MPLBACKEND", "Agg")
# One BLAS thread, as import dolfmb sets it (dolfmb/__init__.py), whatever a test module imports first: the
# CLI subprocesses the tests compare with then compute with the same BLAS (thread count changes round-off).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
