# ---
# jupyter:
#   jupytext:
#     formats: py:light
#     text_representation:
#       extension: .py
#       format_name: light
# ---

# # A spacecraft slews by 30°: a tree of a rigid hub, two solar arrays and a boom
#
# A free-floating spacecraft - a rigid hub carrying two flexible solar
# arrays on revolute drives and a flexible magnetometer boom - turns by 30°
# about its z axis in 30 s. The slew torque comes from a reaction wheel in the
# hub and follows one smooth period of a sine, so a rigid spacecraft would end
# at rest exactly 30° further on. The arrays bend under the angular
# acceleration and ring a little afterwards. The spacecraft is a *tree*
# (issue 11): every appendage names the hub as its `parent`, sits at a
# `mount` on it and carries its own `joint`. This demo
#
# 1. computes the rigid spacecraft's inertia from the scene data and from it
#    the torque amplitude for 30°;
# 2. runs the slew on the full nonlinear model (the step $\Delta t$, twice the
#    step for a convergence study, and the same spacecraft with 10⁴ times
#    stiffer appendages for the rigid limit);
# 3. prints a table, plots hub angle, tip deflections and torque, draws the
#    bent spacecraft with pyvista;
# 4. checks its own numbers: momentum, energy balance, rigid limit, symmetry.
#
#     python demos/spacecraft_slew.py [--t-end SECONDS] [--out DIR]
#
# `--t-end` shortens the runs (the tests run it that way); the checks that
# need the whole 40 s (the end of the slew and the coasting after it) then
# say SKIP. The plant is the scene `demos/spacecraft_slew.toml`, with zero
# wheel torque: the torque profile stops after the slew, which no time law
# does, so it is a Python callable set here (a TOML file holds no code). Its
# modes:
#
#     dolfmb modes demos/spacecraft_slew.toml -n 8
#
# ## The spacecraft
#
# * **Hub.** A rigid 1.2 m x 1.2 m x 1.5 m box of 400 kg, centre of mass at
#   its origin, $I_{zz}$ = 96 kg m²; on a `free` base (no ground at all).
# * **Solar arrays.** Two wings of 3.5 m, 1 m wide, 5 kg/m, on the hub's ±x
#   faces, modelled as equivalent Timoshenko beams along their drive axis x.
#   Each sits on a revolute drive about that axis, held at a 30° sun angle by
#   a spring (50 N m/rad) and a damper (1 N m s/rad); the left wing's mount
#   is turned half a turn about z (`mount_rotation`). The panel's soft,
#   out-of-panel bending ($EI_z$ = 154 N m²) is tilted by the sun angle out of
#   the slew plane, so the tips deflect in and out of it. Light
#   stiffness-proportional damping.
# * **Boom.** A 2 m aluminium tube clamped on the hub's +z face (`fixed`
#   joint, `mount_rotation` a quarter turn about y: the boom's x axis along
#   the hub's z axis).
# * **Reaction wheel.** 6 kg, $J_w$ = 0.08 kg m² about its spin axis z, at the
#   hub's centre on a revolute joint. Its motor torque $-\tau(t)$ acts on the
#   wheel and $+\tau(t)$ on the hub: $\tau$ is the slew torque.
#
# The design has a two-fold symmetry about the hub's z axis: the left wing is
# the right one turned half a turn about z (drive angles included), the boom
# and the wheel sit on the axis, the hub's axes are principal. So the centre
# of mass stays on the z axis, z is a principal axis of the whole spacecraft
# and a torque about z turns it about z only (checked below).
#
# **The rigid slew.** The angular momentum of wheel and spacecraft together
# is zero at rest and stays zero (the motor torque is internal). With the
# wheel's own share $J_w(\Omega_z + \dot\varphi_w)$ the rest, the hub with its
# appendages, has $H_{sc} = -\int_0^t(-\tau)\,dt'$: rigid, it turns as
# $J\ddot\theta = \tau$, with $J$ the spacecraft's moment of inertia about
# the z axis through the centre of mass *without* the wheel's spin inertia
# $J_w$. For the profile $\tau = \tau_0\sin(2\pi t/T)$, $t < T$, and 0 after,
#
# $$\theta_r(t) = \frac{\tau_0 T}{2\pi J}\Big(t - \frac{T}{2\pi}\sin\frac{2\pi t}{T}\Big),
#   \qquad \theta_r(T) = \frac{\tau_0 T^2}{2\pi J},\qquad \dot\theta_r(T) = 0,$$
#
# so $\tau_0 = 2\pi J\,\theta_{\rm slew}/T^2$. $J$ comes from the scene data:
# each body's inertia about the origin, in the hub's axes at $t = 0$ (rigid
# bodies: mass at the mount plus the given inertia turned into the hub's
# axes; flexible bodies: the line integral of $\mu(|r|^2 I - rr^T)$ along
# the straight centreline $r = m + x\,d$, exact, plus the section inertia
# ${\rm diag}(J_{xx}, J_{yy}, J_{zz})$ per length turned into the hub's axes),
# moved to the centre of mass (parallel axes).

