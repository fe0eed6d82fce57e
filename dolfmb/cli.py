"""The ``dolfmb`` command line.

    dolfmb run SCENE.toml -o OUT.npz [--checkpoint-every T] [--force] [--no-progress | --progress] [--plot PLOT.png]
               [--png CHAIN.png]
    dolfmb run [SCENE.toml] --resume OUT.npz [--checkpoint-every T] [...]
    dolfmb run SCENE.toml -o OUT.npz --vtx OUT.bp
    dolfmb vtx OUT.npz -o OUT.bp
    dolfmb animate OUT.npz -o ARM.gif|ARM.mp4 [--scale S] [--color body|FIELD] [--camera PRESET] [--fps N] [--every K]
    dolfmb sweep SWEEP.toml -o OUTDIR [--force | --resume] [--ranks-per-case R] [--no-progress | --progress]
    dolfmb info SCENE.toml

Everything heavy (DOLFINx, the solver, matplotlib, pyvista) is imported inside
the commands, so ``dolfmb --help`` answers at once.

Exit codes: 0 success, 1 other handled error (e.g. the viz extra missing for
--plot/--png; a write of the results that fails during the run, e.g. a full
disk), 2 bad command line or invalid/missing scene (``SceneError``) or an
output path that is refused or cannot be written before the first step,
or a checkpoint that cannot be resumed (``CheckpointError``),
3 solver failure (``SolverError``), 130 interrupted.

Under MPI (``mpirun -n N dolfmb run ...``) only rank 0 prints, and every rank
ends with the same exit code: the ranks agree on the outcome at the end, and
a rank that fails while the others cannot get there (they wait in a
collective call) prints its error and aborts them all after
``MPI_EXIT_WAIT`` seconds.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import io
import math
import os
import pathlib
import stat
import sys
import time
import traceback
import warnings
from collections.abc import Sequence

PROG = "dolfmb"

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_SCENE = 2  # bad input: command line, scene, output path
EXIT_SOLVER = 3
EXIT_INTERRUPTED = 130

#: seconds a failed rank waits for the others at the end before it aborts them (MPI)
MPI_EXIT_WAIT = 10.0


class _Handled(Exception):
    """An error already turned into a message and an exit code."""

    def __init__(self, message: str, code: int) -> None:
        super().__init__(message)
        self.code = code


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("dolfmb")
    except Exception:  # not installed (run from a source tree)
        return "unknown"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Simulate flexible multibody chains with FEniCSx (DOLFINx).",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    run = sub.add_parser(
        "run",
        help="simulate a scene and write the results NPZ",
        description="Simulate SCENE.toml, write the results to OUT.npz and optionally plot/render them.",
    )
    run.add_argument("scene", type=pathlib.Path, nargs="?", metavar="SCENE.toml",
                     help="scene file (with --resume: default the one the checkpoint was written for)")
    run.add_argument("-o", "--output", type=pathlib.Path, metavar="OUT.npz",
                     help="results file to write (not with --resume)")
    run.add_argument("--checkpoint-every", type=_positive_time, metavar="T",
                     help="write a checkpoint OUT.checkpoint.npz every T s of simulated time (rounded to whole "
                          "steps) and at the end")
    run.add_argument("--resume", type=pathlib.Path, metavar="OUT.npz",
                     help="continue the run of OUT.npz from its checkpoint OUT.checkpoint.npz to the scene's "
                          "solver.t_end (the scene may change solver.t_end only) and write the whole run to OUT.npz")
    run.add_argument("--force", action="store_true",
                     help="replace OUT.npz even if it exists and is not a results file written by dolfmb")
    shown = run.add_mutually_exclusive_group()
    shown.add_argument("--no-progress", action="store_true", help="do not show the progress bar")
    shown.add_argument("--progress", action="store_true",
                       help="show the progress bar also when stderr is not a terminal (under mpirun it never is)")
    run.add_argument(
        "--plot", type=pathlib.Path, metavar="PLOT", help="also plot tip deflections and energies to this PNG"
    )
    run.add_argument(
        "--png", type=pathlib.Path, metavar="PNG", help="also render the chain at the final time to this PNG"
    )
    run.add_argument("--vtx", type=pathlib.Path, metavar="OUT.bp",
                     help="also write the time series of the deformed centreline with its fields for ParaView "
                          "(ADIOS2 VTX; written at the end, and after a solver failure up to it)")
    run.set_defaults(handler=_cmd_run)

    static = sub.add_parser(
        "static",
        help="solve the static equilibrium of a scene and write it as a results NPZ",
        description="Solve the static equilibrium of SCENE.toml at t = 0 (as solver.kind = \"static\": gravity, "
                    "distributed loads, hinge torques and springs, in solver.load_steps increments) and write it "
                    "to OUT.npz: the channels of a run at the one time t = 0.",
    )
    static.add_argument("scene", type=pathlib.Path, metavar="SCENE.toml", help="scene file")
    static.add_argument("-o", "--output", type=pathlib.Path, required=True, metavar="OUT.npz",
                        help="results file to write")
    static.add_argument("--force", action="store_true",
                        help="replace OUT.npz even if it exists and is not a results file written by dolfmb")
    static.add_argument(
        "--png", type=pathlib.Path, metavar="PNG", help="also render the chain at its equilibrium to this PNG"
    )
    static.set_defaults(handler=_cmd_run, static=True, resume=None, checkpoint_every=None, no_progress=True,
                        progress=False, plot=None, vtx=None)

    vtx = sub.add_parser(
        "vtx",
        help="export a results NPZ to ADIOS2 VTX (OUT.bp) for ParaView",
        description="Write the time series of the deformed centreline of OUT.npz (inertial axes) with the fields "
                    "u, psi, displacement, section_forces and section_moments to OUT.bp (ParaView: "
                    "ADIOS2VTXReader).",
    )
    vtx.add_argument("results", type=pathlib.Path, metavar="OUT.npz", help="results file")
    vtx.add_argument("-o", "--output", type=pathlib.Path, required=True, metavar="OUT.bp",
                     help="VTX output (a directory ending in .bp; an earlier VTX output there is replaced)")
    vtx.set_defaults(handler=_cmd_vtx)

    anim = sub.add_parser(
        "animate",
        help="animate a results NPZ to a GIF or MP4",
        description="Draw the chain of OUT.npz at its output times off screen and write the movie (.gif or .mp4).",
    )
    anim.add_argument("results", type=pathlib.Path, metavar="OUT.npz", help="results file")
    anim.add_argument("-o", "--output", type=pathlib.Path, required=True, metavar="ARM.gif",
                      help="movie to write: .gif or .mp4")
    anim.add_argument("--scale", type=_finite_float, default=1.0, metavar="S",
                      help="magnify the elastic displacement about the rigid chain S times (1)")
    anim.add_argument("--color", default="body", metavar="body|FIELD",
                      help="colour by body (default) or by a field: displacement, u_x, u_y, u_z, psi_x, psi_y, "
                           "psi_z, N, Q_y, Q_z, T, M_y, M_z")
    anim.add_argument("--camera", default="auto", metavar="PRESET",
                      help="auto (the normal of the plane of motion; default), iso, xy, xz or yz")
    anim.add_argument("--fps", type=_finite_float, default=20.0, metavar="N", help="frames per second (20)")
    anim.add_argument("--every", type=_positive_int, default=1, metavar="K", help="every K-th record (1)")
    anim.set_defaults(handler=_cmd_animate)

    sweep = sub.add_parser(
        "sweep",
        help="run a parameter sweep of a scene (across MPI ranks under mpirun)",
        description="Run the cases of SWEEP.toml (a base scene and values for named fields, as a grid or a list "
                    "of cases) into OUTDIR: case_NNNN.npz per case, summary.csv and summary.npz. Under mpirun "
                    "the cases are dealt out to groups of --ranks-per-case ranks as they become free.",
    )
    sweep.add_argument("sweep", type=pathlib.Path, metavar="SWEEP.toml", help="sweep file")
    sweep.add_argument("-o", "--output", type=pathlib.Path, required=True, metavar="OUTDIR",
                       help="folder for the case results and the summary (created if missing)")
    again = sweep.add_mutually_exclusive_group()
    again.add_argument("--force", action="store_true", help="replace the sweep files OUTDIR holds")
    again.add_argument("--resume", action="store_true",
                       help="finish the same sweep in OUTDIR: run only the cases without a complete NPZ")
    sweep.add_argument("--ranks-per-case", type=_positive_int, default=1, metavar="R",
                       help="MPI ranks that run one case together (1)")
    shown = sweep.add_mutually_exclusive_group()
    shown.add_argument("--no-progress", action="store_true", help="do not show the progress line")
    shown.add_argument("--progress", action="store_true",
                       help="show the progress line also when stderr is not a terminal (under mpirun, which "
                            "pipes the ranks' output, it never is)")
    sweep.set_defaults(handler=_cmd_sweep)

    info = sub.add_parser(
        "info",
        help="describe a scene without simulating it",
        description="Load SCENE.toml, check it and print a description of the model.",
    )
    info.add_argument("scene", type=pathlib.Path, metavar="SCENE.toml", help="scene file")
    info.set_defaults(handler=_cmd_info)

    modes = sub.add_parser(
        "modes",
        help="natural frequencies, damping ratios and mode shapes about the operating point",
        description="Linearise SCENE.toml about its initial state (rest, or the steady motion its rates and "
                    "prescribed laws define) and print the lowest modes; zero roots (rigid-body modes) apart.",
    )
    modes.add_argument("scene", type=pathlib.Path, metavar="SCENE.toml", help="scene file")
    modes.add_argument("-n", "--count", type=_positive_int, default=10, metavar="K", help="number of modes (10)")
    modes.add_argument("--target", type=_finite_float, default=0.0, metavar="SIGMA",
                       help="shift-and-invert target in 1/s: the modes nearest to it (0)")
    modes.add_argument("--dense", action="store_true", help="all roots by LAPACK instead of SLEPc")
    modes.add_argument("--json", action="store_true", help="print JSON instead of a table")
    modes.add_argument("--png", type=pathlib.Path, metavar="DIR", help="render each mode shape to DIR/mode_K.png")
    modes.add_argument("--npz", type=pathlib.Path, metavar="MODES.npz",
                       help="write eigenvalues, eigenvectors (complex, over the named states) and mode-shape "
                            "centrelines")
    modes.set_defaults(handler=_cmd_modes)

    lin = sub.add_parser(
        "linearize",
        help="write the linear state-space model x' = A x + B u, y = C x + D u",
        description="Linearise SCENE.toml about its operating point and write A, B, C, D (and the descriptor "
                    "form E x' = A_d x + B_d u) with input, output and state names to SS.npz.",
    )
    lin.add_argument("scene", type=pathlib.Path, metavar="SCENE.toml", help="scene file")
    lin.add_argument("-o", "--output", type=pathlib.Path, required=True, metavar="SS.npz", help="file to write")
    lin.add_argument("--modes", type=_nonnegative_int, metavar="K",
                     help="also a reduced model with the zero roots and the K lowest vibration modes")
    lin.add_argument("--sparse", action="store_true", help="descriptor matrices as CSR, no dense state form")
    lin.set_defaults(handler=_cmd_linearize)
    return parser


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text}: must be a finite number")
    return value


def _positive_time(text: str) -> float:
    value = float(text)
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{text}: must be a finite time > 0 (s)")
    return value


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value}: must be >= 1")
    return value


def _nonnegative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"{value}: must be >= 0")
    return value


# -------------------------------------------------------------- commands


def _load(scene_path: pathlib.Path):
    # load_scene reports a missing or unreadable file as a SceneError too
    from dolfmb.scene import load_scene

    return load_scene(scene_path)


class _Output(os.PathLike):
    """The -o path, with the SHA-256 of the scene file's bytes that simulate() writes into the results."""

    def __init__(self, path: pathlib.Path, scene_sha256: str | None) -> None:
        self.path, self.scene_sha256 = path, scene_sha256

    def __fspath__(self) -> str:
        return os.fspath(self.path)

    def __repr__(self) -> str:
        return f"_Output({str(self.path)!r})"


