"""``smcspo plant [SCENARIO] --run-id ID``: the plant participant as its own process."""

from __future__ import annotations


def register(subparsers) -> None:
    from smcspo.orchestrator.commands.participant import add_participant_arguments

    p = subparsers.add_parser("plant", help="run the plant participant of a run (PyBullet or FMU)")
    add_participant_arguments(p)
    p.set_defaults(handler=handle)


def handle(args) -> int:
    from smcspo.orchestrator.commands.participant import run_participant
    from smcspo.orchestrator.runtime.participants import PlantParticipant

    def start(transport, cfg, scn, plant):
        return PlantParticipant(transport, cfg, plant, scn.q0, scn.qd0, scn.actuation_delay_steps)

    return run_participant(args, "plant", lambda scn: scn.build_plant(), start, lambda plant: plant.close())
