#!/usr/bin/env python
"""Peer benchmark: dolfmb against Exudyn on the same planar flexible multibody problems.

Three problems, each run in both codes with generalized-alpha at several
meshes and time steps; the error of every run is taken against a converged
reference run *of the same code* (so that the difference between the two
models does not enter), and the wall time against that error is the
work-precision curve of the code.  The curves are interpolated in log-log at
an error of 1e-4 and the ratio of wall times dolfmb / Exudyn is reported, for
three clocks: the stepping loop alone, the whole in-process run (model build
+ stepping; for dolfmb one ``simulate()`` call with the forms already
compiled in the process) and the whole process (interpreter start, import,
build, run, exit), the last measured for the cheapest run of each code that
reaches the target.  The two codes' runs are interleaved (A, B, A, B) and
repeated; times are medians.  No timed assertions.

Problems and data
-----------------
1. ``pendulum``: a flexible pendulum under gravity.  The upper arm of
   ``demos/two_link_arm.toml`` (aluminium flat bar, 1.0 m x 25 mm x 3 mm,
   rho = 2700 kg/m^3, E = 70 GPa, G = 26 GPa, shear factor 5/6), on a
   revolute ground hinge at one end, released from rest in the horizontal
   position (g = 9.81 m/s^2), bending in the plane of the swing about its
   weak axis (EI = 3.94 N m^2, first free-pinned bending mode 68 rad/s; the
   tip lags by ~1 % of the length), until t_end = 0.5 s (just past the
   lowest point).  The release loads the straight bar suddenly and rings all
   of its bending modes, so the bar has light structural damping, stiffness
   proportional (Rayleigh beta = 3e-4 s: zeta = 1.0 % at 68 rad/s, 3 % at the
   second mode, the axial and shear modes overdamped); without it the
   high modes ring through the whole run and the error falls slowly and
   erratically (measured with Exudyn, 16 elements, dt = 3.1e-4 s: 2.3e-3
   undamped, 1.7e-4 damped).  dolfmb model:
   ``geometric_stiffening`` and ``axial`` on (the centrifugal and gravity
   tension, extensible with E A, as in Exudyn's geometrically exact beam).
   Quantities: elastic tip deflection u_y in the body axes (the root section
   frame) and the hinge angle.
2. ``spinup``: the spin-up of Kane, Ryan & Banerjee (1987) with the beam of
   Simo & Vu-Quoc (1987), as in ``demos/spinup.toml``: L = 10 m, rho A =
   1.2 kg/m, E A = 2.8e7 N, E I = 1.4e4 N m^2, G A = 1e7 N (shear factor 1),
   rho I = 6e-4 kg m, clamped at the axis of a hub whose angle follows the
   spin-up law to ws = 4 rad/s in Ts = 15 s; t_end = 10 s (past the peak lag
   of -0.40 m near 6.5 s).  Geometric stiffening on in dolfmb
   (and ``axial``, E A as given; the demo's inextensible centreline differs
   by E A strains of 3e-5), inherent in Exudyn.  The two models differ (a
   linear Timoshenko beam in a floating frame against a geometrically exact
   one): each code is compared with its own converged run.  Quantity: tip
   deflection u_y in the rotating frame.
3. ``two_link``: the torque-driven planar two-link arm of
   ``demos/two_link_arm.toml`` (1.0 m x 25 x 3 mm and 0.8 m x 20 x 2 mm
   aluminium bars, revolute shoulder and elbow about z, no gravity), without
   the demo's out-of-plane push, and with a smooth torque profile: tau_i(t) =
   A_i sin(w t) (1 - cos(w t)) / 2, w = 2 pi / T, T = 2.5 s (zero torque and
   torque rate at 0 and T; a rigid arm accelerates, brakes and stops at T).
   A_1 = 8/3 x 0.38 N m turns the rigid arm by the demo's 89.7 deg, A_2 =
   8/3 x 0.0833994 N m is the demo's ratio (the torque that keeps a rigid
   forearm aligned).  t_end = T.  dolfmb model: the demo's switches plus
   ``geometric_stiffening`` and ``axial`` (the demo has neither; measured
   here, without them the forearm's tip deflection differs from Exudyn's by
   2 % at t = 1 s, with them by 0.1 %).  Quantities: elastic tip deflection
   u_y of the forearm in its own axes and the elbow angle.

The error of a run is err = rms_t |u_y - u_y,ref| / max_t |u_y,ref| over the
samples (every 5 ms, 40 ms, 10 ms), the interpolated quantity; also printed:
|u_y - u_y,ref| / max |u_y,ref| at t_end and the hinge angle error at t_end
(rad).  The reference of each code is a finer mesh at half the smallest dt
of its grid, checked twice: the reference mesh at the grid's smallest dt
(Richardson, second order: its time error ~ the difference / 3), and the
finest grid mesh at that dt against it (the space error of that mesh, an
upper bound for the reference mesh's).  Runs that are cheap (< 5 s so far,
--repeat-below) are repeated (--repeats, default 3) and their times are
medians; long runs are run once.  --quick is a smoke run (short t_end,
coarse references, one repeat): its numbers are not converged.

The Exudyn model
----------------
``ObjectBeamGeometricallyExact2D`` with 3 nodes (quadratic, the
Simo-Reissner planar beam): like dolfmb's Timoshenko bodies it has shear
deformation and rotatory inertia, the cross-section rotation is a nodal
unknown (so a hinge torque is a load on a node's rotation coordinate and a
hinge is a revolute joint between two nodes' positions), and its quadratic
interpolation matches dolfmb's default P2; the nonlinear strains give the
geometric stiffening by themselves.  ``ObjectANCFCable2D`` is Euler-
Bernoulli (no shear, no rotatory inertia) with slope coordinates, which
carry no rotation to put a hinge torque on; an FFRF reduced-order body
(``ObjectFFRFreducedOrder``) needs an external finite-element model and a
modal basis, and without extra terms misses the geometric stiffening the
spin-up needs.  Gravity: ``LoadMassProportional``; damping: bending, axial
and shear damping = beta x the stiffnesses (= dolfmb's ``stiffness_damping``
beta); hinge torques: Python ``loadUserFunction``s (dolfmb: Python callables
f(t, state)); the prescribed hub angle: a ``CoordinateConstraint`` with an
``offsetUserFunction``.

Solver settings: both generalized-alpha with spectral radius 0.9 (Exudyn's
default; dolfmb's ``rho_inf`` default), fixed steps.  dolfmb: its defaults
(modified Newton, snes_rtol 1e-10, snes_atol 1e-12, PETSc LU).  Exudyn: its
defaults (modified Newton, relative tolerance 1e-8) except (a) fixed steps
(``adaptiveStep = False``; by default a step whose Newton fails is halved
and the run silently becomes a finer one), (b) the absolute Newton
tolerance, whose default 1e-10 lies below the round-off floor of these
beams' residuals (measured on the pendulum, 4 elements, dt = 2 ms: the
residual stalls at 1.7e-8 near t = 0.95 s and Newton fails; finer meshes
and smaller steps raise the floor, e.g. 1e-6 for 64 elements at 4e-5 s
with the damping); here it is M x 1e-8 m/s / dt, M the mass of the
structure: an impulse error per step of 1e-8 m/s times the mass; (c) the
linear solver EigenSparse above 40 coordinates, the dense default up to
that (measured: dense 13 % faster at 27 coordinates, sparse 2.5x faster
at 99).  Exudyn prints nothing and
renders nothing (verbose mode 0, no solution files, sensors stored
internally, ``exudyn.SetWriteToConsole(False)``).

Environment
-----------
Exudyn is not a dependency of dolfmb.  ``make peer`` creates ``.venv-peer``
(exudyn and numpy only) and runs this script in ``.venv`` with
``--exudyn-python .venv-peer/bin/python``: the Exudyn runs go to a worker
process in that interpreter, which reads requests on stdin and answers on
stdout (whole-process timings start fresh processes of both codes).  Without
``--exudyn-python`` the script uses ``.venv-peer/bin/python`` if it exists,
else its own interpreter if that can import exudyn.

Run from the repo root:
  python benchmarks/peer_exudyn.py [--quick] [--exudyn-python PATH] [--repeats N] [--no-cold]
Writes results/peer_exudyn.json; the reference runs are cached in
results/peer_exudyn_reference.json (keyed by settings, dolfmb/*.py and the
Exudyn version; --recompute-reference ignores the cache).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
import types
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as the Makefile: small dense algebra, 2 cores shared

ROOT = Path(__file__).resolve().parents[1]
MARK = "@@PEER_EXUDYN_JSON@@"
TARGET = 1e-4  # the error at which the wall times are compared
RHO_INF = 0.9  # spectral radius of generalized-alpha, both codes
EXUDYN_IMPULSE_TOL = 1e-8  # m/s: Exudyn's absolute Newton tolerance is M * this / dt
EXUDYN_SPARSE_ABOVE = 40  # ODE2 coordinates: EigenSparse above, dense (Exudyn's default) up to this

# ----------------------------------------------------------------------------- data
ALU = dict(rho=2700.0, E=7.0e10, G=2.6e10)
# demos/two_link_arm.toml: upper arm 25 mm x 3 mm, forearm 20 mm x 2 mm (bending in the plane about z: I_z)
UPPER = dict(length=1.0, A=7.5e-5, Iy=3.90625e-9, Iz=5.625e-11, J=2.0799e-10)
FORE = dict(length=0.8, A=4.0e-5, Iy=1.3333333e-9, Iz=1.3333333e-11, J=4.9973e-11)
SHEAR_FACTOR = 5.0 / 6.0  # dolfmb's default ky = kz
GRAVITY = 9.81
PENDULUM_BETA = 3.0e-4  # s, stiffness-proportional damping (zeta = 1 % at the first mode, 68 rad/s)
# demos/spinup.toml (Simo & Vu-Quoc's beam): A = 1 m^2, so rho, E, G are rho A, E A, G A
KRB = dict(length=10.0, rho=1.2, A=1.0, E=2.8e7, G=1.0e7, Iy=5.0e-4, Iz=5.0e-4)
KRB_SHEAR_FACTOR = 1.0
KRB_WS, KRB_TS = 4.0, 15.0  # rad/s, s
ARM_T = 2.5  # s, period of the torque profile
ARM_A = (0.38 * 8.0 / 3.0, 0.0833994 * 8.0 / 3.0)  # N m: the demo's amplitudes x 8/3 (see arm_profile)


def arm_profile(t: float) -> float:
    """s(t) = sin(w t) (1 - cos(w t)) / 2, w = 2 pi / T: zero value and rate at 0 and T, antisymmetric
    about T/2.  The double integral over [0, T] is 3/8 of that of sin(w t), hence the factor 8/3 on the
    demo's amplitudes (same rigid slew, 89.7 deg, ending at rest)."""
    u = 2.0 * math.pi * t / ARM_T
    return math.sin(u) * (1.0 - math.cos(u)) * 0.5


