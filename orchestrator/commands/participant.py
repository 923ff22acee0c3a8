"""What ``smcspo plant`` and ``smcspo controller`` share: their arguments and their process.

Each participant command joins a run started with ``smcspo run --join``: the same
arguments (scenario, ``--run-id``, Zenoh, ``--orchestrator-id``, ``--cpus``) and the
same life (CPU affinity and real-time set-up before Zenoh starts its threads, one
Zenoh session, the participant's loop, its model closed whatever happens, the
messages it rejected printed at the end).
"""

from __future__ import annotations

import sys


def add_participant_arguments(p) -> None:
    """The arguments of a participant command (``smcspo plant``, ``smcspo controller``)."""
    from smcspo.orchestrator.commands.run import add_zenoh_arguments
    from smcspo.orchestrator.runtime.cpus import add_cpu_argument
    from smcspo.orchestrator.runtime.scenario import add_scenario_arguments

    add_scenario_arguments(p)
    p.add_argument("--run-id", required=True, help="the run to join (printed by `smcspo run --join`)")
    add_zenoh_arguments(p)
    add_orchestrator_id_argument(p)
    add_cpu_argument(p)


def add_orchestrator_id_argument(p) -> None:
    p.add_argument("--orchestrator-id", metavar="ZID",
                   help="the orchestrator's Zenoh session id (printed by `smcspo run --join`): START, GRANT, END and "
                        "ABORT are accepted from it only (default: from the sender of the first valid START)")


def participant_config(scn, run_id: str, orchestrator_id: str | None = None):
    from smcspo.orchestrator.runtime.runs import report_idle_s
    from smcspo.orchestrator.runtime.participants import ParticipantConfig
    from smcspo.orchestrator.runtime.protocol import validate_run_id

    return ParticipantConfig(validate_run_id(run_id), scn.sha256(), scn.joint_names, scn.dt,
                             startup_timeout_s=scn.startup_timeout_s,
                             silence_timeout_s=max(10.0, 4 * scn.step_deadline_s),
                             report_every=scn.report_every, report_idle_s=report_idle_s(scn),
                             n_steps=scn.n_steps, orchestrator_id=orchestrator_id or None,
                             grant_window=1 if scn.realtime else scn.grant_window,
                             scenario_json=scn.physics_json(), realtime=scn.realtime)


def print_rejections(who: str, rejections) -> None:
    """The messages a participant rejected, one line per reason (stderr)."""
    if rejections:
        print(f"{who}: rejected {rejections.total} messages:", file=sys.stderr)
        for line in rejections.lines():
            print(f"  {line}", file=sys.stderr)


def run_participant(args, role: str, build, start, close) -> int:
    """Run participant ``role`` (``"plant"``, ``"controller"``) of the run ``args`` name; its exit code.

    ``build(scenario)`` makes its model (the plant; the controller and the
    trajectory), ``start(transport, config, scenario, model)`` the participant
    over the Zenoh transport, and ``close(model)`` releases the model at the end,
    also when the run fails.
    """
    from smcspo.orchestrator.commands.run import zenoh_settings
    from smcspo.orchestrator.runtime.cpus import apply_cpu_affinity
    from smcspo.orchestrator.runtime.scenario import load_scenario, scenario_overrides_from_args
    from smcspo.orchestrator.runtime.zenoh_transport import ZenohTransport

    apply_cpu_affinity(args.cpus, role)  # before Zenoh starts its threads
    scn = load_scenario(args.scenario, scenario_overrides_from_args(args))
    cfg = participant_config(scn, args.run_id, args.orchestrator_id)
    settings = zenoh_settings(args, role, scn)
    if scn.realtime:  # SCHED_FIFO, mlockall, timer slack before Zenoh starts its threads (they inherit them)
        from smcspo.orchestrator.runtime.pacer import enter_realtime
        for note in (n for n in enter_realtime() if not n.endswith(": applied")):
            print(f"{role}: realtime: {note}", file=sys.stderr)
    model = build(scn)
    try:
        transport = ZenohTransport(settings)
        try:
            part = start(transport, cfg, scn, model)
            if scn.realtime:
                from smcspo.orchestrator.runtime.pacer import freeze_heap
                freeze_heap()
            code = part.run()
        finally:
            transport.close()
    finally:
        close(model)
    print_rejections(role, part.rejections)
    return code
