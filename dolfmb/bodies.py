"""The finite-element side of the bodies: one 1-D mesh of disjoint intervals.

Flexible body ``b`` occupies ``[offset_b, offset_b + l_b]`` of a single
interval mesh (one interval per body, separated by gaps), so that all bodies
assemble into one blocked system that shares the real space of the global
unknowns. Cells carry the tag ``b + 1``; the root and tip vertices of body
``b`` carry the facet tags ``ROOT + b`` and ``TIP + b``. Rigid bodies have no
cells.

Each flexible body carries five elastic fields in body axes, in the order
``(u_y, u_z, psi_x, psi_y, psi_z)`` (2b, 4), and their rates; with
``model.axial`` or ``model.geometric_stiffening`` a sixth, the axial
displacement ``u_x`` (index ``U_X``). A field is split
into an interior part, which vanishes at both ends, and the tip basis
function times the tip value: ``u = u0 + phi_tip * u(l)``. The tip values are
global unknowns, so outboard bodies can use them in their kinematics (3, 7,
10, 13); the change of basis is exact.
"""

from __future__ import annotations

from dataclasses import dataclass

import basix.ufl
import numpy as np
from dolfinx import fem, la, mesh
from mpi4py import MPI

from .scene import FlexibleBody, Scene

ROOT = 1000
TIP = 2000
N_FIELDS = 5  # the paper's fields
U_X = 5  # index of the axial displacement, when present
FIELD_NAMES = ("u_y", "u_z", "psi_x", "psi_y", "psi_z", "u_x")


def field_count(model) -> int:
    """5 fields, or 6 when the model carries the axial displacement u_x."""
    return N_FIELDS + 1 if (model.axial or model.geometric_stiffening) else N_FIELDS


@dataclass
class BodyMesh:
    """Mesh, tags and spaces of all flexible bodies of a scene."""

    mesh: mesh.Mesh
    cell_tags: mesh.MeshTags
    facet_tags: mesh.MeshTags
    offsets: dict[int, float]  # body index -> mesh coordinate of its root
    degree: int
    n_fields: int  # 5, or 6 with u_x
    field_space: fem.FunctionSpace  # 5-component Lagrange space of the fields
    rate_space: fem.FunctionSpace  # a clone, for the rates (separate block)
    tip_basis: fem.Function  # 1 at every tip vertex, 0 at every other node
    cells: dict[int, np.ndarray]  # body index -> local cells


def build_body_mesh(scene: Scene, comm: MPI.Intracomm = MPI.COMM_WORLD) -> BodyMesh:
    """Create the disjoint-interval mesh, its tags and the field spaces."""
    flexible = [(b, body) for b, body in enumerate(scene.bodies) if isinstance(body, FlexibleBody)]
    degrees = {body.degree for _, body in flexible}  # one degree: checked by simulate.check_runnable
    degree = max(degrees)

    offsets: dict[int, float] = {}
    points, cells, tags = [], [], []
    start = 0.0
    for b, body in flexible:
        offsets[b] = start
        n0 = len(points)
        points.extend(start + np.linspace(0.0, body.length, body.cells + 1))
        cells.extend([n0 + k, n0 + k + 1] for k in range(body.cells))
        tags.extend([b + 1] * body.cells)
        start += body.length * 1.5 + 1.0
    points_arr = np.asarray(points, dtype=np.float64).reshape(-1, 1)
    cells_arr = np.asarray(cells, dtype=np.int64)
    if comm.rank != 0:
        points_arr = np.empty((0, 1), dtype=np.float64)
        cells_arr = np.empty((0, 2), dtype=np.int64)
    coord_el = basix.ufl.element("Lagrange", "interval", 1, shape=(1,))
    msh = mesh.create_mesh(comm, cells_arr, coord_el, points_arr)

    # cell tags by the midpoint coordinate (robust against re-ordering)
    tdim = msh.topology.dim
    n_local = msh.topology.index_map(tdim).size_local
    midpoints = mesh.compute_midpoints(msh, tdim, np.arange(n_local, dtype=np.int32))[:, 0]
    cell_values = np.zeros(n_local, dtype=np.int32)
    body_cells: dict[int, np.ndarray] = {}
    for b, body in flexible:
        inside = (midpoints > offsets[b]) & (midpoints < offsets[b] + body.length)
        cell_values[inside] = b + 1
        body_cells[b] = np.flatnonzero(inside).astype(np.int32)
    cell_tags = mesh.meshtags(msh, tdim, np.arange(n_local, dtype=np.int32), cell_values)

    msh.topology.create_connectivity(0, tdim)
    facet_ids, facet_values = [], []
    for b, body in flexible:
        for value, x0 in ((ROOT + b, offsets[b]), (TIP + b, offsets[b] + body.length)):
            found = mesh.locate_entities_boundary(msh, 0, lambda x, x0=x0: np.isclose(x[0], x0, atol=1e-12))
            facet_ids.extend(found)
            facet_values.extend([value] * len(found))
    order = np.argsort(facet_ids)
    facet_tags = mesh.meshtags(
        msh, 0, np.asarray(facet_ids, dtype=np.int32)[order], np.asarray(facet_values, dtype=np.int32)[order]
    )

    n_fields = field_count(scene.model)
    element = basix.ufl.element("Lagrange", "interval", degree, shape=(n_fields,))
    field_space = fem.functionspace(msh, element)
    rate_space = field_space.clone()
    scalar = fem.functionspace(msh, ("Lagrange", degree))
    tip_basis = fem.Function(scalar, name="tip_basis")
    tips = np.concatenate([offsets[b] + body.length for b, body in flexible], axis=None)
    tip_dofs = fem.locate_dofs_geometrical(scalar, lambda x: np.isin(np.round(x[0], 12), np.round(tips, 12)))
    tip_basis.x.array[tip_dofs] = 1.0
    tip_basis.x.scatter_forward()
    return BodyMesh(msh, cell_tags, facet_tags, offsets, degree, n_fields, field_space, rate_space, tip_basis, body_cells)


