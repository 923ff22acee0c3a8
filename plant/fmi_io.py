"""The per-step exchange with a running FMU (an :class:`~plant.fmi.FmuInstance`): :class:`FmuStepIO`
(set the inputs, doStep, get the outputs as one call, and the C binding the native loops use) and
:class:`ValueAccess` (the variables of a mapping set and read, Real, Integer or Boolean).
"""

from __future__ import annotations

import ctypes
from collections.abc import Sequence

import numpy as np

from smcspo.common.errors import FmuError
from smcspo.plant.fmi_model import REAL_TYPES, FmuInfo, FmuVariable


class FmuStepIO:
    """One communication step of an :class:`FmuInstance` as one call: set inputs, doStep, get outputs.

    :attr:`inputs` and :attr:`outputs` are float64 views of the C arrays handed to
    ``fmi2SetReal``/``fmi2GetReal`` (``fmi3SetFloat64``/``fmi3GetFloat64``): write the
    inputs into ``inputs``, call :meth:`step`, read ``outputs`` (valid until the next
    step). The same C calls, in the same order, as :meth:`FmuInstance.set_real`,
    :meth:`FmuInstance.do_step`, :meth:`FmuInstance.get_real`, and the same errors
    (:class:`common.errors.FmuError` naming the call, the variables or the time).
    """

    def __init__(self, inst, set_vrs: Sequence[int], get_vrs: Sequence[int]):
        self._inst = inst
        self._set_vrs, self._get_vrs = list(set_vrs), list(get_vrs)
        self._svr, sval, self.inputs = inst._array("real", self._set_vrs)
        self._gvr, gval, self.outputs = inst._array("real", self._get_vrs)
        if self._set_vrs == self._get_vrs:
            raise FmuError(f"{inst.info.label}: an FmuStepIO needs different input and output variables")
        self._sval, self._gval = sval, gval
        self._ns, self._ng = len(self._set_vrs), len(self._get_vrs)
        # FMI 2.0 with fmpy's C functions bound: the three calls directly (FMI 3.0: through the instance)
        self._fast = (not inst._fmi3 and inst._c_set is not None and inst._c_get is not None
                      and inst._c_step is not None)
        self._comp = inst._slave.component

    @property
    def native(self) -> bool:
        """True when the three C functions are bound (FMI 2.0): :meth:`c_binding` is available."""
        return self._fast

    def c_binding(self) -> dict:
        """The C view of this binding for a native loop: the component, the addresses of
        ``fmi2SetReal``/``fmi2GetReal``/``fmi2DoStep``, the value-reference and value arrays
        (kept alive by this object). Only when :attr:`native`."""
        if not self._fast:
            raise FmuError(f"{self._inst.info.label}: no native binding (FMI 3.0 or fmpy without _functions)")
        inst = self._inst
        addr = lambda fn: ctypes.cast(fn, ctypes.c_void_p).value  # noqa: E731
        return {"component": self._comp, "set_real": addr(inst._c_set), "get_real": addr(inst._c_get),
                "do_step": addr(inst._c_step), "in_vr": ctypes.addressof(self._svr), "n_in": self._ns,
                "in_buf": ctypes.addressof(self._sval), "out_vr": ctypes.addressof(self._gvr), "n_out": self._ng,
                "out_buf": ctypes.addressof(self._gval)}

    def raise_failed(self, call: str, status: int, t: float, h: float) -> None:
        """Raise the :class:`FmuError` :meth:`step` raises when ``call`` ("set", "step" or "get")
        returned ``status`` in a native loop."""
        inst = self._inst
        if call == "set":
            raise inst._fail("fmi2SetReal", inst._status_error("fmi2SetReal", status),
                             inst._names(self._set_vrs, REAL_TYPES))
        if call == "step":
            raise inst._fail("fmi2DoStep", inst._status_error("fmi2DoStep", status), f"t = {t:.6g} s, h = {h:.6g} s")
        raise inst._fail("fmi2GetReal", inst._status_error("fmi2GetReal", status),
                         inst._names(self._get_vrs, REAL_TYPES))

    def step(self, t: float, h: float) -> None:
        """Set :attr:`inputs`, step ``[t, t + h]`` (s), fill :attr:`outputs`."""
        inst = self._inst
        if self._fast:
            comp = self._comp
            status = inst._c_set(comp, self._svr, self._ns, self._sval)
            if status > 1:
                raise inst._fail("fmi2SetReal", inst._status_error("fmi2SetReal", status),
                                 inst._names(self._set_vrs, REAL_TYPES))
            status = inst._c_step(comp, t, h, 1)
            if status > 1:
                raise inst._fail("fmi2DoStep", inst._status_error("fmi2DoStep", status),
                                 f"t = {t:.6g} s, h = {h:.6g} s")
            status = inst._c_get(comp, self._gvr, self._ng, self._gval)
            if status > 1:
                raise inst._fail("fmi2GetReal", inst._status_error("fmi2GetReal", status),
                                 inst._names(self._get_vrs, REAL_TYPES))
            return
        inst.set_real(self._set_vrs, self.inputs.copy())
        inst.do_step(t, h)
        self.outputs[:] = inst.get_real(self._get_vrs)


class ValueAccess:
    """Get or set a list of variables in one FMI call: scalars and elements of FMI 3.0 arrays alike.

    ``variables`` come from :meth:`FmuInfo.variable` (``q[2]`` may be a scalar or
    element 2 of the array ``q``). The call passes each array once, whole:
    :meth:`get` picks the requested elements, :meth:`set` writes the array's
    other elements with their start values. With scalars only it is a plain
    get/set of the value references (no copy).
    """

    def __init__(self, info: FmuInfo, variables: Sequence[FmuVariable], kind: str = "real"):
        vrs: list[int] = []
        offset: dict[int, int] = {}
        fill: list[float] = []
        index: list[int] = []
        for v in variables:
            if v.value_reference not in offset:
                offset[v.value_reference] = len(fill)
                vrs.append(v.value_reference)
                base = info.variables.get(v.name.split("[")[0]) if v.element is not None else None
                fill.extend((base or v).start_values() if v.element is not None else [0.0] * v.size)
            index.append(offset[v.value_reference] + (v.element or 0))
        if len(set(index)) != len(index):
            raise FmuError(f"{info.label}: a variable is listed twice ({', '.join(v.name for v in variables)})")
        self.kind = kind
        self.vrs = vrs
        self.n_values = len(fill)
        self.index = np.array(index, dtype=np.intp)
        self.identity = self.n_values == len(vrs) == len(index) and list(index) == list(range(len(index)))
        self._fill = np.array(fill, dtype=float)

    def get(self, inst) -> np.ndarray:
        if self.kind != "real":
            flat = inst.get_integer(self.vrs, self.n_values)
            return flat if self.identity else flat[self.index]
        flat = inst.get_real(self.vrs, self.n_values)
        return flat if self.identity else flat[self.index]

    def set(self, inst, values) -> None:
        if self.identity:
            flat = values
        else:
            flat = self._fill.copy()
            flat[self.index] = np.asarray(values, dtype=float)
        if self.kind == "real":
            inst.set_real(self.vrs, flat, self.n_values)
        elif self.kind == "int":
            inst.set_integer(self.vrs, flat, self.n_values)
        else:
            inst.set_boolean(self.vrs, flat, self.n_values)


