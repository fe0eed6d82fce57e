# ---
# jupyter:
#   jupytext:
#     formats: py:light
#     text_representation:
#       extension: .py
#       format_name: light
# ---

# # A two-link flexible arm slewing through 90°
#
# This demo simulates a planar two-link robot arm whose links are flexible
# aluminium bars, with **dolfmb** (flexible multibody chains in DOLFINx). It
# runs the scene `demos/two_link_arm.toml`, writes the results to `results/`
# (an NPZ file, a plot of the tip deflections and energies, a 3-D picture of
# the bent arm, a GIF of its motion), prints the key numbers and then checks
# its own numbers against three things they must satisfy: the energy
# balance, a closed-form rigid-arm solution, and the angular-momentum theorem.
#
#     python demos/two_link_arm.py [--t-end SECONDS] [--out DIR]
#
# (`make demo` runs it; `--t-end` shortens the run, e.g. for the tests.)
#
# ## The model
#
# The arm moves in the horizontal x-y plane; there is no gravity in the model.
#
# * **Bodies.** Body 1, the *upper arm* (1.0 m), and body 2, the *forearm*
#   (0.8 m), are Timoshenko beams: flat bars 25 mm x 3 mm and 20 mm x 2 mm,
#   thin in the plane of motion. Each body i carries a *floating frame* with
#   origin O_i at its inboard hinge and x_i along the undeformed bar; in these
#   axes the elastic state is five fields of the axial coordinate x,
#   the deflections u_y, u_z and the section rotations psi_x (torsion),
#   psi_y, psi_z. In-plane bending (u_y, psi_z; E I_z) is soft, out-of-plane
#   bending (u_z, psi_y; E I_y = 70-100 E I_z) stiff, shear (k G A) and
#   torsion (G J) very stiff. The strain energy is
#
#   $$V_i = \frac12\int_0^{l_i} \Big[G J\,\psi_x'^2 + E I_y\,\psi_y'^2 + E I_z\,\psi_z'^2
#          + k G A\,(u_y' - \psi_z)^2 + k G A\,(u_z' + \psi_y)^2\Big]\,dx,$$
#
#   and the kinetic energy density is $\tfrac12\rho A\,|V|^2 + \tfrac12\,\Omega\cdot J_c\,\Omega$
#   with the absolute velocity $V = V_{oi} + \Omega_i \times (r + u) + \dot u$
#   of a point of the centreline and the absolute angular velocity
#   $\Omega = \Omega_i + \dot\psi$ of its section.
#
# * **Hinges.** Body 1 is joined to the ground at the origin by a revolute hinge
#   about z (angle theta_1); body 2 is joined to the *tip section* of body 1 by a
#   revolute hinge about that section's z axis (angle theta_2). So the forearm's
#   frame turns with the upper arm's tip rotation psi(l_1) as well as with
#   theta_2: bending of the upper arm swings the forearm, and out-of-plane
#   bending or torsion of the upper arm tilts it.
#
# * **Quasi-velocities.** Following Meirovitch and Stemple's hybrid
#   formulation, the motion of every floating frame is described by its
#   velocity V_oi and angular velocity Omega_i *in its own axes*. These are
#   quasi-velocities (not derivatives of any set of coordinates); they follow
#   recursively along the chain from the hinge rates and the elastic tip
#   motion, e.g. $\Omega_1 = \dot\theta_1\,e_z$ and $\Omega_2 = C_2(\Omega_1 +
#   \dot\psi_1(l_1)) + \dot\theta_2\,e_z$. Lagrange's equations in
#   quasi-coordinates give ODEs for the hinge motion, coupled to the beam PDEs
#   and their boundary conditions; dolfmb writes only the energies above in
#   UFL and lets UFL differentiate them into the residual and the Jacobian.
#
# * **What is computed.** Each field is discretised with 8 quadratic Lagrange
#   elements per link (shear terms with the 2-point Gauss rule, free of
#   locking); the unknowns are the interior field values, the tip values of
#   each link (needed by the next link's kinematics), the hinge angles and all
#   their rates. The implicit midpoint rule (second order) advances them with
#   a fixed step of 2 ms; the momentum rates are taken in difference form, so
#   momentum balances hold step by step to solver tolerance.
#
# * **The load case.** Both hinge torques follow $\tau_k = A_k \sin(2\pi t/T)$,
#   T = 2.5 s: accelerate for half the time, brake for the other half (a
#   smooth bang-bang). $A_1$ = 0.38 N m turns a rigid arm by 89.7° and brings
#   it to rest at t = T; $A_2$ is the elbow torque that would keep a *rigid*
#   forearm aligned with the upper arm (see the rigid reference below), so
#   the elbow angle is a pure flexibility effect. At t = 1 s a short
#   out-of-plane push (5 N/m on the upper arm for about 50 ms) sets the stiff
#   out-of-plane bending and torsion modes ringing.

