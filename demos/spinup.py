# ---
# jupyter:
#   jupytext:
#     formats: py:light
#     text_representation:
#       extension: .py
#       format_name: light
# ---

# # Spin-up of a flexible beam: why geometric stiffening matters
#
# This demo runs the classic benchmark of Kane, Ryan & Banerjee (1987,
# *Dynamics of a cantilever beam attached to a moving base*, J. Guidance
# 10(2)) with **dolfmb**: a 10 m beam clamped at the axis of a hub that is
# spun up from rest to a rate $\omega_s$ = 4, 6 or 10 rad/s, all *above* the
# beam's first bending frequency (3.80 rad/s). It runs every rate twice, with
# the paper's model (Meirovitch & Stemple: no geometric stiffening) and with
# `model.geometric_stiffening = true`, and shows what Kane, Ryan & Banerjee
# showed: without stiffening the tip deflection in the rotating frame grows
# without bound once the spin passes the bending frequency, with it the
# beam lags by a few tenths of a metre during the ramp and then spins
# straight. It writes one NPZ per run and a plot to `results/`, prints a
# table (peak deflection, time of divergence, wall time) and ends with
# checks of its own numbers against an independent linear theory.
#
#     python demos/spinup.py [--ws 4 6 10] [--t-end SECONDS] [--out DIR]
#
# (`--ws` and `--t-end` shorten it, e.g. for the tests; each 30 s run takes
# 2-10 s of wall time once the forms are compiled.)
#
# ## The benchmark
#
# * **Beam** (Simo & Vu-Quoc's data, scene `demos/spinup.toml`): length
#   L = 10 m, $EA$ = 2.8e7 N, $EI$ = 1.4e4 N m², $GA$ = 1e7 N, $\rho A$ =
#   1.2 kg/m, $\rho I$ = 6e-4 kg m. It is a Timoshenko beam in dolfmb, but
#   very slender: shear and rotatory inertia change its bending by 1e-5 to
#   5e-5.
#   Its first clamped-free bending frequency is
#   $\omega_1 = 1.8751^2\sqrt{EI/(\rho A L^4)}$ = 3.798 rad/s.
#
# * **Motion.** The base (the hub) is *prescribed*: body-1 axes turn about
#   the vertical z axis by
#
#   $$\theta(t) = \frac{\omega_s}{T_s}\Big[\frac{t^2}{2} + \Big(\frac{T_s}{2\pi}\Big)^2
#     \Big(\cos\frac{2\pi t}{T_s} - 1\Big)\Big]\ (t < T_s), \qquad
#     \theta(t) = \omega_s\,(t - T_s/2)\ (t \ge T_s),$$
#
#   $T_s$ = 15 s, so the spin rate $\Omega = \dot\theta$ rises smoothly from
#   0 to $\omega_s$ and the angular acceleration
#   $\alpha = \ddot\theta = (\omega_s/T_s)(1 - \cos 2\pi t/T_s)$ is a smooth
#   pulse, largest ($2\omega_s/T_s$) at $t = T_s/2$. The run lasts 30 s.
#
# * **Output.** $u_y(t)$: the in-plane tip deflection in the rotating body
#   frame (negative = lagging behind the hub).
#
# ## Why the paper's model diverges
#
# In the rotating frame a point of the centreline at $(x, u_y)$ feels the
# inertial loads of the frame's motion. To first order in $u_y$ the
# in-plane bending obeys
#
# $$\rho A\,(\ddot u_y - \Omega^2 u_y) - s\,(N u_y')' + EI\,u_y'''' = -\rho A\,\alpha\,x,
#   \qquad N(x) = \tfrac12\rho A\,\Omega^2 (L^2 - x^2),$$
#
# with clamped-free end conditions. The right-hand side is the lag load of
# the hub acceleration, $-\rho A\,\Omega^2 u_y$ the centrifugal force's
# component along $y$, which *softens* the beam, and $N$ the centrifugal
# tension, whose $(N u_y')'$ term *stiffens* it. The paper's model (energies
# quadratic in the small deflections, strain linear in them) has no
# second-order axial strain and hence no $N$: $s = 0$. Its first mode then
# has $\omega^2 = \omega_1^2 - \Omega^2$, and once $\Omega > \omega_1$ the
# deflection grows like $e^{\lambda t}$, $\lambda = \sqrt{\Omega^2 - \omega_1^2}$:
# a spurious instability of the model, not of the beam. With
# `geometric_stiffening = true`, dolfmb keeps the second-order part of the
# axial strain, $\varepsilon = u_x' + \tfrac12 u_y'^2$, and makes the
# centreline inextensible by a penalty: the axial force $N$ is then the
# constraint force the axial equation gives (here the centrifugal tension),
# and $s = 1$ comes out of the energy, derived rather than added. The
# frequency becomes $\omega^2 = \omega_1^2 + (k_S - 1)\,\Omega^2$, with
# Southwell coefficient $k_S > 1$, and the beam stays stiff at any rate.
#
# ## What is checked against what
#
# dolfmb solves the nonlinear finite-element model (Timoshenko fields on a
# 1-D mesh, generalised-alpha in time). The **independent reference** is the
# linear equation above, solved here in a few lines of numpy/scipy by a
# Ritz method (8 polynomials $\xi^2 P_k(2\xi - 1)$, $\xi = x/L$, with the
# rotatory inertia of the sections; the three lowest modes are integrated,
# modes 4-8 follow quasi-statically, which moves the peaks by less than
# 1e-9 m against integrating all eight, and so do 6 or 10 polynomials) and an explicit
# Runge-Kutta integrator (DOP853, rtol 1e-10). It shares nothing with
# dolfmb but the beam data. The two differ by the geometric terms of second
# order that the linear theory drops, of relative size $(u_y/L)^2$
# (1.6e-3 at $\omega_s$ = 4, 7e-3 at 10 rad/s).

