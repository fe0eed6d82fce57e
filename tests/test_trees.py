"""Trees (issue 11): a hub with several appendages, a rotor with its blades.

A body names its ``parent`` and, on a rigid parent, where it is ``mount``-ed and how its joint
frame is turned (``mount_rotation``); its joint comes with it (``joint``) or in ``hinges``. The
chain kinematics of :mod:`dolfmb.chain` are written over the parent array, and the whole-chain
Lagrangian of :mod:`dolfmb.system` follows the parents too: tests/test_bodysystem.py checks the
body-local residual, Jacobian, runs and linear models of two trees (``free_tree``, ``fork`` of
tests/scenes.py) against it. Here the trees are checked against what they must reduce to:

1. Hub with two identical clamped appendages on a pinned hub (the symmetric spacecraft of
   tests/test_statespace.py, part 1: rho A = E I_z = L = 1, 8 x P4, shear off, slender, r = 0.2 L,
   J_h = 2 J_beam). Its in-plane modes split into those that turn the hub - the single-appendage
   hub with half the hub inertia - and those that do not - the appendage clamped to a fixed hub;
   the out-of-plane modes are clamped-free pairs. Dense eigenvalues of the same discretisation with
   Timoshenko appendages (no shear penalty), measured: 1.7e-11 (mode 1), below 7e-13 otherwise;
   tolerance 1e-9 (the issue asks 1e-6). With Euler-Bernoulli appendages (shear off: the penalty's
   round-off moves mode 1 of the tree and the half model apart by 3.9e-8) against the exact
   frequency equation (tests/reference/hub_appendage.py): the FE floor of test_statespace,
   RTOL_HUB = 2e-5.
2. Three-blade rotor at steady spin (prescribed hub rate, gamma = 6, blades at 0, 120, 240 degrees,
   the rotating cantilever of tests/test_stiffening.py, stiffening on): every flapwise root of the
   single blade appears three times - one collective and two cyclic modes - measured within 6.4e-8
   of the single blade's (Euler-Bernoulli: the shear penalty's round-off; 2.3e-11 for Timoshenko
   blades); tolerance 1e-6; against the table and the collocation oracle as in test_statespace
   (1.5e-5, 1e-5).
3. Free-spinning rotor (revolute hub, no torque) with a flapwise load on one blade: the blades
   respond differently, and the angular momentum about the hub axis, which the load cannot change
   (a force along the axis has no moment about it), is conserved by the implicit midpoint rule to
   the Newton tolerance: measured 2.2e-15 relative (the unloaded blades do not flap at all: a
   pinned hub does not tilt); tolerance 1e-9.
4. Free-floating tree (tests/scenes.py ``free_tree``: hub, three appendages on spherical, revolute
   and fixed joints at different mounts, a tip mass on a universal joint), implicit midpoint, 0.5 s:
   linear and angular momentum to 1.1e-11 / 2.8e-11 relative at dt = 4e-3, 2.6e-12 / 1.1e-11 at
   2e-3 (the accumulated Newton tolerance; tolerance 1e-10), energy error second order: 3.4e-9
   (dt = 4e-3), 7.3e-10 (2e-3) of E0 = 1.82 J, ratio 4.7 (asserted < 1e-8 and > 3; over 1 s 3.4e-9,
   9.9e-10, ratio 3.5).
5. Sub-structuring inside a tree: an appendage cut into two segments that carries a tip mass,
   linearised at rest, has the frequencies of the uncut tree (the segments are the same FE model
   at rest, tests/test_bodysystem.py); measured 3.9e-11, tolerance 1e-9.
6. Rigid limit: a rigid hub with three very stiff rods (two on mounts, one turned; one on a rod's
   tip, turned) against the tree form of the independent rigid-body reference
   (tests/reference/rigid_chain.py): hinge angles to 2.0e-7 (dt = 1e-3) and 5.0e-8 (5e-4) over 1 s.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import scipy.linalg

import dolfmb  # noqa: F401  (loads the wheel's PETSc before dolfinx)
from dolfmb import statespace
from dolfmb.laws import TimeLaw
from dolfmb.scene import (Base, DistributedLoad, FlexibleBody, Joint, Model, RigidBody, Scene, SceneError, Solver,
                          load_scene, scene_from_dict, scene_to_dict)
from dolfmb.simulate import simulate

from tests import scenes
from tests.reference.hub_appendage import hub_appendage_frequencies
from tests.reference.rotating_beam import flapwise_frequencies
from tests.test_statespace import L, R, RTOL_HUB, beam_inertia, boom, hub_scene
from tests.test_statics import _cli, _serial_and_mpirun
from tests.test_stiffening import GAMMA, TABLE, unit_beam

TIGHT = 1e-9  # two discretisations of the same FE model (measured <= 7e-13)

TREE_TOML = """
name = "spacecraft"
[base]
kind = "free"
angular_velocity = [0.0, 0.0, 0.05]

