"""Static equilibrium (issue 10, item 3): ``solver.kind = "static"``, ``solver.initial_state = "static"``,
``dolfmb static``.

References, none of them from dolfmb's code:

* a cantilever under uniform loads: the Timoshenko solution in closed form,
  tip deflection q L^4/(8 EI) + q L^2/(2 k G A), tip rotation q L^3/(6 EI),
  tip twist m L^2/(2 G J). Quartic and cubic: two P4 cells hold it exactly,
  so dolfmb must give it to round-off (measured 1e-15 relative).
* a planar arm of two Timoshenko links on sprung revolute hinges, with constant
  hinge torques, under gravity, against the static equilibrium of the planar
  chain of ``tests/reference/planar_chain.py`` (exact rotations of the tip
  frames; K e + k (theta - ref) - Q_g(q) - tau = 0 solved by scipy's hybrid
  Powell method to a residual of 1e-12). Gravity loads every link uniformly
  in its own axes, so each link's deflection is again quartic and two P4
  cells per link are exact in both codes: measured 1.5e-15 rad and 5.6e-15
  in the tip rotation (with P3 cells the shear's reduced quadrature of dolfmb
  differs from the oracle's exact one: 1.2e-8 rad at 4 cells, 1.9e-10 at 8).
  The paper's tip frames are 9.3e-3 rad and 0.16 rad (tip rotation) off: the
  forearm's weight acts through the elbow's rotation of 0.6 rad.
* the same arm linearised about its equilibrium: the in-plane natural
  frequencies of the oracle's linearisation there (gravity's geometric
  stiffness included); dolfmb's reduced shear quadrature leaves 2.4e-9,
  5.0e-8 and 3.2e-7 in the first three.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import root

import dolfmb  # noqa: F401  (loads the wheel's PETSc before dolfinx)
from dolfmb.integrate import SolverError
from dolfmb.scene import (Base, DistributedLoad, FlexibleBody, Joint, Model, Scene, SceneError, Solver,
                          scene_from_dict, scene_to_dict)
from dolfmb.simulate import simulate

from tests.reference import planar_chain
from tests.test_fuzz_scenes import dumps  # TOML text of a scene dict

ROOT = Path(__file__).resolve().parents[1]
SECTION = dict(rho=2.0, A=1.0, E=2000.0, G=1000.0, Iy=0.01, Iz=0.01, J=0.02, ky=1.0, kz=1.0)
EI, KGA, GJ, MU = 20.0, 1000.0, 20.0, 2.0  # N m^2, N, N m^2, kg/m of SECTION
GRAVITY = 9.81  # m/s^2
LENGTHS = (1.0, 0.8)  # m
STIFFNESS, NEUTRAL, TORQUES = (40.0, 15.0), (0.2, -0.3), (3.0, -1.0)  # N m/rad, rad, N m


def arm(frames: str = "exact", **solver) -> Scene:
    """The sprung planar arm: base and elbow about z, in the plane of gravity (-y), straight at zero angles."""
    bodies = [FlexibleBody(name=f"link{k + 1}", length=length, cells=2, degree=4, **SECTION)
              for k, length in enumerate(LENGTHS)]
    joints = [Joint(kind="revolute", axes=((0, 0, 1),), torques=(TORQUES[k],), stiffness=(STIFFNESS[k],),
                    neutral_angles=(NEUTRAL[k],)) for k in range(2)]
    return Scene(name="sprung arm", model=Model(gravity=(0.0, -GRAVITY, 0.0), tip_frames=frames),
                 base=Base(kind="revolute", joint=joints[0]), bodies=bodies, hinges=joints[1:],
                 solver=Solver(**{"t_end": 0.01, "dt": 1e-3, "kind": "static", **solver}))


def pendulum(stiffness: float | None = 3.0, **solver) -> Scene:
    """One flexible link on a revolute base about z, gravity -y; a soft spring lets it sag by 1.16 rad."""
    joint = Joint(kind="revolute", axes=((0, 0, 1),), stiffness=None if stiffness is None else (stiffness,))
    return Scene(name="sprung pendulum", model=Model(gravity=(0.0, -GRAVITY, 0.0)),
                 base=Base(kind="revolute", joint=joint),
                 bodies=[FlexibleBody(name="link", length=1.0, cells=2, degree=4, **SECTION)],
                 solver=Solver(**{"t_end": 0.01, "dt": 1e-3, "kind": "static", **solver}))


def oracle(lengths, stiffness, neutral, torques) -> tuple[planar_chain.Chain, np.ndarray]:
    """The planar chain's static equilibrium: K e + k (theta - ref) - Q_g(q) - tau = 0."""
    links = [planar_chain.Link(length=length, mu=MU, J=0.02, EI=EI, kGA=KGA, cells=2, degree=4)
             for length in lengths]
    chain = planar_chain.Chain(links, gravity=(0.0, -GRAVITY), torques=list(torques),
                               hinge_stiffness=list(stiffness), hinge_reference=list(neutral))
    K = planar_chain.stiffness_matrix(chain)
    n = len(lengths)

    def residual(q):
        f = K @ q - planar_chain.gravity_forces(chain, q)
        f[:n] += np.asarray(stiffness) * (q[:n] - np.asarray(neutral)) - np.asarray(torques)
        return f

    solution = root(residual, np.zeros(chain.ndof), method="hybr", options={"xtol": 1e-15})
    assert np.abs(residual(solution.x)).max() < 1e-10
    return chain, solution.x


