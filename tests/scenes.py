"""Scenes shared by the dynamics tests (Python objects, no files)."""

from __future__ import annotations

from dolfmb.laws import TimeLaw
from dolfmb.expressions import parse_expression
from dolfmb.scene import Base, DistributedLoad, FlexibleBody, Joint, Model, RigidBody, Scene, Solver


def aluminium_bar(name: str, length: float, cells: int = 2, E: float = 1e8, degree: int = 2, **kw) -> FlexibleBody:
    """A slender bar, 1 cm^2, softened (E) so that its modes are resolved by the steps used."""
    return FlexibleBody(name=name, length=length, cells=cells, degree=degree, rho=2700.0, E=E, G=E / 2.6,
                        A=1e-4, Iy=2e-9, Iz=3e-9, **kw)


def free_chain(dt: float, t_end: float, method: str = "midpoint", E: float = 1e8, cells: int = 2) -> Scene:
    """Free-floating chain of 3 flexible bodies, spherical then universal hinge,
    rigid and elastic initial velocities, no load."""
    bodies = [
        aluminium_bar("a", 1.0, cells, E, initial_velocity=(0.05, -0.02, 0.1, 0.0, 0.0)),
        aluminium_bar("b", 0.8, cells, E, initial_velocity=(0.0, 0.03, 0.0, 0.02, 0.0)),
        aluminium_bar("c", 0.6, cells, E, initial_velocity=(0.02, 0.0, 0.0, 0.0, 0.05)),
    ]
    base = Base(kind="free", velocity=(0.1, -0.2, 0.05), angular_velocity=(0.3, -0.5, 0.8))
    hinges = [
        Joint(kind="spherical", rotation=(0.1, 0.2, -0.3), angular_velocity=(0.5, 0.2, -0.4)),
        Joint(kind="universal", axes=((0, 0, 1), (0, 1, 0)), angles=(0.3, -0.2), rates=(0.7, -0.5)),
    ]
    return Scene(name="free chain", solver=Solver(t_end=t_end, dt=dt, method=method, rho_inf=0.8),
                 base=base, bodies=bodies, hinges=hinges)


RIGID_LENGTHS = (1.0, 0.8, 0.6)
RIGID_AXES = ((0.0, 0.0, 1.0), (0.0, 1.0, 0.0), (1.0, 0.0, 0.0))
RIGID_THETA0 = (0.1, 0.2, 0.0)
RIGID_RATE0 = (0.5, -0.3, 1.0)
RIGID_TORQUES = (TimeLaw(law="sinusoid", amplitude=2.0, frequency=3.0),
                 TimeLaw(law="sinusoid", amplitude=1.0, frequency=5.0, phase=0.3),
                 TimeLaw(law="constant", value=0.05))


def stiff_chain(dt: float, t_end: float, method: str = "alpha", E: float = 1e14) -> Scene:
    """Three very stiff bars, revolute hinges about z, y, x, driven by hinge torques."""
    bodies = [FlexibleBody(name=f"link{i + 1}", length=length, cells=4, degree=2, rho=2700.0, E=E, G=E / 2.6,
                           A=1e-3, Iy=1e-7, Iz=1.5e-7) for i, length in enumerate(RIGID_LENGTHS)]
    joints = [Joint(kind="revolute", axes=(axis,), angles=(a,), rates=(r,), torques=(law,))
              for axis, a, r, law in zip(RIGID_AXES, RIGID_THETA0, RIGID_RATE0, RIGID_TORQUES)]
    return Scene(name="stiff chain", solver=Solver(t_end=t_end, dt=dt, method=method, rho_inf=0.5, output_every=10),
                 base=Base(kind="revolute", joint=joints[0]), bodies=bodies, hinges=joints[1:])


def loaded_arm(dt: float, t_end: float, method: str = "midpoint") -> Scene:
    """Two flexible links on a revolute base with hinge torques and a distributed load."""
    from dolfmb.expressions import parse_expression
    from dolfmb.scene import DistributedLoad

    bodies = [aluminium_bar("l1", 1.0, 3, 5e8), aluminium_bar("l2", 0.7, 3, 5e8)]
    base = Base(kind="revolute", joint=Joint(kind="revolute", axes=((0, 0, 1),),
                                             torques=(TimeLaw(law="sinusoid", amplitude=0.5, frequency=4.0),)))
    hinges = [Joint(kind="revolute", axes=((0, 1, 0),), angles=(0.3,),
                    torques=(TimeLaw(law="ramp", value=0.2, ramp_time=0.2),))]
    loads = [DistributedLoad(body="l2", force=(0.0, parse_expression("0.3*sin(6*t)*x"), 0.1),
                             torque=(0.01, 0.0, 0.0))]
    return Scene(name="loaded arm", solver=Solver(t_end=t_end, dt=dt, method=method),
                 base=base, bodies=bodies, hinges=hinges, loads=loads)


