"""Cost of recording: synthetic step records and the per-step cost of ``Recorder.log_step``.

:func:`measure_recorder` is what ``benchmarks/bench_recording.py`` (and, if
the runtime wants it, ``smcspo bench``) calls. Timing is measured, never
asserted in tests.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from smcspo.orchestrator.runtime.records import StepRecord

#: The float per-joint fields of a StepRecord.
FLOAT_FIELDS = ("q", "qd", "q_ref", "qd_ref", "qdd_ref", "tau_cmd", "tau", "tau_applied", "xhat1", "xhat2",
                "xhat3", "psi_hat", "s_hat", "lambda_d", "lambda_hat", "cost", "cost_hp")


def synthetic_records(n_steps: int, n_joints: int, *, dt: float = 0.002, seed: int = 0,
                      k0: int = 0) -> list[StepRecord]:
    """``n_steps`` StepRecords of seeded random data (every field distinct, some torques saturated).

    Values are random normals (float64), ``saturated`` random booleans,
    ``t = k dt``, latencies random positive: meant to catch any mix-up of
    fields, joints or steps in a round trip, not to look like a run.
    """
    rng = np.random.default_rng(seed)
    out = []
    for k in range(k0, k0 + n_steps):
        arrays = {name: rng.standard_normal(n_joints) for name in FLOAT_FIELDS}
        out.append(StepRecord(k=k, t=k * dt, saturated=rng.random(n_joints) < 0.3,
                              exchange_latency_s=float(rng.uniform(1e-5, 1e-3)),
                              step_wall_s=float(rng.uniform(1e-4, 2e-3)), **arrays))
    return out


def measure_recorder(n_steps: int = 5000, n_joints: int = 7, *, flush_every: int | None = None,
                     urdf_path=None, out_dir=None) -> dict:
    """Time ``Recorder.log_step`` over ``n_steps`` synthetic steps (µs per step).

    Returns ``log_step_us_median`` (a step that only buffers),
    ``log_steps_block8_us_per_step`` (``Recorder.log_steps`` with blocks of 8
    steps, the orchestrator's path, hand-offs included, per step),
    ``log_step_us_mean`` (all steps, including the hand-offs to the writer
    thread), ``hand_off_us_median``, ``close_s``, ``file_bytes`` and the settings.
    """
    from smcspo.orchestrator.recording import DEFAULT_FLUSH_EVERY, Recorder

    fe = DEFAULT_FLUSH_EVERY if flush_every is None else flush_every
    records = synthetic_records(n_steps, n_joints)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(out_dir or tmp) / "bench.rrd"
        rec = Recorder(path, scenario_name="bench", scenario_text="", joint_names=[f"j{i}" for i in range(n_joints)],
                       dt=0.002, metadata={}, urdf_path=urdf_path, flush_every=fe, handle_signals=False)
        times = np.empty(n_steps)
        clock = time.perf_counter
        for i, r in enumerate(records):
            t0 = clock()
            rec.log_step(r)
            times[i] = clock() - t0
        t0 = clock()
        rec.close()
        close_s = clock() - t0
        size = path.stat().st_size
        # the orchestrator's path: one StepBlock of 8 steps (an OBSERVATION batch) per call
        from smcspo.orchestrator.runtime.records import STEP_ARRAY_FIELDS, StepBlock
        blocks = [StepBlock(chunk[0].k, np.array([r.t for r in chunk]),
                            *(np.array([getattr(r, f) for r in chunk]) for f in STEP_ARRAY_FIELDS),
                            np.array([r.exchange_latency_s for r in chunk]), np.array([r.step_wall_s for r in chunk]))
                  for chunk in (records[i:i + 8] for i in range(0, n_steps, 8))]
        rec = Recorder(Path(out_dir or tmp) / "bench-blocks.rrd", scenario_name="bench", scenario_text="",
                       joint_names=[f"j{i}" for i in range(n_joints)], dt=0.002, metadata={}, urdf_path=urdf_path,
                       flush_every=fe, handle_signals=False)
        t0 = clock()
        for b in blocks:
            rec.log_steps(b)
        blocks_s = clock() - t0
        rec.close()
    hand = np.zeros(n_steps, dtype=bool)
    hand[fe - 1::fe] = True
    return {"n_steps": n_steps, "n_joints": n_joints, "flush_every": fe,
            "log_steps_block8_us_per_step": blocks_s / n_steps * 1e6,
            "log_step_us_median": float(np.median(times[~hand]) * 1e6),
            "log_step_us_mean": float(np.mean(times) * 1e6),
            "hand_off_us_median": float(np.median(times[hand]) * 1e6) if hand.any() else 0.0,
            "close_s": close_s, "file_bytes": int(size),
            # random data: the incompressible worst case (a run's signals compress, see measure_scenario_recording)
            "mb_per_sim_s": size / 1e6 / (n_steps * 0.002)}


def measure_scenario_recording(scenario: str = "default", duration: float | None = None) -> dict:
    """Record one in-process run of ``scenario`` and say what it cost: the file's size in MB and
    in MB per simulated second (``mb_per_sim_s``, the figure docs/recording.md gives for the
    default scenario) beside the run's speed (``steps_per_s``, recording included)."""
    from smcspo.orchestrator.recording.recorder import open_sink
    from smcspo.orchestrator.runtime.runs import run_in_process_scenario
    from smcspo.orchestrator.runtime.scenario import load_scenario

    scn = load_scenario(scenario, [f"time.duration={duration!r}"] if duration is not None else [])
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "run.rrd"
        t0 = time.perf_counter()
        result = run_in_process_scenario(scn, "bench-recording", open_sink(scn, str(path), "bench-recording",
                                                                           "in-process"))
        wall = time.perf_counter() - t0
        size = path.stat().st_size
    sim = result.steps * scn.dt
    return {"scenario": scn.name, "steps": result.steps, "sim_time_s": sim, "file_mb": size / 1e6,
            "mb_per_sim_s": size / 1e6 / sim if sim else float("nan"), "wall_s": wall,
            "steps_per_s": result.steps / wall if wall > 0 else float("nan")}
