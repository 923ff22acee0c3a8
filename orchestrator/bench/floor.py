"""The floor of any Python lock-step pair over zenoh-python (``smcspo bench``'s ``floor_*``).

Two processes, pinned as ``smcspo run`` pins its participants, over the
project's Zenoh transport and configuration: a "plant" that steps the default
scenario's PyBullet arm and a "controller" that steps its SMCSPO+ES controller
(native kernel, ``step_into``, reference precomputed). Everything else the
real participants do is left out on purpose: no protocol (raw float64 bytes,
no header, no validation), no orchestrator, no grants, no OBSERVATION
batches, no recording. What it reaches bounds from above what ``smcspo run``
can reach with participants written in Python (docs/protocol.md, Performance).
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time

import numpy as np

KEY_SAMPLE = "smcspo-floor/sample"
KEY_COMMAND = "smcspo-floor/command"


def _controller(endpoint: str, n_steps: int, cpu: int | None) -> None:
    if cpu is not None:
        os.sched_setaffinity(0, {cpu})
    from smcspo.orchestrator.runtime.scenario import load_scenario
    from smcspo.orchestrator.runtime.zenoh_transport import ZenohSettings, ZenohTransport

    scn = load_scenario("default")
    ctrl, traj = scn.build_controller(), scn.build_trajectory()
    n = scn.n_joints
    refs = traj.sample_many(np.arange(n_steps + 1) * scn.dt)
    rows = np.zeros((15, n))
    tr = ZenohTransport(ZenohSettings(connect=(endpoint,)))
    put = tr.publisher(KEY_COMMAND)
    done = threading.Event()

    def on_sample(key: str, payload: bytes) -> None:
        if len(payload) < 8:
            done.set()
            return
        v = np.frombuffer(payload, dtype=np.float64)
        k = int(v[0])
        r = refs[k]
        ctrl.step_into(k, k * scn.dt, v[1:1 + n], v[1 + n:1 + 2 * n], r[0], r[1], r[2], rows[:12])
        rows[12:] = r
        put(rows.tobytes())

    tr.subscribe(KEY_SAMPLE, on_sample)
    token = tr.declare_presence("smcspo-floor/alive/controller")
    done.wait(300.0)
    token.undeclare()
    tr.close()


def floor_steps_per_s(n_steps: int = 2000, cpus: dict[str, int] | None = None) -> float:
    """Steps/s of the minimal pair over ``n_steps`` (``cpus``: ``orchestrator.runtime.cpus.bench_cpus``
    of the default scenario)."""
    if cpus is None:
        from smcspo.orchestrator.runtime.cpus import bench_cpus
        from smcspo.orchestrator.runtime.scenario import load_scenario

        cpus = bench_cpus(load_scenario("default"))
    return _plant(n_steps, cpus)


def _plant(n_steps: int, cpus: dict[str, int]) -> float:
    from smcspo.orchestrator.runtime.scenario import load_scenario
    from smcspo.orchestrator.runtime.transport import Presence
    from smcspo.orchestrator.runtime.zenoh_transport import ZenohSettings, ZenohTransport, free_tcp_port

    saved = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    if "plant" in cpus:
        os.sched_setaffinity(0, {cpus["plant"]})
    scn = load_scenario("default")
    plant = scn.build_plant()
    n = scn.n_joints
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    tr = ZenohTransport(ZenohSettings(listen=(ep,)))
    put = tr.publisher(KEY_SAMPLE)
    done = threading.Event()
    state = {"k": 0, "t1": 0.0}
    proc = None

    def send(s, k: int) -> None:
        put(np.concatenate(([float(k)], s.q, s.qd)).tobytes())

    def on_command(key: str, payload: bytes) -> None:
        k = state["k"] + 1
        state["k"] = k
        if k == n_steps:
            state["t1"] = time.perf_counter()
            done.set()
            return
        send(plant.step(np.frombuffer(payload, dtype=np.float64)[:n]), k)

    try:
        tr.subscribe(KEY_COMMAND, on_command)
        tr.watch_presence("smcspo-floor/alive/controller")
        proc = subprocess.Popen([sys.executable, "-P", "-c", "from smcspo.orchestrator.bench.floor import _controller; "
                                 f"_controller({ep!r}, {n_steps}, {cpus.get('controller')!r})"])
        deadline = time.monotonic() + 60.0
        while True:
            ev = tr.recv(max(0.0, deadline - time.monotonic()))
            if ev is None:
                raise RuntimeError("the floor bench's controller did not come up within 60 s")
            if isinstance(ev, Presence) and ev.alive:
                break
        time.sleep(0.3)
        s = plant.reset(np.asarray(scn.q0), np.asarray(scn.qd0))
        t0 = time.perf_counter()
        send(s, 0)
        if not done.wait(300.0):
            raise RuntimeError("the floor bench did not complete")
        put(b"end")
        return n_steps / (state["t1"] - t0)
    finally:
        if proc is not None:
            try:
                proc.wait(10.0)
            except subprocess.TimeoutExpired:
                proc.kill()
        tr.close()
        plant.close()
        if saved is not None:
            os.sched_setaffinity(0, saved)
