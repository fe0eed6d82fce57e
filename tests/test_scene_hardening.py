"""Issue 9, scene validation: every bad input is one clear SceneError, found by ``dolfmb info``.

Expressions that would crash a run, numbers at the edge of the float range,
self-referencing or deeply nested values, scenes changed after construction
and systems too large for the machine's memory.
"""

from __future__ import annotations

import copy
import textwrap

import pytest

from dolfmb import cli
from dolfmb.expressions import show
from dolfmb.scene import (MAX_STEPS, Base, DistributedLoad, FlexibleBody, Scene, SceneError, estimate_memory,
                          memory_limit, scene_from_dict, scene_to_dict)

BASE = textwrap.dedent("""\
    [solver]
    t_end = 1.0
    dt = 0.01

    [base]
    kind = "clamped"

    [[bodies]]
    kind = "flexible"
    name = "a"
    length = 1.0
    cells = 4
    rho = 1000.0
    E = 1e9
    G = 4e8
    A = 1e-3
    Iy = 1e-8
    Iz = 1e-8
""")


def load(expr: str) -> str:
    return BASE + f'\n[[loads]]\nbody = "a"\nforce = [0, "{expr}", 0]\n'


def info(tmp_path, capsys, text: str) -> tuple[int, str, str]:
    path = tmp_path / "scene.toml"
    path.write_text(text)
    code = cli.main(["info", str(path)])
    out, err = capsys.readouterr()
    return code, out, err


def assert_scene_error(code: int, err: str, field: str, *pieces: str) -> str:
    assert code == 2, err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"dolfmb: error: {field}"), lines[0]
    for piece in pieces:
        assert piece in lines[0], lines[0]
    return lines[0]


FINITE = "an expression must be a finite real number for x in [0, 1] m and t in [0, 1] s"

BAD_FILES = [
    # expressions that `info` used to accept and that crashed `run`
    ("div-zero", load("1/0"), "loads[0].force[1] = '1/0'", "division by zero", FINITE),
    ("zero-negative-power", load("0**-1"), "loads[0].force[1]", "division by zero"),
    ("pow-overflow", load("1e308**2"), "loads[0].force[1]", "overflow"),
    ("exp-overflow", load("exp(1e5)"), "loads[0].force[1] = 'exp(1e5)'", "evaluates to inf"),
    ("log-negative", load("log(-1)"), "loads[0].force[1]", "evaluates to nan"),
    ("x-over-zero", load("x/0"), "loads[0].force[1]", "at x = 0 m"),
    ("t-singular", load("1/(t-1)"), "loads[0].force[1]", "evaluates to inf at t = 1 s"),
    ("fractional-power", load("(-8)**(1/3)"), "loads[0].force[1]", "not a real number"),
    ("inf-constant", load("1e309"), "loads[0].force[1]", "constant 1e309 is not a finite number"),
    ("huge-int-constant", load("1" + "0" * 400), "loads[0].force[1]", "constant ~1e+400 is not a finite number"),
    ("deep-power", load("x**" * 300 + "x"), "loads[0].force[1]", "nested more than 64 levels"),
    ("unary-minus", load("-" * 999 + "x"), "loads[0].force[1]", "nested more than 64 levels"),
    ("actuator", BASE + '[[actuators]]\nname = "p"\nbody = "a"\ntorque = [0, 0, "sqrt(x - 0.5)"]\n',
     "actuators[0].torque[2]", "evaluates to nan at x = 0 m"),
    # numbers at the edge of the float range
    ("int-beyond-float", BASE.replace("E = 1e9", "E = 1" + "0" * 400), "bodies[0].E = ~1e+400",
     "beyond the float range"),
    ("int-beyond-4300-digits", BASE.replace("E = 1e9", "E = 1" + "0" * 5000), "bodies[0].E",
     "cannot read a number"),
    ("subnormal-dt", BASE.replace("dt = 0.01", "dt = 1e-320"), "solver.dt = 1e-320",
     "a subnormal number", "dt >= t_end / 1e+09 = 1e-09 s"),
    ("too-many-steps", BASE.replace("dt = 0.01", "dt = 1e-12"), "solver.dt = 1e-12",
     "t_end / dt = 1e+12 time steps; at most 1e+09 steps are allowed"),
    ("huge-length", BASE.replace("length = 1.0", "length = 1e300"), "bodies[0].length = 1e+300",
     "first bending frequency", "not a positive finite number"),
    ("rhoA-underflow", BASE.replace("rho = 1000.0", "rho = 1e-200").replace("A = 1e-3", "A = 1e-200"),
     "bodies[0].rho = 1e-200", "rho*A = 1e-200 * 1e-200 underflows to 0 (kg/m)"),
    ("EI-overflow", BASE.replace("E = 1e9", "E = 1e300").replace("Iy = 1e-8", "Iy = 1e10"),
     "bodies[0].E = 1e+300", "E*Iy = 1e+300 * 1e+10 overflows to inf (N m^2)"),
    ("GA-underflow", BASE.replace("G = 4e8", "G = 1e-300").replace("A = 1e-3", "A = 1e-30"),
     "bodies[0].G = 1e-300", "G*A*ky", "underflows to 0"),
    ("default-Jxx", BASE.replace("rho = 1000.0", "rho = 1e-300").replace("A = 1e-3", "A = 1e10")
     .replace("Iy = 1e-8", "Iy = 1e-30").replace("Iz = 1e-8", "Iz = 1e-30"),
     "bodies[0].Jxx", "the default rho*(Iy + Iz) = 0 (kg m) is not a positive finite number"),
    ("nested-arrays", BASE + "initial_velocity = " + "[" * 500 + "]" * 500 + "\n",
     "bodies[0].initial_velocity", "nested too deeply"),
    ("nested-tables", BASE + "[[loads]]\nbody = 'a'\nforce = " + "{a = " * 500 + "1" + "}" * 500 + "\n",
     "loads[0].force", "nested too deeply"),
    # memory
    ("cells", BASE.replace("cells = 4", "cells = 1000000000"), "bodies[0].cells = 1000000000",
     "the system would need about 4.81e+07 MiB", "more than this machine's memory", "allowed: cells <= "),
]