def test_cantilever_under_uniform_loads_is_the_exact_timoshenko_solution():
    """Gravity (-y), a distributed force (+z) and a distributed torque (about x) on a clamped beam: tip
    deflections, rotations and twist in closed form (P4 holds them: round-off)."""
    qz, mx = 5.0, 2.0  # N/m, N m/m
    scene = Scene(model=Model(gravity=(0.0, -GRAVITY, 0.0)), base=Base(kind="clamped"),
                  bodies=[FlexibleBody(name="beam", length=1.0, cells=2, degree=4, **SECTION)],
                  loads=[DistributedLoad(body="beam", force=(0.0, 0.0, qz), torque=(mx, 0.0, 0.0))],
                  solver=Solver(kind="static", t_end=0.01, dt=1e-3))
    r = simulate(scene, progress=False)
    qy, L = -MU * GRAVITY, 1.0
    assert r["t"].tolist() == [0.0]
    u, psi = r["tip_u"][0, 0], r["tip_psi"][0, 0]
    exact = {"u_y": qy * L**4 / (8 * EI) + qy * L**2 / (2 * KGA), "u_z": qz * L**4 / (8 * EI) + qz * L**2 / (2 * KGA),
             "psi_x": mx * L**2 / (2 * GJ), "psi_y": -qz * L**3 / (6 * EI), "psi_z": qy * L**3 / (6 * EI)}
    got = {"u_y": u[1], "u_z": u[2], "psi_x": psi[0], "psi_y": psi[1], "psi_z": psi[2]}
    for name, value in exact.items():
        assert got[name] == pytest.approx(value, rel=1e-12, abs=1e-14), name
    assert int(r["static_increments"]) == 1 and float(r["static_residual"]) < 1e-10


@pytest.mark.parametrize("load_steps", [1, 4])
def test_planar_arm_equilibrium_equals_the_independent_chain(load_steps):
    """Hinge angles and tip deflections and rotations of the sprung arm to 1e-12 (both exact: round-off),
    in one load increment or four; the paper's tip frames are far off (first-order frames)."""
    chain, q = oracle(LENGTHS, STIFFNESS, NEUTRAL, TORQUES)
    v, psi, _ = planar_chain.tip_state(chain, q)
    r = simulate(arm(load_steps=load_steps), progress=False)
    assert int(r["static_increments"]) == load_steps
    assert np.abs(r["joint_angles"][0] - q[:2]).max() < 1e-12
    assert np.abs(r["tip_u"][0, :, 1] - v).max() < 1e-12
    assert np.abs(r["tip_psi"][0, :, 2] - psi).max() < 1e-12
    assert np.abs(r["tip_u"][0, :, [0, 2]]).max() < 1e-14  # in the plane, no axial field
    if load_steps == 1:
        paper = simulate(arm("paper"), progress=False)
        assert np.abs(paper["joint_angles"][0] - q[:2]).max() > 1e-3


