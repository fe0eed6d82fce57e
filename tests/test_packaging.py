"""Packaging and command line: .ci/find-python, ``python -m dolfmb``, dolfmb.cli.

The CLI tests replace dolfmb.scene / dolfmb.simulate / dolfmb.integrate with
small fakes, so they check argument parsing and error handling only.
"""

from __future__ import annotations

import os
import pathlib
import re
import shutil
import subprocess
import sys
import types

import numpy as np
import pytest

from dolfmb import cli

ROOT = pathlib.Path(__file__).resolve().parents[1]
FIND_PYTHON = ROOT / ".ci" / "find-python"
SH = shutil.which("sh") or "/bin/sh"

VERSION_CODE = "import sys; print('%d.%d' % sys.version_info[:2])"


def _version_of(python: str) -> tuple[int, int]:
    out = subprocess.run([python, "-c", VERSION_CODE], capture_output=True, text=True, check=True)
    return tuple(int(p) for p in out.stdout.strip().split("."))


# ------------------------------------------------------------------ find-python


def _run_finder(env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run([SH, str(FIND_PYTHON)], capture_output=True, text=True, env=env, timeout=60)


def _tool_dir(tmp_path: pathlib.Path) -> pathlib.Path:
    """A directory with just the tools the finder uses (no Python at all)."""
    tools = tmp_path / "tools"
    tools.mkdir()
    for name in ("ls", "sed", "sort"):
        os.symlink(shutil.which(name), tools / name)
    return tools


def _failing_shim(path: pathlib.Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text('#!/bin/sh\necho "pyenv: $(basename "$0"): command not found" >&2\nexit 127\n')
    path.chmod(0o755)


def test_find_python_finds_312_or_newer():
    env = {k: v for k, v in os.environ.items() if k != "PYTHON"}
    res = _run_finder(env)
    assert res.returncode == 0, res.stderr
    python = res.stdout.strip()
    assert os.path.isabs(python) and os.access(python, os.X_OK)
    assert _version_of(python) >= (3, 12)


def test_find_python_honours_PYTHON():
    res = _run_finder({**os.environ, "PYTHON": sys.executable})
    assert res.returncode == 0, res.stderr
    assert _version_of(res.stdout.strip()) == sys.version_info[:2]


def test_find_python_rejects_bad_PYTHON(tmp_path):
    res = _run_finder({**os.environ, "PYTHON": str(tmp_path / "no-such-python")})
    assert res.returncode == 1
    assert "not a working Python >= 3.12" in res.stderr


def test_find_python_skips_failing_shims(tmp_path):
    tools = _tool_dir(tmp_path)
    shims, real = tmp_path / "shims", tmp_path / "real"
    _failing_shim(shims / "python3.13")  # like a pyenv shim for an unselected version
    real.mkdir()
    os.symlink(sys.executable, real / "python3.13")
    env = {"PATH": f"{shims}:{real}:{tools}", "HOME": str(tmp_path), "PYENV_ROOT": str(tmp_path / "none")}
    res = _run_finder(env)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == str(real / "python3.13")


def test_find_python_uses_newest_working_pyenv_version(tmp_path):
    tools = _tool_dir(tmp_path)
    root = tmp_path / "pyenv"
    for version in ("3.10.13", "3.12.1", "3.13.2", "3.13.10"):
        (root / "versions" / version / "bin").mkdir(parents=True)
        os.symlink(sys.executable, root / "versions" / version / "bin" / "python3")
    _failing_shim(root / "versions" / "3.14.0" / "bin" / "python3")  # broken install: skipped
    env = {"PATH": str(tools), "HOME": str(tmp_path), "PYENV_ROOT": str(root)}
    res = _run_finder(env)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == str(root / "versions" / "3.13.10" / "bin" / "python3")


def test_find_python_explains_when_nothing_is_found(tmp_path):
    tools = _tool_dir(tmp_path)
    _failing_shim(tmp_path / "shims" / "python3.12")
    env = {"PATH": f"{tmp_path / 'shims'}:{tools}", "HOME": str(tmp_path), "PYENV_ROOT": str(tmp_path / "none")}
    res = _run_finder(env)
    assert res.returncode == 1
    assert res.stdout == ""
    assert "no Python >= 3.12 found; install one or set PYTHON=..." in res.stderr


# ------------------------------------------------------------------ python -m dolfmb


def test_python_m_dolfmb_help():
    res = subprocess.run(
        [sys.executable, "-m", "dolfmb", "--help"], capture_output=True, text=True, cwd=ROOT, timeout=120
    )
    assert res.returncode == 0, res.stderr
    assert "usage: dolfmb" in res.stdout
    for command in ("run", "info"):
        assert command in res.stdout


# ------------------------------------------------------------------ declared dependencies

#: what a DOLFINx installation brings (the ``wheel`` extra, or a conda / Spack / Docker DOLFINx)
DOLFINX_STACK = {"dolfinx", "dolfinx_solver", "basix", "ffcx", "ufl", "petsc4py", "mpi4py"}


def test_module_level_imports_are_declared_dependencies():
    """Every third-party module that a dolfmb module imports at its top is a dependency of
    pyproject.toml or comes with DOLFINx: ``pip install .[wheel]`` (without the test extra) runs. scipy
    was only in the test extra while dolfmb.integrate imports it at load."""
    import ast
    import tomllib

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    declared = {re.split(r"[<>=!~ \[;]", requirement)[0].strip().lower().replace("-", "_")
                for requirement in project["dependencies"]}  # distribution names that are the import names
    missing = {}
    for path in sorted((ROOT / "dolfmb").glob("*.py")):
        for node in ast.parse(path.read_text()).body:  # module level; a try block: optional
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                names = [node.module]
            else:
                continue
            for name in names:
                top = name.split(".")[0]
                if top not in sys.stdlib_module_names and top != "dolfmb" and top not in DOLFINX_STACK | declared:
                    missing.setdefault(top, []).append(path.name)
    assert not missing, f"imported at load but not in pyproject.toml's dependencies: {missing}"


# ------------------------------------------------------------------ one BLAS thread

BLAS_POOLS = """
import sys
{first}
import dolfmb, scipy.linalg  # scipy's OpenBLAS loads after dolfmb
from threadpoolctl import threadpool_info
print(" ".join(f"{{pool['prefix']}}:{{pool['num_threads']}}" for pool in threadpool_info() if pool['user_api'] == 'blas'))
"""


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="OpenBLAS takes one thread by default on one core")
@pytest.mark.parametrize("first", ["", "import numpy", "import numpy, scipy.linalg"])
def test_one_blas_thread_whatever_was_imported_first(first):
    """``import dolfmb`` gives every OpenBLAS pool of the process one thread (README, "Speed", "One BLAS
    thread"): those loaded after it through OPENBLAS_NUM_THREADS, those of numpy or scipy imported before
    it through threadpoolctl (without it numpy's pool kept one thread per core: 2 here). A variable the
    environment sets is left alone."""
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
    code = BLAS_POOLS.format(first=first)
    pools = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, env=env,
                           timeout=120, check=True).stdout.split()
    assert pools and all(p.endswith(":1") for p in pools), pools  # numpy's and scipy's (one library or two)
    given = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120,
                           env=dict(env, OPENBLAS_NUM_THREADS="2"), check=True).stdout.split()
    assert all(p.endswith(":2") for p in given), given


