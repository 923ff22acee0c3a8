"""Plant-side helpers of the paper reproduction: exact-model access for the computed-torque baseline.

Why armature
------------
SMCSPO's model (4) treats every joint as an independent inertia ``J_j``. In a
pure rigid-body URDF (PyBullet's KUKA iiwa, our Indy-7) the joints are
strongly coupled: the modal input-gain ratios, the eigenvalues of
``M(q)^-1 diag(J)``, spread over a factor 20-80 along the paper's moves,
while the SMCSPO loop (rule (23), any ``lambda_d``) is stable only for ratios
in about ``0.27 .. 3.7`` (see :mod:`orchestrator.experiments.paper_design`). So with any
constant ``J`` some mode is unstable and the arm diverges within a second
(it does, on both robots). Real geared arms (both are harmonic-drive arms)
carry the rotor inertia reflected through the gear, ``n^2 J_rotor``, on the
diagonal of their mass matrix, which is what makes the decoupled model work
on the paper's real Indy-7. The paper scenarios therefore give the plants an
**armature** (kg m^2 per joint, a stated assumption).

The scenario's ``[plant] armature`` goes to whichever plant runs: our arm FMU
applies it natively, :class:`plant.pybullet_plant.PyBulletPlant` through
``PyBulletOptions.armature`` (added exactly for PyBullet's semi-implicit Euler
step). The controller sees only the samples, as always.

:class:`ExactModel` gives ``M(q)`` and ``h(q, qd)`` of the same plant (with
the armature) to the computed-torque baseline, the one controller that is
allowed the exact model (it is the ideal reference).
"""

from __future__ import annotations

import numpy as np

from smcspo.common.errors import PlantError


def _armature_vector(armature, n: int) -> np.ndarray:
    a = np.asarray(armature, dtype=float)
    if a.ndim == 0:
        a = np.full(n, float(a))
    if a.shape != (n,) or not np.all(np.isfinite(a)) or np.any(a < 0):
        raise PlantError(f"armature must be >= 0 kg m^2, a number or {n} numbers, got {armature!r}")
    return a


class ExactModel:
    """``M(q)`` and ``h(q, qd) = C(q, qd) qd + g(q)`` of a robot, from PyBullet, plus an armature.

    Parameters
    ----------
    robot : str
        Registry name (``"kuka_iiwa"``, ``"indy7"``).
    armature : float or array_like (n,)
        Added to the mass-matrix diagonal, kg m^2.
    gravity : float
        m/s^2 along ``-z``.
    dt : float
        Only for the PyBullet instance (its state is never stepped).

    A private :class:`plant.pybullet_plant.PyBulletPlant` instance answers the
    queries through that module's chokepoint; its simulated state is never
    stepped, so it can serve any plant built from the same URDF (our FMU is).
    """

    def __init__(self, robot: str, armature=0.0, gravity: float = 9.81, dt: float = 0.002):
        from smcspo.plant.pybullet_plant import PyBulletPlant
        self._pb = PyBulletPlant(robot, dt=dt, gravity=gravity)
        self.n = self._pb.n_joints
        self.armature = _armature_vector(armature, self.n)
        self._zero = np.zeros(self.n)

    def mass_matrix(self, q) -> np.ndarray:
        """``M(q) + diag(armature)``, kg m^2, shape (n, n)."""
        return self._pb.mass_matrix(q) + np.diag(self.armature)

    def bias(self, q, qd) -> np.ndarray:
        """``C(q, qd) qd + g(q)``, N m, shape (n,)."""
        return self._pb.inverse_dynamics(q, qd, self._zero)

    def close(self) -> None:
        self._pb.close()