# +
import argparse
import dataclasses
import os
import pathlib
import sys
import time

DEMO_START = time.perf_counter()

# Off-screen rendering without a display: VTK through EGL, matplotlib
# through Agg. Set before pyvista/matplotlib are imported; a choice already
# made (e.g. by the Makefile) wins.
os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")
os.environ.setdefault("MPLBACKEND", "Agg")

import dolfmb  # noqa: F401  first: with the DOLFINx wheel it loads the right PETSc before dolfinx

import numpy as np
from dolfmb import animate, viz
from dolfmb.coupling import active_fields, build_layout
from dolfmb.scene import FlexibleBody, load_scene
from dolfmb.simulate import describe, simulate

try:
    HERE = pathlib.Path(__file__).resolve().parent
except NameError:  # run as a notebook (jupytext): from the repository root or demos/
    HERE = pathlib.Path.cwd() / "demos" if (pathlib.Path.cwd() / "demos").is_dir() else pathlib.Path.cwd()

parser = argparse.ArgumentParser(description="Two-link flexible arm demo of dolfmb.")
parser.add_argument("--t-end", type=float, default=None, metavar="SECONDS",
                    help="simulated time (default: solver.t_end of the scene, 2.5 s)")
parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("results"), metavar="DIR",
                    help="output directory (default: results/)")
args, unknown = parser.parse_known_args()
if unknown and "ipykernel" not in sys.modules:
    parser.error(f"unrecognized arguments: {' '.join(unknown)}")
# -

# ## The scene
#
# The scene lives in `demos/two_link_arm.toml` (schema: `docs/scene-schema.md`);
# `load_scene` reads and validates it. `--t-end` replaces `solver.t_end`
# through `dataclasses.replace`, which validates the new value again.

# +
scene = load_scene(HERE / "two_link_arm.toml")
if args.t_end is not None:
    if args.t_end < 10 * scene.solver.dt:
        parser.error(f"--t-end {args.t_end:g}: the checks need at least 10 steps of {scene.solver.dt:g} s")
    scene = dataclasses.replace(scene, solver=dataclasses.replace(scene.solver, t_end=args.t_end))
out_dir = args.out
out_dir.mkdir(parents=True, exist_ok=True)
print(describe(scene))


def n_unknowns(scene) -> int:
    """Number of unknowns: interior field values and rates, global coordinates and speeds."""
    layout = build_layout(scene)
    n_fields = len(active_fields(scene))
    n = sum(2 * n_fields * (b.cells * b.degree - 1) for b in scene.bodies if isinstance(b, FlexibleBody))
    return n + layout.nq + layout.nw


upper, fore = scene.bodies
tau1_law = scene.base.joint.torques[0]
tau2_law = scene.hinges[0].torques[0]
# -

