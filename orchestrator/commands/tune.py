"""``smcspo tune SCENARIO --cost {es,ie,ise,tise}``: the paper's iterative ES tuning protocol."""

from __future__ import annotations

import json
import sys


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "tune",
        help="tune lambda_d with the paper's iterative protocol (each iteration a full run with ES online)",
        description=(
            "Runs the scenario repeatedly through the lock-step runtime (in process), ES online; "
            "each iteration starts from the previous iteration's maximum lambda_d (paper, Section IV); "
            "stops when mean |ehat| of the tracked joint (joint 2 by default) over t >= t_hold is below "
            "the threshold (0.05 deg), or at the iteration limit. Prints a per-iteration table, or JSON "
            "with --json."),
    )
    p.add_argument("scenario", help="scenario name (shipped, e.g. paper-sim, paper-exp) or TOML file")
    p.add_argument("--cost", nargs="+", choices=("es", "ie", "ise", "tise"), default=["tise"],
                   help="cost of Table II (default tise, eq. 47); several: each tuned independently, "
                        "at once with --workers / --scheduler")
    p.add_argument("--max-iterations", type=int, default=30, help="iteration limit (default 30)")
    p.add_argument("--threshold-deg", type=float, default=0.05, help="stop criterion, deg (default 0.05)")
    p.add_argument("--joint", type=int, default=2, help="tracked joint, 1-based (default 2)")
    p.add_argument("--rule", choices=("paper", "final", "secant"), default="paper",
                   help="next initial gain: paper (previous maximum), final (previous last value), "
                        "secant (option past the paper, see docs/paper)")
    p.add_argument("--plant", choices=("pybullet", "fmu", "mujoco"), help="override plant.kind")
    p.add_argument("--set", action="append", metavar="TABLE.KEY=VALUE", help="override a scenario key")
    p.add_argument("--json", action="store_true",
                   help="print the result as JSON (several costs: a list, one result per cost)")
    from smcspo.orchestrator.experiments.engine import add_engine_arguments

    add_engine_arguments(p, default="0")
    from smcspo.orchestrator.commands.progress import add_quiet_argument
    add_quiet_argument(p)
    p.set_defaults(handler=_handler)


class _Bar:
    """The progress bar of the iterations (tqdm, with ETA): position = iterations done plus the
    current run's fraction; the postfix says the last iteration's result."""

    def __init__(self, enabled: bool, total: int, protocol):
        from smcspo.orchestrator.commands.progress import Bar

        self.protocol = protocol
        self.done_its = 0
        self.bar = Bar(enabled, total, "tune", "it")

    def step(self, done: int, n_steps: int) -> None:
        self.bar.update_to(self.done_its + done / max(1, n_steps))

    def __call__(self, i, it) -> None:
        self.done_its = i
        self.bar.postfix(f"lambda_d {it.lambda_d_min:.2f}..{it.lambda_d_max:.2f} 1/s, mean|ehat| "
                         f"{self.protocol.criterion_deg(it):.4f} deg")
        self.bar.update_to(i)

    def done(self) -> None:
        self.bar.close()


def _handler(args) -> int:
    from smcspo.common.errors import ScenarioError
    from smcspo.orchestrator.experiments import paper
    from smcspo.orchestrator.experiments.tuning import TuningProtocol, format_table

    if args.max_iterations < 1:
        raise ScenarioError(f"--max-iterations must be >= 1, got {args.max_iterations}")
    if args.joint < 1:
        raise ScenarioError(f"--joint is 1-based and must be >= 1, got {args.joint}")
    scn = paper.load_paper_scenario(args.scenario, plant=args.plant, overrides=args.set or [])
    if args.joint > scn.n_joints:
        raise ScenarioError(f"--joint {args.joint}: {scn.name} has {scn.n_joints} joints")
    protocol = TuningProtocol(joint=args.joint - 1, threshold_deg=args.threshold_deg,
                              max_iterations=args.max_iterations,
                              carry="final" if args.rule == "final" else "max")
    costs = list(dict.fromkeys(args.cost))
    if len(costs) == 1 and args.workers is None and args.scheduler is None:
        results = [_tune_here(paper, scn, costs[0], protocol, args)]
    else:
        from smcspo.orchestrator.experiments.engine import check_scheduler_address, engine_from_args

        if args.scheduler is not None:
            check_scheduler_address(args.scheduler)
        with engine_from_args(args, default_workers_=0) as engine:
            results = engine.map(paper.tune_cost, [(scn, c, protocol, args.rule) for c in costs])
    outs = []
    for cost, res in zip(costs, results):
        if args.json:
            out = res.to_json()
            out.update({"scenario": scn.name, "cost": cost, "plant": scn.plant_kind, "rule": args.rule})
            outs.append(out)
        else:
            print(f"{scn.name} on {scn.plant_kind}, cost {cost}, rule {args.rule}")
            print(format_table(res))
    if args.json:
        json.dump(outs[0] if len(outs) == 1 else outs, sys.stdout, indent=2, allow_nan=True)
        sys.stdout.write("\n")
    return 0


def _tune_here(paper, scn, cost: str, protocol, args):
    """One cost in this process, with the progress bar."""
    from smcspo.orchestrator.commands.progress import wanted

    bar = _Bar(wanted(args), args.max_iterations, protocol)
    if args.rule == "secant":
        import numpy as np
        lam0 = float(np.asarray(scn.controller.get("lambda_d_ini", 10.0)).flat[0])
        res = paper.tune_secant(paper.make_run_once(scn, cost, joint=protocol.joint, step_progress=bar.step),
                                lam0, protocol,
                                lambda_max=float(np.max(scn.controller.get("lambda_max", 60.0))), progress=bar)
    else:
        res = paper.tune_scenario(scn, cost, protocol, progress=bar, step_progress=bar.step)
    bar.done()
    return res
