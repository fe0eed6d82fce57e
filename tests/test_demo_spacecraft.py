"""The spacecraft-slew demo (demos/spacecraft_slew.py), shortened.

The demo runs as a subprocess with ``--t-end 4`` (the first 4 s of the 30 s
slew: the wheel spins up, the arrays bend): it must exit 0 with its own
checks passed (the coasting energy balance, which needs the whole 40 s run,
says SKIP), print its results table, and write the plot and the 3-D
picture. Its rigid-spacecraft inertia is checked against an independent sum
written here from the scene file (hub, wheel, arrays as rods at their
mounts with their section inertia about z, the boom's section inertia), and
the slew angle at 4 s against the closed form with that inertia. About 30 s
with a warm form cache; the first run JIT-compiles the forms (another
30-40 s).
"""

from __future__ import annotations

import math
import re
import subprocess
import sys
import tomllib

import numpy as np
import pytest

from tests.demo_support import ROOT, TIMEOUT
from tests.demo_support import assert_png as _assert_png
from tests.demo_support import env as _env
from tests.demo_support import explain as _explain

DEMO = ROOT / "demos" / "spacecraft_slew.py"
SCENE = ROOT / "demos" / "spacecraft_slew.toml"
T_END = 4.0
T_SLEW, THETA_SLEW = 30.0, math.radians(30.0)


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    pytest.importorskip("matplotlib")
    pytest.importorskip("pyvista")
    out = tmp_path_factory.mktemp("spacecraft")
    res = subprocess.run([sys.executable, str(DEMO), "--t-end", str(T_END), "--out", str(out)], cwd=ROOT,
                         env=_env(), capture_output=True, text=True, timeout=TIMEOUT, check=False)
    return res, out


def _row(out: str, label: str) -> float:
    found = re.search(rf"^{re.escape(label)}\s+([-\d.]+)$", out, re.MULTILINE)
    assert found, f"the demo does not print {label!r}"
    return float(found.group(1))


def test_demo_runs_and_its_checks_pass(demo_run):
    res, _ = demo_run
    assert res.returncode == 0, _explain(res)
    out = res.stdout
    assert "all checks passed" in out, _explain(res)
    assert "[FAIL]" not in out, _explain(res)
    for name in ("momentum", "energy balance", "rigid limit", "mean angle", "symmetry"):
        assert f"[PASS] {name}:" in out, f"{name}\n{_explain(res)}"
    assert out.count("[PASS]") == 5, _explain(res)
    assert out.count("[SKIP]") == 1 and "[SKIP] energy while coasting" in out, _explain(res)
    assert "demo wall time" in out, _explain(res)
    # the hub runs ahead of the rigid spacecraft while the arrays lag (bent by a few mm)
    assert 0.0 < _row(out, "max |theta - theta_r| [deg]") < 0.1
    assert 1.0 < _row(out, "max |u_y| array tips [mm]") < 20.0


def rigid_inertia_z() -> float:
    """The rigid spacecraft's moment of inertia about z through its centre of mass without the wheel's
    spin inertia (kg m^2), summed by hand from the scene file.

    The arrays lie along +-x from their mounts (radius r0 = |mount x|): mu ((r0 + L)^3 - r0^3)/3 each,
    plus their section inertia about z, tilted by the drive angle a about the wing's x axis:
    (Jyy sin^2 a + Jzz cos^2 a) L (Jyy, Jzz default rho Iy, rho Iz). The boom lies on the z axis: its
    section inertia about its own axis, Jxx L (default rho (Iy + Iz)). The wheel's mass sits on the axis and
    its spin inertia is left out. The centre of mass is on the z axis (symmetry), so no parallel-axis term.
    """
    data = tomllib.loads(SCENE.read_text())
    bodies = {b["name"]: b for b in data["bodies"]}
    J = bodies["hub"]["inertia"][2][2]
    for name in ("array_right", "array_left"):
        b = bodies[name]
        mu, L, r0, a = b["rho"] * b["A"], b["length"], abs(b["mount"][0]), b["joint"]["angles"][0]
        Jyy, Jzz = b.get("Jyy", b["rho"] * b["Iy"]), b.get("Jzz", b["rho"] * b["Iz"])
        J += mu * ((r0 + L) ** 3 - r0**3) / 3 + (Jyy * math.sin(a) ** 2 + Jzz * math.cos(a) ** 2) * L
    boom = bodies["boom"]
    J += boom.get("Jxx", boom["rho"] * (boom["Iy"] + boom["Iz"])) * boom["length"]
    return J


def test_inertia_and_rigid_angle_against_hand_sums(demo_run):
    """The demo's J (from its general tensor sum over the tree) equals the hand sum to the 4 decimals it
    prints (both are exact for straight rods), and its closed-form angle at t_end is theta_r(t) =
    tau0 T/(2 pi J) (t - T/(2 pi) sin(2 pi t/T)) = theta (t - T/(2 pi) sin(2 pi t/T))/T with
    tau0 = 2 pi J theta/T^2, to the 5 decimals of the table."""
    res, _ = demo_run
    assert res.returncode == 0, _explain(res)
    found = re.search(r"J = I_zz - J_w = ([\d.]+) kg m\^2 -> torque amplitude tau_0 = 2 pi J theta / T\^2 = ([\d.]+)",
                      res.stdout)
    assert found, _explain(res)
    J_demo, tau0 = map(float, found.groups())
    J = rigid_inertia_z()
    assert J_demo == pytest.approx(J, abs=1e-4)
    assert tau0 == pytest.approx(2 * math.pi * J * THETA_SLEW / T_SLEW**2, abs=1e-5)
    w = 2 * math.pi / T_SLEW
    theta_r = THETA_SLEW * (T_END - math.sin(w * T_END) / w) / T_SLEW
    assert _row(res.stdout, "rigid closed form at t_end [deg]") == pytest.approx(math.degrees(theta_r), abs=1e-5)
    # the stiff spacecraft follows it to its time error (2.3e-3 of the angle at dt = 0.2 s, printed to 1e-5 deg)
    assert _row(res.stdout, "stiff spacecraft at t_end [deg]") == pytest.approx(math.degrees(theta_r), rel=3e-3)


def test_demo_writes_results_and_pictures(demo_run):
    res, out = demo_run
    assert res.returncode == 0, _explain(res)
    for key in ("flexible", "coarse", "stiff"):
        with np.load(out / f"spacecraft_slew_{key}.npz", allow_pickle=False) as data:
            t = data["t"]
            assert t[0] == 0.0 and abs(t[-1] - T_END) < 1e-9
            assert list(data["body_names"]) == ["hub", "array_right", "array_left", "boom", "wheel"]
            assert data["tip_u"].shape == (t.size, 5, 3)
            assert np.all(np.isfinite(data["C1"]))
    _assert_png(out / "spacecraft_slew.png")
    rgb = _assert_png(out / "spacecraft_slew_3d.png")
    assert rgb.shape[:2] == (800, 1200)
