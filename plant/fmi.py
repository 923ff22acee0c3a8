"""The one chokepoint for fmpy: read, validate, extract and run FMI co-simulation FMUs.

Every call into fmpy in this project goes through this module. fmpy's
exceptions and failed FMI statuses become :class:`common.errors.FmuError`
with a message that names the FMU, the FMI call, the variables involved and
the last messages the FMU logged.

Supported: FMI 2.0 and FMI 3.0 co-simulation FMUs; variables of type
Real / Float64, Integer / Int32 and Boolean; FMI 3.0 array variables, whose
element ``j`` (1-based) is named ``name[j]`` like an FMI 2.0 structured
scalar, so the same names address both (:meth:`FmuInfo.variable`,
:class:`ValueAccess`).

What the model description says is in :mod:`plant.fmi_model` (:class:`FmuInfo`,
:class:`FmuVariable`); the per-step exchange over the C functions this module binds, with its
errors, in :mod:`plant.fmi_io` (:class:`FmuStepIO`, :class:`ValueAccess`); both re-exported here.
"""

from __future__ import annotations

import ctypes
import logging
import shutil
import zipfile
from collections import deque
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from smcspo.common.errors import FmuError

from smcspo.plant.fmi_model import (  # noqa: F401 (re-exported)
    BOOLEAN_TYPES, INTEGER_TYPES, REAL_TYPES, FmuInfo, FmuVariable)
from smcspo.plant.fmi_io import FmuStepIO, ValueAccess  # noqa: F401 (re-exported)

_log = logging.getLogger(__name__)


def host_platform(fmi_version: str) -> str:
    """The binaries folder the host needs (``linux64`` for FMI 2.0, ``x86_64-linux`` for 3.0)."""
    import fmpy

    return fmpy.platform_tuple if fmi_version.startswith("3.") else fmpy.platform


def validate_fmu(path: str | Path) -> list[str]:
    """fmpy's validator (schema, names, model structure, start values, units); list of problems."""
    from fmpy.validation import validate_fmu as _validate

    try:
        return list(_validate(str(path)))
    except Exception as exc:  # fmpy raises plain exceptions for unreadable files
        return [f"validation could not run: {exc}"]


def read_fmu(path: str | Path, *, validate: bool = True) -> FmuInfo:
    """Read and check an FMU file before running it.

    Raises :class:`FmuError` if the file is missing, not a zip archive, has no
    ``modelDescription.xml``, cannot be parsed, is not a co-simulation FMU
    (e.g. model exchange only), is of an unsupported FMI version, or has no
    binary for this platform (naming what it has). With ``validate``, fmpy's
    validator runs too and its findings are returned in
    :attr:`FmuInfo.problems` (the caller decides whether they are fatal).
    """
    from fmpy import read_model_description

    path = Path(path)
    if not path.is_file():
        raise FmuError(f"FMU file {path} does not exist")
    if not zipfile.is_zipfile(path):
        raise FmuError(f"{path} is not an FMU: not a zip archive (an .fmu is a zip with modelDescription.xml)")
    with zipfile.ZipFile(path) as zf:
        names = zf.namelist()
    if "modelDescription.xml" not in names:
        raise FmuError(f"{path} is not an FMU: the archive has no modelDescription.xml at its top level")
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as exc:
        raise FmuError(f"{path}: cannot read modelDescription.xml: {exc}") from exc
    version = str(md.fmiVersion)
    if not (version == "2.0" or version.startswith("3.")):
        raise FmuError(f"{path}: FMI version {version} is not supported (FMI 2.0 and 3.0 co-simulation are)")
    if md.coSimulation is None:
        kinds = [k for k, v in (("model exchange", md.modelExchange),
                                ("scheduled execution", getattr(md, "scheduledExecution", None))) if v is not None]
        raise FmuError(
            f"{path}: not a co-simulation FMU (it provides {', '.join(kinds) or 'no interface'} only); "
            f"export it for co-simulation (FMI 'CoSimulation' with a built-in solver)"
        )
    mid = md.coSimulation.modelIdentifier
    platforms = tuple(sorted({n.split("/")[1] for n in names
                              if n.startswith("binaries/") and n.count("/") >= 2 and n.split("/")[2]}))
    need = host_platform(version)
    from fmpy import sharedLibraryExtension

    lib = f"binaries/{need}/{mid}{sharedLibraryExtension}"
    if lib not in names:
        has = ", ".join(platforms) if platforms else "no binaries at all (source-only FMU: compile it first)"
        raise FmuError(f"{path}: no binary for this platform: needs {lib}; the FMU has {has}")
    variables = {}
    by_vr = {int(v.valueReference): v for v in md.modelVariables}
    for v in md.modelVariables:
        size = 1
        for d in getattr(v, "dimensions", None) or ():
            extent = d.start if d.start is not None else getattr(by_vr.get(d.valueReference), "start", None)
            try:
                size *= int(extent)
            except (TypeError, ValueError):
                raise FmuError(f"{path}: array variable {v.name!r}: dimension {extent!r} is not a fixed size") from None
        variables[v.name] = FmuVariable(
            name=v.name, value_reference=int(v.valueReference), type=v.type, causality=v.causality,
            variability=v.variability, start=v.start, unit=v.unit, description=v.description, size=size)
    guid = md.guid if version == "2.0" else md.instantiationToken
    step = md.defaultExperiment.stepSize if md.defaultExperiment is not None else None
    problems = tuple(validate_fmu(path)) if validate else ()
    return FmuInfo(path=path, fmi_version=version, model_identifier=mid, guid=guid, variables=variables,
                   platforms=platforms, default_step=float(step) if step is not None else None,
                   problems=problems, model_description=md)


