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
import hashlib
import queue
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np

from smcspo.common.errors import ParticipantError, ProtocolError, SmcspoError
from smcspo.orchestrator.runtime.protocol import (
    COMMAND_FIELDS, HEADER_STRUCT, MAGIC, PROTOCOL_VERSION, REALTIME_GRANT_WINDOW, SCENARIO_JSON_MAX, Codec, EndCode, Hello, Keys,
    MessageKind, Rejections, Role, scenario_difference,
)
from smcspo.orchestrator.runtime.records import StepBlock, StepRecord, log_block
from smcspo.orchestrator.runtime.transport import Delivery, Presence, Transport


class RecordSink(Protocol):
    """Where completed steps go (``orchestrator.recording.Recorder`` is one)."""

    def log_step(self, record: StepRecord) -> None: ...

    def close(self, status: str) -> None: ...


class ListSink:
    """Keeps every record in memory (tests)."""

    def __init__(self) -> None:
        self.records: list[StepRecord] = []
        self.status: str | None = None

    def log_step(self, record: StepRecord) -> None:
        self.records.append(record)

    def log_steps(self, block: StepBlock) -> None:
        self.records.extend(block.records())

    def close(self, status: str) -> None:
        self.status = status


class BackgroundSink:
    """Runs another sink's ``log_step``/``close`` on one background thread.

    The orchestrator's loop only appends to a queue; the wrapped sink (which
    may batch and write files) sees every record, in order, on one thread, and
    its ``close(status)`` after the last one. Errors of the wrapped sink are
    kept and re-raised by :meth:`close`.
    """

    def __init__(self, sink: RecordSink):
        self.sink = sink
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._work, name="record-sink", daemon=True)
        self._thread.start()
        self.log_step = self._q.put  # the hot path: one C call
        self.log_steps = self._q.put  # a StepBlock: one hand-off per batch

    def _work(self) -> None:
        get = self._q.get
        while True:
            item = get()
            if isinstance(item, _Close):
                try:
                    self.sink.close(item.status)
                except BaseException as exc:  # noqa: BLE001 - re-raised in close()
                    self._error = self._error or exc
                return
            if self._error is None:
                try:
                    if type(item) is StepBlock:
                        log_block(self.sink, item)
                    else:
                        self.sink.log_step(item)
                except BaseException as exc:  # noqa: BLE001
                    self._error = exc

    def close(self, status: str) -> None:
        if self._thread.is_alive():
            self._q.put(_Close(status))
            self._thread.join()
        if self._error is not None:
            err, self._error = self._error, None
            raise err


@dataclass(frozen=True)
class _Close:
    status: str


#: Longest wait for a refused participant's scenario description, s (it names the keys that differ).
SCENARIO_GRACE_S = 1.0


@dataclass(frozen=True)
class OrchestratorConfig:
    """Parameters of one orchestrated run.

    Attributes
    ----------
    run_id : str
        Run identifier.
    n_steps : int
        Steps ``k = 0 .. n_steps-1`` to run (each: SAMPLE k then COMMAND k).
    dt : float
        Sample time, s.
    joint_names : tuple of str
        The plant's joints (the participants' HELLO must carry the same).
    scenario_sha256 : bytes
        Hash of the resolved scenario; a participant with another is refused.
    step_deadline_s : float
        Longest wait for the next expected message once running, s.
    startup_timeout_s : float
        Longest wait for both participants' HELLO, s.
    realtime : bool
        Real time: the plant releases step ``k`` at its own clock's slot ``t_0 + k dt`` and the
        orchestrator grants :data:`~orchestrator.runtime.protocol.REALTIME_GRANT_WINDOW` steps ahead
        of its checks; :meth:`RunResult.timing` measures each step from its slot.
    grant_window : int
        ``GRANT g`` allows every step up to ``g``. With 1 (default, strict) the
        orchestrator grants ``k+1`` when it sees sample ``k``; with ``W > 1``
        it grants up to ``k + W``, refreshed every ``W // 2`` samples, so the
        plant may be at most ``W`` steps ahead of what the orchestrator has
        checked (fewer grant messages; the plant-controller exchange stays in
        lock-step by its data dependency). Realtime runs always use 1.
        The first grant is ``min(n_steps, W) - 1``; after checking step ``e`` it
        grants up to ``e + W``.
    report_every : int
        ``B``: the plant reports the completed steps in OBSERVATION batches of at
        most ``B`` steps (sooner when it waits for a grant, goes idle, or the run
        ends). ``1 <= B <= grant_window``, so the plant never runs more than
        ``grant_window`` steps ahead of the orchestrator's checks.
    report_idle_s : float
        The plant's heartbeat period when idle (``ParticipantConfig.report_idle_s``), s: a
        plant that has sent nothing for several of them at a deadline is blamed (frozen or
        stuck in a step), not the controller.
    scenario_json : bytes
        The scenario's physics description (``Scenario.physics_json``, what
        ``scenario_sha256`` hashes); with it a refused participant that sent its own is
        told which keys differ. Empty: the hash alone.
    """

    run_id: str
    n_steps: int
    dt: float
    joint_names: tuple[str, ...]
    scenario_sha256: bytes
    step_deadline_s: float = 2.0
    startup_timeout_s: float = 60.0
    realtime: bool = False
    grant_window: int = 1
    report_every: int = 1
    report_idle_s: float = 0.05
    scenario_json: bytes = b""

    def __post_init__(self) -> None:
        if self.grant_window < 1:
            raise ParticipantError(f"grant_window must be >= 1, got {self.grant_window}")
        if not 1 <= self.report_every <= self.grant_window:
            raise ParticipantError(f"report_every must be in 1..grant_window ({self.grant_window}), "
                                   f"got {self.report_every}")

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)


