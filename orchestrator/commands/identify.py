"""``smcspo identify``: estimate each joint's decoupled J_j, B_j (eq. 4) on a plant.

Excites the plant only through the plant interface (see :mod:`plant.identify`)
and writes ``[controller] J, B`` plus metadata as TOML, which scenarios read.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from smcspo.common.errors import ScenarioError

#: Same as plant.identify.PLANT_KINDS (not imported here: keep `smcspo --help` light).
PLANT_KINDS = ("pybullet", "fmu", "mujoco")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "identify",
        help="identify each joint's decoupled inertia J and damping B (eq. 4) on a plant",
        description=(
            "Excite the plant through its reset/step interface only (one joint at a time, "
            "multi-sine torque on top of a stiff PD hold) and fit J_j, B_j by least squares. "
            "Writes TOML with [controller] J, B (kg m^2, N m s/rad) and [identification] metadata."
        ),
    )
    p.add_argument("--robot", default="kuka_iiwa", help="robot name (kuka_iiwa, indy7); default kuka_iiwa")
    p.add_argument("--plant", default="pybullet", choices=PLANT_KINDS, help="plant kind; default pybullet")
    p.add_argument("--pose", default="q_initial",
                   help="pose to identify at: q_initial (default), q_home, or comma-separated angles in deg")
    p.add_argument("--move-to", default=None,
                   help="also probe the free-joint inertia along the move from the pose to this goal "
                        "(default = the robot's q_goal, q_home, or deg list) and write a [recommended] table")
    p.add_argument("--geared", action="store_true",
                   help="the robot's geared model (armature and viscous friction of plant.robots); "
                        "--out default writes <robot>-<plant>-geared.toml")
    p.add_argument("--dt", type=float, default=0.002, help="plant step, s (default 0.002)")
    p.add_argument("--t-excite", type=float, default=None, help="excitation time per joint, s (default 4)")
    p.add_argument("--out", type=Path, default=None,
                   help="write the TOML here (default: print it); use 'default' for "
                        "plant/robots/identified/<robot>-<plant>.toml")
    p.add_argument("--json", action="store_true", help="print the result as JSON instead of TOML")
    from smcspo.orchestrator.commands.progress import add_quiet_argument
    add_quiet_argument(p)
    p.set_defaults(handler=_handler)


def _pose(text: str, robot, allow_default: bool = False):
    import numpy as np

    if allow_default and text == "default":
        return np.array(robot.q_goal), "q_goal"
    if text == "q_initial":
        return np.array(robot.q_initial), "q_initial"
    if text == "q_home":
        return np.array(robot.q_home), "q_home"
    try:
        deg = [float(x) for x in text.split(",")]
    except ValueError:
        raise ScenarioError(f"--pose must be q_initial, q_home or {robot.n_joints} comma-separated "
                            f"angles in deg, got {text!r}") from None
    if len(deg) != robot.n_joints:
        raise ScenarioError(f"--pose has {len(deg)} angles, robot {robot.name} has {robot.n_joints} joints")
    return np.radians(deg), "deg:" + text


def _handler(args: argparse.Namespace) -> int:
    import dataclasses

    import numpy as np

    from smcspo.common.errors import PlantError
    from smcspo.orchestrator.commands.progress import Bar, wanted
    from smcspo.orchestrator.runtime.plants import make_plant
    from smcspo.plant.identify import (IdentifyConfig, free_inertia_along, identified_path, identify,
                                recommended_table, to_toml)
    from smcspo.plant.robots import get_robot

    try:
        robot = get_robot(args.robot)
    except PlantError as exc:
        raise ScenarioError(f"--robot: {exc}") from None
    q0, pose_name = _pose(args.pose, robot)
    cfg = IdentifyConfig()
    if args.t_excite is not None:
        cfg = dataclasses.replace(cfg, t_excite=args.t_excite)
    plant = make_plant(args.plant, args.robot, args.dt, geared=args.geared)
    bar = Bar(wanted(args), cfg.passes * robot.n_joints, "identify", "joint")

    def progress(done: int, total: int) -> None:
        bar.postfix(f"pass {min(cfg.passes, 1 + (done - 1) // robot.n_joints)}/{cfg.passes}, "
                    f"joint {1 + (done - 1) % robot.n_joints}/{robot.n_joints} done")
        bar.update_to(done)

    try:
        result = identify(plant, q0, cfg, progress=progress)
        bar.close()
        recommended = None
        if args.move_to is not None:
            q_goal, _ = _pose(args.move_to, robot, allow_default=True)
            n_poses = 11
            recommended = recommended_table(free_inertia_along(plant, q0, q_goal, n_poses), q_goal, n_poses)
        check = {}
        if hasattr(plant, "mass_matrix"):  # model access, for the record only
            M_jj = np.diag(plant.mass_matrix(q0))
            check = {"note": "plant model's mass-matrix diagonal at q0, for comparison only",
                     "M_jj": M_jj.tolist(), "J_over_M_jj_minus_1": (result.J / M_jj - 1.0).tolist()}
        options = {}
        if hasattr(plant, "options"):
            o = plant.options
            options = {k: (v if not isinstance(v, np.ndarray) else v.tolist())
                       for k, v in dataclasses.asdict(o).items()}
    finally:
        bar.close()
        plant.close()
    text = to_toml(result, robot=args.robot, plant=args.plant, pose_name=pose_name,
                   plant_options=options, model_check=check, recommended=recommended)
    if args.json:
        payload = {
            "robot": args.robot, "plant": args.plant, "pose": pose_name,
            "joint_names": list(result.joint_names), "q0_rad": result.q0.tolist(),
            "J": result.J.tolist(), "B": np.maximum(result.B, 0.0).tolist(), "B_fit": result.B.tolist(),
            "J_probe": result.J_probe.tolist(), "r2": result.r2.tolist(),
            "residual_rms_Nm": result.residual_rms.tolist(),
        }
        if recommended is not None:
            payload["recommended"] = recommended
        print(json.dumps(payload, indent=2))
    if args.out is not None:
        kind = args.plant + ("-geared" if args.geared else "")
        out = identified_path(args.robot, kind) if str(args.out) == "default" else args.out
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text)
        print(f"wrote {out}", file=sys.stderr)
    elif not args.json:
        print(text, end="")
    return 0