# ## A rigid-arm reference, in closed form
#
# If both links were rigid and the elbow did not move, the arm would be one
# rigid body turning about the shoulder, with moment of inertia
#
# $$J = \mu_1 l_1^3/3 + \mu_2\,(l_1^2 l_2 + l_1 l_2^2 + l_2^3/3) + J_{zz,1} l_1 + J_{zz,2} l_2$$
#
# ($\mu = \rho A$, $J_{zz} = \rho I_z$ the section inertia per length, the
# rigid limit of the same model), so $J\ddot\theta_r = \tau_1(t)$ and
# $\theta_r(t) = J^{-1}\int_0^t\!\int_0^{t'}\tau_1$: for the sinusoid,
# $\theta_r(T) = A_1T^2/(2\pi J)$ with $\dot\theta_r(T) = 0$. The elbow keeps a
# rigid forearm aligned if it supplies the forearm's angular acceleration
# about the elbow, $\tau_2 = (J_{2e} + \mu_2 l_2\,l_1 l_2/2)\,\ddot\theta_r$
# with $J_{2e} = \mu_2 l_2^3/3 + J_{zz,2}l_2$ (the centripetal acceleration
# of the elbow points along the forearm and has no moment about it). Hence the
# elbow amplitude $A_2 = A_1 (J_{2e} + \mu_2 l_1 l_2^2/2)/J$ written in the
# scene; we recompute it here from the section data.

# +
mu1, mu2 = upper.rho * upper.A, fore.rho * fore.A
l1, l2 = upper.length, fore.length
J_sec = upper.Jzz * l1 + fore.Jzz * l2
J_rigid = mu1 * l1**3 / 3 + mu2 * (l1**2 * l2 + l1 * l2**2 + l2**3 / 3) + J_sec
lock_ratio = (mu2 * l2**3 / 3 + fore.Jzz * l2 + mu2 * l1 * l2**2 / 2) / J_rigid


def law_integrals(law, t_end, n=20001):
    """Fine grid t, f(t), int_0^t f and int_0^t int_0^t' f (trapezoidal rule)."""
    tt = np.linspace(0.0, t_end, n)
    f = np.asarray(law.value_at(tt), dtype=float)
    i1 = np.concatenate([[0.0], np.cumsum(0.5 * np.diff(tt) * (f[1:] + f[:-1]))])
    i2 = np.concatenate([[0.0], np.cumsum(0.5 * np.diff(tt) * (i1[1:] + i1[:-1]))])
    return tt, f, i1, i2


t_end = scene.solver.t_end
tt, tau1_fine, tau1_int, tau1_int2 = law_integrals(tau1_law, t_end)
tau2_fine = np.asarray(tau2_law.value_at(tt), dtype=float)
lock_error = np.max(np.abs(tau2_fine - lock_ratio * tau1_fine)) / np.max(np.abs(tau1_fine))
print(f"\nrigid arm: J = {J_rigid:.6g} kg m^2 about the shoulder, "
      f"theta_r(t_end) = {np.degrees(tau1_int2[-1] / J_rigid):.3f} deg; "
      f"elbow lock ratio {lock_ratio:.7f} (scene torques deviate by {lock_error:.1e} of max tau_1)")
if lock_error > 1e-5:
    sys.exit("the elbow torque of the scene is not the rigid-lock torque: the closed-form reference "
             "below would not apply (edit hinges[0].torques or the check)")
# -

# ## Simulation
#
# `simulate` builds the forms (the first run JIT-compiles them, about 30 s;
# later runs reuse the cache), integrates to `t_end` and writes the NPZ as it
# goes. The channels are described in `dolfmb/results.py`.

# +
npz_path = out_dir / "two_link_arm.npz"
print(f"\nsimulating {t_end:g} s with dt = {scene.solver.dt:g} s ...", flush=True)
start = time.perf_counter()
res = simulate(scene, npz_path, progress=True)
wall = time.perf_counter() - start
print(f"wrote {npz_path} ({wall:.1f} s wall time)")

t = res["t"]
theta = res["joint_angles"]          # (n_t, 2): theta_1, theta_2 [rad]
tip_u = res["tip_u"]                 # (n_t, 2, 3): (0, u_y, u_z) of each tip, body axes [m]
kinetic, strain, work = res["kinetic"], res["strain"], res["work"]
# -

