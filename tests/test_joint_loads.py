"""Joint loads (issue 12, item 1, second half): ``joint_force``, ``joint_moment`` (N, 3), the wrench each
joint transmits into the subtree outboard of it, at the joint, in the outboard body's axes, and
``joint_torque`` (joint speeds), its moment about the joint axes - from the Newton-Euler balance of the
outboard bodies (``BodyOutputs.joint_loads``), evaluated at each step's stage, where the discrete
equations hold, and extrapolated linearly to the records' times (``Recorder.stage``).

References and measured errors:

* a static cantilever with a tip weight under gravity: the clamp's reaction P + q L and moment
  P L + q L^2 / 2, exact (round-off, 1e-12 relative; the fixed joint to the weight carries P);
* the cantilever cut into two segments: the root reaction and the force at the cut, P + q L / 2 (round-off);
* a blade spinning on a hub in its relative equilibrium: the hub's pull equals the closed-form root
  tension of the stretched blade (5.2e-12 relative; tolerance 1e-10);
* a chain of three very stiff bars on revolute hinges about z, y, x driven by hinge torques: the joint
  wrenches of the independent rigid-body reference (Featherstone's RNEA, ``joint_wrenches`` of
  tests/reference/rigid_chain.py) at dolfmb's own angles and rates with the reference's accelerations
  there. Over t in [0.1, 0.3] s (after the sudden constant torque's start-up is damped, rho_inf = 0.5):
  max error 3.9e-4 (dt = 2 ms), 9.7e-5 (1 ms) of the largest wrench component: second order; the test
  asks < 1.5e-4 at 1 ms and a ratio > 3;
* a two-link flexible arm with hinge springs and dampers and smooth loads: ``joint_torque`` equals the
  applied torque + spring + damper torques of the joint's own coordinates, exactly at the stages
  (the joint's row); at the records the extrapolation's error, second order after the start (t >= 0.05 s:
  5.2e-5, 1.1e-5 N m (alpha), 6.6e-5, 1.5e-5 N m (midpoint) of 0.45 N m for dt = 2, 1 ms); the test
  asks a ratio > 3 and the error at 1 ms < 5e-5 of the torque scale, both methods;
* ``mpirun -n 2`` equals serial (1e-10 relative); a resumed run equals the uninterrupted one (1e-12).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import dolfmb  # noqa: F401  (loads the wheel's PETSc before dolfinx)
import dolfmb.simulate as simulate_module
from dolfmb import cli
from dolfmb.expressions import parse_expression
from dolfmb.scene import DistributedLoad, FlexibleBody, Joint, RigidBody, Scene, SceneError, Solver, TimeLaw
from dolfmb.scene import Base, Model, scene_from_dict, scene_to_dict
from dolfmb.simulate import simulate
from tests import scenes
from tests.reference import rigid_chain as rc
from tests.test_internal_loads import GRAVITY, SECTION, SPIN, spinning_blade
from tests.test_restart import InterruptedIntegrator, hub_toml
from tests.test_statics import _serial_and_mpirun

JOINT_CHANNELS = ("joint_force", "joint_moment", "joint_torque")


def test_static_cantilever_root_reaction_is_the_weight_and_its_moment():
    P, L = 3.0, 1.0
    beam = FlexibleBody(name="beam", length=L, cells=2, degree=4, **SECTION)
    weight = RigidBody(name="weight", mass=P / GRAVITY, inertia=np.diag([1e-6] * 3).tolist())
    scene = Scene(model=Model(gravity=(0.0, -GRAVITY, 0.0)), base=Base(kind="clamped"), bodies=[beam, weight],
                  hinges=[Joint(kind="fixed")], solver=Solver(kind="static", joint_loads=True))
    r = simulate(scene, progress=False)
    q = SECTION["rho"] * SECTION["A"] * GRAVITY
    force, moment = r["joint_force"][0], r["joint_moment"][0]
    total, arm = P + q * L, P * L + q * L**2 / 2
    assert np.allclose(force[0], [0.0, total, 0.0], rtol=0, atol=1e-12 * total)  # the clamp holds the weight up
    assert np.allclose(moment[0], [0.0, 0.0, arm], rtol=0, atol=1e-12 * arm)
    assert abs(np.linalg.norm(force[1]) - P) < 1e-12 * P  # the weight's joint carries its weight ...
    assert np.linalg.norm(moment[1]) < 1e-12 * P  # ... at its centre of mass, O: no moment
    assert r["tip_u"][0, 0, 1] < -0.01 and abs(force[1, 0]) > 0.1  # it bends: the tip frame turned
    assert r["joint_torque"].shape == (1, 0)  # no joint speeds: clamped base, fixed joint


def test_segmented_cantilever_joint_loads_at_the_root_and_at_the_cut():
    """The cantilever with its tip weight cut into two segments (exact frames at the cut, large sag): the
    body's row is its first segment's, the root reaction P + q L exactly; the cut carries the outboard
    half's weight P + q L / 2 (force balance: exact whatever the deflection; its moment is smaller than
    the linear P L/2 + q L^2/8 because the sagging half's arms shorten)."""
    P, L = 3.0, 1.0
    beam = FlexibleBody(name="beam", length=L, cells=4, degree=4, segments=2, **SECTION)
    weight = RigidBody(name="weight", mass=P / GRAVITY, inertia=np.diag([1e-6] * 3).tolist())
    scene = Scene(model=Model(gravity=(0.0, -GRAVITY, 0.0)), base=Base(kind="clamped"), bodies=[beam, weight],
                  hinges=[Joint(kind="fixed")], solver=Solver(kind="static", joint_loads=True))
    r = simulate(scene, progress=False)
    q = SECTION["rho"] * SECTION["A"] * GRAVITY
    assert r["joint_force"].shape == (1, 2, 3) and r["segment_joint_force"].shape == (1, 3, 3)
    assert np.allclose(r["joint_force"][0, 0], [0.0, P + q * L, 0.0], rtol=0, atol=1e-12 * (P + q * L))
    cut = r["segment_joint_force"][0, 1]
    assert abs(np.linalg.norm(cut) - (P + q * L / 2)) < 1e-12 * (P + q * L / 2)
    assert abs(cut[0]) > 0.1 * np.linalg.norm(cut)  # the cut's axes are turned: it sags
    assert 0.9 < r["segment_joint_moment"][0, 1, 2] / (P * L / 2 + q * L**2 / 8) < 1.0


