"""The time series of a results NPZ as an ADIOS2 VTX file (``OUT.bp``) for ParaView.

:func:`write_vtx` writes the deformed centreline at every output time through
DOLFINx's own :class:`dolfinx.io.VTXWriter`: a 1-D mesh in 3-D with one
polyline per body through the rows of ``centreline`` (inertial axes, m), its
geometry rewritten at each time step (``VTXMeshPolicy.update``: the chain
moves), and the point fields (P1, one value per row)

* ``u`` (m) and ``psi`` (rad): ``centreline_u``, ``centreline_psi``, body axes;
* ``displacement`` (m): ``centreline - centreline_rigid``, inertial axes, the
  elastic displacement from the rigid chain (``Warp By Vector`` with a scale
  ``s - 1`` magnifies the deflections ``s`` times);
* ``section_forces`` (N) and ``section_moments`` (N m), body axes;

with the time of each step being the output time ``t`` (s).

The channels are global on rank 0 of a run (the Recorder gathers them there),
so the mesh is a serial one on ``MPI.COMM_SELF`` of rank 0 of ``comm``: a few
hundred points need no distribution, and the file is the same for any number
of ranks. The other ranks write nothing.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import stat
from collections.abc import Mapping
from pathlib import Path

import numpy as np

#: the point fields of the file: name -> (the channel it comes from, unit)
FIELDS = {"u": ("centreline_u", "m"), "psi": ("centreline_psi", "rad"),
          "displacement": ("centreline - centreline_rigid", "m"),
          "section_forces": ("section_forces", "N"), "section_moments": ("section_moments", "N m")}
#: the channels :func:`write_vtx` reads
REQUIRED = ("t", "centreline", "centreline_body", "centreline_u", "centreline_psi", "centreline_rigid",
            "section_forces", "section_moments")


class VtxError(ValueError):
    """A VTX output that cannot be written, or results that cannot be exported; a one-line message."""


def check_vtx_path(path: Path | str, option: str = "-o") -> Path:
    """``path`` as a Path if it can take the VTX output: it ends in ``.bp`` and is new, or an ADIOS2
    directory (with ``md.idx``) that is replaced; its parent is (or can be made) a directory."""
    path = Path(path)
    if path.suffix != ".bp":
        raise VtxError(f"{option} {path}: a VTX output ends in .bp (ParaView's ADIOS2VTXReader opens OUT.bp)")
    try:
        mode = os.stat(path).st_mode
    except (FileNotFoundError, NotADirectoryError):
        mode = None
    except OSError as exc:
        raise VtxError(f"{option} {path}: cannot check it: {exc.strerror}") from None
    if mode is not None and not (stat.S_ISDIR(mode) and (path / "md.idx").is_file()):
        raise VtxError(f"{option} {path}: exists and is not an ADIOS2 output (a directory with md.idx); "
                       "not replaced: remove it or choose another name")
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise VtxError(f"{option} {path}: {parent} is not a writable directory")
    return path


def check_results(results: Mapping[str, np.ndarray], name: str) -> int:
    """The number of records of ``results`` (a results file's entries, ``name`` for the messages), or
    a VtxError if the centreline channels are missing or none was recorded."""
    if "t" not in results or len(results["t"]) == 0:
        raise VtxError(f"{name}: holds no records (the incomplete marker of a run that stopped before its "
                       "first record, or not a dolfmb results file)")
    missing = [key for key in REQUIRED if key not in results]
    if missing:
        raise VtxError(f"{name}: lacks the channel(s) {', '.join(missing)} (written by an older dolfmb, or not a "
                       "dolfmb results file): run the scene again")
    n_t = len(results["t"])
    shape = np.shape(results["centreline"])
    if len(shape) != 3 or shape[0] != n_t or shape[2] != 3 or shape[1] != len(results["centreline_body"]):
        raise VtxError(f"{name}: centreline has shape {shape}, expected ({n_t}, n_pts, 3): not a dolfmb results file")
    return n_t


def polyline_cells(centreline_body: np.ndarray) -> np.ndarray:
    """Intervals (n_cells, 2) joining consecutive rows of the same body: one polyline per body."""
    body = np.asarray(centreline_body, dtype=int)
    rows = np.arange(body.size - 1)
    same = rows[body[1:] == body[:-1]]
    return np.column_stack([same, same + 1]).astype(np.int64)


def point_fields(results: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The fields of :data:`FIELDS` from the channels, (n_t, n_pts, 3) each."""
    out = {name: np.asarray(results[channel], dtype=float) for name, (channel, _) in FIELDS.items()
           if name != "displacement"}
    out["displacement"] = (np.asarray(results["centreline"], dtype=float)
                           - np.asarray(results["centreline_rigid"], dtype=float))
    return {name: out[name] for name in FIELDS}


def write_vtx(results: Mapping[str, np.ndarray], path: Path | str, comm=None, name: str = "results") -> Path:
    """Write ``results`` (the entries of a results NPZ, or what :func:`dolfmb.simulate.simulate` returns)
    to the VTX directory ``path`` (module docstring), on rank 0 of ``comm`` (default ``COMM_WORLD``).

    The file is written as ``path.part`` next to it and then moved to ``path`` (an existing VTX output
    there is replaced), so an export that fails leaves no half-written ``path``. Raises
    :class:`VtxError` (one line) for a bad path, missing channels or a failed write.
    """
    from mpi4py import MPI

    comm = MPI.COMM_WORLD if comm is None else comm
    path = check_vtx_path(path)
    if comm.rank != 0:
        return path
    n_t = check_results(results, name)

    import basix.ufl
    from dolfinx import fem, io, mesh

    centreline = np.asarray(results["centreline"], dtype=float)
    times = np.asarray(results["t"], dtype=float)
    fields = point_fields(results)
    coordinate = basix.ufl.element("Lagrange", "interval", 1, shape=(3,))
    domain = mesh.create_mesh(MPI.COMM_SELF, polyline_cells(results["centreline_body"]), coordinate,
                              centreline[0])
    node_rows = np.asarray(domain.geometry.input_global_indices, dtype=np.int64)
    V = fem.functionspace(domain, ("Lagrange", 1, (3,)))
    dof_rows = np.empty(V.dofmap.index_map.size_local, dtype=np.int64)
    dof_rows[V.dofmap.list] = node_rows[domain.geometry.dofmaps[0]]  # P1 on a P1 mesh: the same local order
    functions = {key: fem.Function(V, name=key) for key in fields}
    tmp = path.with_name(path.name + ".part")
    shutil.rmtree(tmp, ignore_errors=True)  # a failed export's leftover
    try:
        tmp.mkdir(parents=True)  # a directory that cannot be made fails here, not inside ADIOS2 (an abort)
        with io.VTXWriter(MPI.COMM_SELF, str(tmp), list(functions.values()), engine="BP4",
                          mesh_policy=io.VTXMeshPolicy.update) as writer:
            for k in range(n_t):
                domain.geometry.x[:, :] = centreline[k][node_rows]
                for key, function in functions.items():
                    function.x.array[:] = fields[key][k][dof_rows].ravel()
                writer.write(float(times[k]))
        if path.exists():
            shutil.rmtree(path)
        os.replace(tmp, path)
    except (OSError, RuntimeError) as exc:
        with contextlib.suppress(OSError):
            shutil.rmtree(tmp)
        raise VtxError(f"cannot write the VTX output {path}: {getattr(exc, 'strerror', None) or exc}") from None
    return path