# +
import argparse
import dataclasses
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
from dolfmb import viz
from dolfmb.scene import FlexibleBody, load_scene
from dolfmb.simulate import describe, simulate

try:
    HERE = pathlib.Path(__file__).resolve().parent
except NameError:  # as a notebook (jupytext): from the repository root or demos/
    HERE = pathlib.Path.cwd() / "demos" if (pathlib.Path.cwd() / "demos").is_dir() else pathlib.Path.cwd()

parser = argparse.ArgumentParser(description="30-degree slew of a spacecraft with flexible appendages (dolfmb demo).")
parser.add_argument("--t-end", type=float, default=None, metavar="SECONDS",
                    help="simulated time of every run (default: solver.t_end of the scene, 40 s)")
parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("results"), metavar="DIR",
                    help="output directory (default: results/)")
args, unknown = parser.parse_known_args()
if unknown and "ipykernel" not in sys.modules:
    parser.error(f"unrecognized arguments: {' '.join(unknown)}")

scene = load_scene(HERE / "spacecraft_slew.toml")
if args.t_end is not None:
    if args.t_end < 10 * 2 * scene.solver.dt:
        parser.error(f"--t-end {args.t_end:g}: at least 10 steps of {2 * scene.solver.dt:g} s (the coarse run)")
    scene = dataclasses.replace(scene, solver=dataclasses.replace(scene.solver, t_end=args.t_end))
out_dir = args.out
out_dir.mkdir(parents=True, exist_ok=True)
print(describe(scene))

T_END, DT = scene.solver.t_end, scene.solver.dt
THETA_SLEW = math.radians(30.0)   # rad
T_SLEW = 30.0                     # s, the torque's period
FULL_T_END = 40.0                 # s: the slew and 10 s of coasting
full_run = T_END >= FULL_T_END - 1e-9
names = [b.name for b in scene.bodies]
HUB, WHEEL = names.index("hub"), names.index("wheel")
ARRAYS = [names.index("array_right"), names.index("array_left")]
BOOM = names.index("boom")
wheel = scene.bodies[WHEEL]


def dcm(axis, angle: float) -> np.ndarray:
    """C(a, q) = cos q I - sin q skew(a) + (1 - cos q) a a^T (README, Conventions): r_rotated = C r."""
    a = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    skew = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return math.cos(angle) * np.eye(3) - math.sin(angle) * skew + (1 - math.cos(angle)) * np.outer(a, a)


def body_frame(body) -> np.ndarray:
    """DCM of a hub-mounted body's axes at t = 0, from the hub's axes: C(joint) C(mount_rotation)."""
    rot = np.asarray(body.mount_rotation, dtype=float)
    M = dcm(rot, float(np.linalg.norm(rot))) if np.any(rot) else np.eye(3)
    if body.joint.kind == "revolute":
        return dcm(body.joint.axes[0], body.joint.angles[0]) @ M
    assert body.joint.kind == "fixed" and not any(body.joint.rotation), body.joint
    return M


def rigid_inertia(scene):
    """Mass (kg), centre of mass (m) and inertia about it (kg m^2) of the rigid spacecraft, hub axes at t = 0."""
    mass, first, second = 0.0, np.zeros(3), np.zeros((3, 3))  # sum m, sum m c, inertia about the origin
    for k, body in enumerate(scene.bodies):
        A = np.eye(3) if k == HUB else body_frame(body)
        m0 = np.zeros(3) if k == HUB else np.asarray(body.mount, dtype=float)
        if isinstance(body, FlexibleBody):
            mu, L, d = body.rho * body.A, body.length, A[0]   # d: the body's x axis in hub axes
            rr = mu * (L * np.outer(m0, m0) + L**2 / 2 * (np.outer(m0, d) + np.outer(d, m0)) + L**3 / 3 * np.outer(d, d))
            sec = L * A.T @ np.diag([body.Jxx, body.Jyy, body.Jzz]) @ A
            second += np.trace(rr) * np.eye(3) - rr + sec
            mass, first = mass + mu * L, first + mu * L * (m0 + d * L / 2)
        else:
            c = m0 + A.T @ np.asarray(body.com, dtype=float)
            second += A.T @ np.asarray(body.inertia) @ A + body.mass * (c @ c * np.eye(3) - np.outer(c, c))
            mass, first = mass + body.mass, first + body.mass * c
    com = first / mass
    about_com = second - mass * (com @ com * np.eye(3) - np.outer(com, com))
    return mass, com, about_com


