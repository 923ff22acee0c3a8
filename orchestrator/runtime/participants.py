"""The two lock-step participants: the plant and the controller.

Each participant is one loop over its transport's inbox
(:meth:`Participant.run`), with its ports declared in one place:

=============  ==========================  ================================
participant    takes in                    puts out
=============  ==========================  ================================
plant          GRANT k, COMMAND k-1        SAMPLE k (q, qd, tau_applied);
                                           OBSERVATION (steps done, batched)
controller     SAMPLE k                    COMMAND k (tau + telemetry + ref)
=============  ==========================  ================================

Life cycle (docs/protocol.md): subscribe to the inputs and the run's control
key, watch the run's liveliness tokens, declare its own token, wait until the
orchestrator and the other participant are present, then repeat HELLO every
``hello_interval_s`` until the first input arrives. The run then proceeds step
by step until END (exit code 0) or ABORT (exit code 3). A participant whose
own computation fails publishes ABORT naming itself and exits 1; one that
hears nothing for ``silence_timeout_s`` or sees the orchestrator's token
vanish exits 1. A message that does not decode or is out of order is rejected
(:attr:`Participant.rejected` counts them by reason) and never crashes the loop.
"""

from __future__ import annotations

import collections
import dataclasses
import os
import struct
import sys
import threading
import time
from dataclasses import dataclass

import numpy as np

from smcspo.common.errors import ProtocolError, SmcspoError
from smcspo.orchestrator.runtime.pacer import Pacer
from smcspo.orchestrator.runtime.protocol import (HEADER_SIZE, REALTIME_GRANT_WINDOW, Codec, End, EndCode, Keys,
                                                  MessageKind, Rejections, Role, Start, max_observation_records,
                                                  observation_record_size)
from smcspo.orchestrator.runtime.transport import Delivery, Presence, Transport

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_ABORTED = 3

#: Steps of reference the controller participant computes at once (``trajectory.sample_many``).
REF_BLOCK = 256

_T_LAT = struct.Struct("<dd")  # t, exchange_latency_s of an OBSERVATION record


@dataclass(frozen=True)
class ParticipantConfig:
    """What a participant needs to know about its run.

    Attributes
    ----------
    run_id : str
        Run identifier (key namespace and header tag).
    scenario_sha256 : bytes
        32-byte hash of the resolved scenario; the orchestrator rejects a
        participant whose hash differs from its own.
    joint_names : tuple of str
        The plant's joints, in order; ``n_joints = len(joint_names)``.
    dt : float
        Sample time, s (``t_k = k dt``).
    startup_timeout_s : float
        How long to wait for the orchestrator and the other participant.
    silence_timeout_s : float
        Give up when nothing arrives for this long once running.
    hello_interval_s : float
        Period of the HELLO repetition before the run starts.
    report_every : int
        Plant: steps per OBSERVATION batch (``runtime.report_every``).
    report_idle_s : float
        Plant: report what it holds (the partial batch, how far it got) once it
        has been idle this long, s, and again every ``report_idle_s`` while it stays
        idle (a heartbeat), so the orchestrator can tell at a deadline whether the
        plant (silent: frozen or stuck in a step) or the controller (the plant waits
        for its command) is late. Keep it well below the orchestrator's ``step_deadline_s``.
    n_steps : int
        Steps of the run (0: not known); a GRANT beyond the last step is rejected.
    grant_window : int
        The orchestrator's ``W`` (1 in realtime runs): GRANT ``g`` tells the plant that every
        step before ``g - W + 1`` is checked, so it keeps the reports after that one to send
        again if they are lost (see :meth:`PlantParticipant.on_idle`).
    orchestrator_id : str, optional
        The orchestrator's transport id (Zenoh: its session's zid, which ``smcspo run``
        passes as ``--orchestrator-id`` and prints in every ``--join`` line). START, GRANT,
        END and ABORT are accepted from it only. None: the sender of the first valid START
        (plant and controller both listen to the grant key) is taken as the orchestrator,
        and only it.
    realtime : bool
        Plant: release SAMPLE ``k`` at its own clock's slot ``t_0 + k dt`` (``t_0``: when it
        publishes sample 0), with grants issued ahead of the slots (the orchestrator's
        :data:`~orchestrator.runtime.protocol.REALTIME_GRANT_WINDOW`), so that the GRANT hop
        is off each step's critical path.
    scenario_json : bytes
        The scenario's physics description (``Scenario.physics_json``, what
        ``scenario_sha256`` hashes), published on ``Keys.scenario`` before each HELLO so
        that a refusal names the keys that differ. Empty: not published.
    """

    run_id: str
    scenario_sha256: bytes
    joint_names: tuple[str, ...]
    dt: float
    startup_timeout_s: float = 60.0
    silence_timeout_s: float = 30.0
    hello_interval_s: float = 0.1
    report_every: int = 1
    report_idle_s: float = 0.05
    n_steps: int = 0
    orchestrator_id: str | None = None
    grant_window: int = 1
    scenario_json: bytes = b""
    realtime: bool = False

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)


