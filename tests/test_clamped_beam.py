"""Verification of one clamped-free flexible body against exact beam solutions.

dolfmb's rest matrices (:mod:`dolfmb.linear`) of a single Timoshenko beam,
clamped at x = 0 and free at x = l, against the independent oracles of
tests/reference/timoshenko.py: Huang's exact frequency equation, the St Venant
torsion frequencies and the static cantilever formulas.  No expected value
comes from dolfmb itself.

Beam: steel-like, l = 1.3 m, E = 210 GPa, G = E/2.6, rho = 7850 kg/m^3,
A = 3e-3 m^2, k_y = 0.85, k_z = 0.75 (k_y != k_z and I_y != I_z, so that the
two bending planes differ and a swapped section constant fails); torsion with
kx = 0.9, I_x = 0.7 (I_y + I_z), J_xx = 1.1 rho (I_y + I_z) (no defaults).
Case "A": r_z/l = 0.02 (plane x-y: u_y, psi_z with E I_z, k_y, J_zz) and
r_y/l = 0.08 (plane x-z: u_z, psi_y with E I_y, k_z, J_yy); case "B" swaps
the two radii, so each plane is checked at both slendernesses.  Modes are
assigned to a plane or to torsion by their eigenvectors (tests/helpers.py),
never by their place in the sorted spectrum.

Convergence study (run when these tests were written): largest relative
error |omega_h/omega - 1| over both cases and planes, for the 1st and the
4th bending mode at each r/l, and for the 3rd torsion mode::

                     1st bending          4th bending          3rd torsion
    element  cells   r/l=.02   r/l=.08    r/l=.02   r/l=.08
    P2         4     1.0e-4    9.1e-5     9.5e-2    4.2e-2     8.6e-3
    P2         8     6.2e-6    5.7e-6     6.0e-3    2.9e-3     6.1e-4
    P2        16     3.9e-7    3.6e-7     4.0e-4    1.9e-4     4.0e-5
    P3         4     4.3e-8    4.5e-8     3.3e-3    1.5e-3     2.5e-4
    P3         8     6.9e-10   7.2e-10    7.5e-5    3.2e-5     4.3e-6
    P3        16     1.7e-11   1.2e-11    1.2e-6    5.3e-7     6.9e-8
    P4         4     1.4e-10   1.2e-10    1.5e-4    5.8e-5     3.9e-6
    P4         8     4.5e-12   3.2e-13    6.1e-7    2.3e-7     1.7e-8
    P4        12     7.3e-10   4.0e-11    2.4e-8    9.3e-9     6.6e-10
    P4        16     3.6e-11   2.1e-12    2.4e-9    9.4e-10    6.6e-11

* P2 converges as h^4 (rates 3.99..4.03 on the 1st mode, both planes), the
  optimal eigenvalue rate h^(2p) of a degree-p element: the p-point Gauss
  rule on the shear term does not spoil it.  P4 and P3 x 16 sit on the
  round-off floor (1e-12..1e-9, erratic) on the 1st mode.
* P4 x 12 (<= 2.4e-8 on all four modes of both planes, <= 2.5e-8 without
  rotatory inertia) is used for the 1e-7 assertions: a factor 4 above the
  worst measured error and ten times stricter than a 1e-6 target.
* p-refinement at 4 cells: each step P2 -> P3 -> P4 divides every error of
  modes 1-4 by >= 21.6 (4th mode) up to ~2000 (1st mode).
* Static tip load: P2 with the 2-point shear rule reproduces the cantilever
  tip deflection P l^3/(3EI) + P l/(kGA) and rotation P l^2/(2EI) to
  round-off (<= 1e-12 at 1..4 cells, 4e-12 at 8); so do P3, P4.  P1 is not
  exact (-1/(4 n^2) of the bending part: -1.6e-2 at 4 cells).
* Slender square section l/h = 1000, P2 x 4: tip deflection within 5.5e-9
  of Timoshenko's value and 7.7e-7 of Euler-Bernoulli's (the true shear
  share is 7.8e-7): no locking.
* shear = False (measured with an earlier penalty of 1e8; now 1e7, see dolfmb.forms):
  the penalty k G A = 1e8 E I/l^2 shifts the EB frequencies
  by -2.3e-8, -1.6e-7, -3.9e-7, -7.1e-7 (modes 1-4; oracle with that shear
  rigidity) and the static deflection by +3e-8 (P2 x 1: 2.6e-8).  Its
  conditioning costs far more: round-off of 1e-7..2e-5 on the 1st frequency
  (P4 x 6..12, erratic; natural_frequencies and the eigenvectors' solve differ
  by as much) and up to 1e-5 on the static deflection at P4; hence 5e-5.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest

from tests.helpers import cantilever, modes, tip_response
from tests.reference import timoshenko as tb

from dolfmb.linear import natural_frequencies
from dolfmb.scene import Model

L, E, RHO, A = 1.3, 2.1e11, 7850.0, 3.0e-3
G = E / 2.6
KY, KZ, KX = 0.85, 0.75, 0.9
SLENDER = {"A": (0.02, 0.08), "B": (0.08, 0.02)}  # case -> (r_z/l, r_y/l)
N_BENDING, N_TORSION = 4, 3
FULL = Model()


def section(case: str) -> dict:
    rz, ry = SLENDER[case]
    Iz, Iy = A * (rz * L) ** 2, A * (ry * L) ** 2
    return dict(length=L, rho=RHO, E=E, G=G, A=A, Iy=Iy, Iz=Iz, ky=KY, kz=KZ, kx=KX,
                J=0.7 * (Iy + Iz), Jxx=1.1 * RHO * (Iy + Iz))


def _key(model: Model) -> tuple[bool, bool, bool]:
    return (model.shear, model.rotatory_inertia, model.torsion)


def system(case: str, degree: int, cells: int, model: Model = FULL):
    return _system(case, degree, cells, _key(model))


@functools.cache
def _system(case, degree, cells, key):
    return cantilever(Model(shear=key[0], rotatory_inertia=key[1], torsion=key[2]),
                      degree=degree, cells=cells, **section(case))


def beam_modes(case: str, degree: int, cells: int, model: Model = FULL) -> dict[str, np.ndarray]:
    return _modes(case, degree, cells, _key(model))


@functools.cache
def _modes(case, degree, cells, key):
    return modes(_system(case, degree, cells, key))


def exact_bending(case: str, n: int = N_BENDING, **switches) -> dict[str, np.ndarray]:
    """Huang's frequencies of both planes: x-y uses (I_z, k_y), x-z (I_y, k_z)."""
    s = section(case)
    return {"xy": tb.clamped_free_frequencies(L, E, G, A, s["Iz"], RHO, KY, n, **switches),
            "xz": tb.clamped_free_frequencies(L, E, G, A, s["Iy"], RHO, KZ, n, **switches)}


