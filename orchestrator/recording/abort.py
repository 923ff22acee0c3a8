"""The abort paths of open recordings (:class:`~orchestrator.recording.recorder.Recorder`): the
``atexit`` hook that closes every open recorder when the interpreter exits, and the SIGTERM/SIGINT
handling that turns the signal into an exception at a safe point, so that ``with``/``finally``
blocks, and with them ``Recorder.close``, still write a complete file.
"""

from __future__ import annotations

import atexit
import os
import signal
import threading
import weakref
from types import FrameType
from typing import Any

_OPEN: weakref.WeakSet = weakref.WeakSet()  # the Recorders open in this process


_SIG_LOCK = threading.Lock()


_SAVED_HANDLERS: dict[int, Any] = {}


_PENDING_SIGNAL: list[int] = []


def _busy() -> bool:
    return any(r._busy for r in list(_OPEN))


def _raise_for_signal(signum: int) -> None:
    if signum == signal.SIGINT:
        raise KeyboardInterrupt
    raise SystemExit(128 + signum)


def _on_signal(signum: int, frame: FrameType | None) -> None:
    """SIGTERM/SIGINT while a recording is open: unwind at a safe point.

    The signal becomes an exception (``SystemExit(143)`` for SIGTERM,
    ``KeyboardInterrupt`` for SIGINT) so ``with``/``finally`` blocks, and with
    them :meth:`Recorder.close`, run. If it arrives while a recorder is
    closing, it is raised once the file is complete.
    """
    if not any(not r._closed for r in list(_OPEN)):
        # No recording open any more: behave as the interpreter's default would.
        if signum == signal.SIGINT:
            raise KeyboardInterrupt
        signal.signal(signum, signal.SIG_DFL)
        os.kill(os.getpid(), signum)
        return
    if _busy():
        _PENDING_SIGNAL.append(signum)
        return
    _raise_for_signal(signum)


def _install_signal_handlers() -> None:
    if threading.current_thread() is not threading.main_thread():
        return
    with _SIG_LOCK:
        if _SAVED_HANDLERS:
            return
        for signum, default in ((signal.SIGTERM, signal.SIG_DFL), (signal.SIGINT, signal.default_int_handler)):
            current = signal.getsignal(signum)
            # Only replace the interpreter's defaults: a handler the orchestrator
            # installed itself stays in charge.
            if current is default:
                _SAVED_HANDLERS[signum] = current
                signal.signal(signum, _on_signal)


def _restore_signal_handlers() -> None:
    if threading.current_thread() is not threading.main_thread():
        return
    with _SIG_LOCK:
        if any(not r._closed for r in list(_OPEN)):
            return
        for signum, previous in list(_SAVED_HANDLERS.items()):
            if signal.getsignal(signum) is _on_signal:
                signal.signal(signum, previous)
            del _SAVED_HANDLERS[signum]


_ATEXIT_REGISTERED = False


def _register_atexit() -> None:
    """Register :func:`_close_open_recorders` once, after Rerun is imported.

    ``atexit`` runs hooks last-registered-first: registering after Rerun's own
    shutdown hook makes ours run before it, while the file sink still works.
    """
    global _ATEXIT_REGISTERED
    if not _ATEXIT_REGISTERED:
        atexit.register(_close_open_recorders)
        _ATEXIT_REGISTERED = True


def _close_open_recorders() -> None:  # pragma: no cover - exercised in subprocess tests
    for rec in list(_OPEN):
        try:
            rec.close(status="aborted: interpreter exited before close()")
        except Exception:  # noqa: BLE001 - best effort at exit
            pass
