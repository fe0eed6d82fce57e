"""Gravity, Rayleigh damping, hinge springs and dampers (issue 3) against closed forms.

Every expected value is computed here, independently of dolfmb: the exact
large-amplitude period of a compound pendulum, the modal damping ratio
alpha / (2 w) + beta w / 2 of Rayleigh damping, the frequency and damping
ratio of a rigid bar on a spring-damper hinge, and - where the implicit
midpoint rule is used on a linear problem - the exact discrete solution of
that rule, z = (1 + lambda dt/2) / (1 - lambda dt/2) per step (see
:func:`midpoint_eigenvalue`), which leaves only the modelling error in the
comparison.  The midpoint rule is used throughout: it has no numerical
damping, so a measured damping ratio is the physical one plus the rule's
known O(dt^2) shift.

Signals are read off the output samples (every step) through a cubic spline
(error O(dt^4), far below the O(dt^2) of the time integration): zero
crossings for periods, extrema for logarithmic decrements.

Tolerances come from convergence studies run on this stack (2 cores,
DOLFINx 0.11) when the tests were written; each test's docstring records
them.  "Stiff bar": 1 m, rho = 2700 kg/m^3, A = 1e-3 m^2, I_y = 1e-7,
I_z = 1.5e-7 m^4, E = 1e14 Pa, 2 cells P2, the bars of tests/scenes.py
stiff_chain.  Its flexibility enters the rigid closed forms as (w / w_bend)^2
~ 1e-6 (measured: the residuals vs the midpoint-exact values scale as 1/E,
2.2e-5 at E = 1e13, 2.4e-6 at 1e14).
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
import scipy.linalg
from scipy.interpolate import CubicSpline
from scipy.special import ellipk

from dolfmb.expressions import parse_expression
from dolfmb.integrate import Integrator
from dolfmb.laws import TimeLaw
from dolfmb.linear import natural_frequencies, rest_matrices
from dolfmb.results import Recorder
from dolfmb.scene import Base, DistributedLoad, FlexibleBody, Joint, Model, Scene, Solver
from dolfmb.simulate import simulate
from dolfmb.system import System

from tests import scenes
from tests.scenes import aluminium_bar, free_chain, loaded_arm

G = 9.81
Z_HINGE = ((0.0, 0.0, 1.0),)


# ------------------------------------------------------------------ helpers
def stiff_bar(E: float = 1e14) -> FlexibleBody:
    return FlexibleBody(name="bar", length=1.0, cells=2, degree=2, rho=2700.0, E=E, G=E / 2.6,
                        A=1e-3, Iy=1e-7, Iz=1.5e-7)


def hinge_inertia(bar: FlexibleBody) -> float:
    """I_O of a rigid bar about a hinge axis z through x = 0, normal to the bar.

    T = int_0^l 1/2 (rho A |Omega x r|^2 + J_zz Omega_z^2) dx = 1/2 Omega^2
    (rho A l^3 / 3 + J_zz l): the section's rotatory inertia J_zz (= rho I_z)
    adds J_zz l, here 3 I_z / (A l^2) = 4.5e-4 of the first term.
    """
    return bar.rho * bar.A * bar.length**3 / 3.0 + bar.Jzz * bar.length


def crossings(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Times where the sampled y crosses zero (cubic spline)."""
    return CubicSpline(t, y).roots(extrapolate=False)


