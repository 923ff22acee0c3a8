"""Per-step cost of recording (Recorder.log_step), synthetic 7-joint steps.

    python benchmarks/bench_recording.py [--steps N] [--flush-every N]
"""

import argparse
import json

from smcspo.orchestrator.bench.recording import measure_recorder

if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument("--joints", type=int, default=7)
    ap.add_argument("--flush-every", type=int, default=None)
    a = ap.parse_args()
    print(json.dumps(measure_recorder(a.steps, a.joints, flush_every=a.flush_every), indent=2))