def spinup_angle(t: float) -> float:
    """Kane-Ryan-Banerjee hub angle (rad), the same law as dolfmb's TimeLaw('spinup')."""
    if t < KRB_TS:
        c = KRB_TS / (2.0 * math.pi)
        return KRB_WS / KRB_TS * (0.5 * t * t + c * c * (math.cos(t / c) - 1.0))
    return KRB_WS * (t - 0.5 * KRB_TS)


class ArmTorque:
    """Hinge torque A s(t) for dolfmb: a callable f(t, state)."""

    def __init__(self, amplitude: float):
        self.amplitude = amplitude

    def __call__(self, t: float, state=None) -> float:
        return self.amplitude * arm_profile(t)

    def __repr__(self) -> str:
        return f"ArmTorque({self.amplitude!r})"


# Grids: (mesh, time steps) per code; dolfmb meshes are (cells per body, degree), Exudyn meshes the
# number of quadratic elements per body; the time steps divide the sample interval.  References: a
# finer mesh at half the smallest dt of the code's grid.  --quick: short runs, two per code.
CASES = {
    "pendulum": dict(
        title="flexible pendulum released from the horizontal under gravity", t_end=0.5, sample=0.005,
        dolfmb_grid=[((8, 2), [1.25e-3, 6.25e-4, 3.125e-4]), ((8, 3), [6.25e-4, 3.125e-4, 1.5625e-4])],
        exudyn_grid=[(m, [1.25e-3, 6.25e-4, 3.125e-4, 1.5625e-4]) for m in (8, 16, 32)],
        dolfmb_ref=(16, 3), exudyn_ref=64,
        quick=dict(t_end=0.2, dolfmb_grid=[((8, 2), [1.25e-3, 6.25e-4])], exudyn_grid=[(8, [1.25e-3, 6.25e-4])],
                   dolfmb_ref=(16, 2), exudyn_ref=16)),
    "spinup": dict(
        title="Kane-Ryan-Banerjee spin-up to 4 rad/s with geometric stiffening", t_end=10.0, sample=0.04,
        dolfmb_grid=[((4, 2), [0.04, 0.02, 0.01, 0.005]), ((8, 2), [0.01, 0.005])],
        exudyn_grid=[(m, [0.04, 0.02, 0.01, 0.005, 0.0025]) for m in (4, 8, 16)],
        dolfmb_ref=(8, 3), exudyn_ref=32,
        quick=dict(t_end=4.0, dolfmb_grid=[((4, 2), [0.04, 0.02])], exudyn_grid=[(4, [0.04, 0.02])],
                   dolfmb_ref=(8, 2), exudyn_ref=8)),
    "two_link": dict(
        title="torque-driven planar two-link arm (data of demos/two_link_arm.toml)", t_end=ARM_T, sample=0.01,
        dolfmb_grid=[((4, 2), [1e-2, 5e-3, 2.5e-3]), ((8, 2), [5e-3, 2.5e-3])],
        exudyn_grid=[(m, [1e-2, 5e-3, 2.5e-3, 1.25e-3]) for m in (4, 8, 16)],
        dolfmb_ref=(8, 3), exudyn_ref=32,
        quick=dict(t_end=0.5, dolfmb_grid=[((4, 2), [1e-2, 5e-3])], exudyn_grid=[(4, [1e-2, 5e-3])],
                   dolfmb_ref=(8, 2), exudyn_ref=8)),
}


def case_settings(name: str, quick: bool) -> dict:
    c = {k: v for k, v in CASES[name].items() if k != "quick"}
    if quick:
        c.update(CASES[name]["quick"])
    for code in ("dolfmb", "exudyn"):
        grid = c[f"{code}_grid"]
        dt_min = min(dt for _, dts in grid for dt in dts)
        c[f"{code}_ref_dt"] = dt_min / 2
        # the space check: the finest grid mesh that has the smallest dt
        c[f"{code}_fine"] = max((m for m, dts in grid if dt_min in dts),
                                key=lambda m: (m[0] * m[1], m[1]) if code == "dolfmb" else m)
    c["name"] = name
    return c


