"""The numpy chain (:mod:`dolfmb.chain`) against the UFL chain of :func:`dolfmb.coupling.chain_frames`.

The forward sweep must give the same frames (direction cosines, origins,
V_o, Omega_r) as the UFL recursion that the old whole-chain forms use, and
its derivatives must be UFL's own: ``Z = ds/dz`` along random coordinate and
virtual-rotation directions and ``T = ds/dw`` along random speed
directions, compared with ``ufl.derivative`` of the same UFL expressions.
Both sides are exact, so they agree to round-off (measured <= 2e-15 of the
values' scale; tolerance 1e-13). The time rates ``dT/dt`` and ``ds/dt`` are
checked against central differences of the sweep itself (h = 1e-6: error
O(h^2) ~ 1e-10 of the scale, measured <= 4e-10; tolerance 1e-8), and
``dT/dt w = Z dq/dt`` exactly (without a driven base, whose speeds are data).

Exact tip frames (``model.tip_frames = "exact"``, issue 10) have no UFL twin: their
rotation and tangent map are checked against scipy's matrix exponential (values
<= 3e-15 for |psi| up to 9 rad; the tangent map against central differences of
expm, h = 1e-6, <= 5e-10), and the sweep's derivatives against complex-step
derivatives of the sweep itself (exact to round-off: measured <= 6e-15 of the
scale, tolerance 1e-13); rates and the pullback are checked as for the paper's
frames.
"""

from __future__ import annotations

import dolfmb  # noqa: F401  (loads the wheel's PETSc before dolfinx)

import basix.ufl
import numpy as np
import pytest
import ufl
from dolfinx import fem
from mpi4py import MPI
from ufl.algorithms import expand_derivatives

from dolfmb.bodies import build_body_mesh
from dolfmb.chain import TipRotation, hat, sweep, topology
from dolfmb.coupling import Globals, build_layout, chain_frames
from dolfmb.laws import TimeLaw
from dolfmb.scene import Base, Joint, Model, RigidBody, Scene, Solver

import scenes


def mixed_chain() -> Scene:
    """Prescribed base (spin and a position law), axial field, a rigid body on a fixed joint,
    then universal and spherical hinges: every joint kind and tip size in one chain."""
    base = Base(kind="prescribed", attitude_law=TimeLaw(law="spinup", rate=2.0, ramp_time=1.0),
                position_laws=(TimeLaw(law="sinusoid", amplitude=0.1, frequency=1.0), None, None))
    block = RigidBody(name="block", mass=3.0, com=(0.1, 0.02, 0.0), inertia=((0.2, 0, 0), (0, 0.3, 0), (0, 0, 0.4)),
                      next_hinge=(0.25, 0.05, -0.02))
    hinges = [Joint(kind="fixed", rotation=(0.1, -0.2, 0.3)),
              Joint(kind="universal", axes=((0, 0, 1), (0, 1, 0))),
              Joint(kind="spherical")]
    bodies = [scenes.aluminium_bar("a", 1.0), block, scenes.aluminium_bar("b", 0.8), scenes.aluminium_bar("c", 0.6)]
    return Scene(name="mixed", model=Model(axial=True), solver=Solver(t_end=0.01, dt=1e-3), base=base,
                 bodies=bodies, hinges=hinges)


SCENES = {"free_chain": lambda: scenes.free_chain(1e-3, 1e-3), "mixed": mixed_chain,
          "hub": lambda: scenes.hub_with_appendage(1e-3, 1e-3), "stiff_chain": lambda: scenes.stiff_chain(1e-3, 1e-3)}


def random_globals(lay, rng):
    return (rng.normal(size=lay.nq) * 0.3, rng.normal(size=lay.nw), rng.normal(size=18))


def scene_with_frames(name: str, frames: str) -> Scene:
    scene = SCENES[name]()
    scene.model.tip_frames = frames
    return scene


FRAMES = ("paper", "exact")