@dataclass
class RunResult:
    """What a run produced (the summary of ``smcspo run --json`` is :meth:`summary`)."""

    config: OrchestratorConfig
    steps: int
    wall_time_s: float
    q: np.ndarray            # (steps, n) measured positions, rad
    q_ref: np.ndarray        # (steps, n) reference positions, rad
    lambda_d: np.ndarray     # (steps, n)
    grant_wall: np.ndarray   # (steps,) perf_counter() when GRANT k was published
    done_wall: np.ndarray    # (steps,) when step k completed (both halves seen)
    rejected: dict[str, int] = field(default_factory=dict)   # reason (numbers blanked) -> count
    error: ParticipantError | None = None
    end_code: EndCode = EndCode.OK
    blamed: Role = Role.NONE
    participant_exit: dict = field(default_factory=dict)  # in-process: role -> exit code
    participants: dict = field(default_factory=dict)      # in-process: role -> Participant
    rejected_examples: dict[str, list] = field(default_factory=dict)  # reason -> first few messages
    xhat1: np.ndarray | None = None   # (steps, n) the controller's position estimate, rad (ehat = xhat1 - q_ref)
    #: role label -> sessions refused that role because another session held it (second claimants)
    refused_sessions: dict = field(default_factory=dict)
    #: (steps,) the plant's exchange_latency_s of each step (realtime: from its slot to COMMAND k), s
    exchange_latency: np.ndarray | None = None

    @property
    def ok(self) -> bool:
        return self.error is None

    @property
    def status(self) -> str:
        return "completed" if self.ok else f"aborted: {self.error}"

    def trajectory_sha256(self) -> str:
        """sha256 of the measured q of every completed step (float64 little-endian, step-major)."""
        return hashlib.sha256(np.ascontiguousarray(self.q, dtype="<f8").tobytes()).hexdigest()

    def joint_metrics(self) -> list[dict]:
        """Per joint: RMSE, max and mean |e| (deg) over all completed steps, final lambda_d."""
        out = []
        e_deg = np.rad2deg(self.q - self.q_ref)
        for j, name in enumerate(self.config.joint_names):
            e = e_deg[:, j]
            have = e.size > 0
            out.append({
                "name": name,
                "rmse_deg": float(np.sqrt(np.mean(e ** 2))) if have else float("nan"),
                "max_abs_err_deg": float(np.max(np.abs(e))) if have else float("nan"),
                "mean_abs_err_deg": float(np.mean(np.abs(e))) if have else float("nan"),
                "lambda_d_final": float(self.lambda_d[-1, j]) if have else float("nan"),
            })
        return out

    def timing(self) -> dict:
        """Wall-clock statistics: per-step time and deadline misses, grant lateness.

        A realtime run whose plant measured each step (:attr:`exchange_latency`; the plant keeps
        the slots): ``step_time_s`` is the plant's time from step ``k``'s slot to COMMAND ``k``,
        a miss a step whose COMMAND came after its slot ended, and ``report_time_s`` the
        orchestrator's time from its own schedule's slot to the step's OBSERVATION. Otherwise:
        from the GRANT to the OBSERVATION, a miss a step reported after its slot.
        """
        if self.steps == 0:
            return {}
        dt = self.config.dt
        t0 = self.grant_wall[0]
        sched = t0 + np.arange(self.steps) * dt
        grant_late = self.grant_wall - sched
        plant_clock = self.config.realtime and self.exchange_latency is not None
        if plant_clock:
            step_s = self.exchange_latency
            late = step_s - dt   # > 0: COMMAND k reached the plant after the end of slot k
        else:
            step_s = self.done_wall - self.grant_wall
            late = self.done_wall - (sched + dt)   # > 0: step finished after its slot

        def pct(x):
            return {"p50": float(np.percentile(x, 50)), "p99": float(np.percentile(x, 99)),
                    "max": float(np.max(x))}

        missed = np.flatnonzero(late > 0.0)
        out = {"step_time_s": pct(step_s), "grant_jitter_s": pct(grant_late),
               "deadline_misses": int(missed.size),
               # where they were (the first 20 steps), and by how much each overran its slot
               "deadline_miss_steps": [int(k) for k in missed[:20]],
               "deadline_miss_overrun_s": [float(late[k]) for k in missed[:20]],
               "step_time_clock": "plant (slot to COMMAND)" if plant_clock else "orchestrator (GRANT to OBSERVATION)"}
        if plant_clock:
            report = self.done_wall - sched
            out["report_time_s"] = pct(report)
            out["reported_after_slot"] = int(np.count_nonzero(report > dt))
        return out

    def summary(self, recording: str | None = None, extra: dict | None = None) -> dict:
        sim_time = self.steps * self.config.dt
        out = {
            "steps": self.steps,
            "sim_time_s": sim_time,
            "wall_time_s": self.wall_time_s,
            "steps_per_s": self.steps / self.wall_time_s if self.wall_time_s > 0 else float("nan"),
            "recording": recording,
            "trajectory_sha256": self.trajectory_sha256(),
            "joints": self.joint_metrics(),
            "status": self.status,
            "run_id": self.config.run_id,
            "rejected_messages": int(sum(self.rejected.values())),
            "rejections": [{"reason": r, "count": c, "examples": self.rejected_examples.get(r, [])}
                           for r, c in sorted(self.rejected.items(), key=lambda rc: -rc[1])],
        }
        if self.refused_sessions:
            out["refused_sessions"] = dict(self.refused_sessions)
        if self.error is not None:
            out["error"] = str(self.error)
            out["end_code"] = self.end_code.name
            out["blamed"] = self.blamed.label
        if extra:
            out.update(extra)
        return out


