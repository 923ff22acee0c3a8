"""``smcspo report FILE``: per-joint tracking metrics of a recording, and PNG plots."""

from __future__ import annotations

import json
from pathlib import Path


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "report",
        help="print per-joint metrics of a recording and write PNG plots",
        description=(
            "Per joint: RMSE, max |e|, mean |e| (deg), IAE, ISE, ITAE (rad based, trapezoid rule), control "
            "effort (RMS torque, N m), chattering (total variation of the torque, N m), saturated fraction, "
            "final lambda_d; e = q - q_ref. Writes tracking.png, error.png, lambda_d.png, cost.png and "
            "torque.png into --out (default: <FILE without .rrd>-report/)."
        ),
    )
    p.add_argument("file", metavar="FILE", help="an smcspo .rrd recording")
    p.add_argument("--out", type=Path, default=None, help="folder for the PNG plots")
    p.add_argument("--no-plots", action="store_true", help="only print the metrics")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    p.set_defaults(handler=_handler)


def _handler(args) -> int:
    from smcspo.orchestrator.recording import report
    from smcspo.orchestrator.recording import read_recording

    from smcspo.orchestrator.commands.replay import warn_if_unfinished

    run = read_recording(args.file)
    warn_if_unfinished(run)
    metrics = report.run_metrics(run) if run.n_steps else []  # a run that ended before step 0
    plots = {}
    if not args.no_plots and run.n_steps:
        out = args.out if args.out is not None else run.path.with_name(run.path.stem + "-report")
        plots = report.write_plots(run, out)
    if args.json:
        print(json.dumps(report.report_dict(run, metrics, plots), indent=2))
    else:
        print(report.format_report(run, metrics) if run.n_steps else
              f"{run.path}: scenario {run.scenario_name!r}, 0 steps (the run ended before its first step), "
              "status " + (run.status if run.complete
                             else "INCOMPLETE (the run was killed before closing its recording)"))
        for name, path in plots.items():
            print(f"  {name:<9} {path}")
    return 0
