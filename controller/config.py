"""The adaptive controller's configuration: :class:`ControllerConfig` (the SMCSPO gains and
boundary layers, extremum seeking, the cost, the start-up schedule and the kernel), every field
checked when it is made, and the per-joint broadcasting of its values.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from smcspo.common.errors import ParameterError
from smcspo.controller.costs import COST_NAMES, DEFAULT_WEIGHTS, unit_scale
from smcspo.controller.es import ExtremumSeeker, omega_rad_per_sample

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


@dataclass
class ControllerConfig:
    """Parameters of :class:`AdaptiveController`; validated on construction.

    Per-joint fields (``J, B, eps_o, eps_c, tau_max, lambda_d_ini, lambda_min,
    lambda_max``) accept a scalar (broadcast to all joints) or ``n`` values; after
    construction they are float arrays of shape ``(n,)``. ``n`` is ``n_joints``
    if given, else the length of the first per-joint field given as a
    sequence, else 1.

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
            if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
                raise ParameterError(f"n_joints must be an integer >= 1, got {n!r}")
        else:
            for name in PER_JOINT_FIELDS:
                if np.ndim(getattr(self, name)) >= 1:
                    n = len(getattr(self, name))
                    break
            else:
                n = 1
        if n < 1:
            raise ParameterError("the per-joint parameters must not be empty")
        self.n_joints = n = int(n)
        for name in PER_JOINT_FIELDS:
            setattr(self, name, _per_joint(name, getattr(self, name), n))
        for name in ("J", "eps_o", "eps_c", "lambda_d_ini"):
            arr = getattr(self, name)
            if not (np.isfinite(arr).all() and (arr > 0).all()):
                raise ParameterError(f"{name} must be finite and > 0 for every joint, got {arr.tolist()}")
        if not np.isfinite(self.B).all():
            raise ParameterError(f"B must be finite, got {self.B.tolist()}")
        if not (self.tau_max > 0).all():
            raise ParameterError(f"tau_max must be > 0 (inf for no limit), got {self.tau_max.tolist()}")
        for name in ("h", "omega", "alpha", "gamma", "dt", "lambda_start", "t_start", "fade_start", "fade_end",
                     "cycle_target", "cycle_settle", "cycle_rearm"):
            setattr(self, name, _finite_scalar(name, getattr(self, name)))
        if self.lambda_start < 0:
            raise ParameterError(f"lambda_start must be >= 0 1/s (0 = no start-up schedule), got {self.lambda_start!r}")
        if self.t_start <= 0:
            raise ParameterError(f"t_start must be > 0 s (length of the start-up schedule), got {self.t_start!r}")
        if self.dt <= 0:
            raise ParameterError(f"dt must be > 0 s, got {self.dt!r}")
        if not isinstance(self.es_enabled, (bool, np.bool_)):
            raise ParameterError(f"es_enabled must be true or false, got {self.es_enabled!r}")
        self.es_enabled = bool(self.es_enabled)
        if self.es_mode not in ("per_joint", "shared"):
            raise ParameterError(f"es_mode must be 'per_joint' or 'shared', got {self.es_mode!r}")
        sc = self.shared_cost
        if sc != "sum":
            if isinstance(sc, bool) or not isinstance(sc, (int, np.integer)) or not 0 <= sc < n:
                raise ParameterError(f"shared_cost must be 'sum' or a joint index in 0..{n - 1}, got {sc!r}")
            self.shared_cost = int(sc)
        if self.kernel not in KERNELS:
            raise ParameterError(f"kernel must be one of {KERNELS}, got {self.kernel!r}")
        if self.omega_unit not in ("rad_per_sample", "hz"):
            raise ParameterError(f"omega_unit must be 'rad_per_sample' or 'hz', got {self.omega_unit!r}")
        if self.cost not in COST_NAMES:
            raise ParameterError(f"cost must be one of {COST_NAMES}, got {self.cost!r}")
        unit_scale(self.cost_unit)
        try:
            w = tuple(float(x) for x in self.weights)
        except (TypeError, ValueError) as exc:
            raise ParameterError(f"weights must be three numbers (w1, w2, w3), got {self.weights!r}") from exc
        if len(w) != 3 or not all(math.isfinite(x) for x in w):
            raise ParameterError(f"weights must be three finite numbers (w1, w2, w3), got {self.weights!r}")
        self.weights = w
        ws = self.window_samples
        if isinstance(ws, bool) or not isinstance(ws, (int, np.integer)) or ws < 1:
            raise ParameterError(f"window_samples must be an integer >= 1, got {ws!r}")
        self.window_samples = int(ws)
        if self.es_mode == "shared":
            for name in ("lambda_d_ini", "lambda_min", "lambda_max"):
                arr = getattr(self, name)
                if not (arr == arr[0]).all():
                    raise ParameterError(f"{name} must be the same for every joint in es_mode='shared', "
                                         f"got {arr.tolist()}")
        # ES settings are checked by the seeker itself (one place for the rules).
        self.seeker()
        self.cycle_samples, self.cycle_offset = int(self.cycle_samples), int(self.cycle_offset)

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
