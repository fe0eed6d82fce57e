# dolfmb on the official FEniCSx image (DOLFINx 0.11.0, Ubuntu 24.04, Python 3.12).
# DOLFINx, petsc4py, slepc4py and mpi4py come from the image (its Python is the
# venv /dolfinx-env, first on PATH), so the `wheel` extra (dolfinx-solver-real)
# is NOT installed here.
#
#   docker build -t dolfmb .
#   docker run --rm dolfmb                       # the test suite
#   docker run --rm -v "$PWD/results:/src/results" dolfmb python3 demos/two_link_arm.py
FROM ghcr.io/fenics/dolfinx/dolfinx:v0.11.0

# EGL + Mesa software rendering for off-screen pyvista/VTK (no X server).
RUN apt-get -qq update && \
    apt-get -y install --no-install-recommends libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri libopengl0 && \
    apt-get clean && rm -rf /var/lib/apt/lists/*

ENV VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow \
    PYVISTA_OFF_SCREEN=true \
    MPLBACKEND=Agg

WORKDIR /src
COPY . /src
# Editable install with the viz and test extras and WITHOUT the `wheel` extra:
# numpy is already satisfied by the image, so nothing of its stack is replaced.
RUN python3 -m pip install --no-cache-dir -e '.[viz,test]' && \
    python3 -c "import dolfinx, dolfmb; print('DOLFINx', dolfinx.__version__)"

CMD ["python3", "-m", "pytest", "-q", "-n", "2"]
