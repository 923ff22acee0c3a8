"""The physics options of the PyBullet plant (:class:`PyBulletOptions`): damping, solver, the arm's
armature and friction, a payload, a friction change and the joint limits; every one stated, none
hidden (their effect: :mod:`plant.pybullet_plant`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence, Union

import numpy as np

#: PyBullet's default link damping (btMultiBody), for reference.
PYBULLET_DEFAULT_LINK_DAMPING = 0.04

JointDamping = Union[str, float, Sequence[float], np.ndarray]


@dataclass(frozen=True)
class PyBulletOptions:
    """Physics options of a :class:`PyBulletPlant` (all stated, none hidden).

    Attributes
    ----------
    link_damping : float
        PyBullet's per-link linear and angular damping (dimensionless
        coefficients); 0 by default, PyBullet's own default is 0.04.
    joint_damping : "none" | "urdf" | float | array (n,)
        Viscous joint damping applied by PyBullet, N m s/rad: ``"none"``
        (default, 0), ``"urdf"`` (the URDF's ``<dynamics damping>``), or
        explicit values (an assumption the scenario must state).
    num_solver_iterations : int
        Constraint-solver iterations (only the joint-limit constraints use it).
    num_substeps : int
        PyBullet sub-steps per ``dt`` (0 = none).
    armature : float or sequence of n floats
        Rotor inertia reflected through the gear, kg m^2 per joint, added to
        the mass-matrix diagonal (0 by default: the bare URDF). PyBullet has
        no joint armature, so the plant adds it exactly for PyBullet's
        semi-implicit Euler step: with ``qdd = (M + A)^-1 (tau - h - d qd)`` at
        the step's start state it sends ``tau - A qdd``, which PyBullet
        integrates as ``M^-1 (tau - A qdd - h - d qd) = qdd``. Needs
        ``link_damping = 0`` (PyBullet's link damping is not a joint torque).
        Costs one mass-matrix and one inverse-dynamics call per step.
    viscous : float or sequence of n floats
        Viscous joint friction, N m s/rad (0 by default).
    coulomb : float or sequence of n floats
        Coulomb friction, N m (0 by default), smoothed like our arm FMU's:
        ``tau_friction = viscous qd + coulomb tanh(qd / coulomb_velocity_scale)``.
        PyBullet has no such friction, so the plant subtracts it from the
        torque it sends, evaluated at the step's start state (the same explicit
        treatment PyBullet gives its joint damping; with armature it enters the
        ``qdd`` solve too). Refused where the explicit step is unstable:
        ``dt (viscous + coulomb / coulomb_velocity_scale) ((M + A)^-1)_jj > 2``.
    coulomb_velocity_scale : float
        rad/s (default 0.05, our arm FMU's default).
    payload_mass : float
        A point mass carried by the last link, kg (0 by default: none). At
        ``payload_t_attach`` the plant swaps in the arm loaded from the URDF
        with one more link of this mass (no inertia about its centre), fixed
        to the last link at ``payload_offset``, at the same ``q``, ``qd``: from
        then on ``M(q)``, gravity and the Coriolis terms are those of the
        loaded arm, exactly (a step perturbation the controller has to
        reject). The model access methods see the payload once attached.
    payload_offset : sequence of 3 floats
        Position of the payload in the last link's frame (the flange), m.
    payload_t_attach : float
        Time from which the payload acts, s: the first step with ``t_k >=
        payload_t_attach`` is the first one with the mass (0: from the start).
    friction_scale_after : float
        From ``friction_t_change`` on, ``viscous`` and ``coulomb`` are this many times their
        values (a changed arm: worn gears, cold grease); 1 (default): no change, > 0.
    friction_t_change : float
        Time of that change, s: the first step with ``t_k >= friction_t_change`` is the first
        with the scaled friction (>= 0). The explicit friction step's stability check covers
        the larger of the two frictions.
    enforce_limits : bool
        After every step clip ``qd`` to the URDF speed limits and stop a joint
        at its position limits (``q`` put on the limit, outward ``qd`` set to 0:
        an inelastic stop), written back with ``resetJointState``; PyBullet's
        own limit constraints are then widened out of the way, so the model is
        exactly our arm FMU's ``enforce_limits``. Off by default (PyBullet's
        constraints at the URDF position limits act, the speed is free).
    """

    link_damping: float = 0.0
    joint_damping: JointDamping = "none"
    num_solver_iterations: int = 50
    num_substeps: int = 0
    armature: float | Sequence[float] = 0.0
    viscous: float | Sequence[float] = 0.0
    coulomb: float | Sequence[float] = 0.0
    coulomb_velocity_scale: float = 0.05
    payload_mass: float = 0.0
    payload_offset: Sequence[float] = (0.0, 0.0, 0.0)
    payload_t_attach: float = 0.0
    friction_scale_after: float = 1.0
    friction_t_change: float = 0.0
    enforce_limits: bool = False