# +
import argparse
import dataclasses
import math
import os
import pathlib
import sys
import time
import warnings

DEMO_START = time.perf_counter()
os.environ.setdefault("MPLBACKEND", "Agg")  # off-screen plotting; a choice already made wins

import dolfmb  # noqa: F401  first: with the DOLFINx wheel it loads the right PETSc before dolfinx

import numpy as np
from numpy.polynomial import Legendre, Polynomial
from scipy.integrate import solve_ivp
from scipy.linalg import eigh

from dolfmb.integrate import SolverError
from dolfmb.scene import load_scene
from dolfmb.simulate import PhysicsWarning, describe, first_bending_frequency, simulate

try:
    HERE = pathlib.Path(__file__).resolve().parent
except NameError:  # run as a notebook (jupytext): from the repository root or demos/
    HERE = pathlib.Path.cwd() / "demos" if (pathlib.Path.cwd() / "demos").is_dir() else pathlib.Path.cwd()

parser = argparse.ArgumentParser(description="Kane-Ryan-Banerjee spin-up demo of dolfmb.")
parser.add_argument("--ws", type=float, nargs="+", default=[4.0, 6.0, 10.0], metavar="RAD_PER_S",
                    help="final spin rates (default: 4 6 10)")
parser.add_argument("--t-end", type=float, default=None, metavar="SECONDS",
                    help="simulated time (default: solver.t_end of the scene, 30 s)")
parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("results"), metavar="DIR",
                    help="output directory (default: results/)")
args, unknown = parser.parse_known_args()
if unknown and "ipykernel" not in sys.modules:
    parser.error(f"unrecognized arguments: {' '.join(unknown)}")
if any(not (w > 0.0) for w in args.ws):
    parser.error("--ws: spin rates must be > 0")
# -

# ## The scenes
#
# `demos/spinup.toml` is the scene for $\omega_s$ = 4 rad/s with stiffening
# on; the other five are made from it with `dataclasses.replace` (which
# validates them again): the rate of the `spinup` law, and the model switch.
#
# The discretisation of the scene, 4 cells P2 and $\Delta t$ = 0.02 s, is the
# cheapest of `benchmarks/spinup_convergence.py` (cells 4/8/16 x P2/P3 x
# $\Delta t$ 0.02/0.01/0.005 s, stiffening on, to t = 10 s, Richardson
# estimates from successive levels): its peak deflections differ from the
# extrapolated ones by -8.6e-6 m at 4 rad/s and +4.5e-5 m at 10 rad/s, far
# inside the 1e-3 m aimed at, for 1.7-2.2 s of wall time per 10 s run.
# Observed orders: 2.0-2.2 in $\Delta t$ (2.6e-5 m from 0.02 to 0.01 s at
# 4 rad/s, 1.1e-5 m at 10), 3.7-4.0 in h for P2 (2.4e-5 / 2.9e-5 m from 4 to
# 8 cells), 5.9 for P3 (6e-7 m from 4 to 8 cells at 10 rad/s). Every run of
# the study is within 5e-5 m of the extrapolated peaks of the model,
#
# | $\omega_s$ (rad/s) | peak $u_y$ (m) | at t (s) | estimated error (m) |
# | --- | --- | --- | --- |
# | 4 | -0.400802 | 6.953 | 2e-6 |
# | 10 | -0.865876 | 6.469 | 6e-7 |
#
# (6 rad/s is not in the study; the demo's run gives -0.57591 m.)

# +
base_scene = load_scene(HERE / "spinup.toml")
if args.t_end is not None:
    if args.t_end < 10 * base_scene.solver.dt:
        parser.error(f"--t-end {args.t_end:g}: need at least 10 steps of {base_scene.solver.dt:g} s")
    base_scene = dataclasses.replace(base_scene, solver=dataclasses.replace(base_scene.solver, t_end=args.t_end))
out_dir = args.out
out_dir.mkdir(parents=True, exist_ok=True)
print(describe(base_scene))

beam = base_scene.bodies[0]
law0 = base_scene.base.attitude_law
Ts, t_end, dt = law0.ramp_time, base_scene.solver.t_end, base_scene.solver.dt
L, rhoA, EI, J_sec = beam.length, beam.rho * beam.A, beam.E * beam.Iz, beam.Jzz
assert tuple(base_scene.base.attitude_axis) == (0.0, 0.0, 1.0), "the beam must spin about body z (in-plane u_y)"


