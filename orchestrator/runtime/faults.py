"""Timed fault injection: a scenario's ``[[faults]]``, applied at the plant participant.

Each fault is one table of the scenario's ``[[faults]]`` list::

    [[faults]]
    signal  = "q"        # "q" (rad) | "qd" (rad/s): sensor, what the controller receives
                         # "tau" (N m): actuator, what the plant applies
    joint   = 2          # 1-based joint index, or "all"
    kind    = "bias"     # see below
    value   = 0.01       # in the signal's unit (scale: dimensionless; dropout: a probability)
    t_start = 2.0        # s
    t_end   = 3.0        # s (default: to the end of the run)
    seed    = 7          # noise and dropout only (default: the fault's position in the list)

Kinds, for the selected joints ``x`` of the signal at step ``k``
(``t_start <= t_k < t_end``, ``t_k = k dt``):

==========  ===============================================================
bias        ``x + value``
scale       ``x * value``
override    ``value``
stuck       the value ``x`` had at the first active step, held (``value`` unused)
noise       ``x + value * n``, ``n ~ N(0, 1)`` per joint and step (seeded)
dropout     with probability ``value`` per step the new value is lost and the
            last delivered one is held (``value = 1``: held throughout)
==========  ===============================================================

A sensor fault changes sample ``k`` (the plant's ``q``/``qd`` at ``t_k``); an
actuator fault changes the torque the plant applies over ``[t_k, t_{k+1}]``
(after the actuation delay, before the plant's torque limit, which
``tau_applied`` reports). Faults on one signal apply in list order.

:class:`FaultyPlant` is a :class:`plant.base.Plant` wrapping the scenario's plant,
so the plant participant applies the faults whether it runs in this process or
in its own: distributed and in-process runs stay bit-identical (the generators
are seeded and drawn once per active step, in order).
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass

import numpy as np

from smcspo.common.errors import ScenarioError
from smcspo.plant.base import Plant, PlantSample

SIGNALS = ("q", "qd", "tau")
KINDS = ("bias", "scale", "override", "stuck", "noise", "dropout")
KEYS = ("signal", "joint", "kind", "value", "t_start", "t_end", "seed")
UNITS = {"q": "rad", "qd": "rad/s", "tau": "N m"}


@dataclass(frozen=True)
class Fault:
    """One validated fault (see the module docstring).

    ``joints`` are 0-based indices; ``t_end`` is ``inf`` for "to the end".
    """

    signal: str
    joints: tuple[int, ...]
    kind: str
    value: float
    t_start: float
    t_end: float
    seed: int
    joint_label: str        # "2" or "all", as written

    @property
    def name(self) -> str:
        """A stable label: ``<signal>_<kind>_j<joint>``."""
        return f"{self.signal}_{self.kind}_j{self.joint_label}"

    def first_step(self, dt: float) -> int:
        """The first step ``k`` with ``t_k >= t_start``."""
        return int(math.ceil(self.t_start / dt - 1e-9))

    def end_step(self, dt: float, n_steps: int) -> int:
        """One past the last active step (``t_k < t_end``), at most ``n_steps``."""
        if math.isinf(self.t_end):
            return n_steps
        return min(n_steps, int(math.ceil(self.t_end / dt - 1e-9)))

    def active(self, k: int, dt: float) -> bool:
        """Whether step ``k`` is in ``[first_step, end_step)``."""
        return self.first_step(dt) <= k < self.end_step(dt, k + 1)

    def as_dict(self) -> dict:
        d = {"signal": self.signal, "joint": self.joint_label, "kind": self.kind, "value": self.value,
             "t_start": self.t_start, "t_end": None if math.isinf(self.t_end) else self.t_end}
        if self.kind in ("noise", "dropout"):
            d["seed"] = self.seed
        return d


def parse_faults(raw, n_joints: int, where: str) -> tuple[Fault, ...]:
    """Validate a scenario's ``faults`` list; raise ScenarioError naming ``faults[i].key``."""
    if raw is None:
        return ()
    if not isinstance(raw, list):
        raise ScenarioError(f"{where}: faults: must be a list of tables ([[faults]] entries), got {raw!r}")
    out = []
    for i, entry in enumerate(raw):
        at = f"{where}: faults[{i}]"
        if not isinstance(entry, dict):
            raise ScenarioError(f"{at}: must be a table {{ signal = ..., joint = ..., kind = ..., ... }}, "
                                f"got {entry!r}")
        for key in entry:
            if key not in KEYS:
                hint = difflib.get_close_matches(key, KEYS, n=1)
                raise ScenarioError(f"{at}: unknown key {key!r}" + (f"; did you mean {hint[0]!r}?" if hint
                                                                    else f"; allowed: {', '.join(KEYS)}"))

        def choice(key, choices):
            if key not in entry:
                raise ScenarioError(f"{at}.{key}: is required (one of {list(choices)})")
            v = entry[key]
            if v not in choices:
                hint = difflib.get_close_matches(str(v), choices, n=1)
                raise ScenarioError(f"{at}.{key}: must be one of {list(choices)}, got {v!r}"
                                    + (f"; did you mean {hint[0]!r}?" if hint else ""))
            return v

        def number(key, default=None):
            v = entry.get(key, default)
            if v is None:
                raise ScenarioError(f"{at}.{key}: is required (a number)")
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ScenarioError(f"{at}.{key}: must be a finite number, got {v!r}")
            return float(v)

        signal = choice("signal", SIGNALS)
        kind = choice("kind", KINDS)
        if "joint" not in entry:
            raise ScenarioError(f'{at}.joint: is required (1..{n_joints} or "all")')
        joint = entry["joint"]
        if joint == "all":
            joints, label = tuple(range(n_joints)), "all"
        elif isinstance(joint, int) and not isinstance(joint, bool) and 1 <= joint <= n_joints:
            joints, label = (joint - 1,), str(joint)
        else:
            raise ScenarioError(f'{at}.joint: must be a 1-based joint index 1..{n_joints} or "all", got {joint!r}')
        value = number("value", 0.0 if kind == "stuck" else None)
        if kind == "noise" and value < 0:
            raise ScenarioError(f"{at}.value: a noise standard deviation ({UNITS[signal]}) must be >= 0, got {value}")
        if kind == "dropout" and not 0.0 < value <= 1.0:
            raise ScenarioError(f"{at}.value: a dropout probability must be in (0, 1], got {value}")
        t_start = number("t_start")
        if t_start < 0:
            raise ScenarioError(f"{at}.t_start: must be >= 0 s, got {t_start}")
        t_end = number("t_end") if "t_end" in entry else math.inf
        if t_end <= t_start:
            raise ScenarioError(f"{at}.t_end: must be > t_start = {t_start} s, got {t_end}")
        seed = entry.get("seed", i)
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ScenarioError(f"{at}.seed: must be an integer >= 0, got {seed!r}")
        out.append(Fault(signal, joints, kind, value, t_start, t_end, int(seed), label))
    return tuple(out)


