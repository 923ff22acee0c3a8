"""Perturbation-based extremum seeking (24)-(26), minimising the cost.

Discrete time, one update per controller step ``k`` (docs/conventions.md item 10):

- ``zeta(k) = -h zeta(k-1) + J(k-1)``, ``zeta(-1) = 0``, ``J(-1) = 0``          (24)
- ``eta(k) = J(k) - (1+h) zeta(k)``: the cost high-passed by ``(z-1)/(z+h)``
- ``lambda_hat(k+1) = P(lambda_hat(k) - gamma alpha cos(omega k) eta(k))``      (25)
- ``lambda_d(k+1) = lambda_hat(k+1) + alpha cos(omega (k+1))``                   (26)

The printed sign of (25) climbs the cost; we descend (docs/conventions.md). ``P`` projects
onto ``[lambda_min, lambda_max]``; ``lambda_min > alpha`` keeps ``lambda_d > 0``.
The seeker is vectorised over ``m`` channels (``m = n`` per-joint gains; a
shared gain is ``m = n`` identical channels fed the same cost).

``update = "cycle"`` (not in the paper) is the same seeker in the iteration domain of a
periodic task (docs/controller.md, "ES over cycles"): cycle ``c`` is the samples
``k = k0 + c M .. k0 + (c+1) M - 1`` (``M = cycle_samples``, ``k0 = cycle_offset``), its
cost ``C_c`` the mean of ``J(k)`` over them, and the dither one step per cycle:

- ``lambda_d(k) = lambda_hat - alpha (-1)^c`` in cycle ``c`` (``lambda_hat`` before ``k0``):
  each pair of cycles ``(c, c+1)``, ``c`` even, runs at ``lambda_hat - alpha`` then ``+ alpha``
- after an odd cycle ``c``: ``r = (C_c - C_{c-1}) / (C_c + C_{c-1})`` (``= alpha d ln C/d lambda``
  to first order) and ``lambda_hat <- P(lambda_hat - gamma r)``; ``gamma`` is in 1/s and
  bounds the step: ``|r| < 1``
- freeze: once a cycle's ``C_c < cycle_target`` (``cycle_target > 0``), ``lambda_hat`` is set
  to that cycle's ``lambda_d``; or, with ``cycle_settle > 0``, once a pair's ``|r| < cycle_settle``
  (the gradient estimate has vanished: settled), after that pair's step. A frozen seeker neither
  moves nor dithers. ``C_f``, the cost it froze at, is ``C_c`` (target) or ``(C_+ + C_-)/2``
  (settle).
- re-arm (``cycle_rearm > 0``): a frozen seeker whose cycle cost rises above
  ``(1 + cycle_rearm) C_f`` (the arm changed) resumes the law from the next cycle on, as if it had
  never frozen (after an even cycle, that cycle's cost is the ``C_-`` of the next pair).
"""

from __future__ import annotations

import cmath
import math
from dataclasses import dataclass

import numpy as np

from smcspo.common.errors import ParameterError

#: Values of ``ExtremumSeeker(update=...)``: the paper's per-sample law, or one step per cycle.
ES_UPDATES = ("sample", "cycle")

#: Rows of the cycle state ``EsState.cycle`` (shape (3, m)): the sum of ``J`` over the
#: current cycle, the cost of the last even (``-alpha``) cycle (while frozen: ``C_f``, the cost
#: it froze at), frozen (1.0) or not (0.0).
CYC_SUM, CYC_MINUS, CYC_FROZEN = range(3)

#: Table I of the paper.
TABLE_I = {"h": 0.5, "omega": 0.4, "alpha": 0.5, "gamma": 500.0, "dt": 0.002}


def omega_rad_per_sample(omega: float, unit: str, dt: float) -> float:
    """Dither frequency in rad/sample from ``omega`` in ``unit``.

    ``unit`` is ``"rad_per_sample"`` (returned as is) or ``"hz"``
    (``omega = 2 pi f dt``).
    """
    if unit == "rad_per_sample":
        return float(omega)
    if unit == "hz":
        return 2.0 * math.pi * float(omega) * float(dt)
    raise ParameterError(f"omega_unit must be 'rad_per_sample' or 'hz', got {unit!r}")