# ## Pictures
#
# `plot_tips` plots the elastic tip deflections in body axes (solid u_y,
# dashed u_z) and the energies; `render_chain` draws the arm with pyvista,
# here at the largest upper-arm deflection in the second half of the run (the
# braking half of the full slew), with the elastic deflections exaggerated
# (the grey line is the arm at t = 0).

# +
plot_path = viz.plot_tips(npz_path, out_dir / "two_link_arm_tips.png")
late = np.flatnonzero(t >= 0.5 * t[-1])
step = int(late[np.argmax(np.abs(tip_u[late, 0, 1]))])
peak_defl = np.max(np.abs(tip_u[:, :, 1:]))
scale = float(min(20.0, max(1.0, round(0.15 * (l1 + l2) / max(peak_defl, 1e-12)))))
render_path = viz.render_chain(npz_path, out_dir / "two_link_arm_chain.png", step=step, scale=scale,
                               color_by="deflection")
print(f"wrote {plot_path}\nwrote {render_path} (t = {t[step]:.3f} s, deflections x{scale:g})")
# -

# `dolfmb.animate` makes a movie of the run (the command line's `dolfmb
# animate`): here a small GIF of at most 26 frames (about 5 s to draw), the
# elastic displacement magnified by the same factor about the rigid arm (the
# thin grey line: the arm with the same hinge angles and no deflection),
# coloured by its size, with the time on every frame.

