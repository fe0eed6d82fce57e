"""Tests for the scene layer: dolfmb.scene, dolfmb.laws, dolfmb.expressions."""

from __future__ import annotations

import copy
import math
import textwrap

import numpy as np
import pytest

from dolfmb.expressions import parse_expression
from dolfmb.laws import TimeLaw
from dolfmb.scene import (Base, DistributedLoad, FlexibleBody, Joint, RigidBody, Scene,
                          SceneError, load_scene, scene_from_dict, scene_to_dict)

FULL_TOML = textwrap.dedent("""\
    name = "two-link arm"

    [model]
    shear = true
    rotatory_inertia = false
    torsion = true

    [solver]
    t_end = 2.0
    dt = 1e-3
    method = "alpha"
    rho_inf = 0.8
    output_every = 10

    [base]
    kind = "revolute"
    axes = [[0, 0, 2]]
    angles = [0.1]
    rates = [0.0]
    torques = [{law = "ramp", value = 5.0, ramp_time = 0.5}]

    [[bodies]]
    kind = "flexible"
    name = "link1"
    length = 1.0
    cells = 8
    rho = 2700.0
    E = 7.0e10
    G = 2.6e10
    A = 1e-4
    Iy = 8e-10
    Iz = 9e-10
    initial_displacement = [0.01, 0, 0, 0, 0]

    [[bodies]]
    kind = "rigid"
    name = "payload"
    mass = 0.5
    com = [0.05, 0, 0]
    inertia = [[1e-4, 0, 0], [0, 2e-4, 0], [0, 0, 2e-4]]
    next_hinge = [0.1, 0, 0]

    [[bodies]]
    kind = "flexible"
    length = 0.5
    cells = 4
    degree = 3
    rho = 2700.0
    E = 7.0e10
    G = 2.6e10
    A = 1e-4
    J = 2e-9
    Iy = 8e-10
    Iz = 8e-10
    ky = 0.9
    Jxx = 1e-5

    [[hinges]]
    kind = "revolute"
    torques = [{law = "sinusoid", amplitude = 0.1, frequency = 6.0}]

    [[hinges]]
    kind = "spherical"
    rotation = [0, 0, 0.1]
    angular_velocity = [0, 0, 0.5]
    torques = [0, 1.5, {law = "spinup", rate = 2.0, ramp_time = 1.0}]

    [[loads]]
    body = "link1"
    force = [0, "10*sin(2*pi*t)*x", 0]
    torque = [0, 0, "-x**2"]
""")

FREE_TOML = textwrap.dedent("""\
    [base]
    kind = "free"
    position = [1, 2, 3]
    attitude = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    velocity = [0.5, 0, 0]
    angular_velocity = [0, 0, 0.2]
    force = [{law = "constant", value = 3.0}, 0, 0]
    torque = [0, 0, {law = "sinusoid", amplitude = 1, frequency = 2, phase = 0.5, offset = 0.1}]

    [[bodies]]
    kind = "flexible"
    length = 2
    cells = 3
    rho = 7800
    E = 2.1e11
    G = 8e10
    A = 4e-4
    Iy = 1.3e-8
    Iz = 1.3e-8
""")


