"""An estimate of the cost of a run before it starts (``dolfmb info``).

Step time (wall, per time step, generalized-alpha with the default solver settings, warm JIT cache)::

    step ≈ c · N^q · (n / N / 1000)^p

with N the bodies of the system that runs (a segmented body's segments counted as bodies), n its
unknowns (:func:`dolfmb.scene.estimate_memory`'s count: field values and rates at every node plus
the global coordinates and speeds), and per system (:func:`dolfmb.simulate.body_local`) the
constants :data:`STEP_MODEL`, a least-squares fit in log space to the measurements in README.md,
"Speed" (2-core Xeon): the whole-chain rows of ``benchmarks/step_cost.py`` (1 and 3 bodies × 20 P1,
20 P2, 80 P2; within 0.8-1.2x of them) and the body-local rows of the batched-links table
(1, 3, 5, 10 bodies × 20 P2, through ``simulate``; within 0.87-1.23x); p from the whole-chain rows,
the only ones that vary the cells at a fixed N. It is an estimate: Newton iterations per step
depend on the motion (2 for one body, 5-13 for chains in those runs), the machine and its load on
the rest; the build (seconds with a warm JIT cache, minutes cold for whole-chain systems of 3
bodies) is not included.
"""

from __future__ import annotations

from .scene import Scene, unknown_count
from .segments import expand, segmented

#: system -> (c in s, q): step ≈ c N^q (n / N / 1000)^STEP_CELLS_EXPONENT
STEP_MODEL = {"whole-chain": (1.09e-3, 1.43), "body-local": (5.7e-3, 1.50)}
#: the exponent p of the unknowns per body in the step-time model
STEP_CELLS_EXPONENT = 0.56


def step_time(scene: Scene) -> tuple[float, str, int, int]:
    """``(seconds per step, system, bodies N, unknowns n)`` of the model (module docstring)."""
    from .simulate import body_local

    system = "body-local" if body_local(scene) else "whole-chain"
    runs = expand(scene)[0] if segmented(scene) else scene
    n_bodies, unknowns = len(runs.bodies), unknown_count(runs)
    c, q = STEP_MODEL[system]
    return c * n_bodies**q * (unknowns / n_bodies / 1000) ** STEP_CELLS_EXPONENT, system, n_bodies, unknowns


def summary(scene: Scene) -> str:
    """One line: the unknowns and the estimated step time and stepping time of ``scene`` (``dolfmb info``
    prints the memory estimate on the line before)."""
    seconds, system, n_bodies, unknowns = step_time(scene)
    head = (f"{unknowns} unknowns in the linear system; estimated {1e3 * seconds:.3g} ms "
            f"per step ({system} system, {n_bodies} {'body' if n_bodies == 1 else 'bodies'}; the model of "
            'dolfmb.estimate, calibrated on 2 cores, README "Speed")')
    if scene.solver.kind == "static":
        return head + "; a static solve has no steps"
    steps = int(round(scene.solver.t_end / scene.solver.dt))
    return head + f" x {steps} steps = ~{_duration(steps * seconds)} of stepping, plus the build"


def _duration(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.2g} s"
    if seconds < 7200:
        return f"{seconds / 60:.2g} min"
    return f"{seconds / 3600:.3g} h"
