"""One point per cycle of a periodic task in the recording: the cycle cost and the gain.

A run whose trajectory is ``kind = "cycles"`` is a sequence of cycles of ``M`` samples after a
start-up hold of ``k0`` samples (:func:`orchestrator.runtime.runs.cycle_metrics` defines them).
:class:`CycleSink` sits in front of a :class:`~orchestrator.recording.recorder.Recorder`, passes
every step on, and at the last sample of each cycle logs, through
:meth:`Recorder.log_cycle`, that cycle's cost ``C_c`` (the mean of the ES cost ``J(k)`` of the
chosen joint over the cycle: what ES over cycles acts on) and its gain ``lambda_d`` (at the
cycle's last sample): entities ``/cycles/cost`` and ``/cycles/lambda_d`` (docs/recording.md).
A cycle is logged once it is complete, so an aborted run keeps every cycle it finished.
"""

from __future__ import annotations

import numpy as np


def cycle_layout(scn) -> tuple[int, int, int] | None:
    """``(k0, M, joint)`` of a ``"cycles"`` scenario (None for any other trajectory): the first sample
    of cycle 0, samples per cycle, and the 0-based joint whose cost and gain are logged (the shared
    ES cost's joint, else joint 2, as ``smcspo run``'s summary does)."""
    if getattr(scn, "trajectory_kind", None) != "cycles" or scn.plant_kind == "fake":
        return None
    from smcspo.controller.trajectory import cycle_period
    from smcspo.orchestrator.runtime.runs import CYCLE_JOINT_DEFAULT

    sc = scn.controller.get("shared_cost", "sum")
    joint = sc if isinstance(sc, int) and not isinstance(sc, bool) and scn.controller.get(
        "es_mode") == "shared" else CYCLE_JOINT_DEFAULT
    k0 = int(round(scn.t_hold / scn.dt))
    M = int(round(cycle_period(scn.t_move, scn.t_hold) / scn.dt))
    return k0, M, min(joint, scn.n_joints - 1)


class CycleSink:
    """A recorder's front: every step to ``recorder``, and one :meth:`Recorder.log_cycle` per completed
    cycle of the layout ``(k0, M, joint)`` (:func:`cycle_layout`). Other attributes are the recorder's."""

    def __init__(self, recorder, k0: int, M: int, joint: int) -> None:
        self.recorder, self.k0, self.M, self.joint = recorder, int(k0), int(M), int(joint)
        self._sum = 0.0          # sum of J(k) over the current cycle so far
        self._next = self.k0     # the next step expected (steps arrive in order)

    def __getattr__(self, name):
        return getattr(self.recorder, name)

    def _take(self, k0: int, cost: np.ndarray, lam: np.ndarray) -> None:
        """Steps ``k0 ..`` with the chosen joint's ``cost`` and ``lambda_d`` (shape (m,))."""
        M, c0 = self.M, self.k0
        k = k0
        while k < k0 + len(cost):
            if k < c0:                                   # the start-up hold
                k = c0
                continue
            end = c0 + ((k - c0) // M + 1) * M           # one past the last sample of k's cycle
            hi = min(end, k0 + len(cost))
            self._sum += float(np.sum(cost[k - k0:hi - k0]))
            if hi == end:
                self.recorder.log_cycle((end - c0) // M - 1, end - 1, self._sum / M, float(lam[end - 1 - k0]))
                self._sum = 0.0
            k = hi

    def log_step(self, record) -> None:
        self.recorder.log_step(record)
        self._take(int(record.k), np.asarray(record.cost)[self.joint:self.joint + 1],
                   np.asarray(record.lambda_d)[self.joint:self.joint + 1])

    def log_steps(self, block) -> None:
        from smcspo.orchestrator.runtime.records import log_block

        log_block(self.recorder, block)
        self._take(int(block.k0), np.asarray(block.cost)[:, self.joint], np.asarray(block.lambda_d)[:, self.joint])

    def close(self, status: str = "completed") -> None:
        self.recorder.close(status)