def hub_with_appendage(dt: float, t_end: float) -> Scene:
    """A free rigid hub carrying a flexible appendage on a revolute hinge."""
    hub = RigidBody(name="hub", mass=20.0, com=(0.2, 0.05, 0.0),
                    inertia=((1.0, 0.1, 0.0), (0.1, 2.0, 0.0), (0.0, 0.0, 2.5)), next_hinge=(0.4, 0.0, 0.0))
    boom = aluminium_bar("boom", 2.0, 3, 1e9, initial_velocity=(0.05, 0.02, 0.0, 0.0, 0.0))
    base = Base(kind="free", velocity=(0.0, 0.1, 0.0), angular_velocity=(0.0, 0.0, 0.2))
    hinges = [Joint(kind="revolute", axes=((0, 0, 1),), rates=(0.3,))]
    return Scene(name="hub", solver=Solver(t_end=t_end, dt=dt, method="midpoint"), base=base, bodies=[hub, boom],
                 hinges=hinges)


def loaded_arm_all_terms(dt: float, t_end: float, method: str = "midpoint") -> Scene:
    """loaded_arm with every term beyond the paper: geometric stiffening with the axial field,
    gravity, Rayleigh damping on both links, a hinge spring and dampers."""
    import dataclasses

    from dolfmb.scene import Model

    scene = loaded_arm(dt, t_end, method)
    scene.model = Model(geometric_stiffening=True, axial=True, gravity=(0.0, -9.81, -2.0))
    scene.bodies = [dataclasses.replace(b, mass_damping=0.5, stiffness_damping=1e-4) for b in scene.bodies]
    scene.hinges = [dataclasses.replace(scene.hinges[0], stiffness=(2.0,), neutral_angles=(0.1,), damping=(0.05,))]
    scene.base = dataclasses.replace(scene.base, joint=dataclasses.replace(scene.base.joint, damping=(0.02,)))
    return scene


#: TOML of the small flexible bar "a" (1 m, 2 cells P2, aluminium-like, 1 cm^2) that the command-line
#: tests put on a hinge: append it to a scene's [solver] and [base] tables
SMALL_BAR_TOML = """\
[[bodies]]
kind = "flexible"
name = "a"
length = 1.0
cells = 2
degree = 2
rho = 2700.0
E = 7e10
G = 2.7e10
A = 1e-4
Iy = 1e-9
Iz = 1e-9
"""


def four_link_arm(dt: float, t_end: float, method: str = "alpha") -> Scene:
    """loaded_arm_all_terms without stiffening (gravity, damping, springs, distributed load, hinge
    torques) and two more links on a universal and a revolute hinge: four bodies, the body-local system."""
    from dolfmb.scene import Model

    scene = loaded_arm_all_terms(dt, t_end, method)
    scene.model = Model(gravity=(0.0, -9.81, -2.0))
    scene.bodies = scene.bodies + [aluminium_bar(f"l{k}", 0.5, 3, 5e8) for k in (3, 4)]
    scene.hinges = scene.hinges + [Joint(kind="universal", axes=((0, 0, 1), (0, 1, 0)), angles=(0.2, -0.1)),
                                   Joint(kind="revolute", axes=((0, 1, 0),), angles=(0.2,))]
    return scene


def free_tree(dt: float, t_end: float, method: str = "midpoint", E: float = 1e9, cells: int = 2,
              tip_frames: str = "exact", full: bool = True) -> Scene:
    """A free-floating tree (issue 11): a rigid hub with three flexible appendages at different
    mounts - a spherical joint, a revolute joint on a mount turned by 180 degrees about z and a
    fixed joint on a mount turned by -90 degrees about y (a boom) -
    and a rigid tip mass on a universal joint at the tip of the second appendage; rigid and
    elastic initial velocities, no load. The joints are given with the bodies (the tree form).
    ``full=False``: the hub and the first two appendages only (small whole-chain forms)."""
    hub = RigidBody(name="hub", mass=20.0, com=(0.05, 0.02, -0.01),
                    inertia=((2.0, 0.1, 0.0), (0.1, 3.0, 0.05), (0.0, 0.05, 2.5)))
    bodies = [
        hub,
        aluminium_bar("array_a", 1.0, cells, E, parent="hub", mount=(0.3, 0.0, 0.0),
                      joint=Joint(kind="spherical", rotation=(0.1, 0.2, -0.3), angular_velocity=(0.5, 0.2, -0.4)),
                      initial_velocity=(0.05, -0.02, 0.1, 0.0, 0.0)),
        aluminium_bar("array_b", 0.8, cells, E, parent="hub", mount=(-0.3, 0.05, 0.0),
                      mount_rotation=(0.0, 0.0, 3.141592653589793),
                      joint=Joint(kind="revolute", axes=((0, 1, 0),), angles=(0.3,), rates=(0.7,)),
                      initial_velocity=(0.0, 0.03, 0.0, 0.02, 0.0)),
        aluminium_bar("boom", 0.6, cells, E, parent="hub", mount=(0.0, 0.0, 0.25),
                      mount_rotation=(0.0, -1.5707963267948966, 0.0), joint=Joint(kind="fixed"),
                      initial_velocity=(0.02, 0.0, 0.0, 0.0, 0.05)),
        RigidBody(name="tip_mass", parent="array_b", mass=0.05, com=(0.02, 0.0, 0.0),
                  inertia=((1e-5, 0.0, 0.0), (0.0, 2e-5, 0.0), (0.0, 0.0, 2e-5)),
                  joint=Joint(kind="universal", axes=((0, 0, 1), (0, 1, 0)), angles=(0.3, -0.2), rates=(0.7, -0.5))),
    ]
    base = Base(kind="free", velocity=(0.1, -0.2, 0.05), angular_velocity=(0.3, -0.5, 0.8))
    bodies = bodies if full else bodies[:3]
    return Scene(name="free tree", model=Model(tip_frames=tip_frames),
                 solver=Solver(t_end=t_end, dt=dt, method=method, rho_inf=0.8), base=base, bodies=bodies)


