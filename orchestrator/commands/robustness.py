"""``smcspo robustness --out DIR``: SMCSPO, PD and computed torque under payload, friction and sensor noise;
``--es-cycles``: ES over cycles on a periodic task against fixed gains, over the same kind of grid."""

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
            "robustness.md (a table of RMSE, max error, torque RMS, chattering) into DIR. With --es-cycles: "
            "on a cycles task (default self-tune), per condition ES over cycles from the scenario's low gain and "
            "from the nominal tuned gain against a sweep of fixed gains: cycles to settle, settled gain, cost "
            "against the best and the tuned fixed gain (robustness-cycles.md, robustness-cycles.json)."),
    )
    p.add_argument("--out", type=Path, required=True, help="output folder (created)")
    p.add_argument("--scenario", default=None,
                   help=f"scenario name or TOML file (default paper-sim; with --es-cycles {rb.CYCLES_SCENARIO})")
    p.add_argument("--payloads", type=float, nargs="+", default=None, metavar="KG",
                   help=f"payload masses, kg (default {' '.join(f'{x:g}' for x in rb.PAYLOADS)}; with --es-cycles "
                        f"{' '.join(f'{x:g}' for x in rb.CYCLES_PAYLOADS)}, carried from t = 0)")
    p.add_argument("--friction", type=float, nargs="+", default=None, metavar="SCALE",
                   help="friction scales of the nominal friction (default 0.5 1 1.5; with --es-cycles "
                        f"{' '.join(f'{x:g}' for x in rb.CYCLES_FRICTION)} x the scenario's own)")
    p.add_argument("--noise", choices=("off", "on", "both"), default="both", help="sensor noise (default both)")
    p.add_argument("--controllers", nargs="+", choices=rb.CONTROLLERS, default=list(rb.CONTROLLERS))
    p.add_argument("--lambda-tuned", type=float, default=None,
                   help=f"lambda_d of the tuned SMCSPO, 1/s (default {rb.LAMBDA_TUNED:g}; with --es-cycles "
                        f"{rb.CYCLES_LAMBDA_TUNED:g})")
    p.add_argument("--es-cycles", action="store_true",
                   help="ES over cycles on a cycles task against fixed gains instead of the controller comparison")
    p.add_argument("--cycles", type=int, default=rb.CYCLES_ES_CYCLES, metavar="N",
                   help=f"with --es-cycles: cycles of each ES run (default {rb.CYCLES_ES_CYCLES}; the fixed gains "
                        f"run {rb.CYCLES_SWEEP_CYCLES})")
    p.add_argument("--quick", action="store_true",
                   help="1.2 s runs (0.3 s hold, 0.7 s move); with --es-cycles 2 cycles per run; for tests")
    p.add_argument("--set", action="append", metavar="TABLE.KEY=VALUE", help="scenario override, repeatable")
    from smcspo.orchestrator.experiments.engine import add_engine_arguments

    add_engine_arguments(p, default="0")
    p.set_defaults(handler=_handler)


def _handler(args) -> int:
    from smcspo.common.errors import ScenarioError
    from smcspo.orchestrator.experiments import robustness as rb
    from smcspo.orchestrator.experiments.paper_runs import quick_overrides

    cyc = args.es_cycles
    payloads = args.payloads if args.payloads is not None else list(rb.CYCLES_PAYLOADS if cyc else rb.PAYLOADS)
    friction = args.friction if args.friction is not None else list(rb.CYCLES_FRICTION if cyc else rb.FRICTION_SCALES)
    lambda_tuned = args.lambda_tuned if args.lambda_tuned is not None else (
        rb.CYCLES_LAMBDA_TUNED if cyc else rb.LAMBDA_TUNED)
    scenario = args.scenario or (rb.CYCLES_SCENARIO if cyc else "paper-sim")
    if any(x < 0 for x in payloads) or any(x < 0 for x in friction):
        raise ScenarioError("--payloads and --friction must be >= 0")
    if cyc and any(x <= 0 for x in friction):
        raise ScenarioError("--friction must be > 0 with --es-cycles (a scale of the scenario's own friction)")
    if not lambda_tuned > 0:
        raise ScenarioError(f"--lambda-tuned must be > 0 1/s, got {lambda_tuned}")
    if cyc and args.cycles < 2:
        raise ScenarioError(f"--cycles must be >= 2 (cycles of each ES run), got {args.cycles}")
    noise = {"off": (False,), "on": (True,), "both": (False, True)}[args.noise]
    overrides = (quick_overrides() if args.quick and not cyc else []) + list(args.set or [])
    log = (lambda m: print(m, file=sys.stderr, flush=True)) if sys.stderr.isatty() else (lambda m: None)
    from smcspo.orchestrator.experiments.engine import check_scheduler_address, engine_from_args

    if args.scheduler is not None:
        check_scheduler_address(args.scheduler)
    if cyc:
        kw = dict(es_cycles=2, sweep_cycles=2) if args.quick else dict(es_cycles=args.cycles)
        with engine_from_args(args, default_workers_=0) as engine:
            data = rb.cycles_study(scenario, payloads=payloads, friction_scales=friction, noise=noise,
                                   lambda_tuned=lambda_tuned, overrides=overrides, log=log, engine=engine, **kw)
        paths = rb.write_cycles(data, args.out)
        failed = sum(not r["ok"] for r in data["runs"])
        print(f"wrote {paths['report']}, {paths['json'].name}: {len(data['runs'])} runs ({failed} failed), "
              f"{data['wall_time_s']:.0f} s")
        return 0
    with engine_from_args(args, default_workers_=0) as engine:
        data = rb.study(scenario, payloads=payloads, friction_scales=friction, noise=noise,
                        controllers=args.controllers, lambda_tuned=lambda_tuned, overrides=overrides,
                        log=log, engine=engine)
    paths = rb.write(data, args.out)
    failed = sum(not r["ok"] for r in data["runs"])
    print(f"wrote {paths['report']}, {paths['figure'].name}, {paths['json'].name}: {len(data['runs'])} runs"
          f" ({failed} failed), {data['wall_time_s']:.0f} s")
    return 0
