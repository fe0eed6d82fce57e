"""ParaView output (issue 12, item 2): ``dolfmb run --vtx OUT.bp`` and ``dolfmb vtx OUT.npz -o OUT.bp``.

The .bp is read back with the adios2 bindings (the ``test`` extra) and compared with the NPZ it was made
from: the geometry of each step is the ``centreline`` row of each point (``vtkOriginalPointIds`` gives the
row), the fields are the channels' rows (``displacement`` = centreline - centreline_rigid), the steps'
times are ``t``, and the cells form one connected polyline per body. Serial and ``mpirun -n 2`` (rank 0
writes from a COMM_SELF mesh: the same file), a failed run (what was recorded is exported) and the
one-line errors. The scene is the two-link arm, 0.04 s (5 records); ~40 s on one core with warm forms.
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np
import pytest

import dolfmb  # noqa: F401
from dolfmb import cli
from tests.test_output_safety import ROOT, assert_one_line_error, dolfmb_run, load

adios2 = pytest.importorskip("adios2")

FIELDS = {"u": "centreline_u", "psi": "centreline_psi", "section_forces": "section_forces",
          "section_moments": "section_moments"}


def read_bp(path: Path) -> dict:
    """Every step of a VTX file: time, geometry, original point ids, connectivity and the fields."""
    steps = []
    with adios2.FileReader(str(path)) as f:
        names = ("geometry", "vtkOriginalPointIds", "connectivity", "step", "displacement", *FIELDS)
        for k in range(f.num_steps()):
            steps.append({name: f.read(name, step_selection=[k, 1]) for name in names})
    return {"steps": steps}


def arm_scene(directory: Path, t_end: float = 0.04) -> Path:
    text = (ROOT / "demos" / "two_link_arm.toml").read_text()
    short, n = re.subn(r"(?m)^t_end\s*=\s*[0-9.eE+-]+", f"t_end = {t_end}", text)
    assert n == 1
    path = directory / "arm.toml"
    path.write_text(short)
    return path


def assert_matches(bp: dict, r: dict) -> None:
    """The VTX steps hold the NPZ's records (two of them checked in full, the times all)."""
    steps, t = bp["steps"], r["t"]
    assert len(steps) == t.size
    assert np.array_equal(np.array([float(s["step"][0]) for s in steps]), t)
    scale = np.abs(r["centreline"]).max()
    for k in (1, t.size - 1):
        s = steps[k]
        rows = s["vtkOriginalPointIds"].ravel()
        assert sorted(rows) == list(range(r["centreline"].shape[1]))  # every row once
        assert np.abs(s["geometry"] - r["centreline"][k][rows]).max() <= 1e-15 * scale
        for name, channel in FIELDS.items():
            expected = r[channel][k][rows]
            assert np.abs(s[name] - expected).max() <= 1e-15 * max(np.abs(expected).max(), 1e-300), name
        displacement = (r["centreline"] - r["centreline_rigid"])[k][rows]
        assert np.abs(s["displacement"] - displacement).max() <= 1e-15 * scale
        assert np.abs(displacement).max() > 1e-4  # the arm bends: the fields are not trivially zero
    # the cells: (2, a, b) intervals joining consecutive rows of one body, n_pts - n_bodies of them
    body = r["centreline_body"]
    cells = steps[-1]["connectivity"].reshape(-1, 3)
    rows = steps[-1]["vtkOriginalPointIds"].ravel()
    assert np.all(cells[:, 0] == 2)
    pairs = {tuple(sorted(p)) for p in rows[cells[:, 1:]]}
    assert pairs == {(i, i + 1) for i in range(body.size - 1) if body[i] == body[i + 1]}