def write(tmp_path, text, name="scene.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


# ---------------------------------------------------------------- valid scenes
def test_full_toml_round_trip(tmp_path):
    s = load_scene(write(tmp_path, FULL_TOML))
    assert s.name == "two-link arm"
    assert (s.model.shear, s.model.rotatory_inertia, s.model.torsion) == (True, False, True)
    assert (s.solver.method, s.solver.rho_inf, s.solver.output_every) == ("alpha", 0.8, 10)
    assert s.solver.max_newton == 25 and s.solver.dt == 1e-3
    # revolute base with a torque law; axis normalised
    j = s.base.joint
    assert s.base.kind == "revolute" and j.kind == "revolute" and j.dof == 1
    assert j.axes == ((0.0, 0.0, 1.0),) and j.angles == (0.1,) and j.rates == (0.0,)
    assert j.torques == (TimeLaw("ramp", value=5.0, ramp_time=0.5),)
    assert s.base.velocity is None and s.base.force is None and s.base.attitude_law is None
    # bodies, default names and derived section values
    assert [b.name for b in s.bodies] == ["link1", "payload", "body3"]
    b1, rb, b3 = s.bodies
    assert isinstance(b1, FlexibleBody) and isinstance(rb, RigidBody) and isinstance(b3, FlexibleBody)
    assert b1.degree == 2 and b1.ky == 5 / 6 and b1.kx == 1.0
    assert b1.J == pytest.approx(1.7e-9)
    assert b1.Jxx == pytest.approx(2700 * 1.7e-9) and b1.Jyy == pytest.approx(2700 * 8e-10)
    assert b1.Jzz == pytest.approx(2700 * 9e-10)
    assert b1.mass_per_length == pytest.approx(0.27)
    assert b1.initial_displacement == (0.01, 0.0, 0.0, 0.0, 0.0)
    assert b1.initial_velocity == (0.0,) * 5
    assert isinstance(b1.cells, int) and isinstance(b1.E, float)
    assert (b3.degree, b3.J, b3.ky, b3.Jxx) == (3, 2e-9, 0.9, 1e-5)
    assert rb.mass == 0.5 and rb.com == (0.05, 0.0, 0.0) and rb.next_hinge == (0.1, 0.0, 0.0)
    assert rb.inertia[1][1] == 2e-4
    # hinges: revolute default axis; spherical
    h1, h2 = s.hinges
    assert h1.axes == ((0.0, 0.0, 1.0),) and h1.angles == (0.0,)
    assert h1.torques[0].law == "sinusoid" and h1.torques[0].frequency == 6.0
    assert h2.dof == 3 and h2.axes == () and h2.angles == ()
    assert h2.rotation == (0.0, 0.0, 0.1) and h2.angular_velocity == (0.0, 0.0, 0.5)
    assert h2.torques[:2] == (TimeLaw("constant"), TimeLaw("constant", value=1.5))
    assert h2.torques[2] == TimeLaw("spinup", rate=2.0, ramp_time=1.0)
    # expression load
    (ld,) = s.loads
    assert ld.body == "link1" and ld.force[0] == 0.0
    fy = ld.force[1]
    assert fy.text == "10*sin(2*pi*t)*x" and fy.depends_on_t and fy.depends_on_x
    assert fy.evaluate(0.5, 0.25, np) == pytest.approx(5.0)
    assert not ld.torque[2].depends_on_t
    # dict round trip
    d = scene_to_dict(s)
    assert scene_from_dict(copy.deepcopy(d)) == s
    assert d["bodies"][2]["name"] == "body3" and d["base"]["axes"] == [[0.0, 0.0, 1.0]]


def test_free_base_round_trip(tmp_path):
    s = load_scene(write(tmp_path, FREE_TOML))
    b = s.base
    assert s.name == "scene" and s.hinges == [] and s.loads == []
    assert b.kind == "free" and b.joint is None and b.position == (1.0, 2.0, 3.0)
    assert b.attitude == ((0.0, -1.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, 1.0))
    assert b.velocity == (0.5, 0.0, 0.0) and b.angular_velocity == (0.0, 0.0, 0.2)
    assert b.force == (TimeLaw("constant", value=3.0), TimeLaw("constant"), TimeLaw("constant"))
    assert b.torque[2] == TimeLaw("sinusoid", amplitude=1, frequency=2, phase=0.5, offset=0.1)
    assert scene_from_dict(scene_to_dict(s)) == s


def test_prescribed_base_motion():
    base = Base(kind="prescribed", attitude_axis=(0, 0, 3),
                attitude_law=TimeLaw("spinup", rate=2.0, ramp_time=1.0),
                position_laws=(None, TimeLaw("sinusoid", amplitude=0.1, frequency=3.0), 0.0))
    assert base.attitude_axis == (0.0, 0.0, 1.0) and base.position_laws[2] == TimeLaw("constant")
    r, v, a = base.position_at(0.2)
    assert r == pytest.approx([0, 0.1 * math.sin(0.6), 0]) and v[1] == pytest.approx(0.3 * math.cos(0.6))
    assert a[1] == pytest.approx(-0.9 * math.sin(0.6))
    c, w, al = base.attitude_at(2.0)
    th = 2.0 * (2.0 - 0.5)
    # Meirovitch DCM: r_body = C r_inertial, so the x axis row is (cos, sin, 0)
    assert c == pytest.approx(np.array([[math.cos(th), math.sin(th), 0],
                                        [-math.sin(th), math.cos(th), 0], [0, 0, 1]]))
    tilted = Base(kind="prescribed", attitude=[[0, 1, 0], [-1, 0, 0], [0, 0, 1]],
                  attitude_law=TimeLaw("constant", value=-math.pi / 2))
    assert tilted.attitude_at(0.0)[0] == pytest.approx(np.eye(3))
    assert w == pytest.approx([0, 0, 2.0]) and al == pytest.approx([0, 0, 0])


def test_python_built_scene_and_callable_torque():
    beam = FlexibleBody(length=1, cells=4, rho=1000, E=1e9, G=4e8, A=1e-3, Iy=1e-8, Iz=2e-8)
    rigid = RigidBody(name="tip", mass=1.0, inertia=np.diag([1.0, 1.0, 1.5]))
    hinge = Joint(kind="universal", axes=[(0, 0, 1), (0, 5, 0)], torques=[lambda t, st: 0.0, 1.0])
    s = Scene(base=Base(kind="spherical", joint=Joint(kind="spherical")),
              bodies=[beam, rigid], hinges=[hinge],
              loads=[DistributedLoad(body="body1", force=("x*t", 0, 0))])
    assert s.bodies[0].name == "body1" and hinge.axes[1] == (0.0, 1.0, 0.0)
    assert hinge.angles == (0.0, 0.0) and callable(hinge.torques[0])
    assert s.loads[0].force[0].evaluate(2.0, 3.0) == 6.0
    assert rigid.inertia == ((1.0, 0, 0), (0, 1.0, 0), (0, 0, 1.5))
    with pytest.raises(SceneError, match=r"^hinges\[0\]\.torques\[0\] = .*callable"):
        scene_to_dict(s)


# ---------------------------------------------------------------- laws
LAWS = [
    TimeLaw("constant", value=2.5),
    TimeLaw("ramp", value=5.0, ramp_time=0.5),
    TimeLaw("sinusoid", amplitude=1.5, frequency=7.0, phase=0.3, offset=-0.2),
    TimeLaw("spinup", rate=3.0, ramp_time=1.2),
]


@pytest.mark.parametrize("law", LAWS, ids=lambda law: law.law)
@pytest.mark.parametrize("t", [0.0, 0.1, 0.37, 0.8, 1.2, 1.5, 3.0])
def test_law_derivatives_finite_difference(law, t):
    if law.law == "ramp" and abs(t - law.ramp_time) < 0.05:
        pytest.skip("ramp kink")
    h = 1e-5
    fd1 = (law.value_at(t + h) - law.value_at(t - h)) / (2 * h)
    fd2 = (law.rate_at(t + h) - law.rate_at(t - h)) / (2 * h)
    assert law.rate_at(t) == pytest.approx(fd1, rel=1e-6, abs=1e-6)
    assert law.accel_at(t) == pytest.approx(fd2, rel=1e-5, abs=1e-5)
    assert isinstance(law.value_at(np.float64(t)), float)


def test_law_values():
    ramp, spin = LAWS[1], LAWS[3]
    assert LAWS[0].value_at(7.0) == 2.5 and ramp.value_at(0.25) == 2.5 and ramp.value_at(4) == 5.0
    assert LAWS[2].value_at(0.0) == pytest.approx(-0.2 + 1.5 * math.sin(0.3))
    ts, ws = 1.2, 3.0
    eps = 1e-9
    assert spin.value_at(ts - eps) == pytest.approx(ws * ts / 2, abs=1e-8)
    assert spin.value_at(ts) == pytest.approx(ws * ts / 2)
    assert spin.rate_at(ts - eps) == pytest.approx(ws, abs=1e-8) and spin.rate_at(ts) == ws
    assert spin.accel_at(ts - eps) == pytest.approx(0.0, abs=1e-8) and spin.accel_at(ts) == 0.0
    assert spin.value_at(0.0) == 0.0 and spin.rate_at(0.0) == 0.0 and spin.accel_at(0.0) == 0.0
    assert spin.accel_at(ts / 2) == pytest.approx(2 * ws / ts)
    arr = spin.rate_at(np.array([0.0, 5.0]))
    assert isinstance(arr, np.ndarray) and arr.tolist() == [0.0, 3.0]


def test_law_from_dict():
    assert TimeLaw.from_dict(4) == TimeLaw("constant", value=4.0)
    assert TimeLaw.from_dict({"law": "sinusoid", "amplitude": 1, "frequency": 2}).phase == 0.0
    with pytest.raises(SceneError) as e:
        TimeLaw.from_dict({"law": "ramp", "value": 1}, "f")
    assert str(e.value) == "f.ramp_time: required key missing for law ramp"
    with pytest.raises(SceneError) as e:
        TimeLaw("spinup", rate=1.0, ramp_time=0.0)
    assert str(e.value) == "ramp_time = 0.0: must be a number > 0 (s)"


# ---------------------------------------------------------------- expressions
def test_expressions():
    e = parse_expression("-2*x**2 + exp(-t)*cos(pi*x) / sqrt(4) + log(1) + abs(-1) + tanh(0) + tan(0)")
    assert e.evaluate(1.0, 0.0, math) == pytest.approx(-2 - 0.5 + 1)
    xs = np.linspace(0, 1, 5)
    assert e.evaluate(xs, 0.0, np) == pytest.approx(-2 * xs**2 + np.cos(np.pi * xs) / 2 + 1)
    c = parse_expression("2*pi")
    assert c.evaluate(0.3, 0.1) == pytest.approx(2 * math.pi) and not c.depends_on_t
    for bad, piece in [("__import__('os')", "call of '__import__'"), ("x.real", "Attribute"),
                       ("y + 1", "name 'y'"), ("x < t", "Compare"), ("'a'", "constant 'a'"),
                       ("lambda: 1", "Lambda"), ("x % 2", "operator Mod"), ("sin(x, t)", "one argument"),
                       ("", "invalid expression syntax")]:
        with pytest.raises(SceneError, match=f"^p = .*{piece}"):
            parse_expression(bad, "p")


def test_expression_ufl():
    ufl = pytest.importorskip("ufl")
    basix_ufl = pytest.importorskip("basix.ufl")
    mesh = ufl.Mesh(basix_ufl.element("Lagrange", "interval", 1, shape=(1,)))
    x = ufl.SpatialCoordinate(mesh)[0]
    e = parse_expression("log(x) * abs(sin(pi*t)) + sqrt(x)")
    value = e.evaluate(x, 0.25, ufl)
    assert isinstance(value, ufl.core.expr.Expr)
    assert "ln" in str(value) and "sqrt" in str(value)


# ---------------------------------------------------------------- broken scenes
def _valid() -> dict:
    return {
        "name": "t",
        "solver": {"t_end": 1.0, "dt": 0.01},
        "base": {"kind": "clamped"},
        "bodies": [
            {"kind": "flexible", "name": "a", "length": 1.0, "cells": 4, "rho": 1000.0, "E": 1e9,
             "G": 4e8, "A": 1e-3, "Iy": 1e-8, "Iz": 1e-8},
            {"kind": "rigid", "name": "r", "mass": 1.0, "inertia": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]},
        ],
        "hinges": [{"kind": "revolute"}],
        "loads": [{"body": "a", "force": [0, 1, 0]}],
    }