def test_linear_model_about_the_static_equilibrium():
    """``initial_state = "static"`` linearises about the loaded equilibrium: no hold forces, and the
    in-plane frequencies of the oracle's linearisation there (gravity's geometric stiffness); about the
    straight arm (``given``) they are 13 % and more off and the hinges need holding."""
    from dolfmb import statespace

    chain, q = oracle(LENGTHS, STIFFNESS, NEUTRAL, TORQUES)
    reference = planar_chain.frequencies(chain, q, 3)
    for initial_state, close in (("static", True), ("given", False)):
        model = statespace.linearize(arm(kind="dynamic", initial_state=initial_state))
        frequency = np.sort(statespace.modes(model, count=8, solver="dense").frequency)
        nearest = np.array([frequency[np.abs(frequency - f).argmin()] for f in reference])
        error = np.abs(nearest / reference - 1.0)
        hold = max(abs(v) for v in model.hold_forces.values())
        if close:
            assert error.max() < 1e-6 and hold < 1e-10, (error, hold)
        else:
            assert error[0] > 0.1 and hold > 1.0, (error, hold)


@pytest.mark.filterwarnings("ignore::dolfmb.simulate.AccuracyWarning")  # the swinging runs at this coarse dt
@pytest.mark.parametrize("frames, method, pendulum_scene", [("exact", "alpha", False), ("exact", "midpoint", False),
                                                             ("paper", "alpha", True), ("paper", "midpoint", True)])
def test_run_started_at_the_static_equilibrium_stays_at_rest(frames, method, pendulum_scene):
    """0.1 s of dynamics from ``initial_state = "static"`` keeps every angle and tip displacement to 1e-10
    (measured 2e-15): on the body-local system (the arm, exact frames) and on the whole-chain one (the
    pendulum); started from the scene's straight state (``given``) the same scene swings by > 1e-2."""
    def scene(initial_state):
        solver = dict(kind="dynamic", t_end=0.1, dt=2e-3, method=method, initial_state=initial_state)
        return pendulum(**solver) if pendulum_scene else arm(frames, **solver)

    r = simulate(scene("static"), progress=False)
    assert int(r["static_increments"]) == 1
    assert np.abs(r["joint_angles"] - r["joint_angles"][0]).max() < 1e-10
    assert np.abs(r["tip_u"] - r["tip_u"][0]).max() < 1e-10
    assert np.abs(r["joint_rates"]).max() < 1e-10
    if method == "alpha":
        moving = simulate(scene("given"), progress=False)
        assert np.abs(moving["joint_angles"] - moving["joint_angles"][0]).max() > 1e-2


def test_load_stepping_cuts_back_and_finds_the_same_equilibrium():
    """A Newton of at most 3 iterations cannot take the soft pendulum's 1.16 rad sag in one increment: the
    increments are cut back and the equilibrium is the oracle's (round-off); 2 iterations are too few at any
    increment (the scaled update test needs more): a one-line error with the load fraction reached."""
    chain, q = oracle((1.0,), (3.0,), (0.0,), (0.0,))
    r = simulate(pendulum(max_newton=3), progress=False)
    assert int(r["static_cutbacks"]) > 0
    assert abs(r["joint_angles"][0, 0] - q[0]) < 1e-12
    assert abs(r["tip_u"][0, 0, 1] - planar_chain.tip_state(chain, q)[0][0]) < 1e-12
    with pytest.raises(SolverError, match=r"static solve did not converge: the equilibrium was found up to .* of "
                                          r"the loads \(load fraction\).*raise solver\.load_steps = 1"):
        simulate(pendulum(max_newton=2), progress=False)


def test_spherical_joint_hangs_with_unit_euler_parameters():
    """A link on a spherical base started 1.2 rad from the vertical hangs straight down: Euler parameters
    (cos(-pi/4), 0, 0, sin(-pi/4)) (a quarter turn about z) with unit norm, no deflection."""
    scene = Scene(model=Model(gravity=(0.0, -GRAVITY, 0.0)),
                  base=Base(kind="spherical", joint=Joint(kind="spherical", rotation=(0.0, 0.0, -1.2))),
                  bodies=[FlexibleBody(name="link", length=1.0, cells=2, degree=4, **SECTION)],
                  solver=Solver(kind="static", t_end=0.01, dt=1e-3))
    r = simulate(scene, progress=False)
    quaternion = r["joint_angles"][0]
    half = math.sqrt(0.5)
    assert np.abs(quaternion - [half, 0.0, 0.0, -half]).max() < 1e-12
    assert np.abs(r["tip_u"][0]).max() < 1e-12


def test_a_mechanism_is_a_clear_error():
    """A hinge torque on an unsprung hinge without gravity has no equilibrium: the singular stiffness is
    reported with the joint that nothing holds, before any load increment."""
    scene = pendulum(None)
    scene.model.gravity = (0.0, 0.0, 0.0)
    scene.base.joint.torques = (1.0,)
    with pytest.raises(SolverError, match=r"static solve: the stiffness at the initial state is singular .* joints "
                                          r"without a spring: base\.joint \(revolute\)"):
        simulate(scene, progress=False)


