# ---
# jupyter:
#   jupytext:
#     formats: py:light
#     text_representation:
#       extension: .py
#       format_name: light
# ---

# # A controlled 90° slew of a hub with a flexible boom
#
# A spacecraft-like plant - a rigid hub turning about z, carrying a flexible
# aluminium boom - must turn by 90° in a few seconds and stop without leaving
# the boom ringing. This demo
#
# 1. linearises the plant about rest with `dolfmb.statespace.linearize`,
#    lists its lowest modes and truncates the model to the rigid-body pair and
#    the two lowest vibration modes (6 states instead of 122);
# 2. designs an LQR on that reduced model, with the boom's vibration in the cost;
# 3. runs the controller on the full *nonlinear* model, as a torque callback
#    `f(t, state)` that sees only what sensors would measure: the hub angle and
#    rate and the boom's tip deflection, rotation and their rates;
# 4. compares it with an open-loop bang-bang torque and a rigid-body PD
#    controller, and plots hub angle, tip deflection and torque;
# 5. checks its own numbers (the checks are listed at the end).
#
#     python demos/controlled_slew.py [--t-end SECONDS] [--out DIR]
#
# `--t-end` shortens the simulations (the tests run it that way); the checks
# that need the whole 8 s (settling, residual vibration) then say SKIP. The
# plant is the scene `demos/controlled_slew.toml`, with zero hub torque: a
# controller is a Python callable and so cannot live in a TOML file. Its modes
# can be listed and drawn from the command line too:
#
#     dolfmb modes demos/controlled_slew.toml -n 6 --png results/modes
#
# ## The plant
#
# * **Hub.** A rigid body (20 kg, $J_{zz}$ = 1.5 kg m², centre of mass on the
#   axis) on a revolute ground hinge about the inertial z axis: angle
#   $\theta$, the only rigid degree of freedom. The hinge torque $\tau$ is the
#   control input (`joint1.torque1` in the linear model).
# * **Boom.** A Timoshenko beam clamped to the hub at $r$ = 0.3 m (a `fixed`
#   joint): a 50 mm x 5 mm aluminium strip, $L$ = 1.8 m, thin in the slew plane,
#   so its in-plane bending ($u_y$, $\psi_z$, $EI_z$ = 36.5 N m²) is soft and the
#   out-of-plane bending and torsion are ~100 times stiffer. Light
#   stiffness-proportional damping $\beta K$ ($\zeta_n = \beta\omega_n/2$, 0.12 % in
#   the first mode). 6 quadratic elements.
# * **Equations.** dolfmb's hybrid equations (Meirovitch & Stemple): the hub
#   angle and rate, the boom's elastic fields $u_y, u_z, \psi_x, \psi_y, \psi_z$
#   in the boom's floating frame and their rates, monolithic, first order.
#   Nothing is linearised in the simulations: centrifugal and Coriolis terms
#   of the slew are in them.
#
# The rigid-body equivalent is one body of inertia
#
# $$J = J_{zz,\rm hub} + \rho A\,\frac{(r+L)^3 - r^3}{3} + \rho I_z L,$$
#
# about the axis, and a torque $\tau$ turns it as $J\ddot\theta = \tau$.

# +
import argparse
import dataclasses
import itertools
import math
import os
import pathlib
import sys
import time

DEMO_START = time.perf_counter()

# Off-screen rendering: VTK through EGL, matplotlib through Agg (a choice
# already made, e.g. by the Makefile, wins).
os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")
os.environ.setdefault("MPLBACKEND", "Agg")

import dolfmb  # noqa: F401  first: it loads the right PETSc before dolfinx

import numpy as np
import scipy.linalg
from scipy.integrate import solve_ivp
from dolfmb import statespace, viz
from dolfmb.scene import load_scene
from dolfmb.simulate import describe, simulate

try:
    HERE = pathlib.Path(__file__).resolve().parent
except NameError:  # as a notebook (jupytext): from the repository root or demos/
    HERE = pathlib.Path.cwd() / "demos" if (pathlib.Path.cwd() / "demos").is_dir() else pathlib.Path.cwd()

parser = argparse.ArgumentParser(description="Controlled slew of a hub with a flexible boom (dolfmb demo).")
parser.add_argument("--t-end", type=float, default=None, metavar="SECONDS",
                    help="simulated time of every run (default: solver.t_end of the scene, 8 s)")
parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("results"), metavar="DIR",
                    help="output directory (default: results/)")
args, unknown = parser.parse_known_args()
if unknown and "ipykernel" not in sys.modules:
    parser.error(f"unrecognized arguments: {' '.join(unknown)}")

scene = load_scene(HERE / "controlled_slew.toml")
if args.t_end is not None:
    if args.t_end < 10 * scene.solver.dt:
        parser.error(f"--t-end {args.t_end:g}: at least 10 steps of {scene.solver.dt:g} s")
    scene = dataclasses.replace(scene, solver=dataclasses.replace(scene.solver, t_end=args.t_end))
out_dir = args.out
out_dir.mkdir(parents=True, exist_ok=True)
print(describe(scene))

