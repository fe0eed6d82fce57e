"""The centreline field channels (issue 12, items 2-3): ``centreline_u``, ``centreline_psi`` (body axes, the
FE fields' nodal values) and ``centreline_rigid`` (the chain with every elastic coordinate zero).

* A cantilever under a dead tip load P and its weight q (P4 elements hold the static Timoshenko solution
  exactly): M_z = E I psi_z' = -(P (L - x) + q (L - x)^2 / 2) and Q_y = k G A (u_y' - psi_z) =
  -(P + q (L - x)) integrate, with u_y(0) = psi_z(0) = 0, to the closed forms below; the rigid chain is
  the straight beam (x, 0, 0). Both systems (paper frames: whole chain, exact frames: body-local).
* A moving two-link arm: the rows of each body's tip are ``tip_u`` / ``tip_psi`` exactly; body 1's frame
  does not depend on the elastic coordinates, so ``centreline - centreline_rigid`` = C1^T ``centreline_u``
  there; the rigid chain keeps every body straight and of its length and joined at the hinge, pointing
  where the hinge angles alone say (the centreline is R_o + A^T (x + u_x, u_y, u_z) in numpy); and the
  recording (which sets the elastic state to zero for the rigid chain and restores it) leaves the motion
  bit for bit as it is: a run recording every step and one recording every third agree exactly.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import dolfmb  # noqa: F401  (loads the wheel's PETSc before dolfinx)
from dolfmb.scene import Base, FlexibleBody, Joint, Model, RigidBody, Scene, Solver
from dolfmb.simulate import simulate
from tests.scenes import loaded_arm
from tests.test_internal_loads import GRAVITY, SECTION


@pytest.mark.parametrize("frames", ["paper", "exact"])
def test_cantilever_fields_are_the_closed_form(frames):
    P, L = 3.0, 1.0
    beam = FlexibleBody(name="beam", length=L, cells=2, degree=4, **SECTION)
    weight = RigidBody(name="weight", mass=P / GRAVITY, inertia=np.diag([1e-6] * 3).tolist())
    scene = Scene(model=Model(gravity=(0.0, -GRAVITY, 0.0), tip_frames=frames), base=Base(kind="clamped"),
                  bodies=[beam, weight], hinges=[Joint(kind="fixed")],
                  solver=Solver(kind="static", t_end=0.01, dt=1e-3))
    r = simulate(scene, progress=False)
    q = SECTION["rho"] * SECTION["A"] * GRAVITY
    EI, kGA = SECTION["E"] * SECTION["Iz"], SECTION["ky"] * SECTION["G"] * SECTION["A"]
    inside = r["centreline_body"] == 0
    x = r["centreline_rigid"][0][inside, 0]
    assert x.size == 9 and x[0] == 0.0 and abs(x[-1] - L) < 1e-15 and np.all(np.diff(x) > 0)  # 2 P4 cells
    psi_z = -(P * (L * x - x**2 / 2) + q * (L**3 - (L - x) ** 3) / 6) / EI
    u_y = (-(P * (L * x**2 / 2 - x**3 / 6) + q * (L**3 * x / 6 + ((L - x) ** 4 - L**4) / 24)) / EI
           - (P * x + q * (L * x - x**2 / 2)) / kGA)
    u, psi = r["centreline_u"][0][inside], r["centreline_psi"][0][inside]
    scale_u, scale_psi = np.abs(u_y).max(), np.abs(psi_z).max()
    assert scale_u > 0.01  # it bends, visibly
    assert np.abs(u[:, 1] - u_y).max() < 1e-11 * scale_u, np.abs(u[:, 1] - u_y).max() / scale_u
    assert np.abs(psi[:, 2] - psi_z).max() < 1e-11 * scale_psi
    assert np.abs(u[:, [0, 2]]).max() < 1e-14 and np.abs(psi[:, :2]).max() < 1e-14
    # the rigid chain: the straight beam, and the rigid tip body at its undeformed tip
    assert np.abs(r["centreline_rigid"][0][inside][:, 1:]).max() == 0.0
    assert np.allclose(r["centreline_rigid"][0][~inside], [[L, 0.0, 0.0]] * 2, rtol=0, atol=1e-15)
    assert np.abs(r["centreline"][0][inside] - r["centreline_rigid"][0][inside] - u).max() < 1e-15
    assert not r["centreline_u"][0][~inside].any() and not r["centreline_psi"][0][~inside].any()


@pytest.fixture(scope="module")
def arm_runs():
    scene = loaded_arm(0.01, 0.09)
    every3 = dataclasses.replace(scene, solver=dataclasses.replace(scene.solver, output_every=3))
    return simulate(scene, progress=False), simulate(every3, progress=False)


def test_moving_arm_fields_and_rigid_chain(arm_runs):
    r, _ = arm_runs
    body = r["centreline_body"]
    for b in (0, 1):
        idx = np.flatnonzero(body == b)
        assert np.array_equal(r["centreline_u"][:, idx[-1]], r["tip_u"][:, b])
        assert np.array_equal(r["centreline_psi"][:, idx[-1]], r["tip_psi"][:, b])
        assert not r["centreline_u"][:, idx[0]].any()  # clamped to the frame at the hinge
        rigid = r["centreline_rigid"][:, idx]
        chord = rigid[:, -1] - rigid[:, 0]
        length = np.linalg.norm(chord, axis=1)
        assert np.allclose(length, [1.0, 0.7][b], rtol=1e-12)
        # straight: every node on the chord, at its undeformed distance from the hinge
        s = np.linspace(0.0, 1.0, idx.size)
        assert np.abs(rigid - (rigid[:, :1] + s[None, :, None] * chord[:, None, :])).max() < 1e-12
    i0, i1 = np.flatnonzero(body == 0), np.flatnonzero(body == 1)
    assert np.abs(r["centreline_rigid"][:, i0[-1]] - r["centreline_rigid"][:, i1[0]]).max() < 1e-15
    # the rigid chain's directions from the hinge angles alone: the base turns body 1 by theta about z,
    # the hinge body 2 by phi about body 1's y (right-handed: x goes to (cos phi, 0, -sin phi))
    theta, phi = r["joint_angles"][:, 0], r["joint_angles"][:, 1]
    # the base turns by 0.03 rad in 0.09 s (a transposed A would miss by 2 sin theta), the hinge stays near 0.3
    assert np.abs(theta).max() > 0.02 and np.abs(phi).min() > 0.2
    directions = {0: np.column_stack([np.cos(theta), np.sin(theta), 0.0 * theta]),
                  1: np.column_stack([np.cos(theta) * np.cos(phi), np.sin(theta) * np.cos(phi), -np.sin(phi)])}
    for b, idx in ((0, i0), (1, i1)):
        chord = r["centreline_rigid"][:, idx[-1]] - r["centreline_rigid"][:, idx[0]]
        assert np.abs(chord / [1.0, 0.7][b] - directions[b]).max() < 1e-12, b
    elastic = r["centreline"][:, i0] - r["centreline_rigid"][:, i0]
    assert np.abs(elastic).max() > 1e-2  # it bends
    assert np.abs(elastic - np.einsum("tji,tpj->tpi", r["C1"], r["centreline_u"][:, i0])).max() < 1e-15
    # body 2 is carried by body 1's deflected tip: its rigid chain is not its own frame's straight line
    assert np.abs(r["centreline"][:, i1[0]] - r["centreline_rigid"][:, i1[0]]).max() > 1e-3


def test_recording_leaves_the_motion_as_it_is(arm_runs):
    every1, every3 = arm_runs
    assert np.allclose(every3["t"], every1["t"][::3], rtol=0, atol=1e-15)
    for key in ("joint_angles", "joint_rates", "tip_u", "centreline", "centreline_rigid", "centreline_psi"):
        assert np.array_equal(every3[key], every1[key][::3]), key
