"""Sub-structuring (issue 10, item 2): ``segments = k`` against the elastica.

A cantilever (L = 1 m, E I = 20 N m^2, shear off: the Euler-Bernoulli
limit) under a dead tip load P along -y, alpha = P L^2 / E I, solved
statically (``solver.kind = "static"``, 4 load increments). The load is the
weight of a rigid tip body (the beam's own density is 1e-9 kg/m^3). Each
segment has one P3 cell, which holds the segment's cubic deflection under
its end loads exactly, so what remains is the segmentation: in each segment
the paper's kinematics are linear in its frame. Errors against the exact
elastica (``tests/reference/elastica.py``, elliptic integrals) of the tip
deflection delta_y / L:

    alpha    k = 1     k = 2     k = 4     k = 8     k = 16
    0.5      4.5e-3    1.0e-3    2.8e-4    7.4e-5    1.9e-5
    2        1.7e-1    2.7e-2    6.8e-3    1.8e-3    4.6e-4
    10       2.5e+0    1.4e-1    2.6e-2    6.5e-3    1.7e-3

second order in 1/k (orders 1.94-1.99 from k = 8 to 16; k = 1 is the
linear theory, alpha / 3), and so is the tip rotation (1.97-2.00); the
shortening delta_x converges at order 2.0-2.75 (at alpha = 10 still
pre-asymptotic). Richardson extrapolation of k = 4 and 8,
v_8 + (v_8 - v_4)/3, takes the deflection and the rotation 12-200 times
closer to the elastica than k = 8 (alpha = 10: 3.6e-5).
"""

from __future__ import annotations

import numpy as np
import pytest

import dolfmb  # noqa: F401  (loads the wheel's PETSc before dolfinx)
from dolfmb.scene import (Actuator, Base, DistributedLoad, FlexibleBody, Joint, Model, RigidBody, Scene, SceneError,
                          Solver)
from dolfmb.simulate import simulate

from tests.reference import elastica

GRAVITY = 9.81  # m/s^2
EI, LENGTH = 20.0, 1.0  # N m^2, m
BEAM = dict(length=LENGTH, degree=3, rho=1e-9, A=1.0, E=2000.0, G=1000.0, Iy=0.01, Iz=0.01, J=0.02)


def tip_loaded(alpha: float, segments: int, **solver) -> Scene:
    """The clamped beam with ``segments`` segments of one P3 cell, a tip weight P = alpha E I / L^2."""
    load = alpha * EI / LENGTH**2
    weight = RigidBody(name="weight", mass=load / GRAVITY, inertia=np.diag([1e-6] * 3).tolist())
    return Scene(name="elastica", model=Model(gravity=(0.0, -GRAVITY, 0.0), shear=False), base=Base(kind="clamped"),
                 bodies=[FlexibleBody(name="beam", cells=segments, segments=segments, **BEAM), weight],
                 hinges=[Joint(kind="fixed")],
                 solver=Solver(**{"kind": "static", "t_end": 0.01, "dt": 1e-3, "load_steps": 4, **solver}))


def tip_values(r: dict) -> np.ndarray:
    """(delta_y, delta_x, clockwise tip rotation) / (L, L, 1) of the beam, as the elastica gives them."""
    position, psi = r["tip_position"][0, 0], r["tip_psi"][0, 0]
    return np.array([-position[1] / LENGTH, 1.0 - position[0] / LENGTH, -psi[2]])


@pytest.mark.parametrize("alpha", [0.5, 2.0, 10.0])
def test_segments_converge_to_the_elastica_at_second_order(alpha):
    exact = elastica.elastica_tip(alpha)
    exact = np.array([exact["delta_y"], exact["delta_x"], exact["phi0"]])
    values = {k: tip_values(simulate(tip_loaded(alpha, k), progress=False)) for k in (1, 2, 4, 8)}
    # one segment: the linear theory of the paper's model, delta_y = alpha/3, no shortening, rotation alpha/2
    assert np.allclose(values[1], [alpha / 3, 0.0, alpha / 2], rtol=2e-6, atol=1e-12)
    errors = {k: np.abs(v - exact) for k, v in values.items()}
    assert np.all(errors[8] < errors[4]) and np.all(errors[4] < errors[2])
    order = np.log2(errors[4] / errors[8])
    assert np.all((order[[0, 2]] > 1.8) & (order[[0, 2]] < 2.2)) and order[1] > 1.8, order
    # the deflection and the rotation: k^-2 is the leading term, so Richardson's extrapolation of k = 4 and 8
    # is worth more than another halving (which would leave errors[8] / 4); measured 0.005-0.079 of errors[8]
    richardson = values[8] + (values[8] - values[4]) / 3
    assert np.all(np.abs(richardson - exact)[[0, 2]] < errors[8][[0, 2]] / 4), (richardson - exact, errors[8])


