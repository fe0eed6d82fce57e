"""The paper's model stays the default: new switches off change nothing, bit for bit.

``tests/reference/paper_model_golden.npz`` holds short runs of five scenes
(free chain with spherical and universal hinges under midpoint, loaded arm
with hinge torques and distributed loads, free hub with a rigid body, stiff
chain under generalized-alpha, prescribed spin-up), written by
``tests/reference/make_golden.py`` with the code before geometric stiffening,
axial stretch, gravity and damping existed (commit d584ab0). The same scenes
today, with every new switch at its default, must give identical numbers:
``np.array_equal``, not a tolerance. The same holds when the new keys are
given explicitly with zero values (gravity (0, 0, 0), zero damping and
hinge stiffness): a zero coefficient adds no term to the forms.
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

REFERENCE = Path(__file__).parent / "reference"
sys.path.insert(0, str(REFERENCE))
from make_golden import CHANNELS, golden_scenes  # noqa: E402

GOLDEN = np.load(REFERENCE / "paper_model_golden.npz")
SCENES = golden_scenes()


def explicit_zeros(scene):
    """The scene with every new key written out at its 'off' value."""
    m = scene.model
    scene.model = Model(shear=m.shear, rotatory_inertia=m.rotatory_inertia, torsion=m.torsion,
                        geometric_stiffening=False, axial=False, gravity=(0.0, 0.0, 0.0))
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


@pytest.mark.parametrize("name", list(SCENES))
def test_switches_off_reproduce_the_paper_model_bit_for_bit(name):
    result = simulate(SCENES[name], progress=False)
    for key in CHANNELS:
        assert np.array_equal(result[key], GOLDEN[f"{name}/{key}"]), f"{name}: channel {key} changed"
    assert np.all(result["potential"] == 0.0) and np.all(result["dissipated"] == 0.0)


@pytest.mark.parametrize("name", ["loaded_arm", "hub"])
def test_explicit_zero_coefficients_add_no_terms(name):
    result = simulate(explicit_zeros(golden_scenes()[name]), progress=False)
    for key in CHANNELS:
        assert np.array_equal(result[key], GOLDEN[f"{name}/{key}"]), f"{name}: channel {key} changed"
