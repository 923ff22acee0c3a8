#!/usr/bin/env python3
"""One plant step (Plant.step: torque send + physics + state read) per plant kind and robot, in microseconds."""

import argparse
import json
import sys

from smcspo.orchestrator.bench.plant import format_table, measure
from smcspo.orchestrator.runtime.plants import PLANT_KINDS
from smcspo.plant.robots import KNOWN_ROBOTS


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--kind", action="append", choices=PLANT_KINDS,
                    help="plant kind (repeatable); default pybullet, fmu and mujoco")
    ap.add_argument("--robot", action="append", choices=KNOWN_ROBOTS,
                    help="robot (repeatable); default all")
    ap.add_argument("--steps", type=int, default=2000, help="steps per timing repeat")
    ap.add_argument("--repeats", type=int, default=3, help="repeats (best is kept)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    a = ap.parse_args(argv)
    r = measure(kinds=a.kind, robots=a.robot or list(KNOWN_ROBOTS),
                n_steps=a.steps, repeats=a.repeats)
    print(json.dumps(r) if a.json else format_table(r))
    return 0


if __name__ == "__main__":
    sys.exit(main())