# ----------------------------------------------------------------------------- dolfmb
def dolfmb_scene(case: str, cells: int, degree: int, dt: float, t_end: float, sample: float):
    import dolfmb  # noqa: F401  (the wheel's PETSc before dolfinx)
    from dolfmb.laws import TimeLaw
    from dolfmb.scene import Base, FlexibleBody, Joint, Model, Scene, Solver

    every = int(round(sample / dt))
    solver = Solver(t_end=t_end, dt=dt, method="alpha", rho_inf=RHO_INF, output_every=every)
    if case == "pendulum":
        body = FlexibleBody(name="bar", cells=cells, degree=degree, **ALU, **UPPER, ky=SHEAR_FACTOR,
                            kz=SHEAR_FACTOR, stiffness_damping=PENDULUM_BETA)
        return Scene(name="pendulum", model=Model(geometric_stiffening=True, axial=True,
                                                  gravity=(0.0, -GRAVITY, 0.0)),
                     solver=solver, base=Base(kind="revolute", joint=Joint(kind="revolute", axes=((0, 0, 1),))),
                     bodies=[body])
    if case == "spinup":
        body = FlexibleBody(name="beam", cells=cells, degree=degree, **KRB, ky=KRB_SHEAR_FACTOR, kz=KRB_SHEAR_FACTOR)
        base = Base(kind="prescribed", attitude_axis=(0, 0, 1),
                    attitude_law=TimeLaw(law="spinup", rate=KRB_WS, ramp_time=KRB_TS))
        return Scene(name="spinup", model=Model(geometric_stiffening=True, axial=True), solver=solver, base=base,
                     bodies=[body])
    if case == "two_link":
        bodies = [FlexibleBody(name="upper_arm", cells=cells, degree=degree, **ALU, **UPPER),
                  FlexibleBody(name="forearm", cells=cells, degree=degree, **ALU, **FORE)]
        base = Base(kind="revolute", joint=Joint(kind="revolute", axes=((0, 0, 1),), torques=(ArmTorque(ARM_A[0]),)))
        hinges = [Joint(kind="revolute", axes=((0, 0, 1),), torques=(ArmTorque(ARM_A[1]),))]
        return Scene(name="two_link", model=Model(geometric_stiffening=True, axial=True), solver=solver, base=base,
                     bodies=bodies, hinges=hinges)
    raise ValueError(case)


_TIMED = None


def _install_step_timer():
    """Time the stepping loop inside dolfmb.simulate.simulate: the Integrator it builds is replaced
    (in dolfmb.simulate's namespace only) by a subclass that notes the start of the first step, the
    end of the last and the Newton iterations.  Build = call to first step; stepping = the loop,
    with the output recording between steps."""
    global _TIMED
    if _TIMED is not None:
        return _TIMED
    import dolfmb.simulate as dsim
    from dolfmb.integrate import Integrator

    class TimedIntegrator(Integrator):
        #: the last run's timings (t_first, t_last, newton, steps, unknowns): a record of its own, not the
        #: integrator (holding that until the next run kept UFL objects of every run alive: +2100 per run)
        last = None

        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self.timing = types.SimpleNamespace(t_first=None, t_last=None, newton=0, steps=0,
                                                unknowns=int(self.x.getSize()))
            TimedIntegrator.last = self.timing

        def step(self):
            timing = self.timing
            if timing.t_first is None:
                timing.t_first = time.perf_counter()
            t = super().step()
            timing.t_last = time.perf_counter()
            timing.newton += self.newton_iterations()
            timing.steps += 1
            return t

    dsim.Integrator = TimedIntegrator
    _TIMED = TimedIntegrator
    return TimedIntegrator


def dolfmb_quantities(case: str, r: dict) -> dict:
    if case == "pendulum":
        return {"t": r["t"], "tip": r["tip_u"][:, 0, 1], "angle": r["joint_angles"][:, 0]}
    if case == "spinup":
        return {"t": r["t"], "tip": r["tip_u"][:, 0, 1], "angle": None}
    return {"t": r["t"], "tip": r["tip_u"][:, 1, 1], "angle": r["joint_angles"][:, 1],
            "shoulder": r["joint_angles"][:, 0]}


def run_dolfmb(case: str, cells: int, degree: int, dt: float, t_end: float, sample: float) -> dict:
    """One simulate() of the scene, timed: total, build (to the first step), stepping loop."""
    import warnings

    from dolfmb.integrate import SolverError
    from dolfmb.simulate import simulate

    timed = _install_step_timer()
    scene = dolfmb_scene(case, cells, degree, dt, t_end, sample)
    t0 = time.perf_counter()
    cpu0 = time.process_time()
    out = {"code": "dolfmb", "mesh": f"{cells}xP{degree}", "cells": cells, "degree": degree, "dt": dt}
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a PhysicsWarning would be printed once per run
            r = simulate(scene, progress=False)
    except SolverError as exc:
        out.update(failed=str(exc), wall_s=time.perf_counter() - t0)
        return out
    wall = time.perf_counter() - t0
    it = timed.last
    q = dolfmb_quantities(case, r)
    out.update(wall_s=wall, cpu_s=time.process_time() - cpu0, build_s=it.t_first - t0,
               step_s=it.t_last - it.t_first, steps=it.steps, newton_per_step=it.newton / max(it.steps, 1),
               unknowns=it.unknowns,
               **{k: (None if v is None else [float(x) for x in v]) for k, v in q.items()})
    return out


