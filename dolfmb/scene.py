"""Scene schema: a chain of flexible Timoshenko beams and rigid bodies.

Plain dataclasses, all SI units, validated in ``__post_init__`` (so scenes
built in Python are checked too).  :func:`load_scene` reads a TOML file and
:func:`scene_from_dict` a dict of the same layout; see docs/scene-schema.md.
Every problem raises :class:`SceneError` with a one-line message naming the
field path, the value and what is allowed.

Conventions
-----------
* Body i has axes (x along the beam) with origin O_i at its inboard hinge.
* Direction-cosine matrices follow Meirovitch: A of a frame maps inertial
  components to frame components, r_frame = A @ r_inertial (the rows of A
  are the frame's unit vectors in inertial components).  A rotation by q
  about unit axis a gives C(q) = cos q I - sin q skew(a) + (1 - cos q) a a^T,
  r_rotated = C @ r_before (the transpose of the active Rodrigues matrix).
* Hinge k (0-based) is the joint of body k+1 with its parent: in a chain
  (no ``parent`` keys) the tip of body k; in a tree (issue 11) the body that
  ``bodies[k+1].parent`` names, at its tip (flexible) or at ``mount``
  (rigid), the joint frame turned by ``mount_rotation``. The joints may be
  given as ``hinges`` or each with its body (``joint``).
"""

from __future__ import annotations

import math
import numbers
import re
import sys
import tomllib
from dataclasses import MISSING, dataclass, field, fields
from pathlib import Path
from typing import Any, Callable, Union

import numpy as np

from .expressions import Expr, SceneError, join_path, parse_expression, show
from .laws import (LAW_KEYS, TimeLaw, as_law, check_bool, check_choice, check_int, check_list,
                   check_matrix3, check_real, check_str, check_vector, is_real)

__all__ = ["SceneError", "Model", "Solver", "Joint", "Base", "FlexibleBody", "RigidBody",
           "DistributedLoad", "Actuator", "Sensor", "Scene", "load_scene", "scene_from_dict", "scene_to_dict",
           "estimate_memory", "memory_limit", "MAX_STEPS", "JOINT_KINDS", "BASE_KINDS", "BODY_KINDS", "TimeLaw",
           "Expr"]

Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]
Torque = Union[TimeLaw, Callable[[float, Any], float]]
Body = Union["FlexibleBody", "RigidBody"]

JOINT_KINDS = ("revolute", "universal", "spherical")
HINGE_KINDS = JOINT_KINDS + ("fixed",)  # between bodies; "fixed" clamps the body to the inboard tip
BASE_KINDS = ("clamped", "revolute", "universal", "spherical", "prescribed", "free")
BODY_KINDS = ("flexible", "rigid")
TIP_FRAMES = ("exact", "paper")  # model.tip_frames: exp(-skew(psi)) (issue 10) or the paper's I - skew(psi)
SOLVER_KINDS = ("dynamic", "static")  # solver.kind: a time integration, or the static equilibrium (dolfmb.statics)
INITIAL_STATES = ("given", "static")  # solver.initial_state: the scene's initial data, or the static equilibrium
#: solver.linear_solver: Newton's linear solve (dolfmb.integrate.linear_solver): chosen by size, the LU of the
#: whole Jacobian, or the Schur complement of the globals (body-local system: dolfmb.schur)
LINEAR_SOLVERS = ("auto", "lu", "schur")
#: solver.predictor: Newton's starting point of a step (dolfmb.integrate.PREDICTOR_STATES): extrapolated from
#: the last steps' states, or the state at the step's start
PREDICTORS = ("extrapolate", "none")
_DOF = {"revolute": 1, "universal": 2, "spherical": 3, "fixed": 0}
_TOL = 1e-9
_IDENTITY: Mat3 = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
#: The most time steps (t_end / dt) a scene may ask for.
MAX_STEPS = 10**9
MAX_STEP_HALVINGS = 20  # solver.max_step_halvings: a failed step is halved at most this often (dt / ~1e6)
_MAX_NESTING = 16  # lists/tables in scene values nest at most 5 deep
_FLOAT_MAX = sys.float_info.max


def _check_plain(value: Any, path: str, depth: int = 0, active: set[int] | None = None) -> None:
    """Reject what the value checkers cannot take: numbers beyond the float range, lists or tables
    that contain themselves or nest deeper than ``_MAX_NESTING``."""
    if isinstance(value, bool):
        return
    if isinstance(value, numbers.Real) and not isinstance(value, float):
        try:
            float(value)
        except (OverflowError, ValueError):
            raise SceneError(path, f"a number beyond the float range (magnitude at most {_FLOAT_MAX:.4g}) "
                             "is not allowed", value) from None
        return
    if isinstance(value, np.ndarray):
        if value.dtype != object:
            return
        value = value.tolist()
    if not isinstance(value, (list, tuple, dict)):
        return
    active = set() if active is None else active
    if id(value) in active:
        raise SceneError(path, "refers back to a list or table that contains it (a self-referencing value); "
                         "not allowed")
    if depth >= _MAX_NESTING:
        raise SceneError(path, f"lists or tables nested more than {_MAX_NESTING} levels deep; scene data nests at "
                         "most 5 levels (e.g. bodies[1].inertia[0][2] of the scene dict)")
    active.add(id(value))
    items = value.items() if isinstance(value, dict) else enumerate(value)
    for key, item in items:
        _check_plain(item, join_path(path, str(key)) if isinstance(value, dict) else f"{path}[{key}]",
                     depth + 1, active)
    active.discard(id(value))


def _precheck(obj: Any) -> None:
    """:func:`_check_plain` on every field of a scene dataclass (the Python route)."""
    for f in fields(obj):
        _check_plain(getattr(obj, f.name), f.name)


def _not_for(path: str, kinds: tuple[str, ...]) -> SceneError:
    label = "kind" if len(kinds) == 1 else "kinds"
    return SceneError(path, f"only allowed for {label} " + ", ".join(kinds))


def _unit_vector(value: Any, path: str) -> Vec3:
    v = np.array(check_vector(value, path))
    scale = float(np.abs(v).max())
    if scale == 0.0:
        raise SceneError(path, "must be a non-zero vector", value)
    with np.errstate(all="ignore"):
        norm = float(np.linalg.norm(v))
    if abs(norm - 1.0) <= 4 * np.finfo(float).eps:
        return tuple(float(c) for c in v)  # already a unit vector: keep it (validation is idempotent)
    v = v / scale  # no overflow or underflow in the norm
    return tuple(float(c) for c in v / np.linalg.norm(v))


def _laws(value: Any, path: str, n: int, unit: str, callables: bool = False) -> tuple:
    what = "laws" + (" or callables f(t, state)" if callables else "") + f" ({unit})"
    seq = check_list(value, path, n, what)
    out = []
    for i, item in enumerate(seq):
        if callables and callable(item) and not isinstance(item, TimeLaw):
            out.append(item)
        else:
            out.append(as_law(item, f"{path}[{i}]"))
    return tuple(out)


def _nonnegative(value: Any, path: str, n: int, unit: str) -> tuple[float, ...]:
    """n numbers >= 0 (default zeros)."""
    seq = check_vector((0,) * n if value is None else value, path, n, unit)
    for i, v in enumerate(seq):
        check_real(v, f"{path}[{i}]", ge=0, unit=unit)
    return seq


def _default(value: float, name: str, formula: str, unit: str) -> float:
    """A derived default (e.g. Jxx = rho*(Iy + Iz)) that must be a positive finite number."""
    if not 0.0 < value < math.inf:
        raise SceneError(name, f"the default {formula} = {value:g} ({unit}) is not a positive finite number "
                         f"(over- or underflow); give {name} or change the factors")
    return value


def _zero_laws(n: int) -> tuple[TimeLaw, ...]:
    return tuple(TimeLaw("constant") for _ in range(n))


def _show3(p: np.ndarray) -> str:
    return "(" + ", ".join(f"{v:.6g}" for v in p) + ")"


def rotation_matrix(axis: Vec3, angle: float) -> np.ndarray:
    """Active Rodrigues matrix R of a rotation by ``angle`` (rad) about unit ``axis``.

    The DCM of the rotated frame is its transpose, C = R.T.
    """
    k = np.asarray(axis, dtype=float)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * kx + (1 - math.cos(angle)) * kx @ kx