def _check_output(output: pathlib.Path, scene_path: pathlib.Path, force: bool) -> None:
    """Refuse an -o that would destroy what is there: the scene file, a directory, device, FIFO or
    socket, and (unless ``force``) a file that is not a results file written by dolfmb."""
    from dolfmb import viz

    try:
        mode = os.stat(output).st_mode
    except (FileNotFoundError, NotADirectoryError):
        return  # a new file: its directory is made and checked by writing the marker when the run starts
    except OSError as exc:
        raise _Handled(f"-o {output}: cannot check the results file: {exc.strerror}", EXIT_SCENE) from None
    with contextlib.suppress(OSError):
        if os.path.samefile(output, scene_path):
            raise _Handled(f"-o {output}: is the scene file; write the results to another file, e.g. "
                           f"{scene_path.with_suffix('.npz')}", EXIT_SCENE)
    if stat.S_ISDIR(mode):
        raise _Handled(f"-o {output}: is a directory; -o names the results file, e.g. {output / 'results.npz'}",
                       EXIT_SCENE)
    if not stat.S_ISREG(mode):
        kind = next((name for test, name in ((stat.S_ISCHR, "character device"), (stat.S_ISBLK, "block device"),
                                             (stat.S_ISFIFO, "FIFO"), (stat.S_ISSOCK, "socket")) if test(mode)),
                    "special file")
        raise _Handled(f"-o {output}: is a {kind}, not a regular file; the results go to a new file or replace "
                       "a results file written by dolfmb", EXIT_SCENE)
    if not force and viz.results_status(output) is None:
        raise _Handled(f"-o {output}: exists and is not a results file written by dolfmb (an NPZ with format = "
                       f"'{viz.RESULTS_FORMAT}'); not replaced: choose another file, or pass --force to replace it",
                       EXIT_SCENE)


