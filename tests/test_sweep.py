"""Parameter sweeps (issue 12, item 4): `dolfmb sweep`, serial and under mpirun, and its bad input."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import dolfmb  # noqa: F401  (loads the wheel's PETSc before dolfinx)
from dolfmb import cli

#: one bar (2 cells P2) on a revolute base driven by a constant torque, 8 steps: E and TORQUE filled in
BAR = """\
name = "bar"
[solver]
t_end = 0.04
dt = 0.005
[base]
kind = "revolute"
axes = [[0, 0, 1]]
torques = [{torque!r}]
[[bodies]]
kind = "flexible"
name = "a"
length = 1.0
cells = 2
degree = 2
rho = 2700.0
E = {E!r}
G = 2.7e10
A = 1e-4
Iy = 1e-9
Iz = 1e-9
"""
GRID = """\
scene = "bar.toml"
[grid]
"bodies[0].E" = [5e10, 7e10]
"base.joint.torques[0]" = {start = 0.1, stop = 1.0, count = 2, spacing = "log"}
"""
#: the grid's cases in order (the last field varies fastest)
CASES = [(5e10, 0.1), (5e10, 1.0), (7e10, 0.1), (7e10, 1.0)]
TIMING = ("wall_s",)  # the only columns that differ between identical runs


def write(folder: Path, sweep: str, **bar) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "bar.toml").write_text(BAR.format(**{"E": 7e10, "torque": 0.5, **bar}))
    (folder / "sweep.toml").write_text(sweep)
    return folder / "sweep.toml"


def summary(outdir: Path) -> dict[str, np.ndarray]:
    with np.load(outdir / "summary.npz") as data:
        return {key: data[key] for key in data.files}


def channels(path: Path) -> dict[str, np.ndarray]:
    """A results NPZ without what differs between two runs of one scene (timings, the scene's hash)."""
    with np.load(path) as data:
        return {key: data[key] for key in data.files
                if not key.startswith("cost_") and key not in ("scene_sha256",) and not key.endswith("_seconds")}


def mpirun() -> str:
    path = Path(sys.executable).with_name("mpirun")
    if not path.exists():
        pytest.skip("no mpirun next to the Python interpreter (the MPICH wheel provides one)")
    return str(path)


def sweep_cli(*args) -> subprocess.CompletedProcess:
    return subprocess.run([mpirun(), "-n", "2", sys.executable, "-m", "dolfmb", "sweep", *map(str, args)],
                          capture_output=True, text=True, timeout=300,
                          env=dict(os.environ, OPENBLAS_NUM_THREADS="1"))


def test_grid_on_two_ranks_equals_serial_and_each_case_a_direct_run(tmp_path, capsys):
    sweep = write(tmp_path, GRID)
    assert cli.main(["sweep", str(sweep), "-o", str(tmp_path / "serial")]) == 0
    assert "4 cases, 4 ok, 0 failed" in capsys.readouterr().out
    serial = summary(tmp_path / "serial")
    np.testing.assert_array_equal(serial["case"], np.arange(4))
    np.testing.assert_array_equal(np.c_[serial["bodies[0].E"], serial["base.joint.torques[0]"]], CASES)
    assert list(serial["status"]) == ["ok"] * 4
    for k, (E, torque) in enumerate(CASES):  # a direct run of the scene with the case's values written in
        direct = tmp_path / f"direct{k}"
        direct.mkdir()
        (direct / "bar.toml").write_text(BAR.format(E=E, torque=torque))
        assert cli.main(["run", str(direct / "bar.toml"), "-o", str(direct / "out.npz"), "--no-progress"]) == 0
        case, expected = channels(tmp_path / "serial" / f"case_{k:04d}.npz"), channels(direct / "out.npz")
        assert case.keys() == expected.keys()
        for key in expected:
            np.testing.assert_array_equal(case[key], expected[key], err_msg=key)  # the same serial solve
        with np.load(direct / "out.npz") as run:  # the summary's columns, from the direct run
            tip = np.linalg.norm(run["tip_u"][:, 0], axis=-1).max()
            root = np.linalg.norm(run["section_moments"][:, 0, 1:], axis=-1).max()  # body 0: its first point
            assert serial["peak_tip_deflection.a"][k] == tip
            assert serial["peak_root_moment.a"][k] == root
            assert serial["final.joint1.theta1"][k] == run["joint_angles"][-1, 0]
            assert serial["energy_residual"][k] == run["quality_energy_residual"]
            assert serial["newton_iterations"][k] == run["cost_newton_iterations"]
    # stiffer bar, smaller deflection; torque 10x, deflection ~10x (a linear response at small angles)
    tips = serial["peak_tip_deflection.a"]
    assert tips[2] < tips[0] and 9 < tips[1] / tips[0] < 11

    done = sweep_cli(sweep, "-o", tmp_path / "mpi")  # one case per rank at a time
    assert done.returncode == 0, done.stderr
    assert "\r" not in done.stderr  # no progress line into a log
    grouped = sweep_cli(sweep, "-o", tmp_path / "grouped", "--ranks-per-case", "2")  # each case on both ranks
    assert grouped.returncode == 0, grouped.stderr
    for name, rtol in (("mpi", 0.0), ("grouped", 1e-9)):  # the same serial solves; a parallel LU: round-off
        other = summary(tmp_path / name)
        assert list(other["columns"]) == list(serial["columns"])
        for key in serial["outputs"]:
            if key not in TIMING and not (name == "grouped" and key == "newton_iterations"):
                np.testing.assert_allclose(other[key], serial[key], rtol=rtol, atol=1e-14 if rtol else 0,
                                           err_msg=f"{name}: {key}")
    for k in range(4):
        case = channels(tmp_path / "mpi" / f"case_{k:04d}.npz")
        for key, value in channels(tmp_path / "serial" / f"case_{k:04d}.npz").items():
            np.testing.assert_array_equal(case[key], value, err_msg=key)


def test_a_failing_case_is_recorded_and_the_others_finish(tmp_path, capsys):
    """The middle case's torque law is NaN from t = 1.8 s on (frequency * t overflows): a SolverError."""
    sweep = write(tmp_path, """\
scene = "bar.toml"
outputs = ["peak_tip_deflection", "final_joint_angles"]
[[cases]]
"base.torques[0]" = 0.2
"solver.t_end" = 2.0
"solver.dt" = 0.5
[[cases]]
"base.torques[0]" = {law = "sinusoid", amplitude = 1.0, frequency = 1e308}
"solver.t_end" = 2.0
"solver.dt" = 0.5
[[cases]]
"solver.dt" = 0.01
""")
    out = tmp_path / "out"
    assert cli.main(["sweep", str(sweep), "-o", str(out)]) == cli.EXIT_FAILURE
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("dolfmb: error: 1 of 3 cases failed") and "case 1: hinge torque" in err, err
    s = summary(out)
    assert list(s["status"]) == ["ok", "failed", "ok"]
    assert s["message"][1].startswith("hinge torque joint1.torque1 (base.torques[0]) is nan at t = 2 s")
    assert list(s["solver.dt"]) == [0.5, 0.5, 0.01] and list(s["solver.t_end"]) == [2.0, 2.0, 0.04]
    assert np.isnan(s["peak_tip_deflection.a"][1]) and np.all(np.isfinite(s["peak_tip_deflection.a"][[0, 2]]))
    assert list(s["outputs"]) == ["peak_tip_deflection.a", "final.joint1.theta1"]
    for k, complete in enumerate((True, False, True)):
        with np.load(out / f"case_{k:04d}.npz") as data:
            assert bool(data["complete"]) is complete
    with np.load(out / "case_0002.npz") as data:  # the last case ran to its end after the failure
        assert data["t"][-1] == pytest.approx(0.04) and data["t"].size == 5
    with open(out / "summary.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["case", "base.torques[0]", "solver.t_end", "solver.dt", "status", "message",
                       "peak_tip_deflection.a", "final.joint1.theta1"]
    assert [r[4] for r in rows[1:]] == ["ok", "failed", "ok"] and rows[2][5] == s["message"][1]
    assert rows[2][1] == '{"law": "sinusoid", "amplitude": 1.0, "frequency": 1e+308}' and rows[2][6] == "nan"
    assert float(rows[1][6]) == s["peak_tip_deflection.a"][0]  # floats written to round-trip


def test_static_cantilever_columns_against_closed_form(tmp_path, capsys):
    """A clamped Timoshenko cantilever under a uniform load q (one P4 cell holds the exact quartic
    solution): tip deflection q L^4 / (8 E I) + q L^2 / (2 k G A), root moment q L^2 / 2."""
    L, E, G, A, I, k = 1.0, 7e10, 2.7e10, 1e-4, 1e-9, 5 / 6
    (tmp_path / "beam.toml").write_text(f"""\
name = "cantilever"
[solver]
kind = "static"
[base]
kind = "clamped"
[[bodies]]
kind = "flexible"
name = "beam"
length = {L}
cells = 1
degree = 4
rho = 2700.0
E = {E}
G = {G}
A = {A}
Iy = {I}
Iz = {I}
[[loads]]
body = "beam"
force = [0.0, 1.0, 0.0]
torque = [0.0, 0.0, 0.0]
""")
    (tmp_path / "sweep.toml").write_text('scene = "beam.toml"\noutputs = ["peak_tip_deflection", "peak_root_moment"]'
                                         '\n[grid]\n"loads[0].force[1]" = [0.5, 2.0]\n')
    assert cli.main(["sweep", str(tmp_path / "sweep.toml"), "-o", str(tmp_path / "out")]) == 0
    s = summary(tmp_path / "out")
    q = np.array([0.5, 2.0])
    np.testing.assert_allclose(s["peak_tip_deflection.beam"], q * L**4 / (8 * E * I) + q * L**2 / (2 * k * G * A),
                               rtol=1e-9)
    np.testing.assert_allclose(s["peak_root_moment.beam"], q * L**2 / 2, rtol=1e-9)


def test_rerun_into_the_folder_refused_resumed_or_forced(tmp_path, capsys):
    sweep = write(tmp_path, '''scene = "bar.toml"\noutputs = ["peak_tip_deflection"]\n[grid]\n"bodies[0].E" = [5e10, 7e10]\n''')
    out = tmp_path / "out"
    assert cli.main(["sweep", str(sweep), "-o", str(out), "--no-progress"]) == 0
    first = summary(out)
    stamp = (out / "case_0000.npz").stat().st_mtime_ns
    capsys.readouterr()
    assert cli.main(["sweep", str(sweep), "-o", str(out)]) == cli.EXIT_SCENE
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "holds the files of a sweep" in err and "--resume" in err and "--force" in err
    (out / "case_0001.npz").unlink()  # as if the sweep had been killed before its last case
    assert cli.main(["sweep", str(sweep), "-o", str(out), "--resume"]) == 0
    assert (out / "case_0000.npz").stat().st_mtime_ns == stamp  # complete: not run again
    resumed = summary(out)
    np.testing.assert_array_equal(resumed["peak_tip_deflection.a"], first["peak_tip_deflection.a"])
    other = write(tmp_path / "other", sweep.read_text().replace("7e10", "8e10"))
    assert cli.main(["sweep", str(other), "-o", str(out), "--resume"]) == cli.EXIT_SCENE
    assert "holds another sweep" in capsys.readouterr().err
    assert cli.main(["sweep", str(other), "-o", str(out), "--force"]) == 0
    assert list(summary(out)["bodies[0].E"]) == [5e10, 8e10]
    assert (out / "case_0000.npz").stat().st_mtime_ns != stamp


GOOD = '"bodies[0].E" = [5e10]'


@pytest.mark.parametrize("body, expected", [
    ('"bodies[0].EE" = [1.0]', "sweep field 'bodies[0].EE': no such field in the scene; bodies[0] has: kind, name"),
    ('"bodies[1].E" = [1.0]', "sweep field 'bodies[1].E': bodies has 1 entries (indices 0 to 0)"),
    ('"solver.dt.x" = [1.0]', "sweep field 'solver.dt.x': solver.dt is not a table"),
    ('"bodies[0]..E" = [1.0]', "sweep field 'bodies[0]..E': not a field path"),
    ('"bodies[0].E" = ["stiff", 5e10]', "case 0 (bodies[0].E = \"stiff\"): bodies[0].E = 'stiff': must be a number"),
    ('"bodies[0].E" = [5e10, -1.0]', "case 1 (bodies[0].E = -1.0): bodies[0].E = -1.0: must be a number > 0"),
    ('"bodies[0].cells" = [2, 2.5]', "case 1 (bodies[0].cells = 2.5): bodies[0].cells = 2.5: must be an integer"),
    ('"bodies[0].E" = []', 'grid."bodies[0].E": an empty list of values'),
    ('"bodies[0].E" = 5e10', 'grid."bodies[0].E" = 50000000000.0: must be a list of values'),
    ('"bodies[0].cells" = {start = 2, stop = 5, count = 3}', 'grid."bodies[0].cells": the field is an integer'),
    ('"bodies[0].E" = {start = -1, stop = 5, count = 3, spacing = "log"}', 'grid."bodies[0].E": spacing = log needs start > 0 and stop > 0 (got -1, 5)'),
    ('"bodies[0].E" = {start = 1, stop = 5}', 'grid."bodies[0].E".count: required key of a range missing'),
])
def test_bad_grids_are_one_line_errors_before_any_case(tmp_path, capsys, body, expected):
    sweep = write(tmp_path, f'scene = "bar.toml"\n[grid]\n{body}\n')
    assert cli.main(["sweep", str(sweep), "-o", str(tmp_path / "out")]) == cli.EXIT_SCENE
    err = capsys.readouterr().err
    assert err.startswith(f"dolfmb: error: {expected}") and err.count("\n") == 1, err
    assert not (tmp_path / "out").exists()  # nothing ran, nothing was written


@pytest.mark.parametrize("text, expected", [
    (f'[grid]\n{GOOD}\n', "scene: required"),
    (f'scene = "nope.toml"\n[grid]\n{GOOD}\n', "scene: "),
    (f'scene = "bar.toml"\nsolver = 1\n[grid]\n{GOOD}\n', "solver: unknown key of a sweep file"),
    ('scene = "bar.toml"\n', "a sweep file has either a [grid] table or [[cases]] tables"),
    (f'scene = "bar.toml"\n[grid]\n{GOOD}\n[[cases]]\n{GOOD}\n', "a sweep file has either"),
    (f'scene = "bar.toml"\noutputs = ["tip"]\n[grid]\n{GOOD}\n', 'outputs: "tip" is not an output; allowed: '),
])
def test_bad_sweep_files(tmp_path, capsys, text, expected):
    sweep = write(tmp_path, text)
    assert cli.main(["sweep", str(sweep), "-o", str(tmp_path / "out")]) == cli.EXIT_SCENE
    err = capsys.readouterr().err
    assert err.startswith(f"dolfmb: error: {expected}") and err.count("\n") == 1, err


def test_an_output_folder_that_cannot_be_written(tmp_path, capsys):
    sweep = write(tmp_path, f'scene = "bar.toml"\n[grid]\n{GOOD}\n')
    (tmp_path / "file").write_text("x")
    for out, expected in ((tmp_path / "file", "exists and is not a directory"),
                          (tmp_path / "file" / "out", "cannot create or read the folder")):
        assert cli.main(["sweep", str(sweep), "-o", str(out)]) == cli.EXIT_SCENE
        err = capsys.readouterr().err
        assert err.startswith(f"dolfmb: error: -o {out}: {expected}") and err.count("\n") == 1, err
    assert (tmp_path / "file").read_text() == "x"


def test_peak_joint_torque_column_is_the_held_load_moment(tmp_path, capsys):
    """A cantilever on a sprung revolute base under a uniform load q (static): the spring holds the root
    moment, peak_joint_torque = q L^2 / 2 (the joint loads' balance: round-off); without
    solver.joint_loads the output is refused before any case runs."""
    L = 1.0
    scene = f"""\
name = "sprung beam"
[solver]
kind = "static"
joint_loads = true
[base]
kind = "revolute"
stiffness = [50.0]
[[bodies]]
kind = "flexible"
name = "beam"
length = {L}
cells = 2
degree = 2
rho = 2700.0
E = 7e10
G = 2.7e10
A = 1e-4
Iy = 1e-9
Iz = 1e-9
[[loads]]
body = "beam"
force = [0.0, 1.0, 0.0]
torque = [0.0, 0.0, 0.0]
"""
    (tmp_path / "beam.toml").write_text(scene)
    (tmp_path / "sweep.toml").write_text('scene = "beam.toml"\noutputs = ["peak_joint_torque"]'
                                         '\n[grid]\n"loads[0].force[1]" = [0.5, 2.0]\n')
    assert cli.main(["sweep", str(tmp_path / "sweep.toml"), "-o", str(tmp_path / "out")]) == 0
    s = summary(tmp_path / "out")
    (column,) = [key for key in s if key.startswith("peak_joint_torque.")]
    np.testing.assert_allclose(s[column], np.array([0.5, 2.0]) * L**2 / 2, rtol=1e-10)
    (tmp_path / "beam.toml").write_text(scene.replace("joint_loads = true\n", ""))
    capsys.readouterr()
    assert cli.main(["sweep", str(tmp_path / "sweep.toml"), "-o", str(tmp_path / "out2")]) == cli.EXIT_SCENE
    err = capsys.readouterr().err
    assert "outputs: peak_joint_torque needs solver.joint_loads = true (case 0 has false)" in err and \
        len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out2").exists()
