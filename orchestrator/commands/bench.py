"""``smcspo bench [--json]``: lock-step speed, all figures from one run, each over alternating repeats."""

from __future__ import annotations

import json
import os
import sys


def register(subparsers) -> None:
    p = subparsers.add_parser("bench", help="measure lock-step speed (ping-pong, in-process, distributed, ideal, "
                                            "FMU peers)")
    p.add_argument("--duration", type=float, default=4.0, help="simulated seconds per measured run (default 4)")
    p.add_argument("--round-trips", type=int, default=3000, help="ping-pong round trips (default 3000)")
    p.add_argument("--repeats", type=int, default=5,
                   help="alternating rounds; every figure is {min, median, max} over them (default 5)")
    p.add_argument("--peers-duration", type=float, default=10.0,
                   help="simulated seconds of each FMU peer run (paper-sim, our two FMUs; default 10)")
    p.add_argument("--no-peers", action="store_true",
                   help="skip the FMU peers (plain fmpy loop, libcosim) on our two FMUs")
    p.add_argument("--profile", action="store_true",
                   help="also break one step into transport, decode/validate, controller, plant, recording, "
                        "orchestrator, in-process and distributed")
    p.add_argument("--realtime-60", action="store_true",
                   help="also run 60 s in real time (smcspo run --realtime --duration 60) and report its "
                        "deadline misses and grant jitter")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.set_defaults(handler=handle)


def _f(d, fmt: str = "8.0f") -> str:
    """A {min, median, max} figure as 'median (min-max)'."""
    if d is None:
        return "n/a"
    if not isinstance(d, dict):
        return format(d, fmt)
    if d.get("median") is None:
        return "n/a"
    return f"{d['median']:{fmt}} ({d['min']:.0f}-{d['max']:.0f})"


def format_report(r: dict) -> str:
    lines = [
        f"lock-step bench: {r['robot']} on {r['plant']}, {r['n_joints']} joints, {r['steps_per_run']} steps/run, "
        f"{r['cpu_count']} CPUs, {r['repeats']} alternating repeats (median (min-max)); "
        f"load average at the start {r.get('load_average_1min') or 0:.1f}",
        f"  ping-pong (Zenoh, 2 processes, {r['sample_bytes']} B / {r['command_bytes']} B raw, answered in the "
        f"receive callback, CPUs {r['pingpong_cpus'] or 'not pinned'}): {_f(r['pingpong_steps_per_s'])} round trips/s",
        f"  ping-pong with SAMPLE/COMMAND encoded and decoded: {_f(r['pingpong_codec_steps_per_s'])} round trips/s "
        f"({r['ratio_pingpong_codec_to_raw']:.2f} x the raw round trip)",
        f"  codec ({r.get('codec_impl', 'native')}): {r['codec_us']:.1f} us per message (SAMPLE "
        f"{r['codec_sample_us']:.1f}, COMMAND {r['codec_command_us']:.1f}: encode, decode and validate; the Python "
        f"reference {r.get('codec_python_us', float('nan')):.1f})",
        f"  plant step        {_f(r['plant_step_us'], '7.1f')} us",
        f"  controller step   {_f(r['controller_step_us'], '7.1f')} us",
        f"  compute bound     {r['compute_bound_steps_per_s']:8.0f} steps/s  = 1/(plant + controller)",
        f"  ideal             {r['ideal_steps_per_s']:8.0f} steps/s  = 1/(round trip + plant + controller)",
        f"  in-process        {_f(r['inprocess_steps_per_s'])} steps/s  ({r['ratio_inprocess_to_compute_bound']:.2f} "
        f"of the compute bound; message path {_f(r['inprocess_messages_steps_per_s'])}, fast/messages "
        f"{r['ratio_inprocess_fast_to_messages']:.1f}x)",
        f"  distributed       {_f(r['distributed_steps_per_s'])} steps/s  (recording off)",
        f"  distributed+rec   {_f(r['distributed_recording_steps_per_s'])} steps/s  (recording on, "
        f"ratio {r['ratio_recording_on_to_off']:.2f})",
        f"  Python floor      {_f(r['floor_steps_per_s'])} steps/s  (plant + controller over Zenoh, nothing else: "
        f"{r['ratio_floor_to_ideal']:.2f} of ideal; distributed is {r['ratio_distributed_to_floor']:.2f} of it)",
        f"  ratio distributed / ideal = {r['ratio_distributed_to_ideal']:.2f} (codec ping-pong: "
        f"{r['ratio_distributed_to_ideal_codec']:.2f}); {r['realtime_factor_distributed']:.1f}x real time",
        f"  distributed, secure {r['distributed_secure_steps_per_s']:6.0f} steps/s  (--secure: mutual TLS + access "
        f"control; ratio secure / insecure {r['ratio_secure_to_insecure']:.2f}, median of "
        f"{len(r['secure_runs_steps_per_s'])} insecure-secure pairs)",
        f"  same trajectory_sha256 in every run: {r['trajectory_sha256_equal']}",
    ]
    if "inprocess_fmu_steps_per_s" in r:
        lines += [
            f"  FMU peers ({r['peers_scenario']}, {r['peers_steps_per_run']} steps, our two FMUs):",
            f"    in-process      {_f(r['inprocess_fmu_steps_per_s'])} steps/s",
            f"    plain fmpy loop {_f(r['fmpy_loop_steps_per_s'])} steps/s  (in-process is "
            f"{r['ratio_inprocess_fmu_to_fmpy_loop']:.2f}x; same trajectory: {r['fmpy_loop_trajectory_equal']})",
            f"    libcosim        {_f(r['libcosim_steps_per_s'])} steps/s"
            + (f"  (in-process is {r['ratio_inprocess_fmu_to_libcosim']:.2f}x)"
               if r.get("ratio_inprocess_fmu_to_libcosim")
               else f"  ({r.get('libcosim_note') or r.get('libcosim_error')})"),
            f"    per CPU second (steps/s): in-process {_f(r['inprocess_fmu_cpu_steps_per_s'])}, fmpy loop "
            f"{_f(r['fmpy_loop_cpu_steps_per_s'])}, libcosim {_f(r['libcosim_cpu_steps_per_s'])}",
        ]
    elif "peers_error" in r:
        lines.append(f"  FMU peers: {r['peers_error']}")
    if "profile" in r:
        lines.append("  one step, us:    transport  decode/validate  controller  plant  recording  orchestrator  total")
        for mode, p in r["profile"].items():
            lines.append(f"    {mode:<13} {p['transport_us']:9.1f} {p['decode_validate_us']:16.1f} "
                         f"{p['controller_us']:11.1f} {p['plant_us']:6.1f} {p['recording_us']:10.1f} "
                         f"{p['orchestrator_us']:13.1f} {p['total_us']:6.1f}")
    if "realtime_60" in r:
        rt = r["realtime_60"]
        if "error" in rt:
            lines.append(f"  real time 60 s: {rt['error']}")
        else:
            st = rt["step_time_s"]
            lines.append(f"  real time 60 s ({rt['mode']}): {rt['deadline_misses']} deadline misses in {rt['steps']} "
                         f"steps; step time p50/p99/max = {st['p50'] * 1e3:.2f}/{st['p99'] * 1e3:.2f}/"
                         f"{st['max'] * 1e3:.2f} ms")
        ct = rt.get("cyclictest") or {}
        if "skipped" in ct:
            lines.append(f"  cyclictest: {ct['skipped']}")
        elif ct:
            lines.append(f"  cyclictest (same period and priority, right after): max {ct['max_latency_us']} us, "
                         f"{ct['over_1ms']} over 1 ms, {ct['over_200us']} over 200 us in {ct.get('samples')} wake-ups")
    return "\n".join(lines)