def _make_directory(output: pathlib.Path) -> None:
    """Create the directories -o needs (a one-line error, exit code 2, if that cannot be done)."""
    parent = output.parent
    existing = parent
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise _Handled(f"-o {output}: {existing} is not a directory; the results need a directory to go in",
                       EXIT_SCENE)
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise _Handled(f"-o {output}: cannot create the directory {exc.filename or parent}: {exc.strerror}",
                       EXIT_SCENE) from None


def _resume_paths(path: pathlib.Path) -> tuple[pathlib.Path, pathlib.Path]:
    """``(results, checkpoint)`` of ``--resume PATH``: PATH names the results file, or its checkpoint."""
    from dolfmb.checkpoint import checkpoint_path

    if path.name.endswith(".checkpoint.npz"):
        return path.with_name(path.name.removesuffix(".checkpoint.npz") + ".npz"), path
    return path, checkpoint_path(path)


def _run_paths(args: argparse.Namespace) -> tuple[pathlib.Path, pathlib.Path | None]:
    """``(results, checkpoint to resume from or None)``; fills in ``args.scene`` for ``--resume`` without
    a scene from the checkpoint (one-line errors, exit code 2, for what does not fit together)."""
    if args.resume is None:
        if args.scene is None or args.output is None:
            raise _Handled(f"run needs {'SCENE.toml' if args.scene is None else '-o OUT.npz'} (or --resume OUT.npz "
                           "to continue a run from its checkpoint)", EXIT_SCENE)
        return args.output, None
    output, checkpoint = _resume_paths(args.resume)
    if args.output is not None and args.output != output:
        raise _Handled(f"-o {args.output} with --resume {args.resume}: a resumed run writes the results it "
                       f"continues, {output}; leave out -o", EXIT_SCENE)
    if args.scene is None:
        from dolfmb.checkpoint import checkpoint_scene_file

        args.scene = checkpoint_scene_file(checkpoint)
        if args.scene is None:
            raise _Handled(f"--resume {args.resume}: the checkpoint is of a run started from Python; name its scene "
                           "file: dolfmb run SCENE.toml --resume ...", EXIT_SCENE)
    return output, checkpoint


