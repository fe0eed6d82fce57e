#!/usr/bin/env python
"""Work-precision of dolfmb: error of the tip deflection against wall time.

The scene is the 3-body chain of step_cost.py (aluminium tubes, revolute base
about z, hinges about y and z), starting at rest and driven by hinge torques
T f(w t) (base 10 N m at 20 rad/s, hinge 2 1 N m at 25 rad/s), to t_end = 0.5 s;
f = ((1 - cos)/2)^2 by default (zero up to the 3rd derivative at t = 0), or
f = 1 - cos with --torques 1-cos.  The quantity is the elastic tip deflection
(u_y, u_z) of the last body, in its body axes: the error of a run is
|d - d_ref| / |d_ref| at t_end, and the rms over the history (every 4 ms) of
|d - d_ref| / max |d_ref|, against a reference run (P3 x 12 cells, dt =
3.125e-5, midpoint; runs at 2 dt and at half the cells estimate its error).

With the 1-cos onset (a jump in the 2nd derivative) the error in dt is
dominated by the phase error of the bending modes it excites (a cantilevered
link has ~150 and ~900 rad/s): the error at t_end is then erratic in dt (lucky
crossings) and roughly first order.  With the smooth onset it is second order.

Wall time is the stepping time (System build / JIT excluded, reported
separately).  Prints a table and writes results/work_precision.json.  The
reference is cached in results/work_precision_reference.json, keyed by its
settings and a hash of dolfmb/*.py (use --recompute-reference to redo it).

Run from the repo root:  python benchmarks/work_precision.py [--quick]
"""

from __future__ import annotations

import argparse
import hashlib
import inspect
import json
import math
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from step_cost import ROOT, SmoothTorque, chain_scene, machine_info, timed_build  # noqa: E402

N_BODIES = 3
T_END = 0.5
SAMPLE = 4e-3  # s, history of the tip deflection for the rms error (a multiple of every dt)


def source_hash() -> str:
    """Hash of what the reference depends on: dolfmb/*.py, the scene builder, N_BODIES, T_END."""
    h = hashlib.sha256()
    for p in sorted((ROOT / "dolfmb").glob("*.py")):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    h.update(inspect.getsource(chain_scene).encode() + inspect.getsource(SmoothTorque).encode())
    h.update(f"{N_BODIES} {T_END}".encode())
    return h.hexdigest()[:16]


def tip_deflection(system) -> list[float]:
    """(u_y, u_z) of the last body's tip (m), body axes."""
    slot = system.layout.get(f"tip{N_BODIES}")
    gq = system.u.gq.x.array
    return [float(gq[slot.q.start + slot.components.index(k)]) for k in (0, 1)]


def run_case(system, dt: float, t_end: float = T_END) -> dict:
    """Step a built System from t = 0 to t_end with dt (a fresh Integrator); the tip deflection
    at t_end and every SAMPLE seconds (when SAMPLE is a multiple of dt)."""
    from dolfmb.integrate import Integrator, SolverError

    system.scene.solver.dt = dt
    system.scene.solver.t_end = t_end
    integ = Integrator(system)
    unknowns = integ.x.getSize()
    n = integ.n_steps
    every = int(round(SAMPLE / dt)) if abs(SAMPLE / dt - round(SAMPLE / dt)) < 1e-9 else 0
    history = []
    newton = 0
    cpu0 = time.process_time()
    t0 = time.perf_counter()
    try:
        for k in range(1, n + 1):
            integ.step()
            newton += integ.newton_iterations()
            if every and k % every == 0:
                history.append(tip_deflection(system))
    except SolverError as exc:
        integ.destroy()
        return {"dt": dt, "unknowns": unknowns, "failed": str(exc), "wall_s": time.perf_counter() - t0}
    wall = time.perf_counter() - t0
    cpu = time.process_time() - cpu0
    t_final = integ.ts.getTime()
    integ.destroy()
    if abs(t_final - t_end) > 1e-9 * t_end:
        return {"dt": dt, "unknowns": unknowns, "failed": f"ended at t = {t_final!r}", "wall_s": wall}
    return {"dt": dt, "unknowns": unknowns, "steps": n, "wall_s": wall, "cpu_s": cpu, "ms_per_step": 1e3 * wall / n,
            "newton_per_step": newton / n, "tip": tip_deflection(system), "history": history}


def build(cells: int, degree: int, method: str, torques: str = "smooth"):
    scene = chain_scene(N_BODIES, cells, degree, method=method, dt=1e-3, t_end=T_END, torques=torques,
                        base_rate=0.0, hinge_rate=0.0, tip_velocity=0.0)
    system, info = timed_build(scene)
    return system, info


def rel_error(tip, ref) -> float:
    return math.hypot(tip[0] - ref[0], tip[1] - ref[1]) / math.hypot(*ref)


