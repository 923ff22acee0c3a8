"""``smcspo fmu``: build our robot-arm plant FMUs and the controller FMU from source, inspect FMUs.

``smcspo fmu build --controller [--out DIR] [--force] [--fmi3]`` builds the
SMCSPO+ES controller FMU from ``fmu/smcspo_controller`` (``--fmi3``: also its
FMI 3.0 variant); ``smcspo fmu build --reference`` the joint-reference FMU
from ``fmu/reference``.
``smcspo fmu build [--robot NAME|PATH.urdf | --all] [--out DIR] [--force] [--fmi3]``
generates the robot's parameters from its URDF and compiles ``fmu/arm`` with
cmake + gcc into ``<DIR>/<robot>_arm.fmu`` (FMI 2.0; with ``--fmi3`` also
``<robot>_arm_fmi3.fmu``, with ``--fmi3 --scalars`` instead ``<robot>_arm_fmi3_scalars.fmu``
whose variables are scalars ``q_1`` ...; default DIR ``build/fmu``; a URDF arm's FMU is
``<name>_<hash>_arm.fmu``, its name and the first 10 hex digits of the file's
SHA-256), skipping the build when
nothing changed. ``smcspo fmu check FILE`` reads an FMU the way the FMU
plant does and prints fmpy's validation findings.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from smcspo.common.errors import FmuError

ROBOTS = ("kuka_iiwa", "indy7")


def register(subparsers) -> None:
    p = subparsers.add_parser("fmu", help="build the plant FMUs and the controller FMU from source; check an FMU",
                              description="Build our robot-arm plant FMUs (FMI 2.0 co-simulation) from "
                                          "C source with cmake + gcc, or check any FMU.")
    sub = p.add_subparsers(dest="fmu_command", metavar="ACTION")
    b = sub.add_parser("build", help="build <robot>_arm.fmu from fmu/arm and the robot's URDF (and/or the "
                                     "controller and reference FMUs)",
                       description="Generate the robot's parameters from its URDF and build the FMU "
                                   "(cached: rebuilt only when the sources or the URDF change).")
    g = b.add_mutually_exclusive_group()
    g.add_argument("--robot", default=None, metavar="NAME|PATH.urdf",
                   help="robot: kuka_iiwa (default), indy7, or the path of any serial revolute arm's URDF "
                        "(pybullet_data:REL for a file shipped with PyBullet)")
    g.add_argument("--all", action="store_true", help="build the FMUs of all robots")
    b.add_argument("--controller", action="store_true",
                   help="build the SMCSPO+ES controller FMU (smcspo_controller.fmu) from fmu/smcspo_controller "
                        "(with --fmi3 also smcspo_controller_fmi3.fmu)")
    b.add_argument("--reference", action="store_true",
                   help="build the joint-reference FMU (smcspo_reference.fmu: hold, cubic move, hold) "
                        "from fmu/reference")
    b.add_argument("--out", type=Path, default=None,
                   help="output directory (default: fmu/ in the cache: build/ of a checkout, "
                        "else ~/.cache/smcspo or $SMCSPO_CACHE_DIR)")
    b.add_argument("--force", action="store_true", help="rebuild even when up to date")
    b.add_argument("--fmi3", action="store_true",
                   help="also build the FMI 3.0 variant <robot>_arm_fmi3.fmu (same model)")
    b.add_argument("--scalars", action="store_true",
                   help="with --fmi3: the FMI 3.0 variant with one scalar variable per element (q_1, q_2, ...; "
                        "<robot>_arm_fmi3_scalars.fmu, smcspo_controller_fmi3_scalars.fmu) instead of arrays, "
                        "for masters without FMI 3.0 array support")
    b.set_defaults(handler=_build)
    c = sub.add_parser("check", help="read and validate an FMU as the FMU plant would",
                       description="Check that FILE is a co-simulation FMU with a binary for this "
                                   "platform, list its inputs/outputs and fmpy's validation findings.")
    c.add_argument("file", type=Path, help="the .fmu file")
    c.set_defaults(handler=_check)
    p.set_defaults(handler=lambda args: (p.print_help(), 0)[1])


def _build(args: argparse.Namespace) -> int:
    from smcspo.fmu.arm_build import build_arm_fmu

    if args.scalars and not args.fmi3:
        raise FmuError("--scalars selects the FMI 3.0 variant with scalar variables: use it with --fmi3 "
                       "(FMI 2.0 FMUs have scalar variables only)")
    if args.reference and args.fmi3 and not (args.all or args.robot or args.controller):
        raise FmuError("--reference: the reference FMU is FMI 2.0 only; drop --fmi3")
    # --controller and --reference add to the arm FMUs of --robot / --all (alone: only them)
    if args.controller:
        from smcspo.fmu.controller_fmu import build_controller_fmu

        for version in ("2.0", "3.0") if args.fmi3 else ("2.0",):
            print(build_controller_fmu(args.out, force=args.force, fmi_version=version,
                                       scalars=args.scalars and version == "3.0"))
    if args.reference:
        from smcspo.fmu.reference_fmu import build_reference_fmu

        if args.fmi3:
            print("smcspo fmu build: the reference FMU is FMI 2.0 only (--fmi3 applies to the others)",
                  file=sys.stderr)
        print(build_reference_fmu(args.out, force=args.force))
    if (args.controller or args.reference) and not (args.all or args.robot):
        return 0

    robots = ROBOTS if args.all else (args.robot or "kuka_iiwa",)
    for robot in robots:
        if robot not in ROBOTS:
            from smcspo.plant.robots import get_robot, is_urdf_spec

            if not is_urdf_spec(robot):
                raise FmuError(f"--robot: unknown robot {robot!r}; known robots: {', '.join(ROBOTS)}, "
                               "or the path of a URDF file (ending in .urdf)")
            from smcspo.common.errors import PlantError
            try:
                get_robot(robot)
            except PlantError as exc:
                raise FmuError(f"--robot: {exc}") from None
        for version in ("2.0", "3.0") if args.fmi3 else ("2.0",):
            result = build_arm_fmu(robot, args.out, fmi_version=version, force=args.force,
                                   scalars=args.scalars and version == "3.0")
            print(result.fmu)
    return 0


def _check(args: argparse.Namespace) -> int:
    from smcspo.plant.fmi import read_fmu

    info = read_fmu(args.file, validate=True)
    print(f"{info.label}: platforms {', '.join(info.platforms)}")
    for v in info.variables.values():
        if v.causality in ("input", "output"):
            print(f"  {v.causality:6s} {v.name} ({v.type}{', ' + v.unit if v.unit else ''})")
    if info.problems:
        for problem in info.problems:
            print(f"  problem: {problem}")
        raise FmuError(f"{args.file}: fmpy's validator found {len(info.problems)} problems")
    print("  fmpy validation: no problems")
    return 0