def _set(path, value):
    def edit(d):
        *head, last = path
        for k in head:
            d = d[k]
        if value is _DEL:
            del d[last]
        else:
            d[last] = value
    return edit


_DEL = object()

BROKEN = [
    (_set(["bodies", 0, "length"], -2.0), "bodies[0].length = -2.0: must be a number > 0 (m)"),
    (_set(["bodies", 0, "cells"], 0), "bodies[0].cells = 0: must be an integer >= 1"),
    (_set(["bodies", 0, "degree"], 7), "bodies[0].degree = 7: must be one of 1, 2, 3, 4"),
    (_set(["bodies", 0, "lenght"], 1.0),
     "bodies[0].lenght: unknown key; allowed: name, kind, length, cells, degree, rho, E, G, A, J, "
     "Iy, Iz, ky, kz, kx, Jxx, Jyy, Jzz, initial_displacement, initial_velocity, mass_damping, "
     "stiffness_damping, segments, parent, mount, mount_rotation, joint"),
    (_set(["base", "kind"], "hing"),
     "base.kind = 'hing': must be one of clamped, revolute, universal, spherical, prescribed, free"),
    (_set(["hinges", 0], {"kind": "universal", "axes": [[0, 0, 1], [0, 1, 1]]}),
     "hinges[0].axes = [[0, 0, 1], [0, 1, 1]]: universal axes must be orthogonal "
     "(|a1.a2| = 0.707 > 1e-9)"),
    (_set(["base", "attitude"], [[1, 0, 0], [0, 1, 0], [0, 0, 2]]),
     "base.attitude = [[1, 0, 0], [0, 1, 0], [0, 0, 2]]: must be a rotation matrix "
     "(orthonormal, det +1, tol 1e-9)"),
    (_set(["base", "attitude"], [[1, 0, 0], [0, 1, 0], [0, 0, -1]]),
     "base.attitude = [[1, 0, 0], [0, 1, 0], [0, 0, -1]]: must be a rotation matrix "
     "(orthonormal, det +1, tol 1e-9)"),
    (_set(["hinges"], []),
     "hinges: 0 given but 2 bodies need exactly 1 (hinge k is the joint of body k+1 with its parent; or give "
     "each body after the first its joint)"),
    (_set(["loads", 0, "body"], "r"),
     "loads[0].body = 'r': must name a flexible body; flexible bodies: a"),
    (_set(["loads", 0, "force"], [0, "__import__('os').system('ls')", 0]),
     "loads[0].force[1] = \"__import__('os').system('ls')\": call of \"__import__('os').system\" "
     "not allowed; allowed: numbers, x, t, pi, + - * / **, unary -, sin cos tan exp log sqrt tanh abs"),
    (_set(["bodies", 0, "E"], "7e10"), "bodies[0].E = '7e10': must be a number > 0 (Pa)"),
    (_set(["bodies", 1, "mass"], True), "bodies[1].mass = True: must be a number > 0 (kg)"),
    (_set(["solver", "rho_inf"], 1.5), "solver.rho_inf = 1.5: must be a number in [0, 1]"),
    (_set(["solver", "dt"], 5), "solver.dt = 5.0: must be <= t_end = 1.0 (s)"),
    (_set(["base", "velocity"], [0, 0, 0]), "base.velocity: only allowed for kind free"),
    (_set(["bodies", 1, "inertia"], [[1, 0, 0], [0, -1, 0], [0, 0, 1]]),
     "bodies[1].inertia = [[1, 0, 0], [0, -1, 0], [0, 0, 1]]: must be positive definite; "
     "eigenvalues (-1, 1, 1) (kg m^2)"),
    (_set(["bodies", 1, "inertia"], [[1, 0, 0], [0, 1, 0], [0, 0, 3]]),
     "bodies[1].inertia = [[1, 0, 0], [0, 1, 0], [0, 0, 3]]: principal moments (1, 1, 3) violate "
     "the triangle inequality I1 <= I2 + I3 (kg m^2)"),
    (_set(["bodies", 1, "inertia"], [[1, 0.5, 0], [0, 1, 0], [0, 0, 1]]),
     "bodies[1].inertia = [[1, 0.5, 0], [0, 1, 0], [0, 0, 1]]: must be symmetric and positive "
     "definite (kg m^2)"),
    (_set(["bodies", 0, "ky"], 0), "bodies[0].ky = 0: must be a number in (0, 1.5]"),
    (_set(["bodies", 1, "name"], "a"), "bodies[1].name = 'a': duplicate body name; names must be unique"),
    (_set(["bodies"], [{"kind": "rigid", "mass": 1, "inertia": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}]),
     "bodies: at least one flexible body is required"),
    (_set(["bodies", 0, "kind"], "elastic"), "bodies[0].kind = 'elastic': must be one of flexible, rigid"),
    (_set(["bodies", 0, "rho"], _DEL), "bodies[0].rho: required key missing"),
    (_set(["base"], {"kind": "revolute", "axes": [[0, 0, 0]]}),
     "base.axes[0] = [0, 0, 0]: must be a non-zero vector"),
    (_set(["base"], {"kind": "universal"}), "base.axes: required for kind universal (2 orthogonal axes)"),
    (_set(["base"], {"kind": "revolute", "rotation": [0, 0, 1]}),
     "base.rotation: only allowed for kind spherical"),
    (_set(["base"], {"kind": "clamped", "torques": [1]}),
     "base.torques: only allowed for kinds revolute, universal, spherical"),
    (_set(["base"], {"kind": "prescribed"}), "base: kind prescribed needs attitude_law and/or position_laws"),
    (_set(["base"], {"kind": "revolute", "torques": [{"law": "ramp", "value": 1, "ramp_time": -1}]}),
     "base.torques[0].ramp_time = -1: must be a number > 0 (s)"),
    (_set(["base"], {"kind": "revolute", "torques": [{"law": "rmp", "value": 1}]}),
     "base.torques[0].law = 'rmp': must be one of constant, rate, ramp, sinusoid, spinup"),
    (_set(["base"], {"kind": "free", "force": [{"law": "constant", "value": 1, "amplitude": 2}, 0, 0]}),
     "base.force[0].amplitude: unknown key for law constant; allowed: law, value"),
    (_set(["hinges", 0], {"kind": "revolute", "angles": [0.0, 1.0]}),
     "hinges[0].angles = [0.0, 1.0]: must be a list of 1 number (rad)"),
    (_set(["hinges", 0], {"kind": "spherical", "angles": [0.0]}),
     "hinges[0].angles: only allowed for kinds revolute, universal"),
    (_set(["model", ], {"shear": 1}), "model.shear = 1: must be true or false"),
    (_set(["solver", "method"], "euler"), "solver.method = 'euler': must be one of midpoint, alpha"),
    (_set(["solver", "max_newton"], 2.0), "solver.max_newton = 2.0: must be an integer >= 1"),
    (_set(["bodies", 0, "initial_velocity"], [0, 0, 0]),
     "bodies[0].initial_velocity = [0, 0, 0]: must be a list of 5 numbers (m/s, m/s, rad/s, rad/s, rad/s)"),
    (_set(["loads", 0, "force"], [0, "x +", 0]),
     "loads[0].force[1] = 'x +': invalid expression syntax (invalid syntax); allowed: numbers, x, t, pi, "
     "+ - * / **, unary -, sin cos tan exp log sqrt tanh abs"),
    (_set(["loads", 0, "torque"], [0, [1], 0]),
     "loads[0].torque[1] = [1]: must be a number or an expression string (N m/m)"),
    (_set(["gravity"], 9.81),
     "gravity: unknown key; gravity belongs in [model]: model.gravity = [gx, gy, gz] (m/s^2, inertial axes)"),
    (_set(["solver_"], {}), "solver_: unknown key; allowed: name, model, solver, base, bodies, hinges, loads, actuators, sensors"),
    (_set(["model"], {"gravity": [0, -9.81]}), "model.gravity = [0, -9.81]: must be a list of 3 numbers (m/s^2)"),
    (_set(["model"], {"axial": "yes"}), "model.axial = 'yes': must be true or false"),
    (_set(["bodies", 0, "mass_damping"], -0.1), "bodies[0].mass_damping = -0.1: must be a number >= 0 (1/s)"),
    (_set(["hinges", 0], {"kind": "spherical", "stiffness": [1, 1, 1]}),
     "hinges[0].stiffness: only allowed for kinds revolute, universal"),
    (_set(["hinges", 0], {"kind": "revolute", "damping": [-1]}),
     "hinges[0].damping[0] = -1.0: must be a number >= 0 (N m s/rad)"),
    (_set(["hinges", 0], {"kind": "fixed", "axes": [[0, 0, 1]]}),
     "hinges[0].axes = [[0, 0, 1]]: not allowed for kind fixed (a fixed joint has no degrees of freedom)"),
    (_set(["sensors"], [{"name": "s", "body": "a", "x": 1.5, "quantity": "u_y"}]),
     "sensors[0].x = 1.5: must be in [0, 1] (m, the length of body 'a')"),
    (_set(["sensors"], [{"name": "s", "body": "a", "x": 0.5, "quantity": "u_x"}]),
     "sensors[0].quantity = 'u_x': u_x needs model.axial or model.geometric_stiffening"),
    (_set(["sensors"], [{"name": "s", "body": "a", "x": 0.5, "quantity": "v_y"}]),
     "sensors[0].quantity = 'v_y': must be one of u_x, u_y, u_z, psi_x, psi_y, psi_z"),
    (_set(["actuators"], [{"name": "p", "body": "r", "force": [0, 1, 0]}]),
     "actuators[0].body = 'r': must name a flexible body; flexible bodies: a"),
    (_set(["actuators"], [{"name": "p", "body": "a"}, {"name": "p", "body": "a"}]),
     "actuators[1].name = 'p': duplicate name; names must be unique"),
    (_set(["base"], {"kind": "clamped", "damping": [1]}),
     "base.damping: only allowed for kinds revolute, universal, spherical"),
    (_set(["base"], {"kind": "prescribed", "attitude_law": {"law": "rate"}}),
     "base.attitude_law.rate: required key missing for law rate"),
    (_set(["bodies", 0, "length"], float("inf")), "bodies[0].length = inf: must be a number > 0 (m)"),
]


