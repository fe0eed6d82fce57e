#!/usr/bin/env python
"""Cold build time and evaluation cost against the number of bodies: whole-chain forms vs body-local forms.

The old system (:class:`dolfmb.system.System`) writes every body's integrand
with the whole inboard chain in it, so its forms grow with the number of
bodies N and their compilation with it (issue 8). The body-local system
(:class:`dolfmb.bodysystem.BodySystem`) has one form set for any N. For each
N and each system, a fresh subprocess with an empty JIT cache
(``XDG_CACHE_HOME`` = a new temporary directory) builds the system, then its
Jacobian forms, and times the build, a residual and a Jacobian evaluation
(median of repeats, warm) at a random state. The chain is the one of
``step_cost.py`` (aluminium tubes, revolute hinges about z, y, z, ...,
20 P2 cells per body, generalized-alpha); its exact tip frames (the
default) on the body-local system, the paper's on the whole-chain one,
which has no others.

    python benchmarks/build_scaling.py                 # body-local N = 1, 3, 10, 30; old N = 1, 2
    python benchmarks/build_scaling.py --old 1 2 3     # the old system for more N (3: minutes)
    python benchmarks/build_scaling.py --new 1 3 --repeats 3

Prints a table and writes results/build_scaling.json. Wall times depend on
the load of the machine (the JSON records the load average); compare rows of
one run.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
_MARK = "@@BUILD_SCALING_JSON@@"


def worker(cfg: dict) -> dict:
    """Build one system with the current (empty) JIT cache and time it; runs in its own process."""
    sys.path.insert(0, str(ROOT))
    sys.path.insert(0, str(ROOT / "benchmarks"))
    t0 = time.perf_counter()
    import dolfmb  # noqa: F401  (loads the wheel's PETSc before dolfinx)
    import numpy as np
    from dolfinx import fem

    from step_cost import chain_scene

    import_s = time.perf_counter() - t0
    scene = chain_scene(cfg["bodies"], cfg["cells"], cfg["degree"])
    if cfg["system"] == "old":  # the whole-chain forms have the paper's tip frames only
        scene.model.tip_frames = "paper"
    rng = np.random.default_rng(1)
    out = {"import_s": import_s}
    if cfg["system"] == "old":
        from dolfmb.system import System

        t0 = time.perf_counter()
        system = System(scene, conservative=False)
        out["build_s"] = time.perf_counter() - t0
        out["jacobian_build_s"] = 0.0  # compiled with the residual
        for f in system.u.state + system.u.rates:
            f.x.array[:] = rng.normal(size=f.x.array.size) * 1e-3
        system.shift.value = 2e3

        def residual():
            return [fem.assemble_vector(form) for form in system.F_form]

        from dolfinx.fem import petsc as fem_petsc

        J = fem_petsc.create_matrix(system.J_form, kind="mpi")

        def jacobian():  # as the Integrator does it
            J.zeroEntries()
            fem_petsc.assemble_matrix(J, system.J_form)
            J.assemble()
    else:
        from dolfmb.bodysystem import BodySystem
        from dolfmb.integrate import linear_solver

        t0 = time.perf_counter()
        system = BodySystem(scene, conservative=False)
        out["build_s"] = time.perf_counter() - t0
        # the Integrator's matrix: without the borders for the Schur complement solve (dolfmb.schur)
        out["linear_solver"] = linear_solver(system)
        borders = out["linear_solver"] == "lu"
        t0 = time.perf_counter()
        J = system.create_matrix(borders=borders)  # builds the Jacobian forms
        out["jacobian_build_s"] = time.perf_counter() - t0
        for f in system.state + system.rates:
            f.x.array[:] = rng.normal(size=f.x.array.size) * 1e-3

        def residual():
            return system.residual_blocks()

        def jacobian():  # as the Integrator does it (its assembly; not the factorisation)
            system.assemble_jacobian(2e3, J, borders=borders)

    out["unknowns"] = int(sum(V.dofmap.index_map.size_local * V.dofmap.index_map_bs
                              for V in (system.spaces if hasattr(system, "spaces") else [])))
    for name, fn in (("residual_ms", residual), ("jacobian_ms", jacobian)):
        fn()
        times = []
        for _ in range(cfg["repeats"]):
            t0 = time.perf_counter()
            fn()
            times.append(1e3 * (time.perf_counter() - t0))
        out[name] = statistics.median(times)
    if cfg["steps"]:  # a short run through simulate() with this system (warm: the forms are compiled)
        import dataclasses

        import dolfmb.simulate as simulate_module
        from dolfmb.bodysystem import BodySystem
        from dolfmb.system import System

        cls = System if cfg["system"] == "old" else BodySystem
        simulate_module.build_system = lambda scene, comm, conservative: cls(scene, comm, conservative=conservative)
        scene.solver = dataclasses.replace(scene.solver, t_end=cfg["steps"] * scene.solver.dt, output_every=cfg["steps"])
        try:
            r = simulate_module.simulate(scene)
        except Exception as exc:  # a failure is a result of the benchmark
            out["run_error"] = f"{type(exc).__name__}: {exc}"
        else:
            steps = float(r["cost_steps"])
            out["step_ms"] = 1e3 * float(r["cost_steps_s"]) / steps
            out["newton_per_step"] = float(r["cost_newton_iterations"]) / steps
            out["jacobian_refreshes"] = int(r["cost_jacobian_refreshes"])
    return out


def run(cfg: dict, timeout: float) -> dict:
    with tempfile.TemporaryDirectory(prefix="dolfmb-cold-") as cache:
        env = dict(os.environ, XDG_CACHE_HOME=cache)
        try:
            proc = subprocess.run([sys.executable, __file__, "--worker", json.dumps(cfg)], env=env,
                                  capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            return {"error": f"did not finish in {timeout:.0f} s"}
    for line in proc.stdout.splitlines():
        if line.startswith(_MARK):
            return json.loads(line[len(_MARK):])
    return {"error": (proc.stderr.strip().splitlines() or ["no output"])[-1]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--new", type=int, nargs="*", default=[1, 3, 10, 30], help="body counts, body-local system")
    ap.add_argument("--old", type=int, nargs="*", default=[1, 2], help="body counts, whole-chain system")
    ap.add_argument("--cells", type=int, default=20)
    ap.add_argument("--degree", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--steps", type=int, default=100, help="steps of a timed run per system (0: none)")
    ap.add_argument("--timeout", type=float, default=1800.0, help="seconds per build (default 1800)")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        print(_MARK + json.dumps(worker(json.loads(args.worker))))
        return
    rows = []
    load_start = os.getloadavg()
    for system, counts in (("body-local", args.new), ("old", args.old)):
        for n in counts:
            cfg = {"system": "new" if system == "body-local" else "old", "bodies": n, "cells": args.cells,
                   "degree": args.degree, "repeats": args.repeats, "steps": args.steps}
            print(f"{system} N = {n} ...", end=" ", flush=True)
            r = run(cfg, args.timeout)
            print(r["error"] if "error" in r else f"{r['build_s'] + r['jacobian_build_s']:.1f} s")
            rows.append(dict(cfg, system=system, **r))
    print()
    print(f"{'system':<11} {'N':>3} {'unknowns':>8} {'cold build':>11} {'of it Jacobian':>15} {'residual':>10} "
          f"{'Jacobian':>10} {'step':>10} {'Newton/step':>12}")
    for r in rows:
        if "error" in r:
            print(f"{r['system']:<11} {r['bodies']:>3}  {r['error']}")
            continue
        step = (f"{r['step_ms']:>7.2f} ms {r['newton_per_step']:>12.1f}" if "step_ms" in r
                else f"  {r.get('run_error', '')}")
        print(f"{r['system']:<11} {r['bodies']:>3} {r['unknowns']:>8} {r['build_s'] + r['jacobian_build_s']:>9.1f} s "
              f"{r['jacobian_build_s']:>13.1f} s {r['residual_ms']:>7.2f} ms {r['jacobian_ms']:>7.1f} ms {step}")
    out = ROOT / "results" / "build_scaling.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps({"rows": rows, "load_average": [load_start, os.getloadavg()],
                               "machine": platform.platform(), "python": platform.python_version(),
                               "cells": args.cells, "degree": args.degree}, indent=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
