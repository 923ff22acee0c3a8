"""The plant participant: steps a plant when granted and commanded, and reports every step.

:class:`PlantParticipant` publishes SAMPLE ``k``, takes COMMAND ``k``, records both halves of the
step into the open OBSERVATION batch and reports it to the orchestrator; in a realtime run it
keeps the slots itself (each sample at its own clock's ``t_0 + k dt``, :class:`~.pacer.Pacer`).
"""

from __future__ import annotations

import collections
import struct
import threading
import time

import numpy as np

from smcspo.common.errors import ProtocolError
from smcspo.orchestrator.runtime.pacer import Pacer
from smcspo.orchestrator.runtime.participant_base import _START_KIND, Participant, ParticipantConfig, _Refused
from smcspo.orchestrator.runtime.protocol import (
    HEADER_SIZE, REALTIME_GRANT_WINDOW, Role, max_observation_records, observation_record_size,
)
from smcspo.orchestrator.runtime.transport import Transport

_T_LAT = struct.Struct("<dd")  # t, exchange_latency_s of an OBSERVATION record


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
    and holds sample ``k`` until the grant. In a real-time run
    (``config.realtime``) it keeps the slots itself: step ``k`` is reported as
    soon as COMMAND ``k`` is in, the plant is stepped, and sample ``k+1`` is
    held until its slot ``t_0 + (k+1) dt`` on this plant's clock (its grant came
    a period before), so neither the grant nor the plant step is on a slot's
    critical path.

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
            self._forget_checked(g)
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

    def _forget_checked(self, g: int) -> None:
        """GRANT ``g`` says every step before ``g - W + 1`` is checked: the reports that hold only
        such steps are not kept for a re-send any more (without this, a plant that is never idle
        kept every report of the run)."""
        checked = g - self._window + 1
        unacked = self._unacked
        if unacked and unacked[0][0] < checked:
            with self._blk:
                while unacked and unacked[0][0] < checked:
                    unacked.popleft()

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
            for _, msg in self._unacked:  # what no GRANT acknowledged yet (_forget_checked drops the rest)
                self._obs_put(msg)
                self.resent += 1
        if self.cmd_k < self.next_k - 1 and self._smsg:  # SAMPLE next_k - 1 out, its COMMAND not in
            self._put(self._smsg)
            self.resent += 1

    def on_finish(self) -> None:
        self._flush()
