"""A small sweep on two local worker processes: the ES start gain against the tracking error.

    python examples/small_sweep.py [--workers 2] [--duration 3] [--out DIR]
"""

import argparse

import smcspo

def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--duration", type=float, default=3.0)
    ap.add_argument("--out", default=None, help="results folder (default recordings/sweep-<UTC>-<id>/)")
    args = ap.parse_args()

    spec = {
        "sweep": {"scenario": "default", "set": [f"time.duration={args.duration!r}"]},
        "grid": {"controller.lambda_d_ini": [20.0, 30.0, 45.0]},
    }
    df = smcspo.sweep(spec, workers=args.workers, out=args.out)
    cols = ["controller.lambda_d_ini", "status", "joint_2.rmse_deg", "joint_2.max_abs_err_deg"]
    print(df[cols].to_string(index=False))


if __name__ == "__main__":  # the sweep's worker processes import this file: run only here
    main()