@pytest.mark.parametrize("name", ["free_chain", "mixed"])
def test_sweep_equals_the_ufl_chain_and_its_derivatives(name):
    scene = scene_with_frames(name, "paper")  # the UFL chain has the paper's tip frames
    bm = build_body_mesh(scene, MPI.COMM_WORLD)
    lay = build_layout(scene)
    msh = bm.mesh

    def real(n):
        return fem.functionspace(msh, basix.ufl.real_element("interval", value_shape=(max(n, 1),)))

    gq, gw, pert, gp = (fem.Function(real(n)) for n in (lay.nq, lay.nw, lay.npert, 18))
    g = Globals(lay, gq, gw, pert, gp, const=lambda v: fem.Constant(msh, np.array(v, dtype=float, order="C")))
    items = []
    for fr in chain_frames(scene, g):
        items += [fr.A[i, j] for i in range(3) for j in range(3)] + [fr.R_o[k] for k in range(3)]
        items += [fr.V_o[k] for k in range(3)] + [fr.Omega_r[k] for k in range(3)]
    frames_ufl = ufl.as_vector(items)
    directions = [fem.Function(f.function_space) for f in (gq, pert, gw)]
    exprs = [frames_ufl] + [expand_derivatives(ufl.derivative(frames_ufl, f, d))
                            for f, d in zip((gq, pert, gw), directions)]

    rng = np.random.default_rng(7)
    q, w, prescribed = random_globals(lay, rng)
    gq.x.array[:lay.nq], gw.x.array[:lay.nw], gp.x.array[:] = q, w, prescribed
    for d in directions:
        d.x.array[:] = rng.normal(size=d.x.array.size)
    cells = np.array([0], dtype=np.int32)
    ufl_values = [fem.Expression(e, np.array([[0.5]])).eval(msh, cells).ravel()
                  if not isinstance(e, ufl.constantvalue.Zero) else np.zeros(frames_ufl.ufl_shape[0]) for e in exprs]

    top = topology(scene, lay)
    fr = sweep(top, q, w, prescribed, derivatives=True)
    n = len(scene.bodies)
    dq, dpi, dw = directions[0].x.array[:lay.nq], directions[1].x.array[:lay.npert], directions[2].x.array[:lay.nw]

    def pack(A, R, s):
        return np.concatenate([np.concatenate([A[i].ravel(), R[i], s[i]]) for i in range(n)])

    nq = lay.nq
    mine = [pack(fr.A, fr.R, fr.s),
            pack(fr.dA[..., :nq] @ dq, fr.dR[..., :nq] @ dq, fr.Z[..., :nq] @ dq),
            pack(fr.dA[..., nq:] @ dpi, fr.dR[..., nq:] @ dpi, fr.Z[..., nq:] @ dpi),
            pack(np.zeros((n, 3, 3)), np.zeros((n, 3)), fr.T @ dw)]
    for label, expected, got in zip(("frames", "d/dq", "d/dpi", "d/dw"), ufl_values, mine):
        scale = max(np.max(np.abs(expected)), 1.0)
        assert np.max(np.abs(expected - got)) <= 1e-13 * scale, label


@pytest.mark.parametrize("frames", FRAMES)
@pytest.mark.parametrize("name", list(SCENES))
def test_rates_are_the_derivatives_of_the_sweep(name, frames):
    scene = scene_with_frames(name, frames)
    lay = build_layout(scene)
    top = topology(scene, lay)
    rng = np.random.default_rng(3)
    q, w, prescribed = random_globals(lay, rng)
    q_rate, w_rate, prescribed_rate = random_globals(lay, rng)
    fr = sweep(top, q, w, prescribed, derivatives=True, q_rate=q_rate, w_rate=w_rate, prescribed_rate=prescribed_rate)
    h = 1e-6
    plus = sweep(top, q + h * q_rate, w + h * w_rate, prescribed + h * prescribed_rate)
    minus = sweep(top, q - h * q_rate, w - h * w_rate, prescribed - h * prescribed_rate)
    for got, fd in ((fr.T_rate, (plus.T - minus.T) / (2 * h)), (fr.s_rate, (plus.s - minus.s) / (2 * h))):
        assert np.max(np.abs(got - fd)) <= 1e-8 * max(np.max(np.abs(fd)), 1.0)
    if scene.base.kind == "prescribed":  # Z then also holds the z-derivative of the driven speeds
        return
    Tw = np.einsum("nij,j->ni", fr.T_rate, w)
    assert np.max(np.abs(Tw - fr.Z[..., :lay.nq] @ q_rate)) <= 1e-13 * max(np.max(np.abs(Tw)), 1.0)