# ------------------------------------------------------------------ dolfmb.cli with fakes


class FakeSceneError(ValueError):
    pass


class FakeSolverError(RuntimeError):
    pass


@pytest.fixture
def fakes(monkeypatch):
    """Fake dolfmb.scene, dolfmb.simulate, dolfmb.integrate and viz; records calls."""
    calls: dict[str, list] = {"simulate": [], "plot_tips": [], "render_chain": []}
    behaviour = {"simulate_raises": None}

    scene_mod = types.ModuleType("dolfmb.scene")
    scene_mod.SceneError = FakeSceneError

    def load_scene(path):
        path = pathlib.Path(path)
        if not path.is_file():
            raise FakeSceneError(f"{path}: file not found")
        if "bad" in path.name:
            raise FakeSceneError(f"{path}: bodies[0].length: must be > 0")
        return {"name": path.stem}

    scene_mod.load_scene = load_scene

    simulate_mod = types.ModuleType("dolfmb.simulate")

    def simulate(scene, output, progress=True):
        calls["simulate"].append((scene, pathlib.Path(output), progress))
        np.savez(output, t=np.zeros(1))
        if behaviour["simulate_raises"] is not None:
            raise behaviour["simulate_raises"]
        return {"t": np.zeros(1)}

    simulate_mod.simulate = simulate
    simulate_mod.describe = lambda scene: f"scene: {scene['name']}\n  body 1: flexible"
    simulate_mod.physics_warnings = lambda scene: []

    integrate_mod = types.ModuleType("dolfmb.integrate")
    integrate_mod.SolverError = FakeSolverError

    monkeypatch.setitem(sys.modules, "dolfmb.scene", scene_mod)
    monkeypatch.setitem(sys.modules, "dolfmb.simulate", simulate_mod)
    monkeypatch.setitem(sys.modules, "dolfmb.integrate", integrate_mod)

    from dolfmb import viz

    monkeypatch.setattr(viz, "plot_tips", lambda npz, png: calls["plot_tips"].append((npz, png)) or png)
    monkeypatch.setattr(viz, "render_chain", lambda npz, png: calls["render_chain"].append((npz, png)) or png)
    return types.SimpleNamespace(calls=calls, behaviour=behaviour)


