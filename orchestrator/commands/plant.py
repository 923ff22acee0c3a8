"""``smcspo plant [SCENARIO] --run-id ID``: the plant participant as its own process."""

from __future__ import annotations

import sys


def register(subparsers) -> None:
    from smcspo.orchestrator.commands.run import add_zenoh_arguments
    from smcspo.orchestrator.runtime.cpus import add_cpu_argument
    from smcspo.orchestrator.runtime.scenario import add_scenario_arguments

    p = subparsers.add_parser("plant", help="run the plant participant of a run (PyBullet or FMU)")
    add_scenario_arguments(p)
    p.add_argument("--run-id", required=True, help="the run to join (printed by `smcspo run --join`)")
    add_zenoh_arguments(p)
    add_orchestrator_id_argument(p)
    add_cpu_argument(p)
    p.set_defaults(handler=handle)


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


def handle(args) -> int:
    from smcspo.orchestrator.commands.run import zenoh_settings
    from smcspo.orchestrator.runtime.cpus import apply_cpu_affinity
    from smcspo.orchestrator.runtime.participants import PlantParticipant
    from smcspo.orchestrator.runtime.scenario import load_scenario, scenario_overrides_from_args
    from smcspo.orchestrator.runtime.zenoh_transport import ZenohTransport

    apply_cpu_affinity(args.cpus, "plant")  # before Zenoh starts its threads
    scn = load_scenario(args.scenario, scenario_overrides_from_args(args))
    cfg = participant_config(scn, args.run_id, args.orchestrator_id)
    settings = zenoh_settings(args, "plant", scn)
    if scn.realtime:  # SCHED_FIFO, mlockall, timer slack before Zenoh starts its threads (they inherit them)
        from smcspo.orchestrator.runtime.pacer import enter_realtime
        for note in (n for n in enter_realtime() if not n.endswith(": applied")):
            print(f"plant: realtime: {note}", file=sys.stderr)
    plant = scn.build_plant()
    try:
        transport = ZenohTransport(settings)
        try:
            part = PlantParticipant(transport, cfg, plant, scn.q0, scn.qd0, scn.actuation_delay_steps)
            if scn.realtime:
                from smcspo.orchestrator.runtime.pacer import freeze_heap
                freeze_heap()
            code = part.run()
        finally:
            transport.close()
    finally:
        plant.close()
    print_rejections("plant", part.rejections)
    return code