# ------------------------------------------------------------------ model
@dataclass(kw_only=True)
class Model:
    """Which physical effects are kept.

    The paper's model is the default: full Timoshenko beams with torsion
    (shear, rotatory_inertia, torsion on), no axial deformation, no geometric
    stiffening, no gravity.  geometric_stiffening: the axial force of the
    motion stiffens bending (centreline inextensible unless axial is on too);
    axial: an axial displacement field u_x with E A; gravity (m/s^2): a
    uniform field in inertial axes, (0, 0, 0) = none. section_gyroscopics:
    the rotatory inertia of each section with its full angular velocity and
    its rotated inertia (:func:`dolfmb.forms.section_rotatory_energy_density`:
    the gyroscopic coupling of a spinning shaft's bending planes, the spin
    softening of a rotating blade's rotatory inertia); off is the paper's.
    """

    shear: bool = True
    rotatory_inertia: bool = True
    torsion: bool = True
    geometric_stiffening: bool = False
    axial: bool = False
    gravity: Vec3 = (0.0, 0.0, 0.0)
    tip_frames: str = "exact"
    section_gyroscopics: bool = False

    def __post_init__(self) -> None:
        _precheck(self)
        for f in fields(self):
            if f.name not in ("gravity", "tip_frames"):
                setattr(self, f.name, check_bool(getattr(self, f.name), f.name))
        self.gravity = check_vector(self.gravity, "gravity", unit="m/s^2")
        self.tip_frames = check_choice(self.tip_frames, "tip_frames", TIP_FRAMES)

    @property
    def has_gravity(self) -> bool:
        return any(g != 0.0 for g in self.gravity)


@dataclass(kw_only=True)
class Solver:
    """Time integration: t_end, dt (s); method midpoint or generalised-alpha.

    kind: "dynamic" (integrate from 0 to t_end) or "static" (the static equilibrium at t = 0 only,
    :mod:`dolfmb.statics`); initial_state: "given" (the scene's angles and initial fields) or
    "static" (start the run from the static equilibrium); load_steps: the load increments of a
    static solve (an increment that fails is retried at a quarter of its size, see
    :mod:`dolfmb.statics`). Newton stops when the residual is below snes_atol or snes_rtol of the
    first one, the update's 2-norm below snes_stol of the state's (PETSc's test: a large coordinate,
    e.g. a wheel's angle after many turns, makes it loose; 0 turns it off), or the physically scaled
    update below newton_tol (m per m of the reference length, rad). joint_loads: record the
    reaction force, moment and torque of every joint (results ``joint_force``, ``joint_moment``,
    ``joint_torque``; the run then uses the body-local system, :func:`dolfmb.simulate.body_local`).
    tip_correction: on the body-local system, follow Newton's updates by a correction of the tips'
    rotations once the lagged Newton iteration slows down (:data:`dolfmb.integrate.TIP_CORRECTION_RATIO`;
    the same solution, fewer iterations on long chains). linear_solver: Newton's linear solve, "lu"
    (PETSc's LU of the whole Jacobian), "schur" (the Schur complement of the global unknowns,
    :mod:`dolfmb.schur`: the body-local system, serial or under MPI) or "auto" (the Schur complement where it
    is the faster, :func:`dolfmb.integrate.linear_solver`). max_step_halvings: a step whose Newton
    iteration fails (also with a fresh Jacobian in every iteration) is taken as two half steps, each of
    which may be halved again, down to dt / 2^max_step_halvings; the next steps keep that size for a
    while (:data:`dolfmb.integrate.STEP_HALVING_HOLD`); 0: the run stops at the first such step.
    predictor: Newton's starting point of a step, "extrapolate" (the quadratic through the states at the
    end of the last three steps of this size, :data:`dolfmb.integrate.PREDICTOR_STATES`; the same
    solution to Newton's tolerance, fewer iterations) or "none" (the state at the step's start).
    """

    t_end: float = 1.0
    dt: float = 1e-3
    method: str = "alpha"
    rho_inf: float = 0.9
    snes_rtol: float = 1e-10
    snes_atol: float = 1e-12
    snes_stol: float = 1e-8
    newton_tol: float = 1e-9
    max_newton: int = 25
    output_every: int = 1
    kind: str = "dynamic"
    initial_state: str = "given"
    load_steps: int = 1
    joint_loads: bool = False
    tip_correction: bool = True
    linear_solver: str = "auto"
    max_step_halvings: int = 4
    predictor: str = "extrapolate"

    def __post_init__(self) -> None:
        _precheck(self)
        self.joint_loads = check_bool(self.joint_loads, "joint_loads")
        self.tip_correction = check_bool(self.tip_correction, "tip_correction")
        self.kind = check_choice(self.kind, "kind", SOLVER_KINDS)
        self.initial_state = check_choice(self.initial_state, "initial_state", INITIAL_STATES)
        self.linear_solver = check_choice(self.linear_solver, "linear_solver", LINEAR_SOLVERS)
        self.predictor = check_choice(self.predictor, "predictor", PREDICTORS)
        self.load_steps = check_int(self.load_steps, "load_steps", ge=1, unit="increments")
        self.t_end = check_real(self.t_end, "t_end", gt=0, unit="s")
        self.dt = check_real(self.dt, "dt", gt=0, unit="s")
        self.method = check_choice(self.method, "method", ("midpoint", "alpha"))
        self.rho_inf = check_real(self.rho_inf, "rho_inf", ge=0, le=1)
        self.snes_rtol = check_real(self.snes_rtol, "snes_rtol", gt=0)
        self.snes_atol = check_real(self.snes_atol, "snes_atol", gt=0)
        self.snes_stol = check_real(self.snes_stol, "snes_stol", ge=0)
        self.newton_tol = check_real(self.newton_tol, "newton_tol", ge=0)
        self.max_newton = check_int(self.max_newton, "max_newton", ge=1)
        self.max_step_halvings = check_int(self.max_step_halvings, "max_step_halvings", ge=0, unit="halvings")
        if self.max_step_halvings > MAX_STEP_HALVINGS:
            raise SceneError("max_step_halvings", f"must be <= {MAX_STEP_HALVINGS} (steps down to dt / "
                             f"2^{MAX_STEP_HALVINGS}, a millionth of dt)", self.max_step_halvings)
        self.output_every = check_int(self.output_every, "output_every", ge=1, unit="steps")
        if self.dt > self.t_end:
            raise SceneError("dt", f"must be <= t_end = {self.t_end!r} (s)", self.dt)
        steps = self.t_end / self.dt
        if not steps <= MAX_STEPS:  # also inf, for a tiny (subnormal) dt
            tiny = "a subnormal number, " if self.dt < sys.float_info.min else ""
            raise SceneError("dt", f"{tiny}t_end / dt = {steps:.3g} time steps; at most {MAX_STEPS:.0e} steps are "
                             f"allowed: dt >= t_end / {MAX_STEPS:.0e} = {self.t_end / MAX_STEPS:g} s", self.dt)


def rotation_vector_dcm(vector: Vec3) -> np.ndarray:
    """C of a rotation vector (rad): ``r_turned = C r`` (a turn by |v| about v/|v|, module convention)."""
    angle = float(np.linalg.norm(vector))
    if angle == 0.0:
        return np.eye(3)
    return rotation_matrix(np.asarray(vector, dtype=float) / angle, angle).T


def _check_mounting(body: Any) -> None:
    """The tree keys a body shares (``parent``, ``mount``, ``mount_rotation``, ``joint``)."""
    if body.parent is not None:
        body.parent = check_str(body.parent, "parent")
    if body.mount is not None:
        body.mount = check_vector(body.mount, "mount", unit="m")
    body.mount_rotation = check_vector(body.mount_rotation, "mount_rotation", unit="rad")
    if body.joint is not None:
        if not isinstance(body.joint, Joint):
            raise SceneError("joint", f"must be a Joint (a table with kind = one of {', '.join(HINGE_KINDS)})",
                             body.joint)
        _recheck(body.joint, "joint")


