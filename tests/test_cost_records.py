"""The results record their own cost: the ``cost_*`` entries of simulate() and of its NPZ.

Every count is checked against one made independently by the test: an
Integrator subclass counts Newton iterations with a PETSc SNES monitor (one
call per iteration, and one with ``its = 0`` per SNES solve), residual and
Jacobian evaluations in its own overrides of the callbacks, and times the
System construction and each step with its own clocks.
"""

from __future__ import annotations

import dataclasses
import re
import time
from pathlib import Path

import numpy as np
import pytest

import dolfmb.simulate as simulate_module
from dolfmb import cli
from dolfmb.integrate import Integrator, SolverError
from dolfmb.scene import Scene, load_scene
from dolfmb.simulate import simulate
from tests.scenes import SMALL_BAR_TOML, stiff_chain

COST_KEYS = {"cost_build_s", "cost_steps_s", "cost_solve_s", "cost_steps", "cost_newton_iterations",
             "cost_jacobian_refreshes", "cost_residual_evaluations", "cost_step_halvings"}

# one bar on a driven hinge (the scene of test_runnable_errors' solver failure, same forms)
ONE_BAR_TOML = """\
name = "one bar"
[solver]
t_end = 0.05
dt = 5e-3
[base]
kind = "revolute"
rates = [0.5]
torques = [{law = "constant", value = 0.1}]
""" + SMALL_BAR_TOML


class CountingIntegrator(Integrator):
    """The Integrator with the test's own counts and clocks (the last one made is ``latest``)."""

    latest: CountingIntegrator | None = None

    def __init__(self, system):
        self.seen = {"newton_iterations": 0, "snes_solves": 0, "residuals": 0, "jacobians": 0, "passed_updates": 0}
        self.step_seconds = 0.0
        super().__init__(system)
        self.ts.getSNES().setMonitor(self._monitor)
        CountingIntegrator.latest = self

    def _monitor(self, snes, its, fnorm):
        self.seen["newton_iterations" if its > 0 else "snes_solves"] += 1

    def _ifunction(self, ts, t, Y, Ydot, F):
        self.seen["residuals"] += 1
        super()._ifunction(ts, t, Y, Ydot, F)

    def _update_precheck(self, X, Y):
        super()._update_precheck(X, Y)
        self.seen["passed_updates"] += self._converged_by_update

    def _ijacobian(self, ts, t, Y, Ydot, shift, J, P):
        self.seen["jacobians"] += 1
        super()._ijacobian(ts, t, Y, Ydot, shift, J, P)

    def step(self) -> float:
        start = time.perf_counter()
        try:
            return super().step()
        finally:
            self.step_seconds += time.perf_counter() - start


@pytest.fixture
def counted(monkeypatch):
    """simulate() with the CountingIntegrator and the System construction timed; returns the clocks."""
    clocks = {"system_s": 0.0}
    system_class = simulate_module.build_system

    def timed_system(*args, **kwargs):
        start = time.perf_counter()
        try:
            return system_class(*args, **kwargs)
        finally:
            clocks["system_s"] += time.perf_counter() - start

    monkeypatch.setattr(simulate_module, "Integrator", CountingIntegrator)
    monkeypatch.setattr(simulate_module, "build_system", timed_system)
    return clocks


def one_bar(tmp_path: Path) -> Path:
    path = tmp_path / "one_bar.toml"
    path.write_text(ONE_BAR_TOML)
    return path


def assert_counts_match(cost: dict, integrator: CountingIntegrator) -> None:
    assert int(cost["cost_newton_iterations"]) == integrator.seen["newton_iterations"]
    assert int(cost["cost_residual_evaluations"]) == integrator.seen["residuals"]
    assert int(cost["cost_jacobian_refreshes"]) == integrator.seen["jacobians"]


