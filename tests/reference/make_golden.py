"""Write ``paper_model_golden.npz``: the paper's model before issue 3's switches.

Run once on the commit that precedes the new physics (geometric stiffening,
axial stretch, gravity, damping)::

    python tests/reference/make_golden.py

``tests/test_switches.py`` checks that every new switch, when off, leaves
these results unchanged bit for bit: the paper's model stays the default.
The file was written by commit d584ab0 on the CI machine kind (DOLFINx 0.11
wheel); regenerate it only when a change of the paper's model is intended.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import dolfmb  # noqa: E402,F401  (loads dolfinx_solver first)
from dolfmb.simulate import simulate  # noqa: E402

CHANNELS = ("tip_u", "tip_psi", "joint_angles", "joint_rates", "base_position", "kinetic", "strain", "work",
            "angular_momentum")


def golden_scenes() -> dict:
    """Short runs of the shared scenes: every base kind but clamped, both methods, all loads."""
    import scenes
    from dolfmb.laws import TimeLaw
    from dolfmb.scene import Base, Scene, Solver

    spin = Scene(name="spin", solver=Solver(t_end=0.1, dt=0.01),
                 base=Base(kind="prescribed", attitude_law=TimeLaw(law="spinup", rate=3.0, ramp_time=0.5)),
                 bodies=[scenes.aluminium_bar("beam", 1.0, 3, 5e8, degree=3)])
    out = {
        "free_chain": scenes.free_chain(dt=2e-3, t_end=0.02),
        "loaded_arm": scenes.loaded_arm(dt=2e-3, t_end=0.02),
        "hub": scenes.hub_with_appendage(dt=5e-3, t_end=0.05),
        "stiff_chain": scenes.stiff_chain(dt=5e-3, t_end=0.05),
        "spin": spin,
    }
    for scene in out.values():  # the paper's model, its tip frames too (exact ones are the default)
        scene.model.tip_frames = "paper"
        scene.solver.newton_tol = 0.0  # and the golden file's Newton: PETSc's tests only (no scaled update test)
    return out


def main() -> None:
    out = {}
    for name, scene in golden_scenes().items():
        result = simulate(scene, progress=False)
        for key in CHANNELS:
            out[f"{name}/{key}"] = result[key]
    path = Path(__file__).with_name("paper_model_golden.npz")
    np.savez(path, **out)
    print(f"wrote {path} ({len(out)} arrays)")


if __name__ == "__main__":
    main()