# +
every = max(1, -(-(len(t) - 1) // 25))
gif_path, n_frames = animate.animate(npz_path, out_dir / "two_link_arm.gif", scale=scale, color="displacement",
                                     every=every, fps=8, window_size=(480, 304))
print(f"wrote {gif_path} ({n_frames} frames, every {every}. record, deflections x{scale:g})")
# -

# ## Key numbers

# +
peak_uy = 1e3 * np.max(np.abs(tip_u[:, :, 1]), axis=0)
peak_uz = 1e3 * np.max(np.abs(tip_u[:, :, 2]), axis=0)
balance = kinetic + strain - work
energy_error = np.max(np.abs(balance - balance[0])) / np.max(kinetic)
theta_r = np.interp(t, tt, tau1_int2) / J_rigid

print("\n--- key numbers ---")
print(f"final hinge angles        theta_1 = {np.degrees(theta[-1, 0]):9.4f} deg   "
      f"theta_2 = {np.degrees(theta[-1, 1]):8.4f} deg   "
      f"(rigid arm: {np.degrees(theta_r[-1]):.4f} deg, 0 deg)")
for b, body in enumerate(scene.bodies):
    print(f"peak tip deflection       {body.name:10s} u_y = {peak_uy[b]:7.2f} mm   u_z = {peak_uz[b]:6.3f} mm")
print(f"energy balance error      max|T + U - W - (T + U - W)(0)| / max T = {energy_error:.2e}")
print(f"wall time                 {wall:.1f} s for {int(round(t_end / scene.solver.dt))} steps")
print(f"unknowns                  {n_unknowns(scene)}")
# -

# ## Checks
#
# Each check compares numbers of this run with something they must satisfy
# and fails the demo (exit status 1) if they do not.
#
# ### 1. Energy balance, with a Richardson-style order estimate
#
# Without damping, T + U - W (kinetic plus strain energy minus the work of
# the torques and the load, accumulated by the trapezoidal rule) is constant.
# The midpoint rule does not conserve it exactly (T depends on the
# configuration) and W is a quadrature, but both errors are second order. So
# we repeat the run with twice the step and require the observed order
# $p = \log_2(e(2\Delta t)/e(\Delta t))$ to be 2 within ±0.3, where e is the
# largest drift of T + U - W relative to max T; the difference of the two
# runs also gives a Richardson estimate $(x_{\Delta t} - x_{2\Delta t})/3$ of
# the time-discretisation error of a result x of the main run.
#
# Measured for the full 2.5 s scene: e = 1.21e-4 at 4 ms, 3.02e-5 at 2 ms,
# 7.52e-6 at 1 ms (ratios 4.01 and 4.02; most of it comes from the 50 ms
# push, without it e = 2.5e-6 at 2 ms); for the first 0.2 s alone (as in the
# tests, when T is still small) e = 1.09e-3 at 4 ms and 2.85e-4 at 2 ms
# (ratio 3.8). So the error is truncation error, and the sharp test is the
# order: it fails for any error that does not shrink like dt^2 (a missing or
# wrong power term, a non-converged solve: the work of the torques alone is
# about max T, e ~ 1). On top, e(dt) must stay below 1e-3, 3.5 times the
# short-run and 33 times the full-run value at 2 ms. When e is at the
# Newton-tolerance floor an order means nothing; the order test is then
# skipped, and says so.

# +
failures = []


def check(name: str, ok: bool, detail: str) -> None:
    print(f"[{'PASS' if ok else 'FAIL'}] {name}: {detail}")
    if not ok:
        failures.append(name)


print("\n--- checks ---")
print(f"(re-running with dt = {2 * scene.solver.dt:g} s for the order estimate ...)", flush=True)
coarse_solver = dataclasses.replace(scene.solver, dt=2 * scene.solver.dt, output_every=1)
coarse = simulate(dataclasses.replace(scene, solver=coarse_solver), None, progress=False)
# output times common to both runs
common = np.intersect1d(np.round(t, 9), np.round(coarse["t"], 9))
fine_idx = np.searchsorted(np.round(t, 9), common)
coarse_idx = np.searchsorted(np.round(coarse["t"], 9), common)
balance_c = coarse["kinetic"] + coarse["strain"] - coarse["work"]
energy_error_c = np.max(np.abs(balance_c - balance_c[0])) / np.max(coarse["kinetic"])
ENERGY_TOL = 1e-3
FLOOR = 1e-9  # Newton tolerances (rtol 1e-10) leave errors of this size
if energy_error_c > 100 * FLOOR:
    order = np.log2(energy_error_c / energy_error)
    order_ok, order_txt = abs(order - 2.0) <= 0.3, f"observed order p = {order:.2f} (expect 2 +- 0.3)"
else:
    order_ok, order_txt = True, "order test skipped (errors at the solver-tolerance floor)"
check("energy balance", energy_error <= ENERGY_TOL and order_ok,
      f"e(dt) = {energy_error:.2e} <= {ENERGY_TOL:g}, e(2 dt) = {energy_error_c:.2e}, {order_txt}")
richardson = np.abs(theta[fine_idx] - coarse["joint_angles"][coarse_idx]).max(axis=0) / 3
print(f"       Richardson error estimate of the hinge angles of the main run: "
      f"theta_1 {np.degrees(richardson[0]):.1e} deg, theta_2 {np.degrees(richardson[1]):.1e} deg")
# -

# ### 2. The rigid limit: what flexibility explains
#
# The shoulder torque is the only external moment about the shoulder axis
# (the hinge reaction passes through the origin or acts about x and y, the
# push acts along z, the elbow torque is internal), so the angular momentum
# about that axis is $H_z(t) = \int_0^t \tau_1$ for the flexible arm *and*
# for the rigid one. Write it with the in-plane polar coordinates (rho, phi)
# of the centreline points, $H_z = \int \mu\,\rho^2\dot\phi\,ds$ + section
# terms, and define the arm's mean angle
# $\Phi = \int \mu\,\rho_0^2\,\phi\,ds \,/ \int \mu\,\rho_0^2\,ds$ with the
# undeformed radii rho_0. Integrating $H_z$ in time and subtracting the rigid
# solution leaves
#
# $$\Phi - \theta_r = \frac{-\int_0^t\!\int \mu\,(\rho^2 - \rho_0^2)\,\dot\phi\,ds\,dt'
#   + \text{(section inertia terms)}}{\int\mu\rho_0^2\,ds},$$
#
# which is of *second* order in the deflections: the links do not stretch,
# so $\epsilon = \rho^2/\rho_0^2 - 1$ is quadratic in the deflection angles.
# The forearm frame is carried by the upper arm's tip section through the
# exact rotation $E = \exp(-\tilde\psi(l_1))$ (`model.tip_frames = "exact"`, the
# default). With the paper's frames (`tip_frames = "paper"`),
# $E = I - \tilde\psi(l_1)$ is a rotation only to first order: it scales
# the elbow velocity seen by the forearm and the forearm's output positions
# by up to $1 + \delta$, $\delta = \sqrt{1 + |\psi(l_1)|^2} - 1$, and each
# changes $\rho^2\dot\phi$ terms by at most $2\delta + \delta^2$ (with
# exact frames $\delta = 0$). So
#
# $$|\Phi - \theta_r| \le \int_0^t (\max_s|\epsilon| + 4\delta + 2\delta^2)\,d\bar\phi
#   + \frac{\sum J_{\max}\,l}{\int\mu\rho_0^2}\,(|\theta_r| + 1) + 2\,\mathrm{Rich}(\Phi),$$
#
# with $d\bar\phi = \int\mu\rho_0^2|\dot\phi|\,ds\,dt / \int\mu\rho_0^2\,ds$ the
# mean angle travelled (summed over the output intervals, taking the larger
# end value of the bracket), the section inertias (largest of J_xx, J_yy, J_zz
# per length; 1e-4 of J here) left out of Phi, and twice the Richardson
# estimate of the time-discretisation error of Phi. That is check 2a.
#
# Check 2b is about the hinge angle. $\theta_1 = \Phi - \langle\delta\phi\rangle$,
# where $\delta\phi = \phi - \theta_1$ is the angular deflection of a point
# of the arm away from the upper arm's hinge axis as seen from the shoulder,
# and $\langle\,\rangle$ the mean with weights $\mu\rho_0^2$. So the hinge
# angle may differ from the rigid one by the peak angular deflection
# $\max_s|\delta\phi|$ ("peak deflection over radius") plus the 2a
# allowance, not more. The polar angles come from the centreline channel
# (the nodes of the P2 elements: Simpson's rule), the hinge angles from the
# joint-angle channel, psi(l_1) from the tip-rotation channel.

# +
def mean_angle(result):
    """Phi(t), mean travel, max |delta phi|(t), max |epsilon|(t) of a result; int mu rho0^2 ds."""
    x = result["centreline"]                       # (n_t, n_pts, 3), inertial
    body_of = result["centreline_body"]
    phi = np.unwrap(np.arctan2(x[:, :, 1], x[:, :, 0]), axis=0)
    rho2 = x[:, :, 0] ** 2 + x[:, :, 1] ** 2
    rho0 = np.sqrt(rho2[0])
    weights = np.zeros(x.shape[1])
    for b, body in enumerate(scene.bodies):
        idx = np.flatnonzero(body_of == b)
        h = (rho0[idx[-1]] - rho0[idx[0]]) / (idx.size - 1)
        w = np.ones(idx.size)
        w[1:-1:2], w[2:-1:2] = 4.0, 2.0            # composite Simpson (odd node count: P2)
        weights[idx] += body.rho * body.A * h / 3 * w * rho0[idx] ** 2
    inside = rho0 > 1e-9                           # the shoulder point has no polar angle
    phi, w, J_mu = phi[:, inside], weights[inside], weights.sum()
    Phi = phi @ w / J_mu
    travel = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(phi, axis=0)) @ w)]) / J_mu
    dphi = np.max(np.abs(phi - result["joint_angles"][:, :1]), axis=1)
    eps = np.max(np.abs(rho2[:, inside] / rho0[inside] ** 2 - 1.0), axis=1)
    return Phi, travel, dphi, eps, J_mu