# ------------------------------------------------------------------ joints
@dataclass(kw_only=True)
class Joint:
    """A hinge: revolute (1 DOF), universal (2), spherical (3) or fixed (0, between bodies only).

    axes: unit axes in the inboard frame (revolute default ((0,0,1),);
    universal: 2 orthogonal axes, required; spherical: ()).  The outboard
    frame is A_out = C(a2, q2) @ C(a1, q1) @ A_in (a2 fixed in the outboard
    body), with C as in the module docstring; spherical: A_out = C(rotation) @ A_in.
    angles (rad), rates (rad/s): initial joint coordinates, one per DOF
    (revolute/universal; () for spherical).
    rotation (rad, rotation vector) and angular_velocity (rad/s, outboard body
    axes): initial relative motion, spherical only (None otherwise); for fixed,
    rotation is the constant mounting rotation of the outboard body (default none).
    torques (N m): one TimeLaw or callable f(t, state) per DOF, about the axes
    (spherical: about the outboard body axes); default zero.
    stiffness (N m/rad) and neutral_angles (rad): a linear spring per DOF,
    torque -stiffness (angle - neutral); revolute/universal only.
    damping (N m s/rad): a viscous damper per DOF, torque -damping * rate
    (spherical: on the body-axis components of the relative angular velocity).
    """

    kind: str
    axes: tuple[Vec3, ...] | None = None
    angles: tuple[float, ...] | None = None
    rates: tuple[float, ...] | None = None
    rotation: Vec3 | None = None
    angular_velocity: Vec3 | None = None
    torques: tuple[Torque, ...] | None = None
    stiffness: tuple[float, ...] | None = None
    neutral_angles: tuple[float, ...] | None = None
    damping: tuple[float, ...] | None = None

    @property
    def dof(self) -> int:
        """Number of joint degrees of freedom (0, 1, 2 or 3)."""
        return _DOF[self.kind]

    def __post_init__(self) -> None:
        _precheck(self)
        self.kind = check_choice(self.kind, "kind", HINGE_KINDS)
        n = self.dof
        if self.kind == "fixed":
            self._check_fixed()
            return
        if self.kind == "spherical":
            for name in ("axes", "angles", "rates"):
                value = getattr(self, name)
                if value is not None and len(value) > 0:  # None or () are fine
                    raise _not_for(name, ("revolute", "universal"))
            self.axes, self.angles, self.rates = (), (), ()
            self.rotation = check_vector(
                (0, 0, 0) if self.rotation is None else self.rotation, "rotation", unit="rad")
            self.angular_velocity = check_vector(
                (0, 0, 0) if self.angular_velocity is None else self.angular_velocity,
                "angular_velocity", unit="rad/s")
        else:
            for name in ("rotation", "angular_velocity"):
                if getattr(self, name) is not None:
                    raise _not_for(name, ("spherical",))
            self._check_axes(n)
            self.angles = check_vector((0,) * n if self.angles is None else self.angles,
                                       "angles", n, "rad")
            self.rates = check_vector((0,) * n if self.rates is None else self.rates,
                                      "rates", n, "rad/s")
        self.torques = (_zero_laws(n) if self.torques is None
                        else _laws(self.torques, "torques", n, "N m", callables=True))
        if self.kind == "spherical":
            for name in ("stiffness", "neutral_angles"):
                if getattr(self, name) is not None:
                    raise _not_for(name, ("revolute", "universal"))
        else:
            self.stiffness = _nonnegative(self.stiffness, "stiffness", n, "N m/rad")
            self.neutral_angles = check_vector((0,) * n if self.neutral_angles is None else self.neutral_angles,
                                               "neutral_angles", n, "rad")
        self.damping = _nonnegative(self.damping, "damping", n, "N m s/rad")

    def _check_fixed(self) -> None:
        for name in ("axes", "angles", "rates", "angular_velocity", "torques", "stiffness", "neutral_angles",
                     "damping"):
            value = getattr(self, name)
            if value is not None and len(value) > 0:
                raise SceneError(name, "not allowed for kind fixed (a fixed joint has no degrees of freedom)", value)
        self.axes, self.angles, self.rates, self.torques, self.damping = (), (), (), (), ()
        self.rotation = check_vector((0, 0, 0) if self.rotation is None else self.rotation, "rotation", unit="rad")

    def mounting_dcm(self) -> np.ndarray:
        """C of a fixed joint's rotation vector (r_outboard = C r_inboard)."""
        return rotation_vector_dcm(self.rotation)

    def _check_axes(self, n: int) -> None:
        raw = self.axes
        if raw is None:
            if self.kind == "universal":
                raise SceneError("axes", "required for kind universal (2 orthogonal axes)")
            raw = ((0.0, 0.0, 1.0),)
        seq = check_list(raw, "axes", n, f"axis{'es' if n > 1 else ''} (3 numbers each)")
        self.axes = tuple(_unit_vector(a, f"axes[{i}]") for i, a in enumerate(seq))
        if n == 2:
            dot = abs(float(np.dot(*self.axes)))
            if dot > _TOL:
                raise SceneError("axes", f"universal axes must be orthogonal (|a1.a2| = {dot:.3g} > 1e-9)", raw)


# ------------------------------------------------------------------ base
@dataclass(kw_only=True)
class Base:
    """How body 1 is attached to the ground.

    position (m): initial R_o1 in inertial axes.  attitude: 3x3 DCM (given as
    rows) of the ground frame relative to inertial axes, r_frame =
    attitude @ r_inertial.  For clamped and free it is body-1 axes at t=0; for
    hinged kinds it is the frame the joint axes are given in (= body-1 axes
    at zero joint angles); for prescribed it is body-1 axes at zero angle.
    joint: the ground hinge, required for revolute/universal/spherical.
    prescribed: A_1(t) = C(attitude_law(t)) @ attitude, a rotation about the
    fixed attitude_axis (same components in body-1 and attitude frame), and
    R_o1(t) = position +
    (f_x, f_y, f_z)(t) from position_laws (None entry = no motion).
    free: initial velocity (m/s) and angular_velocity (rad/s) of body 1 in
    body axes, base force (N) and torque (N m) on body 1 at O_1, body axes.
    Fields that do not belong to the kind are None.
    """

    kind: str
    position: Vec3 = (0.0, 0.0, 0.0)
    attitude: Mat3 = _IDENTITY
    joint: Joint | None = None
    attitude_axis: Vec3 | None = None
    attitude_law: TimeLaw | None = None
    position_laws: tuple[TimeLaw | None, TimeLaw | None, TimeLaw | None] | None = None
    velocity: Vec3 | None = None
    angular_velocity: Vec3 | None = None
    force: tuple[TimeLaw, TimeLaw, TimeLaw] | None = None
    torque: tuple[TimeLaw, TimeLaw, TimeLaw] | None = None

    def __post_init__(self) -> None:
        _precheck(self)
        self.kind = check_choice(self.kind, "kind", BASE_KINDS)
        self.position = check_vector(self.position, "position", unit="m")
        c = check_matrix3(self.attitude, "attitude")
        with np.errstate(all="ignore"):  # huge entries: inf or nan, and not a rotation
            far = not (np.abs(c.T @ c - np.eye(3)).max() <= _TOL and abs(np.linalg.det(c) - 1.0) <= _TOL)
        if far:
            raise SceneError("attitude", "must be a rotation matrix (orthonormal, det +1, tol 1e-9)",
                             self.attitude)
        self.attitude = tuple(tuple(float(v) for v in row) for row in c)
        self._check_joint()
        self._check_prescribed()
        self._check_free()

    def _check_joint(self) -> None:
        if self.kind not in JOINT_KINDS:
            if self.joint is not None:
                raise _not_for("joint", JOINT_KINDS)
            return
        if not isinstance(self.joint, Joint):
            raise SceneError("joint", f"required for kind {self.kind}; must be a Joint", self.joint)
        if self.joint.kind != self.kind:
            raise SceneError("joint.kind", f"must equal base kind {self.kind!r}", self.joint.kind)

    def _check_prescribed(self) -> None:
        names = ("attitude_axis", "attitude_law", "position_laws")
        if self.kind != "prescribed":
            for name in names:
                if getattr(self, name) is not None:
                    raise _not_for(name, ("prescribed",))
            return
        if self.attitude_law is None and self.position_laws is None:
            raise SceneError("", "kind prescribed needs attitude_law and/or position_laws")
        axis = (0.0, 0.0, 1.0) if self.attitude_axis is None else self.attitude_axis
        self.attitude_axis = _unit_vector(axis, "attitude_axis")
        if self.attitude_law is not None:
            self.attitude_law = as_law(self.attitude_law, "attitude_law")
        if self.position_laws is not None:
            seq = check_list(self.position_laws, "position_laws", 3, "laws or None (m)")
            self.position_laws = tuple(None if v is None else as_law(v, f"position_laws[{i}]")
                                       for i, v in enumerate(seq))

    def _check_free(self) -> None:
        names = ("velocity", "angular_velocity", "force", "torque")
        if self.kind != "free":
            for name in names:
                if getattr(self, name) is not None:
                    raise _not_for(name, ("free",))
            return
        self.velocity = check_vector((0, 0, 0) if self.velocity is None else self.velocity,
                                     "velocity", unit="m/s")
        self.angular_velocity = check_vector(
            (0, 0, 0) if self.angular_velocity is None else self.angular_velocity,
            "angular_velocity", unit="rad/s")
        self.force = _zero_laws(3) if self.force is None else _laws(self.force, "force", 3, "N", callables=True)
        self.torque = (_zero_laws(3) if self.torque is None
                       else _laws(self.torque, "torque", 3, "N m", callables=True))

    # prescribed motion -------------------------------------------------
    def position_at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Prescribed R_o1, its velocity and acceleration at t (inertial axes; m, m/s, m/s^2)."""
        r, v, a = np.array(self.position), np.zeros(3), np.zeros(3)
        for i, law in enumerate(self.position_laws or ()):
            if law is not None:
                r[i] += law.value_at(t)
                v[i] = law.rate_at(t)
                a[i] = law.accel_at(t)
        return r, v, a

    def attitude_at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Prescribed body-1 DCM A_1 (r_body = A_1 r_inertial), angular velocity and acceleration.

        Angular velocity (rad/s) and acceleration (rad/s^2) are in body-1 axes.
        """
        c = np.array(self.attitude)
        if self.attitude_law is None:
            return c, np.zeros(3), np.zeros(3)
        n = np.array(self.attitude_axis)
        law = self.attitude_law
        return (rotation_matrix(self.attitude_axis, law.value_at(t)).T @ c,
                law.rate_at(t) * n, law.accel_at(t) * n)


