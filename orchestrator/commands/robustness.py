"""``smcspo robustness --out DIR``: SMCSPO, PD and computed torque under payload, friction and sensor noise."""

from __future__ import annotations

import sys
from pathlib import Path


def register(subparsers) -> None:
    from smcspo.orchestrator.experiments import robustness as rb

    p = subparsers.add_parser(
        "robustness",
        help="robustness study: payload, friction, sensor noise; SMCSPO vs PD vs computed torque",
        description=(
            "Runs the scenario's arm (default paper-sim) with a payload picked up mid-move, friction "
            "around a nominal value and sensor noise on/off, under SMCSPO at a tuned gain, SMCSPO+ES online, "
            "PD and computed torque with the nominal model; writes robustness.json, robustness.png and "
            "robustness.md (a table of RMSE, max error, torque RMS, chattering) into DIR."),
    )
    p.add_argument("--out", type=Path, required=True, help="output folder (created)")
    p.add_argument("--scenario", default="paper-sim", help="scenario name or TOML file (default paper-sim)")
    p.add_argument("--payloads", type=float, nargs="+", default=list(rb.PAYLOADS), metavar="KG",
                   help=f"payload masses, kg (default {' '.join(f'{x:g}' for x in rb.PAYLOADS)})")
    p.add_argument("--friction", type=float, nargs="+", default=list(rb.FRICTION_SCALES), metavar="SCALE",
                   help="friction scales of the nominal friction (default 0.5 1 1.5)")
    p.add_argument("--noise", choices=("off", "on", "both"), default="both", help="sensor noise (default both)")
    p.add_argument("--controllers", nargs="+", choices=rb.CONTROLLERS, default=list(rb.CONTROLLERS))
    p.add_argument("--lambda-tuned", type=float, default=rb.LAMBDA_TUNED,
                   help=f"lambda_d of the tuned SMCSPO, 1/s (default {rb.LAMBDA_TUNED:g})")
    p.add_argument("--quick", action="store_true",
                   help="1.2 s runs (0.3 s hold, 0.7 s move), for tests")
    p.add_argument("--set", action="append", metavar="TABLE.KEY=VALUE", help="scenario override, repeatable")
    from smcspo.orchestrator.experiments.engine import add_engine_arguments

    add_engine_arguments(p, default="0")
    p.set_defaults(handler=_handler)


def _handler(args) -> int:
    from smcspo.common.errors import ScenarioError
    from smcspo.orchestrator.experiments import robustness as rb
    from smcspo.orchestrator.experiments.paper_runs import quick_overrides

    if any(x < 0 for x in args.payloads) or any(x < 0 for x in args.friction):
        raise ScenarioError("--payloads and --friction must be >= 0")
    if not args.lambda_tuned > 0:
        raise ScenarioError(f"--lambda-tuned must be > 0 1/s, got {args.lambda_tuned}")
    noise = {"off": (False,), "on": (True,), "both": (False, True)}[args.noise]
    overrides = (quick_overrides() if args.quick else []) + list(args.set or [])
    log = (lambda m: print(m, file=sys.stderr, flush=True)) if sys.stderr.isatty() else (lambda m: None)
    from smcspo.orchestrator.experiments.engine import check_scheduler_address, engine_from_args

    if args.scheduler is not None:
        check_scheduler_address(args.scheduler)
    with engine_from_args(args, default_workers_=0) as engine:
        data = rb.study(args.scenario, payloads=args.payloads, friction_scales=args.friction, noise=noise,
                        controllers=args.controllers, lambda_tuned=args.lambda_tuned, overrides=overrides,
                        log=log, engine=engine)
    paths = rb.write(data, args.out)
    failed = sum(not r["ok"] for r in data["runs"])
    print(f"wrote {paths['report']}, {paths['figure'].name}, {paths['json'].name}: {len(data['runs'])} runs"
          f" ({failed} failed), {data['wall_time_s']:.0f} s")
    return 0