Phi, travel, dphi_max, eps, J_mu = mean_angle(res)
Phi_c = mean_angle(coarse)[0]
assert abs(J_mu + J_sec - J_rigid) < 1e-9 * J_rigid, "Simpson's rule integrates mu rho0^2 exactly"
delta = (np.sqrt(1.0 + np.sum(res["tip_psi"][:, 0] ** 2, axis=1)) - 1.0 if scene.model.tip_frames == "paper"
         else np.zeros(len(res["t"])))  # the stretch of the paper's tip frames; exact frames have none
J_sec_max = sum(max(b.Jxx, b.Jyy, b.Jzz) * b.length for b in scene.bodies)
rich_Phi = np.max(np.abs(Phi[fine_idx] - Phi_c[coarse_idx])) / 3
rate = eps + 4 * delta + 2 * delta**2            # relative size of the second-order terms
second_order = np.concatenate([[0.0], np.cumsum(np.maximum(rate[1:], rate[:-1]) * np.diff(travel))])
tol_2a = second_order + J_sec_max / J_mu * (np.abs(theta_r) + 1.0) + 2 * rich_Phi
dev_mean = np.abs(Phi - theta_r)
k = int(np.argmax(dev_mean / tol_2a))
check("rigid limit, mean angle", bool(np.all(dev_mean <= tol_2a)),
      f"max |Phi - theta_r| = {np.degrees(dev_mean.max()):.3f} deg; worst ratio to the second-order "
      f"allowance {dev_mean[k] / tol_2a[k]:.2f} at t = {t[k]:.2f} s (allowance {np.degrees(tol_2a[k]):.3f} deg; "
      f"max eps = {eps.max():.1e}, max delta = {delta.max():.1e})")
