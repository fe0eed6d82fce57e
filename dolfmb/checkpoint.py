"""Checkpoints of a run, and runs resumed from them (issue 9, item 3, "Restart").

A checkpoint is an NPZ beside the results, ``OUT.checkpoint.npz`` for
``OUT.npz`` (:func:`checkpoint_path`), written by rank 0 atomically (temp
file, then ``os.replace``, as the results). It holds everything the run
needs to go on exactly as if it had not stopped:

* ``format`` (``"dolfmb-checkpoint"``), ``checkpoint_version``;
* the scene: ``scene_fingerprint`` (canonical JSON of the Scene without
  ``solver.t_end``, :func:`scene_fingerprint`), ``scene_t_end`` (s),
  ``scene_sha256`` and ``scene_file`` (the scene file's absolute path, or
  ``""`` for a run started from Python);
* the integrator (:meth:`dolfmb.integrate.Integrator.continuation`):
  ``time`` (s), ``step``, ``jacobian_calls``, ``jacobian_time`` (s),
  ``jacobian_shift`` (1/s), ``tip_backoff`` and ``tip_wait`` (steps; 0 when
  absent, as in checkpoints written before them), ``refresh_time`` (s) and
  ``refresh_shift`` (1/s) of the Newton iteration's column or form refresh
  since the last Jacobian (NaN: none, also when absent), ``halving_level``
  and ``halving_wait`` (steps) of the step halving (0 when absent),
  ``form_start``, ``form_backoff`` and ``form_wait`` (steps) of the form
  refresh (0 when absent) and the monolithic vectors ``state``,
  ``jacobian_state``, ``jacobian_rate``, (generalized-alpha) ``alpha_rate``,
  (after a column or form refresh) ``refresh_state`` and ``refresh_rate``
  and (:data:`dolfmb.integrate.PREVIOUS_STATES`) the predictor's earlier
  states ``previous_state`` and ``previous_state_2``, as
  ``<vector>_<block>`` for the blocks ``fq``, ``fw``, ``gq``, ``gw``, in an
  order that does not depend on the number of MPI ranks
  (:class:`StateLayout`; ``key_<block>`` the dof coordinates, m, or global
  indices it is sorted by);
* the recorder (:meth:`dolfmb.results.Recorder.continuation`): the channels
  so far as ``channel_<name>`` and its accumulators ``recorder_<name>``;
* ``cost_<field>`` (:class:`dolfmb.simulate.RunCost`) so far, and
  ``checkpoint_every`` (s) of the run.
"""

from __future__ import annotations

import contextlib
import json
import math
import zipfile
from pathlib import Path

import numpy as np

from .results import OutputError, _canonical, _reason, write_npz

CHECKPOINT_FORMAT = "dolfmb-checkpoint"
CHECKPOINT_VERSION = 1
BLOCKS = ("fq", "fw", "gq", "gw")
#: the Integrator's vectors that a checkpoint holds (``alpha_rate`` for generalized-alpha only, the
#: ``refresh_`` ones only after a column or form refresh since the last Jacobian, the ``previous_``
#: ones as far as the predictor holds them)
VECTORS = ("state", "jacobian_state", "jacobian_rate", "alpha_rate", "refresh_state", "refresh_rate",
           "previous_state", "previous_state_2")
#: the Integrator's numbers that a checkpoint holds (:meth:`dolfmb.integrate.Integrator.continuation`,
#: the keyword arguments of its ``resume``): their type and the value that stands for one absent from a
#: checkpoint written before it (None: always there)
SCALARS = {"time": (float, None), "step": (int, None), "jacobian_calls": (int, None),
           "jacobian_time": (float, None), "jacobian_shift": (float, None), "tip_backoff": (int, 0),
           "tip_wait": (int, 0), "refresh_time": (float, math.nan), "refresh_shift": (float, math.nan),
           "halving_level": (int, 0), "halving_wait": (int, 0), "form_start": (int, 0),
           "form_backoff": (int, 0), "form_wait": (int, 0)}


def scalars(entries: dict) -> dict:
    """The Integrator's numbers of a checkpoint's (or a continuation's) ``entries`` (:data:`SCALARS`)."""
    return {name: kind(entries[name] if default is None or name in entries else default)
            for name, (kind, default) in SCALARS.items()}


class CheckpointError(ValueError):
    """A checkpoint that cannot be resumed from (missing, not a dolfmb checkpoint, another scene, a
    ``solver.t_end`` before its time), or a bad ``checkpoint_every``: a one-line message naming the
    file and the field or value; raised on every rank alike, before any file is written."""


