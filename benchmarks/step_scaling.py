#!/usr/bin/env python
"""Issue 8's scaling target as ratios measured in one run: the step of an N-body chain against the
3-body one ("per-step cost linear in N: N = 30 within 12x of N = 3").

The chains are those of ``benchmarks/step_cost.py`` (aluminium tubes, 20 P2 cells per body,
generalized-alpha, dt = 1 ms, t_end = 1 s; the system a run uses: body-local, the Schur complement
from 10 bodies on). All of them are built in one process (serial), take ``--warmup`` steps, and are
then stepped in blocks of ``--steps`` steps, round after round, one block of every chain per round
(in the order of ``--bodies``, reversed every other round). So every chain steps through the same
window of simulated time, and the blocks of one round lie within seconds of each other. A round's
ratio compares the mean step of two of its blocks; the table gives the median and the range over the
rounds. On a shared machine whose speed drifts by 2x within minutes, ratios of runs made one after
the other (``benchmarks/build_scaling.py`` times each N in its own process) move with the drift;
these do not.

Prints a table and writes results/step_scaling.json (also when a step fails: what was measured up
to there, and the error). Run from the repo root:

    python benchmarks/step_scaling.py                       # N = 3, 10, 30
    python benchmarks/step_scaling.py --bodies 3 30 --rounds 6
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import dolfmb  # noqa: E402,F401  first: one BLAS thread, the wheel's PETSc before dolfinx

#: issue 8's target: N = 30 within this factor of N = 3
TARGET = (3, 30, 12.0)


def build(bodies: int, cells: int, degree: int):
    """The chain's Integrator (the system a run of it uses) and its build time (s)."""
    from mpi4py import MPI

    from dolfmb.integrate import Integrator
    from dolfmb.simulate import build_system
    from step_cost import chain_scene

    scene = chain_scene(bodies, cells, degree)
    t0 = time.perf_counter()
    integrator = Integrator(build_system(scene, MPI.COMM_WORLD, scene.solver.method == "midpoint"))
    return integrator, time.perf_counter() - t0


