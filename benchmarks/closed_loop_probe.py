#!/usr/bin/env python3
"""In-process closed loop (no Zenoh): PyBulletPlant + AdaptiveController + CubicTrajectory.

For each robot: hold ``t_hold`` s (default 1) at ``q_initial``, a cubic move
over 5 s to ``q_goal``, then 0.5 s of hold, for a grid of
``J`` scalings, boundary layers ``eps_o = eps_c`` and gains ``lambda_d``
(ES off: the gain is fixed; ``--es`` runs ES from it with Table I settings).
Reports per-joint max |e| over the move and RMSE over the whole run, in deg
(``e = q - q_ref``, measured), the largest error during the hold (the
start-up transient: the arm starts at rest under gravity with
``psi_hat = 0``), the fraction of steps with a saturated joint, and whether
a joint diverged (``|e| > 90 deg`` or non-finite). Loop order is
docs/conventions.md's: ``tau_k`` from sample ``k``, held over ``[t_k, t_k+1]``.

Poses (plant.robots): indy7 [45, -45, -45, 0, 90, 0] deg -> home (the
paper's experiment); kuka_iiwa [0, 30, 0, -60, 0, 45, 0] deg -> +30 deg on
every joint.

``J`` sources (``--j-source``), all measured through reset/step only:
``recommended`` (default): ``[recommended] J`` of the identified file,
0.7 x the smallest free-joint inertia ``1/(M^-1)_jj`` probed along the move;
``fit``: ``[controller] J`` (about ``M_jj`` at ``q_initial``);
``probe``: ``1/(M^-1)_jj`` at ``q_initial``; ``path-probe``: its minimum
along the move, measured here. What we found: with ``J = M_jj`` every run
of both robots diverges within 0.3 s at any eps and lambda_d, because
``M^-1 diag(J)`` has eigenvalues up to 11 (KUKA) and 17 (Indy-7) along the
move, so the coupled shoulder/elbow modes run an order of magnitude faster
than ``lambda_d``; the path-minimum free-joint inertia keeps them near 2.
"""


from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
import tomllib

import numpy as np

from smcspo.controller.adaptive import AdaptiveController, ControllerConfig
from smcspo.controller.trajectory import CubicTrajectory
from smcspo.plant.identify import free_inertia_along, identified_path, load_identified
from smcspo.plant.pybullet_plant import PyBulletOptions, PyBulletPlant
from smcspo.plant.robots import get_robot

DIVERGED_DEG = 90.0


def poses(robot: str) -> tuple[np.ndarray, np.ndarray]:
    info = get_robot(robot)
    return np.array(info.q_initial), np.array(info.q_goal)