@pytest.mark.parametrize("edit, message", BROKEN, ids=[m.split(":")[0] for _, m in BROKEN])
def test_broken_scene(edit, message):
    d = _valid()
    scene_from_dict(copy.deepcopy(d))  # the unbroken scene is valid
    edit(d)
    with pytest.raises(SceneError) as e:
        scene_from_dict(d)
    assert str(e.value) == message
    assert "\n" not in str(e.value)


def test_python_dataclass_errors():
    with pytest.raises(SceneError) as e:
        FlexibleBody(length=-1, cells=1, rho=1, E=1, G=1, A=1, Iy=1, Iz=1)
    assert str(e.value) == "length = -1: must be a number > 0 (m)"
    assert isinstance(e.value, ValueError) and e.value.path == "length"
    with pytest.raises(SceneError) as e:
        Base(kind="revolute")
    assert str(e.value) == "joint = None: required for kind revolute; must be a Joint"
    with pytest.raises(SceneError) as e:
        Scene(base=Base(kind="clamped"), bodies=[])
    assert str(e.value) == "bodies: at least one body is required"


def test_file_errors(tmp_path):
    missing = tmp_path / "nope.toml"
    with pytest.raises(SceneError) as e:
        load_scene(missing)
    assert str(e.value) == f"{missing}: file not found"
    bad = write(tmp_path, "name = \n[base]\n", "bad.toml")
    with pytest.raises(SceneError) as e:
        load_scene(bad)
    assert str(e.value).startswith(f"{bad}: TOML syntax error: ") and "\n" not in str(e.value)


def test_readme_scene_examples_load():
    import pathlib
    import re
    import tomllib

    doc = pathlib.Path(__file__).resolve().parents[1] / "README.md"
    blocks = re.findall(r"```toml\n(.*?)```", doc.read_text(), re.S)
    full = scene_from_dict(tomllib.loads(blocks[0]))
    assert [b.name for b in full.bodies] == ["link1", "elbow", "link2"]
    for fragment in blocks[1].split("\n\n"):
        d = _valid()
        d["base"] = tomllib.loads(fragment)["base"]
        assert scene_from_dict(d).base.kind in ("free", "prescribed")
