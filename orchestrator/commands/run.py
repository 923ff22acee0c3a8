"""``smcspo run [SCENARIO]``: run a scenario to the end, distributed (default) or in-process.

Distributed: this process is the orchestrator; it listens on a free loopback
TCP port and starts the plant and the controller as subprocesses
(``smcspo plant`` / ``smcspo controller`` with the same scenario, overrides
and run id, through the scenario's launcher template). ``--join`` starts no
one and prints the command line for each participant instead. ``--in-process``
runs the exchange in this process on one thread with the protocol's checks
(the same trajectory bit for bit).

``--secure DIR`` (or ``[security] dir`` in the scenario): every link is TLS
with a certificate of ``smcspo secure init DIR`` on both ends, and Zenoh's
access control lets each role publish and subscribe only its own keys; the
free loopback port is then a ``tls/`` one (docs/security.md). Without it, a
``--join`` run listening on a non-loopback address warns that anyone who
reaches the port can read and steer the run.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import shlex
import subprocess
import sys
import time
import uuid

from smcspo.common.errors import ScenarioError, TransportError
from smcspo.orchestrator.runtime.runs import orchestrator_config, run_in_process_scenario, run_summary


def add_zenoh_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh endpoint to connect to (repeatable), e.g. tcp/127.0.0.1:7447")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on (repeatable)")
    p.add_argument("--zenoh-config", metavar="FILE.json5", help="start from this Zenoh configuration file")
    p.add_argument("--secure", metavar="DIR",
                   help="secure mode: mutual TLS and access control with the certificates of "
                        "`smcspo secure init DIR` (tls/ endpoints only; docs/security.md)")


def zenoh_settings(args, role: str, scn=None):
    """The Zenoh settings of ``role`` from the flags (``--secure`` or the scenario's ``[security] dir``).

    In secure mode the role's folder is checked here, before anything starts.
    """
    from smcspo.orchestrator.runtime.security import check_secure_endpoints, load_role_settings
    from smcspo.orchestrator.runtime.zenoh_transport import ZenohSettings, check_endpoint

    for e in list(args.connect) + list(args.listen):
        check_endpoint(e)
    if args.zenoh_config and not os.path.isfile(args.zenoh_config):
        raise TransportError(f"--zenoh-config {args.zenoh_config}: no such file")
    secure = getattr(args, "secure", None) or (scn.security_dir if scn is not None else None)
    if secure:
        secure = os.path.abspath(os.path.expanduser(secure))
        check_secure_endpoints(args.listen, "--listen")
        check_secure_endpoints(args.connect, "--connect")
        load_role_settings(secure, role)
    transport = scn.zenoh_transport if scn is not None else None
    return ZenohSettings(tuple(args.listen), tuple(args.connect), args.zenoh_config, secure, role,
                         **({"transport": transport} if transport else {}))


def new_run_id(scenario_name: str) -> str:
    return f"{scenario_name[:40]}-{uuid.uuid4().hex[:12]}".replace(".", "_")


def register(subparsers) -> None:
    from smcspo.orchestrator.runtime.scenario import add_scenario_arguments

    p = subparsers.add_parser("run", help="run a scenario to the end (controller, plant, orchestrator)",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_scenario_arguments(p)
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--in-process", action="store_true",
                      help="every participant in this process (one thread, the same trajectory)")
    mode.add_argument("--join", action="store_true",
                      help="start no participant: print their command lines and wait for them")
    p.add_argument("--realtime", action="store_true", help="pace the steps to the wall clock (one per dt)")
    p.add_argument("--json", action="store_true", help="print the run summary as JSON")
    from smcspo.orchestrator.commands.progress import add_quiet_argument
    add_quiet_argument(p)
    p.add_argument("--ssp", metavar="FILE.ssp",
                   help="run an SSP package of the closed loop (as smcspo ssp export writes) instead of a "
                        "scenario: its FMUs and parameter values, actuation delay 1 (a Jacobi master's)")
    rec = p.add_mutually_exclusive_group()
    rec.add_argument("--record", metavar="PATH", help="record to this .rrd file")
    rec.add_argument("--no-record", action="store_true", help="do not record")
    p.add_argument("--export", choices=("csv", "parquet", "mcap"),
                   help="also write the recording as a per-step table (csv, parquet) or a ROS 2 bag (mcap) "
                        "beside it (smcspo export)")
    p.add_argument("--run-id", help="run identifier (default: <scenario>-<random>)")
    p.add_argument("--host", default="127.0.0.1",
                   help="address the orchestrator listens on when --listen is not given (default 127.0.0.1)")
    add_view_arguments(p)
    add_zenoh_arguments(p)
    p.set_defaults(handler=handle)


def add_view_arguments(p: argparse.ArgumentParser) -> None:
    """``--view``, ``--web``, ``--web-port``: watch the run live in a Rerun viewer (run, orchestrate)."""
    g = p.add_argument_group("watching live")
    g.add_argument("--view", action="store_true",
                   help="stream the run to a Rerun viewer while it runs (the recording is still written)")
    g.add_argument("--web", action="store_true",
                   help="with --view (implied): serve Rerun's web viewer on 127.0.0.1 and print the URL that "
                        "shows the run; the viewer keeps serving after the run until Ctrl-C")
    g.add_argument("--web-port", type=int, default=9090, help="--web: HTTP port of the web viewer (default 9090)")


def start_viewer(args, rec_path: str | None):
    """The :class:`LiveViewer` that ``--view`` / ``--web`` ask for (None without them); its gRPC
    URL goes to the recorder as ``args.live_url``."""
    if not (getattr(args, "view", False) or getattr(args, "web", False)):
        return None
    if rec_path is None:
        raise ScenarioError("--view streams the run's recording to the viewer: drop --no-record "
                            "(or set [recording] enabled = true, or pass --record PATH)")
    from smcspo.orchestrator.recording.live import LiveViewer

    viewer = LiveViewer(web=bool(args.web), web_port=args.web_port)
    args.live_url = viewer.grpc_url
    print(f"smcspo {args.command}: {viewer.describe()}", file=sys.stderr, flush=True)
    return viewer


def end_viewer(viewer, args) -> None:
    """After the run: the web viewer keeps serving it until Ctrl-C; a native window stays open."""
    if viewer is None:
        return
    if not viewer.web:
        viewer.stop(keep_window=True)
        return
    sys.stdout.flush()  # the summary is out before the wait (a pipe or a file sees it now)
    print(f"smcspo {args.command}: the run stays in the web viewer at {viewer.url}; Ctrl-C stops it",
          file=sys.stderr, flush=True)
    try:
        viewer.wait()
    except KeyboardInterrupt:
        pass
    finally:
        viewer.stop()


# --------------------------------------------------------------------------- shared


def recording_path(scn, args, run_id: str) -> str | None:
    """Where this run records: ``--record``, the scenario's ``[recording] path``, or by default
    ``recordings/<run id>-<UTC time>.rrd`` (unique per run; created exclusively by :func:`open_sink`)."""
    if getattr(args, "no_record", False):
        return None
    if getattr(args, "record", None):
        return args.record
    if not scn.recording_enabled:
        return None
    if scn.recording_path:
        return scn.recording_path
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    return os.path.join("recordings", f"{run_id}-{stamp}.rrd")


def open_sink(scn, path: str | None, run_id: str, mode: str, extra_metadata: dict | None = None,
              realtime: bool = False, live: str | None = None):
    """The recorder of this run behind a BackgroundSink, or None (orchestrator.recording.recorder.open_sink).

    ``realtime``: the recorder runs in a child process at the normal scheduler
    (orchestrator.recording.process_sink: in this process it would hold the GIL
    against the loop that keeps the slots)."""
    from smcspo.orchestrator.recording.recorder import open_sink as _open_sink

    return _open_sink(scn, path, run_id, mode, extra_metadata, own_process=realtime, live=live)


def Progress(enabled: bool, dt: float):
    """The run's progress bar (:class:`orchestrator.commands.progress.StepProgress`)."""
    from smcspo.orchestrator.commands.progress import StepProgress

    return StepProgress(enabled, dt)


def participant_command(role: str, scn, run_id: str, zenoh_args: list[str],
                        orchestrator_id: str | None = None) -> list[str]:
    """The exact command line of a participant for this run (``python -P -m smcspo ROLE ...``)."""
    cmd = [sys.executable, "-P", "-m", "smcspo", role, scn.source, "--run-id", run_id]
    if orchestrator_id:
        cmd += ["--orchestrator-id", orchestrator_id]
    for o in scn.overrides:
        cmd += ["--set", o]
    return cmd + zenoh_args


def portable_scenario(scn) -> str:
    """The scenario as a participant on another machine names it: a shipped scenario by its
    name, a file by its path relative to the current directory (never this machine's
    absolute path)."""
    from pathlib import Path

    from smcspo.orchestrator.runtime.scenario import SCENARIO_DIR

    src = Path(scn.source)
    if src.parent == SCENARIO_DIR:
        return src.stem
    try:
        return os.path.relpath(src)
    except ValueError:  # another drive (Windows): the name is all we can give
        return src.name


def join_command(role: str, scn, run_id: str, zenoh_args: list[str], orchestrator_id: str | None = None) -> list[str]:
    """What ``--join`` prints for a participant: ``smcspo ROLE SCENARIO --run-id ... --orchestrator-id
    ZID``, portable (the installed command, the scenario by name or relative path, the overrides as
    ``--set``); with the orchestrator's session id it obeys no other session's START, GRANT or END."""
    cmd = ["smcspo", role, portable_scenario(scn), "--run-id", run_id]
    if orchestrator_id:
        cmd += ["--orchestrator-id", orchestrator_id]
    for o in scn.overrides:
        cmd += ["--set", o]
    return cmd + zenoh_args


def launch_command(template: str, host: str | None, cmd: list[str]) -> list[str]:
    if template == "{command}":
        return cmd
    try:
        text = template.format(host=host or "", command=shlex.join(cmd))
    except (KeyError, IndexError) as exc:
        raise ScenarioError(f"launcher.template {template!r}: unknown placeholder {exc}; "
                            "use {host} and {command}") from exc
    return shlex.split(text)


def strict_json(value):
    """``value`` with every NaN or infinite float replaced by None: what ``--json`` prints is
    strict JSON (``null``, never ``NaN``/``Infinity``, which strict parsers refuse)."""
    import math

    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: strict_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [strict_json(v) for v in value]
    return value


def failed_summary(summary: dict) -> dict:
    """A failed run's summary: nothing computed from steps it does not have. With no step there
    is no trajectory (``trajectory_sha256`` None, not the hash of nothing) and no joint metrics."""
    if summary.get("steps"):
        return summary
    return {**summary, "trajectory_sha256": None, "joints": [], "steps_per_s": None}


def _cell(x, fmt: str) -> str:
    """One table cell: ``-`` where a metric has no samples (a phase the run did not reach)."""
    import math

    return format(x, fmt) if isinstance(x, (int, float)) and math.isfinite(x) else format("-", ">" + fmt.split(".")[0])


def print_summary(summary: dict, as_json: bool, out=None) -> None:
    out = sys.stdout if out is None else out  # looked up at call time, not import time
    if as_json:
        json.dump(strict_json(summary), out, indent=2, allow_nan=False)
        out.write("\n")
        return
    if summary.get("error") is not None:  # a failed run: what was completed and where it is
        n_steps = summary.get("n_steps")
        of = f" of {n_steps}" if n_steps else ""
        print(f"run failed after {summary['steps']}{of} steps ({summary['sim_time_s']:.3f} s simulated, "
              f"{summary['wall_time_s']:.2f} s wall)", file=out)
        if not summary["steps"]:
            _print_outputs(summary, out)
            return
    else:
        print(f"{summary['status']}: {summary['steps']} steps, {summary['sim_time_s']:.3f} s simulated in "
              f"{summary['wall_time_s']:.2f} s wall ({summary['steps_per_s']:,.0f} steps/s)", file=out)
    mv = summary.get("move")
    if mv:
        deg = lambda v: "[" + ", ".join(f"{x:.4g}" for x in v) + "]"  # noqa: E731
        what = (f"{mv['kind']} move from {deg(mv['from_deg'])} to {deg(mv['to_deg'])} deg"
                if mv["kind"] == "cubic" else f"hold at {deg(mv['from_deg'])} deg")
        print(f"{summary.get('robot', '')} {what}: hold {mv['t_hold_s']:g} s, move {mv['t_move_s']:g} s, "
              f"final hold {mv['final_hold_s']:g} s".lstrip(), file=out)
    phases = bool(summary["joints"]) and "startup_max_abs_err_deg" in summary["joints"][0]
    head = f"{'joint':<20} {'rmse':>9} {'max|e|':>9} {'mean|e|':>9}"
    if phases:
        head += f" {'start':>9} {'after':>9} {'final pp':>9}"
    print(head + f" {'lambda_d':>9}   (deg, 1/s)", file=out)
    for j in summary["joints"]:
        line = (f"{j['name']:<20} {_cell(j['rmse_deg'], '9.4f')} {_cell(j['max_abs_err_deg'], '9.4f')} "
                f"{_cell(j['mean_abs_err_deg'], '9.4f')}")
        if phases:
            line += (f" {_cell(j['startup_max_abs_err_deg'], '9.4f')} "
                     f"{_cell(j['max_abs_err_after_startup_deg'], '9.4f')} {_cell(j['final_hold_pp_deg'], '9.4f')}")
        print(line + f" {_cell(j['lambda_d_final'], '9.3f')}", file=out)
    if phases:
        print("start: max |e| before the move starts (t < t_hold); after: max |e| from then on; "
              "final pp: peak-to-peak e over the last 2 s (or the final hold if shorter)", file=out)
    if "timing" in summary and summary["timing"]:
        tm = summary["timing"]
        other = ("report_time_s", "orchestrator's slot to report") if "report_time_s" in tm else \
            ("grant_jitter_s", "grant jitter")
        print(f"realtime: {tm['deadline_misses']} deadline misses; step time p50/p99/max = "
              + "/".join(f"{tm['step_time_s'][p] * 1e6:.0f}" for p in ("p50", "p99", "max"))
              + f" us; {other[1]} p50/p99/max = "
              + "/".join(f"{tm[other[0]][p] * 1e6:.0f}" for p in ("p50", "p99", "max")) + " us",
              file=out)
    print(f"trajectory_sha256 {summary['trajectory_sha256']}", file=out)
    _print_outputs(summary, out)


def _print_outputs(summary: dict, out) -> None:
    """Where the run's recording and table are (or why there is no recording)."""
    if summary.get("recording"):
        note = ""
        if summary.get("error") is not None:
            note = (f" (its {summary['steps']} steps and how the run ended: "
                    f"smcspo report {shlex.quote(str(summary['recording']))})")
        print(f"recording: {summary['recording']}{note}", file=out)
    elif summary.get("recording_off"):
        print(f"recording: off ({summary['recording_off']})", file=out)
    if summary.get("table"):
        print(f"table: {summary['table']}", file=out)


def finish(result, scn, rec_path, args, mode: str, realtime: bool, extra: dict | None = None) -> int:
    summary = run_summary(result, scn, mode, rec_path, realtime, extra)
    if not result.ok:
        summary = failed_summary({**summary, "n_steps": scn.n_steps})
    if rec_path is None:
        summary["recording_off"] = ("--no-record" if getattr(args, "no_record", False) else
                                    f"scenario {scn.name!r} has [recording] enabled = false; "
                                    "--record PATH records this run")
    if getattr(args, "export", None) and rec_path is not None:
        from smcspo.orchestrator.recording.export import export_recording
        summary["bag" if args.export == "mcap" else "table"] = str(export_recording(rec_path, args.export))
    if not result.ok:  # the error first, then what was completed and where it is
        print(f"smcspo: run failed: {result.error}", file=sys.stderr, flush=True)
    print_summary(summary, args.json)
    if summary["rejections"]:  # grouped by reason: a replayed run gives a few lines, not one per step
        print(f"smcspo: the orchestrator rejected {summary['rejected_messages']} messages:", file=sys.stderr)
        for d in summary["rejections"]:
            print(f"  {d['count']} x {d['reason']} (e.g. {'; '.join(d['examples'])})", file=sys.stderr)
    return 0 if result.ok else 1


# --------------------------------------------------------------------------- handler


def handle(args) -> int:
    if getattr(args, "ssp", None):
        return _handle_ssp(args)
    return _handle(args)


def _handle_ssp(args) -> int:
    """``--ssp FILE``: extract the package, write the equivalent scenario next to its FMUs, run that."""
    import tempfile

    from smcspo.orchestrator.commands.ssp import scenario_from_ssp

    if args.scenario != "default":
        raise ScenarioError(f"give a scenario ({args.scenario}) or --ssp {args.ssp}, not both")
    if not os.path.isfile(args.ssp):
        raise ScenarioError(f"--ssp {args.ssp}: no such file")
    with tempfile.TemporaryDirectory(prefix="smcspo-ssp-") as work:
        args.scenario = str(scenario_from_ssp(args.ssp, work))
        return _handle(args)


def _handle(args) -> int:
    from smcspo.orchestrator.runtime.protocol import validate_run_id
    from smcspo.orchestrator.runtime.scenario import check_scenario_runs, load_scenario, scenario_overrides_from_args

    scn = load_scenario(args.scenario, scenario_overrides_from_args(args))
    check_scenario_runs(scn)
    if not args.join and "plant" not in scn.launcher_hosts:  # a plant started here: what only its model checks
        from smcspo.orchestrator.runtime.scenario import check_plant_builds
        check_plant_builds(scn)
    run_id = validate_run_id(args.run_id) if args.run_id else new_run_id(scn.name)
    realtime = bool(args.realtime or scn.realtime)
    rec_path = recording_path(scn, args, run_id)
    if args.export and rec_path is None:
        raise ScenarioError("--export writes a table or a bag of the recording: drop --no-record "
                            "(or set [recording] enabled = true)")
    from smcspo.orchestrator.commands.progress import wanted

    progress = Progress(wanted(args), scn.dt)

    viewer = start_viewer(args, rec_path)
    try:
        code = _run(scn, args, run_id, rec_path, progress, realtime)
    except BaseException:
        if viewer is not None:
            viewer.stop(keep_window=True)
        raise
    end_viewer(viewer, args)
    return code


def _run(scn, args, run_id, rec_path, progress, realtime) -> int:
    notes = enter_realtime_mode(args.json) if realtime else None
    try:
        if args.in_process:
            sink = open_sink(scn, rec_path, run_id, "in-process", realtime=realtime,
                             live=getattr(args, "live_url", None))
            try:
                result = run_in_process_scenario(scn, run_id, sink, progress, realtime)
            except BaseException as exc:  # the plant or the controller failed before step 0: say so in the file
                if sink is not None:
                    sink.close(f"error: {type(exc).__name__}: {exc}")
                raise
            return finish(result, scn, rec_path, args, "in-process", realtime,
                          {"realtime_notes": notes} if realtime else None)
        return run_distributed(scn, args, run_id, rec_path, progress, realtime, notes)
    finally:
        if realtime:
            from smcspo.orchestrator.runtime.pacer import leave_realtime
            leave_realtime()


def enter_realtime_mode(quiet: bool) -> list[str]:
    """SCHED_FIFO, mlockall and a 1 ns timer slack for this process (each where permitted);
    the notes say what was applied, and what was not and why (printed unless ``quiet``)."""
    from smcspo.orchestrator.runtime.pacer import enter_realtime

    notes = enter_realtime()
    if not quiet:
        for note in notes:
            if not note.endswith(": applied"):
                print(f"smcspo run --realtime: {note}", file=sys.stderr)
    return notes


def run_distributed(scn, args, run_id, rec_path, progress, realtime, notes=None) -> int:
    result, codes = distributed_result(scn, args, run_id, rec_path, progress, realtime)
    extra = {"participant_exit": codes} if codes else {}
    if realtime:
        extra["realtime_notes"] = notes
    return finish(result, scn, rec_path, args, "join" if args.join else "distributed", realtime, extra or None)


def distributed_result(scn, args, run_id, rec_path, progress, realtime, *, participant_scenario=None,
                       extra_metadata: dict | None = None):
    """Run ``scn`` distributed; return ``(RunResult, participant exit codes)``.

    ``participant_scenario`` (default ``scn``) gives the scenario file and
    overrides the participants are started with; ``extra_metadata`` goes into
    the recording (:func:`open_sink`).
    """
    import dataclasses

    from smcspo.orchestrator.runtime.orchestrator import Orchestrator
    from smcspo.orchestrator.runtime.security import load_role_settings
    from smcspo.orchestrator.runtime.zenoh_transport import ZenohTransport, free_tcp_port

    settings = zenoh_settings(args, "orchestrator", scn)
    secure = settings.secure_dir
    proto = "tls" if secure else "tcp"
    if not settings.listen and not settings.config_file:
        settings = dataclasses.replace(settings, listen=(f"{proto}/{args.host}:{free_tcp_port(args.host)}",))
    if secure and not args.join:  # the participants started here use the same directory
        for role in ("plant", "controller"):
            load_role_settings(secure, role)
    zargs: list[str] = []
    for e in settings.listen:
        zargs += ["--connect", e.replace("0.0.0.0", args.host)]
    if any(not _is_loopback(e) for e in settings.listen):
        # participants on other hosts: listen on every interface so the plant and the
        # controller can connect to each other directly (Zenoh gossip) instead of through us
        zargs += ["--listen", f"{proto}/0.0.0.0:0"]
    warn_if_exposed(settings, "run")
    if settings.config_file:
        zargs += ["--zenoh-config", settings.config_file]
    if secure:
        zargs += ["--secure", secure]
    transport = ZenohTransport(settings)
    procs: list[tuple[str, subprocess.Popen]] = []
    sink = None
    try:
        sink = open_sink(scn, rec_path, run_id, "join" if args.join else "distributed", extra_metadata,
                         realtime=realtime, live=getattr(args, "live_url", None))
        from smcspo.orchestrator.runtime.cpus import participant_cpus

        pins = {} if args.join else participant_cpus(scn, realtime)
        cmds = {role: participant_command(role, participant_scenario or scn, run_id, zargs, transport.id)
                + (["--cpus", str(pins[role])] if role in pins else []) for role in ("plant", "controller")}
        if args.join:
            print(f"run {run_id}: waiting for the participants; start each with:", file=sys.stderr)
            for role in cmds:
                host = scn.launcher_hosts.get(role)
                cmd = join_command(role, scn, run_id, zargs, transport.id)
                line = shlex.join(launch_command(scn.launcher_template, host, cmd)) if host else shlex.join(cmd)
                print(f"  {role}: {line}", file=sys.stderr)
            if secure:
                print(f"  copy to each participant's host, to the same path, only its own folder: "
                      f"{os.path.join(secure, 'plant')}/ to the plant's, {os.path.join(secure, 'controller')}/ to "
                      "the controller's (ca.pem cert.pem key.pem zenoh.json5; keep key.pem private)",
                      file=sys.stderr)
            sys.stderr.flush()
        else:
            for role, cmd in cmds.items():
                full = launch_command(scn.launcher_template, scn.launcher_hosts.get(role), cmd)
                procs.append((role, subprocess.Popen(full, stdin=subprocess.DEVNULL)))
            if not realtime:
                _yield_cpu_to_participants()
        log = (lambda m: print(m, file=sys.stderr)) if not args.json else None
        def startup_check():
            for role, proc in procs:
                if proc.poll() is not None:
                    return f"the {role} process exited with code {proc.returncode} (see its message above)"
            return None

        from smcspo.orchestrator.runtime.pacer import Pacer

        orch = Orchestrator(transport, orchestrator_config(scn, run_id, realtime), sink=sink,
                            progress=progress, log=log, startup_check=startup_check,
                            pacer=Pacer(scn.dt) if realtime else None)
        if realtime:
            from smcspo.orchestrator.runtime.pacer import freeze_heap
            freeze_heap()
        result = orch.run()
        sink = None  # closed by the orchestrator
    finally:
        if sink is not None:
            sink.close("error: orchestrator failed to start")
        codes = reap(procs, timeout=10.0)
        transport.close()
    return result, codes


def _yield_cpu_to_participants(niceness: int = 10) -> None:
    """Lower this process's CPU priority below the plant's and the controller's.

    The plant-controller exchange is the critical path; the orchestrator is
    off it (it checks OBSERVATION batches and grants ``grant_window`` steps
    ahead), and so is the recorder it feeds. On a machine with fewer cores
    than runnable threads, this lets the participants run first. Linux nice
    values are per thread, so every thread of this process is lowered (threads
    started later inherit it). Not in realtime mode (pacing wants the clock).
    """
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:  # not Linux: the whole process
        tids = [0]
    for tid in tids:
        try:
            os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + niceness))
        except OSError:
            pass


def warn_if_exposed(settings, command: str) -> None:
    """One warning line on stderr when an insecure session listens on a non-loopback address."""
    exposed = [e for e in settings.listen if not _is_loopback(e)]
    if exposed and not settings.secure_dir:
        print(f"smcspo {command}: warning: listening on {', '.join(exposed)} without --secure: anyone who "
              "reaches the port can read and steer the run (docs/security.md)", file=sys.stderr, flush=True)


def _is_loopback(endpoint: str) -> bool:
    addr = endpoint.partition("/")[2].rsplit(":", 1)[0].strip("[]")
    return addr in ("localhost", "::1") or addr.startswith("127.")


def reap(procs, timeout: float) -> dict[str, int]:
    """Wait for each subprocess up to ``timeout`` s in total, then kill what is left; return exit codes."""
    deadline = time.monotonic() + timeout
    codes: dict[str, int] = {}
    for role, p in procs:
        try:
            codes[role] = p.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            codes[role] = p.wait()
    return codes