@pytest.mark.parametrize("text, field, pieces", [(t, f, p) for _, t, f, *p in BAD_FILES],
                         ids=[case[0] for case in BAD_FILES])
def test_info_reports_bad_scene_in_one_line(tmp_path, capsys, text, field, pieces):
    code, out, err = info(tmp_path, capsys, text)
    assert_scene_error(code, err, field, *pieces)
    assert out == ""


def test_info_accepts_edge_cases(tmp_path, capsys):
    text = (BASE.replace("E = 1e9", "E = 70000000000")  # a TOML integer where a float is expected
            .replace("dt = 0.01", f"dt = {1.0 / MAX_STEPS!r}")  # exactly the most steps allowed
            + '\n[[loads]]\nbody = "a"\nforce = [0, "sin(x)*exp(-t)", "' + "x**" * 64 + 'x"]\n'
            + 'torque = [0, 0, "exp(-1000*t) + sqrt(x) + log(1 + x)"]\n')
    code, out, err = info(tmp_path, capsys, text)
    assert code == 0, err
    assert f"({MAX_STEPS} steps)" in out
    assert [line for line in out.splitlines() if line.startswith("memory: ~")] == ["memory: ~0.223 MiB estimated"]
    # large but fine: a 1e50 m beam of 1e200 Pa
    big = BASE.replace("length = 1.0", "length = 1e50").replace("E = 1e9", "E = 1e200")
    code, out, err = info(tmp_path, capsys, big)
    assert code == 0, err
    assert "l=1e+50 m" in out


# ------------------------------------------------------------------ the Python route
def bar(**kw) -> FlexibleBody:
    args = dict(name="a", length=1.0, cells=2, rho=2700.0, E=7e10, G=2.7e10, A=1e-4, Iy=1e-9, Iz=1e-9)
    return FlexibleBody(**{**args, **kw})