class Participant:
    """Common loop of the plant and the controller (subclasses set ``role``, ``peer``)."""

    role: Role
    peer: Role
    _held = None  # the controller: a SAMPLE that came before START

    def __init__(self, transport: Transport, config: ParticipantConfig, log=None):
        self.transport = transport
        self.config = config
        self.keys = Keys(config.run_id)
        self.codec = Codec(config.run_id, config.n_joints, self.role)
        self.rejections = Rejections()
        self.rejected = self.rejections.counts
        self.exit_reason = ""
        self._orchestrator = config.orchestrator_id
        #: the run's START (the sessions admitted to each role), once accepted
        self.start: Start | None = None
        self._peer_id: str | None = None  # the admitted session of the other participant
        self._log = log if log is not None else (lambda msg: print(msg, file=sys.stderr, flush=True))

    # ----------------------------------------------------------------- ports
    def input_keys(self) -> tuple[str, ...]:
        raise NotImplementedError

    def on_input(self, key: str, payload: bytes, sender: str = "") -> None:
        """Handle one input message from ``sender`` (raise ProtocolError to reject it)."""
        raise NotImplementedError

    def on_start(self) -> None:
        """Called once before the first input is handled."""

    #: the loop calls :meth:`on_idle` when nothing arrived for this long (None: never)
    idle_s: float | None = None

    def on_idle(self) -> None:
        """Called by the loop thread when its inbox stayed empty for ``idle_s`` (not under the lock)."""

    def on_finish(self) -> None:
        """Called once on END/ABORT/own failure before the participant exits (flush)."""

    # ----------------------------------------------------------------- helpers
    def reject(self, exc: ProtocolError) -> None:
        if self.rejections.add(exc) <= 5:
            self._log(f"{self.role.label}: rejected message: {exc}")

    def _from_orchestrator(self, sender: str, what: str) -> None:
        """Raise ProtocolError unless ``sender`` is the run's orchestrator (see
        :attr:`ParticipantConfig.orchestrator_id`); pin it on first use when it is not known."""
        if self._orchestrator is None:
            if not sender:
                raise ProtocolError(f"{what} from an unidentified sender (no source id)")
            self._orchestrator = sender
        elif sender != self._orchestrator:
            raise ProtocolError(f"{what} from session {sender or '(unidentified)'}, not the orchestrator")

    def _on_start(self, payload: bytes, sender: str) -> bool:
        """Take the run's START (raise ProtocolError if it is not one from the orchestrator); False
        if it names another session for this participant's role (this one is refused)."""
        m = self.codec.decode(payload, MessageKind.START)
        if self._orchestrator is None and not sender:
            raise ProtocolError("START from an unidentified sender (no source id)")
        if self.start is not None:
            if sender != self._orchestrator or m != self.start:
                raise ProtocolError(f"a second START (from session {sender or '(unidentified)'}), "
                                    "not the run's first")
            return True  # the orchestrator's repetition
        self._from_orchestrator(sender, "START")
        self.start = m
        self._peer_id = m.session(self.peer)
        return m.session(self.role) == self.transport.id

    def _from_peer(self, sender: str, what: str) -> None:
        """Raise ProtocolError unless ``sender`` is the session START admitted to the other role."""
        if sender != self._peer_id:
            if self._peer_id is None:
                raise ProtocolError(f"{what} before the run's START")
            raise ProtocolError(f"{what} from session {sender or '(unidentified)'}, not the admitted "
                                f"{self.peer.label}")

    def _refused(self) -> int:
        held = self.start.session(self.role)
        self.exit_reason = (f"refused: session {held} holds the {self.role.label} role of run {self.config.run_id} "
                            "(another process joined it first with this role); start one per role")
        self._log(f"{self.role.label}: {self.exit_reason}")
        return EXIT_ERROR

    def _abort(self, step: int, reason: str) -> int:
        self.exit_reason = reason
        self._finish()
        self._log(f"{self.role.label}: error at step {step}: {reason}")
        try:
            self.transport.publish(self.keys.abort(self.role), self.codec.end(
                step, step * self.config.dt, EndCode.PARTICIPANT_ERROR, self.role, reason, abort=True),
                identify=True, critical=True)
        except SmcspoError:
            pass
        return EXIT_ERROR

    # ----------------------------------------------------------------- loop
    def run(self) -> int:
        """Run until END/ABORT or failure; return the process exit code (0, 1 or 3).

        Inputs are subscribed with a direct handler (:meth:`_handle_input`):
        over Zenoh it runs on the receiving thread (no hand-off on the
        critical path), in-process the loop below calls it. A lock serialises
        it, so the participant's state is only ever touched by one thread at a time.
        """
        tr = self.transport
        self._lock = threading.Lock()
        self._started = False
        self._finished = False
        self._failure: tuple[int, str] | None = None
        self._last_input = time.monotonic()
        self.on_start()
        for key in self.input_keys():
            tr.subscribe(key, self._handle_input, with_sender=True)
        tr.subscribe(self.keys.control)
        if self.keys.grant not in self.input_keys():
            tr.subscribe(self.keys.grant)  # for START: which sessions the run admitted
        tr.watch_presence(self.keys.alive_all)
        token = tr.declare_presence(self.keys.alive(self.role))
        try:
            return self._loop()
        finally:
            with self._lock:
                self._finished = True
            token.undeclare()

    def _finish(self) -> None:
        try:
            self.on_finish()
        except SmcspoError as exc:
            self._log(f"{self.role.label}: could not flush at the end: {exc}")

    def _handle_input(self, key: str, payload: bytes, sender: str = "") -> None:
        with self._lock:
            if self._finished or self._failure is not None:
                return
            try:
                self.on_input(key, payload, sender)
            except ProtocolError as exc:  # counted and ignored: junk never starts the run
                self.reject(exc)
                return
            except _Refused:
                self._failure = (-1, "")
                self.transport.wake()
                return
            except _Held:
                return
            except SmcspoError as exc:
                self._failure = (self.step_in_progress, f"{type(exc).__name__}: {exc}")
                self.transport.wake()
            self._started = True  # the first accepted input (a message that fails validation is not one)
            self._last_input = time.monotonic()

    def _loop(self) -> int:
        tr, cfg, keys = self.transport, self.config, self.keys
        control_key = keys.control
        orch_key = keys.alive(Role.ORCHESTRATOR)
        needed = {orch_key, keys.alive(self.peer)}
        present: set[str] = set()
        hello = self.codec.hello(os.getpid(), cfg.scenario_sha256, self.role.label, cfg.joint_names)
        hello_put = tr.publisher(keys.hello(self.role), identify=True)
        scenario_put = tr.publisher(keys.scenario(self.role), identify=True) if cfg.scenario_json else None
        grant_key = keys.grant
        n_steps = cfg.n_steps
        startup_deadline = time.monotonic() + cfg.startup_timeout_s
        next_hello = 0.0
        recv = tr.recv
        handle = self._handle_input
        silence = cfg.silence_timeout_s
        idle_s = self.idle_s
        wait_running = silence if idle_s is None else min(silence, idle_s)
        while True:
            if self._failure is not None:
                if self._failure[0] < 0:  # START gave this role to another session
                    return self._refused()
                return self._abort(*self._failure)
            if self._started:
                ev = recv(wait_running)
            else:
                now = time.monotonic()
                if now > startup_deadline:
                    missing = sorted(k.rsplit("/", 1)[1] for k in needed - present)
                    self.exit_reason = (f"run {cfg.run_id} did not start within {cfg.startup_timeout_s} s "
                                        f"(missing: {', '.join(missing) or 'the first grant/sample'})")
                    self._log(f"{self.role.label}: {self.exit_reason}")
                    return EXIT_ERROR
                if needed <= present and now >= next_hello:
                    if scenario_put is not None:  # first, so the orchestrator has it when it reads the HELLO
                        scenario_put(cfg.scenario_json)
                    hello_put(hello)
                    next_hello = now + cfg.hello_interval_s
                ev = recv(min(cfg.hello_interval_s, max(startup_deadline - now, 0.0)))
            if ev is None:
                if self._started and idle_s is not None:
                    self.on_idle()
                if self._started and time.monotonic() - self._last_input > silence:
                    self.exit_reason = f"nothing received for {silence} s"
                    self._log(f"{self.role.label}: {self.exit_reason}; exiting")
                    return EXIT_ERROR
                continue
            kind = type(ev)
            if kind is Delivery:
                if ev.key == grant_key and self.role is not Role.PLANT:
                    # the controller takes START from the grant key (the GRANTs are the plant's)
                    if ev.payload[6:8] == _GRANT_KIND and ev.sender and ev.sender == self._orchestrator:
                        continue
                    admitted, held = True, None
                    with self._lock:
                        try:
                            if ev.payload[6:8] == _GRANT_KIND:
                                g = self.codec.decode(ev.payload, MessageKind.GRANT)
                                if n_steps and g.step >= n_steps:
                                    raise ProtocolError(f"GRANT for step {g.step}, past the run's last step "
                                                        f"{n_steps - 1}")
                                self._from_orchestrator(ev.sender, "GRANT")
                            else:
                                admitted = self._on_start(ev.payload, ev.sender)
                                held, self._held = self._held, None
                        except ProtocolError as exc:
                            self.reject(exc)
                    if not admitted:
                        return self._refused()
                    if held is not None:  # a SAMPLE that came before START
                        handle(*held)
                    continue
                if ev.key != control_key:  # in-process: inputs come through the inbox
                    handle(ev.key, ev.payload, ev.sender)
                    continue
                try:
                    msg = self.codec.decode(ev.payload)
                    if not isinstance(msg, End):
                        raise ProtocolError(f"unexpected {type(msg).__name__} on the control key")
                    if self._orchestrator is None:
                        raise ProtocolError(f"{msg.kind.name} before any START named the orchestrator")
                    self._from_orchestrator(ev.sender, msg.kind.name)
                except ProtocolError as exc:
                    with self._lock:
                        self.reject(exc)
                    continue
                if msg.kind == MessageKind.END:
                    self._finish()
                    self.exit_reason = "completed"
                    return EXIT_OK
                if msg.kind == MessageKind.ABORT:
                    self._finish()
                    self.exit_reason = f"aborted by the orchestrator: {msg.reason}"
                    self._log(f"{self.role.label}: {self.exit_reason}")
                    return EXIT_ABORTED
            elif kind is Presence:
                if ev.alive:
                    present.add(ev.key)
                elif ev.key == orch_key:
                    self.exit_reason = "the orchestrator disappeared"
                    self._log(f"{self.role.label}: {self.exit_reason}; exiting")
                    return EXIT_ERROR
                else:
                    present.discard(ev.key)

    @property
    def step_in_progress(self) -> int:
        return 0