def hpf_response(omega: float, h: float) -> complex:
    """``H(e^{j omega})`` of the high-pass filter ``H(z) = (z - 1)/(z + h)``."""
    z = cmath.exp(1j * omega)
    return (z - 1.0) / (z + h)


def averaged_rate(gamma: float, alpha: float, f2: float, omega: float, h: float) -> float:
    """Averaged per-sample contraction of ``lambda_hat - lambda*`` on a quadratic map (43).

    ``1 - gamma alpha^2 / 2 * Re H(e^{j omega}) * f''``: (43) with the high-pass
    filter's phase accounted for (docs/conventions.md).
    """
    return 1.0 - gamma * alpha * alpha / 2.0 * hpf_response(omega, h).real * f2


@dataclass
class EsState:
    """Explicit ES state; arrays of shape (m,).

    ``cycle`` (shape (3, m), rows ``CYC_SUM, CYC_MINUS, CYC_FROZEN``) is the state of
    ``update = "cycle"``; None (all zero) for the paper's per-sample law.
    """

    zeta: np.ndarray
    J_prev: np.ndarray
    lambda_hat: np.ndarray
    lambda_d: np.ndarray
    cycle: np.ndarray | None = None

    def copy(self) -> "EsState":
        return EsState(self.zeta.copy(), self.J_prev.copy(), self.lambda_hat.copy(),
                       self.lambda_d.copy(), None if self.cycle is None else self.cycle.copy())

    def __eq__(self, other) -> bool:
        def cyc(s):
            return np.zeros((3, s.zeta.shape[0])) if s.cycle is None else s.cycle
        return isinstance(other, EsState) and all(
            np.array_equal(getattr(self, f), getattr(other, f))
            for f in ("zeta", "J_prev", "lambda_hat", "lambda_d")) and np.array_equal(cyc(self), cyc(other))


# Rows of the work array: outputs of a step first (cost, eta, lambda_d, lambda_hat).
_J, _ETA, _LAM, _LH, _ZETA, _JPREV, _TMP = range(7)