# ----------------------------------------------------------------------------- Exudyn
def exudyn_run(case: str, elements: int, dt: float, t_end: float, sample: float) -> dict:
    """Build and solve one Exudyn model (in the Exudyn interpreter); times: build (items + Assemble),
    solve (SolveDynamic)."""
    import numpy as np

    import exudyn as exu
    import exudyn.itemInterface as ei

    t0 = time.perf_counter()
    SC = exu.SystemContainer()
    mbs = SC.AddSystem()
    ground = mbs.AddNode(ei.NodePointGround())
    ground_coord = mbs.AddMarker(ei.MarkerNodeCoordinate(nodeNumber=ground, coordinate=0))
    ground_body = mbs.AddObject(ei.ObjectGround())
    ground_point = mbs.AddMarker(ei.MarkerBodyPosition(bodyNumber=ground_body, localPosition=[0.0, 0.0, 0.0]))

    def beam(x0, length, rho, E, G, A, Iz, k, beta=0.0, **_):
        n = 2 * elements + 1
        nodes = [mbs.AddNode(ei.NodeRigidBody2D(referenceCoordinates=[x0 + length * i / (n - 1), 0.0, 0.0]))
                 for i in range(n)]
        EI, EA, GA = E * Iz, E * A, k * G * A
        objs = [mbs.AddObject(ei.ObjectBeamGeometricallyExact2D(
            nodeNumbers=nodes[2 * e: 2 * e + 3], length=length / elements, massPerLength=rho * A,
            crossSectionInertia=rho * Iz, bendingStiffness=EI, axialStiffness=EA, shearStiffness=GA,
            bendingDamping=beta * EI, axialDamping=beta * EA, shearDamping=beta * GA))
            for e in range(elements)]
        return nodes, objs, rho * A * length

    def pin(node):
        mbs.AddObject(ei.ObjectJointRevolute2D(markerNumbers=[ground_point,
                                                              mbs.AddMarker(ei.MarkerNodePosition(nodeNumber=node))]))

    def torque(node, fn):
        mbs.AddLoad(ei.LoadCoordinate(markerNumber=mbs.AddMarker(ei.MarkerNodeCoordinate(nodeNumber=node,
                                                                                           coordinate=2)),
                                      load=0.0, loadUserFunction=fn))

    def sensor(node):
        return mbs.AddSensor(ei.SensorNode(nodeNumber=node, storeInternal=True, writeToFile=False,
                                           outputVariableType=exu.OutputVariableType.Coordinates))

    if case == "pendulum":
        nodes, objs, mass = beam(0.0, **ALU, **UPPER, k=SHEAR_FACTOR, beta=PENDULUM_BETA)
        pin(nodes[0])
        for o in objs:
            mbs.AddLoad(ei.LoadMassProportional(markerNumber=mbs.AddMarker(ei.MarkerBodyMass(bodyNumber=o)),
                                                loadVector=[0.0, -GRAVITY, 0.0]))
        watch = {"root": (nodes[0], 0.0), "tip": (nodes[-1], UPPER["length"])}
    elif case == "spinup":
        nodes, objs, mass = beam(0.0, **KRB, k=KRB_SHEAR_FACTOR)
        for c in (0, 1):
            mbs.AddObject(ei.CoordinateConstraint(markerNumbers=[
                ground_coord, mbs.AddMarker(ei.MarkerNodeCoordinate(nodeNumber=nodes[0], coordinate=c))]))
        mbs.AddObject(ei.CoordinateConstraint(
            markerNumbers=[ground_coord, mbs.AddMarker(ei.MarkerNodeCoordinate(nodeNumber=nodes[0], coordinate=2))],
            offsetUserFunction=lambda mbs_, t, item, offset: spinup_angle(t)))
        watch = {"root": (nodes[0], 0.0), "tip": (nodes[-1], KRB["length"])}
    elif case == "two_link":
        n1, _, m1 = beam(0.0, **ALU, **UPPER, k=SHEAR_FACTOR)
        n2, _, m2 = beam(UPPER["length"], **ALU, **FORE, k=SHEAR_FACTOR)
        mass = m1 + m2
        pin(n1[0])
        mbs.AddObject(ei.ObjectJointRevolute2D(markerNumbers=[mbs.AddMarker(ei.MarkerNodePosition(nodeNumber=n1[-1])),
                                                              mbs.AddMarker(ei.MarkerNodePosition(nodeNumber=n2[0]))]))
        a1, a2 = ARM_A
        torque(n1[0], lambda mbs_, t, load: a1 * arm_profile(t))
        torque(n2[0], lambda mbs_, t, load: a2 * arm_profile(t))
        torque(n1[-1], lambda mbs_, t, load: -a2 * arm_profile(t))  # the reaction on the upper arm
        watch = {"root1": (n1[0], 0.0), "tip1": (n1[-1], UPPER["length"]),
                 "root": (n2[0], UPPER["length"]), "tip": (n2[-1], UPPER["length"] + FORE["length"])}
    else:
        raise ValueError(case)
    sensors = {k: sensor(node) for k, (node, _) in watch.items()}
    mbs.Assemble()

    n_steps = int(round(t_end / dt))
    ss = exu.SimulationSettings()
    ti = ss.timeIntegration
    ti.numberOfSteps, ti.endTime = n_steps, t_end
    ti.verboseMode = 0
    ti.adaptiveStep = False
    ti.generalizedAlpha.spectralRadius = RHO_INF
    ti.newton.absoluteTolerance = mass * EXUDYN_IMPULSE_TOL / dt
    ss.show.computationTime = False
    ss.show.globalTimers = False
    ss.show.statistics = False
    ss.solution.file.write = False
    ss.solution.sensors.writePeriod = sample
    n_coords = len(mbs.systemData.GetODE2Coordinates())
    sparse = n_coords > EXUDYN_SPARSE_ABOVE
    if sparse:
        ss.linearSolverType = exu.LinearSolverType.EigenSparse
    build = time.perf_counter() - t0
    t1 = time.perf_counter()
    cpu1 = time.process_time()
    out = {"code": "exudyn", "mesh": f"{elements}el", "elements": elements, "dt": dt, "coordinates": n_coords,
           "linear_solver": "EigenSparse" if sparse else "EXUdense", "build_s": build}
    try:
        ok = exu.SolveDynamic(mbs, ss)
    except Exception as exc:  # exudyn raises SolverError (or RuntimeError) when Newton fails
        out.update(failed=f"{type(exc).__name__}: {exc}", wall_s=time.perf_counter() - t0)
        return out
    solve = time.perf_counter() - t1
    cpu = time.process_time() - cpu1
    if not ok:
        out.update(failed="SolveDynamic returned False", wall_s=time.perf_counter() - t0)
        return out
    it = mbs.sys["dynamicSolver"].it
    data = {k: np.asarray(mbs.GetSensorStoredData(s)) for k, s in sensors.items()}
    t = data["root"][:, 0]

    def position(key):  # absolute position and rotation of a watched node
        d = data[key]
        return d[:, 1] + watch[key][1], d[:, 2], d[:, 3]

    xr, yr, phr = position("root")
    xt, yt, _ = position("tip")
    tip = -np.sin(phr) * (xt - xr) + np.cos(phr) * (yt - yr)  # u_y in the root section frame
    if case == "pendulum":
        angle = phr
    elif case == "spinup":
        angle = None
    else:
        _, _, ph1 = position("tip1")
        angle = phr - ph1  # elbow: forearm root section relative to the upper arm's tip section
    q = {"t": t, "tip": tip, "angle": angle}
    if case == "two_link":
        q["shoulder"] = position("root1")[2]
    steps = int(it.currentStepIndex) - 1  # the index counts from 1 and ends one past the last step
    if steps != n_steps:
        out.update(failed=f"{steps} steps taken instead of {n_steps}", wall_s=build + solve)
        return out
    out.update(wall_s=build + solve, step_s=solve, cpu_s=cpu, steps=steps,
               newton_per_step=it.newtonStepsCount / n_steps, jacobians_per_step=it.newtonJacobiCount / n_steps,
               **{k: (None if v is None else [float(x) for x in v]) for k, v in q.items()})
    return out


def exudyn_serve() -> int:
    """Worker: answer JSON requests (one per line on stdin) with JSON lines on the original stdout;
    everything else Exudyn or numpy might print goes to stderr."""
    reply = os.fdopen(os.dup(1), "w")
    os.dup2(2, 1)
    t0 = time.perf_counter()
    import exudyn as exu

    import_s = time.perf_counter() - t0
    if hasattr(exu, "SetWriteToConsole"):
        exu.SetWriteToConsole(False)
    reply.write(json.dumps({"hello": True, "exudyn": exu.__version__, "python": platform.python_version(),
                            "import_s": import_s}) + "\n")
    reply.flush()
    for line in sys.stdin:
        if not line.strip():
            continue
        req = json.loads(line)
        try:
            res = exudyn_run(req["case"], req["elements"], req["dt"], req["t_end"], req["sample"])
        except Exception as exc:  # report, keep serving
            res = {"code": "exudyn", "failed": f"{type(exc).__name__}: {exc}", "elements": req["elements"],
                   "dt": req["dt"], "mesh": f"{req['elements']}el"}
        reply.write(json.dumps(res) + "\n")
        reply.flush()
    return 0


