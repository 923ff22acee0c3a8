"""``smcspo rerun FILE``: run the scenario of a recording again, closed loop, with changes.

The recording keeps the scenario's exact text and the overrides it ran with;
this re-runs them with the given changes appended (``--plant fmu``,
``--robot indy7``, ``--controller fmu``, ``--duration 2``,
``--set controller.eps_o=0.1``, ...) through the normal runtime: in-process
by default, plant and controller as Zenoh subprocesses with ``--distributed``.
The new recording (``--out``, default ``<FILE stem>-rerun-<UTC>.rrd`` next to
FILE) names the source and the changes in its metadata (``rerun_of``,
``rerun_changes``). When nothing that determines the trajectory changed, the
re-run must reproduce the source bit for bit (every step it holds, if it was
cut short): it says whether it did (exit 1 if not). Otherwise it prints the ``smcspo compare`` command that puts the two
runs side by side.
"""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import sys
import tempfile
from pathlib import Path


def register(subparsers) -> None:
    p = subparsers.add_parser("rerun", help="re-run a recording's scenario closed loop, with changes, and record it",
                              description=__doc__.split("\n\n", 1)[1].replace("``", ""),
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("file", metavar="FILE", help="an smcspo .rrd recording")
    p.add_argument("--plant", choices=("pybullet", "fmu", "mujoco", "fake"), help="change plant.kind")
    p.add_argument("--robot", metavar="NAME|PATH.urdf",
                   help="change the robot: robot.name (kuka_iiwa, indy7) or robot.urdf (a path ending in .urdf)")
    p.add_argument("--controller", choices=("python", "fmu"),
                   help="change controller.implementation (python: AdaptiveController, fmu: the C FMU)")
    p.add_argument("--duration", type=float, help="change time.duration, s")
    p.add_argument("--set", action="append", metavar="TABLE.KEY=VALUE",
                   help="change any scenario key (TOML value), repeatable")
    p.add_argument("--distributed", action="store_true",
                   help="run the plant and the controller as Zenoh subprocesses (default: in-process)")
    p.add_argument("--out", metavar="PATH", help="the new recording (default: <FILE stem>-rerun-<UTC>.rrd)")
    p.add_argument("--json", action="store_true", help="print the run summary as JSON")
    p.set_defaults(handler=handle)


def handle(args) -> int:
    from smcspo.orchestrator.commands import run as run_cmd
    from smcspo.orchestrator.recording import read_recording, rerun_run
    from smcspo.orchestrator.runtime.scenario import check_scenario_runs, scenario_overrides_from_args

    source = read_recording(args.file)
    changes = scenario_overrides_from_args(args)
    scn = rerun_run.rerun_scenario(source, changes)
    check_scenario_runs(scn)
    unchanged = rerun_run.physics_unchanged(source, scn)
    out = rerun_run.check_output_path(source, args.out or rerun_run.default_rerun_path(source))
    meta = rerun_run.rerun_metadata(source, changes)
    run_id = run_cmd.new_run_id(scn.name)
    progress = run_cmd.Progress(sys.stderr.isatty() and not args.json, scn.dt)
    mode = "distributed" if args.distributed else "in-process"
    codes: dict = {}
    if args.distributed:
        result, codes = _run_distributed(scn, source, args, run_id, str(out), progress, meta)
    else:
        sink = run_cmd.open_sink(scn, str(out), run_id, mode, meta)
        result = run_cmd.run_in_process_scenario(scn, run_id, sink, progress)
    repro = rerun_run.reproduction(source, result.q) if unchanged else None
    extra = {"mode": mode, "scenario": scn.name, "rerun_of": str(source.path), "rerun_changes": list(changes),
             "physics_unchanged": unchanged, "reproduction": repro.to_dict() if repro else None}
    if codes:
        extra["participant_exit"] = codes
    run_cmd.print_summary(result.summary(recording=str(out), extra=extra), args.json)
    if not result.ok:
        print(f"smcspo: run failed: {result.error}", file=sys.stderr)
        return 1
    note = sys.stderr if args.json else sys.stdout
    if repro is not None:
        print(rerun_run.format_reproduction(source, repro), file=note)
        return 0 if repro.source_reproduced else 1
    print(f"re-run of {source.path} with {' '.join(changes) if changes else 'no change'}; side by side: "
          f"{shlex.join(['smcspo', 'compare', str(source.path), str(out)])}", file=note)
    return 0


def _run_distributed(scn, source, args, run_id, out, progress, meta):
    """Run distributed with the recorded text in a temporary scenario file the participants load."""
    from smcspo.common.errors import ScenarioError
    from smcspo.orchestrator.commands import run as run_cmd

    if scn.launcher_template != "{command}":
        raise ScenarioError(
            f"{source.path}: the recorded scenario launches its participants with {scn.launcher_template!r}; "
            "`smcspo rerun --distributed` starts them on this machine (from a temporary copy of the recorded "
            "scenario): add --set 'launcher.template=\"{command}\"'")
    pins = []
    if scn.identified_path and _raw_value(scn, "controller", "identified") != "auto":
        pins.append(f"controller.identified={_toml_str(scn.identified_path)}")
    if "path" in scn.fmu_options:
        pins.append(f"plant.fmu.path={_toml_str(scn.fmu_options['path'])}")
    zargs = argparse.Namespace(connect=[], listen=[], zenoh_config=None, host="127.0.0.1", join=False,
                               json=args.json)
    with tempfile.TemporaryDirectory(prefix="smcspo-rerun-") as tmp:
        # the file name is the scenario name, which a scenario without [scenario] name takes from it
        path = Path(tmp) / f"{scn.name}.toml"
        path.write_text(scn.text)
        pscn = dataclasses.replace(scn, source=str(path), overrides=tuple(scn.overrides) + tuple(pins))
        return run_cmd.distributed_result(scn, zargs, run_id, out, progress, bool(scn.realtime),
                                          participant_scenario=pscn, extra_metadata=meta)


def _raw_value(scn, table: str, key: str):
    """The raw value of ``table.key`` in the scenario text with its overrides applied (None if unset)."""
    import copy
    import tomllib

    from smcspo.orchestrator.runtime.scenario import apply_override

    raw = copy.deepcopy(tomllib.loads(scn.text)) if scn.text.strip() else {}
    for o in scn.overrides:
        apply_override(raw, o, scn.source)
    return raw.get(table, {}).get(key)


def _toml_str(text: str) -> str:
    return '"' + str(text).replace("\\", "\\\\").replace('"', '\\"') + '"'