class _Refused(Exception):
    """START gave this participant's role to another session (raised inside ``on_input``)."""


class _Held(Exception):
    """An input kept until START (not accepted yet, not rejected)."""


_GRANT_KIND = int(MessageKind.GRANT).to_bytes(2, "little")
_START_KIND = int(MessageKind.START).to_bytes(2, "little")


class PlantParticipant(Participant):
    """Steps a :class:`plant.base.Plant` when granted and commanded, and reports each step.

    Ports: in ``GRANT k`` (orchestrator), ``COMMAND k-1`` (controller, its
    ``tau``, N m); out ``SAMPLE k`` (``q`` rad, ``qd`` rad/s, ``tau_applied``
    N m, at ``t_k = k dt``) to the controller, and OBSERVATION batches to the
    orchestrator: step ``k`` (sample k and command k, as the plant sent and
    received them) is complete when COMMAND k arrives; the batch is published
    when it holds ``report_every`` steps, when the plant has to wait for a
    grant, when it has been idle ``report_idle_s``, and on END/ABORT/own
    failure (the partial batch). State: the plant itself, the next step ``k``
    to produce, the highest grant, the torques received, the open batch.
    Waiting for a grant with COMMAND ``k-1`` in, it steps the plant at once
    and holds sample ``k`` until the grant (real-time runs grant each step at
    its slot: the step is then off the slot's critical path).

    With ``actuation_delay_steps = 1`` the plant applies ``tau_{k-1}`` over
    ``[t_k, t_{k+1}]`` (``tau_{-1} = 0``) but still waits for ``tau_k``, so
    the exchange stays in lock-step.
    """

    role = Role.PLANT
    peer = Role.CONTROLLER

    def __init__(self, transport: Transport, config: ParticipantConfig, plant, q0, qd0,
                 actuation_delay_steps: int = 0, log=None):
        super().__init__(transport, config, log)
        if plant.n_joints != config.n_joints:
            raise ProtocolError(f"plant has {plant.n_joints} joints, the run expects {config.n_joints}")
        if actuation_delay_steps not in (0, 1):
            raise ProtocolError("actuation_delay_steps must be 0 or 1")
        if not 1 <= config.report_every <= 1024:
            raise ProtocolError(f"report_every must be in 1..1024, got {config.report_every}")
        self.plant = plant
        self.q0 = np.asarray(q0, dtype=float)
        self.qd0 = np.asarray(qd0, dtype=float)
        self.delay = actuation_delay_steps
        self.next_k = 0          # next sample index to publish
        self.granted = -1        # highest grant received
        self.tau_k = None        # tau of the latest command (step next_k - 1)
        self.cmd_k = -1          # step of the latest command
        self._tau_prev = np.zeros(config.n_joints)
        self._sample0 = None
        self._ahead = None       # the plant's state next_k, stepped before its grant came
        self.idle_s = config.report_idle_s
        n = config.n_joints
        # the open OBSERVATION batch: rows[:m] are steps k0 .. k0+m-1 (guarded by _blk, not the
        # participant lock, so the loop thread can report while the plant is stuck in a step)
        self._blk = threading.Lock()
        rec = observation_record_size(n)
        # rows live in a bytearray so that a step's record is written as bytes (the wire bytes of
        # sample k and command k, which are its float64 values); _rows is the float64 view of it
        self._rowbuf = bytearray(8 * config.report_every * rec)
        self._rows = np.frombuffer(self._rowbuf, dtype=np.float64).reshape(config.report_every, rec)
        self._rec_bytes = 8 * rec
        self._chunk = max_observation_records(n)  # steps per OBSERVATION message
        self._smsg = b""              # wire bytes of the latest SAMPLE
        self._m = 0
        self._k0 = 0
        self._reported = -1      # `produced` of the last batch sent
        self._activity = time.monotonic()
        self._s_wall = 0.0            # perf_counter() when it was published
        self.batches = 0

    def input_keys(self) -> tuple[str, ...]:
        return (self.keys.grant, self.keys.command)

    @property
    def step_in_progress(self) -> int:
        return self.next_k

    def on_start(self) -> None:
        self._sample0 = self.plant.reset(self.q0, self.qd0)
        # identified: the controller takes SAMPLEs only from the session START admitted as the plant
        self._put = self.transport.publisher(self.keys.sample, identify=True)
        self._obs_put = self.transport.publisher(self.keys.observation, identify=True)
        self._grant_key = self.keys.grant
        self._decode_grant = self.codec.decode_grant
        self._decode_command = self.codec.decode_command
        self._encode = self.codec.sample
        self._obs_encode = self.codec.observation
        self._dt = self.config.dt
        self._n = self.config.n_joints
        self._n_steps = self.config.n_steps
        self._beat = 0.0  # monotonic time of the last report (the heartbeat's clock)
        self._window = max(1, self.config.grant_window)
        # realtime: the plant paces its samples by its own clock; the grants come ahead of the slots
        self._pacer = Pacer(self._dt) if self.config.realtime else None
        if self._pacer is not None:
            self._window = REALTIME_GRANT_WINDOW
        self._unacked: collections.deque = collections.deque()  # (last step, message) not known checked
        self._resend_s = 4 * self.idle_s
        self._resent = 0.0  # monotonic time of the last re-send
        self.resent = 0
        self.repeated_grants = 0  # the orchestrator's re-sends of the current grant, ignored

    def on_input(self, key: str, payload: bytes, sender: str = "") -> None:
        if key == self._grant_key:
            if payload[6:8] == _START_KIND:
                if not self._on_start(payload, sender):
                    raise _Refused()
                return
            if self.start is None:
                self._decode_grant(payload)  # the reason if it is no GRANT at all
                raise ProtocolError("GRANT before the run's START")
            g = self._decode_grant(payload)
            if g == self.granted and self._orchestrator is not None and sender == self._orchestrator:
                self.repeated_grants += 1  # the orchestrator's re-send of a grant: expected, not a rejection
                return
            if g <= self.granted:
                raise ProtocolError(f"unexpected GRANT for step {g}, expected a step > {self.granted}")
            if self._n_steps and g >= self._n_steps:
                raise ProtocolError(f"GRANT for step {g}, past the run's last step {self._n_steps - 1}")
            self._from_orchestrator(sender, "GRANT")
            self.granted = g
            self._advance()
            return
        k, _, values = self._decode_command(payload, self.cmd_k + 1)
        if sender != self._peer_id:
            self._from_peer(sender, f"COMMAND {k}")
        if k >= self.next_k:
            raise ProtocolError(f"unexpected COMMAND for step {k}: sample {k} was not published")
        t_in = time.perf_counter()
        self.cmd_k = k
        self.tau_k = values[:self._n].copy()
        if self._m >= self._rows.shape[0]:  # full and not sent (a failed step in between): send it first
            self._flush()
        # step k is complete (sample k sent + command k received): record it before stepping the
        # plant, so that a plant stuck in step k+1 reports steps 0..k done and sample k+1 not
        # produced, which names the plant (not the controller) at step k+1
        with self._blk:
            # the record t, exchange_latency_s, sample k's payload, command k's payload (float64 bytes)
            smsg = self._smsg
            off = self._m * self._rec_bytes
            buf = self._rowbuf
            _T_LAT.pack_into(buf, off, k * self._dt, t_in - self._s_wall)
            off += 16
            end = off + len(smsg) - HEADER_SIZE
            buf[off:end] = memoryview(smsg)[HEADER_SIZE:]
            buf[end:off + self._rec_bytes - 16] = memoryview(payload)[HEADER_SIZE:]
            self._m += 1
        if self._pacer is not None:
            # realtime: report step k, step the plant, then publish sample k+1 at its slot (its
            # grant came while step k-1 was checked, so it is not on this step's critical path)
            self._flush()
            self._step_ahead()
            self._advance()
            return
        self._advance()  # sample k+1
        if self._m >= self._rows.shape[0] or self.granted < self.next_k:
            self._flush()
            if self.granted < self.next_k:
                # waiting for GRANT k+1 (real-time runs grant one step at a time, at its slot): step
                # the plant now, after step k is reported, and publish sample k+1 when the grant comes;
                # the same plant.step calls in the same order, off the next slot's critical path
                self._step_ahead()

    def _step_ahead(self):
        """The plant's state ``next_k`` (its step with the torque of COMMAND ``next_k - 1``), computed
        once, or None while that command is missing (``next_k = 0``: the reset state)."""
        k = self.next_k
        if self._ahead is not None:
            return self._ahead
        if k == 0:
            return self._sample0
        if self.cmd_k != k - 1 or (self._n_steps and k >= self._n_steps):
            return None
        if self.delay:
            tau, self._tau_prev = self._tau_prev, self.tau_k
        else:
            tau = self.tau_k
        self._ahead = s = self.plant.step(tau)
        return s

    def _advance(self) -> None:
        k = self.next_k
        if self.granted < k:
            return
        s = self._step_ahead()
        if s is None:
            return
        self._ahead = None
        msg = self._encode(k, k * self._dt, s.q, s.qd, s.tau_applied)
        if self._pacer is not None:
            self._pacer.wait(k)  # the slot of step k on this plant's clock (sample 0 fixes the grid)
            self._put(msg)
            # exchange_latency_s counts from the slot: a late release is part of the step's time
            self._s_wall = self._pacer.t_start + k * self._dt
        else:
            self._put(msg)
            self._s_wall = time.perf_counter()
        self._smsg = msg
        self.next_k = k + 1
        self._activity = time.monotonic()

    def _flush(self, heartbeat: bool = False) -> None:
        """Publish the open batch (and how far the plant got) if there is anything new
        (``heartbeat``: even if not: a 0-step report that says the plant is alive and waiting).

        A batch longer than :func:`~orchestrator.runtime.protocol.max_observation_records` goes out as
        several consecutive messages (each within ``MAX_MESSAGE_BYTES``).
        """
        with self._blk:
            m, produced = self._m, self.next_k - 1
            if m == 0 and produced == self._reported and not heartbeat:
                return
            self._beat = time.monotonic()
            for i in range(0, m or 1, self._chunk):  # one message even for 0 steps (it reports `produced`)
                k0 = self._k0 + i
                msg = self._obs_encode(k0, k0 * self._dt, produced, self._rows[i:min(m, i + self._chunk)])
                self._obs_put(msg)
                self.batches += 1
                if m:
                    self._unacked.append((self._k0 + min(m, i + self._chunk) - 1, msg))
            self._k0 += m
            self._m = 0
            self._reported = produced

    def on_idle(self) -> None:
        """Idle: report what it holds, then a heartbeat every ``report_idle_s``; after
        ``4 report_idle_s`` without progress, send again what may have been lost on the way
        (Zenoh drops for a receiver that falls behind): the reports no GRANT has acknowledged
        (the orchestrator counts the ones it had as duplicates) and, when waiting for COMMAND
        ``k``, SAMPLE ``k`` (the controller answers a repeated sample with its command again)."""
        now = time.monotonic()
        if now - self._activity < self.idle_s:
            return
        self._flush(heartbeat=now - self._beat >= self.idle_s)
        if now - self._activity < self._resend_s or now - self._resent < self._resend_s:
            return
        self._resent = now
        with self._blk:
            checked = self.granted - self._window + 1  # GRANT g went out once step g - W was checked
            while self._unacked and self._unacked[0][0] < checked:
                self._unacked.popleft()
            for _, msg in self._unacked:
                self._obs_put(msg)
                self.resent += 1
        if self.cmd_k < self.next_k - 1 and self._smsg:  # SAMPLE next_k - 1 out, its COMMAND not in
            self._put(self._smsg)
            self.resent += 1

    def on_finish(self) -> None:
        self._flush()