def checkpoint_path(output: Path | str) -> Path:
    """The checkpoint beside the results file ``output``: ``OUT.npz`` -> ``OUT.checkpoint.npz``."""
    output = Path(output)
    stem = output.name[:-4] if output.name.endswith(".npz") else output.name
    return output.with_name(stem + ".checkpoint.npz")


def scene_fingerprint(scene) -> str:
    """Canonical JSON of a Scene (:func:`dolfmb.results.scene_digest`'s dump) without ``solver.t_end``,
    the one field a resumed run may change."""
    tree = _canonical(scene)
    tree["fields"]["solver"]["fields"].pop("t_end")
    return json.dumps(tree, sort_keys=True, separators=(",", ":"))


#: What :func:`_first_difference` gives for a field that one of the two scene trees has not.
ABSENT = object()


def _first_difference(a, b, path: str = "", fields: bool = False) -> tuple[str, object, object] | None:
    """The first field where two canonical scene trees differ: (dotted path, value in a, value in b); a
    field of a scene class (``fields``: a dict of them) that one tree has not gives :data:`ABSENT` there."""
    if isinstance(a, dict) and isinstance(b, dict):
        if a.keys() == {"type", "fields"} == b.keys():
            if a["type"] != b["type"]:
                return path or "scene", a["type"], b["type"]
            return _first_difference(a["fields"], b["fields"], path, fields=True)
        missing = ABSENT if fields else "(absent)"
        for key in sorted(a.keys() | b.keys()):
            if key not in a or key not in b:
                return f"{path}.{key}".lstrip("."), a.get(key, missing), b.get(key, missing)
            found = _first_difference(a[key], b[key], f"{path}.{key}")
            if found:
                return found[0].lstrip("."), found[1], found[2]
        return None
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return f"{path} (length)".lstrip("."), len(a), len(b)
        for k, (x, y) in enumerate(zip(a, b)):
            found = _first_difference(x, y, f"{path}[{k}]")
            if found:
                return found
        return None
    return None if a == b else (path.lstrip("."), a, b)


def _scene_difference(field: str, was, now) -> str:
    """Why a checkpoint's scene is not this one, for the first ``field`` that differs: a field that one of
    the two scenes has not is a field of another dolfmb version (the scene cannot be edited to match)."""
    if was is ABSENT:
        return (f"was written by an earlier dolfmb, whose scenes have no {field} ({_shown(now)} in this one): "
                f"resume it with that dolfmb, or run this scene from t = 0")
    if now is ABSENT:
        return (f"was written by a later dolfmb, whose scenes have {field} = {_shown(was)}, a field this dolfmb "
                f"does not know: resume it with that dolfmb")
    return (f"was written for another scene: {field} is {_shown(was)} there, {_shown(now)} in this scene "
            f"(only solver.t_end may change)")


def _shown(value) -> str:
    return value if isinstance(value, str) else json.dumps(value)


