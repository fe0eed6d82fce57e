"""Exact tip frames (issue 10, item 1) against an independent planar chain with exact rotations.

The oracle, ``tests/reference/planar_chain.py``, is a Lagrangian Ritz model of
a planar chain of Timoshenko links written from the energies (numpy/scipy,
nothing from dolfmb): link i+1 rides on the displaced tip of link i, turned
by the exact rotation of its tip section, phi_{i+1} = phi_i + psi_i(l) +
theta_{i+1}; DOP853 at rtol 1e-11 on 2 cells of degree 7 per link.

The arm: two links (1.0 m and 0.8 m) with rho A = 2 kg/m, rho I = 0.02 kg m,
E I = 20 N m^2, k G A = 1000 N (first clamped bending mode ~11 rad/s, shear
modes from ~220 rad/s, so the oracle resolves them), revolute base and elbow
about z, in the plane of gravity. Three motions, 0.5 s each:

* ``torque``: from rest, torques 0.5 and -0.2 N m times (1 - cos 6t)^3;
* ``rates``: started with hinge rates 0.5 and -1.0 rad/s, no load;
* ``hanging``: from the hanging equilibrium (theta_1 = -pi/2) under gravity
  9.81 m/s^2, torques 2.0 and -0.5 N m times (1 - cos 6t)^3: gravity on the
  forearm loads the elbow through its rotation.

Convergence of dolfmb (exact frames, generalized-alpha rho_inf = 0.9) to the
oracle, max over the run of |theta - theta_ref| (rad):

    case      4 x P3, dt 1e-3   4 x P3, 5e-4   8 x P3, 1e-3   4 x P4, 1e-3   4 x P4, 5e-4
    torque    1.14e-6           2.65e-7        1.17e-6        1.17e-6        2.93e-7
    rates     2.59e-7           1.73e-7        3.24e-7        -              1.14e-7
    hanging   2.45e-6           6.14e-7        2.44e-6        2.44e-6        -

second order in dt and converged in space at 4 x P3; the tip deflections
follow (torque 4.4e-8 m, rates 1.5e-7 m, hanging 3.9e-7 m at 4 x P3, dt 5e-4).
The test runs 4 x P3 at dt = 5e-4 with the issue's tolerances: hinge angles
1e-6 rad, tip deflection and rotation 1e-6 (relative to the link length).

The paper's frames E = I - skew(psi) miss a first-order term of these
motions: at 4 x P3, dt = 1e-3, 9.9e-5 rad (torque), 5.3e-6 rad (rates) and
0.12 rad (hanging: the forearm's gravity load through the elbow's rotation);
the test asks them to be at least 10 times as far from the oracle as the
exact frames.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import dolfmb  # noqa: F401  (loads the wheel's PETSc before dolfinx)
from dolfmb.scene import Base, FlexibleBody, Joint, Model, Scene, Solver

from tests.reference import planar_chain

LENGTHS = (1.0, 0.8)  # m
SECTION = dict(rho=2.0, A=1.0, E=2000.0, G=1000.0, Iy=0.01, Iz=0.01, J=0.02, ky=1.0, kz=1.0)  # rho A = 2 kg/m,
# rho I = 0.02 kg m, E I = 20 N m^2, k G A = 1000 N
GRAVITY = 9.81  # m/s^2
T_END = 0.5  # s
CASES = {  # torque amplitudes (N m), initial hinge angles (rad) and rates (rad/s), gravity
    "torque": ((0.5, -0.2), (0.0, 0.0), (0.0, 0.0), False),
    "rates": (None, (0.0, 0.0), (0.5, -1.0), False),
    "hanging": ((2.0, -0.5), (-math.pi / 2, 0.0), (0.0, 0.0), True),
}


class SmoothTorque:
    """``amplitude (1 - cos 6t)^3`` (N m): value and first five derivatives vanish at t = 0."""

    def __init__(self, amplitude: float):
        self.amplitude = amplitude

    def __call__(self, t: float, state=None) -> float:
        return self.amplitude * (1.0 - math.cos(6.0 * t)) ** 3


def planar_arm(case: str, frames: str, dt: float, cells: int = 4, degree: int = 3) -> Scene:
    torques, angles, rates, gravity = CASES[case]
    bodies = [FlexibleBody(name=f"link{k + 1}", length=length, cells=cells, degree=degree, **SECTION)
              for k, length in enumerate(LENGTHS)]
    laws = [None, None] if torques is None else [(SmoothTorque(a),) for a in torques]
    joints = [Joint(kind="revolute", axes=((0, 0, 1),), angles=(angles[k],), rates=(rates[k],), torques=laws[k])
              for k in range(2)]
    return Scene(name=f"planar arm, {case}", model=Model(gravity=(0.0, -GRAVITY if gravity else 0.0, 0.0),
                                                          tip_frames=frames),
                 base=Base(kind="revolute", joint=joints[0]), bodies=bodies, hinges=joints[1:],
                 solver=Solver(t_end=T_END, dt=dt, method="alpha"))


def oracle(case: str, t: np.ndarray) -> dict:
    torques, angles, rates, gravity = CASES[case]
    links = [planar_chain.Link(length=length, mu=2.0, J=0.02, EI=20.0, kGA=1000.0, cells=2, degree=7)
             for length in LENGTHS]
    chain = planar_chain.Chain(links, gravity=(0.0, -GRAVITY if gravity else 0.0),
                               torques=None if torques is None else [SmoothTorque(a) for a in torques])
    return planar_chain.simulate(chain, T_END, angles, rates, t_eval=np.minimum(t, T_END), rtol=1e-11, atol=1e-13)


def errors(result: dict, reference: dict) -> tuple[float, float, float]:
    """Max over the run of the hinge-angle error (rad), tip deflection error (m) and tip rotation error."""
    return (np.abs(result["joint_angles"] - reference["theta"]).max(),
            np.abs(result["tip_u"][:, :, 1] - reference["tip_v"]).max(),
            np.abs(result["tip_psi"][:, :, 2] - reference["tip_psi"]).max())


# one case in the default suite (~70 s each); all three under -m slow
@pytest.mark.parametrize("case", [pytest.param(case, marks=() if case == "torque" else pytest.mark.slow)
                                  for case in CASES])
def test_exact_tip_frames_converge_to_the_planar_chain_with_exact_rotations(case, monkeypatch):
    import dolfmb.simulate as simulate_module
    from dolfmb.bodysystem import BodySystem

    exact = simulate_module.simulate(planar_arm(case, "exact", 5e-4), progress=False)
    reference = oracle(case, exact["t"])
    angle, deflection, rotation = errors(exact, reference)
    assert angle <= 1e-6, angle
    assert deflection <= 1e-6 * min(LENGTHS), deflection
    assert rotation <= 1e-6, rotation
    assert np.abs(reference["tip_v"]).max() > 1e-4  # the links bend
    # the paper's frames, on the body-local system too (the whole-chain forms would compile for a minute)
    monkeypatch.setattr(simulate_module, "build_system",
                        lambda scene, comm, conservative: BodySystem(scene, comm, conservative=conservative))
    paper = simulate_module.simulate(planar_arm(case, "paper", 5e-4), progress=False)
    assert errors(paper, reference)[0] >= 10 * angle