def fork(dt: float, t_end: float, method: str = "alpha", full: bool = True) -> Scene:
    """A tree on a flexible trunk (issue 11): a revolute base, a flexible trunk carrying two flexible
    branches at its tip (a revolute joint, and a spherical one on a mount turned 90 degrees about x),
    the second branch carrying a rigid hub that carries a third branch at a mount off its axis; hinge
    torques, a hinge spring and a distributed load on one branch. ``full=False``: the trunk and its two
    branches only (small whole-chain forms)."""
    trunk = aluminium_bar("trunk", 1.0, 2, 1e9, initial_velocity=(0.03, -0.01, 0.02, 0.0, 0.01))
    left = aluminium_bar("left", 0.7, 2, 1e9, parent="trunk",
                         joint=Joint(kind="revolute", axes=((0, 0, 1),), angles=(0.5,), rates=(-0.4,),
                                     torques=(TimeLaw(law="sinusoid", amplitude=0.05, frequency=2.0),),
                                     stiffness=(0.3,)))
    right = aluminium_bar("right", 0.6, 2, 1e9, parent="trunk", mount_rotation=(1.5707963267948966, 0.0, 0.0),
                          joint=Joint(kind="spherical", rotation=(0.0, 0.0, -0.6), angular_velocity=(0.1, -0.2, 0.3)))
    hub = RigidBody(name="hub", parent="right", mass=0.2, com=(0.03, 0.01, 0.0),
                    inertia=((1e-4, 0.0, 0.0), (0.0, 2e-4, 0.0), (0.0, 0.0, 2e-4)), next_hinge=(0.05, 0.0, 0.0),
                    joint=Joint(kind="fixed", rotation=(0.0, 0.2, 0.0)))
    twig = aluminium_bar("twig", 0.4, 2, 1e9, parent="hub", mount=(0.02, 0.04, 0.0), mount_rotation=(0.0, 0.0, 0.8),
                         joint=Joint(kind="revolute", axes=((0, 1, 0),), angles=(-0.2,), rates=(0.5,)))
    base = Base(kind="revolute", joint=Joint(kind="revolute", axes=((0, 1, 0),), angles=(0.2,), rates=(0.3,),
                                             torques=(TimeLaw(law="constant", value=0.02),)))
    loads = [DistributedLoad(body="left", force=(0.0, parse_expression("0.2*sin(5*t)*x"), 0.05))]
    return Scene(name="fork", model=Model(tip_frames="paper"), solver=Solver(t_end=t_end, dt=dt, method=method),
                 base=base, bodies=[trunk, left, right, hub, twig] if full else [trunk, left, right], loads=loads)


def stiffened_arm(dt: float, t_end: float, method: str = "alpha", cells: int = 4) -> Scene:
    """The planar two-link arm of benchmarks/peer_exudyn.py (demos/two_link_arm.toml's aluminium flat
    bars, 1 m x 25 x 3 mm and 0.8 m x 20 x 2 mm, revolute shoulder and elbow about z) with geometric
    stiffening and the axial field, driven by sinusoidal hinge torques (0.4 Hz, 3 and 0.66 N m):
    the membrane coupling E A u' of its bending and axial fields turns with the deflection, so its
    lagged Newton matrix goes stale in the body forms (dolfmb.integrate.FORM_REFRESH_RATIO)."""
    alu = dict(rho=2700.0, E=7.0e10, G=2.6e10, degree=2, cells=cells)
    bodies = [FlexibleBody(name="upper_arm", length=1.0, A=7.5e-5, Iy=3.90625e-9, Iz=5.625e-11, J=2.0799e-10, **alu),
              FlexibleBody(name="forearm", length=0.8, A=4.0e-5, Iy=1.3333333e-9, Iz=1.3333333e-11, J=4.9973e-11,
                           **alu)]
    z = ((0, 0, 1),)
    base = Base(kind="revolute", joint=Joint(kind="revolute", axes=z,
                                             torques=(TimeLaw(law="sinusoid", amplitude=3.0, frequency=0.4),)))
    hinges = [Joint(kind="revolute", axes=z, torques=(TimeLaw(law="sinusoid", amplitude=0.66, frequency=0.4),))]
    return Scene(name="stiffened arm", model=Model(geometric_stiffening=True, axial=True),
                 solver=Solver(t_end=t_end, dt=dt, method=method), base=base, bodies=bodies, hinges=hinges)