MASS, COM, INERTIA = rigid_inertia(scene)
J_W = wheel.inertia[2][2]                  # the wheel's spin inertia: not turned by the slew
J = INERTIA[2, 2] - J_W                    # kg m^2: the rigid spacecraft about the z axis through the com
TAU0 = 2 * math.pi * J * THETA_SLEW / T_SLEW**2
OMEGA_T = 2 * math.pi / T_SLEW
print(f"\nrigid spacecraft: mass {MASS:.3f} kg, centre of mass {np.array2string(COM, precision=5)} m; inertia about it\n"
      f"{np.array2string(INERTIA, precision=4)} kg m^2\n"
      f"J = I_zz - J_w = {J:.4f} kg m^2 -> torque amplitude tau_0 = 2 pi J theta / T^2 = {TAU0:.5f} N m "
      f"(T = {T_SLEW:g} s); peak rate {math.degrees(2 * THETA_SLEW / T_SLEW):.3f} deg/s, "
      f"peak wheel momentum {TAU0 * 2 / OMEGA_T:.3f} N m s")
# -

# ## The torque, the runs
#
# The wheel's joint torque is a callable `f(t, state)` (here it ignores the
# state): $-\tau(t)$ on the wheel, so $+\tau(t)$ on the hub. It goes into a
# copy of the scene; so does the stiff spacecraft of the rigid limit ($E$ and
# $G$ of the arrays and the boom times 10⁴, its lowest vibration frequency
# 100 times higher; the drives are left as they are: nothing turns them in a
# rigid slew). The implicit midpoint rule (`method = "midpoint"`) takes the
# momentum rates in difference form, so the momenta balance to the Newton
# tolerance, and its energy error is of second order.
#
# **The step.** The slew excites the symmetric modes (`dolfmb modes`, listed
# in the scene file): the wings bending out of their panels, the same way in
# their own axes, with the hub counter-rotating (2.25 rad/s, the mode that
# turns the hub), their second bending modes (10.2 and 10.4 rad/s) and,
# hardly, drive and torsion (5.2 rad/s, damped 4 %). With $\Delta t$ = 0.1 s
# the first has 28 steps per period; the run at $2\Delta t$ gives the
# convergence order of the energy balance.

# +
def slew_torque(t: float) -> float:
    """tau(t) on the spacecraft, N m: one period of a sine, then nothing."""
    return TAU0 * math.sin(OMEGA_T * t) if t < T_SLEW else 0.0


def torque_impulse(t):
    """int_0^t tau, N m s (closed form)."""
    t = np.minimum(np.asarray(t, dtype=float), T_SLEW)
    return TAU0 / OMEGA_T * (1 - np.cos(OMEGA_T * t))


def rigid_angle(t):
    """theta_r(t), rad: the rigid spacecraft under tau (closed form)."""
    t = np.minimum(np.asarray(t, dtype=float), T_SLEW)
    return TAU0 / (J * OMEGA_T) * (t - np.sin(OMEGA_T * t) / OMEGA_T)


def wheel_motor(t, state):
    return -slew_torque(t)


def variant(stiff: float = 1.0, dt: float = DT):
    bodies = list(scene.bodies)
    bodies[WHEEL] = dataclasses.replace(wheel, joint=dataclasses.replace(wheel.joint, torques=(wheel_motor,)))
    if stiff != 1.0:
        bodies = [dataclasses.replace(b, E=stiff * b.E, G=stiff * b.G) if isinstance(b, FlexibleBody) else b
                  for b in bodies]
    solver = dataclasses.replace(scene.solver, dt=dt)
    return dataclasses.replace(scene, bodies=bodies, hinges=[], solver=solver)


def run(key, sc):
    start = time.perf_counter()
    res = simulate(sc, out_dir / f"spacecraft_slew_{key}.npz", progress=False)
    res["wall"] = time.perf_counter() - start
    print(f"  {key:8s} dt = {sc.solver.dt:g} s: {res['wall']:5.1f} s wall for {round(T_END / sc.solver.dt)} steps, "
          f"{int(res['cost_newton_iterations']) / max(int(res['cost_steps']), 1):.1f} Newton its/step", flush=True)
    return res


