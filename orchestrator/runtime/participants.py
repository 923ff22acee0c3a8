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

import dataclasses

from smcspo.orchestrator.runtime.controller_participant import (  # noqa: F401 - re-exported
    REF_BLOCK, ControllerParticipant, command_arrays,
)
from smcspo.orchestrator.runtime.participant_base import (  # noqa: F401 - re-exported
    EXIT_ABORTED, EXIT_ERROR, EXIT_OK, Participant, ParticipantConfig,
)
from smcspo.orchestrator.runtime.plant_participant import PlantParticipant  # noqa: F401 - re-exported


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