hub, boom = scene.bodies
BOOM = scene.bodies.index(boom)
TIP = f"tip{BOOM + 1}"                   # the boom's tip slot in the feedback state
T_END, DT = scene.solver.t_end, scene.solver.dt
THETA_REF = math.pi / 2                  # rad: the slew
SETTLE_TOL = 0.01 * THETA_REF            # rad: settled = within 1 % of the slew (0.9 deg) from then on
RESIDUAL_WINDOW = 2.0                    # s: residual vibration = max |u_y| over the last 2 s
FULL_T_END = 8.0                         # s: the checks on settling need the whole run
full_run = T_END >= FULL_T_END - 1e-9

r_root = hub.next_hinge[0]
J_rigid = (hub.inertia[2][2] + boom.rho * boom.A * ((r_root + boom.length) ** 3 - r_root**3) / 3
           + boom.Jzz * boom.length)
print(f"\nrigid-body equivalent: J = {J_rigid:.6f} kg m^2 about the slew axis")
# -

# ## 1. The linear model, its modes, a reduced model
#
# `linearize` holds the rigid motion of the scene's initial state (here: rest
# at $\theta = 0$), solves for the elastic state (here: undeformed) and
# differentiates the residual $F(\dot y, y, u) = 0$ there:
#
# $$E\,\dot x = A_d\,x + B_d\,u,\qquad y = C\,x,$$
#
# with $x$ the deviation of all 122 free unknowns. With rotatory inertia $E$ is
# regular and the model has the state form $A = E^{-1}A_d$, $B = E^{-1}B_d$.
# The outputs are named: `joint1.theta1`, `joint1.dtheta1` (hub angle and
# rate), `boom.tip.u_y`, `boom.tip.psi_z` (tip deflection and rotation, boom
# axes), tip positions, and the scene's sensors, here the tip rates
# `sensor.tip_uy_rate`, `sensor.tip_psiz_rate`.
#
# The hub angle is cyclic (no spring): it gives a double zero root, the rigid
# rotation. So the plant is the same linear system about every hub angle, and
# rest at $\theta = \pi/2$ is an equilibrium of it just as rest at 0 is.
#
# A constant torque spins the rigid part up as $1/(Js^2)$: the transfer
# function from $\tau$ to $\theta$ must satisfy $s^2 G_\theta(s) \to 1/J$ for
# $s \to 0$, which checks the linear model against the closed form above.

# +
start = time.perf_counter()
model = statespace.linearize(scene)
lin_wall = time.perf_counter() - start
n_full = model.A.shape[0]
print(f"\nlinear model: {n_full} states, inputs {model.input_names}, {len(model.output_names)} outputs "
      f"({lin_wall:.1f} s)")
assert model.input_names == ["joint1.torque1"], model.input_names

found = statespace.modes(model, 6)
print(f"zero roots: {found.zero_roots} (the rigid rotation)")
print(f"{'mode':>4} {'f [Hz]':>9} {'omega [rad/s]':>14} {'zeta':>9}")
for k, (w, z) in enumerate(zip(found.frequency, found.damping_ratio)):
    print(f"{k + 1:>4} {w / (2 * np.pi):9.4f} {w:14.4f} {z:9.2e}")
omega1 = float(found.frequency[0])


def transfer(A, B, c_row, s):
    """c (sI - A)^-1 b at the complex frequency s."""
    return complex(c_row @ np.linalg.solve(s * np.eye(A.shape[0]) - A, B[:, 0]))


def out_row(name):
    return model.output_names.index(name)


S_SMALL = 1e-4  # 1/s, far below the first mode (11.7 rad/s) and far above round-off
J_linear = 1.0 / (S_SMALL**2 * transfer(model.A, model.B, model.C[out_row("joint1.theta1")], S_SMALL)).real
# the tip deflection per unit torque at zero frequency: the boom's quasi-static lag under the
# uniform angular acceleration tau/J (no rigid part: u_y is measured in the boom's own axes)
uy_static = transfer(model.A, model.B, model.C[out_row("boom.tip.u_y")], S_SMALL).real
print(f"1/(s^2 G_theta(s)) at s = {S_SMALL:g}: {J_linear:.6f} kg m^2;  "
      f"static tip deflection {1e3 * uy_static:.3f} mm per N m")
# -

# **Modal truncation.** `truncate(model, k)` keeps the zero roots and the $k$
# lowest vibration modes (spectral projection onto their invariant subspace)
# and returns a bound on what it drops: the 2-norm of the neglected modes'
# static contribution $C_n A_n^{-1} B_n$ (over all outputs, so in mixed units:
# metres, radians and their rates per N m).

# +
K_MODES = 2
reduced, bound = statespace.truncate(model, K_MODES)
Ar, Br, Cr = reduced.A, reduced.B, reduced.C
n_red = Ar.shape[0]
print(f"\nreduced model: {n_red} states (rigid pair + {K_MODES} vibration modes) instead of {n_full}; "
      f"static error bound {bound:.3e}")
J_reduced = 1.0 / (S_SMALL**2 * transfer(Ar, Br, Cr[out_row("joint1.theta1")], S_SMALL)).real
# -

