"""A recorder in its own process: the sink of real-time runs.

Writing a recording is Python and Arrow work (about 33 ms per 250 steps on
this project's machine, 0.13 ms a step). In the orchestrator's process it
shares the GIL with the loop that must release each grant at its slot, and
the GIL knows no priorities: a real-time thread waits until the writer lets
go, so a run that records missed a deadline at every flush. In a process of
its own (at the normal scheduler) the writer takes nothing from the loop; the
loop's part is one ``send`` of each batch down a pipe.

:class:`ProcessSink` has the sink interface the orchestrator uses
(``log_steps``, ``log_step``, ``close``). The child builds the same
:class:`~orchestrator.recording.recorder.Recorder` ``open_sink`` would and
answers once it has created the file, so a bad path is still an error before
the run starts. If the orchestrator's process dies, the child reads the end of
the pipe and closes the recording with the steps it received and an error
status, so the file needs no ``smcspo recover``.
"""

from __future__ import annotations

import multiprocessing
import os
import signal

from smcspo.common.errors import RecordingError

#: How long ``close`` waits for the child to write the footer, s.
CLOSE_TIMEOUT_S = 60.0


def _child(conn, make) -> None:
    """Child process: build the recorder with ``make()``, log what arrives, close at the end."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))  # not the parent's SCHED_FIFO
    except (OSError, AttributeError):
        pass
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and then closes us
    try:
        rec = make()
    except BaseException as exc:  # noqa: BLE001 - reported to the parent, which raises it
        conn.send(("error", str(exc) if isinstance(exc, RecordingError) else f"{type(exc).__name__}: {exc}"))
        return
    conn.send(("ok", None))
    from smcspo.orchestrator.runtime.records import StepBlock, log_block

    error = None
    status = "error: the orchestrator's process ended without closing the recording"
    while True:
        try:
            item = conn.recv()
        except (EOFError, OSError):
            break
        if type(item) is tuple and item and item[0] == "close":
            status = item[1]
            break
        if error is not None:
            continue
        try:
            if type(item) is StepBlock:
                log_block(rec, item)
            else:
                rec.log_step(item)
        except BaseException as exc:  # noqa: BLE001 - reported at close
            error = f"{type(exc).__name__}: {exc}"
    try:
        rec.close(status=status)
    except BaseException as exc:  # noqa: BLE001
        error = error or f"{type(exc).__name__}: {exc}"
    try:
        conn.send(("closed", error))
    except (OSError, BrokenPipeError):
        pass


class ProcessSink:
    """Run ``make()`` (a callable returning a Recorder; it must pickle) in a child process and
    forward every step to it. Errors of the child's recorder are raised by :meth:`close`."""

    def __init__(self, make, path=None):
        self.path = path
        ctx = multiprocessing.get_context("spawn")  # never fork a process that runs Zenoh's threads
        self._conn, child_conn = ctx.Pipe(duplex=True)
        self._proc = ctx.Process(target=_child, args=(child_conn, make), name="smcspo-recorder", daemon=True)
        self._proc.start()
        child_conn.close()
        try:
            kind, detail = self._conn.recv()
        except (EOFError, OSError):
            kind, detail = "error", f"the recorder process exited with code {self._proc.exitcode}"
        if kind != "ok":
            self._proc.join(5.0)
            raise RecordingError(detail)
        self._send = self._conn.send
        self.log_steps = self._send  # the hot path: one pickle and one pipe write per batch
        self.log_step = self._send
        self._closed = False

    def close(self, status: str) -> None:
        if self._closed:
            return
        self._closed = True
        error = None
        try:
            self._send(("close", status))
            if self._conn.poll(CLOSE_TIMEOUT_S):
                kind, error = self._conn.recv()
            else:
                error = f"the recorder process did not finish within {CLOSE_TIMEOUT_S:.0f} s"
        except (EOFError, OSError, BrokenPipeError) as exc:
            error = f"the recorder process ended early ({type(exc).__name__}: {exc})"
        finally:
            self._proc.join(5.0)
            if self._proc.is_alive():
                self._proc.kill()
            self._conn.close()
        if error:
            raise RecordingError(f"recording {self.path}: {error}")
