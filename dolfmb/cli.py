"""The ``dolfmb`` command line.

    dolfmb run SCENE.toml -o OUT.npz [--no-progress] [--plot PLOT.png] [--png CHAIN.png]
    dolfmb info SCENE.toml

Everything heavy (DOLFINx, the solver, matplotlib, pyvista) is imported inside
the commands, so ``dolfmb --help`` answers at once.

Exit codes: 0 success, 1 other handled error (e.g. the viz extra missing for
--plot/--png), 2 bad command line or invalid/missing scene (``SceneError``),
3 solver failure (``SolverError``), 130 interrupted.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time
import warnings
from collections.abc import Sequence

PROG = "dolfmb"

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_SCENE = 2
EXIT_SOLVER = 3
EXIT_INTERRUPTED = 130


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
    run.add_argument("scene", type=pathlib.Path, metavar="SCENE.toml", help="scene file")
    run.add_argument(
        "-o", "--output", type=pathlib.Path, required=True, metavar="OUT.npz", help="results file to write"
    )
    run.add_argument("--no-progress", action="store_true", help="do not show the progress bar")
    run.add_argument(
        "--plot", type=pathlib.Path, metavar="PLOT", help="also plot tip deflections and energies to this PNG"
    )
    run.add_argument(
        "--png", type=pathlib.Path, metavar="PNG", help="also render the chain at the final time to this PNG"
    )
    run.set_defaults(handler=_cmd_run)

    info = sub.add_parser(
        "info",
        help="describe a scene without simulating it",
        description="Load SCENE.toml, check it and print a description of the model.",
    )
    info.add_argument("scene", type=pathlib.Path, metavar="SCENE.toml", help="scene file")
    info.set_defaults(handler=_cmd_info)
    return parser


# -------------------------------------------------------------- commands


def _load(scene_path: pathlib.Path):
    # load_scene reports a missing or unreadable file as a SceneError too
    from dolfmb.scene import load_scene

    return load_scene(scene_path)


def _cmd_run(args: argparse.Namespace) -> int:
    scene = _load(args.scene)
    from dolfmb.simulate import simulate

    output: pathlib.Path = args.output
    output.parent.mkdir(parents=True, exist_ok=True)
    started_at = time.time()
    start = time.perf_counter()
    try:
        simulate(scene, output, progress=not args.no_progress)
    except Exception as exc:
        if _classify(exc) == EXIT_SOLVER and output.is_file() and output.stat().st_mtime >= started_at - 1:
            raise _Handled(f"{exc} (results up to the failure are in {output})", EXIT_SOLVER) from exc
        raise
    wall = time.perf_counter() - start
    print(f"{PROG}: wrote {output} ({wall:.1f} s wall time)")

    if args.plot is not None or args.png is not None:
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


def _cmd_info(args: argparse.Namespace) -> int:
    scene = _load(args.scene)
    from dolfmb.simulate import describe, physics_warnings

    print(describe(scene))
    for message in physics_warnings(scene):
        print(f"{PROG}: warning: {message}", file=sys.stderr)
    return EXIT_OK


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """Warnings as one line, ``dolfmb: warning: ...``, on stderr."""
    print(f"{PROG}: warning: {message}", file=sys.stderr)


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


def _classify(exc: BaseException) -> int | None:
    if isinstance(exc, _scene_error_types()):
        return EXIT_SCENE
    if isinstance(exc, _solver_error_types()):
        return EXIT_SOLVER
    return None


def _error(message: object) -> None:
    print(f"{PROG}: error: {message}", file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line with ``argv`` (default: ``sys.argv[1:]``); return the exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version, usage errors (code 2)
        return exc.code if isinstance(exc.code, int) else EXIT_FAILURE
    shown = warnings.showwarning
    warnings.showwarning = _show_warning
    try:
        return args.handler(args)
    except _Handled as exc:
        _error(exc)
        return exc.code
    except KeyboardInterrupt:
        _error("interrupted")
        return EXIT_INTERRUPTED
    except Exception as exc:
        code = _classify(exc)
        if code is None:
            raise
        _error(exc)
        return code
    finally:
        warnings.showwarning = shown


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
