"""Lock-step speed measurements (``smcspo bench``); never used as timing asserts.

Everything is measured in one run, on the 7-DOF KUKA iiwa on PyBullet, in
``repeats`` alternating rounds; each figure is ``{min, median, max}`` over the
rounds and every ratio is taken between medians. One round measures, back to
back (so that each figure and the one it is compared with see the same load):

- ``pingpong_steps_per_s``: raw round trips between two processes over the
  project's Zenoh transport and configuration, with the wire sizes of a step
  (SAMPLE out, COMMAND back) as fixed bytes (nothing encoded or decoded),
  each side answering inside its receive callback as the participants do,
  and each side on the CPU ``smcspo run`` gives the plant and the controller
  (``pingpong_cpus``); ``pingpong_codec_*`` is the same with a SAMPLE
  encoded and decoded and a COMMAND encoded and decoded on the way (which
  counts the protocol's Python as transport);
- ``plant_step_us``: one PyBullet step through the Plant interface;
  ``controller_step_us``: one ``AdaptiveController.step``;
- ``distributed_steps_per_s`` (recording off) and then ``floor_steps_per_s``:
  the default scenario's plant and controller in two pinned processes over
  Zenoh with nothing else (raw bytes, no protocol, orchestrator or recording:
  :mod:`orchestrator.bench.floor`), the bound of any Python participants here;
- ``distributed_recording_steps_per_s`` (recording on), then, in this
  process, ``inprocess_steps_per_s`` (what ``smcspo run --in-process`` runs:
  the fast path) and ``inprocess_messages_steps_per_s`` (the in-process
  message path).

From the medians: ``ideal_steps_per_s = 1 / (round trip + plant step +
controller step)`` (and ``ideal_codec_*``), ``compute_bound_steps_per_s = 1 /
(plant step + controller step)`` (what an in-process run could reach),
``ratio_distributed_to_ideal``, ``ratio_floor_to_ideal``,
``ratio_distributed_to_floor``, ``ratio_inprocess_to_compute_bound``,
``ratio_inprocess_fast_to_messages``, ``ratio_recording_on_to_off``. Then the
FMU peers (:mod:`orchestrator.bench.peers`: our in-process run, a plain fmpy
loop and libcosim on our two FMUs) and, with ``profile``, one step split into
its parts for both modes (:func:`inprocess_profile`, :func:`distributed_profile`).

Secure mode: ``distributed_secure_steps_per_s``, the same distributed run with
``--secure`` (mutual TLS and access control, a directory made by
:func:`orchestrator.runtime.security.init_secure_dir`), recording off, and
``ratio_secure_to_insecure``: :data:`SECURE_PAIRS` pairs of runs (insecure,
then secure) and the median of the pairs' ratios, since the two runs of a
pair see about the same machine load (``distributed_secure_steps_per_s`` is
the median of the secure runs).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time

import numpy as np

PING_RUN_ID = "bench-pingpong"
#: Round trips of one kind in a row in the interleaved ping-pong (raw, codec, raw, ...).
PING_BLOCK = 50
#: Insecure-then-secure pairs of distributed runs behind ``ratio_secure_to_insecure``.
SECURE_PAIRS = 3


def _pong_main(endpoint: str, n_joints: int, payload: str = "raw", cpu: int | None = None) -> None:
    """Echo side of the ping-pong: answer every ping with a pong of COMMAND's size, in the receive callback.

    ``payload = "raw"``: the pong is fixed bytes of COMMAND's size, nothing decoded; ``"codec"``:
    the ping is decoded as a SAMPLE and answered with an encoded COMMAND of the same step;
    ``"interleaved"``: each ping as what it is (a SAMPLE starts with the magic, a raw ping is zeros).
    """
    import os
    import threading

    from smcspo.orchestrator.runtime.protocol import (COMMAND_FIELDS, HEADER_SIZE, MAGIC, Codec, Keys, MessageKind,
                                                      Role, payload_size)
    from smcspo.orchestrator.runtime.zenoh_transport import ZenohSettings, ZenohTransport

    if cpu is not None:
        os.sched_setaffinity(0, {cpu})  # before Zenoh starts its threads, as `smcspo controller --cpus`
    keys = Keys(PING_RUN_ID)
    codec = Codec(PING_RUN_ID, n_joints, Role.CONTROLLER)
    tr = ZenohTransport(ZenohSettings(connect=(endpoint,)))
    put = tr.publisher(keys.command)
    arrays = [np.zeros(n_joints)] * len(COMMAND_FIELDS)
    pong = bytes(HEADER_SIZE + payload_size(MessageKind.COMMAND, n_joints))
    done = threading.Event()
    state = [0]  # the next SAMPLE step expected

    # as the controller participant: decode_sample, then the COMMAND of a reused frame (the
    # controller computes into the frame's fields, which is its step's work, not the codec's)
    frame = codec.command_frame()
    for i, a in enumerate(arrays):
        frame.fields[i] = a

    def answer_codec(msg: bytes) -> None:
        step, t, values = codec.decode_sample(msg, state[0])
        state[0] = step + 1
        put(frame.finish(step, t))

    if payload == "raw":
        def answer(key: str, msg: bytes) -> None:
            put(pong)
    elif payload == "codec":
        def answer(key: str, msg: bytes) -> None:
            answer_codec(msg)
    else:  # interleaved: a raw ping (zeros) gets the raw pong, a SAMPLE its COMMAND
        def answer(key: str, msg: bytes) -> None:
            if msg[:4] == MAGIC:
                answer_codec(msg)
            else:
                put(pong)

    tr.subscribe(keys.sample, answer)
    tr.subscribe(keys.control, lambda key, msg: done.set())
    token = tr.declare_presence(keys.alive(Role.CONTROLLER))
    try:
        done.wait(60.0)
    finally:
        token.undeclare()
        tr.close()


def pingpong(n_round_trips: int = 3000, n_joints: int = 7, warmup: int = 300, payload: str = "raw",
             cpus: dict[str, int] | None = None) -> dict:
    """Round trips ping -> pong between this process and a subprocess over Zenoh (loopback TCP).

    Both sides answer inside their receive callbacks, as the plant and the controller do, with
    the project's Zenoh configuration. ``payload = "raw"``: fixed bytes of SAMPLE's size out and
    COMMAND's size back, nothing encoded or decoded (the ping-pong of the ideal); ``"codec"``: a
    SAMPLE encoded, decoded and answered with an encoded COMMAND (which counts the
    protocol's own Python as transport). ``cpus``: the CPU of the
    ``"plant"`` side (this process, for the duration) and of the ``"controller"`` side, as
    ``smcspo run`` pins its participants (:func:`orchestrator.runtime.cpus.bench_cpus`: the CPUs a lone run claims).
    """
    import threading

    from smcspo.orchestrator.runtime.protocol import HEADER_SIZE, Codec, EndCode, Keys, MessageKind, Role, payload_size
    from smcspo.orchestrator.runtime.zenoh_transport import ZenohSettings, ZenohTransport, free_tcp_port

    cpus = cpus or {}
    saved_affinity = os.sched_getaffinity(0) if "plant" in cpus else None
    if saved_affinity is not None:
        os.sched_setaffinity(0, {cpus["plant"]})
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    keys = Keys(PING_RUN_ID)
    codec = Codec(PING_RUN_ID, n_joints, Role.PLANT)
    tr = ZenohTransport(ZenohSettings(listen=(ep,)))
    proc = None
    z = np.zeros(n_joints)
    ping = bytes(HEADER_SIZE + payload_size(MessageKind.SAMPLE, n_joints))
    interleaved = payload == "interleaved"
    # round trip i is codec (a SAMPLE out, a COMMAND back) or raw; interleaved: in blocks of BLOCK
    if interleaved:
        def is_codec(i: int) -> bool:
            return (i // PING_BLOCK) % 2 == 1
    else:
        codec_all = payload == "codec"

        def is_codec(i: int) -> bool:
            return codec_all
    state = {"sizes": (0, 0), "error": None, "i": 0, "k": 0, "sent": 0.0}
    spent = {False: [0.0, 0], True: [0.0, 0]}  # codec? -> [seconds, round trips] after the warm-up
    finished = threading.Event()
    total = warmup + n_round_trips * (2 if interleaved else 1)
    decode_command = codec.decode_command
    now = time.perf_counter

    def send(i: int) -> None:
        if is_codec(i):
            k = state["k"]
            msg = codec.sample(k, k * 0.002, z, z, z)
        else:
            msg = ping
        state["sent"] = now()
        put(msg)

    def on_pong(key: str, msg: bytes) -> None:  # the next ping from the callback
        try:
            t = now()
            i = state["i"]
            c = is_codec(i)
            if c:
                state["k"] = decode_command(msg, state["k"])[0] + 1  # as the plant participant
            if i >= warmup:
                acc = spent[c]
                acc[0] += t - state["sent"]
                acc[1] += 1
            i += 1
            state["i"] = i
            if i == total:
                state["sizes"] = (len(ping), len(msg) if not c else HEADER_SIZE + payload_size(MessageKind.COMMAND,
                                                                                                 n_joints))
                finished.set()
                return
            send(i)
        except Exception as exc:  # noqa: BLE001 - reported by the waiting thread
            state["error"] = exc
            finished.set()

    try:
        tr.subscribe(keys.command, on_pong)
        tr.watch_presence(keys.alive(Role.CONTROLLER))
        put = tr.publisher(keys.sample)
        stop = tr.publisher(keys.control)
        proc = _start_echo(tr, ep, n_joints, payload, cpus.get("controller"))
        send(0)
        if not finished.wait(60.0) or state["error"] is not None:
            raise RuntimeError(f"ping-pong ({payload}) did not complete: {state['error'] or 'timeout'}")
        stop(codec.end(0, 0.0, EndCode.OK))
    finally:
        _reap(proc)
        tr.close()
        if saved_affinity is not None:
            os.sched_setaffinity(0, saved_affinity)
    out = {"sample_bytes": state["sizes"][0], "command_bytes": state["sizes"][1], "pingpong_payload": payload,
           "pingpong_cpus": dict(cpus)}
    for c, prefix in ((False, "pingpong"), (True, "pingpong_codec" if interleaved else "pingpong")):
        secs, count = spent[c]
        if count:
            rt = secs / count
            out.update({f"{prefix}_steps_per_s": 1.0 / rt, f"{prefix}_round_trip_us": rt * 1e6})
    return out


def _reap(proc: subprocess.Popen | None, timeout: float = 5.0) -> None:
    """Wait for the echo process to end after END, killing it after ``timeout`` s."""
    if proc is None:
        return
    try:
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def _start_echo(tr, ep: str, n_joints: int, payload: str, cpu) -> subprocess.Popen:
    """Start the ping-pong's echo process (:func:`_pong_main`) and wait for its presence token."""
    proc = subprocess.Popen([sys.executable, "-P", "-c",
                             "from smcspo.orchestrator.bench.lockstep import _pong_main; "
                             f"_pong_main({ep!r}, {n_joints}, {payload!r}, {cpu!r})"])
    deadline = time.monotonic() + 30.0
    while True:  # wait for the echo's token
        ev = tr.recv(max(0.0, deadline - time.monotonic()))
        if ev is None:
            proc.kill()
            proc.wait()
            raise RuntimeError("ping-pong echo process did not come up within 30 s")
        if getattr(ev, "alive", False):
            break
    time.sleep(0.3)  # let its subscriber declaration settle
    return proc


def _best_us(fn, n: int, repeats: int = 3) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for i in range(n):
            fn(i)
        best = min(best, (time.perf_counter() - t0) / n)
    return best * 1e6


def component_steps(scn, n: int = 2000) -> dict:
    """Plant step and controller step (us) on the scenario's own plant and controller, along a real run."""
    plant = scn.build_plant()
    try:
        ctrl = scn.build_controller()
        traj = scn.build_trajectory()
        s = plant.reset(np.asarray(scn.q0), np.asarray(scn.qd0))
        qs, qds, taus = [], [], []
        for k in range(n):  # one closed-loop pass to get realistic inputs
            r = traj.sample(k * scn.dt)
            out = ctrl.step(k, k * scn.dt, s.q, s.qd, *r)
            qs.append(s.q), qds.append(s.qd), taus.append(out.tau)
            s = plant.step(out.tau)
        plant.reset(np.asarray(scn.q0), np.asarray(scn.qd0))
        plant_us = _best_us(lambda i: plant.step(taus[i]), n, 1)
        refs = [traj.sample(k * scn.dt) for k in range(n)]
        ctrl.reset()
        ctrl_us = _best_us(lambda i: ctrl.step(i, i * scn.dt, qs[i], qds[i], *refs[i]), n, 1)
    finally:
        plant.close()
    return {"plant_step_us": plant_us, "controller_step_us": ctrl_us}


def _run_summary(args: list[str], timeout: float = 300.0) -> dict:
    import json

    proc = subprocess.run([sys.executable, "-P", "-m", "smcspo", "run", *args, "--json"],
                          capture_output=True, text=True, timeout=timeout)
    if proc.returncode != 0:
        raise RuntimeError(f"smcspo run {' '.join(args)} failed ({proc.returncode}): {proc.stderr[-2000:]}")
    return json.loads(proc.stdout)


def _med(d: dict) -> float:
    return d["median"]


def inprocess_profile(scn) -> dict:
    """Where one in-process step goes (us per step), measured on the fast path's Python loop.

    The controller's and the plant's calls and the recorder's hand-off are timed through
    wrappers (``recording``: the hand-off of each block to a background recorder);
    ``decode_validate`` is the per-step checks (two finiteness dot products and the
    ``saturated`` test) timed on their own; ``orchestrator`` is the rest of the loop (views,
    copies, bookkeeping, wall clocks); ``transport`` is zero (no message exists).
    """
    import math

    from smcspo.orchestrator.runtime.inprocess import run_fast
    from smcspo.orchestrator.runtime.runs import orchestrator_config

    t = {"controller": 0.0, "plant": 0.0, "recording": 0.0}
    now = time.perf_counter

    class Timed:
        def __init__(self, obj, key, names):
            self._obj = obj
            for name in names:
                fn = getattr(obj, name, None)
                if fn is not None:
                    setattr(self, name, self._wrap(fn, key))

        @staticmethod
        def _wrap(fn, key):
            def timed(*a):
                t0 = now()
                try:
                    return fn(*a)
                finally:
                    t[key] += now() - t0
            return timed

        def __getattr__(self, name):
            return getattr(self._obj, name)

    from smcspo.orchestrator.runtime.orchestrator import BackgroundSink

    class NullSink:
        def log_steps(self, block):
            pass

        def close(self, status):
            pass

    class TimedSink:  # the hand-off to a background recorder, as `smcspo run --record` does
        def __init__(self):
            self._bg = BackgroundSink(NullSink())

        def log_steps(self, block):
            t0 = now()
            self._bg.log_steps(block)
            t["recording"] += now() - t0

        def close(self, status):
            self._bg.close(status)

    scn1 = scn
    plant = scn1.build_plant()
    try:
        ctrl = scn1.build_controller()
        ocfg = orchestrator_config(scn1, "bench-profile")
        res = run_fast(ocfg, Timed(plant, "plant", ("step", "step_into", "reset")), scn1.q0, scn1.qd0,
                       Timed(ctrl, "controller", ("step", "step_into")), scn1.build_trajectory(),
                       sink=TimedSink(), native=False)
    finally:
        plant.close()
    steps = max(res.steps, 1)
    n = scn1.n_joints
    row = np.ones(2 + 18 * n)
    zs, zc = np.zeros(3 * n), np.zeros(15 * n)
    reps = 20000
    t0 = now()
    for _ in range(reps):
        math.isfinite(row[2:2 + 3 * n].dot(zs))
        math.isfinite(row[2 + 3 * n:].dot(zc))
    checks = (now() - t0) / reps
    block = np.ones((256, 2 + 18 * n))
    t0 = now()
    for _ in range(200):
        sat = block[:, 2 + 5 * n:2 + 6 * n]
        ((sat == 0.0) | (sat == 1.0)).all(axis=1).all()
    checks += (now() - t0) / 200 / 256
    total = res.wall_time_s / steps
    parts = {"transport_us": 0.0, "decode_validate_us": checks * 1e6,
             "controller_us": t["controller"] / steps * 1e6, "plant_us": t["plant"] / steps * 1e6,
             "recording_us": t["recording"] / steps * 1e6}
    parts["orchestrator_us"] = max(0.0, total * 1e6 - sum(parts.values()))
    parts["total_us"] = total * 1e6
    return parts


def distributed_profile(out: dict) -> dict:
    """Where one distributed step goes (us per step), from the figures of the same bench (medians).

    ``transport``: the raw ping-pong round trip; ``decode_validate``: the codec ping-pong minus
    the raw one (encoding, decoding and checking a SAMPLE and a COMMAND); ``controller``,
    ``plant``: their steps; ``recording``: distributed with recording minus without;
    ``orchestrator``: what remains of a distributed step (grants, OBSERVATION batches and their
    checks, the participants' bookkeeping, scheduling); ``total``: a step with recording on.
    """
    rt, rtc = _med(out["pingpong_round_trip_us"]), _med(out["pingpong_codec_round_trip_us"])
    pl, ct = _med(out["plant_step_us"]), _med(out["controller_step_us"])
    dist = 1e6 / _med(out["distributed_steps_per_s"])
    rec = 1e6 / _med(out["distributed_recording_steps_per_s"])
    return {"transport_us": rt, "decode_validate_us": rtc - rt, "controller_us": ct, "plant_us": pl,
            "recording_us": rec - dist, "orchestrator_us": dist - (rtc + pl + ct), "total_us": rec}


def measure(duration_s: float = 4.0, scenario: str = "default", round_trips: int = 3000, repeats: int = 5,
            peers: bool = True, peers_duration_s: float = 10.0, profile: bool = False, log=None) -> dict:
    """All lock-step figures in one run (see the module docstring), each ``{min, median, max}``
    over ``repeats`` alternating rounds; ratios from the medians."""
    from smcspo.orchestrator.bench.peers import spread
    from smcspo.orchestrator.runtime.cpus import bench_cpus
    from smcspo.orchestrator.runtime.scenario import load_scenario

    say = log or (lambda m: None)
    scn = load_scenario(scenario, [f"time.duration={duration_s!r}"])
    out: dict = {"scenario": scenario, "robot": scn.robot, "plant": scn.plant_kind, "n_joints": scn.n_joints,
                 "steps_per_run": scn.n_steps, "cpu_count": os.cpu_count(), "repeats": repeats,
                 "load_average_1min": os.getloadavg()[0] if hasattr(os, "getloadavg") else None}
    cpus = bench_cpus(scn)
    raw: dict[str, list] = {k: [] for k in (
        "pingpong_steps_per_s", "pingpong_round_trip_us", "pingpong_codec_steps_per_s",
        "pingpong_codec_round_trip_us", "plant_step_us", "controller_step_us", "inprocess_steps_per_s",
        "inprocess_messages_steps_per_s", "distributed_steps_per_s", "distributed_recording_steps_per_s",
        "floor_steps_per_s")}
    shas = set()
    base = [scenario, "--duration", str(duration_s)]
    for i in range(repeats):
        say(f"bench: round {i + 1}/{repeats}")
        # raw and codec round trips interleaved in one session, so both see the same load
        pp = pingpong(round_trips, scn.n_joints, payload="interleaved", cpus=cpus)
        out.update({k: pp[k] for k in ("sample_bytes", "command_bytes", "pingpong_cpus")})
        out["pingpong_payload"] = "raw"
        for k in ("pingpong_steps_per_s", "pingpong_round_trip_us", "pingpong_codec_steps_per_s",
                  "pingpong_codec_round_trip_us"):
            raw[k].append(pp[k])
        comp = component_steps(scn)
        raw["plant_step_us"].append(comp["plant_step_us"])
        raw["controller_step_us"].append(comp["controller_step_us"])
        # distributed and the floor alternate, so both see the same load
        dist = _run_summary(base + ["--no-record"])
        try:  # the fastest a Python pair gets here with none of the protocol (orchestrator/bench/floor.py)
            from smcspo.orchestrator.bench.floor import floor_steps_per_s
            raw["floor_steps_per_s"].append(floor_steps_per_s(scn.n_steps, cpus))
        except Exception as exc:  # noqa: BLE001 - a failing extra must not hide the figures above
            out["floor_error"] = f"{type(exc).__name__}: {exc}"
        with tempfile.TemporaryDirectory() as tmp:
            dist_rec = _run_summary(base + ["--record", os.path.join(tmp, "bench.rrd")])
        raw["distributed_steps_per_s"].append(dist["steps_per_s"])
        raw["distributed_recording_steps_per_s"].append(dist_rec["steps_per_s"])
        shas |= {dist["trajectory_sha256"], dist_rec["trajectory_sha256"]}
        # in-process, in this (warm) process: the fast path and the message path, one after the other
        from smcspo.orchestrator.runtime.runs import run_in_process_scenario
        for path, key in (("fast", "inprocess_steps_per_s"), ("messages", "inprocess_messages_steps_per_s")):
            res = run_in_process_scenario(scn, f"bench-{path}-{i}", path=path)
            raw[key].append(res.steps / res.wall_time_s)
            shas.add(res.trajectory_sha256())
    insecure, secure = _secure_pairs(base)
    shas |= {r["trajectory_sha256"] for r in (*insecure, *secure)}
    for k, v in raw.items():
        out[k] = spread(v)
    from smcspo.orchestrator.bench.codec import measure as codec_measure
    out.update(codec_measure(scn.n_joints))
    out.update(_derived(out, scn.dt, secure, insecure))
    out["trajectory_sha256_equal"] = len(shas) == 1
    if peers:
        say("bench: FMU peers (plain fmpy loop, libcosim)")
        try:
            from smcspo.orchestrator.bench.peers import measure as peers_measure
            out.update(peers_measure(duration_s=peers_duration_s, repeats=repeats))
        except Exception as exc:  # noqa: BLE001 - reported, the figures above stay
            out["peers_error"] = f"{type(exc).__name__}: {exc}"
    if profile:
        say("bench: profile")
        out["profile"] = {"inprocess": inprocess_profile(scn), "distributed": distributed_profile(out)}
    return out


def _secure_pairs(base: list[str]) -> tuple[list[dict], list[dict]]:
    """``SECURE_PAIRS`` adjacent (insecure, secure) distributed runs: their summaries."""
    with tempfile.TemporaryDirectory() as tmp:
        from smcspo.orchestrator.runtime.security import init_secure_dir

        secure_dir = os.path.join(tmp, "secure")
        init_secure_dir(secure_dir)
        insecure, secure = [], []
        for _ in range(SECURE_PAIRS):  # adjacent runs see about the same machine load
            insecure.append(_run_summary(base + ["--no-record"]))
            secure.append(_run_summary(base + ["--no-record", "--secure", secure_dir]))
    return insecure, secure


def _derived(out: dict, dt: float, secure: list[dict], insecure: list[dict]) -> dict:
    """The ideal, compute-bound and floor figures and every ratio, from the medians in ``out``."""
    pair_ratios = sorted(s["steps_per_s"] / i["steps_per_s"] for s, i in zip(secure, insecure))
    m = {k: _med(v) for k, v in out.items() if isinstance(v, dict) and "median" in v}
    ideal = 1e6 / (m["pingpong_round_trip_us"] + m["plant_step_us"] + m["controller_step_us"])
    ideal_codec = 1e6 / (m["pingpong_codec_round_trip_us"] + m["plant_step_us"] + m["controller_step_us"])
    compute = 1e6 / (m["plant_step_us"] + m["controller_step_us"])
    floor = m.get("floor_steps_per_s") or float("nan")
    return {
        "ideal_steps_per_s": ideal,
        "ratio_distributed_to_ideal": m["distributed_steps_per_s"] / ideal,
        "ideal_codec_steps_per_s": ideal_codec,
        "ratio_distributed_to_ideal_codec": m["distributed_steps_per_s"] / ideal_codec,
        "ratio_recording_on_to_off": m["distributed_recording_steps_per_s"] / m["distributed_steps_per_s"],
        "ratio_floor_to_ideal": floor / ideal,
        "ratio_distributed_to_floor": m["distributed_steps_per_s"] / floor,
        "ratio_pingpong_codec_to_raw": m["pingpong_codec_round_trip_us"] / m["pingpong_round_trip_us"],
        "compute_bound_steps_per_s": compute,
        "ratio_inprocess_to_compute_bound": m["inprocess_steps_per_s"] / compute,
        "ratio_inprocess_fast_to_messages": m["inprocess_steps_per_s"] / m["inprocess_messages_steps_per_s"],
        "realtime_factor_distributed": m["distributed_steps_per_s"] * dt,
        "distributed_secure_steps_per_s": float(np.median([r["steps_per_s"] for r in secure])),
        "secure_runs_steps_per_s": [r["steps_per_s"] for r in secure],
        "insecure_runs_steps_per_s": [r["steps_per_s"] for r in insecure],
        "ratio_secure_to_insecure": float(np.median(pair_ratios)),
    }
