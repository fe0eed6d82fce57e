"""`dolfmb info`'s cost estimate and the progress line (issue 12, item 5)."""

from __future__ import annotations

import re

import pytest

import dolfmb  # noqa: F401  (loads the wheel's PETSc before dolfinx)
from dolfmb import cli, estimate
from dolfmb.simulate import Progress

# the model of dolfmb.estimate (README, "Progress and cost estimates"): per system, step and record
# = a N^q + b n / 1000 with these (a, q, b), the midpoint rule's step that times its factor, fitted by
# benchmarks/estimate_fit.py
STEP_MODEL = {"whole-chain": (0.000366, 1.26, 0.000298), "body-local": (0.00104, 1.32, 0.00162)}
MIDPOINT_FACTOR = {"whole-chain": 0.95, "body-local": 1.27}
RECORD_MODEL = {"whole-chain": (0.000334, 0.205, 6.29e-05), "body-local": (0.000669, 0.375, 9.98e-05)}

BAR = """\
[[bodies]]
kind = "flexible"
name = "{name}"
length = 1.0
cells = {cells}
degree = 2
rho = 2700.0
E = 7e10
G = 2.7e10
A = 1e-4
Iy = 1e-9
Iz = 1e-9
"""
HINGE = '[[hinges]]\nkind = "revolute"\naxes = [[0, 1, 0]]\n'


def scene_file(tmp_path, n_bodies: int, cells: int, tip_frames: str = "exact", method: str = "alpha"):
    text = (f'[model]\ntip_frames = "{tip_frames}"\n[solver]\nt_end = 2.0\ndt = 1e-3\noutput_every = 10\n'
            f'method = "{method}"\n'
            '[base]\nkind = "revolute"\naxes = [[0, 0, 1]]\n')
    text += "".join(BAR.format(name=f"l{k}", cells=cells) + (HINGE if k < n_bodies - 1 else "")
                    for k in range(n_bodies))
    path = tmp_path / f"chain{n_bodies}.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("n_bodies, cells, tip_frames, method, system, beyond", [
    (1, 20, "exact", "alpha", "whole-chain", None),   # nothing rides on a flexible tip: the whole-chain system
    (2, 10, "paper", "alpha", "whole-chain", None),
    (2, 10, "paper", "midpoint", "whole-chain", None),
    (3, 4, "paper", "alpha", "whole-chain", "3 bodies > 2"),  # below 4 bodies, beyond the fitted whole-chain runs
    (2, 10, "exact", "alpha", "body-local", None),    # exact tip frames of a carrying body: body-local
    (2, 10, "exact", "midpoint", "body-local", None),
    (5, 4, "paper", "alpha", "body-local", None),     # 4 bodies or more
    (4, 40, "exact", "alpha", "body-local", None),    # the unknowns' part: about half the step here
    (40, 2, "exact", "alpha", "body-local", "40 bodies > 30"),
    (1, 700, "exact", "alpha", "whole-chain", "{unknowns} unknowns > 6422"),
])
def test_info_prints_the_model_estimate(tmp_path, capsys, n_bodies, cells, tip_frames, method, system, beyond):
    assert cli.main(["info", str(scene_file(tmp_path, n_bodies, cells, tip_frames, method))]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("cost: "))
    # unknowns counted independently: 5 fields, values and rates at the 2 cells + 1 nodes of each body,
    # the base and hinge angles and rates, and the 5 tip values and rates of each body
    unknowns = n_bodies * (2 * (2 * cells + 1) * 5 + 10) + 2 * n_bodies
    def model(constants):
        a, q, b = constants
        return a * n_bodies**q + b * unknowns / 1000

    step = model(STEP_MODEL[system]) * (MIDPOINT_FACTOR[system] if method == "midpoint" else 1.0)
    record = model(RECORD_MODEL[system])
    match = re.match(rf"cost: (\d+) unknowns in the linear system; estimated (\S+) ms per step and (\S+) ms per "
                     rf"record \({system} system, {n_bodies} bod(y|ies);.* x 2000 steps and 201 records = ~(\S+) "
                     rf"(s|min) of stepping, plus the build$", line)
    assert match, line
    if beyond:
        assert "extrapolated beyond the fitted runs: " + beyond.format(unknowns=unknowns) in line, line
    else:
        assert "extrapolated" not in line, line
    assert int(match[1]) == unknowns
    assert float(match[2]) == pytest.approx(1e3 * step, rel=5e-3)  # printed to 3 digits
    assert float(match[3]) == pytest.approx(1e3 * record, rel=5e-2)  # 2 digits
    stepping = (2000 * step + 201 * record) / (60 if match[6] == "min" else 1)
    assert float(match[5]) == pytest.approx(stepping, rel=5e-2)  # 2 digits


@pytest.mark.parametrize("steps, output_every", [(7, 3), (6, 3), (5, 1), (4, 9)])
def test_record_count_is_what_a_run_records(steps, output_every):
    """The estimate's count of records (t = 0, every output_every steps, the last step) against the
    channels a run of one short bar returns."""
    from dolfmb.scene import Base, FlexibleBody, Joint, Scene, Solver
    from dolfmb.simulate import simulate

    body = FlexibleBody(name="bar", length=1.0, cells=2, degree=1, rho=2700.0, E=7e10, G=2.7e10, A=1e-4, Iy=1e-9, Iz=1e-9)
    scene = Scene(name="bar", solver=Solver(t_end=steps * 1e-3, dt=1e-3, output_every=output_every),
                  base=Base(kind="revolute", joint=Joint(kind="revolute", axes=((0, 0, 1),))), bodies=[body])
    results = simulate(scene, progress=False)
    assert estimate.record_count(steps, output_every) == results["t"].size


def test_progress_line_and_quiet_in_logs(capsys):
    bar = Progress(1000, "always", delay=0.0, dt=1e-3, done0=100)
    line = bar.line(400, 2.0, "note")  # 300 steps of this run in 2 s: 150 steps/s, 600 left
    assert re.fullmatch(r"\[#{12} {18}\]  40\.0%  400/1000 steps  t = 0\.4/1 s  150 steps/s  note  eta +4\.0 s",
                        line), line
    quiet = Progress(10, True, delay=0.0)  # stderr is captured here, not a terminal
    quiet.update(5)
    quiet.close()
    assert not quiet.enabled and capsys.readouterr().err == ""
    bar.update(400)
    bar.close()
    err = capsys.readouterr().err
    assert err.startswith("\r[") and "400/1000 steps" in err and err.endswith("\n")