def end_dofs(space: fem.FunctionSpace, body_mesh: BodyMesh, scene: Scene) -> np.ndarray:
    """Dofs (all components) at the roots and tips of all flexible bodies."""
    ends = []
    for b, x0 in body_mesh.offsets.items():
        ends += [x0, x0 + scene.bodies[b].length]
    ends = np.round(np.asarray(ends), 12)
    return fem.locate_dofs_geometrical(space, lambda x: np.isin(np.round(x[0], 12), ends))


class NodalAverage:
    """Values of a cellwise (discontinuous) quantity at the nodes of a continuous Lagrange space: the
    mean over the cells that share the node (two inside a body, one at its ends).

    Interpolating a discontinuous expression straight into a continuous space keeps, at a shared node,
    the value of whichever cell comes last, which depends on the mesh partition (``mpirun`` gave other
    section moments than a serial run, by 7e-4 of their largest value); the mean of the one-sided values
    does not: a sum of two numbers is the same in either order. ``cells`` are the cells whose values count
    (local indices, ghosts included; only the owned ones are summed, the ghosts' nodes get theirs by a
    reverse scatter)."""

    def __init__(self, target: fem.Function, cells: np.ndarray):
        V = target.function_space
        msh = V.mesh
        self.target, self.bs = target, V.dofmap.bs
        element = V.ufl_element()
        self.cellwise = fem.Function(fem.functionspace(msh, basix.ufl.element(
            "Lagrange", msh.basix_cell(), element.degree, shape=element.reference_value_shape, discontinuous=True)))
        owned = cells[cells < msh.topology.index_map(msh.topology.dim).size_local]
        self._to = V.dofmap.list[owned].ravel()
        self._from = self.cellwise.function_space.dofmap.list[owned].ravel()
        count = fem.Function(V)
        np.add.at(count.x.array.reshape(-1, self.bs), self._to, 1.0)
        count.x.scatter_reverse(la.InsertMode.add)
        count.x.scatter_forward()
        self._count = np.maximum(count.x.array.reshape(-1, self.bs), 1.0)  # 1 where no cell counts (zero there)

    def __call__(self) -> fem.Function:
        """The target from the current values of :attr:`cellwise` (interpolate into it first)."""
        x = self.target.x
        x.array[:] = 0.0
        np.add.at(x.array.reshape(-1, self.bs), self._to, self.cellwise.x.array.reshape(-1, self.bs)[self._from])
        x.scatter_reverse(la.InsertMode.add)
        x.scatter_forward()
        x.array.reshape(-1, self.bs)[:] /= self._count
        return self.target