def spin_scene(ws: float, stiffening: bool):
    law = dataclasses.replace(law0, rate=ws)
    return dataclasses.replace(
        base_scene, name=f"spin-up ws = {ws:g} rad/s, stiffening {'on' if stiffening else 'off'}",
        model=dataclasses.replace(base_scene.model, geometric_stiffening=stiffening),
        base=dataclasses.replace(base_scene.base, attitude_law=law))


def hub_rate(t, ws):
    """Omega(t) and alpha(t) of the spin-up law, written out independently of dolfmb.laws."""
    t = np.asarray(t, dtype=float)
    ramp = t < Ts
    omega = np.where(ramp, ws / Ts * (t - Ts / (2 * np.pi) * np.sin(2 * np.pi * t / Ts)), ws)
    alpha = np.where(ramp, ws / Ts * (1 - np.cos(2 * np.pi * t / Ts)), 0.0)
    return omega, alpha


# the scene's law is the law written above
tt = np.linspace(0.0, t_end, 3001)
law_err = max(np.max(np.abs(hub_rate(tt, law0.rate)[0] - law0.rate_at(tt))),
              np.max(np.abs(hub_rate(tt, law0.rate)[1] - law0.accel_at(tt))))
if law_err > 1e-9:
    sys.exit(f"the scene's attitude law is not the Kane-Ryan-Banerjee spin-up (deviation {law_err:.1e})")
# -

# ## The independent reference: linear theory by the Ritz method
#
# With Ritz functions $\varphi_k$ and $u_y = \sum_k q_k\varphi_k$ the
# equation above becomes
# $M\ddot q + [K + \Omega^2(sG - M)]\,q = -\alpha f$ with
# $M = \int\rho A\varphi\varphi^T + \rho I\varphi'\varphi'^T$,
# $K = \int EI\varphi''\varphi''^T$, $G = \int \tfrac12\rho A(L^2 - x^2)\varphi'\varphi'^T$,
# $f = \int\rho A x\varphi + \rho I\,\varphi(L)$ (the hub acceleration also
# turns the sections). Its eigenvalues give $\omega_1$ (at rest) and the
# in-plane frequency in a steady spin, $\omega(\Omega)^2$ from
# $K + \Omega^2(G - M)$. In the modal coordinates of $(K, M)$ the three
# lowest modes are integrated, the higher ones (above 130 rad/s, while
# $\Omega \le$ 10 rad/s and the load varies over 15 s) follow
# quasi-statically.

# +
def ritz_matrices(n_basis: int = 8, n_gauss: int = 40):
    xg, wg = np.polynomial.legendre.leggauss(n_gauss)
    xi, w = (xg + 1) / 2, wg * L / 2
    x = L * xi
    basis = [Polynomial([0, 0, 1]) * Legendre.basis(k, domain=[0, 1]).convert(kind=Polynomial)
             for k in range(n_basis)]
    P = np.array([p(xi) for p in basis])
    D1 = np.array([p.deriv(1)(xi) for p in basis]) / L
    D2 = np.array([p.deriv(2)(xi) for p in basis]) / L**2
    M = (P * w * rhoA) @ P.T + (D1 * w * J_sec) @ D1.T
    K = (D2 * w * EI) @ D2.T
    G = (D1 * (w * rhoA * (L**2 - x**2) / 2)) @ D1.T
    tip = np.array([p(1.0) for p in basis])
    f = P @ (w * rhoA * x) + J_sec * tip
    return M, K, G, f, tip


RITZ = ritz_matrices()


def linear_frequency(Omega: float, stiffening: bool = True) -> float:
    """Lowest in-plane frequency (rad/s) of the linear theory in a steady spin (nan if unstable)."""
    M, K, G, _, _ = RITZ
    lam = eigh(K + Omega**2 * ((G if stiffening else 0 * G) - M), M, eigvals_only=True)[0]
    return math.sqrt(lam) if lam > 0 else math.nan


def linear_response(ws: float, stiffening: bool, t_end: float, n_dynamic: int = 3, grid: float = 1e-3):
    """Tip deflection u_y(t) of the linear theory on a grid of step ``grid``."""
    M, K, G, f, tip = RITZ
    w2, V = eigh(K, M)                               # V^T M V = I, V^T K V = diag(w2)
    Gm = V.T @ ((G if stiffening else 0 * G) - M) @ V
    fm, tm = V.T @ f, tip @ V
    d, r = slice(0, n_dynamic), slice(n_dynamic, len(w2))

    def condensed(omega, alpha, q):                  # quasi-static higher modes
        A = np.diag(w2[r]) + omega**2 * Gm[r, r]
        return -np.linalg.solve(A, alpha * fm[r] + omega**2 * (Gm[r, d] @ q))

    def rhs(t, y):
        omega, alpha = (float(v) for v in hub_rate(t, ws))
        q, v = y[:n_dynamic], y[n_dynamic:]
        qr = condensed(omega, alpha, q)
        return np.concatenate([v, -alpha * fm[d] - w2[d] * q - omega**2 * (Gm[d, d] @ q + Gm[d, r] @ qr)])

    sol = solve_ivp(rhs, (0.0, t_end), np.zeros(2 * n_dynamic), method="DOP853", rtol=1e-10, atol=1e-14,
                    dense_output=True)
    t = np.linspace(0.0, t_end, int(round(t_end / grid)) + 1)
    q = sol.sol(t)[:n_dynamic]
    omega, alpha = hub_rate(t, ws)
    A = np.diag(w2[r])[None] + omega[:, None, None] ** 2 * Gm[r, r][None]       # condensed(), vectorised
    b = alpha[:, None] * fm[r][None] + omega[:, None] ** 2 * (q.T @ Gm[r, d].T)
    return t, tm[d] @ q - np.einsum("j,tj->t", tm[r], np.linalg.solve(A, b[..., None])[..., 0])


