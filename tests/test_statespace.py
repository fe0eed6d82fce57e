"""State form (issue 4): linearize, modes, truncate, save and the commands, against independent values.

Every number below was measured on this stack (2 cores, DOLFINx 0.11, PETSc/SLEPc 3.25);
tolerances are a few times the measured floor.

1. Hub with appendage (tests/reference/hub_appendage.py, exact frequency equation).
   Revolute base about z, rigid hub (J_zz = J_h, com on the axis, next_hinge (r, 0, 0),
   r = 0.2 L), fixed joint, Euler-Bernoulli appendage (shear off), units rho A = E I_z = L = 1.
   Rotatory inertia is on (it gives the state form) with a very slender section:
   I_z / A = 1e-8 (rho I_z = 1e-8 rho A); I_y = 2 I_z separates the out-of-plane family (x-z,
   not coupled to the hub angle: clamped-free with E I_y = 2) from the in-plane one, also by
   eigenvector. Relative error of the in-plane frequencies (modes 1-4) against the oracle::

       J_h/J_beam  cells x P  I_z/A   mode 1    mode 2    mode 3    mode 4
       1           4 x 3      1e-8    -1.1e-7   +3.3e-5   +6.6e-4   +3.9e-3
       1           8 x 3      1e-8    -2.5e-7   -1.2e-6   +7.7e-6   +8.0e-5
       1           8 x 4      1e-8    -3.3e-7   -1.8e-6   -4.2e-6   -7.1e-6
       1           16 x 4     1e-8    -3.0e-7   -1.8e-6   -4.2e-6   -7.9e-6
       1           8 x 4      1e-6    -2.7e-6   -1.8e-5   -4.3e-5   -7.8e-5
       1           8 x 4      1e-10   -3.1e-7   -1.6e-6   -3.8e-6   -6.4e-6
       10          8 x 4      1e-8    -3.6e-7   -1.8e-6   -4.2e-6   -7.1e-6
       0 (r = 0)   8 x 4      1e-8    -7.7e-7   -2.5e-6   -5.0e-6   -6.0e-6
       1e6         8 x 4      1e-8    +9.5e-8   -1.8e-6   -4.2e-6   -7.2e-6   (vs clamped-free)

   8 x P4 sits on the floor of the Euler-Bernoulli penalty (16 x P4 is no better; the same
   floor as tests/test_stiffening.py, FE below the exact value); the rotatory inertia moves
   mode 4 by 7.1e-5 at I_z/A = 1e-6 and by 7e-7 at 1e-8 (against 1e-10): linear in I_z/A,
   30x below the tolerance. Out-of-plane family (8 x P4) against clamped-free, E I_y = 2:
   -4.3e-7, -1.9e-6, -4.6e-6, -7.8e-6. Tolerance 2e-5 on all four modes and both families
   (2.5x the worst, 7.9e-6). Ratio 1e6 against the
   clamped-free roots: the finite hub still lifts mode 1 by 4.6e-7 (exact; 4.6e-5 at 1e4).
   Hub angle entry of the eigenvectors, relative to the largest coordinate: out-of-plane
   modes <= 1.4e-10 (SLEPc; 0 dense), asserted 1e-8; the 4 lowest in-plane modes >= 4.2e-4
   (mode 4, J_h = 10 J_beam), asserted 1e-4.
   Zero roots: exactly 2 (hub angle and rate) in every case, SLEPc and dense.

2. Rotating cantilever (tests/test_stiffening.py scenes, shear and rotatory inertia off: the
   descriptor form, E singular). Stiffening on, gamma = 6: flapwise modes against the table
   7.3604, 26.8091, 66.6840: -3.3e-6, -1.7e-6, -4.5e-6 (SLEPc and dense alike), against the
   collocation oracle below 1e-5; tolerances 1.5e-5 (table) and 1e-5 (oracle) as in
   test_stiffening.py, chordwise^2 = flapwise^2 - gamma^2 to 2e-5. Stiffening off, Omega =
   0.99 / 1.01 omega_0: no / one root with Re > 0, +sqrt(Omega^2 - omega_0^2) (0.4985 at 1.01;
   its square to 2e-6 omega_0^2 as in test_stiffening.py). The oscillatory roots' real parts
   are round-off: up to 2.4e-9 |lambda| (SLEPc, 61.59 rad/s) and 5.5e-9 |lambda| (dense,
   21.75 rad/s) at 1.01 omega_0, 1.8e-11 |lambda| from a balanced QZ of the same pencil.

3. eig(A) = modes: A = E^-1 A_d (|E A - A_d| = 6e-16 max|A_d|; np.linalg.eigvals balances A)
   on a Timoshenko hub (r_g^2 / L^2 = 1e-4, no penalty) at rest (4 x P3) and spinning at
   0.5 rad/s with stiffening and the offset appendage, so deflected (8 x P4). 6 lowest
   roots, relative difference, OPENBLAS_NUM_THREADS = 1 / 2::

                   SLEPc            dense (QZ of A_d, E)    balanced QZ (by hand)
       rest        8.2e-9 / 8.2e-9  3.7e-11 / 2.0e-11
       spin        1.1e-9 / 3.1e-9  4.7e-7  / 5.7e-7        3.1e-9

   Tolerance 1e-7 (12x the worst SLEPc value). The unbalanced QZ on the spinning hub carried
   spurious real parts up to 1e-7 |lambda| (balanced: 1.4e-12), which Modes.unstable (then
   with a threshold of 1e-9) counted: these tests found that; the dense path now balances the
   pencil by powers of 2 and Modes.unstable takes |Re lambda| <= 1e-6 |lambda| as undamped.
   Round-off of the unbalanced QZ depended on the BLAS thread count, hence 8 x P4 here.
   Not usable for this comparison: the slender penalised hub of part 1, where eig(A) itself is off by 3.3e-4 on mode 1
   (max|A| = 1e17, cond(E) = 2.4e10) while the descriptor form is at 3e-7 of the exact value.

4. Linear against nonlinear response to a hub-torque pulse a sin^2(pi t / T), T = 1 s, over
   2 s (4 x P3, J_h = J_beam). Both models are integrated with the implicit midpoint rule and
   the same dt = 0.01 (the linear one as (E - dt/2 A_d) x+ = (E + dt/2 A_d) x + dt B_d
   u(t + dt/2)), so the time-discretisation error is common to both and cancels: the
   difference is 3.65543e-6 (dt = 5e-3) and 3.65533e-6 (dt = 1e-2) in the hub angle at
   a = 0.04. The linear solution itself moves by 5.6e-7 (hub angle) and 1.7e-6 (tip)
   between dt and dt/4 at dt = 5e-3 - as large as the nonlinear effect, so an exact linear
   solution would hide it. Appendage mounted 0.2 off the radius (next_hinge (r, 0.2, 0)):
   the centrifugal force has a component across the beam, quadratic in the motion;
   max |nonlinear - linear| for a = 0.08, 0.04, 0.02, 0.01: hub angle 1.46e-5, 3.66e-6,
   9.16e-7, 2.29e-7 (ratios 3.98, 3.99, 3.996), tip u_y 6.18e-5, 1.56e-5, 3.93e-6, 9.86e-7
   (3.95, 3.98, 3.99); asserted at a = 0.04 / 0.02: 4 +- 0.1. The radial appendage is
   mirror-symmetric (y -> -y), the response odd in a, the error cubic: ratios 8.010, 8.004
   at a = 0.5 / 0.25 and 8.003, 8.001 at 0.25 / 0.125; asserted 8 +- 0.2.

5. Jacobians by central differences of the residual (Timoshenko hub, 3 x P2, spinning at
   0.5 rad/s, stiffening on, offset appendage; all 74 columns). dF/dy against -A_d, error
   per column relative to the column's largest entry (worst column) and relative to max|A_d|:
   h = 1e-2 .. 1e-7: 1.4e1, 1.4e-1, 1.4e-3, 1.4e-5, 1.4e-7, 1.4e-9 / 2.4e-3 .. 2.4e-13 -
   exactly O(h^2), no round-off floor reached; asserted: ratio 100 +- 20 per decade from h =
   1e-4 to 1e-6, worst column 1e-6 at h = 1e-6. F is affine in dy/dt and in the inputs:
   dF/d(dy/dt) against E is the same 2.7e-10 of max|E| (worst column 3.6e-9) for h = 1e-2 ..
   1e-4 (not the 1/h of difference round-off): the round-off of E = J(shift 1) - J(shift 0),
   below its bound eps max|A_d| / max|E| = 6e-8; asserted 1e-8 and 1e-7 at h = 1e-2.
   B_d: exact (difference 0.0); asserted 1e-12 of max|B_d|.
   Steady spin of the slender EB hub with the offset appendage (stiffening off): the tip
   deflection solves E I w'''' = rho A Omega^2 (d + w) exactly; 4 x P3: 4.2e-7, 8 x P4:
   4.5e-7, 2 x P2: 6.8e-5 (rate 0.5); tolerance 2e-6.

6. Commands (subprocesses on a 3 x P3 version of the part-1 scene, TOML): JSON frequencies
   equal the Python ones (the same computation; equal to the last bit here, asserted 1e-10),
   mode 1 within 1.3e-5 of the exact value at this mesh (asserted 1e-4); the NPZ loads into
   scipy.signal.StateSpace with its names, A bit for bit equal to Python's; PNGs that are
   not blank; CSR triplets that rebuild E, A_d, B_d bit for bit. Bad input - a count of 0,
   a NaN target, a --modes K out of range or without a state form, a missing file - exits
   with code 2 and one "dolfmb...: error: ..." line, no traceback.

7. truncate on a clamped Timoshenko cantilever (4 x P3, I_y = 2 I_z, two actuators, two
   sensors; A regular, cond 1.6e9): kept eigenvalues to 1.6e-11 (tol 1e-9), |DC - DC_r| =
   bound to 2.9e-8 |DC| (tol 2e-7), DC_r + (neglected modal static terms from an
   eigendecomposition, cond V = 6e5) = DC to 2.8e-7 |DC| (tol 1e-6); the bound never grows
   with k (it stalls to 1e-11 when the next mode is invisible in the 2-norm).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

import dolfmb  # noqa: F401  (loads the wheel's PETSc before dolfinx)
from dolfmb import statespace
from dolfmb.scene import Actuator, Base, FlexibleBody, Joint, Model, RigidBody, Scene, Sensor, Solver
from dolfmb.simulate import simulate

from tests.reference.hub_appendage import CLAMPED_FREE_BETA_L, PINNED_FREE_BETA_L, hub_appendage_frequencies
from tests.reference.rotating_beam import flapwise_frequencies
from tests.test_stiffening import EB_ROOTS, GAMMA, TABLE, spinning

ROOT = Path(__file__).resolve().parents[1]
L, R = 1.0, 0.2
RTOL_HUB = 2e-5


# --- scenes -----------------------------------------------------------------------------


def beam_inertia(r: float = R, length: float = L) -> float:
    """J_beam = rho A ((r + L)^3 - r^3) / 3 (rho A = 1)."""
    return ((r + length) ** 3 - r**3) / 3


def boom(cells: int, degree: int, slender: bool = True) -> FlexibleBody:
    """rho A = E I_z = L = 1, I_y = 2 I_z; slender: I_z / A = 1e-8, else 1e-4."""
    Iz = 1e-10 if slender else 1e-6
    E = 1.0 / Iz
    return FlexibleBody(name="boom", length=L, cells=cells, degree=degree, rho=100.0, A=0.01, E=E, G=0.4 * E,
                        Iy=2 * Iz, Iz=Iz)


def hub_scene(ratio: float, r: float = R, cells: int = 8, degree: int = 4, slender: bool = True,
              model: Model | None = None, rate: float = 0.0, offset: float = 0.0, torque=None,
              solver: Solver | None = None) -> Scene:
    """Pinned rigid hub (J_h = ratio J_beam about z) + fixed joint + appendage; ratio 0: no hub."""
    joint = Joint(kind="revolute", axes=((0, 0, 1),), rates=(rate,), torques=None if torque is None else (torque,))
    kw = {"model": model or Model(shear=False, rotatory_inertia=True), "base": Base(kind="revolute", joint=joint)}
    if solver is not None:
        kw["solver"] = solver
    if ratio == 0:
        return Scene(name="pinned appendage", bodies=[boom(cells, degree, slender)], **kw)
    J = ratio * beam_inertia(r)
    hub = RigidBody(name="hub", mass=1.0, inertia=((J, 0, 0), (0, J, 0), (0, 0, J)), next_hinge=(r, offset, 0.0))
    return Scene(name="hub with appendage", bodies=[hub, boom(cells, degree, slender)], hinges=[Joint(kind="fixed")],
                 **kw)


def timoshenko_hub(rate: float = 0.0, cells: int = 4, degree: int = 3) -> Scene:
    """Timoshenko hub (no penalties), r_g^2 = 1e-4; spinning: offset appendage, stiffening on."""
    model = Model(geometric_stiffening=rate != 0.0)
    return hub_scene(1.0, cells=cells, degree=degree, slender=False, model=model, rate=rate,
                     offset=0.2 if rate else 0.0)


def clamped_beam(Iy: float = 2e-6) -> Scene:
    beam = FlexibleBody(name="beam", length=1.0, cells=4, degree=3, rho=100.0, A=0.01, E=1e6, G=4e5, Iy=Iy, Iz=1e-6)
    return Scene(name="clamped", base=Base(kind="clamped"), bodies=[beam],
                 actuators=[Actuator(name="push", body="beam", force=(0.0, 1.0, 0.5)),
                            Actuator(name="twist", body="beam", torque=(0.1, 0.0, "x"))],
                 sensors=[Sensor(name="mid", body="beam", x=0.5, quantity="u_y"),
                          Sensor(name="rate", body="beam", x=0.37, quantity="psi_z", rate=True)])


# --- helpers ----------------------------------------------------------------------------


def rows(model: statespace.LinearModel, body: str, fields: tuple[str, ...]) -> np.ndarray:
    """Mask of the coordinates (not rates) of ``fields`` of ``body``, interior and tip."""
    return np.array([any(n.startswith(f"{body}.{f}(") and not n.endswith("_rate") or n == f"{body}.tip.{f}"
                         for f in fields) for n in model.state_names])


def families(model: statespace.LinearModel, result: statespace.Modes, body: str) -> np.ndarray:
    """'xy' (u_y, psi_z), 'xz' (u_z, psi_y) or '-' per mode, by where its eigenvector lives."""
    xy, xz = rows(model, body, ("u_y", "psi_z")), rows(model, body, ("u_z", "psi_y"))
    coordinates = np.array([not n.endswith("_rate") for n in model.state_names])
    out = []
    for v in result.vectors.T:
        a, b, total = np.linalg.norm(v[xy]), np.linalg.norm(v[xz]), np.abs(v[coordinates]).max()
        out.append("xy" if a > 1e3 * b and a > 1e-3 * total else "xz" if b > 1e3 * a and b > 1e-3 * total else "-")
    return np.array(out)


def vibration_roots(lam: np.ndarray, count: int) -> tuple[np.ndarray, int]:
    """The ``count`` lowest roots with Im > 0 and the number of zero roots (ZERO_ROOT rule of statespace)."""
    scale = max(np.median(np.abs(lam)), 1.0)
    zero = np.abs(lam) <= statespace.ZERO_ROOT * scale
    lam = lam[~zero & (lam.imag > 0)]
    return lam[np.argsort(np.abs(lam))][:count], int(zero.sum())


def sort_roots(lam: np.ndarray) -> np.ndarray:
    """By |lambda| (rounded to 1e-6 1/s), then Im: conjugate pairs in a fixed order."""
    return lam[np.lexsort((lam.imag, np.round(np.abs(lam), 6)))]


def dc_gain(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> np.ndarray:
    return -C @ np.linalg.solve(A, B) if A.size else np.zeros((C.shape[0], B.shape[1]))


@pytest.fixture(scope="module")
def hub_models() -> dict[float, statespace.LinearModel]:
    """The part-1 scenes, linearised once: {J_h / J_beam: model} (0: pinned-free, r = 0)."""
    return {ratio: statespace.linearize(hub_scene(ratio, r=0.0 if ratio == 0 else R))
            for ratio in (0.0, 1.0, 10.0, 1e6)}


# --- 1. hub with appendage ----------------------------------------------------------------


@pytest.mark.parametrize("ratio", [1.0, 10.0])
@pytest.mark.parametrize("solver", ["slepc", "dense"])
def test_hub_appendage_frequencies_match_exact_equation(hub_models, ratio, solver):
    model = hub_models[ratio]
    result = statespace.modes(model, 12, solver=solver)
    assert result.zero_roots == 2  # the hub angle and its rate
    assert not result.unstable.any(), result.eigenvalues
    family = families(model, result, "boom")
    in_plane, out_of_plane = result.frequency[family == "xy"][:4], result.frequency[family == "xz"][:4]
    exact = hub_appendage_frequencies(ratio * beam_inertia(), R, L, 1.0, 1.0, count=4)
    np.testing.assert_allclose(in_plane, exact, rtol=RTOL_HUB)
    # the x-z family does not feel the hub turning about z: clamped-free with E I_y = 2
    np.testing.assert_allclose(out_of_plane, hub_appendage_frequencies(np.inf, R, L, 2.0, 1.0, count=4),
                               rtol=RTOL_HUB)
    theta = model.state_names.index("joint1.theta1")
    coordinates = np.array([not n.endswith("_rate") for n in model.state_names])
    for v in result.vectors[:, family == "xz"].T:
        assert abs(v[theta]) < 1e-8 * np.abs(v[coordinates]).max()
    for v in result.vectors[:, family == "xy"].T[:4]:
        assert abs(v[theta]) > 1e-4 * np.abs(v[coordinates]).max()  # in-plane modes turn the hub


def test_hub_inertia_moves_the_in_plane_frequencies(hub_models):
    """The oracle and dolfmb agree on how much the hub matters (1 vs 10: several percent)."""
    low, high = (statespace.modes(hub_models[k], 12) for k in (1.0, 10.0))
    f_low = low.frequency[families(hub_models[1.0], low, "boom") == "xy"][:4]
    f_high = high.frequency[families(hub_models[10.0], high, "boom") == "xy"][:4]
    exact = [hub_appendage_frequencies(k * beam_inertia(), R, L, 1.0, 1.0, count=4) for k in (1.0, 10.0)]
    assert np.all(exact[0] / exact[1] - 1 > 1e-3)
    np.testing.assert_allclose(f_low / f_high, exact[0] / exact[1], rtol=2 * RTOL_HUB)


def test_pinned_free_limit_without_hub(hub_models):
    model = hub_models[0.0]
    result = statespace.modes(model, 12)
    assert result.zero_roots == 2
    family = families(model, result, "boom")
    pinned = PINNED_FREE_BETA_L**2
    np.testing.assert_allclose(result.frequency[family == "xy"][:3], pinned, rtol=RTOL_HUB)
    np.testing.assert_allclose(result.frequency[family == "xy"][:4],
                               hub_appendage_frequencies(0.0, 0.0, L, 1.0, 1.0, count=4), rtol=RTOL_HUB)


def test_clamped_free_limit_of_a_heavy_hub(hub_models):
    model = hub_models[1e6]
    result = statespace.modes(model, 12)
    assert result.zero_roots == 2
    family = families(model, result, "boom")
    np.testing.assert_allclose(result.frequency[family == "xy"][:4], CLAMPED_FREE_BETA_L**2, rtol=RTOL_HUB)
    np.testing.assert_allclose(result.frequency[family == "xz"][:4], np.sqrt(2.0) * CLAMPED_FREE_BETA_L**2,
                               rtol=RTOL_HUB)


# --- 2. rotating cantilever ------------------------------------------------------------------


def flap_chord(model: statespace.LinearModel, result: statespace.Modes) -> tuple[np.ndarray, np.ndarray]:
    family = families(model, result, "beam")
    return result.frequency[family == "xz"], result.frequency[family == "xy"]


@pytest.mark.parametrize("solver", ["slepc", "dense"])
def test_rotating_cantilever_with_stiffening_matches_tables(solver):
    model = statespace.linearize(spinning(GAMMA, True))
    assert model.A is None  # rotatory inertia off: descriptor form only
    result = statespace.modes(model, 10, solver=solver)
    assert result.zero_roots == 0 and not result.unstable.any(), result.eigenvalues
    flap, chord = flap_chord(model, result)
    np.testing.assert_allclose(flap[:3], TABLE, rtol=1.5e-5)
    np.testing.assert_allclose(flap[:3], flapwise_frequencies(GAMMA), rtol=1e-5)
    np.testing.assert_allclose(chord[:3] ** 2, flap[:3] ** 2 - GAMMA**2, rtol=2e-5)


@pytest.mark.parametrize("solver", ["slepc", "dense"])
@pytest.mark.parametrize("factor", [0.99, 1.01])
def test_rotating_cantilever_without_stiffening_diverges_past_first_frequency(factor, solver):
    """Modes.unstable marks exactly the divergent root, only once Omega > omega_0, among the 6 lowest."""
    rate = factor * EB_ROOTS[0]
    model = statespace.linearize(spinning(rate, False))
    result = statespace.modes(model, 6, solver=solver)
    flap, _ = flap_chord(model, result)
    omega_0 = flap[0]
    assert omega_0 == pytest.approx(EB_ROOTS[0], rel=1e-5)  # flapwise: not moved without stiffening
    unstable = result.eigenvalues[result.unstable]
    if factor < 1:
        assert unstable.size == 0, result.eigenvalues
    else:
        assert unstable.size == 1, result.eigenvalues
        assert unstable[0].real ** 2 == pytest.approx(rate**2 - omega_0**2, abs=2e-6 * omega_0**2)


# --- 3. eig(A) against modes ----------------------------------------------------------------


@pytest.fixture(scope="module")
def timoshenko_models() -> dict[str, statespace.LinearModel]:
    return {"rest": statespace.linearize(timoshenko_hub()),
            "spin": statespace.linearize(timoshenko_hub(rate=0.5, cells=8, degree=4))}


@pytest.mark.parametrize("solver", ["slepc", "dense"])
@pytest.mark.parametrize("state", ["rest", "spin"])
def test_state_matrix_eigenvalues_equal_modes(timoshenko_models, state, solver):
    model = timoshenko_models[state]
    assert model.A is not None
    np.testing.assert_allclose(model.E @ model.A, model.A_d, rtol=0, atol=1e-12 * np.abs(model.A_d).max())
    reference, zeros = vibration_roots(np.linalg.eigvals(model.A), 6)
    result = statespace.modes(model, 6, solver=solver)
    assert zeros == result.zero_roots == 2
    np.testing.assert_allclose(result.eigenvalues, reference, rtol=1e-7)
    # undamped, conservative (a free steady spin): no root may count as unstable
    assert not result.unstable.any(), result.eigenvalues


# --- 4. linear against nonlinear response ---------------------------------------------------------


PULSE_T, RESPONSE_DT, RESPONSE_T = 1.0, 0.01, 2.0


def pulse(a: float):
    def torque(t, state=None):
        return a * np.sin(np.pi * t / PULSE_T) ** 2 if t < PULSE_T else 0.0
    return torque


def response_scene(a: float, offset: float) -> Scene:
    return hub_scene(1.0, cells=4, degree=3, offset=offset, torque=pulse(a),
                     solver=Solver(t_end=RESPONSE_T, dt=RESPONSE_DT, method="midpoint"))


def nonlinear_response(a: float, offset: float) -> np.ndarray:
    """(hub angle, tip u_y) over time from the full equations."""
    out = simulate(response_scene(a, offset), progress=False)
    names = [str(n) for n in out["joint_names"]]
    bodies = [str(n) for n in out["body_names"]]
    return np.column_stack([out["joint_angles"][:, names.index("joint1.theta1")],
                            out["tip_u"][:, bodies.index("boom"), 1]])


def linear_response(model: statespace.LinearModel, a: float) -> np.ndarray:
    """The same outputs of E x' = A_d x + B_d u by the implicit midpoint rule with the same step."""
    dt, n = RESPONSE_DT, round(RESPONSE_T / RESPONSE_DT)
    b = model.B_d[:, model.input_names.index("joint1.torque1")]
    lu = scipy.linalg.lu_factor(model.E - 0.5 * dt * model.A_d)
    explicit = model.E + 0.5 * dt * model.A_d
    torque = pulse(a)
    x, states = np.zeros(model.E.shape[0]), []
    for k in range(n + 1):
        states.append(x)
        x = scipy.linalg.lu_solve(lu, explicit @ x + dt * b * torque((k + 0.5) * dt))
    C = model.C[[model.output_names.index("joint1.theta1"), model.output_names.index("boom.tip.u_y")]]
    return np.array(states) @ C.T


