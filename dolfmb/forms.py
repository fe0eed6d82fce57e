"""UFL physics of one body: energies (16-26) and virtual work (27-28).

Everything here is a density per unit length of a body, written in the
body's own axes x_i y_i z_i, with the frame motion (V_oi, Omega_ri) passed in
as UFL expressions. The equations of motion (57, 76e-l) and the end-point
conditions (77c-f) are not written by hand: :mod:`dolfmb.system` obtains them
from these densities by differentiation, so these functions are the single
source of the physics. Add a new term here and it enters the equations, the
energy outputs and the Jacobian at once.

Beyond the paper (issue 3), each behind its own switch so that a scene
carries only what it needs, and all off by default:

* ``axial``: an axial displacement u_x with E A, ``r + u = (x + u_x, u_y, u_z)``
  in the kinetic energy (17) and the hinge offsets (3, 10), strain energy
  ``1/2 E A eps^2``;
* ``geometric_stiffening``: the axial strain of the centreline keeps its
  second-order part, ``eps = u_x' + (u_y'^2 + u_z'^2) / 2`` (von Karman).
  Then ``N = E A eps`` is the axial force, and the variation of
  ``1/2 E A eps^2`` contains ``N u_y' du_y' + N u_z' du_z'``: the ``(N u')'``
  terms of both bending equations, with the strain energy they belong to.
  N is not prescribed: it is whatever the axial equation gives, so it holds
  the body's own axial inertia ``rho a_x`` in its moving frame (the
  centrifugal load of a spin, the axial acceleration of slewing or of a
  floating chain), distributed axial loads and the axial force of the
  outboard bodies at the tip (the tip value u_x(l) is a global unknown like
  the others). Without ``axial`` the centreline is inextensible: E A is
  replaced by the penalty ``AXIAL_PENALTY * max(E I) / l^2`` (as for shear),
  u_x is then the foreshortening ``-1/2 int_0^x u'^2`` and N the constraint
  force - Kane, Ryan & Banerjee's (1987) stiffening, derived, not added.
  The membrane term is integrated on the p-point Gauss rule, like the shear
  term: the constraint ``u_x' = -u'^2 / 2`` is then met at the Gauss points
  and nothing locks;
* ``gravity``: potential ``-rho A g . R(x)`` with the inertial position
  ``R = R_o + A^T (r + u)`` (3), and ``-m g . R_c`` for rigid bodies;
* Rayleigh damping per body (``mass_damping`` alpha, ``stiffness_damping``
  beta): the dissipation function ``alpha T_e + beta V(strain rates)`` whose
  velocity derivative is the damping force; ``C = alpha M + beta K`` about
  rest, so mode n has the damping ratio ``alpha / (2 w_n) + beta w_n / 2``.

Model switches (``scene.model``): ``shear`` off replaces the shear rigidities
by a penalty ``SHEAR_PENALTY * E I / l^2`` of the same plane (the Euler-Bernoulli
limit to a relative error of order ``3 / SHEAR_PENALTY``; larger penalties lose
more to round-off than they gain); ``rotatory_inertia`` off drops
the bending parts of the section inertia J_yy, J_zz; ``torsion`` off removes
psi_x (the field and its tip value are not unknowns at all).
"""

from __future__ import annotations

from dataclasses import dataclass

import ufl

from .bodies import U_X
from .scene import FlexibleBody, Model

SHEAR_PENALTY = 1e7
AXIAL_PENALTY = 1e7


@dataclass
class Section:
    """Section data of a flexible body with the model switches applied.

    Floats from :func:`section`; :mod:`dolfmb.system` turns them into
    ``fem.Constant``s, so that new material data need no new compiled forms.
    """

    mass_per_length: float  # rho A [kg/m]
    J: tuple[float, float, float]  # (J_xx, J_yy, J_zz) mass moments per length [kg m]
    torsion_rigidity: float  # k_x G I_x [N m^2]
    bending_rigidity: tuple[float, float]  # (E I_y, E I_z) [N m^2]
    shear_rigidity: tuple[float, float]  # (k_y G A, k_z G A) [N]
    length: float
    axial_rigidity: float = 0.0  # E A, or the inextensibility penalty [N]; 0 = no u_x
    mass_damping: float = 0.0  # alpha [1/s]
    stiffness_damping: float = 0.0  # beta [s]


def section(body: FlexibleBody, model: Model) -> Section:
    """Section constants (19b, 22-24) with the switches of ``model``."""
    J = (body.Jxx if model.torsion else 0.0,
         body.Jyy if model.rotatory_inertia else 0.0,
         body.Jzz if model.rotatory_inertia else 0.0)
    EI = (body.E * body.Iy, body.E * body.Iz)
    if model.shear:
        kGA = (body.ky * body.G * body.A, body.kz * body.G * body.A)
    else:
        # (u_y' - psi_z) shears the x-y plane, which bends with E I_z; (u_z' + psi_y) the x-z plane, E I_y
        kGA = tuple(SHEAR_PENALTY * ei / body.length**2 for ei in EI[::-1])
    if model.axial:
        EA = body.E * body.A
    elif model.geometric_stiffening:
        EA = AXIAL_PENALTY * max(EI) / body.length**2
    else:
        EA = 0.0
    return Section(body.rho * body.A, J, body.kx * body.G * body.J if model.torsion else 0.0, EI, kGA, body.length,
                   EA, body.mass_damping, body.stiffness_damping)


