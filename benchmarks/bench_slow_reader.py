#!/usr/bin/env python3
"""What each Zenoh unicast transport (``runtime.transport``) costs, and what a slow extra reader does to it.

Speed: ``--pairs`` pairs of distributed runs of SCENARIO (recording off), ``lowlatency`` then
``queued`` in each pair so that both runs of a pair see about the same machine load;
``ratio_queued_to_lowlatency`` is the median of the pairs' ratios of steps/s.

Slow reader: per transport, one distributed ``fake`` run with an extra Zenoh session (insecure, on
the orchestrator's endpoint) subscribed to every key of the run, whose callback sleeps
``--reader-sleep-ms`` per message (a monitoring tool that cannot keep up), then the same run without
it. Reported: whether the run completed, its steps/s, whom it blamed, how many messages the reader
got, and ``ratio_reader_to_none`` (steps/s with the reader over steps/s without).

    python benchmarks/bench_slow_reader.py --json
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
import uuid

SMCSPO = [sys.executable, "-P", "-m", "smcspo"]


def run(args: list[str], timeout: float = 600.0) -> dict:
    p = subprocess.run(SMCSPO + ["run", *args, "--json", "--no-record"], capture_output=True, text=True,
                       timeout=timeout)
    try:
        return json.loads(p.stdout)
    except ValueError:
        return {"status": f"exit {p.returncode}: {p.stderr[-500:]}"}


def slow_reader_run(transport: str, duration: float, sleep_ms: float) -> dict:
    import zenoh

    from smcspo.orchestrator.runtime.zenoh_transport import free_tcp_port

    run_id = f"slow-{uuid.uuid4().hex[:6]}"
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    orch = subprocess.Popen(SMCSPO + ["run", "fake", "--duration", str(duration), "--json", "--no-record",
                                      "--run-id", run_id, "--listen", ep, "--set", f'runtime.transport="{transport}"'],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("connect/endpoints", json.dumps([ep]))
    if transport == "lowlatency":
        conf.insert_json5("transport/unicast/lowlatency", "true")
        conf.insert_json5("transport/unicast/qos/enabled", "false")
    got = [0]

    def slow(sample) -> None:
        got[0] += 1
        time.sleep(sleep_ms / 1000.0)

    session, sub = None, None
    deadline = time.monotonic() + 30.0
    while orch.poll() is None and time.monotonic() < deadline:  # until the orchestrator listens
        try:
            session = zenoh.open(conf)
            sub = session.declare_subscriber(f"smcspo/{run_id}/**", slow)
            break
        except Exception:  # noqa: BLE001 - not listening yet
            time.sleep(0.2)
    out, err = orch.communicate(timeout=600)
    if session is not None:
        threading.Thread(target=session.close, daemon=True).start()  # its callbacks may still sleep
    try:
        s = json.loads(out)
    except ValueError:
        s = {"status": f"exit {orch.returncode}: {err[-500:]}"}
    return {"transport": transport, "status": s.get("status"), "steps": s.get("steps"),
            "steps_per_s": s.get("steps_per_s"), "blamed": s.get("blamed"), "reader_messages": got[0],
            "reader_subscribed": sub is not None}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="default")
    ap.add_argument("--duration", type=float, default=4.0, help="simulated seconds of each speed run")
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--reader-duration", type=float, default=10.0, help="simulated seconds of the slow-reader runs")
    ap.add_argument("--reader-sleep-ms", type=float, default=10.0)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    out: dict = {"scenario": a.scenario, "load_average_before": os.getloadavg()[0], "pairs": []}
    for _ in range(a.pairs):
        pair = {}
        for t in ("lowlatency", "queued"):
            s = run([a.scenario, "--duration", str(a.duration), "--set", f'runtime.transport="{t}"'])
            pair[t] = s.get("steps_per_s")
            pair[f"{t}_sha256"] = (s.get("trajectory_sha256") or "")[:8]
        pair["ratio"] = pair["queued"] / pair["lowlatency"] if pair["queued"] and pair["lowlatency"] else None
        out["pairs"].append(pair)
    ratios = sorted(p["ratio"] for p in out["pairs"] if p["ratio"])
    out["ratio_queued_to_lowlatency"] = ratios[len(ratios) // 2] if ratios else None
    out["slow_reader"] = []
    for t in ("lowlatency", "queued"):
        r = slow_reader_run(t, a.reader_duration, a.reader_sleep_ms)
        alone = run(["fake", "--duration", str(a.reader_duration), "--set", f'runtime.transport="{t}"'])
        r["steps_per_s_without_reader"] = alone.get("steps_per_s")
        r["ratio_reader_to_none"] = (r["steps_per_s"] / alone["steps_per_s"]
                                     if r["status"] == "completed" and alone.get("steps_per_s") else None)
        out["slow_reader"].append(r)
    out["load_average_after"] = os.getloadavg()[0]
    if a.json:
        print(json.dumps(out, indent=2))
    else:
        for p in out["pairs"]:
            print(f"lowlatency {p['lowlatency']:.0f} steps/s, queued {p['queued']:.0f} steps/s: {p['ratio']:.3f}")
        print(f"ratio_queued_to_lowlatency (median of pairs) {out['ratio_queued_to_lowlatency']}")
        for r in out["slow_reader"]:
            print(f"slow reader, {r['transport']}: {r['status']} ({r['steps']} steps, {r['steps_per_s']} steps/s, "
                  f"blamed {r['blamed']}, reader got {r['reader_messages']}); without it "
                  f"{r['steps_per_s_without_reader']} steps/s, ratio {r['ratio_reader_to_none']}")
        print(f"load average {out['load_average_before']:.2f} -> {out['load_average_after']:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
