"""Section gyroscopics (issue 10, item 4): ``model.section_gyroscopics``.

1. A spinning Timoshenko cantilever shaft against the classical rotor model
   in inertial axes (``tests/reference/spinning_shaft.py``: the J_p Omega
   coupling of the two bending planes, Ritz, 4 cells of degree 8). dolfmb
   spins the shaft with its frame (a prescribed base turning at Omega about
   the shaft's axis) and linearises about that steady spin: its roots are the
   whirls seen from the turning axes, |omega_f - Omega| and omega_b + Omega.
   Data (SI, stubby so that rotatory inertia matters): L = 1, rho A = 1,
   J_d = 0.005, J_p = 0.01, E I = 1, k G A = 500, Omega = 2 rad/s (forward
   and backward whirls 3.5054 and 3.4159 rad/s: split by 2.6 %). With
   8 cells P4, the first four rotating-frame roots agree to 3.6e-11, 9.6e-12,
   7.5e-10, 5.9e-10 (then 3.6e-8 .. 4.3e-7, dolfmb's mesh); without section
   gyroscopics (the paper's unrotated section) they are 8.6e-3 .. 6.1e-4 off.
2. The energy density against the exact kinematics of a turned section,
   written here with scipy's matrix exponential: ``omega_s = E(psi) Omega_r +
   T(psi) psi_rate`` with ``E = expm(-skew(psi))`` and the rate part by
   differentiating ``E`` along ``psi_rate``; for any frame rate, section
   inertia and small rotation, ``1/2 omega_s . J omega_s`` and the density
   differ by third order in the elastic rotations (halving them divides the
   difference by 8).
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
import ufl

import dolfmb  # noqa: F401  (loads the wheel's PETSc before dolfinx)
from dolfmb import forms, statespace
from dolfmb.scene import Base, FlexibleBody, Model, Scene, Solver, TimeLaw

from tests.reference import spinning_shaft, timoshenko

SHAFT = dict(L=1.0, rhoA=1.0, Jd=0.005, Jp=0.01, EI=1.0, kGA=500.0)
OMEGA = 2.0  # rad/s


def shaft_scene(section_gyroscopics: bool) -> Scene:
    body = FlexibleBody(name="shaft", length=1.0, cells=8, degree=4, rho=1.0, A=1.0, E=200.0, G=500.0, ky=1.0, kz=1.0,
                        Iy=0.005, Iz=0.005, J=0.01)  # rho I = J_d, rho (Iy + Iz) = J_p, E I = 1, k G A = 500
    return Scene(name="spinning shaft", model=Model(section_gyroscopics=section_gyroscopics),
                 base=Base(kind="prescribed", attitude_axis=(1.0, 0.0, 0.0), attitude_law=TimeLaw("rate", rate=OMEGA)),
                 bodies=[body], solver=Solver())


def test_oracle_at_rest_is_huangs_clamped_timoshenko_beam():
    roots = spinning_shaft.frequencies(**SHAFT, Omega=0.0, count=6)
    exact = timoshenko.clamped_free_frequencies(1.0, 200.0, 500.0, 1.0, 0.005, 1.0, 1.0, 3)
    assert np.allclose(roots[0::2], exact, rtol=1e-9) and np.allclose(roots[1::2], exact, rtol=1e-9), (roots, exact)


@pytest.mark.parametrize("section_gyroscopics", [True, False])
def test_spinning_shaft_whirls_seen_from_the_turning_frame(section_gyroscopics):
    whirl = spinning_shaft.whirl(**SHAFT, Omega=OMEGA, count=2)
    assert whirl["forward"][0] > whirl["backward"][0] * 1.02  # the spin splits the whirls: forward stiffens
    reference = spinning_shaft.rotating_frame_frequencies(whirl, OMEGA)
    model = statespace.linearize(shaft_scene(section_gyroscopics))
    frequency = statespace.modes(model, count=12, solver="dense").frequency
    nearest = np.array([frequency[np.abs(frequency - f).argmin()] for f in reference])
    error = np.abs(nearest / reference - 1.0)
    if section_gyroscopics:
        assert error.max() < 1e-8, error
    else:
        assert error.min() > 1e-4, error


def _skew(a: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def _exact(J: np.ndarray, Omega: np.ndarray, psi: np.ndarray, rate: np.ndarray) -> float:
    """``1/2 omega_s . J omega_s`` of a section turned by ``E = expm(-skew(psi))`` (its axes E times the
    body's), the body's axes turning at ``Omega``: with ``dA/dt = -skew(omega) A`` for direction cosines,
    ``skew(omega_s) = E skew(Omega) E^T - (dE/dt) E^T``; dE/dt by a central difference along ``rate``."""
    E = scipy.linalg.expm(-_skew(psi))
    h = 1e-6
    dE = (scipy.linalg.expm(-_skew(psi + h * rate)) - scipy.linalg.expm(-_skew(psi - h * rate))) / (2 * h)
    W = E @ _skew(Omega) @ E.T - dE @ E.T
    omega = np.array([W[2, 1], W[0, 2], W[1, 0]])
    return 0.5 * omega @ J @ omega


def test_energy_density_is_the_turned_section_to_second_order():
    rng = np.random.default_rng(3)
    J = np.array([0.3, 0.2, 0.1])
    sec = forms.Section(1.0, tuple(J), 1.0, (1.0, 1.0), (1.0, 1.0), 1.0)
    for _ in range(5):
        Omega, psi, rate = rng.normal(size=3) * 2.0, rng.normal(size=3), rng.normal(size=3)
        differences = []
        for scale in (1e-2, 5e-3):
            density = forms.section_rotatory_energy_density(sec, ufl.as_vector(Omega.tolist()),
                                                            ufl.as_vector((scale * psi).tolist()),
                                                            ufl.as_vector((scale * rate).tolist()))
            differences.append(abs(float(density) - _exact(np.diag(J), Omega, scale * psi, scale * rate)))
        assert 6.0 < differences[0] / differences[1] < 10.0, differences  # third order: 8