class ExudynWorker:
    """The Exudyn interpreter as a worker process: one JSON request and one JSON answer per line."""

    def __init__(self, python: str):
        self.log = tempfile.TemporaryFile(mode="w+")  # the worker's stderr (a pipe could fill up and block it)
        self.proc = subprocess.Popen([python, str(Path(__file__).resolve()), "--serve-exudyn"],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self.log,
                                     text=True, cwd=tempfile.gettempdir(), env=_env_one_thread())
        line = self.proc.stdout.readline()
        if not line:
            raise SystemExit(f"the Exudyn worker ({python}) did not start:\n{self._log_tail()}")
        self.hello = json.loads(line)

    def _log_tail(self) -> str:
        self.log.seek(0)
        return self.log.read()[-2000:]

    def run(self, case, elements, dt, t_end, sample) -> dict:
        self.proc.stdin.write(json.dumps({"case": case, "elements": elements, "dt": dt, "t_end": t_end,
                                          "sample": sample}) + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise SystemExit(f"the Exudyn worker died:\n{self._log_tail()}")
        return json.loads(line)

    def close(self):
        if self.proc.poll() is None:
            self.proc.stdin.close()
            self.proc.wait(timeout=30)
        self.log.close()


def _env_one_thread(extra: dict | None = None, dolfmb_path: bool = False) -> dict:
    """The environment of the child processes: one BLAS thread; for dolfmb the same package as here."""
    env = dict(os.environ)
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    env.setdefault("OMP_NUM_THREADS", "1")
    if dolfmb_path:
        import dolfmb

        root = str(Path(dolfmb.__file__).resolve().parents[1])
        env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH", "")) if p)
    if extra:
        env.update(extra)
    return env


# ----------------------------------------------------------------------------- whole process
def run_once(code: str, case: str, mesh: str, dt: float, t_end: float, sample: float) -> int:
    """--once: import the code, build, run one case, print the result (timings inside the process)."""
    t0 = time.perf_counter()
    if code == "dolfmb":
        import dolfmb  # noqa: F401
        import dolfmb.simulate  # noqa: F401

        import_s = time.perf_counter() - t0
        cells, degree = (int(v) for v in mesh.split("xP"))
        res = run_dolfmb(case, cells, degree, dt, t_end, sample)
    else:
        reply = os.fdopen(os.dup(1), "w")
        os.dup2(2, 1)
        import exudyn as exu

        import_s = time.perf_counter() - t0
        if hasattr(exu, "SetWriteToConsole"):
            exu.SetWriteToConsole(False)
        res = exudyn_run(case, int(mesh.removesuffix("el")), dt, t_end, sample)
        sys.stdout = reply
    res = {k: v for k, v in res.items() if k not in ("t", "tip", "angle", "shoulder")}
    res["import_s"] = import_s
    print(MARK + json.dumps(res), flush=True)
    return 0


def whole_process(python: str, code: str, case: str, mesh: str, dt: float, t_end: float, sample: float,
                  cache_dir: str | None = None) -> dict:
    extra = {"XDG_CACHE_HOME": cache_dir} if cache_dir else None
    cmd = [python, str(Path(__file__).resolve()), "--once", code, "--case", case, "--mesh", mesh, "--dt", repr(dt),
           "--t-end", repr(t_end), "--sample", repr(sample)]
    env = _env_one_thread(extra, dolfmb_path=code == "dolfmb")
    if code == "dolfmb":  # the venv's bin/ first (the mpich wheel's tools), as the Makefile does
        env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + env.get("PATH", "")
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, env=env,
                       cwd=str(ROOT) if code == "dolfmb" else tempfile.gettempdir())
    wall = time.perf_counter() - t0
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith(MARK)]
    if p.returncode != 0 or not lines:
        return {"failed": f"exit {p.returncode}: {p.stderr.strip()[-400:]}", "process_s": wall}
    res = json.loads(lines[-1][len(MARK):])
    res["process_s"] = wall
    return res


# ----------------------------------------------------------------------------- errors, fronts
def errors(run: dict, ref: dict) -> dict:
    import numpy as np

    if "failed" in run:
        return {}
    t, tr = np.asarray(run["t"]), np.asarray(ref["t"])
    if len(t) != len(tr) or np.max(np.abs(t - tr)) > 1e-6 * max(1.0, tr[-1]):
        return {"error": None, "note": f"sample times differ ({len(t)} vs {len(tr)} samples)"}
    d, dr = np.asarray(run["tip"]), np.asarray(ref["tip"])
    scale = float(np.max(np.abs(dr)))
    out = {"error": float(np.sqrt(np.mean((d - dr) ** 2)) / scale), "error_end": float(abs(d[-1] - dr[-1]) / scale)}
    if run.get("angle") is not None and ref.get("angle") is not None:
        out["angle_error_end"] = float(abs(run["angle"][-1] - ref["angle"][-1]))
    return out


