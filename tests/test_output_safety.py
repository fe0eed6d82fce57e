"""The results file of ``dolfmb run`` (issue 9): MPI errors end every rank, a killed run never leaves
a previous run's results, output-path errors are one line, and ``-o`` replaces only dolfmb's own files.

One flexible bar of 2 cells on a driven hinge (the forms of tests/test_cost_records.py's scene, so the
JIT cache is shared); runs are subprocesses where a process must end (mpirun, kill -9), else in-process
``cli.main``.
"""

from __future__ import annotations

import errno
import hashlib
import os
import random
import shutil
import signal
import stat
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

import dolfmb.simulate as simulate_module
from dolfmb import cli, results, viz
from dolfmb.scene import load_scene
from tests.scenes import SMALL_BAR_TOML

ROOT = Path(__file__).resolve().parents[1]
MPIRUN = Path(sys.executable).with_name("mpirun")
MARKER_KEYS = {"format", "complete", "scene_sha256"}
#: channels with one row per output time (README, "Results NPZ")
TIME_CHANNELS = {"t", "tip_u", "tip_psi", "tip_position", "joint_angles", "joint_rates", "base_position",
                 "base_velocity", "base_angular_velocity", "C1", "kinetic", "strain", "potential", "work",
                 "dissipated", "linear_momentum", "angular_momentum", "centreline", "section_forces", "section_moments",
                 "centreline_u", "centreline_psi", "centreline_rigid"}


def bar_toml(name: str, t_end: float, output_every: int = 1, torque: float = 0.1) -> str:
    return f"""\
name = "{name}"
[solver]
t_end = {t_end}
dt = 5e-3
output_every = {output_every}
[base]
kind = "revolute"
rates = [0.5]
torques = [{{law = "constant", value = {torque}}}]
""" + SMALL_BAR_TOML


def write_scene(directory: Path, name: str = "bar", t_end: float = 0.05, **kw) -> Path:
    path = directory / f"{name}.toml"
    path.write_text(bar_toml(name, t_end, **kw))
    return path


def dolfmb_run(*args, timeout: float = 120.0, mpi: int = 0) -> tuple[subprocess.CompletedProcess, float]:
    """``[mpirun -n N] python -m dolfmb run ARGS``, killed with its process group after ``timeout``;
    returns the process and its wall time."""
    cmd = [sys.executable, "-m", "dolfmb", "run", *map(str, args), "--no-progress"]
    if mpi:
        cmd = [str(MPIRUN), "-n", str(mpi), *cmd]
    start = time.monotonic()
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        pytest.fail(f"{' '.join(cmd)} did not end within {timeout} s:\n{err}")
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err), time.monotonic() - start


def error_lines(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if line.startswith("dolfmb: error:")]


def assert_one_line_error(stderr: str, *needles: str) -> str:
    assert "Traceback" not in stderr, stderr
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("dolfmb: error: "), stderr
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


