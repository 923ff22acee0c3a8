"""``smcspo controller [SCENARIO] --run-id ID``: the controller participant as its own process."""

from __future__ import annotations

import sys


def register(subparsers) -> None:
    from smcspo.orchestrator.commands.run import add_zenoh_arguments
    from smcspo.orchestrator.commands.plant import add_orchestrator_id_argument
    from smcspo.orchestrator.runtime.cpus import add_cpu_argument
    from smcspo.orchestrator.runtime.scenario import add_scenario_arguments

    p = subparsers.add_parser("controller", help="run the controller participant of a run (SMCSPO+ES)")
    add_scenario_arguments(p)
    p.add_argument("--run-id", required=True, help="the run to join (printed by `smcspo run --join`)")
    add_zenoh_arguments(p)
    add_orchestrator_id_argument(p)
    add_cpu_argument(p)
    p.set_defaults(handler=handle)


def handle(args) -> int:
    from smcspo.orchestrator.commands.plant import participant_config, print_rejections
    from smcspo.orchestrator.commands.run import zenoh_settings
    from smcspo.orchestrator.runtime.cpus import apply_cpu_affinity
    from smcspo.orchestrator.runtime.participants import ControllerParticipant
    from smcspo.orchestrator.runtime.scenario import close_controller, load_scenario, scenario_overrides_from_args
    from smcspo.orchestrator.runtime.zenoh_transport import ZenohTransport

    apply_cpu_affinity(args.cpus, "controller")  # before Zenoh starts its threads
    scn = load_scenario(args.scenario, scenario_overrides_from_args(args))
    cfg = participant_config(scn, args.run_id, args.orchestrator_id)
    settings = zenoh_settings(args, "controller", scn)
    if scn.realtime:  # SCHED_FIFO, mlockall, timer slack before Zenoh starts its threads (they inherit them)
        from smcspo.orchestrator.runtime.pacer import enter_realtime
        for note in (n for n in enter_realtime() if not n.endswith(": applied")):
            print(f"controller: realtime: {note}", file=sys.stderr)
    controller, trajectory = scn.build_controller(), scn.build_trajectory()
    try:
        transport = ZenohTransport(settings)
        try:
            part = ControllerParticipant(transport, cfg, controller, trajectory)
            if scn.realtime:
                from smcspo.orchestrator.runtime.pacer import freeze_heap
                freeze_heap()
            code = part.run()
        finally:
            transport.close()
    finally:
        close_controller(controller)
    print_rejections("controller", part.rejections)
    return code
