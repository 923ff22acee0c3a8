"""``smcspo replay FILE``: open a recording in the Rerun viewer, or re-drive a plant / controller with it.

- ``smcspo replay FILE`` spawns the Rerun viewer (``--web`` serves the web viewer instead).
- ``smcspo replay FILE --plant {pybullet,fmu,mujoco} [--check]`` drives a fresh plant
  open loop with the recorded torques from the recorded initial state and
  prints the per-joint divergence from the recorded trajectory. On a plant
  other than the recorded one this diverges by design (nothing closes the
  loop); ``smcspo rerun FILE --plant ...`` re-runs the scenario closed loop.
- ``smcspo replay FILE --controller [--check]`` feeds the recorded samples to a
  fresh controller built from the recorded scenario and compares its torques
  and ``lambda_d`` with the recorded ones.

With ``--check`` the exit code says whether the replay agreed (0) or not (1):
within ``--tol-deg`` for a plant, within ``--atol`` (default bit-exact) for the controller.
"""

from __future__ import annotations

import argparse
import json
import sys

PLANT_KINDS = ("pybullet", "fmu", "mujoco")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "replay",
        help="open a recording in the Rerun viewer, or replay it through a plant or a fresh controller",
        description=__doc__.split("\n\n", 1)[1].replace("``", ""),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("file", metavar="FILE", help="an smcspo .rrd recording")
    what = p.add_mutually_exclusive_group()
    what.add_argument("--plant", choices=PLANT_KINDS,
                      help="re-drive this plant open loop with the recorded torques and report the divergence")
    what.add_argument("--controller", action="store_true",
                      help="feed the recorded samples to a fresh controller and compare tau and lambda_d")
    what.add_argument("--web", action="store_true", help="serve the Rerun web viewer instead of a native window")
    p.add_argument("--bind", default="127.0.0.1",
                   help="--web: address the web viewer and its data server listen on (default 127.0.0.1, "
                        "this machine only; 0.0.0.0 for every interface)")
    p.add_argument("--web-port", type=int, default=9090, help="--web: HTTP port of the web viewer (default 9090)")
    p.add_argument("--check", action="store_true",
                   help="exit 1 unless the replay agrees (plant: --tol-deg; controller: --atol)")
    p.add_argument("--robot", default=None, help="robot for --plant (default: from the recording)")
    p.add_argument("--torque", choices=("tau", "tau_applied"), default="tau",
                   help="recorded torque that drives the plant: the controller's tau (default) or the "
                        "torque the recorded plant reported applying")
    p.add_argument("--tol-deg", type=float, default=1e-6,
                   help="--plant --check: largest allowed |q_replay - q_recorded|, deg (default 1e-6)")
    p.add_argument("--atol", type=float, default=0.0,
                   help="--controller --check: largest allowed |difference| (default 0: bit-exact)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(handler=_handler)


def warn_if_unfinished(run) -> None:
    """A recording without footer (its writer was killed) reads, but `rerun rrd verify` refuses it."""
    if not run.has_footer:
        print(f"smcspo: note: {run.path} has no footer (its writer was killed; {run.n_steps} steps kept): "
              f"`smcspo recover {run.path}` finalises it so that `rerun rrd verify` accepts it", file=sys.stderr)


def _handler(args) -> int:
    from smcspo.common.errors import RecordingError
    from smcspo.orchestrator.recording import replay
    from smcspo.orchestrator.recording import read_recording

    if args.check and not (args.plant or args.controller):
        raise RecordingError("--check needs --plant {pybullet,fmu,mujoco} or --controller")
    if not (args.plant or args.controller):
        return replay.open_viewer(args.file, web=args.web, bind=args.bind, web_port=args.web_port)
    run = read_recording(args.file)
    warn_if_unfinished(run)
    if args.controller:
        res = replay.replay_controller(run, atol=args.atol)
        print(json.dumps(res.to_dict(), indent=2) if args.json else replay.format_controller_replay(res))
        return 0 if (res.ok or not args.check) else 1
    robot = args.robot or replay.robot_of(run)
    note = replay.other_plant_note(run, args.plant)
    if note:
        print(note, file=sys.stderr)
    plant = replay.make_plant(args.plant, robot, run.dt, run)
    try:
        res = replay.replay_plant(run, plant, plant_name=args.plant, robot=robot, torque=args.torque)
    finally:
        plant.close()
    if args.json:
        d = res.to_dict()
        d["tol_deg"] = args.tol_deg
        d["ok"] = res.max_abs_q_deg_all <= args.tol_deg
        print(json.dumps(d, indent=2))
    else:
        print(replay.format_plant_divergence(res))
    if args.check and not res.max_abs_q_deg_all <= args.tol_deg:
        if not args.json:
            print(f"diverged: max |dq| {res.max_abs_q_deg_all:.4g} deg > --tol-deg {args.tol_deg:g}")
        return 1
    return 0