# ## 2. What the controller can measure, and the reduced state from it
#
# A torque callback `f(t, state)` receives the hinge angle and rate and the
# tip values and rates of each flexible body (`Integrator.joint_state`): for
# the boom $(u_y, u_z, \psi_x, \psi_y, \psi_z)$ and their rates. Of these
# six are in the slew plane,
#
# $$y_m = (\theta,\ \dot\theta,\ u_y(L),\ \psi_z(L),\ \dot u_y(L),\ \dot\psi_z(L)),$$
#
# and their rows of the reduced output matrix give $y_m = C_m z$ with a square
# $C_m$ (6 x 6): as many independent measurements as reduced states, so
# $z = C_m^{+} (y_m - y_{m,0})$ reconstructs the state exactly - for the
# reduced model. On the plant the measurements also contain the modes the
# model dropped; these leak into the estimate (*spillover*, below).
#
# The tip rates are not among the standard outputs; the two `[[sensors]]` of
# the scene (`rate = true`, at $x = L$) make them outputs. We check that their
# rows are exactly the rows of the tip-rate unknowns, i.e. the numbers the
# callback receives.

# +
MEASURED = ["joint1.theta1", "joint1.dtheta1", "boom.tip.u_y", "boom.tip.psi_z",
            "sensor.tip_uy_rate", "sensor.tip_psiz_rate"]
rows = [out_row(n) for n in MEASURED]
C_m = Cr[rows]
P_m = np.linalg.pinv(C_m)
y_m0 = (model.C @ model.x0)[rows]          # the measurements at the operating point (rest: zero)
sensor_error = 0.0
for sensor, state in (("sensor.tip_uy_rate", "boom.tip.u_y_rate"), ("sensor.tip_psiz_rate", "boom.tip.psi_z_rate")):
    unit = np.zeros(n_full)
    unit[model.state_names.index(state)] = 1.0
    sensor_error = max(sensor_error, float(np.abs(model.C[out_row(sensor)] - unit).max()))
sv = np.linalg.svd(C_m, compute_uv=False)
reconstruction_error = float(np.abs(P_m @ C_m - np.eye(n_red)).max())
print(f"\nmeasurement matrix C_m: {C_m.shape}, singular values {np.array2string(sv, precision=3)}, "
      f"condition {sv[0] / sv[-1]:.2f}")

tip_fields = ("u_y", "u_z", "psi_x", "psi_y", "psi_z")  # the boom's tip values (torsion on, no axial)
I_UY, I_PSIZ = tip_fields.index("u_y"), tip_fields.index("psi_z")


def measure(state) -> np.ndarray:
    """y_m from the feedback state of Integrator.joint_state."""
    joint, tip = state["joint1"], state[TIP]
    assert tip["fields"] == tip_fields, tip["fields"]
    return np.array([joint["angles"][0], joint["rates"][0], tip["values"][I_UY], tip["values"][I_PSIZ],
                     tip["rates"][I_UY], tip["rates"][I_PSIZ]])
# -

# ## 3. The LQR
#
# The regulator minimises
#
# $$\int_0^\infty \big(e^T W e + \tau^2/\tau_{\max}^2\big)\,dt,\qquad e = y_m - y_{\rm ref},$$
#
# with Bryson's rule for the weights: $W = {\rm diag}(1/e_{i,\max}^2)$ with the
# largest acceptable values 10° of hub angle error, 0.2 rad/s of hub rate,
# 20 mm of tip deflection and 20 mm/s of tip deflection rate (the tip rotation
# and its rate are not weighted), and $\tau_{\max}$ = 2 N m. In reduced
# coordinates $Q = C_m^T W C_m$, $R = 1/\tau_{\max}^2$, and with the
# stabilising solution $X$ of the Riccati equation
#
# $$A_r^T X + X A_r - X B_r R^{-1} B_r^T X + Q = 0$$
#
# (`scipy.linalg.solve_continuous_are`) the gain is $K = R^{-1} B_r^T X$. The
# target, rest at $\theta = \pi/2$, is the reduced state
# $z_{\rm ref} = C_m^{+}\,(\pi/2, 0, 0, 0, 0, 0)$ (an equilibrium: the
# rotation is cyclic), and the torque is saturated at $\pm$2 N m:
#
# $$\tau = {\rm sat}\big(-K (z - z_{\rm ref})\big) = {\rm sat}\big(-K C_m^{+} (y_m - y_{m,0} - y_{\rm ref})\big),$$
#
# a static output feedback with the six gains $G = K C_m^+$.
#
# **Spillover.** The gain is designed for 6 states but acts on 122. The
# closed loop of the *full* linear model, $A - B G C_{m,\rm full}$, tells
# whether the neglected modes stay stable. We compute it for this design and,
# for comparison, for the same weights on a model with one vibration mode
# ($k = 1$, measuring $\theta, \dot\theta, u_y, \dot u_y$): there the 8.2 Hz
# mode the model lacks is driven unstable. With $k = 2$ the loop is stable; it
# relies on the light material damping in the high modes (without any
# damping, spillover destabilises very high, mesh-scale modes).

# +
WEIGHTS = {"joint1.theta1": math.radians(10.0), "joint1.dtheta1": 0.2, "boom.tip.u_y": 0.020,
           "sensor.tip_uy_rate": 0.020}      # largest acceptable values (rad, rad/s, m, m/s)