class ExtremumSeeker:
    """Minimising perturbation ES over ``m`` channels.

    Parameters
    ----------
    lambda_ini : array_like, shape (m,)
        ``lambda_hat(0)``, 1/s; must lie in ``[lambda_min, lambda_max]``.
    h : float
        High-pass pole, ``0 < h < 1`` (Table I: 0.5).
    omega : float
        Dither frequency, rad/sample (``0 < omega < pi``; Table I: 0.4).
    alpha : float
        Dither amplitude, 1/s (Table I: 0.5).
    gamma : float
        Adaptation gain (Table I: 500), units 1/(s^2 [J]).
    lambda_min, lambda_max : array_like, shape (m,)
        Projection interval, ``alpha < lambda_min < lambda_max``.
    enabled : bool
        With ES off the filter still runs (``eta`` is reported) but
        ``lambda_d`` stays at ``lambda_ini``.
    fade_start, fade_end : float
        Dither fade (not in the paper), s: with ``fade_end > 0`` the dither amplitude of
        step ``k`` is ``alpha w(k dt)``, ``w = 1`` up to ``fade_start``, falling linearly to
        0 at ``fade_end``; as (25) is proportional to it, ``lambda_hat`` is frozen from
        ``fade_end`` on and ``lambda_d = lambda_hat``. ``fade_end = 0`` (default): no fade.
    dt : float
        Sampling interval, s (the fade's clock ``k dt``).
    update : {"sample", "cycle"}
        ``"sample"`` (default): (24)-(26) every step. ``"cycle"``: one step per pair of
        cycles of a periodic task (module docstring); ``h`` and ``omega`` are then unused
        (the filter still runs, ``eta`` is reported), ``gamma`` is in 1/s and no fade applies.
    cycle_samples : int
        ``M``, samples per cycle (>= 2), with ``update = "cycle"``.
    cycle_offset : int
        ``k0``, the first sample of cycle 0 (>= 0; the start-up hold before it), with ``"cycle"``.
    cycle_target : float
        Freeze once a cycle's mean cost is below it (cost units; 0 = never), with ``"cycle"``.
    cycle_settle : float
        Freeze once a pair's ``|r| = |C_+ - C_-|/(C_+ + C_-)`` is below it (0 = never), with ``"cycle"``.
    cycle_rearm : float
        Re-arm a frozen seeker once a cycle's mean cost exceeds ``(1 + cycle_rearm)`` times the cost it
        froze at (a fraction, >= 0; 0 = never; default 0.25: above the cycle-to-cycle spread of a frozen
        cost, below the rise a changed arm causes, docs/controller.md), with ``"cycle"``.
    """

    def __init__(self, lambda_ini, *, h=0.5, omega=0.4, alpha=0.5, gamma=500.0,
                 lambda_min=1.0, lambda_max=1000.0, enabled=True, fade_start=0.0, fade_end=0.0,
                 dt=0.002, update="sample", cycle_samples=0, cycle_offset=0, cycle_target=0.0,
                 cycle_settle=0.0, cycle_rearm=0.25) -> None:
        lam0 = np.array(lambda_ini, dtype=float, ndmin=1)
        m = lam0.shape[0]
        lmin = np.broadcast_to(np.asarray(lambda_min, dtype=float), (m,)).copy()
        lmax = np.broadcast_to(np.asarray(lambda_max, dtype=float), (m,)).copy()
        for name, val in (("h", h), ("omega", omega), ("alpha", alpha), ("gamma", gamma),
                          ("fade_start", fade_start), ("fade_end", fade_end), ("dt", dt)):
            if not math.isfinite(val):
                raise ParameterError(f"{name} must be finite, got {val!r}")
        if fade_end != 0.0 and not 0.0 <= fade_start < fade_end:
            raise ParameterError(f"the dither fade needs 0 <= fade_start < fade_end (s; fade_end = 0: no fade), "
                                 f"got fade_start = {fade_start!r}, fade_end = {fade_end!r}")
        if update not in ES_UPDATES:
            raise ParameterError(f"es_update must be one of {ES_UPDATES}, got {update!r}")
        for name, val in (("cycle_samples", cycle_samples), ("cycle_offset", cycle_offset)):
            if isinstance(val, bool) or not isinstance(val, (int, np.integer)) or val < 0:
                raise ParameterError(f"{name} must be an integer >= 0 (samples), got {val!r}")
        if not (math.isfinite(cycle_target) and cycle_target >= 0.0):
            raise ParameterError(f"cycle_target must be finite and >= 0 (cost units; 0 = no freeze), "
                                 f"got {cycle_target!r}")
        if not (math.isfinite(cycle_settle) and 0.0 <= cycle_settle < 1.0):
            raise ParameterError(f"cycle_settle must be in [0, 1) (the pair's |C_+ - C_-|/(C_+ + C_-) below which "
                                 f"ES freezes; 0 = never), got {cycle_settle!r}")
        if not (math.isfinite(cycle_rearm) and cycle_rearm >= 0.0):
            raise ParameterError(f"cycle_rearm must be finite and >= 0 (the rise of the cycle cost above the "
                                 f"frozen cost, as a fraction, that re-arms ES; 0 = never), got {cycle_rearm!r}")
        if update == "cycle":
            if cycle_samples < 2:
                raise ParameterError(f'es_update = "cycle" needs cycle_samples >= 2 (samples per cycle of the '
                                     f'task; a "cycles" trajectory sets it), got {cycle_samples!r}')
            if fade_end != 0.0:
                raise ParameterError('es_update = "cycle" has no dither fade (it freezes by cycle_target): '
                                     'set fade_end = 0')
        if not 0.0 <= h < 1.0:
            raise ParameterError(f"h must satisfy 0 <= h < 1 (high-pass (z-1)/(z+h)), got {h!r}")
        if not 0.0 < omega < math.pi:
            raise ParameterError(f"omega must be in (0, pi) rad/sample, got {omega!r}")
        if alpha < 0.0:
            raise ParameterError(f"alpha (dither amplitude) must be >= 0, got {alpha!r}")
        if gamma < 0.0:
            raise ParameterError(f"gamma (adaptation gain) must be >= 0, got {gamma!r}")
        if not (np.isfinite(lmin).all() and np.isfinite(lmax).all()):
            raise ParameterError("lambda_min and lambda_max must be finite")
        if (lmin <= alpha).any():
            raise ParameterError(
                f"lambda_min must be > alpha = {alpha} so that lambda_d stays > 0, got {lmin.tolist()}")
        if (lmax <= lmin).any():
            raise ParameterError(f"lambda_max must be > lambda_min, got {lmax.tolist()} <= {lmin.tolist()}")
        if enabled and ((lam0 < lmin).any() or (lam0 > lmax).any()):
            raise ParameterError(
                f"lambda_d_ini {lam0.tolist()} must lie in [lambda_min, lambda_max] = "
                f"[{lmin.tolist()}, {lmax.tolist()}]")
        self.m = m
        self.fade_start = float(fade_start)
        self.fade_end = float(fade_end)
        self.dt = float(dt)
        self.h = float(h)
        self.omega = float(omega)
        self.alpha = float(alpha)
        self.gamma = float(gamma)
        self.enabled = bool(enabled)
        self.lambda_min = lmin
        self.lambda_max = lmax
        self.lambda_ini = lam0
        self.update_mode = update
        self.cycle_samples = int(cycle_samples)
        self.cycle_offset = int(cycle_offset)
        self.cycle_target = float(cycle_target)
        self.cycle_settle = float(cycle_settle)
        self.cycle_rearm = float(cycle_rearm)
        self.cycle = np.zeros((3, m))
        self.E = np.zeros((7, m))
        E = self.E
        (self.J, self.eta, self.lambda_d, self.lambda_hat, self.zeta, self.J_prev, self._tmp) = E
        self.outputs = E[0:4]
        self._m_h = np.full(m, -self.h)
        self._m_1h = np.full(m, -(1.0 + self.h))
        self._coef = np.zeros(m)
        self.reset()

    def dither(self, k) -> float:
        """Dither amplitude at step ``k``, 1/s: ``alpha``, or ``alpha w(k dt)`` with a fade."""
        if self.fade_end == 0.0:
            return self.alpha
        t = k * self.dt
        if t <= self.fade_start:
            w = 1.0
        elif t >= self.fade_end:
            w = 0.0
        else:
            w = (self.fade_end - t) / (self.fade_end - self.fade_start)
        return self.alpha * w

    def reset(self) -> None:
        """``zeta(-1) = J(-1) = 0``, ``lambda_hat(0) = lambda_ini``, ``lambda_d(0) = lambda_hat(0) + alpha``."""
        self.E[...] = 0.0
        self.cycle[...] = 0.0
        self.lambda_hat[...] = self.lambda_ini
        self.lambda_d[...] = self.lambda_ini + (self.initial_dither() if self.enabled else 0.0)

    def initial_dither(self) -> float:
        """``lambda_d(0) - lambda_hat(0)``, 1/s: ``alpha`` (26), or the cycle dither of step 0."""
        if self.update_mode == "cycle":
            return -self.alpha if self.cycle_offset == 0 else 0.0
        return self.alpha

    def get_state(self) -> EsState:
        return EsState(self.zeta.copy(), self.J_prev.copy(), self.lambda_hat.copy(),
                       self.lambda_d.copy(), self.cycle.copy())

    def set_state(self, s: EsState) -> None:
        self.zeta[...] = s.zeta
        self.J_prev[...] = s.J_prev
        self.lambda_hat[...] = s.lambda_hat
        self.lambda_d[...] = s.lambda_d
        self.cycle[...] = 0.0 if s.cycle is None else s.cycle

    def filter(self) -> None:
        """(24) and the high-pass output ``eta(k)`` from ``self.J`` (= ``J(k)``, set by the caller)."""
        z = self.zeta
        np.multiply(z, self._m_h, out=z)
        np.add(z, self.J_prev, out=z)                          # (24) zeta(k)
        np.multiply(z, self._m_1h, out=self.eta)
        np.add(self.eta, self.J, out=self.eta)                 # eta(k) = J(k) - (1+h) zeta(k)
        self.J_prev[...] = self.J

    def adapt(self, k: int) -> None:
        """(25)-(26): ``lambda_hat(k+1)``, ``lambda_d(k+1)`` from ``eta(k)``; no-op when disabled."""
        if self.enabled:
            if self.update_mode == "cycle":
                self.adapt_cycle(k, self.J, self.lambda_hat, self.lambda_d, self.cycle)
            else:
                self.adapt_rows(k, self.eta, self.lambda_hat, self.lambda_d)

    def adapt_cycle(self, k: int, J, lambda_hat, lambda_d, cycle) -> None:
        """``update = "cycle"`` at step ``k`` from the cost ``J(k)`` (shape (m,)), in place on
        ``lambda_hat``, ``lambda_d`` (``lambda_d(k)`` in, ``lambda_d(k+1)`` out) and ``cycle``
        (shape (3, m)); the one implementation of the law (the C core mirrors it)."""
        M, k0 = self.cycle_samples, self.cycle_offset
        i = k - k0
        if i >= 0:
            csum = cycle[CYC_SUM]
            np.add(csum, J, out=csum)
            if (i + 1) % M == 0:                               # the last sample of cycle c
                even = (i // M) % 2 == 0
                target, settle, rearm = self.cycle_target, self.cycle_settle, self.cycle_rearm
                for ch in range(self.m):
                    C = float(csum[ch]) / M                    # C_c, the cycle's mean cost
                    csum[ch] = 0.0
                    if cycle[CYC_FROZEN, ch] != 0.0:
                        if rearm > 0.0 and C > (1.0 + rearm) * float(cycle[CYC_MINUS, ch]):
                            cycle[CYC_FROZEN, ch] = 0.0        # re-arm: the arm changed
                            if even:
                                cycle[CYC_MINUS, ch] = C
                        continue
                    if target > 0.0 and C < target:            # freeze at this cycle's gain
                        cycle[CYC_FROZEN, ch] = 1.0
                        cycle[CYC_MINUS, ch] = C
                        lh = float(lambda_d[ch])
                    elif even:
                        cycle[CYC_MINUS, ch] = C
                        continue
                    else:                                      # a pair: C_- at -alpha, C_+ = C at +alpha
                        minus = float(cycle[CYC_MINUS, ch])
                        den = C + minus
                        r = (C - minus) / den if den > 0.0 else 0.0
                        lh = float(lambda_hat[ch]) - self.gamma * r
                        if settle > 0.0 and abs(r) < settle:   # settled: freeze after this step
                            cycle[CYC_FROZEN, ch] = 1.0
                            cycle[CYC_MINUS, ch] = 0.5 * den
                    lambda_hat[ch] = min(max(lh, float(self.lambda_min[ch])), float(self.lambda_max[ch]))
        i1 = i + 1
        if i1 < 0:
            d = 0.0
        else:
            d = -self.alpha if (i1 // M) % 2 == 0 else self.alpha
        for ch in range(self.m):
            lambda_d[ch] = float(lambda_hat[ch]) + (0.0 if cycle[CYC_FROZEN, ch] != 0.0 else d)

    def adapt_rows(self, k: int, eta, lambda_hat, lambda_d) -> None:
        """(25)-(26) in place on the given arrays (shape (m,)); the one implementation of the law."""
        tmp = self._tmp
        c = self._coef
        c.fill(-self.gamma * self.dither(k) * math.cos(self.omega * k))
        np.multiply(eta, c, out=tmp)
        np.add(lambda_hat, tmp, out=lambda_hat)                # (25), descending
        np.maximum(lambda_hat, self.lambda_min, out=lambda_hat)    # projection P
        np.minimum(lambda_hat, self.lambda_max, out=lambda_hat)
        c.fill(self.dither(k + 1) * math.cos(self.omega * (k + 1)))
        np.add(lambda_hat, c, out=lambda_d)                    # (26)

    def update(self, k: int, J) -> None:
        """One full ES step from the cost ``J(k)`` (array (m,) or scalar)."""
        self.J[...] = J
        self.filter()
        self.adapt(k)