def _has_records(path: pathlib.Path) -> bool:
    """Whether the results file holds at least one record (a failure before the first, e.g. of a static
    solve, leaves only the incomplete marker)."""
    import numpy as np

    try:
        with np.load(path, allow_pickle=False) as data:
            return "t" in data.files and data["t"].size > 0
    except (OSError, ValueError):
        return False


def _cmd_run(args: argparse.Namespace) -> int:
    output, resume = _run_paths(args)
    _check_output(output, args.scene, args.force)
    if args.vtx is not None:
        _check_vtx(args.vtx)
    scene = _load(args.scene)
    if getattr(args, "static", False):
        scene.solver.kind = "static"
        scene.validate()  # what a static solve needs (a held base, no rates)
    try:
        digest = hashlib.sha256(args.scene.read_bytes()).hexdigest()
    except OSError:  # gone since it was read: simulate() hashes the Scene instead
        digest = None
    _make_directory(output)
    from dolfmb.simulate import simulate

    started_at = time.time()
    start = time.perf_counter()
    try:
        restart = ({} if args.checkpoint_every is None and resume is None else
                   {"checkpoint_every": args.checkpoint_every, "resume": resume, "scene_file": args.scene})
        results = simulate(scene, _Output(output, digest), progress="always" if args.progress else not args.no_progress,
                           **restart)
    except Exception as exc:
        if _classify(exc) == EXIT_SOLVER and output.is_file() and output.stat().st_mtime >= started_at - 1:
            if _has_records(output):
                also = f" and {args.vtx}" if args.vtx is not None and _export(output, args, quiet=True) else ""
                raise _Handled(f"{exc} (results up to the failure are in {output}{also})", EXIT_SOLVER) from exc
            raise _Handled(f"{exc} (nothing was recorded: {output} holds the incomplete marker)",
                           EXIT_SOLVER) from exc
        raise
    wall = time.perf_counter() - start
    resumed = f", resumed from {resume}" if resume is not None else ""
    print(f"{PROG}: wrote {output} ({wall:.1f} s wall time{resumed})")
    if "static_increments" in results:
        from dolfmb.statics import summary

        print(f"{PROG}: {summary(results)}")
    if results.get("cost_steps", 0) > 0:  # absent only from stand-ins for simulate (the CLI tests' fakes)
        cost = {key.removeprefix("cost_"): value.item() for key, value in results.items() if key.startswith("cost_")}
        steps, steps_s = cost["steps"], cost["steps_s"]
        print(f"{PROG}: cost: build {cost['build_s']:.2f} s, {steps} steps in {steps_s:.2f} s "
              f"({1e3 * steps_s / steps:.2f} ms/step, {cost['solve_s']:.2f} s in the solver), "
              f"{cost['newton_iterations'] / steps:.1f} Newton its/step, "
              f"{cost['jacobian_refreshes']} Jacobian refreshes, {cost['residual_evaluations']} residual evaluations"
              + (f", {cost['step_halvings']} step halving{'s' * (cost['step_halvings'] != 1)}"
                 if cost.get("step_halvings") else ""))
    if "quality_energy_residual" in results:  # above QUALITY_THRESHOLD simulate() has warned (one line, stderr)
        from dolfmb.simulate import quality_summary

        print(f"{PROG}: quality: {quality_summary(results)}")

    if args.vtx is not None and _export(output, args):
        print(f"{PROG}: wrote {args.vtx}")
    if getattr(args, "rank", 0) == 0 and (args.plot is not None or args.png is not None):
        try:
            from dolfmb import viz
        except ImportError as exc:  # pragma: no cover - viz itself imports only numpy
            raise _Handled(f"plotting needs the viz extra: {exc}", EXIT_FAILURE) from exc
        try:
            if args.plot is not None:
                print(f"{PROG}: wrote {viz.plot_tips(output, args.plot)}")
            if args.png is not None:
                print(f"{PROG}: wrote {viz.render_chain(output, args.png)}")
        except ImportError as exc:
            raise _Handled(
                f"{exc}; --plot/--png need the viz extra: pip install 'dolfmb[viz]'", EXIT_FAILURE
            ) from exc
    return EXIT_OK