def counters(integrator) -> tuple[int, int, int]:
    return integrator.newton_iterations_total, integrator.residual_evaluations, integrator.jacobian_refreshes


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bodies", type=int, nargs="+", default=[3, 10, 30], help="body counts (the first is the base)")
    ap.add_argument("--cells", type=int, default=20, help="cells per body (default 20)")
    ap.add_argument("--degree", type=int, default=2, choices=(1, 2, 3), help="element degree (default 2)")
    ap.add_argument("--warmup", type=int, default=10, help="steps of every chain before the rounds (default 10)")
    ap.add_argument("--rounds", type=int, default=12, help="rounds of blocks (default 12)")
    ap.add_argument("--steps", type=int, default=10,
                    help="steps per block (default 10: a block holds the Jacobian refreshes, one in ~2-4 steps, "
                         "in their proportion)")
    ap.add_argument("--out", default=str(ROOT / "results" / "step_scaling.json"))
    args = ap.parse_args(argv)
    if len(args.bodies) < 2 or any(n < 1 for n in args.bodies) or len(set(args.bodies)) != len(args.bodies):
        ap.error(f"--bodies {args.bodies}: give at least two different body counts >= 1, the base first")
    if args.cells < 1 or args.rounds < 1 or args.steps < 1 or args.warmup < 2:
        ap.error(f"--cells {args.cells}, --rounds {args.rounds}, --steps {args.steps} must be >= 1 and --warmup "
                 f"{args.warmup} >= 2")
    from step_cost import chain_scene, machine_info

    probe = chain_scene(args.bodies[0], args.cells, args.degree).solver
    room = int(round(probe.t_end / probe.dt))
    if args.warmup + args.rounds * args.steps > room:
        ap.error(f"--warmup {args.warmup} + --rounds {args.rounds} x --steps {args.steps} steps go past the chains' "
                 f"t_end = {probe.t_end:g} s ({room} steps of {probe.dt:g} s)")

    chains = {}
    for n in args.bodies:
        integrator, build_s = build(n, args.cells, args.degree)
        t0 = time.perf_counter()
        integrator.step()  # generalized-alpha's start-up: three solves
        first = time.perf_counter() - t0
        for _ in range(args.warmup - 1):
            integrator.step()
        warm = (time.perf_counter() - t0 - first) / (args.warmup - 1)
        chains[n] = {"integrator": integrator, "build_s": build_s, "first_step_s": first, "warmup_step_s": warm,
                     "blocks": [], "start": counters(integrator)}
        print(f"{n:3d} bodies: built in {build_s:.1f} s, first step {first * 1e3:.0f} ms, then {warm * 1e3:.1f} ms "
              f"per step", flush=True)

    error = None
    try:
        for k in range(args.rounds):
            for n in (args.bodies if k % 2 == 0 else args.bodies[::-1]):
                c = chains[n]
                t0 = time.perf_counter()
                for _ in range(args.steps):
                    c["integrator"].step()
                c["blocks"].append((time.perf_counter() - t0) / args.steps)
    except Exception as exc:  # noqa: BLE001 (a step that fails: keep what was measured)
        error = f"{type(exc).__name__}: {exc}"
        print(f"stopped: {error}", file=sys.stderr)
    rounds = min(len(c["blocks"]) for c in chains.values())
    if rounds == 0:
        chains = {n: dict(c, blocks=[float("nan")]) for n, c in chains.items()}
        rounds = 1

    base = args.bodies[0]
    rows = []
    for n, c in chains.items():
        c["blocks"] = c["blocks"][:rounds]  # the rounds every chain completed
        steps = max(args.steps * len(c["blocks"]), 1)
        newton, residuals, jacobians = (b - a for a, b in zip(c["start"], counters(c["integrator"])))
        ratios = [t / t0 for t, t0 in zip(c["blocks"], chains[base]["blocks"])]
        rows.append({"bodies": n, "unknowns": c["integrator"].x.getSize(), "build_s": c["build_s"],
                     "first_step_ms": 1e3 * c["first_step_s"],
                     "steps_per_block": args.steps, "block_step_ms": [1e3 * t for t in c["blocks"]],
                     "step_ms_median": 1e3 * statistics.median(c["blocks"]),
                     "newton_per_step": newton / steps, "residuals_per_step": residuals / steps,
                     "jacobians_per_step": jacobians / steps,
                     "ratio_to_base": {"median": statistics.median(ratios), "min": min(ratios), "max": max(ratios),
                                       "rounds": ratios},
                     "sim_time_s": c["integrator"].ts.getTime()})
        c["integrator"].destroy()

    print(f"\nper step after {args.warmup} warm-up steps, {rounds} rounds of {args.steps}-step blocks "
          f"({args.cells} P{args.degree} cells per body, generalized-alpha, dt = 1 ms); ratio = the block's mean "
          f"step over the {base}-body block of the same round")
    print(f"{'N':>3} {'unknowns':>8} | {'step ms':>8} {'range':>17} | {'newton':>6} {'resid':>6} {'jac':>5} | "
          f"{'ratio to N=' + str(base):>13} {'range':>13}")
    for r in rows:
        blocks, ratio = r["block_step_ms"], r["ratio_to_base"]
        print(f"{r['bodies']:3d} {r['unknowns']:8d} | {r['step_ms_median']:8.2f} {min(blocks):8.2f}-{max(blocks):<8.2f} | "
              f"{r['newton_per_step']:6.2f} {r['residuals_per_step']:6.2f} {r['jacobians_per_step']:5.2f} | "
              f"{ratio['median']:13.2f} {ratio['min']:6.2f}-{ratio['max']:<6.2f}")
    small, large, factor = TARGET
    target = None
    if small == base and large in chains:
        measured = next(r for r in rows if r["bodies"] == large)["ratio_to_base"]["median"]
        target = {"bodies": [small, large], "target_ratio": factor, "measured_ratio": measured, "met": measured <= factor}
        print(f"\ntarget (issue 8): N = {large} within {factor:g}x of N = {small}: measured {measured:.1f}x "
              f"({'met' if target['met'] else 'not met'})")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"machine": {**machine_info(), "load_average_at_end": os.getloadavg()},
                               "config": vars(args), "rows": rows, "target": target, "error": error}, indent=1))
    print(f"wrote {out}")
    return 0 if error is None else 1


if __name__ == "__main__":
    sys.exit(main())
