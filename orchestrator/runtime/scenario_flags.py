"""The command-line flags that set scenario keys (``--plant``, ``--robot``, ``--duration``, ``--dt``,
``--realtime``, ``--delay``, ``--deadline``, ``--controller``, ``--set``): the arguments the commands
share, and the overrides they turn into, each naming its flag.
"""

from __future__ import annotations

from pathlib import Path

from smcspo.orchestrator.runtime.scenario_tables import FlagOverride


def scenario_overrides_from_args(args) -> list[str]:
    """``table.key=value`` strings from the common flags (``--plant``, ``--robot``, ``--duration``,
    ``--dt``, ``--realtime``, ``--delay``, ``--deadline``, ``--set``), each a :class:`FlagOverride`
    naming its flag (what an error about that key names)."""
    out: list[str] = []
    if getattr(args, "plant", None):
        out.append(FlagOverride(f'plant.kind="{args.plant}"', f"--plant {args.plant}"))
    if getattr(args, "robot", None):
        from smcspo.plant.robots import PYBULLET_DATA_PREFIX, is_urdf_spec  # pure, light
        if is_urdf_spec(args.robot):
            spec = args.robot if args.robot.startswith(PYBULLET_DATA_PREFIX) else str(Path(args.robot).resolve())
            out.append(FlagOverride(f"robot.urdf={_toml_string(spec)}", f"--robot {args.robot}"))
        else:
            out.append(FlagOverride(f'robot.name="{args.robot}"', f"--robot {args.robot}"))
    if getattr(args, "duration", None) is not None:
        out.append(FlagOverride(f"time.duration={args.duration!r}", f"--duration {args.duration!r}"))
    if getattr(args, "dt", None) is not None:
        out.append(FlagOverride(f"time.dt={args.dt!r}", f"--dt {args.dt!r}"))
    if getattr(args, "realtime", False):
        out.append(FlagOverride("runtime.realtime=true", "--realtime"))
    if getattr(args, "delay", None) is not None:
        out.append(FlagOverride(f"runtime.actuation_delay_steps={args.delay}", f"--delay {args.delay}"))
    if getattr(args, "deadline", None) is not None:
        out.append(FlagOverride(f"runtime.step_deadline_s={args.deadline!r}", f"--deadline {args.deadline!r}"))
    if getattr(args, "controller", None) in ("python", "fmu"):
        out.append(FlagOverride(f'controller.implementation="{args.controller}"', f"--controller {args.controller}"))
    out.extend(getattr(args, "set", None) or [])
    return out


def _toml_string(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def add_scenario_arguments(parser, positional: bool = True) -> None:
    """The scenario argument and override flags shared by run/controller/plant/orchestrate."""
    if positional:
        parser.add_argument("scenario", nargs="?", default="default",
                            help="scenario name (shipped) or TOML file (default: default)")
    else:
        parser.add_argument("--scenario", default="default", help="scenario name or TOML file")
    parser.add_argument("--plant", choices=("pybullet", "fmu", "mujoco", "fake"), help="override plant.kind")
    parser.add_argument("--robot", metavar="NAME|PATH.urdf",
                        help="override the robot: a registry name (robot.name: kuka_iiwa, indy7) or any serial "
                             "revolute arm's URDF (robot.urdf: a path ending in .urdf, or pybullet_data:REL)")
    parser.add_argument("--duration", type=float, help="override time.duration, s")
    parser.add_argument("--dt", type=float, help="override time.dt, s")
    parser.add_argument("--delay", type=int, choices=(0, 1), help="override runtime.actuation_delay_steps")
    parser.add_argument("--deadline", type=float, help="override runtime.step_deadline_s, s")
    parser.add_argument("--controller", choices=("python", "fmu"),
                        help="override controller.implementation (python: AdaptiveController, fmu: the C FMU)")
    parser.add_argument("--set", action="append", metavar="TABLE.KEY=VALUE",
                        help="override any scenario key (TOML value), repeatable")