TAU_WEIGHT = 2.0                             # N m, the torque in the cost
TAU_LIMIT = 2.0                              # N m, the actuator's saturation


def lqr(red, names):
    """LQR gain on reduced model ``red`` for the measurements ``names``; returns (K, pinv(C_m), C_m)."""
    Cm = red.C[[out_row(n) for n in names]]
    W = np.diag([1.0 / WEIGHTS[n] ** 2 if n in WEIGHTS else 0.0 for n in names])
    R = np.array([[1.0 / TAU_WEIGHT**2]])
    X = scipy.linalg.solve_continuous_are(red.A, red.B, Cm.T @ W @ Cm, R)
    return np.linalg.solve(R, red.B.T @ X), np.linalg.pinv(Cm), Cm


def full_loop_max_real(K, P, names):
    G = K @ P
    lam = np.linalg.eigvals(model.A - model.B @ G @ model.C[[out_row(n) for n in names]])
    k = int(np.argmax(lam.real))
    return float(lam[k].real), abs(lam[k].imag) / (2 * np.pi)


K, _, _ = lqr(reduced, MEASURED)
G = (K @ P_m).ravel()
closed = np.linalg.eigvals(Ar - Br @ K)
order = np.argsort(np.abs(closed))
print("\nLQR on the reduced model: output gains G = K pinv(C_m)")
for name, g, unit in zip(MEASURED, G, ("N m/rad", "N m s/rad", "N m/m", "N m/rad", "N m s/m", "N m s/rad")):
    print(f"  {name:22s} {g:12.4g} {unit}")
print("closed-loop roots of the reduced model (|lambda| [1/s], zeta):")
print("  " + ", ".join(f"{abs(lam):.3g} ({-lam.real / abs(lam):.3f})" for lam in closed[order]))
max_re_full, at_hz = full_loop_max_real(K, P_m, MEASURED)
print(f"full linear model ({n_full} states) with this gain: max Re(lambda) = {max_re_full:.3f} 1/s "
      f"(at {at_hz:.2f} Hz)")
reduced1, _ = statespace.truncate(model, 1)
MEASURED_1 = ["joint1.theta1", "joint1.dtheta1", "boom.tip.u_y", "sensor.tip_uy_rate"]
K1, P1, _ = lqr(reduced1, MEASURED_1)
max_re_1, at_hz_1 = full_loop_max_real(K1, P1, MEASURED_1)
print(f"same weights, k = 1 mode: max Re(lambda) = {max_re_1:+.3f} 1/s at {at_hz_1:.2f} Hz on the full model "
      f"({'unstable: spillover' if max_re_1 > 0 else 'stable'})")
# -

# **The linear prediction.** The reduced model with the same saturated gain,
# integrated by `solve_ivp`, predicts the slew; its settling time fixes the
# duration $T$ of the open-loop manoeuvre below.

# +
def linear_run(law, t_out, breaks=()):
    """Reduced model under the torque law(t, z), from rest at theta = 0: z at the times t_out."""
    edges = [0.0] + [b for b in breaks if 0.0 < b < t_out[-1]] + [float(t_out[-1])]
    z0, out = np.zeros(n_red), []
    for a, b in itertools.pairwise(edges):
        last = b == edges[-1]
        inside = t_out[(t_out >= a) & ((t_out <= b) if last else (t_out < b))]
        sol = solve_ivp(lambda t, z: Ar @ z + Br[:, 0] * law(t, z), (a, b), z0,
                        t_eval=inside if last else np.append(inside, b), max_step=2e-3, rtol=1e-9, atol=1e-12)
        out.append(sol.y[:, :inside.size])
        z0 = sol.y[:, -1]
    return np.concatenate(out, axis=1)


def lqr_linear(theta_ref):
    zr = P_m @ np.array([theta_ref, 0, 0, 0, 0, 0])
    return lambda t, z: float(np.clip(-K @ (z - zr), -TAU_LIMIT, TAU_LIMIT)[0])


def settle_time(t, theta, tol=SETTLE_TOL, target=THETA_REF):
    """First time after which |theta - target| <= tol for good (inf if not settled by the end)."""
    bad = np.flatnonzero(np.abs(theta - target) > tol)
    if bad.size == 0:
        return 0.0
    return float(t[bad[-1] + 1]) if bad[-1] + 1 < t.size else math.inf


t_design = np.linspace(0.0, 12.0, 6001)
z_design = linear_run(lqr_linear(THETA_REF), t_design)
ts_linear = settle_time(t_design, (C_m @ z_design)[0])
T_SLEW = 0.2 * math.ceil(ts_linear / 0.2 - 1e-9)     # s; a multiple of 0.2 s puts the switches on steps
TAU_BB = 2 * math.pi * J_rigid / T_SLEW**2           # N m: rigid body turns by pi/2 in T_SLEW
print(f"\nlinear prediction: LQR settles (1 % of 90 deg) after {ts_linear:.2f} s -> open-loop slew time "
      f"T = {T_SLEW:.1f} s")
# -