def elastic_vectors(fields):
    """``u = (u_x, u_y, u_z)`` and ``psi = (psi_x, psi_y, psi_z)`` from the fields (u_x = 0 if absent)."""
    axial = fields[U_X] if len(fields) > U_X else 0
    return ufl.as_vector([axial, fields[0], fields[1]]), ufl.as_vector([fields[2], fields[3], fields[4]])


def kinetic_energy_density(sec: Section, x, V_o, Omega_r, fields, rates, section_gyroscopics: bool = False):
    """Kinetic energy density (17): ``1/2 (rho V.V + Omega.J_c Omega)``.

    ``V = V_o + Omega_r x (r + u) + v`` (8) and ``Omega = Omega_r + Omega_e``
    (12), with ``r = (x, 0, 0)`` (2a). With ``section_gyroscopics`` the
    rotatory part is :func:`section_rotatory_energy_density` instead.
    """
    u, psi = elastic_vectors(fields)
    v, Omega_e = elastic_vectors(rates)
    r = ufl.as_vector([x, 0, 0])
    V = V_o + ufl.cross(Omega_r, r + u) + v
    translation = 0.5 * sec.mass_per_length * ufl.dot(V, V)
    if section_gyroscopics:
        return translation + section_rotatory_energy_density(sec, Omega_r, psi, Omega_e)
    Omega = Omega_r + Omega_e
    Jc = ufl.as_vector(sec.J)
    return translation + 0.5 * sum(Jc[k] * Omega[k] ** 2 for k in range(3))


def section_rotatory_energy_density(sec: Section, Omega_r, psi, psi_rate):
    """``1/2 omega_s . J_c omega_s`` of the section turned by ``psi`` against the body axes, to second order
    in the elastic rotations (``model.section_gyroscopics``, beyond the paper).

    The section's axes are ``E(psi) = exp(-skew(psi))`` times the body's (the exact tip frames' rotation),
    so its angular velocity in its own axes is ``omega_s = E(psi) Omega_r + (I - skew(psi)/2) psi_rate +
    O(psi^2 psi_rate)``, with ``E(psi) Omega_r = Omega_r + Omega_r x psi + psi x (psi x Omega_r)/2 + O(psi^3)``
    and the section inertia ``J_c`` diagonal in the section's axes. Kept: every term of
    ``1/2 omega_s . J_c omega_s`` up to second order in (psi, psi_rate), Omega_r of any size,

        1/2 (Omega_r + psi_rate) . J_c (Omega_r + psi_rate)          (the paper's, unrotated section)
        + (Omega_r + psi_rate) . J_c (Omega_r x psi)
        + 1/2 (Omega_r x psi) . J_c (Omega_r x psi) + 1/2 Omega_r . J_c (psi x (psi x Omega_r))
        - 1/2 Omega_r . J_c (psi x psi_rate).

    For a shaft spinning about its axis (J_c = (J_p, J_d, J_d)) the extra terms are the rotating-frame
    gyroscopic coupling ``Omega (J_d - J_p/2)(psi_y psi_z' - psi_z psi_y')`` (dots: rates) and
    ``Omega^2 (J_d - J_p)(psi_y^2 + psi_z^2)/2``: in inertial axes the classical ``J_p Omega`` coupling of
    the two bending planes (Genta, Dynamics of Rotating Systems, the rotating-coordinate disk equation);
    for a blade spinning about an axis normal to it, the spin softening of its rotatory inertia.
    """
    Jc = ufl.as_vector(sec.J)

    def inertia(a, b):  # a . J_c b
        return sum(Jc[k] * a[k] * b[k] for k in range(3))

    turned = ufl.cross(Omega_r, psi)
    absolute = Omega_r + psi_rate
    return (0.5 * inertia(absolute, absolute) + inertia(absolute, turned) + 0.5 * inertia(turned, turned)
            + 0.5 * inertia(Omega_r, ufl.cross(psi, ufl.cross(psi, Omega_r)))
            - 0.5 * inertia(Omega_r, ufl.cross(psi, psi_rate)))


def bending_torsion_energy_density(sec: Section, dfields):
    """Torsion and bending part of the strain energy density (26)."""
    return 0.5 * (sec.torsion_rigidity * dfields[2] ** 2
                  + sec.bending_rigidity[0] * dfields[3] ** 2
                  + sec.bending_rigidity[1] * dfields[4] ** 2)


def shear_energy_density(sec: Section, fields, dfields):
    """Shear part of (26): ``k_y G A (u_y' - psi_z)^2 + k_z G A (u_z' + psi_y)^2``, halved."""
    return 0.5 * (sec.shear_rigidity[0] * (dfields[0] - fields[4]) ** 2
                  + sec.shear_rigidity[1] * (dfields[1] + fields[3]) ** 2)