@pytest.mark.parametrize("offset, amplitudes, order", [(0.2, (0.04, 0.02), 2), (0.0, (0.25, 0.125), 3)])
def test_linear_model_response_error_is_higher_order_in_amplitude(offset, amplitudes, order):
    """Offset mount: error ~ a^2; radial (mirror-symmetric) mount: odd response, error ~ a^3."""
    model = statespace.linearize(response_scene(amplitudes[0], offset))
    assert model.u0[model.input_names.index("joint1.torque1")] == 0.0
    nonlinear = [nonlinear_response(a, offset) for a in amplitudes]
    linear = [linear_response(model, a) for a in amplitudes]
    assert nonlinear[0].shape == linear[0].shape
    errors = [np.abs(n - lin).max(axis=0) for n, lin in zip(nonlinear, linear)]
    size = np.abs(nonlinear[0]).max(axis=0)
    assert np.all(errors[0] < 1e-2 * size), (errors[0], size)  # a small pulse: the linear model is close
    np.testing.assert_allclose(errors[0] / errors[1], 2.0**order, atol=0.1 if order == 2 else 0.2)
    # the responses scale as a up to that error: nl(a) - 2 nl(a/2) = e(a) (1 - 2^(1-order))
    np.testing.assert_allclose(np.abs(nonlinear[0] - 2 * nonlinear[1]).max(axis=0),
                               errors[0] * (1 - 2.0 ** (1 - order)), rtol=0.1)
    np.testing.assert_array_less(1e-3 * size, np.abs(linear[0]).max(axis=0))  # both outputs respond


