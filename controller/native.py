"""The C core of the controller FMU as the Python controller's kernel (``kernel = "native"``).

One implementation for both: ``fmu/smcspo_controller/sources/smcspo_core.c``
(the numerical core of the controller FMU, no FMI in it) is compiled here
into a plain shared library and called through :mod:`ctypes`. The FMU and
:class:`controller.adaptive.AdaptiveController` then run the very same C
arithmetic, and that arithmetic follows the modular numpy kernel operation for
operation (``tests/test_controller_native.py`` finds the two bit-identical).

- :func:`build_library` compiles the core for ``n`` joints
  (``-DSMCSPO_MAX_JOINTS=n``, so every struct array is exactly ``n`` long) with
  ``gcc -O2 -shared -fPIC -ffp-contract=off -fno-fast-math`` (the FMU's rounding
  flags, ``fmu/smcspo_controller/CMakeLists.txt``), cached under
  ``<build>/native/`` by a hash of the C sources, the compiler name and the flags
  (``<build>`` is ``$SMCSPO_BUILD_DIR`` or ``<repo>/build``, the root
  :mod:`fmu.arm_build` uses); concurrent builds are serialised by a file lock.
- :class:`NativeStep` owns the C structs (parameters, state, inputs, outputs,
  cost ring) and numpy views on them; one step is one foreign call
  ``smcspo_step(buffers, k, t)`` with every pointer fixed at construction.

The compiler is looked up as ``$CC`` or ``gcc`` (then ``cc``). Without one,
:func:`build_library` raises :class:`common.errors.SmcspoError` saying
"install gcc: apt-get install gcc"; a library already in the cache loads
without a compiler.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from smcspo.common.buildcache import REPO_ROOT, build_root, compiler, file_lock
from smcspo.common.errors import SmcspoError

#: Bump when the build recipe changes, so cached libraries are rebuilt.
NATIVE_VERSION = "1"
#: The C sources shared with the controller FMU.
SOURCE_DIR = REPO_ROOT / "fmu" / "smcspo_controller" / "sources"
SOURCES = ("smcspo_core.c",)
HEADERS = ("smcspo_core.h",)
#: Compiler flags; the last three are the FMU's (IEEE double, no FMA contraction, no fast-math).
CFLAGS = ("-O2", "-shared", "-fPIC", "-std=gnu99", "-Wall", "-Wextra", "-ffp-contract=off", "-fno-fast-math")
INSTALL_HINT = "install gcc: apt-get install gcc"

# enumeration values of smcspo_core.h
_COST = {"es": 1, "ie": 2, "ise": 3, "tise": 4}
_OMEGA_UNIT = {"rad_per_sample": 1, "hz": 2}
_COST_UNIT = {"rad": 1, "deg": 2}
_ES_MODE = {"per_joint": 1, "shared": 2}
_ES_UPDATE = {"sample": 1, "cycle": 2}

#: Rows of :attr:`NativeStep.out`, the ``ControlOutput`` fields in order (``saturated`` apart).
OUT_FIELDS = ("tau", "tau_cmd", "lambda_d", "lambda_hat", "cost", "cost_hp",
              "xhat1", "xhat2", "xhat3", "psi_hat", "s_hat")
#: Rows of :attr:`NativeStep.S`, the state arrays of ``smcspo_state`` in order.
STATE_FIELDS = ("xhat1", "xhat2", "xhat3", "lambda_hat", "lambda_d", "zeta", "cost_prev",
                "cycle_sum", "cycle_minus", "cycle_frozen")


def _digest(n: int, cc_name: str) -> str:
    h = hashlib.sha256()
    h.update(f"native={NATIVE_VERSION};n={n};cc={cc_name};flags={' '.join(CFLAGS)};"
             f"platform={sys.platform}\n".encode())
    for name in SOURCES + HEADERS:
        path = SOURCE_DIR / name
        try:
            h.update(name.encode() + b"\0" + path.read_bytes() + b"\0")
        except OSError as exc:
            raise SmcspoError(f"the C sources of the native controller kernel are missing: cannot read {path} "
                              f"({exc}); use kernel='modular' or a source checkout of smcspo-cosim") from exc
    return h.hexdigest()[:16]


def library_path(n: int) -> Path:
    """Where the library for ``n`` joints is cached (the name carries the source hash)."""
    cc_name = os.environ.get("CC", "gcc")
    return build_root() / "native" / f"smcspo_core_n{n}_{_digest(n, cc_name)}.so"


def build_library(n: int, *, force: bool = False) -> Path:
    """Compile ``smcspo_core.c`` for ``n`` joints (cached); return the ``.so`` path.

    Raises
    ------
    SmcspoError
        No C compiler ("install gcc: apt-get install gcc"), or the compilation failed
        (with the compiler's last lines).
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise SmcspoError(f"n must be an integer >= 1, got {n!r}")
    n = int(n)
    lib = library_path(n)
    if lib.is_file() and not force:
        return lib
    cc = compiler()
    if cc is None:
        raise SmcspoError(f"cannot build the native controller kernel: no C compiler "
                          f"({os.environ.get('CC', 'gcc')}) on PATH; {INSTALL_HINT} "
                          f"(or use kernel='modular')")
    lib.parent.mkdir(parents=True, exist_ok=True)
    with file_lock(lib.parent / f"{lib.stem}.lock"):
        if lib.is_file() and not force:          # built by another process while we waited
            return lib
        tmp = lib.with_name(f"{lib.stem}.{os.getpid()}.tmp.so")
        cmd = [cc, *CFLAGS, f"-DSMCSPO_MAX_JOINTS={n}", f"-I{SOURCE_DIR}",
               *(str(SOURCE_DIR / s) for s in SOURCES), "-o", str(tmp), "-lm"]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
        except OSError as exc:
            raise SmcspoError(f"cannot run the C compiler {cc!r} ({exc}); {INSTALL_HINT}") from exc
        if proc.returncode != 0:
            tmp.unlink(missing_ok=True)
            tail = "\n".join((proc.stdout + "\n" + proc.stderr).strip().splitlines()[-20:])
            raise SmcspoError(f"building the native controller kernel failed (exit {proc.returncode}); "
                              f"command: {' '.join(cmd)}\nlast lines of its output:\n{tail}")
        os.replace(tmp, lib)
    return lib


@functools.lru_cache(maxsize=None)
def load_library(n: int) -> ctypes.CDLL:
    """Build (if needed) and load the core for ``n`` joints, with the argument types set."""
    path = build_library(n)
    try:
        lib = ctypes.CDLL(str(path))
    except OSError as exc:
        raise SmcspoError(f"cannot load the native controller kernel {path}: {exc}; delete it to rebuild") from exc
    vp = ctypes.c_void_p
    lib.smcspo_step.argtypes = [vp, ctypes.c_long, ctypes.c_double]
    lib.smcspo_step.restype = ctypes.c_int
    lib.smcspo_reset.argtypes = [vp, vp, vp]
    lib.smcspo_reset.restype = None
    lib.smcspo_validate.argtypes = [vp, ctypes.c_char_p, ctypes.c_ulong]
    lib.smcspo_validate.restype = ctypes.c_int
    return lib


def availability(n: int = 7) -> str | None:
    """None if the native kernel for ``n`` joints builds and loads here, else the reason (a message)."""
    try:
        load_library(n)
    except SmcspoError as exc:
        return str(exc)
    return None


@functools.lru_cache(maxsize=None)
def _structs(n: int):
    """ctypes mirrors of smcspo_core.h's structs compiled with ``SMCSPO_MAX_JOINTS = n``."""
    D = ctypes.c_double * n
    I = ctypes.c_int * n
    i, d, vp = ctypes.c_int, ctypes.c_double, ctypes.c_void_p

    class Params(ctypes.Structure):
        _fields_ = [("n_joints", i), ("dt", d), ("J", D), ("B", D), ("eps_o", D), ("eps_c", D),
                    ("tau_max", D), ("lambda_d_ini", D), ("es_enabled", i), ("es_mode", i),
                    ("shared_cost_joint", i), ("h", d), ("omega", d), ("omega_unit", i), ("alpha", d),
                    ("gamma", d), ("lambda_min", D), ("lambda_max", D), ("cost", i), ("cost_unit", i),
                    ("w1", d), ("w2", d), ("w3", d), ("window_samples", i),
                    ("lambda_start", d), ("t_start", d), ("fade_start", d), ("fade_end", d),
                    ("es_update", i), ("cycle_samples", i), ("cycle_offset", i), ("cycle_target", d),
                    ("cycle_settle", d), ("cycle_rearm", d)]

    class State(ctypes.Structure):
        _fields_ = [("k", ctypes.c_long), ("initialised", i)] + [(f, D) for f in STATE_FIELDS]

    class Inputs(ctypes.Structure):
        _fields_ = [(f, D) for f in ("q", "qd", "q_ref", "qd_ref", "qdd_ref")]

    class Outputs(ctypes.Structure):
        _fields_ = [("tau", D), ("tau_cmd", D), ("saturated", I)] + [(f, D) for f in OUT_FIELDS[2:]]

    class Buffers(ctypes.Structure):
        _fields_ = [(f, vp) for f in ("p", "s", "ring", "u", "y", "next", "f_new", "out")]

    return Params, State, Inputs, Outputs, Buffers


def _doubles(obj, field: str, rows: int, n: int) -> np.ndarray:
    """A (rows, n) float64 view starting at ``obj.<field>`` (``obj`` must outlive the view)."""
    off = getattr(type(obj), field).offset
    arr = (ctypes.c_double * (rows * n)).from_address(ctypes.addressof(obj) + off)
    return np.ctypeslib.as_array(arr).reshape(rows, n)


class NativeStep:
    """One controller step over ``n`` joints in C (``smcspo_step`` of ``smcspo_core.c``).

    Parameters
    ----------
    config : controller.adaptive.ControllerConfig
        Validated configuration (mapped to ``smcspo_params`` as the FMU maps it).
    es_in_c : bool
        Run (25)-(26) in C (the stock seeker). False: the C step keeps ``lambda_hat``
        and ``lambda_d`` and the caller adapts :attr:`lambda_hat` / :attr:`lambda_d`
        in place (a seeker subclass with its own ``adapt_rows``).

    Attributes (numpy views on the C structs, fixed for the object's life)
    ----------
    inputs : ndarray (5 n,)
        ``q, qd, q_ref, qd_ref, qdd_ref`` of the next sample, stacked.
    out : ndarray (11, n)
        Outputs of the last step, rows :data:`OUT_FIELDS` (overwritten by each step).
    S : ndarray (10, n)
        State rows :data:`STATE_FIELDS`; ``xhat`` (3, n), ``lambda_hat``, ``lambda_d``,
        ``zeta``, ``cost_prev`` and ``cycle`` (3, n: the rows of ``controller.es.EsState.cycle``)
        are views of it.
    ring : ndarray (n, N)
        Cost history, ``ring[j, (c_k + i) % N] = f(k - N + i)`` with ``c_k`` = :attr:`c_k`.
    """

    def __init__(self, config, *, es_in_c: bool = True) -> None:
        c = config
        self.n = n = int(c.n_joints)
        self.lib = lib = load_library(n)
        Params, State, Inputs, Outputs, Buffers = _structs(n)
        p = self.params = Params()
        p.n_joints = n
        p.dt = c.dt
        for name in ("J", "B", "eps_o", "eps_c", "tau_max", "lambda_d_ini", "lambda_min", "lambda_max"):
            getattr(p, name)[:] = [float(v) for v in getattr(c, name)]
        p.es_mode = _ES_MODE[c.es_mode]
        p.shared_cost_joint = 0 if c.shared_cost == "sum" else int(c.shared_cost) + 1
        p.h, p.omega, p.omega_unit = c.h, c.omega, _OMEGA_UNIT[c.omega_unit]
        p.alpha, p.gamma = c.alpha, c.gamma
        p.cost, p.cost_unit = _COST[c.cost], _COST_UNIT[c.cost_unit]
        p.w1, p.w2, p.w3 = c.weights
        p.window_samples = c.window_samples
        self._lambda_start = float(c.lambda_start)
        p.lambda_start, p.t_start = self._lambda_start, c.t_start
        p.fade_start, p.fade_end = c.fade_start, c.fade_end
        p.es_update = _ES_UPDATE[c.es_update]
        p.cycle_samples, p.cycle_offset, p.cycle_target = c.cycle_samples, c.cycle_offset, c.cycle_target
        p.cycle_settle, p.cycle_rearm = c.cycle_settle, c.cycle_rearm
        self.es_enabled = bool(c.es_enabled)
        self.set_es_in_c(es_in_c)
        msg = ctypes.create_string_buffer(512)
        if lib.smcspo_validate(ctypes.addressof(p), msg, len(msg)) != 0:
            raise SmcspoError(f"the native controller kernel rejects the configuration: {msg.value.decode()}")
        self.N = N = int(c.window_samples)
        self._es_cost = c.cost == "es"
        self.state, self._next, self._u, self._y = State(), State(), Inputs(), Outputs()
        self.ring = np.zeros((n, N))
        self._f_new = np.zeros(n)
        self.out = np.zeros((len(OUT_FIELDS), n))
        self.inputs = _doubles(self._u, "q", 5, n).reshape(-1)
        self.S = _doubles(self.state, "xhat1", len(STATE_FIELDS), n)
        self.xhat = self.S[0:3]
        self.lambda_hat, self.lambda_d, self.zeta, self.cost_prev = self.S[3:7]
        self.cycle = self.S[7:10]
        b = self._buffers = Buffers()
        addr = ctypes.addressof
        b.p, b.s, b.u, b.y, b.next = (addr(self.params), addr(self.state), addr(self._u), addr(self._y),
                                      addr(self._next))
        b.ring, b.f_new, b.out = self.ring.ctypes.data, self._f_new.ctypes.data, self.out.ctypes.data
        #: the foreign function and the one pointer a step passes: ``call(buffers, k, t) -> 0 | 1 | 2``
        self.call = lib.smcspo_step
        self.buffers = addr(b)
        self._pos0 = 0
        self.reset()

    def set_es_in_c(self, es_in_c: bool) -> None:
        """Whether (25)-(26) run in C (see the class parameters)."""
        self.es_in_c = bool(es_in_c)
        self.params.es_enabled = int(self.es_enabled and self.es_in_c)

    def set_startup_in_c(self, in_c: bool) -> None:
        """Whether the start-up schedule (item 11) runs in C (False: the caller runs it
        after its own (25)-(26), :func:`controller.smcspo.startup_transfer`)."""
        self.params.lambda_start = self._lambda_start if in_c else 0.0

    @property
    def initialised(self) -> bool:
        return bool(self.state.initialised)

    @property
    def c_k(self) -> int:
        """Steps since the last reset/set_state (indexes :attr:`ring`)."""
        return int(self.state.k)

    def reset(self, lambda_hat=None, lambda_d=None) -> None:
        """``smcspo_reset`` (observer uninitialised, ring zero); then ``lambda_hat``/``lambda_d`` if given."""
        self.lib.smcspo_reset(ctypes.addressof(self.params), ctypes.addressof(self.state), self.ring.ctypes.data)
        if lambda_hat is not None:
            self.lambda_hat[...] = lambda_hat
        if lambda_d is not None:
            self.lambda_d[...] = lambda_d
        self._pos0 = 0

    def cost_ring_state(self) -> tuple[np.ndarray, int]:
        """The cost history in :class:`controller.costs.WindowedCost`'s form ``(ring (N+1, n), pos)``.

        The slot ``pos`` (about to be overwritten, unused by the next step) is returned as 0.
        """
        N, n = self.N, self.n
        ring = np.zeros((N + 1, n))
        if self._es_cost:
            return ring, self._pos0
        ck = self.c_k
        pos = (self._pos0 + ck) % (N + 1)
        for i in range(N):
            ring[(pos + 1 + i) % (N + 1)] = self.ring[:, (ck + i) % N]
        return ring, pos

    def set_cost_ring_state(self, ring, pos: int) -> None:
        """Inverse of :meth:`cost_ring_state` (resets :attr:`c_k` to 0)."""
        N = self.N
        ring = np.asarray(ring, dtype=float)
        self.state.k = 0
        self._pos0 = int(pos)
        if self._es_cost:
            self.ring[...] = 0.0
            return
        for i in range(N):
            self.ring[:, i] = ring[(self._pos0 + 1 + i) % (N + 1)]
