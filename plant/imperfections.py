"""Sensor and actuator imperfections of a real arm, as a plant that wraps any plant.

:class:`ImperfectPlant` sits between the controller and a plant (PyBullet, an
FMU, a fake) and changes only what crosses the interface, so every plant
behaves the same by construction:

- **actuator, torque rate limit** (N m/s per joint): the torque sent to the
  plant moves at most ``r dt`` per step from the one sent the step before,
  ``tau_k = clip(tau_cmd_k, tau_{k-1} - r dt, tau_{k-1} + r dt)`` with
  ``tau_{-1} = 0`` at :meth:`reset` (a drive's current slew rate). The plant's
  own torque limit (saturation) acts after it.
- **sensor, Gaussian noise on q** (std per joint, rad): ``q_meas = q + std n``,
  ``n ~ N(0, 1)`` drawn from a generator seeded by ``seed`` at every
  :meth:`reset`, one draw of ``n`` numbers per sample (also the reset sample).
- **sensor, encoder quantization** (counts per revolution per joint): the
  (noisy) position is rounded to the encoder's resolution ``2 pi / counts``,
  ``q_meas = res * round(q / res)`` (the encoder reads the noisy signal).

``qd`` is passed through unchanged (the observer of SMCSPO estimates the
velocity from ``q``); ``tau_applied`` is the plant's. Same seed, same torques:
bit-identical samples. Friction, payload and armature are physics, set on the
plant itself (``PyBulletOptions`` / our arm FMU's parameters).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from smcspo.common.errors import PlantError
from smcspo.plant.base import Plant, PlantSample


@dataclass(frozen=True)
class Imperfections:
    """What :class:`ImperfectPlant` does; every field off by default.

    Attributes
    ----------
    q_noise_std : tuple of float
        Standard deviation of the Gaussian noise added to each measured
        position, rad; ``()`` or zeros: off.
    encoder_counts_per_rev : tuple of float
        Encoder counts per revolution of each joint (resolution ``2 pi /
        counts`` rad); 0: ideal sensor. ``()``: off.
    torque_rate_limit : tuple of float
        Largest torque change per second of each joint, N m/s; ``inf`` or 0:
        no limit. ``()``: off.
    seed : int
        Seed of the noise generator (re-seeded at every reset).
    """

    q_noise_std: tuple[float, ...] = field(default=())
    encoder_counts_per_rev: tuple[float, ...] = field(default=())
    torque_rate_limit: tuple[float, ...] = field(default=())
    seed: int = 0

    @property
    def active(self) -> bool:
        """True if any effect is on."""
        return (any(s > 0 for s in self.q_noise_std) or any(c > 0 for c in self.encoder_counts_per_rev)
                or any(0 < r < math.inf for r in self.torque_rate_limit))

    def as_dict(self) -> dict:
        return {"q_noise_std": list(self.q_noise_std), "encoder_counts_per_rev": list(self.encoder_counts_per_rev),
                "torque_rate_limit": list(self.torque_rate_limit), "seed": self.seed}


def _per_joint(name: str, values, n: int, unit: str) -> np.ndarray | None:
    if not values:
        return None
    a = np.asarray(values, dtype=float)
    if a.ndim == 0:
        a = np.full(n, float(a))
    if a.shape != (n,) or np.any(np.isnan(a)) or np.any(a < 0):
        raise PlantError(f"imperfections.{name} must be >= 0 ({unit}), a number or {n} numbers, got {values!r}")
    return a


class ImperfectPlant(Plant):
    """``inner`` seen through a real arm's sensors and drives (see the module docstring).

    Parameters
    ----------
    inner : Plant
        The plant to wrap; :meth:`close` closes it.
    imperfections : Imperfections
        The effects (their vectors have one entry per joint of ``inner``).
    """

    def __init__(self, inner: Plant, imperfections: Imperfections):
        self.inner = inner
        self.joints = inner.joints
        self.dt = inner.dt
        self.imperfections = imperfections
        n = inner.n_joints
        imp = imperfections
        std = _per_joint("q_noise_std", imp.q_noise_std, n, "rad")
        counts = _per_joint("encoder_counts_per_rev", imp.encoder_counts_per_rev, n, "counts/rev")
        rate = _per_joint("torque_rate_limit", imp.torque_rate_limit, n, "N m/s")
        self._std = std if std is not None and np.any(std > 0) else None
        if counts is not None and np.any(counts > 0):
            self._res = np.where(counts > 0, 2.0 * math.pi / np.where(counts > 0, counts, 1.0), 0.0)
        else:
            self._res = None
        if rate is not None and np.any((rate > 0) & np.isfinite(rate)):
            self._dtau = np.where((rate > 0) & np.isfinite(rate), rate * self.dt, np.inf)
        else:
            self._dtau = None
        self._rng = np.random.default_rng(imp.seed)
        self._tau_prev = np.zeros(n)

    def __getattr__(self, name):
        # model access (mass_matrix, robot, ...) of the wrapped plant; only called for missing attributes
        if name == "inner":
            raise AttributeError(name)
        return getattr(self.inner, name)

    def measure(self, q: np.ndarray) -> np.ndarray:
        """The measured position for the true ``q`` (rad): noise, then quantization (one noise draw)."""
        if self._std is not None:
            q = q + self._std * self._rng.standard_normal(q.size)
        if self._res is not None:
            res = self._res
            q = np.where(res > 0, np.round(q / np.where(res > 0, res, 1.0)) * res, q)
        return q

    def _sample(self, s: PlantSample) -> PlantSample:
        if self._std is None and self._res is None:
            return s
        return PlantSample(t=s.t, q=self.measure(s.q), qd=s.qd, tau_applied=s.tau_applied)

    def reset(self, q0, qd0=None) -> PlantSample:
        self._rng = np.random.default_rng(self.imperfections.seed)
        self._tau_prev = np.zeros(self.n_joints)
        return self._sample(self.inner.reset(q0, qd0))

    def step(self, tau) -> PlantSample:
        if self._dtau is not None:
            tau = self.check_torque(tau)
            tau = np.clip(tau, self._tau_prev - self._dtau, self._tau_prev + self._dtau)  # rate limit
            self._tau_prev = tau
        return self._sample(self.inner.step(tau))

    def close(self) -> None:
        self.inner.close()
