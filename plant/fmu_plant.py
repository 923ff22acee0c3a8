"""A plant backed by an FMI 2.0 / 3.0 co-simulation FMU (any, via a variable mapping).

:class:`FmuPlant` runs a co-simulation FMU one communication step of ``dt``
per :meth:`FmuPlant.step`. Which FMU variables are the joint torques, positions
and velocities (and which parameters to set) is declared by an
:class:`FmuMapping`, so a user's own plant FMU (Modelica, Simulink, ...) plugs
in from a scenario without code. :func:`fmu.arm_plant.arm_fmu_plant` runs our own arm
FMU (``fmu/arm``, built from source on first use).

All fmpy calls go through :mod:`plant.fmi`. Problems are raised as
:class:`common.errors.FmuError` before the run starts where possible
(not an FMU, model exchange only, no binary for this platform, mapped variables
missing or of the wrong type/causality); a ``doStep`` that fails mid-run
raises :class:`FmuError` naming the step and the time, and the plant refuses
further steps (the runtime stops and keeps what it recorded).
"""

from __future__ import annotations

import logging
import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from smcspo.common.errors import FmuError, PlantError
from smcspo.plant.base import JointSpec, Plant, PlantSample
from smcspo.plant.fmi import (BOOLEAN_TYPES, INTEGER_TYPES, REAL_TYPES, FmuInfo, FmuInstance, FmuVariable, ValueAccess,
                       read_fmu)

log = logging.getLogger(__name__)

try:  # the ufunc behind ndarray.clip (same values), without its Python wrapper
    from numpy._core.umath import clip as _clip
except ImportError:  # numpy < 2
    from numpy.core.umath import clip as _clip


class FmuValidationWarning(UserWarning):
    """fmpy's validator found problems in an FMU's model description."""


