"""Keeping time in real-time runs: an absolute-deadline pacer and the Linux settings that help it.

:class:`Pacer` releases step ``k`` at ``t_start + k dt`` on ``CLOCK_MONOTONIC``
(the clock of :func:`time.perf_counter` on Linux). It sleeps with
``clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`` from libc (Python 3.11 has
no ``time.clock_nanosleep``) until ``spin_s`` before the deadline, then spins
on the clock for the rest: an absolute deadline does not drift with the time a
step took, and the spin absorbs the kernel's wake-up latency. Without libc's
call it falls back to :func:`time.sleep` of the remaining time (relative, so
it is less exact) and the same spin.

:func:`enter_realtime` applies what Linux offers to every thread of the process, each
optional: ``SCHED_FIFO`` (or ``SCHED_RR``) at a given priority, ``mlockall``
(no page faults mid-run), CPU affinity, and a 1 ns timer slack
(``prctl(PR_SET_TIMERSLACK)``: the default 50 us slack delays every timed
wake-up of a normal thread), and a frozen heap (``gc.freeze``: the garbage
collector's full passes skip the objects set-up made). It never fails: it returns one line per setting
saying what was applied, or why not and what to do (e.g. run as root, or
grant ``CAP_SYS_NICE`` / raise ``ulimit -r``).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import sys
import time
from dataclasses import dataclass

_CLOCK_MONOTONIC = 1
_TIMER_ABSTIME = 1
_PR_SET_TIMERSLACK = 29
_MCL_CURRENT, _MCL_FUTURE = 1, 2


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


def _libc():
    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    except OSError:
        return None


_LIBC = _libc()


def _clock_nanosleep():
    """libc's ``clock_nanosleep`` (the GIL is released while it sleeps), or None."""
    fn = getattr(_LIBC, "clock_nanosleep", None) if _LIBC is not None else None
    if fn is None:
        return None
    fn.argtypes = (ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Timespec), ctypes.c_void_p)
    fn.restype = ctypes.c_int
    return fn


class Pacer:
    """Release step ``k`` at ``t_start + k dt`` (s, ``perf_counter`` clock).

    Parameters
    ----------
    dt : float
        Period, s.
    spin_s : float
        Sleep until this long before each deadline, then spin (s; 0: no spin).

    :meth:`wait` returns the wall time of the release; :attr:`lateness_s` (after
    the run) holds ``release - deadline`` per step, s.
    """

    def __init__(self, dt: float, spin_s: float = 100e-6):
        if not dt > 0:
            raise ValueError(f"dt must be > 0, got {dt!r}")
        self.dt = float(dt)
        self.spin_s = max(0.0, float(spin_s))
        self.t_start: float | None = None
        self._sleep = _clock_nanosleep()
        self._ts = _Timespec()
        self._late: list[float] = []
        self.method = "clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)" if self._sleep else "time.sleep"
        if time.get_clock_info("perf_counter").implementation not in ("clock_gettime(CLOCK_MONOTONIC)",):
            self._sleep = None  # perf_counter is another clock here: sleep relatively
            self.method = "time.sleep"

    def start(self, t_start: float | None = None) -> None:
        """Step 0's slot is ``t_start`` (s, ``perf_counter`` clock; default: the first :meth:`wait`)."""
        self.t_start = None if t_start is None else float(t_start)
        self._late.clear()

    def wait(self, k: int) -> float:
        """Block until step ``k``'s slot; return ``perf_counter()`` at the release."""
        if self.t_start is None:  # the first wait fixes the grid
            self.t_start = time.perf_counter() - k * self.dt
        return self.sleep_until(self.t_start + k * self.dt)

    def sleep_until(self, deadline: float) -> float:
        """Block until ``perf_counter() >= deadline`` (s); return ``perf_counter()`` at the release."""
        now = time.perf_counter
        wake = deadline - self.spin_s
        if now() < wake:
            if self._sleep is not None:
                ts = self._ts
                sec = int(wake)
                ts.tv_sec, ts.tv_nsec = sec, int((wake - sec) * 1e9)
                while self._sleep(_CLOCK_MONOTONIC, _TIMER_ABSTIME, ctypes.byref(ts), None) == 4:  # EINTR
                    pass
            else:
                time.sleep(max(0.0, wake - now()))
        t = now()
        while t < deadline:
            t = now()
        self._late.append(t - deadline)
        return t

    @property
    def lateness_s(self) -> list[float]:
        return list(self._late)


@dataclass(frozen=True)
class RealtimeSettings:
    """What :func:`enter_realtime` tries (each can be switched off)."""

    policy: str = "fifo"          # "fifo", "rr" or "none"
    priority: int = 50            # 1..99 for SCHED_FIFO / SCHED_RR
    lock_memory: bool = True      # mlockall(MCL_CURRENT | MCL_FUTURE)
    cpu: int | None = None        # pin the calling thread to this CPU (None: leave it)
    timer_slack_ns: int | None = 1
    freeze_heap: bool = True      # gc.collect() then gc.freeze(): no full collection of the set-up's objects mid-run
    switch_interval_s: float | None = 2e-4  # sys.setswitchinterval: how long a thread waits for the GIL