# ## 4. The alternatives
#
# **(b) Open-loop bang-bang.** The rigid-body time-optimal profile for a
# torque bound: $+\tau_b$ for $T/2$, $-\tau_b$ for $T/2$, then zero, with
# $\tau_b = 2\pi J/T^2$, which turns the rigid equivalent by exactly 90° and
# stops it at $T$. The boom sees three steps of the angular acceleration; in
# its first mode alone (static deflection $\delta_s$ per unit torque) they
# leave a free vibration of amplitude
#
# $$a_{\rm res} = \delta_s\,\tau_b\,\big|1 - 2e^{-i\omega_1 T/2} + e^{-i\omega_1 T}\big|
#   = 4\,\delta_s\,\tau_b\,\sin^2(\omega_1 T/4),$$
#
# anything between 0 (when $T$ is a multiple of $4\pi/\omega_1$ = 1.07 s: the
# idea of input shaping) and $4\delta_s\tau_b$, 2 on average. The factor for
# our $T$ is printed below: 0.42, on the favourable side, so the open loop is
# not handicapped by an unlucky $T$ (with $T$ = 4.0 s it would be 2.2).
#
# **(c) Rigid-body PD** on the hub angle only, $\tau = {\rm sat}(k_p(\pi/2 -
# \theta) - k_d\dot\theta)$, tuned for the rigid body: critically damped,
# $k_p = J\omega_c^2$, $k_d = 2J\omega_c$, with $\omega_c = 6.64/T$ (a
# critically damped second-order system is within 1 % after $6.64/\omega_c$),
# and the same saturation.

# +
residual_factor = 4 * math.sin(omega1 * T_SLEW / 4) ** 2
print(f"bang-bang: tau_b = {TAU_BB:.4f} N m over T = {T_SLEW:.1f} s; one-mode residual factor "
      f"4 sin^2(omega_1 T/4) = {residual_factor:.2f} (range 0..4) -> predicted residual "
      f"{1e3 * residual_factor * abs(uy_static) * TAU_BB:.1f} mm")
OMEGA_PD = 6.64 / T_SLEW
KP, KD = J_rigid * OMEGA_PD**2, 2 * J_rigid * OMEGA_PD
print(f"rigid-body PD: omega_c = {OMEGA_PD:.3f} rad/s, kp = {KP:.3f} N m/rad, kd = {KD:.3f} N m s/rad")


def bang_bang(t, state=None):
    return TAU_BB if t < T_SLEW / 2 else (-TAU_BB if t < T_SLEW else 0.0)


def make_lqr(theta_ref):
    target = y_m0 + np.array([theta_ref, 0, 0, 0, 0, 0])
    return lambda t, state: float(np.clip(-G @ (measure(state) - target), -TAU_LIMIT, TAU_LIMIT))


def pd(t, state):
    joint = state["joint1"]
    return float(np.clip(KP * (THETA_REF - joint["angles"][0]) - KD * joint["rates"][0], -TAU_LIMIT, TAU_LIMIT))
# -

# ## 5. Simulations on the nonlinear model
#
# Each controller goes into a copy of the scene as the hub's torque law.
# dolfmb calls it with `(t, state)` at every residual evaluation of the
# implicit integrator (generalised-alpha, 4 ms: 134 steps per period of the
# first mode, 30 of the second), so the feedback acts on the state being
# solved for, without delay. We log the torque it returns. A fourth run is
# the LQR slewing by 1° only: there the saturation is idle (0.2 N m) and the
# nonlinear terms are negligible, so it is a linear experiment on the full
# model (checks 4 and 5).

# +
def with_torque(law):
    joint = dataclasses.replace(scene.base.joint, torques=(law,))
    return dataclasses.replace(scene, base=dataclasses.replace(scene.base, joint=joint))


def run(key, law):
    log = {}

    def logged(t, state):
        log[t] = value = law(t, state)
        return value

    start = time.perf_counter()
    res = simulate(with_torque(logged), out_dir / f"controlled_slew_{key}.npz", progress=False)
    wall = time.perf_counter() - start
    res["torque"] = np.array([log[t] for t in res["t"]])  # the law at the recorded (step-end) states
    res["torque_peak"] = max(abs(v) for v in log.values())
    res["wall"] = wall
    print(f"  {key:9s} {wall:6.1f} s wall for {round(T_END / DT)} steps", flush=True)
    return res


SMALL = math.radians(1.0)
print(f"\nsimulating {T_END:g} s with dt = {DT:g} s ({scene.solver.method}, rho_inf {scene.solver.rho_inf:g}):")
runs = {"lqr": run("lqr", make_lqr(THETA_REF)),
        "bangbang": run("bangbang", bang_bang),
        "pd": run("pd", pd),
        "lqr_1deg": run("lqr_1deg", make_lqr(SMALL))}
t = runs["lqr"]["t"]
lin_lqr = C_m @ linear_run(lqr_linear(THETA_REF), t)
lin_small = C_m @ linear_run(lqr_linear(SMALL), t)
lin_bb = C_m @ linear_run(lambda tt, z: bang_bang(tt), t, breaks=(T_SLEW / 2, T_SLEW))
# -