def test_cost_of_a_run_matches_independent_counts_and_clocks(counted, tmp_path):
    dt, t_end = 5e-3, 0.05
    out = tmp_path / "r.npz"
    start = time.perf_counter()
    r = simulate(stiff_chain(dt=dt, t_end=t_end), out, progress=False)
    wall = time.perf_counter() - start
    integrator = CountingIntegrator.latest

    assert COST_KEYS <= set(r)
    assert all(r[key].shape == () for key in COST_KEYS)
    steps = round(t_end / dt)
    assert r["cost_steps"].dtype.kind == "i" and int(r["cost_steps"]) == steps
    assert_counts_match(r, integrator)
    newton, residuals = int(r["cost_newton_iterations"]), int(r["cost_residual_evaluations"])
    assert newton >= steps  # at least one iteration per step
    # generalized-alpha starts with extra SNES solves in its first step: the count must include them
    assert integrator.seen["snes_solves"] > steps
    # each SNES solve evaluates the residual once before its first iteration and once after each
    # update, but not after one that passed the scaled update test (Integrator._update_precheck), and
    # once more per tip correction (dolfmb.integrate.TIP_CORRECTION_RATIO)
    assert residuals == (newton + integrator.seen["snes_solves"] - integrator.seen["passed_updates"]
                         + integrator.tip_corrections)
    assert 1 <= int(r["cost_jacobian_refreshes"]) <= newton

    build, loop, solve = (float(r[k]) for k in ("cost_build_s", "cost_steps_s", "cost_solve_s"))
    assert build >= counted["system_s"] > 0.0  # the build contains the System construction
    assert loop >= solve >= integrator.step_seconds > 0.0  # the loop contains the steps
    assert build + loop <= wall

    kept = np.load(out)
    for key in COST_KEYS:
        assert kept[key].shape == () and kept[key] == r[key], key


def test_failed_run_records_its_cost(counted, tmp_path):
    """One Newton iteration cannot converge: the first step fails twice (the retry with fresh
    Jacobians included) and the NPZ written on the way out holds what both attempts cost."""
    scene: Scene = load_scene(one_bar(tmp_path))
    scene.solver = dataclasses.replace(scene.solver, max_newton=1)
    out = tmp_path / "failed.npz"
    with pytest.raises(SolverError, match="Newton did not converge"):
        simulate(scene, out, progress=False)
    integrator = CountingIntegrator.latest
    kept = np.load(out)
    assert COST_KEYS <= set(kept.files)
    assert int(kept["cost_steps"]) == 0
    assert_counts_match(kept, integrator)
    assert int(kept["cost_newton_iterations"]) >= 2 and integrator.seen["snes_solves"] >= 2  # both attempts
    assert int(kept["cost_jacobian_refreshes"]) >= 2  # the first iteration of each attempt
    assert float(kept["cost_solve_s"]) == 0.0  # no step completed
    assert float(kept["cost_build_s"]) >= counted["system_s"] > 0.0
    assert float(kept["cost_steps_s"]) >= integrator.step_seconds > 0.0


NUMBER = r"(\d+\.\d\d)"
COST_LINE = re.compile(rf"dolfmb: cost: build {NUMBER} s, (\d+) steps in {NUMBER} s \({NUMBER} ms/step, "
                       rf"{NUMBER} s in the solver\), (\d+\.\d) Newton its/step, (\d+) Jacobian refreshes, "
                       r"(\d+) residual evaluations")


def test_run_prints_the_cost_in_one_line(tmp_path, capsys):
    out = tmp_path / "r.npz"
    assert cli.main(["run", str(one_bar(tmp_path)), "-o", str(out), "--no-progress"]) == 0
    lines = capsys.readouterr().out.splitlines()
    cost_lines = [line for line in lines if line.startswith("dolfmb: cost:")]
    assert len(cost_lines) == 1, lines
    match = COST_LINE.fullmatch(cost_lines[0])
    assert match, cost_lines[0]
    build, steps, loop, per_step, solve, newton, jacobians, residuals = match.groups()
    kept = np.load(out)
    assert int(steps) == int(kept["cost_steps"]) == 10
    assert int(jacobians) == int(kept["cost_jacobian_refreshes"])
    assert int(residuals) == int(kept["cost_residual_evaluations"])
    assert float(newton) == pytest.approx(int(kept["cost_newton_iterations"]) / 10, abs=0.05)
    for printed, value in ((build, kept["cost_build_s"]), (loop, kept["cost_steps_s"]),
                           (solve, kept["cost_solve_s"]), (per_step, 1e3 * kept["cost_steps_s"] / 10)):
        assert float(printed) == pytest.approx(float(value), abs=0.0051)  # two decimals