def test_spinning_blade_root_reaction_is_the_centrifugal_force():
    """The hub holds the stretched blade in: joint_force = -(E A (1 / cos kL - 1), 0, 0), the root tension
    of the closed form in tests/test_internal_loads.py, here from the balance of the blade: measured
    5.2e-12 relative (the section force at the root, from u_x', is off by 1.3e-10: the balance integrates
    the inertia of the FE displacement, which converges faster than its derivative)."""
    r = simulate(spinning_blade(joint_loads=True), progress=False)
    k = SPIN["Omega"] * math.sqrt(SPIN["rho"] / SPIN["E"])
    tension = SPIN["E"] * 1e-3 * (1.0 / math.cos(k * SPIN["L"]) - 1.0)
    force, moment = r["joint_force"][0, 0], r["joint_moment"][0, 0]
    assert abs(force[0] + tension) < 1e-10 * tension, (force, tension)
    assert np.abs(force[1:]).max() < 1e-10 * tension and np.abs(moment).max() < 1e-10 * tension * SPIN["L"]


def _stiff_chain_errors(dt: float) -> float:
    scene = scenes.stiff_chain(dt, 0.3)
    scene.solver = dataclasses.replace(scene.solver, joint_loads=True, output_every=5)
    r = simulate(scene, progress=False)
    bodies = scene.bodies
    model = (list(scenes.RIGID_LENGTHS), [b.rho * b.A for b in bodies], [(b.Jxx, b.Jyy, b.Jzz) for b in bodies],
             np.array(scenes.RIGID_AXES))
    worst = 0.0
    for k in np.flatnonzero(r["t"] >= 0.1):
        theta, rate = r["joint_angles"][k], r["joint_rates"][k]
        torque = np.array([law.value_at(r["t"][k]) for law in scenes.RIGID_TORQUES])
        f = rc.joint_wrenches(*model, theta, rate, rc.forward_dynamics(*model, theta, rate, torque))
        reference = np.concatenate([f[:, 3:], f[:, :3]], axis=1)  # (force, moment)
        ours = np.concatenate([r["joint_force"][k], r["joint_moment"][k]], axis=1)
        worst = max(worst, float(np.abs(ours - reference).max() / np.abs(reference).max()))
    return worst


def test_joint_wrenches_of_a_rigid_chain_match_recursive_newton_euler():
    coarse, fine = _stiff_chain_errors(2e-3), _stiff_chain_errors(1e-3)
    assert fine < 1.5e-4, fine
    assert coarse / fine > 3.0, (coarse, fine)


