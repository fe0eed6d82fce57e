"""The controlled-slew demo (demos/controlled_slew.py), shortened.

The demo runs as a subprocess with ``--t-end 3`` (past the switch of the
open-loop bang-bang torque at 2.2 s): it must exit 0 with its own checks
passed (the two that need the full 8 s run say SKIP), print its results
table, and write the comparison plot and the 3-D picture. Its lowest
frequency is checked against an independent oracle: an Euler-Bernoulli
Hermite finite-element model of the hub with the clamped boom, built here
from the scene file with numpy only. About 20 s with a warm form cache; the
first run JIT-compiles the forms (another 30-40 s).
"""

from __future__ import annotations

import re
import subprocess
import sys
import tomllib

import numpy as np
import pytest
import scipy.linalg

from tests.demo_support import ROOT, TIMEOUT
from tests.demo_support import assert_png as _assert_png
from tests.demo_support import env as _env
from tests.demo_support import explain as _explain

DEMO = ROOT / "demos" / "controlled_slew.py"
SCENE = ROOT / "demos" / "controlled_slew.toml"
T_END = 3.0


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    pytest.importorskip("matplotlib")
    pytest.importorskip("pyvista")
    out = tmp_path_factory.mktemp("slew")
    res = subprocess.run([sys.executable, str(DEMO), "--t-end", str(T_END), "--out", str(out)], cwd=ROOT,
                         env=_env(), capture_output=True, text=True, timeout=TIMEOUT, check=False)
    return res, out


def test_demo_runs_and_its_checks_pass(demo_run):
    res, _ = demo_run
    assert res.returncode == 0, _explain(res)
    out = res.stdout
    assert "all checks passed" in out, _explain(res)
    assert "[FAIL]" not in out, _explain(res)
    assert out.count("[PASS]") == 7, _explain(res)
    assert out.count("[SKIP]") == 2, _explain(res)  # settling and residual vibration need the full run
    for key in ("reduced model: 6 states", "LQR (reduced model)", "open-loop bang-bang", "rigid-body PD",
                "max |u_y| [mm]", "peak |tau| [N m]", "demo wall time"):
        assert key in out, f"the demo does not print {key!r}\n{_explain(res)}"
    # the LQR's torque respects its saturation (2 N m) and the slew has got under way
    row = re.search(r"^LQR \(reduced model\)\s+\S+(?: \S+)?\s+([\d.]+)\s+n/a\s+([\d.]+)\s+([-\d.]+)", out, re.MULTILINE)
    assert row, _explain(res)
    max_uy, peak_tau, theta_end = map(float, row.groups())
    assert 0.0 < peak_tau <= 2.0 + 1e-9
    assert 0.0 < max_uy < 100.0  # mm
    assert 45.0 < theta_end < 95.0  # deg at t = 3 s


def test_demo_writes_results_and_pictures(demo_run):
    res, out = demo_run
    assert res.returncode == 0, _explain(res)
    for key in ("lqr", "bangbang", "pd", "lqr_1deg"):
        with np.load(out / f"controlled_slew_{key}.npz", allow_pickle=False) as data:
            t = data["t"]
            assert t[0] == 0.0 and abs(t[-1] - T_END) < 1e-9
            assert data["tip_u"].shape == (t.size, 2, 3)
            assert np.all(np.isfinite(data["joint_angles"]))
    _assert_png(out / "controlled_slew.png")
    rgb = _assert_png(out / "controlled_slew_chain.png")
    assert rgb.shape[:2] == (800, 1200)


def euler_bernoulli_hub_frequencies(cells: int = 40) -> np.ndarray:
    """Lowest nonzero natural frequencies (rad/s) of the scene's hub + clamped boom, Euler-Bernoulli.

    Hub angle theta about the axis, boom deflection w(x) in the hub frame,
    clamped at radius r (w = w' = 0): T = 1/2 J_h theta'^2 + 1/2 int [rho A
    ((r + x) theta' + w')^2 + rho I_z (theta' + w'')^2] dx (dots as primes on
    time, w'' the slope rate), U = 1/2 int E I_z w_xx^2 dx; cubic Hermite
    elements, 4-point Gauss rule (exact for these polynomials).
    """
    data = tomllib.loads(SCENE.read_text())
    hub, boom = data["bodies"]
    J_h, r = hub["inertia"][2][2], hub["next_hinge"][0]
    L, mu, EI, rI = boom["length"], boom["rho"] * boom["A"], boom["E"] * boom["Iz"], boom["rho"] * boom["Iz"]
    h, n = L / cells, 1 + 2 * (cells + 1)
    M, K = np.zeros((n, n)), np.zeros((n, n))
    M[0, 0] = J_h
    gauss, weights = np.polynomial.legendre.leggauss(4)
    for e in range(cells):
        dofs = [1 + 2 * e, 2 + 2 * e, 3 + 2 * e, 4 + 2 * e]
        for g, wg in zip(gauss, weights):
            s, wt = 0.5 * (g + 1), 0.5 * h * wg
            x = e * h + s * h
            N = np.array([1 - 3 * s**2 + 2 * s**3, h * (s - 2 * s**2 + s**3), 3 * s**2 - 2 * s**3, h * (s**3 - s**2)])
            dN = np.array([6 * s**2 - 6 * s, h * (1 - 4 * s + 3 * s**2), 6 * s - 6 * s**2, h * (3 * s**2 - 2 * s)]) / h
            d2N = np.array([12 * s - 6, h * (6 * s - 4), 6 - 12 * s, h * (6 * s - 2)]) / h**2
            idx = np.ix_(dofs, dofs)
            M[idx] += wt * (mu * np.outer(N, N) + rI * np.outer(dN, dN))
            K[idx] += wt * EI * np.outer(d2N, d2N)
            coupling = wt * (mu * (r + x) * N + rI * dN)
            M[0, dofs] += coupling
            M[dofs, 0] += coupling
            M[0, 0] += wt * (mu * (r + x) ** 2 + rI)
    keep = [0] + list(range(3, n))  # the root dofs w(0), w'(0) are clamped
    lam = scipy.linalg.eigh(K[np.ix_(keep, keep)], M[np.ix_(keep, keep)], eigvals_only=True)
    assert abs(lam[0]) < 1e-9 * lam[1]  # one zero root: the rigid rotation
    return np.sqrt(lam[1:])


def test_first_mode_against_euler_bernoulli(demo_run):
    """The demo's first frequency (Timoshenko, 6 P2 cells) vs the Euler-Bernoulli hub-boom oracle.

    For this slender strip (5 mm thick, 1.8 m long) shear changes the first
    mode by (E I / (k G A L^2)) ~ 1e-6 and the oracle is converged to 1e-8
    (40 cells); measured difference 2e-5 (the demo's mesh and the 4 digits
    it prints). Allowed 1e-3; without the hub's counter-rotation (clamped
    boom, 7.98 rad/s) it would be 32 % off.
    """
    res, _ = demo_run
    assert res.returncode == 0, _explain(res)
    table = re.search(r"^mode\s+f \[Hz\]\s+omega \[rad/s\]\s+zeta\n\s+1\s+([\d.]+)\s+([\d.]+)\s", res.stdout, re.MULTILINE)
    assert table, _explain(res)
    omega_demo = float(table.group(2))
    omega_oracle = euler_bernoulli_hub_frequencies()[0]
    assert omega_oracle == pytest.approx(euler_bernoulli_hub_frequencies(20)[0], rel=1e-7)  # converged
    assert omega_demo == pytest.approx(omega_oracle, rel=1e-3), (omega_demo, omega_oracle)
