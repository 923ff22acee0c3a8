"""The adaptive controller's configuration: :class:`ControllerConfig` (the SMCSPO gains and
boundary layers, extremum seeking, the cost, the start-up schedule and the kernel), every field
checked when it is made, and the per-joint broadcasting of its values.

Each field's rule is data, in :data:`RULES` (its kind, unit, bounds, allowed words), checked by one
function, :func:`check_field`; the scenario layer reads the same table for the ``[controller]`` keys
(their JSON Schema, docs/scenarios.md). The rules between fields are written by hand in
:meth:`ControllerConfig.__post_init__` and :class:`controller.es.ExtremumSeeker` (listed in
:class:`ControllerConfig`'s docstring). The seeker, which may be made without a configuration, checks
its own settings again (h, omega, alpha, gamma, the cycle settings); a test keeps its checks refusing
what :data:`RULES` refuses.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from dataclasses import dataclass
from typing import Any, Mapping, NamedTuple

import numpy as np

from smcspo.common.errors import ParameterError
from smcspo.controller.costs import COST_NAMES, DEFAULT_WEIGHTS
from smcspo.controller.es import ES_UPDATES, ExtremumSeeker, omega_rad_per_sample

#: Values of ``ControllerConfig.kernel``.
KERNELS = ("auto", "native", "modular", "fused")

#: Fields given per joint (a scalar is broadcast to every joint).
PER_JOINT_FIELDS = ("J", "B", "eps_o", "eps_c", "tau_max", "lambda_d_ini", "lambda_min", "lambda_max")


def _per_joint(name: str, value, n: int) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"{name} must be a number or a list of {n} numbers, got {value!r}") from exc
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise ParameterError(f"{name} must be a scalar or have shape ({n},) (one value per joint), "
                             f"got shape {arr.shape}")
    if np.isnan(arr).any():
        raise ParameterError(f"{name} must not be NaN, got {arr.tolist()}")
    return arr


def _finite_scalar(name: str, value) -> float:
    if isinstance(value, bool):
        raise ParameterError(f"{name} must be a number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"{name} must be a number, got {value!r}") from exc
    if not math.isfinite(v):
        raise ParameterError(f"{name} must be finite, got {value!r}")
    return v


class Rule(NamedTuple):
    """The rule of one field of :class:`ControllerConfig`, as data.

    - ``kind``: ``"per_joint"`` (a number for every joint or one per joint: ``n`` floats),
      ``"number"`` (a finite float), ``"integer"``, ``"boolean"``, ``"enum"`` (one of ``words``),
      ``"vector3"`` (three finite numbers), ``"sum_or_joint"`` (the word of ``words`` or an integer,
      a joint index: below the joint count);
    - ``gt``, ``ge``, ``lt``, ``le``: the value ``>``, ``>=``, ``<``, ``<=`` that bound (each number
      of a per-joint value keeps them);
    - ``finite``: False lets a per-joint value be ``inf`` (``tau_max``: no limit);
    - ``unit``, and ``says``: what a refusal adds in parentheses (default: the unit).
    """

    kind: str
    unit: str = ""
    gt: float | None = None
    ge: float | None = None
    lt: float | None = None
    le: float | None = None
    words: tuple = ()
    finite: bool = True
    says: str = ""


#: Field of :class:`ControllerConfig` -> its :class:`Rule`, in the dataclass's order
#: (``n_joints``: when given; None takes the joint count from the per-joint fields).
RULES: dict[str, Rule] = {
    "J": Rule("per_joint", "kg m^2", gt=0),
    "B": Rule("per_joint", "N m s/rad"),
    "eps_o": Rule("per_joint", "rad", gt=0),
    "eps_c": Rule("per_joint", "rad/s", gt=0),
    "tau_max": Rule("per_joint", "N m", gt=0, finite=False, says="N m; inf = no limit"),
    "lambda_d_ini": Rule("per_joint", "1/s", gt=0),
    "es_enabled": Rule("boolean"),
    "es_mode": Rule("enum", words=("per_joint", "shared")),
    "shared_cost": Rule("sum_or_joint", ge=0, words=("sum",)),
    "h": Rule("number", "-", ge=0, lt=1, says="high-pass (z-1)/(z+h)"),
    "omega": Rule("number", "omega_unit", gt=0, says='rad/sample, or Hz with omega_unit = "hz"'),
    "omega_unit": Rule("enum", words=("rad_per_sample", "hz")),
    "alpha": Rule("number", "1/s", ge=0, says="1/s, the dither amplitude"),
    "gamma": Rule("number", "1/(s^2 [J])", ge=0, says="the adaptation gain"),
    "lambda_min": Rule("per_joint", "1/s"),
    "lambda_max": Rule("per_joint", "1/s"),
    "cost": Rule("enum", words=COST_NAMES),
    "weights": Rule("vector3", "-", says="w1, w2, w3"),
    "window_samples": Rule("integer", "samples", ge=1),
    "cost_unit": Rule("enum", words=("rad", "deg")),
    "lambda_start": Rule("number", "1/s", ge=0, says="1/s; 0 = no start-up schedule"),
    "t_start": Rule("number", "s", gt=0, says="s, the length of the start-up schedule"),
    "fade_start": Rule("number", "s"),
    "fade_end": Rule("number", "s", ge=0, says="s; 0 = no fade"),
    "es_update": Rule("enum", words=ES_UPDATES),
    "cycle_samples": Rule("integer", "samples", ge=0),
    "cycle_offset": Rule("integer", "samples", ge=0),
    "cycle_target": Rule("number", "cost units", ge=0, says="cost units; 0 = no freeze"),
    "cycle_settle": Rule("number", "", ge=0, lt=1,
                         says="the pair's |C_+ - C_-|/(C_+ + C_-) below which ES freezes; 0 = never"),
    "cycle_rearm": Rule("number", "", ge=0, says="the rise of the cycle cost above the frozen cost, as a "
                                                 "fraction, that re-arms ES; 0 = never"),
    "dt": Rule("number", "s", gt=0),
    "n_joints": Rule("integer", ge=1),
    "kernel": Rule("enum", words=KERNELS),
}


def bounds_text(rule) -> str:
    """The bounds of a rule in words: ``> 0``, ``>= 1``, ``in [0, 1)``; ``""``: none (also for a
    :class:`orchestrator.runtime.scenario_keys.Key`, which has the same four bounds)."""
    low = ("[", rule.ge) if rule.ge is not None else ("(", rule.gt) if rule.gt is not None else None
    high = (rule.le, "]") if rule.le is not None else (rule.lt, ")") if rule.lt is not None else None
    if low and high:
        return f"in {low[0]}{low[1]}, {high[0]}{high[1]}"
    return " and ".join(f"{op} {getattr(rule, f)}" for f, op in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<="))
                        if getattr(rule, f) is not None)


def keeps(rule, x) -> bool:
    """A number ``x`` keeps the bounds of ``rule`` (a :class:`Rule` or a scenario key)."""
    return ((rule.gt is None or x > rule.gt) and (rule.ge is None or x >= rule.ge)
            and (rule.lt is None or x < rule.lt) and (rule.le is None or x <= rule.le))


def _paren(rule: Rule) -> str:
    words = rule.says or (rule.unit if rule.unit not in ("", "-") else "")
    return f" ({words})" if words else ""


def _words(words) -> str:
    return " or ".join(map(repr, words)) if len(words) <= 2 else f"one of {tuple(words)}"


def _check_per_joint(name: str, rule: Rule, value, n: int) -> np.ndarray:
    arr = _per_joint(name, value, n)
    if (rule.finite and not np.isfinite(arr).all()) or not all(keeps(rule, x) for x in arr):
        must = " and ".join(w for w in ("finite" if rule.finite else "", bounds_text(rule)) if w)
        raise ParameterError(f"{name} must be {must} for every joint{_paren(rule)}, got {arr.tolist()}")
    return arr


def _check_number(name: str, rule: Rule, value, n: int) -> float:
    v = _finite_scalar(name, value)
    if not keeps(rule, v):
        raise ParameterError(f"{name} must be {bounds_text(rule)}{_paren(rule)}, got {v!r}")
    return v


def _is_integer(value) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


def _check_integer(name: str, rule: Rule, value, n: int) -> int:
    if not (_is_integer(value) and keeps(rule, value)):
        raise ParameterError(f"{name} must be an integer {bounds_text(rule)}{_paren(rule)}, got {value!r}")
    return int(value)


def _check_boolean(name: str, rule: Rule, value, n: int) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise ParameterError(f"{name} must be true or false, got {value!r}")
    return bool(value)


def _check_enum(name: str, rule: Rule, value, n: int) -> str:
    if isinstance(value, str) and value in rule.words:
        return value
    hint = difflib.get_close_matches(value, rule.words, n=1) if isinstance(value, str) else []
    raise ParameterError(f"{name} must be {_words(rule.words)}, got {value!r}"
                         + (f"; did you mean {hint[0]!r}?" if hint else ""))


def _check_vector3(name: str, rule: Rule, value, n: int) -> tuple:
    try:
        v = tuple(float(x) for x in value)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"{name} must be three numbers{_paren(rule)}, got {value!r}") from exc
    if len(v) != 3 or not all(math.isfinite(x) for x in v):
        raise ParameterError(f"{name} must be three finite numbers{_paren(rule)}, got {value!r}")
    return v


def _check_sum_or_joint(name: str, rule: Rule, value, n: int):
    if isinstance(value, str) and value in rule.words:
        return value
    if not (_is_integer(value) and keeps(rule, value) and value < n):
        raise ParameterError(f"{name} must be {_words(rule.words)} or a joint index in 0..{n - 1}, got {value!r}")
    return int(value)


_CHECKS = {"per_joint": _check_per_joint, "number": _check_number, "integer": _check_integer,
           "boolean": _check_boolean, "enum": _check_enum, "vector3": _check_vector3,
           "sum_or_joint": _check_sum_or_joint}


def check_field(name: str, value, n: int):
    """``value`` of the field ``name`` checked against its rule in :data:`RULES` and returned
    normalized (a per-joint value as an array of ``n`` floats, a number a float, an integer an int,
    the three weights a tuple); a :class:`~common.errors.ParameterError` names the field, the rule
    and the value."""
    rule = RULES[name]
    return _CHECKS[rule.kind](name, rule, value, n)


@dataclass
class ControllerConfig:
    """Parameters of :class:`AdaptiveController`; validated on construction.

    Per-joint fields (``J, B, eps_o, eps_c, tau_max, lambda_d_ini, lambda_min,
    lambda_max``) accept a scalar (broadcast to all joints) or ``n`` values; after
    construction they are float arrays of shape ``(n,)``. ``n`` is ``n_joints``
    if given, else the length of the first per-joint field given as a
    sequence, else 1.

    Each field keeps its rule of :data:`RULES` (checked by :func:`check_field`, the bounds also
    stated below); the joint count ``n`` bounds what it checks: a per-joint list has ``n`` values,
    ``shared_cost`` is a joint index below ``n``. The rules between fields are written by hand:

    - ``es_mode = "shared"``: ``lambda_d_ini``, ``lambda_min``, ``lambda_max`` the same for every joint;
    - checked by :class:`controller.es.ExtremumSeeker` (:meth:`seeker`): ``lambda_min > alpha``,
      ``lambda_max > lambda_min``, ``lambda_d_ini`` in ``[lambda_min, lambda_max]`` with ES on,
      ``omega < pi`` rad/sample (in Hz: ``2 pi omega dt < pi``), the dither fade
      ``0 <= fade_start < fade_end`` unless ``fade_end = 0``, and ``es_update = "cycle"`` needing
      ``cycle_samples >= 2`` and no fade.

    Attributes
    ----------
    J : decoupled inertia per joint, kg m^2 (> 0). Required.
    B : decoupled damping per joint, N m s/rad (finite). Default 0.
    eps_o : observer boundary layer, rad (> 0). Default 0.1.
    eps_c : sliding-surface boundary layer, rad/s (> 0). Default 0.1.
    tau_max : torque limit, N m (> 0; ``inf`` = none). Default inf.
    lambda_d_ini : initial gain ``lambda_hat(0)``, 1/s (> 0). Default 10 (paper).
    es_enabled : run extremum seeking. Default True.
    es_mode : ``"per_joint"`` (each joint its own gain and cost) or ``"shared"``
        (one gain; cost summed over joints or taken from one joint).
    shared_cost : ``"sum"`` or a joint index (0-based), used when ``es_mode = "shared"``.
    h, omega, alpha, gamma : ES settings (24)-(26); Table I defaults 0.5, 0.4, 0.5, 500.
    omega_unit : ``"rad_per_sample"`` (default) or ``"hz"`` (``omega = 2 pi f dt``).
    lambda_min, lambda_max : projection interval of ``lambda_hat``, 1/s
        (``alpha < lambda_min < lambda_max``). Defaults 1, 200.
    cost : ``"es" | "ie" | "ise" | "tise"`` (Table II). Default ``"tise"`` (47).
    weights : ``(w1, w2, w3)`` of (46). Default ``(0.1, 0.8, 0.1)``.
    window_samples : cost window ``N`` in samples (>= 1). Default 1.
    cost_unit : ``"rad"`` (default) or ``"deg"``.
    lambda_start : start-up gain, 1/s (>= 0; 0 = off, the paper's start). Default 0.
        The gain in force is ``max(lambda_d, lambda_start (1 - t/t_start))`` until
        ``t_start``, with the perturbation estimate kept continuous across the gain
        changes (:func:`controller.smcspo.startup_transfer`).
    t_start : length of the start-up schedule, s (> 0). Default 1.
    fade_start, fade_end : dither fade, s (``fade_end = 0``: none, the paper). With
        ``0 <= fade_start < fade_end`` the dither amplitude falls linearly from ``alpha``
        at ``fade_start`` to 0 at ``fade_end``; (25) being proportional to it, ES then
        stops and ``lambda_d = lambda_hat`` stays where ES left it
        (:meth:`controller.es.ExtremumSeeker.dither`).
    es_update : ``"sample"`` (default: the paper's (24)-(26) every step) or ``"cycle"`` (one ES
        step per pair of cycles of a periodic task, :class:`controller.es.ExtremumSeeker`;
        docs/controller.md, "ES over cycles"; ``gamma`` is then in 1/s, the largest step).
    cycle_samples : samples per cycle of the task, with ``es_update = "cycle"`` (>= 2; a
        scenario with a ``"cycles"`` trajectory sets it from the trajectory). Default 0.
    cycle_offset : first sample of cycle 0 (>= 0; the start-up hold). Default 0.
    cycle_target : ``es_update = "cycle"``: ES freezes once a cycle's mean cost is below it
        (cost units; 0 = never, default).
    cycle_settle : ``es_update = "cycle"``: ES freezes once a pair of cycles' normalised cost
        difference ``|C_+ - C_-|/(C_+ + C_-)`` is below it (in [0, 1); 0 = never, default).
    cycle_rearm : ``es_update = "cycle"``: a frozen ES re-arms once a cycle's mean cost rises above
        ``(1 + cycle_rearm)`` times the cost it froze at (a fraction, >= 0; 0 = never; default 0.25, chosen
        from measurement: docs/controller.md, "ES over cycles").
    dt : sampling interval, s (> 0). Default 0.002.
    n_joints : number of joints, optional (see above).
    kernel : implementation of the step: ``"auto"`` (default: ``"native"`` if it can be
        built here, else ``"modular"`` with a warning), ``"native"`` (the C core of the
        controller FMU through ctypes, :mod:`controller.native`; needs gcc),
        ``"modular"`` (numpy; bit-identical to ``"native"``) or ``"fused"`` (numpy,
        equal to rounding). See :class:`AdaptiveController`.
    """

    J: Any
    B: Any = 0.0
    eps_o: Any = 0.1
    eps_c: Any = 0.1
    tau_max: Any = math.inf
    lambda_d_ini: Any = 10.0
    es_enabled: bool = True
    es_mode: str = "per_joint"
    shared_cost: Any = "sum"
    h: float = 0.5
    omega: float = 0.4
    omega_unit: str = "rad_per_sample"
    alpha: float = 0.5
    gamma: float = 500.0
    lambda_min: Any = 1.0
    lambda_max: Any = 200.0
    cost: str = "tise"
    weights: Any = DEFAULT_WEIGHTS
    window_samples: int = 1
    cost_unit: str = "rad"
    lambda_start: float = 0.0
    t_start: float = 1.0
    fade_start: float = 0.0
    fade_end: float = 0.0
    es_update: str = "sample"
    cycle_samples: int = 0
    cycle_offset: int = 0
    cycle_target: float = 0.0
    cycle_settle: float = 0.0
    cycle_rearm: float = 0.25
    dt: float = 0.002
    n_joints: int | None = None
    kernel: str = "auto"

    def __post_init__(self) -> None:
        n = self.n_joints
        if n is not None:
            n = check_field("n_joints", n, 1)
        else:
            n = next((len(getattr(self, name)) for name in PER_JOINT_FIELDS if np.ndim(getattr(self, name)) >= 1), 1)
        if n < 1:
            raise ParameterError("the per-joint parameters must not be empty")
        self.n_joints = n
        for name in RULES:
            if name != "n_joints":
                setattr(self, name, check_field(name, getattr(self, name), n))
        # the rules between fields (the seeker checks those of its settings)
        if self.es_mode == "shared":
            for name in ("lambda_d_ini", "lambda_min", "lambda_max"):
                arr = getattr(self, name)
                if not (arr == arr[0]).all():
                    raise ParameterError(f"{name} must be the same for every joint in es_mode='shared', "
                                         f"got {arr.tolist()}")
        self.seeker()

    def seeker(self) -> ExtremumSeeker:
        """The :class:`~controller.es.ExtremumSeeker` of these settings (it checks them)."""
        return ExtremumSeeker(self.lambda_d_ini, h=self.h, omega=self.omega_rad_per_sample, alpha=self.alpha,
                              gamma=self.gamma, lambda_min=self.lambda_min, lambda_max=self.lambda_max,
                              enabled=self.es_enabled, fade_start=self.fade_start, fade_end=self.fade_end,
                              dt=self.dt, update=self.es_update, cycle_samples=self.cycle_samples,
                              cycle_offset=self.cycle_offset, cycle_target=self.cycle_target,
                              cycle_settle=self.cycle_settle, cycle_rearm=self.cycle_rearm)

    @property
    def omega_rad_per_sample(self) -> float:
        """The dither frequency in rad/sample, whatever ``omega_unit`` says."""
        return omega_rad_per_sample(self.omega, self.omega_unit, self.dt)

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any], **overrides) -> "ControllerConfig":
        """Build from a plain mapping (e.g. a TOML table); unknown keys raise ParameterError.

        ``overrides`` (same keys) take precedence over ``mapping``.
        """
        if not isinstance(mapping, Mapping):
            raise ParameterError(f"controller parameters must be a table/mapping, got {type(mapping).__name__}")
        data = {**mapping, **overrides}
        names = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(data) - set(names))
        if unknown:
            raise ParameterError(f"unknown controller parameter(s) {unknown}; valid keys are {names}")
        if "J" not in data:
            raise ParameterError("controller parameter 'J' (decoupled inertia per joint, kg m^2) is required")
        return cls(**data)

    def __eq__(self, other) -> bool:
        if not isinstance(other, ControllerConfig):
            return NotImplemented
        return all(np.array_equal(getattr(self, f.name), getattr(other, f.name))
                   if isinstance(getattr(self, f.name), np.ndarray) else
                   getattr(self, f.name) == getattr(other, f.name)
                   for f in dataclasses.fields(self))

    def to_mapping(self) -> dict[str, Any]:
        """Plain-Python form (lists for arrays), inverse of :meth:`from_mapping`."""
        out = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            out[f.name] = v.tolist() if isinstance(v, np.ndarray) else (list(v) if isinstance(v, tuple) else v)
        return out
