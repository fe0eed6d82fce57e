"""The two-link arm demo and its scene through the command line, shortened.

The demo (demos/two_link_arm.py) runs as a subprocess with ``--t-end 0.2``:
it must exit 0 (its own checks pass), and write the results NPZ, the plot and
the 3-D picture. The scene demos/two_link_arm.toml, with a short t_end, must
run through ``python -m dolfmb run``, and ``python -m dolfmb info`` must
describe its two bodies. About 15 s with a warm form cache; the first run
JIT-compiles the forms (another 30-40 s).
"""

from __future__ import annotations

import pathlib
import re
import subprocess
import sys

import numpy as np
import pytest

from tests.demo_support import ROOT, TIMEOUT
from tests.demo_support import assert_png as _assert_png
from tests.demo_support import env as _env
from tests.demo_support import explain as _explain

DEMO = ROOT / "demos" / "two_link_arm.py"
SCENE = ROOT / "demos" / "two_link_arm.toml"


def _run(args: list[str], cwd: pathlib.Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *args], cwd=cwd, env=_env(), capture_output=True, text=True,
                          timeout=TIMEOUT)


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    pytest.importorskip("matplotlib")
    pytest.importorskip("pyvista")
    out = tmp_path_factory.mktemp("demo")
    res = _run([str(DEMO), "--t-end", "0.2", "--out", str(out)], cwd=ROOT)
    return res, out


def test_demo_runs_and_its_checks_pass(demo_run):
    res, _ = demo_run
    assert res.returncode == 0, _explain(res)
    out = res.stdout
    assert "all checks passed" in out, _explain(res)
    assert "[FAIL]" not in out, _explain(res)
    assert out.count("[PASS]") == 4, _explain(res)
    for key in ("final hinge angles", "peak tip deflection", "energy balance error", "wall time", "unknowns"):
        assert key in out, f"the demo does not print {key!r}\n{_explain(res)}"
    n_unknowns = int(re.search(r"^unknowns\s+(\d+)$", out, re.M).group(1))
    assert n_unknowns == 2 * 2 * 5 * (8 * 2 - 1) + 12 + 12  # interior fields and rates + globals


def test_demo_writes_results_and_pictures(demo_run):
    res, out = demo_run
    assert res.returncode == 0, _explain(res)
    npz = out / "two_link_arm.npz"
    assert npz.is_file()
    with np.load(npz, allow_pickle=False) as data:
        t = data["t"]
        assert t[0] == 0.0 and abs(t[-1] - 0.2) < 1e-9
        assert data["joint_angles"].shape == (t.size, 2)
        assert data["tip_u"].shape == (t.size, 2, 3)
        assert list(data["body_names"]) == ["upper_arm", "forearm"]
        assert np.all(np.isfinite(data["centreline"]))
        # the arm has started to turn and to bend
        assert data["joint_angles"][-1, 0] > 0.0
        assert np.max(np.abs(data["tip_u"][:, 0, 1])) > 1e-3
    _assert_png(out / "two_link_arm_tips.png")
    rgb = _assert_png(out / "two_link_arm_chain.png")
    assert rgb.shape[:2] == (800, 1200)
    # the GIF: one frame per record (21 records in 0.2 s: every 1st), the time on each, not blank
    import imageio.v3 as iio

    frames = iio.imread(out / "two_link_arm.gif", index=None)
    assert frames.shape == (t.size, 304, 480, 3)
    assert f"wrote {out / 'two_link_arm.gif'} ({t.size} frames, every 1. record" in res.stdout
    for image in frames[[0, -1]]:
        assert np.mean(np.any(image < 200, axis=-1)) > 0.01 and np.mean(image[:30] < 80) > 0.002
    assert np.abs(frames[0, :30].astype(int) - frames[-1, :30]).max() > 100  # the time text changes


def test_cli_runs_the_scene_shortened(tmp_path):
    text = SCENE.read_text()
    short, n = re.subn(r"(?m)^t_end\s*=\s*[0-9.eE+-]+", "t_end = 0.1", text)
    assert n == 1, "could not find solver.t_end in the scene file"
    scene = tmp_path / "arm_short.toml"
    scene.write_text(short)
    npz = tmp_path / "X.npz"
    res = _run(["-m", "dolfmb", "run", str(scene), "-o", str(npz), "--no-progress"], cwd=tmp_path)
    assert res.returncode == 0, _explain(res)
    assert "wrote" in res.stdout
    with np.load(npz, allow_pickle=False) as data:
        assert abs(data["t"][-1] - 0.1) < 1e-9
        assert data["tip_u"].shape[1] == 2
        assert np.all(np.isfinite(data["joint_angles"]))


def test_cli_info_describes_the_scene():
    res = _run(["-m", "dolfmb", "info", str(SCENE)], cwd=ROOT)
    assert res.returncode == 0, _explain(res)
    bodies = re.findall(r"^\s+body (\d+) '(\w+)': (\w+)", res.stdout, re.M)
    assert bodies == [("1", "upper_arm", "flexible"), ("2", "forearm", "flexible")], res.stdout
    assert "hinge 2: revolute" in res.stdout
    assert "base: revolute" in res.stdout
    assert re.search(r"^unknowns: 300 interior field values \+ 12 global coordinates \+ 12 global speeds$",
                     res.stdout, re.M), res.stdout