def pareto(points: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """(error, time) -> the front: time increasing, error decreasing (no cheaper point is more accurate)."""
    front, best = [], math.inf
    for e, t in sorted(((e, t) for e, t in points if e and e > 0 and t and t > 0), key=lambda p: (p[1], p[0])):
        if e < best:
            front.append((e, t))
            best = e
    return front


def time_at(points: list[tuple[float, float]], target: float = TARGET) -> dict:
    """Wall time at ``target`` error on the front, interpolated linearly in log-log between the two
    front points around it.  If even the cheapest run is more accurate than the target, its time is an
    upper bound; if no run reaches the target, the time is extrapolated from the two most accurate
    front points (both flagged in ``how``)."""
    front = pareto(points)
    if not front:
        return {"time": None, "how": "no runs", "front": front}
    if front[0][0] <= target:
        return {"time": front[0][1], "how": "upper bound: the cheapest run is below the target", "front": front}
    if len(front) < 2:
        return {"time": None, "how": "no run reaches the target", "front": front}
    le, lt = [math.log(e) for e, _ in front], [math.log(t) for _, t in front]
    lg = math.log(target)
    for i in range(len(front) - 1):
        if le[i] >= lg >= le[i + 1]:
            w = (lg - le[i]) / (le[i + 1] - le[i]) if le[i + 1] != le[i] else 0.0
            return {"time": math.exp(lt[i] + w * (lt[i + 1] - lt[i])), "how": "interpolated", "front": front}
    w = (lg - le[-2]) / (le[-1] - le[-2])
    return {"time": math.exp(lt[-2] + w * (lt[-1] - lt[-2])), "how": "extrapolated", "front": front}


def ratio_mark(at_d: dict, at_e: dict) -> str:
    """'<=' when only dolfmb's time is an upper bound, '>=' when only Exudyn's is, '?' for both or an
    extrapolation, '' when both are interpolated."""
    bd, be = at_d["how"].startswith("upper"), at_e["how"].startswith("upper")
    if "extrapolated" in (at_d["how"], at_e["how"]) or (bd and be):
        return "?"
    return "<=" if bd else (">=" if be else "")


def median(values):
    values = [v for v in values if v is not None]
    return statistics.median(values) if values else None


# ----------------------------------------------------------------------------- references
def dolfmb_dir() -> Path:
    import dolfmb

    return Path(dolfmb.__file__).resolve().parent


def source_hash() -> str:
    """Hash of the dolfmb package imported here (the references depend on it)."""
    h = hashlib.sha256()
    for p in sorted(dolfmb_dir().glob("*.py")):
        h.update(p.name.encode() + p.read_bytes())
    return h.hexdigest()[:16]


def model_hash() -> str:
    """What the references depend on in this file: the data and the two model builders."""
    import inspect

    h = hashlib.sha256()
    for obj in (dolfmb_scene, exudyn_run, arm_profile, spinup_angle, dolfmb_quantities):
        h.update(inspect.getsource(obj).encode())
    h.update(json.dumps([ALU, UPPER, FORE, KRB, SHEAR_FACTOR, KRB_SHEAR_FACTOR, GRAVITY, PENDULUM_BETA, KRB_WS,
                         KRB_TS, ARM_T, ARM_A, RHO_INF, EXUDYN_IMPULSE_TOL]).encode())
    return h.hexdigest()[:16]


def references(c: dict, worker: ExudynWorker, args, cache: dict, stamp: dict) -> dict:
    """The reference run of each code (its reference mesh at its reference dt) and the time check (the
    same mesh at 2 dt_ref, the smallest dt of the grid), from the cache when the key matches.  The
    space check, the finest grid mesh at that dt against the time check, comes from the grid."""
    out = {}
    for code in ("dolfmb", "exudyn"):
        mesh, dt_ref = c[f"{code}_ref"], c[f"{code}_ref_dt"]
        key = json.dumps({"code": code, "case": c["name"], "mesh": mesh, "dt": dt_ref, "t_end": c["t_end"],
                          "sample": c["sample"], "model": stamp["model"],
                          "version": stamp["dolfmb"] if code == "dolfmb" else stamp["exudyn"]}, sort_keys=True)
        if key in cache and not args.recompute_reference:
            out[code] = cache[key]
            print(f"  {code} reference {cache[key]['mesh']} dt {dt_ref:g}: cached", flush=True)
            continue

        def run(dt):
            if code == "dolfmb":
                return run_dolfmb(c["name"], mesh[0], mesh[1], dt, c["t_end"], c["sample"])
            return worker.run(c["name"], mesh, dt, c["t_end"], c["sample"])

        t0 = time.perf_counter()
        ref = run(dt_ref)
        if "failed" in ref:
            raise SystemExit(f"{code} reference run of {c['name']} failed: {ref['failed']}")
        check = run(2 * dt_ref)
        if "failed" in check:
            raise SystemExit(f"{code} reference check run of {c['name']} failed: {check['failed']}")
        e = errors(check, ref)
        entry = {"reference": ref, "check_time_run": check, "mesh": ref["mesh"], "dt": dt_ref,
                 "check_time": {"mesh": check["mesh"], "dt": check["dt"], **e},
                 "error_estimate": None if e.get("error") is None else e["error"] / 3,
                 "compute_s": time.perf_counter() - t0}
        cache[key] = entry
        out[code] = entry
        print(f"  {code} reference {ref['mesh']} dt {dt_ref:g}: {entry['compute_s']:.0f} s; its time error "
              f"~{_fmt(entry['error_estimate'])} (difference to 2 dt / 3)", flush=True)
    return out


def _fmt(v, spec=".1e"):
    if v is None:  # as wide as the number would be
        width = spec.split(".")[0]
        return "-".rjust(int(width) if width.isdigit() else 0)
    return format(v, spec)


# ----------------------------------------------------------------------------- main
def machine_info(worker_hello: dict) -> dict:
    import dolfinx
    from petsc4py import PETSc

    import dolfmb

    cpu = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    git = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "dolfmb"], capture_output=True, text=True)
    where = dolfmb_dir()
    git_tag = git.stdout.strip() + ("+dirty(dolfmb/)" if dirty.stdout.strip() else "")
    if where != ROOT / "dolfmb":
        git_tag = f"from {where.parent} (repo at {git.stdout.strip()})"
    return {"cores": os.cpu_count(), "cpu": cpu, "platform": platform.platform(), "python": platform.python_version(),
            "dolfmb": getattr(dolfmb, "__version__", "?"), "dolfmb_path": str(where),
            "dolfmb_sources_sha256": source_hash(), "dolfinx": dolfinx.__version__,
            "petsc": ".".join(map(str, PETSc.Sys.getVersion())),
            "git": git_tag, "exudyn": worker_hello.get("exudyn"), "exudyn_python": worker_hello.get("python"),
            "exudyn_import_s": worker_hello.get("import_s"), "load_average_at_start": os.getloadavg()}


def find_exudyn_python(given: str | None) -> str:
    if given:  # absolute (the worker runs elsewhere), not resolved (a venv's python is a symlink)
        return os.path.abspath(given)
    peer = ROOT / ".venv-peer" / "bin" / "python"
    if peer.exists():
        return str(peer)
    probe = subprocess.run([sys.executable, "-c", "import exudyn"], capture_output=True)
    if probe.returncode == 0:
        return sys.executable
    raise SystemExit("no Exudyn: run `make peer` (creates .venv-peer with exudyn), or pass --exudyn-python PATH "
                     "of an interpreter that can import exudyn")


