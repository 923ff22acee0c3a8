#!/usr/bin/env python3
"""The floor of any Python lock-step pair over zenoh-python on this machine.

Two processes, pinned as `smcspo run` pins its participants, over the
project's Zenoh transport and configuration: a "plant" that steps the default
scenario's PyBullet arm and a "controller" that steps its SMCSPO+ES controller
(native kernel, `step_into`, reference precomputed). Everything else the real
participants do is left out on purpose: no protocol (raw float64 bytes, no
header, no validation), no orchestrator, no grants, no OBSERVATION batches,
no recording. What it reaches bounds from above what `smcspo run` can reach
with participants written in Python; compare it with `smcspo bench`'s ideal
and distributed figures of the same minute.

    python benchmarks/bench_lockstep_floor.py [--steps 2000] [--repeats 3] [--json]

Not a test, not the product: a measurement (docs/protocol.md, Performance).
"""

from __future__ import annotations

import argparse
import json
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
    from orchestrator.scenario import load_scenario
    from orchestrator.zenoh_transport import ZenohSettings, ZenohTransport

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


def _plant(n_steps: int, cpus: dict[str, int]) -> float:
    from orchestrator.scenario import load_scenario
    from orchestrator.transport import Presence
    from orchestrator.zenoh_transport import ZenohSettings, ZenohTransport, free_tcp_port

    saved = os.sched_getaffinity(0)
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
        proc = subprocess.Popen([sys.executable, __file__, "--_controller", ep, str(n_steps),
                                 str(cpus.get("controller", -1))])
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
        os.sched_setaffinity(0, saved)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--_controller", nargs=3, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a._controller:
        ep, n, cpu = a._controller
        _controller(ep, int(n), None if int(cpu) < 0 else int(cpu))
        return 0
    from orchestrator.commands.run import participant_cpus
    from orchestrator.scenario import load_scenario

    cpus = participant_cpus(load_scenario("default"))
    runs = [_plant(a.steps, cpus) for _ in range(a.repeats)]
    out = {"floor_steps_per_s": runs, "steps": a.steps, "cpus": cpus}
    if a.json:
        print(json.dumps(out, indent=2))
    else:
        print(f"Python lock-step floor ({a.steps} steps, CPUs {cpus or 'not pinned'}): "
              + ", ".join(f"{r:.0f}" for r in runs) + " steps/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