# --- 5. Jacobians against finite differences; the operating point ----------------------------


def test_jacobians_match_central_differences_of_the_residual():
    from mpi4py import MPI

    from dolfmb.integrate import Integrator
    from dolfmb.system import System

    scene = timoshenko_hub(rate=0.5, cells=3, degree=2)
    model = statespace.linearize(scene)
    assert abs(model.hold_forces["joint1.dtheta1"]) < 1e-9  # a free steady spin needs no torque
    system = System(timoshenko_hub(rate=0.5, cells=3, degree=2), MPI.COMM_SELF, conservative=False)
    integrator = Integrator(system)
    ev = statespace._Evaluator(integrator)
    try:
        integrator.set_time(0.0)
        statespace.operating_point(ev, system)
        free = statespace._free_indices(system)
        assert np.array_equal(free, model.free)
        y0, ydot0 = ev.Y.getArray().copy(), ev.Ydot.getArray().copy()
        np.testing.assert_array_equal(y0[free], model.x0)
        assert np.any(ydot0 != 0.0)  # the hub angle advances: dtheta/dt = 0.5

        def jacobian(vec, base, h):
            J = np.zeros((free.size, free.size))
            for col, i in enumerate(free):
                sides = []
                for sign in (1.0, -1.0):
                    v = base.copy()
                    v[i] += sign * h
                    vec.setArray(v)
                    sides.append(ev.residual()[free])
                J[:, col] = (sides[0] - sides[1]) / (2 * h)
            vec.setArray(base)
            return J

        def worst_column(J, exact):
            return (np.abs(J - exact).max(axis=0) / np.maximum(np.abs(exact).max(axis=0), 1e-300)).max()

        errors = [worst_column(jacobian(ev.Y, y0, h), -model.A_d) for h in (1e-4, 1e-5, 1e-6)]
        ratios = np.array(errors[:-1]) / np.array(errors[1:])
        assert np.all(np.abs(ratios - 100) < 20), (errors, ratios)  # O(h^2): the derivative is right
        assert errors[-1] < 1e-6, errors
        J_rate = jacobian(ev.Ydot, ydot0, 1e-2)  # F is affine in dy/dt: any step
        assert np.abs(J_rate - model.E).max() < 1e-8 * np.abs(model.E).max()
        assert worst_column(J_rate, model.E) < 1e-7
        F_u = []
        for _, const in system.inputs():
            u = float(const.value)
            const.value = u + 0.5
            plus = ev.residual()[free]
            const.value = u - 0.5
            minus = ev.residual()[free]
            const.value = u
            F_u.append(plus - minus)
        np.testing.assert_allclose(np.array(F_u).T, -model.B_d, rtol=0, atol=1e-12 * np.abs(model.B_d).max())
    finally:
        ev.destroy()
        integrator.destroy()