@pytest.mark.parametrize("frames", FRAMES)
@pytest.mark.parametrize("name", list(SCENES))
def test_pullback_equals_the_contracted_derivatives(name, frames):
    """The O(N) backward recursion gives the same vector-Jacobian products as contracting the
    sweep's T, Z, dA and dR (measured <= 4e-16 of the scale; tolerance 1e-13)."""
    from dolfmb.chain import pullback

    scene = scene_with_frames(name, frames)
    lay = build_layout(scene)
    top = topology(scene, lay)
    rng = np.random.default_rng(5)
    q, w, prescribed = random_globals(lay, rng)
    n = len(scene.bodies)
    cot_s, cot_A, cot_R = rng.normal(size=(n, 6)), rng.normal(size=(n, 3, 3)), rng.normal(size=(n, 3))
    fr = sweep(top, q, w, prescribed, derivatives=True)
    w_expected = np.einsum("nij,ni->j", fr.T, cot_s)
    z_expected = (np.einsum("nij,ni->j", fr.Z, cot_s) + np.einsum("nabk,nab->k", fr.dA, cot_A)
                  + np.einsum("nak,na->k", fr.dR, cot_R))
    w_bar, z_bar = pullback(top, sweep(top, q, w, prescribed), w, cot_s, cot_A, cot_R)
    assert np.max(np.abs(w_bar - w_expected)) <= 1e-13 * np.max(np.abs(w_expected))
    assert np.max(np.abs(z_bar - z_expected)) <= 1e-13 * np.max(np.abs(z_expected))


@pytest.mark.parametrize("rates", [True, False])
@pytest.mark.parametrize("frames", FRAMES)
@pytest.mark.parametrize("name", list(SCENES))
def test_sweep_of_the_speeds_alone_equals_the_sweep(name, frames, rates):
    """``speeds_only`` (the Jacobian's coordinate columns): the recursion of the vectors [s; s_rate]
    gives the sweep's A, R, s and s_rate for each state of a complex batch, and :func:`speeds_pullback`
    the contraction ``sum T^T a + T_rate^T b`` of the sweep's T and T_rate. The same algebra in another
    order: round-off (measured <= 5e-16 of the scale; tolerance 1e-13)."""
    from dolfmb.chain import speeds_pullback

    scene = scene_with_frames(name, frames)
    lay = build_layout(scene)
    top = topology(scene, lay)
    rng = np.random.default_rng(11)
    n, batch = len(scene.bodies), 3
    q, w, prescribed = random_globals(lay, rng)
    q_rate, w_rate, prescribed_rate = random_globals(lay, rng)
    qs, ws, q_rates, w_rates = (x + 1e-3j * rng.normal(size=(batch, x.size)) for x in (q, w, q_rate, w_rate))
    data = dict(q_rate=q_rates, w_rate=w_rates, prescribed_rate=prescribed_rate) if rates else {}
    full = sweep(top, qs, ws, prescribed, **data)
    alone = sweep(top, qs, ws, prescribed, speeds_only=True, **data)
    assert alone.T is None
    pairs = [(alone.A, full.A), (alone.R, full.R), (alone.s, full.s)] + ([(alone.s_rate, full.s_rate)] if rates else [])
    for got, expected in pairs:
        assert got.shape == expected.shape
        assert np.max(np.abs(got - expected)) <= 1e-13 * max(np.max(np.abs(expected)), 1.0)
    a, b = rng.normal(size=(n, batch, 6)), rng.normal(size=(n, batch, 6))
    expected = np.einsum("n...ij,n...i->...j", full.T, a)
    if rates:
        expected = expected + np.einsum("n...ij,n...i->...j", full.T_rate, b)
    got = speeds_pullback(top, alone, ws, a, b if rates else None)
    assert np.max(np.abs(got - expected)) <= 1e-13 * np.max(np.abs(expected))