def enter_realtime(settings: RealtimeSettings = RealtimeSettings()) -> list[str]:
    """Apply ``settings`` to the calling thread/process; return one note per setting (never raises)."""
    notes: list[str] = []
    pol = settings.policy.lower()
    if pol in ("fifo", "rr"):
        policy = os.SCHED_FIFO if pol == "fifo" else os.SCHED_RR
        name = "SCHED_FIFO" if pol == "fifo" else "SCHED_RR"
        try:
            # every thread of the process, those that exist (BLAS, PyBullet) and those started later
            # (Zenoh's rx/tx/net threads carry every message of the lock-step: left at SCHED_OTHER
            # they queue behind any other work on the machine); so no SCHED_RESET_ON_FORK, which
            # would also reset new threads. Subprocesses inherit it and ask for their own anyway.
            param = os.sched_param(settings.priority)
            os.sched_setscheduler(0, policy, param)
            for tid in _thread_ids():
                try:
                    os.sched_setscheduler(tid, policy, param)
                except OSError:  # a thread that ended meanwhile
                    pass
            notes.append(f"{name} priority {settings.priority}: applied")
        except (OSError, AttributeError) as exc:
            notes.append(f"{name} priority {settings.priority}: not permitted ({exc}); run as root or grant "
                         f"CAP_SYS_NICE (or raise `ulimit -r`); the run keeps the normal scheduler")
    elif pol != "none":
        notes.append(f"scheduler policy {settings.policy!r} unknown (use fifo, rr or none): not changed")
    if settings.lock_memory:
        fn = getattr(_LIBC, "mlockall", None) if _LIBC is not None else None
        if fn is None:
            notes.append("mlockall: not available here; memory may be paged")
        elif fn(_MCL_CURRENT | _MCL_FUTURE) != 0:
            err = ctypes.get_errno()
            notes.append(f"mlockall: not permitted ({os.strerror(err)}); run as root or raise `ulimit -l`")
        else:
            notes.append("mlockall(MCL_CURRENT | MCL_FUTURE): applied")
    if settings.cpu is not None:
        try:
            os.sched_setaffinity(0, {settings.cpu})
            notes.append(f"CPU affinity {settings.cpu}: applied")
        except (OSError, ValueError) as exc:
            notes.append(f"CPU affinity {settings.cpu}: not applied ({exc}); the CPUs allowed are "
                         f"{sorted(os.sched_getaffinity(0))}")
    if settings.timer_slack_ns is not None:
        fn = getattr(_LIBC, "prctl", None) if _LIBC is not None else None
        if fn is None or fn(_PR_SET_TIMERSLACK, ctypes.c_ulong(settings.timer_slack_ns), 0, 0, 0) != 0:
            notes.append("timer slack: not changed (prctl unavailable)")
        else:
            notes.append(f"timer slack {settings.timer_slack_ns} ns: applied")
    if settings.switch_interval_s is not None:
        # The GIL knows no priorities: a real-time thread that wants it waits for the holder (the
        # recorder's writer, say) to let go, 5 ms by default, more than a slot. 0.2 ms bounds that.
        sys.setswitchinterval(settings.switch_interval_s)
        notes.append(f"GIL switch interval {settings.switch_interval_s * 1e6:.0f} us: applied")
    if settings.freeze_heap:
        # A full (generation 2) collection walks every tracked object: 2-5 ms with the imports of a
        # participant, longer than a step's slot. Frozen, the set-up's objects are never walked again;
        # what the run allocates is still collected.
        freeze_heap()
        notes.append(f"gc.freeze() of {gc.get_freeze_count()} set-up objects: applied")
    return notes


def freeze_heap() -> None:
    """Collect, then freeze every object made so far (``gc.freeze``): call it right before a
    real-time loop, after set-up (plant, controller, transport) made its objects."""
    gc.collect()
    gc.freeze()


def _thread_ids() -> list[int]:
    """Thread ids of this process (Linux ``/proc/self/task``; empty elsewhere)."""
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except (OSError, ValueError):
        return []


def leave_realtime() -> None:
    """Back to the normal scheduler and unlocked memory (best effort)."""
    for tid in [0, *_thread_ids()]:
        try:
            os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
        except (OSError, AttributeError):
            pass
    fn = getattr(_LIBC, "munlockall", None) if _LIBC is not None else None
    if fn is not None:
        fn()
    gc.unfreeze()
    sys.setswitchinterval(0.005)


def jitter_summary(lateness_s) -> dict:
    """p50/p99/max of release lateness, us, and the count."""
    import numpy as np

    x = np.asarray(lateness_s, dtype=float) * 1e6
    if x.size == 0:
        return {}
    return {"p50_us": float(np.percentile(x, 50)), "p99_us": float(np.percentile(x, 99)),
            "max_us": float(x.max()), "count": int(x.size)}