def run_case(c: dict, worker: ExudynWorker, args, cache: dict, stamp: dict) -> dict:
    name = c["name"]
    print(f"\n== {name}: {c['title']}, t_end = {c['t_end']:g} s ==", flush=True)
    res = {"settings": {k: v for k, v in c.items()}}

    # 1. first simulate() in this process per element degree: JIT compile or cache load (the "cold" number)
    firsts = {}
    dt = max(dt for _, dts in c["dolfmb_grid"] for dt in dts)
    for degree in sorted({m[1] for m, _ in c["dolfmb_grid"]} | {c["dolfmb_ref"][1]}):
        r = run_dolfmb(name, c["dolfmb_grid"][0][0][0], degree, dt, 4 * dt, c["sample"])
        firsts[f"P{degree}"] = {k: r.get(k) for k in ("wall_s", "build_s", "step_s", "failed")}
        print(f"  dolfmb first simulate() in the process, P{degree}: {r['wall_s']:.1f} s "
              f"(build {_fmt(r.get('build_s'), '.1f')} s)" + (f" FAILED: {r['failed']}" if "failed" in r else ""),
              flush=True)
    res["dolfmb_first_simulate"] = firsts

    # 2. references (cached)
    refs = references(c, worker, args, cache, stamp)
    res["references"] = {code: {k: v for k, v in e.items() if k not in ("reference", "check_time_run")} | {
        "reference": {k: v for k, v in e["reference"].items() if k not in ("t", "tip", "angle", "shoulder")},
        "samples": {k: e["reference"][k] for k in ("t", "tip", "angle", "shoulder") if k in e["reference"]}}
        for code, e in refs.items()}
    rd, rx = refs["dolfmb"]["reference"], refs["exudyn"]["reference"]
    # the two codes' converged answers against each other (model difference, not part of any error)
    import numpy as np

    scale = float(np.max(np.abs(rd["tip"])))
    cross = {"tip_rms_rel": float(np.sqrt(np.mean((np.array(rd["tip"]) - np.array(rx["tip"])) ** 2)) / scale)
             if len(rd["tip"]) == len(rx["tip"]) else None,
             "tip_max_dolfmb": scale, "tip_max_exudyn": float(np.max(np.abs(rx["tip"]))),
             "tip_end_dolfmb": rd["tip"][-1], "tip_end_exudyn": rx["tip"][-1]}
    if rd.get("angle") is not None:
        cross.update(angle_end_dolfmb=rd["angle"][-1], angle_end_exudyn=rx["angle"][-1])
    if rd.get("shoulder") is not None:
        cross.update(shoulder_end_dolfmb=rd["shoulder"][-1], shoulder_end_exudyn=rx["shoulder"][-1])
    res["references_compared"] = cross

    # 3. the grids, interleaved (dolfmb, Exudyn, dolfmb, ...) and repeated
    dl = [(m, dt) for m, dts in c["dolfmb_grid"] for dt in dts]
    el = [(m, dt) for m, dts in c["exudyn_grid"] for dt in dts]
    times = {("dolfmb", i): [] for i in range(len(dl))} | {("exudyn", i): [] for i in range(len(el))}
    last = {}
    for rep in range(args.repeats):
        done = 0
        for i in range(max(len(dl), len(el))):
            for code, grid in (("dolfmb", dl), ("exudyn", el)):
                if i >= len(grid):
                    continue
                prev = times[(code, i)]
                # a run is repeated only while it is short (long runs average the noise themselves)
                if prev and (sum(r.get("wall_s", 0.0) for r in prev) > args.repeat_below or "failed" in prev[-1]):
                    continue
                m, dt = grid[i]
                r = (run_dolfmb(name, m[0], m[1], dt, c["t_end"], c["sample"]) if code == "dolfmb"
                     else worker.run(name, m, dt, c["t_end"], c["sample"]))
                prev.append(r)
                last[(code, i)] = r
                done += 1
        print(f"  round {rep + 1}/{args.repeats}: {done} runs", flush=True)
    rows = []
    for (code, i), reps in times.items():
        r0 = last[(code, i)]
        row = {k: v for k, v in r0.items() if k not in ("t", "tip", "angle", "shoulder")}
        ok = [r for r in reps if "failed" not in r]
        if ok:
            for k in ("wall_s", "step_s", "build_s", "cpu_s"):
                row[k] = median([r.get(k) for r in ok])
                row[k + "_all"] = [r.get(k) for r in ok]
            row.update(errors(r0, refs[code]["reference"]))
        rows.append(row)
        tag = f"{code:>7} {row['mesh']:>6} dt {row['dt']:8.3g}"
        if "failed" in row:
            print(f"  {tag}: FAILED {row['failed']}", flush=True)
        else:
            print(f"  {tag}: error {_fmt(row.get('error'), '.2e')} (end {_fmt(row.get('error_end'), '.1e')}), "
                  f"wall {row['wall_s']:.3f} s, stepping {row['step_s']:.3f} s, "
                  f"{row['newton_per_step']:.1f} Newton/step"
                  f" (x{len(ok)})", flush=True)
        # the space check of the reference: the finest grid mesh at the smallest dt against the
        # reference mesh at that dt (an upper bound for the reference mesh's own space error)
        fine = c[f"{code}_fine"]
        fine_mesh = f"{fine[0]}xP{fine[1]}" if code == "dolfmb" else f"{fine}el"
        if row.get("mesh") == fine_mesh and row.get("dt") == 2 * c[f"{code}_ref_dt"] and "failed" not in r0:
            res["references"][code]["check_space"] = {"mesh": fine_mesh, "dt": row["dt"],
                                                      **errors(r0, refs[code]["check_time_run"])}
    res["runs"] = rows

    # 4. time at the target error, both codes, three clocks
    at = {}
    for code in ("dolfmb", "exudyn"):
        ok = [r for r in rows if r["code"] == code and r.get("error")]
        at[code] = {clock: time_at([(r["error"], r[clock]) for r in ok]) for clock in ("step_s", "wall_s")}
        at[code]["end"] = time_at([(r["error_end"], r["wall_s"]) for r in ok if r.get("error_end")])
    ratios = {}
    for clock in ("step_s", "wall_s"):
        td, te = at["dolfmb"][clock]["time"], at["exudyn"][clock]["time"]
        ratios[clock] = None if not td or not te else td / te
        ratios[clock + "_bound"] = ratio_mark(at["dolfmb"][clock], at["exudyn"][clock])
    td, te = at["dolfmb"]["end"]["time"], at["exudyn"]["end"]["time"]
    ratios["wall_s_end_error"] = None if not td or not te else td / te
    res["time_at_target"] = at
    res["ratios"] = ratios

    # 5. whole process: the cheapest run of each code that reaches the target (or its most accurate run)
    chosen = {}
    for code in ("dolfmb", "exudyn"):
        ok = sorted((r for r in rows if r["code"] == code and r.get("error")), key=lambda r: r["wall_s"])
        good = [r for r in ok if r["error"] <= TARGET]
        pick = good[0] if good else (min(ok, key=lambda r: r["error"]) if ok else None)
        chosen[code] = pick
    procs = {"dolfmb": [], "exudyn": []}
    if all(chosen.values()):
        for _ in range(args.process_repeats):
            for code in ("dolfmb", "exudyn"):
                r = chosen[code]
                py = sys.executable if code == "dolfmb" else worker_python(args)
                procs[code].append(whole_process(py, code, name, r["mesh"], r["dt"], c["t_end"], c["sample"]))
    whole = {}
    for code in ("dolfmb", "exudyn"):
        ok = [p for p in procs[code] if "failed" not in p]
        whole[code] = {"mesh": chosen[code]["mesh"] if chosen[code] else None,
                       "dt": chosen[code]["dt"] if chosen[code] else None,
                       "error": chosen[code]["error"] if chosen[code] else None,
                       "process_s": median([p["process_s"] for p in ok]),
                       "process_s_all": [p["process_s"] for p in ok],
                       "import_s": median([p.get("import_s") for p in ok]),
                       "build_s": median([p.get("build_s") for p in ok]),
                       "step_s": median([p.get("step_s") for p in ok]),
                       "failed": [p["failed"] for p in procs[code] if "failed" in p] or None}
    if args.cold and chosen["dolfmb"]:
        with tempfile.TemporaryDirectory(prefix="peer-jit-") as tmp:
            r = chosen["dolfmb"]
            p = whole_process(sys.executable, "dolfmb", name, r["mesh"], r["dt"], c["t_end"], c["sample"],
                              cache_dir=tmp)
        whole["dolfmb_cold"] = {k: p.get(k) for k in ("process_s", "import_s", "build_s", "step_s", "failed")}
    wd, we = whole["dolfmb"]["process_s"], whole["exudyn"]["process_s"]
    ratios["process_s"] = None if not wd or not we else wd / we
    res["whole_process"] = whole
    print(f"  whole process: dolfmb {whole['dolfmb']['mesh']} dt {whole['dolfmb']['dt']}: {_fmt(wd, '.2f')} s, "
          f"Exudyn {whole['exudyn']['mesh']} dt {whole['exudyn']['dt']}: {_fmt(we, '.2f')} s"
          + (f"; dolfmb with an empty JIT cache {_fmt(whole['dolfmb_cold'].get('process_s'), '.1f')} s"
             if "dolfmb_cold" in whole else ""), flush=True)
    return res


def worker_python(args) -> str:
    return args.exudyn_python_resolved