def _check_vtx(path: pathlib.Path, option: str = "--vtx") -> None:
    """Refuse a VTX output path before anything runs (exit code 2)."""
    from dolfmb.vtx import VtxError, check_vtx_path

    try:
        check_vtx_path(path, option)
    except VtxError as exc:
        raise _Handled(str(exc), EXIT_SCENE) from None


def _export(output: pathlib.Path, args: argparse.Namespace, quiet: bool = False) -> bool:
    """``run --vtx``: the results file exported to ``args.vtx`` on rank 0; a failed export is a one-line
    error, exit code 1 (the results file stays as it is)."""
    from dolfmb.vtx import VtxError

    try:
        return _write_vtx(output, args.vtx, args.rank, quiet)
    except VtxError as exc:
        raise _Handled(f"{exc} (the results are in {output}: export them with dolfmb vtx)", EXIT_FAILURE) from None


def _write_vtx(results: pathlib.Path, vtx: pathlib.Path, rank: int, quiet: bool = False) -> bool:
    """Export the results file to ``vtx`` on rank 0 (the other ranks: False); VtxError if it cannot be
    done. ``quiet``: without the warning that the results are incomplete (a failed run says so itself)."""
    if rank != 0:
        return False
    from dolfmb import viz
    from dolfmb.vtx import write_vtx

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", UserWarning)
        entries = viz.load_results(results)
    write_vtx(entries, vtx, name=str(results))
    for warning in [] if quiet else caught:  # an incomplete file: its records are exported, with a warning
        warnings.warn(str(warning.message), UserWarning, stacklevel=2)
    return True


