"""The lock-step orchestrator: owns the clock, checks every step, records every step.

Step ``k`` exists only once the orchestrator has granted it (``GRANT g``
allows every step up to ``g``). The plant publishes ``SAMPLE k`` when it holds
a grant for ``k`` and (for ``k > 0``) ``COMMAND k-1``; the controller answers
``SAMPLE k`` with ``COMMAND k``.

Off the critical path, yet authoritative: the orchestrator subscribes to
neither SAMPLE nor COMMAND. The plant, which produces every SAMPLE and
receives every COMMAND, reports both halves of each completed step in one
OBSERVATION batch of at most ``report_every`` steps (see
:class:`~orchestrator.runtime.participants.PlantParticipant`). The orchestrator checks
every step of every batch (next step, no gap or duplicate, within the grant,
``t_k = k dt``, finite, by the codec: run tag, length, ``saturated``), records
it, and only then grants further: after checking step ``e`` it grants up to
``e + grant_window``, so the plant is never more than ``grant_window`` steps
ahead of the checks. Each step's critical path is one plant-controller round
trip plus one plant step plus one controller step.

Rejected messages are counted (:attr:`RunResult.rejected`) and never end the
run. A participant whose liveliness token vanishes, who reports an error
(ABORT), or who lets ``step_deadline_s`` pass without a batch that advances
the run ends it with a :class:`~common.errors.ParticipantError` naming it
and the step (the batch's ``produced`` tells whether the plant or the
controller is late); the orchestrator then publishes ABORT so the other
participant shuts down, takes the partial batch the plant flushes, and closes
the recorder with the steps completed so far.
"""

from __future__ import annotations

import collections
import time
from typing import Callable

import numpy as np

from smcspo.common.errors import ParticipantError, ProtocolError, SmcspoError
from smcspo.orchestrator.runtime.protocol import Codec, EndCode, Hello, Keys, MessageKind, Rejections, Role
from smcspo.orchestrator.runtime.transport import Delivery, Presence, Transport
from smcspo.orchestrator.runtime.orchestrator_config import (  # noqa: F401 - re-exported
    BackgroundSink, ListSink, OrchestratorConfig, RecordSink, RunResult,
)
from smcspo.orchestrator.runtime.orchestrator_startup import SCENARIO_GRACE_S, StartupMixin  # noqa: F401 - re-exported
from smcspo.orchestrator.runtime.orchestrator_steps import StepChecksMixin