def _link_arrays(links) -> dict:
    """Every array of a chain._Links (its joints' and tip rotation's too), by name."""
    out = {}
    for owner, prefix in ((links, ""), (links.joints, "joints."), (links.tip, "tip.")):
        for key, value in ([] if owner is None else vars(owner).items()):
            if isinstance(value, np.ndarray):
                out[prefix + key] = value
            elif key == "coefficients":
                out.update({f"tip.coefficients[{k}]": c for k, c in enumerate(value)})
    return out


@pytest.mark.parametrize("frames", FRAMES)
@pytest.mark.parametrize("name", list(SCENES))
def test_links_of_coordinate_columns_are_the_links_of_every_column(name, frames):
    """The Jacobian's coordinate columns (one coordinate and its rate perturbed per state) take their links'
    data from states that perturb a colour of coordinates at once (chain._column_links): bit for bit the
    arrays chain._links makes for every column, for every joint kind, tip size, rigid parent and kind of tip
    frame of the scenes. Batches of other states (two coordinates in one state, other real parts, a rate
    perturbed where its coordinate is not) are left to _links; unperturbed states and real rates give its
    arrays too."""
    from dolfmb.chain import _column_links, _input_colours, _link_inputs, _link_plan, _links

    scene = scene_with_frames(name, frames)
    lay = build_layout(scene)
    top = topology(scene, lay)
    rng = np.random.default_rng(19)
    q, _, _ = random_globals(lay, rng)
    q_rate = rng.normal(size=lay.nq)
    columns = np.arange(lay.nq)
    qc = q + 1e-30j * np.eye(lay.nq)[columns]
    zc = np.concatenate([q_rate + 250.0 * 1e-30j * np.eye(lay.nq)[columns], np.zeros((columns.size, top.npert))], axis=-1)
    plan = _link_plan(top)
    inputs, colours = _link_inputs(plan, lay.nq), _input_colours(plan, lay.nq)
    for c in np.unique(colours):  # no link depends on two coordinates of one colour
        assert inputs[:, colours == c].sum(axis=1).max() <= 1
    for z_rate in (zc, None):
        expected, got = _links(top, qc, z_rate, complex, matrices=False), _column_links(top, qc, z_rate, complex)
        expected, got = _link_arrays(expected), _link_arrays(got)
        assert expected.keys() == got.keys()
        for key in expected:
            assert np.array_equal(np.broadcast_to(got[key], expected[key].shape), expected[key]), key
        assert got["X"].base is not None and np.shares_memory(got["X"], got["B"])
    linked = np.flatnonzero(inputs.any(axis=0))  # coordinates some link depends on
    mixed, moved = qc.copy(), qc.copy()
    mixed[0, linked[-1]] += 1e-30j  # two coordinates in a state: gathered, a link would lack one
    moved[1, linked[0]] += 0.1  # another real state
    still = qc.real + 0j  # none perturbed (the midpoint rule's start of the step, where 1 - shift dt / 2 = 0)
    elsewhere = zc.copy()
    elsewhere[0, linked[-1]] += 1e-30j  # a rate perturbed where its coordinate is not
    for batch, rates in ((mixed, zc), (moved, zc), (still, zc.real + 0j), (qc, elsewhere), (qc, zc.real)):
        expected = _link_arrays(_links(top, batch, rates, complex, False))
        got = _link_arrays(_column_links(top, batch, rates, complex))
        assert all(np.array_equal(np.broadcast_to(got[key], expected[key].shape), expected[key]) for key in expected)
        assert got["Cs"].shape == expected["Cs"].shape  # the batch axis of the states (the recursion's)