# ------------------------------------------------------------------ bodies
@dataclass(kw_only=True)
class FlexibleBody:
    """A Timoshenko beam along its body x axis, from O_i (x=0) to the tip (x=length).

    length (m), cells (mesh intervals), degree (Lagrange 1..4), rho (kg/m^3),
    E, G (Pa), A (m^2), J torsion constant, Iy, Iz (m^4), shear factors
    ky, kz and torsion factor kx (-), Jxx, Jyy, Jzz cross-section mass
    moments per unit length (kg m; defaults rho*(Iy+Iz), rho*Iy, rho*Iz).
    initial_displacement / initial_velocity: amplitudes a of
    (u_y, u_z, psi_x, psi_y, psi_z) with shape a*(x/length)^2
    ((m, m, rad, rad, rad) and per second).
    mass_damping alpha (1/s) and stiffness_damping beta (s): Rayleigh
    structural damping of the elastic motion, C = alpha M + beta K, modal
    damping ratio zeta_n = alpha / (2 omega_n) + beta omega_n / 2.
    segments: simulate the body as this many equal bodies joined rigidly
    with exact tip frames (sub-structuring for large deflections,
    :mod:`dolfmb.segments`); cells must be a multiple of it.
    Trees (issue 11): parent names the body this one is mounted on (default
    the previous body in ``bodies``; the first body hangs on the base);
    mount (m): where on a rigid parent, in its axes (default its
    next_hinge; a flexible parent carries bodies at its tip only);
    mount_rotation (rad, rotation vector): the turn of the joint frame from
    the parent's axes (tip section axes on a flexible parent), in which the
    joint's axes are given; joint: the joint with the parent, given with the
    body instead of in ``Scene.hinges``.
    """

    name: str | None = None
    length: float
    cells: int
    degree: int = 2
    rho: float
    E: float
    G: float
    A: float
    J: float | None = None
    Iy: float
    Iz: float
    ky: float = 5 / 6
    kz: float = 5 / 6
    kx: float = 1.0
    Jxx: float | None = None
    Jyy: float | None = None
    Jzz: float | None = None
    initial_displacement: tuple[float, ...] = (0.0,) * 5
    initial_velocity: tuple[float, ...] = (0.0,) * 5
    mass_damping: float = 0.0
    stiffness_damping: float = 0.0
    segments: int = 1
    parent: str | None = None
    mount: Vec3 | None = None
    mount_rotation: Vec3 = (0.0, 0.0, 0.0)
    joint: "Joint | None" = None

    @property
    def mass_per_length(self) -> float:
        """rho*A (kg/m)."""
        return self.rho * self.A

    def __post_init__(self) -> None:
        _precheck(self)
        if self.name is not None:
            self.name = check_str(self.name, "name")
        self.length = check_real(self.length, "length", gt=0, unit="m")
        self.cells = check_int(self.cells, "cells", ge=1)
        if not (isinstance(self.degree, numbers.Integral) and not isinstance(self.degree, bool)
                and self.degree in (1, 2, 3, 4)):
            raise SceneError("degree", "must be one of 1, 2, 3, 4", self.degree)
        self.degree = int(self.degree)
        units = {"rho": "kg/m^3", "E": "Pa", "G": "Pa", "A": "m^2", "Iy": "m^4", "Iz": "m^4"}
        for name, unit in units.items():
            setattr(self, name, check_real(getattr(self, name), name, gt=0, unit=unit))
        if self.J is None:
            self.J = _default(self.Iy + self.Iz, "J", "Iy + Iz", "m^4")
        self.J = check_real(self.J, "J", gt=0, unit="m^4")
        for name in ("ky", "kz", "kx"):
            setattr(self, name, check_real(getattr(self, name), name, gt=0, le=1.5))
        defaults = {"Jxx": ("rho*(Iy + Iz)", self.Iy + self.Iz), "Jyy": ("rho*Iy", self.Iy),
                    "Jzz": ("rho*Iz", self.Iz)}
        for name, (formula, moment) in defaults.items():
            if getattr(self, name) is None:
                setattr(self, name, _default(self.rho * moment, name, formula, "kg m"))
            setattr(self, name, check_real(getattr(self, name), name, gt=0, unit="kg m"))
        self.initial_displacement = check_vector(self.initial_displacement, "initial_displacement",
                                                 5, "m, m, rad, rad, rad")
        self.initial_velocity = check_vector(self.initial_velocity, "initial_velocity",
                                             5, "m/s, m/s, rad/s, rad/s, rad/s")
        self.mass_damping = check_real(self.mass_damping, "mass_damping", ge=0, unit="1/s")
        self.stiffness_damping = check_real(self.stiffness_damping, "stiffness_damping", ge=0, unit="s")
        self.segments = check_int(self.segments, "segments", ge=1)
        _check_mounting(self)
        if self.cells % self.segments:
            raise SceneError("cells", f"must be a multiple of segments = {self.segments} (cells of the whole body, "
                             "shared equally by its segments)", self.cells)
        if self.segments > 1:
            for name in ("initial_displacement", "initial_velocity"):
                if any(v != 0.0 for v in getattr(self, name)):
                    raise SceneError(name, f"must be zero with segments = {self.segments} (a segmented body starts "
                                     "straight and at rest in its frame)", getattr(self, name))
        self._check_products()

    #: Products of the section values the model uses: (label, factors, unit); each must be a positive
    #: finite float (no overflow to inf, no underflow to 0).
    PRODUCTS = (("rho*A", ("rho", "A"), "kg/m"), ("rho*A*length", ("rho", "A", "length"), "kg"),
                ("E*Iy", ("E", "Iy"), "N m^2"), ("E*Iz", ("E", "Iz"), "N m^2"), ("E*A", ("E", "A"), "N"),
                ("G*A*ky", ("G", "A", "ky"), "N"), ("G*A*kz", ("G", "A", "kz"), "N"),
                ("G*J*kx", ("G", "J", "kx"), "N m^2"))

    def _check_products(self) -> None:
        allowed = ("allowed: values whose products " + ", ".join(p[0] for p in self.PRODUCTS)
                   + " are positive finite numbers")
        for label, names, unit in self.PRODUCTS:
            values = [getattr(self, n) for n in names]
            product = math.prod(values)
            if 0.0 < product < math.inf:
                continue
            worst = max(range(len(names)), key=lambda i: abs(math.log10(values[i])))  # the most extreme factor
            what = "overflows to inf" if product else "underflows to 0"
            factors = " * ".join(f"{v:g}" for v in values)
            raise SceneError(names[worst], f"{label} = {factors} {what} ({unit}); {allowed}", values[worst])
        # what describe() and the physics warnings compute: 1.875^2 sqrt(E I / (rho A length^4))
        try:
            omega = 1.8751040687**2 * math.sqrt(self.E * min(self.Iy, self.Iz) / (self.rho * self.A * self.length**4))
        except (OverflowError, ZeroDivisionError):
            omega = math.nan
        if not 0.0 < omega < math.inf:
            raise SceneError("length", "too extreme for the section: the clamped-beam estimate of the first bending "
                             "frequency 1.875^2 sqrt(E I / (rho A length^4)) is not a positive finite number; "
                             "allowed: length^4 * rho*A and E*I / (rho*A*length^4) in the float range", self.length)


