"""Accuracy and speed of the MuJoCo plant's integrators (the table in plant/robots/README.md).

For each robot (rigid URDF and geared model), integrator and sub-step count: the arm falls
from ``q_initial`` under gravity with zero torque for ``--duration`` s at dt = 2 ms; the error
is the largest joint-position difference (deg) over the run against RK4 with 64 sub-steps
(the reference), the speed one ``Plant.step`` (best of 3 blocks).

    python -P benchmarks/bench_mujoco_integrators.py [--duration 0.5] [--json]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from smcspo.plant.mujoco_plant import INTEGRATORS, MuJoCoOptions, MuJoCoPlant
from smcspo.plant.robots import get_robot


def trajectory(robot: str, geared: bool, integrator: str, n_substeps: int, n_steps: int):
    info = get_robot(robot)
    extra = dict(armature=info.armature.tolist(), viscous=info.viscous.tolist()) if geared else {}
    with MuJoCoPlant(robot, options=MuJoCoOptions(integrator=integrator, n_substeps=n_substeps, **extra)) as p:
        p.reset(info.q_initial)
        z = np.zeros(p.n_joints)
        qs = [p.step(z).q for _ in range(n_steps)]
        best = float("inf")
        for _ in range(3):
            p.reset(info.q_initial)
            t0 = time.perf_counter()
            for _ in range(n_steps):
                p.step(z)
            best = min(best, (time.perf_counter() - t0) / n_steps)
    return np.array(qs), best * 1e6


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=0.5)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    n = int(round(args.duration / 0.002))
    rows = []
    for robot in ("kuka_iiwa", "indy7"):
        for geared in (False, True):
            ref, _ = trajectory(robot, geared, "RK4", 64, n)
            for integ in INTEGRATORS:
                for ns in (1, 2, 4):
                    q, us = trajectory(robot, geared, integ, ns, n)
                    err = float(np.rad2deg(np.abs(q - ref)).max()) if np.all(np.isfinite(q)) else float("inf")
                    rows.append({"robot": robot, "model": "geared" if geared else "rigid", "integrator": integ,
                                 "n_substeps": ns, "max_err_deg": err, "step_us": us})
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        print(f"{'robot':<10} {'model':<7} {'integrator':<13} {'n_sub':>5} {'max |dq| deg':>13} {'step us':>8}")
        for r in rows:
            print(f"{r['robot']:<10} {r['model']:<7} {r['integrator']:<13} {r['n_substeps']:>5} "
                  f"{r['max_err_deg']:>13.3g} {r['step_us']:>8.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
