"""Speed-up of `smcspo sweep` on a local Dask cluster over the same sweep run serially, in one run.

    python benchmarks/bench_sweep.py [--points 8] [--duration 20] [--workers 2] [--repeat 1]
    python benchmarks/bench_sweep.py --paper [--workers 2]

The sweep: the default scenario (KUKA iiwa on PyBullet, SMCSPO+ES), ``--points``
values of ``controller.lambda_d_ini`` (a grid), ``--duration`` simulated seconds
per point, in-process runs. Each repeat runs it once with ``--workers 0`` (no
Dask: the points one after the other in one process) and once with
``--workers N`` (a local cluster of N processes), in alternating order, each as
its own ``smcspo sweep`` process; the times are the whole command (interpreter,
cluster start-up, every point, the tables), the speed-up their ratio. Both give
the same ``trajectory_sha256`` per point (checked). Prints JSON.

``--paper``: the whole ``smcspo paper`` (about 110 runs) serially (``--workers 0``,
what it always did) and with ``--workers N``, timed the same way; both
``results.json`` are checked to be the same but for wall times.
"""

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pyarrow.parquet as pq


def run_sweep(spec: Path, out: Path, workers: int) -> tuple[float, dict]:
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-P", "-m", "smcspo", "sweep", str(spec), "--workers", str(workers),
                        "--out", str(out), "--json"], capture_output=True, text=True, timeout=3600)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        sys.exit(f"smcspo sweep --workers {workers} failed:\n{p.stderr[-3000:]}")
    return wall, json.loads(p.stdout)


def _without_wall_times(x):
    if isinstance(x, dict):
        return {k: _without_wall_times(v) for k, v in x.items() if k not in ("wall_time_s", "command")}
    if isinstance(x, list):
        return [_without_wall_times(v) for v in x]
    return x


def bench_paper(workers: int) -> dict:
    walls, data = {}, {}
    with tempfile.TemporaryDirectory(prefix="bench-paper-") as tmp:
        for w in (0, workers):
            out = Path(tmp) / f"w{w}"
            t0 = time.perf_counter()
            p = subprocess.run([sys.executable, "-P", "-m", "smcspo", "paper", "--out", str(out), "--workers", str(w)],
                               capture_output=True, text=True, timeout=7200)
            walls[w] = time.perf_counter() - t0
            if p.returncode != 0:
                sys.exit(f"smcspo paper --workers {w} failed:\n{p.stderr[-3000:]}")
            data[w] = json.loads((out / "results.json").read_text())
    assert _without_wall_times(data[0]) == _without_wall_times(data[workers]), "paper results differ"
    return {"paper_serial_s": walls[0], f"paper_workers_{workers}_s": walls[workers],
            "speedup": walls[0] / walls[workers]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--points", type=int, default=8)
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds per point")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--paper", action="store_true", help="time smcspo paper instead of a sweep")
    a = ap.parse_args()
    if a.paper:
        print(json.dumps(bench_paper(a.workers), indent=2))
        return
    lams = [round(20.0 + 130.0 * i / max(a.points - 1, 1), 3) for i in range(a.points)]
    results = []
    with tempfile.TemporaryDirectory(prefix="bench-sweep-") as tmp:
        spec = Path(tmp) / "spec.toml"
        spec.write_text(f'[sweep]\nscenario = "default"\nset = ["time.duration={a.duration!r}"]\n'
                        f'[grid]\n"controller.lambda_d_ini" = {lams}\n')
        for rep in range(a.repeat):
            order = (0, a.workers) if rep % 2 == 0 else (a.workers, 0)
            walls, shas = {}, {}
            for w in order:
                out = Path(tmp) / f"r{rep}-w{w}"
                walls[w], summary = run_sweep(spec, out, w)
                assert summary["completed"] == a.points, summary
                shas[w] = pq.read_table(out / "results.parquet").column("trajectory_sha256").to_pylist()
            assert shas[0] == shas[a.workers], "parallel and serial sweeps differ"
            results.append({"serial_s": walls[0], f"workers_{a.workers}_s": walls[a.workers],
                            "speedup": walls[0] / walls[a.workers]})
    print(json.dumps({"points": a.points, "duration_s": a.duration, "workers": a.workers,
                      "steps_per_point": int(round(a.duration / 0.002)), "runs": results,
                      "speedup_best": max(r["speedup"] for r in results)}, indent=2))


if __name__ == "__main__":
    main()
