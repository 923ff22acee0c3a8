"""Joint-space reference trajectories: ``sample(t) -> (q_ref, qd_ref, qdd_ref)``.

Every generator is vectorised over the joints (arrays of shape ``(n,)``, rad,
rad/s, rad/s^2) and cheap per call: it runs once per controller step.
"""

from __future__ import annotations

import math

import numpy as np

from smcspo.common.errors import ParameterError


def _vector(name: str, value, n: int | None = None) -> np.ndarray:
    arr = np.array(value, dtype=float, ndmin=1)
    if arr.ndim != 1:
        raise ParameterError(f"{name} must be a 1-D array of joint values, got shape {arr.shape}")
    if n is not None and arr.shape != (n,):
        raise ParameterError(f"{name} must have shape ({n},), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ParameterError(f"{name} must be finite, got {arr.tolist()}")
    return arr


class ConstantTrajectory:
    """Hold a constant joint position (zero velocity and acceleration).

    Parameters
    ----------
    q : array_like, shape (n,)
        Held position, rad.
    """

    def __init__(self, q) -> None:
        self.q = _vector("q", q)
        self.n = self.q.shape[0]
        self._zero = np.zeros(self.n)

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return ``(q_ref, qd_ref, qdd_ref)`` at time ``t`` (s); fresh arrays."""
        return self.q.copy(), self._zero.copy(), self._zero.copy()

    def sample_many(self, t) -> np.ndarray:
        """``sample`` at each time of ``t`` (s), as one array ``(len(t), 3, n)``: rows
        ``q_ref``, ``qd_ref``, ``qdd_ref``; bit-identical to calling :meth:`sample` per time."""
        t = np.asarray(t, dtype=float)
        out = np.zeros((t.shape[0], 3, self.n))
        out[:, 0] = self.q
        return out


class CubicTrajectory:
    """Hold, then a third-order polynomial move with zero end velocities, then hold.

    ``q(t) = q_start`` for ``t <= t_hold``; over ``t_hold < t < t_hold + t_move``
    ``q = q_start + (q_goal - q_start) * (3 s^2 - 2 s^3)`` with
    ``s = (t - t_hold) / t_move``; ``q(t) = q_goal`` afterwards. Velocity is
    continuous (zero at both ends); acceleration jumps at the ends
    (``+-6 (q_goal - q_start) / t_move^2``), as with any cubic.

    Parameters
    ----------
    q_start, q_goal : array_like, shape (n,)
        Start and goal positions, rad.
    t_hold : float
        Time held at ``q_start`` before the move starts, s (>= 0).
    t_move : float
        Duration of the move, s (> 0).
    """

    def __init__(self, q_start, q_goal, t_hold: float, t_move: float) -> None:
        self.q_start = _vector("q_start", q_start)
        self.n = self.q_start.shape[0]
        self.q_goal = _vector("q_goal", q_goal, self.n)
        if not (math.isfinite(t_hold) and t_hold >= 0.0):
            raise ParameterError(f"t_hold must be a finite time >= 0 s, got {t_hold!r}")
        if not (math.isfinite(t_move) and t_move > 0.0):
            raise ParameterError(f"t_move must be a finite duration > 0 s, got {t_move!r}")
        self.t_hold = float(t_hold)
        self.t_move = float(t_move)
        self.t_end = self.t_hold + self.t_move
        self._delta = self.q_goal - self.q_start
        self._zero = np.zeros(self.n)

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return ``(q_ref, qd_ref, qdd_ref)`` at time ``t`` (s); fresh arrays, shape (n,)."""
        if t <= self.t_hold:
            return self.q_start.copy(), self._zero.copy(), self._zero.copy()
        if t >= self.t_end:
            return self.q_goal.copy(), self._zero.copy(), self._zero.copy()
        T = self.t_move
        s = (t - self.t_hold) / T
        d = self._delta
        # Scalar polynomial factors, then one multiply per output.
        pos = s * s * (3.0 - 2.0 * s)
        vel = 6.0 * s * (1.0 - s) / T
        acc = (6.0 - 12.0 * s) / (T * T)
        return self.q_start + pos * d, vel * d, acc * d

    def sample_many(self, t) -> np.ndarray:
        """``sample`` at each time of ``t`` (s), as one array ``(len(t), 3, n)``: rows
        ``q_ref``, ``qd_ref``, ``qdd_ref``. The same float64 operations element by element,
        so bit-identical to calling :meth:`sample` per time (tested)."""
        t = np.asarray(t, dtype=float)
        out = np.zeros((t.shape[0], 3, self.n))
        before, after = t <= self.t_hold, t >= self.t_end
        moving = ~(before | after)
        out[before, 0] = self.q_start
        out[after, 0] = self.q_goal
        T = self.t_move
        s = ((t[moving] - self.t_hold) / T)[:, None]
        d = self._delta
        pos = s * s * (3.0 - 2.0 * s)
        vel = 6.0 * s * (1.0 - s) / T
        acc = (6.0 - 12.0 * s) / (T * T)
        out[moving, 0] = self.q_start + pos * d
        out[moving, 1] = vel * d
        out[moving, 2] = acc * d
        return out


def cycle_period(t_move: float, t_hold: float) -> float:
    """Length of one cycle of :class:`CyclesTrajectory`, s: move, hold, move back, hold."""
    return 2.0 * (t_move + t_hold)


class CyclesTrajectory:
    """A hold, then the same move and return ``cycles`` times: a periodic task.

    ``q(t) = q_start`` for ``t <= t_hold`` (the start-up hold). Then cycle ``c``
    (``c = 0 .. cycles-1``) starts at ``t_c = t_hold + c P``, ``P = 2 (t_move + t_hold)``:
    the cubic of :class:`CubicTrajectory` from ``q_start`` to ``q_goal`` over ``t_move``,
    a hold of ``t_hold`` at ``q_goal``, the cubic back over ``t_move`` and a hold of
    ``t_hold`` at ``q_start``. After the last cycle the reference holds ``q_start``.
    Each cycle is the same function of the time since its start, so a cost summed over
    a cycle depends on the gains in force and not on the cycle's index (the iteration
    domain of the cycle-synchronous extremum seeker, docs/controller.md).

    Parameters
    ----------
    q_start, q_goal : array_like, shape (n,)
        The two end positions, rad.
    t_hold : float
        Every hold, s (>= 0).
    t_move : float
        Each of the two moves, s (> 0).
    cycles : int
        Number of cycles (>= 1).
    """

    def __init__(self, q_start, q_goal, t_hold: float, t_move: float, cycles: int) -> None:
        self.go = CubicTrajectory(q_start, q_goal, 0.0, t_move)
        self.back = CubicTrajectory(q_goal, q_start, 0.0, t_move)
        if not (math.isfinite(t_hold) and t_hold >= 0.0):
            raise ParameterError(f"t_hold must be a finite time >= 0 s, got {t_hold!r}")
        if isinstance(cycles, bool) or not isinstance(cycles, (int, np.integer)) or cycles < 1:
            raise ParameterError(f"cycles must be an integer >= 1, got {cycles!r}")
        self.n = self.go.n
        self.q_start, self.q_goal = self.go.q_start, self.go.q_goal
        self.t_hold = float(t_hold)
        self.t_move = self.go.t_move
        self.cycles = int(cycles)
        self.period = cycle_period(self.t_move, self.t_hold)
        self.t_end = self.t_hold + self.cycles * self.period
        self._zero = np.zeros(self.n)

    def phase(self, t: float) -> tuple[int, float]:
        """``(c, u)``: the cycle of time ``t`` and the time since its start, s
        (``c = -1`` before the first cycle, ``c = cycles`` after the last)."""
        if t <= self.t_hold:
            return -1, 0.0
        if t >= self.t_end:
            return self.cycles, 0.0
        tau = t - self.t_hold
        c = min(int(tau // self.period), self.cycles - 1)
        return c, tau - c * self.period

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return ``(q_ref, qd_ref, qdd_ref)`` at time ``t`` (s); fresh arrays, shape (n,)."""
        c, u = self.phase(t)
        if c < 0 or c >= self.cycles:
            return self.q_start.copy(), self._zero.copy(), self._zero.copy()
        back_at = self.t_move + self.t_hold
        if u < back_at:
            return self.go.sample(u)
        return self.back.sample(u - back_at)

    def sample_many(self, t) -> np.ndarray:
        """``sample`` at each time of ``t`` (s), as one array ``(len(t), 3, n)`` (rows ``q_ref``,
        ``qd_ref``, ``qdd_ref``); the same float64 operations as :meth:`sample` (tested)."""
        t = np.asarray(t, dtype=float)
        out = np.empty((t.shape[0], 3, self.n))
        for i, ti in enumerate(t.tolist()):
            out[i, 0], out[i, 1], out[i, 2] = self.sample(ti)
        return out