class StateLayout:
    """The monolithic state of a System in an order that does not depend on the MPI partition: the
    field blocks (``fq``, ``fw``) node by node sorted by dof coordinate (the bodies lie on disjoint
    intervals of one line, so the coordinates are distinct), the global blocks (``gq``, ``gw``) in
    their global index order. :meth:`gather` and :meth:`scatter` are collective."""

    def __init__(self, system) -> None:
        from dolfinx import fem

        self.comm = system.comm
        self.scratch = [fem.Function(V) for V in system.spaces]
        self._owned, self._bs, self.keys, self._order, self._counts = [], [], [], [], []
        for k, V in enumerate(system.spaces):
            im, bs = V.dofmap.index_map, V.dofmap.index_map_bs
            n = im.size_local
            if k < 2:
                key = V.tabulate_dof_coordinates()[:n, 0]
            else:
                key = (im.local_range[0] + np.arange(n)).astype(float)
            parts = self.comm.gather(key, root=0)
            self._owned.append(n)
            self._bs.append(bs)
            if self.comm.rank == 0:
                keys = np.concatenate(parts)
                order = np.argsort(keys, kind="stable")
                if np.any(np.diff(keys[order]) <= 0):
                    raise ValueError(f"block {BLOCKS[k]}: dof keys are not distinct")
                self.keys.append(keys[order])
                self._order.append(order)
                self._counts.append([len(p) for p in parts])

    def gather(self, vec) -> list[np.ndarray] | None:
        """The blocks of the monolithic PETSc vector ``vec`` in the layout's order (rank 0; None elsewhere)."""
        from dolfinx.fem import petsc as fem_petsc

        fem_petsc.assign(vec, self.scratch)
        out = []
        for k, f in enumerate(self.scratch):
            parts = self.comm.gather(f.x.array[: self._owned[k] * self._bs[k]].reshape(-1, self._bs[k]), root=0)
            if self.comm.rank == 0:
                out.append(np.concatenate(parts)[self._order[k]])
        return out if self.comm.rank == 0 else None

    def scatter(self, blocks: list[np.ndarray] | None, vec) -> None:
        """Fill the monolithic PETSc vector ``vec`` from ``blocks`` in the layout's order (given on rank 0)."""
        from dolfinx.fem import petsc as fem_petsc

        for k, f in enumerate(self.scratch):
            pieces = None
            if self.comm.rank == 0:
                by_rank = np.empty_like(blocks[k])
                by_rank[self._order[k]] = blocks[k]
                pieces = np.split(by_rank, np.cumsum(self._counts[k])[:-1])
            mine = self.comm.scatter(pieces, root=0) if self.comm.size > 1 else pieces[0]
            f.x.array[: self._owned[k] * self._bs[k]] = mine.ravel()
            f.x.scatter_forward()
        fem_petsc.assign(self.scratch, vec)

    def check_keys(self, entries: dict[str, np.ndarray], path: Path) -> None:
        """CheckpointError on every rank unless the checkpoint's keys are this layout's (collective)."""
        failure = None
        if self.comm.rank == 0:
            for k, name in enumerate(BLOCKS):
                stored = entries[f"key_{name}"]
                scale = max(1.0, float(np.max(np.abs(self.keys[k]), initial=0.0)))
                if stored.shape != self.keys[k].shape or not np.allclose(stored, self.keys[k], rtol=0,
                                                                         atol=1e-9 * scale):
                    failure = (f"{path}: its state block {name} ({stored.shape[0]} nodes) does not fit this "
                               f"scene's ({self.keys[k].shape[0]} nodes)")
                    break
        if self.comm.size > 1:
            failure = self.comm.bcast(failure, root=0)
        if failure is not None:
            raise CheckpointError(failure)


def write_checkpoint(path: Path, entries: dict[str, np.ndarray], comm) -> None:
    """Write ``entries`` (complete on rank 0) to ``path`` atomically on rank 0; a failed write raises
    the same :class:`~dolfmb.results.OutputError` on every rank (the previous checkpoint is kept)."""
    failure = None
    if comm.rank == 0:
        try:
            write_npz(path, {"format": np.array(CHECKPOINT_FORMAT),
                             "checkpoint_version": np.array(CHECKPOINT_VERSION), **entries})
        except OSError as exc:
            failure = f"cannot write the checkpoint {path}: {_reason(exc, path)}; the previous one is kept"
    if comm.size > 1:
        failure = comm.bcast(failure, root=0)
    if failure is not None:
        raise OutputError(failure, at_start=False)


def _load(path: Path) -> dict[str, np.ndarray]:
    """The checkpoint's entries, or CheckpointError naming what is wrong with the file."""
    try:
        data = np.load(path, allow_pickle=False)
        if not isinstance(data, np.lib.npyio.NpzFile):
            raise CheckpointError(f"{path}: is not a dolfmb checkpoint (not an NPZ archive)")
        with data:
            entries = {key: data[key] for key in data.files}
    except FileNotFoundError:
        raise CheckpointError(f"{path}: no such checkpoint (a run writes it beside its results with "
                              "--checkpoint-every, or checkpoint_every= in Python)") from None
    except IsADirectoryError:
        raise CheckpointError(f"{path}: is a directory, not a checkpoint") from None
    except OSError as exc:
        raise CheckpointError(f"{path}: cannot read the checkpoint: {_reason(exc, path)}") from None
    except (ValueError, EOFError, zipfile.BadZipFile):
        raise CheckpointError(f"{path}: is not a dolfmb checkpoint (not a readable NPZ archive)") from None
    if str(entries.get("format", "")) != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path}: is not a dolfmb checkpoint (no format = '{CHECKPOINT_FORMAT}')")
    version = int(entries.get("checkpoint_version", -1))
    if version != CHECKPOINT_VERSION:
        raise CheckpointError(f"{path}: checkpoint_version {version}; this dolfmb reads version {CHECKPOINT_VERSION}")
    return entries