@dataclass(frozen=True)
class FmuMapping:
    """Which FMU variables are the plant's joints (one entry per joint, base to tip).

    Attributes
    ----------
    torque_inputs : sequence of str
        Real inputs that receive the joint torques, N m. Their count is the joint count.
    position_outputs, velocity_outputs : sequence of str
        Real outputs read as ``q`` (rad) and ``qd`` (rad/s) after each step.
    applied_torque_outputs : sequence of str, optional
        Real outputs reporting the torque the FMU actually applied (after its own
        saturation), N m. Without them ``tau_applied`` is the torque sent
        (after clipping at ``effort_limit``).
    initial_position_parameters, initial_velocity_parameters : sequence of str, optional
        Parameters set to ``q0`` / ``qd0`` at every :meth:`FmuPlant.reset`. Without
        them the FMU must already start at the requested ``q0``/``qd0`` (checked).
    parameters : mapping str -> float | int | bool
        Further start values set at every reset (parameters or inputs).
    joint_names : sequence of str, optional
        Joint names; default: the torque inputs' names.
    lower, upper, velocity_limit, effort_limit : sequence of float, optional
        Joint limits (rad, rad, rad/s, N m); default unbounded. Torques are
        clipped to ``effort_limit`` before they are sent.

    A scenario gives the same as a table, e.g. in TOML::

        [plant.fmu]
        path = "my_arm.fmu"
        torque_inputs = ["tau1", "tau2"]
        position_outputs = ["q1", "q2"]
        velocity_outputs = ["w1", "w2"]
        initial_position_parameters = ["q1_start", "q2_start"]
        effort_limit = [50.0, 30.0]
        [plant.fmu.parameters]
        "damping" = 0.1
    """

    torque_inputs: tuple[str, ...]
    position_outputs: tuple[str, ...]
    velocity_outputs: tuple[str, ...]
    applied_torque_outputs: tuple[str, ...] | None = None
    initial_position_parameters: tuple[str, ...] | None = None
    initial_velocity_parameters: tuple[str, ...] | None = None
    parameters: Mapping[str, float | int | bool] = field(default_factory=dict)
    joint_names: tuple[str, ...] | None = None
    lower: tuple[float, ...] | None = None
    upper: tuple[float, ...] | None = None
    velocity_limit: tuple[float, ...] | None = None
    effort_limit: tuple[float, ...] | None = None

    KEYS = ("torque_inputs", "position_outputs", "velocity_outputs", "applied_torque_outputs",
            "initial_position_parameters", "initial_velocity_parameters", "parameters", "joint_names",
            "lower", "upper", "velocity_limit", "effort_limit")

    @classmethod
    def from_dict(cls, d: Mapping, where: str = "FMU mapping") -> "FmuMapping":
        """Build from a scenario table; unknown keys and wrong shapes raise :class:`FmuError`."""
        unknown = sorted(set(d) - set(cls.KEYS) - {"path", "dt"})
        if unknown:
            raise FmuError(f"{where}: unknown keys {unknown}; known: {', '.join(cls.KEYS)}")
        missing = [k for k in ("torque_inputs", "position_outputs", "velocity_outputs") if k not in d]
        if missing:
            raise FmuError(f"{where}: missing keys {missing} (lists of FMU variable names, one per joint)")
        kw = {}
        for k in cls.KEYS:
            if k not in d or d[k] is None:
                continue
            v = d[k]
            if k == "parameters":
                if not isinstance(v, Mapping):
                    raise FmuError(f"{where}: 'parameters' must be a table of name = value, got {v!r}")
                kw[k] = dict(v)
            elif k in ("lower", "upper", "velocity_limit", "effort_limit"):
                if isinstance(v, (int, float)) and not isinstance(v, bool):  # one value for every joint
                    v = [v] * len(d.get("torque_inputs") or ())
                if isinstance(v, (str, bool)) or not isinstance(v, (list, tuple)) or not all(
                        isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
                    raise FmuError(f"{where}: {k!r} must be a number or a list of numbers (one per joint), "
                                   f"got {v!r}")
                kw[k] = tuple(float(x) for x in v)
            else:
                if isinstance(v, str) or not all(isinstance(x, str) for x in v):
                    raise FmuError(f"{where}: {k!r} must be a list of variable names, got {v!r}")
                kw[k] = tuple(v)
        m = cls(**kw)
        m.check_lengths(where)
        return m

    @property
    def n(self) -> int:
        return len(self.torque_inputs)

    def check_lengths(self, where: str = "FMU mapping") -> None:
        n = self.n
        if n == 0:
            raise FmuError(f"{where}: torque_inputs is empty; list one torque input per joint")
        for k in self.KEYS:
            v = getattr(self, k)
            if k == "parameters" or v is None:
                continue
            if len(v) != n:
                raise FmuError(f"{where}: {k!r} has {len(v)} entries, torque_inputs has {n} (one per joint)")


def _check_var(info: FmuInfo, name: str, role: str, causalities: tuple[str, ...],
               types: tuple[str, ...]) -> FmuVariable:
    v = info.variable(name, role=role)
    if v.causality not in causalities:
        raise FmuError(f"{info.label}: {role} {name!r} has causality {v.causality!r}, expected "
                       f"{' or '.join(causalities)}")
    if v.type not in types:
        raise FmuError(f"{info.label}: {role} {name!r} has type {v.type}, expected {'/'.join(types)}")
    return v


def resolve_mapping(info: FmuInfo, mapping: FmuMapping):
    """Check ``mapping`` against the FMU's variables (names, causality, type; parameter values);
    raise :class:`FmuError` naming the first problem. Nothing is loaded or instantiated, so a
    scenario is checked with it before a run starts. Returns the variables of each port:
    ``(tau, q, qd, tau_out, q0, qd0, params)``."""
    mapping.check_lengths()
    tau = [_check_var(info, s, "torque input", ("input",), REAL_TYPES) for s in mapping.torque_inputs]
    q = [_check_var(info, s, "position output", ("output", "local"), REAL_TYPES) for s in mapping.position_outputs]
    qd = [_check_var(info, s, "velocity output", ("output", "local"), REAL_TYPES)
          for s in mapping.velocity_outputs]
    tau_out = None if mapping.applied_torque_outputs is None else [
        _check_var(info, s, "applied-torque output", ("output", "local"), REAL_TYPES)
        for s in mapping.applied_torque_outputs]
    settable = ("parameter", "input")
    q0 = None if mapping.initial_position_parameters is None else [
        _check_var(info, s, "initial-position parameter", settable, REAL_TYPES)
        for s in mapping.initial_position_parameters]
    qd0 = None if mapping.initial_velocity_parameters is None else [
        _check_var(info, s, "initial-velocity parameter", settable, REAL_TYPES)
        for s in mapping.initial_velocity_parameters]
    params = []
    for name, value in mapping.parameters.items():
        var = _check_var(info, name, "parameter", settable, REAL_TYPES + INTEGER_TYPES + BOOLEAN_TYPES)
        number = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
        if var.type in BOOLEAN_TYPES and not isinstance(value, bool):
            raise FmuError(f"{info.label}: parameter {name!r} is Boolean, got {value!r}")
        if var.type in INTEGER_TYPES and not (number and float(value).is_integer()):
            raise FmuError(f"{info.label}: parameter {name!r} is {var.type}, got {value!r} (an integer is needed)")
        if var.type in REAL_TYPES and not (number and np.isfinite(value)):
            raise FmuError(f"{info.label}: parameter {name!r} is {var.type}, got {value!r} (a finite number is needed)")
        params.append((var, value))
    return tau, q, qd, tau_out, q0, qd0, params


class FmuPlant(Plant):
    """A co-simulation FMU as a :class:`plant.base.Plant`.

    Parameters
    ----------
    fmu_path : path
        The ``.fmu`` file (FMI 2.0 or 3.0, co-simulation, with a binary for this platform).
    mapping : FmuMapping or mapping
        Which variables are torques, positions, velocities, parameters (see :class:`FmuMapping`).
    dt : float, optional
        Communication step, s; default the FMU's default experiment step or 0.002.
    strict : bool
        Raise :class:`FmuError` for any finding of fmpy's validator (default:
        warn with :class:`FmuValidationWarning` and log them).
    reinstantiate_on_reset : bool
        Free and instantiate the FMU on every :meth:`reset` instead of calling
        ``fmi2Reset``/``fmi3Reset`` (for FMUs whose reset is unreliable).
    """

    def __init__(self, fmu_path: str | Path, mapping: FmuMapping | Mapping, dt: float | None = None, *,
                 strict: bool = False, reinstantiate_on_reset: bool = False, instance_name: str = "plant"):
        self.info = info = read_fmu(fmu_path, validate=True)
        if info.problems:
            text = "; ".join(info.problems)
            if strict:
                raise FmuError(f"{info.label}: fmpy's validator found {len(info.problems)} problems: {text}")
            log.warning("%s: fmpy validator: %s", info.label, text)
            warnings.warn(f"{info.label}: fmpy's validator found problems: {text}", FmuValidationWarning,
                          stacklevel=2)
        self.mapping = mapping = mapping if isinstance(mapping, FmuMapping) else \
            FmuMapping.from_dict(mapping, f"FMU mapping for {Path(fmu_path).name}")
        n = mapping.n
        (self._tau, self._q, self._qd, self._tau_out, self._q0, self._qd0,
         self._params) = resolve_mapping(info, mapping)

        if dt is None:
            dt = info.default_step if info.default_step else 0.002
        dt = float(dt)
        if not (np.isfinite(dt) and dt > 0):
            raise PlantError(f"dt must be a positive number of seconds, got {dt!r}")
        self.dt = dt
        names = mapping.joint_names or mapping.torque_inputs
        inf = float("inf")
        lo = mapping.lower or (-inf,) * n
        hi = mapping.upper or (inf,) * n
        vl = mapping.velocity_limit or (inf,) * n
        el = mapping.effort_limit or (inf,) * n
        self.joints = tuple(JointSpec(name=str(a), lower=float(b), upper=float(c), velocity_limit=float(d),
                                      effort_limit=float(e)) for a, b, c, d, e in zip(names, lo, hi, vl, el))
        self._tau_max = self.effort_limits
        self._neg_tau_max = -self._tau_max
        # scalars or elements of FMI 3.0 arrays (``q[2]`` of an array ``q``): one call per group
        self._tau_access = ValueAccess(info, self._tau)
        self._out_access = ValueAccess(info, self._q + self._qd + (self._tau_out or []))
        self._q0_access = None if self._q0 is None else ValueAccess(info, self._q0)
        self._qd0_access = None if self._qd0 is None else ValueAccess(info, self._qd0)
        self._reinstantiate = reinstantiate_on_reset
        self._instance_name = instance_name
        self._inst: FmuInstance | None = None
        self._io = None  # the per-step binding of step_into, made at reset
        self._k: int | None = None
        self._failed: str | None = None
        self._fresh = False
        # load the library now: a broken binary fails here, not at the first reset
        self._inst = FmuInstance(info, instance_name=instance_name)
        try:
            self._inst.instantiate()
        except BaseException:
            self.close()
            raise
        self._fresh = True

    # ------------------------------------------------------------------ Plant interface
    def reset(self, q0, qd0=None) -> PlantSample:
        """Start the FMU at ``q0`` (rad), ``qd0`` (rad/s, default 0), ``t = 0``; return that sample.

        The FMU is reset (or re-instantiated), the mapped parameters and initial
        values are set, the torque inputs are set to 0 and initialization is
        completed; the same torque sequence then gives bit-identical samples.
        """
        q0 = self.check_vector("q0", q0, "rad")
        qd0 = np.zeros(self.n_joints) if qd0 is None else self.check_vector("qd0", qd0, "rad/s")
        lo = np.array([j.lower for j in self.joints])
        hi = np.array([j.upper for j in self.joints])
        out = (q0 < lo) | (q0 > hi)
        if np.any(out):
            raise PlantError(f"q0 is outside the position limits of joints "
                             f"{[self.joint_names[i] for i in np.flatnonzero(out)]}: q0 = {q0.tolist()} rad")
        if self._inst is None:
            raise FmuError(f"{self.info.label}: the plant is closed; create a new FmuPlant")
        self._k = None
        self._failed = None
        if not self._fresh:
            if self._reinstantiate:
                self._inst.free()
                self._inst = FmuInstance(self.info, instance_name=self._instance_name)
                self._inst.instantiate()
            else:
                self._inst.reset()
        self._fresh = False
        inst = self._inst
        inst.enter_initialization(0.0)
        if self._params:
            inst.set_values([p[0] for p in self._params], [p[1] for p in self._params])
        if self._q0_access is not None:
            self._q0_access.set(inst, q0)
        if self._qd0_access is not None:
            self._qd0_access.set(inst, qd0)
        self._tau_access.set(inst, np.zeros(self.n_joints))
        inst.exit_initialization()
        q, qd, _ = self._read()
        for name, want, got, mapped in (("q0", q0, q, self._q0), ("qd0", qd0, qd, self._qd0)):
            if not np.allclose(got, want, rtol=0.0, atol=1e-9):
                how = ("the mapped initial parameters did not take effect" if mapped is not None else
                       f"map initial_{'position' if name == 'q0' else 'velocity'}_parameters to set it")
                raise FmuError(f"{self.info.label}: after initialization the FMU is at {got.tolist()}, "
                               f"not the requested {name} = {want.tolist()}; {how}")
        self._k = 0
        ta, oa = self._tau_access, self._out_access  # scalars only (no FMI 3.0 array elements): one binding
        self._io = inst.io(ta.vrs, oa.vrs) if ta.identity and oa.identity else None
        return PlantSample(t=0.0, q=q, qd=qd, tau_applied=np.zeros(self.n_joints))

    def _read(self):
        v = self._out_access.get(self._inst)
        n = self.n_joints
        return v[:n], v[n:2 * n], (v[2 * n:3 * n] if self._tau_out is not None else None)

    def step(self, tau) -> PlantSample:
        """Hold ``tau`` (N m, clipped to the effort limits) over one ``dt``; return the next sample.

        Raises :class:`FmuError` naming the step and time if ``doStep`` fails;
        the plant then refuses further steps until :meth:`reset`.
        """
        if self._k is None:
            raise PlantError(f"{self.info.label}: call reset(q0, qd0) before step()")
        if self._failed:
            raise FmuError(f"{self.info.label}: the FMU failed earlier ({self._failed}); call reset() to start over")
        tau = np.asarray(tau, dtype=float)
        # fast path of Plant.check_torque (same errors): a sum is finite iff all entries are,
        # unless it overflowed, in which case check_torque decides
        if tau.shape != self._tau_max.shape or not math.isfinite(np.add.reduce(tau)):
            tau = self.check_torque(tau)
        tau = tau.clip(self._neg_tau_max, self._tau_max)
        k = self._k
        t = k * self.dt
        try:
            self._tau_access.set(self._inst, tau)
            self._inst.do_step(t, self.dt)
            q, qd, tau_applied = self._read()
        except FmuError as exc:
            self._failed = f"step {k} at t = {t:.6g} s"
            detail = str(exc).removeprefix(f"{self.info.label}: ")
            raise FmuError(f"{self.info.label}: step {k} from t = {t:.6g} s to {t + self.dt:.6g} s failed; "
                           f"the run stops here: {detail}") from exc
        self._k = k + 1
        return PlantSample(t=self._k * self.dt, q=q, qd=qd, tau_applied=tau if tau_applied is None else tau_applied)

    def step_into(self, tau, out: np.ndarray) -> None:
        """:meth:`step`, writing the next sample's ``q``, ``qd``, ``tau_applied`` into ``out``
        (float64 ``(3 n,)``) instead of a new :class:`PlantSample`.

        One set/doStep/get call per step (:class:`plant.fmi.FmuStepIO`); the same values
        bit for bit and the same errors as :meth:`step` (``out`` untouched when it raises).
        """
        io = self._io
        if (io is None or self._k is None or self._failed or type(tau) is not np.ndarray
                or tau.shape != self._tau_max.shape or tau.dtype != np.float64
                or not math.isfinite(np.add.reduce(tau))):
            s = self.step(tau)
            n = self.n_joints
            out[:n], out[n:2 * n], out[2 * n:] = s.q, s.qd, s.tau_applied
            return
        _clip(tau, self._neg_tau_max, self._tau_max, out=io.inputs)
        k = self._k
        t = k * self.dt
        try:
            io.step(t, self.dt)
        except FmuError as exc:
            raise self._step_failed(k, exc) from exc
        self._k = k + 1
        y = io.outputs
        n2 = 2 * self.n_joints
        out[:n2] = y[:n2]
        out[n2:] = y[n2:] if self._tau_out is not None else io.inputs

    def _step_failed(self, k: int, exc: FmuError) -> FmuError:
        t = k * self.dt
        self._failed = f"step {k} at t = {t:.6g} s"
        detail = str(exc).removeprefix(f"{self.info.label}: ")
        return FmuError(f"{self.info.label}: step {k} from t = {t:.6g} s to {t + self.dt:.6g} s failed; "
                        f"the run stops here: {detail}")

    def native_stepper(self):
        """For a native lock-step loop (:mod:`orchestrator.runtime.fmu_pair`): ``(io, lower, upper,
        applied_torque_outputs)`` -- the :class:`plant.fmi.FmuStepIO` of :meth:`step_into`, the torque
        clip bounds (N m) and whether the FMU reports the applied torque -- or None when the plant
        cannot be stepped natively (FMI 3.0, not reset, failed). The loop reports back with
        :meth:`native_advanced`."""
        io = self._io
        if io is None or not io.native or self._k is None or self._failed:
            return None
        return io, self._neg_tau_max, self._tau_max, self._tau_out is not None

    def native_advanced(self, steps: int, failed_call: str | None = None, status: int = 0) -> None:
        """A native loop made ``steps`` steps; ``failed_call`` ("set", "step", "get") failed with
        ``status`` on the next one: raise the :class:`FmuError` :meth:`step` raises then."""
        self._k += steps
        if failed_call is not None:
            k = self._k
            try:
                self._io.raise_failed(failed_call, status, k * self.dt, self.dt)
            except FmuError as exc:
                raise self._step_failed(k, exc) from exc

    @property
    def t(self) -> float:
        """Time of the latest sample, s."""
        return 0.0 if self._k is None else self._k * self.dt

    def get_outputs(self, names: Sequence[str]) -> np.ndarray:
        """Current values of further Real variables by name (e.g. ``"qdd[1]"``), for tests and logging."""
        variables = [_check_var(self.info, s, "variable", ("output", "local", "parameter", "input",
                                                           "calculatedParameter"), REAL_TYPES) for s in names]
        return ValueAccess(self.info, variables).get(self._inst)

    def close(self) -> None:
        """Terminate and free the FMU (idempotent)."""
        inst, self._inst = self._inst, None
        if inst is not None:
            try:
                if self._k is not None and not self._failed:
                    inst.terminate()
            except FmuError:
                pass
            inst.free()
        self._k = None

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass
