#!/usr/bin/env python
"""Sub-structuring on the Kane-Ryan-Banerjee spin-up at ws = 10 rad/s (issue 10, item 2).

The beam of ``demos/spinup.toml`` (Simo & Vu-Quoc's data, geometric
stiffening on, and ``axial = true``: its E A, as the exact beam has) cut
into k = 1, 2, 4, 8, 16 segments (``segments = k``, 16 P2 cells in all), the
hub rate ramped to 10 rad/s in 15 s, generalized-alpha at dt = 0.01 s over
the first 10 s (the peak is at ~6.5 s); ``--inextensible`` keeps the demo's
inextensible centreline instead. Printed and written
to ``results/segments_spinup.json``: the peak hub-frame tip deflection
|u_y| of each k, its time, the error against the geometrically exact
(Simo-Reissner) beam of ``tests/reference/exact_beam.py`` (0.8580575 m, to
+-5e-8 m: that file's docstring), the observed order of the error in 1/k,
and the wall time per step.

Run from the repository root (~3 min):  python benchmarks/segments_spinup.py [--segments 1 2 4] [--cells 16]
[--dt 0.01] [--inextensible]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

EXACT_PEAK = 0.8580575  # m, tests/reference/exact_beam.py: P4 x 4..8, Radau rtol 1e-8 (+-5e-8 m)


def run(segments: int, cells: int, t_end: float, dt: float, axial: bool) -> dict:
    import numpy as np

    from dolfmb.scene import load_scene
    from dolfmb.simulate import simulate

    scene = load_scene(ROOT / "demos" / "spinup.toml")
    scene.name = f"spin-up ws = 10, {segments} segments"
    scene.base.attitude_law = dataclasses.replace(scene.base.attitude_law, rate=10.0)
    scene.bodies[0].cells, scene.bodies[0].segments = cells, segments
    scene.solver.t_end, scene.solver.dt, scene.solver.output_every = t_end, dt, 1
    scene.model.axial = axial  # E A = 2.8e7 N instead of the inextensibility penalty
    started = time.perf_counter()
    r = simulate(scene.validate(), progress=False)
    wall = time.perf_counter() - started
    u = r["tip_u"][:, 0, 1]
    i = int(np.abs(u).argmax())
    steps = int(r["cost_steps"])
    return {"segments": segments, "cells": cells, "peak_m": float(abs(u[i])), "t_peak_s": float(r["t"][i]),
            "error_m": float(abs(u[i])) - EXACT_PEAK, "ms_per_step": 1e3 * float(r["cost_solve_s"]) / steps,
            "newton_per_step": float(r["cost_newton_iterations"]) / steps, "wall_s": wall}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--segments", type=int, nargs="+", default=[1, 2, 4, 8, 16])
    parser.add_argument("--cells", type=int, default=16, help="P2 cells of the whole beam (a multiple of each k)")
    parser.add_argument("--t-end", type=float, default=10.0)
    parser.add_argument("--dt", type=float, default=0.01)
    parser.add_argument("--inextensible", action="store_true",
                        help="model.axial = false (the demo's inextensible centreline) instead of the beam's own E A")
    args = parser.parse_args()
    rows = []
    print(f"{'k':>3} {'peak |u_y| (m)':>15} {'t_peak (s)':>10} {'error (m)':>11} {'order':>6} {'ms/step':>8} "
          f"{'Newton/step':>11}")
    for k in args.segments:
        row = run(k, args.cells, args.t_end, args.dt, not args.inextensible)
        if rows and rows[-1]["error_m"] and row["error_m"]:
            row["order"] = math.log(abs(rows[-1]["error_m"] / row["error_m"])) / math.log(k / rows[-1]["segments"])
        rows.append(row)
        order = f"{row['order']:.2f}" if "order" in row else ""
        print(f"{k:>3} {row['peak_m']:>15.6f} {row['t_peak_s']:>10.2f} {row['error_m']:>11.2e} {order:>6} "
              f"{row['ms_per_step']:>8.1f} {row['newton_per_step']:>11.1f}", flush=True)
    out = ROOT / "results" / "segments_spinup.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps({"exact_peak_m": EXACT_PEAK, "dt": args.dt, "t_end": args.t_end, "axial": not args.inextensible,
                               "cells": args.cells, "rows": rows},
                              indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
