"""The same scenario on two plants (PyBullet and our arm FMU), compared joint by joint.

    python examples/two_plants.py [--scenario default] [--duration 9]
"""

import argparse

import numpy as np

import smcspo

def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="default")
    ap.add_argument("--duration", type=float, default=None, help="s of simulated time (default: the scenario's)")
    args = ap.parse_args()

    overrides = {} if args.duration is None else {"time.duration": args.duration}
    runs = {plant: smcspo.run(args.scenario, plant=plant, set=overrides) for plant in ("pybullet", "fmu")}
    a, b = runs["pybullet"], runs["fmu"]
    assert a.joint_names == b.joint_names and a.n_steps == b.n_steps
    print(f"{'joint':<20} {'max|dq| deg':>12} {'rmse e pybullet':>16} {'rmse e fmu':>11}  (deg)")
    for j, name in enumerate(a.joint_names):
        dq = np.rad2deg(np.abs(a.q[:, j] - b.q[:, j])).max()
        rmse = [np.rad2deg(np.sqrt(np.mean(r.e[:, j] ** 2))) for r in (a, b)]
        print(f"{name:<20} {dq:12.5f} {rmse[0]:16.5f} {rmse[1]:11.5f}")


if __name__ == "__main__":
    main()
