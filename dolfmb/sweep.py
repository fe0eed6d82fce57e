"""Parameter sweeps: one base scene, values for named fields, the cases run across MPI ranks.

A sweep file (TOML) names the base scene and the values (see README, "Parameter sweeps")::

    scene = "arm.toml"                      # relative to the sweep file
    outputs = ["peak_tip_deflection", "energy_residual"]   # optional; default all of OUTPUTS

    [grid]                                  # the cartesian product of the lists ...
    "bodies[0].E" = [5e10, 7e10]
    "solver.dt" = {start = 1e-3, stop = 4e-3, count = 3, spacing = "log"}

    # ... or an explicit list of cases instead of [grid]:
    # [[cases]]
    # "bodies[0].E" = 5e10

Field paths are those of the scene's dict form (:func:`dolfmb.scene.scene_to_dict`, the TOML
layout: ``bodies[0].E``, ``hinges[0].stiffness[0]``, ``base.torques[0]``; ``base.joint.X`` is
accepted for ``base.X``). Every case's scene is built and validated before any case runs.
:func:`run_sweep` writes ``case_NNNN.npz`` (the results NPZ of :func:`dolfmb.simulate.simulate`),
``summary.csv`` and ``summary.npz`` and the manifest ``sweep.json`` into the output folder.
"""

from __future__ import annotations

import copy
import csv
import io
import itertools
import json
import math
import os
import re
import threading
import time
import tomllib
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .scene import FlexibleBody, Scene, SceneError, load_scene, scene_from_dict, scene_to_dict

#: the scalar outputs a sweep can put in its summary, with the columns each gives (README table)
OUTPUTS = ("peak_tip_deflection", "final_joint_angles", "peak_root_moment", "peak_joint_torque", "energy_residual",
           "wall_time", "newton_iterations")
MANIFEST = "sweep.json"
MANIFEST_FORMAT = "dolfmb-sweep"
_KEYS = ("scene", "outputs", "grid", "cases")
_RANGE_KEYS = ("start", "stop", "count", "spacing")
_TOKEN = re.compile(r"\.?([A-Za-z_][A-Za-z0-9_]*)|\[(\d+)\]")
_ASK, _GIVE = 1, 2  # message tags of the dispatcher


class SweepError(ValueError):
    """Bad sweep input or output folder: a one-line message naming the key, field or path."""


@dataclass(frozen=True)
class Case:
    """One case: its index, the values it sets (field path -> value) and its validated scene."""

    index: int
    values: dict[str, Any]
    scene: Scene


@dataclass(frozen=True)
class Sweep:
    """A parsed sweep: ``fields`` (the varied paths, in order), its cases and the chosen outputs."""

    path: Path
    scene_path: Path
    fields: tuple[str, ...]
    cases: tuple[Case, ...]
    outputs: tuple[str, ...]


# ------------------------------------------------------------------ field paths


def _json(value: Any) -> str:
    """A value as JSON, for messages and the summary (a TOML date as its text)."""
    return json.dumps(value, default=str)


def parse_path(path: str) -> list[str | int]:
    """``"bodies[0].E"`` -> ``["bodies", 0, "E"]``; a leading ``base.joint.`` is ``base.``."""
    tokens: list[str | int] = []
    pos = 0
    while pos < len(path):
        m = _TOKEN.match(path, pos)
        # a name after a dot, but the first without one; an index after anything but the start
        if m is None or (m.group(1) is None and pos == 0) or (m.group(1) and (path[pos] == ".") != (pos > 0)):
            raise SweepError(f"sweep field {path!r}: not a field path; write it as in the scene's TOML layout, "
                             "e.g. bodies[0].E, solver.dt, hinges[0].stiffness[0]")
        tokens.append(m.group(1) if m.group(1) else int(m.group(2)))
        pos = m.end()
    if not tokens:
        raise SweepError("sweep field '': not a field path; e.g. bodies[0].E")
    if tokens[:2] == ["base", "joint"]:  # the base joint's keys sit in [base] itself in the TOML layout
        tokens = ["base"] + tokens[2:]
    return tokens