dev_hinge = np.abs(theta[:, 0] - theta_r)
k = int(np.argmax(dev_hinge))
check("rigid limit, hinge angle", bool(np.all(dev_hinge <= dphi_max + tol_2a)),
      f"max |theta_1 - theta_r| = {np.degrees(dev_hinge[k]):.3f} deg at t = {t[k]:.2f} s, where flexibility "
      f"allows {np.degrees(dphi_max[k]):.3f} + {np.degrees(tol_2a[k]):.3f} deg; at t_end "
      f"{np.degrees(dev_hinge[-1]):.3f} deg <= {np.degrees(dphi_max[-1]):.3f} + {np.degrees(tol_2a[-1]):.3f} deg")
# -

# ### 3. The angular-momentum theorem, step by step
#
# The same theorem once more, now with the solver's own angular momentum
# channel (inertial, about the shoulder, from dT/dOmega_1): $H_z(t) =
# \int_0^t\tau_1$. In its conservative difference form the midpoint rule
# satisfies $H_z^{n+1} - H_z^n = \Delta t\,\tau_1(t_{n+1/2})$ up to the Newton
# tolerance, so the only discrepancy is the error of the composite midpoint
# quadrature of tau_1, at most $t\,\Delta t^2 \max|\ddot\tau_1|/24$. We allow
# twice that plus 1e-8 of max H_z (measured: 3.2e-7 N m s for the full run,
# against a bound of 5.0e-7; 4x smaller at half the step).

# +
H = res["angular_momentum"][:, 2]
H_exact = np.interp(t, tt, tau1_int)
tau1_acc = np.max(np.abs(tau1_law.accel_at(tt)))
tol_3 = 2 * t * scene.solver.dt**2 * tau1_acc / 24 + 1e-8 * np.max(np.abs(H_exact))
dev_H = np.abs(H - H_exact)
k = int(np.argmax(dev_H / tol_3))
check("angular momentum", bool(np.all(dev_H <= tol_3)),
      f"max |H_z - int tau_1| = {dev_H.max():.2e} N m s (max H_z = {np.max(np.abs(H)):.3g} N m s), "
      f"worst ratio to the quadrature bound {dev_H[k] / tol_3[k]:.2f}")

print(f"\ndemo wall time {time.perf_counter() - DEMO_START:.1f} s")
if failures:
    print(f"{len(failures)} check(s) failed: {', '.join(failures)}")
    sys.exit(1)
print("all checks passed")
# -