def no_temp_files(directory: Path) -> None:
    assert not list(directory.glob("*.part")), list(directory.iterdir())


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def load(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


def assert_prefix(part: dict, full: dict) -> None:
    """``part`` is an earlier write of the run that wrote ``full``: its channels are the first rows of
    ``full``'s, bit for bit, and its other entries equal (apart from ``complete`` and the cost and
    quality entries of the final write)."""
    assert set(part) <= set(full), set(part) - set(full)
    n = len(part["t"])
    assert 1 <= n <= len(full["t"])
    for key, value in part.items():
        if key == "complete" or key.startswith(("cost_", "quality_")):
            continue
        expected = full[key][:n] if key in TIME_CHANNELS else full[key]
        assert value.dtype == expected.dtype and np.array_equal(value, expected), key


@pytest.fixture(scope="module")
def previous(tmp_path_factory) -> Path:
    """A complete results file of another scene (and a warm JIT cache for the bar's forms)."""
    directory = tmp_path_factory.mktemp("previous")
    scene = write_scene(directory, "other", t_end=0.02, torque=0.3)
    out = directory / "other.npz"
    proc, _ = dolfmb_run(scene, "-o", out)
    assert proc.returncode == 0, proc.stderr
    assert viz.results_status(out) == {"complete": True, "scene_sha256": sha256(scene)}
    return out


# ------------------------------------------------------------------ MPI


@pytest.mark.mpi
def test_mpi_errors_end_every_rank_with_one_error_line(tmp_path, previous):
    if not MPIRUN.exists():
        pytest.skip("no mpirun next to the Python interpreter (the MPICH wheel provides one)")
    scene = write_scene(tmp_path)
    # rank 0 cannot write the marker: every rank stops before the build, one line, exit code 2
    proc, wall = dolfmb_run(scene, "-o", "/proc/dolfmb-test.npz", mpi=2, timeout=60)
    assert proc.returncode == 2 and wall < 60
    assert_one_line_error(proc.stderr, "cannot write the results to /proc/dolfmb-test.npz")
    assert proc.stdout == ""

    # a write that fails during the run (on rank 0 only): both ranks stop, exit code 1
    script = tmp_path / "full_disk.py"
    script.write_text(
        "import errno, os, sys\n"
        "import numpy as np\n"
        "import dolfmb.results\n"
        "from dolfmb import cli\n"
        "dolfmb.results.FLUSH_SECONDS = 1e9  # writes: the marker, then the final one\n"
        "real, calls = np.savez, []\n"
        "def savez(file, *args, **kwargs):\n"
        "    calls.append(1)\n"
        "    if len(calls) == 2:\n"
        "        file.write(b'PK partial')\n"
        "        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))\n"
        "    return real(file, *args, **kwargs)\n"
        "np.savez = savez\n"
        "sys.exit(cli.main(sys.argv[1:]))\n")
    out = tmp_path / "r.npz"
    cmd = [str(MPIRUN), "-n", "2", sys.executable, str(script), "run", str(scene), "-o", str(out), "--no-progress"]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=60, check=False)
    assert proc.returncode == 1
    assert_one_line_error(proc.stderr, f"cannot write the results to {out}: No space left on device")
    assert load(out).keys() == MARKER_KEYS  # the last good write
    no_temp_files(tmp_path)

    # a run that succeeds prints its lines once
    proc, _ = dolfmb_run(scene, "-o", out, mpi=2, timeout=120)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert sum(line.startswith("dolfmb: wrote ") for line in lines) == 1, lines
    assert sum(line.startswith("dolfmb: cost:") for line in lines) == 1, lines
    assert error_lines(proc.stderr) == []
    assert viz.results_status(out) == {"complete": True, "scene_sha256": sha256(scene)}


# ------------------------------------------------------------------ kill -9