def _results_file(path: pathlib.Path) -> None:
    """A one-line error (exit code 2) unless ``path`` is a results file written by dolfmb."""
    from dolfmb import viz

    if not path.is_file():
        raise _Handled(f"{path}: no such results file", EXIT_SCENE)
    if viz.results_status(path) is None:
        raise _Handled(f"{path}: not a dolfmb results file (an NPZ with format = '{viz.RESULTS_FORMAT}')",
                       EXIT_SCENE)


def _cmd_vtx(args: argparse.Namespace) -> int:
    _results_file(args.results)
    from dolfmb.vtx import VtxError

    try:
        if _write_vtx(args.results, args.output, args.rank):
            print(f"{PROG}: wrote {args.output}")
    except VtxError as exc:
        raise _Handled(str(exc), EXIT_SCENE) from None
    return EXIT_OK


def _cmd_animate(args: argparse.Namespace) -> int:
    _results_file(args.results)
    from dolfmb.animate import AnimationError, animate

    try:
        out, n = animate(args.results, args.output, scale=args.scale, color=args.color, camera=args.camera,
                         fps=args.fps, every=args.every)
    except AnimationError as exc:
        raise _Handled(str(exc), EXIT_SCENE) from None
    except ImportError as exc:
        raise _Handled(f"{exc}; animate needs the viz extra: pip install 'dolfmb[viz]'", EXIT_FAILURE) from None
    print(f"{PROG}: wrote {out} ({n} frames)")
    return EXIT_OK


def _cmd_sweep(args: argparse.Namespace) -> int:
    from dolfmb.sweep import SweepError, load_sweep, run_sweep

    start = time.perf_counter()
    try:
        sweep = load_sweep(args.sweep)
        rows = run_sweep(sweep, args.output, force=args.force, resume=args.resume,
                         ranks_per_case=args.ranks_per_case,
                         progress="always" if args.progress else not args.no_progress)
    except SweepError as exc:
        raise _Handled(str(exc), EXIT_SCENE) from None
    if args.rank != 0:
        return EXIT_OK
    failed = [(k, row["message"]) for k, row in sorted(rows.items()) if row["status"] != "ok"]
    print(f"{PROG}: sweep: {len(rows)} cases, {len(rows) - len(failed)} ok, {len(failed)} failed, in "
          f"{time.perf_counter() - start:.1f} s; wrote {args.output / 'summary.csv'} and summary.npz")
    if failed:
        k, message = failed[0]
        more = f" (and {len(failed) - 1} more)" if len(failed) > 1 else ""
        raise _Handled(f"{len(failed)} of {len(rows)} cases failed, see {args.output / 'summary.csv'}: case {k}: "
                       f"{message}{more}", EXIT_FAILURE)
    return EXIT_OK


def _cmd_info(args: argparse.Namespace) -> int:
    scene = _load(args.scene)
    from dolfmb.simulate import describe, physics_warnings

    print(describe(scene))
    for message in physics_warnings(scene):
        print(f"{PROG}: warning: {message}", file=sys.stderr)
    return EXIT_OK


