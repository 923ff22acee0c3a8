"""Cost of recording: per step (Recorder.log_step, synthetic 7-joint steps) and per simulated
second (the size of a recorded in-process run of a scenario, beside its speed).

    python benchmarks/bench_recording.py [--steps N] [--flush-every N] [--scenario NAME | --no-scenario]
"""

import argparse
import json

from smcspo.orchestrator.bench.recording import measure_recorder, measure_scenario_recording

if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument("--joints", type=int, default=7)
    ap.add_argument("--flush-every", type=int, default=None)
    ap.add_argument("--scenario", default="default", help="scenario whose recorded run is measured (default: default)")
    ap.add_argument("--no-scenario", action="store_true", help="only the synthetic per-step figures")
    a = ap.parse_args()
    out = {"synthetic": measure_recorder(a.steps, a.joints, flush_every=a.flush_every)}
    if not a.no_scenario:
        out["scenario_run"] = measure_scenario_recording(a.scenario)
    print(json.dumps(out, indent=2))