# **The full linear model under the same feedback.** To tell the errors
# apart we also integrate the full 122-state linear model with the same
# saturated output feedback, $\dot x = Ax + B\,{\rm sat}(-G(C_{m,\rm full}x -
# y_{\rm ref}))$, by the trapezoidal rule with 1 ms steps (A-stable; the
# stiff mesh-scale modes do not limit the step). The torque at the new step
# solves the scalar equation $\tau = {\rm sat}(a - b\tau)$, whose root is the
# unsaturated solution $a/(1+b)$ clipped to the limit. Then: reduced vs full
# linear = truncation; full linear vs nonlinear at 1° = time step; and at 90°
# = time step + the nonlinear terms of the slew.

# +
def full_linear_lqr(theta_ref, h=1e-3):
    """Full linear model, LQR output feedback with saturation, trapezoidal rule: theta, u_y at the times t."""
    n = model.A.shape[0]
    A, B = model.A, model.B[:, 0]
    GC = G @ model.C[rows]
    Gy = G @ np.array([theta_ref, 0, 0, 0, 0, 0])
    lu = scipy.linalg.lu_factor(np.eye(n) - 0.5 * h * A)
    M1 = scipy.linalg.lu_solve(lu, np.eye(n) + 0.5 * h * A)
    g = scipy.linalg.lu_solve(lu, 0.5 * h * B)
    b = float(GC @ g)
    assert 1.0 + b > 0.0  # then tau = sat(a - b tau) has exactly one root
    x = np.zeros(n)
    tau = float(np.clip(Gy, -TAU_LIMIT, TAU_LIMIT))
    steps = round(t[-1] / h)
    i_th, i_uy = model.state_names.index("joint1.theta1"), model.state_names.index("boom.tip.u_y")
    hist = np.zeros((steps + 1, 2))
    for k in range(steps):
        w = M1 @ x + g * tau
        tau = float(np.clip((Gy - GC @ w) / (1.0 + b), -TAU_LIMIT, TAU_LIMIT))
        x = w + g * tau
        hist[k + 1] = x[i_th], x[i_uy]
    grid = h * np.arange(steps + 1)
    return np.interp(t, grid, hist[:, 0]), np.interp(t, grid, hist[:, 1])


full_lqr = full_linear_lqr(THETA_REF)
full_small = full_linear_lqr(SMALL)
peak_rate = float(np.max(np.abs(runs["lqr"]["joint_rates"][:, 0])))
print(f"peak hub rate of the LQR slew {peak_rate:.3f} rad/s: Omega^2/omega_1^2 = {peak_rate**2 / omega1**2:.2%}")
# -

# ## 6. Results
#
# Settling: the hub stays within 0.9° (1 % of the slew) of 90° from then on.
# Residual vibration: the largest tip deflection in the last 2 s, when every
# manoeuvre is over (needs the full 8 s run). Tip deflections are elastic, in
# the boom's axes.

# +
LABELS = {"lqr": "LQR (reduced model)", "bangbang": "open-loop bang-bang", "pd": "rigid-body PD"}
late = t >= T_END - RESIDUAL_WINDOW - 1e-9
table = {}
for key in LABELS:
    res = runs[key]
    theta, uy = res["joint_angles"][:, 0], res["tip_u"][:, BOOM, 1]
    table[key] = {"settle": settle_time(t, theta), "max_uy": float(np.max(np.abs(uy))),
                  "residual": float(np.max(np.abs(uy[late]))) if full_run else math.nan,
                  "peak_tau": float(res["torque_peak"]), "final": float(theta[-1]), "wall": res["wall"]}
print("\n--- results (nonlinear model) ---")
print(f"{'strategy':22s} {'settle [s]':>10} {'max |u_y| [mm]':>15} {'residual [mm]':>14} "
      f"{'peak |tau| [N m]':>17} {'final theta [deg]':>18} {'wall [s]':>9}")
for key, label in LABELS.items():
    row = table[key]
    settle = f"{row['settle']:.2f}" if math.isfinite(row["settle"]) else f"> {T_END:g}"
    residual = f"{1e3 * row['residual']:.3f}" if full_run else "n/a"
    print(f"{label:22s} {settle:>10} {1e3 * row['max_uy']:15.2f} {residual:>14} {row['peak_tau']:17.3f} "
          f"{math.degrees(row['final']):18.3f} {row['wall']:9.1f}")
# -

# ## Pictures
#
# One figure with the hub angle, the tip deflection and the torque of the
# three strategies on the nonlinear model (solid) and the linear
# predictions of the reduced model for the LQR and the bang-bang (dashed);
# and a 3-D view of the boom at the largest deflection of the open-loop slew
# (deflection exaggerated, the grey line is the start).

# +
from matplotlib.figure import Figure  # no pyplot: no GUI backend, no global state

COLOURS = {"lqr": "#1f77b4", "bangbang": "#d62728", "pd": "#2ca02c"}
fig = Figure(figsize=(10.0, 9.0), dpi=110, layout="constrained")
ax_th, ax_u, ax_tau = fig.subplots(3, 1, sharex=True)
for key, label in LABELS.items():
    res = runs[key]
    ax_th.plot(t, np.degrees(res["joint_angles"][:, 0]), color=COLOURS[key], label=label)
    ax_u.plot(t, 1e3 * res["tip_u"][:, BOOM, 1], color=COLOURS[key], label=label)
    ax_tau.plot(t, res["torque"], color=COLOURS[key], label=label)