# ============================================================================ exact tip frames
@pytest.mark.parametrize("size", [1e-4, 0.3, 2.0, 9.0])
def test_tip_rotation_is_the_exponential_and_its_tangent_map(size):
    """E = expm(-skew(psi)) and J dpsi = the angular velocity of expm(skew(psi)) in parent axes, on
    both sides of the series/closed-form switch at |psi| = 1; dE/dt, dJ/dt and d(J v)/dpsi against
    central differences (h = 1e-6; measured <= 5e-10 of the scale, tolerance 1e-8); the gradient
    (d(J v)/dpsi)^T b equals the matrix's product to round-off (tolerance 1e-14 of the scale)."""
    import scipy.linalg as sla

    rng = np.random.default_rng(11)
    h = 1e-6
    for _ in range(3):
        psi = rng.normal(size=3)
        psi *= size / np.linalg.norm(psi)
        d, v = rng.normal(size=3), rng.normal(size=3)
        rot = TipRotation.of(psi)
        assert np.max(np.abs(rot.E - sla.expm(-hat(psi)))) <= 1e-14
        assert np.max(np.abs(rot.E @ rot.E.T - np.eye(3))) <= 1e-14
        R, Rp, Rm = (sla.expm(hat(psi + k * h * d)) for k in (0, 1, -1))
        W = (Rp - Rm) / (2 * h) @ R.T  # skew(omega), omega in parent axes
        assert np.max(np.abs(rot.J @ d - [W[2, 1], W[0, 2], W[1, 0]])) <= 1e-8 * max(size, 1.0)
        plus, minus = TipRotation.of(psi + h * d), TipRotation.of(psi - h * d)
        E_rate, J_rate = rot.rate(d)
        assert np.max(np.abs(E_rate - (plus.E - minus.E) / (2 * h))) <= 1e-8
        assert np.max(np.abs(J_rate - (plus.J - minus.J) / (2 * h))) <= 1e-8
        fd = np.stack([(TipRotation.of(psi + h * e).J @ v - TipRotation.of(psi - h * e).J @ v) / (2 * h)
                       for e in np.eye(3)], axis=1)
        assert np.max(np.abs(rot.tangent_derivative(v) - fd)) <= 1e-8 * np.max(np.abs(v))
        batch = TipRotation.of(np.stack([psi, -psi]))
        assert np.array_equal(batch.E[0], rot.E) and np.array_equal(batch.J[0], rot.J)
        # the pullback's (d(J v)/dpsi)^T b without the matrix, for tips (2) x cotangents (4)
        vs, bs = np.stack([v, -2 * v]), rng.normal(size=(2, 4, 3))
        expected = np.einsum("fij,fki->fkj", batch.tangent_derivative(vs), bs)
        assert np.max(np.abs(batch.tangent_gradient(vs, bs) - expected)) <= 1e-14 * np.max(np.abs(expected))


@pytest.mark.parametrize("name", ["free_chain", "mixed", "stiff_chain"])
def test_exact_sweep_derivatives_are_its_complex_step_derivatives(name):
    scene = scene_with_frames(name, "exact")
    lay = build_layout(scene)
    top = topology(scene, lay)
    rng = np.random.default_rng(13)
    q, w, prescribed = random_globals(lay, rng)
    fr = sweep(top, q, w, prescribed, derivatives=True)
    h = 1e-30
    dq, dw = rng.normal(size=lay.nq), rng.normal(size=lay.nw)
    along_q = sweep(top, q + 1j * h * dq, w, prescribed)
    along_w = sweep(top, q, w + 1j * h * dw, prescribed)
    nq = lay.nq
    for got, expected in ((fr.Z[..., :nq] @ dq, along_q.s.imag / h), (fr.dA[..., :nq] @ dq, along_q.A.imag / h),
                          (fr.dR[..., :nq] @ dq, along_q.R.imag / h), (fr.T @ dw, along_w.s.imag / h)):
        assert np.max(np.abs(got - expected)) <= 1e-13 * max(np.max(np.abs(expected)), 1.0)


