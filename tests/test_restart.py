"""Restart (issue 9, item 3): a run killed (or finished) and resumed from its checkpoint gives the
results of the uninterrupted run, serial and under ``mpirun -n 2``; checkpoints that do not fit are
refused in one line with exit code 2, nothing overwritten.

The scene puts a rigid hub on a driven, damped revolute base and a damped flexible arm on a sprung,
damped, driven hinge under gravity, so that every recorder accumulator (work, dissipated) matters.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import dolfmb.simulate as simulate_module
from dolfmb import cli
from dolfmb.checkpoint import checkpoint_path, remove_stale
from dolfmb.integrate import Integrator
from tests.test_output_safety import MPIRUN, ROOT, TIME_CHANNELS, assert_one_line_error, dolfmb_run, load, sha256

pytestmark = pytest.mark.filterwarnings("ignore::dolfmb.simulate.AccuracyWarning")

#: resumed == uninterrupted with the same number of ranks (measured: bit for bit)
SAME_RANKS = 1e-12
#: a run with another number of ranks (other LU, other assembly order) agrees to round-off (measured 8e-14)
OTHER_RANKS = 1e-10

DT = 5e-3


def hub_toml(t_end: float, method: str = "alpha", E: float = 7e9, solver: str = "") -> str:
    """The scene; ``solver``: more lines of its [solver] table."""
    return f"""\
name = "hub and arm"
[model]
gravity = [0.0, -9.81, 0.0]
[solver]
t_end = {t_end}
dt = {DT}
method = "{method}"
rho_inf = 0.8
output_every = 2
{solver}
[base]
kind = "revolute"
rates = [0.4]
damping = [0.01]
torques = [{{law = "sinusoid", amplitude = 0.3, frequency = 3.0}}]
[[bodies]]
kind = "rigid"
name = "hub"
mass = 2.0
com = [0.1, 0.0, 0.0]
inertia = [[0.02, 0.0, 0.0], [0.0, 0.03, 0.0], [0.0, 0.0, 0.04]]
next_hinge = [0.2, 0.0, 0.0]
[[hinges]]
kind = "revolute"
axes = [[0.0, 1.0, 0.0]]
angles = [0.2]
stiffness = [1.5]
damping = [0.02]
torques = [{{law = "constant", value = 0.05}}]
[[bodies]]
kind = "flexible"
name = "arm"
length = 1.0
cells = 2
degree = 2
rho = 2700.0
E = {E}
G = 2.7e9
A = 1e-4
Iy = 1e-9
Iz = 1e-9
mass_damping = 0.5
initial_velocity = [0.02, 0.0, 0.0, 0.0, 0.0]
"""


def write_scene(path: Path, t_end: float, method: str = "alpha", **kw) -> Path:
    path.write_text(hub_toml(t_end, method, **kw))
    return path


def run(*argv) -> int:
    return cli.main(["run", *map(str, argv), "--no-progress"])


def relative_difference(a: dict, b: dict) -> float:
    """The largest difference of any channel of two results, relative to the channel's largest value."""
    assert set(TIME_CHANNELS) <= set(a) and set(a) == set(b), set(a) ^ set(b)
    worst = 0.0
    for key in TIME_CHANNELS:
        assert a[key].shape == b[key].shape, (key, a[key].shape, b[key].shape)
        scale = max(float(np.max(np.abs(a[key]))), 1e-300)
        worst = max(worst, float(np.max(np.abs(a[key] - b[key]))) / scale)
    return worst


def assert_whole_run(resumed: dict, full: dict, tolerance: float) -> float:
    difference = relative_difference(resumed, full)
    assert difference <= tolerance, difference
    assert bool(resumed["complete"]) and int(resumed["cost_steps"]) == int(full["cost_steps"])
    assert np.array_equal(resumed["t"], full["t"])
    assert resumed["work"][-1] != 0 and resumed["dissipated"][-1] > 0  # the accumulators matter
    return difference


class InterruptedIntegrator(Integrator):
    """Ctrl-C after ``STOP`` steps (the run keeps its last periodic checkpoint)."""

    STOP = 13

    def step(self) -> float:
        if self.ts.getStepNumber() == self.STOP:
            raise KeyboardInterrupt
        return super().step()


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    """The uninterrupted runs to t = 0.1 s by method (serial), made once: {method: results}."""
    directory = tmp_path_factory.mktemp("uninterrupted")
    cache = {}

    def results(method: str) -> dict:
        if method not in cache:
            scene = write_scene(directory / f"{method}.toml", 0.1, method)
            assert run(scene, "-o", directory / f"{method}.npz") == 0
            cache[method] = load(directory / f"{method}.npz")
        return cache[method]

    return results


