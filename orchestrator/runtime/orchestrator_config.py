"""What goes into and comes out of a run: the sinks, :class:`OrchestratorConfig`, :class:`RunResult`.

A sink receives every checked step (:class:`ListSink` keeps them, :class:`BackgroundSink` hands
them to a slow sink on a thread of its own); :class:`OrchestratorConfig` is one run's settings;
:class:`RunResult` what the run produced, its summary and its wall-clock :meth:`RunResult.timing`.
"""

from __future__ import annotations

import hashlib
import queue
import threading
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from smcspo.common.errors import ParticipantError
from smcspo.orchestrator.runtime.protocol import EndCode, Role
from smcspo.orchestrator.runtime.records import StepBlock, StepRecord, log_block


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
    cost: np.ndarray | None = None    # (steps, n) the ES cost J(k) (shared ES: the shared cost on every joint)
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
