#!/usr/bin/env python
"""Convergence of the spin-up benchmark: peak tip deflection under refinement.

The scene is demos/spinup.toml (Kane, Ryan & Banerjee's spin-up of a 10 m
cantilever, Simo & Vu-Quoc's beam data) with geometric stiffening on, for
the spin rates ws of --ws (default 4 and 10 rad/s).  The quantity is the peak
of |u_y(t)|, the in-plane tip deflection in the rotating body frame, and the
time it occurs.  The peak lies in the ramp (t = 6.4-7.0 s, the hub
acceleration is largest at Ts/2 = 7.5 s and the response is quasi-static with
a residual vibration of ~1 % after the ramp), so the runs stop at
--t-end = 10 s by default; the script checks that the peak is well inside.
The tip deflection is sampled every 0.02 s for every step size (the same
sample times for all runs) and the peak refined by a parabola through the
largest sample and its neighbours.

Every combination of cells (4, 8, 16) x degree (2, 3) x dt (0.02, 0.01,
0.005 s) runs (generalised-alpha, rho_inf = 0.9 as in the scene).  Errors are
estimated from differences between successive levels (Richardson): with
levels refined by 2 the observed order is q = log2(d_1 / d_2) from the
differences d_1 = P_coarse - P_mid, d_2 = P_mid - P_fine, and the error of
the finest level is about d_2 / (2^q - 1).  Space and time errors add (to
leading order), so the best estimate P* of the exact peak of the model is
the finest run (16 cells P3, dt = 0.005) plus its space correction (cells
sequence of P3 at dt = 0.005) plus its time correction (dt sequence of 16
cells P3); the 'error' column is P(run) - P*, and the uncertainty of P* is
printed with it (the size of the two corrections).  Differences below the
Newton-tolerance floor (1e-9 m) give no order.

Wall time is the whole simulate() call (including building the System,
about 1-3 s with a warm JIT cache; the first P3 run compiles its forms,
~10-40 s, in a separate warm-up run that is not timed); ms/step subtracts the
build time measured by a 2-step run of the same discretisation.  The last
line recommends the cheapest discretisation whose estimated error is below
--target (default 1e-3 m) for every ws.

Prints a table and writes results/spinup_convergence.json.
Run from the repo root:  python benchmarks/spinup_convergence.py [--quick]
(the default grid, 36 runs: about 2.5 min on 2 cores with a warm JIT cache, more
when the machine is shared; --quick: 4/8 cells x P2 x 0.02/0.01 s, ws = 4, ~15 s).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from step_cost import ROOT, machine_info  # noqa: E402

SCENE = ROOT / "demos" / "spinup.toml"
SAMPLE = 0.02  # s, output interval of the tip deflection, a multiple of every dt
FLOOR = 1e-9   # m, differences below this are at the Newton-tolerance floor


def make_scene(base, ws: float, cells: int, degree: int, dt: float, t_end: float):
    """The spin-up scene of demos/spinup.toml with stiffening on and the given rate and discretisation."""
    every = int(round(SAMPLE / dt))
    if abs(every * dt - SAMPLE) > 1e-12 or every < 1:
        raise SystemExit(f"dt = {dt:g} s does not divide the sampling interval {SAMPLE:g} s")
    law = dataclasses.replace(base.base.attitude_law, rate=ws)
    body = dataclasses.replace(base.bodies[0], cells=cells, degree=degree)
    return dataclasses.replace(
        base, name=f"spin-up ws = {ws:g}", model=dataclasses.replace(base.model, geometric_stiffening=True),
        solver=dataclasses.replace(base.solver, dt=dt, t_end=t_end, output_every=every),
        base=dataclasses.replace(base.base, attitude_law=law), bodies=[body])


def peak_of(t, u) -> tuple[float, float]:
    """Signed value and time of the largest |u|, refined by a parabola through three samples."""
    import numpy as np

    k = int(np.argmax(np.abs(u)))
    if 0 < k < len(u) - 1:
        y0, y1, y2 = u[k - 1], u[k], u[k + 1]
        den = y0 - 2 * y1 + y2
        if den != 0.0:
            s = 0.5 * (y0 - y2) / den          # offset of the vertex in samples, |s| <= 1/2
            if abs(s) <= 1.0:
                h = t[k + 1] - t[k]
                return float(y1 - 0.25 * (y0 - y2) * s), float(t[k] + s * h)
    return float(u[k]), float(t[k])


def run(scene) -> dict:
    from dolfmb.integrate import SolverError
    from dolfmb.simulate import simulate

    t0 = time.perf_counter()
    cpu0 = time.process_time()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = simulate(scene, None, progress=False)
    except SolverError as exc:
        return {"failed": str(exc), "wall_s": time.perf_counter() - t0}
    wall, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    peak, t_peak = peak_of(res["t"], res["tip_u"][:, 0, 1])
    return {"peak": peak, "t_peak": t_peak, "wall_s": wall, "cpu_s": cpu,
            "steps": int(round(scene.solver.t_end / scene.solver.dt)), "t_last": float(res["t"][-1])}


def richardson(coarse: float, mid: float, fine: float) -> dict:
    """Observed order and error estimate of ``fine`` from three levels refined by 2."""
    d1, d2 = coarse - mid, mid - fine
    out = {"d1": d1, "d2": d2, "order": None, "error_fine": None, "correction": None}
    if abs(d2) < FLOOR:
        out.update(error_fine=abs(d2), correction=0.0)
        return out
    if abs(d1) >= FLOOR and d1 / d2 > 1.0:
        q = math.log2(d1 / d2)
        out["order"] = q
        out["correction"] = -d2 / (2**q - 1)   # P_exact ~ fine + correction
        out["error_fine"] = abs(out["correction"])
    else:  # not in the asymptotic range: the last difference itself is the (conservative) error estimate
        out["correction"], out["error_fine"] = 0.0, abs(d2)
    return out


def _o(v) -> str:
    return "    -" if v is None else f"{v:5.2f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ws", type=float, nargs="+", default=[4.0, 10.0], help="spin rates (rad/s), default 4 10")
    ap.add_argument("--cells", type=int, nargs="+", default=[4, 8, 16], help="cells (default 4 8 16), x2 levels")
    ap.add_argument("--degrees", type=int, nargs="+", default=[2, 3], help="element degrees (default 2 3)")
    ap.add_argument("--dts", type=float, nargs="+", default=[0.02, 0.01, 0.005],
                    help="time steps (s), default 0.02 0.01 0.005, /2 levels")
    ap.add_argument("--t-end", type=float, default=10.0, help="simulated time (s), default 10 (the peak is at 6-7 s)")
    ap.add_argument("--target", type=float, default=1e-3, help="error target for the recommendation (m)")
    ap.add_argument("--quick", action="store_true", help="4/8 cells x P2 x dt 0.02/0.01, ws = 4 (a smoke test)")
    ap.add_argument("--output", type=Path, default=ROOT / "results" / "spinup_convergence.json")
    args = ap.parse_args(argv)
    if args.quick:
        args.ws, args.cells, args.degrees, args.dts = [4.0], [4, 8], [2], [0.02, 0.01]
    cells, degrees = sorted(args.cells), sorted(args.degrees)
    dts = sorted(args.dts, reverse=True)

    import dolfmb  # noqa: F401  first, then dolfinx/petsc4py
    from dolfmb.scene import load_scene

    t_start = time.perf_counter()
    info = machine_info()
    print(f"machine: {info['cores']} cores, {info['cpu']}, load avg {info['load_average_at_start'][0]:.2f}, "
          f"dolfmb {info['git']}", flush=True)
    base = load_scene(SCENE)
    body = base.bodies[0]
    print(f"scene {SCENE.relative_to(ROOT)}: L = {body.length:g} m, EI = {body.E * body.Iz:g} N m^2, "
          f"rho A = {body.rho * body.A:g} kg/m, Ts = {base.base.attitude_law.ramp_time:g} s; stiffening on; "
          f"t_end = {args.t_end:g} s", flush=True)

    # build time (and JIT warm-up) per discretisation: a 2-step run
    build = {}
    for p in degrees:
        for n in cells:
            run(make_scene(base, args.ws[0], n, p, SAMPLE, 2 * SAMPLE))  # warm-up (JIT on first use)
            r = run(make_scene(base, args.ws[0], n, p, SAMPLE, 2 * SAMPLE))
            build[(n, p)] = r["wall_s"]
            print(f"build {n:2d} cells P{p}: {r['wall_s']:.2f} s (2-step run)", flush=True)

    results = {}
    for ws in args.ws:
        runs = {}
        for p in degrees:
            for n in cells:
                for dt in dts:
                    r = run(make_scene(base, ws, n, p, dt, args.t_end))
                    r.update(ws=ws, cells=n, degree=p, dt=dt, build_s=build[(n, p)])
                    if "failed" in r:
                        print(f"ws {ws:g}: {n:2d} cells P{p} dt {dt:g}: FAILED {r['failed']}", flush=True)
                    else:
                        r["ms_per_step"] = 1e3 * max(r["wall_s"] - r["build_s"], 0.0) / r["steps"]
                        print(f"ws {ws:g}: {n:2d} cells P{p} dt {dt:6.3f}: peak {r['peak']:+.9f} m at "
                              f"t = {r['t_peak']:.3f} s, {r['wall_s']:6.1f} s ({r['ms_per_step']:.2f} ms/step)",
                              flush=True)
                        if r["t_peak"] > args.t_end - 1.0:
                            print("  warning: the peak is at the end of the run; raise --t-end", flush=True)
                    runs[(n, p, dt)] = r
        ok = {k: r for k, r in runs.items() if "failed" not in r}
        P = {k: r["peak"] for k, r in ok.items()}

        # observed orders: in space (cells, per degree and dt), in time (dt, per discretisation)
        space, time_ = {}, {}
        if len(cells) >= 3:
            for p in degrees:
                for dt in dts:
                    keys = [(n, p, dt) for n in cells[-3:]]
                    if all(k in P for k in keys):
                        space[(p, dt)] = richardson(*(P[k] for k in keys))
        if len(dts) >= 3:
            for p in degrees:
                for n in cells:
                    keys = [(n, p, dt) for dt in dts[-3:]]
                    if all(k in P for k in keys):
                        time_[(n, p)] = richardson(*(P[k] for k in keys))

        # best estimate of the model's exact peak: finest run + space + time corrections
        n_f, p_f, dt_f = cells[-1], degrees[-1], dts[-1]
        finest = (n_f, p_f, dt_f)
        if finest not in P:
            raise SystemExit(f"ws {ws:g}: the finest run failed, no error estimate")
        c_h = space.get((p_f, dt_f), {}).get("correction")
        c_t = time_.get((n_f, p_f), {}).get("correction")
        if c_h is None or c_t is None:  # fewer than 3 levels: the last difference as a bound
            c_h, c_t = 0.0, 0.0
            coarser = [k for k in P if k != finest]
            star_unc = max((abs(P[k] - P[finest]) for k in coarser), default=math.nan)
        else:
            star_unc = abs(c_h) + abs(c_t)
        star = P[finest] + c_h + c_t
        for r in ok.values():
            r["error"] = r["peak"] - star
        results[ws] = {"runs": runs, "space": space, "time": time_, "best": star, "best_uncertainty": star_unc,
                       "t_peak_finest": ok[finest]["t_peak"]}

    # ---- tables
    for ws, res in results.items():
        print(f"\nws = {ws:g} rad/s: best estimate of the peak u_y = {res['best']:+.7f} m "
              f"(uncertainty {res['best_uncertainty']:.1e} m), at t = {res['t_peak_finest']:.3f} s")
        hdr = (f"{'cells':>5} {'P':>2} {'dt':>6} | {'peak u_y (m)':>13} {'t_peak':>7} {'est. error':>10} | "
               f"{'wall s':>6} {'ms/step':>7}")
        print(hdr)
        print("-" * len(hdr))
        for (n, p, dt), r in res["runs"].items():
            if "failed" in r:
                print(f"{n:>5} {p:>2} {dt:6.3f} | FAILED: {r['failed']}")
                continue
            print(f"{n:>5} {p:>2} {dt:6.3f} | {r['peak']:+13.7f} {r['t_peak']:7.3f} {r['error']:+10.2e} | "
                  f"{r['wall_s']:6.1f} {r['ms_per_step']:7.2f}")
        if res["space"]:
            print("observed order in space (cells " + "/".join(map(str, cells[-3:])) + "): " + ", ".join(
                f"P{p} dt {dt:g}: {_o(s['order']).strip()} (d = {s['d1']:+.1e}, {s['d2']:+.1e})"
                for (p, dt), s in res["space"].items()))
        if res["time"]:
            print("observed order in time (dt " + "/".join(f"{d:g}" for d in dts[-3:]) + "): " + ", ".join(
                f"{n}xP{p}: {_o(s['order']).strip()} (d = {s['d1']:+.1e}, {s['d2']:+.1e})"
                for (n, p), s in res["time"].items()))

    # ---- recommendation: cheapest discretisation within the target for every ws
    combos = {(n, p, dt) for res in results.values() for (n, p, dt) in res["runs"]}
    good = []
    for key in combos:
        rows = [res["runs"].get(key) for res in results.values()]
        if all(r is not None and "error" in r and abs(r["error"]) + res["best_uncertainty"] <= args.target
               for r, res in zip(rows, results.values())):
            good.append((sum(r["wall_s"] for r in rows), key))
    if good:
        wall, (n, p, dt) = min(good)
        errs = ", ".join(f"ws {ws:g}: {res['runs'][(n, p, dt)]['error']:+.1e} m" for ws, res in results.items())
        print(f"\ncheapest within {args.target:g} m for every ws: {n} cells P{p}, dt = {dt:g} s ({errs}; "
              f"{wall:.1f} s wall for all ws to t = {args.t_end:g} s)")
        recommended = {"cells": n, "degree": p, "dt": dt}
    else:
        print(f"\nno discretisation is within {args.target:g} m for every ws")
        recommended = None

    def keyed(d):
        return [{**({"key": list(k)} if isinstance(k, tuple) else {"key": k}), **v} for k, v in d.items()]

    out = {"machine": info, "load_average_at_end": os.getloadavg(),
           "scene": str(SCENE.relative_to(ROOT)), "quantity": "peak of u_y (m), tip, rotating body frame",
           "args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
           "build_s": [{"cells": n, "degree": p, "build_s": v} for (n, p), v in build.items()],
           "results": [{"ws": ws, "best": res["best"], "best_uncertainty": res["best_uncertainty"],
                        "t_peak_finest": res["t_peak_finest"],
                        "runs": list(res["runs"].values()),
                        "space_orders": keyed({f"P{p} dt {dt:g}": s for (p, dt), s in res["space"].items()}),
                        "time_orders": keyed({f"{n}xP{p}": s for (n, p), s in res["time"].items()})}
                       for ws, res in results.items()],
           "recommended": recommended, "target": args.target, "wall_s": time.perf_counter() - t_start}
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(out, indent=1))
    print(f"\nwrote {args.output} ({out['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