omega_1 = linear_frequency(0.0)
omega_eb = first_bending_frequency(beam)
print(f"\nfirst bending frequency: {omega_1:.6f} rad/s (Ritz, with rotatory inertia), "
      f"{omega_eb:.6f} rad/s (clamped Euler-Bernoulli, dolfmb.simulate.first_bending_frequency)")
# -

# ## Simulations
#
# Six runs (three rates, stiffening on and off). `simulate` warns with a
# `PhysicsWarning` when stiffening is off and the spin comes within 10 % of
# the first bending frequency; the demo prints the warning. An unstiffened
# run may also end in a `SolverError` once the deflection is huge (Newton
# fails); the NPZ written up to then is kept and used. The divergence time is
# when $|u_y|$ first exceeds the beam length L (interpolated in
# $\log|u_y|$ between output samples).

# +
def first_exceed(t, u, level):
    """First time |u| exceeds level (log-linear interpolation between samples), or None."""
    a = np.abs(u)
    k = int(np.argmax(a > level))
    if a[k] <= level:
        return None
    if k == 0:
        return float(t[0])
    la, lb = math.log(max(a[k - 1], 1e-300)), math.log(a[k])
    return float(t[k - 1] + (t[k] - t[k - 1]) * (math.log(level) - la) / (lb - la))


def peak_of(t, u):
    """Signed value and time of the largest |u|, refined by a parabola through three samples."""
    k = int(np.argmax(np.abs(u)))
    if 0 < k < len(u) - 1:
        y0, y1, y2 = u[k - 1], u[k], u[k + 1]
        den = y0 - 2 * y1 + y2
        if den != 0.0 and abs(s := 0.5 * (y0 - y2) / den) <= 1.0:
            return float(y1 - 0.25 * (y0 - y2) * s), float(t[k] + s * (t[k + 1] - t[k]))
    return float(u[k]), float(t[k])


runs = {}
for ws in args.ws:
    for on in (True, False):
        scene = spin_scene(ws, on)
        tag = f"ws{ws:g}_{'on' if on else 'off'}"
        npz = out_dir / f"spinup_{tag}.npz"
        print(f"\nsimulating {scene.name}: {t_end:g} s, dt = {dt:g} s ...", flush=True)
        failure = None
        start = time.perf_counter()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", PhysicsWarning)
            try:
                res = simulate(scene, npz, progress=False)
            except SolverError as exc:
                failure = str(exc)
                with np.load(npz, allow_pickle=False) as data:
                    res = {k: data[k] for k in ("t", "tip_u")}
        wall = time.perf_counter() - start
        for w in caught:
            print(f"  {w.category.__name__}: {w.message}")
        if failure:
            print(f"  SolverError: {failure} (kept {res['t'][-1]:.3f} s of results)")
        t, u = res["t"], res["tip_u"][:, 0, 1]
        steps = int(round(t[-1] / dt))
        runs[(ws, on)] = {"t": t, "u": u, "wall": wall, "steps": steps, "failure": failure,
                          "warned": any(issubclass(w.category, PhysicsWarning) for w in caught)}
        print(f"  wrote {npz}: max |u_y| = {np.max(np.abs(u)):.4g} m, {wall:.1f} s wall, "
              f"{1e3 * wall / max(steps, 1):.2f} ms/step", flush=True)
# -

# ## The linear theory for the same cases
#
# The reference is evaluated on a 1 ms grid (about 1-2 s per run).

# +
ref = {}
start = time.perf_counter()
for ws in args.ws:
    for on in (True, False):
        ref[(ws, on)] = linear_response(ws, on, t_end)
print(f"\nlinear theory: {len(ref)} runs in {time.perf_counter() - start:.1f} s")
# -

# ## Key numbers
#
# For each rate: the peak deflection with stiffening (and the linear
# theory's), the time at which the unstiffened deflection passes L (and the
# theory's), the growth rate of the unstiffened deflection after the ramp
# (fitted to $\log|u_y|$ over the last half of $[T_s, t_{end}]$) against
# $\lambda = \sqrt{\omega_s^2 - \omega_1^2}$, and the cost of the runs
# (wall time, including the ~1 s build of the forms, and per step).

# +
def growth_rate(t, u, t0):
    """Slope of log|u| over t >= t0 (least squares), or None."""
    sel = (t >= t0) & np.isfinite(u) & (np.abs(u) > 0)
    if sel.sum() < 10:
        return None
    return float(np.polyfit(t[sel], np.log(np.abs(u[sel])), 1)[0])