def _cmd_modes(args: argparse.Namespace) -> int:
    import json

    scene = _load(args.scene)
    from dolfmb import statespace

    model = statespace.linearize(scene)
    result = statespace.modes(model, args.count, args.target, "dense" if args.dense else "slepc")
    rows = [{"mode": k + 1, "omega_rad_s": float(w), "frequency_hz": float(w / (2 * math.pi)),
             "damping_ratio": float(z), "eigenvalue": [float(lam.real), float(lam.imag)],
             "kind": "unstable" if u else ("vibration" if lam.imag > 0 else "real")}
            for k, (w, z, lam, u) in enumerate(zip(result.frequency, result.damping_ratio, result.eigenvalues,
                                                    result.unstable))]
    holding = {k: v for k, v in model.hold_forces.items() if abs(v) > 1e-9}
    if args.json:
        print(json.dumps({"scene": scene.name, "zero_roots": result.zero_roots, "modes": rows,
                          "hold_forces": holding}, indent=2))
    else:
        print(f"{scene.name}: {len(model.state_names)} states; zero roots (rigid-body modes, cyclic "
              f"coordinates): {result.zero_roots}")
        for name, value in holding.items():
            print(f"  holding the motion takes {value:.6g} (row {name}): not a free steady motion")
        print(f"{'mode':>4} {'omega [rad/s]':>15} {'f [Hz]':>13} {'zeta':>11}  kind")
        for r in rows:
            print(f"{r['mode']:>4} {r['omega_rad_s']:>15.8g} {r['frequency_hz']:>13.7g} {r['damping_ratio']:>11.3e}  "
                  f"{r['kind']}")
    if args.npz is not None or args.png is not None:
        import numpy as np

        channels = statespace.mode_shape_results(model, result.vectors)
    if args.npz is not None:
        args.npz.parent.mkdir(parents=True, exist_ok=True)
        np.savez(args.npz, eigenvalues=result.eigenvalues, eigenvectors=result.vectors,
                 state_names=np.array(model.state_names), operating_point=model.x0,
                 zero_roots=result.zero_roots, **{f"shape_{k}": v for k, v in channels.items()})
        print(f"{PROG}: wrote {args.npz}", file=sys.stderr if args.json else sys.stdout)
    if args.png is not None:
        from dolfmb import viz

        args.png.mkdir(parents=True, exist_ok=True)
        npz = args.png / "modes.npz"
        np.savez(npz, **channels)
        for r in rows:
            title = f"mode {r['mode']}: {r['frequency_hz']:.5g} Hz, zeta {r['damping_ratio']:.2g}"
            out = viz.render_chain(npz, args.png / f"mode_{r['mode']}.png", step=r["mode"], title=title)
            print(f"{PROG}: wrote {out}", file=sys.stderr if args.json else sys.stdout)
    return EXIT_OK


def _cmd_linearize(args: argparse.Namespace) -> int:
    scene = _load(args.scene)
    from dolfmb import statespace

    model = statespace.linearize(scene)
    reduced = None
    if args.modes is not None:
        try:
            reduced = statespace.truncate(model, args.modes)
        except ValueError as exc:
            raise _Handled(f"--modes {args.modes}: {exc}", EXIT_SCENE) from None
    args.output.parent.mkdir(parents=True, exist_ok=True)
    statespace.save(model, args.output, sparse=args.sparse, reduced=reduced)
    if args.sparse:
        form = "descriptor form as CSR"
    elif model.A is None:
        form = "descriptor form only (E singular: massless unknowns)"
    else:
        form = f"state form and descriptor form (cond(E) = {model.E_condition:.1e})"
    print(f"{PROG}: wrote {args.output}: {len(model.state_names)} states, {len(model.input_names)} inputs, "
          f"{len(model.output_names)} outputs, {form}")
    if reduced is not None:
        print(f"{PROG}: reduced model {reduced[0].A.shape[0]} states, static error bound {reduced[1]:.3e}")
    return EXIT_OK


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """Warnings as one line, ``dolfmb: warning: ...``, on stderr."""
    print(f"{PROG}: warning: {message}", file=sys.stderr)


def _drop_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """Ranks other than 0 under MPI: rank 0 shows the warnings."""


# -------------------------------------------------------------- errors


def _scene_error_types() -> tuple[type[BaseException], ...]:
    mod = sys.modules.get("dolfmb.scene")
    err = getattr(mod, "SceneError", None)
    return (err,) if isinstance(err, type) else ()


