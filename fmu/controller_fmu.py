"""The SMCSPO + ES controller as an FMI 2.0 co-simulation FMU: build it, drive it.

- :func:`build_controller_fmu` builds ``build/fmu/smcspo_controller.fmu`` from
  the C sources in ``fmu/smcspo_controller/`` with the project's generic FMU
  builder (:func:`fmu.arm_build.build_fmu`, cached); this is what
  ``smcspo fmu build --controller`` runs.
- :class:`FmuController` is an adapter with the interface of
  :class:`controller.adaptive.AdaptiveController` (``step(k, t, q, qd, q_ref,
  qd_ref, qdd_ref) -> ControlOutput``, ``reset()``, ``get_state()`` /
  ``set_state()``) that runs the FMU through the fmpy chokepoint
  :mod:`plant.fmi`. It lets ``smcspo run --controller fmu``
  swap the Python controller for the FMU.

Step semantics (the FMU's, see ``fmi2_smcspo.c``): the adapter sets the
inputs of sample ``k``, calls ``fmi2DoStep(t_k, dt)`` and reads the outputs,
which are those of step ``k`` (``tau_k`` is the torque to hold over
``[t_k, t_{k+1}]``), exactly the Python controller's lock-step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from smcspo.common.errors import FmuError, ParameterError
from smcspo.fmu.arm_build import fmu_source_file
from smcspo.fmu.controller_model import (CONTROLLER_SOURCE_DIR, HEADER_FILES, HEADER_FILES_FMI3, MAX_JOINTS,
                                  MODEL_IDENTIFIER,
                                  MODEL_IDENTIFIER_FMI3, MODEL_IDENTIFIER_FMI3_SCALARS, SOURCE_FILES,
                                  SOURCE_FILES_FMI3, code_of, write_build_description, write_model_description)


def build_controller_fmu(out_dir: str | Path | None = None, *, force: bool = False,
                         fmi_version: str = "2.0", scalars: bool = False) -> Path:
    """Build the controller FMU from source (cached); return the ``.fmu`` path.

    Parameters
    ----------
    out_dir : path, optional
        Where the ``.fmu`` goes; default ``<repo>/build/fmu``.
    force : bool
        Rebuild even if the cached FMU is up to date.
    fmi_version : "2.0" or "3.0"
        FMI 2.0: ``smcspo_controller.fmu``, scalar variables ``q[1]`` ... FMI 3.0:
        ``smcspo_controller_fmi3.fmu``, the same controller with each per-joint
        variable as one array (``q``, 7 elements).
    scalars : bool
        FMI 3.0 only: ``smcspo_controller_fmi3_scalars.fmu``, every element its
        own scalar variable ``q_1`` ... (FMI 2.0 value references), for masters
        without FMI 3.0 arrays.

    Returns
    -------
    pathlib.Path
        The ``.fmu`` (co-simulation, binary for ``linux64`` / ``x86_64-linux``,
        its complete C sources under ``sources/``: listed in ``<SourceFiles>`` (FMI 2.0)
        or ``sources/buildDescription.xml`` (FMI 3.0)).

    Raises
    ------
    FmuError
        cmake or gcc missing, the build failing (with the compiler's output), or a bad ``fmi_version``.
    """
    from smcspo.fmu.arm_build import DEFAULT_BUILD_ROOT, build_fmu

    if fmi_version not in ("2.0", "3.0"):
        raise FmuError(f"fmi_version must be '2.0' or '3.0', got {fmi_version!r}")
    if scalars and fmi_version != "3.0":
        raise FmuError("scalars: the scalar variant is an FMI 3.0 one (FMI 2.0 has only scalar variables)")
    fmi3 = fmi_version == "3.0"
    ident = MODEL_IDENTIFIER_FMI3_SCALARS if scalars else MODEL_IDENTIFIER_FMI3 if fmi3 else MODEL_IDENTIFIER
    build_dir = DEFAULT_BUILD_ROOT / ident
    md = write_model_description(build_dir / "generated" / "modelDescription.xml", fmi_version, scalars=scalars)
    src = CONTROLLER_SOURCE_DIR / "sources"
    names = SOURCE_FILES + HEADER_FILES + ((SOURCE_FILES_FMI3 + HEADER_FILES_FMI3) if fmi3 else ())
    extra = {f"sources/{name}": fmu_source_file(name, src) for name in names}
    if fmi3:
        extra["sources/buildDescription.xml"] = write_build_description(
            build_dir / "generated" / "buildDescription.xml", scalars=scalars)
    return build_fmu(CONTROLLER_SOURCE_DIR, ident, out_dir, model_description=md, extra_files=extra,
                     extra_cmake_defs={"SMCSPO_FMI_VERSION": "3" if fmi3 else "2",
                                       "SMCSPO_FMI3_SCALARS": "ON" if scalars else "OFF"},
                     build_dir=build_dir, force=force)


_isfinite = math.isfinite

# --------------------------------------------------------------------------- parameters

#: ControllerConfig per-joint fields -> FMU array names (same names).
_PER_JOINT = ("J", "B", "eps_o", "eps_c", "tau_max", "lambda_d_ini", "lambda_min", "lambda_max")
_INPUTS = ("q", "qd", "q_ref", "qd_ref", "qdd_ref")
#: Real outputs read each step, in this order.
_REAL_OUTPUTS = ("tau", "tau_cmd", "lambda_d", "lambda_hat", "cost", "cost_hp",
                 "xhat1", "xhat2", "xhat3", "psi_hat", "s_hat")


def fmu_parameters(config) -> dict[str, float | int | bool]:
    """The FMU parameter values ``{variable name: value}`` equivalent to a ``ControllerConfig``.

    Coded parameters become their Integer codes (``cost_function``: es=1, ie=2,
    ise=3, tise=4; ``es_mode``: per_joint=1, shared=2; ``omega_unit``:
    rad_per_sample=1, hz=2; ``cost_unit``: rad=1, deg=2); ``shared_cost``
    (``"sum"`` or a 0-based joint index) becomes ``shared_cost_joint``
    (0 = sum, else the 1-based joint number).

    Raises
    ------
    ParameterError
        ``n_joints`` exceeds the FMU's fixed maximum (:data:`MAX_JOINTS`).
    """
    n = int(config.n_joints)
    if not 1 <= n <= MAX_JOINTS:
        raise ParameterError(f"n_joints = {n}: the controller FMU supports 1..{MAX_JOINTS} joints")
    w1, w2, w3 = config.weights
    shared = config.shared_cost
    params: dict[str, float | int | bool] = {
        "n_joints": n,
        "dt": float(config.dt),
        "es_enabled": bool(config.es_enabled),
        "es_mode": code_of("es_mode", config.es_mode),
        "shared_cost_joint": 0 if shared == "sum" else int(shared) + 1,
        "h": float(config.h),
        "omega": float(config.omega),
        "omega_unit": code_of("omega_unit", config.omega_unit),
        "alpha": float(config.alpha),
        "gamma": float(config.gamma),
        "cost_function": code_of("cost_function", config.cost),
        "cost_unit": code_of("cost_unit", config.cost_unit),
        "w1": float(w1), "w2": float(w2), "w3": float(w3),
        "window_samples": int(config.window_samples),
        "lambda_start": float(config.lambda_start),
        "t_start": float(config.t_start),
        "fade_start": float(config.fade_start),
        "fade_end": float(config.fade_end),
        "es_update": code_of("es_update", config.es_update),
        "cycle_samples": int(config.cycle_samples),
        "cycle_offset": int(config.cycle_offset),
        "cycle_target": float(config.cycle_target),
        "cycle_settle": float(config.cycle_settle),
        "cycle_rearm": float(config.cycle_rearm),
    }
    for name in _PER_JOINT:
        values = np.broadcast_to(np.asarray(getattr(config, name), dtype=float), (n,))
        for j in range(n):
            params[f"{name}[{j + 1}]"] = float(values[j])
    return params


def controller_config_fields(params) -> dict:
    """The ``ControllerConfig`` keyword arguments (without ``dt``, ``n_joints``) of FMU parameter values.

    The inverse of :func:`fmu_parameters`: ``{variable name: value}`` as an SSP
    package or another tool sets them (missing ones take the FMU's start
    values); per-joint values become lists, codes their names.

    Raises
    ------
    FmuError
        A code out of range, or a per-joint value missing for a used joint.
    """
    from smcspo.fmu.controller_model import CODES, VARIABLES, _start_literal, read_vr_header

    defs = read_vr_header()
    start = {v.name: _start_literal(v, defs) for v in VARIABLES if v.causality == "parameter"}

    def get(name, kind=float):
        value = params.get(name, start[name.split("[")[0]])
        if kind is bool:
            return value if isinstance(value, bool) else str(value).lower() in ("1", "true")
        return kind(value)

    def coded(name):
        code = get(name, int)
        items = [item for item, _ in CODES[name]]
        if not 1 <= code <= len(items):
            raise FmuError(f"controller parameter {name} = {code}: not a code (1 .. {len(items)})")
        return items[code - 1]

    n = get("n_joints", int)
    shared = get("shared_cost_joint", int)
    fields = {
        "es_enabled": get("es_enabled", bool), "es_mode": coded("es_mode"),
        "shared_cost": "sum" if shared == 0 else shared - 1,
        "h": get("h"), "omega": get("omega"), "omega_unit": coded("omega_unit"), "alpha": get("alpha"),
        "gamma": get("gamma"), "cost": coded("cost_function"), "cost_unit": coded("cost_unit"),
        "weights": [get("w1"), get("w2"), get("w3")], "window_samples": get("window_samples", int),
        "lambda_start": get("lambda_start"), "t_start": get("t_start"),
        "fade_start": get("fade_start"), "fade_end": get("fade_end"),
        "es_update": coded("es_update"), "cycle_samples": get("cycle_samples", int),
        "cycle_offset": get("cycle_offset", int), "cycle_target": get("cycle_target"),
        "cycle_settle": get("cycle_settle"), "cycle_rearm": get("cycle_rearm"),
    }
    for name in _PER_JOINT:
        fields[name] = [get(f"{name}[{j + 1}]") for j in range(n)]
    return fields


# --------------------------------------------------------------------------- the adapter

@dataclass(frozen=True)
class FmuControllerState:
    """A copy of the controller FMU's complete state (``fmi2SerializeFMUstate``) and the next ``k``."""

    k: int
    blob: bytes


def _fmu_state(inst, blob: bytes | None = None) -> bytes | None:
    """Serialize (``blob is None``) or restore the FMU state of an :class:`plant.fmi.FmuInstance`.

    The one place this module calls fmpy itself: :mod:`plant.fmi` has no
    FMU-state calls yet (asked for; move this there when it has them).
    """
    slave = inst._slave
    try:
        if blob is None:
            state = slave.getFMUstate()
            try:
                return bytes(slave.serializeFMUstate(state))
            finally:
                slave.freeFMUstate(state)
        state = slave.deSerializeFMUstate(bytes(blob))
        try:
            slave.setFMUstate(state)
        finally:
            slave.freeFMUstate(state)
        return None
    except Exception as exc:
        detail = str(exc)
        detail = detail if len(detail) <= 300 else detail[:300] + " ..."
        raise FmuError(f"{inst.info.label}: {'saving' if blob is None else 'restoring'} the FMU state failed: "
                       f"{type(exc).__name__}: {detail}") from exc


class FmuController:
    """The controller FMU behind the interface of :class:`controller.adaptive.AdaptiveController`.

    Parameters
    ----------
    config : controller.adaptive.ControllerConfig
        The same configuration the Python controller takes (validated there);
        mapped to the FMU's parameters by :func:`fmu_parameters`.
    fmu_path : path, optional
        A built ``smcspo_controller.fmu``; default: build it (cached) with
        :func:`build_controller_fmu`.
    instance_name : str
        FMI instance name (appears in the FMU's log messages).

    Notes
    -----
    ``step(k, ...)`` must be called with ``k = 0, 1, 2, ...`` (lock-step);
    the FMU's time is ``t_k = k dt`` (its TISE weight (47) too). All fmpy
    calls go through :mod:`plant.fmi`; FMU failures raise
    :class:`common.errors.FmuError` with the FMU's log message (e.g. a
    parameter the FMU rejects, named). ``saturated`` is ``tau != tau_cmd``,
    the FMU's own definition (read as the two torques, so no Boolean read
    is needed). Use as a context manager or call :meth:`close`.
    """

    def __init__(self, config, fmu_path: str | Path | None = None, *, instance_name: str = "smcspo_controller"):
        from smcspo.controller.adaptive import ControllerConfig
        from smcspo.plant.fmi import FmuInstance, ValueAccess, read_fmu

        if not isinstance(config, ControllerConfig):
            raise ParameterError(f"config must be a ControllerConfig, got {type(config).__name__}")
        self.config = config
        self.n = n = int(config.n_joints)
        self.dt = float(config.dt)
        self._params = fmu_parameters(config)
        path = Path(fmu_path) if fmu_path is not None else build_controller_fmu()
        info = read_fmu(path, validate=False)
        if info.model_identifier not in (MODEL_IDENTIFIER, MODEL_IDENTIFIER_FMI3):
            raise FmuError(f"{info.label}: not the SMCSPO controller FMU (model identifier "
                           f"{info.model_identifier!r}, expected {MODEL_IDENTIFIER!r} or {MODEL_IDENTIFIER_FMI3!r}); "
                           f"build it with smcspo fmu build --controller [--fmi3]")
        self.info = info
        var = info.variable
        # FMI 2.0: the scalars q[j]; FMI 3.0: element j of the array q (the same names)
        self._param_vars = [var(name, role="parameter") for name in self._params]
        self._in = ValueAccess(info, [var(f"{a}[{j + 1}]", role="input") for a in _INPUTS for j in range(n)])
        self._out = ValueAccess(info, [var(f"{a}[{j + 1}]", role="output") for a in _REAL_OUTPUTS for j in range(n)])
        self._inputs = np.zeros(5 * n)
        self._zeros_in = np.zeros(5 * n)
        self._inst = FmuInstance(info, instance_name=instance_name)
        self._k = 0
        try:
            self._inst.instantiate()
            self._initialise()
        except BaseException:
            self._inst.free()
            raise

    def _initialise(self) -> None:
        inst = self._inst
        inst.enter_initialization(0.0)
        inst.set_values(self._param_vars, list(self._params.values()))
        inst.exit_initialization()
        self._k = 0
        if self._in.identity and self._out.identity:  # scalars only (no FMI 3.0 array elements): one binding
            self._io = inst.io(self._in.vrs, self._out.vrs)
            self._y = self._io.outputs.reshape(len(_REAL_OUTPUTS), self.n)
        else:
            self._io = None

    # -- AdaptiveController interface ---------------------------------------------------
    def reset(self) -> None:
        """Back to the state before the first step (fmi2Reset, then the parameters again)."""
        self._inst.reset()
        self._initialise()

    def step(self, k: int, t: float, q, qd, q_ref, qd_ref, qdd_ref):
        """One controller step from sample ``k``: set the inputs, ``fmi2DoStep(k dt, dt)``, read the outputs.

        Parameters and returns as :meth:`controller.adaptive.AdaptiveController.step`
        (``t`` must be ``k dt`` to within 1e-6 dt: the FMU's clock, also the TISE weight (47)).

        Raises
        ------
        ParameterError
            ``k`` is not the next step, ``t`` is not ``k dt``, or an input has the wrong shape or is not
            finite (the FMU's state is then unchanged).
        FmuError
            The FMU failed the step (its log message is in the error).
        """
        from smcspo.controller.adaptive import ControlOutput

        n = self.n
        if k != self._k:
            raise ParameterError(f"FmuController.step: got k = {k}, expected k = {self._k} "
                                 f"(steps are consecutive from 0; call reset() to start again)")
        x = self._inputs
        for i, (name, value) in enumerate(zip(_INPUTS, (q, qd, q_ref, qd_ref, qdd_ref))):
            arr = np.asarray(value, dtype=float)
            if arr.shape != (n,):
                raise ParameterError(f"{name} must have shape ({n},) (one value per joint), got {arr.shape}")
            x[i * n:(i + 1) * n] = arr
        if abs(t - k * self.dt) > 1e-6 * self.dt:
            raise ParameterError(f"FmuController.step: t = {t!r} s is not k dt = {k * self.dt!r} s; the "
                                 f"controller FMU samples at t_k = k dt (docs/conventions.md)")
        if not (np.isfinite(x).all() and np.isfinite(t)):
            if not np.isfinite(t):
                raise ParameterError(f"t must be finite, got {t!r}")
            bad = np.flatnonzero(~np.isfinite(x))
            name = _INPUTS[bad[0] // n]
            raise ParameterError(f"{name} contains NaN or inf at joint(s) "
                                 f"{sorted({int(b % n) for b in bad if b // n == bad[0] // n})}")
        inst = self._inst
        self._in.set(inst, x)
        inst.do_step(k * self.dt, self.dt)
        self._k = k + 1
        y = self._out.get(inst).reshape(len(_REAL_OUTPUTS), n)
        tau, tau_cmd = y[0].copy(), y[1].copy()
        return ControlOutput(tau=tau, tau_cmd=tau_cmd, saturated=tau != tau_cmd, lambda_d=y[2].copy(),
                             lambda_hat=y[3].copy(), cost=y[4].copy(), cost_hp=y[5].copy(), xhat1=y[6].copy(),
                             xhat2=y[7].copy(), xhat3=y[8].copy(), psi_hat=y[9].copy(), s_hat=y[10].copy())

    def step_into(self, k: int, t: float, q, qd, q_ref, qd_ref, qdd_ref, out: np.ndarray) -> None:
        """:meth:`step`, writing the outputs into ``out`` (float64 ``(12, n)``, rows in
        ``ControlOutput`` field order, ``saturated`` as 0.0/1.0) instead of new arrays.

        One set/doStep/get call per step (:class:`plant.fmi.FmuStepIO`); the same values
        bit for bit as :meth:`step`. Inputs that are not five finite float64 arrays of shape
        ``(n,)`` at ``t = k dt`` go through :meth:`step`'s checks (and its errors).
        ``out`` is untouched when it raises.
        """
        n = self.n
        io = self._io
        try:
            fast = (io is not None and k == self._k and abs(t - k * self.dt) <= 1e-6 * self.dt
                    and q.shape == qd.shape == q_ref.shape == qd_ref.shape == qdd_ref.shape == (n,))
        except AttributeError:  # not arrays
            fast = False
        if fast:
            x = io.inputs
            x[:n], x[n:2 * n], x[2 * n:3 * n], x[3 * n:4 * n], x[4 * n:] = q, qd, q_ref, qd_ref, qdd_ref
            fast = _isfinite(x.dot(self._zeros_in)) and _isfinite(t)
        if not fast:
            o = self.step(k, t, q, qd, q_ref, qd_ref, qdd_ref)
            out[0], out[1], out[2] = o.tau, o.tau_cmd, o.saturated
            out[3:] = (o.lambda_d, o.lambda_hat, o.cost, o.cost_hp, o.xhat1, o.xhat2, o.xhat3, o.psi_hat, o.s_hat)
            return
        io.step(k * self.dt, self.dt)
        self._k = k + 1
        y = self._y
        out[0:2] = y[0:2]
        np.not_equal(y[0], y[1], out=out[2])  # saturated: tau != tau_cmd
        out[3:] = y[2:]

    def native_stepper(self):
        """For a native lock-step loop (:mod:`orchestrator.runtime.fmu_pair`): the
        :class:`plant.fmi.FmuStepIO` of :meth:`step_into` (inputs ``q``, ``qd``, ``q_ref``,
        ``qd_ref``, ``qdd_ref``; outputs the 11 Real outputs), or None (FMI binding not native).
        The loop reports back with :meth:`native_advanced`."""
        io = getattr(self, "_io", None)
        return io if io is not None and io.native else None

    def native_advanced(self, steps: int, failed_call: str | None = None, status: int = 0) -> None:
        """A native loop made ``steps`` steps from :attr:`next_k`; ``failed_call`` failed on the next
        one with ``status``: raise the :class:`FmuError` :meth:`step` raises then."""
        self._k += steps
        if failed_call is not None:
            self._io.raise_failed(failed_call, status, self._k * self.dt, self.dt)

    @property
    def next_k(self) -> int:
        """The step the controller expects next."""
        return self._k

    def get_state(self) -> FmuControllerState:
        """A copy of the complete controller state (observer, ES, cost window, step index)."""
        return FmuControllerState(self._k, _fmu_state(self._inst))

    def set_state(self, state: FmuControllerState) -> None:
        """Restore a state from :meth:`get_state`; later steps repeat bit for bit."""
        if not isinstance(state, FmuControllerState):
            raise ParameterError(f"state must be an FmuControllerState, got {type(state).__name__}")
        _fmu_state(self._inst, state.blob)
        self._k = state.k

    # -- life cycle ----------------------------------------------------------------
    def close(self) -> None:
        """Terminate and free the FMU instance (idempotent)."""
        inst, self._inst = getattr(self, "_inst", None), None
        if inst is not None:
            try:
                inst.terminate()
            except FmuError:
                pass
            inst.free()

    def __enter__(self) -> "FmuController":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):  # pragma: no cover - best effort
        try:
            self.close()
        except Exception:
            pass
