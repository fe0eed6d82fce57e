#!/usr/bin/env python
"""How fast the body-local Jacobian goes stale, and where (issue 8).

The modified Newton of ``dolfmb.integrate`` keeps a factorised Jacobian over
iterations and steps (``JACOBIAN_LAG``). A stale Jacobian J_a used at a state
whose Jacobian is J_b contracts Newton's error by the spectral radius of
``J_a^-1 J_b - I`` per iteration; above 1 the lagged iteration diverges
until the step fails and is retried with a fresh Jacobian in every
iteration. This script measures that radius on the benchmark chain of
``benchmarks/step_cost.py`` (default 10 bodies x 4 P2 cells, generalized-alpha,
dt = 1 ms) for three models of the same chain:

* ``exact``: exact tip frames (the scene's default),
* ``paper``: the paper's linear tip frames,
* ``exact, no torsion``: exact tip frames with ``model.torsion = false``.

For each: the radius between the first Jacobians of consecutive steps (one
and two steps apart) and between Newton's first two iterates of one step,
the share of the dominant mode of ``J_a^-1 J_b - I`` (one step apart) on
the tips' torsion rates (gw entries of psi_x(l)), the radius when parts of
the stale Jacobian are fresh (the rows and columns of every torsion
unknown; the global rows; the global columns; the columns of the tips'
torsion alone, psi_x(l) and its rate, in their chain part only: the port
data's and the global rows' derivatives by those globals at the newer state,
the FE factors of the borders and the global rows' factors by the
resultants kept from the stale Jacobian, what a refresh of those 2N columns
inside the Schur complement solve would cost no FE assembly for), and the lagged run's cost
(Newton iterations, Jacobians and wall time per step, default lag) with
and without the tip correction (``solver.tip_correction``,
:data:`dolfmb.integrate.TIP_CORRECTION_RATIO`).
Dense eigenvalues of the whole Jacobian: serial only, and a few thousand
unknowns at most.

Prints a table and writes results/jacobian_staleness.json.

Run from the repository root (~15 s; --bodies 20: ~1.5 min):
  python benchmarks/jacobian_staleness.py [--bodies 10] [--cells 4] [--steps 10]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

VARIANTS = {"exact": dict(tip_frames="exact", torsion=True), "paper": dict(tip_frames="paper", torsion=True),
            "exact, no torsion": dict(tip_frames="exact", torsion=False)}
WARM_STEPS = 2  # steps before the Jacobians are taken (the start-up step first)


def chain(bodies: int, cells: int, tip_frames: str, torsion: bool):
    from step_cost import chain_scene

    scene = chain_scene(bodies, cells, 2)
    scene.model.tip_frames = tip_frames
    scene.model.torsion = torsion
    return scene


def dense(matrix):
    import scipy.sparse

    indptr, indices, values = matrix.getValuesCSR()
    return scipy.sparse.csr_matrix((values, indices, indptr), shape=matrix.getSize()).toarray()


def staleness(bodies: int, cells: int, tip_frames: str, torsion: bool) -> dict:
    """Radii of ``J_a^-1 J_b - I`` between Jacobians of a run with a fresh Jacobian in every iteration."""
    import numpy as np

    from dolfmb.bodysystem import BodySystem
    from dolfmb.integrate import Integrator

    from dolfmb.bodysystem import through_ports

    class Recording(Integrator):
        def _ijacobian(self, ts, t, Y, Ydot, shift, J, P):
            super()._ijacobian(ts, t, Y, Ydot, shift, J, P)
            if self.record is not None:  # the whole J, and its factors (the state is loaded)
                self.record.append((dense(J), self.system.jacobian_parts(shift)))

    scene = chain(bodies, cells, tip_frames, torsion)
    scene.solver.linear_solver = "lu"  # J assembled whole (the Schur complement's has no borders)
    system = BodySystem(scene, conservative=False)
    integrator = Recording(system)
    integrator.record = None
    for _ in range(WARM_STEPS):
        integrator.step()
    integrator.lag = integrator._default_lag = 1  # a fresh Jacobian in every iteration
    first = []  # per step: its Jacobians in iteration order
    for _ in range(3):
        integrator.record = []
        integrator.step()
        first.append(integrator.record)
    integrator.destroy()

    def radius(Ja, Jb):
        values, vectors = np.linalg.eig(np.linalg.solve(Ja, Jb) - np.eye(Ja.shape[0]))
        k = int(np.argmax(np.abs(values)))
        return float(np.abs(values[k])), np.abs(vectors[:, k])

    (Ja, parts_a), (Jb, parts_b) = first[0][0], first[1][0]
    one_step, mode = radius(Ja, Jb)
    top = system.topology
    where = dict(zip((f.name for f in system.u.state), (piece for _, piece in system.vector_pieces()[0])))
    fq, fw, gq, gw = (where[name] for name in ("fq", "fw", "gq", "gw"))
    width = system.spaces[0].dofmap.index_map_bs  # field components per node: (u_y, u_z, psi_x, ...)
    torsion = []  # psi_x and its rate: field dofs (component 2 of the node blocks) and tip globals
    if torsion_on := any(t is not None and t[3] >= 0 for t in top.tip_q):
        torsion = (list(range(fq.start + 2, fq.stop, width)) + list(range(fw.start + 2, fw.stop, width))
                   + [gq.start + int(t[3]) for t in top.tip_q if t is not None and t[3] >= 0]
                   + [gw.start + int(t[3]) for t in top.tip_w if t is not None and t[3] >= 0])
    torsion_rates = [gw.start + int(t[3]) for t in top.tip_w if t is not None and t[3] >= 0]
    share = float(np.sum(mode[torsion_rates] ** 2) / np.sum(mode**2)) if torsion_rates else 0.0

    def fresh(rows, columns):  # the radius when these rows and columns of the stale Jacobian are fresh
        Jm = Ja.copy()
        Jm[rows, :] = Jb[rows, :]
        Jm[:, columns] = Jb[:, columns]
        return radius(Jm, Jb)[0]

    def fresh_tip_columns():  # the tips' torsion columns of J_a in their chain part at J_b's state
        nq = system.layout.nq
        tips = np.array([int(t[3]) for t in top.tip_q if t is not None and t[3] >= 0]
                        + [nq + int(t[3]) for t in top.tip_w if t is not None and t[3] >= 0])
        St = parts_b.ports_by_globals[:, tips]
        G = parts_b.global_block[:, tips].copy()  # kinematic rows; the dynamic ones through the ports again:
        G[nq:] += through_ports(parts_a, St) - through_ports(parts_b, St)  # with J_a's factors
        Jm = Ja.copy()
        for piece, by_ports in zip((fq, fw), parts_a.fe_by_ports):
            if by_ports is not None:
                Jm[piece, gq.start + tips] = by_ports @ St
        dirichlet = system.dirichlet_dofs  # serial: the FE dofs first, as in J's rows
        Jm[np.ix_(dirichlet, gq.start + tips)] = 0.0
        Jm[gq.start:gw.stop, gq.start + tips] = G
        return radius(Jm, Jb)[0]

    globals_ = np.r_[gq.start:gw.stop]
    none = np.array([], dtype=int)
    return {"one_step": one_step, "two_steps": radius(Ja, first[2][0][0])[0],
            "in_step": radius(Ja, first[0][1][0])[0] if len(first[0]) > 1 else float("nan"),
            "torsion_share": share, "unknowns": int(Ja.shape[0]),
            "fresh_torsion_rows_and_columns": fresh(torsion, torsion) if torsion_on else float("nan"),
            "fresh_global_rows": fresh(globals_, none), "fresh_global_columns": fresh(none, globals_),
            "fresh_tip_torsion_columns_chain_part": fresh_tip_columns() if torsion_on else float("nan")}


def lagged_cost(bodies: int, cells: int, tip_frames: str, torsion: bool, steps: int,
                tip_correction: bool = True) -> dict:
    """Newton iterations, Jacobians and wall time per step of the default modified Newton."""
    from dolfmb.bodysystem import BodySystem
    from dolfmb.integrate import Integrator

    scene = chain(bodies, cells, tip_frames, torsion)
    scene.solver.tip_correction = tip_correction
    system = BodySystem(scene, conservative=False)
    integrator = Integrator(system)
    for _ in range(WARM_STEPS):
        integrator.step()
    iterations, jacobians = integrator.newton_iterations_total, integrator.jacobian_refreshes
    start = time.perf_counter()
    for _ in range(steps):
        integrator.step()
    elapsed = time.perf_counter() - start
    out = {"iterations_per_step": (integrator.newton_iterations_total - iterations) / steps,
           "jacobians_per_step": (integrator.jacobian_refreshes - jacobians) / steps,
           "ms_per_step": 1e3 * elapsed / steps}
    integrator.destroy()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bodies", type=int, default=10)
    parser.add_argument("--cells", type=int, default=4, help="P2 cells per body")
    parser.add_argument("--steps", type=int, default=10, help="timed steps of the lagged run")
    args = parser.parse_args()
    import dolfmb  # noqa: F401  (the wheel's PETSc before dolfinx)
    from mpi4py import MPI

    if MPI.COMM_WORLD.size > 1:
        raise SystemExit("jacobian_staleness.py runs serially: it takes dense eigenvalues of the whole Jacobian")

    rows = {}
    for name, model in VARIANTS.items():
        plain = lagged_cost(args.bodies, args.cells, **model, steps=args.steps, tip_correction=False)
        rows[name] = (staleness(args.bodies, args.cells, **model)
                      | lagged_cost(args.bodies, args.cells, **model, steps=args.steps)
                      | {f"{key}_no_tip_correction": value for key, value in plain.items()})
    print(f"chain of {args.bodies} bodies x {args.cells} P2 cells, generalized-alpha, dt = 1 ms; radius of "
          f"J_a^-1 J_b - I (a stale J_a at J_b)")
    print(f"{'model':18s} {'unknowns':>8s} {'1 step':>9s} {'2 steps':>9s} {'in step':>9s} {'torsion':>8s} "
          f"{'its/step':>13s} {'J/step':>11s} {'ms/step':>15s}")
    for name, r in rows.items():
        print(f"{name:18s} {r['unknowns']:8d} {r['one_step']:9.2e} {r['two_steps']:9.2e} {r['in_step']:9.2e} "
              f"{r['torsion_share']:8.2f} {r['iterations_per_step_no_tip_correction']:5.2f} -> "
              f"{r['iterations_per_step']:5.2f} {r['jacobians_per_step_no_tip_correction']:4.2f} -> "
              f"{r['jacobians_per_step']:4.2f} {r['ms_per_step_no_tip_correction']:6.1f} -> {r['ms_per_step']:6.1f}")
    print("torsion: share of the dominant mode (1 step apart) on the tips' torsion rates; its, J and ms per step:"
          " without -> with the tip correction")
    print("radius (1 step apart) with parts of the stale Jacobian fresh:")
    print(f"{'model':18s} {'torsion rows + columns':>22s} {'global rows':>12s} {'global columns':>15s} "
          f"{'tip torsion columns, chain part':>32s}")
    for name, r in rows.items():
        print(f"{name:18s} {r['fresh_torsion_rows_and_columns']:22.2e} {r['fresh_global_rows']:12.2e} "
              f"{r['fresh_global_columns']:15.2e} {r['fresh_tip_torsion_columns_chain_part']:32.2e}")
    out = ROOT / "results" / "jacobian_staleness.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps({"bodies": args.bodies, "cells": args.cells, "degree": 2, "dt": 1e-3,
                               "rows": rows}, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
