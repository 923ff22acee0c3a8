"""Replays of recordings: a fresh controller reproduces the recorded torques and lambda_d bit for bit;
PyBullet re-driven open loop with the recorded torques reproduces the recorded trajectory bit for bit.

Both are exact (tolerance 0): the recording stores float64 values unchanged,
the controller is deterministic numpy, and PyBullet in a fresh DIRECT client
is deterministic for the same inputs. A recording made through the runtime
(``smcspo run --in-process --duration 0.2 --record X``) is checked the same way.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from smcspo.fmu.arm_plant import arm_fmu_plant
from smcspo.common.errors import RecordingError, SmcspoError
from smcspo.orchestrator.commands.cli import main
from smcspo.orchestrator.recording import Recorder, read_recording
from smcspo.orchestrator.runtime.records import StepRecord
from smcspo.orchestrator.recording.replay import (controller_config_of, has_display, recorded_scenario,
                                                  replay_controller, replay_plant)

ROOT = Path(__file__).resolve().parents[1]
N_STEPS = 150


def _closed_loop(path: Path, *, n_steps: int = N_STEPS, metadata_controller: bool = True,
                 tamper_tau_at: int | None = None) -> None:
    """Run the default scenario's controller on PyBullet for ``n_steps`` and record it (no runtime)."""
    from smcspo.orchestrator.runtime.scenario import load_scenario

    overrides = [f"time.duration={n_steps * 0.002!r}"]
    scn = load_scenario("default", overrides)
    plant = scn.build_plant()
    ctrl = scn.build_controller()
    traj = scn.build_trajectory()
    meta = {"robot": scn.robot, "plant": scn.plant_kind, "overrides": overrides, "scenario_source": scn.source,
            "protocol_version": 0}
    if metadata_controller:
        meta["controller"] = scn.controller
    try:
        with Recorder(path, scenario_name=scn.name, scenario_text=scn.text, joint_names=scn.joint_names,
                      dt=scn.dt, metadata=meta, flush_every=64, handle_signals=False) as rec:
            sample = plant.reset(np.array(scn.q0), np.array(scn.qd0))
            for k in range(n_steps):
                t = k * scn.dt
                q_ref, qd_ref, qdd_ref = traj.sample(t)
                out = ctrl.step(k, t, sample.q, sample.qd, q_ref, qd_ref, qdd_ref)
                tau = out.tau.copy()
                if tamper_tau_at == k:
                    tau[2] = np.nextafter(tau[2], np.inf)  # one ulp: the check must see it
                rec.log_step(StepRecord(
                    k=k, t=t, q=sample.q, qd=sample.qd, q_ref=np.asarray(q_ref, float),
                    qd_ref=np.asarray(qd_ref, float), qdd_ref=np.asarray(qdd_ref, float), tau_cmd=out.tau_cmd,
                    tau=tau, tau_applied=sample.tau_applied, saturated=np.asarray(out.saturated, bool),
                    xhat1=out.xhat1, xhat2=out.xhat2, xhat3=out.xhat3, psi_hat=out.psi_hat, s_hat=out.s_hat,
                    lambda_d=out.lambda_d, lambda_hat=out.lambda_hat, cost=out.cost, cost_hp=out.cost_hp))
                sample = plant.step(out.tau)
    finally:
        plant.close()


@pytest.fixture(scope="module")
def loop_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("replay") / "loop.rrd"
    _closed_loop(path)
    return path


def test_controller_replay_is_bit_exact(loop_file):
    run = read_recording(loop_file)
    assert run.n_steps == N_STEPS
    res = replay_controller(run)
    assert res.ok, res.to_dict()
    for name, diff in res.max_abs_diff.items():
        assert_array_equal(diff, 0.0, err_msg=name)
    # The CLI agrees and exits 0.
    assert main(["replay", str(loop_file), "--controller", "--check"]) == 0


def test_controller_config_from_metadata_equals_reparsed_scenario(tmp_path, loop_file):
    from_meta = controller_config_of(read_recording(loop_file))
    path = tmp_path / "nometa.rrd"
    _closed_loop(path, n_steps=20, metadata_controller=False)
    run = read_recording(path)
    from_text = controller_config_of(run)
    assert from_meta.to_mapping() == from_text.to_mapping()
    assert recorded_scenario(run).n_steps == 20  # the recorded override time.duration was applied
    assert replay_controller(run).ok


def test_controller_replay_catches_one_ulp(tmp_path, capsys):
    path = tmp_path / "tampered.rrd"
    _closed_loop(path, n_steps=60, tamper_tau_at=37)
    res = replay_controller(read_recording(path))
    assert not res.ok
    assert res.first_mismatch["tau"] == 37
    assert res.first_mismatch["lambda_d"] is None
    assert 0 < res.max_abs_diff["tau"][2] < 1e-12
    assert main(["replay", str(path), "--controller", "--check", "--json"]) == 1
    out = json.loads(capsys.readouterr().out)
    assert out["ok"] is False and out["outputs"]["tau"]["first_mismatch_k"] == 37
    # Within a tolerance it passes.
    assert main(["replay", str(path), "--controller", "--check", "--atol", "1e-9"]) == 0