summary = {}
for ws in args.ws:
    on, off = runs[(ws, True)], runs[(ws, False)]
    tr_on, ur_on = ref[(ws, True)]
    tr_off, ur_off = ref[(ws, False)]
    peak, t_peak = peak_of(on["t"], on["u"])
    peak_ref, t_peak_ref = peak_of(tr_on, ur_on)
    t_div = first_exceed(off["t"], off["u"], L)
    if t_div is None and off["failure"]:
        t_div = float(off["t"][-1])                   # Newton failed before |u_y| reached L
    t_div_ref = first_exceed(tr_off, ur_off, L)
    t_fit = Ts + 0.5 * (t_end - Ts)
    lam_th = math.sqrt(ws**2 - omega_1**2) if ws > omega_1 else None
    lam = (growth_rate(off["t"], off["u"], t_fit)
           if lam_th is not None and t_end > Ts + 4.0 and not off["failure"] else None)
    summary[ws] = {"peak": peak, "t_peak": t_peak, "peak_ref": peak_ref, "t_peak_ref": t_peak_ref,
                   "t_div": t_div, "t_div_ref": t_div_ref, "lam": lam, "lam_th": lam_th}


def fmt(v, spec):
    """format(v, spec), or a dash as wide as the field for a missing value."""
    width = int(spec.split(".")[0] or 0)
    return "-".rjust(width) if v is None else format(v, spec)


print("\n--- key numbers (u_y: in-plane tip deflection in the rotating frame) ---")
hdr = (f"{'ws':>5} | {'peak u_y on':>11} {'at t':>6} {'linear':>9} {'diff':>9} | {'t_div off':>9} "
       f"{'linear':>7} {'growth':>7} {'sqrt(ws2-w1^2)':>14} | {'wall on':>7} {'off':>5} {'ms/step on':>10} {'off':>5}")
print(hdr)
print("-" * len(hdr))
for ws, s in summary.items():
    on, off = runs[(ws, True)], runs[(ws, False)]
    print(f"{ws:5g} | {s['peak']:+11.5f} {s['t_peak']:6.2f} {s['peak_ref']:+9.5f} {s['peak'] - s['peak_ref']:+9.1e} | "
          f"{fmt(s['t_div'], '9.2f')}{'*' if off['failure'] else ' '}{fmt(s['t_div_ref'], '6.2f')} "
          f"{fmt(s['lam'], '7.3f')} {fmt(s['lam_th'], '14.3f')} | {on['wall']:7.1f} {off['wall']:5.1f} "
          f"{1e3 * on['wall'] / on['steps']:10.2f} {1e3 * off['wall'] / off['steps']:5.2f}")
print(f"(m, s, 1/s; L = {L:g} m; * = the run ended in a SolverError; first bending frequency "
      f"omega_1 = {omega_1:.4f} rad/s)")
print(f"demo wall time so far {time.perf_counter() - DEMO_START:.1f} s")
# -

# ## The picture
#
# One panel per rate: the spin rate $\Omega(t)$ against $\omega_1$ on top,
# $u_y(t)$ below, with stiffening on (blue) and off (red), the linear theory
# in black (dashed: on, dotted: off). The $u_y$ axis is linear within ±1 m
# and logarithmic beyond (symlog) down to -1e4 m, so the bounded curves stay
# readable and the divergence shows as the red curve leaving the axis (the
# triangle: $|u_y| = L$); the dotted vertical line marks $T_s$, the grey one
# the time at which $\Omega$ passes $\omega_1$.

# +
import matplotlib  # noqa: E402

matplotlib.use(os.environ.get("MPLBACKEND", "Agg"))
import matplotlib.pyplot as plt  # noqa: E402


def crossing_time(ws):
    """When Omega(t) first reaches omega_1 (None if never)."""
    if ws <= omega_1:
        return None
    om = hub_rate(tt_fine, ws)[0]
    return float(tt_fine[np.argmax(om >= omega_1)])


tt_fine = np.linspace(0.0, max(t_end, Ts), 30001)
n = len(args.ws)
fig, axes = plt.subplots(2, n, figsize=(max(4.6 * n + 0.6, 9.0), 6.8), sharex=True, squeeze=False,
                         gridspec_kw={"height_ratios": [1, 3]})
CLIP = 1e4


def clipped(u):
    """u with the values beyond the axis range left out (the curve leaves the axis)."""
    return np.where(np.abs(u) <= 2 * CLIP, u, np.nan)


