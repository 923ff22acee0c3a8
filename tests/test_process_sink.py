"""The recorder in its own process (real-time runs): the same file as in-process, errors named
before the run, and a complete file when the orchestrator's process dies without closing it."""

from __future__ import annotations

import functools
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from smcspo.common.errors import RecordingError
from smcspo.orchestrator.bench.recording import synthetic_records
from smcspo.orchestrator.recording import read_recording
from smcspo.orchestrator.recording.process_sink import ProcessSink
from smcspo.orchestrator.recording.recorder import build_recorder

ROOT = Path(__file__).resolve().parents[1]
JOINTS = ("j_a", "j_b", "j_c")
KW = dict(scenario_name="unit", scenario_text="[controller]\nlambda_d_ini = 20.0\n", joint_names=JOINTS,
          dt=0.002, metadata={"plant": "pybullet"}, exclusive=True)


def _same_steps(a, b):
    import numpy as np
    assert a.n_steps == b.n_steps
    for name in ("q", "qd", "tau", "q_ref", "lambda_d"):
        np.testing.assert_array_equal(a.signals[name], b.signals[name], err_msg=name)
    np.testing.assert_array_equal(a.k, b.k)


def test_a_process_sink_writes_what_the_recorder_in_this_process_writes(tmp_path):
    from smcspo.orchestrator.runtime.orchestrator import BackgroundSink
    from smcspo.orchestrator.runtime.records import StepBlock  # noqa: F401 - blocks and single records both go through

    records = synthetic_records(600, len(JOINTS), seed=3)
    here, there = tmp_path / "here.rrd", tmp_path / "there.rrd"
    bg = BackgroundSink(build_recorder(here, KW, handle_signals=False))
    ps = ProcessSink(functools.partial(build_recorder, there, KW), there)
    for r in records:
        bg.log_step(r)
        ps.log_step(r)
    bg.close("completed")
    ps.close("completed")
    a, b = read_recording(here), read_recording(there)
    assert b.status == "completed" and b.has_footer
    _same_steps(a, b)


def test_a_bad_recording_path_is_an_error_before_the_run(tmp_path):
    path = tmp_path / "exists.rrd"
    path.write_bytes(b"")
    with pytest.raises(RecordingError, match="already exists"):
        ProcessSink(functools.partial(build_recorder, path, KW), path)


CHILD = textwrap.dedent("""
    import functools, os, sys
    from smcspo.orchestrator.bench.recording import synthetic_records
    from smcspo.orchestrator.recording.process_sink import ProcessSink
    from smcspo.orchestrator.recording.recorder import build_recorder
    kw = dict(scenario_name="unit", scenario_text="", joint_names=("j_a", "j_b", "j_c"), dt=0.002,
              metadata={}, exclusive=True)
    ps = ProcessSink(functools.partial(build_recorder, sys.argv[1], kw), sys.argv[1])
    for r in synthetic_records(333, 3, seed=5):
        ps.log_step(r)
    os._exit(9)  # the orchestrator's process dies: no close()
""")


def test_the_file_is_closed_with_every_step_when_the_orchestrator_process_dies(tmp_path):
    path = tmp_path / "orphan.rrd"
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run([sys.executable, "-c", CHILD, str(path)], env=env, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 9, proc.stderr[-2000:]
    import time
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:  # the orphaned recorder finishes on its own
        try:
            run = read_recording(path)
            if run.has_footer:
                break
        except RecordingError:
            pass
        time.sleep(0.2)
    assert run.has_footer and run.n_steps == 333
    assert run.status.startswith("error: the orchestrator's process ended")