@pytest.fixture
def scene_file(tmp_path):
    path = tmp_path / "arm.toml"
    path.write_text("# fake scene\n")
    return path


def test_help_and_usage_errors(capsys):
    assert cli.main(["--help"]) == 0
    assert "usage: dolfmb" in capsys.readouterr().out
    assert cli.main([]) == 2
    assert cli.main(["run", "scene.toml"]) == 2  # -o is required
    assert "-o" in capsys.readouterr().err
    assert cli.main(["frobnicate"]) == 2
    assert cli.main(["--version"]) == 0


def test_run_writes_results_and_pictures(fakes, scene_file, tmp_path, capsys):
    out = tmp_path / "out" / "arm.npz"
    rc = cli.main(["run", str(scene_file), "-o", str(out), "--no-progress",
                   "--plot", str(tmp_path / "tips.png"), "--png", str(tmp_path / "chain.png")])
    assert rc == 0
    (scene, output, progress), = fakes.calls["simulate"]
    assert scene == {"name": "arm"} and output == out and progress is False
    assert fakes.calls["plot_tips"] == [(out, tmp_path / "tips.png")]
    assert fakes.calls["render_chain"] == [(out, tmp_path / "chain.png")]
    stdout = capsys.readouterr().out
    assert "wall time" in stdout and str(out) in stdout


def test_run_progress_default_and_no_pictures(fakes, scene_file, tmp_path):
    assert cli.main(["run", str(scene_file), "-o", str(tmp_path / "r.npz")]) == 0
    assert fakes.calls["simulate"][0][2] is True
    assert fakes.calls["plot_tips"] == [] and fakes.calls["render_chain"] == []


@pytest.mark.parametrize("command", ["run", "info"])
def test_scene_errors_exit_2_without_traceback(fakes, tmp_path, capsys, command):
    bad = tmp_path / "bad.toml"
    bad.write_text("")
    argv = [command, str(bad)] + (["-o", str(tmp_path / "o.npz")] if command == "run" else [])
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("dolfmb: error: ") and "must be > 0" in err
    assert "Traceback" not in err
    assert fakes.calls["simulate"] == []


def test_missing_scene_file_exits_2(fakes, tmp_path, capsys):
    assert cli.main(["info", str(tmp_path / "nothere.toml")]) == 2
    assert "file not found" in capsys.readouterr().err


def test_solver_error_exits_3(fakes, scene_file, tmp_path, capsys):
    fakes.behaviour["simulate_raises"] = FakeSolverError("Newton did not converge at t = 0.25 s")
    out = tmp_path / "r.npz"
    assert cli.main(["run", str(scene_file), "-o", str(out), "--png", str(tmp_path / "c.png")]) == 3
    err = capsys.readouterr().err
    assert err.startswith("dolfmb: error: Newton did not converge at t = 0.25 s")
    assert str(out) in err  # the partial results are pointed to
    assert "Traceback" not in err
    assert fakes.calls["render_chain"] == []


def test_solver_error_fallback_is_runtime_error(fakes, scene_file, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "dolfmb.integrate", None)  # import fails
    fakes.behaviour["simulate_raises"] = RuntimeError("PETSc error 73")
    assert cli.main(["run", str(scene_file), "-o", str(tmp_path / "r.npz")]) == 3
    assert "dolfmb: error: PETSc error 73" in capsys.readouterr().err


def test_other_errors_are_not_hidden(fakes, scene_file, tmp_path):
    fakes.behaviour["simulate_raises"] = ZeroDivisionError("a bug")
    with pytest.raises(ZeroDivisionError):
        cli.main(["run", str(scene_file), "-o", str(tmp_path / "r.npz")])


def test_info_prints_description(fakes, scene_file, capsys):
    assert cli.main(["info", str(scene_file)]) == 0
    assert capsys.readouterr().out == "scene: arm\n  body 1: flexible\n"
