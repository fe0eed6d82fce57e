"""An estimate of the cost of a run before it starts (``dolfmb info``).

The stepping time of a run (wall, the default solver settings, warm JIT cache) is estimated as
``steps x step + records x record``, a record every ``solver.output_every`` steps and one at the
start, with::

    step ≈ a · N^q + b · n / 1000              (record: the same form, its own constants)

N the bodies of the system that runs (a segmented body's segments counted as bodies), n its unknowns
(:func:`dolfmb.scene.estimate_memory`'s count: field values and rates at every node plus the global
coordinates and speeds): a part that grows with the bodies (the chain's numpy, the callbacks'
Python) and one that grows linearly with the unknowns (the kernels, the LU). Per system
(:func:`dolfmb.simulate.body_local`) the constants :data:`STEP_MODEL` and :data:`RECORD_MODEL` are
least-squares fits of the logarithms to the runs of ``benchmarks/estimate_fit.py``, which measures
them on the chains of ``benchmarks/step_cost.py`` (whole-chain: 1 and 2 bodies; body-local: 2 to 30
bodies; 4 to 320 P2 cells per body) and prints the fit (README, "Progress and cost estimates").
Beyond the most bodies and unknowns of those runs (:data:`FITTED_RANGE`) the estimate says that it
extrapolates. It is an estimate: Newton iterations per step depend on the motion (2 for one body,
5-8 for those chains) and the model (the midpoint rule's step is generalized-alpha's times
:data:`METHOD_FACTOR`), and the machine and its load do the rest; the build (seconds with a warm JIT
cache, minutes cold for whole-chain systems of 3 bodies) is not included.
"""

from __future__ import annotations

from .scene import Scene, unknown_count
from .segments import expand, segmented

#: system -> (a in s, q, b in s): step ≈ a N^q + b n / 1000 (benchmarks/estimate_fit.py)
STEP_MODEL = {"whole-chain": (0.000366, 1.26, 0.000298), "body-local": (0.00104, 1.32, 0.00162)}
#: system -> (a in s, q, b in s): record ≈ a N^q + b n / 1000 (benchmarks/estimate_fit.py)
RECORD_MODEL = {"whole-chain": (0.000334, 0.205, 6.29e-05), "body-local": (0.000669, 0.375, 9.98e-05)}

#: system -> method -> the factor of its step against generalized-alpha's (benchmarks/estimate_fit.py)
METHOD_FACTOR = {"whole-chain": {"midpoint": 0.95}, "body-local": {"midpoint": 1.27}}
#: system -> (N, n): the most bodies and unknowns among the runs the constants were fitted to; beyond
#: them the estimate is an extrapolation, and says so
FITTED_RANGE = {"whole-chain": (2, 6422), "body-local": (30, 19266)}


def model(constants: tuple[float, float, float], n_bodies: int, unknowns: int) -> float:
    """``a N^q + b n / 1000`` (s) for ``constants = (a, q, b)``, N bodies, n unknowns."""
    a, q, b = constants
    return a * n_bodies**q + b * unknowns / 1000


def step_time(scene: Scene) -> tuple[float, float, str, int, int]:
    """``(seconds per step, seconds per record, system, bodies N, unknowns n)`` of the model (module
    docstring)."""
    from .simulate import body_local

    system = "body-local" if body_local(scene) else "whole-chain"
    runs = expand(scene)[0] if segmented(scene) else scene
    n_bodies, unknowns = len(runs.bodies), unknown_count(runs)
    factor = METHOD_FACTOR[system].get(scene.solver.method, 1.0)
    return (factor * model(STEP_MODEL[system], n_bodies, unknowns), model(RECORD_MODEL[system], n_bodies, unknowns),
            system, n_bodies, unknowns)


def record_count(steps: int, output_every: int) -> int:
    """The records of a run of ``steps`` steps: t = 0, every ``output_every`` steps and the last step
    (:func:`dolfmb.simulate.simulate`)."""
    return 1 + -(-steps // output_every)


def summary(scene: Scene) -> str:
    """One line: the unknowns and the estimated step time and stepping time of ``scene`` (``dolfmb info``
    prints the memory estimate on the line before)."""
    seconds, record, system, n_bodies, unknowns = step_time(scene)
    most_bodies, most_unknowns = FITTED_RANGE[system]
    beyond = [f"{n_bodies} bodies > {most_bodies}"] if n_bodies > most_bodies else []
    beyond += [f"{unknowns} unknowns > {most_unknowns}"] if unknowns > most_unknowns else []
    where = f"; extrapolated beyond the fitted runs: {', '.join(beyond)}" if beyond else ""
    head = (f"{unknowns} unknowns in the linear system; estimated {1e3 * seconds:.3g} ms per step and "
            f"{1e3 * record:.2g} ms per record ({system} system, {n_bodies} {'body' if n_bodies == 1 else 'bodies'}; "
            f'the model of dolfmb.estimate, fitted on 2 cores: README "Progress and cost estimates"{where})')
    if scene.solver.kind == "static":
        return head + "; a static solve has no steps"
    steps = int(round(scene.solver.t_end / scene.solver.dt))
    records = record_count(steps, scene.solver.output_every)
    return (head + f" x {steps} steps and {records} records = ~{_duration(steps * seconds + records * record)} "
            "of stepping, plus the build")


def _duration(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.2g} s"
    if seconds < 7200:
        return f"{seconds / 60:.2g} min"
    return f"{seconds / 3600:.3g} h"