STIFF = 1e4
print(f"\nsimulating {T_END:g} s ({scene.solver.method}):")
runs = {"flexible": run("flexible", variant()),
        "coarse": run("coarse", variant(dt=2 * DT)),
        "stiff": run("stiff", variant(stiff=STIFF))}
res = runs["flexible"]
t = res["t"]


def hub_angle(r):
    """Slew angle of the hub about z (rad): body-1 x axis = first row of C1 (inertial components)."""
    return np.unwrap(np.arctan2(r["C1"][:, 0, 1], r["C1"][:, 0, 0]))


theta = {key: hub_angle(r) for key, r in runs.items()}
theta_r = rigid_angle(t)
# -

# ## Angles, deflections, the mean angle
#
# The arrays' tips deflect in their own axes (`tip_u`: $u_y$ out of the
# panel, $u_z$ in it), the drives turn a little about the sun angle
# (`joint_angles`), the wheel spins up and down (`joint_rates`).
#
# **What flexibility explains.** Bending wings swing mass behind the hub,
# and by the momentum balance the hub runs ahead of the rigid solution. Take
# the in-plane polar angles $\varphi$ of the wings' centreline points about
# the z axis through the centre of mass, their undeformed radii $\rho_0$,
# and their angular deflection $\delta\varphi = \varphi - \varphi(0) -
# \theta$ past the hub. The spacecraft's mean angle
#
# $$\Phi = \theta + \frac{1}{J}\sum_{\rm wings}\int\mu\,\rho_0^2\,\delta\varphi\,ds$$
#
# obeys $J\dot\Phi = H_{sc}$ up to terms of second order in the deflections
# (the change of $\rho^2$, the section inertia of the bent wings), so it
# follows $\theta_r$ closely, while the hub angle $\theta = \Phi -
# \langle\delta\varphi\rangle$ differs from it by the wings' mean angular
# deflection (weights $\mu\rho_0^2$). The integral is Simpson's rule on the
# P2 nodes of the centreline channel, exact for the undeformed weights and
# for the first-order part $\rho_0 u_\perp$ (cubic).

# +
def mean_angle(r):
    """Phi(t) (rad) and the largest relative change of rho^2 at each time (second order) of a result."""
    x = r["centreline"][:, :, :2] - COM[:2]
    body_of = r["centreline_body"]
    th = hub_angle(r)
    total, eps = np.zeros(len(r["t"])), np.zeros(len(r["t"]))
    for b in ARRAYS:
        idx = np.flatnonzero(body_of == b)
        body = scene.bodies[b]
        w = np.ones(idx.size)
        w[1:-1:2], w[2:-1:2] = 4.0, 2.0                 # composite Simpson (P2: an odd node count)
        rho0 = np.hypot(x[0, idx, 0], x[0, idx, 1])
        w *= body.rho * body.A * body.length / (idx.size - 1) / 3 * rho0**2
        phi = np.unwrap(np.arctan2(x[:, idx, 1], x[:, idx, 0]), axis=0)
        total += (phi - phi[0] - th[:, None]) @ w
        eps = np.maximum(eps, np.max(np.abs(np.sum(x[:, idx] ** 2, axis=2) / rho0**2 - 1.0), axis=1))
    return th + total / J, eps


Phi, eps = mean_angle(res)

tip_u = res["tip_u"]
drive = [list(res["joint_body"]).index(scene.bodies[b].name) for b in ARRAYS]
spin = list(res["joint_body"]).index(wheel.name)
drive0 = scene.bodies[ARRAYS[0]].joint.angles[0]
table = {
    "hub angle at t_end [deg]": math.degrees(theta["flexible"][-1]),
    "rigid closed form at t_end [deg]": math.degrees(theta_r[-1]),
    "stiff spacecraft at t_end [deg]": math.degrees(theta["stiff"][-1]),
    "mean angle Phi at t_end [deg]": math.degrees(Phi[-1]),
    "max |theta - theta_r| [deg]": math.degrees(np.max(np.abs(theta["flexible"] - theta_r))),
    "max |u_y| array tips [mm]": 1e3 * float(np.max(np.abs(tip_u[:, ARRAYS, 1]))),
    "max |u_z| array tips [mm]": 1e3 * float(np.max(np.abs(tip_u[:, ARRAYS, 2]))),
    "max |drive angle - 30 deg| [deg]": math.degrees(float(np.max(np.abs(res["joint_angles"][:, drive] - drive0)))),
    "max |boom tip deflection| [mm]": 1e3 * float(np.max(np.abs(tip_u[:, BOOM]))),
    "residual |u_y| after the slew [mm]": (1e3 * float(np.max(np.abs(tip_u[t >= T_SLEW - 1e-9][:, ARRAYS, 1])))
                                           if full_run else math.nan),
    "peak wheel rate [rpm]": float(np.max(np.abs(res["joint_rates"][:, spin]))) * 30 / math.pi,
    "peak torque [N m]": TAU0,
}
print("\n--- results (nonlinear model) ---")
for key, value in table.items():
    print(f"{key:36s} {value:12.5f}" if math.isfinite(value) else f"{key:36s} {'n/a':>12s}")