@pytest.mark.parametrize("change, path", [
    (lambda d: d["solver"].update(kind="statics"), "solver.kind"),
    (lambda d: d["solver"].update(initial_state="equilibrium"), "solver.initial_state"),
    (lambda d: d["solver"].update(load_steps=0), "solver.load_steps"),
    (lambda d: d["hinges"][0].update(rates=[0.1]), "hinges[0].rates"),
    (lambda d: d["bodies"][1].update(initial_velocity=[0.0, 0.01, 0.0, 0.0, 0.0]), "bodies[1].initial_velocity"),
    (lambda d: d.update(base={"kind": "free"}), "base.kind"),
])
def test_bad_static_input_names_the_field(change, path):
    d = scene_to_dict(arm())
    change(d)
    with pytest.raises(SceneError) as info:
        scene_from_dict(d)
    assert info.value.path == path
    assert "\n" not in str(info.value)


def _cli(*args: str, mpi: int = 0) -> subprocess.CompletedProcess:
    command = [sys.executable, "-m", "dolfmb.cli", *args]
    if mpi:
        mpirun = Path(sys.executable).with_name("mpirun")
        if not mpirun.exists():
            pytest.skip("no mpirun next to the Python interpreter (the MPICH wheel provides one)")
        command = [str(mpirun), "-n", str(mpi), *command]
    return subprocess.run(command, capture_output=True, text=True, timeout=600, cwd=ROOT)


def _serial_and_mpirun(command: str, scene: Path, tmp_path: Path, *args: str) -> dict:
    """``dolfmb COMMAND SCENE -o OUT ARGS`` serially and under ``mpirun -n 2`` (each must succeed): the two
    results files, by number of ranks (0: serial)."""
    runs = {}
    for ranks in (0, 2):
        out = tmp_path / f"{command}{ranks}.npz"
        done = _cli(command, str(scene), "-o", str(out), *args, mpi=ranks)
        assert done.returncode == 0, done.stderr
        runs[ranks] = np.load(out)
    return runs


@pytest.mark.mpi
def test_dolfmb_static_command_serial_and_under_mpirun(tmp_path):
    """``dolfmb static`` writes the equilibrium as a results file of one time and prints its summary;
    ``mpirun -n 2`` gives the serial channels to 1e-12 (measured 6e-17)."""
    import tomllib

    scene_file = tmp_path / "arm.toml"
    d = scene_to_dict(arm(kind="dynamic"))
    scene_file.write_text(dumps(d))
    assert tomllib.loads(scene_file.read_text())["solver"]["kind"] == "dynamic"
    runs = {}
    for ranks in (0, 2):
        out = tmp_path / f"static{ranks}.npz"
        done = _cli("static", str(scene_file), "-o", str(out), mpi=ranks)
        assert done.returncode == 0, done.stderr
        assert "static equilibrium in 1 load increment, " in done.stdout
        runs[ranks] = np.load(out)
    chain, q = oracle(LENGTHS, STIFFNESS, NEUTRAL, TORQUES)
    assert np.abs(runs[0]["joint_angles"][0] - q[:2]).max() < 1e-12
    for key in ("joint_angles", "tip_u", "tip_psi", "centreline"):
        assert np.abs(runs[2][key] - runs[0][key]).max() < 1e-12, key



def test_dolfmb_static_failure_is_one_line_and_says_nothing_was_recorded(tmp_path):
    """A static solve that fails (a mechanism) exits with code 3 and one line on stderr; the output holds
    only the incomplete marker, and the message says so instead of pointing at results."""
    scene = pendulum(None)
    scene.model.gravity = (0.0, 0.0, 0.0)
    scene.base.joint.torques = (1.0,)
    scene_file = tmp_path / "mechanism.toml"
    scene_file.write_text(dumps(scene_to_dict(scene.validate())))  # validate: the torque becomes a law
    out = tmp_path / "mechanism.npz"
    done = _cli("static", str(scene_file), "-o", str(out))
    assert done.returncode == 3, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("dolfmb: error: static solve: the stiffness")
    assert f"nothing was recorded: {out} holds the incomplete marker" in lines[0]
    with np.load(out) as data:
        assert not bool(data["complete"]) and "t" not in data.files