def is_checkpoint(path: Path | str) -> bool:
    """Whether ``path`` is a dolfmb checkpoint this dolfmb reads (only its format entries are read)."""
    try:
        data = np.load(path, allow_pickle=False)
        if not isinstance(data, np.lib.npyio.NpzFile):
            return False
        with data:
            return (str(data["format"]) == CHECKPOINT_FORMAT
                    and int(data["checkpoint_version"]) == CHECKPOINT_VERSION)
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile):
        return False


def check_target(path: Path, comm) -> None:
    """:class:`~dolfmb.results.OutputError` (every rank, before anything is written) if the checkpoint
    of a run would replace a file at ``path`` that is not a dolfmb checkpoint."""
    failure = None
    if comm.rank == 0 and (path.exists() or path.is_symlink()) and not (path.is_file() and is_checkpoint(path)):
        failure = (f"{path}: exists and is not a dolfmb checkpoint; not replaced by the checkpoint of this run: move "
                   "it away or choose another -o")
    if comm.size > 1:
        failure = comm.bcast(failure, root=0)
    if failure is not None:
        raise OutputError(failure, at_start=True)


def remove_stale(path: Path, comm) -> None:
    """A fresh run's output gets no checkpoint of an earlier run beside it (only dolfmb's own is removed)."""
    if comm.rank == 0 and path.is_file() and is_checkpoint(path):  # another file is not ours to remove
        with contextlib.suppress(OSError):
            path.unlink()


def checkpoint_scene_file(path: Path | str) -> Path | None:
    """The scene file a checkpoint was written for (None if its run was started from Python);
    CheckpointError if ``path`` is not a readable dolfmb checkpoint."""
    name = str(_load(Path(path))["scene_file"])
    return Path(name) if name else None


def read_checkpoint(path: Path | str, scene, comm) -> dict[str, np.ndarray]:
    """The entries of the checkpoint ``path`` for resuming ``scene``: all of them on rank 0, all but
    the channels elsewhere. Raises the same :class:`CheckpointError` on every rank when the file is
    missing or not a dolfmb checkpoint, was written for another scene (naming the first field that
    differs; only ``solver.t_end`` may), or ``solver.t_end`` lies before the checkpoint's time."""
    path = Path(path)
    entries, failure = None, None
    if comm.rank == 0:
        try:
            entries = _load(path)
            stored = json.loads(str(entries["scene_fingerprint"]))
            current = json.loads(scene_fingerprint(scene))
            difference = _first_difference(stored, current)
            if difference is not None:
                raise CheckpointError(f"{path}: {_scene_difference(*difference)}")
            t, step, dt = float(entries["time"]), int(entries["step"]), scene.solver.dt
            if int(round(scene.solver.t_end / dt)) < step:
                raise CheckpointError(f"{path}: solver.t_end = {scene.solver.t_end:g} s is before the checkpoint's "
                                      f"time {t:.6g} s (step {step}): a resumed run can only go on; set "
                                      f"solver.t_end >= {t:.6g} s")
            _check_halving(entries, scene, path)
        except CheckpointError as exc:
            failure = str(exc)
    if comm.size > 1:
        failure = comm.bcast(failure, root=0)
    if failure is not None:
        raise CheckpointError(failure)
    if comm.size > 1:
        shared = comm.bcast(None if entries is None else
                            {k: v for k, v in entries.items() if not k.startswith("channel_")}, root=0)
        entries = entries if comm.rank == 0 else shared
    return entries


def _check_halving(entries: dict, scene, path: Path) -> None:
    """CheckpointError unless the checkpoint's step halving state is one a run leaves (0 when absent:
    checkpoints before the step halving), before anything of the resumed run is written."""
    from .integrate import check_halving_state  # integrate imports the scene and the systems: not at import

    try:
        numbers = scalars(entries)
        check_halving_state(numbers["halving_level"], numbers["halving_wait"], scene.solver.max_step_halvings)
    except ValueError as exc:
        raise CheckpointError(f"{path}: {exc}") from None


def checkpoint_steps(checkpoint_every: float | None, dt: float) -> int | None:
    """Steps between checkpoints: ``checkpoint_every`` (s of simulated time, > 0, finite) rounded to
    whole steps of ``dt``, at least one; None for None. CheckpointError for a bad value."""
    if checkpoint_every is None:
        return None
    value = float(checkpoint_every)
    if not (math.isfinite(value) and value > 0):
        raise CheckpointError(f"checkpoint_every = {checkpoint_every!r}: must be a finite time > 0 (s)")
    return max(1, int(round(value / dt)))
