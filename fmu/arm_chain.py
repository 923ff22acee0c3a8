"""The arm FMU's serial chain, read from the robot's URDF: :class:`ChainJoint` (one revolute joint
with the rigid body after it), :class:`ArmChain` and :func:`load_chain`.

Conventions (the C code relies on them): body ``i`` (1-based in names, 0-based in arrays) is the
frame of joint ``i`` after rotating by ``q_i`` about ``axis_i``; its parent is body ``i - 1``
(body ``-1`` is the fixed base). :mod:`fmu.arm_model` turns a chain into the C header and the
modelDescription.xml.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from smcspo.common.errors import FmuError

_MOVABLE = {"revolute", "continuous"}


@dataclass(frozen=True)
class ChainJoint:
    """One revolute joint of the chain with the body it moves.

    Attributes
    ----------
    name : str
        URDF joint name.
    R : ndarray (3, 3)
        Rotation of the joint frame at ``q = 0`` relative to the parent body frame.
    p : ndarray (3,)
        Origin of the joint frame in the parent body frame, m.
    axis : ndarray (3,)
        Unit rotation axis in the joint frame.
    lower, upper, velocity, effort : float
        URDF limits (rad, rad, rad/s, N m); continuous joints get +-inf positions.
    damping, friction : float
        URDF ``<dynamics>`` values (N m s/rad, N m); informative only.
    mass : float
        Body mass, kg (0 allowed).
    com : ndarray (3,)
        Centre of mass in the body frame, m.
    I_com : ndarray (3, 3)
        Rotational inertia about the centre of mass, body axes, kg m^2.
    """

    name: str
    R: np.ndarray
    p: np.ndarray
    axis: np.ndarray
    lower: float
    upper: float
    velocity: float
    effort: float
    damping: float
    friction: float
    mass: float
    com: np.ndarray
    I_com: np.ndarray


@dataclass(frozen=True)
class ArmChain:
    """A fixed-base serial chain read from a URDF (see :func:`load_chain`)."""

    robot_name: str
    urdf_path: Path
    joints: tuple[ChainJoint, ...]

    @property
    def n(self) -> int:
        return len(self.joints)


def load_chain(urdf_path: str | Path) -> ArmChain:
    """Read a fixed-base serial chain of revolute joints from a URDF.

    Uses the project's URDF parser (:func:`plant.robots.urdf.serial_chain`,
    which merges links attached by ``fixed`` joints into their body); raises
    :class:`FmuError` for joints other than revolute/continuous.
    """
    from smcspo.plant.robots.urdf import serial_chain

    urdf_path = Path(urdf_path)
    try:
        sc = serial_chain(urdf_path)
    except FmuError:
        raise
    except Exception as exc:
        raise FmuError(f"cannot build the arm FMU from URDF {urdf_path}: {exc}") from exc
    joints = []
    for i in range(sc.n):
        if sc.joint_types[i] not in _MOVABLE:
            raise FmuError(
                f"URDF {urdf_path}: joint {sc.joint_names[i]!r} has type {sc.joint_types[i]!r}; "
                f"the arm FMU supports revolute and continuous joints only"
            )
        axis = np.asarray(sc.axis[i], dtype=float)
        joints.append(ChainJoint(
            name=sc.joint_names[i], R=np.asarray(sc.origin_R[i], float), p=np.asarray(sc.origin_xyz[i], float),
            axis=axis / np.linalg.norm(axis),
            lower=float(sc.lower[i]), upper=float(sc.upper[i]), velocity=float(sc.velocity_limit[i]),
            effort=float(sc.effort_limit[i]), damping=float(sc.damping[i]), friction=float(sc.friction[i]),
            mass=float(sc.mass[i]), com=np.asarray(sc.com[i], float), I_com=np.asarray(sc.inertia[i], float),
        ))
    return ArmChain(robot_name=sc.name, urdf_path=urdf_path, joints=tuple(joints))
