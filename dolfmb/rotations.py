"""Rotations: direction-cosine matrices of hinges and Euler parameters.

Conventions of the paper (Appendix): a direction-cosine matrix ``C`` maps
components in the outer frame to components in the rotated frame
(``v_body = C v_outer``) and obeys ``dC/dt = -skew(omega) C`` (A13), with
``omega`` the angular velocity in rotated-frame components.

* revolute hinge about the unit axis ``a`` by the angle ``theta``:
  ``C = cos(theta) I - sin(theta) skew(a) + (1 - cos(theta)) a a^T``;
* universal hinge: first about ``a1`` (outer frame), then about ``a2``
  (once-rotated frame), ``C = C(a2, theta2) C(a1, theta1)``,
  ``omega = C(a2, theta2) a1 dtheta1/dt + a2 dtheta2/dt`` (40);
* spherical hinge and free base: Euler parameters ``q = (q0, q1, q2, q3)``
  of the active rotation, ``dq/dt = 1/2 q (x) (0, omega)``. They have no
  singularity; the implicit midpoint rule keeps ``|q| = 1`` exactly because
  that equation is linear in ``q`` with a skew matrix.

The functions build UFL expressions (for the forms) from UFL scalars; the
``numpy`` helpers at the end only convert initial data.
"""

from __future__ import annotations

import numpy as np
import ufl


def skew(a):
    """Skew-symmetric matrix of the 3-vector ``a`` (5): ``skew(a) b = a x b``."""
    return ufl.as_matrix([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])


def identity():
    return ufl.Identity(3)


def revolute_dcm(a, theta):
    """Direction cosines of a rotation by ``theta`` about the unit axis ``a`` (UFL 3-vector)."""
    return ufl.cos(theta) * identity() - ufl.sin(theta) * skew(a) + (1 - ufl.cos(theta)) * ufl.outer(a, a)


def hinge_dcm_and_rate(axes: list, angles, rates):
    """``C(theta)`` and ``omega = D(theta) dtheta/dt`` (40) of a 1- or 2-axis hinge (axes: UFL 3-vectors)."""
    if len(axes) == 1:
        return revolute_dcm(axes[0], angles[0]), axes[0] * rates[0]
    a1, a2 = axes
    c1 = revolute_dcm(a1, angles[0])
    c2 = revolute_dcm(a2, angles[1])
    return ufl.dot(c2, c1), ufl.dot(c2, a1) * rates[0] + a2 * rates[1]


def quaternion_dcm(q):
    """Direction cosines ``C = R(q)^T`` of the unit Euler parameters ``q``."""
    q0, qv = q[0], ufl.as_vector([q[1], q[2], q[3]])
    active = (q0 * q0 - ufl.dot(qv, qv)) * identity() + 2 * ufl.outer(qv, qv) + 2 * q0 * skew(qv)
    return active.T


def quaternion_rate(q, omega):
    """``dq/dt = 1/2 q (x) (0, omega)`` with ``omega`` in body axes."""
    q0, qv = q[0], ufl.as_vector([q[1], q[2], q[3]])
    dv = 0.5 * (q0 * omega + ufl.cross(qv, omega))
    return ufl.as_vector([-0.5 * ufl.dot(qv, omega), dv[0], dv[1], dv[2]])


# ---- numpy helpers for initial data -------------------------------------


def quaternion_from_rotation_vector(phi) -> np.ndarray:
    """Euler parameters of the active rotation by the rotation vector ``phi``."""
    phi = np.asarray(phi, dtype=float)
    angle = np.linalg.norm(phi)
    if angle < 1e-300:
        return np.array([1.0, 0.0, 0.0, 0.0])
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * phi / angle])


def quaternion_from_dcm(dcm) -> np.ndarray:
    """Euler parameters of the active rotation ``R = dcm^T`` (Shepperd's method)."""
    r = np.asarray(dcm, dtype=float).T
    tr = np.trace(r)
    k = int(np.argmax([tr, r[0, 0], r[1, 1], r[2, 2]]))
    if k == 0:
        s = 2 * np.sqrt(1 + tr)
        q = [s / 4, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif k == 1:
        s = 2 * np.sqrt(1 + r[0, 0] - r[1, 1] - r[2, 2])
        q = [(r[2, 1] - r[1, 2]) / s, s / 4, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif k == 2:
        s = 2 * np.sqrt(1 - r[0, 0] + r[1, 1] - r[2, 2])
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, s / 4, (r[1, 2] + r[2, 1]) / s]
    else:
        s = 2 * np.sqrt(1 - r[0, 0] - r[1, 1] + r[2, 2])
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, s / 4]
    q = np.array(q)
    return q / np.linalg.norm(q) * (1 if q[0] >= 0 else -1)