def run_once(plant, J, B, eps, lam, es: bool, t_hold=1.0, t_move=5.0, t_after=0.5,
             q_goal=None, q_start=None, lambda_max=None) -> dict:
    """One closed-loop run on ``plant`` (any plant.base.Plant); metrics in deg (see the module docstring)."""
    n = plant.n_joints
    cfg = ControllerConfig(J=J, B=B, eps_o=eps, eps_c=eps, tau_max=plant.effort_limits,
                           lambda_d_ini=lam, es_enabled=es, dt=plant.dt,
                           lambda_max=lambda_max if lambda_max is not None else max(200.0, 2 * lam))
    ctl = AdaptiveController(cfg)
    traj = CubicTrajectory(q_start, q_goal, t_hold, t_move)
    n_steps = int(round((t_hold + t_move + t_after) / plant.dt))
    s = plant.reset(q_start, np.zeros(n))
    err = np.zeros((n_steps, n))
    sat = 0
    lam_log = np.zeros((n_steps, n))
    diverged = False
    for k in range(n_steps):
        t = k * plant.dt
        qr, qdr, qddr = traj.sample(t)
        err[k] = s.q - qr
        if not np.all(np.isfinite(err[k])) or np.max(np.abs(err[k])) > np.radians(DIVERGED_DEG):
            diverged = True
            err = err[: k + 1]
            break
        out = ctl.step(k, t, s.q, s.qd, qr, qdr, qddr)
        sat += int(np.any(out.saturated))
        lam_log[k] = out.lambda_d
        s = plant.step(out.tau)
    e_deg = np.degrees(err)
    k_move = int(round(t_hold / plant.dt))
    k_end = int(round((t_hold + t_move) / plant.dt))
    move = e_deg[k_move:k_end] if len(e_deg) > k_move else e_deg[:0]
    return {
        "diverged": diverged,
        "t_diverged": (len(err) - 1) * plant.dt if diverged else None,
        "rmse_deg": np.sqrt(np.mean(e_deg ** 2, axis=0)).tolist(),
        "max_deg": np.max(np.abs(e_deg), axis=0).tolist(),
        "move_rmse_deg": (np.sqrt(np.mean(move ** 2, axis=0)) if len(move) else np.full(n, np.nan)).tolist(),
        "move_max_deg": (np.max(np.abs(move), axis=0) if len(move) else np.full(n, np.nan)).tolist(),
        "hold_end_max_deg": (np.max(np.abs(e_deg[k_move - 50:k_move]), axis=0).tolist()
                             if len(e_deg) >= k_move else None),
        "hold_max_deg": np.max(np.abs(e_deg[:k_move]), axis=0).tolist(),
        "saturated_fraction": sat / max(1, len(err)),
        "lambda_d_final": lam_log[max(0, len(err) - 1)].tolist(),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--robot", action="append", choices=("kuka_iiwa", "indy7"))
    ap.add_argument("--eps", type=float, nargs="+", default=[0.02, 0.05, 0.1],
                    help="boundary layers eps_o = eps_c to try")
    ap.add_argument("--lam", type=float, nargs="+", default=[24.0, 50.0, 100.0, 150.0], help="lambda_d to try, 1/s")
    ap.add_argument("--es", action="store_true", help="run extremum seeking from lambda_d (Table I settings)")
    ap.add_argument("--j-source", choices=("recommended", "fit", "probe", "path-probe"), default="recommended",
                    help="J from the file's [recommended] J (default; 0.7 x path-probe), the fit "
                         "([controller] J, about M_jj at q_start), the probe "
                         "([identification] J_probe, 1/(M^-1)_jj at q_start), or path-probe: the smallest "
                         "probe value over 11 poses along the move (measured here through reset/step)")
    ap.add_argument("--j-scale", type=float, nargs="+", default=[1.0], help="factors on J to try")
    ap.add_argument("--joint-damping", default="none", help="PyBulletOptions.joint_damping (none, urdf, number)")
    ap.add_argument("--link-damping", type=float, default=0.0, help="PyBulletOptions.link_damping")
    ap.add_argument("--lambda-max", type=float, default=None,
                    help="ES projection upper bound, 1/s (default max(200, 2 lambda_d))")
    ap.add_argument("--t-hold", type=float, default=1.0, help="hold before the move, s")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    results = []
    for robot in a.robot or ["kuka_iiwa", "indy7"]:
        J_fit, B, meta = load_identified(identified_path(robot, "pybullet"))
        rec = tomllib.loads(identified_path(robot, "pybullet").read_text()).get("recommended", {})
        if a.j_source in ("recommended", "path-probe"):
            B = np.zeros_like(B)
        q_start, q_goal = poses(robot)
        J0 = {"fit": J_fit, "probe": np.array(meta.get("J_probe", J_fit)),
              "recommended": np.array(rec.get("J", J_fit)), "path-probe": None}[a.j_source]
        jd = a.joint_damping if a.joint_damping in ("none", "urdf") else float(a.joint_damping)
        opts = PyBulletOptions(joint_damping=jd, link_damping=a.link_damping)
        with PyBulletPlant(robot, options=opts) as plant:
            if a.j_source == "path-probe":
                J0 = free_inertia_along(plant, q_start, q_goal)
            for kappa, eps, lam in itertools.product(a.j_scale, a.eps, a.lam):
                t0 = time.perf_counter()
                r = run_once(plant, kappa * J0, B, eps, lam, a.es, t_hold=a.t_hold, q_start=q_start, q_goal=q_goal,
                             lambda_max=a.lambda_max)
                r.update(robot=robot, eps=eps, lambda_d=lam, es=a.es, j_source=a.j_source, j_scale=kappa,
                         wall_s=time.perf_counter() - t0)
                results.append(r)
                if not a.json:
                    tag = f"DIVERGED at {r['t_diverged']:.3f} s" if r["diverged"] else "stable"
                    print(f"{robot:<9} J={a.j_source}*{kappa:<4} eps={eps:<5} lam={lam:<5} {tag:<22} "
                          f"sat={r['saturated_fraction']:.3f}  hold_max={np.round(r['hold_max_deg'], 2).tolist()} "
                          f"move_max_deg={np.round(r['move_max_deg'], 3).tolist()}  "
                          f"rmse_deg={np.round(r['rmse_deg'], 3).tolist()}", flush=True)
    if a.json:
        print(json.dumps(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
