"""The Python API (docs/api.md): every example on that page and in examples/ runs; smcspo.run gives
the CLI's trajectory; a Run read from its file is the Run that was returned; bad input raises the
CLI's message."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import smcspo

ROOT = Path(__file__).resolve().parents[1]
SMCSPO = [sys.executable, "-P", "-m", "smcspo"]


def test_every_example_of_docs_api_runs_in_order(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "docs" / "api.md").read_text(), re.S)
    assert len(blocks) >= 6
    ns: dict = {}
    for i, block in enumerate(blocks):
        exec(compile(block, f"docs/api.md block {i + 1}", "exec"), ns)  # noqa: S102 - our own docs
    assert ns["again"].trajectory_sha256 == ns["recorded"].trajectory_sha256


def test_run_gives_the_cli_trajectory_and_500_steps_of_every_signal(tmp_path):
    run = smcspo.run("default", set={"time.duration": 1.0})
    p = subprocess.run([*SMCSPO, "run", "default", "--duration", "1.0", "--json", "--no-record"],
                       capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    cli = json.loads(p.stdout)
    assert run.trajectory_sha256 == cli["trajectory_sha256"]
    assert run.summary["steps"] == cli["steps"] == 500
    n = len(run.joint_names)
    for name in ("q", "q_ref", "e", "qd", "tau", "tau_cmd", "lambda_d", "lambda_hat", "cost", "psi_hat",
                 "s_hat", "xhat1", "xhat2", "xhat3", "saturated"):
        assert run[name].shape == (500, n), name
        assert name in run.units or name == "e"
    assert run.t.shape == run.k.shape == (500,)
    np.testing.assert_array_equal(run.e, run.q - run.q_ref)
    assert run.recording is None                      # recorded to a temporary file, deleted
    df = run.to_pandas()
    assert df.shape[0] == 500 and "tau.lbr_iiwa_joint_2 [N m]" in df.columns


def test_distributed_and_in_process_runs_give_the_same_run_and_the_file_reads_back(tmp_path):
    a = smcspo.run("default", set={"time.duration": 0.4}, mode="distributed", record=tmp_path / "d.rrd")
    b = smcspo.run("default", set={"time.duration": 0.4})
    assert a.summary["mode"] == "distributed" and a.ok
    assert a.trajectory_sha256 == b.trajectory_sha256
    again = smcspo.read_recording(tmp_path / "d.rrd")
    assert again.trajectory_sha256 == a.trajectory_sha256 and again.summary["status"] == "completed"
    for name in a.signals:
        np.testing.assert_array_equal(again[name], a[name])
    assert [j["name"] for j in again.summary["joints"]] == list(a.joint_names)


@pytest.mark.parametrize("call, expect", [
    (lambda: smcspo.run("default", set={"time.durationx": 1.0}), "did you mean 'time.duration'"),
    (lambda: smcspo.run("no-such-scenario"), "no-such-scenario"),
    (lambda: smcspo.run("default", mode="threads"), "mode 'threads'"),
    (lambda: smcspo.run("default", set=["time.duration=1"]), "set= takes a dict"),
    (lambda: smcspo.run("default", plant="mujocco"), "plant.kind"),
    (lambda: smcspo.read_recording("/nonexistent/x.rrd"), "does not exist"),
])
def test_bad_input_raises_the_projects_exception_with_the_cli_message(call, expect):
    with pytest.raises(smcspo.SmcspoError, match=re.escape(expect)):
        call()


@pytest.mark.slow
@pytest.mark.parametrize("script, args, expect", [
    ("run_and_plot.py", ["--duration", "1.5", "--out", "run.png"], "wrote run.png"),
    ("two_plants.py", ["--duration", "0.6"], "lbr_iiwa_joint_7"),
    ("small_sweep.py", ["--duration", "1.5", "--out", "sweep"], "completed"),
])
def test_each_example_script_runs(tmp_path, script, args, expect):
    p = subprocess.run([sys.executable, str(ROOT / "examples" / script), *args], capture_output=True,
                       text=True, timeout=600, cwd=tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    assert expect in p.stdout, p.stdout
    if script == "run_and_plot.py":
        assert (tmp_path / "run.png").stat().st_size > 10_000