def rms_error(history, ref_history) -> float | None:
    """rms over the sampled times of |d - d_ref|, relative to max |d_ref|."""
    if not history or len(history) != len(ref_history):
        return None
    diff = [math.hypot(a[0] - b[0], a[1] - b[1]) for a, b in zip(history, ref_history)]
    scale = max(math.hypot(*b) for b in ref_history)
    return math.sqrt(sum(d * d for d in diff) / len(diff)) / scale


def reference(args) -> dict:
    """The reference run and two checks of it: the same at 2 dt (time error) and at half the
    cells (space error).  Its error is estimated as diff(2 dt) / 3 (second order in time) plus
    diff(cells / 2) (an upper bound for the space part)."""
    key = {"cells": args.ref_cells, "degree": args.ref_degree, "dt": args.ref_dt, "method": "midpoint",
           "torques": args.torques, "sample": SAMPLE, "source": source_hash()}
    cache = args.output.parent / "work_precision_reference.json"
    if cache.exists() and not args.recompute_reference:
        stored = json.loads(cache.read_text())
        if stored.get("key") == key:
            print(f"reference: cached in {cache}")
            return stored
    out = {"key": key}
    for name, cells, dt in (("reference", key["cells"], key["dt"]), ("check_time", key["cells"], 2 * key["dt"]),
                            ("check_space", key["cells"] // 2, key["dt"])):
        print(f"{name}: P{key['degree']} x {cells} cells, dt {dt:g} (midpoint) ...", flush=True)
        system, binfo = build(cells, key["degree"], "midpoint", args.torques)
        run = run_case(system, dt)
        run.update(cells=cells, build=binfo)
        if "failed" in run:
            raise SystemExit(f"{name} run failed: {run['failed']}")
        if name != "reference":
            run["rel_diff_to_reference"] = rel_error(run["tip"], out["reference"]["tip"])
            run["rms_diff_to_reference"] = rms_error(run["history"], out["reference"]["history"])
        print(f"  tip = ({run['tip'][0]:.6e}, {run['tip'][1]:.6e}) m in {run['wall_s']:.0f} s"
              + (f", relative difference to the reference {run['rel_diff_to_reference']:.2e}"
                 if name != "reference" else ""), flush=True)
        out[name] = run
        del system
    out["error_estimate"] = out["check_time"]["rel_diff_to_reference"] / 3 + out["check_space"]["rel_diff_to_reference"]
    out["rms_error_estimate"] = (out["check_time"]["rms_diff_to_reference"] / 3
                                 + out["check_space"]["rms_diff_to_reference"])
    cache.parent.mkdir(parents=True, exist_ok=True)
    cache.write_text(json.dumps(out, indent=1))
    return out


def _e(v) -> str:
    return "        -" if v is None else f"{v:9.2e}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="a small grid (P1/P2 x 10 cells, two dt)")
    ap.add_argument("--methods", nargs="+", default=["midpoint", "alpha"], choices=("midpoint", "alpha"))
    ap.add_argument("--discretisations", nargs="+", default=["10x1", "40x1", "5x2", "10x2", "20x2", "5x3", "10x3"],
                    help="cells x degree per body (default 10x1 40x1 5x2 10x2 20x2 5x3 10x3)")
    ap.add_argument("--dts", type=float, nargs="+", default=[4e-3, 2e-3, 1e-3, 5e-4, 2.5e-4],
                    help="time steps (s), default 4e-3 2e-3 1e-3 5e-4 2.5e-4")
    ap.add_argument("--ref-cells", type=int, default=12, help="reference cells per body (default 12)")
    ap.add_argument("--ref-degree", type=int, default=3, help="reference degree (default 3)")
    ap.add_argument("--ref-dt", type=float, default=3.125e-5, help="reference dt (s), default 3.125e-5")
    ap.add_argument("--torques", choices=("smooth", "1-cos"), default="smooth",
                    help="torque onset: smooth = T ((1 - cos w t)/2)^2 (default), 1-cos = T (1 - cos w t), "
                         "whose jump in the 2nd derivative at t = 0 excites the high bending modes")
    ap.add_argument("--recompute-reference", action="store_true", help="ignore the cached reference")
    ap.add_argument("--reference-only", action="store_true", help="compute (or check) the reference and stop")
    ap.add_argument("--output", type=Path, default=ROOT / "results" / "work_precision.json")
    args = ap.parse_args(argv)
    if args.quick:
        if args.discretisations == ap.get_default("discretisations"):
            args.discretisations = ["10x1", "10x2"]
        if args.dts == ap.get_default("dts"):
            args.dts = [2e-3, 1e-3]

    import dolfmb  # noqa: F401

    t_start = time.perf_counter()
    info = machine_info()
    print(f"machine: {info['cores']} cores, {info['cpu']}, PETSc {info['petsc']}, load avg "
          f"{info['load_average_at_start'][0]:.2f}, JIT flags: residual {info['jit_flags']['residual']}, "
          f"Jacobian {info['jit_flags']['jacobian']}, dolfmb {info['git']}")
    ref = reference(args)
    d_ref = ref["reference"]["tip"]
    if args.reference_only:
        return 0

    rows = []
    for method in args.methods:
        for disc in args.discretisations:
            cells, degree = (int(v) for v in disc.lower().split("x"))
            system, binfo = build(cells, degree, method, args.torques)
            for dt in args.dts:
                r = run_case(system, dt)
                r.update(method=method, cells=cells, degree=degree, build_s=binfo["build_s"])
                if "failed" not in r:
                    r["rel_error"] = rel_error(r["tip"], d_ref)
                    r["rms_error"] = rms_error(r["history"], ref["reference"]["history"])
                    print(f"{method:>8} {cells:>3} x P{degree} dt {dt:8.2e}: error {r['rel_error']:.2e}, "
                          f"{r['wall_s']:6.2f} s ({r['ms_per_step']:.2f} ms/step, "
                          f"{r['newton_per_step']:.1f} Newton/step)", flush=True)
                else:
                    print(f"{method:>8} {cells:>3} x P{degree} dt {dt:8.2e}: FAILED {r['failed']}", flush=True)
                rows.append(r)

    print(f"\nreference: P{ref['key']['degree']} x {ref['key']['cells']} cells/body, dt {ref['key']['dt']:g}, "
          f"tip deflection of body {N_BODIES} at t = {T_END} s: u_y = {d_ref[0]:.6e} m, u_z = {d_ref[1]:.6e} m")
    print(f"reference checks: 2 dt -> {ref['check_time']['rel_diff_to_reference']:.1e}, half the cells -> "
          f"{ref['check_space']['rel_diff_to_reference']:.1e}; estimated reference error "
          f"{ref['error_estimate']:.1e} (rms: {ref['rms_error_estimate']:.1e}; errors below ~2x this are not "
          "resolved)")
    print("error = |d - d_ref| / |d_ref| at t_end; rms = rms over t = 4, 8, ... ms of |d - d_ref| / max |d_ref|")
    hdr = (f"{'method':>8} {'cells':>5} {'P':>2} {'unkn':>5} {'dt':>8} | {'error':>9} {'rms':>9} {'wall s':>7} "
           f"{'cpu s':>7} {'ms/step':>7} {'newton':>6} | {'build s':>7}")
    print("\n" + hdr)
    print("-" * len(hdr))
    for r in rows:
        if "failed" in r:
            print(f"{r['method']:>8} {r['cells']:>5} {r['degree']:>2} {r['unknowns']:>5} {r['dt']:8.1e} | FAILED")
            continue
        print(f"{r['method']:>8} {r['cells']:>5} {r['degree']:>2} {r['unknowns']:>5} {r['dt']:8.1e} | "
              f"{r['rel_error']:9.2e} {_e(r['rms_error'])} {r['wall_s']:7.2f} {r['cpu_s']:7.2f} {r['ms_per_step']:7.2f} {r['newton_per_step']:6.2f} | "
              f"{r['build_s']:7.1f}")

    # Pareto front: cheapest run for each error level
    ok = sorted((r for r in rows if "failed" not in r), key=lambda r: r["wall_s"])
    front, best = [], math.inf
    for r in ok:
        if r["rel_error"] < best:
            best = r["rel_error"]
            front.append(r)
    print("\nPareto front (no cheaper run is more accurate):")
    for r in front:
        print(f"  {r['wall_s']:7.2f} s  error {r['rel_error']:.2e}  {r['method']} {r['cells']} x P{r['degree']} "
              f"dt {r['dt']:g}")

    out = {"machine": info, "load_average_at_end": os.getloadavg(),
           "scene": {"bodies": N_BODIES, "t_end": T_END, "quantity": "tip (u_y, u_z) of the last body, body axes",
                     "torques": ("base 10 f(20 t) N m, hinge 2 1 f(25 t) N m, f = ((1 - cos)/2)^2"
                                 if args.torques == "smooth" else
                                 "base 10 (1 - cos 20 t) N m, hinge 2 1 (1 - cos 25 t) N m") + "; starts at rest",
                     "sample_s": SAMPLE},
           "args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
           "reference": ref, "runs": rows, "pareto": [{k: r[k] for k in ("method", "cells", "degree", "dt",
                                                                          "wall_s", "rel_error")} for r in front],
           "wall_s": time.perf_counter() - t_start}
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(out, indent=1))
    print(f"\nwrote {args.output} ({out['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