def test_exact_frames_are_orthonormal_and_agree_with_the_paper_to_first_order():
    """A chain of flexible bars with tip rotations psi = eps psi_1: the exact attitudes stay
    orthonormal at eps = 1 (|psi| ~ 0.5 rad), the paper's do not (|A A^T - I| = O(psi^2)); with the
    speeds scaled alike the attitudes and frame speeds of the two differ by O(eps^2) (ratio 4 per
    halving of eps; measured 3.99-4.00)."""
    scene = scene_with_frames("stiff_chain", "exact")
    lay = build_layout(scene)
    rng = np.random.default_rng(17)
    q, w, _ = random_globals(lay, rng)
    exact, paper = topology(scene, lay), topology(scene_with_frames("stiff_chain", "paper"), lay)

    def defect(A):
        return max(np.max(np.abs(a @ a.T - np.eye(3))) for a in A)

    assert defect(sweep(exact, q, w).A) <= 1e-14
    assert defect(sweep(paper, q, w).A) > 1e-2
    gaps = []
    for eps in (0.02, 0.01, 0.005):
        qe, we = q * eps, w * eps  # coordinates and speeds scaled together: psi, dpsi/dt = O(eps)
        a, b = sweep(exact, qe, we), sweep(paper, qe, we)
        gaps.append(max(np.max(np.abs(a.A - b.A)), np.max(np.abs(a.s - b.s))))
    ratios = np.array(gaps[:-1]) / np.array(gaps[1:])
    assert np.all(np.abs(ratios - 4.0) < 0.2), (gaps, ratios)


def test_move_axis_is_numpys_moveaxis():
    """chain._move_axis (np.moveaxis without its argument checks) gives numpy's view, for every source and
    destination axis, negative ones included, on arrays of 1 to 4 axes."""
    from dolfmb.chain import _move_axis

    rng = np.random.default_rng(7)
    for shape in [(3,), (2, 3), (2, 3, 4), (5, 1, 3, 2)]:
        x = rng.random(shape)
        for source in range(-x.ndim, x.ndim):
            for destination in range(-x.ndim, x.ndim):
                expected = np.moveaxis(x, source, destination)
                got = _move_axis(x, source, destination)
                assert got.shape == expected.shape and np.array_equal(got, expected), (shape, source, destination)
                assert np.shares_memory(got, x)


def test_quaternion_dcm_is_the_transposed_rodrigues_rotation_and_its_complex_step_derivative():
    """chain.quaternion_dcm (a product with a constant table) against the rotation by angle theta about
    the unit axis a, R = cos I + sin skew(a) + (1 - cos) a a^T, of q = lam (cos theta/2, sin theta/2 a):
    C = lam^2 R^T (the parameters are not normalised); dC/dq against complex-step derivatives of C
    (exact: C is a polynomial); batches of any shape and complex states alike. Tolerances: round-off of
    entries of size ~lam^2 <= 4 (1e-14)."""
    from dolfmb.chain import quaternion_dcm, skew

    rng = np.random.default_rng(11)
    for batch in [(), (5,), (2, 3)]:
        axis = rng.standard_normal(batch + (3,))
        axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
        theta, lam = rng.uniform(-np.pi, np.pi, batch), rng.uniform(0.5, 2.0, batch)
        q = lam[..., None] * np.concatenate([np.cos(theta / 2)[..., None], np.sin(theta / 2)[..., None] * axis], -1)
        C, dC = quaternion_dcm(q)
        assert C.shape == batch + (3, 3) and dC.shape == batch + (3, 3, 4)
        for index in np.ndindex(*batch):
            a, t = axis[index], theta[index]
            R = np.cos(t) * np.eye(3) + np.sin(t) * skew(a) + (1 - np.cos(t)) * np.outer(a, a)
            assert np.abs(C[index] - lam[index] ** 2 * R.T).max() < 1e-14
        assert np.abs(quaternion_dcm(q, derivative=False) - C).max() < 1e-14
        h = 1e-30
        for c in range(4):
            step = q + 1j * h * np.eye(4)[c]
            assert np.abs(quaternion_dcm(step, derivative=False).imag / h - dC[..., c]).max() < 1e-14
            Cc, dCc = quaternion_dcm(step)  # complex states: the same values, and derivatives of derivatives
            assert np.abs(Cc.real - C).max() < 1e-14 and np.abs(dCc.real - dC).max() < 1e-14
