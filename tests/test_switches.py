"""The paper's model stays the default: switches that are off add no term.

Two checks, one exact and one numerical.

*Exact* (machine- and version-independent): a switch that is off, or a new
coefficient given explicitly as zero (gravity (0, 0, 0), zero Rayleigh
damping, zero hinge stiffness and damping), must leave the UFL forms of the
system unchanged. The forms' signatures (UFL's canonical hash of the
integrands, independent of coefficient values and of the numbering of
indices) are compared; the same comparison tells a switch that is on from
one that is off, so it can fail.

*Numerical*: ``tests/reference/paper_model_golden.npz`` holds short runs of
five scenes (free chain with spherical and universal hinges under midpoint,
loaded arm with hinge torques and distributed loads, free hub with a rigid
body, stiff chain under generalized-alpha, prescribed spin-up), written by
``tests/reference/make_golden.py`` with the code before geometric
stiffening, axial stretch, gravity and damping existed (commit d584ab0). The
same scenes today must give the same numbers up to round-off. Round-off is
what other machines and library versions change: with numpy 2.5.5, UFL
2026.1.0 and FFCx 0.11.0 the deviations from the golden file, measured
per channel relative to its largest magnitude, were at most 8.3e-11
(``free_chain`` joint rates; 2.8e-12 ``hub``, 4e-14 ``loaded_arm``, 5e-15
``stiff_chain``, 1e-15 ``spin``), the same on the code before this check
changed (d8b298c): they come from the libraries, not from dolfmb. Newton
stops at ``snes_rtol = 1e-10`` of a step's first residual, so runs that
differ by round-off may take other iteration paths and differ by about
that tolerance times the state's scale. The tolerance, ``ROUNDOFF = 1e-9``
of each channel's largest magnitude, sits above both and far below any
physical term: the smallest term a switch adds, a gravity of 1e-3 m/s^2,
moves the largest channel by 5e-5 (``free_chain``) to 4e-3 (``loaded_arm``)
of its scale (measured). The runs start each step's Newton iteration from the
state at the step's start (``solver.predictor = "none"``), as the code of the
golden file did: the predictor's starting point gives the same solution only
to Newton's tolerance (the golden scenes move by up to 3.0e-8 of a channel's
scale with it: ``free_chain`` joint rates; ``stiff_chain`` 1.6e-8,
``loaded_arm`` 4.2e-9), which ``tests/test_predictor.py`` checks against
tight solves.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

import dolfmb  # noqa: F401  (loads the wheel's PETSc before dolfinx)
from dolfmb.scene import FlexibleBody, Joint, Model
from dolfmb.simulate import simulate
from dolfmb.system import System

REFERENCE = Path(__file__).parent / "reference"
sys.path.insert(0, str(REFERENCE))
from make_golden import CHANNELS, golden_scenes  # noqa: E402

GOLDEN = np.load(REFERENCE / "paper_model_golden.npz")


def golden_scenes_as_made() -> dict:
    """The golden scenes with Newton started from the state at each step's start (see above)."""
    scenes = golden_scenes()
    for scene in scenes.values():
        scene.solver = dataclasses.replace(scene.solver, predictor="none")
    return scenes


SCENES = golden_scenes_as_made()
ROUNDOFF = 1e-9  # relative to each channel's largest magnitude: see the module docstring


def explicit_zeros(scene):
    """The scene with every new key written out at its 'off' value."""
    m = scene.model
    scene.model = Model(shear=m.shear, rotatory_inertia=m.rotatory_inertia, torsion=m.torsion,
                        geometric_stiffening=False, axial=False, gravity=(0.0, 0.0, 0.0), tip_frames="paper")
    scene.bodies = [dataclasses.replace(b, mass_damping=0.0, stiffness_damping=0.0) if isinstance(b, FlexibleBody)
                    else b for b in scene.bodies]

    def zero(joint: Joint) -> Joint:
        if joint.kind == "spherical":
            return dataclasses.replace(joint, damping=(0.0,) * 3)
        return dataclasses.replace(joint, stiffness=(0.0,) * joint.dof, damping=(0.0,) * joint.dof)

    scene.hinges = [zero(j) for j in scene.hinges]
    if scene.base.joint is not None:
        scene.base = dataclasses.replace(scene.base, joint=zero(scene.base.joint))
    return scene


def signatures(scene) -> list[str]:
    """UFL signatures of every residual row and every Jacobian block."""
    system = System(scene, conservative=scene.solver.method == "midpoint")
    rows = [form.signature() for form in system.F_ufl]
    blocks = [system.jacobian_block(i, j).signature() for i in range(4) for j in range(4)]
    return rows + blocks


def assert_matches_golden(name: str, result: dict) -> None:
    for key in CHANNELS:
        golden = GOLDEN[f"{name}/{key}"]
        assert result[key].shape == golden.shape, f"{name}: channel {key} has another shape"
        if golden.size == 0:  # e.g. no hinge angles in a clamped scene
            continue
        scale = max(float(np.max(np.abs(golden))), np.finfo(float).tiny)
        deviation = float(np.max(np.abs(result[key] - golden))) / scale
        assert deviation <= ROUNDOFF, f"{name}: channel {key} moved by {deviation:.3e} of its scale"


@pytest.mark.parametrize("name", list(SCENES))
def test_switches_off_reproduce_the_paper_model(name):
    result = simulate(SCENES[name], progress=False)
    assert_matches_golden(name, result)
    assert np.all(result["potential"] == 0.0) and np.all(result["dissipated"] == 0.0)


@pytest.mark.parametrize("name", ["loaded_arm", "hub"])
def test_explicit_zero_coefficients_leave_the_forms_unchanged(name):
    default = signatures(golden_scenes_as_made()[name])
    assert signatures(explicit_zeros(golden_scenes_as_made()[name])) == default
    result = simulate(explicit_zeros(golden_scenes_as_made()[name]), progress=False)
    assert_matches_golden(name, result)


def test_signatures_tell_a_switch_that_is_on():
    """The exact check can fail: a term that is on changes the forms."""
    default = signatures(golden_scenes()["loaded_arm"])
    scene = golden_scenes()["loaded_arm"]
    scene.model = dataclasses.replace(scene.model, gravity=(0.0, 0.0, -1e-3))
    assert signatures(scene) != default
    damped = golden_scenes()["loaded_arm"]
    damped.bodies = [dataclasses.replace(damped.bodies[0], mass_damping=1e-6)] + damped.bodies[1:]
    assert signatures(damped) != default