for key, lin in (("lqr", lin_lqr), ("bangbang", lin_bb)):
    ax_th.plot(t, np.degrees(lin[0]), color="k", ls="--", lw=0.9,
               label="linear reduced model" if key == "lqr" else None)
    ax_u.plot(t, 1e3 * lin[2], color="k", ls="--", lw=0.9)
ax_th.axhline(90.0, color="0.5", lw=0.8)
ax_th.axhspan(90 - math.degrees(SETTLE_TOL), 90 + math.degrees(SETTLE_TOL), color="0.85", zorder=0)
ax_th.set_ylabel(r"hub angle $\theta$ [deg]")
ax_th.set_title(f"90° slew of a hub with a {boom.length:g} m flexible boom (first mode {omega1 / (2 * np.pi):.2f} Hz)")
ax_th.legend(loc="lower right", fontsize="small")
ax_u.axhline(0.0, color="0.5", lw=0.8)
ax_u.set_ylabel(r"tip deflection $u_y$ [mm] (boom axes)")
for lim in (TAU_LIMIT, -TAU_LIMIT):
    ax_tau.axhline(lim, color="0.5", ls=":", lw=0.8)
ax_tau.set_ylabel(r"hub torque $\tau$ [N m]")
ax_tau.set_xlabel("time $t$ [s]")
for ax in (ax_th, ax_u, ax_tau):
    ax.grid(True, alpha=0.3)
plot_path = out_dir / "controlled_slew.png"
fig.savefig(plot_path, format="png")

uy_bb = np.abs(runs["bangbang"]["tip_u"][:, BOOM, 1])
step = int(np.argmax(uy_bb))
scale = float(min(20.0, max(1.0, round(0.2 * boom.length / max(uy_bb[step], 1e-12)))))
render_path = viz.render_chain(out_dir / "controlled_slew_bangbang.npz", out_dir / "controlled_slew_chain.png",
                               step=step, scale=scale, color_by="deflection",
                               title=f"open-loop bang-bang, t = {t[step]:.2f} s")
print(f"\nwrote {plot_path}\nwrote {render_path} (t = {t[step]:.2f} s, deflection x{scale:g})")
# -

# ## Checks
#
# Each check compares numbers of this run with something they must satisfy,
# with a tolerance justified by what is measured, and fails the demo (exit
# status 1) if they do not.
#
# 1. **Rigid-body limit of the linear model.** $1/(s^2G_\theta(s))$ at $s$ =
#    1e-4 1/s equals the closed-form $J$ for the full and the reduced model:
#    the neglected part of $G_\theta$ is $O(1)$ against $1/(Js^2) = 3\cdot10^7$,
#    so 1e-6 relative is generous (measured: 1e-9).
# 2. **Measurements.** The sensor rows are the tip-rate unknowns exactly, and
#    $C_m^+ C_m = I$ to round-off (1e-9): the six measurements determine the
#    reduced state.
# 3. **Stability.** Every closed-loop root of the reduced model, and of the
#    full 122-state linear model with the same output feedback, has a
#    negative real part.
# 4. **Reduced-model prediction.** The nonlinear hub angle follows the
#    reduced model's prediction (same gain, same saturation) to 1.1e-3 of the
#    slew at 90° and 1.8e-3 at 1°; allowed 5e-3. The difference is the
#    truncation: the neglected modes are in the measurements (the time step
#    is not: halving it changes neither number in the third digit).
# 5. **Full linear model.** Against the 122-state linear model the 1° slew
#    agrees to 1.3e-5 of the slew, the time-step error of the
#    generalised-alpha method (3.1e-6 at 2 ms: second order); allowed 1e-4.
#    At 90° the difference is 3.3e-4 (0.03°): the nonlinear terms of the slew
#    (centrifugal and Coriolis terms, at the peak hub rate $\Omega^2/\omega_1^2$
#    is 0.3 %), small but 25 times the time-step error; allowed 2e-3.
# 6. **Open loop, linear vs nonlinear.** The bang-bang tip deflection follows
#    the reduced model to within 5 % of its peak (measured 1.7 %; same
#    input, no feedback to hide errors).
# 7. **Angular momentum.** Of the whole plant about the axis (the simulation's
#    own channel), for the bang-bang run: $H_z(t) = \int_0^t\tau$, to 1e-3 of
#    $\tau_b T/2$ (measured 1.3e-4, just after the switch; 4.8e-5 at 2 ms: the
#    torque jumps inside the stages of the step).
#
# With the full 8 s run:
#
# 8. **Slew accomplished.** The LQR's hub angle ends within 0.1° of 90°
#    (measured 0.044°, of which 0.039° is the slow tail of the closed loop
#    that the reduced model predicts too) and settles within 0.5 s of the
#    linear prediction (measured 0.05 s).
# 9. **Vibration suppressed.** The LQR's residual vibration is at least 20
#    times smaller than the open-loop one (measured 70 times); the open-loop
#    residual is within 30 % of the one-mode estimate $4\delta_s\tau_b\sin^2(\omega_1T/4)$
#    (measured 12 %: the second mode and the slow structural damping make the rest).