def rel_errors(case, degree, cells, model=FULL, **switches) -> dict[str, np.ndarray]:
    got = beam_modes(case, degree, cells, model)
    return {plane: np.abs(got[plane][:N_BENDING] / ref - 1.0)
            for plane, ref in exact_bending(case, **switches).items()}


# ---------------------------------------------------------------- 1. bending frequencies
@pytest.mark.parametrize("case", ["A", "B"])
def test_bending_frequencies_both_planes_against_huang(case):
    got = beam_modes(case, 4, 12)
    for plane, ref in exact_bending(case).items():
        assert got[plane].size >= N_BENDING
        err = np.abs(got[plane][:N_BENDING] / ref - 1.0)
        assert err.max() <= 1e-7, f"plane {plane}: {got[plane][:N_BENDING]} vs {ref} (rel. {err})"


def test_bending_error_decreases_under_p_refinement():
    """At 4 cells each degree step P2 -> P3 -> P4 cuts every error by >= 10.

    Measured factors (both planes, modes 1-4): >= 21.6 (4th mode,
    P2 -> P3) up to ~2000 (1st mode); 10 leaves a margin of two.
    """
    errs = [rel_errors("A", p, 4) for p in (2, 3, 4)]
    for plane in ("xy", "xz"):
        e = np.array([err[plane] for err in errs])  # (degree, mode)
        ratio = e[:-1] / e[1:]
        assert (ratio >= 10.0).all(), f"plane {plane}: errors P2/P3/P4 {e}"


