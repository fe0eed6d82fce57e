"""Test-session environment: off-screen rendering without a display."""

import os

# VTK through EGL (no X server), pyvista off screen, matplotlib without a GUI.
# Set before anything imports vtk/pyvista/matplotlib; a value already set wins.
os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")
os.environ.setdefault("MPLBACKEND", "Agg")