@dataclass(kw_only=True)
class RigidBody:
    """A rigid body with axes at its hinge point O_i.

    mass (kg); com (m): centre of mass from O_i, body axes; inertia (kg m^2):
    3x3 about the centre of mass, body axes; next_hinge (m): where the next
    hinge sits, from O_i, body axes (in a chain, and the default mount of
    the bodies mounted on this one).
    Trees (issue 11): parent names the body this one is mounted on (default
    the previous body in ``bodies``; the first body hangs on the base);
    mount (m): where on a rigid parent, in its axes (default its
    next_hinge; a flexible parent carries bodies at its tip only);
    mount_rotation (rad, rotation vector): the turn of the joint frame from
    the parent's axes (tip section axes on a flexible parent), in which the
    joint's axes are given; joint: the joint with the parent, given with the
    body instead of in ``Scene.hinges``.
    """

    name: str | None = None
    mass: float
    com: Vec3 = (0.0, 0.0, 0.0)
    inertia: Mat3
    next_hinge: Vec3 = (0.0, 0.0, 0.0)
    parent: str | None = None
    mount: Vec3 | None = None
    mount_rotation: Vec3 = (0.0, 0.0, 0.0)
    joint: "Joint | None" = None

    def __post_init__(self) -> None:
        _precheck(self)
        if self.name is not None:
            self.name = check_str(self.name, "name")
        self.mass = check_real(self.mass, "mass", gt=0, unit="kg")
        self.com = check_vector(self.com, "com", unit="m")
        self.next_hinge = check_vector(self.next_hinge, "next_hinge", unit="m")
        _check_mounting(self)
        m = check_matrix3(self.inertia, "inertia", "kg m^2")
        scale = float(np.abs(m).max())
        if scale == 0.0:
            raise SceneError("inertia", "must be symmetric and positive definite (kg m^2)", self.inertia)
        ms = m / scale  # the checks are scale-free: no overflow for huge entries
        if np.abs(ms - ms.T).max() > 1e-12:
            raise SceneError("inertia", "must be symmetric and positive definite (kg m^2)", self.inertia)
        ps = np.linalg.eigvalsh(0.5 * (ms + ms.T))
        p = ps * scale
        if ps.min() <= 0.0:
            raise SceneError("inertia", f"must be positive definite; eigenvalues {_show3(p)} (kg m^2)",
                             self.inertia)
        if ps.max() > ps.sum() - ps.max() + 1e-12 * ps.sum():
            raise SceneError("inertia", f"principal moments {_show3(p)} violate the triangle "
                             "inequality I1 <= I2 + I3 (kg m^2)", self.inertia)
        self.inertia = tuple(tuple(float(v) for v in row) for row in m)


# ------------------------------------------------------------------ loads
@dataclass(kw_only=True)
class DistributedLoad:
    """Loads per unit length on flexible body ``body``, in its body axes.

    force (N/m) and torque (N m/m): 3 entries, each a number, an Expr or an
    expression string in x (m) and t (s) (see dolfmb.expressions).
    """

    body: str
    force: tuple[float | Expr, float | Expr, float | Expr] = (0.0, 0.0, 0.0)
    torque: tuple[float | Expr, float | Expr, float | Expr] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        _precheck(self)
        self.body = check_str(self.body, "body")
        self.force = _components(self.force, "force", "N/m")
        self.torque = _components(self.torque, "torque", "N m/m")


def _components(value: Any, path: str, unit: str) -> tuple:
    seq = check_list(value, path, 3, f"numbers or expression strings ({unit})")
    out = []
    for i, item in enumerate(seq):
        p = f"{path}[{i}]"
        if isinstance(item, Expr):
            out.append(item)
        elif isinstance(item, str):
            out.append(parse_expression(item, p))
        elif is_real(item):
            out.append(check_real(item, p, unit=unit))
        else:
            raise SceneError(p, f"must be a number or an expression string ({unit})", item)
    return tuple(out)


# ------------------------------------------------------------------ inputs and outputs
@dataclass(kw_only=True)
class Actuator:
    """A named input u: a distributed load shape on flexible body ``body``, scaled by u.

    force (N/m per unit u) and torque (N m/m per unit u): 3 entries in body
    axes, numbers or expression strings in x (m) and t (s), as for loads.
    signal: the value of u in simulations, a TimeLaw or (Python) a callable
    f(t, state); default 0. Linear models take u as an input.
    """

    name: str
    body: str
    force: tuple[float | Expr, float | Expr, float | Expr] = (0.0, 0.0, 0.0)
    torque: tuple[float | Expr, float | Expr, float | Expr] = (0.0, 0.0, 0.0)
    signal: Torque | None = None

    def __post_init__(self) -> None:
        _precheck(self)
        self.name = check_str(self.name, "name")
        self.body = check_str(self.body, "body")
        self.force = _components(self.force, "force", "N/m")
        self.torque = _components(self.torque, "torque", "N m/m")
        if self.signal is None:
            self.signal = TimeLaw("constant", value=0.0)
        elif not (callable(self.signal) and not isinstance(self.signal, TimeLaw)):
            self.signal = as_law(self.signal, "signal")


SENSOR_QUANTITIES = ("u_x", "u_y", "u_z", "psi_x", "psi_y", "psi_z")


@dataclass(kw_only=True)
class Sensor:
    """A named output: one elastic field of flexible body ``body`` at ``x`` (m from its root), body axes.

    quantity: u_x, u_y, u_z (m) or psi_x, psi_y, psi_z (rad); rate: its time
    rate instead (m/s, rad/s). u_x needs model.axial or model.geometric_stiffening.
    """

    name: str
    body: str
    x: float
    quantity: str
    rate: bool = False

    def __post_init__(self) -> None:
        _precheck(self)
        self.name = check_str(self.name, "name")
        self.body = check_str(self.body, "body")
        self.x = check_real(self.x, "x", ge=0, unit="m")
        self.quantity = check_choice(self.quantity, "quantity", SENSOR_QUANTITIES)
        self.rate = check_bool(self.rate, "rate")


