"""What both participants share: :class:`ParticipantConfig` and the :class:`Participant` loop.

The loop (:meth:`Participant.run`) subscribes to the inputs and the run's control key, repeats
HELLO until the run starts, takes START from the orchestrator (the sessions admitted; a
participant not named exits, its role taken), hands each input to the subclass
(:mod:`.plant_participant`, :mod:`.controller_participant`), and ends on END, ABORT, silence
or the orchestrator's vanished token, with the exit codes below.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from dataclasses import dataclass

from smcspo.common.errors import ProtocolError, SmcspoError
from smcspo.orchestrator.runtime.protocol import Codec, End, EndCode, Keys, MessageKind, Rejections, Role, Start
from smcspo.orchestrator.runtime.transport import Delivery, Presence, Transport

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_ABORTED = 3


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
            # for START: which sessions the run admitted (the plant's GRANTs on that key are dropped
            # on the receiving thread: they would wake this loop every batch, beside the steps)
            tr.subscribe(self.keys.grant, self._grant_key_input, with_sender=True)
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
                    if not self._on_grant_key(ev):
                        return self._refused()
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

    def _grant_key_input(self, key: str, payload: bytes, sender: str = "") -> None:
        """The grant key's messages for a participant that is not the plant: the orchestrator's
        GRANTs are dropped here, everything else goes to the loop (:meth:`_on_grant_key`)."""
        if payload[6:8] == _GRANT_KIND and sender and sender == self._orchestrator:
            return
        self.transport.enqueue(Delivery(key, payload, sender))

    def _on_grant_key(self, ev) -> bool:
        """The controller's input on the grant key: START (the admitted sessions; a SAMPLE held
        until then is handled now) or a GRANT (the plant's: checked, then ignored). False when
        START gave this participant's role to another session."""
        n_steps = self.config.n_steps
        admitted, held = True, None
        with self._lock:
            try:
                if ev.payload[6:8] == _GRANT_KIND:
                    g = self.codec.decode(ev.payload, MessageKind.GRANT)
                    if n_steps and g.step >= n_steps:
                        raise ProtocolError(f"GRANT for step {g.step}, past the run's last step {n_steps - 1}")
                    self._from_orchestrator(ev.sender, "GRANT")
                else:
                    admitted = self._on_start(ev.payload, ev.sender)
                    held, self._held = self._held, None
            except ProtocolError as exc:
                self.reject(exc)
        if not admitted:
            return False
        if held is not None:  # a SAMPLE that came before START
            self._handle_input(*held)
        return True

    @property
    def step_in_progress(self) -> int:
        return 0


class _Refused(Exception):
    """START gave this participant's role to another session (raised inside ``on_input``)."""


class _Held(Exception):
    """An input kept until START (not accepted yet, not rejected)."""


_GRANT_KIND = int(MessageKind.GRANT).to_bytes(2, "little")


_START_KIND = int(MessageKind.START).to_bytes(2, "little")