def _solver_error_types() -> tuple[type[BaseException], ...]:
    # Only consulted once an exception is in flight: by then the solver modules
    # are normally loaded; if they cannot be imported, fall back to RuntimeError.
    try:
        from dolfmb.integrate import SolverError
    except Exception:
        return (RuntimeError,)
    return (SolverError,)


def _output_error_types() -> tuple[type[BaseException], ...]:
    mod = sys.modules.get("dolfmb.results")  # loaded by the time it raises OutputError
    err = getattr(mod, "OutputError", None)
    return (err,) if isinstance(err, type) else ()


def _checkpoint_error_types() -> tuple[type[BaseException], ...]:
    mod = sys.modules.get("dolfmb.checkpoint")
    err = getattr(mod, "CheckpointError", None)
    return (err,) if isinstance(err, type) else ()


def _classify(exc: BaseException) -> int | None:
    if isinstance(exc, _checkpoint_error_types()):
        return EXIT_SCENE
    if isinstance(exc, _output_error_types()):
        return EXIT_SCENE if getattr(exc, "at_start", True) else EXIT_FAILURE
    if isinstance(exc, _scene_error_types()):
        return EXIT_SCENE
    if isinstance(exc, _solver_error_types()):
        return EXIT_SOLVER
    return None


def _error(message: object) -> None:
    print(f"{PROG}: error: {message}", file=sys.stderr)


def _outcome(args: argparse.Namespace, parallel: bool) -> tuple[int, str | None]:
    """Run the command: its exit code and error message (None on success).

    An unexpected exception propagates when serial; under MPI its traceback is printed by its
    rank and it ends the run with code 1 like any other error.
    """
    try:
        return args.handler(args), None
    except _Handled as exc:
        return exc.code, str(exc)
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED, "interrupted"
    except Exception as exc:
        code = _classify(exc)
        if code is not None:
            return code, str(exc)
        if not parallel:
            raise
        traceback.print_exc()
        first = next(iter(str(exc).splitlines()), "")  # the traceback above has the rest
        return EXIT_FAILURE, f"internal error: {type(exc).__name__}: {first}"


def _agree(comm, code: int, message: str | None) -> int:
    """The exit code all ranks end with: the first failed rank's; rank 0 prints its message.

    The ranks meet in a non-blocking barrier. A failed rank whose peers do not arrive within
    :data:`MPI_EXIT_WAIT` s (they wait in a collective call it left) prints its error and aborts
    the job with its code; a rank that succeeded waits (the others may still be writing).
    """
    from mpi4py import MPI

    request = comm.Ibarrier()
    deadline = time.monotonic() + MPI_EXIT_WAIT
    while not request.Test():
        if code != EXIT_OK and time.monotonic() > deadline:
            _error(f"{message} (on rank {comm.rank}; the other ranks did not stop: aborting them)")
            sys.stderr.flush()
            MPI.COMM_WORLD.Abort(code)
        time.sleep(0.005)
    outcomes = comm.allgather((code, message))
    code, message = next(((c, m) for c, m in outcomes if c != EXIT_OK), (EXIT_OK, None))
    if comm.rank == 0 and message is not None:
        _error(message)
    return code


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line with ``argv`` (default: ``sys.argv[1:]``); return the exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version, usage errors (code 2)
        return exc.code if isinstance(exc.code, int) else EXIT_FAILURE
    comm = None
    if args.command in ("run", "static", "sweep"):  # the only commands that run in parallel
        from mpi4py import MPI

        if MPI.COMM_WORLD.size > 1:
            comm = MPI.COMM_WORLD.Dup()  # its own context: the final agreement never meets the solver's calls
    args.rank = 0 if comm is None else comm.rank
    shown = warnings.showwarning
    warnings.showwarning = _show_warning if args.rank == 0 else _drop_warning
    try:
        # only rank 0 prints: the others' stdout goes nowhere, their errors are agreed on below
        with contextlib.redirect_stdout(io.StringIO()) if args.rank else contextlib.nullcontext():
            code, message = _outcome(args, parallel=comm is not None)
    finally:
        warnings.showwarning = shown
    if comm is not None:
        code = _agree(comm, code, message)
        comm.Free()
        return code
    if message is not None:
        _error(message)
    return code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