# -

# ## Pictures
#
# The hub angle against the rigid closed form, its difference from it
# (flexible and stiff spacecraft, and what the wings' mean deflection
# explains), the array tip deflections in their own axes and the slew torque
# with the wheel's rate; then the spacecraft at the largest array deflection
# in pyvista (deflections exaggerated, the grey lines are t = 0), seen along
# the y axis: the panels' out-of-panel bending shows by its component along
# z (the sun angle tilts it by 30° out of the slew plane).

# +
from matplotlib.figure import Figure  # no pyplot: no GUI backend, no global state

fig = Figure(figsize=(10.0, 11.0), dpi=110, layout="constrained")
ax_th, ax_dev, ax_u, ax_tau = fig.subplots(4, 1, sharex=True)
ax_th.plot(t, np.degrees(theta_r), color="k", ls="--", lw=1.2, label="rigid closed form")
ax_th.plot(t, np.degrees(theta["flexible"]), color="#1f77b4", label="hub, flexible spacecraft")
ax_th.axhline(30.0, color="0.6", lw=0.8)
ax_th.set_ylabel(r"slew angle $\theta$ [deg]")
ax_th.set_title(f"30° slew of a spacecraft with two {scene.bodies[ARRAYS[0]].length:g} m solar arrays and a "
                f"{scene.bodies[BOOM].length:g} m boom (J = {J:.1f} kg m²)")
ax_th.legend(loc="lower right", fontsize="small")
ax_dev.plot(t, np.degrees(theta["flexible"] - theta_r), color="#1f77b4", label="hub, flexible")
ax_dev.plot(t, np.degrees(theta["flexible"] - Phi), color="k", ls=":", lw=1.2,
            label=r"$\theta - \Phi$: what the wings' deflection explains")
ax_dev.plot(t, np.degrees(theta["stiff"] - theta_r), color="#d62728", label=f"hub, appendages x{STIFF:g} stiffer")
ax_dev.axhline(0.0, color="0.6", lw=0.8)
ax_dev.set_ylabel(r"$\theta - \theta_r$ [deg]")
ax_dev.legend(loc="upper right", fontsize="small")
for b, colour, ls, lw in zip(ARRAYS, ("#2ca02c", "#9467bd"), ("-", (0, (1.5, 2.5))), (3.0, 2.0)):
    ax_u.plot(t, 1e3 * tip_u[:, b, 1], color=colour, ls=ls, lw=lw, label=f"{scene.bodies[b].name}")
ax_u.axhline(0.0, color="0.6", lw=0.8)
ax_u.set_ylabel("array tip deflection $u_y$ [mm]\n(out of panel, wing axes)")
ax_u.legend(loc="upper left", fontsize="small", title="the same by symmetry", title_fontsize="small")
ax_tau.plot(t, [slew_torque(v) for v in t], color="#ff7f0e", label=r"slew torque $\tau$ on the hub")
ax_tau.set_ylabel(r"$\tau$ [N m]")
ax_tau.set_xlabel("time $t$ [s]")
ax_w = ax_tau.twinx()
ax_w.plot(t, res["joint_rates"][:, spin] * 30 / math.pi, color="0.4", ls="-.", label="wheel rate (right axis)")
ax_w.set_ylabel("wheel rate [rpm]")
lines = ax_tau.get_lines() + ax_w.get_lines()
ax_tau.legend(lines, [ln.get_label() for ln in lines], loc="upper right", fontsize="small")
for ax in (ax_th, ax_dev, ax_u, ax_tau):
    ax.grid(True, alpha=0.3)
