"""ES cost functions (46)-(47) and Table II's variants (docs/conventions.md).

The cost signal of item 8 is ``g = w1 ehat_dot + w2 ehat + w3 xtilde2``
(scaled by ``180/pi`` when ``cost_unit = "deg"``). From ``g`` over a window of
``N`` samples ``[t_{k-N}, t_k]`` (``N = 1``: the paper's one sampling
interval), with the trapezoid rule and divided by the window length ``N dt``
(samples before ``k = 0`` count as ``g = 0``):

======  ===========================  ======================================
name    Table II                     ``J(k)``
======  ===========================  ======================================
es      error square (46)            ``g(k)^2``
ie      integrated error             ``1/(N dt) int |g| dt``
ise     integrated squared error     ``1/(N dt) int g^2 dt``
tise    time-weighted ISE (47)       ``1/(N dt) int t g^2 dt`` (t since run start)
======  ===========================  ======================================
"""

from __future__ import annotations

import math

import numpy as np

from smcspo.common.errors import ParameterError

COST_NAMES = ("es", "ie", "ise", "tise")
DEFAULT_WEIGHTS = (0.1, 0.8, 0.1)


def unit_scale(cost_unit: str) -> float:
    """``1`` for ``"rad"``, ``180/pi`` for ``"deg"`` (scales ``g`` before squaring)."""
    if cost_unit == "rad":
        return 1.0
    if cost_unit == "deg":
        return 180.0 / math.pi
    raise ParameterError(f"cost_unit must be 'rad' or 'deg', got {cost_unit!r}")


def cost_signal(ehat_dot, ehat, xtilde2, weights=DEFAULT_WEIGHTS, scale=1.0, out=None):
    """Item 8: ``g = scale (w1 ehat_dot + w2 ehat + w3 xtilde2)``, elementwise."""
    w1, w2, w3 = weights
    w1, w2, w3 = w1 * scale, w2 * scale, w3 * scale
    if out is None:
        out = np.empty(np.shape(ehat))
    np.multiply(ehat_dot, w1, out=out)
    tmp = np.multiply(ehat, w2)
    np.add(out, tmp, out=out)
    np.multiply(xtilde2, w3, out=tmp)
    np.add(out, tmp, out=out)
    return out


class WindowedCost:
    """``J(k)`` of one of Table II's costs from ``g(k)``, vectorised over ``n`` joints.

    Parameters
    ----------
    name : {"es", "ie", "ise", "tise"}
    n : int
        Number of channels.
    window_samples : int
        ``N >= 1``; ignored by ``"es"``.

    State is the last ``N + 1`` integrand values (a ring buffer); call
    :meth:`update` once per step with ``g(k)`` and ``t_k``.
    """

    def __init__(self, name: str, n: int, window_samples: int = 1) -> None:
        if name not in COST_NAMES:
            raise ParameterError(f"cost must be one of {COST_NAMES}, got {name!r}")
        if isinstance(window_samples, bool) or not isinstance(window_samples, (int, np.integer)) \
                or window_samples < 1:
            raise ParameterError(f"window_samples must be an integer >= 1, got {window_samples!r}")
        self.name = name
        self.n = n
        self.N = int(window_samples)
        self.ring = np.zeros((self.N + 1, n))
        self.pos = 0
        self._half = np.full(n, 0.5)
        self._t = np.zeros(n)
        # ring rows of the window's interior f(k-N+1) ... f(k-1), oldest first, for each position of f(k)
        self._inner = [np.array([(r + i) % (self.N + 1) for i in range(2, self.N + 1)], dtype=np.intp)
                       for r in range(self.N + 1)]

    def reset(self) -> None:
        self.ring[...] = 0.0
        self.pos = 0

    def get_state(self):
        return (self.ring.copy(), self.pos)

    def set_state(self, state) -> None:
        ring, pos = state
        self.ring[...] = ring
        self.pos = int(pos)

    def update(self, g, t: float, out) -> None:
        """Write ``J(k)`` into ``out`` (shape (n,)) from ``g(k)`` (shape (n,)) at time ``t_k`` (s)."""
        name = self.name
        if name == "es":
            np.multiply(g, g, out=out)
            return
        pos = self.pos
        slot = self.ring[pos]
        if name == "ie":
            np.abs(g, out=slot)
        elif name == "ise":
            np.multiply(g, g, out=slot)
        else:  # tise (47)
            tt = self._t
            tt.fill(t)
            np.multiply(g, tt, out=slot)
            np.multiply(slot, g, out=slot)
        N = self.N
        if N == 1:
            np.add(self.ring[0], self.ring[1], out=out)
            np.multiply(out, self._half, out=out)
        else:
            # The trapezoid mean over [t_{k-N}, t_k] in the C kernel's order (smcspo_core.c), so the two
            # agree bit for bit: the interior f(k-N+1) + ... + f(k-1) summed oldest first from 0.0, plus
            # half the two ends f(k-N) + f(k), divided by N.
            # (np.add.accumulate is sequential by definition; np.add.reduce sums one joint's window pairwise.)
            ring = self.ring
            acc = np.add.accumulate(ring[self._inner[pos]], axis=0)[-1]
            np.add(ring[(pos + 1) % (N + 1)], slot, out=out)
            np.multiply(out, self._half, out=out)
            np.add(acc, out, out=out)
            np.divide(out, float(N), out=out)
        self.pos = pos + 1 if pos < N else 0