for j, ws in enumerate(args.ws):
    ax_w, ax = axes[0, j], axes[1, j]
    tc = crossing_time(ws)
    ax_w.plot(tt_fine, hub_rate(tt_fine, ws)[0], color="k", lw=1.2, label=r"spin rate $\Omega$")
    ax_w.axhline(omega_1, color="0.5", lw=1, ls="--", label=r"$\omega_1$")
    ax_w.set_title(rf"$\omega_s$ = {ws:g} rad/s")
    ax_w.set_xlim(0.0, t_end)
    ax_w.set_ylim(0.0, 1.1 * max(ws, omega_1))
    on, off = runs[(ws, True)], runs[(ws, False)]
    s = summary[ws]
    ax.plot(off["t"], clipped(off["u"]), color="tab:red", lw=1.6, label="stiffening off (paper's model)")
    ax.plot(on["t"], on["u"], color="tab:blue", lw=1.6, label="stiffening on")
    tr, ur = ref[(ws, True)]
    ax.plot(tr, ur, color="k", lw=0.8, ls="--", label="linear theory (Ritz), on")
    tr, ur = ref[(ws, False)]
    ax.plot(tr, clipped(ur), color="k", lw=0.8, ls=":", label="linear theory, off")
    ax.set_yscale("symlog", linthresh=1.0, linscale=3.0)
    ax.set_ylim(-CLIP, 0.6)
    ticks = [-1e4, -1e3, -1e2, -1e1, -1.0, -0.75, -0.5, -0.25, 0.0, 0.25, 0.5]
    ax.set_yticks(ticks, [f"{v:g}" if abs(v) < 10 else f"$-10^{{{int(round(math.log10(-v)))}}}$" for v in ticks])
    for a in (ax_w, ax):
        if Ts < t_end:
            a.axvline(Ts, color="k", lw=0.8, ls=":")
        if tc is not None and tc < t_end:
            a.axvline(tc, color="0.6", lw=0.8)
    if s["t_div"] is not None:
        ax.plot([s["t_div"]], [-L if off["u"][np.argmax(np.abs(off["u"]) > L)] < 0 else L], "v", color="tab:red")
        ax.annotate(f"off: $|u_y| > L$ at {s['t_div']:.2f} s\n$|u_y({off['t'][-1]:.0f}$ s$)|$ = "
                    f"{abs(off['u'][-1]):.1e} m", xy=(0.65, 0.04), xycoords="axes fraction", fontsize=8,
                    color="tab:red")
    ax.annotate(f"peak (on) {s['peak']:+.3f} m at {s['t_peak']:.2f} s", xy=(0.03, 0.93), xycoords="axes fraction",
                fontsize=8, color="tab:blue")
    ax.set_xlabel("t (s)")
    ax.grid(True, which="major", lw=0.3)
axes[0, 0].set_ylabel("rad/s")
axes[1, 0].set_ylabel(r"tip deflection $u_y$ in the rotating frame (m)")
axes[0, 0].legend(fontsize=8, loc="lower right")
handles, labels = axes[1, 0].get_legend_handles_labels()
fig.legend(handles, labels, loc="lower center", ncol=4 if n > 1 else 2, fontsize=9, frameon=False)
fig.suptitle(f"Kane-Ryan-Banerjee spin-up with dolfmb: {L:g} m beam, $T_s$ = {Ts:g} s\n"
             r"($u_y$ axis linear within ±1 m, logarithmic beyond)", fontsize=11)
fig.tight_layout(rect=(0, 0.08 if n == 1 else 0.05, 1, 1))
png = out_dir / "spinup.png"
fig.savefig(png, dpi=110)
plt.close(fig)
print(f"\nwrote {png}")
# -

# ## Checks
#
# Each check compares numbers of these runs with something they must
# satisfy and fails the demo (exit status 1) if they do not; a check that
# needs a longer run than `--t-end` says so and is skipped.
#
# ### 1. Without stiffening the deflection diverges, as the linear theory says
#
# For every rate above $\omega_1$, $|u_y|$ of the unstiffened run must pass
# L (or Newton must fail on the way), and not before the spin has passed
# $\omega_1$: below it the unstiffened beam is a stable oscillator with a
# positive (softened) stiffness. The time must agree with the linear theory
# to 0.02 s, half the output interval: without stiffening the
# finite-element model *is* linear in the deflections (prescribed base,
# energies quadratic in them), so the two solve the same equation, and the
# log-linear interpolation between samples is exact for exponential growth
# (measured differences: 2e-3 s and less). After the ramp the spin is
# constant and the growth rate of $\log|u_y|$ must be
# $\lambda = \sqrt{\omega_s^2 - \omega_1^2}$ to 1 %. Measured: -6.9e-4,
# +6.6e-4 and +2.9e-3 at 4, 6 and 10 rad/s; the last is the time
# discretisation, $(\lambda\Delta t)^2/12$ = 2.9e-3 at $\lambda\Delta t$ =
# 0.185 as for the trapezoidal rule (the Ritz and finite-element $\omega_1$ agree to 1e-5, which moves
# $\lambda$ by 1e-4 at 4 rad/s).

# +
failures = []


def check(name: str, ok: bool, detail: str) -> None:
    print(f"[{'PASS' if ok else 'FAIL'}] {name}: {detail}")
    if not ok:
        failures.append(name)


def skip(name: str, why: str) -> None:
    print(f"[SKIP] {name}: {why}")