# ---------------------------------------------------------------- 2. torsion
@pytest.mark.parametrize("case", ["A", "B"])
def test_torsion_frequencies(case):
    s = section(case)
    ref = tb.torsion_frequencies(L, KX, G, s["J"], s["Jxx"], N_TORSION)
    np.testing.assert_allclose(ref, (2 * np.arange(1, 4) - 1) * math.pi / (2 * L)
                               * math.sqrt(KX * G * s["J"] / s["Jxx"]), rtol=1e-15)
    got = beam_modes(case, 4, 12)["torsion"][:N_TORSION]
    np.testing.assert_allclose(got, ref, rtol=1e-7, atol=0)


# ---------------------------------------------------------------- 3. static tip load
@pytest.mark.parametrize("cells", [1, 4])
def test_static_tip_load_exact_at_the_tip(cells):
    """P2 with the 2-point shear rule is exact at the nodes (measured <= 1e-12)."""
    s = section("A")
    sys_ = system("A", 2, cells)
    P = 1.0e4
    for load, (defl, rot, I, k, sign) in {0: (0, 4, s["Iz"], KY, +1.0),
                                          1: (1, 3, s["Iy"], KZ, -1.0)}.items():
        tip = tip_response(sys_, load, P)
        w = tb.tip_deflection_static(P, L, E, I, k, G, A)
        theta = sign * P * L ** 2 / (2 * E * I)  # psi_z = +u_y', psi_y = -u_z' (bending only)
        assert abs(tip[defl] / w - 1.0) <= 1e-10, (load, tip, w)
        assert abs(tip[rot] / theta - 1.0) <= 1e-10, (load, tip, theta)
        others = [tip[c] for c in tip if c not in (defl, rot)]
        assert np.abs(others).max() <= 1e-12 * abs(w), (load, tip)


# ---------------------------------------------------------------- 4. slender limit
def test_slender_beam_does_not_lock():
    """l/h = 1000, square section, 4 P2 cells: Euler-Bernoulli deflection to 1e-6.

    The physical shear share is 3EI/(kGA l^2) = 7.8e-7, so the deflection is
    also checked against Timoshenko's value to 1e-7 (measured 5.5e-9); a
    locking element would be stiffer by orders of magnitude.
    """
    h = L / 1000.0
    I = h ** 4 / 12.0
    sys_ = cantilever(degree=2, cells=4, length=L, rho=RHO, E=E, G=G, A=h * h, Iy=I, Iz=I)
    P = 1.0
    eb = P * L ** 3 / (3 * E * I)
    timo = tb.tip_deflection_static(P, L, E, I, 5 / 6, G, h * h)
    for load, (defl, rot, sign) in {0: (0, 4, 1.0), 1: (1, 3, -1.0)}.items():
        tip = tip_response(sys_, load, P)
        assert abs(tip[defl] / eb - 1.0) <= 1e-6, (load, tip[defl], eb)
        assert abs(tip[defl] / timo - 1.0) <= 1e-7, (load, tip[defl], timo)
        assert abs(tip[rot] / (sign * P * L ** 2 / (2 * E * I)) - 1.0) <= 1e-7


# ---------------------------------------------------------------- 5. model switches
EB_MODEL = Model(shear=False, rotatory_inertia=False)
SHEAR_BEAM = Model(rotatory_inertia=False)
RAYLEIGH = Model(shear=False)


def mild():
    """r_z/l = 0.02 and I_y = 1.2 I_z: distinct planes, small penalty mismatch (see xfail below)."""
    s = section("A")
    s.update(Iy=1.2 * s["Iz"], J=0.7 * 2.2 * s["Iz"], Jxx=1.1 * RHO * 2.2 * s["Iz"])
    return s


SHEAR_OFF_TOL = 5e-5