class Orchestrator(StartupMixin, StepChecksMixin):
    """Drives one run over a :class:`~orchestrator.runtime.transport.Transport`.

    Parameters
    ----------
    transport : Transport
        The orchestrator's own endpoint.
    config : OrchestratorConfig
    sink : RecordSink, optional
        Receives a :class:`StepRecord` for every completed step, then
        ``close(status)``. Wrap slow sinks in :class:`BackgroundSink`.
    progress : callable, optional
        ``progress(steps_done, n_steps)``, called about every 500 steps.
    log : callable, optional
        ``log(message)`` for human-readable notes (stderr by default: nothing).
    startup_check : callable, optional
        Polled while waiting for the participants: returns a reason to give
        up (e.g. "plant exited with code 2") or None.
    """
    def __init__(self, transport: Transport, config: OrchestratorConfig,
                 sink: RecordSink | None = None,
                 progress: Callable[[int, int], None] | None = None,
                 log: Callable[[str], None] | None = None,
                 startup_check: Callable[[], str | None] | None = None, pacer=None):
        self.startup_check = startup_check
        self.pacer = pacer  # kept for the API; realtime runs are paced by the plant (PlantParticipant)
        if config.n_steps < 1:
            raise ParticipantError(f"n_steps must be >= 1, got {config.n_steps}")
        self.transport = transport
        self.config = config
        self.sink = sink
        self.progress = progress
        self.log = log or (lambda msg: None)
        self.keys = Keys(config.run_id)
        self.codec = Codec(config.run_id, config.n_joints, Role.ORCHESTRATOR)
        self.rejections = Rejections()
        self.rejected = self.rejections.counts
        self.hellos: dict[Role, Hello] = {}
        #: role -> transport id of the session admitted to it (its first accepted HELLO)
        self.sender_ids: dict[Role, str] = {}
        #: role -> ids of the other sessions that claimed it (refused; counted in the summary)
        self.refused: dict[Role, set] = {}
        self._done = 0
        self._present: set[str] = set()
        self._pending: collections.deque = collections.deque()
        #: sender id -> the scenario description it published last (Keys.scenario, before its HELLO)
        self._scenarios: dict[str, bytes] = {}

    # ------------------------------------------------------------------ helpers
    def _reject(self, exc: ProtocolError) -> None:
        if self.rejections.add(exc) <= 5:
            self.log(f"orchestrator: rejected message: {exc}")

    # ------------------------------------------------------------------ run
    def run(self) -> RunResult:
        """Start when both participants said hello, run every step, end; never raises for a failed run.

        Returns a :class:`RunResult`; ``result.error`` is a ParticipantError
        when the run ended early (the steps completed before it are in the result
        and were given to the sink).
        """
        tr, keys = self.transport, self.keys
        pending = self._pending
        wake = tr.wake

        def observe(key: str, payload: bytes, sender: str) -> None:  # Zenoh receive thread: append, wake
            pending.append((payload, sender))
            if len(pending) == 1:
                wake()

        tr.subscribe(keys.observation, observe, with_sender=True)
        for r in (Role.PLANT, Role.CONTROLLER):
            for key in (keys.scenario(r), keys.hello(r), keys.abort(r)):
                tr.subscribe(key)
        if not getattr(tr, "secure", False):  # (secure mode's rules have no version-2 key)
            tr.subscribe(keys.legacy_hello)
        tr.watch_presence(keys.alive_all)
        self._control = tr.publisher(keys.control, identify=True, critical=True)
        self._grant = tr.publisher(keys.grant, identify=True)
        token = tr.declare_presence(keys.alive(Role.ORCHESTRATOR))
        try:
            return self._run()
        finally:
            token.undeclare()

    def _fail(self, code: EndCode, role: Role, step: int, message: str) -> ParticipantError:
        err = ParticipantError(message)
        err.code, err.role, err.step = code, role, step
        try:
            self._control(self.codec.end(step, step * self.config.dt, code, role, message, abort=True))
        except SmcspoError:
            pass
        return err

    def _linger(self, timeout: float = 3.0) -> None:
        """After END/ABORT: wait (bounded) until the participants' tokens are gone, so END is not lost
        because the orchestrator's session closed first."""
        keys = self.keys
        alive = {keys.alive(Role.PLANT), keys.alive(Role.CONTROLLER)} & self._present
        deadline = time.monotonic() + timeout
        while alive:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return
            ev = self.transport.recv(remaining)
            if type(ev) is Presence and not ev.alive:
                alive.discard(ev.key)
            elif type(ev) is Delivery and ev.key == keys.observation:
                self._pending.append((ev.payload, ev.sender))
            while self._pending and self._done < self.config.n_steps and hasattr(self, "_decode"):
                self._take(*self._pending.popleft(), time.perf_counter())  # a partial batch flushed on ABORT

    def _on_abort(self, payload: bytes, step: int, sender: str = "",
                  key_role: Role | None = None) -> ParticipantError | None:
        """An ABORT ends the run only if it decodes, is on the key of the participant it names and
        comes from the session admitted to that role."""
        try:
            m = self.codec.decode(payload, MessageKind.ABORT)
            if m.role not in (Role.PLANT, Role.CONTROLLER):
                raise ProtocolError(f"ABORT naming role {m.role.name}, not a participant")
            if key_role is not None:
                self._check_key_role(m.role, key_role, "ABORT")
            if m.role not in self.sender_ids:
                raise ProtocolError(f"ABORT from {m.role.name}, which has not said HELLO")
            self._check_sender(m.role, sender, "ABORT")
        except ProtocolError as exc:
            self._reject(exc)
            return None
        return self._fail(EndCode.PARTICIPANT_ERROR, m.role, m.step,
                          f"{m.role.label} failed at step {m.step}: {m.reason}")

    def _run(self) -> RunResult:
        cfg = self.config
        N, n, dt = cfg.n_steps, cfg.n_joints, cfg.dt
        Q = np.zeros((N, n))
        QREF = np.zeros((N, n))
        LAM = np.zeros((N, n))
        self._XH1 = XH1 = np.zeros((N, n))
        self._COST = COST = np.zeros((N, n))
        self._LAT = np.zeros(N)
        grant_wall = np.zeros(N)
        done_wall = np.zeros(N)
        wall0 = time.perf_counter()
        done = 0
        try:
            error = self._startup()
            if error is None:
                error, done = self._steps(Q, QREF, LAM, grant_wall, done_wall)
        except BaseException as exc:  # KeyboardInterrupt, SystemExit (SIGTERM): stop the others, keep the steps
            self._fail(EndCode.INTERRUPTED, Role.NONE, self._done, f"orchestrator interrupted ({type(exc).__name__})")
            if self.sink is not None:
                try:
                    self.sink.close("interrupted")
                except BaseException:  # noqa: BLE001 - the original exception wins
                    pass
            raise
        wall = time.perf_counter() - (grant_wall[0] if grant_wall[0] else wall0)
        if error is None:
            self._control(self.codec.end(N, N * dt, EndCode.OK, Role.NONE, "completed"))
        self._linger()
        done = max(done, self._done)  # steps of a partial batch flushed on ABORT, taken while lingering
        if error is not None and getattr(error, "code", None) == EndCode.DEADLINE and done > error.step:
            # a frozen participant that resumed reported more steps once it read the ABORT: they are
            # recorded, so the step it did not complete is the first one after them
            late = ParticipantError(f"{error.role.label} missed the {cfg.step_deadline_s} s deadline at step {done} "
                                    f"(steps {error.step}..{done - 1} were reported only after the deadline, "
                                    "with the ABORT)")
            late.code, late.role, late.step = error.code, error.role, done
            error = late
        result = RunResult(cfg, done, wall, Q[:done], QREF[:done], LAM[:done],
                           grant_wall[:done], done_wall[:done], dict(self.rejected), error,
                           getattr(error, "code", EndCode.OK), getattr(error, "role", Role.NONE),
                           rejected_examples={r: list(e) for r, e in self.rejections.examples.items()},
                           xhat1=XH1[:done], cost=COST[:done], exchange_latency=self._LAT[:done],
                           refused_sessions={r.label: len(ids) for r, ids in self.refused.items() if ids})
        if self.sink is not None:
            self.sink.close(result.status)
        return result