def spinning_tip_deflection(rate: float, d: float) -> float:
    """Steady in-plane tip deflection of a beam at offset d from the spin axis, stiffening off.

    E I w'''' = rho A Omega^2 (d + w) (units rho A = E I = L = 1): w = -d + a cosh kx + b sinh kx
    + c cos kx + e sin kx, k^4 = Omega^2, w(0) = w'(0) = 0, w''(1) = w'''(1) = 0."""
    k = np.sqrt(rate)
    ch, sh, c, s = np.cosh(k), np.sinh(k), np.cos(k), np.sin(k)
    M = np.array([[1, 0, 1, 0], [0, 1, 0, 1], [ch, sh, -c, -s], [sh, ch, s, -c]])
    a, b, cc, e = np.linalg.solve(M, [d, 0.0, 0.0, 0.0])
    return -d + a * ch + b * sh + cc * c + e * s


def test_steady_spin_of_an_offset_appendage_is_the_exact_deflection():
    """Euler-Bernoulli hub spinning at 0.5 rad/s, appendage 0.2 off the radius: bent steady state."""
    model = statespace.linearize(hub_scene(1.0, cells=4, degree=3, rate=0.5, offset=0.2))
    tip = model.x0[model.state_names.index("boom.tip.u_y")]
    assert tip == pytest.approx(spinning_tip_deflection(0.5, 0.2), rel=2e-6)
    assert abs(model.hold_forces["joint1.dtheta1"]) < 1e-9