[[bodies]]
name = "hub"
kind = "rigid"
mass = 200.0
inertia = [[50.0, 0.0, 0.0], [0.0, 60.0, 0.0], [0.0, 0.0, 70.0]]

[[bodies]]
name = "array_left"
kind = "flexible"
parent = "hub"
mount = [-0.5, 0.0, 0.0]
mount_rotation = [0.0, 0.0, 3.141592653589793]
length = 3.0
cells = 2
rho = 2700.0
E = 7e10
G = 2.7e10
A = 1e-3
Iy = 1e-8
Iz = 2e-8
Jxx = 0.2
joint = { kind = "revolute", axes = [[1.0, 0.0, 0.0]], stiffness = [5.0] }

[[bodies]]
name = "array_right"
kind = "flexible"
parent = "hub"
mount = [0.5, 0.0, 0.0]
length = 3.0
cells = 2
rho = 2700.0
E = 7e10
G = 2.7e10
A = 1e-3
Iy = 1e-8
Iz = 2e-8
Jxx = 0.2
joint = { kind = "revolute", axes = [[1.0, 0.0, 0.0]], stiffness = [5.0] }

[[bodies]]
name = "boom"
kind = "flexible"
parent = "hub"
mount = [0.0, 0.0, 0.6]
mount_rotation = [0.0, -1.5707963267948966, 0.0]
length = 2.0
cells = 2
rho = 2700.0
E = 7e10
G = 2.7e10
A = 2e-4
Iy = 1e-9
Iz = 1e-9
joint = { kind = "fixed" }
"""


# --- 1. the scene ----------------------------------------------------------------------------------


def test_tree_toml_joints_with_the_bodies(tmp_path):
    path = tmp_path / "tree.toml"
    path.write_text(TREE_TOML)
    scene = load_scene(path)
    assert scene.parents() == [-1, 0, 0, 0] and not scene.is_chain()
    assert [h.kind for h in scene.hinges] == ["revolute", "revolute", "fixed"]
    assert all(b.joint is h for b, h in zip(scene.bodies[1:], scene.hinges))
    d = scene_to_dict(scene)
    assert d["hinges"] == [] and d["bodies"][1]["joint"]["kind"] == "revolute"  # stays in the tree form
    assert d["bodies"][1]["parent"] == "hub" and "parent" not in d["bodies"][0]
    again = scene_from_dict(copy.deepcopy(d))
    assert scene_to_dict(again) == d
    # the same tree with its joints as hinges
    hinged = copy.deepcopy(d)
    hinged["hinges"] = [b.pop("joint") for b in hinged["bodies"][1:]]
    assert scene_to_dict(scene_from_dict(hinged))["bodies"] == hinged["bodies"]


def test_a_chain_stays_a_chain():
    scene = scenes.loaded_arm(1e-3, 1e-3)
    assert scene.is_chain() and scene.parents() == [-1, 0]
    d = scene_to_dict(scene)
    assert all(key not in body for body in d["bodies"] for key in ("parent", "mount", "joint"))
    assert len(d["hinges"]) == 1


def _tree_dict() -> dict:
    return scene_to_dict(load_scene_text(TREE_TOML))


def load_scene_text(text: str) -> Scene:
    import tomllib

    return scene_from_dict(tomllib.loads(text))


def _edit(path, value):
    def change(d):
        target = d
        for key in path[:-1]:
            target = target[key]
        if value is KeyError:
            del target[path[-1]]
        else:
            target[path[-1]] = value
    return change


def _both_forms(d):
    d["hinges"] = [{"kind": "fixed"}, {"kind": "fixed"}, {"kind": "fixed"}]


@pytest.mark.parametrize("change, message", [
    (_edit(["bodies", 2, "parent"], "rotor"),
     "bodies[2].parent = 'rotor': no body has this name; earlier bodies: hub, array_left"),
    (_edit(["bodies", 1, "parent"], "boom"),
     "bodies[1].parent = 'boom': body 'boom' comes later (bodies[3]): list every parent before its children "
     "(a tree has no cycles)"),
    (_edit(["bodies", 2, "parent"], "array_right"),
     "bodies[2].parent = 'array_right': a body cannot be its own parent (a cycle)"),
    (_edit(["bodies", 3, "parent"], "base"),
     "bodies[3].parent = 'base': only bodies[0] hangs on the base (a tree has one root); earlier bodies: hub, "
     "array_left, array_right"),
    (_edit(["bodies", 0, "parent"], "boom"),
     "bodies[0].parent = 'boom': not allowed: the first body hangs on the base (at base.position, turned by "
     "base.attitude)"),
    (_edit(["bodies", 3, "parent"], "array_right"),
     "bodies[3].mount = [0.0, 0.0, 0.6]: parent 'array_right' is flexible: it carries bodies at its tip only, "
     "[3, 0, 0] (m); leave mount out"),
    (_edit(["bodies", 2, "joint"], KeyError),
     "bodies[2].joint: required key missing: the other bodies give their joint with the body, so every body "
     "after the first must (or give all joints as hinges)"),
    (_edit(["bodies", 0, "joint"], {"kind": "fixed"}),
     "bodies[0].joint: not allowed: the first body hangs on the base, whose joint is base.kind with its keys"),
    (_both_forms,
     "bodies[1].joint: given with the body and as hinges[0]: give the joints either with the bodies or as hinges, "
     "not both"),
    (_edit(["bodies", 1, "joint"], {"kind": "hinge"}),
     "bodies[1].joint.kind = 'hinge': must be one of revolute, universal, spherical, fixed"),
    (_edit(["bodies", 1, "mount_rotation"], [0.0, 1.0]),
     "bodies[1].mount_rotation = [0.0, 1.0]: must be a list of 3 numbers (rad)"),
])
def test_bad_trees_name_the_field(change, message):
    d = _tree_dict()
    change(d)
    with pytest.raises(SceneError) as info:
        scene_from_dict(d)
    assert str(info.value) == message


def test_a_tree_at_rest_puts_every_body_where_its_mount_says():
    """tip_position, the centreline and the joints' bodies of the TOML tree at t = 0 (rest, no load:
    exact geometry). The left array is mounted turned by 180 degrees about z: it points along -x."""
    scene = load_scene_text(TREE_TOML)
    scene.base.angular_velocity = (0.0, 0.0, 0.0)
    scene.solver = Solver(dt=1e-3, t_end=1e-3)
    r = simulate(scene, progress=False)
    tips = r["tip_position"][0]
    np.testing.assert_allclose(tips[1], [-3.5, 0.0, 0.0], atol=1e-14)
    np.testing.assert_allclose(tips[2], [3.5, 0.0, 0.0], atol=1e-14)
    np.testing.assert_allclose(tips[3], [0.0, 0.0, 2.6], atol=1e-14)  # the boom: x turned onto +z
    line = r["centreline"][0][r["centreline_body"] == 1]
    np.testing.assert_allclose(line[:, 1:], 0.0, atol=1e-14)
    assert line[:, 0].max() == pytest.approx(-0.5) and line[:, 0].min() == pytest.approx(-3.5)
    assert list(r["joint_body"]) == ["array_left", "array_right"]
    assert list(r["joint_names"]) == ["joint2.theta1", "joint3.theta1"]
    assert np.abs(r["tip_u"]).max() == 0.0


# --- 2. hub with two appendages ----------------------------------------------------------------------


def two_appendage_hub(ratio: float, slender: bool = True, model: Model | None = None) -> Scene:
    """The pinned hub of tests/test_statespace.py (J_h = ratio J_beam) with an appendage on each side."""
    J = ratio * beam_inertia(R)
    hub = RigidBody(name="hub", mass=1.0, inertia=((J, 0, 0), (0, J, 0), (0, 0, J)))
    right = dataclass_replace(boom(8, 4, slender), name="right", parent="hub", mount=(R, 0.0, 0.0),
                              joint=Joint(kind="fixed"))
    left = dataclass_replace(boom(8, 4, slender), name="left", parent="hub", mount=(-R, 0.0, 0.0),
                             mount_rotation=(0.0, 0.0, math.pi), joint=Joint(kind="fixed"))
    return Scene(name="two appendages", model=model or Model(shear=False, rotatory_inertia=True),
                 base=Base(kind="revolute", joint=Joint(kind="revolute", axes=((0, 0, 1),))), bodies=[hub, right, left])


def dataclass_replace(obj, **changes):
    import dataclasses

    return dataclasses.replace(obj, **changes)


def dense_modes(scene: Scene) -> tuple[statespace.LinearModel, statespace.Modes]:
    model = statespace.linearize(scene)
    return model, statespace.modes(model, 40, solver="dense")


def family_masks(model, result, bodies, plane_fields):
    """Per mode: does it live in ``plane_fields`` of ``bodies`` (more than 1e3 x the other plane)?"""
    other = {"xy": ("u_z", "psi_y"), "xz": ("u_y", "psi_z")}
    fields = {"xy": ("u_y", "psi_z"), "xz": ("u_z", "psi_y")}

    def rows(names):
        return np.array([any(n.startswith(f"{b}.{f}") and not n.endswith("_rate") for b in bodies for f in names)
                         for n in model.state_names])

    inside, outside = rows(fields[plane_fields]), rows(other[plane_fields])
    a = np.linalg.norm(result.vectors[inside], axis=0)
    b = np.linalg.norm(result.vectors[outside], axis=0)
    return a > 1e3 * b


def hub_families(scene: Scene, bodies: tuple[str, ...]):
    """Dense modes of ``scene``: the in-plane frequencies that turn the hub (joint1.theta1) and those that
    do not, and the out-of-plane ones (four of each, pairs for two appendages out of plane)."""
    model, result = dense_modes(scene)
    assert result.zero_roots == 2 and not result.unstable.any()
    theta = model.state_names.index("joint1.theta1")
    coordinates = np.array([not n.endswith("_rate") for n in model.state_names])
    turns = np.abs(result.vectors[theta]) > 1e-6 * np.abs(result.vectors[coordinates]).max(axis=0)
    in_plane, out_of_plane = (family_masks(model, result, bodies, plane) for plane in ("xy", "xz"))
    return (result.frequency[in_plane & turns][:4], result.frequency[in_plane & ~turns][:4],
            result.frequency[out_of_plane][:4 * len(bodies)])


def clamped_appendage(slender: bool, model: Model) -> Scene:
    return Scene(name="clamped appendage", model=model, base=Base(kind="clamped"), bodies=[boom(8, 4, slender)])


def test_two_appendages_split_into_the_half_hub_and_the_clamped_appendage():
    """Timoshenko appendages (shear on, r_g^2 = 1e-4: no penalty, so the three FE models agree to
    round-off): measured 1.7e-11 (mode 1) and below 7e-13."""
    model = Model(rotatory_inertia=True)
    antisymmetric, symmetric, out_of_plane = hub_families(two_appendage_hub(2.0, False, model), ("right", "left"))
    half, _, _ = hub_families(hub_scene(1.0, slender=False, model=model), ("boom",))
    clamped_model, clamped = dense_modes(clamped_appendage(False, model))
    clamped_in = clamped.frequency[family_masks(clamped_model, clamped, ("boom",), "xy")][:4]
    clamped_out = clamped.frequency[family_masks(clamped_model, clamped, ("boom",), "xz")][:4]
    np.testing.assert_allclose(antisymmetric, half, rtol=TIGHT)
    np.testing.assert_allclose(symmetric, clamped_in, rtol=TIGHT)
    np.testing.assert_allclose(out_of_plane, np.repeat(clamped_out, 2), rtol=TIGHT)
    assert np.all(np.abs(antisymmetric / clamped_in - 1) > 1e-3)  # the hub matters


def test_two_appendages_against_the_exact_frequency_equations():
    """Euler-Bernoulli appendages (shear off): against the exact equations of
    tests/reference/hub_appendage.py to the FE floor of tests/test_statespace.py, RTOL_HUB. (The
    shear penalty costs the three FE models their round-off agreement: mode 1 of the tree and of the
    half model differ by 3.9e-8 here, 1.7e-11 with shear on.)"""
    antisymmetric, symmetric, out_of_plane = hub_families(two_appendage_hub(2.0), ("right", "left"))
    np.testing.assert_allclose(antisymmetric, hub_appendage_frequencies(beam_inertia(), R, L, 1.0, 1.0, count=4),
                               rtol=RTOL_HUB)
    np.testing.assert_allclose(symmetric, hub_appendage_frequencies(np.inf, R, L, 1.0, 1.0, count=4), rtol=RTOL_HUB)
    np.testing.assert_allclose(out_of_plane, np.repeat(hub_appendage_frequencies(np.inf, R, L, 2.0, 1.0, count=4), 2),
                               rtol=RTOL_HUB)


# --- 3. rotors ---------------------------------------------------------------------------------------------


def rotor(hub_base: Base, blades: int = 3, model: Model | None = None, loads=(), solver: Solver | None = None,
          cells: int = 8, degree: int = 4) -> Scene:
    """A rigid hub with ``blades`` rotating cantilevers of tests/test_stiffening.py at equal angles about z."""
    hub = RigidBody(name="hub", mass=1.0, inertia=((0.5, 0, 0), (0, 0.5, 0), (0, 0, 1.0)))
    parts = [dataclass_replace(unit_beam(cells, degree), name=f"blade{k + 1}", parent="hub",
                               mount_rotation=(0.0, 0.0, 2 * math.pi * k / blades), joint=Joint(kind="fixed"))
             for k in range(blades)]
    return Scene(name="rotor", model=model or Model(shear=False, rotatory_inertia=False, geometric_stiffening=True),
                 solver=solver or Solver(method="alpha"), base=hub_base, bodies=[hub, *parts], loads=list(loads))


def flap_roots(scene: Scene, limit: float = 100.0) -> np.ndarray:
    """Steady-spin flapwise roots (Im lambda > 0, modes with u_z beyond u_y) below ``limit`` 1/s."""
    model = statespace.linearize(scene)
    lam, vec = scipy.linalg.eig(model.A_d, model.E)
    keep = np.isfinite(lam) & (np.abs(lam) < limit) & (lam.imag > 0)
    lam, vec = lam[keep], vec[:, keep]
    rows = {f: np.array([f".{f}(" in name and "_rate" not in name for name in model.state_names])
            for f in ("u_y", "u_z")}
    u_y, u_z = (np.linalg.norm(vec[rows[f]], axis=0) for f in ("u_y", "u_z"))
    return np.sort(lam.imag[u_z > u_y])


def test_three_blade_rotor_has_the_single_blades_flapwise_roots():
    """Euler-Bernoulli blades (the oracle's model: shear and rotatory inertia off). The triple roots of the
    tree agree with the single blade's to 6.4e-8 (the shear penalty's round-off, as for the hub of part 1;
    Timoshenko blades, without a penalty: 2.3e-11); tolerance 1e-6, as the issue asks."""
    spin = Base(kind="prescribed", attitude_law=TimeLaw(law="rate", rate=GAMMA))
    three = flap_roots(rotor(spin))
    one = flap_roots(rotor(spin, blades=1))
    assert one.size == 3 and three.size == 9
    np.testing.assert_allclose(three, np.repeat(one, 3), rtol=1e-6)
    np.testing.assert_allclose(one, TABLE, rtol=1.5e-5)
    np.testing.assert_allclose(one, flapwise_frequencies(GAMMA), rtol=1e-5)


def test_free_rotor_under_one_blades_flap_load_keeps_its_axial_angular_momentum():
    spin = Base(kind="revolute", joint=Joint(kind="revolute", axes=((0, 0, 1),), rates=(GAMMA,)))
    load = DistributedLoad(body="blade1", force=(0.0, 0.0, "0.5*sin(20*t)*x"))
    scene = rotor(spin, loads=[load], model=Model(shear=False, rotatory_inertia=True, geometric_stiffening=True),
                  solver=Solver(method="midpoint", dt=5e-3, t_end=0.5), cells=4, degree=3)
    r = simulate(scene, progress=False)
    H = r["angular_momentum"][:, 2]
    assert abs(H[0]) > 1.0
    assert np.abs(H - H[0]).max() <= 1e-9 * abs(H[0])
    flap = r["tip_u"][:, 1:, 2]  # the blades' flapwise tip displacements
    assert np.abs(flap[:, 0]).max() > 1e-3
    assert np.abs(flap[:, 0] - flap[:, 1]).max() > 0.5 * np.abs(flap[:, 0]).max()  # loaded vs not
    np.testing.assert_allclose(flap[:, 1], flap[:, 2], atol=1e-9 * np.abs(flap[:, 0]).max())  # the others alike


# --- 4. a free-floating tree ---------------------------------------------------------------------------------


def test_free_tree_midpoint_conserves_momenta_and_energy_converges_at_order_two():
    errors = []
    for dt in (4e-3, 2e-3):
        r = simulate(scenes.free_tree(dt, 0.5), progress=False)
        P, H, E = r["linear_momentum"], r["angular_momentum"], r["kinetic"] + r["strain"]
        assert np.abs(P - P[0]).max() <= 1e-10 * np.abs(P[0]).max()
        assert np.abs(H - H[0]).max() <= 1e-10 * np.abs(H[0]).max()
        errors.append(np.abs(E - E[0]).max() / E[0])
        assert np.abs(r["tip_u"][:, 1:4]).max() > 1e-4  # the appendages deform
    assert errors[0] < 1e-8 and errors[0] / errors[1] > 3.0, errors


# --- 5. sub-structuring in a tree ----------------------------------------------------------------------------


def test_segmented_appendage_with_a_tip_mass_has_the_uncut_trees_frequencies():
    def tree(segments: int) -> Scene:
        hub = RigidBody(name="hub", mass=5.0, inertia=((1.0, 0, 0), (0, 1.0, 0), (0, 0, 1.0)))
        arm = scenes.aluminium_bar("arm", 1.0, 4, 1e9, degree=4, parent="hub", mount=(0.2, 0.0, 0.0),
                                   segments=segments, joint=Joint(kind="fixed"))
        other = scenes.aluminium_bar("other", 0.8, 4, 1e9, degree=4, parent="hub", mount=(-0.2, 0.0, 0.0),
                                     mount_rotation=(0.0, 0.0, math.pi), joint=Joint(kind="fixed"))
        mass = RigidBody(name="mass", parent="arm", mass=0.05, com=(0.01, 0.0, 0.0),
                         inertia=((1e-5, 0, 0), (0, 1e-5, 0), (0, 0, 1e-5)), joint=Joint(kind="fixed"))
        return Scene(name="segmented tree", base=Base(kind="revolute", joint=Joint(kind="revolute", axes=((0, 0, 1),))),
                     bodies=[hub, arm, other, mass])

    whole, cut = (statespace.modes(statespace.linearize(tree(k)), 8, solver="dense").frequency[:8] for k in (1, 2))
    np.testing.assert_allclose(cut, whole, rtol=TIGHT)


# --- 6. the rigid limit ---------------------------------------------------------------------------------------

HUB = dict(mass=2.0, com=(0.1, 0.05, 0.0), inertia=((0.2, 0.01, 0.0), (0.01, 0.3, 0.0), (0.0, 0.0, 0.4)))
ROD_LENGTHS = (0.8, 0.6, 0.5)
ROD_AXES = ((0.0, 1.0, 0.0), (0.0, 0.0, 1.0), (0.0, 0.0, 1.0))
MOUNTS = ((0.5, 0.1, 0.0), (-0.3, 0.2, 0.05), None)  # the third rod on the first one's tip
TURNS = ((0.0, 0.0, 0.0), (0.0, 0.0, 2 * math.pi / 3), (0.6 / math.sqrt(2), 0.6 / math.sqrt(2), 0.0))
TREE_TORQUES = (TimeLaw(law="sinusoid", amplitude=1.0, frequency=3.0),
                TimeLaw(law="sinusoid", amplitude=0.3, frequency=5.0, phase=0.3),
                TimeLaw(law="constant", value=0.05), TimeLaw(law="sinusoid", amplitude=0.05, frequency=4.0))
TREE_THETA0, TREE_RATE0 = (0.1, 0.2, -0.3, 0.4), (0.5, -0.3, 1.0, 0.2)


def stiff_tree(dt: float, t_end: float) -> Scene:
    """A rigid hub on a z hinge carrying two very stiff rods at mounts (the second turned 120 degrees
    about z) and a third rod on the first rod's tip, turned 0.6 rad about (1, 1, 0)/sqrt(2): the rods of
    tests/scenes.py ``stiff_chain`` (E = 1e14 Pa), revolute joints driven by torques."""
    hub = RigidBody(name="hub", **HUB)
    joints = [Joint(kind="revolute", axes=(axis,), angles=(a,), rates=(r,), torques=(law,))
              for axis, a, r, law in zip(((0.0, 0.0, 1.0),) + ROD_AXES, TREE_THETA0, TREE_RATE0, TREE_TORQUES)]
    parents = ("hub", "hub", "rod1")
    rods = [FlexibleBody(name=f"rod{i + 1}", length=length, cells=4, degree=2, rho=2700.0, E=1e14, G=1e14 / 2.6,
                         A=1e-3, Iy=1e-7, Iz=1.5e-7, parent=parent, mount=mount, mount_rotation=turn, joint=joint)
             for i, (length, parent, mount, turn, joint) in enumerate(zip(ROD_LENGTHS, parents, MOUNTS, TURNS,
                                                                          joints[1:]))]
    return Scene(name="stiff tree", solver=Solver(t_end=t_end, dt=dt, method="alpha", rho_inf=0.5, output_every=10),
                 base=Base(kind="revolute", joint=joints[0]), bodies=[hub, *rods])


def test_rigid_limit_of_a_tree_matches_the_independent_rigid_multibody_solution():
    """Very stiff rods on a rigid hub reproduce the tree form of tests/reference/rigid_chain.py (Featherstone's
    RNEA / CRBA over the parent array): hinge angles over 1 s, as the chain's rigid limit in
    tests/test_dynamics.py. Measured (generalized-alpha, rho_inf = 0.5): max angle error 2.0e-7 at
    dt = 1e-3, 5.0e-8 at 5e-4 (second order: the stepping error, not the rods' stiffness); the test runs
    dt = 1e-3 against 5e-7."""
    from tests.reference import rigid_chain as rc

    scene = stiff_tree(1e-3, 1.0)
    r = simulate(scene, progress=False)
    rods = scene.bodies[1:]
    rotations = [np.eye(3)] + [rc.rodrigues(np.asarray(v) / max(np.linalg.norm(v), 1e-300), np.linalg.norm(v)).T
                               for v in TURNS]
    theta, _ = rc.simulate_chain(
        [0.0, *ROD_LENGTHS], [0.0] + [b.rho * b.A for b in rods],
        [(0.0, 0.0, 0.0)] + [(b.Jxx, b.Jyy, b.Jzz) for b in rods],
        np.array(((0.0, 0.0, 1.0),) + ROD_AXES), list(TREE_THETA0), list(TREE_RATE0),
        lambda s: np.array([law.value_at(s) for law in TREE_TORQUES]), r["t"],
        parent=[-1, 0, 0, 1], mounts=[(0.0, 0.0, 0.0), MOUNTS[0], MOUNTS[1], (ROD_LENGTHS[0], 0.0, 0.0)],
        mount_rotations=rotations, bodies=[{"mass": HUB["mass"], "com": HUB["com"], "inertia": HUB["inertia"]},
                                           None, None, None])
    assert abs(r["t"][-1] - 1.0) < 1e-9
    assert np.abs(theta - theta[0]).max() > 0.5  # it moves
    err = np.abs(r["joint_angles"] - theta).max()
    assert err < 5e-7, err


# --- 7. the command line, MPI -----------------------------------------------------------------------------------


def test_info_says_where_each_joint_sits(tmp_path):
    path = tmp_path / "tree.toml"
    path.write_text(TREE_TOML)
    done = _cli("info", str(path))
    assert done.returncode == 0, done.stderr
    assert ("hinge 2: revolute of body 2 'array_left' on 'hub' at [-0.5, 0.0, 0.0] m, turned by "
            "[0.0, 0.0, 3.141592653589793] rad stiffness=[5.0]") in done.stdout
    assert "hinge 4: fixed of body 4 'boom' on 'hub' at [0.0, 0.0, 0.6] m" in done.stdout


@pytest.mark.mpi
def test_tree_run_under_mpirun_equals_serial(tmp_path):
    """The spacecraft of the TOML example spinning about the boom with a torque on one array drive, 10
    steps: ``mpirun -n 2`` gives the serial channels to 1e-10 of each channel's largest value (the
    Newton tolerance; measured 2.1e-15)."""
    path = tmp_path / "tree.toml"
    text = TREE_TOML.replace('name = "spacecraft"', 'name = "spacecraft"\n[solver]\nt_end = 0.05\ndt = 5e-3\n')
    text = text.replace('joint = { kind = "revolute", axes = [[1.0, 0.0, 0.0]], stiffness = [5.0] }\n\n[[bodies]]\n'
                        'name = "boom"', 'joint = { kind = "revolute", axes = [[1.0, 0.0, 0.0]], stiffness = [5.0], '
                        'torques = [0.2] }\n\n[[bodies]]\nname = "boom"')
    path.write_text(text)
    assert load_scene(path).hinges[1].torques[0].value == 0.2
    runs = _serial_and_mpirun("run", path, tmp_path, "--no-progress")
    assert np.abs(runs[0]["joint_angles"][-1]).max() > 1e-4
    for key in ("tip_u", "tip_psi", "tip_position", "joint_angles", "joint_rates", "kinetic", "strain",
                "angular_momentum", "centreline", "section_moments"):
        a, b = runs[0][key], runs[2][key]
        assert np.abs(b - a).max() <= 1e-10 * max(np.abs(a).max(), 1e-300), key


def test_static_sag_of_two_appendages_on_a_clamped_hub():
    """A clamped hub with an appendage on each side under gravity along -y, solved statically: the root
    shear and moment of a cantilever under its weight q = rho A g in each appendage's own axes, Q_y =
    -q (L - x), M_z = -q (L - x)^2 / 2 on the right; the left one is turned 180 degrees about z, so gravity
    pulls along its +y and both change sign. P4 holds the quartic deflection: exact to round-off (measured
    8.8e-14 of q L^2 / 2; tolerance 1e-10), and the tips sag alike (1.3e-15 m)."""
    from tests.test_internal_loads import SECTION

    gravity, length = 9.81, 1.0
    hub = RigidBody(name="hub", mass=1.0, inertia=((1.0, 0, 0), (0, 1.0, 0), (0, 0, 1.0)))
    right = FlexibleBody(name="right", length=length, cells=2, degree=4, parent="hub", mount=(0.3, 0.0, 0.0),
                         joint=Joint(kind="fixed"), **SECTION)
    left = FlexibleBody(name="left", length=length, cells=2, degree=4, parent="hub", mount=(-0.3, 0.0, 0.0),
                        mount_rotation=(0.0, 0.0, math.pi), joint=Joint(kind="fixed"), **SECTION)
    scene = Scene(name="sag", model=Model(gravity=(0.0, -gravity, 0.0)), base=Base(kind="clamped"),
                  bodies=[hub, right, left], solver=Solver(kind="static"))
    r = simulate(scene, progress=False)
    q = SECTION["rho"] * SECTION["A"] * gravity
    scale = q * length**2 / 2
    for body, sign in ((1, 1.0), (2, -1.0)):
        inside = r["centreline_body"] == body
        x = np.abs(r["centreline"][0][inside, 0]) - 0.3  # along the appendage, from its root
        np.testing.assert_allclose(r["section_forces"][0][inside, 1], -sign * q * (length - x), rtol=0,
                                   atol=1e-10 * scale)
        np.testing.assert_allclose(r["section_moments"][0][inside, 2], -sign * q * (length - x) ** 2 / 2, rtol=0,
                                   atol=1e-10 * scale)
    tips = r["tip_position"][0]
    assert tips[1, 1] < -1e-4  # both sag along -y, by the same amount
    np.testing.assert_allclose(tips[2], tips[1] * [-1.0, 1.0, 1.0], rtol=0, atol=1e-12)


def test_messages_name_a_tree_joint_where_it_was_given():
    """Error paths of hinge loads (integrate.load_source, the statics' unsprung list) name the field the
    scene gave: ``bodies[k].joint`` in tree form, ``hinges[k - 1]`` in chain form."""
    from dolfmb.integrate import load_source
    from dolfmb.statics import _unsprung

    tree = load_scene_text(TREE_TOML)
    assert tree.hinge_path(0) == "bodies[1].joint"
    assert load_source("joint2.torque1", tree)[0] == "hinge torque joint2.torque1 (bodies[1].joint.torques[0])"
    loose = load_scene_text(TREE_TOML.replace(", stiffness = [5.0] }", " }", 1))
    assert _unsprung(loose) == ["bodies[1].joint (revolute)"]
    chain = scenes.loaded_arm(1e-3, 0.01)
    assert chain.hinge_path(0) == "hinges[0]"
    assert load_source("joint2.torque1", chain)[0] == "hinge torque joint2.torque1 (hinges[0].torques[0])"
