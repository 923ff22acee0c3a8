"""Model access of the PyBullet plant, for tests and identification checks only (**never the
controller**, which knows only ``J``, ``B`` and the measured samples): the mass matrix, inverse and
forward dynamics and the gravity torque of the rigid body, read from PyBullet through the plant's
own chokepoint (``_call``) without changing the simulated state.
"""

from __future__ import annotations

import numpy as np


class PyBulletModelAccess:
    """Mixed into :class:`~plant.pybullet_plant.PyBulletPlant` (which gives ``_call``, ``_body``,
    ``check_vector`` and ``n_joints``)."""

    def mass_matrix(self, q) -> np.ndarray:
        """MODEL ACCESS (not for the controller): joint-space mass matrix ``M(q)``, kg m^2, (n, n).

        From ``pybullet.calculateMassMatrix``; does not change the simulated state.
        """
        q = self.check_vector("q", q, "rad")
        return np.array(self._call("calculateMassMatrix", self._body, q.tolist()), dtype=float)

    def inverse_dynamics(self, q, qd, qdd) -> np.ndarray:
        """MODEL ACCESS (not for the controller): ``tau = M(q) qdd + C(q, qd) qd + g(q)``, N m, (n,).

        From ``pybullet.calculateInverseDynamics`` with this plant's gravity;
        rigid body only: it excludes the joint and link damping PyBullet applies.
        """
        q = self.check_vector("q", q, "rad")
        qd = self.check_vector("qd", qd, "rad/s")
        qdd = self.check_vector("qdd", qdd, "rad/s^2")
        return np.array(self._call("calculateInverseDynamics", self._body, q.tolist(),
                                   qd.tolist(), qdd.tolist()), dtype=float)

    def gravity_torque(self, q) -> np.ndarray:
        """MODEL ACCESS (not for the controller): gravity torque ``g(q)``, N m, (n,) (what holds the arm still)."""
        z = np.zeros(self.n_joints)
        return self.inverse_dynamics(q, z, z)

    def forward_dynamics(self, q, qd, tau) -> np.ndarray:
        """MODEL ACCESS (not for the controller): rigid-body ``qdd = M^-1 (tau - C qd - g)``, rad/s^2, (n,).

        Excludes PyBullet's joint and link damping (see :meth:`inverse_dynamics`).
        """
        tau = self.check_vector("tau", tau, "N m")
        bias = self.inverse_dynamics(q, qd, np.zeros(self.n_joints))
        return np.linalg.solve(self.mass_matrix(q), tau - bias)
