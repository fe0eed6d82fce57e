#!/usr/bin/env python
"""Throughput of `dolfmb sweep` on 1 and on P ranks (issue 12, item 4: >= 1.8x on 2 ranks).

The sweep: the two-link demo arm (demos/two_link_arm.toml, 2 flexible bodies x 8 P2 cells, the
body-local system, midpoint rule, dt = 2 ms) over --t-end s (default 0.6 s: 300 steps, a few
seconds per case), on a grid of the upper arm's E (--cases / 2 values) x 2 elbow torque amplitudes.
First a one-case sweep of the same scene warms the JIT cache (~/.cache/fenics) so that no rank
compiles forms during the timed runs (cold, both ranks would compile the same forms at once). Then
the whole sweep runs as a fresh process with 1 rank (`dolfmb sweep`) and with each P of --ranks
(`mpirun -n P dolfmb sweep`), each --repeats times, alternating; the best wall time of each is
reported (whole process: start-up, every case's build and stepping, writing), next to the same
cases split over P independent serial `dolfmb sweep` processes started at once (what the machine
gives P processes without any MPI: the bound for the dispatch), with the summed
per-case times (cost_build_s + cost_steps_s; their sum over P x the wall time is the packing, 1 when
no rank idles) and the load average. The speed-up is T(1 rank) / T(P ranks); the summaries of the
runs must agree (the same cases, to round-off).

Run from the repo root:  python benchmarks/sweep_throughput.py [--cases 8] [--ranks 2] [--repeats 2]
Writes results/sweep_throughput.json.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def scene_text(t_end: float) -> str:
    text = (ROOT / "demos" / "two_link_arm.toml").read_text()
    old = "t_end = 2.5 "
    assert old in text, "demos/two_link_arm.toml changed: t_end = 2.5 not found"
    return text.replace(old, f"t_end = {t_end!r} ")


AMPLITUDES = (0.0833994, 0.1)  # N m, the elbow torque's amplitude


def stiffnesses(cases: int) -> list[float]:
    return np.linspace(5.0e10, 9.0e10, max(cases // 2, 1)).tolist()


def sweep_text(cases: int) -> str:
    values = ", ".join(repr(v) for v in stiffnesses(cases))
    return (f'scene = "arm.toml"\n\n[grid]\n"bodies[0].E" = [{values}]\n'
            f'"hinges[0].torques[0].amplitude" = [{AMPLITUDES[0]!r}, {AMPLITUDES[1]!r}]\n')


def part_text(cases: int, part: int, parts: int) -> str:
    """Every ``parts``-th case of the grid from ``part`` on, as [[cases]]: the baseline of independent processes."""
    grid = [(E, a) for E in stiffnesses(cases) for a in AMPLITUDES][part::parts]
    return 'scene = "arm.toml"\n' + "".join(f'\n[[cases]]\n"bodies[0].E" = {E!r}\n'
                                           f'"hinges[0].torques[0].amplitude" = {a!r}\n' for E, a in grid)


def run(commands: list[list[str]], env: dict) -> float:
    """Wall time of running ``commands`` at once until the last ends."""
    start = time.perf_counter()
    procs = [subprocess.Popen(c, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for c in commands]
    outputs = [p.communicate() for p in procs]
    wall = time.perf_counter() - start
    for c, p, (out, err) in zip(commands, procs, outputs):
        if p.returncode != 0:
            raise SystemExit(f"{' '.join(c)} failed ({p.returncode}):\n{out}{err}")
    return wall


def summary(outdir: Path) -> dict:
    with np.load(outdir / "summary.npz") as data:
        return {key: data[key] for key in data.files}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", type=int, default=8, help="cases of the sweep (even; default 8)")
    ap.add_argument("--ranks", type=int, nargs="+", default=[2], help="rank counts to compare with 1 (default 2)")
    ap.add_argument("--repeats", type=int, default=2, help="timed runs per rank count, best reported (default 2)")
    ap.add_argument("--t-end", type=float, default=0.6, help="simulated time per case, s (default 0.6)")
    ap.add_argument("--output", type=Path, default=ROOT / "results" / "sweep_throughput.json")
    args = ap.parse_args(argv)

    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    dolfmb = [str(BIN / "dolfmb"), "sweep"]
    with tempfile.TemporaryDirectory(prefix="dolfmb-sweep-bench-") as tmp:
        tmp = Path(tmp)
        (tmp / "arm.toml").write_text(scene_text(args.t_end))
        (tmp / "sweep.toml").write_text(sweep_text(args.cases))
        (tmp / "warm.toml").write_text('scene = "arm.toml"\n\n[[cases]]\n"bodies[0].E" = 7e10\n')
        warm = run([dolfmb + [str(tmp / "warm.toml"), "-o", str(tmp / "warm"), "--no-progress"]], env)
        print(f"JIT cache warmed by a one-case sweep: {warm:.1f} s")
        load_start = os.getloadavg()
        walls: dict[int, list[float]] = {1: [], **{p: [] for p in args.ranks}}
        alone: dict[int, list[float]] = {p: [] for p in args.ranks}
        case_s: dict[int, float] = {}
        summaries = {}
        for rep in range(args.repeats):
            for p in walls:
                out = tmp / f"out{p}"
                command = ([str(BIN / "mpirun"), "-n", str(p)] if p > 1 else []) + dolfmb + [
                    str(tmp / "sweep.toml"), "-o", str(out), "--force", "--no-progress"]
                walls[p].append(run([command], env))
                s = summary(out)
                if rep == 0 or walls[p][-1] == min(walls[p]):
                    case_s[p] = float(np.sum(s["wall_s"]))
                summaries[p] = s
                print(f"{p} rank{'s' if p > 1 else ''}: {walls[p][-1]:.1f} s "
                      f"(cases' own time {float(np.sum(s['wall_s'])):.1f} s), load {os.getloadavg()[0]:.2f}",
                      flush=True)
                if p > 1:  # the same cases in p independent serial processes at once: the machine's limit
                    for k in range(p):
                        (tmp / f"part{k}.toml").write_text(part_text(args.cases, k, p))
                    alone[p].append(run([dolfmb + [str(tmp / f"part{k}.toml"), "-o", str(tmp / f"part{p}_{k}"),
                                                   "--force", "--no-progress"] for k in range(p)], env))
                    print(f"{p} independent processes: {alone[p][-1]:.1f} s", flush=True)
        load_end = os.getloadavg()
    for p, s in summaries.items():  # the same results whatever the ranks
        assert list(s["status"]) == ["ok"] * args.cases, (p, s["status"], s["message"])
        for key in s["outputs"]:
            if key not in ("wall_s", "newton_iterations"):
                np.testing.assert_allclose(s[key], summaries[1][key], rtol=1e-9, atol=1e-12, err_msg=key)
    best = {p: min(w) for p, w in walls.items()}
    # packing: the cases' own time per rank over the wall time (1 = the ranks never idle and the start-up
    # costs nothing); the cases' own time grows with P when the ranks compete for cores, memory or caches
    rows = [{"ranks": p, "wall_s": best[p], "all_wall_s": walls[p], "cases_own_s": case_s[p],
             "packing": case_s[p] / (p * best[p]), "speedup": best[1] / best[p],
             "cases_per_min": 60 * args.cases / best[p],
             "independent_processes_s": min(alone[p]) if p > 1 else best[1],
             "independent_speedup": best[1] / (min(alone[p]) if p > 1 else best[1])} for p in walls]
    print(f"\n{args.cases} cases of the two-link arm, {args.t_end:g} s each ({int(round(args.t_end / 2e-3))} steps), "
          f"warm JIT cache; load average {load_start[0]:.2f} at start, {load_end[0]:.2f} at end")
    print(f"{'ranks':>5} {'wall [s]':>9} {'cases/min':>9} {'speed-up':>8} {'cases own [s]':>13} {'packing':>7} "
          f"| {'P processes [s]':>15} {'speed-up':>8}")
    for r in rows:
        print(f"{r['ranks']:>5} {r['wall_s']:9.1f} {r['cases_per_min']:9.1f} {r['speedup']:8.2f} "
              f"{r['cases_own_s']:13.1f} {r['packing']:7.2f} | {r['independent_processes_s']:15.1f} "
              f"{r['independent_speedup']:8.2f}")
    out = {"cases": args.cases, "t_end": args.t_end, "warm_s": warm, "rows": rows, "cores": os.cpu_count(),
           "load_average_start": load_start, "load_average_end": load_end,
           "uptime": subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()}
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(out, indent=1))
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
