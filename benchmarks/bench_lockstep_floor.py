#!/usr/bin/env python3
"""The floor of any Python lock-step pair over zenoh-python on this machine.

See orchestrator/bench/floor.py: the default scenario's PyBullet plant and
SMCSPO+ES controller in two pinned processes over the project's Zenoh
transport, raw bytes, no protocol, orchestrator or recording. Compare with
`smcspo bench` of the same minute (it also reports one floor run).

    python benchmarks/bench_lockstep_floor.py [--steps 2000] [--repeats 3] [--json]
"""

import argparse
import json
import sys

from smcspo.orchestrator.bench.floor import floor_steps_per_s
from smcspo.orchestrator.runtime.cpus import bench_cpus
from smcspo.orchestrator.runtime.scenario import load_scenario


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    cpus = bench_cpus(load_scenario("default"))
    runs = [floor_steps_per_s(a.steps, cpus) for _ in range(a.repeats)]
    if a.json:
        print(json.dumps({"floor_steps_per_s": runs, "steps": a.steps, "cpus": cpus}, indent=2))
    else:
        print(f"Python lock-step floor ({a.steps} steps, CPUs {cpus or 'not pinned'}): "
              + ", ".join(f"{r:.0f}" for r in runs) + " steps/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