def test_pybullet_open_loop_replay_reproduces_the_trajectory(loop_file, capsys):
    from smcspo.orchestrator.recording.replay import make_plant

    run = read_recording(loop_file)
    for torque in ("tau", "tau_applied"):
        plant = make_plant("pybullet", "kuka_iiwa", run.dt, run)   # the recorded (geared) arm
        try:
            res = replay_plant(run, plant, plant_name="pybullet", robot="kuka_iiwa", torque=torque)
        finally:
            plant.close()
        assert_array_equal(res.q_replay, run.q, err_msg=torque)
        assert_array_equal(res.qd_replay, run.qd, err_msg=torque)
        assert res.max_abs_q_deg_all == 0.0
    assert main(["replay", str(loop_file), "--plant", "pybullet", "--check", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["ok"] is True and out["steps"] == N_STEPS - 1 and len(out["joints"]) == 7


def test_fmu_open_loop_replay_reports_divergence(loop_file, capsys):
    """The arm FMU on PyBullet's torques: a different model, so a small but non-zero divergence."""
    pytest.importorskip("fmpy")
    try:

        arm_fmu_plant("kuka_iiwa", dt=0.002).close()
    except SmcspoError as exc:
        pytest.skip(f"arm FMU not buildable here: {exc}")
    code = main(["replay", str(loop_file), "--plant", "fmu", "--json", "--check", "--tol-deg", "1e-9"])
    out = json.loads(capsys.readouterr().out)
    assert code == 1 and out["ok"] is False  # not the same physics engine
    worst = out["max_abs_q_deg"]
    assert 0.0 < worst < 5.0, worst  # 0.3 s of the same torques: the models agree to degrees
    assert main(["replay", str(loop_file), "--plant", "fmu", "--check", "--tol-deg", "5"]) == 0


def test_real_run_through_the_runtime(tmp_path):
    """``smcspo run --in-process --duration 0.2 --record X``, then every replay check on X."""
    run_cmd = pytest.importorskip("smcspo.orchestrator.commands.run")
    path = tmp_path / "real.rrd"
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command")
    run_cmd.register(sub)
    args = parser.parse_args(["run", "--in-process", "--duration", "0.2", "--record", str(path), "--json"])
    assert args.handler(args) == 0
    run = read_recording(path)
    assert run.n_steps == 100 and run.status == "completed"
    assert_array_equal(run.k, np.arange(100))
    assert run.metadata["protocol_version"] >= 1
    assert replay_controller(run).ok
    assert subprocess.run(["rerun", "rrd", "verify", str(path)], capture_output=True).returncode == 0


def test_viewer_without_display_is_a_clear_error(loop_file):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    assert not has_display(env)
    proc = subprocess.run([sys.executable, "-P", "-m", "smcspo", "replay", str(loop_file)], env=env,
                          capture_output=True, text=True, check=False)
    assert proc.returncode == 2
    assert "no display" in proc.stderr and "--web" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_check_needs_a_mode(loop_file, capsys):
    assert main(["replay", str(loop_file), "--check"]) == 2
    assert "--check needs" in capsys.readouterr().err


def test_replay_plant_rejects_mismatched_plant(loop_file):
    from smcspo.orchestrator.runtime.fakes import FakePlant

    with pytest.raises(RecordingError, match="joints"):
        replay_plant(read_recording(loop_file), FakePlant(3, 0.002))


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_web_viewer_binds_loopback_prints_its_url_and_stops_with_us(loop_file):
    import re
    import signal
    import socket
    import time

    port = _free_port()
    proc = subprocess.Popen([sys.executable, "-P", "-m", "smcspo", "replay", str(loop_file), "--web",
                             "--web-port", str(port)], stderr=subprocess.PIPE, stdout=subprocess.DEVNULL,
                            text=True, start_new_session=True)
    try:
        line = proc.stderr.readline()
        assert re.search(rf"open http://localhost:{port}\b.*listening on 127\.0\.0\.1", line), line
        deadline = time.monotonic() + 30
        while True:                                 # the viewer's HTTP server comes up on loopback
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                assert time.monotonic() < deadline, "web viewer did not listen"
                time.sleep(0.2)
        listeners = subprocess.run(["ss", "-ltnH", f"sport = :{port}"], capture_output=True, text=True).stdout
        assert listeners.strip() and all("127.0.0.1:" in ln for ln in listeners.splitlines())
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=20)
        deadline = time.monotonic() + 10
        while subprocess.run(["ss", "-ltnH", f"sport = :{port}"], capture_output=True, text=True).stdout.strip():
            assert time.monotonic() < deadline, "the viewer outlived smcspo replay"
            time.sleep(0.2)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        # a viewer left behind (the failure this test is about) is killed here too
        left = subprocess.run(["ss", "-ltnpH", f"sport = :{port}"], capture_output=True, text=True).stdout
        for pid in set(re.findall(r"pid=(\d+)", left)):
            try:
                os.kill(int(pid), signal.SIGKILL)
            except OSError:
                pass