def extract(info: FmuInfo, unzipdir: str | Path | None = None) -> Path:
    """Extract the FMU to ``unzipdir`` (a new temporary directory by default)."""
    from fmpy import extract as _extract

    try:
        return Path(_extract(str(info.path), unzipdir=str(unzipdir) if unzipdir else None))
    except Exception as exc:
        raise FmuError(f"{info.label}: cannot extract to {unzipdir or 'a temporary directory'}: {exc}") from exc


class FmuInstance:
    """One running instance of a co-simulation FMU (FMI 2.0 or 3.0), via fmpy.

    Life cycle: ``instantiate() -> enter_initialization(t0) -> set_* ->
    exit_initialization() -> do_step(...)* -> terminate() -> free()``;
    ``reset()`` returns to the instantiated state with start values.
    Every failure raises :class:`FmuError` naming the FMU, the call, the
    variables and the FMU's last log messages.
    """

    def __init__(self, info: FmuInfo, unzipdir: str | Path | None = None, instance_name: str = "plant"):
        self.info = info
        self._own_dir = unzipdir is None
        self.unzipdir = extract(info, unzipdir)
        self.instance_name = instance_name
        self._log: deque[str] = deque(maxlen=20)
        self._vr_names = {}
        for v in info.variables.values():
            self._vr_names.setdefault((v.type, v.value_reference), v.name)
        self._arrays: dict[tuple, tuple] = {}
        self._slave = None
        self._instantiated = False
        self._callbacks = None
        self._fmi3 = info.fmi_version.startswith("3.")
        self._c_get = self._c_set = self._c_step = None
        try:
            if self._fmi3:
                from fmpy.fmi3 import FMU3Slave as cls
            else:
                from fmpy.fmi2 import FMU2Slave as cls
            self._slave = cls(guid=info.guid, unzipDirectory=str(self.unzipdir),
                              modelIdentifier=info.model_identifier, instanceName=instance_name)
        except Exception as exc:
            self._cleanup_dir()
            raise FmuError(f"{info.label}: cannot load its shared library: {exc}") from exc

    # ------------------------------------------------------------------ helpers
    def _logger2(self, env, name, status, category, message):
        self._record(status, category, message)

    def _logger3(self, env, status, category, message):
        self._record(status, category, message)

    def _record(self, status, category, message) -> None:
        """Keep the FMU's message for the next error text; forward warnings and worse to logging."""
        text = f"[{(category or b'').decode(errors='replace')}] {(message or b'').decode(errors='replace')}"
        self._log.append(text)
        if status >= 1:  # fmi2Warning / fmi3Warning and above
            _log.warning("%s (%s): %s", self.info.label, self.instance_name, text)

    def _names(self, vrs, types) -> str:
        names = []
        for vr in vrs:
            name = next((self._vr_names[(t, vr)] for t in types if (t, vr) in self._vr_names), f"vr {vr}")
            names.append(name)
        if len(names) > 8:
            names = names[:8] + [f"... ({len(vrs)} in all)"]
        return ", ".join(names)

    def _fail(self, call: str, exc: Exception, detail: str = "") -> FmuError:
        log = "; ".join(self._log) if self._log else "(no messages)"
        self._log.clear()
        what = f" ({detail})" if detail else ""
        return FmuError(f"{self.info.label}: {call}{what} failed: {str(exc).rstrip('.')}. FMU log: {log}")

    def _call(self, call: str, fn, *args, detail: str = ""):
        try:
            return fn(*args)
        except FmuError:
            raise
        except Exception as exc:
            raise self._fail(call, exc, detail) from exc

    def _array(self, kind, vrs: Sequence[int], n_values: int | None = None):
        n_values = len(vrs) if n_values is None else n_values
        key = (kind, tuple(vrs), n_values)
        arrs = self._arrays.get(key)
        if arrs is None:
            from fmpy.fmi2 import fmi2Boolean, fmi2Integer, fmi2Real, fmi2ValueReference

            ctype = {"real": fmi2Real, "int": fmi2Integer, "bool": fmi2Boolean}[kind]
            if self._fmi3:
                from fmpy.fmi3 import fmi3Boolean, fmi3Float64, fmi3Int32

                ctype = {"real": fmi3Float64, "int": fmi3Int32, "bool": fmi3Boolean}[kind]
            values = (ctype * n_values)()
            arrs = ((fmi2ValueReference * len(vrs))(*vrs), values,
                    np.ctypeslib.as_array(values) if kind == "real" else None)
            self._arrays[key] = arrs
        return arrs

    # ------------------------------------------------------------------ life cycle
    def instantiate(self, logging_on: bool = False) -> None:
        """fmi2Instantiate / fmi3InstantiateCoSimulation (log messages are collected)."""
        s = self._slave
        if self._fmi3:
            self._call("fmi3InstantiateCoSimulation", s.instantiate, False, logging_on, False, False, self._logger3)
        else:
            from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                                   fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, calloc, free)

            cb = fmi2CallbackFunctions()
            cb.logger = fmi2CallbackLoggerTYPE(self._logger2)
            cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
            cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
            try:  # fmpy's native proxy formats the printf-style messages
                from fmpy.logging import addLoggerProxy

                addLoggerProxy(ctypes.byref(cb))
            except Exception:  # pragma: no cover - the proxy is optional
                pass
            self._callbacks = cb
            self._call("fmi2Instantiate", s.instantiate, False, cb, logging_on)
        self._instantiated = True
        self._bind_fast_calls()

    def _bind_fast_calls(self) -> None:
        """Bind the hot-path C functions (get/set Real/Float64, FMI 2.0 doStep) directly.

        fmpy keeps the ctypes function objects it loaded (with argtypes set) in
        ``_functions``; calling them skips two Python wrapper layers per call
        (~5 us each). Status is checked here exactly as fmpy does (> warning
        fails). Falls back to fmpy's public methods if that attribute is absent.
        """
        fns = getattr(self._slave, "_functions", None)
        get = (lambda name: fns.get(name)) if isinstance(fns, dict) else (lambda name: None)  # noqa: E731
        if self._fmi3:
            self._c_get, self._c_set, self._c_step = get("fmi3GetFloat64"), get("fmi3SetFloat64"), None
        else:
            self._c_get, self._c_set, self._c_step = get("fmi2GetReal"), get("fmi2SetReal"), get("fmi2DoStep")

    @staticmethod
    def _status_error(call: str, status: int) -> Exception:
        label = {2: "discard", 3: "error", 4: "fatal", 5: "pending"}.get(status, "illegal return code")
        return RuntimeError(f"{call} failed with status {status} ({label})")

    def enter_initialization(self, start_time: float = 0.0) -> None:
        """FMI 2.0: fmi2SetupExperiment + fmi2EnterInitializationMode; FMI 3.0: fmi3EnterInitializationMode."""
        s = self._slave
        if self._fmi3:
            self._call("fmi3EnterInitializationMode", s.enterInitializationMode, None, start_time, None)
        else:
            self._call("fmi2SetupExperiment", s.setupExperiment, None, start_time, None)
            self._call("fmi2EnterInitializationMode", s.enterInitializationMode)

    def exit_initialization(self) -> None:
        name = "fmi3ExitInitializationMode" if self._fmi3 else "fmi2ExitInitializationMode"
        self._call(name, self._slave.exitInitializationMode)

    def do_step(self, t: float, h: float) -> None:
        """One communication step ``[t, t + h]`` (s); FmuError names the time on failure."""
        s = self._slave
        if self._fmi3:
            ev, terminate, early, last = self._call(
                "fmi3DoStep", s.doStep, t, h, True, detail=f"t = {t:.6g} s, h = {h:.6g} s")
            if terminate:
                raise self._fail("fmi3DoStep", RuntimeError("the FMU requested to terminate the simulation"),
                                 f"t = {t:.6g} s")
            if early:
                raise self._fail("fmi3DoStep", RuntimeError(f"early return at t = {last:.6g} s"), f"t = {t:.6g} s")
        else:
            c_step = self._c_step
            if c_step is not None:
                status = c_step(s.component, t, h, 1)
                if status > 1:
                    raise self._fail("fmi2DoStep", self._status_error("fmi2DoStep", status),
                                     f"t = {t:.6g} s, h = {h:.6g} s")
                return
            try:
                s.fmi2DoStep(s.component, t, h, 1)
            except Exception as exc:
                raise self._fail("fmi2DoStep", exc, f"t = {t:.6g} s, h = {h:.6g} s") from exc

    def reset(self) -> None:
        name = "fmi3Reset" if self._fmi3 else "fmi2Reset"
        self._call(name, self._slave.reset)

    def terminate(self) -> None:
        name = "fmi3Terminate" if self._fmi3 else "fmi2Terminate"
        self._call(name, self._slave.terminate)

    def free(self) -> None:
        """Free the instance and unload the library (idempotent)."""
        s, self._slave = self._slave, None
        if s is not None:
            try:
                if self._instantiated:
                    s.freeInstance()
                else:
                    s.freeLibrary()
            except Exception:  # pragma: no cover - best effort on teardown
                pass
        self._cleanup_dir()

    def _cleanup_dir(self) -> None:
        if self._own_dir and self.unzipdir is not None:
            shutil.rmtree(self.unzipdir, ignore_errors=True)
            self.unzipdir = None

    # ------------------------------------------------------------------ FMU state
    def get_state(self) -> bytes:
        """The FMU's complete state, serialized (fmi2/fmi3 GetFMUstate + SerializeFMUstate).

        Needs ``canGetAndSetFMUstate`` and ``canSerializeFMUstate`` in the model description.
        """
        s = self._slave
        fmi3 = self._fmi3
        get, ser, free = (("getFMUState", "serializeFMUState", "freeFMUState") if fmi3 else
                          ("getFMUstate", "serializeFMUstate", "freeFMUstate"))
        try:
            state = getattr(s, get)()
            try:
                return bytes(getattr(s, ser)(state))
            finally:
                getattr(s, free)(state)
        except Exception as exc:
            raise self._fail(f"saving the FMU state ({get} + {ser})", exc) from exc

    def set_state(self, blob: bytes) -> None:
        """Restore a state from :meth:`get_state` (DeSerializeFMUstate + SetFMUstate)."""
        s = self._slave
        fmi3 = self._fmi3
        de, put, free = (("deserializeFMUState", "setFMUState", "freeFMUState") if fmi3 else
                         ("deSerializeFMUstate", "setFMUstate", "freeFMUstate"))
        try:
            state = getattr(s, de)(bytes(blob))
            try:
                getattr(s, put)(state)
            finally:
                getattr(s, free)(state)
        except Exception as exc:
            raise self._fail(f"restoring the FMU state ({de} + {put})", exc) from exc

    # ------------------------------------------------------------------ values
    def get_real(self, vrs: Sequence[int], n_values: int | None = None) -> np.ndarray:
        """Real / Float64 values of ``vrs`` as a float64 array (``n_values``: all their elements, FMI 3.0 arrays)."""
        vr, val, view = self._array("real", vrs, n_values)
        self._transfer("fmi3GetFloat64", "fmi2GetReal", vr, val, vrs, REAL_TYPES, c_fn=self._c_get)
        return view.copy()

    def set_real(self, vrs: Sequence[int], values, n_values: int | None = None) -> None:
        """Set Real / Float64 ``vrs`` to ``values`` (``n_values``: all their elements, FMI 3.0 arrays)."""
        vr, val, view = self._array("real", vrs, n_values)
        values = np.asarray(values, dtype=np.float64)
        if values.shape != (len(val),):
            raise FmuError(f"{self.info.label}: set_real got {values.size} values for {len(val)} "
                           f"({self._names(vrs, REAL_TYPES)})")
        view[:] = values
        self._transfer("fmi3SetFloat64", "fmi2SetReal", vr, val, vrs, REAL_TYPES, c_fn=self._c_set)

    def io(self, set_vrs: Sequence[int], get_vrs: Sequence[int]) -> "FmuStepIO":
        """A per-step binding: set Real ``set_vrs``, ``doStep``, get Real ``get_vrs`` in one call
        (:class:`FmuStepIO`), over buffers allocated once."""
        return FmuStepIO(self, set_vrs, get_vrs)

    def get_integer(self, vrs: Sequence[int], n_values: int | None = None) -> np.ndarray:
        vr, val, _ = self._array("int", vrs, n_values)
        self._transfer("fmi3GetInt32", "fmi2GetInteger", vr, val, vrs, INTEGER_TYPES, what="get integer")
        return np.array(list(val), dtype=np.int64)

    def set_integer(self, vrs: Sequence[int], values, n_values: int | None = None) -> None:
        vr, val, _ = self._array("int", vrs, n_values)
        val[:] = [int(v) for v in np.ravel(values)]
        self._transfer("fmi3SetInt32", "fmi2SetInteger", vr, val, vrs, INTEGER_TYPES, what="set integer")

    def set_boolean(self, vrs: Sequence[int], values, n_values: int | None = None) -> None:
        vr, val, _ = self._array("bool", vrs, n_values)
        val[:] = [bool(v) for v in np.ravel(values)]
        self._transfer("fmi3SetBoolean", "fmi2SetBoolean", vr, val, vrs, BOOLEAN_TYPES, what="set boolean")

    def _transfer(self, fmi3_name: str, fmi2_name: str, vr, val, vrs: Sequence[int], types,
                  what: str | None = None, c_fn=None) -> None:
        """Get or set ``val`` for ``vr`` through fmpy's ``fmi3_name`` (FMI 3.0, with the value count) or
        ``fmi2_name``, or through ``c_fn``, the same function of the binary called directly (ctypes,
        returns the status); a failure is an :class:`FmuError` saying ``what`` (default: the function
        called) and naming the variables ``vrs`` of ``types``."""
        s = self._slave
        if c_fn is not None:
            status = (c_fn(s.component, vr, len(vr), val, len(val)) if self._fmi3 else
                      c_fn(s.component, vr, len(vr), val))
            if status > 1:
                name = fmi3_name if self._fmi3 else fmi2_name
                raise self._fail(name, self._status_error(name, status), self._names(vrs, types)) from None
            return
        try:
            if self._fmi3:
                getattr(s, fmi3_name)(s.component, vr, len(vr), val, len(val))
            else:
                getattr(s, fmi2_name)(s.component, vr, len(vr), val)
        except Exception as exc:
            name = fmi3_name if self._fmi3 else fmi2_name
            raise self._fail(what or name, exc, self._names(vrs, types)) from exc

    def set_values(self, variables: Sequence[FmuVariable], values) -> None:
        """Set parameters or inputs of any supported type, by declared type: one call per type
        (elements of FMI 3.0 arrays are gathered into their arrays)."""
        pairs = list(zip(variables, values))
        for var, _ in pairs:
            if var.type not in REAL_TYPES + INTEGER_TYPES + BOOLEAN_TYPES:
                raise FmuError(f"{self.info.label}: variable {var.name!r} has type {var.type}; "
                               f"only Real/Float64, Integer/Int32 and Boolean can be set")
        for kind, types, conv in (("real", REAL_TYPES, float), ("int", INTEGER_TYPES, int),
                                  ("bool", BOOLEAN_TYPES, bool)):
            group = [(v, conv(x)) for v, x in pairs if v.type in types]
            if group:
                ValueAccess(self.info, [v for v, _ in group], kind).set(self, [x for _, x in group])


__all__ = ["FmuInfo", "FmuInstance", "FmuStepIO", "FmuVariable", "ValueAccess", "extract", "host_platform", "read_fmu",
           "validate_fmu", "REAL_TYPES", "INTEGER_TYPES", "BOOLEAN_TYPES"]
