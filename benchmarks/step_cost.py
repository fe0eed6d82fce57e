#!/usr/bin/env python
"""Cost of one time step of dolfmb, and where it goes.

Chains of N flexible aluminium tubes (revolute base about z, hinges about
y, z, y, ...; small initial hinge rates and elastic velocities so the chain
moves and bends) x cells per body x element degree.  For every configuration
a fresh subprocess builds the system a run uses (``dolfmb.simulate.build_system``:
the body-local one for these chains of 2 or more bodies, whose exact tip
frames matter; timed: UFL construction vs fem.form = FFCx + C compiler when
the JIT cache is cold), takes warm-up steps and then
times steps with:

* the residual and Jacobian callbacks (time.perf_counter around the
  Integrator callbacks, via a subclass),
* the linear solves (PETSc log events KSPSolve + PCSetUp, which SNES runs
  outside KSPSolve when the Jacobian is refreshed; MatLUFactorNum, MatSolve),
* the rest (PETSc TS/SNES and the Python of Integrator.step),

Newton iterations, Jacobian evaluations, unknowns; then, on the assembled
Jacobian, the cost of a bare sparse direct solve (the floor of any implicit
step: fresh LU + solve, numeric refactorisation, solve with a reused factor),
and bare assembly calls outside TS.  Prints a table and writes
results/step_cost.json.

10 bodies are opt-in (--ten): a step of 10 x 20 P2 costs ~0.1 s (the
whole-chain forms of 10 bodies compiled for ~13 min; the body-local ones
build in seconds at any N).

Run from the repo root:  python benchmarks/step_cost.py [--quick] [--ten] [--cold]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TARGET_MS = 0.5  # owner's target: 3 bodies x 20 P2 cells per step
TARGET_CONFIG = (3, 20, 2)
_MARK = "@@STEP_COST_JSON@@"

# Aluminium tube, 25 mm outer diameter, 2 mm wall, 1 m long.
ALU = dict(rho=2700.0, E=70e9, G=26e9)
_DO, _DI = 0.025, 0.021
TUBE = dict(A=math.pi / 4 * (_DO**2 - _DI**2), Iy=math.pi / 64 * (_DO**4 - _DI**4),
            Iz=math.pi / 64 * (_DO**4 - _DI**4), J=math.pi / 32 * (_DO**4 - _DI**4), ky=0.5, kz=0.5)
LENGTH = 1.0


# --------------------------------------------------------------------------- scene
class SmoothTorque:
    """T(t) = value ((1 - cos w t) / 2)^2: value, rate, 2nd and 3rd derivative vanish at t = 0,
    so the onset hardly excites the high bending modes.  A callable f(t, state) joint torque."""

    def __init__(self, value: float, frequency: float):
        self.value, self.frequency = value, frequency

    def __call__(self, t: float, state=None) -> float:
        return self.value * (0.5 * (1.0 - math.cos(self.frequency * t))) ** 2

    def __repr__(self) -> str:
        return f"SmoothTorque({self.value!r}, {self.frequency!r})"


def chain_scene(n_bodies: int, cells: int, degree: int, *, method: str = "alpha", dt: float = 1e-3,
                t_end: float = 1.0, torques: str | None = None, base_rate: float = 0.5,
                hinge_rate: float = 0.3, tip_velocity: float = 0.02):
    """The benchmark chain: revolute base about z, hinges about y, z, y, ...

    Default: no torques, small initial hinge rates (base_rate, +-hinge_rate,
    rad/s) and elastic velocities (tip_velocity (x/l)^2, m/s, in u_y and u_z).
    The hinge rates alternate in sign about each axis (+, -, -, +, +, -, ...:
    hinge k turns at hinge_rate (-1)^(k + k // 2)), so that the rigid angular
    velocities stay below |(hinge_rate, base_rate)| (0.58 rad/s) at any N.
    (Until commit 85f2894 they alternated from hinge to hinge, hence were the
    same about each axis and added up along the chain: at 50 bodies ~10 rad/s
    at the tip, at the start a torsional moment of 3.3e4 N m to balance at
    the second tip, 20 GPa of shear in the tube, and the first step failed.)
    Up to 3 bodies the two agree.
    ``torques``: base 10 N m at 20 rad/s and hinge 2 1 N m at 25 rad/s, with the
    profile "1-cos" (T (1 - cos w t), a TimeLaw: zero value and rate at t = 0)
    or "smooth" (:class:`SmoothTorque`, a callable: zero up to the 3rd derivative).
    The forms do not depend on these values (they are constants or initial data).
    """
    import dolfmb  # noqa: F401  (loads the PETSc of the wheel before dolfinx)
    from dolfmb.scene import Base, FlexibleBody, Joint, Scene, Solver, TimeLaw

    def profile(value, frequency):
        if torques == "1-cos":
            return TimeLaw("sinusoid", amplitude=value, frequency=frequency, phase=-math.pi / 2, offset=value)
        if torques == "smooth":
            return SmoothTorque(value, frequency)
        raise ValueError(f"torques = {torques!r}: use None, '1-cos' or 'smooth'")

    bodies = [FlexibleBody(name=f"link{k + 1}", length=LENGTH, cells=cells, degree=degree, **ALU, **TUBE,
                           initial_velocity=(tip_velocity, tip_velocity, 0.0, 0.0, 0.0))
              for k in range(n_bodies)]
    axes = ((0.0, 1.0, 0.0), (0.0, 0.0, 1.0))  # hinge 2 about y, hinge 3 about z, ...
    base_torque = (profile(10.0, 20.0),) if torques else None
    base = Base(kind="revolute", joint=Joint(kind="revolute", axes=((0.0, 0.0, 1.0),), rates=(base_rate,),
                                             torques=base_torque))
    hinges = []
    for k in range(n_bodies - 1):
        tq = (profile(1.0, 25.0),) if torques and k == 0 else None
        hinges.append(Joint(kind="revolute", axes=(axes[k % 2],), rates=(hinge_rate * (-1) ** (k + k // 2),),
                            torques=tq))
    return Scene(name=f"chain{n_bodies}-c{cells}-p{degree}", base=base, bodies=bodies, hinges=hinges,
                 solver=Solver(t_end=t_end, dt=dt, method=method))


def timed_build(scene):
    """Build the system a run of ``scene`` uses (:func:`dolfmb.simulate.build_system`: the body-local
    system for exact tip frames that matter or 4+ bodies, else the whole-chain one) with its JIT phases
    timed; returns (system, info).

    ufl_s: UFL construction (derivatives, replace, expand); fem_form_s:
    dolfinx.fem.form in total, of which codegen_s (FFCx code generation) and cc_s
    (the C compiler, through cffi) when a module is not in the cache yet;
    compiled_modules: how many modules this build compiled (0 = warm cache).
    """
    import dolfinx.fem as dfem
    import ffcx.codegeneration.jit as fjit
    import ffcx.compiler

    from mpi4py import MPI

    from dolfmb.simulate import build_system

    spent = {"form": 0.0, "compile_objects": 0.0, "codegen": 0.0, "modules": 0}
    originals = (dfem.form, fjit._compile_objects, ffcx.compiler.compile_ufl_objects)

    def timed(fn, key, count=False):
        def wrapper(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                spent[key] += time.perf_counter() - t0
                if count:
                    spent["modules"] += 1
        return wrapper

    dfem.form = timed(originals[0], "form")
    fjit._compile_objects = timed(originals[1], "compile_objects", count=True)
    ffcx.compiler.compile_ufl_objects = timed(originals[2], "codegen")
    t0 = time.perf_counter()
    try:
        system = build_system(scene, MPI.COMM_WORLD, scene.solver.method == "midpoint")
    finally:
        dfem.form, fjit._compile_objects, ffcx.compiler.compile_ufl_objects = originals
    total = time.perf_counter() - t0
    return system, {"build_s": total, "ufl_s": total - spent["form"], "fem_form_s": spent["form"],
                    "codegen_s": spent["codegen"], "cc_s": spent["compile_objects"] - spent["codegen"],
                    "compiled_modules": spent["modules"]}


def make_timed_integrator(system):
    """An Integrator whose TS callbacks are timed with perf_counter."""
    from dolfmb.integrate import Integrator

    class TimedIntegrator(Integrator):
        def __init__(self, system):
            self.reset_counters()
            super().__init__(system)

        def reset_counters(self):
            self.t_res = self.t_jac = 0.0
            self.n_res = self.n_jac = 0

        def _ifunction(self, ts, t, Y, Ydot, F):
            t0 = time.perf_counter()
            super()._ifunction(ts, t, Y, Ydot, F)
            self.t_res += time.perf_counter() - t0
            self.n_res += 1

        def _ijacobian(self, ts, t, Y, Ydot, shift, J, P):
            t0 = time.perf_counter()
            super()._ijacobian(ts, t, Y, Ydot, shift, J, P)
            self.t_jac += time.perf_counter() - t0
            self.n_jac += 1

    return TimedIntegrator(system)


# --------------------------------------------------------------------------- worker
EVENTS = ("TSStep", "SNESSolve", "SNESFunctionEval", "SNESJacobianEval", "KSPSolve", "PCSetUp",
          "MatLUFactorSym", "MatLUFactorNum", "MatSolve", "SNESLineSearch")


def _events():
    import dolfmb  # noqa: F401
    from petsc4py import PETSc

    return {name: PETSc.Log.Event(name).getPerfInfo() for name in EVENTS}


def _event_diff(a, b):
    return {k: {"time_s": b[k]["time"] - a[k]["time"], "count": int(b[k]["count"] - a[k]["count"])} for k in a}


def _repeat(fn, budget_s: float, min_n: int = 3, max_n: int = 50) -> list[float]:
    times = []
    t_start = time.perf_counter()
    while len(times) < max_n and (len(times) < min_n or time.perf_counter() - t_start < budget_s):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return times


def lu_floor(J, orderings: list[str], budget_s: float) -> dict:
    """Bare PETSc LU on the assembled Jacobian: fresh (symbolic + numeric) + solve,
    numeric refactorisation (same pattern, what a Jacobian refresh costs), solve alone."""
    from petsc4py import PETSc

    b = J.createVecLeft()
    b.setRandom()
    x = J.createVecRight()
    nnz = J.getInfo()["nz_used"]
    out = {"n": J.getSize()[0], "nnz": int(nnz), "mat_type": J.getType(), "orderings": {}}
    for ordering in orderings:
        def make():
            ksp = PETSc.KSP().create(J.comm)
            ksp.setType("preonly")
            pc = ksp.getPC()
            pc.setType("lu")
            pc.setFactorSolverType("petsc")
            pc.setFactorOrdering(ordering)
            ksp.setOperators(J)
            return ksp

        fresh = []
        t_start = time.perf_counter()
        while len(fresh) < 20 and (len(fresh) < 3 or time.perf_counter() - t_start < budget_s):
            ksp = make()
            t0 = time.perf_counter()
            ksp.setUp()
            ksp.solve(b, x)
            fresh.append(time.perf_counter() - t0)
            factor_nnz = ksp.getPC().getFactorMatrix().getInfo()["nz_used"]
            ksp.destroy()
        ksp = make()
        ksp.setUp()

        def refactor():
            # a changed matrix (same pattern): PCSetUp refactorises numerically only
            J.setValue(0, 0, 0.0, addv=PETSc.InsertMode.ADD_VALUES)
            J.assemble()
            ksp.getPC().setUp()

        ev0 = {k: PETSc.Log.Event(k).getPerfInfo()["count"] for k in ("MatLUFactorSym", "MatLUFactorNum")}
        numeric = _repeat(refactor, budget_s / 2, max_n=20)
        counts = {k: PETSc.Log.Event(k).getPerfInfo()["count"] - v for k, v in ev0.items()}
        if counts["MatLUFactorNum"] != len(numeric) or counts["MatLUFactorSym"] != 0:
            raise RuntimeError(f"refactorisation not measured as intended: {counts}, {len(numeric)} calls")
        residual = J.createVecLeft()

        def solve():
            ksp.solve(b, x)

        solves = _repeat(solve, budget_s / 4, min_n=5, max_n=200)
        J.mult(x, residual)
        residual.axpy(-1.0, b)
        out["orderings"][ordering] = {
            "fresh_lu_solve_ms": 1e3 * min(fresh), "numeric_refactor_ms": 1e3 * min(numeric),
            "solve_ms": 1e3 * min(solves), "factor_nnz": int(factor_nnz), "fill": factor_nnz / nnz,
            "relative_residual": residual.norm() / b.norm()}
        ksp.destroy()
        residual.destroy()
    return out


def timed_block(integ, n: int) -> dict:
    """Time n steps: wall and CPU per step, callbacks, PETSc events, Newton iterations."""
    snes = integ.ts.getSNES()
    integ.reset_counters()
    ev0 = _events()
    step_times, iters = [], []
    cpu0 = time.process_time()
    for _ in range(n):
        t0 = time.perf_counter()
        integ.step()
        step_times.append(time.perf_counter() - t0)
        iters.append(snes.getIterationNumber())
    cpu = time.process_time() - cpu0
    ev = _event_diff(ev0, _events())
    total = sum(step_times)
    # PCSetUp (the LU refactorisation after a Jacobian refresh) runs outside KSPSolve in
    # SNES with a lagged Jacobian; count it once either way
    nested = ev["KSPSolve"]["time_s"] >= ev["MatSolve"]["time_s"] + 0.9 * ev["PCSetUp"]["time_s"]
    lin = ev["KSPSolve"]["time_s"] + (0.0 if nested else ev["PCSetUp"]["time_s"])
    ms = lambda s: 1e3 * s / n  # noqa: E731  (per step, ms)
    return {
        "step_ms": {"mean": ms(total), "median": 1e3 * statistics.median(step_times),
                    "min": 1e3 * min(step_times), "max": 1e3 * max(step_times), "cpu": ms(cpu)},
        "per_step_ms": {"residual_callback": ms(integ.t_res), "jacobian_callback": ms(integ.t_jac),
                        "linear_solve": ms(lin),
                        "lu_factor": ms(ev["MatLUFactorSym"]["time_s"] + ev["MatLUFactorNum"]["time_s"]),
                        "triangular_solve": ms(ev["MatSolve"]["time_s"]),
                        "rest": ms(total - integ.t_res - integ.t_jac - lin)},
        "linear_solve_definition": "KSPSolve" + ("" if nested else " + PCSetUp (not nested)"),
        "per_step": {"newton_iterations": sum(iters) / n, "residual_evaluations": integ.n_res / n,
                     "jacobian_evaluations": integ.n_jac / n, "newton_min": min(iters), "newton_max": max(iters)},
        "per_call_ms": {"residual_callback": 1e3 * integ.t_res / max(integ.n_res, 1),
                        "jacobian_callback": 1e3 * integ.t_jac / max(integ.n_jac, 1)},
        "petsc_events": ev,
    }


def worker(cfg: dict) -> dict:
    import dolfmb  # noqa: F401  (first: loads the PETSc of the wheel)
    from petsc4py import PETSc

    PETSc.Log.begin()
    import numpy as np

    from dolfmb.simulate import body_local

    scene = chain_scene(cfg["bodies"], cfg["cells"], cfg["degree"], method=cfg["method"], dt=cfg["dt"])
    if cfg.get("snes_rtol") is not None:
        scene.solver.snes_rtol = cfg["snes_rtol"]
    if cfg.get("jacobian_lag") is not None:  # the Integrator keeps an option that is already set
        PETSc.Options().setValue("dolfmb_snes_lag_jacobian", cfg["jacobian_lag"])
    system, build = timed_build(scene)
    t0 = time.perf_counter()
    integ = make_timed_integrator(system)
    build["integrator_s"] = time.perf_counter() - t0
    for _ in range(cfg["warmup"]):
        integ.step()

    blocks = [timed_block(integ, cfg["steps"]) for _ in range(cfg.get("repeats", 1))]
    best = min(blocks, key=lambda blk: blk["step_ms"]["mean"])
    res = {
        "config": cfg,
        "system": "body-local" if body_local(scene) else "whole-chain",
        "unknowns": integ.x.getSize(),
        "globals": system.layout.nq + system.layout.nw,
        "build": build,
        **best,
        "reported_block": blocks.index(best),
        "blocks": [{"step_ms_mean": blk["step_ms"]["mean"], "step_ms_median": blk["step_ms"]["median"],
                    "cpu_ms": blk["step_ms"]["cpu"], "newton": blk["per_step"]["newton_iterations"]}
                   for blk in blocks],
        "sim_time_reached_s": integ.ts.getTime(),
        "load_average": os.getloadavg(),
    }

    # bare calls outside TS at the current state
    F, J, budget = integ.F, integ.J, cfg["budget_s"]
    x = integ.ts.getSolution()
    xdot = x.duplicate()
    xdot.set(0.0)
    t_now = integ.ts.getTime()

    def load():
        integ._load_state(x, xdot)
        integ.set_time(t_now)

    shift = integ._jacobian_shift  # that of the last Jacobian refresh

    def vec():  # the residual at the loaded state, as the Integrator's callback assembles it
        system.assemble_residual(x, F)

    def mat():
        system.assemble_jacobian(shift, J)

    load()
    res["bare_ms"] = {"load_state_set_time": 1e3 * min(_repeat(load, budget / 4, min_n=5, max_n=200)),
                      "assemble_vector": 1e3 * min(_repeat(vec, budget / 2, max_n=100)),
                      "assemble_matrix": 1e3 * min(_repeat(mat, budget, max_n=50))}
    res["lu_floor"] = lu_floor(J, cfg["orderings"], budget)  # J as mat() left it: the current state
    res["lu_floor"]["ts_ordering"] = "nd (PETSc default; the Integrator sets none)"
    res["matrix_nnz"] = int(J.getInfo()["nz_used"])
    res["finite_state"] = bool(all(np.all(np.isfinite(f.x.array)) for f in system.u.state))
    xdot.destroy()
    integ.destroy()
    return res


def cold_worker(cfg: dict) -> dict:
    """Only build the system (run with XDG_CACHE_HOME set to an empty directory)."""
    scene = chain_scene(cfg["bodies"], cfg["cells"], cfg["degree"], method=cfg["method"], dt=cfg["dt"])
    _, build = timed_build(scene)
    return {"config": cfg, "build": build}


# --------------------------------------------------------------------------- driver
def run_sub(cfg: dict, mode: str, env_extra: dict | None = None, timeout: float | None = None) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH", "")) if p)
    env.update(env_extra or {})
    cmd = [sys.executable, str(Path(__file__).resolve()), f"--{mode}", json.dumps(cfg)]
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"config": cfg, "error": f"timed out after {timeout:.0f} s", "wall_s": time.perf_counter() - t0}
    wall = time.perf_counter() - t0
    for line in proc.stdout.splitlines():
        if line.startswith(_MARK):
            out = json.loads(line[len(_MARK):])
            out["process_wall_s"] = wall
            return out
    tail = (proc.stderr or proc.stdout).strip().splitlines()[-15:]
    return {"config": cfg, "error": f"worker failed (exit {proc.returncode})", "stderr_tail": tail,
            "process_wall_s": wall}


def machine_info() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH", "")) if p)
    code = ("import dolfmb, dolfinx, ffcx, ufl; import dolfmb.system as S; from petsc4py import PETSc; "
            "import json; "
            "print(json.dumps({'dolfinx': dolfinx.__version__, 'ffcx': ffcx.__version__, "
            "'ufl': ufl.__version__, 'petsc': '.'.join(map(str, PETSc.Sys.getVersion())), "
            "'dolfmb': dolfmb.__version__, 'jit_flags': {'jacobian': ' '.join(S.JIT_OPTIONS["
            "'cffi_extra_compile_args']), 'residual': ' '.join(getattr(S, 'RESIDUAL_JIT_OPTIONS', "
            "S.JIT_OPTIONS)['cffi_extra_compile_args'])}}))")
    versions = json.loads(subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                                         text=True, check=True).stdout)
    cpu = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    git = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "dolfmb"], capture_output=True, text=True)
    sha = hashlib.sha256()
    for path in sorted((ROOT / "dolfmb").glob("*.py")):
        sha.update(path.read_bytes())
    return {"cores": os.cpu_count(), "cpu": cpu, "platform": platform.platform(),
            "dolfmb_sources_sha256": sha.hexdigest()[:16],
            "python": platform.python_version(), **versions,
            "git": git.stdout.strip() + ("+dirty(dolfmb/)" if dirty.stdout.strip() else ""),
            "load_average_at_start": os.getloadavg(),
            "DOLFMB_CFLAGS": os.environ.get("DOLFMB_CFLAGS"),
            "DOLFMB_RESIDUAL_CFLAGS": os.environ.get("DOLFMB_RESIDUAL_CFLAGS"),
            "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS")}


def _fmt(v, width=7, prec=2):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-".rjust(width)
    return f"{v:{width}.{prec}f}"


def _key(r: dict) -> tuple:
    c = r["config"]
    return c["method"], c["bodies"], c["cells"], c["degree"]


def _label(r: dict) -> str:
    m, nb, cells, deg = _key(r)
    return f"{m:>8} {nb:>3} {cells:>5} {deg:>2}"


_LABEL_HDR = f"{'method':>8} {'N':>3} {'cells':>5} {'P':>2}"


def print_table(results: list[dict]) -> None:
    hdr = (f"{_LABEL_HDR} {'unkn':>6} | {'step':>7} {'med':>7} {'cpu':>7} | {'resid':>7} {'jac':>7} "
           f"{'linear':>7} {'rest':>7} | {'newt':>5} {'jac/st':>6} | {'LUfresh':>7} {'refac':>7} {'solve':>7} "
           f"| {'build':>6} {'form':>6} {'sys':>3}")
    print("\nper-step time (ms): step = mean wall, med = median step, cpu = process CPU time. Breakdown:")
    print("resid/jac = residual/Jacobian callbacks (assembly), linear = KSPSolve + PCSetUp (LU),")
    print("rest = TS/SNES + Python of Integrator.step; newt = Newton iterations/step, jac/st = Jacobian")
    print("evaluations/step (lagged). LU: bare PETSc LU (nd) on the same Jacobian (ms): fresh = symbolic +")
    print("numeric + solve, refac = numeric only, solve = reused factor. build/form = the system's build /")
    print("fem.form (s); sys = the system the run uses (bl = body-local, wc = whole-chain)")
    print(hdr)
    print("-" * len(hdr))
    for r in results:
        if "error" in r:
            print(f"{_label(r)}   ERROR: {r['error']}")
            continue
        s, p, k, lu = r["step_ms"], r["per_step_ms"], r["per_step"], r["lu_floor"]["orderings"]
        nd = lu.get("nd") or next(iter(lu.values()))
        print(f"{_label(r)} {r['unknowns']:>6} | {_fmt(s['mean'])} "
              f"{_fmt(s['median'])} {_fmt(s['cpu'])} | {_fmt(p['residual_callback'])} {_fmt(p['jacobian_callback'])} "
              f"{_fmt(p['linear_solve'])} {_fmt(p['rest'])} | {k['newton_iterations']:5.2f} "
              f"{k['jacobian_evaluations']:6.2f} | {_fmt(nd['fresh_lu_solve_ms'], prec=3)} "
              f"{_fmt(nd['numeric_refactor_ms'], prec=3)} {_fmt(nd['solve_ms'], prec=3)} | "
              f"{r['build']['build_s']:6.1f} {r['build']['fem_form_s']:6.1f} "
              f"{'bl' if r['system'] == 'body-local' else 'wc':>3}")


def print_breakdown(results: list[dict]) -> None:
    print("\nbare calls outside TS (ms, best of repeats) and cost per callback call (ms)")
    hdr = (f"{_LABEL_HDR} | {'assemF':>7} {'assemJ':>7} {'load+t':>7} | {'resCB':>7} "
           f"{'jacCB':>7} | {'nnz':>7} {'LUfill':>6} {'best ordering (fresh LU+solve ms)':>34}")
    print(hdr)
    print("-" * len(hdr))
    for r in results:
        if "error" in r:
            continue
        b, pc, lu = r["bare_ms"], r["per_call_ms"], r["lu_floor"]
        best = min(lu["orderings"].items(), key=lambda kv: kv[1]["fresh_lu_solve_ms"])
        fill = lu["orderings"].get("nd", best[1])["fill"]
        print(f"{_label(r)} | {_fmt(b['assemble_vector'])} "
              f"{_fmt(b['assemble_matrix'])} {_fmt(b['load_state_set_time'], prec=3)} | "
              f"{_fmt(pc['residual_callback'])} {_fmt(pc['jacobian_callback'])} | {lu['nnz']:>7} {fill:6.2f} "
              f"{best[0] + ' ' + format(best[1]['fresh_lu_solve_ms'], '.3f'):>34}")


def scaling(results: list[dict]) -> list[dict]:
    """Cost per body relative to the 1-body chain of the same method, cells, degree (same run)."""
    ok = {_key(r): r for r in results if "error" not in r}
    rows = []
    for (method, nb, cells, deg), r in sorted(ok.items()):
        one = ok.get((method, 1, cells, deg))
        if nb == 1 or one is None:
            continue

        def ratio(get):
            return get(r) / nb / get(one)

        per_newton = lambda x: x["step_ms"]["mean"] / x["per_step"]["newton_iterations"]  # noqa: E731
        rows.append({
            "method": method, "bodies": nb, "cells": cells, "degree": deg,
            "step_per_body_ratio": ratio(lambda x: x["step_ms"]["mean"]),
            "step_cpu_per_body_ratio": ratio(lambda x: x["step_ms"]["cpu"]),
            "step_per_newton_per_body_ratio": ratio(per_newton),
            "residual_call_per_body_ratio": ratio(lambda x: x["per_call_ms"]["residual_callback"]),
            "jacobian_call_per_body_ratio": ratio(lambda x: x["per_call_ms"]["jacobian_callback"]),
            "bare_vector_per_body_ratio": ratio(lambda x: x["bare_ms"]["assemble_vector"]),
            "bare_matrix_per_body_ratio": ratio(lambda x: x["bare_ms"]["assemble_matrix"]),
            "lu_solve_per_body_ratio": ratio(lambda x: x["lu_floor"]["orderings"]["nd"]["solve_ms"])
            if "nd" in r["lu_floor"]["orderings"] else None,
            "newton_ratio": r["per_step"]["newton_iterations"] / one["per_step"]["newton_iterations"],
            "build_per_body_ratio": ratio(lambda x: x["build"]["build_s"]),
        })
    return rows


def print_scaling(rows: list[dict]) -> None:
    if not rows:
        return
    print("\ncost per body relative to 1 body, same method/cells/degree: (t_N / N) / t_1 (1.00 = linear in N)")
    print("step/cpu = wall/CPU per step, /newton = per Newton iteration, res/jac = per callback call,")
    print("bareF/bareJ = bare assembly, LUsolve = bare triangular solve; newton x = t_N/t_1 of iterations/step")
    hdr = (f"{_LABEL_HDR} | {'step':>6} {'cpu':>6} {'/newton':>7} {'res':>6} {'jac':>6} {'bareF':>6} "
           f"{'bareJ':>6} {'LUsolve':>7} | {'newton x':>8} {'build':>6}")
    print(hdr)
    print("-" * len(hdr))
    for s in rows:
        lu = s["lu_solve_per_body_ratio"]
        print(f"{s['method']:>8} {s['bodies']:>3} {s['cells']:>5} {s['degree']:>2} | {s['step_per_body_ratio']:6.2f} "
              f"{s['step_cpu_per_body_ratio']:6.2f} {s['step_per_newton_per_body_ratio']:7.2f} "
              f"{s['residual_call_per_body_ratio']:6.2f} {s['jacobian_call_per_body_ratio']:6.2f} "
              f"{s['bare_vector_per_body_ratio']:6.2f} {s['bare_matrix_per_body_ratio']:6.2f} "
              f"{_fmt(lu, 7)} | {s['newton_ratio']:8.2f} {s['build_per_body_ratio']:6.2f}")


def print_cold(cold: dict, flags: dict) -> None:
    if not cold:
        return
    print(f"\nJIT build of the system with an empty cache (s), flags: residual {flags['residual']}, Jacobian "
          f"{flags['jacobian']}; ufl = UFL construction, fem.form = FFCx code generation + C compiler")
    for key, r in cold.items():
        if "error" in r:
            print(f"  {key:>22}: ERROR {r['error']}")
        else:
            b = r["build"]
            print(f"  {key:>22}: total {b['build_s']:7.1f}  ufl {b['ufl_s']:6.1f}  fem.form {b['fem_form_s']:7.1f}"
                  f" (codegen {b['codegen_s']:6.1f}, cc {b['cc_s']:7.1f}), {b['compiled_modules']} modules")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true",
                    help="only alpha, 1 and 3 bodies x 20 cells x P1, P2, 20 timed steps")
    ap.add_argument("--ten", action="store_true",
                    help="also run 10-body chains (opt-in: their cold JIT build takes ~13 min)")
    ap.add_argument("--bodies", type=int, nargs="+", help="override the body counts (e.g. --bodies 1 3 10)")
    ap.add_argument("--cells", type=int, nargs="+", default=[20, 80], help="cells per body (default 20 80)")
    ap.add_argument("--degrees", type=int, nargs="+", default=[1, 2], help="element degrees (default 1 2)")
    ap.add_argument("--methods", nargs="+", choices=("alpha", "midpoint"), default=["alpha", "midpoint"],
                    help="time integrators (default both; alpha is the scene default; --quick: alpha)")
    ap.add_argument("--dt", type=float, default=1e-3, help="time step (s), default 1e-3")
    ap.add_argument("--steps", type=int, default=50, help="timed steps per block (default 50)")
    ap.add_argument("--repeats", type=int, default=3,
                    help="timed blocks per configuration; the fastest is reported (default 3; --quick 1)")
    ap.add_argument("--warmup", type=int, default=5, help="warm-up steps (default 5)")
    ap.add_argument("--budget", type=float, default=2.0,
                    help="seconds per bare-call / LU measurement group (default 2)")
    ap.add_argument("--orderings", default="nd,qmd",
                    help="PETSc LU orderings for the floor measurement (default nd,qmd; also rcm, natural, 1wd)")
    ap.add_argument("--cold", action="store_true",
                    help="also time System() with an empty JIT cache (XDG_CACHE_HOME = temp dir), "
                         "once per (method, bodies, degree): the forms do not depend on the cell count")
    ap.add_argument("--cold-timeout", type=float, default=3600.0, help="seconds per cold build (default 3600)")
    ap.add_argument("--snes-rtol", type=float, help="override solver.snes_rtol (scene default 1e-10)")
    ap.add_argument("--jacobian-lag", type=int,
                    help="override the Jacobian lag of the modified Newton (dolfmb default 20; 1 = full Newton)")
    ap.add_argument("--cflags", help="C flags for the Jacobian (and other) form JIT (sets DOLFMB_CFLAGS, "
                                     "e.g. '-O2 -g0')")
    ap.add_argument("--residual-cflags", help="C flags for the residual forms (sets DOLFMB_RESIDUAL_CFLAGS)")
    ap.add_argument("--output", type=Path, default=ROOT / "results" / "step_cost.json")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--cold-worker", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)

    if args.worker or args.cold_worker:
        cfg = json.loads(args.worker or args.cold_worker)
        out = worker(cfg) if args.worker else cold_worker(cfg)
        print(_MARK + json.dumps(out), flush=True)
        return 0

    if args.cflags is not None:
        os.environ["DOLFMB_CFLAGS"] = args.cflags
    if args.residual_cflags is not None:
        os.environ["DOLFMB_RESIDUAL_CFLAGS"] = args.residual_cflags
    bodies = args.bodies or ([1, 3] + ([10] if args.ten else []))
    cells = [20] if args.quick and args.cells == ap.get_default("cells") else args.cells
    steps = min(args.steps, 20) if args.quick else args.steps
    methods = ["alpha"] if args.quick and args.methods == ap.get_default("methods") else args.methods
    orderings = [o.strip() for o in args.orderings.split(",") if o.strip()]
    repeats = 1 if args.quick and args.repeats == ap.get_default("repeats") else args.repeats
    configs = [dict(bodies=nb, cells=c, degree=p, method=m, dt=args.dt, steps=steps, warmup=args.warmup,
                    repeats=repeats,
                    budget_s=args.budget / (2 if args.quick else 1), orderings=orderings,
                    snes_rtol=args.snes_rtol, jacobian_lag=args.jacobian_lag)
               for m in methods for nb in bodies for p in args.degrees for c in cells]

    t_start = time.perf_counter()
    info = machine_info()
    print(f"machine: {info['cores']} cores, {info['cpu']}, python {info['python']}, PETSc {info['petsc']}, "
          f"DOLFINx {info['dolfinx']}, load avg {info['load_average_at_start'][0]:.2f}, "
          f"JIT flags: residual {info['jit_flags']['residual']}, Jacobian {info['jit_flags']['jacobian']}, "
          f"dolfmb {info['git']}")

    cold = {}
    if args.cold:
        for m in methods:
            for nb in bodies:
                for p in args.degrees:
                    key = f"{m} {nb} bodies P{p}"
                    with tempfile.TemporaryDirectory(prefix="dolfmb-cold-") as tmp:
                        cfg = dict(configs[0], method=m, bodies=nb, degree=p, cells=cells[0])
                        print(f"cold JIT build: {key} ...", end=" ", flush=True)
                        cold[key] = run_sub(cfg, "cold-worker", {"XDG_CACHE_HOME": tmp}, timeout=args.cold_timeout)
                        b = cold[key].get("build")
                        print(f"{b['build_s']:.1f} s" if b else cold[key].get("error"), flush=True)

    results = []
    for cfg in configs:
        print(f"run: {cfg['method']} {cfg['bodies']} bodies x {cfg['cells']} cells P{cfg['degree']} ...",
              end=" ", flush=True)
        r = run_sub(cfg, "worker")
        results.append(r)
        if "error" in r:
            print(r["error"], *r.get("stderr_tail", []), sep="\n  ")
        else:
            print(f"{r['step_ms']['mean']:.2f} ms/step ({r['process_wall_s']:.0f} s incl. build "
                  f"{r['build']['build_s']:.1f} s, {r['build']['compiled_modules']} modules compiled)", flush=True)

    print_table(results)
    print_breakdown(results)
    rows = scaling(results)
    print_scaling(rows)
    print_cold(cold, info["jit_flags"])

    targets = []
    for r in results:
        if "error" in r or (r["config"]["bodies"], r["config"]["cells"], r["config"]["degree"]) != TARGET_CONFIG:
            continue
        m = r["step_ms"]["mean"]
        lu = r["lu_floor"]["orderings"]
        newton = r["per_step"]["newton_iterations"]
        t = {"method": r["config"]["method"], "target_ms": TARGET_MS, "measured_ms": m, "cpu_ms": r["step_ms"]["cpu"],
             "factor_over_target": m / TARGET_MS, "newton_per_step": newton,
             "floor_triangular_solves_ms_per_step": min(v["solve_ms"] for v in lu.values()) * newton,
             "floor_bare_residual_assembly_ms_per_step": r["bare_ms"]["assemble_vector"] * (newton + 1)}
        targets.append(t)
        print(f"\ntarget {TARGET_MS} ms/step, 3 bodies x 20 P2 cells, {t['method']}: measured {m:.2f} ms/step wall "
              f"({t['cpu_ms']:.2f} ms CPU) = {m / TARGET_MS:.0f}x the target; {newton:.1f} Newton iterations/step; "
              f"the bare triangular solves alone are {t['floor_triangular_solves_ms_per_step']:.3f} ms/step and "
              f"bare residual assembly {t['floor_bare_residual_assembly_ms_per_step']:.2f} ms/step")

    out = {"machine": info, "load_average_at_end": os.getloadavg(),
           "args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()
                    if k not in ("worker", "cold_worker")},
           "target": targets, "results": results, "scaling": rows, "cold_jit": cold,
           "wall_s": time.perf_counter() - t_start}
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(out, indent=1))
    print(f"\nwrote {args.output} ({out['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