plot_path = out_dir / "spacecraft_slew.png"
fig.savefig(plot_path, format="png")

deflection = np.max(np.abs(tip_u[:, ARRAYS, 1]), axis=1)
step = int(np.argmax(deflection))
span = 2 * scene.bodies[ARRAYS[0]].length
scale = float(min(50.0, max(1.0, round(0.05 * span / max(deflection[step], 1e-12)))))
render_path = viz.render_chain(out_dir / "spacecraft_slew_flexible.npz", out_dir / "spacecraft_slew_3d.png",
                               step=step, scale=scale, color_by="deflection",
                               title=f"t = {t[step]:.1f} s: hub at {math.degrees(theta['flexible'][step]):.2f} deg, "
                                     f"array tips {1e3 * deflection[step]:.1f} mm")
print(f"\nwrote {plot_path}\nwrote {render_path} (t = {t[step]:.1f} s, deflection x{scale:g})")
# -

# ## Checks
#
# Each check compares numbers of this run with something they must satisfy,
# with a tolerance justified by what is measured, and fails the demo (exit
# status 1) if they do not.
#
# 1. **Momentum.** Wheel and spacecraft together: the angular and linear
#    momenta (the simulation's channels, inertial, about the origin) stay
#    zero, to 1e-10 of the wheel's peak momentum $s_H$ = 11.4 N m s (and of
#    $s_H/r_{\rm tip}$ for $P$); measured 4.5e-13 with `snes_rtol = 1e-13`.
#    The spacecraft's share, $H_z$ minus the wheel's $J_w(\Omega_z +
#    \dot\varphi_w)$ (and its transverse and orbital parts), equals the torque
#    impulse as the midpoint rule takes it, $\sum\Delta t\,\tau(t_{n+1/2})$,
#    to 1e-10 of $s_H$ (measured 1.3e-13), and the exact $\int_0^t\tau$
#    within the composite midpoint rule's error $\Delta t^2/24\,|\tau'(t) -
#    \tau'(0)|$ (measured 2.08e-4 N m s, which is that error).
# 2. **Energy balance.** $E = K + U + V - W + D$ (kinetic, strain, drive
#    springs, work of the torques, damping) is constant up to the time error.
#    Its largest drift over the largest kinetic energy (`run_quality`; the
#    energy scale is the wheel's 808 J) is 5.5e-5 at $\Delta t$ and 2.2e-4 at
#    $2\Delta t$, order 2.00 (first 4 s: 5.0e-4 and 2.0e-3): below 1e-3 and
#    of order 2 ± 0.3. The drift comes from the trapezoidal rule for the work
#    of the wheel's torque. *While coasting* (full run) nothing does work and
#    the midpoint rule keeps the energy of the vibrating spacecraft to the
#    Newton tolerance: measured 5e-14 J of the 7.1e-6 J vibration energy
#    at $T$; allowed 1e-6 of it.
# 3. **Rigid limit.** The stiff spacecraft (appendages 10⁴ times stiffer)
#    follows the midpoint rule on $J\ddot\theta = \tau$ (computed here, with
#    the momentum increments $\Delta t\,\tau(t_{n+1/2})$ and the Cayley
#    rotation of the Euler parameters) to 1.2e-5°, 2.7e-4 of the flexible
#    spacecraft's 0.044°; allowed 1e-3 of it. Static flexibility leaves 1e-4
#    (deflections scale as $1/E$); the rest is the time error of the stiff
#    wings' modes, now 100 times higher and unresolved (4.6 times more at
#    $2\Delta t$). That discrete rigid solution differs from the closed form
#    $\theta_r$ by its time error, 5.3e-4° (2.1e-3° at $2\Delta t$: order 2).
# 4. **Mean angle.** The flexible spacecraft's mean angle $\Phi$ follows the
#    same discrete rigid solution to 3.8e-6° (first 4 s: 8.8e-8°), within the
#    second-order terms: the section inertia of the bent wings times their
#    tip rotations about z plus the largest change of $\rho^2/\rho_0^2$ times
#    the slew (6.0e-5°), while the hub itself leaves it by 0.044°. At the end
#    (full run) the hub angle is 30° plus what the wings' deflection explains,
#    $\theta - \Phi$ = -0.0039° (the residual vibration), plus the time error
#    5.3e-4°: 29.99664°.
# 5. **Symmetry.** The hub turns about z only ($|\Omega_{x,y}|/|\Omega_z|$),
#    both wings deflect alike, the hub's origin stays on the axis: all to
#    3e-14 of their scales; allowed 1e-10. The boom, on the axis, does not bend.