# --- 6. the commands --------------------------------------------------------------------


HUB_TOML = """\
name = "hub"
[model]
shear = false
rotatory_inertia = {rotatory}
[base]
kind = "revolute"
axes = [[0, 0, 1]]
[[bodies]]
kind = "rigid"
name = "hub"
mass = 1.0
inertia = [[{J!r}, 0, 0], [0, {J!r}, 0], [0, 0, {J!r}]]
next_hinge = [0.2, 0, 0]
[[bodies]]
kind = "flexible"
name = "boom"
length = 1.0
cells = 3
degree = 3
rho = 100.0
A = 0.01
E = 1e10
G = 4e9
Iy = 2e-10
Iz = 1e-10
[[hinges]]
kind = "fixed"
"""


def write_scene(tmp_path: Path, rotatory: bool = True) -> Path:
    path = tmp_path / ("hub.toml" if rotatory else "hub_massless_sections.toml")
    path.write_text(HUB_TOML.format(rotatory=str(rotatory).lower(), J=beam_inertia()))
    return path


def dolfmb_cli(*args) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    return subprocess.run([sys.executable, "-m", "dolfmb", *map(str, args)], capture_output=True, text=True,
                          env=env, timeout=300, check=False)


@pytest.fixture(scope="module")
def cli_scene(tmp_path_factory):
    from dolfmb.scene import load_scene

    path = write_scene(tmp_path_factory.mktemp("cli"))
    return path, statespace.linearize(load_scene(path))


