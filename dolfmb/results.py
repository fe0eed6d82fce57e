"""Output channels and the incremental NPZ writer.

Channels (SI units; shapes with ``n_t`` output times and ``N`` bodies):

``t`` (n_t) s; ``tip_u``, ``tip_psi`` (n_t, N, 3) m / rad, tip elastic
displacement (u_x, u_y, u_z) (u_x = 0 unless the model has the axial field)
and rotation in body axes (zero for rigid bodies); ``tip_position`` (n_t, N, 3) m, inertial position of each body's
far end (next hinge for a rigid body); ``joint_angles``, ``joint_rates``
(n_t, n) rad and rad/s with ``joint_names``, ``joint_rate_names`` and ``joint_body`` (the body each
joint coordinate turns against its parent)
(Euler parameters q0..q3 and body-axis angular velocity for spherical hinges); ``base_position`` (n_t, 3)
m, ``base_velocity`` (n_t, 3) m/s in body-1 axes (V_o1), ``base_angular_velocity``
(n_t, 3) rad/s (omega_1 body axes), ``C1`` (n_t, 3, 3) direction cosines of
body-1 axes; ``kinetic``, ``strain`` (elastic), ``potential`` (gravity and hinge
springs), ``work`` (of the applied loads), ``dissipated`` (by damping) (n_t) J:
kinetic + strain + potential - work + dissipated is conserved; ``linear_momentum``
(n_t, 3) N s and ``angular_momentum`` (n_t, 3) N m s, inertial, about the
origin; ``centreline`` (n_t, n_pts, 3) m with ``centreline_body`` (n_pts), and at the same
rows ``centreline_u`` m and ``centreline_psi`` rad (the elastic fields, body axes; zero for rigid
bodies), ``centreline_rigid`` m (the rigid chain: every elastic coordinate zero, the hinge and base
coordinates kept), ``section_forces`` N and ``section_moments`` N m (body axes).
:func:`dolfmb.simulate.simulate` adds the cost of the run to the metadata
(0-d arrays, see :class:`dolfmb.simulate.RunCost`): ``cost_build_s``,
``cost_steps_s``, ``cost_solve_s`` s and the counts ``cost_steps``,
``cost_newton_iterations``, ``cost_jacobian_refreshes``, ``cost_residual_evaluations``,
``cost_step_halvings``.
Every file written here also holds ``format`` (``"dolfmb-results"``),
``complete`` (False until the final write of a run that reached its end) and
``scene_sha256`` (of the scene file, or of :func:`scene_digest` of the Scene).
:func:`start_output` replaces the output by an incomplete marker (these three
entries only) before anything slow happens, and the file is rewritten
atomically (temp file, then ``os.replace``) at least every output interval or
every :data:`FLUSH_SECONDS` of wall time, whichever is later, so a killed
run leaves its marker or a prefix of its own results, never a previous run's
file; a failed write keeps the last good file and raises :class:`OutputError`
on every rank.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
import stat
import time
from pathlib import Path

import numpy as np

from .bodies import U_X
from .coupling import slot_names
from .scene import FlexibleBody, RigidBody
from .system import System

#: the ``format`` entry of every results file (``dolfmb.viz.RESULTS_FORMAT`` is the same string)
RESULTS_FORMAT = "dolfmb-results"
#: wall time (s) after which a record rewrites the file
FLUSH_SECONDS = 1.0


class OutputError(OSError):
    """The results file cannot be written, or must not be replaced; a one-line message naming the path.

    ``at_start``: found before the first step (the path is refused, or the incomplete marker
    cannot be written); otherwise a write during the run failed and the file keeps the last
    good write. Raised on every rank alike.
    """

    def __init__(self, message: str, at_start: bool = True) -> None:
        super().__init__(message)
        self.at_start = at_start

    def __str__(self) -> str:
        return str(self.args[0])


def _canonical(value):
    """A JSON-able form of a scene value: dataclasses by their compared fields, floats exactly,
    callables by name (their code is not hashed)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {"type": type(value).__qualname__,
                "fields": {f.name: _canonical(getattr(value, f.name)) for f in dataclasses.fields(value) if f.compare}}
    if isinstance(value, (list, tuple)):
        return [_canonical(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _canonical(v) for k, v in value.items()}
    if isinstance(value, (np.ndarray, np.generic)):
        return _canonical(value.tolist())
    if isinstance(value, float):
        return repr(value)
    if value is None or isinstance(value, (bool, int, str)):
        return value
    if callable(value):
        return f"callable {getattr(value, '__module__', '?')}.{getattr(value, '__qualname__', type(value).__qualname__)}"
    return repr(value)


def scene_digest(scene) -> str:
    """SHA-256 (hex) of a canonical dump of a Scene: the ``scene_sha256`` of a run started from Python."""
    text = json.dumps(_canonical(scene), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def results_metadata(complete: bool, scene_sha256: str) -> dict[str, np.ndarray]:
    """The entries that make a file a dolfmb results file (0-d arrays)."""
    return {"format": np.array(RESULTS_FORMAT), "complete": np.array(bool(complete)),
            "scene_sha256": np.array(scene_sha256)}


def _temp_path(path: Path) -> Path:
    return path.with_name(path.name + ".part")


def write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Write ``arrays`` to ``path`` atomically: a new temp file ``path.part`` next to it, then
    ``os.replace``. On any failure the temp file is removed and ``path`` is left as it was."""
    tmp = _temp_path(path)
    with contextlib.suppress(FileNotFoundError):
        os.unlink(tmp)  # a killed run's leftover
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0), 0o666)
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **arrays)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def _reason(exc: OSError, path: Path) -> str:
    """``strerror`` of an OSError, naming the file when it is another than ``path``."""
    text = exc.strerror or str(exc)
    name = getattr(exc, "filename", None)
    return f"{text} ({name})" if name and Path(name) != path else text


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "directory"), (stat.S_ISCHR, "character device"),
                       (stat.S_ISBLK, "block device"), (stat.S_ISFIFO, "FIFO"), (stat.S_ISSOCK, "socket")):
        if test(mode):
            return name
    return "special file"


def check_output_path(path: Path) -> None:
    """OutputError unless ``path`` is a regular file or does not exist below a directory."""
    try:
        mode = os.stat(path).st_mode
    except (FileNotFoundError, NotADirectoryError):  # a new file (a parent that is a file: below)
        mode = None
    except OSError as exc:
        raise OutputError(f"cannot write the results to {path}: {_reason(exc, path)}") from None
    if mode is not None and not stat.S_ISREG(mode):
        what = _kind(mode)
        hint = f"; name a file in it, e.g. {path / 'results.npz'}" if what == "directory" else ""
        raise OutputError(f"{path}: is a {what}, not a regular file; results are written to a regular file only"
                          f"{hint}")
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise OutputError(f"{path}: {parent} is not a directory; the results need a directory to go in")


def start_output(path: Path | str, scene_sha256: str, comm=None) -> Path:
    """Check ``path``, create its directory and replace it at once by the incomplete marker
    (``format``, ``complete = False``, ``scene_sha256``): a run killed from here on never leaves
    a previous run's results. Written by rank 0; every rank raises the same :class:`OutputError`."""
    path = Path(path)
    failure = None
    if comm is None or comm.rank == 0:
        try:
            check_output_path(path)
            path.parent.mkdir(parents=True, exist_ok=True)
            write_npz(path, results_metadata(False, scene_sha256))
        except OutputError as exc:
            failure = str(exc)
        except OSError as exc:
            failure = f"cannot write the results to {path}: {_reason(exc, path)}"
    if comm is not None and comm.size > 1:
        failure = comm.bcast(failure, root=0)
    if failure is not None:
        raise OutputError(failure, at_start=True)
    return path


def on_every_rank(failure: BaseException | None, comm) -> bool:
    """Whether every rank ends the run alike (so collective calls may follow): no failure, one rank,
    or an error that every rank raises at the same point (:class:`OutputError`,
    :class:`~dolfmb.integrate.SolverError`). Otherwise this rank may fail alone while the others
    wait in a collective call: it must not make one (the command line then aborts the job)."""
    if failure is None or comm is None or comm.size == 1:
        return True
    from .integrate import SolverError

    return isinstance(failure, (OutputError, SolverError))


class Recorder:
    """Evaluates the output channels of a system and writes them to NPZ.

    ``path``: the results file (None: keep the channels in memory only), rewritten at a record
    once ``flush_seconds`` (default :data:`FLUSH_SECONDS`) have passed since the last write;
    ``scene_sha256`` goes into the file (default: :func:`scene_digest` of the system's scene).
    """

    def __init__(self, system: System, path: Path | None, flush_seconds: float | None = None,
                 scene_sha256: str | None = None):
        self.system = system
        self.path = Path(path) if path is not None else None
        self.flush_seconds = FLUSH_SECONDS if flush_seconds is None else flush_seconds
        self._last_flush = time.perf_counter()
        self.scene_sha256 = scene_sha256 if scene_sha256 is not None or path is None else scene_digest(system.scene)
        #: a write failed: the file keeps the last good one and is not written again
        self.failed = False
        self._kept_t: float | None = None  # time of the last record in the file
        self.comm = system.comm
        self.data: dict[str, list] = {}
        self.meta: dict[str, np.ndarray] = {}
        self.work = 0.0
        self.dissipated = 0.0
        self._dissipation_prev = 0.0
        self._power_prev: float | None = None
        self._t_prev: float | None = None
        self._stages: list[tuple] = []  # (t, joint force, moment, torque) of the last stages (stage)
        scene = system.scene
        self.outputs = system.outputs()
        # the centreline's nodes: those of the fields (the scalar space of their tip basis)
        Vx = system.bm.tip_basis.function_space
        n_owned = Vx.dofmap.index_map.size_local
        X = Vx.tabulate_dof_coordinates()[:n_owned, 0]
        body_of = np.full(n_owned, -1)
        for b, x0 in system.bm.offsets.items():
            body_of[(X >= x0 - 1e-12) & (X <= x0 + scene.bodies[b].length + 1e-12)] = b
        self._n_owned = n_owned
        #: per flexible body, its owned nodes (for the tip values in _elastic_fields)
        self._nodes_of = [(int(b), np.flatnonzero(body_of == b)) for b in np.unique(body_of[body_of >= 0])]
        #: the tip coordinates of the flexible bodies in gq (zeroed for the rigid chain)
        self._tip_q = np.array([i for b, body in enumerate(scene.bodies) if isinstance(body, FlexibleBody)
                                for i in range(system.layout.get(f"tip{b + 1}").q.start,
                                               system.layout.get(f"tip{b + 1}").q.stop)], dtype=int)
        gathered = self.comm.gather((X, body_of), root=0)
        #: sub-structuring (dolfmb.segments): the map from the simulated segments to the scene's bodies
        self.segments = getattr(system, "segments", None)
        self.meta["body_names"] = np.array([body.name for body in scene.bodies])
        if self.segments is not None:
            self.meta["segment_names"] = self.meta["body_names"]
            self.meta["segment_body"] = self.segments.body_of_segment()
            self.meta["body_names"] = np.array(self.segments.names)
        self.meta["joint_names"], self.meta["joint_rate_names"], self.meta["joint_body"] = (
            np.array(n) for n in self._joint_names())
        if self.comm.rank == 0:
            Xall = np.concatenate([x for x, _ in gathered])
            Ball = np.concatenate([bb for _, bb in gathered])
            order = np.lexsort((Xall, Ball))
            body_sorted = Ball[order]
            # rigid bodies: two points each, placed in chain order
            flexible, cb, rigid_rows = [], [], []
            for b, body in enumerate(scene.bodies):
                if isinstance(body, RigidBody):
                    rigid_rows += [len(cb), len(cb) + 1]
                    cb += [b, b]
                else:
                    flexible.append(b)
                    cb += [b] * int(np.sum(body_sorted == b))
            self.meta["centreline_body"] = np.array(cb)
            if self.segments is not None:
                self.meta["centreline_segment"] = self.meta["centreline_body"]
                self.meta["centreline_body"] = self.segments.body_of_segment()[np.array(cb, dtype=int)]
            # the centreline's rows: a rigid body's origin and far end; a flexible body's nodes (their places
            # among the gathered nodes, in order of x), body and x from its root
            self._rigid_rows = np.array(rigid_rows, dtype=int).reshape(-1, 2)
            self._rigid_body = np.array(cb, dtype=int)[self._rigid_rows[:, 0]]
            self._flex_rows = np.setdiff1d(np.arange(len(cb)), self._rigid_rows)
            self._flex_body = np.array(cb, dtype=int)[self._flex_rows]
            self._flex_source = np.concatenate([order[body_sorted == b] for b in flexible]
                                               + [np.zeros(0, dtype=int)])
            self._flex_along = Xall[self._flex_source] - np.array([system.bm.offsets[b] for b in self._flex_body])

    def _joint_names(self) -> tuple[list[str], list[str], list[str]]:
        """Names of the hinge coordinates and of the hinge speeds, and the body each coordinate turns
        (slot ``jointK`` is the joint of body K with its parent)."""
        names, rate_names, bodies = [], [], []
        body_names = self.meta["body_names"]
        of_segment = self.segments.body_of_segment() if self.segments is not None else None
        for slot in self.system.layout.slots:
            if slot.kind in ("hinge", "spherical"):
                q, w = slot_names(slot, self.system.scene)
                names, rate_names = names + q, rate_names + w
                b = int(slot.name.removeprefix("joint")) - 1
                bodies += [str(body_names[b if of_segment is None else of_segment[b]])] * len(q)
        return names, rate_names, bodies

    # -- evaluation --------------------------------------------------------------
    def power(self) -> float:
        return self.outputs.power()

    def dissipation_rate(self) -> float:
        """2 R: the power taken by the dampers at the current state (W)."""
        return self.outputs.dissipation_rate()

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

    #: the accumulators of :meth:`accumulate_work` that a checkpoint keeps (issue 9, "Restart")
    ACCUMULATORS = ("work", "dissipated", "_dissipation_prev", "_power_prev", "_t_prev")
    #: what a stage of :meth:`stage` holds, in order (time, s; then the joint loads)
    STAGE_FIELDS = ("t", "force", "moment", "torque")

    def continuation(self) -> dict[str, np.ndarray]:
        """What :meth:`resume` needs to go on with this recording: the channels so far as
        ``channel_<name>`` (rank 0; the other ranks hold none) and the accumulators as
        ``recorder_<name>`` (J, W, s; every rank has the same)."""
        out = {f"channel_{key}": np.array(rows) for key, rows in self.data.items()}
        out.update({f"recorder_{name.lstrip('_')}": np.array(getattr(self, name), dtype=float)
                    for name in self.ACCUMULATORS})
        if self._stages:  # the joint loads of the last stages (solver.joint_loads)
            for k, name in enumerate(self.STAGE_FIELDS):
                out[f"recorder_stage_{name}"] = np.array([stage[k] for stage in self._stages])
        return out

    def resume(self, entries: dict[str, np.ndarray], drop_last: bool = False) -> None:
        """Go on with the recording of a :meth:`continuation`; ``drop_last``: without its last record
        (the final record of a finished run that was off the ``output_every`` grid, when the run is
        extended: an uninterrupted run to the new end has none there)."""
        if self.comm.rank == 0:
            self.data = {key.removeprefix("channel_"): list(rows[:-1] if drop_last else rows)
                         for key, rows in entries.items() if key.startswith("channel_")}
        for name in self.ACCUMULATORS:
            setattr(self, name, float(entries[f"recorder_{name.lstrip('_')}"]))
        if "recorder_stage_t" in entries:
            columns = [entries[f"recorder_stage_{name}"] for name in self.STAGE_FIELDS]
            self._stages = [(float(columns[0][k]), *(c[k] for c in columns[1:])) for k in range(len(columns[0]))]

    def stage(self, t: float) -> None:
        """Keep the joint loads at a step's stage (time ``t``, s; the system holding the stage's state
        and rates: :attr:`dolfmb.integrate.Integrator.stage_hook`), the last two of them."""
        self._stages = self._stages[-1:] + [(t, *self.outputs.joint_loads())]

    def record(self, t: float) -> None:
        """Evaluate and keep the channels of the state at time ``t`` (s)."""
        system, scene = self.system, self.system.scene
        u, lay = system.u, system.layout
        out = self.outputs
        rigid_gvals = self._rigid_chain()  # first: what follows evaluates the restored state
        kinetic, strain, potential, momenta = out.integrals()
        gvals = out.points()
        segment_frames = out.frames() if self.segments is not None else None  # every rank: the sweep
        loads_parts = self.comm.gather(out.section_loads().x.array.reshape(-1, 6)[: self._n_owned], root=0)
        fields_parts = self.comm.gather(self._elastic_fields(), root=0)
        gvals_all = self.comm.gather(gvals, root=0)
        rigid_gvals_all = self.comm.gather(rigid_gvals, root=0)
        joint_loads = self._joint_loads(t) if scene.solver.joint_loads else None  # last: it may set the rates
        if self.comm.rank != 0:
            if self.path is not None:
                self.flush(write=False)  # learn the outcome of rank 0's write, if it made one
            return
        origins, ends, A, V1, W1 = next(v for v in gvals_all if v is not None)
        rigid_origins, rigid_ends, rigid_A = next(v for v in rigid_gvals_all if v is not None)
        loads = self._along(np.concatenate(loads_parts))  # no sections in rigid bodies
        fields = self._along(np.concatenate(fields_parts))
        pts = self._centreline(origins, ends, A, fields[self._flex_rows, :3])
        rigid = self._centreline(rigid_origins, rigid_ends, rigid_A, None)
        N = len(scene.bodies)
        tip_u, tip_psi = np.zeros((N, 3)), np.zeros((N, 3))
        for b, body in enumerate(scene.bodies):
            if isinstance(body, FlexibleBody):
                vals = self._tip_values(b)
                tip_u[b] = [vals[U_X], vals[0], vals[1]]
                tip_psi[b] = vals[2:U_X]
        angles, rates = [], []
        for slot in lay.slots:
            if slot.kind in ("hinge", "spherical"):
                angles += list(u.gq.x.array[slot.q])
                rates += list(u.gw.x.array[slot.w])
        channels = {
            "t": t, "tip_u": tip_u, "tip_psi": tip_psi, "tip_position": ends,
            "joint_angles": np.array(angles), "joint_rates": np.array(rates),
            "base_position": origins[0], "base_velocity": V1, "base_angular_velocity": W1, "C1": A[0],
            "kinetic": kinetic, "strain": strain, "potential": potential, "work": self.work,
            "dissipated": self.dissipated,
            "linear_momentum": momenta[:3], "angular_momentum": momenta[3:],
            "centreline": pts, "centreline_u": fields[:, :3], "centreline_psi": fields[:, 3:],
            "centreline_rigid": rigid,
            "section_forces": loads[:, :3], "section_moments": loads[:, 3:],
        }
        if joint_loads is not None:
            channels["joint_force"], channels["joint_moment"], channels["joint_torque"] = joint_loads
        if self.segments is not None:
            channels = self.segments.physical(channels, *segment_frames)
        for key, value in channels.items():
            self.data.setdefault(key, []).append(np.asarray(value, dtype=float))
        if self.path is not None:
            self.flush(write=time.perf_counter() - self._last_flush >= self.flush_seconds)

    def _joint_loads(self, t: float) -> tuple[np.ndarray, ...]:
        """``joint_force``, ``joint_moment`` (N, 3) and ``joint_torque`` (joint speeds) at time ``t``
        (:meth:`dolfmb.bodysystem.BodyOutputs.joint_loads`; every rank): a static solution's at rest;
        else from the last two steps' stages, where the discrete equations hold exactly, extrapolated
        linearly to ``t`` (second order, as the integrators); NaN before the second step."""
        if self.system.scene.solver.kind == "static":
            for f in self.system.u.rates:
                f.x.array[:] = 0.0
            return self.outputs.joint_loads()
        if len(self._stages) < 2:
            n = len(self.system.scene.bodies)
            return (np.full((n, 3), np.nan), np.full((n, 3), np.nan),
                    np.full(len(self.meta["joint_rate_names"]), np.nan))
        (t1, *before), (t2, *last) = self._stages
        weight = (t - t2) / (t2 - t1)
        return tuple(b + (1.0 + weight) * (a - b) for a, b in zip(last, before))

    def _along(self, gathered: np.ndarray) -> np.ndarray:
        """Rows of the centreline channels from the gathered owned node values (rank 0): each flexible
        body's nodes in order of x, zero in a rigid body's two rows."""
        out = np.zeros((self._flex_rows.size + self._rigid_rows.size,) + gathered.shape[1:])
        out[self._flex_rows] = gathered[self._flex_source]
        return out

    def _centreline(self, origins: np.ndarray, ends: np.ndarray, A: np.ndarray, u: np.ndarray | None) -> np.ndarray:
        """The centreline rows (rank 0): a flexible body's nodes at ``R_o + A^T (x + u_x, u_y, u_z)`` (x from
        its root; ``u`` (nodes, 3) body axes, None: zero), a rigid body's origin and far end; ``origins``,
        ``ends`` (N, 3) and ``A`` (N, 3, 3) of the bodies' frames."""
        pts = np.empty((self._flex_rows.size + self._rigid_rows.size, 3))
        pts[self._rigid_rows[:, 0]], pts[self._rigid_rows[:, 1]] = origins[self._rigid_body], ends[self._rigid_body]
        b = self._flex_body
        local = np.zeros((b.size, 3))
        local[:, 0] = self._flex_along
        if u is not None:
            local += u
        pts[self._flex_rows] = origins[b] + np.einsum("nji,nj->ni", A[b], local)
        return pts

    def _tip_values(self, b: int) -> np.ndarray:
        """The tip values of flexible body ``b`` in the field order of :mod:`dolfmb.bodies` (U_X + 1 entries,
        zero for fields the model has not)."""
        slot = self.system.layout.get(f"tip{b + 1}")
        vals = np.zeros(U_X + 1)
        vals[list(slot.components)] = self.system.u.gq.x.array[slot.q]
        return vals

    def _elastic_fields(self) -> np.ndarray:
        """(u_x, u_y, u_z, psi_x, psi_y, psi_z) at the owned centreline nodes (m, rad; body axes): the
        nodal values of the fields, interior part plus tip basis times tip value (:mod:`dolfmb.bodies`;
        the field space has the centreline space's nodes)."""
        nf = self.system.bm.n_fields
        interior = self.system.u.fq.x.array.reshape(-1, nf)[: self._n_owned]
        phi = self.system.bm.tip_basis.x.array[: self._n_owned]
        tips = np.zeros((self._n_owned, U_X + 1))
        for b, nodes in self._nodes_of:
            tips[nodes] = self._tip_values(b)
        f = np.zeros((self._n_owned, U_X + 1))
        f[:, :nf] = interior
        f += phi[:, None] * tips
        return np.column_stack([f[:, U_X], f[:, :U_X]])

    def _rigid_chain(self):
        """The bodies' origins, far ends and direction cosines (or None on a rank without them) of the rigid
        chain: the state with every elastic coordinate (interior fields, tip values) set to zero, the hinge
        and base coordinates kept; the state is restored before this returns."""
        fq, gq = self.system.u.fq.x.array, self.system.u.gq.x.array
        saved_fq, saved_tips = fq.copy(), gq[self._tip_q].copy()
        try:
            fq[:] = 0.0
            gq[self._tip_q] = 0.0
            points = self.outputs.points()
            return None if points is None else (points[0].copy(), points[1].copy(), points[2].copy())
        finally:
            fq[:] = saved_fq
            gq[self._tip_q] = saved_tips

    def arrays(self) -> dict[str, np.ndarray]:
        out = {k: np.array(v) for k, v in self.data.items()}
        out.update(self.meta)
        return out

    def flush(self, complete: bool = False, write: bool = True, collective: bool = True) -> None:
        """Write everything recorded so far with ``complete`` (rank 0; atomically: temp file, then rename).

        Called on every rank (``write`` matters on rank 0 only): the outcome is shared, and a failed
        write raises the same :class:`OutputError` on every rank, after which the file, holding the
        last good write, is not written again. ``collective=False``: rank 0 alone, no communication
        (the run is ending on an error that not every rank has).
        """
        if self.path is None or self.failed:
            return
        failure = None
        if self.comm.rank == 0 and write:
            try:
                write_npz(self.path, {**self.arrays(), **results_metadata(complete, self.scene_sha256)})
            except OSError as exc:
                kept = ("no results of this run were written to it" if self._kept_t is None
                        else f"it keeps the results up to t = {self._kept_t:.6g} s")
                failure = f"cannot write the results to {self.path}: {_reason(exc, self.path)}; {kept}"
            else:
                self._last_flush = time.perf_counter()
                if self.data.get("t"):
                    self._kept_t = float(self.data["t"][-1])
        if collective and self.comm.size > 1:
            failure = self.comm.bcast(failure, root=0)
        if failure is not None:
            self.failed = True
            raise OutputError(failure, at_start=False)

    def finish(self, failure: BaseException | None = None) -> None:
        """The last write of a run: ``complete = True`` unless the run stopped with ``failure``.

        A :class:`~dolfmb.integrate.SolverError` stops every rank alike, so the write is shared as
        usual; any other exception may be one rank's only: then rank 0 writes alone.
        """
        if self.path is None or self.failed:
            return
        try:
            self.flush(complete=failure is None, collective=on_every_rank(failure, self.comm))
        except OutputError as exc:
            if failure is None:
                raise
            raise OutputError(f"{exc} (the run had stopped: {str(failure) or type(failure).__name__})",
                              at_start=False) from failure