@pytest.mark.parametrize("model", [EB_MODEL, RAYLEIGH], ids=["euler-bernoulli", "rayleigh"])
def test_shear_off_approaches_shear_rigid_limit(model):
    """Penalised shear, P4 x 8, against the exact shear-rigid oracle (EB or Rayleigh beam).

    Budget (module docstring): penalty shift <= 7.1e-7, discretisation
    <= 6e-7, round-off of the penalised matrices up to 2.1e-5 on the 1st mode
    (erratic; measured 7e-6 at P4 x 8) -> 5e-5.  The neighbouring limits
    (Timoshenko; Rayleigh vs EB) differ from the oracle by more than 4x that.
    """
    s = mild()
    got = modes(cantilever(model, degree=4, cells=8, **s))
    ri = model.rotatory_inertia
    for plane, I, k in (("xy", s["Iz"], KY), ("xz", s["Iy"], KZ)):
        ref = tb.clamped_free_frequencies(L, E, G, A, I, RHO, k, N_BENDING, shear=False, rotatory_inertia=ri)
        err = np.abs(got[plane][:N_BENDING] / ref - 1.0)
        assert err.max() <= SHEAR_OFF_TOL, (plane, err)
        for other in (dict(shear=True, rotatory_inertia=ri), dict(shear=False, rotatory_inertia=not ri)):
            alt = tb.clamped_free_frequencies(L, E, G, A, I, RHO, k, N_BENDING, **other)
            assert (np.abs(alt / ref - 1.0) > 4 * SHEAR_OFF_TOL).all(), other


@pytest.mark.parametrize("case", ["A", "B"])
def test_rotatory_inertia_off_is_the_shear_beam(case):
    """Shear on, rotatory inertia off, P4 x 12 cells: measured <= 2.5e-8, tolerance 1e-7."""
    err = rel_errors(case, 4, 12, SHEAR_BEAM, rotatory_inertia=False, shear=True)
    for plane, e in err.items():
        assert e.max() <= 1e-7, (plane, e)
    # the limit is distinguishable from the full model at this tolerance
    full = exact_bending(case)
    for plane, ref in exact_bending(case, rotatory_inertia=False).items():
        assert (np.abs(ref / full[plane] - 1.0) > 1e-5).all()


def test_shear_penalty_static_deflection_each_plane():
    """shear = False: the static tip deflection is EB's times 1 + 3/SHEAR_PENALTY in each plane.

    The penalty k G A = SHEAR_PENALTY E I / l^2 of the plane's own E I adds
    P l/(k G A), i.e. 3/SHEAR_PENALTY relative. P2 x 1 cell (exact at the tip,
    least round-off), with I_z = 16 I_y so that mixing up the planes shows.
    """
    from dolfmb.forms import SHEAR_PENALTY

    s = section("B")
    sys_ = cantilever(EB_MODEL, degree=2, cells=1, **s)
    P = 1.0e4
    for load, I in ((0, s["Iz"]), (1, s["Iy"])):
        tip = tip_response(sys_, load, P)
        err = tip[load] / (P * L ** 3 / (3 * E * I)) - 1.0
        assert abs(err - 3 / SHEAR_PENALTY) <= 1e-8, (load, err)


def test_natural_frequencies_without_rotatory_inertia():
    """dolfmb.linear.natural_frequencies on a singular mass matrix (J_yy = J_zz = 0)."""
    sys_ = system("A", 4, 12, SHEAR_BEAM)
    got = natural_frequencies(sys_, 3)
    m = beam_modes("A", 4, 12, SHEAR_BEAM)
    ref = np.sort(np.concatenate([m["xy"], m["xz"], m["torsion"]]))[:3]
    np.testing.assert_allclose(got, ref, rtol=1e-9)


# ---------------------------------------------------------------- 6. h-convergence
def test_p2_first_frequency_converges_as_h4():
    """P2, 4 -> 8 -> 16 cells: the rate of the 1st bending frequency is 4 +- 0.3.

    Expected: eigenvalue error O(h^(2p)) = O(h^4) for p = 2 (the reduced shear
    rule keeps the optimal order); measured 3.99..4.03 in both planes.
    The errors (1e-4 .. 4e-7) are far above round-off (1e-11).
    """
    cells = np.array([4, 8, 16])
    for plane in ("xy", "xz"):
        e = np.array([rel_errors("A", 2, n)[plane][0] for n in cells])
        rates = np.log(e[:-1] / e[1:]) / np.log(cells[1:] / cells[:-1])
        assert np.abs(rates - 4.0).max() <= 0.3, (plane, e, rates)