# +
def rigid_midpoint(times, dt):
    """The implicit midpoint rule on the rigid spacecraft, J dOmega/dt = tau(t), at ``times`` (rad).

    The momentum difference form gives Omega_{n+1} = Omega_n + dt tau(t_{n+1/2}) / J, and the midpoint
    rule on the Euler parameters of a rotation about a fixed axis turns by 2 atan(dt Omega_mid / 2)
    (a Cayley step) instead of dt Omega_mid."""
    n = round(times[-1] / dt)
    omega, angle = 0.0, np.zeros(n + 1)
    for k in range(n):
        new = omega + dt * slew_torque((k + 0.5) * dt) / J
        angle[k + 1] = angle[k] + 2 * math.atan(dt * (omega + new) / 4)
        omega = new
    return np.interp(times, dt * np.arange(n + 1), angle)


theta_d = rigid_midpoint(t, DT)
failures = []


def check(name: str, ok: bool, detail: str) -> None:
    print(f"[{'PASS' if ok else 'FAIL'}] {name}: {detail}")
    if not ok:
        failures.append(name)


def skip(name: str, why: str) -> None:
    print(f"[SKIP] {name}: {why}")


print("\n--- checks ---")
# 1. momentum
H, P = res["angular_momentum"], res["linear_momentum"]
Om, C1 = res["base_angular_velocity"], res["C1"]
J_T = wheel.inertia[0][0]
H_wheel_body = np.stack([J_T * Om[:, 0], J_T * Om[:, 1], J_W * (Om[:, 2] + res["joint_rates"][:, spin])], axis=1)
H_wheel = np.einsum("nji,nj->ni", C1, H_wheel_body)     # inertial axes: C1^T h (the wheel is axisymmetric)
H_wheel += wheel.mass * np.cross(res["base_position"], np.einsum("nji,nj->ni", C1, res["base_velocity"]))
H_sc = H[:, 2] - H_wheel[:, 2]
impulse_d = np.interp(t, DT * np.arange(round(T_END / DT) + 1),
                      np.concatenate([[0.0], np.cumsum([DT * slew_torque((k + 0.5) * DT)
                                                        for k in range(round(T_END / DT))])]))
s_H = float(np.max(np.abs(H_wheel[:, 2])))                # N m s, the wheel's peak momentum
s_P = s_H / float(np.max(np.abs(res["centreline"][0, :, :2])))  # N s, that momentum at the wing tips' radius
dev_total = max(float(np.max(np.abs(H))) / s_H, float(np.max(np.abs(P))) / s_P)
dev_d = float(np.max(np.abs(H_sc - impulse_d))) / s_H
quad = DT**2 / 24 * TAU0 * OMEGA_T * np.abs(np.cos(OMEGA_T * np.minimum(t, T_SLEW)) - 1)  # dt^2/24 |tau'(t) - tau'(0)|
dev_q = float(np.max(np.abs(H_sc - torque_impulse(t)) - 1.01 * quad))
check("momentum", dev_total <= 1e-10 and dev_d <= 1e-10 and dev_q <= 1e-10 * s_H,
      f"total |H|, |P| stay zero: |H| / s_H, |P| r_tip / s_H <= {dev_total:.1e} (s_H = {s_H:.3f} N m s, the wheel's peak); "
      f"spacecraft H_z = sum dt tau(t_n+1/2) to {dev_d:.1e} (both <= 1e-10), = int tau dt to "
      f"{np.max(np.abs(H_sc - torque_impulse(t))):.2e} N m s, within the midpoint quadrature error "
      f"dt^2/24 |tau'(t) - tau'(0)| <= {quad.max():.2e}")

# 2. energy
def energy(r):
    return r["kinetic"] + r["strain"] + r["potential"] - r["work"] + r["dissipated"]


e_fine = float(res["quality_energy_residual"])
e_coarse = float(runs["coarse"]["quality_energy_residual"])
order = math.log2(e_coarse / e_fine)
check("energy balance", e_fine <= 1e-3 and abs(order - 2) <= 0.3,
      f"max |E(t) - E(0)| / max K = {e_fine:.2e} (<= 1e-3) at dt = {DT:g} s, {e_coarse:.2e} at {2 * DT:g} s: "
      f"order {order:.2f} (2 +- 0.3); E = K + U + V - W + D, max K = {res['kinetic'].max():.1f} J (the wheel)")