def test_cli_modes_json_equals_python(cli_scene):
    path, model = cli_scene
    res = dolfmb_cli("modes", path, "-n", 4, "--json")
    assert res.returncode == 0, res.stderr
    data = json.loads(res.stdout)
    expected = statespace.modes(model, 4)
    assert data["zero_roots"] == expected.zero_roots == 2
    assert [m["mode"] for m in data["modes"]] == [1, 2, 3, 4]
    assert all(m["kind"] == "vibration" for m in data["modes"])
    omega = np.array([m["omega_rad_s"] for m in data["modes"]])
    np.testing.assert_allclose(omega, expected.frequency, rtol=1e-10)
    np.testing.assert_allclose([m["frequency_hz"] for m in data["modes"]], omega / (2 * np.pi), rtol=1e-12)
    np.testing.assert_allclose([complex(*m["eigenvalue"]) for m in data["modes"]], expected.eigenvalues,
                               rtol=1e-10)
    # and they are the hub's: first in-plane mode against the exact value (3 x P3: 1e-4)
    assert omega[0] == pytest.approx(hub_appendage_frequencies(beam_inertia(), R, L, 1.0, 1.0, 1)[0], rel=1e-4)


def test_cli_linearize_writes_a_named_state_space_model(cli_scene, tmp_path):
    import scipy.signal

    path, model = cli_scene
    out = tmp_path / "ss.npz"
    res = dolfmb_cli("linearize", path, "-o", out, "--modes", 2)
    assert res.returncode == 0, res.stderr
    with np.load(out) as data:
        A, B, C, D = (data[k] for k in "ABCD")
        names = {k: [str(n) for n in data[k]] for k in ("state_names", "input_names", "output_names")}
        reduced = {k: data[k] for k in ("Ar", "Br", "Cr", "truncation_bound")}
    system = scipy.signal.StateSpace(A, B, C, D)
    assert system.A.shape == (len(names["state_names"]),) * 2
    assert (system.B.shape[1], system.C.shape[0]) == (len(names["input_names"]), len(names["output_names"]))
    assert names["input_names"] == ["joint1.torque1"]
    assert {"joint1.theta1", "boom.tip.u_y"} <= set(names["output_names"])
    assert names["state_names"] == model.state_names
    np.testing.assert_array_equal(A, model.A)
    np.testing.assert_array_equal(D, 0.0)
    r, bound = statespace.truncate(model, 2)
    assert reduced["Ar"].shape == r.A.shape == (6, 6)  # 2 zero roots + 2 modes
    assert float(reduced["truncation_bound"]) == pytest.approx(bound, rel=1e-12)
    np.testing.assert_allclose(sort_roots(np.linalg.eigvals(reduced["Ar"])), sort_roots(np.linalg.eigvals(r.A)),
                               rtol=1e-9, atol=1e-9)