class ControllerParticipant(Participant):
    """Computes ``tau_k`` from the plant's sample ``k``.

    Ports: in ``SAMPLE k`` (``q`` rad, ``qd`` rad/s); out ``COMMAND k``: the
    arrays of :data:`orchestrator.runtime.protocol.COMMAND_FIELDS` (``tau`` N m first,
    then the ``ControlOutput`` telemetry and the reference ``q_ref``,
    ``qd_ref``, ``qdd_ref`` at ``t_k``). State: the controller's own (observer,
    ES) and the next step expected.

    Parameters
    ----------
    controller : object
        ``step(k, t, q, qd, q_ref, qd_ref, qdd_ref) -> ControlOutput``
        (``controller.adaptive.AdaptiveController``).
    trajectory : object
        ``sample(t) -> (q_ref, qd_ref, qdd_ref)``.
    """

    role = Role.CONTROLLER
    peer = Role.PLANT

    def __init__(self, transport: Transport, config: ParticipantConfig, controller, trajectory, log=None):
        super().__init__(transport, config, log)
        self.controller = controller
        self.trajectory = trajectory
        self.next_k = 0

    def input_keys(self) -> tuple[str, ...]:
        return (self.keys.sample,)

    @property
    def step_in_progress(self) -> int:
        return self.next_k

    def on_start(self) -> None:
        # identified: the plant takes COMMANDs only from the session START admitted as the controller
        self._put = self.transport.publisher(self.keys.command, identify=True)
        self._held = None  # (key, payload, sender) of a SAMPLE that arrived before START
        self._decode_sample = self.codec.decode_sample
        self._encode = self.codec.command
        self._ref = self.trajectory.sample
        self._ref_many = getattr(self.trajectory, "sample_many", None)
        self._ref_block = self._ref_t = np.zeros(0)  # filled by _reference
        self._ref_k0 = 0
        self._step = self.controller.step
        self._step_into = getattr(self.controller, "step_into", None)
        self._frame = self.codec.command_frame()
        self._control_rows = self._frame.fields[:12]  # ControlOutput rows; 12..14 are the reference
        self._ref_rows = self._frame.fields[12:]
        n = self.config.n_joints
        self._q, self._qd = slice(0, n), slice(n, 2 * n)
        self._last_sample = self._last_command = b""  # to answer a repeated SAMPLE

    def _reference(self, k: int, t: float):
        """``trajectory.sample(t)`` at ``t = t_k``: from a block of :data:`REF_BLOCK` steps computed
        at once when the trajectory has ``sample_many`` (bit-identical), else one call."""
        i = k - self._ref_k0
        if not 0 <= i < len(self._ref_t):
            if self._ref_many is None:
                return self._ref(t)
            self._ref_k0, i = k, 0
            self._ref_t = np.arange(k, k + REF_BLOCK) * self.config.dt
            self._ref_block = self._ref_many(self._ref_t)
        if self._ref_t[i] != t:  # not on the grid (never in a run: t_k = k dt is checked)
            return self._ref(t)
        return self._ref_block[i]

    def on_input(self, key: str, payload: bytes, sender: str = "") -> None:
        if sender != self._peer_id:
            if self._peer_id is None and self.start is None and sender:
                # START is on another link (from the orchestrator) and may come after the plant's
                # first SAMPLE: keep the latest one until START says whether its sender is the plant
                self._decode_sample(payload, self.next_k)
                self._held = (key, payload, sender)
                raise _Held()
            self._from_peer(sender, "SAMPLE")
        try:
            k, t, values = self._decode_sample(payload, self.next_k)
        except ProtocolError:
            if payload == self._last_sample:  # the plant sent it again: our command may be lost
                self._put(self._last_command)
            raise
        ref = self._reference(k, t)
        q_ref, qd_ref, qdd_ref = ref
        if self._step_into is not None:  # the controller writes straight into the COMMAND frame
            self._step_into(k, t, values[self._q], values[self._qd], q_ref, qd_ref, qdd_ref, self._control_rows)
            self._ref_rows[...] = ref
            msg = self._frame.finish(k, t)
        else:
            out = self._step(k, t, values[self._q], values[self._qd], q_ref, qd_ref, qdd_ref)
            msg = self._encode(k, t, command_arrays(out, q_ref, qd_ref, qdd_ref))
        self._put(msg)
        self._last_sample, self._last_command = payload, msg
        self.next_k = k + 1