def _show_path(tokens: list[str | int]) -> str:
    return "".join(f"[{t}]" if isinstance(t, int) else (f".{t}" if k else t) for k, t in enumerate(tokens))


def resolve(data: dict, path: str) -> tuple[Any, Any]:
    """The container and key of ``path`` in a scene dict (SweepError naming the field if it has none)."""
    tokens = parse_path(path)
    node: Any = data
    for k, token in enumerate(tokens):
        where = _show_path(tokens[:k]) or "the scene"
        if isinstance(token, int):
            if not isinstance(node, list):
                raise SweepError(f"sweep field {path!r}: {where} is not a list (it is {_json(node)})")
            if token >= len(node):
                raise SweepError(f"sweep field {path!r}: {where} has {len(node)} entries (indices 0 to "
                                 f"{len(node) - 1})")
        elif isinstance(node, list):
            raise SweepError(f"sweep field {path!r}: {where} is a list; name an entry, e.g. {where}[0].{token}")
        elif not isinstance(node, dict):
            raise SweepError(f"sweep field {path!r}: {where} is not a table (it is {_json(node)})")
        elif token not in node:
            raise SweepError(f"sweep field {path!r}: no such field in the scene; {where} has: "
                             + ", ".join(node))
        if k == len(tokens) - 1:
            return node, token
        node = node[token]
    raise AssertionError("unreachable")


def field_value(data: dict, path: str) -> Any:
    container, key = resolve(data, path)
    return container[key]


def _set(data: dict, path: str, value: Any) -> None:
    container, key = resolve(data, path)
    container[key] = value


# ------------------------------------------------------------------ reading a sweep