def test_cli_modes_png_renders_each_mode(cli_scene, tmp_path):
    import matplotlib.image

    path, _ = cli_scene
    res = dolfmb_cli("modes", path, "-n", 2, "--png", tmp_path / "shapes")
    assert res.returncode == 0, res.stderr
    images = []
    for k in (1, 2):
        png = tmp_path / "shapes" / f"mode_{k}.png"
        assert png.is_file(), res.stdout
        image = matplotlib.image.imread(png)[..., :3]
        background = image[0, 0]
        drawn = np.any(np.abs(image - background) > 0.1, axis=-1)
        assert drawn.mean() > 0.01, f"{png} is (almost) blank"
        assert len(np.unique(image.reshape(-1, 3)[drawn.ravel()], axis=0)) > 10
        images.append(image)
    assert not np.array_equal(images[0], images[1])  # two different shapes


def test_cli_sparse_triplets_rebuild_the_descriptor_matrices(cli_scene, tmp_path):
    import scipy.sparse

    path, model = cli_scene
    out = tmp_path / "sparse.npz"
    res = dolfmb_cli("linearize", path, "-o", out, "--sparse")
    assert res.returncode == 0, res.stderr
    with np.load(out) as data:
        assert "A" not in data and "E" not in data  # no dense state form
        for key in ("E", "A_d", "B_d"):
            shape = tuple(data[f"{key}_shape"])
            rebuilt = scipy.sparse.csr_matrix((data[f"{key}_data"], data[f"{key}_indices"], data[f"{key}_indptr"]),
                                              shape=shape).toarray()
            np.testing.assert_array_equal(rebuilt, getattr(model, key))