def axial_strain(dfields, stiffening: bool):
    """Axial strain of the centreline: ``u_x'``, plus ``(u_y'^2 + u_z'^2) / 2`` with stiffening."""
    eps = dfields[U_X]
    return eps + 0.5 * (dfields[0] ** 2 + dfields[1] ** 2) if stiffening else eps


def axial_strain_rate(dfields, drates, stiffening: bool):
    """Time rate of :func:`axial_strain`."""
    rate = drates[U_X]
    return rate + dfields[0] * drates[0] + dfields[1] * drates[1] if stiffening else rate


def axial_energy_density(sec: Section, eps):
    """Membrane strain energy ``1/2 E A eps^2`` (axial stretch and geometric stiffening)."""
    return 0.5 * sec.axial_rigidity * eps**2


def section_resultants(sec: Section, fields, dfields, stiffening: bool):
    """Section forces ``(N, Q_y, Q_z)`` (N) and moments ``(T, M_y, M_z)`` (N m), body axes: the derivatives
    of the strain energy densities (26) by their strains, ``Q = k G A (u' - psi)`` (shear),
    ``M = E I psi'`` (bending and torsion), ``N = E A eps`` (:func:`axial_strain`; the constraint force
    of an inextensible centreline, 0 without an axial field). The force and moment the part beyond x
    exerts on the part before it."""
    d = ufl.variable(ufl.as_vector(list(dfields)))
    shear = ufl.diff(shear_energy_density(sec, fields, d), d)
    bending = ufl.diff(bending_torsion_energy_density(sec, d), d)
    axial = 0.0
    if len(dfields) > U_X:
        eps = ufl.variable(axial_strain(dfields, stiffening))
        axial = ufl.diff(axial_energy_density(sec, eps), eps)
    return ufl.as_vector([axial, shear[0], shear[1]]), ufl.as_vector([bending[2], bending[3], bending[4]])


def elastic_kinetic_energy_density(sec: Section, rates):
    """``1/2 (rho A v.v + Omega_e.J_c Omega_e)``: the kinetic energy of the elastic rates alone."""
    v, Omega_e = elastic_vectors(rates)
    return 0.5 * sec.mass_per_length * ufl.dot(v, v) + 0.5 * sum(sec.J[k] * Omega_e[k] ** 2 for k in range(3))


def gravity_potential_density(mass_per_length, gravity_body, height, x, fields):
    """``-rho A g . (R_o + A^T (r + u))`` (3): gravity (inertial ``g``) on a flexible body.

    Written in body axes, ``-rho A (g . R_o + (A g) . (r + u))``: ``gravity_body = A g``
    is gravity in the body's axes [m/s^2] and ``height = g . R_o`` [m^2/s^2] the
    potential of its origin, so that the density needs nothing of the body's frame
    but these four numbers.
    """
    u, _ = elastic_vectors(fields)
    r = ufl.as_vector([x, 0, 0])
    return -mass_per_length * (height + ufl.dot(gravity_body, r + u))


def rigid_gravity_potential(m, c, gravity_body, height):
    """``-m g . (R_o + A^T c) = -m (g . R_o + (A g) . c)``: gravity on a rigid body with centre of mass
    ``c`` (body axes); ``gravity_body = A g``, ``height = g . R_o`` as in :func:`gravity_potential_density`."""
    return -m * (height + ufl.dot(gravity_body, c))


def distributed_power_density(force, torque, x, V_o, Omega_r, rates):
    """Power of distributed loads, the virtual work (27) per unit length.

    ``f . (V_o + Omega_r x r + v) + m . (Omega_r + Omega_e)`` - the paper's
    (27) drops the term ``f . (Omega_r x u)`` as second order; so do we.
    ``force`` and ``torque`` are 3-vectors in body axes (N/m, N m/m).
    """
    v, Omega_e = elastic_vectors(rates)
    r = ufl.as_vector([x, 0, 0])
    return ufl.dot(force, V_o + ufl.cross(Omega_r, r) + v) + ufl.dot(torque, Omega_r + Omega_e)


def rigid_kinetic_energy(m, c, J_c, V_o, Omega_r):
    """Kinetic energy of a rigid body about its hinge point O_i.

    ``1/2 m V_o.V_o + m V_o.(Omega x c) + 1/2 Omega.J_O Omega`` with
    ``J_O = J_c + m (c.c I - c c^T)`` (parallel axes); mass ``m`` [kg], centre
    of mass ``c`` [m] and inertia ``J_c`` about it [kg m^2], body axes.
    """
    J_O = J_c + m * (ufl.dot(c, c) * ufl.Identity(3) - ufl.outer(c, c))
    return 0.5 * m * ufl.dot(V_o, V_o) + m * ufl.dot(V_o, ufl.cross(Omega_r, c)) + 0.5 * ufl.dot(Omega_r, ufl.dot(J_O, Omega_r))
