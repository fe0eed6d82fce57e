"""Internal loads (issue 12, item 1, the section resultants): the channels ``section_forces`` (N, Q_y, Q_z)
and ``section_moments`` (T, M_y, M_z) at the centreline nodes, body axes, from the constitutive relations
of the FE fields (``forms.section_resultants``).

References in closed form, for static solutions the elements hold exactly (P3/P4):

* a cantilever under a dead tip load P (the weight of a rigid tip body) and its own weight q:
  Q_y(x) = -(P + q (L - x)), M_z(x) = -(P (L - x) + q (L - x)^2 / 2), on the whole-chain system (paper's tip
  frames) and the body-local one (exact frames) alike;
* a cantilever under a distributed force q_z and torque m_x: Q_z = q_z (L - x), M_y = -q_z (L - x)^2 / 2
  (the rotation psi_y turns z towards x: psi_y ~ -u_z'), T = m_x (L - x);
* a blade spinning at Omega about an axis through its root (static relative equilibrium, axial field on):
  the extensible bar N' = -rho A Omega^2 (x + u_x), N = E A u_x', u_x(0) = N(L) = 0, so
  N(x) = E A (cos(k x) / cos(k L) - 1), k = Omega sqrt(rho / E) - the centrifugal force of the
  stretched blade (1.6e-6 more than rho A Omega^2 L^2 / 2, the blade's strain). u_x is not a polynomial
  here: the tension's error (of the root tension, max over the nodes) is the P3 elements' in u_x',
  9.0e-10 with 4 cells, 1.3e-10 with 8 (h^2.8; the same with newton_tol = 0); the test runs 8 cells and
  asks 5e-10.

Measured on the tip load: 5.6e-14 of P + q L in Q_y, 1.0e-13 of P L in M_z, both systems (tolerance 1e-11
relative, round-off).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import dolfmb  # noqa: F401  (loads the wheel's PETSc before dolfinx)
from dolfmb.scene import (Base, DistributedLoad, FlexibleBody, Joint, Model, RigidBody, Scene, Solver,
                          TimeLaw)
from dolfmb.simulate import simulate

GRAVITY = 9.81
SECTION = dict(rho=2.0, A=1.0, E=2000.0, G=1000.0, Iy=0.01, Iz=0.01, J=0.02, ky=1.0, kz=1.0)


def beam_values(r: dict, body: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """x (m, the centreline of an unrotated clamped body), section forces and moments of ``body`` at t = 0."""
    inside = r["centreline_body"] == body
    return r["centreline"][0][inside, 0], r["section_forces"][0][inside], r["section_moments"][0][inside]


@pytest.mark.parametrize("frames", ["paper", "exact"])
def test_cantilever_under_a_tip_load_and_its_weight(frames):
    P, L = 3.0, 1.0
    beam = FlexibleBody(name="beam", length=L, cells=2, degree=4, **SECTION)
    weight = RigidBody(name="weight", mass=P / GRAVITY, inertia=np.diag([1e-6] * 3).tolist())
    scene = Scene(model=Model(gravity=(0.0, -GRAVITY, 0.0), tip_frames=frames), base=Base(kind="clamped"),
                  bodies=[beam, weight], hinges=[Joint(kind="fixed")], solver=Solver(kind="static", t_end=0.01, dt=1e-3))
    r = simulate(scene, progress=False)
    q = SECTION["rho"] * SECTION["A"] * GRAVITY
    u_tip = r["tip_u"][0, 0, 1]
    x, forces, moments = beam_values(r)
    # the loads act on the deflected beam: the tip weight's arm is L + u_x(L) = L (no axial field), and the
    # beam's own weight acts at x + 0; the small deflection does not enter the moments about z
    assert np.allclose(forces[:, 1], -(P + q * (L - x)), rtol=1e-11, atol=1e-11)
    assert np.allclose(moments[:, 2], -(P * (L - x) + q * (L - x) ** 2 / 2), rtol=1e-11, atol=1e-11)
    assert np.abs(forces[:, [0, 2]]).max() < 1e-12 and np.abs(moments[:, :2]).max() < 1e-12
    assert u_tip < -0.01  # it bends, visibly
    assert not r["section_forces"][0][r["centreline_body"] == 1].any()  # a rigid body has no sections: zeros


def test_cantilever_under_a_distributed_force_and_torque():
    qz, mx, L = 5.0, 2.0, 1.0
    scene = Scene(base=Base(kind="clamped"), bodies=[FlexibleBody(name="beam", length=L, cells=2, degree=4, **SECTION)],
                  loads=[DistributedLoad(body="beam", force=(0.0, 0.0, qz), torque=(mx, 0.0, 0.0))],
                  solver=Solver(kind="static", t_end=0.01, dt=1e-3))
    x, forces, moments = beam_values(simulate(scene, progress=False))
    assert np.allclose(forces[:, 2], qz * (L - x), rtol=1e-11, atol=1e-11)
    assert np.allclose(moments[:, 1], -qz * (L - x) ** 2 / 2, rtol=1e-11, atol=1e-11)
    assert np.allclose(moments[:, 0], mx * (L - x), rtol=1e-11, atol=1e-11)


SPIN = dict(Omega=5.0, L=2.0, rho=2700.0, E=7e10)  # rad/s, m, kg/m^3, Pa; A = 1e-3 m^2


def spinning_blade(joint_loads: bool = False) -> Scene:
    """A blade on a hub spinning at SPIN["Omega"] about z, in its static relative equilibrium."""
    blade = FlexibleBody(name="blade", length=SPIN["L"], cells=8, degree=3, rho=SPIN["rho"], A=1e-3, E=SPIN["E"],
                         G=2.6e10, Iy=1e-8, Iz=1e-7, J=1e-8)
    return Scene(model=Model(axial=True, geometric_stiffening=True), bodies=[blade],
                 base=Base(kind="prescribed", attitude_axis=(0.0, 0.0, 1.0),
                           attitude_law=TimeLaw("rate", rate=SPIN["Omega"])),
                 solver=Solver(kind="static", t_end=0.01, dt=1e-3, joint_loads=joint_loads))


def test_spinning_blade_tension_is_the_centrifugal_force_of_the_stretched_blade():
    Omega, L, rho, E = SPIN["Omega"], SPIN["L"], SPIN["rho"], SPIN["E"]
    r = simulate(spinning_blade(), progress=False)
    inside = r["centreline_body"] == 0
    centre = r["centreline"][0][inside]
    k = Omega * math.sqrt(rho / E)
    # a node at x is at the radius x + u_x(x) = sin(k x) / (k cos(k L)) (the hub turns it, the radius stays)
    x = np.arcsin(np.hypot(centre[:, 0], centre[:, 1]) * k * math.cos(k * L)) / k
    tension = r["section_forces"][0][inside, 0]
    exact = E * 1e-3 * (np.cos(k * x) / math.cos(k * L) - 1.0)
    root, tip = np.argmin(x), np.argmax(x)
    assert abs(x[root]) < 1e-12 and abs(x[tip] - L) < 1e-9
    assert np.abs(tension - exact).max() < 5e-10 * exact[root]  # the FE error of u_x', h^3: see the docstring
    assert tension[root] / (rho * 1e-3 * Omega**2 * L**2 / 2) - 1.0 > 1e-6  # the stretch's share