@pytest.mark.parametrize("args, names", [
    (("modes", "{scene}", "-n", "0"), "-n"),
    (("modes", "{scene}", "--target", "nan"), "target"),
    (("linearize", "{scene}", "-o", "{tmp}/x.npz", "--modes", "99"), "99"),
    (("linearize", "{massless}", "-o", "{tmp}/x.npz", "--modes", "1"), "rotatory_inertia"),
    (("modes", "{tmp}/missing.toml"), "missing.toml"),
], ids=["count-0", "target-nan", "modes-out-of-range", "modes-without-state-form", "missing-file"])
def test_cli_bad_input_is_one_line_and_exit_code_2(tmp_path, args, names):
    values = {"scene": write_scene(tmp_path), "massless": write_scene(tmp_path, rotatory=False), "tmp": tmp_path}
    res = dolfmb_cli(*(a.format(**values) for a in args))
    assert res.returncode == 2, res.stderr
    assert "Traceback" not in res.stderr, res.stderr
    errors = [line for line in res.stderr.splitlines() if "error:" in line]
    assert len(errors) == 1 and errors[0].startswith("dolfmb"), res.stderr
    assert names in errors[0], res.stderr


# --- 7. modal truncation ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def clamped_model() -> statespace.LinearModel:
    return statespace.linearize(clamped_beam())


def test_truncate_keeps_the_lowest_roots_and_bounds_exactly_the_static_error(clamped_model):
    model = clamped_model
    lam, V = np.linalg.eig(model.A)
    assert np.abs(lam).min() > 1.0  # clamped: A is regular, no zero roots
    W = np.linalg.inv(V)
    order = np.argsort(np.abs(lam))
    static = [-(model.C @ V[:, [i]]) @ (W[[i]] @ model.B) / lam[i] for i in range(lam.size)]
    dc = dc_gain(model.A, model.B, model.C)
    scale = np.abs(dc).max()
    kept_roots = sort_roots(lam)
    bounds = []
    for k in range(9):
        reduced, bound = statespace.truncate(model, k)
        assert reduced.A.shape == (2 * k, 2 * k)
        np.testing.assert_allclose(sort_roots(np.linalg.eigvals(reduced.A)), kept_roots[:2 * k], rtol=1e-9)
        dc_r = dc_gain(reduced.A, reduced.B, reduced.C)
        assert np.linalg.norm(dc - dc_r, 2) == pytest.approx(bound, abs=2e-7 * scale)
        neglected = sum(static[i] for i in order[2 * k:]).real
        np.testing.assert_allclose(dc_r + neglected, dc, rtol=0, atol=1e-6 * scale)
        bounds.append(bound)
    bounds = np.array(bounds)
    assert bounds[0] == pytest.approx(np.linalg.norm(dc, 2), abs=2e-7 * scale)  # k = 0: nothing kept
    assert np.all(bounds[1:] <= bounds[:-1] * (1 + 1e-9)), bounds
    assert bounds[-1] < 1e-2 * bounds[0], bounds


def test_truncate_with_zero_roots_keeps_them(timoshenko_models):
    model = timoshenko_models["rest"]
    lam = sort_roots(np.linalg.eigvals(model.A))
    for k in (1, 2, 3):
        reduced, bound = statespace.truncate(model, k)
        roots = sort_roots(np.linalg.eigvals(reduced.A))
        assert reduced.A.shape == (2 + 2 * k,) * 2
        assert np.all(np.abs(roots[:2]) < 1e-9 * np.abs(lam[2]))  # the hub angle and rate
        np.testing.assert_allclose(roots[2:], lam[2:2 + 2 * k], rtol=1e-9)
        assert bound > 0.0


def test_truncate_with_repeated_frequencies():
    """A symmetric section (I_y = I_z): in-plane and out-of-plane frequencies coincide.

    The reduced model must keep at least k modes, all of them among the lowest roots of A,
    and its static error must still be the bound."""
    model = statespace.linearize(clamped_beam(Iy=1e-6))
    lam = sort_roots(np.linalg.eigvals(model.A))
    dc = dc_gain(model.A, model.B, model.C)
    for k in (1, 2, 3, 4):
        reduced, bound = statespace.truncate(model, k)
        n = reduced.A.shape[0]
        assert n >= 2 * k, (k, n)
        np.testing.assert_allclose(np.sort(np.abs(np.linalg.eigvals(reduced.A))), np.sort(np.abs(lam[:n])),
                                   rtol=1e-7)
        assert np.linalg.norm(dc - dc_gain(reduced.A, reduced.B, reduced.C), 2) == pytest.approx(
            bound, abs=2e-7 * np.abs(dc).max())