def command_arrays(out, q_ref, qd_ref, qdd_ref) -> tuple[np.ndarray, ...]:
    """The 15 arrays of a COMMAND, in :data:`COMMAND_FIELDS` order, from a ``ControlOutput``."""
    return (out.tau, out.tau_cmd, np.asarray(out.saturated, dtype=float), out.lambda_d, out.lambda_hat,
            out.cost, out.cost_hp, out.xhat1, out.xhat2, out.xhat3, out.psi_hat, out.s_hat,
            q_ref, qd_ref, qdd_ref)



def run_in_process(orch_config, plant, q0, qd0, controller, trajectory, *, sink=None,
                   progress=None, actuation_delay_steps: int = 0,
                   participant_config: ParticipantConfig | None = None, bus=None, log=None):
    """Run one lock-step run with every participant on a thread of this process.

    The same :class:`~orchestrator.runtime.orchestrator.Orchestrator`, participants
    and protocol as the distributed run, over an
    :class:`~orchestrator.runtime.transport.InProcessBus`. Returns the orchestrator's
    :class:`~orchestrator.runtime.orchestrator.RunResult` with ``participant_exit``
    (role label -> exit code) added.
    """
    import threading

    from smcspo.orchestrator.runtime.orchestrator import Orchestrator
    from smcspo.orchestrator.runtime.transport import InProcessBus

    bus = bus if bus is not None else InProcessBus()
    pcfg = participant_config or ParticipantConfig(
        orch_config.run_id, orch_config.scenario_sha256, tuple(orch_config.joint_names), orch_config.dt,
        startup_timeout_s=orch_config.startup_timeout_s,
        silence_timeout_s=max(5.0, 4 * orch_config.step_deadline_s),
        report_every=orch_config.report_every,
        report_idle_s=min(0.05, orch_config.step_deadline_s / 4), n_steps=orch_config.n_steps,
        grant_window=1 if orch_config.realtime else orch_config.grant_window,
        scenario_json=orch_config.scenario_json, realtime=orch_config.realtime)
    orch_tr = bus.endpoint()
    if pcfg.orchestrator_id is None:
        pcfg = dataclasses.replace(pcfg, orchestrator_id=orch_tr.id)
    quiet = log if log is not None else (lambda msg: None)
    parts = [PlantParticipant(bus.endpoint(), pcfg, plant, q0, qd0, actuation_delay_steps, log=quiet),
             ControllerParticipant(bus.endpoint(), pcfg, controller, trajectory, log=quiet)]
    codes: dict[str, int] = {}

    def work(p: Participant) -> None:
        try:
            codes[p.role.label] = p.run()
        except BaseException as exc:  # noqa: BLE001 - reported through the exit code
            codes[p.role.label] = EXIT_ERROR
            p.exit_reason = f"{type(exc).__name__}: {exc}"
        finally:
            p.transport.close()

    threads = [threading.Thread(target=work, args=(p,), name=f"smcspo-{p.role.label}", daemon=True)
               for p in parts]
    for th in threads:
        th.start()
    try:
        result = Orchestrator(orch_tr, orch_config, sink=sink, progress=progress, log=log).run()
    finally:
        orch_tr.close()
    for th in threads:
        th.join(timeout=pcfg.silence_timeout_s + 1.0)
    result.participant_exit = dict(codes)
    result.participants = {p.role.label: p for p in parts}
    return result