# ------------------------------------------------------------------ scene
@dataclass(kw_only=True)
class Scene:
    """The whole problem: bodies[0] hangs on the base, hinges[k] joins bodies[k] to bodies[k+1]."""

    name: str = "scene"
    model: Model = field(default_factory=Model)
    solver: Solver = field(default_factory=Solver)
    base: Base
    bodies: list[Body]
    hinges: list[Joint] = field(default_factory=list)
    loads: list[DistributedLoad] = field(default_factory=list)
    actuators: list[Actuator] = field(default_factory=list)
    sensors: list[Sensor] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> "Scene":
        """Check the whole scene (again): raise :class:`SceneError` or return the scene.

        Runs at construction and at the start of :func:`dolfmb.simulate.simulate`,
        so a scene changed in place after construction is checked as well: every
        part is validated again (paths like ``bodies[1].length``), then the
        cross-checks: names, hinges, load/actuator/sensor bodies, expressions
        finite on each body's x range over [0, t_end], and the memory estimate
        (:func:`estimate_memory`) within this machine's memory.
        """
        _precheck(self)
        self.name = check_str(self.name, "name")
        for name, cls in (("model", Model), ("solver", Solver), ("base", Base)):
            if not isinstance(getattr(self, name), cls):
                raise SceneError(name, f"must be a {cls.__name__} (got {type(getattr(self, name)).__name__})")
        self.bodies = self._items("bodies", (FlexibleBody, RigidBody))
        self.hinges = self._items("hinges", (Joint,))
        self.loads = self._items("loads", (DistributedLoad,))
        self.actuators = self._items("actuators", (Actuator,))
        self.sensors = self._items("sensors", (Sensor,))
        # every part again: it may have been changed since it was built
        if isinstance(self.base.joint, Joint):
            _recheck(self.base.joint, "base.joint")
        parts = [(self.model, "model"), (self.solver, "solver"), (self.base, "base")]
        for name in ("bodies", "hinges", "loads", "actuators", "sensors"):
            parts += [(item, f"{name}[{k}]") for k, item in enumerate(getattr(self, name))]
        for item, path in parts:
            _recheck(item, path)
        if not self.bodies:
            raise SceneError("bodies", "at least one body is required")
        if not any(isinstance(b, FlexibleBody) for b in self.bodies):
            raise SceneError("bodies", "at least one flexible body is required")
        seen: set[str] = set()
        for k, body in enumerate(self.bodies):
            if body.name is None:
                body.name = f"body{k + 1}"
            if body.name in seen:
                raise SceneError(f"bodies[{k}].name", "duplicate body name; names must be unique", body.name)
            seen.add(body.name)
        self._resolve_joints()
        need = len(self.bodies) - 1
        if len(self.hinges) != need:
            raise SceneError("hinges", f"{len(self.hinges)} given but {len(self.bodies)} bodies need "
                             f"exactly {need} (hinge k is the joint of body k+1 with its parent; or give each body after the "
                             "first its joint)")
        self._check_tree()
        flexible = [b.name for b in self.bodies if isinstance(b, FlexibleBody)]
        for name in ("loads", "actuators", "sensors"):
            for k, item in enumerate(getattr(self, name)):
                if item.body not in flexible:
                    raise SceneError(f"{name}[{k}].body", "must name a flexible body; flexible bodies: "
                                     + ", ".join(flexible), item.body)
        for name in ("actuators", "sensors"):
            seen = set()
            for k, item in enumerate(getattr(self, name)):
                if item.name in seen:
                    raise SceneError(f"{name}[{k}].name", "duplicate name; names must be unique", item.name)
                seen.add(item.name)
        for k, sensor in enumerate(self.sensors):
            length = self.body(sensor.body).length
            if sensor.x > length:
                raise SceneError(f"sensors[{k}].x", f"must be in [0, {length:g}] (m, the length of "
                                 f"body '{sensor.body}')", sensor.x)
            if sensor.quantity == "u_x" and not (self.model.axial or self.model.geometric_stiffening):
                raise SceneError(f"sensors[{k}].quantity", "u_x needs model.axial or model.geometric_stiffening",
                                 sensor.quantity)
        self._check_static()
        self._check_segments()
        self._check_expressions()
        self._check_memory()
        return self

    def _resolve_joints(self) -> None:
        """The joints given with the bodies (tree form) become ``hinges`` (the same objects)."""
        if self.bodies[0].joint is not None:
            raise SceneError("bodies[0].joint", "not allowed: the first body hangs on the base, whose joint is "
                             "base.kind with its keys")
        carried = [k for k, b in enumerate(self.bodies) if b.joint is not None]
        if not carried:
            return
        if not self.hinges:
            missing = [k for k in range(1, len(self.bodies)) if self.bodies[k].joint is None]
            if missing:
                raise SceneError(f"bodies[{missing[0]}].joint", "required key missing: the other bodies give their "
                                 "joint with the body, so every body after the first must (or give all joints as "
                                 "hinges)")
            self.hinges = [b.joint for b in self.bodies[1:]]
            return
        for k in carried:
            if k - 1 >= len(self.hinges) or self.bodies[k].joint is not self.hinges[k - 1]:
                raise SceneError(f"bodies[{k}].joint", f"given with the body and as hinges[{k - 1}]: give the joints "
                                 "either with the bodies or as hinges, not both")

    def hinge_path(self, k: int) -> str:
        """Where ``hinges[k]`` was given in the scene: ``"bodies[k+1].joint"`` (tree form) or ``"hinges[k]"``,
        for messages that name the field."""
        return f"bodies[{k + 1}].joint" if self.bodies[k + 1].joint is self.hinges[k] else f"hinges[{k}]"

    def parents(self) -> list[int]:
        """The index in ``bodies`` of each body's parent (-1: the base), after :meth:`validate`."""
        index = {b.name: k for k, b in enumerate(self.bodies)}
        return [-1] + [k - 1 if b.parent is None else index[b.parent] for k, b in enumerate(self.bodies) if k]

    def is_chain(self) -> bool:
        """True when every body hangs on the previous one's tip (or next_hinge): no tree keys."""
        return all(p == k - 1 for k, p in enumerate(self.parents())) and all(
            b.mount is None and not any(b.mount_rotation) for b in self.bodies)

    def _check_tree(self) -> None:
        """Parents name earlier bodies (one root, no cycle); mounts sit on rigid parents or at a tip."""
        first = self.bodies[0]
        for name in ("parent", "mount"):
            if getattr(first, name) is not None:
                raise SceneError(f"bodies[0].{name}", "not allowed: the first body hangs on the base (at "
                                 "base.position, turned by base.attitude)", getattr(first, name))
        if any(first.mount_rotation):
            raise SceneError("bodies[0].mount_rotation", "not allowed: the first body hangs on the base (turn it "
                             "with base.attitude)", first.mount_rotation)
        index = {b.name: k for k, b in enumerate(self.bodies)}
        for k, body in enumerate(self.bodies[1:], start=1):
            if body.parent is not None:
                p = index.get(body.parent)
                if body.parent == body.name:
                    raise SceneError(f"bodies[{k}].parent", "a body cannot be its own parent (a cycle)", body.parent)
                if p is None:
                    hint = ("only bodies[0] hangs on the base (a tree has one root)" if body.parent == "base"
                            else "no body has this name")
                    raise SceneError(f"bodies[{k}].parent", f"{hint}; earlier bodies: "
                                     + ", ".join(b.name for b in self.bodies[:k]), body.parent)
                if p > k:
                    raise SceneError(f"bodies[{k}].parent", f"body {body.parent!r} comes later (bodies[{p}]): list "
                                     "every parent before its children (a tree has no cycles)", body.parent)
            parent = self.bodies[k - 1 if body.parent is None else index[body.parent]]
            if isinstance(parent, FlexibleBody) and body.mount is not None:
                tip = np.array([parent.length, 0.0, 0.0])
                if np.abs(np.asarray(body.mount) - tip).max() > 1e-12 * parent.length:
                    raise SceneError(f"bodies[{k}].mount", f"parent {parent.name!r} is flexible: it carries bodies "
                                     f"at its tip only, [{parent.length:g}, 0, 0] (m); leave mount out", body.mount)

    def _check_segments(self) -> None:
        """Segmented bodies need exact tip frames and take no actuators or sensors (yet)."""
        cut = {b.name: k for k, b in enumerate(self.bodies) if isinstance(b, FlexibleBody) and b.segments > 1}
        if not cut:
            return
        if self.model.tip_frames != "exact":
            k = next(iter(cut.values()))
            raise SceneError(f"bodies[{k}].segments", "needs model.tip_frames = exact: the segments ride on each "
                             "other's tip sections, which the paper's frames I - skew(psi) stretch",
                             self.bodies[k].segments)
        for name in ("actuators", "sensors"):
            for k, item in enumerate(getattr(self, name)):
                if item.body in cut:
                    raise SceneError(f"{name}[{k}].body", f"body {item.body!r} has segments = "
                                     f"{self.bodies[cut[item.body]].segments}: {name} on a segmented body are not "
                                     "supported yet", item.body)

    def _check_static(self) -> None:
        """A static solve (``solver.kind`` or ``solver.initial_state`` static) needs a held base and a
        scene at rest: an equilibrium has no rates, and a free base none at all."""
        s = self.solver
        if s.kind != "static" and s.initial_state != "static":
            return
        why = f"solver.{'kind' if s.kind == 'static' else 'initial_state'} = static"
        if self.base.kind == "free":
            raise SceneError("base.kind", f"{why}: a free base has no static equilibrium (nothing holds its rigid "
                             "motion); allowed: clamped, revolute, universal, spherical, prescribed", "free")
        moving = [("base.velocity", self.base.velocity), ("base.angular_velocity", self.base.angular_velocity)]
        joints = [("base.joint", self.base.joint)] + [(f"hinges[{k}]", h) for k, h in enumerate(self.hinges)]
        for path, joint in joints:
            if joint is not None:
                moving += [(f"{path}.rates", joint.rates), (f"{path}.angular_velocity", joint.angular_velocity)]
        moving += [(f"bodies[{k}].initial_velocity", b.initial_velocity) for k, b in enumerate(self.bodies)
                   if isinstance(b, FlexibleBody)]
        for path, value in moving:
            if value is not None and any(v != 0.0 for v in value):
                raise SceneError(path, f"must be zero with {why}: a static equilibrium is at rest", value)

    def _check_expressions(self) -> None:
        """Every expression finite on its body's [0, length] over the simulated times."""
        s = self.solver
        t_last = max(s.t_end, round(s.t_end / s.dt) * s.dt)  # the last step may end just after t_end
        for name in ("loads", "actuators"):
            for k, item in enumerate(getattr(self, name)):
                length = self.body(item.body).length
                for what in ("force", "torque"):
                    for i, v in enumerate(getattr(item, what)):
                        if isinstance(v, Expr):
                            v.check_finite(f"{name}[{k}].{what}[{i}]", length, t_last)

    def _check_memory(self) -> None:
        limit = memory_limit()
        need = estimate_memory(self)
        if need <= limit:
            return
        flexible = [(k, b) for k, b in enumerate(self.bodies) if isinstance(b, FlexibleBody)]
        k, body = max(flexible, key=lambda kb: kb[1].cells * kb[1].degree)
        # the estimate is linear in the cells of one body: the most it can have on this machine
        rest = _estimate(self, {k: 0})
        per_cell = _estimate(self, {k: 1}) - rest
        most = (limit - rest) // per_cell
        allowed = (f"allowed: cells <= {most} for this body on this machine" if most >= 1
                   else "the other bodies already fill it")
        raise SceneError(f"bodies[{k}].cells", f"the system would need about {_mib(need)} MiB "
                         f"({show(unknown_count(self))} unknowns; dolfmb.scene.estimate_memory), more than this machine's "
                         f"memory of {_mib(limit)} MiB; {allowed}", body.cells)

    def estimate_memory(self) -> int:
        """:func:`estimate_memory` of this scene (bytes)."""
        return estimate_memory(self)

    def _items(self, name: str, classes: tuple[type, ...]) -> list:
        items = getattr(self, name)
        if not isinstance(items, (list, tuple)):
            raise SceneError(name, "must be a list", items)
        allowed = " or ".join(c.__name__ for c in classes)
        for k, item in enumerate(items):
            if not isinstance(item, classes):
                raise SceneError(f"{name}[{k}]", f"must be a {allowed} (got {type(item).__name__})")
        return list(items)

    def body(self, name: str) -> Body:
        """The body called ``name``."""
        for b in self.bodies:
            if b.name == name:
                return b
        raise KeyError(name)