print("\n--- checks ---")
for ws, s in summary.items():
    name = f"1. unstiffened diverges, ws = {ws:g}"
    off = runs[(ws, False)]
    tc = crossing_time(ws)
    if ws <= omega_1:
        ok = s["t_div"] is None and s["t_div_ref"] is None
        check(name, ok, f"ws <= omega_1 = {omega_1:.3f} rad/s: no divergence expected; "
              f"max |u_y| = {np.max(np.abs(off['u'])):.3g} m")
        continue
    if s["t_div_ref"] is None or s["t_div_ref"] > t_end - 0.5:
        skip(name, f"the linear theory diverges at t = {fmt(s['t_div_ref'], '.2f')} s; run longer than "
             f"{t_end:g} s to see it")
        continue
    if s["t_div"] is None:
        check(name, False, f"|u_y| stays below L = {L:g} m up to {t_end:g} s (theory: passes L at "
              f"{s['t_div_ref']:.2f} s)")
        continue
    ok = s["t_div"] > tc and abs(s["t_div"] - s["t_div_ref"]) <= 0.02
    detail = (f"|u_y| > L at t = {s['t_div']:.3f} s{' (SolverError)' if off['failure'] else ''}, after Omega "
              f"passes omega_1 at {tc:.2f} s; linear theory {s['t_div_ref']:.3f} s (tolerance 0.02 s)")
    if s["lam"] is not None:
        err = s["lam"] / s["lam_th"] - 1
        ok = ok and abs(err) <= 0.01
        detail += (f"; growth rate after the ramp {s['lam']:.4f} 1/s vs sqrt(ws^2 - omega_1^2) = "
                   f"{s['lam_th']:.4f} 1/s ({err:+.1e}, tolerance 1e-2)")
    else:
        detail += "; growth rate not checked (needs t_end > Ts + 4 s and no SolverError)"
    check(name, ok, detail)
# -

# ### 2. With stiffening the deflection stays bounded
#
# A bound that needs no simulation: under the lag load $\rho A\alpha x$ the
# cantilever at rest deflects by $u_{qs} = 11\rho A\,\alpha_{max} L^5/(120\,EI)$
# statically ($\alpha_{max} = 2\omega_s/T_s$ at $t = T_s/2$; 0.419 m at
# 4 rad/s, 1.048 m at 10). The spin only adds stiffness: $G - M$ is positive
# semi-definite, because the smallest eigenvalue of
# $-(\tfrac12(L^2 - x^2)\varphi')' = \lambda\varphi$, $\varphi(0) = 0$, is
# $\lambda = 1$ (odd Legendre polynomials, the lowest is $\varphi = x$,
# not a clamped shape); so $K + \Omega^2(G - M) \ge K$, and the first mode,
# which carries nearly all the tip deflection under this load, gets stiffer
# (Southwell coefficient $k_S > 1$, check 4). The load is a $1 - \cos$ pulse
# of length $T_s$, $\tau = \omega_1 T_s/(2\pi)$ = 9.1 periods of the
# first mode, and an undamped oscillator under such a pulse exceeds its
# static response by at most $1/(\tau^2 - 1)$ = 1.2 % (its residual
# vibration after the pulse has amplitude $|\sin\pi\tau|/(\tau^2 - 1)$ of
# the static peak). With 2 % for the second-order terms that gives the bound
# $1.1\,u_{qs}$ with room to spare, and after the ramp
# $\max_{t > T_s}|u_y| \le 2 u_{qs}/(\tau^2 - 1)$ (a factor 2 because the
# frequency rises during the ramp, which moves $\tau$; measured 0.25-0.39 of
# this bound). Measured peaks: 0.96 $u_{qs}$ at 4 rad/s, 0.83 at 10.

# +
M_, K_, G_, _, _ = RITZ
gm_min = float(eigh(G_ - M_, M_, eigvals_only=True)[0])
tau = omega_1 * Ts / (2 * np.pi)
for ws, s in summary.items():
    name = f"2. stiffened stays bounded, ws = {ws:g}"
    on = runs[(ws, True)]
    u_qs = 11 * rhoA * (2 * ws / Ts) * L**5 / (120 * EI)
    if on["failure"]:
        check(name, False, f"the stiffened run failed: {on['failure']}")
        continue
    peak_abs = float(np.max(np.abs(on["u"])))
    ok = peak_abs <= 1.1 * u_qs and gm_min >= 0
    detail = (f"max |u_y| = {peak_abs:.4f} m <= 1.1 u_qs = {1.1 * u_qs:.4f} m (u_qs = {u_qs:.4f} m; "
              f"smallest eigenvalue of G - M in the Ritz basis, relative to M: {gm_min:.3f} >= 0)")
    if t_end > Ts + 2 * np.pi / omega_1:
        late = float(np.max(np.abs(on["u"][on["t"] >= Ts])))
        bound = 2 * u_qs / (tau**2 - 1)
        ok = ok and late <= bound
        detail += f"; after the ramp max |u_y| = {late:.2e} m <= 2 u_qs/(tau^2 - 1) = {bound:.2e} m (tau = {tau:.2f})"
    check(name, ok, detail)
# -

# ### 3. The peak deflection agrees with the linear theory to second order
#
# The finite-element peak must equal the linear theory's to within
# $2\,(u_y/L)^2|u_y|$, twice the size of the geometric terms the linear
# theory drops, plus 1e-4 m for the rest: the discretisation (the
# convergence study puts the default's error at 9e-6 and 4.5e-5 m) and the
# shear flexibility that the Euler-Bernoulli reference leaves out,
# $3.6\,EI/(GAL^2)$ = 5e-5 of the deflection. A missing or wrong stiffening
# term is an O(1) change: the tension lowers the peak by 5 % at 4 rad/s and
# by 18 % at 10 rad/s, against tolerances of 0.35 % and 1.5 %. Measured:
# differences of 0.73, 0.79 and 0.94 $(u_y/L)^2|u_y|$ at 4, 6 and 10 rad/s
# (1.2e-3 of the peak at 4 rad/s, 7.1e-3 at 10), the finite-element beam
# lagging more. That they are of second order was confirmed by making the
# beam stiffer (not part of the demo): with $EI$ and $GA$ x4 at 4 rad/s the
# peak falls to 0.104 m and the relative difference to 1.2e-4 (from
# 1.2e-3), about $(u_y/L)^2$ again; with x16, 7e-5, the shear term above.