def extrema(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Times and values of the interior extrema of the sampled y (cubic spline)."""
    s = CubicSpline(t, y)
    te = s.derivative().roots(extrapolate=False)
    te = te[(te > t[1]) & (te < t[-2])]
    return te, s(te)


def log_decrement(t: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Damping ratio and undamped angular frequency of a decaying single-mode signal.

    Successive extrema are half a damped period apart and shrink by
    exp(-delta / 2), delta the logarithmic decrement per period: delta from a
    least-squares line through log|extremum| against its index, the damped
    period from their spacing; zeta = delta / sqrt(4 pi^2 + delta^2),
    w_n = w_d / sqrt(1 - zeta^2).
    """
    te, ye = extrema(t, y)
    assert len(te) >= 6, te
    assert np.all(np.sign(ye[1:]) == -np.sign(ye[:-1])), ye  # alternating: one mode
    slope = np.polyfit(np.arange(len(ye)), np.log(np.abs(ye)), 1)[0]
    delta = -2.0 * slope
    zeta = delta / math.sqrt(4 * math.pi**2 + delta**2)
    w_d = math.pi * (len(te) - 1) / (te[-1] - te[0])
    return zeta, w_d / math.sqrt(1.0 - zeta**2)


def midpoint_eigenvalue(zeta: float, omega: float, dt: float) -> tuple[float, float]:
    """(zeta_h, omega_h) of the implicit midpoint rule on x'' + 2 zeta w x' + w^2 x = 0.

    The rule multiplies the mode by z = (1 + lambda dt/2) / (1 - lambda dt/2)
    per step, i.e. an effective lambda_h = (2/dt) artanh(lambda dt/2) =
    lambda (1 + (lambda dt)^2/12 + ...): zeta_h = zeta (1 - (w dt)^2/6),
    omega_h = |lambda_h| = w (1 - (w dt)^2/12) to leading order.
    """
    lam = omega * complex(-zeta, math.sqrt(1.0 - zeta**2))
    lam_h = (2.0 / dt) * np.arctanh(lam * dt / 2.0)
    return -lam_h.real / abs(lam_h), abs(lam_h)


def order(errors) -> np.ndarray:
    """Observed convergence rates of errors at dt, dt/2, dt/4, ..."""
    e = np.asarray(errors, dtype=float)
    return np.log2(e[:-1] / e[1:])


# ------------------------------------------------------------------ 1. pendulum
PENDULUM_DTS = (4e-3, 2e-3)


@functools.cache
def pendulum(dt: float) -> dict[str, np.ndarray]:
    """The stiff bar on a ground hinge about z, gravity -y, released from rest horizontal (angle 0)."""
    scene = Scene(name="pendulum", model=Model(gravity=(0.0, -G, 0.0)),
                  solver=Solver(t_end=2.5, dt=dt, method="midpoint"),
                  base=Base(kind="revolute", joint=Joint(kind="revolute", axes=Z_HINGE)), bodies=[stiff_bar()])
    return simulate(scene, None, progress=False)


def pendulum_scale() -> tuple[float, float]:
    """(I_O, m g d) of the stiff bar: d = l/2 from the hinge to the centre of mass."""
    bar = stiff_bar()
    return hinge_inertia(bar), bar.rho * bar.A * bar.length * G * bar.length / 2.0


def test_pendulum_conserves_energy_at_order_two():
    """kinetic + strain + potential of the pendulum stays constant (midpoint rule).

    Gravity's potential is not quadratic, so the midpoint rule keeps the energy
    only up to O(dt^2).  Measured max |E - E0| / (m g d) over 2.5 s
    (m g d = 13.2 J, the potential drop to the bottom): 9.81e-6 at dt = 4e-3,
    2.45e-6 at 2e-3, 6.13e-7 at 1e-3 (order 2.00, 2.00; the same at E = 1e12,
    1e13, 1e14).  Tolerance 5e-6 at dt = 2e-3 and the rate 2 +- 0.3.  The
    potential channel must carry the whole swing: a potential off by a factor
    or a sign breaks the sum by O(1).
    """
    _, mgd = pendulum_scale()
    errors = []
    for dt in PENDULUM_DTS:
        r = pendulum(dt)
        assert r["potential"][0] == 0.0 and abs(r["potential"].min() + mgd) < 1e-4 * mgd  # -m g d at the bottom
        energy = r["kinetic"] + r["strain"] + r["potential"]
        errors.append(np.abs(energy - energy[0]).max() / mgd)
    assert errors[-1] < 5e-6, errors
    assert abs(order(errors)[0] - 2.0) < 0.3, (errors, order(errors))


def test_pendulum_period_matches_exact_large_amplitude_period():
    """Period of the 90-degree swing: T = 4 sqrt(I_O / (m g d)) K(k), k = sin(theta0 / 2).

    scipy's ellipk takes the parameter m = k^2 = sin^2(45 deg) = 1/2.  The
    period is the time between the first and the third crossing of the
    vertical (hinge angle -pi/2, where the bar is fastest; the first and third
    both downward); T = 1.9338 s,
    15 % longer than the small-angle 2 pi sqrt(I_O / (m g d)).  Measured
    |T_h / T - 1|: 6.72e-6 at dt = 4e-3, 1.68e-6 at 2e-3, 4.2e-7 at 1e-3
    (order 2.0); the Richardson extrapolation (4 T(dt/2) - T(dt)) / 3 is off by
    3.2e-10 (from 4e-3, 2e-3) and 1.9e-9 (2e-3, 1e-3) at E = 1e14, 1e-8 at
    E = 1e13 (the flexibility).  Tolerances: 4e-6 at dt = 2e-3, rate 2 +- 0.3,
    extrapolated 5e-8.  Leaving out the section's rotatory inertia (J_zz l in
    I_O) would shift T by 2.2e-4, a gravity off by 1e-3 by 5e-4.
    """
    I_O, mgd = pendulum_scale()
    exact = 4.0 * math.sqrt(I_O / mgd) * ellipk(math.sin(math.pi / 4) ** 2)
    assert abs(exact / (2 * math.pi * math.sqrt(I_O / mgd)) - 1.18034) < 1e-5  # K(1/2) / (pi/2)
    periods = []
    for dt in PENDULUM_DTS:
        r = pendulum(dt)
        theta = r["joint_angles"][:, 0]
        te, turning = extrema(r["t"], theta)  # swings from 0 to -pi and back to 0
        assert len(te) == 2 and abs(turning[0] + math.pi) < 1e-6 and abs(turning[1]) < 1e-6, turning  # <= 3e-8
        roots = crossings(r["t"], theta + math.pi / 2)
        assert len(roots) == 3, roots
        periods.append(roots[2] - roots[0])
        # the two half swings are equal (the swing is symmetric about the vertical)
        assert abs((roots[1] - roots[0]) - (roots[2] - roots[1])) < 5e-8  # measured <= 3.3e-9 s
    errors = np.abs(np.array(periods) / exact - 1.0)
    assert errors[-1] < 4e-6, errors
    assert abs(order(errors)[0] - 2.0) < 0.3, (errors, order(errors))
    extrapolated = (4 * periods[1] - periods[0]) / 3
    assert abs(extrapolated / exact - 1.0) < 5e-8, (periods, exact)


# ------------------------------------------------------------------ 2. Rayleigh damping
CANTILEVER_DT = 2e-3
RAYLEIGH = {"stiffness": dict(stiffness_damping=1.3e-3), "mass": dict(mass_damping=1.2)}  # zeta_1 ~ 0.02


def run_from_state(system: System, set_state) -> dict[str, np.ndarray]:
    """simulate() for a System whose state ``set_state(system)`` sets after the scene's initial state."""
    from dolfinx.fem import petsc as fem_petsc  # after dolfmb (its PETSc first)

    integrator = Integrator(system)
    set_state(system)
    fem_petsc.assign(system.u.state, integrator.x)  # the TS solution vector
    recorder = Recorder(system, None)
    integrator.set_time(0.0)
    recorder.accumulate_work(0.0)
    recorder.record(0.0)
    try:
        for _ in range(integrator.n_steps):
            t = integrator.step()
            integrator.set_time(t)
            recorder.accumulate_work(t)
            recorder.record(t)
    finally:
        integrator.destroy()
    return recorder.arrays()


@pytest.mark.parametrize("case", list(RAYLEIGH))
def test_rayleigh_damping_ratio_of_the_first_mode(case):
    """A clamped cantilever started in its exact first mode decays with zeta = alpha/(2 w1) + beta w1/2.

    Bar: tests/scenes.py aluminium_bar, 1 m, E = 1e10 Pa, 4 cells P2; its
    first mode (x-z bending, w1 = 30.258 rad/s) is the lowest eigenvector of
    the rest matrices, placed in the interior fields and tip values with zero
    rates.  Clamped, the equations are linear and C = alpha M + beta K exactly,
    so the mode stays alone and decays at the semi-discrete zeta_1 exactly;
    what remains is the midpoint rule's shift -(w1 dt)^2/6 (see
    :func:`midpoint_eigenvalue`).  Measured over 4 periods (8 extrema), both
    cases alike: |zeta_h / zeta_1 - 1| = 2.43e-3, 6.10e-4, 1.53e-4 at dt = 4e-3,
    2e-3, 1e-3 (order 2.0, = (w1 dt)^2/6 to 3 digits); against the
    midpoint-exact zeta_h: 1.0e-7, 7.9e-8, 7e-10, and the undamped frequency
    1.2e-5, 1.6e-6, 1.9e-7.  Tolerances at dt = 2e-3: 1e-3 against the closed
    form, 1e-6 (zeta) and 1e-5 (frequency) against the midpoint-exact values.
    The 1e-6 catches a mass damping without the rotatory inertia (9.3e-5 of
    this mode's kinetic energy) or a stiffness damping without the shear
    strain rates (2.9e-4 of its strain energy).
    """
    body = aluminium_bar("beam", 1.0, 4, 1e10, **RAYLEIGH[case])
    scene = Scene(name="damped cantilever", solver=Solver(t_end=0.85, dt=CANTILEVER_DT, method="midpoint"),
                  base=Base(kind="clamped"), bodies=[body])
    system = System(scene)
    w1 = natural_frequencies(system, 1)[0]
    M, K, free = rest_matrices(system)
    lam, X = scipy.linalg.eigh(K[np.ix_(free, free)], M[np.ix_(free, free)], subset_by_index=[0, 0])
    assert abs(math.sqrt(lam[0]) / w1 - 1.0) < 1e-8  # natural_frequencies solves M x = mu K x: round-off 2e-10
    mode = np.zeros(M.shape[0])
    mode[free] = X[:, 0]

    def first_mode(system):
        u = system.u
        n = u.fq.x.array.size
        scale = 0.01 / np.abs(mode[n:]).max()  # 1 cm at the tip
        u.fq.x.array[:] = scale * mode[:n]
        u.gq.x.array[:] = scale * mode[n:]
        u.fw.x.array[:] = 0.0
        u.gw.x.array[:] = 0.0

    r = run_from_state(system, first_mode)
    tip = r["tip_u"][:, 0, :]
    assert np.abs(tip[:, 1]).max() < 1e-6 * np.abs(tip[:, 2]).max()  # x-z plane only
    alpha, beta = body.mass_damping, body.stiffness_damping
    zeta_1 = alpha / (2 * w1) + beta * w1 / 2
    assert 0.015 < zeta_1 < 0.025
    zeta, omega = log_decrement(r["t"], tip[:, 2])
    assert abs(zeta / zeta_1 - 1.0) < 1e-3, (zeta, zeta_1)
    zeta_h, omega_h = midpoint_eigenvalue(zeta_1, w1, CANTILEVER_DT)
    assert abs(zeta / zeta_h - 1.0) < 1e-6, (zeta, zeta_h)
    assert abs(omega / omega_h - 1.0) < 1e-5, (omega, omega_h)
    # the energy that leaves the mode is the dissipated energy (trapezoidal record: O(dt^2), 5.9e-4 here)
    total = r["kinetic"] + r["strain"] + r["dissipated"]
    assert np.all(np.diff(r["dissipated"]) > 0)
    assert np.abs(total - total[0]).max() < 2e-3 * total[0]


# ------------------------------------------------------------------ 3. hinge spring and damper
SPRING_K, SPRING_ZETA, SPRING_THETA0, SPRING_DT = 100.0, 0.05, 0.3, 2e-3


def test_hinge_spring_and_damper_frequency_and_damping_ratio():
    """The stiff bar on a ground hinge with spring k and damper c: w_n = sqrt(k / I_O), zeta = c / (2 sqrt(k I_O)).

    k = 100 N m/rad, c for zeta = 0.05 (w_n = 10.54 rad/s), released at rest
    from 0.3 rad, no gravity, 2.5 s (4 periods, 8 extrema).  Measured (E =
    1e14): |zeta_h / zeta - 1| = 3.0e-4, 7.8e-5 at dt = 4e-3, 2e-3 (order 1.9;
    the midpoint shift (w dt)^2/6 is 3.0e-4, 7.4e-5) and |w_h / w_n - 1| =
    1.5e-4, 3.8e-5; against the midpoint-exact values zeta 4.0e-6, 4.2e-6 and
    w_n 6.9e-7, 8.2e-7, independent of dt: the bar's flexibility (10 times
    larger at E = 1e13) and the aliased bending vibration the release excites.
    Tolerances at dt = 2e-3: 2e-4 and 1e-4 against the closed forms, 1.5e-5
    and 4e-6 against the midpoint-exact values; I_O without the section's
    J_zz l would be off by 2.2e-4 in both.
    """
    bar = stiff_bar()
    I_O = hinge_inertia(bar)
    c = 2 * SPRING_ZETA * math.sqrt(SPRING_K * I_O)
    w_n = math.sqrt(SPRING_K / I_O)
    joint = Joint(kind="revolute", axes=Z_HINGE, angles=(SPRING_THETA0,), stiffness=(SPRING_K,), damping=(c,))
    scene = Scene(name="hinge spring", solver=Solver(t_end=2.5, dt=SPRING_DT, method="midpoint"),
                  base=Base(kind="revolute", joint=joint), bodies=[bar])
    r = simulate(scene, None, progress=False)
    theta = r["joint_angles"][:, 0]
    assert r["potential"][0] == pytest.approx(0.5 * SPRING_K * SPRING_THETA0**2, rel=1e-14)
    zeta, omega = log_decrement(r["t"], theta)
    assert abs(zeta / SPRING_ZETA - 1.0) < 2e-4, zeta
    assert abs(omega / w_n - 1.0) < 1e-4, (omega, w_n)
    zeta_h, omega_h = midpoint_eigenvalue(SPRING_ZETA, w_n, SPRING_DT)
    assert abs(zeta / zeta_h - 1.0) < 1.5e-5, (zeta, zeta_h)
    assert abs(omega / omega_h - 1.0) < 4e-6, (omega, omega_h)
    # zero crossings of the angle: the same damped period as the extrema
    roots = crossings(r["t"], theta)
    w_d = math.pi * (len(roots) - 1) / (roots[-1] - roots[0])
    assert abs(w_d / (omega_h * math.sqrt(1 - zeta_h**2)) - 1.0) < 4e-6


# ------------------------------------------------------------------ 4. energy balance, everything on
def damped_arm(dt: float, t_end: float) -> Scene:
    """tests/scenes.py loaded_arm with gravity (all three components), Rayleigh damping on both links,
    dampers on both hinges and a spring on the second (neutral at its initial angle 0.3 rad)."""
    damping = dict(mass_damping=0.5, stiffness_damping=1e-3)
    bodies = [aluminium_bar("l1", 1.0, 3, 5e8, **damping), aluminium_bar("l2", 0.7, 3, 5e8, **damping)]
    base = Base(kind="revolute", joint=Joint(kind="revolute", axes=Z_HINGE, damping=(0.02,),
                                             torques=(TimeLaw(law="sinusoid", amplitude=0.5, frequency=4.0),)))
    hinges = [Joint(kind="revolute", axes=((0, 1, 0),), angles=(0.3,), stiffness=(2.0,), neutral_angles=(0.3,),
                    damping=(0.05,), torques=(TimeLaw(law="ramp", value=0.2, ramp_time=0.2),))]
    loads = [DistributedLoad(body="l2", force=(0.0, parse_expression("0.3*sin(6*t)*x"), 0.1),
                             torque=(0.01, 0.0, 0.0))]
    return Scene(name="damped arm", model=Model(gravity=(0.5, -G, -1.5)),
                 solver=Solver(t_end=t_end, dt=dt, method="midpoint"),
                 base=base, bodies=bodies, hinges=hinges, loads=loads)


BALANCE_CASES = {
    # builder, step sizes, bound on the error at the finest step (J)
    "damped_arm": (damped_arm, (4e-3, 2e-3, 1e-3), 1e-5),
    "all_terms": (scenes.loaded_arm_all_terms, (2e-3, 1e-3, 5e-4), 1e-5),  # 4e-3 is pre-asymptotic (order 2.5)
}


# all_terms (three steps down to 0.5 ms, ~2 min) under -m slow; its stiffening with the axial field is in the default
# suite through tests/test_stiffening.py's slewing arm
@pytest.mark.parametrize("case", [pytest.param(case, marks=pytest.mark.slow if case == "all_terms" else ())
                                  for case in BALANCE_CASES])
def test_energy_balance_with_gravity_damping_springs_and_loads_converges_at_order_two(case):
    """kinetic + strain + potential - work + dissipated is constant up to O(dt^2).

    0.5 s of damped_arm (gravity, Rayleigh damping, hinge spring and dampers,
    hinge torques, a distributed load) and of tests/scenes.py
    loaded_arm_all_terms (the same kinds of terms, a spring preloaded by
    0.2 rad, plus geometric stiffening with the axial field). Measured
    max |balance - balance0| (exact tip frames) at dt = 4e-3, 2e-3, 1e-3:
    damped_arm 1.24e-5, 3.11e-6, 7.77e-7 J (orders 2.00, 2.00), dissipated
    0.0427 J; all_terms 9.53e-5, 1.69e-5, 3.73e-6 J and 8.35e-7 J at 5e-4
    (orders 2.50, 2.18, 2.16: asserted on 2e-3 .. 5e-4), dissipated 0.0667 J.
    (The paper's frames: damped_arm 3.49e-5, 8.72e-6, 2.18e-6 J, dissipated
    0.134 J.) Tolerance: orders 2 +- 0.3 and 1e-5 J at the finest step.

    These tests found a defect of the record, since mended: ``dissipated``
    was a trapezoidal rule over the end-point rates, which carry a
    step-to-step sawtooth of the unresolved modes that a preloaded spring
    excites and that the midpoint rule does not damp (on all_terms it
    recorded 1.09, 0.81, 0.34 J against the 0.115 J the scheme dissipates);
    it is now ``dt 2 R(y_mid)``, the dissipation at the state where the
    midpoint rule applies the forces. Not asserted: damped_arm with its
    spring preloaded (neutral 0.1 rad) converges at order 1.3-1.4 only
    (1.0e-4, 3.9e-5, 1.5e-5 J, with the work counted at the midpoints too):
    the non-equilibrium start excites the links' stiff unresolved modes.
    """
    build, steps, bound = BALANCE_CASES[case]
    errors = []
    for dt in steps:
        r = simulate(build(dt, 0.5), None, progress=False)
        balance = r["kinetic"] + r["strain"] + r["potential"] - r["work"] + r["dissipated"]
        errors.append(np.abs(balance - balance[0]).max())
        d = r["dissipated"]
        assert d[0] == 0.0 and np.all(np.diff(d) > 0.0), d  # damping only takes energy
        # every term of the balance is large against the error bound (exact tip frames: dissipated 0.043 J
        # on damped_arm, 0.067 J on all_terms; the paper's frames gave 0.134 J and 0.115 J, the spurious
        # strain of their missing geometric stiffness under gravity)
        assert d[-1] > 0.02 and np.ptp(r["potential"]) > 1.0 and np.abs(r["work"]).max() > 0.1
    assert errors[-1] < bound, errors
    rates = order(errors)
    assert np.all(np.abs(rates - 2.0) < 0.3), (errors, rates)


# ------------------------------------------------------------------ 5. zero coefficients
def zero_coefficients_arm(dt: float, t_end: float) -> Scene:
    """loaded_arm with every new coefficient given and zero (a neutral angle without a spring)."""
    scene = loaded_arm(dt, t_end)
    scene.model = Model(gravity=(0.0, 0.0, 0.0))
    for body in scene.bodies:
        body.mass_damping, body.stiffness_damping = 0.0, 0.0
    base = scene.base.joint
    scene.base = Base(kind="revolute", joint=Joint(kind="revolute", axes=base.axes, torques=base.torques,
                                                   stiffness=(0.0,), damping=(0.0,), neutral_angles=(0.4,)))
    h = scene.hinges[0]
    scene.hinges = [Joint(kind="revolute", axes=h.axes, angles=h.angles, torques=h.torques, stiffness=(0.0,),
                          damping=(0.0,), neutral_angles=(-0.2,))]
    return scene


def zero_coefficients_chain(dt: float, t_end: float) -> Scene:
    """free_chain with zero spherical and universal dampers and universal springs."""
    scene = free_chain(dt, t_end, E=1e9)
    scene.model = Model(gravity=(0.0, 0.0, 0.0))
    s, u = scene.hinges
    scene.hinges = [Joint(kind="spherical", rotation=s.rotation, angular_velocity=s.angular_velocity,
                          damping=(0.0, 0.0, 0.0)),
                    Joint(kind="universal", axes=u.axes, angles=u.angles, rates=u.rates, stiffness=(0.0, 0.0),
                          neutral_angles=(0.1, 0.2), damping=(0.0, 0.0))]
    return scene


@pytest.mark.parametrize("scenes", [(loaded_arm, zero_coefficients_arm), (lambda dt, t: free_chain(dt, t, E=1e9),
                                                                         zero_coefficients_chain)],
                         ids=["loaded_arm", "free_chain"])
def test_zero_coefficients_are_bit_for_bit_no_term(scenes):
    """gravity (0, 0, 0), zero Rayleigh coefficients, springs and dampers reproduce a run without them exactly.

    Both runs are in one process with the same libraries, so bit for bit is the right test here;
    only the wall times the results record of their own cost (``cost_*_s``) differ.
    """
    plain, zeros = (simulate(make(2e-3, 0.04), None, progress=False) for make in scenes)
    assert plain.keys() == zeros.keys()
    for key in plain:
        if key.startswith("cost_") and key.endswith("_s"):
            continue
        floats = np.asarray(plain[key]).dtype.kind == "f"  # NaN marks a quality measure that does not apply
        assert np.array_equal(plain[key], zeros[key], equal_nan=floats), key
    assert np.all(zeros["potential"] == 0.0) and np.all(zeros["dissipated"] == 0.0)


# ------------------------------------------------------------------ 6. a free body falls
def test_free_floating_system_falls_with_its_total_weight():
    """Gravity on a free base: the inertial linear momentum grows by (total mass) g t exactly.

    tests/scenes.py hub_with_appendage (free rigid hub + flexible boom, midpoint rule) with
    g = (0.3, -9.81, 1.2): uniform gravity is the only external force, so P(t) - P(0) = M g t;
    the midpoint rule's momentum difference form makes that hold per step to the Newton
    tolerance (measured 1.5e-11 relative to M g t_end), whatever the elastic motion.
    """
    gravity = np.array([0.3, -G, 1.2])
    scene = scenes.hub_with_appendage(5e-3, 0.25)
    scene.model = Model(gravity=tuple(gravity))
    r = simulate(scene, None, progress=False)
    hub, boom = scene.bodies
    mass = hub.mass + boom.rho * boom.A * boom.length
    expected = r["linear_momentum"][0] + mass * np.outer(r["t"], gravity)
    assert np.abs(r["linear_momentum"] - expected).max() <= 1e-9 * mass * G * r["t"][-1]
    assert np.ptp(r["potential"]) > 0.1 * mass * G * 0.5 * G * r["t"][-1] ** 2  # it really fell
