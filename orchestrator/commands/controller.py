"""``smcspo controller [SCENARIO] --run-id ID``: the controller participant as its own process."""

from __future__ import annotations


def register(subparsers) -> None:
    from smcspo.orchestrator.commands.participant import add_participant_arguments

    p = subparsers.add_parser("controller", help="run the controller participant of a run (SMCSPO+ES)")
    add_participant_arguments(p)
    p.set_defaults(handler=handle)


def handle(args) -> int:
    from smcspo.orchestrator.commands.participant import run_participant
    from smcspo.orchestrator.runtime.participants import ControllerParticipant
    from smcspo.orchestrator.runtime.scenario import close_controller

    def build(scn):
        return scn.build_controller(), scn.build_trajectory()

    def start(transport, cfg, scn, model):
        return ControllerParticipant(transport, cfg, *model)

    return run_participant(args, "controller", build, start, lambda model: close_controller(model[0]))