@pytest.fixture(scope="module")
def checkpointed(tmp_path_factory) -> Path:
    """A directory with a run of the scene (alpha) finished at t = 0.045 s, step 9, off the output grid
    (every 2 steps), with its checkpoint: hub.toml, hub.npz, hub.checkpoint.npz."""
    directory = tmp_path_factory.mktemp("checkpointed")
    scene = write_scene(directory / "hub.toml", 0.045)
    assert run(scene, "-o", directory / "hub.npz", "--checkpoint-every", 0.02) == 0
    return directory


def copy_run(source: Path, target: Path) -> Path:
    for name in ("hub.toml", "hub.npz", "hub.checkpoint.npz"):
        shutil.copyfile(source / name, target / name)
    return target / "hub.npz"


@pytest.mark.parametrize("method", ["alpha", "midpoint"])
def test_interrupted_run_resumes_to_the_uninterrupted_results(tmp_path, monkeypatch, uninterrupted, method):
    """Interrupted at step 13 with a checkpoint every 5 steps, resumed from step 10 with the scene file
    the checkpoint names: the whole run equals the uninterrupted one; a checkpoint at the end too."""
    full = uninterrupted(method)
    scene = write_scene(tmp_path / "hub.toml", 0.1, method)
    out = tmp_path / "hub.npz"
    with monkeypatch.context() as patch:
        patch.setattr(simulate_module, "Integrator", InterruptedIntegrator)
        assert run(scene, "-o", out, "--checkpoint-every", 5 * DT) == cli.EXIT_INTERRUPTED
    assert not bool(load(out)["complete"])
    checkpoint = load(checkpoint_path(out))
    assert int(checkpoint["step"]) == 10 and str(checkpoint["scene_file"]) == str(scene.resolve())
    assert run("--resume", out) == 0
    difference = assert_whole_run(load(out), full, SAME_RANKS)
    assert int(load(checkpoint_path(out))["step"]) == 20
    assert str(load(out)["scene_sha256"]) == sha256(scene)
    print(f"{method}: interrupted and resumed vs uninterrupted, max relative difference {difference:.1e}")


def test_interrupted_run_with_the_schur_complement_resumes_to_the_uninterrupted_results(tmp_path, monkeypatch):
    """The same with Newton's solve by the Schur complement of the globals (solver.linear_solver =
    "schur", on the body-local system that joint_loads = true asks for): the resumed run assembles and
    factors its Jacobian where the interrupted one had, and the whole run equals the uninterrupted one."""
    lines = 'linear_solver = "schur"\njoint_loads = true'
    full_scene = write_scene(tmp_path / "full.toml", 0.1, solver=lines)
    assert run(full_scene, "-o", tmp_path / "full.npz") == 0
    full = load(tmp_path / "full.npz")
    scene = write_scene(tmp_path / "hub.toml", 0.1, solver=lines)
    out = tmp_path / "hub.npz"
    with monkeypatch.context() as patch:
        patch.setattr(simulate_module, "Integrator", InterruptedIntegrator)
        assert run(scene, "-o", out, "--checkpoint-every", 5 * DT) == cli.EXIT_INTERRUPTED
    assert int(load(checkpoint_path(out))["step"]) == 10
    assert run("--resume", out) == 0
    difference = assert_whole_run(load(out), full, SAME_RANKS)
    print(f"Schur complement: interrupted and resumed vs uninterrupted, max relative difference {difference:.1e}")


def test_finished_run_resumes_to_a_later_t_end(tmp_path, uninterrupted, checkpointed):
    """A run finished at step 9 (its last record off the output grid), its scene file's t_end then
    raised: the resumed run has the uninterrupted run's records, no extra one at the old end."""
    out = copy_run(checkpointed, tmp_path)
    scene = write_scene(tmp_path / "hub.toml", 0.1)
    assert run(scene, "--resume", checkpoint_path(out)) == 0  # the checkpoint named instead of the results
    resumed = load(out)
    difference = assert_whole_run(resumed, uninterrupted("alpha"), SAME_RANKS)
    assert str(resumed["scene_sha256"]) == sha256(scene)
    print(f"finished at t = 0.045 s, resumed to 0.1 s: max relative difference {difference:.1e}")