def test_python_values_beyond_the_checkers():
    loop: list = []
    loop.append(loop)
    with pytest.raises(SceneError) as e:
        bar(initial_displacement=loop)
    assert str(e.value) == ("initial_displacement[0]: refers back to a list or table that contains it "
                            "(a self-referencing value); not allowed")
    with pytest.raises(SceneError) as e:
        DistributedLoad(body="a", force=[0, loop, 0])
    assert str(e.value).startswith("force[1][0]: refers back")
    with pytest.raises(SceneError) as e:
        bar(E=10**5000)  # repr() of it is not even allowed
    assert str(e.value) == ("E = ~1e+5000: a number beyond the float range (magnitude at most 1.798e+308) "
                            "is not allowed")
    table: dict = {"base": {"kind": "clamped"}}
    table["bodies"] = [table]
    with pytest.raises(SceneError, match=r"^bodies\[0\]: refers back"):
        scene_from_dict(table)
    deep: list = [0.0]
    for _ in range(100):
        deep = [deep]
    with pytest.raises(SceneError, match=r"^com(\[0\]){16}: lists or tables nested more than 16 levels"):
        from dolfmb.scene import RigidBody
        RigidBody(mass=1.0, inertia=((1, 0, 0), (0, 1, 0), (0, 0, 1)), com=deep)
    assert show(loop) == "[[...]]" and show(-(10**400)) == "~-1e+400"


def test_validate_after_changes_in_place():
    scene = Scene(base=Base(kind="clamped"), bodies=[bar()])
    before = scene_to_dict(scene)
    assert scene.validate() is scene and scene_to_dict(scene) == before  # validation is idempotent
    for change, message in [
        (lambda s: setattr(s.bodies[0], "length", -1.0), "bodies[0].length = -1.0: must be a number > 0 (m)"),
        (lambda s: setattr(s.bodies[0], "E", 10**400), "bodies[0].E = ~1e+400: a number beyond the float range"),
        (lambda s: setattr(s.solver, "dt", 1e-300), "solver.dt = 1e-300: t_end / dt = 1e+300 time steps"),
        (lambda s: s.loads.append(DistributedLoad(body="a", force=(0, "x", 0)))
         or setattr(s.loads[0], "force", (0, "1/x", 0)), "loads[0].force[1] = '1/x': evaluates to inf at x = 0 m"),
        (lambda s: setattr(s.bodies[0], "cells", 10**9), "bodies[0].cells = 1000000000: the system would need"),
        (lambda s: setattr(s.base, "kind", "revolute"), "base.joint = None: required for kind revolute"),
        (lambda s: s.bodies.append("b"), "bodies[1]: must be a FlexibleBody or RigidBody (got str)"),
    ]:
        changed = copy.deepcopy(scene)
        change(changed)
        with pytest.raises(SceneError) as e:
            changed.validate()
        assert str(e.value).startswith(message)


def test_simulate_validates_a_changed_scene(tmp_path):
    from dolfmb.simulate import simulate

    scene = Scene(base=Base(kind="clamped"), bodies=[bar()], loads=[DistributedLoad(body="a", force=(0, "x", 0))])
    scene.loads[0].force = (0, "log(x - 2)", 0)
    out = tmp_path / "r.npz"
    with pytest.raises(SceneError, match=r"^loads\[0\]\.force\[1\] = 'log\(x - 2\)': evaluates to nan at x = 0 m"):
        simulate(scene, out, progress=False)
    assert not out.exists()


# ------------------------------------------------------------------ the memory estimate
def test_estimate_memory_matches_the_layout():
    from dolfmb.coupling import build_layout

    scene = scene_from_dict({
        "model": {"axial": True, "torsion": False},
        "base": {"kind": "free"},
        "bodies": [{"kind": "flexible", "length": 1, "cells": 10, "degree": 3, "rho": 1, "E": 1, "G": 1, "A": 1,
                    "Iy": 1, "Iz": 1},
                   {"kind": "rigid", "mass": 1, "inertia": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]},
                   {"kind": "flexible", "length": 1, "cells": 5, "degree": 3, "rho": 1, "E": 1, "G": 1, "A": 1,
                    "Iy": 1, "Iz": 1}],
        "hinges": [{"kind": "spherical"}, {"kind": "universal", "axes": [[0, 0, 1], [0, 1, 0]]}],
    })
    lay = build_layout(scene)
    n_globals = lay.nq + lay.nw
    fields = 6  # axial
    rows = [2 * (cells * 3 + 1) * fields for cells in (10, 5)]
    unknowns = sum(rows) + n_globals
    nonzeros = sum(r * (2 * 3 + 1) * fields * 2 for r in rows) + unknowns * n_globals * 2
    assert estimate_memory(scene) == scene.estimate_memory() == 12 * nonzeros * 3
    assert 2**20 <= memory_limit() < 2**60
