"""Scenes that are valid data but that the solver cannot treat: clear errors, before any work."""

from __future__ import annotations

import subprocess
import sys

import pytest

from dolfmb.scene import Base, FlexibleBody, Joint, Model, Scene, SceneError, Solver
from dolfmb.simulate import simulate


def bar(name: str, degree: int = 2) -> FlexibleBody:
    return FlexibleBody(name=name, length=1.0, cells=2, degree=degree, rho=2700.0, E=7e10, G=2.7e10,
                        A=1e-4, Iy=1e-9, Iz=1e-9)


@pytest.mark.parametrize("scene, message", [
    (Scene(name="x", base=Base(kind="clamped"), bodies=[bar("a", 2), bar("b", 3)], hinges=[Joint(kind="revolute")]),
     "bodies[1].degree = 3: all flexible bodies must share one element degree for now (the first has 2)"),
    (Scene(name="x", model=Model(rotatory_inertia=False), solver=Solver(method="midpoint"),
           base=Base(kind="clamped"), bodies=[bar("a")]),
     "model.rotatory_inertia = False: with solver.method = 'midpoint' the section rotations become algebraic "
     "unknowns, which the midpoint rule does not control; use solver.method = 'alpha' with solver.rho_inf < 1"),
])
def test_unrunnable_scene_is_a_scene_error(scene, message, tmp_path):
    out = tmp_path / "r.npz"
    with pytest.raises(SceneError) as e:
        simulate(scene, out, progress=False)
    assert str(e.value) == message
    assert not out.exists()


def test_cli_reports_unrunnable_scene_in_one_line(tmp_path):
    scene = tmp_path / "s.toml"
    scene.write_text(
        'name = "x"\n[model]\nrotatory_inertia = false\n[solver]\nmethod = "midpoint"\n[base]\nkind = "clamped"\n'
        '[[bodies]]\nkind = "flexible"\nlength = 1.0\ncells = 2\nrho = 2700.0\nE = 7e10\nG = 2.7e10\nA = 1e-4\n'
        'Iy = 1e-9\nIz = 1e-9\n')
    p = subprocess.run([sys.executable, "-m", "dolfmb", "run", str(scene), "-o", str(tmp_path / "o.npz")],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 2, p.stderr
    assert p.stderr.strip().splitlines() == [
        "dolfmb: error: model.rotatory_inertia = False: with solver.method = 'midpoint' the section rotations "
        "become algebraic unknowns, which the midpoint rule does not control; use solver.method = 'alpha' with "
        "solver.rho_inf < 1"]


def test_solver_failure_stops_with_one_line_error_and_keeps_results(tmp_path):
    """A torque that turns NaN at t = 0.05 s: SolverError naming the time, NPZ kept up to then."""
    import numpy as np

    from dolfmb.integrate import SolverError

    def broken(t, state):
        return float("nan") if t > 0.05 else 0.1

    joint = Joint(kind="revolute", axes=((0, 0, 1),), torques=(broken,))
    scene = Scene(name="nan", solver=Solver(t_end=0.2, dt=1e-2), base=Base(kind="revolute", joint=joint),
                  bodies=[bar("a")])
    out = tmp_path / "r.npz"
    with pytest.raises(SolverError) as e:
        simulate(scene, out, progress=False)
    assert "\n" not in str(e.value) and str(e.value).startswith("step at t = 0.05 s failed")
    kept = np.load(out)
    assert np.allclose(kept["t"], [0.0, 0.01, 0.02, 0.03, 0.04, 0.05])
    assert np.all(np.isfinite(kept["joint_angles"]))