if full_run:
    coast = t >= T_SLEW - 1e-9
    k0 = int(np.flatnonzero(coast)[0])
    E = energy(res)
    vibration = float(res["kinetic"][k0] + res["strain"][k0])
    drift = float(np.max(np.abs(E[coast] - E[k0])))
    check("energy while coasting", drift <= 1e-6 * vibration,
          f"after the slew max |E(t) - E(T)| = {drift:.1e} J <= 1e-6 of the vibration energy {vibration:.3e} J "
          f"(dissipated meanwhile {res['dissipated'][-1] - res['dissipated'][k0]:.2e} J)")
else:
    skip("energy while coasting", f"needs the full {FULL_T_END:g} s run (this one: {T_END:g} s)")

# 3. rigid limit
flex_dev = float(np.max(np.abs(theta["flexible"] - theta_d)))
stiff_dev = float(np.max(np.abs(theta["stiff"] - theta_d)))
time_err = float(np.max(np.abs(theta_d - theta_r)))
time_err_2 = float(np.max(np.abs(rigid_midpoint(t, 2 * DT) - theta_r)))
check("rigid limit", stiff_dev <= 1e-3 * flex_dev and math.log2(time_err_2 / time_err) > 1.7,
      f"stiff spacecraft vs the midpoint rule on J theta'' = tau: {math.degrees(stiff_dev):.1e} deg "
      f"<= 1e-3 of the flexible one's {math.degrees(flex_dev):.4f} deg; the closed form differs by the time error "
      f"{math.degrees(time_err):.1e} deg ({math.degrees(time_err_2):.1e} at 2 dt: order "
      f"{math.log2(time_err_2 / time_err):.2f})")

def section_momentum_bound(r) -> float:
    """Bound (kg m^2 rad) on the wings' section inertia times their elastic section rotation about z:
    sum L |n_k| J_k max|psi_k(tip)|, n = the hub's z axis in wing axes (a cantilever's rotations are largest
    at its tip)."""
    out = 0.0
    for b in ARRAYS:
        body, n = scene.bodies[b], body_frame(scene.bodies[b])[:, 2]
        psi = np.max(np.abs(r["tip_psi"][:, b]), axis=0)
        out += body.length * float(np.abs(n) @ (np.array([body.Jxx, body.Jyy, body.Jzz]) * psi))
    return out


allow = section_momentum_bound(res) / J + float(eps.max()) * THETA_SLEW + 1e-9
dev_Phi = float(np.max(np.abs(Phi - theta_d)))
detail = (f"max |Phi - theta_rigid| = {math.degrees(dev_Phi):.1e} deg <= {math.degrees(allow):.1e} (the second-order "
          f"terms: section inertia x tip rotations, max rho^2 change {eps.max():.1e} x slew) while the hub leaves "
          f"it by {math.degrees(flex_dev):.4f} deg")
if full_run:
    final = theta["flexible"][-1]
    explained = float(theta["flexible"][-1] - Phi[-1])
    ok_final = abs(final - THETA_SLEW - explained) <= allow + abs(theta_d[-1] - THETA_SLEW)
    detail += (f"; final hub angle {math.degrees(final):.5f} deg = 30 deg {math.degrees(explained):+.5f} "
               f"(the wings' deflection) {math.degrees(final - THETA_SLEW - explained):+.1e}")
else:
    ok_final = True
    detail += f"; the final angle needs the full {FULL_T_END:g} s run"
check("mean angle", dev_Phi <= allow and ok_final, detail)

# 4. symmetry
sym = max(float(np.max(np.abs(Om[:, :2]))) / float(np.max(np.abs(Om[:, 2]))),
          float(np.max(np.abs(tip_u[:, ARRAYS[0]] - tip_u[:, ARRAYS[1]]))) / float(np.max(np.abs(tip_u[:, ARRAYS]))),
          float(np.max(np.abs(res["base_position"][:, :2]))) / scene.bodies[ARRAYS[0]].length)
check("symmetry", sym <= 1e-10,
      f"hub rate about x, y / about z, the wings' tip deflections' difference / their size, the hub's drift off "
      f"the axis / wing length: all {sym:.1e} (<= 1e-10); boom tip "
      f"{1e3 * float(np.max(np.abs(tip_u[:, BOOM]))):.1e} mm")

print(f"\ndemo wall time {time.perf_counter() - DEMO_START:.1f} s")
if failures:
    print(f"{len(failures)} check(s) failed: {', '.join(failures)}")
    sys.exit(1)
print("all checks passed")
# -