def _recheck(item: Any, path: str) -> None:
    """Run a part's own validation again, its errors prefixed with ``path``."""
    try:
        item.__post_init__()
    except SceneError as exc:
        raise exc.prefixed(path) from None


# ------------------------------------------------------------------ memory
def _field_count(model: Model) -> int:
    return 6 if (model.axial or model.geometric_stiffening) else 5  # as dolfmb.bodies.field_count


def _global_count(scene: Scene) -> int:
    """Global coordinates plus speeds (nq + nw of dolfmb.coupling.build_layout)."""
    def joint(j: Joint) -> int:
        return 4 + 3 if j.kind == "spherical" else 2 * j.dof  # fixed: dof 0

    base = scene.base
    if base.kind == "free":
        n = 7 + 6
    elif base.kind in JOINT_KINDS:
        n = joint(base.joint)
    else:
        n = 0
    n += sum(joint(h) for h in scene.hinges)
    tip = _field_count(scene.model) - (0 if scene.model.torsion else 1)
    return n + sum(2 * tip for b in scene.bodies if isinstance(b, FlexibleBody))


def unknown_count(scene: Scene, cells: dict[int, int] | None = None) -> int:
    """Unknowns of the monolithic system of ``scene`` (fields and rates, global coordinates and speeds);
    ``cells``: other cell counts per body index."""
    cells = cells or {}
    fields_ = _field_count(scene.model)
    return _global_count(scene) + sum(2 * (cells.get(k, b.cells) * b.degree + 1) * fields_
                                      for k, b in enumerate(scene.bodies) if isinstance(b, FlexibleBody))


def _estimate(scene: Scene, cells: dict[int, int] | None = None) -> int:
    cells = cells or {}
    fields_ = _field_count(scene.model)
    n_globals = _global_count(scene)
    unknowns = unknown_count(scene, cells)
    nonzeros = unknowns * n_globals * 2  # dense global rows and columns
    for k, b in enumerate(scene.bodies):
        if isinstance(b, FlexibleBody):  # banded field rows, fq and fw coupled
            nonzeros += 2 * (cells.get(k, b.cells) * b.degree + 1) * fields_ * (2 * b.degree + 1) * fields_ * 2
    return 12 * nonzeros * 3  # 8-byte value + 4-byte column index, x3 for the LU fill-in


def estimate_memory(scene: Scene) -> int:
    """Rough size in bytes of the linear system of ``scene`` (Jacobian and its LU factors).

    unknowns = sum over flexible bodies of 2 (cells degree + 1) fields (the
    field values and their rates; fields = 5, or 6 with model.axial or
    geometric_stiffening) + the global coordinates and speeds; non-zeros =
    per body 2 (cells degree + 1) fields (2 degree + 1) fields 2 + unknowns
    n_globals 2 (dense global rows and columns); bytes = 12 per non-zero x 3
    for the LU fill-in. The libraries' own fixed few hundred MB are not counted.
    Scenes needing more than :func:`memory_limit` are refused.
    """
    return _estimate(scene)


