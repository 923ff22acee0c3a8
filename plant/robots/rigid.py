"""The rigid-body mass matrix of a serial chain, in numpy (pure; no PyBullet).

Used to derive a URDF arm's geared model (:func:`plant.robots.geared_armature`)
before any plant exists. The plants compute their own dynamics (PyBullet's
Featherstone, the arm FMU's CRBA in C); tests check all three against
pinocchio.

``M(q) = sum_i m_i Jv_i^T Jv_i + Jw_i^T R_i I_i R_i^T Jw_i`` with ``Jv_i``,
``Jw_i`` the Jacobians of body ``i``'s centre of mass and its angular
velocity (base frame); O(n^2) per pose, plenty for n <= 10.

Units: rad in, kg m^2 out.
"""

from __future__ import annotations

import numpy as np

from smcspo.plant.robots.urdf import SerialChain


def _axis_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation by ``angle`` (rad) about the unit ``axis`` (Rodrigues)."""
    x, y, z = axis
    K = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)


def mass_matrix(chain: SerialChain, q) -> np.ndarray:
    """Joint-space mass matrix ``M(q)`` of ``chain`` (revolute joints), kg m^2, shape (n, n)."""
    q = np.asarray(q, dtype=float)
    n = chain.n
    R, p = np.eye(3), np.zeros(3)
    z = np.empty((n, 3))      # joint axes, base frame
    o = np.empty((n, 3))      # joint origins, base frame
    c = np.empty((n, 3))      # body centres of mass, base frame
    I = np.empty((n, 3, 3))   # body inertias about the COM, base frame
    for i in range(n):
        p = p + R @ chain.origin_xyz[i]
        R = R @ chain.origin_R[i]
        z[i] = R @ chain.axis[i]
        o[i] = p
        R = R @ _axis_rotation(chain.axis[i], q[i])
        c[i] = p + R @ chain.com[i]
        I[i] = R @ chain.inertia[i] @ R.T
    M = np.zeros((n, n))
    for i in range(n):
        Jv = np.zeros((3, n))
        Jw = np.zeros((3, n))
        for k in range(i + 1):
            Jv[:, k] = np.cross(z[k], c[i] - o[k])
            Jw[:, k] = z[k]
        M += chain.mass[i] * Jv.T @ Jv + Jw.T @ I[i] @ Jw
    return 0.5 * (M + M.T)
