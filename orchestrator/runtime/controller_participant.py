"""The controller participant: answers SAMPLE ``k`` with COMMAND ``k``.

:class:`ControllerParticipant` computes ``tau_k`` and its telemetry from the plant's sample and the
reference at ``t_k`` (computed :data:`REF_BLOCK` steps at a time), written into a reusable
COMMAND frame; :func:`command_arrays` lists a controller output's arrays in wire order.
"""

from __future__ import annotations

import numpy as np

from smcspo.common.errors import ProtocolError
from smcspo.orchestrator.runtime.participant_base import Participant, ParticipantConfig, _Held
from smcspo.orchestrator.runtime.protocol import Role
from smcspo.orchestrator.runtime.transport import Transport

#: Steps of reference the controller participant computes at once (``trajectory.sample_many``).
REF_BLOCK = 256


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
            self._ref_from(k)
            i = 0
        if self._ref_t[i] != t:  # not on the grid (never in a run: t_k = k dt is checked)
            return self._ref(t)
        return self._ref_block[i]

    def _ref_from(self, k: int) -> None:
        """Compute the reference block of steps ``k .. k + REF_BLOCK - 1``."""
        self._ref_k0 = k
        self._ref_t = np.arange(k, k + REF_BLOCK) * self.config.dt
        self._ref_block = self._ref_many(self._ref_t)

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
        if self._ref_many is not None and k + 1 - self._ref_k0 == len(self._ref_t):
            # the block ends with this step: compute the next one now, after COMMAND k went out,
            # not on step k+1's critical path (REF_BLOCK steps at once take up to about a millisecond)
            self._ref_from(k + 1)


def command_arrays(out, q_ref, qd_ref, qdd_ref) -> tuple[np.ndarray, ...]:
    """The 15 arrays of a COMMAND, in :data:`COMMAND_FIELDS` order, from a ``ControlOutput``."""
    return (out.tau, out.tau_cmd, np.asarray(out.saturated, dtype=float), out.lambda_d, out.lambda_hat,
            out.cost, out.cost_hp, out.xhat1, out.xhat2, out.xhat3, out.psi_hat, out.s_hat,
            q_ref, qd_ref, qdd_ref)
