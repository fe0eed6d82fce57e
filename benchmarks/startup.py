#!/usr/bin/env python
"""Warm start-up of dolfmb: a whole ``dolfmb run`` process, and a later build in one process.

Issue 8's target: a warm ``dolfmb run`` (import + build) under 2 s. For each demo scene
(``demos/*.toml``, cut to a few steps), with the JIT cache warmed by a first run:

* **process**: the wall time of a fresh ``dolfmb run`` process (import, scene, build, the steps,
  the results file, exit), and of it the build (``cost_build_s`` of the results: forms, integrator,
  recorder) and the steps (``cost_steps_s``); the rest is import, scene, writing and exit;
* **in one process**: ``cost_build_s`` of a first and of a later ``simulate`` of the same scene in one
  process (a sweep, the tests, a notebook: the compiled Jacobians are bound again,
  ``dolfmb.jitcache``).

Repeats interleave the scenes; the table gives the best and the median. Prints a table and writes
results/startup.json.

Run from the repo root:  python benchmarks/startup.py [--steps 2] [--repeats 5]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TARGET_S = 2.0  # issue 8: warm process start-up (import + build) under 2 s
_MARK = "@@STARTUP_JSON@@"


def shortened(scene: Path, steps: int, directory: Path) -> Path:
    """A copy of ``scene`` whose solver.t_end is ``steps`` of its solver.dt (checked by loading it)."""
    from dolfmb.scene import load_scene

    dt = load_scene(scene).solver.dt
    text, count = re.subn(r"(?m)^t_end\s*=\s*[^#\n]*", f"t_end = {steps * dt!r} ", scene.read_text())
    if count != 1:
        raise SystemExit(f"{scene}: expected one 't_end = ...' line, found {count}")
    out = directory / scene.name
    out.write_text(text)
    short = load_scene(out)
    if abs(short.solver.t_end - steps * dt) > 1e-12 * steps * dt:
        raise SystemExit(f"{out}: solver.t_end is {short.solver.t_end}, not {steps * dt}")
    return out


def process(scene: Path, output: Path) -> dict:
    """One fresh ``dolfmb run`` process: its wall time and the costs its results file records."""
    import numpy as np

    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import sys; from dolfmb.cli import main; sys.exit(main())", "run",
                    str(scene), "-o", str(output), "--force", "--no-progress"],
                   check=True, cwd=ROOT, capture_output=True)
    wall = time.perf_counter() - start
    with np.load(output) as r:
        build, steps = float(r["cost_build_s"]), float(r["cost_steps_s"])
    return {"process_s": wall, "build_s": build, "steps_s": steps, "rest_s": wall - build - steps}


def in_process(scene: Path) -> dict:
    """``cost_build_s`` of a first and a later simulate of ``scene`` in one fresh process."""
    code = f"""
import json, warnings
warnings.simplefilter("ignore")
import dolfmb
from dolfmb.scene import load_scene
from dolfmb.simulate import simulate
builds = [float(simulate(load_scene({str(scene)!r}), None, progress=False)["cost_build_s"]) for _ in range(3)]
print({_MARK!r} + json.dumps(builds))
"""
    out = subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT, capture_output=True, text=True).stdout
    builds = json.loads(out.split(_MARK)[-1])
    return {"first_build_s": builds[0], "later_build_s": min(builds[1:])}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=2, help="steps of each shortened demo (default 2)")
    ap.add_argument("--repeats", type=int, default=5, help="interleaved repeats (default 5)")
    ap.add_argument("--output", type=Path, default=ROOT / "results" / "startup.json")
    args = ap.parse_args()
    if args.steps < 1 or args.repeats < 1:
        raise SystemExit("--steps and --repeats: at least 1")
    sys.path.insert(0, str(ROOT))
    import dolfmb  # noqa: F401  (the wheel's PETSc before dolfinx)
    from step_cost import machine_info  # the versions, the commit, the load: as the other benchmarks

    demos = sorted((ROOT / "demos").glob("*.toml"))
    rows: dict[str, list[dict]] = {d.stem: [] for d in demos}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        scenes = [shortened(d, args.steps, tmp) for d in demos]
        for scene in scenes:  # the JIT cache and the records warm
            process(scene, tmp / f"{scene.stem}.npz")
        for _ in range(args.repeats):
            for scene in scenes:
                rows[scene.stem].append({**process(scene, tmp / f"{scene.stem}.npz"), **in_process(scene)})

    keys = ("process_s", "build_s", "steps_s", "rest_s", "first_build_s", "later_build_s")
    summary = {name: {k: {"best": min(r[k] for r in runs), "median": statistics.median(r[k] for r in runs)}
                      for k in keys} for name, runs in rows.items()}
    print(f"warm start-up, {args.steps} steps per demo, best (median) of {args.repeats}; target: a whole "
          f"process of import + build under {TARGET_S} s")
    print(f"{'demo':20s} {'process':>15s} {'build':>13s} {'steps':>13s} {'import etc.':>13s}"
          f" {'1st build':>13s} {'later build':>13s}")
    for name, s in summary.items():
        cells = " ".join(f"{s[k]['best']:6.2f} ({s[k]['median']:.2f})" for k in keys)
        print(f"{name:20s} {cells}")
    met = all(s["process_s"]["median"] - s["steps_s"]["median"] < TARGET_S for s in summary.values())
    print(f"target (median process minus steps under {TARGET_S} s): {'met' if met else 'NOT met'}")
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps({
        "machine": {**machine_info(), "load_average_at_end": os.getloadavg()},
        "steps": args.steps, "repeats": args.repeats, "target_s": TARGET_S, "target_met": met,
        "summary": summary, "runs": rows}, indent=1))
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
