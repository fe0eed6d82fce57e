#!/usr/bin/env python
"""The constants of ``dolfmb info``'s cost estimate (:mod:`dolfmb.estimate`), measured and fitted.

The estimate of a run's stepping time is ``steps x step + records x record`` with, per system (the
whole-chain and the body-local one, whichever :func:`dolfmb.simulate.build_system` builds for the
scene) and for generalized-alpha,

    step = a N^q + b n / 1000                  (record: the same form, its own constants)

N the bodies, n the unknowns of the linear system: a part that grows with the bodies (the chain's
numpy, the callbacks' Python: on the body-local system 2 and 3 bodies cost within ~30 % of each
other at any mesh) and one that grows linearly with the unknowns (the kernels, the LU of the 1-D
bodies' banded blocks; an exponent of the unknowns fitted as well moved between 0.5 and 2.7 from run
to run with the machine's noise, and so did the extrapolation to 50 bodies). This script measures
both on the chains of ``benchmarks/step_cost.py`` (aluminium tubes, generalized-alpha, dt = 1 ms,
the solver's defaults): the whole-chain system on 1 body x 4 P2, 20 P1, 20 P2, 80 P2, 320 P2 and 2
bodies x 4 P2, 20 P2 with the paper's tip frames, the body-local one on 2 bodies x 4 P2, 20 P2, 3
bodies x 4 P2, 20 P1, 20 P2, 80 P2, 320 P2, 10 bodies x 4 P2, 20 P2 and 30 bodies x 20 P2 with exact
tip frames. Each configuration runs through :func:`dolfmb.simulate.simulate` once per round, with a
record at every step (the default); its steps (:meth:`dolfmb.integrate.Integrator.step`) and records
(:meth:`dolfmb.results.Recorder.record`) are timed in this process: the step is the mean of the
steps after the first :data:`START_STEPS` (generalized-alpha's start-up and the first Jacobians),
the record the mean of the records after t = 0. Five of the configurations run with the midpoint
rule as well: per system, the geometric mean of their steps' ratios to generalized-alpha's is the
midpoint rule's factor (``dolfmb.estimate.METHOD_FACTOR``). The rounds alternate the order; the
fastest of the rounds is fitted (this machine's speed drifts by 2x within minutes: the fastest is
the most reproducible), by least squares of the logarithms (3 constants from 7 and 10
configurations; q within :data:`BODIES_EXPONENT_BOUNDS`, and a constant that ends on a bound is
reported). The fitted range (the largest N and n of each system) goes into
``dolfmb.estimate.FITTED_RANGE``. Prints the measurements, the fit and each configuration's ratio to
the fitted and to the current constants of ``dolfmb.estimate``, and writes
results/estimate_fit.json. Serial.

Run from the repository root (~3 min on 2 cores; a cold JIT cache adds ~30 s):

    python benchmarks/estimate_fit.py [--rounds 3]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import dolfmb  # noqa: E402,F401  first: one BLAS thread, the wheel's PETSc before dolfinx

#: (bodies, cells, degree, tip frames, steps per run[, method]): the system follows from the scene
CONFIGS = [(1, 4, 2, "exact", 300), (1, 20, 1, "exact", 300), (1, 20, 2, "exact", 300), (1, 80, 2, "exact", 200),
           (1, 320, 2, "exact", 60), (2, 4, 2, "paper", 200), (2, 20, 2, "paper", 200),
           (2, 4, 2, "exact", 150), (2, 20, 2, "exact", 150), (3, 4, 2, "exact", 150), (3, 20, 1, "exact", 150),
           (3, 20, 2, "exact", 150), (3, 80, 2, "exact", 80), (3, 320, 2, "exact", 30), (10, 4, 2, "exact", 60),
           (10, 20, 2, "exact", 60), (30, 20, 2, "exact", 40),
           (1, 20, 2, "exact", 300, "midpoint"), (2, 20, 2, "paper", 200, "midpoint"), (2, 20, 2, "exact", 150, "midpoint"),
           (3, 20, 2, "exact", 150, "midpoint"), (10, 20, 2, "exact", 60, "midpoint")]
#: steps of a run not timed: generalized-alpha's start-up and the first Jacobians
START_STEPS = 3
#: bounds of the exponent q of the bodies in the fit
BODIES_EXPONENT_BOUNDS = (0.0, 3.0)


def scene_of(config: tuple, output_every: int):
    """The chain of ``config`` (:data:`CONFIGS`) with a record every ``output_every`` steps."""
    from step_cost import chain_scene

    bodies, cells, degree, tip_frames, steps, *method = config
    scene = chain_scene(bodies, cells, degree, method=method[0] if method else "alpha")
    scene.model.tip_frames = tip_frames
    scene.solver.t_end = steps * scene.solver.dt
    scene.solver.output_every = output_every
    return scene


def run(config) -> tuple[float, float]:
    """(step, record) in s of one ``simulate`` of ``config`` with a record at every step: the means of
    the steps after the first :data:`START_STEPS` and of the records after t = 0."""
    from dolfmb.integrate import Integrator
    from dolfmb.results import Recorder
    from dolfmb.simulate import simulate

    spent = {"step": [], "record": []}
    originals = {"step": Integrator.step, "record": Recorder.record}

    def timed(key):
        def method(self, *args, **kwargs):
            start = time.perf_counter()
            try:
                return originals[key](self, *args, **kwargs)
            finally:
                spent[key].append(time.perf_counter() - start)
        return method

    Integrator.step, Recorder.record = timed("step"), timed("record")
    try:
        simulate(scene_of(config, 1), progress=False)
    finally:
        Integrator.step, Recorder.record = originals["step"], originals["record"]
    steps, records = spent["step"][START_STEPS:], spent["record"][1:]
    return sum(steps) / len(steps), sum(records) / len(records)


def model(constants, row) -> float:
    """``a N^q + b n / 1000`` (:func:`dolfmb.estimate.model`)."""
    from dolfmb.estimate import model as estimate

    return estimate(tuple(constants), row["bodies"], row["unknowns"])


def fit(rows: list[dict], key: str) -> tuple[tuple[float, float, float], list[str]]:
    """(a, q, b) of :func:`model` by least squares of the logarithms (a, b > 0, q within
    :data:`BODIES_EXPONENT_BOUNDS`), and what went wrong (the solver's failure, constants on a bound)."""
    import numpy as np
    import scipy.optimize

    N = np.array([r["bodies"] for r in rows], dtype=float)
    n = np.array([r["unknowns"] for r in rows], dtype=float) / 1000
    measured = np.log([r[key] for r in rows])

    def misfit(x):
        return np.log(np.exp(x[0]) * N ** x[1] + np.exp(x[2]) * n) - measured

    q_low, q_high = BODIES_EXPONENT_BOUNDS
    low, high = np.array([-30.0, q_low, -30.0]), np.array([5.0, q_high, 5.0])
    start = np.array([measured.min() - 1.0, 1.0, measured.min() - 1.0])
    solution = scipy.optimize.least_squares(misfit, start, bounds=(low, high))
    x = solution.x
    problems = [] if solution.success else [f"least_squares did not converge: {solution.message}"]
    names = ("log a", "q", "log b")
    problems += [f"{name} = {value:.3g} is on its bound" for name, value, lo, hi in zip(names, x, low, high)
                 if min(value - lo, hi - value) < 1e-6 * (hi - lo)]
    return (float(np.exp(x[0])), float(x[1]), float(np.exp(x[2]))), problems


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    if args.rounds < 1:
        parser.error(f"--rounds must be at least 1, got {args.rounds}")
    from mpi4py import MPI

    if MPI.COMM_WORLD.size > 1:
        raise SystemExit("estimate_fit.py runs serially (the estimate is of serial runs)")
    from dolfmb import estimate
    from dolfmb.scene import unknown_count
    from dolfmb.simulate import body_local
    from step_cost import machine_info

    info = machine_info()
    measured = {config: {"step": [], "record": []} for config in CONFIGS}
    started = time.perf_counter()
    for config in CONFIGS:  # builds (and a cold JIT cache) outside the timed rounds
        run(config[:4] + (START_STEPS + 2,) + config[5:])
    for k in range(args.rounds):
        for config in (CONFIGS if k % 2 == 0 else CONFIGS[::-1]):
            step, record = run(config)
            measured[config]["step"].append(step)
            measured[config]["record"].append(record)
            print(f"round {k + 1}: {config[:4] + config[5:]} step {1e3 * step:.3f} ms, record {1e3 * record:.3f} ms",
                  flush=True)
    rows = []
    for config in CONFIGS:
        scene = scene_of(config, 1)
        rows.append({"bodies": config[0], "cells": config[1], "degree": config[2], "tip_frames": config[3],
                     "method": scene.solver.method,
                     "system": "body-local" if body_local(scene) else "whole-chain",
                     "unknowns": unknown_count(scene), "steps_per_run": config[4],
                     "step_s": min(measured[config]["step"]), "record_s": min(measured[config]["record"]),
                     "step_s_rounds": measured[config]["step"], "record_s_rounds": measured[config]["record"]})
    out = ROOT / "results" / "estimate_fit.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps({"machine": info, "rounds": args.rounds, "rows": rows}, indent=1))  # kept if the fit fails
    fitted, problems, ranges, factors = {}, {}, {}, {}
    for system in ("whole-chain", "body-local"):
        mine = [r for r in rows if r["system"] == system and r["method"] == "alpha"]
        same = {(r["bodies"], r["cells"], r["degree"], r["tip_frames"]): r["step_s"] for r in mine}
        ratios = [r["step_s"] / same[(r["bodies"], r["cells"], r["degree"], r["tip_frames"])] for r in rows
                  if r["system"] == system and r["method"] == "midpoint"]
        factors[system] = {"midpoint": math.exp(sum(map(math.log, ratios)) / len(ratios))}
        (step, step_problems), (record, record_problems) = fit(mine, "step_s"), fit(mine, "record_s")
        fitted[system] = {"step": step, "record": record}
        problems[system] = [f"step: {x}" for x in step_problems] + [f"record: {x}" for x in record_problems]
        ranges[system] = (max(r["bodies"] for r in mine), max(r["unknowns"] for r in mine))
    current = {system: {"step": estimate.STEP_MODEL[system], "record": estimate.RECORD_MODEL[system],
                        "midpoint": estimate.METHOD_FACTOR[system]["midpoint"]} for system in fitted}
    print(f"\n{'bodies x cells':26s} {'system':12s} {'unknowns':>8s} {'step':>10s} {'/ fit':>6s} {'/ now':>6s} "
          f"{'record':>10s} {'/ fit':>6s} {'/ now':>6s}")
    for r in rows:
        f, c = fitted[r["system"]], current[r["system"]]
        mid = r["method"] == "midpoint"
        fit_factor, current_factor = (factors[r["system"]]["midpoint"], c["midpoint"]) if mid else (1.0, 1.0)
        print(f"{r['bodies']} x {r['cells']} P{r['degree']}{', midpoint' if mid else '':10s} {r['system']:12s} "
              f"{r['unknowns']:8d} {1e3 * r['step_s']:7.3f} ms {r['step_s'] / model(f['step'], r) / fit_factor:6.2f} "
              f"{r['step_s'] / model(c['step'], r) / current_factor:6.2f} {1e3 * r['record_s']:7.3f} ms "
              f"{r['record_s'] / model(f['record'], r):6.2f} {r['record_s'] / model(c['record'], r):6.2f}")
    print("\nfitted constants (a in s, q, b in s), for dolfmb/estimate.py:")
    for system, f in fitted.items():
        for name, key in (("STEP_MODEL", "step"), ("RECORD_MODEL", "record")):
            print(f'  {name}["{system}"] = ({", ".join(f"{x:.3g}" for x in f[key])})')
        print(f'  FITTED_RANGE["{system}"] = {ranges[system]}')
        print(f'  METHOD_FACTOR["{system}"] = {{"midpoint": {factors[system]["midpoint"]:.3g}}}')
        for problem in problems[system]:
            print(f"  warning ({system}): {problem}")
    out.write_text(json.dumps({"machine": info, "rounds": args.rounds, "rows": rows, "fitted": fitted,
                               "fitted_range": ranges, "method_factor": factors, "problems": problems, "current": current,
                               "seconds": time.perf_counter() - started}, indent=1))
    print(f"wrote {out.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