def _range(spec: dict, where: str, base: Any) -> list:
    """The values of a range table ``{start, stop, count, spacing = "linear" | "log"}``."""
    unknown = [k for k in spec if k not in _RANGE_KEYS]
    if unknown:
        raise SweepError(f"{where}.{unknown[0]}: unknown key of a range; allowed: " + ", ".join(_RANGE_KEYS)
                         + " (a list of values is written [v1, v2, ...])")
    for key in ("start", "stop", "count"):
        if key not in spec:
            raise SweepError(f"{where}.{key}: required key of a range missing (start, stop, count)")
    start, stop, count = spec["start"], spec["stop"], spec["count"]
    spacing = spec.get("spacing", "linear")
    for key, value in (("start", start), ("stop", stop)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise SweepError(f"{where}.{key} = {value!r}: must be a finite number")
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise SweepError(f"{where}.count = {count!r}: must be an integer >= 1")
    if spacing not in ("linear", "log"):
        raise SweepError(f"{where}.spacing = {spacing!r}: must be one of linear, log")
    if spacing == "log" and not (start > 0 and stop > 0):
        raise SweepError(f"{where}: spacing = log needs start > 0 and stop > 0 (got {start!r}, {stop!r})")
    values = (np.geomspace if spacing == "log" else np.linspace)(start, stop, count).tolist()
    values[0], values[-1] = start, stop if count > 1 else start  # the ends exactly as written
    if isinstance(base, int) and not isinstance(base, bool):  # an integer field (cells, output_every, ...)
        odd = next((v for v in values if v != round(v)), None)
        if odd is not None:
            raise SweepError(f"{where}: the field is an integer but the range gives {odd!r}; choose start, stop "
                             "and count that give whole numbers, or list the values")
        values = [int(round(v)) for v in values]
    return values


def _grid(grid: Any, base: dict) -> tuple[list[str], list[dict[str, Any]]]:
    if not isinstance(grid, dict) or not grid:
        raise SweepError("grid: must be a table of field = [values] or field = {start, stop, count}, with at "
                         "least one field")
    fields, lists = [], []
    for path, spec in grid.items():
        where = f"grid.{json.dumps(path)}"
        current = field_value(base, path)
        if isinstance(spec, dict):
            values = _range(spec, where, current)
        elif isinstance(spec, list):
            values = spec
        else:
            raise SweepError(f"{where} = {_json(spec)}: must be a list of values [v1, v2, ...] or a range "
                             "{start, stop, count}")
        if not values:
            raise SweepError(f"{where}: an empty list of values; give at least one")
        fields.append(path)
        lists.append(values)
    return fields, [dict(zip(fields, combo)) for combo in itertools.product(*lists)]


def _cases(cases: Any, base: dict) -> tuple[list[str], list[dict[str, Any]]]:
    if not isinstance(cases, list) or not cases:
        raise SweepError("cases: must be an array of tables [[cases]] (field = value), at least one")
    fields: list[str] = []
    for k, case in enumerate(cases):
        if not isinstance(case, dict) or not case:
            raise SweepError(f"cases[{k}]: must be a table of field = value with at least one field")
        for path in case:
            field_value(base, path)
            if path not in fields:
                fields.append(path)
    return fields, [dict(case) for case in cases]


def _case_scene(base: dict, index: int, values: dict[str, Any]) -> Scene:
    from .simulate import check_runnable

    data = copy.deepcopy(base)
    for path, value in values.items():
        _set(data, path, copy.deepcopy(value))
    shown = ", ".join(f"{p} = {_json(v)}" for p, v in values.items())
    try:
        scene = scene_from_dict(data)
        check_runnable(scene)
    except SceneError as exc:
        raise SweepError(f"case {index} ({shown}): {exc}") from None
    return scene


def load_sweep(path: str | Path) -> Sweep:
    """Read a sweep file and build and validate the scene of every case (SweepError on bad input)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise SweepError(f"{path}: file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise SweepError(f"{path}: TOML syntax error: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SweepError(f"{path}: cannot read file ({exc})") from None
    unknown = [k for k in data if k not in _KEYS]
    if unknown:
        raise SweepError(f"{unknown[0]}: unknown key of a sweep file; allowed: " + ", ".join(_KEYS))
    if not isinstance(data.get("scene"), str):
        raise SweepError("scene: required, the base scene file (a string, relative to the sweep file)")
    scene_path = path.parent / data["scene"]
    try:
        base = scene_to_dict(load_scene(scene_path))
    except SceneError as exc:  # the file's own errors name it already
        raise SweepError(f"scene: {exc}" if exc.path == str(scene_path) else f"scene {scene_path}: {exc}") from None
    outputs = data.get("outputs", list(OUTPUTS))
    if not isinstance(outputs, list) or not outputs:
        raise SweepError("outputs: must be a list of at least one of " + ", ".join(OUTPUTS))
    for name in outputs:
        if name not in OUTPUTS:
            raise SweepError(f"outputs: {_json(name)} is not an output; allowed: " + ", ".join(OUTPUTS))
    if ("grid" in data) == ("cases" in data):
        raise SweepError("a sweep file has either a [grid] table or [[cases]] tables (one of them)")
    fields, sets = _grid(data["grid"], base) if "grid" in data else _cases(data["cases"], base)
    # a case of [[cases]] that leaves a field out runs with the base scene's value: its column shows it
    cases = tuple(Case(k, {p: values.get(p, field_value(base, p)) for p in fields}, _case_scene(base, k, values))
                  for k, values in enumerate(sets))
    if "peak_joint_torque" in data.get("outputs", ()):
        without = next((c for c in cases if not c.scene.solver.joint_loads), None)
        if without is not None:
            raise SweepError(f"outputs: peak_joint_torque needs solver.joint_loads = true (case {without.index} has "
                             "false): set it in the base scene")
    return Sweep(path, scene_path, tuple(fields), cases, tuple(dict.fromkeys(outputs)))


# ------------------------------------------------------------------ outputs


def output_columns(name: str, scene: Scene, results: dict[str, np.ndarray]) -> dict[str, float]:
    """The summary columns of output ``name`` (one of :data:`OUTPUTS`) of a completed run.

    ``peak_tip_deflection.<body>`` (m): max over the output times of |tip_u| of each flexible body;
    ``final.<joint coordinate>`` (rad; Euler parameters for a spherical hinge): ``joint_angles`` at
    the last time, named by ``joint_names``; ``peak_root_moment.<body>`` (N m): max over the times of
    sqrt(M_y^2 + M_z^2) of ``section_moments`` at the body's first centreline point (its root);
    ``peak_joint_torque.<joint speed>`` (N m): max over the times of |``joint_torque``|, named by
    ``joint_rate_names`` (with ``solver.joint_loads``; none without);
    ``energy_residual``: ``quality_energy_residual`` (:func:`dolfmb.simulate.run_quality`);
    ``wall_s`` (s): ``cost_build_s + cost_steps_s``; ``newton_iterations``: ``cost_newton_iterations``.
    """
    flexible = [(b, body.name) for b, body in enumerate(scene.bodies) if isinstance(body, FlexibleBody)]
    if name == "peak_tip_deflection":
        tips = np.linalg.norm(np.asarray(results["tip_u"]), axis=-1)
        return {f"peak_tip_deflection.{n}": float(np.max(tips[:, b])) for b, n in flexible}
    if name == "final_joint_angles":
        angles = np.asarray(results["joint_angles"])[-1]
        return {f"final.{n}": float(a) for n, a in zip(results["joint_names"], angles)}
    if name == "peak_root_moment":
        rows = np.asarray(results["centreline_body"])
        moments = np.asarray(results["section_moments"])
        return {f"peak_root_moment.{n}": float(np.max(np.linalg.norm(moments[:, np.argmax(rows == b), 1:], axis=-1)))
                for b, n in flexible}
    if name == "peak_joint_torque":
        if "joint_torque" not in results:
            return {}
        torques = np.abs(np.asarray(results["joint_torque"]))
        return {f"peak_joint_torque.{n}": float(np.nanmax(torques[:, k])) for k, n in enumerate(results["joint_rate_names"])}
    if name == "energy_residual":
        return {"energy_residual": float(results["quality_energy_residual"])}
    if name == "wall_time":
        return {"wall_s": float(results["cost_build_s"]) + float(results["cost_steps_s"])}
    if name == "newton_iterations":
        return {"newton_iterations": float(results["cost_newton_iterations"])}
    raise ValueError(f"unknown output {name!r}; one of {', '.join(OUTPUTS)}")


def case_outputs(sweep: Sweep, case: Case, results: dict[str, np.ndarray]) -> dict[str, float]:
    out: dict[str, float] = {}
    for name in sweep.outputs:
        out.update(output_columns(name, case.scene, results))
    return out


# ------------------------------------------------------------------ the output folder


def case_file(sweep: Sweep, index: int) -> str:
    """``case_0003.npz`` (4 digits, more for 10000 cases or more)."""
    return f"case_{index:0{max(4, len(str(len(sweep.cases) - 1)))}d}.npz"


def manifest(sweep: Sweep) -> dict:
    """What identifies a sweep in its output folder (``sweep.json``): its fields and, per case, the
    values and the :func:`~dolfmb.results.scene_digest` of its scene (the ``scene_sha256`` of its NPZ)."""
    from .results import scene_digest

    return {"format": MANIFEST_FORMAT, "sweep_file": str(sweep.path.resolve()),
            "scene_file": str(sweep.scene_path.resolve()), "fields": list(sweep.fields),
            "cases": [{"values": case.values, "scene_sha256": scene_digest(case.scene)} for case in sweep.cases]}


def _write_text(path: Path, text: str) -> None:
    """Write ``text`` atomically (``path.part``, then ``os.replace``)."""
    tmp = path.with_name(path.name + ".part")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _ours(outdir: Path) -> list[Path]:
    """The files of a sweep in ``outdir``: manifest, summaries, case NPZs (and their temp files)."""
    names = {MANIFEST, "summary.csv", "summary.npz"}
    return sorted(p for p in outdir.iterdir()
                  if p.name.removesuffix(".part") in names or re.fullmatch(r"case_\d+\.npz(\.part)?", p.name))


def prepare_output(sweep: Sweep, outdir: Path, force: bool, resume: bool) -> list[int]:
    """Make ``outdir`` ready and write its manifest; the indices of the cases to run.

    A folder that holds a sweep's files is refused unless ``force`` (its sweep files are removed;
    a ``case_*.npz`` not written by dolfmb is never removed) or ``resume`` (the same sweep: the
    cases whose NPZ is complete with the case's ``scene_sha256`` are not run again).
    """
    from .viz import results_status

    if outdir.exists() and not outdir.is_dir():
        raise SweepError(f"-o {outdir}: exists and is not a directory; -o names the folder of the sweep's files")
    wanted = manifest(sweep)
    todo = list(range(len(sweep.cases)))
    if resume:
        try:
            previous = json.loads((outdir / MANIFEST).read_text())
        except (OSError, ValueError):
            raise SweepError(f"--resume: {outdir} holds no sweep manifest {MANIFEST} that can be read; run "
                             "without --resume") from None
        same = json.loads(json.dumps(wanted))  # the values as the manifest holds them
        if previous.get("fields") != same["fields"] or previous.get("cases") != same["cases"]:
            raise SweepError(f"--resume: {outdir} holds another sweep (other fields, values or scenes); use "
                             "another folder, or --force to replace it")
        todo = [k for k, case in enumerate(wanted["cases"])
                if (results_status(outdir / case_file(sweep, k)) or {}) != {"complete": True,
                                                                         "scene_sha256": case["scene_sha256"]}]
    try:
        outdir.mkdir(parents=True, exist_ok=True)
        existing = _ours(outdir)
    except OSError as exc:
        raise SweepError(f"-o {outdir}: cannot create or read the folder: {exc.strerror or exc}") from None
    if existing and not resume:
        if not force:
            raise SweepError(f"-o {outdir}: holds the files of a sweep ({existing[0].name}, ...); not mixed with "
                             "this one: choose another folder, --resume to finish the same sweep, or --force to "
                             "replace them")
        foreign = [p for p in existing if p.suffix == ".npz" and p.name.startswith("case_")
                   and results_status(p) is None]
        if foreign:
            raise SweepError(f"-o {outdir}: {foreign[0].name} is not a results file written by dolfmb; not removed "
                             "(--force replaces only a sweep's own files): move it or choose another folder")
        try:
            for p in existing:
                p.unlink()
        except OSError as exc:
            raise SweepError(f"-o {outdir}: cannot remove {exc.filename}: {exc.strerror}") from None
    try:
        _write_text(outdir / MANIFEST, json.dumps(wanted, indent=1))
    except OSError as exc:
        raise SweepError(f"-o {outdir}: cannot write to the folder: {exc.strerror or exc}") from None
    return todo


def _csv_cell(value: Any) -> str:
    if isinstance(value, str):
        return value
    if isinstance(value, float):
        return repr(value)
    return _json(value)


def _npz_column(values: list) -> np.ndarray:
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        return np.array(values, dtype=float if any(isinstance(v, float) for v in values) else int)
    if all(isinstance(v, str) for v in values):
        return np.array(values)
    return np.array([_json(v) for v in values])


def write_summary(sweep: Sweep, outdir: Path, rows: dict[int, dict]) -> None:
    """``summary.csv`` and ``summary.npz``: one row per case (``pending`` until it has run)."""
    from .results import write_npz

    outputs = list(dict.fromkeys(key for k in sorted(rows) for key in rows[k]["outputs"]))
    table = []
    for case in sweep.cases:
        row = rows.get(case.index, {"status": "pending", "message": "", "outputs": {}})
        table.append([case.index, *(case.values[p] for p in sweep.fields), row["status"], row["message"],
                      *(row["outputs"].get(name, math.nan) for name in outputs)])
    columns = ["case", *sweep.fields, "status", "message", *outputs]
    text = io.StringIO()
    writer = csv.writer(text, lineterminator="\n")
    writer.writerow(columns)
    writer.writerows([_csv_cell(v) for v in line] for line in table)
    _write_text(outdir / "summary.csv", text.getvalue())
    arrays = {name: _npz_column([line[k] for line in table]) for k, name in enumerate(columns)}
    arrays.update(format=np.array("dolfmb-sweep-summary"), columns=np.array(columns),
                  fields=np.array(sweep.fields, dtype=str), outputs=np.array(outputs, dtype=str))
    write_npz(outdir / "summary.npz", arrays)


def completed_row(sweep: Sweep, outdir: Path, index: int) -> dict:
    """The summary row of a case whose complete NPZ is in ``outdir`` (``--resume``)."""
    with np.load(outdir / case_file(sweep, index), allow_pickle=False) as data:
        results = {key: data[key] for key in data.files}
    return {"status": "ok", "message": "", "outputs": case_outputs(sweep, sweep.cases[index], results)}


# ------------------------------------------------------------------ running


def _message(exc: BaseException) -> str:
    """One line for a failed case: the message of dolfmb's own errors, else also the type."""
    from .checkpoint import CheckpointError
    from .integrate import SolverError
    from .results import OutputError

    first = next(iter(str(exc).splitlines()), "")
    if isinstance(exc, (SceneError, SolverError, OutputError, CheckpointError)) and first:
        return first
    return f"{type(exc).__name__}: {first}" if first else type(exc).__name__


def run_case(sweep: Sweep, case: Case, outdir: Path, comm) -> dict:
    """Run one case on ``comm`` into ``outdir/case_NNNN.npz``; its summary row (outputs on rank 0 of
    ``comm``). A failure is the row's message (``status = "failed"``), unless it may be one rank's
    alone (then it is raised: the other ranks of ``comm`` cannot go on)."""
    from .results import on_every_rank
    from .simulate import simulate

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            results = simulate(case.scene, outdir / case_file(sweep, case.index), progress=False, comm=comm)
        except Exception as exc:
            if not on_every_rank(exc, comm):
                raise
            return {"status": "failed", "message": _message(exc), "outputs": {}}
    notes = list(dict.fromkeys(f"warning: {w.message}" for w in caught))
    return {"status": "ok", "message": "; ".join(notes),
            "outputs": case_outputs(sweep, case, results) if comm.rank == 0 else {}}


class _Board:
    """Rank 0's record of the sweep: the rows, the summary files (rewritten at every row) and the
    progress line; used by the main thread and the dispatcher thread alike (a lock)."""

    def __init__(self, sweep: Sweep, outdir: Path, rows: dict[int, dict], todo: list[int], progress: bool | str):
        from .simulate import Progress

        self.sweep, self.outdir, self.rows = sweep, outdir, rows
        self.lock = threading.Lock()
        self.pending = iter(todo)
        self.stopping = False
        self.done = self.failed = 0
        self.bar = Progress(len(todo), progress, unit="cases")
        write_summary(sweep, outdir, rows)

    def next_case(self) -> int | None:
        with self.lock:
            return None if self.stopping else next(self.pending, None)

    def add(self, index: int, row: dict) -> None:
        with self.lock:
            self.rows[index] = row
            self.done += 1
            self.failed += row["status"] != "ok"
            write_summary(self.sweep, self.outdir, self.rows)
            self.bar.update(self.done, f"{self.failed} failed" if self.failed else "")

    def tick(self) -> None:
        with self.lock:
            self.bar.update(self.done, f"{self.failed} failed" if self.failed else "")


def _serve(board: _Board, leaders, remote: int) -> None:
    """Rank 0's dispatcher thread: answer the other group leaders' requests (each carries the row
    of the leader's previous case) with the next case, until each of them has been told to stop.
    Polls (Iprobe, 5 ms sleeps) instead of a blocking receive, which would spin a core in MPICH."""
    from mpi4py import MPI

    status = MPI.Status()
    last_tick = time.monotonic()
    while remote:
        if leaders.Iprobe(source=MPI.ANY_SOURCE, tag=_ASK, status=status):
            source = status.Get_source()
            finished = leaders.recv(source=source, tag=_ASK)
            if finished is not None:
                board.add(*finished)
            index = board.next_case()
            leaders.send(index, dest=source, tag=_GIVE)
            remote -= index is None
        else:
            time.sleep(0.005)
            if time.monotonic() - last_tick > 0.5:
                board.tick()
                last_tick = time.monotonic()


def run_sweep(sweep: Sweep, outdir: Path, *, force: bool = False, resume: bool = False, ranks_per_case: int = 1,
              progress: bool | str = True, world=None) -> dict[int, dict]:
    """Run the cases of ``sweep`` across the ranks of ``world`` (default COMM_WORLD); the rows by case index
    (on rank 0; {} on the others).

    ``world`` is split into groups of ``ranks_per_case`` ranks, one communicator each; a case runs on
    one group. Rank 0 deals the cases out one at a time as groups become free (a dispatcher thread that
    answers the other groups' leaders) and runs cases itself. The output folder is prepared by rank 0
    (:func:`prepare_output`), and the summary rewritten there after every case. ``progress``: rank 0's
    progress line on stderr (:class:`dolfmb.simulate.Progress`: on a terminal only, or ``"always"``).
    """
    from mpi4py import MPI

    world = world or MPI.COMM_WORLD
    if world.size % ranks_per_case:
        raise SweepError(f"--ranks-per-case {ranks_per_case}: {world.size} MPI ranks do not divide into groups of "
                         f"{ranks_per_case}")
    if world.size > ranks_per_case and MPI.Query_thread() < MPI.THREAD_MULTIPLE:
        raise SweepError("several case groups need an MPI library with MPI_THREAD_MULTIPLE (rank 0's dispatcher "
                         "thread); run with --ranks-per-case equal to the number of ranks")
    failure, todo = None, []
    if world.rank == 0:
        try:
            todo = prepare_output(sweep, outdir, force, resume)
        except SweepError as exc:
            failure = str(exc)
    failure, todo = world.bcast((failure, todo), root=0)
    if failure is not None:
        raise SweepError(failure)
    group = world.Split(world.rank // ranks_per_case, world.rank)
    leaders = world.Split(0 if group.rank == 0 else MPI.UNDEFINED, world.rank)
    rows = _deal(sweep, outdir, todo, progress, group, leaders) if world.rank == 0 else _take(sweep, outdir, group,
                                                                                           leaders)
    # freed on success only: after an error rank 0's dispatcher thread may still tell the other groups to stop
    if leaders != MPI.COMM_NULL:
        leaders.Free()
    group.Free()
    return rows


def _deal(sweep: Sweep, outdir: Path, todo: list[int], progress: bool | str, group, leaders) -> dict[int, dict]:
    """Rank 0: deal the cases out (a dispatcher thread for the other groups) and run cases on its group."""
    rows = {k: completed_row(sweep, outdir, k) for k in range(len(sweep.cases)) if k not in todo}
    board = _Board(sweep, outdir, rows, todo, progress)
    server = None
    if leaders.size > 1:
        server = threading.Thread(target=_serve, args=(board, leaders, leaders.size - 1), daemon=True)
        server.start()
    try:
        while (index := board.next_case()) is not None:
            group.bcast(index, root=0)
            board.add(index, run_case(sweep, sweep.cases[index], outdir, group))
    except BaseException:
        board.stopping = True  # the other groups stop after their current case
        board.bar.close()
        raise
    group.bcast(None, root=0)
    if server is not None:
        server.join()  # the other groups' last rows
    board.bar.close()
    return board.rows


def _take(sweep: Sweep, outdir: Path, group, leaders) -> dict[int, dict]:
    """The other ranks: a group's leader asks rank 0 for a case (sending the row of its last one) and
    tells its group; the group runs it; until rank 0 answers None."""
    finished = None
    while True:
        if group.rank == 0:
            leaders.send(finished, dest=0, tag=_ASK)
            index = leaders.recv(source=0, tag=_GIVE)
            group.bcast(index, root=0)
        else:
            index = group.bcast(None, root=0)
        if index is None:
            return {}
        finished = (index, run_case(sweep, sweep.cases[index], outdir, group))
