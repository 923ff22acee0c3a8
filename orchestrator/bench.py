"""Lock-step speed measurements (``smcspo bench``); never used as timing asserts.

Everything is measured in one run, on the 7-DOF KUKA iiwa on PyBullet:

- ``pingpong_steps_per_s``: raw round trips between two processes over the
  project's Zenoh transport, with the wire sizes of a step (SAMPLE out,
  COMMAND back), each side answering inside its receive callback, as the
  plant and the controller participants do (``pingpong_mode = "direct"``);
  ``pingpong_inbox_*`` is the same through the transport's inbox (a hand-off
  to the main thread on both sides: the previous definition, kept for
  comparison, with ``ratio_distributed_to_ideal_inbox``);
- ``plant_step_us``: one PyBullet step through the Plant interface (the
  pybullet-plant engineer's ``plant.bench`` when present, else measured here);
- ``controller_step_us``: one ``AdaptiveController.step`` (the controller
  engineer's ``controller.bench`` when present, else measured here);
- ``ideal_steps_per_s = 1 / (round trip + plant step + controller step)``;
- ``inprocess_steps_per_s`` and ``distributed_steps_per_s`` (recording off)
  and ``distributed_recording_steps_per_s`` (recording on) of the default
  scenario (shortened), and ``ratio_distributed_to_ideal``.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time

import numpy as np

PING_RUN_ID = "bench-pingpong"


def _pong_main(endpoint: str, n_joints: int, direct: bool = False) -> None:
    """Echo side of the ping-pong: answer every SAMPLE with a COMMAND of the same step.

    ``direct``: answer inside the receive callback (as the participants do), else from the inbox.
    """
    from orchestrator.protocol import COMMAND_FIELDS, Codec, Keys, MessageKind, Role
    from orchestrator.zenoh_transport import ZenohSettings, ZenohTransport

    keys = Keys(PING_RUN_ID)
    codec = Codec(PING_RUN_ID, n_joints, Role.CONTROLLER)
    tr = ZenohTransport(ZenohSettings(connect=(endpoint,)))
    put = tr.publisher(keys.command)
    arrays = [np.zeros(n_joints)] * len(COMMAND_FIELDS)

    def answer(key: str, payload: bytes) -> None:
        m = codec.decode(payload, MessageKind.SAMPLE)
        put(codec.command(m.step, m.t, arrays))

    tr.subscribe(keys.sample, answer if direct else None)
    tr.subscribe(keys.control)
    token = tr.declare_presence(keys.alive(Role.CONTROLLER))
    try:
        while True:
            ev = tr.recv(30.0)
            if ev is None or ev.key == keys.control:
                return
            m = codec.decode(ev.payload, MessageKind.SAMPLE)
            put(codec.command(m.step, m.t, arrays))
    finally:
        token.undeclare()
        tr.close()


def pingpong(n_round_trips: int = 3000, n_joints: int = 7, warmup: int = 300, direct: bool = True) -> dict:
    """Round trips SAMPLE -> COMMAND between this process and a subprocess over Zenoh (loopback TCP).

    ``direct``: both sides answer inside their receive callbacks (no hand-off; the participants'
    receive path); otherwise through the transport's inbox on both sides.
    """
    import threading

    from orchestrator.protocol import HEADER_SIZE, Codec, EndCode, Keys, MessageKind, Role, payload_size
    from orchestrator.zenoh_transport import ZenohSettings, ZenohTransport, free_tcp_port

    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    keys = Keys(PING_RUN_ID)
    codec = Codec(PING_RUN_ID, n_joints, Role.PLANT)
    tr = ZenohTransport(ZenohSettings(listen=(ep,)))
    proc = None
    z = np.zeros(n_joints)
    state = {"t0": 0.0, "t1": 0.0, "sizes": (0, 0), "error": None}
    finished = threading.Event()
    total = warmup + n_round_trips

    def on_command(key: str, payload: bytes) -> None:  # direct mode: the next ping from the callback
        try:
            m = codec.decode(payload, MessageKind.COMMAND)
            k = m.step + 1
            if k == warmup:
                state["t0"] = time.perf_counter()
            if k == total:
                state["t1"] = time.perf_counter()
                state["sizes"] = (HEADER_SIZE + payload_size(MessageKind.SAMPLE, n_joints), len(payload))
                finished.set()
                return
            put(codec.sample(k, k * 0.002, z, z, z))
        except Exception as exc:  # noqa: BLE001 - reported by the waiting thread
            state["error"] = exc
            finished.set()

    try:
        tr.subscribe(keys.command, on_command if direct else None)
        tr.watch_presence(keys.alive(Role.CONTROLLER))
        put = tr.publisher(keys.sample)
        stop = tr.publisher(keys.control)
        proc = subprocess.Popen([sys.executable, "-c", "from orchestrator.bench import _pong_main; "
                                 f"_pong_main({ep!r}, {n_joints}, {bool(direct)})"])
        deadline = time.monotonic() + 30.0
        while True:  # wait for the echo's token
            ev = tr.recv(max(0.0, deadline - time.monotonic()))
            if ev is None:
                raise RuntimeError("ping-pong echo process did not come up within 30 s")
            if getattr(ev, "alive", False):
                break
        time.sleep(0.3)  # let its subscriber declaration settle
        sizes = (0, 0)
        t0 = 0.0
        if direct:
            put(codec.sample(0, 0.0, z, z, z))
            if not finished.wait(60.0) or state["error"] is not None:
                raise RuntimeError(f"ping-pong (direct) did not complete: {state['error'] or 'timeout'}")
            n_done = 0  # skip the inbox loop below
        else:
            n_done = total
        for k in range(n_done):
            if k == warmup:
                t0 = time.perf_counter()
            msg = codec.sample(k, k * 0.002, z, z, z)
            put(msg)
            while True:
                ev = tr.recv(10.0)
                if ev is None:
                    raise RuntimeError(f"ping-pong: no echo for round trip {k}")
                if ev.key == keys.command:
                    break
            codec.decode(ev.payload, MessageKind.COMMAND, k)
            sizes = (len(msg), len(ev.payload))
        elapsed = time.perf_counter() - t0
        if direct:
            elapsed, sizes = state["t1"] - state["t0"], state["sizes"]
        stop(codec.end(0, 0.0, EndCode.OK))
    finally:
        if proc is not None:
            try:
                proc.wait(5.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        tr.close()
    rt = elapsed / n_round_trips
    return {"pingpong_steps_per_s": 1.0 / rt, "pingpong_round_trip_us": rt * 1e6,
            "sample_bytes": sizes[0], "command_bytes": sizes[1], "pingpong_mode": "direct" if direct else "inbox"}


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

    proc = subprocess.run([sys.executable, "-m", "orchestrator", "run", *args, "--json"],
                          capture_output=True, text=True, timeout=timeout)
    if proc.returncode != 0:
        raise RuntimeError(f"smcspo run {' '.join(args)} failed ({proc.returncode}): {proc.stderr[-2000:]}")
    return json.loads(proc.stdout)


def measure(duration_s: float = 4.0, scenario: str = "default", round_trips: int = 3000) -> dict:
    """All lock-step figures in one run (see the module docstring)."""
    from orchestrator.scenario import load_scenario

    scn = load_scenario(scenario, [f"time.duration={duration_s!r}"])
    out: dict = {"scenario": scenario, "robot": scn.robot, "plant": scn.plant_kind, "n_joints": scn.n_joints,
                 "steps_per_run": scn.n_steps, "cpu_count": os.cpu_count()}
    out.update(pingpong(round_trips, scn.n_joints, direct=True))
    inbox = pingpong(round_trips, scn.n_joints, direct=False)
    out["pingpong_inbox_steps_per_s"] = inbox["pingpong_steps_per_s"]
    out["pingpong_inbox_round_trip_us"] = inbox["pingpong_round_trip_us"]
    comp = component_steps(scn)
    out.update(comp)
    try:  # the controller-core engineer's bench (modular and fused kernels)
        from controller.bench import measure as controller_measure
        out["controller_bench"] = controller_measure(2000, 3)
    except Exception as exc:  # noqa: BLE001 - another bench failing must not hide these figures
        out["controller_bench"] = {"error": f"{type(exc).__name__}: {exc}"}
    try:  # the plant engineers' bench (PyBullet and FMU step of the same robot)
        from plant.bench import measure as plant_measure
        out["plant_bench"] = plant_measure(robots=(scn.robot,), n_steps=2000, repeats=3, dt=scn.dt)
    except Exception as exc:  # noqa: BLE001
        out["plant_bench"] = {"error": f"{type(exc).__name__}: {exc}"}
    base = [scenario, "--duration", str(duration_s)]
    inproc = _run_summary(base + ["--in-process", "--no-record"])
    dist = _run_summary(base + ["--no-record"])
    with tempfile.TemporaryDirectory() as tmp:
        dist_rec = _run_summary(base + ["--record", os.path.join(tmp, "bench.rrd")])
    ideal = 1.0 / ((out["pingpong_round_trip_us"] + comp["plant_step_us"] + comp["controller_step_us"]) * 1e-6)
    ideal_inbox = 1.0 / ((out["pingpong_inbox_round_trip_us"] + comp["plant_step_us"]
                          + comp["controller_step_us"]) * 1e-6)
    out.update({
        "inprocess_steps_per_s": inproc["steps_per_s"],
        "distributed_steps_per_s": dist["steps_per_s"],
        "distributed_recording_steps_per_s": dist_rec["steps_per_s"],
        "ideal_steps_per_s": ideal,
        "ratio_distributed_to_ideal": dist["steps_per_s"] / ideal,
        "ideal_inbox_steps_per_s": ideal_inbox,
        "ratio_distributed_to_ideal_inbox": dist["steps_per_s"] / ideal_inbox,
        "ratio_recording_on_to_off": dist_rec["steps_per_s"] / dist["steps_per_s"],
        "realtime_factor_distributed": dist["steps_per_s"] * scn.dt,
        "trajectory_sha256_equal": inproc["trajectory_sha256"] == dist["trajectory_sha256"]
        == dist_rec["trajectory_sha256"],
    })
    return out
