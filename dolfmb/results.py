"""Output channels and the incremental NPZ writer.

Channels (SI units; shapes with ``n_t`` output times and ``N`` bodies):

``t`` (n_t) s; ``tip_u``, ``tip_psi`` (n_t, N, 3) m / rad, tip elastic
displacement (u_x, u_y, u_z) (u_x = 0 unless the model has the axial field)
and rotation in body axes (zero for rigid bodies); ``tip_position`` (n_t, N, 3) m, inertial position of each body's
far end (next hinge for a rigid body); ``joint_angles``, ``joint_rates``
(n_t, n) rad and rad/s with ``joint_names`` and ``joint_rate_names``
(Euler parameters q0..q3 and body-axis angular velocity for spherical hinges); ``base_position`` (n_t, 3)
m, ``base_velocity`` (n_t, 3) m/s in body-1 axes (V_o1), ``base_angular_velocity``
(n_t, 3) rad/s (omega_1 body axes), ``C1`` (n_t, 3, 3) direction cosines of
body-1 axes; ``kinetic``, ``strain`` (elastic), ``potential`` (gravity and hinge
springs), ``work`` (of the applied loads), ``dissipated`` (by damping) (n_t) J:
kinetic + strain + potential - work + dissipated is conserved; ``linear_momentum``
(n_t, 3) N s and ``angular_momentum`` (n_t, 3) N m s, inertial, about the
origin; ``centreline`` (n_t, n_pts, 3) m with ``centreline_body`` (n_pts).
:func:`dolfmb.simulate.simulate` adds the cost of the run to the metadata
(0-d arrays, see :class:`dolfmb.simulate.RunCost`): ``cost_build_s``,
``cost_steps_s``, ``cost_solve_s`` s and the counts ``cost_steps``,
``cost_newton_iterations``, ``cost_jacobian_refreshes``, ``cost_residual_evaluations``.
The file is rewritten atomically as the run goes, so a killed or failed run
keeps what it had.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import ufl
from dolfinx import fem
from mpi4py import MPI

from .bodies import U_X
from .coupling import slot_names, tip_offset
from .scene import FlexibleBody, RigidBody
from .system import System


class Recorder:
    """Evaluates the output channels of a system and writes them to NPZ."""

    def __init__(self, system: System, path: Path | None, flush_seconds: float = 2.0):
        self.system = system
        self.path = Path(path) if path is not None else None
        self.flush_seconds = flush_seconds
        self._last_flush = time.perf_counter()
        self.comm = system.comm
        self.data: dict[str, list] = {}
        self.meta: dict[str, np.ndarray] = {}
        self.work = 0.0
        self.dissipated = 0.0
        self._dissipation_prev = 0.0
        self._power_prev: float | None = None
        self._t_prev: float | None = None
        scene, msh = system.scene, system.bm.mesh
        self.energy_forms = [fem.form(f) for f in (system.T, system.V, system.power)]
        self.potential_form = None if system.potential is None else fem.form(system.potential)
        # the dissipation function R is half the dissipated power
        self.dissipation_form = None if system.dissipation is None else fem.form(2.0 * system.dissipation)
        self.momentum_forms = [fem.form(f) for f in system.momentum_forms]

        # globals-only outputs: hinge points, end point, C1, base velocities
        frames = system.frames
        points = [fr.R_o for fr in frames]
        last = len(scene.bodies) - 1
        points.append(frames[last].R_o + ufl.dot(frames[last].A.T, tip_offset(scene.bodies[last], system.globals, last)))
        A1 = frames[0].A
        items = [p[k] for p in points for k in range(3)]
        items += [A1[i, j] for i in range(3) for j in range(3)]
        items += [frames[0].V_o[k] for k in range(3)] + [frames[0].Omega_r[k] for k in range(3)]
        self._n_points = len(points)
        self.global_expr = fem.Expression(ufl.as_vector(items), np.array([[0.5]]))
        n_local = msh.topology.index_map(1).size_local
        self._eval_cells = np.array([0], dtype=np.int32) if n_local > 0 else np.array([], dtype=np.int32)

        # centreline of the flexible bodies: R_oi + A_i^T (r + u(x))
        Vx = fem.functionspace(msh, ("Lagrange", system.bm.degree, (3,)))
        self.centre = fem.Function(Vx)
        self.centre_exprs = []
        for b, body in enumerate(scene.bodies):
            if isinstance(body, FlexibleBody):
                g = system.globals
                f, _ = system.body_fields(b, system.u.fq, g.tip_fields(b, g.gq))
                along = system.axial(b) + f[U_X] if len(f) > U_X else system.axial(b)
                pos = frames[b].R_o + ufl.dot(frames[b].A.T, ufl.as_vector([along, f[0], f[1]]))
                self.centre_exprs.append((fem.Expression(pos, Vx.element.interpolation_points), system.bm.cells[b]))
        n_owned = Vx.dofmap.index_map.size_local
        X = Vx.tabulate_dof_coordinates()[:n_owned, 0]
        body_of = np.full(n_owned, -1)
        for b, x0 in system.bm.offsets.items():
            body_of[(X >= x0 - 1e-12) & (X <= x0 + scene.bodies[b].length + 1e-12)] = b
        self._n_owned = n_owned
        gathered = self.comm.gather((X, body_of), root=0)
        self.meta["body_names"] = np.array([body.name for body in scene.bodies])
        self.meta["joint_names"], self.meta["joint_rate_names"] = (np.array(n) for n in self._joint_names())
        if self.comm.rank == 0:
            Xall = np.concatenate([x for x, _ in gathered])
            Ball = np.concatenate([bb for _, bb in gathered])
            self._order = np.lexsort((Xall, Ball))
            body_sorted = Ball[self._order]
            # rigid bodies: two points each, placed in chain order
            self._centre_layout = []
            cb = []
            for b, body in enumerate(scene.bodies):
                if isinstance(body, RigidBody):
                    self._centre_layout.append(("rigid", b))
                    cb += [b, b]
                else:
                    self._centre_layout.append(("flex", b))
                    cb += [b] * int(np.sum(body_sorted == b))
            self.meta["centreline_body"] = np.array(cb)
            self._body_sorted = body_sorted

    def _joint_names(self) -> tuple[list[str], list[str]]:
        """Names of the hinge coordinates and of the hinge speeds."""
        names, rate_names = [], []
        for slot in self.system.layout.slots:
            if slot.kind in ("hinge", "spherical"):
                q, w = slot_names(slot, self.system.scene)
                names, rate_names = names + q, rate_names + w
        return names, rate_names

    # -- evaluation --------------------------------------------------------------
    def _scalar(self, form) -> float:
        return self.comm.allreduce(fem.assemble_scalar(form), op=MPI.SUM)

    def power(self) -> float:
        return self._scalar(self.energy_forms[2])

    def dissipation_rate(self) -> float:
        """2 R: the power taken by the dampers at the current state (W)."""
        return 0.0 if self.dissipation_form is None else self._scalar(self.dissipation_form)

    def accumulate_work(self, t: float, midpoint_dissipation: float | None = None) -> None:
        """Work of the loads (trapezoidal rule) and dissipated energy since the last call (after each step).

        ``midpoint_dissipation``: 2 R at the step's midpoint state, where the
        implicit midpoint rule applies the damping forces; the step then
        dissipates exactly ``dt 2 R(y_mid)`` for linear damping (end-point
        rates carry a step-to-step oscillation of unresolved modes that the
        scheme does not damp, and a trapezoidal rule would count it).
        """
        p = self.power()
        d = self.dissipation_rate() if midpoint_dissipation is None else 0.0
        if self._power_prev is not None:
            dt = t - self._t_prev
            self.work += 0.5 * dt * (p + self._power_prev)
            self.dissipated += dt * (0.5 * (d + self._dissipation_prev) if midpoint_dissipation is None
                                     else midpoint_dissipation)
        self._power_prev, self._dissipation_prev, self._t_prev = p, d, t

    def record(self, t: float) -> None:
        system, scene = self.system, self.system.scene
        u, lay = system.u, system.layout
        kinetic, strain = self._scalar(self.energy_forms[0]), self._scalar(self.energy_forms[1])
        potential = 0.0 if self.potential_form is None else self._scalar(self.potential_form)
        momenta = np.array([self._scalar(f) for f in self.momentum_forms])
        if len(self._eval_cells):
            gvals = self.global_expr.eval(system.bm.mesh, self._eval_cells).ravel()
        else:
            gvals = None
        for expr, cells in self.centre_exprs:
            self.centre.interpolate(expr, cells0=cells)
        owned = self.centre.x.array.reshape(-1, 3)[: self._n_owned]
        centre_parts = self.comm.gather(owned, root=0)
        gvals_all = self.comm.gather(gvals, root=0)
        if self.comm.rank != 0:
            return
        gvals = next(v for v in gvals_all if v is not None)
        npnt = self._n_points
        points = gvals[: 3 * npnt].reshape(npnt, 3)
        A1 = gvals[3 * npnt: 3 * npnt + 9].reshape(3, 3)
        V1, W1 = gvals[3 * npnt + 9: 3 * npnt + 12], gvals[3 * npnt + 12: 3 * npnt + 15]
        centre = np.concatenate(centre_parts)[self._order]
        pts = []
        for kind, b in self._centre_layout:
            pts.append(points[b: b + 2] if kind == "rigid" else centre[self._body_sorted == b])
        N = len(scene.bodies)
        tip_u, tip_psi = np.zeros((N, 3)), np.zeros((N, 3))
        for b, body in enumerate(scene.bodies):
            if isinstance(body, FlexibleBody):
                slot = lay.get(f"tip{b + 1}")
                vals = np.zeros(U_X + 1)
                vals[list(slot.components)] = u.gq.x.array[slot.q]
                tip_u[b] = [vals[U_X], vals[0], vals[1]]
                tip_psi[b] = vals[2:U_X]
        angles, rates = [], []
        for slot in lay.slots:
            if slot.kind in ("hinge", "spherical"):
                angles += list(u.gq.x.array[slot.q])
                rates += list(u.gw.x.array[slot.w])
        channels = {
            "t": t, "tip_u": tip_u, "tip_psi": tip_psi, "tip_position": points[1:],
            "joint_angles": np.array(angles), "joint_rates": np.array(rates),
            "base_position": points[0], "base_velocity": V1, "base_angular_velocity": W1, "C1": A1,
            "kinetic": kinetic, "strain": strain, "potential": potential, "work": self.work,
            "dissipated": self.dissipated,
            "linear_momentum": momenta[:3], "angular_momentum": momenta[3:],
            "centreline": np.concatenate(pts),
        }
        for key, value in channels.items():
            self.data.setdefault(key, []).append(np.asarray(value, dtype=float))
        if self.path is not None and time.perf_counter() - self._last_flush > self.flush_seconds:
            self.flush()

    def arrays(self) -> dict[str, np.ndarray]:
        out = {k: np.array(v) for k, v in self.data.items()}
        out.update(self.meta)
        return out

    def flush(self) -> None:
        """Write everything recorded so far (atomically: temp file, then rename)."""
        if self.comm.rank != 0 or self.path is None:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(self.path.name + ".part.npz")
        np.savez(tmp, **self.arrays())
        os.replace(tmp, self.path)
        self._last_flush = time.perf_counter()
