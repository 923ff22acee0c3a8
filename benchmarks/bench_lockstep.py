#!/usr/bin/env python3
"""Lock-step speed (same as `smcspo bench`): ping-pong, plant/controller step, in-process, distributed."""

import argparse
import json
import sys

from smcspo.orchestrator.bench.lockstep import measure
from smcspo.orchestrator.commands.bench import format_report


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=4.0, help="simulated seconds per measured run")
    ap.add_argument("--round-trips", type=int, default=3000, help="ping-pong round trips")
    ap.add_argument("--repeats", type=int, default=5, help="alternating rounds ({min, median, max} over them)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    a = ap.parse_args(argv)
    r = measure(duration_s=a.duration, round_trips=a.round_trips, repeats=a.repeats)
    print(json.dumps(r, indent=2) if a.json else format_report(r))
    return 0


if __name__ == "__main__":
    sys.exit(main())