def test_physical_channels_and_the_segments_own():
    """The body keeps one entry (its name, its tip in its root axes, its centreline points); the
    segments' channels come as ``segment_*``; the tip displacement is the tip's offset in root axes."""
    r = simulate(tip_loaded(2.0, 4), progress=False)
    assert r["body_names"].tolist() == ["beam", "weight"]
    assert r["segment_names"].tolist() == ["beam/1", "beam/2", "beam/3", "beam/4", "weight"]
    assert r["segment_body"].tolist() == [0, 0, 0, 0, 1]
    assert r["tip_u"].shape == (1, 2, 3) and r["segment_tip_u"].shape == (1, 5, 3)
    assert set(np.unique(r["centreline_body"])) == {0, 1}
    position = r["tip_position"][0, 0]
    assert np.allclose(r["tip_u"][0, 0], [position[0] - LENGTH, position[1], position[2]], atol=1e-14)
    assert np.array_equal(r["tip_position"][0, 0], r["segment_tip_position"][0, 3])
    beam = r["centreline"][0][r["centreline_body"] == 0]
    assert np.allclose(beam[0], 0.0) and np.allclose(beam[-1], position)  # root to tip, in order
    assert np.all(np.diff(beam[:, 0]) >= -1e-12)


def test_distributed_load_follows_the_body_coordinate():
    """A load q0 x on four segments (its x shifted onto each) bends the beam as on one body: both give the
    Euler-Bernoulli tip deflection 11 q0 L^4 / (120 E I) to 1e-6 at a small load (measured 3.6e-7 for one
    body: the shear penalty's 3 / SHEAR_PENALTY, which the shorter segments make 16 times stiffer: 2.3e-8;
    the segments' nonlinearity, of the order of the tip rotation squared, is 4e-11); taken in each
    segment's own x instead (no shift) it is a fifth of it."""
    def scene(k: int, force: str) -> Scene:
        return Scene(name="ramp load", model=Model(shear=False), base=Base(kind="clamped"),
                     bodies=[FlexibleBody(name="beam", cells=8, segments=k, **{**BEAM, "degree": 4})],
                     loads=[DistributedLoad(body="beam", force=(0.0, force, 0.0))],
                     solver=Solver(kind="static", t_end=0.01, dt=1e-3))
    q0 = 1e-3  # N/m: tip rotation ~ q0 L^3 / (8 E I) = 6e-6 rad
    one = simulate(scene(1, f"{q0} * x"), progress=False)["tip_u"][0, 0, 1]
    four = simulate(scene(4, f"{q0} * x"), progress=False)["tip_u"][0, 0, 1]
    exact = 11 * q0 * LENGTH**4 / (120 * EI)
    assert one == pytest.approx(exact, rel=1e-6)
    assert four == pytest.approx(exact, rel=1e-6)


def test_segmented_beam_started_at_its_static_sag_stays_at_rest():
    scene = tip_loaded(2.0, 4, kind="dynamic", initial_state="static", t_end=0.05, dt=1e-3)
    r = simulate(scene, progress=False)
    assert np.abs(r["segment_tip_u"] - r["segment_tip_u"][0]).max() < 1e-10
    assert np.abs(r["tip_u"] - r["tip_u"][0]).max() < 1e-10


@pytest.mark.parametrize("change, path", [
    (lambda s: setattr(s.bodies[0], "cells", 6), "bodies[0].cells"),
    (lambda s: setattr(s.model, "tip_frames", "paper"), "bodies[0].segments"),
    (lambda s: setattr(s.bodies[0], "initial_velocity", (0.0, 0.1, 0.0, 0.0, 0.0)), "bodies[0].initial_velocity"),
    (lambda s: s.actuators.append(Actuator(name="push", body="beam", force=(0.0, 1.0, 0.0))), "actuators[0].body"),
    (lambda s: setattr(s.bodies[0], "segments", 0), "bodies[0].segments"),
])
def test_bad_segments_name_the_field(change, path):
    scene = tip_loaded(1.0, 4)
    change(scene)
    with pytest.raises(SceneError) as info:
        scene.validate()
    assert info.value.path == path


@pytest.mark.slow
def test_elastica_table_to_sixteen_segments():
    """The table of the module docstring, k = 16 included (ratios 3.8-3.9 from 8 to 16)."""
    for alpha in (0.5, 2.0, 10.0):
        exact = elastica.elastica_tip(alpha)["delta_y"]
        e8, e16 = (abs(tip_values(simulate(tip_loaded(alpha, k), progress=False))[0] - exact) for k in (8, 16))
        assert 3.5 < e8 / e16 < 4.5, (alpha, e8, e16)