_F = {name: i for i, name in enumerate(COMMAND_FIELDS)}


class Orchestrator:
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

    def _check_hello(self, h: Hello, sender: str = "") -> str | None:
        cfg = self.config
        if h.scenario_sha256 != cfg.scenario_sha256:
            diff = scenario_difference(self._scenarios.get(sender, b""), cfg.scenario_json)
            where = f": {'; '.join(diff)}" if diff else ""
            return (f"{h.role.label} (pid {h.pid}) runs another scenario (sha256 {h.scenario_sha256.hex()[:12]}"
                    f" != {cfg.scenario_sha256.hex()[:12]}){where}; start every participant with the same "
                    f"scenario and flags")
        if tuple(h.joint_names) != tuple(cfg.joint_names):
            return (f"{h.role.label} (pid {h.pid}) has joints {list(h.joint_names)}, "
                    f"expected {list(cfg.joint_names)}")
        return None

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

    def _startup(self) -> ParticipantError | None:
        cfg, keys = self.config, self.keys
        deadline = time.monotonic() + cfg.startup_timeout_s
        present: set[Role] = set()
        role_of = {keys.alive(r): r for r in (Role.PLANT, Role.CONTROLLER)}
        decode = self.codec.decode
        while len(self.hellos) < 2 or present != {Role.PLANT, Role.CONTROLLER}:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                missing = sorted({Role.PLANT.label, Role.CONTROLLER.label}
                                 - {r.label for r in self.hellos})
                return self._fail(EndCode.STARTUP_TIMEOUT, Role.NONE, 0,
                                  f"run {cfg.run_id}: no hello from {', '.join(missing)} within "
                                  f"{cfg.startup_timeout_s} s (start it with the command printed above, "
                                  f"same --run-id and Zenoh endpoints)")
            if self.startup_check is not None:
                problem = self.startup_check()
                if problem:
                    return self._fail(EndCode.STARTUP_TIMEOUT, Role.NONE, 0,
                                      f"run {cfg.run_id} could not start: {problem}")
            ev = self.transport.recv(min(remaining, 0.2))
            if ev is None:
                continue
            if type(ev) is Delivery:
                kind = ev.key.rpartition("/")[0].rpartition("/")[2]  # hello, scenario, abort (of role_k)
                role_k = keys.role_of(ev.key)
                if role_k is not None and kind == "hello":
                    try:
                        h = decode(ev.payload, MessageKind.HELLO)
                        self._check_key_role(h.role, role_k, "HELLO")
                        self._check_sender(h.role, ev.sender, "HELLO")
                    except ProtocolError as exc:
                        self._reject(exc)
                        continue
                    if (h.scenario_sha256 != cfg.scenario_sha256 and cfg.scenario_json
                            and ev.sender not in self._scenarios):
                        self._await_scenario(ev.sender, h.role, SCENARIO_GRACE_S)
                    problem = self._check_hello(h, ev.sender)
                    if problem:
                        return self._fail(EndCode.MISMATCH, h.role, 0, problem)
                    if h.role not in self.hellos:
                        self.log(f"orchestrator: {h.role.label} ready (pid {h.pid})")
                        self.sender_ids[h.role] = ev.sender
                    self.hellos[h.role] = h
                elif role_k is not None and kind == "scenario":
                    # kept per sender (a bounded few), matched to its HELLO by the sender id
                    if (ev.sender and len(ev.payload) <= SCENARIO_JSON_MAX
                            and (ev.sender in self._scenarios or len(self._scenarios) < 16)):
                        self._scenarios[ev.sender] = ev.payload
                elif role_k is not None and kind == "abort":
                    err = self._on_abort(ev.payload, 0, ev.sender, role_k)
                    if err is not None:
                        return err
                elif ev.key == keys.legacy_hello:
                    err = self._on_legacy_hello(ev.payload)
                    if err is not None:
                        return err
                else:
                    self._reject(ProtocolError(f"message on {ev.key} before the run started"))
            elif type(ev) is Presence:
                r = role_of.get(ev.key)
                if r is not None:
                    if ev.alive:
                        present.add(r)
                        self._present.add(ev.key)
                    elif r in self.hellos:
                        return self._fail(EndCode.DIED, r, 0, f"{r.label} disappeared before the run started")
        return None

    def _await_scenario(self, sender: str, role: Role, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` for ``sender``'s scenario description (it may arrive after the
        HELLO it preceded: another key), to name what differs before refusing it. The run is
        refused anyway: whatever else arrives meanwhile is dropped."""
        deadline = time.monotonic() + timeout_s
        key = self.keys.scenario(role)
        while sender not in self._scenarios:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return
            ev = self.transport.recv(remaining)
            if type(ev) is Delivery and ev.key == key and ev.sender == sender \
                    and len(ev.payload) <= SCENARIO_JSON_MAX:
                self._scenarios[sender] = ev.payload

    def _check_sender(self, role: Role, sender: str, what: str) -> None:
        """Raise ProtocolError unless ``sender`` may speak for ``role``: the session admitted to it
        (its first accepted HELLO; any identified session before that; the transport's source id).
        Another session's HELLO for a role that is taken is a second claimant: refused, and
        counted per role (:attr:`RunResult.refused_sessions`)."""
        if not sender:
            raise ProtocolError(f"{what} for role {role.name} from an unidentified sender (no source id)")
        known = self.sender_ids.get(role)
        if known is not None and sender != known:
            if what == "HELLO":
                claimants = self.refused.setdefault(role, set())
                if sender not in claimants and len(claimants) < 1000:
                    claimants.add(sender)
                    self.log(f"orchestrator: refused session {sender}: the {role.label} role of this run is "
                             f"held by session {known}")
            raise ProtocolError(f"{what} for role {role.name} from session {sender}, not the admitted one "
                                f"({known})")

    @staticmethod
    def _check_key_role(role: Role, key_role: Role, what: str) -> None:
        if role != key_role:
            raise ProtocolError(f"{what} naming role {role.name} on the {key_role.label}'s key")

    def _on_legacy_hello(self, payload: bytes) -> ParticipantError | None:
        """A HELLO on the version-2 key: if it is one (a participant of an older smcspo), answer it
        with an ABORT it can read (version 2's END/ABORT layout is this one's) and refuse the run."""
        try:
            magic, version, kind, tag, _, _, n, role, _ = HEADER_STRUCT.unpack_from(payload)
        except Exception:  # noqa: BLE001 - struct.error: shorter than a header
            version = None
        if (version is None or magic != MAGIC or version == PROTOCOL_VERSION or kind != int(MessageKind.HELLO)
                or tag != self.codec.tag or role not in (int(Role.PLANT), int(Role.CONTROLLER))):
            self._reject(ProtocolError(f"message on {self.keys.legacy_hello} (protocol version 2's HELLO key) "
                                       "that is not a HELLO of this run"))
            return None
        who = Role(role)
        reason = (f"{who.label} speaks protocol version {version}, this orchestrator {PROTOCOL_VERSION}: install "
                  "the same smcspo version on every host of the run")
        # a version-2 participant takes the sender of the first valid GRANT as the orchestrator
        # unless it was given --orchestrator-id: one GRANT of step 0 first, then the ABORT
        for put, msg in ((self._grant, self.codec.grant(0, 0.0)),
                         (self._control, self.codec.end(0, 0.0, EndCode.MISMATCH, who, reason, abort=True))):
            old = bytearray(msg)
            old[4:6] = int(version).to_bytes(2, "little")
            old[40:42] = int(n).to_bytes(2, "little")  # its joint count, so its decoder takes it
            try:
                put(bytes(old))
            except SmcspoError:
                pass
        err = self._fail(EndCode.MISMATCH, who, 0, reason)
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
                           xhat1=XH1[:done], exchange_latency=self._LAT[:done],
                           refused_sessions={r.label: len(ids) for r, ids in self.refused.items() if ids})
        if self.sink is not None:
            self.sink.close(result.status)
        return result

    def _take(self, payload: bytes, sender: str, now: float) -> bool:
        """Check one OBSERVATION batch and record its steps; False (and counted) if rejected.

        Checks beyond the codec's (magic, version, kind, run tag, length, finiteness,
        ``saturated``): it starts at the next unchecked step (no gap, duplicate or
        reordering), carries at most ``report_every`` steps, none beyond the grant, each
        at ``t_k = k dt`` exactly, and ``produced`` never goes back.
        """
        cfg = self.config
        k0 = self._done
        try:
            m = self._decode(payload, MessageKind.OBSERVATION, k0)
            self._check_sender(Role.PLANT, sender, "OBSERVATION")
            cnt = m.count
            last = k0 + cnt - 1
            if cnt > cfg.report_every:
                raise ProtocolError(f"OBSERVATION of {cnt} steps, more than report_every = {cfg.report_every}")
            if m.produced > self._granted:
                raise ProtocolError(f"OBSERVATION: sample {m.produced} was not granted (grant {self._granted})")
            if m.produced < self._produced:
                raise ProtocolError(f"OBSERVATION: produced {m.produced} < {self._produced} reported before")
            if last >= cfg.n_steps:
                raise ProtocolError(f"OBSERVATION: step {last} is past the run's {cfg.n_steps} steps")
            rec = m.records
            if cnt and not np.array_equal(rec[:, 0], np.arange(k0, k0 + cnt) * cfg.dt):
                raise ProtocolError(f"OBSERVATION steps {k0}..{last}: a time is not t_k = k dt")
        except ProtocolError as exc:
            self._reject(exc)
            return False
        self._produced = m.produced
        self._plant_heard = now
        if cnt == 0:
            if m.produced == k0 - 1 and k0 <= self._granted and k0 < cfg.n_steps:
                # an idle plant with every sample it made checked, though step k0 is granted: our
                # GRANT was lost on the way (or crossed this report): send it again
                self._grant(self.codec.grant(self._granted, self._granted * cfg.dt))
            return True
        n = cfg.n_joints
        a = 2
        q = rec[:, a:a + n]
        self._Q[k0:k0 + cnt] = q
        self._QREF[k0:k0 + cnt] = rec[:, self._c_qref:self._c_qref + n]
        self._LAM[k0:k0 + cnt] = rec[:, self._c_lam:self._c_lam + n]
        self._XH1[k0:k0 + cnt] = rec[:, self._c_xh1:self._c_xh1 + n]
        self._LAT[k0:k0 + cnt] = rec[:, 1]
        self._done_wall[k0:k0 + cnt] = now
        sink = self.sink
        if sink is not None:
            # columns (cnt, n) of the batch: 0 q, 1 qd, 2 tau_applied, then COMMAND_FIELDS from 3:
            # 3 tau, 4 tau_cmd, 5 saturated, 6 lambda_d, 7 lambda_hat, 8 cost, 9 cost_hp, 10 xhat1,
            # 11 xhat2, 12 xhat3, 13 psi_hat, 14 s_hat, 15 q_ref, 16 qd_ref, 17 qdd_ref
            v = [rec[:, a + i * n:a + (i + 1) * n] for i in range(18)]
            log_block(sink, StepBlock(
                k0, rec[:, 0], v[0], v[1], v[15], v[16], v[17], v[4], v[3], v[2],
                v[5] != 0.0, v[10], v[11], v[12], v[13], v[14], v[6], v[7], v[8], v[9],
                rec[:, 1], now - self._grant_wall[k0:k0 + cnt]))
        self._done = k0 + cnt
        return True

    def _drain(self, seconds: float) -> bool:
        """Take the OBSERVATION batches arriving within ``seconds`` (before blaming a participant);
        True if the run advanced (a step checked or the plant's ``produced`` moved)."""
        end = time.perf_counter() + seconds
        obs_key, pending = self.keys.observation, self._pending
        before = (self._done, self._produced)
        while True:
            while pending:
                self._take(*pending.popleft(), time.perf_counter())
            remaining = end - time.perf_counter()
            if remaining <= 0:
                return (self._done, self._produced) != before
            ev = self.transport.recv(remaining)
            if type(ev) is Delivery and ev.key == obs_key:
                pending.append((ev.payload, ev.sender))

    def _regrant(self, t: float) -> None:
        """After checking up to step ``done - 1``: grant up to ``done - 1 + W`` (realtime: the plant
        releases each granted step at its own clock's slot)."""
        cfg = self.config
        N, done = cfg.n_steps, self._done
        if done >= N:
            return
        horizon = min(N - 1, done - 1 + self._window)
        if horizon > self._granted:
            self._grant_wall[self._granted + 1:horizon + 1] = t
            self._grant(self.codec.grant(horizon, horizon * cfg.dt))
            self._granted = horizon

    def _blame(self) -> tuple[Role, str]:
        """Who is late at a deadline, and why (the run is at step ``done``).

        The plant reports at least every ``report_idle_s`` while it waits (a heartbeat): silent
        for several of them, it is frozen or stuck in a step; reporting, with sample ``done``
        published, it waits for the controller's command; else sample ``done`` is missing."""
        cfg, done = self.config, self._done
        silent = time.perf_counter() - self._plant_heard
        if silent > self._silent_s:
            return Role.PLANT, f"(no sample {done}; nothing from the plant for {silent:.2f} s)"
        if self._produced >= done:  # the plant published sample `done`; its command is missing
            return Role.CONTROLLER, f"(no command {done} reached the plant)"
        return Role.PLANT, f"(no sample {done})"

    def _steps(self, Q, QREF, LAM, grant_wall, done_wall):
        cfg, keys, tr = self.config, self.keys, self.transport
        N, dt = cfg.n_steps, cfg.dt
        self._Q, self._QREF, self._LAM = Q, QREF, LAM
        self._grant_wall, self._done_wall = grant_wall, done_wall
        self._decode = self.codec.decode
        n = cfg.n_joints
        self._c_qref = 2 + (3 + _F["q_ref"]) * n
        self._c_lam = 2 + (3 + _F["lambda_d"]) * n
        self._c_xh1 = 2 + (3 + _F["xhat1"]) * n
        self._produced = -1
        grant_msg = self.codec.grant
        put_grant = self._grant
        recv = tr.recv
        progress = self.progress
        pending = self._pending
        pop = pending.popleft
        take = self._take
        obs_key = keys.observation
        abort_keys = {keys.abort(Role.PLANT): Role.PLANT, keys.abort(Role.CONTROLLER): Role.CONTROLLER}
        hello_keys = {keys.hello(Role.PLANT): Role.PLANT, keys.hello(Role.CONTROLLER): Role.CONTROLLER}
        role_of = {keys.alive(Role.PLANT): Role.PLANT, keys.alive(Role.CONTROLLER): Role.CONTROLLER}
        deadline_s = cfg.step_deadline_s
        self._realtime = realtime = cfg.realtime
        self._window = REALTIME_GRANT_WINDOW if realtime else cfg.grant_window
        # a plant silent this long at a deadline is the late one (several missed heartbeats)
        self._silent_s = min(max(6 * cfg.report_idle_s, 0.3), deadline_s / 2)
        #: a wait that returns this much later than asked means this process was stopped or starved
        stalled_s = min(0.5, deadline_s / 4)
        now = time.perf_counter

        t_start = now()
        self._plant_heard = t_start
        self._granted = granted = min(N - 1, self._window - 1)
        grant_wall[:granted + 1] = t_start
        # the admitted sessions, on the grant key so that the plant has it before the first GRANT
        start = self.codec.start(self.sender_ids[Role.PLANT], self.sender_ids[Role.CONTROLLER])
        put_grant(start)
        next_start = t_start + 0.1
        put_grant(grant_msg(granted, granted * dt))
        last_progress = t_start
        next_progress = 500
        if progress is not None:
            progress(0, N)
        state = (self._done, self._produced)

        while self._done < N:
            # 1. every batch received so far (they land in ``pending``; _drain takes some too)
            while pending:
                take(*pop(), now())
            if (self._done, self._produced) != state:
                state = (self._done, self._produced)
                last_progress = t = now()
                done = self._done
                self._regrant(t)
                if progress is not None and (done >= next_progress or done == N):
                    progress(done, N)
                    next_progress = (done // 500 + 1) * 500
                if done >= N:
                    break
            # 2. wait for the next event (realtime too: the grants go out ahead of their slots and the
            # plant keeps the time, so the GRANT hop is on no step's critical path)
            timeout = last_progress + deadline_s - now()
            asked = now() + max(timeout, 0.0)
            ev = recv(timeout if timeout > 0 else 0.0)
            if ev is None:
                t = now()
                if t - asked > stalled_s:
                    # this process was stopped or starved past the deadline: the others may
                    # have been waiting for it; restart the clocks instead of blaming them
                    last_progress = self._plant_heard = t
                    continue
                if pending or t < last_progress + deadline_s:
                    continue
                # before blaming: what arrived meanwhile (receive threads starved under load)
                if self._drain(min(0.25, deadline_s / 4)):
                    continue
                done = self._done
                role, why = self._blame()
                return self._fail(EndCode.DEADLINE, role, done,
                                  f"{role.label} missed the {deadline_s} s deadline at step {done} {why}"), done
            kind = type(ev)
            if kind is Delivery:
                key = ev.key
                if key == obs_key:  # in-process: batches come through the inbox
                    pending.append((ev.payload, ev.sender))
                elif key in abort_keys:
                    self._drain(0.0)
                    err = self._on_abort(ev.payload, self._done, ev.sender, abort_keys[key])
                    if err is not None:
                        return err, self._done
                elif key in hello_keys:
                    # a late repetition of an admitted participant's HELLO is fine (it has not had its
                    # first input yet: START again, in case it was lost); another session's is refused
                    try:
                        h = self._decode(ev.payload, MessageKind.HELLO)
                        self._check_key_role(h.role, hello_keys[key], "HELLO")
                        self._check_sender(h.role, ev.sender, "HELLO")
                    except ProtocolError as exc:
                        self._reject(exc)
                        continue
                    if now() >= next_start:
                        put_grant(start)
                        next_start = now() + 0.1
                elif key == keys.legacy_hello:
                    err = self._on_legacy_hello(ev.payload)
                    if err is not None:
                        return err, self._done
                # else: a late repetition of a participant's scenario description (diagnostic only)
            elif kind is Presence:
                r = role_of.get(ev.key)
                if r is not None and not ev.alive:
                    self._present.discard(ev.key)
                    # the plant reports what it holds within report_idle_s of going idle: take it first
                    self._drain(min(0.25, deadline_s))
                    step = self._done
                    return self._fail(EndCode.DIED, r, step,
                                      f"{r.label} died at step {step} (its liveliness token vanished)"), step
        return None, self._done
