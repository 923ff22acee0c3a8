"""``smcspo sweep SPEC.toml``: a parameter sweep or Monte Carlo study on Dask; ``smcspo sweep report DIR``.

Every point of the SPEC (see orchestrator/experiments/sweep.py, or docs/sweeps.md)
is checked like ``smcspo run`` checks a scenario before anything runs, then run
to the end on a Dask cluster: ``--workers N`` worker processes started here
(default: one per CPU; 0 runs the points in this process, one after the other),
or an existing cluster with ``--scheduler tcp://HOST:PORT`` (``dask scheduler``
and ``dask worker`` on any hosts, this project installed on each). Each point
runs in-process on its worker; ``--distributed`` runs it through Zenoh
(``smcspo run`` with plant and controller processes).

DIR (``--out``, default recordings/sweep-<UTC>-<id>/) gets results.parquet and
results.csv (one row per point, rewritten as points finish), spec.toml, and with
``--record`` each point's point-NNNN.rrd. ``--resume DIR`` runs only the points
without a row. Exit code 0 when every point ran (completed, or aborted: a run
that stopped early, e.g. diverged, is a result), 1 when a point failed or was
lost, 2 for a bad SPEC or option (before anything runs).
"""

from __future__ import annotations

import argparse
import sys


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "sweep", help="run a parameter sweep / Monte Carlo study on Dask; `sweep report DIR` plots it",
        usage="smcspo sweep SPEC.toml [options]\n       smcspo sweep --resume DIR [options]\n"
              "       smcspo sweep report DIR",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("target", nargs="*", metavar="SPEC.toml | report DIR",
                   help="the sweep SPEC, or `report DIR` to plot a finished sweep")
    from smcspo.orchestrator.experiments.engine import add_engine_arguments

    add_engine_arguments(p, default="one worker per CPU")
    p.add_argument("--distributed", action="store_true",
                   help="run each point through Zenoh (plant and controller processes) instead of in-process")
    p.add_argument("--out", metavar="DIR", help="results directory (default recordings/sweep-<UTC>-<id>/)")
    p.add_argument("--record", action="store_true", help="keep each point's recording as DIR/point-NNNN.rrd")
    p.add_argument("--resume", metavar="DIR", help="continue the sweep in DIR: run only its points without a row")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(handler=handle)


def handle(args) -> int:
    from smcspo.common.errors import ScenarioError

    target = list(args.target)
    if target and target[0] == "report":
        if len(target) != 2:
            raise ScenarioError("usage: smcspo sweep report DIR")
        return _report(target[1])
    if len(target) > 1:
        raise ScenarioError(f"one SPEC file, got {len(target)} arguments: {' '.join(target)}")
    if args.resume and args.out:
        raise ScenarioError("--resume DIR writes into DIR; leave out --out")
    from smcspo.orchestrator.experiments import sweep
    from smcspo.orchestrator.experiments.engine import check_scheduler_address, engine_from_args

    if args.scheduler is not None:
        check_scheduler_address(args.scheduler)
    prep = sweep.prepare(target[0] if target else None, args.out, args.resume)
    todo = len(prep.points) - len(prep.done_rows)
    progress = sweep.SweepProgress(len(prep.points), len(prep.done_rows), enabled=sys.stderr.isatty())
    if not args.json:
        print(f"sweep: {len(prep.points)} points ({todo} to run) of {prep.spec.scenario} "
              f"over {', '.join(prep.spec.keys)} -> {prep.out}", file=sys.stderr)
    with engine_from_args(args) as engine:
        summary = sweep.run_sweep(prep, engine, distributed=args.distributed, record=args.record,
                                  progress=progress)
    if args.json:
        import json
        json.dump(summary, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        st = summary["by_status"]
        print(f"{summary['points']} points: " + ", ".join(f"{n} {s}" for s, n in st.items() if n)
              + f" ({summary['ran']} run, {summary['skipped']} kept) in {summary['wall_time_s']:.1f} s "
              f"on {summary['engine']}")
        print(f"results: {summary['out']}/results.parquet, results.csv")
    return 1 if summary["by_status"]["failed"] or summary["by_status"]["lost"] else 0


def _report(d: str) -> int:
    from smcspo.orchestrator.experiments.sweep_report import report

    path = report(d)
    print(f"wrote {path} and its plots in {path.parent / 'plots'}")
    return 0
