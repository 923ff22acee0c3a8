"""The plant interface every plant (PyBullet, FMU) implements.

A plant is a set of torque-driven joints advanced in fixed steps of ``dt``.
Units: rad, rad/s, N m, s. Joint order is the order of :attr:`Plant.joints`
(the URDF's order of its movable joints from base to tip).

The step contract (see ``docs/conventions.md``): ``step(tau_k)`` holds
``tau_k`` constant (zero-order hold) over ``[t_k, t_k + dt]`` and returns the
sample at ``t_{k+1}``. The same torque sequence from the same state gives
bit-identical samples, run after run.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np

from smcspo.common.errors import PlantError


@dataclass(frozen=True)
class JointSpec:
    """One revolute joint as the plant declares it.

    Attributes
    ----------
    name : str
        Joint name (from the URDF or the FMU variable mapping).
    lower, upper : float
        Position limits, rad.
    velocity_limit : float
        Maximum speed, rad/s.
    effort_limit : float
        Maximum torque magnitude, N m. Torques beyond it are clipped by the
        plant and reported in :attr:`PlantSample.tau_applied`.
    """

    name: str
    lower: float
    upper: float
    velocity_limit: float
    effort_limit: float


@dataclass(frozen=True)
class PlantSample:
    """What a plant reports at one sample time.

    Attributes
    ----------
    t : float
        Simulated time of the sample, s.
    q : ndarray, shape (n,)
        Measured joint positions, rad.
    qd : ndarray, shape (n,)
        Measured joint velocities, rad/s.
    tau_applied : ndarray, shape (n,)
        Torque actually applied over the step that ended at ``t`` (after the
        plant's saturation), N m. Zeros for the sample returned by ``reset``.
    """

    t: float
    q: np.ndarray
    qd: np.ndarray
    tau_applied: np.ndarray


class Plant(abc.ABC):
    """Torque-driven joints advanced in fixed steps (abstract).

    Subclasses set :attr:`joints` and :attr:`dt` in their constructor.
    Use as a context manager or call :meth:`close`.
    """

    joints: tuple[JointSpec, ...]
    dt: float

    @property
    def n_joints(self) -> int:
        return len(self.joints)

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)

    @property
    def effort_limits(self) -> np.ndarray:
        """Torque limits per joint, N m, shape (n,)."""
        return np.array([j.effort_limit for j in self.joints], dtype=float)

    @abc.abstractmethod
    def reset(self, q0: np.ndarray, qd0: np.ndarray) -> PlantSample:
        """Put the plant at ``q0`` (rad), ``qd0`` (rad/s), ``t = 0``; return that sample."""

    @abc.abstractmethod
    def step(self, tau: np.ndarray) -> PlantSample:
        """Apply ``tau`` (N m, shape (n,)) over one ``dt``; return the next sample."""

    def close(self) -> None:
        """Release the plant's resources (idempotent)."""

    def __enter__(self) -> "Plant":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def check_vector(self, name: str, x, unit: str) -> np.ndarray:
        """Validate a per-joint vector (shape ``(n,)``, finite); return it as float64.

        Raises :class:`PlantError` naming ``name``, the joints and ``unit``.
        """
        x = np.asarray(x, dtype=float)
        if x.shape != (self.n_joints,):
            raise PlantError(f"{name} has shape {x.shape}, expected ({self.n_joints},) "
                             f"for joints {list(self.joint_names)} ({unit})")
        if not np.all(np.isfinite(x)):
            raise PlantError(f"{name} is not finite: {x.tolist()} ({unit})")
        return x

    def check_torque(self, tau: np.ndarray) -> np.ndarray:
        """Validate a torque vector's shape and finiteness; return it as float64."""
        tau = np.asarray(tau, dtype=float)
        if tau.shape != (self.n_joints,):
            raise PlantError(
                f"torque has shape {tau.shape}, expected ({self.n_joints},) "
                f"for joints {list(self.joint_names)}"
            )
        if not np.all(np.isfinite(tau)):
            raise PlantError(f"torque is not finite: {tau.tolist()}")
        return tau
