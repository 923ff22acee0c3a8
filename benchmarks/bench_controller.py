#!/usr/bin/env python3
"""One controller step (SMCSPO + ES + cost, 7 joints) vs one PyBullet KUKA iiwa step."""

import argparse
import json
import sys

from smcspo.orchestrator.bench.controller import measure


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--calls", type=int, default=5000, help="calls per timing repeat")
    ap.add_argument("--repeats", type=int, default=5, help="repeats (best is kept)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    a = ap.parse_args(argv)
    r = measure(a.calls, a.repeats)
    if a.json:
        print(json.dumps(r))
    else:
        print(f"controller step (7 joints, SMCSPO + ES + TISE, AdaptiveController.step), "
              f"default kernel: {r['default_kernel']}")
        for k in ("modular", "fused", "native"):
            us = r[f"controller_step_us_{k}"]
            mark = "  <- default" if k == r["default_kernel"] else ""
            print(f"  kernel={k:8s} {us:6.1f} us  ratio to PyBullet {r[f'ratio_{k}']:.2f}{mark}")
        if "native_error" in r:
            print(f"  (native not available: {r['native_error']})")
        print(f"pybullet stepSimulation (kuka_iiwa, DIRECT, 2 ms): {r['pybullet_step_us']:.1f} us")
    return 0


if __name__ == "__main__":
    sys.exit(main())