def print_summary(results: dict) -> None:
    print("\n" + "=" * 100)
    print(f"error = rms_t |u_y - u_y,ref| / max |u_y,ref| against the same code's reference; target {TARGET:g}")
    for name, res in results.items():
        c = res["settings"]
        print(f"\n{name}: {c['title']}, t_end = {c['t_end']:g} s")
        refs = res["references"]
        for code in ("dolfmb", "exudyn"):
            e = refs[code]
            print(f"  {code} reference {e['mesh']} dt {e['dt']:g}: estimated time error "
                  f"{_fmt(e.get('error_estimate'))}, space error of the finest grid mesh "
                  f"{_fmt(e.get('check_space', {}).get('error'))}")
        x = res["references_compared"]
        line = (f"  references compared: max |u_y| {x['tip_max_dolfmb']:.6g} (dolfmb) vs {x['tip_max_exudyn']:.6g} m "
                f"(Exudyn); rms difference {_fmt(x.get('tip_rms_rel'), '.2e')} of max")
        if "angle_end_dolfmb" in x:
            line += f"; angle at t_end {x['angle_end_dolfmb']:.6f} vs {x['angle_end_exudyn']:.6f} rad"
        print(line)
        hdr = (f"  {'code':>6} {'mesh':>5} {'dt':>9} | {'error':>8} {'err end':>7} {'angle':>7} | {'stepping':>8} "
               f"{'ms/step':>7} {'build':>6} {'wall':>7} | {'Newton':>6} {'unkn':>5} {'n':>2}")
        print(hdr)
        print("  " + "-" * (len(hdr) - 2))
        order = {"dolfmb": 0, "exudyn": 1}
        for r in sorted(res["runs"], key=lambda r: (order[r["code"]], r.get("cells", r.get("elements", 0)),
                                                   r.get("degree", 0), -r["dt"])):
            tag = f"  {r['code']:>6} {r['mesh']:>5} {r['dt']:9.3g} |"
            if "failed" in r:
                print(f"{tag} FAILED: {r['failed']}")
                continue
            print(f"{tag} {_fmt(r.get('error'), '8.2e')} {_fmt(r.get('error_end'), '7.1e')} "
                  f"{_fmt(r.get('angle_error_end'), '7.1e')} | {r['step_s']:8.3f} "
                  f"{1e3 * r['step_s'] / r['steps']:7.3f} "
                  f"{r['build_s']:6.2f} {r['wall_s']:7.3f} | {r['newton_per_step']:6.2f} "
                  f"{r.get('unknowns', r.get('coordinates', 0)):5d} {len(r.get('wall_s_all', [])):2d}")
        at, ra = res["time_at_target"], res["ratios"]
        for clock, label in (("step_s", "stepping"), ("wall_s", "simulate / build+solve")):
            d, e = at["dolfmb"][clock], at["exudyn"][clock]
            print(f"  at error {TARGET:g}, {label}: dolfmb {_fmt(d['time'], '.3g')} s ({d['how']}), Exudyn "
                  f"{_fmt(e['time'], '.3g')} s ({e['how']}): ratio dolfmb/Exudyn "
                  f"{ra.get(clock + '_bound', '')}{_fmt(ra[clock], '.3g')}")
        print(f"  (simulate / build+solve with the error at t_end instead of the rms: ratio "
              f"{_fmt(ra['wall_s_end_error'], '.3g')})")
        w = res["whole_process"]
        print(f"  whole process (import + build + run): dolfmb {w['dolfmb']['mesh']} dt {w['dolfmb']['dt']} "
              f"{_fmt(w['dolfmb']['process_s'], '.2f')} s (import {_fmt(w['dolfmb']['import_s'], '.2f')}, build "
              f"{_fmt(w['dolfmb']['build_s'], '.2f')}, stepping {_fmt(w['dolfmb']['step_s'], '.2f')}); Exudyn "
              f"{w['exudyn']['mesh']} dt {w['exudyn']['dt']} {_fmt(w['exudyn']['process_s'], '.2f')} s (import "
              f"{_fmt(w['exudyn']['import_s'], '.2f')}, build {_fmt(w['exudyn']['build_s'], '.3f')}, solve "
              f"{_fmt(w['exudyn']['step_s'], '.2f')}): ratio {_fmt(ra.get('process_s'), '.3g')}")
        if "dolfmb_cold" in w:
            wc = w["dolfmb_cold"]
            print(f"  dolfmb whole process with an empty JIT cache: {_fmt(wc.get('process_s'), '.1f')} s "
                  f"(build {_fmt(wc.get('build_s'), '.1f')} s)")
        f = res["dolfmb_first_simulate"]
        print("  dolfmb first simulate() in the process (JIT compile or cache load, short run): "
              + ", ".join(f"{k} {_fmt(v.get('wall_s'), '.1f')} s" for k, v in f.items()))
    print("\nratios dolfmb / Exudyn at error 1e-4 (stepping | simulate vs build+solve | whole process at the "
          "cheapest runs below 1e-4; <=: dolfmb's cheapest run is already below 1e-4, an upper bound):")
    for name, res in results.items():
        ra = res["ratios"]
        cells = [f"{ra.get(k + '_bound', '')}{_fmt(ra[k], '.3g')}".rjust(8) for k in ("step_s", "wall_s")]
        print(f"  {name:>9}: {cells[0]} | {cells[1]} | {_fmt(ra.get('process_s'), '8.3g')}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="smoke run (~2 min): short t_end, two runs per code and case")
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    ap.add_argument("--exudyn-python", help="interpreter with exudyn (default .venv-peer/bin/python, else this one)")
    ap.add_argument("--repeats", type=int, help="repeats of every in-process run (default 3, --quick 1)")
    ap.add_argument("--repeat-below", type=float, default=5.0,
                    help="repeat a run only while its runs so far took less than this (s), default 5")
    ap.add_argument("--process-repeats", type=int, help="repeats of the whole-process runs (default 3, --quick 1)")
    ap.add_argument("--no-cold", dest="cold", action="store_false",
                    help="skip the dolfmb whole-process run with an empty JIT cache (always skipped with --quick)")
    ap.add_argument("--recompute-reference", action="store_true", help="ignore the cached references")
    ap.add_argument("--output", type=Path, default=ROOT / "results" / "peer_exudyn.json")
    # internal modes
    ap.add_argument("--serve-exudyn", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--once", choices=("dolfmb", "exudyn"), help=argparse.SUPPRESS)
    ap.add_argument("--case", help=argparse.SUPPRESS)
    ap.add_argument("--mesh", help=argparse.SUPPRESS)
    ap.add_argument("--dt", type=float, help=argparse.SUPPRESS)
    ap.add_argument("--t-end", type=float, help=argparse.SUPPRESS)
    ap.add_argument("--sample", type=float, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.serve_exudyn:
        return exudyn_serve()
    if args.once:
        return run_once(args.once, args.case, args.mesh, args.dt, args.t_end, args.sample)

    if args.repeats is None:
        args.repeats = 1 if args.quick else 3
    if args.process_repeats is None:
        args.process_repeats = 1 if args.quick else 3
    if args.quick:
        args.cold = False
    t_start = time.perf_counter()
    args.exudyn_python_resolved = find_exudyn_python(args.exudyn_python)
    worker = ExudynWorker(args.exudyn_python_resolved)
    import dolfmb  # noqa: F401

    info = machine_info(worker.hello)
    print(f"machine: {info['cores']} cores, {info['cpu']}, load average {info['load_average_at_start'][0]:.2f}; "
          f"dolfmb {info['git']} (DOLFINx {info['dolfinx']}, PETSc {info['petsc']}); Exudyn {info['exudyn']} "
          f"(Python {info['exudyn_python']}, import {info['exudyn_import_s']:.2f} s)", flush=True)
    cache_path = args.output.parent / "peer_exudyn_reference.json"
    cache = json.loads(cache_path.read_text()) if cache_path.exists() else {}
    stamp = {"dolfmb": source_hash(), "exudyn": info["exudyn"], "model": model_hash()}
    results = {}
    try:
        for name in args.cases:
            c = case_settings(name, args.quick)
            results[name] = run_case(c, worker, args, cache, stamp)
            cache_path.parent.mkdir(parents=True, exist_ok=True)
            cache_path.write_text(json.dumps(cache))
    finally:
        worker.close()
    print_summary(results)
    out = {"machine": info, "load_average_at_end": os.getloadavg(), "target_error": TARGET,
           "args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
           "cases": results, "wall_s": time.perf_counter() - t_start}
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(out, indent=1))
    print(f"\nwrote {args.output} ({out['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
