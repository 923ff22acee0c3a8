"""``smcspo paper --out DIR``: regenerate the reproduction of the paper's Section IV from scratch."""

from __future__ import annotations

import sys
from pathlib import Path


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "paper",
        help="reproduce the paper: Table II, Figs. 3-7, baselines, DIR/report.md",
        description=(
            "Runs the paper-sim and paper-exp scenarios through the lock-step runtime (in process, "
            "one thread): the iterative ES protocol for the four costs of Table II, the experiment "
            "(manual vs auto-tuned gains), the baselines (fixed-gain SMCSPO, PD, plain SMC, computed "
            "torque), the options past the paper; writes PNG figures, results.json and report.md into DIR."),
    )
    p.add_argument("--out", type=Path, required=True, help="output folder (created)")
    p.add_argument("--quick", action="store_true", help="short scenarios and 2 iterations (tests)")
    p.add_argument("--plant", choices=("pybullet", "fmu", "mujoco"), help="override both scenarios' plant.kind")
    p.add_argument("--max-iterations", type=int, default=30, help="iteration limit per cost (default 30)")
    p.add_argument("--costs", nargs="+", choices=("es", "ie", "ise", "tise"), default=["es", "ie", "ise", "tise"],
                   help="Table II columns to run (default all four)")
    p.add_argument("--robustness", type=Path, metavar="JSON",
                   help="a robustness.json of `smcspo robustness`: the report shows its summary table and figure")
    from smcspo.orchestrator.experiments.engine import add_engine_arguments

    add_engine_arguments(p, default="0")
    from smcspo.orchestrator.commands.progress import add_quiet_argument
    add_quiet_argument(p)
    p.set_defaults(handler=_handler)


def _handler(args) -> int:
    from smcspo.common.errors import ScenarioError
    from smcspo.orchestrator.experiments import paper
    from smcspo.orchestrator.experiments.engine import check_scheduler_address, engine_from_args

    if args.max_iterations < 1:
        raise ScenarioError(f"--max-iterations must be >= 1, got {args.max_iterations}")
    if args.scheduler is not None:
        check_scheduler_address(args.scheduler)
    from smcspo.orchestrator.commands.progress import Bar, wanted

    # parts of the reproduction (ETA from the parts done so far; they differ in length)
    bar = Bar(wanted(args), 1, "paper", "part")

    def progress(done: int, total: int, what: str) -> None:
        bar.set_total(total)
        if what:
            bar.postfix(what)
        bar.update_to(done)

    log = bar.write if sys.stderr.isatty() else (lambda m: None)
    try:
        with engine_from_args(args, default_workers_=0) as engine:
            data = paper.generate(args.out, quick=args.quick, plant=args.plant, costs=args.costs,
                                  max_iterations=args.max_iterations, log=log, engine=engine,
                                  progress=progress, robustness=args.robustness)
    finally:
        bar.close()
    print(f"wrote {args.out / 'report.md'} and {len(data['figures'])} figures "
          f"({data['wall_time_s']:.0f} s)")
    for c, r in data["table_ii"].items():
        print(f"  {c:>4}: converged {r['converged']}, iterations {r['iterations_to_converge']}, "
              f"lambda* {r['lambda_star']:.4f}, e_mean {r['e_mean_deg']:.4f} deg")
    return 0
