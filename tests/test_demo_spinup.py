"""The spin-up demo (demos/spinup.py), shortened, as a subprocess.

It runs with ``--ws 10 --t-end 9``: one spin rate, stiffening on and off,
up to just past the unstiffened divergence (|u_y| passes L = 10 m at 7.06 s)
and the stiffened peak (6.47 s); the checks that need the 15 s ramp to end
are skipped by the demo itself. It must exit 0 with its own checks passed,
print the PhysicsWarning of the unstiffened run, and write the NPZ files and
a non-blank plot. The stiffened peak from the NPZ is compared with a bound
computed here from the scene file alone. About 15-25 s with a warm form
cache (the first run JIT-compiles the forms, another 20-40 s).
"""

from __future__ import annotations

import math
import subprocess
import sys
import tomllib

import numpy as np
import pytest

from tests.demo_support import ROOT, TIMEOUT
from tests.demo_support import assert_png as _assert_png
from tests.demo_support import env as _env
from tests.demo_support import explain as _explain

DEMO = ROOT / "demos" / "spinup.py"
SCENE = ROOT / "demos" / "spinup.toml"
WS, T_END = 10.0, 9.0


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    pytest.importorskip("matplotlib")
    pytest.importorskip("scipy")
    out = tmp_path_factory.mktemp("spinup")
    res = subprocess.run([sys.executable, str(DEMO), "--ws", f"{WS:g}", "--t-end", f"{T_END:g}", "--out", str(out)],
                         cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=TIMEOUT, check=False)
    return res, out


def test_demo_runs_and_its_checks_pass(demo_run):
    res, _ = demo_run
    assert res.returncode == 0, _explain(res)
    out = res.stdout
    assert "all checks passed" in out, _explain(res)
    assert "[FAIL]" not in out, _explain(res)
    # checks 1 (divergence), 2 (bounded), 3 (peak vs linear theory), 5 (warning); 4 needs t_end > Ts
    assert out.count("[PASS]") == 4, _explain(res)
    assert out.count("[SKIP]") == 1 and "[SKIP] 4." in out, _explain(res)
    assert "PhysicsWarning: the base turns body 1 'beam'" in out, _explain(res)
    for key in ("key numbers", "peak u_y on", "t_div off", "ms/step"):
        assert key in out, f"the demo does not print {key!r}\n{_explain(res)}"


def test_demo_writes_npz_and_a_plot(demo_run):
    res, out = demo_run
    assert res.returncode == 0, _explain(res)
    for tag in ("on", "off"):
        npz = out / f"spinup_ws{WS:g}_{tag}.npz"
        assert npz.is_file(), f"{npz} was not written"
        with np.load(npz, allow_pickle=False) as data:
            assert abs(data["t"][-1] - T_END) < 1e-9
            assert data["tip_u"].shape == (data["t"].size, 1, 3)
    rgb = _assert_png(out / "spinup.png", min_bytes=20_000, min_drawn=0.01)
    # both curves are there: some red (stiffening off) and some blue (on) pixels
    red = (rgb[..., 0] > 0.7) & (rgb[..., 1] < 0.35) & (rgb[..., 2] < 0.35)
    blue = (rgb[..., 2] > 0.6) & (rgb[..., 0] < 0.3)
    assert red.sum() > 200 and blue.sum() > 200, (red.sum(), blue.sum())


def test_peak_deflection_against_the_quasi_static_bound(demo_run):
    """The stiffened peak |u_y| against 11 rho A alpha_max L^5 / (120 E I), from the scene file alone.

    That is the static tip deflection of the cantilever at rest under the lag
    load rho A alpha x at the largest hub acceleration alpha_max = 2 ws / Ts
    (1.048 m at 10 rad/s). The spin's tension stiffens the beam, so the peak
    is below it; at the peak time (6.47 s, Omega = 3.7 rad/s, alpha = 0.95
    alpha_max) a one-mode estimate with the in-plane Southwell coefficient
    gives 0.85 of it, the demo measures 0.83. Without stiffening the
    deflection would exceed L by 9 s: the off run must.
    """
    res, out = demo_run
    assert res.returncode == 0, _explain(res)
    scene = tomllib.loads(SCENE.read_text())
    body = scene["bodies"][0]
    ramp = scene["base"]["attitude_law"]["ramp_time"]
    L, rho_a, ei = body["length"], body["rho"] * body["A"], body["E"] * body["Iz"]
    u_qs = 11 * rho_a * (2 * WS / ramp) * L**5 / (120 * ei)
    assert math.isclose(u_qs, 1.0476, rel_tol=1e-3)
    with np.load(out / f"spinup_ws{WS:g}_on.npz", allow_pickle=False) as data:
        t, u = data["t"], data["tip_u"][:, 0, 1]
    k = int(np.argmax(np.abs(u)))
    assert u[k] < 0, "the beam must lag behind the hub (u_y < 0)"
    assert 0.75 * u_qs < abs(u[k]) < u_qs, (u[k], u_qs)
    assert 6.0 < t[k] < 7.0, t[k]
    with np.load(out / f"spinup_ws{WS:g}_off.npz", allow_pickle=False) as data:
        u_off = data["tip_u"][:, 0, 1]
    assert np.max(np.abs(u_off)) > L