# +
for ws, s in summary.items():
    name = f"3. peak vs linear theory, ws = {ws:g}"
    if s["t_peak_ref"] > t_end - 0.5 or runs[(ws, True)]["failure"]:
        skip(name, f"the peak is at t = {s['t_peak_ref']:.2f} s; run longer than {t_end:g} s")
        continue
    diff = s["peak"] - s["peak_ref"]
    second = (s["peak"] / L) ** 2 * abs(s["peak"])
    tol = 2 * second + 1e-4
    check(name, abs(diff) <= tol,
          f"peak u_y = {s['peak']:+.5f} m at {s['t_peak']:.2f} s, theory {s['peak_ref']:+.5f} m at "
          f"{s['t_peak_ref']:.2f} s: difference {diff:+.2e} m = {diff / second:+.2f} (u_y/L)^2 |u_y| "
          f"(tolerance {tol:.1e} m)")
# -

# ### 4. After the ramp the beam vibrates at the stiffened frequency
#
# Once the spin is constant the stiffened beam vibrates about $u_y = 0$ with
# the small residual of the ramp, at the in-plane frequency of the steady
# spin, $\omega(\omega_s)^2 = \omega_1^2 + (k_S - 1)\,\omega_s^2$ from the Ritz
# eigenproblem. Without stiffening there would be no frequency at all
# ($\omega_1^2 - \omega_s^2 < 0$). The frequency is measured from the zero
# crossings of $u_y$ for $t > T_s + 1$ s and must agree to 1 %
# (generalised-alpha at $\omega\Delta t$ = 0.08-0.11 shifts it by about
# 1e-3; the zero crossings, interpolated linearly between samples 0.04 s
# apart, by less).

# +
def zero_crossing_frequency(t, u, t0):
    """Angular frequency from the zero crossings of u over t >= t0 (None if fewer than 6)."""
    sel = t >= t0
    t, u = t[sel], u[sel]
    k = np.flatnonzero(np.sign(u[1:]) * np.sign(u[:-1]) < 0)
    if len(k) < 6:
        return None
    tz = t[k] - u[k] * (t[k + 1] - t[k]) / (u[k + 1] - u[k])
    return float(np.pi * (len(tz) - 1) / (tz[-1] - tz[0]))


for ws, s in summary.items():
    name = f"4. residual vibration at the stiffened frequency, ws = {ws:g}"
    on = runs[(ws, True)]
    w_th = linear_frequency(ws)
    if t_end < Ts + 1.0 + 4 * 2 * np.pi / w_th or on["failure"]:
        skip(name, f"needs t_end >= Ts + 1 s + 4 periods = {Ts + 1.0 + 8 * np.pi / w_th:.1f} s")
        continue
    w_fe = zero_crossing_frequency(on["t"], on["u"], Ts + 1.0)
    w_ref = zero_crossing_frequency(*ref[(ws, True)], Ts + 1.0)
    if w_fe is None:
        check(name, False, "fewer than 6 zero crossings after the ramp")
        continue
    err = w_fe / w_th - 1
    kS = 1 + (w_th**2 - omega_1**2) / ws**2
    check(name, abs(err) <= 0.01,
          f"omega = {w_fe:.4f} rad/s from {on['t'][-1] - Ts - 1:.0f} s of zero crossings vs "
          f"sqrt(omega_1^2 + (k_S - 1) ws^2) = {w_th:.4f} rad/s ({err:+.1e}; k_S = {kS:.4f}; the theory's "
          f"own signal gives {fmt(w_ref, '.4f')} rad/s; unstiffened: omega_1^2 - ws^2 = {omega_1**2 - ws**2:.2f})")
# -

# ### 5. The warning
#
# Every unstiffened run with a rate within 10 % of $\omega_1$ or above must
# have raised the `PhysicsWarning` (printed above), and no stiffened run.

# +
expected = {(ws, on): (not on) and ws >= 0.9 * omega_eb for ws in args.ws for on in (True, False)}
wrong = [k for k, e in expected.items() if runs[k]["warned"] != e]
check("5. PhysicsWarning", not wrong,
      f"raised for {sorted(ws for (ws, on), r in runs.items() if r['warned'])} rad/s unstiffened, expected "
      f"{sorted(ws for (ws, on), e in expected.items() if e)}" + (f"; wrong for {wrong}" if wrong else ""))

print(f"\ndemo wall time {time.perf_counter() - DEMO_START:.1f} s")
if failures:
    print(f"{len(failures)} check(s) failed: {', '.join(failures)}")
    sys.exit(1)
print("all checks passed")
# -