@pytest.fixture(scope="module")
def serial_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("vtx")
    proc, _ = dolfmb_run(arm_scene(out), "-o", out / "arm.npz", "--vtx", out / "arm.bp", timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert f"wrote {out / 'arm.bp'}" in proc.stdout
    return out


def test_run_vtx_holds_the_results(serial_run):
    r = load(serial_run / "arm.npz")
    assert r["t"].size == 5
    assert_matches(read_bp(serial_run / "arm.bp"), r)


def test_vtx_command_converts_a_results_file(serial_run, capsys):
    target = serial_run / "again.bp"
    assert cli.main(["vtx", str(serial_run / "arm.npz"), "-o", str(target)]) == 0
    assert f"wrote {target}" in capsys.readouterr().out
    first, again = read_bp(serial_run / "arm.bp"), read_bp(target)
    for a, b in zip(first["steps"], again["steps"], strict=True):
        for name in a:
            assert np.array_equal(a[name], b[name]), name
    # an earlier VTX output is replaced, and no temporary directory is left
    assert cli.main(["vtx", str(serial_run / "arm.npz"), "-o", str(target)]) == 0
    assert not list(serial_run.glob("*.part"))


@pytest.mark.mpi
def test_run_vtx_under_mpirun(serial_run, tmp_path):
    proc, _ = dolfmb_run(serial_run / "arm.toml", "-o", tmp_path / "arm.npz", "--vtx", tmp_path / "arm.bp",
                         mpi=2, timeout=300)
    assert proc.returncode == 0, proc.stderr
    r, serial = load(tmp_path / "arm.npz"), load(serial_run / "arm.npz")
    assert_matches(read_bp(tmp_path / "arm.bp"), r)
    # the parallel run's channels are the serial run's to round-off (a distributed LU)
    for key in ("centreline", "centreline_u", "centreline_psi", "centreline_rigid", "section_moments"):
        assert np.abs(r[key] - serial[key]).max() <= 1e-9 * np.abs(serial[key]).max(), key


def test_a_failed_run_exports_what_it_recorded(tmp_path, monkeypatch, capsys):
    from dolfmb.integrate import Integrator, SolverError

    step = Integrator.step
    calls = []

    def failing(self):
        calls.append(1)
        if len(calls) == 12:  # after the records at 0, 10 and 20 ms
            raise SolverError("step at t = 0.024 s failed: Newton did not converge (test)")
        return step(self)

    monkeypatch.setattr(Integrator, "step", failing)
    code = cli.main(["run", str(arm_scene(tmp_path)), "-o", str(tmp_path / "arm.npz"), "--vtx",
                     str(tmp_path / "arm.bp"), "--no-progress"])
    err = capsys.readouterr().err
    assert code == cli.EXIT_SOLVER
    assert_one_line_error(err, "Newton did not converge", f"{tmp_path / 'arm.npz'} and {tmp_path / 'arm.bp'}")
    r = load(tmp_path / "arm.npz")
    assert not r["complete"] and np.allclose(r["t"], [0.0, 0.01, 0.02], rtol=0, atol=1e-12)
    assert_matches(read_bp(tmp_path / "arm.bp"), r)


def test_bad_outputs_and_inputs_are_one_line_errors(serial_run, tmp_path, capsys):
    npz = serial_run / "arm.npz"
    (tmp_path / "notes.txt").write_text("x")
    (tmp_path / "mine.bp").mkdir()
    marker = tmp_path / "marker.npz"
    shutil.copy(npz, tmp_path / "copy.npz")
    np.savez(marker, format=np.array("dolfmb-results"), complete=np.array(False), scene_sha256=np.array(""))
    cases = [
        (["vtx", str(npz), "-o", str(tmp_path / "arm.vtk")], ("arm.vtk", "ends in .bp")),
        (["vtx", str(npz), "-o", str(tmp_path / "mine.bp")], ("mine.bp", "not an ADIOS2 output", "not replaced")),
        (["vtx", str(npz), "-o", str(tmp_path / "notes.txt" / "a.bp")], ("notes.txt", "not a writable directory")),
        (["vtx", str(tmp_path / "notes.txt"), "-o", str(tmp_path / "a.bp")], ("notes.txt", "not a dolfmb results")),
        (["vtx", str(tmp_path / "gone.npz"), "-o", str(tmp_path / "a.bp")], ("gone.npz", "no such results file")),
        (["vtx", str(marker), "-o", str(tmp_path / "a.bp")], ("marker.npz", "holds no records")),
        (["run", str(serial_run / "arm.toml"), "-o", str(tmp_path / "b.npz"), "--vtx", str(tmp_path / "b.vtu")],
         ("--vtx", "b.vtu", "ends in .bp")),
    ]
    for argv, needles in cases:
        assert cli.main(argv) == cli.EXIT_SCENE, argv
        assert_one_line_error(capsys.readouterr().err, *needles)
    assert not (tmp_path / "b.npz").exists()  # refused before the run
    assert list((tmp_path / "mine.bp").iterdir()) == []
    assert not (tmp_path / "a.bp").exists()