def fault_summary(faults, dt: float, n_steps: int) -> list[dict]:
    """The ``faults`` entry of a run summary: each fault with the steps it was active
    (``first_step``, ``last_step``, ``steps``; ``steps = 0`` if it never started)."""
    out = []
    for f in faults:
        k0, k1 = f.first_step(dt), f.end_step(dt, n_steps)
        d = f.as_dict()
        d.update(name=f.name, first_step=k0 if k1 > k0 else None, last_step=k1 - 1 if k1 > k0 else None,
                 steps=max(0, k1 - k0))
        out.append(d)
    return out


class _Active:
    """The state of one fault while it runs: its generator and held values."""

    def __init__(self, fault: Fault):
        self.f = fault
        self.idx = np.asarray(fault.joints, dtype=np.intp)
        self.k0 = None          # first and one-past-last active step, for the plant's dt (set by bind)
        self.k1 = None
        self.rng = np.random.default_rng(fault.seed)
        self.held: np.ndarray | None = None    # stuck: the value at the first active step
        self.last: np.ndarray | None = None    # dropout: the last value delivered

    def apply(self, x: np.ndarray, k: int, dt: float) -> np.ndarray:
        f = self.f
        if self.k0 is None:
            self.k0 = f.first_step(dt)
            self.k1 = math.inf if math.isinf(f.t_end) else f.end_step(dt, 2 ** 62)
        if not self.k0 <= k < self.k1:
            if f.kind == "dropout":
                self.last = x[self.idx].copy()
            return x
        x = x.copy()
        sel = x[self.idx]
        if f.kind == "bias":
            sel = sel + f.value
        elif f.kind == "scale":
            sel = sel * f.value
        elif f.kind == "override":
            sel = np.full(sel.shape, f.value)
        elif f.kind == "stuck":
            if self.held is None:
                self.held = sel.copy()
            sel = self.held
        elif f.kind == "noise":
            sel = sel + f.value * self.rng.standard_normal(sel.size)
        else:  # dropout
            lost = self.rng.random() < f.value
            if lost and self.last is not None:
                sel = self.last
            self.last = sel.copy()
        x[self.idx] = sel
        return x


class FaultyPlant(Plant):
    """``inner`` with the timed ``faults`` applied to what crosses its interface.

    Sensor faults (``q``, ``qd``) change the samples ``reset``/``step`` return;
    actuator faults (``tau``) change the torque given to ``inner.step``. The
    generators and held values restart at every :meth:`reset`.
    """

    def __init__(self, inner: Plant, faults):
        self.inner = inner
        self.joints = inner.joints
        self.dt = inner.dt
        self.faults = tuple(faults)
        self._k = 0
        self._restart()

    def __getattr__(self, name):
        if name == "inner":
            raise AttributeError(name)
        return getattr(self.inner, name)

    def _restart(self) -> None:
        self._q = [_Active(f) for f in self.faults if f.signal == "q"]
        self._qd = [_Active(f) for f in self.faults if f.signal == "qd"]
        self._tau = [_Active(f) for f in self.faults if f.signal == "tau"]

    def _sample(self, s: PlantSample, k: int) -> PlantSample:
        if not self._q and not self._qd:
            return s
        q, qd = s.q, s.qd
        for a in self._q:
            q = a.apply(q, k, self.dt)
        for a in self._qd:
            qd = a.apply(qd, k, self.dt)
        return PlantSample(t=s.t, q=q, qd=qd, tau_applied=s.tau_applied)

    def reset(self, q0, qd0=None) -> PlantSample:
        self._restart()
        self._k = 0
        return self._sample(self.inner.reset(q0, qd0), 0)

    def step(self, tau) -> PlantSample:
        k = self._k
        if self._tau:
            tau = self.check_torque(tau)
            for a in self._tau:
                tau = a.apply(tau, k, self.dt)
        s = self.inner.step(tau)
        self._k = k + 1
        return self._sample(s, k + 1)

    def close(self) -> None:
        self.inner.close()