def driven_arm(dt: float, method: str) -> Scene:
    """Two flexible links, a driven damped base hinge and a driven sprung, damped hinge, smooth loads
    (nothing sudden at t = 0: a step load excites modes no step resolves, whose dampers' torques a
    record then sees between stages)."""
    scene = scenes.loaded_arm(dt, 0.3, method)
    hinge = scene.hinges[0]
    scene.hinges = [dataclasses.replace(hinge, stiffness=(2.0,), neutral_angles=hinge.angles, damping=(0.05,),
                                        torques=(TimeLaw(law="sinusoid", amplitude=0.05, frequency=7.0),))]
    scene.base = dataclasses.replace(scene.base, joint=dataclasses.replace(scene.base.joint, damping=(0.02,)))
    scene.loads = [DistributedLoad(body="l2", force=(0.0, parse_expression("0.3*sin(6*t)*x"),
                                                     parse_expression("0.1*sin(5*t)")),
                                   torque=(parse_expression("0.01*sin(4*t)"), 0.0, 0.0))]
    scene.solver = dataclasses.replace(scene.solver, joint_loads=True)
    return scene


def _torque_error(dt: float, method: str) -> tuple[float, float]:
    scene = driven_arm(dt, method)
    r = simulate(scene, progress=False)
    t, angles, rates = r["t"], r["joint_angles"], r["joint_rates"]
    joints = [scene.base.joint, scene.hinges[0]]
    expected = np.column_stack([
        np.array([j.torques[0].value_at(s) for s in t]) - j.damping[0] * rates[:, k]
        - (j.stiffness[0] * (angles[:, k] - j.neutral_angles[0]) if j.stiffness else 0.0)
        for k, j in enumerate(joints)])
    assert np.isnan(r["joint_torque"][:2]).all() and np.isfinite(r["joint_torque"][2:]).all()
    late = t >= 0.05
    return float(np.abs(r["joint_torque"][late] - expected[late]).max()), float(np.abs(expected).max())


@pytest.mark.parametrize("method", ["alpha", "midpoint"])
def test_hinge_torque_channel_is_the_applied_spring_and_damper_torque(method):
    coarse, _ = _torque_error(2e-3, method)
    fine, scale = _torque_error(1e-3, method)
    print(f"{method}: error {coarse:.2e}, {fine:.2e} N m of {scale:.3f} N m")
    assert fine < 5e-5 * scale, (fine, scale)
    assert coarse / fine > 3.0, (coarse, fine)


def test_joint_loads_must_be_true_or_false():
    d = scene_to_dict(scenes.loaded_arm(1e-3, 0.01))
    d["solver"]["joint_loads"] = "yes"
    with pytest.raises(SceneError, match=r"solver\.joint_loads.*'yes'"):
        scene_from_dict(d)


@pytest.mark.mpi
def test_joint_loads_under_mpirun_equal_serial(tmp_path):
    path = tmp_path / "arm.toml"
    path.write_text(hub_toml(0.05).replace("output_every = 2", "output_every = 2\njoint_loads = true"))
    runs = _serial_and_mpirun("run", path, tmp_path, "--no-progress")
    for key in JOINT_CHANNELS:
        serial, parallel = runs[0][key][1:], runs[2][key][1:]
        assert np.isfinite(serial).all() and np.abs(serial).max() > 1e-3, key
        assert np.abs(parallel - serial).max() <= 1e-10 * np.abs(serial).max(), key


def test_resumed_run_has_the_uninterrupted_joint_loads(tmp_path, monkeypatch):
    text = hub_toml(0.1).replace("output_every = 2", "output_every = 2\njoint_loads = true")
    (tmp_path / "full.toml").write_text(text)
    (tmp_path / "cut.toml").write_text(text)
    assert cli.main(["run", str(tmp_path / "full.toml"), "-o", str(tmp_path / "full.npz"), "--no-progress"]) == 0
    with monkeypatch.context() as patch:
        patch.setattr(simulate_module, "Integrator", InterruptedIntegrator)
        assert cli.main(["run", str(tmp_path / "cut.toml"), "-o", str(tmp_path / "cut.npz"), "--no-progress",
                         "--checkpoint-every", "0.025"]) == cli.EXIT_INTERRUPTED
    assert cli.main(["run", "--resume", str(tmp_path / "cut.npz"), "--no-progress"]) == 0
    full, resumed = np.load(tmp_path / "full.npz"), np.load(tmp_path / "cut.npz")
    for key in JOINT_CHANNELS:
        assert np.isnan(full[key][0]).all() and np.isfinite(full[key][1:]).all(), key
        scale = np.abs(full[key][1:]).max()
        assert np.abs(resumed[key][1:] - full[key][1:]).max() <= 1e-12 * scale, key