def memory_limit() -> int:
    """This machine's memory in bytes: MemTotal of /proc/meminfo, else 8 GiB."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemTotal:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return 8 * 2**30


def _mib(nbytes: int) -> str:
    """``nbytes`` in MiB, 3 digits (also for integers beyond the float range)."""
    if nbytes < 2**1000:
        return f"{nbytes / 2**20:.3g}"
    k = math.log10(nbytes) - 20 * math.log10(2)
    return f"{10 ** (k - int(k)):.3g}e+{int(k)}"


# ------------------------------------------------------------------ loading
_TOP_KEYS = ("name", "model", "solver", "base", "bodies", "hinges", "loads", "actuators", "sensors")
_JOINT_KEYS = ("axes", "angles", "rates", "rotation", "angular_velocity", "torques", "stiffness",
               "neutral_angles", "damping")
_BASE_KEYS = ("kind", "position", "attitude", "axes", "angles", "rates", "rotation",
              "angular_velocity", "torques", "stiffness", "neutral_angles", "damping", "attitude_axis",
              "attitude_law", "position_laws", "velocity", "force", "torque")


def _table(d: Any, path: str, known: tuple[str, ...] | list[str]) -> dict:
    if not isinstance(d, dict):
        raise SceneError(path, "must be a table", d)
    for key in d:
        if key not in known:
            raise SceneError(join_path(path, str(key)), "unknown key; allowed: " + ", ".join(known))
    return d


def _keys(cls: type) -> tuple[str, ...]:
    return tuple(f.name for f in fields(cls))


def _make(cls: type, d: dict, path: str):
    for f in fields(cls):
        if f.default is MISSING and f.default_factory is MISSING and f.name not in d:
            raise SceneError(join_path(path, f.name), "required key missing")
    try:
        return cls(**d)
    except SceneError as exc:
        raise exc.prefixed(path) from None


def _array(d: dict, key: str) -> list:
    value = d.get(key, [])
    if not isinstance(value, list):
        raise SceneError(key, f"must be an array of tables [[{key}]]", value)
    return value


def _base_from_dict(d: Any, path: str = "base") -> Base:
    _table(d, path, _BASE_KEYS)
    if "kind" not in d:
        raise SceneError(f"{path}.kind", "required key missing; one of " + ", ".join(BASE_KINDS))
    kind = check_choice(d["kind"], f"{path}.kind", BASE_KINDS)
    rest = dict(d)
    if kind in JOINT_KINDS:
        jd = {k: rest.pop(k) for k in _JOINT_KEYS if k in rest}
        rest["joint"] = _make(Joint, {"kind": kind, **jd}, path)
    else:
        for key in _JOINT_KEYS:
            if key == "angular_velocity":
                if key in rest and kind != "free":
                    raise _not_for(f"{path}.{key}", ("spherical", "free"))
            elif key in rest:
                raise _not_for(f"{path}.{key}", JOINT_KINDS)
    return _make(Base, rest, path)


def _body_from_dict(d: Any, path: str) -> Body:
    if not isinstance(d, dict):
        raise SceneError(path, "must be a table", d)
    if "kind" not in d:
        raise SceneError(f"{path}.kind", "required key missing; one of " + ", ".join(BODY_KINDS))
    kind = check_choice(d["kind"], f"{path}.kind", BODY_KINDS)
    cls = FlexibleBody if kind == "flexible" else RigidBody
    _table(d, path, ("name", "kind") + _keys(cls)[1:])
    rest = {k: v for k, v in d.items() if k != "kind"}
    if "joint" in rest:
        rest["joint"] = _make(Joint, _table(rest["joint"], f"{path}.joint", _keys(Joint)), f"{path}.joint")
    return _make(cls, rest, path)


def scene_from_dict(d: dict) -> Scene:
    """Build and validate a :class:`Scene` from a dict with the TOML layout."""
    _check_plain(d, "")
    if isinstance(d, dict) and "gravity" in d:
        raise SceneError("gravity", "unknown key; gravity belongs in [model]: model.gravity = [gx, gy, gz] "
                         "(m/s^2, inertial axes)")
    _table(d, "", _TOP_KEYS)
    if "base" not in d:
        raise SceneError("base", "required table missing")
    if "bodies" not in d:
        raise SceneError("bodies", "required key missing (at least one [[bodies]] table)")
    kwargs: dict[str, Any] = {}
    if "name" in d:
        kwargs["name"] = d["name"]
    for key, cls in (("model", Model), ("solver", Solver)):
        kwargs[key] = _make(cls, _table(d.get(key, {}), key, _keys(cls)), key)
    kwargs["base"] = _base_from_dict(d["base"])
    kwargs["bodies"] = [_body_from_dict(b, f"bodies[{k}]") for k, b in enumerate(_array(d, "bodies"))]
    kwargs["hinges"] = [_make(Joint, _table(h, f"hinges[{k}]", _keys(Joint)), f"hinges[{k}]")
                        for k, h in enumerate(_array(d, "hinges"))]
    kwargs["loads"] = [_make(DistributedLoad, _table(ld, f"loads[{k}]", _keys(DistributedLoad)),
                             f"loads[{k}]") for k, ld in enumerate(_array(d, "loads"))]
    for key, cls in (("actuators", Actuator), ("sensors", Sensor)):
        kwargs[key] = [_make(cls, _table(item, f"{key}[{k}]", _keys(cls)), f"{key}[{k}]")
                       for k, item in enumerate(_array(d, key))]
    return Scene(**kwargs)


def load_scene(path: str | Path) -> Scene:
    """Read and validate a TOML scene file."""
    p = Path(path)
    try:
        with p.open("rb") as fh:
            raw = fh.read()
        data = tomllib.loads(raw.decode())
    except FileNotFoundError:
        raise SceneError(str(p), "file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(str(p), f"TOML syntax error: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SceneError(str(p), f"cannot read file ({exc})") from None
    except RecursionError:
        where = _toml_where(raw.decode(), lambda line, depth: depth > _MAX_NESTING)
        raise SceneError(where or str(p), f"arrays or inline tables nested too deeply to read (more than "
                         f"{_MAX_NESTING} levels{'' if where else ' somewhere in ' + str(p)}); scene values "
                         "nest at most 2 levels (e.g. a 3x3 matrix)") from None
    except ValueError as exc:  # an integer literal of more than 4300 digits (int_max_str_digits)
        where = _toml_where(raw.decode(), lambda line, depth: re.search(r"\d[\d_]{4300,}", line) is not None)
        what = "an integer literal of more than 4300 digits" if "4300" in str(exc) else str(exc)
        raise SceneError(where or str(p), f"cannot read a number ({what}); numbers must be within the float "
                         f"range (magnitude at most {_FLOAT_MAX:.4g})") from None
    return scene_from_dict(data)


_HEADER = re.compile(r"\s*(\[\[?)\s*([A-Za-z0-9_.-]+)\s*\]")
_KEY = re.compile(r"\s*([A-Za-z0-9_.-]+)\s*=")


def _toml_where(text: str, found: Callable[[str, int], bool]) -> str:
    """Best effort, for messages only: the field path (``bodies[1].E``) of the first line where
    ``found(line, bracket depth)`` holds, from the table headers and keys before it ("" if none)."""
    counts: dict[str, int] = {}
    table, key, depth = "", "", 0  # headers' brackets close on their line: depth 0 again after them
    for line in text.splitlines():
        if depth == 0:
            header, assign = _HEADER.match(line), _KEY.match(line)
            if header:
                table, key = header.group(2), ""
                if header.group(1) == "[[":
                    counts[table] = counts.get(table, -1) + 1
                    table = f"{table}[{counts[table]}]"
            elif assign:
                key = assign.group(1)
        quote = ""
        for ch in line:
            if quote:
                quote = "" if ch == quote else quote
            elif ch in "\"'":
                quote = ch
            elif ch == "#":
                break
            elif ch in "[{":
                depth += 1
                if found(line, depth):
                    return join_path(table, key)
            elif ch in "]}":
                depth = max(depth - 1, 0)
        if found(line, depth):
            return join_path(table, key)
    return ""


# ------------------------------------------------------------------ dumping
def _law_dict(law: Any, path: str) -> Any:
    if law is None:
        return None
    if not isinstance(law, TimeLaw):
        raise SceneError(path, "a Python callable cannot be written to a scene dict", law)
    return {"law": law.law, **{k: getattr(law, k) for k in LAW_KEYS[law.law]}}


def _plain(value: Any) -> Any:
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value.text if isinstance(value, Expr) else value


def scene_to_dict(scene: Scene) -> dict:
    """The inverse of :func:`scene_from_dict` (TOML layout, plain lists/dicts).

    ``scene_from_dict(scene_to_dict(s)) == s``.  Callable torques cannot be
    written and raise SceneError; None entries of position_laws stay None
    (TOML cannot hold them).
    """
    def laws(seq, path):
        return [_law_dict(v, f"{path}[{i}]") for i, v in enumerate(seq)]

    def joint(j: Joint, path: str) -> dict:
        d: dict[str, Any] = {"kind": j.kind}
        if j.kind == "fixed":
            return {"kind": "fixed", "rotation": list(j.rotation)}
        if j.kind == "spherical":
            d.update(rotation=list(j.rotation), angular_velocity=list(j.angular_velocity))
        else:
            d.update(axes=_plain(j.axes), angles=list(j.angles), rates=list(j.rates),
                     stiffness=list(j.stiffness), neutral_angles=list(j.neutral_angles))
        d["torques"] = laws(j.torques, f"{path}.torques")
        d["damping"] = list(j.damping)
        return d

    b = scene.base
    base: dict[str, Any] = {"kind": b.kind, "position": list(b.position), "attitude": _plain(b.attitude)}
    if b.joint is not None:
        base.update({k: v for k, v in joint(b.joint, "base").items() if k != "kind"})
    if b.kind == "prescribed":
        base["attitude_axis"] = list(b.attitude_axis)
        if b.attitude_law is not None:
            base["attitude_law"] = _law_dict(b.attitude_law, "base.attitude_law")
        if b.position_laws is not None:
            base["position_laws"] = laws(b.position_laws, "base.position_laws")
    if b.kind == "free":
        base.update(velocity=list(b.velocity), angular_velocity=list(b.angular_velocity),
                    force=laws(b.force, "base.force"), torque=laws(b.torque, "base.torque"))
    # the tree form (joints with the bodies) stays the tree form; parent and mount only where given
    with_bodies = len(scene.bodies) > 1 and all(b.joint is h for b, h in zip(scene.bodies[1:], scene.hinges))
    bodies = []
    for k, body in enumerate(scene.bodies):
        kind = "flexible" if isinstance(body, FlexibleBody) else "rigid"
        d = {"kind": kind, **{f.name: _plain(getattr(body, f.name)) for f in fields(body)
                              if f.name not in ("parent", "mount", "joint")}}
        d.update({name: _plain(getattr(body, name)) for name in ("parent", "mount") if getattr(body, name) is not None})
        if with_bodies and k:
            d["joint"] = joint(body.joint, f"bodies[{k}].joint")
        bodies.append(d)
    return {
        "name": scene.name,
        "model": {f.name: _plain(getattr(scene.model, f.name)) for f in fields(Model)},
        "solver": {f.name: getattr(scene.solver, f.name) for f in fields(Solver)},
        "base": base,
        "bodies": bodies,
        "hinges": [] if with_bodies else [joint(h, f"hinges[{k}]") for k, h in enumerate(scene.hinges)],
        "loads": [{"body": ld.body, "force": _plain(ld.force), "torque": _plain(ld.torque)}
                  for ld in scene.loads],
        "actuators": [{"name": a.name, "body": a.body, "force": _plain(a.force), "torque": _plain(a.torque),
                       "signal": _law_dict(a.signal, f"actuators[{k}].signal")} for k, a in enumerate(scene.actuators)],
        "sensors": [{f.name: getattr(sn, f.name) for f in fields(Sensor)} for sn in scene.sensors],
    }