def test_fresh_run_removes_only_a_dolfmb_checkpoint_beside_its_output(tmp_path, checkpointed):
    from mpi4py import MPI

    out = copy_run(checkpointed, tmp_path)
    remove_stale(checkpoint_path(out), MPI.COMM_WORLD)
    assert not checkpoint_path(out).exists()
    checkpoint_path(out).write_text("someone else's file")
    remove_stale(checkpoint_path(out), MPI.COMM_WORLD)
    assert checkpoint_path(out).read_text() == "someone else's file"


def test_kill_9_then_resume_gives_the_uninterrupted_results(tmp_path):
    """A real ``kill -9`` of a run once it has written a checkpoint, then ``dolfmb run --resume``."""
    scene = write_scene(tmp_path / "long.toml", 1.5, "midpoint")  # 300 steps
    out = tmp_path / "long.npz"
    proc = subprocess.Popen([sys.executable, "-m", "dolfmb", "run", str(scene), "-o", str(out), "--checkpoint-every",
                             "0.05", "--no-progress"], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    deadline = time.monotonic() + 120
    while not checkpoint_path(out).exists():
        assert proc.poll() is None, proc.stderr.read()
        assert time.monotonic() < deadline, "no checkpoint within 120 s"
        time.sleep(0.005)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    proc.stderr.close()
    killed_at = int(load(checkpoint_path(out))["step"])
    assert not bool(load(out)["complete"]) and 0 < killed_at < 300, killed_at

    done, _ = dolfmb_run("--resume", out)
    assert done.returncode == 0, done.stderr
    assert f"resumed from {checkpoint_path(out)}" in done.stdout
    assert run(scene, "-o", tmp_path / "full.npz") == 0
    difference = assert_whole_run(load(out), load(tmp_path / "full.npz"), SAME_RANKS)
    print(f"killed after step {killed_at}, resumed: max relative difference {difference:.1e}")


@pytest.mark.mpi
def test_mpi_resumed_runs_equal_the_uninterrupted_ones(tmp_path, uninterrupted, checkpointed):
    """Under mpirun -n 2: a run resumed from a checkpoint written with two ranks equals the
    uninterrupted run with two ranks, and that the serial one to round-off; a serial checkpoint
    resumed with two ranks equals the serial run to round-off."""
    if not MPIRUN.exists():
        pytest.skip("no mpirun next to the Python interpreter (the MPICH wheel provides one)")
    serial = uninterrupted("alpha")
    scene = write_scene(tmp_path / "full.toml", 0.1)
    proc, _ = dolfmb_run(scene, "-o", tmp_path / "mpi.npz", mpi=2)
    assert proc.returncode == 0, proc.stderr
    mpi = load(tmp_path / "mpi.npz")
    ranks = relative_difference(mpi, serial)
    assert ranks <= OTHER_RANKS

    part = write_scene(tmp_path / "part.toml", 0.045)
    proc, _ = dolfmb_run(part, "-o", tmp_path / "part.npz", "--checkpoint-every", 0.02, mpi=2)
    assert proc.returncode == 0, proc.stderr
    from_serial = copy_run(checkpointed, tmp_path)
    for out in (tmp_path / "part.npz", from_serial):
        proc, _ = dolfmb_run(scene, "--resume", out, mpi=2)
        assert proc.returncode == 0, proc.stderr
    same = assert_whole_run(load(tmp_path / "part.npz"), mpi, SAME_RANKS)
    across = assert_whole_run(load(from_serial), serial, OTHER_RANKS)
    print(f"mpirun -n 2 vs serial {ranks:.1e}; resumed vs uninterrupted on 2 ranks {same:.1e}; serial checkpoint "
          f"resumed on 2 ranks vs serial {across:.1e}")


# ------------------------------------------------------------------ refusals


def refused(capsys, *argv) -> str:
    code = run(*argv)
    err = capsys.readouterr().err
    assert code == cli.EXIT_SCENE, err
    return err


@pytest.mark.parametrize("case", ["missing", "text", "results", "scene", "earlier", "later", "t_end", "halving_level",
                                  "halving_wait", "output", "foreign"])
def test_resume_refusals_are_one_line_exit_2_and_overwrite_nothing(tmp_path, capsys, checkpointed, case):
    out = copy_run(checkpointed, tmp_path)
    scene = tmp_path / "hub.toml"
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    if case == "missing":
        err = refused(capsys, scene, "--resume", tmp_path / "other.npz")
        needles = ["other.checkpoint.npz", "no such checkpoint", "--checkpoint-every"]
    elif case == "text":
        checkpoint_path(out).write_text("not a checkpoint\n")
        before["hub.checkpoint.npz"] = checkpoint_path(out).read_bytes()
        err = refused(capsys, scene, "--resume", out)
        needles = ["hub.checkpoint.npz", "is not a dolfmb checkpoint"]
    elif case == "results":  # a results file where the checkpoint should be
        shutil.copyfile(out, checkpoint_path(out))
        before["hub.checkpoint.npz"] = checkpoint_path(out).read_bytes()
        err = refused(capsys, "--resume", out)
        needles = ["is not a dolfmb checkpoint", "format = 'dolfmb-checkpoint'"]
    elif case == "scene":
        other = write_scene(tmp_path / "stiffer.toml", 0.1, E=8e9)
        before["stiffer.toml"] = other.read_bytes()
        err = refused(capsys, other, "--resume", out)
        needles = ["was written for another scene", "bodies[1].E is 7000000000.0 there, 8000000000.0 in this scene",
                   "only solver.t_end may change"]
    elif case == "t_end":
        write_scene(scene, 0.02)
        before["hub.toml"] = scene.read_bytes()
        err = refused(capsys, scene, "--resume", out)
        needles = ["solver.t_end = 0.02 s is before the checkpoint's time 0.045 s (step 9)"]
    elif case in ("earlier", "later"):  # the scene of another dolfmb version: one scene class field more or less
        entries = dict(np.load(checkpoint_path(out)))
        tree = json.loads(str(entries["scene_fingerprint"]))
        solver = tree["fields"]["solver"]["fields"]
        if case == "earlier":
            del solver["max_step_halvings"]
        else:
            solver["substeps"] = 3
        entries["scene_fingerprint"] = np.array(json.dumps(tree, sort_keys=True, separators=(",", ":")))
        np.savez(checkpoint_path(out), **entries)
        before["hub.checkpoint.npz"] = checkpoint_path(out).read_bytes()
        err = refused(capsys, scene, "--resume", out)
        needles = (["was written by an earlier dolfmb, whose scenes have no solver.max_step_halvings (4 in this one)",
                    "resume it with that dolfmb, or run this scene from t = 0"] if case == "earlier" else
                   ["was written by a later dolfmb, whose scenes have solver.substeps = 3, a field this dolfmb does "
                    "not know: resume it with that dolfmb"])
    elif case in ("halving_level", "halving_wait"):  # a step halving state no run leaves (an edited file)
        entries = dict(np.load(checkpoint_path(out)))
        entries.update(halving_level=np.array(9 if case == "halving_level" else 1), halving_wait=np.array(0))
        np.savez(checkpoint_path(out), **entries)
        before["hub.checkpoint.npz"] = checkpoint_path(out).read_bytes()
        err = refused(capsys, scene, "--resume", out)
        needles = (["hub.checkpoint.npz: halving_level = 9: allowed 0 to solver.max_step_halvings = 4"]
                   if case == "halving_level" else
                   ["hub.checkpoint.npz: halving_wait = 0 (steps) at halving_level = 1: allowed 1 to STEP_HALVING_HOLD = 16"])
    elif case == "output":
        err = refused(capsys, scene, "--resume", out, "-o", tmp_path / "new.npz")
        needles = ["-o", "leave out -o"]
    else:  # a fresh run whose checkpoint would replace someone else's file
        checkpoint_path(out).write_text("someone else's file\n")
        before["hub.checkpoint.npz"] = checkpoint_path(out).read_bytes()
        err = refused(capsys, scene, "-o", out, "--checkpoint-every", 0.02)
        needles = ["hub.checkpoint.npz: exists and is not a dolfmb checkpoint; not replaced"]
    assert_one_line_error(err, *needles)
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before


@pytest.mark.parametrize("value", ["0", "-0.1", "nan", "inf", "soon"])
def test_bad_checkpoint_every_is_a_usage_error_naming_it(tmp_path, capsys, value):
    code = run(tmp_path / "hub.toml", "-o", tmp_path / "out.npz", f"--checkpoint-every={value}")
    err = capsys.readouterr().err
    last = err.splitlines()[-1]
    assert code == 2 and "argument --checkpoint-every" in last and value in last, err
    assert not list(tmp_path.iterdir())


def interrupted_and_resumed(scene, tmp_path, monkeypatch, checkpoint_every: float) -> tuple[dict, float]:
    """``scene()`` run whole, and run to its checkpoint before step InterruptedIntegrator.STOP, then
    resumed from it: the checkpoint's entries and the largest difference of a time channel between
    the two runs, relative to the channel's largest value."""
    from dolfmb.simulate import simulate

    full = simulate(scene(), tmp_path / "full.npz", progress=False)
    out = tmp_path / "run.npz"
    with monkeypatch.context() as patch:
        patch.setattr(simulate_module, "Integrator", InterruptedIntegrator)
        with pytest.raises(KeyboardInterrupt):
            simulate(scene(), out, progress=False, checkpoint_every=checkpoint_every)
    checkpoint = load(checkpoint_path(out))
    simulate(scene(), out, progress=False, resume=checkpoint_path(out))
    resumed = load(out)
    difference = max(float(np.abs(resumed[key] - full[key]).max() / max(np.abs(full[key]).max(), 1e-300))
                     for key in TIME_CHANNELS if key in full)
    return checkpoint, difference


def test_interrupted_run_with_column_refreshes_resumes_to_the_uninterrupted_results(tmp_path, monkeypatch):
    """The ten tubes of benchmarks/step_cost.py (Schur complement, generalized-alpha, dt = 1 ms) with
    the column refresh of the lagged Newton iteration (dolfmb.integrate.COLUMN_REFRESH_RATIO), whose
    refreshed columns stay until the next Jacobian: the checkpoint at step 10 holds the last refresh's
    point, the resumed run refreshes there again, and the whole run equals the uninterrupted one to
    round-off. Measured: 0 (the same iterates); resumed without refreshing there (the lagged Jacobian
    as assembled) the runs differ by 1.1e-11 of a channel, above the tolerance SAME_RANKS = 1e-12."""
    from benchmarks.step_cost import chain_scene

    def scene():
        chain = chain_scene(10, 4, 2, t_end=0.02)
        chain.solver.output_every = 1
        return chain

    checkpoint, difference = interrupted_and_resumed(scene, tmp_path, monkeypatch, 5e-3)
    assert int(checkpoint["step"]) == 10 and np.isfinite(float(checkpoint["refresh_time"]))
    assert "refresh_state_gq" in checkpoint
    print(f"column refresh: interrupted and resumed vs uninterrupted, max relative difference {difference:.1e}")
    assert difference <= SAME_RANKS


def test_interrupted_run_with_form_refreshes_resumes_to_the_uninterrupted_results(tmp_path, monkeypatch):
    """The stiffened arm of tests/scenes.py (geometric stiffening, dt = 5 ms), whose lagged Newton
    iteration makes form refreshes (dolfmb.integrate.FORM_REFRESH_RATIO) and starts each step with one
    while they pay (their verdicts change from step to step): the checkpoint at step 10 holds the last
    refresh's point, the verdict (form_start) and the backoff, and the predictor's earlier states; the
    resumed run equals the uninterrupted one to round-off. Measured: 0 (the same iterates). Resumed
    without form_start (the next step then starts without a refresh) the runs differ by 1.2e-8 of a
    channel; without the predictor's earlier states by 6.4e-9 (the column refresh's run above by
    5.3e-11): above the tolerance SAME_RANKS = 1e-12."""
    from tests.scenes import stiffened_arm

    def scene():
        arm = stiffened_arm(5e-3, 0.25)
        arm.solver.output_every = 1
        return arm

    checkpoint, difference = interrupted_and_resumed(scene, tmp_path, monkeypatch, 0.05)
    assert int(checkpoint["step"]) == 10 and int(checkpoint["form_start"]) == 1
    assert np.isfinite(float(checkpoint["refresh_time"])) and "refresh_state_gq" in checkpoint
    assert "previous_state_gq" in checkpoint and "previous_state_2_gq" in checkpoint
    print(f"form refresh: interrupted and resumed vs uninterrupted, max relative difference {difference:.1e}")
    assert difference <= SAME_RANKS