def realtime_60(duration_s: float = 60.0, in_process: bool = False) -> dict:
    """``smcspo run --realtime --duration 60 --json`` (distributed unless ``in_process``): its timing."""
    from smcspo.orchestrator.bench.lockstep import _run_summary

    args = (["default", "--realtime", "--duration", str(duration_s), "--no-record"]
            + (["--in-process"] if in_process else []))
    try:
        s = _run_summary(args, timeout=duration_s * 3 + 120)
    except Exception as exc:  # noqa: BLE001 - reported in the bench output
        return {"error": f"{type(exc).__name__}: {exc}", "cyclictest": cyclictest_beside(duration_s)}
    out = dict(s.get("timing") or {})
    out.update({"mode": s.get("mode"), "steps": s.get("steps"), "realtime_notes": s.get("realtime_notes")})
    out["load_average_1min"] = os.getloadavg()[0]
    out["cyclictest"] = cyclictest_beside(duration_s)
    return out


def cyclictest_beside(duration_s: float) -> dict:
    """cyclictest right after the run, with its period (the default scenario's dt) and priority."""
    from smcspo.orchestrator.bench.cyclictest import run
    from smcspo.orchestrator.runtime.pacer import RealtimeSettings
    from smcspo.orchestrator.runtime.scenario import load_scenario

    return run(duration_s, load_scenario("default").dt, RealtimeSettings().priority)


def handle(args) -> int:
    from smcspo.common.errors import ScenarioError
    from smcspo.orchestrator.bench.lockstep import measure

    if args.repeats < 1:
        raise ScenarioError(f"--repeats must be >= 1, got {args.repeats}")
    log = (lambda m: print(m, file=sys.stderr, flush=True)) if sys.stderr.isatty() else None
    r = measure(duration_s=args.duration, round_trips=args.round_trips, repeats=args.repeats,
                peers=not args.no_peers, peers_duration_s=args.peers_duration, profile=args.profile, log=log)
    if args.realtime_60:
        r["realtime_60"] = realtime_60()
    print(json.dumps(r, indent=2) if args.json else format_report(r))
    return 0