# +
failures = []


def check(name: str, ok: bool, detail: str) -> None:
    print(f"[{'PASS' if ok else 'FAIL'}] {name}: {detail}")
    if not ok:
        failures.append(name)


def skip(name: str, why: str) -> None:
    print(f"[SKIP] {name}: {why}")


print("\n--- checks ---")
rel_full, rel_red = abs(J_linear / J_rigid - 1), abs(J_reduced / J_rigid - 1)
check("rigid-body limit", max(rel_full, rel_red) <= 1e-6,
      f"1/(s^2 G_theta) = {J_linear:.7f} (full), {J_reduced:.7f} (reduced) vs J = {J_rigid:.7f} kg m^2 "
      f"(rel. {rel_full:.1e}, {rel_red:.1e} <= 1e-6)")
check("measurements", sensor_error <= 1e-12 and reconstruction_error <= 1e-9,
      f"sensor rows = tip-rate rows to {sensor_error:.1e}; |pinv(C_m) C_m - I| = {reconstruction_error:.1e}; "
      f"cond(C_m) = {sv[0] / sv[-1]:.2f}")
check("closed-loop stability", bool(closed.real.max() < 0) and max_re_full < 0,
      f"max Re(lambda): reduced {closed.real.max():.3f} 1/s, full linear model {max_re_full:.3f} 1/s")

theta_small = runs["lqr_1deg"]["joint_angles"][:, 0]
theta_lqr = runs["lqr"]["joint_angles"][:, 0]
dev_small = float(np.max(np.abs(theta_small - lin_small[0]))) / SMALL
dev_big = float(np.max(np.abs(theta_lqr - lin_lqr[0]))) / THETA_REF
check("reduced-model prediction", max(dev_small, dev_big) <= 5e-3,
      f"max |theta - theta_reduced| = {dev_big:.2e} of the slew at 90 deg "
      f"({math.degrees(dev_big * THETA_REF):.3f} deg), {dev_small:.2e} at 1 deg (<= 5e-3)")
full_dev_small = float(np.max(np.abs(theta_small - full_small[0]))) / SMALL
full_dev_big = float(np.max(np.abs(theta_lqr - full_lqr[0]))) / THETA_REF
check("full linear model", full_dev_small <= 1e-4 and full_dev_big <= 2e-3,
      f"max |theta - theta_full linear| = {full_dev_small:.2e} of the slew at 1 deg (<= 1e-4: the time step), "
      f"{full_dev_big:.2e} at 90 deg (<= 2e-3: + nonlinear terms)")
uy_bb_signed = runs["bangbang"]["tip_u"][:, BOOM, 1]
dev_bb = float(np.max(np.abs(uy_bb_signed - lin_bb[2]))) / float(np.max(np.abs(lin_bb[2])))
check("open loop, linear vs nonlinear", dev_bb <= 0.05,
      f"max |u_y - u_y,linear| = {dev_bb:.2e} of the peak (<= 0.05)")
H = runs["bangbang"]["angular_momentum"][:, 2]
H_exact = TAU_BB * np.where(t < T_SLEW / 2, t, np.maximum(T_SLEW - t, 0.0))
dev_H = float(np.max(np.abs(H - H_exact))) / (TAU_BB * T_SLEW / 2)
check("angular momentum", dev_H <= 1e-3,
      f"max |H_z - int tau dt| = {dev_H:.1e} of tau_b T/2 = {TAU_BB * T_SLEW / 2:.3f} N m s (<= 1e-3)")

if full_run:
    final_err = abs(table["lqr"]["final"] - THETA_REF)
    settle_gap = abs(table["lqr"]["settle"] - ts_linear)
    check("slew accomplished", math.degrees(final_err) <= 0.1 and settle_gap <= 0.5,
          f"LQR final angle off by {math.degrees(final_err):.4f} deg (<= 0.1; reduced model: "
          f"{math.degrees(abs(lin_lqr[0][-1] - THETA_REF)):.4f} deg); settles at "
          f"{table['lqr']['settle']:.2f} s vs {ts_linear:.2f} s predicted (<= 0.5 s apart)")
    ratio = table["bangbang"]["residual"] / table["lqr"]["residual"]
    estimate = residual_factor * abs(uy_static) * TAU_BB
    est_err = abs(table["bangbang"]["residual"] / estimate - 1)
    check("vibration suppressed", ratio >= 20 and est_err <= 0.3,
          f"residual open loop / LQR = {1e3 * table['bangbang']['residual']:.3f} / "
          f"{1e3 * table['lqr']['residual']:.4f} mm = {ratio:.0f} (>= 20); open-loop residual vs one-mode "
          f"estimate {1e3 * estimate:.3f} mm: {est_err:.0%} (<= 30 %)")
else:
    for name in ("slew accomplished", "vibration suppressed"):
        skip(name, f"needs the full {FULL_T_END:g} s run (this one: {T_END:g} s)")

print(f"\ndemo wall time {time.perf_counter() - DEMO_START:.1f} s")
if failures:
    print(f"{len(failures)} check(s) failed: {', '.join(failures)}")
    sys.exit(1)
print("all checks passed")
# -
