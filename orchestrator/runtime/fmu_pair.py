"""The fast path's native loop for an FMU controller with an FMU plant (``fmu_pair.c``).

When both participants are FMI 2.0 FMUs run through :mod:`plant.fmi` (our
``FmuController`` and an ``FmuPlant``) and nothing Python-side has to run per
step (no plant hook, no actuation delay, no pacing),
:func:`orchestrator.runtime.inprocess.run_fast` hands each block of steps to
one C call: the same FMI calls with the same values in the same order as its
Python loop (so the same trajectory bit for bit), the same checks (every
sample and command value finite, ``saturated`` from ``tau != tau_cmd``), the
same records, and no Python per step. A failure is reported back to the
plant's or the controller's adapter, which raises the error it would have
raised itself.

The library is compiled on first use with the project's C compiler and cached
under the build root (as the native controller kernel is, keyed by a hash of
the source and flags); without a compiler the Python loop runs instead.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import subprocess
from pathlib import Path

from smcspo.common.buildcache import build_root, compiler, file_lock
from smcspo.common.errors import SmcspoError

SOURCE = Path(__file__).with_name("fmu_pair.c")
CFLAGS = ("-O2", "-shared", "-fPIC", "-std=gnu99", "-Wall", "-Wextra", "-ffp-contract=off", "-fno-fast-math")

#: Return codes of ``smcspo_fmu_pair_block`` -> (participant, what failed)
STOPS = {1: ("plant", "sample"), 2: ("controller", "set"), 3: ("controller", "step"), 4: ("controller", "get"),
         5: ("controller", "command"), 6: ("plant", "set"), 7: ("plant", "step"), 8: ("plant", "get")}


class _FmuIO(ctypes.Structure):
    _fields_ = [("component", ctypes.c_void_p), ("set_real", ctypes.c_void_p), ("get_real", ctypes.c_void_p),
                ("do_step", ctypes.c_void_p), ("in_vr", ctypes.c_void_p), ("n_in", ctypes.c_size_t),
                ("in_buf", ctypes.c_void_p), ("out_vr", ctypes.c_void_p), ("n_out", ctypes.c_size_t),
                ("out_buf", ctypes.c_void_p)]


def library_path() -> Path:
    h = hashlib.sha256(SOURCE.read_bytes() + " ".join(CFLAGS).encode()).hexdigest()[:16]
    return build_root() / "native" / f"fmu_pair-{h}.so"


@functools.lru_cache(maxsize=None)
def load_library() -> ctypes.CDLL:
    """Build (cached) and load the native loop; raises :class:`SmcspoError` if it cannot."""
    lib = library_path()
    if not lib.is_file():
        cc = compiler()
        if cc is None:
            raise SmcspoError("no C compiler for the native FMU loop (install gcc: apt-get install gcc)")
        lib.parent.mkdir(parents=True, exist_ok=True)
        with file_lock(lib.parent / f"{lib.stem}.lock"):
            if not lib.is_file():
                tmp = lib.with_name(f"{lib.stem}.{os.getpid()}.tmp.so")
                cmd = [cc, *CFLAGS, str(SOURCE), "-o", str(tmp), "-lm"]
                proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
                if proc.returncode != 0:
                    tmp.unlink(missing_ok=True)
                    raise SmcspoError(f"building the native FMU loop failed: {' '.join(cmd)}\n{proc.stderr[-2000:]}")
                os.replace(tmp, lib)
    try:
        so = ctypes.CDLL(str(lib))
    except OSError as exc:
        raise SmcspoError(f"cannot load the native FMU loop {lib}: {exc}; delete it to rebuild") from exc
    vp, i, l, d = ctypes.c_void_p, ctypes.c_int, ctypes.c_long, ctypes.c_double
    pi = ctypes.POINTER(ctypes.c_int)
    so.smcspo_fmu_pair_block.argtypes = [vp, vp, i, l, i, l, d, vp, i, vp, vp, i, vp, vp, vp, pi, pi, pi]
    so.smcspo_fmu_pair_block.restype = ctypes.c_int
    return so


def _io_struct(io) -> _FmuIO:
    b = io.c_binding()
    return _FmuIO(b["component"], b["set_real"], b["get_real"], b["do_step"], b["in_vr"], b["n_in"],
                  b["in_buf"], b["out_vr"], b["n_out"], b["out_buf"])


class FmuPairLoop:
    """Blocks of lock-step steps of ``controller`` and ``plant`` in C (see the module docstring)."""

    def __init__(self, lib, plant, controller, pstep, cio, n: int, dt: float, n_steps: int):
        self.lib, self.plant, self.controller = lib, plant, controller
        pio, self._lo, self._hi, self._tau_out = pstep
        self._c, self._p = _io_struct(cio), _io_struct(pio)
        self._keep = (pio, cio)
        self.n, self.dt, self.n_steps = n, dt, n_steps
        self._done, self._status, self._psteps = ctypes.c_int(), ctypes.c_int(), ctypes.c_int()

    @classmethod
    def maybe(cls, plant, controller, n: int, dt: float, n_steps: int):
        """The loop for this pair, or None when either is not a native-capable FMU adapter."""
        # the objects' own classes: never through a wrapper's __getattr__ (faults, imperfections)
        ps = getattr(plant, "native_stepper") if getattr(type(plant), "native_stepper", None) else None
        cs = getattr(controller, "native_stepper") if getattr(type(controller), "native_stepper", None) else None
        if ps is None or cs is None:
            return None
        pstep, cio = ps(), cs()
        if pstep is None or cio is None or getattr(controller, "next_k", None) != 0:
            return None
        if len(cio.inputs) != 5 * n or len(cio.outputs) != 11 * n or len(pstep[0].inputs) != n:
            return None
        try:
            lib = load_library()
        except SmcspoError:
            return None  # no compiler: the Python loop runs
        return cls(lib, plant, controller, pstep, cio, n, dt, n_steps)

    def block(self, k0: int, m: int, rows, nxt, grant_wall, done_wall):
        """Steps ``k0 .. k0+m-1`` (rows ``(m, rec)`` with ``t`` and the reference filled; ``nxt``
        sample ``k0`` in, the next out; wall-time arrays of the run). Returns ``(done, stop)``:
        ``stop`` None, or ``(role, what, exception)`` for the step after the ``done`` complete ones
        (``exception`` the adapter's own error for a failed FMI call, else None)."""
        r = self.lib.smcspo_fmu_pair_block(
            ctypes.byref(self._c), ctypes.byref(self._p), self.n, k0, m, self.n_steps, self.dt,
            rows.ctypes.data, rows.shape[1], self._lo.ctypes.data, self._hi.ctypes.data, int(self._tau_out),
            nxt.ctypes.data, grant_wall.ctypes.data + 8 * k0, done_wall.ctypes.data + 8 * k0,
            ctypes.byref(self._done), ctypes.byref(self._status), ctypes.byref(self._psteps))
        done, status, psteps = self._done.value, self._status.value, self._psteps.value
        c_steps = done + (1 if r in (5,) else 0)  # a non-finite command: the controller did step
        if r == 0:
            self.controller.native_advanced(done)
            self.plant.native_advanced(psteps)
            return done, None
        role, what = STOPS[r]
        exc = None
        try:
            if role == "controller" and what != "command":
                self.controller.native_advanced(c_steps, what, status)
            else:
                self.controller.native_advanced(c_steps)
            if role == "plant" and what != "sample":
                self.plant.native_advanced(psteps, what, status)
            else:
                self.plant.native_advanced(psteps)
        except SmcspoError as e:
            exc = e
        return done, (role, what, exc)
