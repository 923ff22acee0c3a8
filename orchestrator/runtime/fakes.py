"""Small deterministic stand-ins for a plant, a controller and a trajectory.

Used by the lock-step tests (orchestration order, data each participant
received, fault injection) and by the ping-pong bench, so none of them depends
on PyBullet or on the controller's tuning. They honour the same interfaces as
the real ones (:class:`plant.base.Plant`, ``AdaptiveController.step``,
``sample(t)``) and record what they were given.
"""

from __future__ import annotations

import numpy as np

from smcspo.controller.adaptive import ControlOutput
from smcspo.plant.base import JointSpec, Plant, PlantSample


class FakePlant(Plant):
    """``n`` decoupled joints ``J qdd = tau - B qd`` (semi-implicit Euler over ``dt``).

    Attributes
    ----------
    taus : list of ndarray
        Every torque given to :meth:`step`, in order (what the plant received).
    """

    def __init__(self, n: int = 3, dt: float = 0.002, J: float = 0.5, B: float = 0.1,
                 effort_limit: float = 50.0, fail_at_step: int | None = None):
        self.joints = tuple(JointSpec(f"fake_joint_{i + 1}", -3.0, 3.0, 10.0, effort_limit)
                            for i in range(n))
        self.dt = dt
        self.J, self.B = J, B
        self.fail_at_step = fail_at_step
        self.taus: list[np.ndarray] = []
        self.q = np.zeros(n)
        self.qd = np.zeros(n)
        self.k = 0

    def reset(self, q0, qd0) -> PlantSample:
        self.q = np.array(q0, dtype=float)
        self.qd = np.array(qd0, dtype=float)
        self.k = 0
        self.taus.clear()
        return PlantSample(0.0, self.q.copy(), self.qd.copy(), np.zeros(self.n_joints))

    def step(self, tau) -> PlantSample:
        from smcspo.common.errors import PlantError

        tau = np.clip(self.check_torque(tau), -self.effort_limits, self.effort_limits)
        if self.fail_at_step is not None and self.k + 1 == self.fail_at_step:
            raise PlantError(f"fake plant fails on purpose before sample {self.fail_at_step}")
        self.taus.append(tau.copy())
        self.qd = self.qd + self.dt * (tau - self.B * self.qd) / self.J
        self.q = self.q + self.dt * self.qd
        self.k += 1
        return PlantSample(self.k * self.dt, self.q.copy(), self.qd.copy(), tau)


class FakeController:
    """PD law ``tau = -kp (q - q_ref) - kd (qd - qd_ref)``, clipped to ``tau_max``.

    Attributes
    ----------
    seen : list of tuple
        ``(k, t, q, qd)`` of every call, in order (what the controller received).
    """

    def __init__(self, n: int = 3, kp: float = 40.0, kd: float = 4.0, tau_max: float = 20.0,
                 hang_at_step: int | None = None, release=None, crash_at_step: int | None = None,
                 on_step=None):
        self.n, self.kp, self.kd, self.tau_max = n, kp, kd, tau_max
        self.hang_at_step = hang_at_step      # wait for ``release`` (a threading.Event, <= 30 s) there
        self.release = release
        self.crash_at_step = crash_at_step    # raise SystemExit there (a participant that dies)
        self.on_step = on_step                # on_step(k) before computing (fault injection)
        self.seen: list[tuple[int, float, np.ndarray, np.ndarray]] = []

    def step(self, k, t, q, qd, q_ref, qd_ref, qdd_ref) -> ControlOutput:
        if self.on_step is not None:
            self.on_step(k)
        if self.hang_at_step is not None and k == self.hang_at_step and self.release is not None:
            self.release.wait(30.0)
        if self.crash_at_step is not None and k == self.crash_at_step:
            raise SystemExit(f"fake controller dies at step {k}")
        self.seen.append((k, t, np.array(q), np.array(qd)))
        e = q - q_ref
        tau_cmd = -self.kp * e - self.kd * (qd - qd_ref)
        tau = np.clip(tau_cmd, -self.tau_max, self.tau_max)
        lam = np.full(self.n, float(k))
        return ControlOutput(tau, tau_cmd, tau != tau_cmd, lam, lam + 0.5, e ** 2, e, q, qd,
                          np.zeros(self.n), -e, qd + e)


class FakeTrajectory:
    """``q_ref = a sin(w t)`` on every joint (rad)."""

    def __init__(self, n: int = 3, a: float = 0.3, w: float = 2.0):
        self.n, self.a, self.w = n, a, w

    def sample(self, t: float):
        ph = np.arange(self.n) * 0.3
        return (self.a * np.sin(self.w * t + ph), self.a * self.w * np.cos(self.w * t + ph),
                -self.a * self.w ** 2 * np.sin(self.w * t + ph))
