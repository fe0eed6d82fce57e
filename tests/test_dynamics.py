"""Dynamics of whole chains: invariants, energy balance, the rigid limit, MPI.

Step sizes and tolerances come from convergence studies run on this stack
(2 cores, DOLFINx 0.11), recorded next to each test. Scenes are in
:mod:`tests.scenes`.

Free-floating chain (3 bars, E = 1e9 Pa, 2 cells P2, spherical + universal
hinges, 1 s), implicit midpoint in conservative form:

    dt      |P - P0|   |H - H0|   max|E - E0|   rate
    4e-3    3.8e-11    7.9e-11    4.66e-7
    2e-3    7.8e-11    1.6e-10    1.20e-7       1.95
    1e-3    5.3e-11    1.1e-10    3.00e-8       2.01

(exact tip frames, the default; the paper's frames gave 4.77e-7, 1.20e-7,
3.27e-8 J. |P0| = 0.45 N s, |H0| = 0.76 N m s, E0 = 0.37 J; the momentum
drift is the accumulated Newton tolerance.) Generalized-alpha on the same
scene: see test_free_chain_alpha_invariants_converge_and_leak_only_through_the_numerical_damping.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dolfmb.simulate import simulate

from tests.helpers import serial_and_parallel
from tests.reference.rigid_chain import simulate_chain
from tests.scenes import (RIGID_AXES, RIGID_LENGTHS, RIGID_RATE0, RIGID_THETA0, RIGID_TORQUES, free_chain,
                     hub_with_appendage, loaded_arm, stiff_chain)

ROOT = Path(__file__).resolve().parents[1]


def invariant_errors(r):
    P, H, E = r["linear_momentum"], r["angular_momentum"], r["kinetic"] + r["strain"]
    return (np.abs(P - P[0]).max() / np.abs(P[0]).max(), np.abs(H - H[0]).max() / np.abs(H[0]).max(),
            np.abs(E - E[0]).max() / E[0])


def midpoint_study(dts: tuple[float, ...]) -> None:
    """The free chain under the midpoint rule at each dt (the module docstring's table): momenta to the
    solver tolerance, energy error of order two between successive dt."""
    errors = []
    for dt in dts:
        scene = free_chain(dt, 1.0, "midpoint", E=1e9)
        scene.solver.newton_tol = 0.0
        r = simulate(scene, None, progress=False)
        dP, dH, dE = invariant_errors(r)
        assert dP < 1e-9 and dH < 1e-9, (dt, dP, dH)  # solver tolerance (rtol 1e-10), accumulated
        errors.append(dE)
    rates = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all(np.abs(rates - 2.0) < 0.2), (errors, rates)


# -m slow (~2 min): the default suite runs the same study on a free-floating tree (tests/test_trees.py)
@pytest.mark.slow
def test_free_chain_midpoint_conserves_momenta_and_energy_converges_at_order_two():
    """The momenta to the solver tolerance: Newton stops on its residual tests alone here (snes_rtol
    1e-10; newton_tol = 0), so their drift is that tolerance accumulated. The first two rows of the
    table (rate 1.95); the third is in the slow study below (it doubles the run time)."""
    midpoint_study((4e-3, 2e-3))


@pytest.mark.slow
def test_free_chain_midpoint_order_two_down_to_a_millisecond():
    midpoint_study((4e-3, 2e-3, 1e-3))


def alpha_free_chain(dt: float, rho_inf: float, t_end: float = 1.0):
    scene = free_chain(dt, t_end, "alpha", E=1e9)
    scene.solver.rho_inf = rho_inf
    return scene


def test_free_chain_alpha_invariants_converge_and_leak_only_through_the_numerical_damping():
    """Generalized-alpha on the free chain: without numerical damping (rho_inf = 1, 1 s) P, H and E
    converge at second order; the damping of the unresolved elastic modes (rho_inf = 0.8, the scene's)
    leaks at first order on top. Measured (exact tip frames), relative errors of (P, H, E):
    rho_inf = 1: 4e-3 s (1.4e-6, 1.4e-6, 2.5e-6) -> 2e-3 s (3.1e-7, 3.2e-7, 5.9e-7), ratios 4.15-4.39
    (over 0.3 s the same as with the paper's frames to 5 %; over 0.5 s the ratios are 3.64-4.34, not
    yet asymptotic: hence 1 s); rho_inf = 0.8 over 1 s: 4e-3 s (7.1e-5, 8.4e-5, 1.3e-4), 2e-3 s
    (3.9e-5, 4.6e-5, 7.0e-5), 1e-3 s (2.0e-5, 2.3e-5, 3.5e-5), 5e-4 s (9.0e-6, 1.1e-5, 1.6e-5)
    (the paper's frames leak 5-7 times less: 1.3e-5 at 4e-3 s). The leak is reached within the first
    0.5 s, which the damped runs cover: 4e-3 s (7.13e-5, 8.37e-5, 1.34e-4), 2e-3 s (3.94e-5, 4.61e-5,
    7.04e-5), the 1 s values to two digits, ratios 1.81-1.91. Asserted: undamped errors below 5e-6 and
    falling by 4 +- 0.6 per halving; damped ones below 2e-4 and falling by at least 1.6."""
    undamped = np.array([invariant_errors(simulate(alpha_free_chain(dt, 1.0), None, progress=False))
                         for dt in (4e-3, 2e-3)])
    assert np.all(undamped < 5e-6), undamped
    assert np.all(np.abs(undamped[0] / undamped[1] - 4.0) < 0.6), undamped
    damped = np.array([invariant_errors(simulate(alpha_free_chain(dt, 0.8, t_end=0.5), None, progress=False))
                       for dt in (4e-3, 2e-3)])
    assert np.all(damped < 2e-4), damped
    assert np.all(damped[0] / damped[1] > 1.6), damped


def long_run_errors(t_end: float) -> dict:
    """Generalized-alpha on the free chain at dt = 2e-3 to t_end: per invariant, (max relative error over
    the run, over the first second)."""
    r = simulate(free_chain(2e-3, t_end, "alpha", E=1e9), None, progress=False)
    assert len(r["t"]) == round(t_end / 2e-3) + 1
    P, H, E = r["linear_momentum"], r["angular_momentum"], r["kinetic"] + r["strain"]
    first = slice(0, 501)
    out = {}
    for name, x in (("P", P), ("H", H), ("E", E)):
        err = np.abs(x - x[0]).reshape(len(x), -1).max(axis=1) / np.abs(x[0]).max()
        out[name] = (err.max(), err[first].max())
    return out


@pytest.mark.slow
def test_free_chain_long_run_stays_bounded():
    """10^4 generalized-alpha steps (20 s): the invariants' errors stay at their first-second size,
    below 3 times it and 1e-4. (The paper's tip frames, on the whole-chain forms, measured P 1.0e-5,
    H 2.3e-5, E 9.5e-6 over 20 s against 1.0e-5, 1.2e-5, 9.5e-6 over the first second. With exact
    tip frames the run passes too but takes ~8 min on the body-local system, whose lagged Newton
    contracts poorly on this soft chain (README, "Known limitations"): hence -m slow; the default
    suite runs 2 s below.) The midpoint rule is not used here: on this scene its energy grows after
    ~2 s and Newton fails at t = 3.5 s, the known nonlinear instability of the midpoint rule with
    unresolved stiff modes, here the shear modes near 6e4 rad/s; see README, "Time integration".
    """
    for name, (whole, first) in long_run_errors(20.0).items():
        assert whole < 3 * first, name
        assert whole < 1e-4, name


@pytest.mark.slow
def test_free_chain_two_second_run_stays_bounded():
    """The long run's check over 2 s (10^3 steps, ~2 min on 2 busy cores; -m slow: the default suite
    keeps the alpha invariants' convergence over 1 s above): measured (exact tip frames) P 3.9e-5,
    H 4.6e-5, E 7.0e-5 relative, all reached within the first second (the numerical damping's leak:
    test_free_chain_alpha_invariants_converge_and_leak_only_through_the_numerical_damping)."""
    for name, (whole, first) in long_run_errors(2.0).items():
        assert whole < 3 * first, name
        assert whole < 1e-4, name


def test_free_hub_with_flexible_appendage_conserves_momenta():
    r = simulate(hub_with_appendage(2e-3, 0.5), None, progress=False)
    dP, dH, dE = invariant_errors(r)
    assert dP < 1e-9 and dH < 1e-9, (dP, dH)
    assert dE < 1e-4, dE


# -m slow (~1 min): the default suite closes the balance with torques and loads on tests/test_gravity_damping.py's
# damped arm (also gravity, damping, springs)
@pytest.mark.slow
def test_energy_balance_with_loads_converges_at_order_two():
    """kinetic + strain - work is constant up to the time-discretisation error (rate 2)."""
    errors = []
    for dt in (4e-3, 2e-3, 1e-3):
        r = simulate(loaded_arm(dt, 0.5), None, progress=False)
        balance = r["kinetic"] + r["strain"] - r["work"]
        assert np.abs(r["work"]).max() > 1e-3  # the loads do work
        errors.append(np.abs(balance - balance[0]).max())
    rates = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all(np.abs(rates - 2.0) < 0.3), (errors, rates)


@pytest.mark.slow
def test_rigid_limit_matches_independent_rigid_multibody_solution():
    """Very stiff bars reproduce a Newton-Euler rigid chain (hinge angles to 1e-5 over 2 s). Under -m slow
    (4000 steps, ~2 min): the default suite runs the rigid limit of a tree on the same reference's tree
    form, stiff rods on mounts and on a rod's tip (tests/test_trees.py, 1000 steps).

    Measured (generalized-alpha, rho_inf = 0.5): max angle error 3.4e-5 at
    dt = 2e-3, 9.2e-6 at 1e-3; the test runs dt = 5e-4.
    """
    r = simulate(stiff_chain(5e-4, 2.0), None, progress=False)
    t = r["t"]
    bodies = stiff_chain(5e-4, 2.0).bodies
    mu = [b.rho * b.A for b in bodies]
    Jc = np.array([(b.Jxx, b.Jyy, b.Jzz) for b in bodies])
    theta, _ = simulate_chain(list(RIGID_LENGTHS), mu, Jc, np.array(RIGID_AXES), list(RIGID_THETA0),
                              list(RIGID_RATE0), lambda s: np.array([law.value_at(s) for law in RIGID_TORQUES]), t)
    assert abs(t[-1] - 2.0) < 1e-9
    err = np.abs(r["joint_angles"] - theta).max()
    assert err < 1e-5, err


def test_galilean_invariance_of_prescribed_translation():
    """A base moving at constant velocity gives exactly the clamped elastic response."""
    from dolfmb.laws import TimeLaw
    from dolfmb.scene import Base, Scene, Solver

    from tests.scenes import aluminium_bar

    body = aluminium_bar("beam", 1.0, 3, 1e9, initial_velocity=(0.1, -0.05, 0.2, 0.0, 0.0))
    solver = Solver(t_end=0.1, dt=2e-3)
    clamped = simulate(Scene(name="c", solver=solver, base=Base(kind="clamped"), bodies=[body]), None, progress=False)
    moving = Base(kind="prescribed", position_laws=(TimeLaw(law="ramp", value=3.0, ramp_time=10.0),
                                                    TimeLaw(law="ramp", value=-1.0, ramp_time=10.0), None))
    driven = simulate(Scene(name="m", solver=solver, base=moving, bodies=[body]), None, progress=False)
    assert np.abs(driven["tip_u"] - clamped["tip_u"]).max() < 1e-12
    assert np.allclose(driven["base_position"][-1], [0.03, -0.01, 0.0], atol=1e-12)


@pytest.mark.mpi
@pytest.mark.parametrize("scene", ["loaded_arm", "loaded_arm_all_terms"])
def test_mpi_two_ranks_match_serial(tmp_path, scene):
    """The same scene under mpirun -n 2 gives the serial results to 1e-10 (the paper's model, and
    with stiffening, the axial field, gravity and damping all on)."""
    script = tmp_path / "run.py"
    script.write_text(
        "import sys\n"
        f"sys.path.insert(0, {str(ROOT)!r})\n"
        "from dolfmb.simulate import simulate\n"
        f"from tests.scenes import {scene}\n"
        f"simulate({scene}(2e-3, 0.1), sys.argv[1], progress=False)\n"
    )
    serial, parallel = serial_and_parallel(script, tmp_path)
    for key in ("joint_angles", "joint_rates", "tip_u", "tip_psi", "tip_position", "kinetic", "strain", "work",
                "potential", "dissipated", "linear_momentum", "angular_momentum", "centreline"):
        scale = max(np.abs(serial[key]).max(), 1e-30)
        assert np.abs(serial[key] - parallel[key]).max() <= 1e-10 * scale, key


def test_prescribed_spinup_gives_quasi_static_lag_deflection():
    """Kane-Ryan-Banerjee spin-up law on a slow ramp: the beam lags like a cantilever
    under the inertial load -rho A alpha x, tip deflection 11 rho A alpha L^5 / (120 E I).

    Ts = 2 s is 18 first-mode periods of the 1.3 m bar, so the dynamic part is of relative
    order (2 pi / (omega_1 Ts))^2 ~ 3e-3 and the centrifugal softening (Omega/omega_1)^2 ~ 1e-4
    (measured 2.0e-3 in all): the test allows 1 %.
    """
    from dolfmb.laws import TimeLaw
    from dolfmb.scene import Base, Scene, Solver

    from tests.scenes import aluminium_bar

    Ts, ws = 2.0, 1.0
    body = aluminium_bar("beam", 1.3, 4, 7e10)  # not 1 m: a wrong power of the length must show
    base = Base(kind="prescribed", attitude_axis=(0.0, 0.0, 1.0),
                attitude_law=TimeLaw(law="spinup", rate=ws, ramp_time=Ts))
    r = simulate(Scene(name="spin", solver=Solver(t_end=Ts / 2, dt=2e-3, output_every=50), base=base, bodies=[body]),
                 None, progress=False)
    alpha = 2 * ws / Ts  # angular acceleration at t = Ts/2
    # load intensity rho A alpha x, q0 = rho A alpha l at the tip: 11 q0 l^4 / (120 E I)
    expected = -body.rho * body.A * alpha * 11 * body.length**5 / (120 * body.E * body.Iz)
    assert abs(r["t"][-1] - Ts / 2) < 1e-9
    assert abs(r["tip_u"][-1, 0, 1] / expected - 1) < 1e-2, (r["tip_u"][-1, 0], expected)
    assert abs(r["tip_u"][-1, 0, 2]) < 1e-3 * abs(expected)


def test_feedback_torque_callback_damped_oscillator():
    """A PD hinge torque f(t, state) on a stiff bar: theta follows the damped oscillator
    I theta'' + c theta' + k (theta - ref) = 0 exactly (I = rho A l^3/3 + J_zz l)."""
    from dolfmb.scene import Base, FlexibleBody, Joint, Scene, Solver

    k, c, ref = 2.0, 0.3, 0.5

    def pd(t, state):
        joint = state["joint1"]
        return -k * (joint["angles"][0] - ref) - c * joint["rates"][0]

    bar = FlexibleBody(name="bar", length=1.0, cells=2, degree=2, rho=2700.0, E=1e13, G=1e13 / 2.6,
                       A=1e-3, Iy=1e-7, Iz=1e-7)
    joint = Joint(kind="revolute", axes=((0, 0, 1),), torques=(pd,))
    r = simulate(Scene(name="pd", solver=Solver(t_end=3.0, dt=2e-3, output_every=25),
                       base=Base(kind="revolute", joint=joint), bodies=[bar]), None, progress=False)
    inertia = bar.rho * bar.A / 3 + bar.Jzz
    wn, zeta = np.sqrt(k / inertia), c / (2 * np.sqrt(k * inertia))
    wd = wn * np.sqrt(1 - zeta**2)
    t = r["t"]
    exact = ref - ref * np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta * wn / wd * np.sin(wd * t))
    err = np.abs(r["joint_angles"][:, 0] - exact).max()
    # measured: 4.4e-6 (dt = 4e-3), 1.3e-6 (2e-3), 5.6e-7 (1e-3); below ~1e-6 the bar's own flexibility shows
    assert err < 3e-6, err


@pytest.mark.parametrize("kind", ["spherical", pytest.param("universal", marks=pytest.mark.slow)])
def test_ground_hinges_conserve_energy_at_order_two(kind):
    """Unloaded chains on a spherical / universal ground hinge (midpoint, 1 s).

    Measured relative energy errors: spherical 1.35e-7 (dt = 4e-3), 3.98e-8 (2e-3);
    universal 1.72e-7, 4.52e-8. A spherical pivot transmits no torque, so the
    angular momentum about it is conserved too: 3.9e-7, 9.0e-8 (rate 2.1).
    """
    from dolfmb.scene import Base, Joint, Scene, Solver

    from tests.scenes import aluminium_bar

    if kind == "spherical":
        joint = Joint(kind="spherical", rotation=(0.3, -0.2, 0.5), angular_velocity=(0.4, 1.0, -0.7))
    else:
        joint = Joint(kind="universal", axes=((0, 0, 1), (0, 1, 0)), angles=(0.2, 0.4), rates=(1.0, -0.6))
    errors = []
    for dt in (4e-3, 2e-3):
        bodies = [aluminium_bar("a", 1.0, 2, 1e9, initial_velocity=(0.02, 0.01, 0.05, 0, 0)), aluminium_bar("b", 0.5, 2, 1e9)]
        scene = Scene(name=kind, solver=Solver(t_end=1.0, dt=dt, method="midpoint"), base=Base(kind=kind, joint=joint),
                      bodies=bodies, hinges=[Joint(kind="revolute", axes=((0, 1, 0),), rates=(0.5,))])
        r = simulate(scene, None, progress=False)
        E, H = r["kinetic"] + r["strain"], r["angular_momentum"]
        errors.append((np.abs(E - E[0]).max() / E[0], np.abs(H - H[0]).max() / np.abs(H[0]).max()))
        assert np.abs(r["C1"][-1] @ r["C1"][-1].T - np.eye(3)).max() < 1e-11  # attitude stays orthonormal
    (e1, h1), (e2, h2) = errors
    assert e1 < 3e-7 and e1 / e2 > 3.0, errors
    if kind == "spherical":
        assert h1 < 1e-6 and h1 / h2 > 3.0, errors


def test_fixed_joint_is_the_limit_of_a_stiff_hinge_spring():
    """A rigid hub carrying a boom through a fixed joint, hub turned by a torque on a ground hinge:
    the same as a revolute hinge with a spring k, up to a difference that falls as 1/k
    (measured: tip deflection 3.24e-7 -> 3.24e-8 m, hub angle 1.99e-7 -> 1.99e-8 rad as
    k = 1e6 -> 1e7 N m/rad; asserted: ratio 10 +- 2, and both below 1e-7 at k = 1e7).
    """
    from dolfmb.laws import TimeLaw
    from dolfmb.scene import Base, Joint, RigidBody, Scene, Solver

    from tests.scenes import aluminium_bar

    def run(hinge):
        hub = RigidBody(name="hub", mass=5.0, inertia=((0.1, 0, 0), (0, 0.1, 0), (0, 0, 0.2)), next_hinge=(0.2, 0, 0))
        ground = Joint(kind="revolute", torques=(TimeLaw(law="constant", value=1.0),))
        scene = Scene(name="hub", solver=Solver(t_end=0.2, dt=2e-3, method="midpoint"),
                      base=Base(kind="revolute", joint=ground), bodies=[hub, aluminium_bar("boom", 1.0, 4, 1e9)],
                      hinges=[hinge])
        return simulate(scene, None, progress=False)

    fixed = run(Joint(kind="fixed"))
    assert fixed["joint_angles"].shape[1] == 1  # the fixed joint has no coordinates
    tip, hub = [], []
    for k in (1e6, 1e7):
        spring = run(Joint(kind="revolute", stiffness=(k,)))
        tip.append(np.abs(spring["tip_u"] - fixed["tip_u"]).max())
        hub.append(np.abs(spring["joint_angles"][:, 0] - fixed["joint_angles"][:, 0]).max())
    assert 8.0 < tip[0] / tip[1] < 12.0 and 8.0 < hub[0] / hub[1] < 12.0, (tip, hub)
    assert tip[1] < 1e-7 and hub[1] < 1e-7


def test_free_base_loads_may_be_feedback_callables():
    """A free base's force and torque take callables f(t, state) as joint torques do: constant ones give
    the time laws' run (the same numbers: 1e-13), and the state they see carries the base's motion."""
    import dataclasses

    from mpi4py import MPI

    from dolfmb.integrate import Integrator
    from dolfmb.laws import TimeLaw
    from dolfmb.scene import SceneError
    from dolfmb.simulate import build_system
    from tests.scenes import hub_with_appendage

    laws = hub_with_appendage(5e-3, 0.05)
    laws.base = dataclasses.replace(laws.base, force=(TimeLaw(law="constant", value=0.4), 0.0, 0.0),
                                    torque=(0.0, 0.0, TimeLaw(law="constant", value=-0.2)))
    seen = []

    def push(t, state):
        seen.append(state["base"])
        return 0.4

    callbacks = hub_with_appendage(5e-3, 0.05)
    callbacks.base = dataclasses.replace(callbacks.base, force=(push, 0.0, 0.0),
                                         torque=(0.0, 0.0, lambda t, state: -0.2))
    a, b = simulate(laws, progress=False), simulate(callbacks, progress=False)
    for key in ("base_position", "base_angular_velocity", "angular_momentum", "tip_u"):
        assert np.abs(a[key] - b[key]).max() <= 1e-13 * np.abs(a[key]).max(), key
    assert np.abs(a["linear_momentum"][-1] - a["linear_momentum"][0]).max() > 1e-3  # the push matters
    assert seen and set(seen[-1]) == {"position", "attitude", "velocity", "angular_velocity"}
    start = Integrator(build_system(callbacks, MPI.COMM_WORLD, conservative=True))
    try:
        state = start.joint_state(0.0)["base"]
        assert np.allclose(state["velocity"], callbacks.base.velocity) and np.allclose(state["attitude"], [1, 0, 0, 0])
        assert np.allclose(state["angular_velocity"], callbacks.base.angular_velocity)
    finally:
        start.destroy()
    with pytest.raises(SceneError, match=r"force\[0\] = 'push'"):
        dataclasses.replace(callbacks.base, force=("push", 0.0, 0.0))
