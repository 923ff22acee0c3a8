"""The orchestrator's start-up: admitting one plant and one controller before the first step.

:class:`StartupMixin` (a base of :class:`~orchestrator.runtime.orchestrator.Orchestrator`)
waits for both participants' HELLO, checks each (scenario sha256, joints; a refused one is told
which scenario keys differ), admits the first session of each role and refuses the others,
checks that later messages come from the admitted sessions, and answers a participant of
protocol version 2 with an ABORT it can read.
"""

from __future__ import annotations

import time

from smcspo.common.errors import ParticipantError, ProtocolError, SmcspoError
from smcspo.orchestrator.runtime.protocol import (
    HEADER_STRUCT, MAGIC, PROTOCOL_VERSION, SCENARIO_JSON_MAX, EndCode, Hello, MessageKind, Role,
    scenario_difference,
)
from smcspo.orchestrator.runtime.transport import Delivery, Presence

#: Longest wait for a refused participant's scenario description, s (it names the keys that differ).
SCENARIO_GRACE_S = 1.0


class StartupMixin:
    """HELLO checks and admission (the orchestrator's start-up; see the module docstring)."""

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
