"""``smcspo orchestrate [SCENARIO] --run-id ID``: only the orchestrator of a run, as its own process.

It listens (``--listen``, default ``tcp/127.0.0.1:7447``) and waits for a
plant and a controller started with the same scenario, run id and
``--connect`` to this endpoint; then it runs every step, records, and prints
the summary. With ``--secure DIR`` the default is ``tls/127.0.0.1:7447`` and
only ``tls/`` endpoints are accepted (docs/security.md).
"""

from __future__ import annotations

import argparse
import sys


def register(subparsers) -> None:
    from smcspo.orchestrator.commands.run import add_view_arguments, add_zenoh_arguments
    from smcspo.orchestrator.runtime.scenario import add_scenario_arguments

    p = subparsers.add_parser("orchestrate", help="run only the orchestrator of a run (participants join)",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_scenario_arguments(p)
    p.add_argument("--run-id", required=True, help="run identifier the participants use")
    p.add_argument("--realtime", action="store_true", help="pace the steps to the wall clock")
    p.add_argument("--json", action="store_true", help="print the run summary as JSON")
    from smcspo.orchestrator.commands.progress import add_quiet_argument
    add_quiet_argument(p)
    rec = p.add_mutually_exclusive_group()
    rec.add_argument("--record", metavar="PATH", help="record to this .rrd file")
    rec.add_argument("--no-record", action="store_true", help="do not record")
    add_view_arguments(p)
    add_zenoh_arguments(p)
    p.set_defaults(handler=handle)


def handle(args) -> int:
    from smcspo.orchestrator.commands.progress import wanted
    from smcspo.orchestrator.commands.run import (
        Progress, end_viewer, finish, open_sink, orchestrator_config, recording_path, start_viewer, warn_if_exposed,
        zenoh_settings,
    )
    from smcspo.orchestrator.runtime.orchestrator import Orchestrator
    from smcspo.orchestrator.runtime.protocol import validate_run_id
    from smcspo.orchestrator.runtime.scenario import check_scenario_runs, load_scenario, scenario_overrides_from_args
    from smcspo.orchestrator.runtime.zenoh_transport import ZenohTransport

    scn = load_scenario(args.scenario, scenario_overrides_from_args(args))
    check_scenario_runs(scn)
    run_id = validate_run_id(args.run_id)
    realtime = bool(args.realtime or scn.realtime)
    settings = zenoh_settings(args, "orchestrator", scn)
    warn_if_exposed(settings, "orchestrate")
    rec_path = recording_path(scn, args, run_id)
    viewer = start_viewer(args, rec_path)
    transport = ZenohTransport(settings, default_listen=("tcp/127.0.0.1:7447",))
    print(f"run {run_id}: orchestrator session {transport.id}; start each participant with "
          f"--orchestrator-id {transport.id}", file=sys.stderr, flush=True)
    try:
        sink = open_sink(scn, rec_path, run_id, "orchestrate", realtime=realtime,
                         live=getattr(args, "live_url", None))
        log = (lambda m: print(m, file=sys.stderr)) if not args.json else None
        pacer = None
        if realtime:  # as smcspo run --realtime: SCHED_FIFO etc. where permitted, an absolute-deadline pacer
            from smcspo.orchestrator.commands.run import enter_realtime_mode
            from smcspo.orchestrator.runtime.pacer import Pacer, freeze_heap
            enter_realtime_mode(args.json)
            pacer = Pacer(scn.dt)
            freeze_heap()
        result = Orchestrator(transport, orchestrator_config(scn, run_id, realtime), sink=sink,
                              progress=Progress(wanted(args), scn.dt), log=log, pacer=pacer).run()
    except BaseException:
        if viewer is not None:
            viewer.stop(keep_window=True)
        raise
    finally:
        transport.close()
        if realtime:
            from smcspo.orchestrator.runtime.pacer import leave_realtime
            leave_realtime()
    code = finish(result, scn, rec_path, args, "orchestrate", realtime)
    end_viewer(viewer, args)
    return code