def start(scene: Path, out: Path, previous: Path) -> tuple[subprocess.Popen, float]:
    """``dolfmb run scene -o out`` over a copy of ``previous``: the process and the time it replaced it."""
    shutil.copyfile(previous, out)
    before = os.stat(out).st_ino
    proc = subprocess.Popen([sys.executable, "-m", "dolfmb", "run", str(scene), "-o", str(out), "--no-progress"],
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while os.stat(out).st_ino == before:  # os.replace: a new inode
        assert proc.poll() is None, proc.stderr.read()
        assert time.monotonic() < deadline, "no marker within 60 s"
        time.sleep(0.01)
    return proc, time.monotonic()


def test_kill_9_leaves_the_marker_or_a_prefix_of_this_run(tmp_path, previous):
    """The reference run rewrites its file while it goes (watched: the marker, then growing prefixes,
    then the complete file); runs killed at random times after they replaced the previous run's file
    leave either the marker or a prefix of the complete results, bit for bit, never the previous file.
    (Before that point, while Python loads DOLFINx and the scene, the previous file is untouched.)
    The run is made 4x longer until it rewrites its file on the way (after each FLUSH_SECONDS = 1 s
    of stepping: its 1200 steps took 0.46 s on a fast machine, and no rewrite was seen)."""
    out = tmp_path / "long.npz"
    for stretch in (1, 4, 16):  # 1200, 4800, 19200 steps; 301 records each
        scene = write_scene(tmp_path, "long", t_end=6.0 * stretch, output_every=4 * stretch)
        digest = sha256(scene)
        proc, replaced = start(scene, out, previous)
        seen = []
        while proc.poll() is None:
            try:
                seen.append(load(out))
            except FileNotFoundError:  # pragma: no cover - os.replace never leaves the path missing
                pytest.fail("the results file was missing during the run")
            time.sleep(0.1)
        window = time.monotonic() - replaced
        assert proc.returncode == 0, proc.stderr.read()
        partial = [s for s in seen if "t" in s and not bool(s["complete"])]
        if partial:
            break
    full = load(out)
    assert bool(full["complete"]) and str(full["scene_sha256"]) == digest and len(full["t"]) == 301
    assert seen[0].keys() == MARKER_KEYS and not bool(seen[0]["complete"])
    assert partial, "no rewrite seen during the run"
    for s in seen:
        assert str(s["scene_sha256"]) == digest
        if "t" in s:
            assert_prefix(s, full)

    rng = random.Random()
    seed = rng.randrange(2**32)
    rng.seed(seed)
    for k in range(3):  # one kill in each third of the time from the marker to the end
        proc, replaced = start(scene, out, previous)
        delay = (k + rng.random()) / 3 * window
        time.sleep(max(0.0, replaced + delay - time.monotonic()))
        proc.kill()
        proc.wait(timeout=30)
        proc.stderr.close()
        left = load(out)  # readable: never a half-written file
        where = f"killed {delay:.2f} s after the marker (seed {seed})"
        assert str(left["format"]) == "dolfmb-results" and str(left["scene_sha256"]) == digest, where
        if "t" not in left:
            assert left.keys() == MARKER_KEYS and not bool(left["complete"]), where
        else:
            assert_prefix(left, full)
            assert bool(left["complete"]) == (len(left["t"]) == len(full["t"]) and "cost_steps" in left), where


# ------------------------------------------------------------------ output path errors


def run_main(capsys, *argv) -> tuple[int, str]:
    code = cli.main(["run", *map(str, argv), "--no-progress"])
    captured = capsys.readouterr()
    return code, captured.err


def device_node(directory: Path) -> Path:
    """A character device like /dev/full (1, 7): made in ``directory`` when we may (root), so that a
    regression replaces a copy, never the system's; else /dev/full itself, which only root could replace."""
    node = directory / "full"
    try:
        os.mknod(node, stat.S_IFCHR | 0o666, os.makedev(1, 7))
        return node
    except (PermissionError, AttributeError):
        if os.geteuid() == 0 or not Path("/dev/full").is_char_device():
            pytest.skip("cannot make a device node")
        return Path("/dev/full")


@pytest.mark.parametrize("case", ["unwritable directory", "directory", "parent is a file", "device", "fifo"])
def test_output_path_errors_at_start_are_one_line_exit_2(tmp_path, capsys, case):
    scene = write_scene(tmp_path)
    if case == "unwritable directory":
        if not Path("/proc/self").exists():
            pytest.skip("needs /proc (a directory nobody, root included, can create files in)")
        out, needle = Path("/proc/dolfmb-test.npz"), "cannot write the results to /proc/dolfmb-test.npz"
    elif case == "directory":
        out, needle = tmp_path, "is a directory"
    elif case == "parent is a file":
        out, needle = scene / "r.npz", f"{scene} is not a directory"
    elif case == "device":
        out, needle = device_node(tmp_path), "is a character device, not a regular file"
    else:
        out, needle = tmp_path / "fifo.npz", "is a FIFO, not a regular file"
        os.mkfifo(out)
    mode = os.stat(out).st_mode if out.exists() else None
    code, err = run_main(capsys, scene, "-o", out)
    assert code == 2
    assert_one_line_error(err, needle)
    if mode is not None:
        assert os.stat(out).st_mode == mode  # still what it was
    no_temp_files(tmp_path)


def test_simulate_refuses_non_regular_outputs(tmp_path):
    scene = load_scene(write_scene(tmp_path))
    with pytest.raises(results.OutputError, match="is a directory"):
        simulate_module.simulate(scene, tmp_path, progress=False)
    os.mkfifo(tmp_path / "fifo")
    with pytest.raises(results.OutputError, match="is a FIFO"):
        simulate_module.simulate(scene, tmp_path / "fifo", progress=False)
    assert stat.S_ISFIFO(os.stat(tmp_path / "fifo").st_mode)


def failing_savez(monkeypatch, fail_on: int) -> list:
    """np.savez that writes a few bytes and fails with ENOSPC on its ``fail_on``-th call."""
    real, calls = np.savez, []

    def savez(file, *args, **kwargs):
        calls.append(file)
        if len(calls) == fail_on:
            file.write(b"PK partial")
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(file, *args, **kwargs)

    monkeypatch.setattr(np, "savez", savez)
    return calls


@pytest.mark.parametrize("fail_on", [2, 4])
def test_full_disk_during_the_run_keeps_the_last_good_file(tmp_path, capsys, monkeypatch, fail_on):
    """Write 1 is the marker; with a write at every record, write k > 1 holds the first k - 1 records."""
    scene = write_scene(tmp_path)
    out = tmp_path / "r.npz"
    monkeypatch.setattr(results, "FLUSH_SECONDS", 0.0)
    calls = failing_savez(monkeypatch, fail_on)
    code, err = run_main(capsys, scene, "-o", out)
    assert code == 1 and len(calls) == fail_on  # no write after the failure
    kept = ("no results of this run were written to it" if fail_on == 2
            else f"it keeps the results up to t = {0.005 * (fail_on - 3):g} s")
    assert_one_line_error(err, f"cannot write the results to {out}: No space left on device; {kept}")
    left = load(out)
    assert not bool(left["complete"]) and str(left["scene_sha256"]) == sha256(scene)
    if fail_on == 2:
        assert left.keys() == MARKER_KEYS
    else:
        assert len(left["t"]) == fail_on - 2
    no_temp_files(tmp_path)


# ------------------------------------------------------------------ what -o may replace


def test_run_refuses_to_replace_what_is_not_its_own(tmp_path, capsys, previous):
    scene = write_scene(tmp_path)
    text = scene.read_text()
    code, err = run_main(capsys, scene, "-o", scene)
    assert code == 2 and scene.read_text() == text
    assert_one_line_error(err, f"-o {scene}: is the scene file")
    code, err = run_main(capsys, scene, "-o", scene, "--force")  # never, not even with --force
    assert code == 2 and scene.read_text() == text

    other = tmp_path / "notes.npz"
    for content in (b"my notes\n", b""):  # a text file, an empty file
        other.write_bytes(content)
        code, err = run_main(capsys, scene, "-o", other)
        assert code == 2 and other.read_bytes() == content
        assert_one_line_error(err, f"-o {other}: exists and is not a results file written by dolfmb", "--force")
    np.savez(other, t=np.zeros(3))  # an NPZ, but not dolfmb's
    before = other.read_bytes()
    code, err = run_main(capsys, scene, "-o", other)
    assert code == 2 and other.read_bytes() == before
    no_temp_files(tmp_path)

    code, err = run_main(capsys, scene, "-o", other, "--force")
    assert code == 0, err
    assert viz.results_status(other) == {"complete": True, "scene_sha256": sha256(scene)}

    mine = tmp_path / "previous.npz"  # a results file of dolfmb is replaced without --force
    shutil.copyfile(previous, mine)
    code, err = run_main(capsys, scene, "-o", mine)
    assert code == 0, err
    assert viz.results_status(mine) == {"complete": True, "scene_sha256": sha256(scene)}


# ------------------------------------------------------------------ the marker and the readers


def test_marker_is_written_before_the_system_is_built(tmp_path, monkeypatch):
    scene = load_scene(write_scene(tmp_path))
    out = tmp_path / "r.npz"
    shutil.copyfile(write_scene(tmp_path, "old"), out)  # something stale (simulate() replaces any file)

    class Stop(Exception):
        pass

    def system(*args, **kwargs):
        marker = load(out)
        assert marker.keys() == MARKER_KEYS and not bool(marker["complete"])
        assert str(marker["format"]) == results.RESULTS_FORMAT == viz.RESULTS_FORMAT
        assert str(marker["scene_sha256"]) == results.scene_digest(scene)
        raise Stop

    monkeypatch.setattr(simulate_module, "build_system", system)
    with pytest.raises(Stop):
        simulate_module.simulate(scene, out, progress=False)
    assert results.scene_digest(scene) != results.scene_digest(load_scene(write_scene(tmp_path, "b", t_end=0.1)))


def test_readers_warn_on_incomplete_files(tmp_path, previous):
    marker, partial = tmp_path / "marker.npz", tmp_path / "partial.npz"
    results.write_npz(marker, results.results_metadata(False, "0" * 64))
    data = load(previous)
    results.write_npz(partial, {**data, "complete": np.array(False)})
    with (pytest.warns(UserWarning, match=r"incomplete results \(complete = False\).*holds no results yet"),
          pytest.raises(ValueError, match="incomplete results file without key")):
        viz.load_results(marker, ("t",))
    with pytest.warns(UserWarning, match=rf"its results end at t = {float(data['t'][-1]):g} s"):
        viz.load_results(partial, ("t",))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        viz.load_results(previous, ("t",))  # complete: no warning
    assert viz.results_status(marker) == {"complete": False, "scene_sha256": "0" * 64}
    assert viz.results_status(tmp_path) is None and viz.results_status(tmp_path / "none.npz") is None
