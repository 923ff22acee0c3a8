"""`smcspo run` / `orchestrate` / `plant` / `controller` as processes: summaries, determinism, faults.

Every subprocess is started with a timeout and killed at the end of its test.
Zenoh talks over loopback TCP only (the default configuration).
"""

import json
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from smcspo.common.errors import ScenarioError
from smcspo.orchestrator.commands.cli import main
from smcspo.orchestrator.runtime.scenario import load_scenario

SMCSPO = [sys.executable, "-P", "-m", "smcspo"]
SUMMARY_KEYS = {"steps", "sim_time_s", "wall_time_s", "steps_per_s", "recording", "trajectory_sha256", "joints"}
JOINT_KEYS = {"name", "rmse_deg", "max_abs_err_deg", "mean_abs_err_deg", "lambda_d_final"}


class Procs:
    """Subprocesses of one test, each in a process group of its own (with the participants it
    starts); every group is killed at teardown (conftest.spawn)."""

    def __init__(self, spawn):
        self.spawn = spawn
        self.procs = []

    def start(self, args, **kw):
        p = self.spawn(SMCSPO + args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)
        self.procs.append(p)
        return p


@pytest.fixture
def procs(spawn):
    return Procs(spawn)


def run_json(procs, args, timeout=120):
    p = procs.start(["run", *args, "--json"])
    out, err = p.communicate(timeout=timeout)
    assert p.returncode == 0, err[-3000:]
    return json.loads(out)


def test_default_scenario_distributed_equals_in_process_bit_for_bit(procs):
    args = ["default", "--duration", "0.4", "--no-record"]
    dist = run_json(procs, args)
    inproc = run_json(procs, args + ["--in-process"])
    for s in (dist, inproc):
        assert SUMMARY_KEYS <= set(s)
        assert s["steps"] == 200 and s["sim_time_s"] == pytest.approx(0.4, rel=1e-12)
        assert s["recording"] is None
        assert len(s["joints"]) == 7 and all(JOINT_KEYS <= set(j) for j in s["joints"])
        assert [j["name"] for j in s["joints"]] == [f"lbr_iiwa_joint_{i}" for i in range(1, 8)]
        assert s["rejected_messages"] == 0
    assert dist["mode"] == "distributed" and inproc["mode"] == "in-process"
    assert dist["participant_exit"] == {"plant": 0, "controller": 0}
    assert dist["trajectory_sha256"] == inproc["trajectory_sha256"]
    for a, b in zip(dist["joints"], inproc["joints"]):
        assert a == b


def test_in_process_runs_are_deterministic_and_hash_the_measured_q():
    from smcspo.orchestrator.runtime.runs import run_in_process_scenario
    from smcspo.orchestrator.runtime.orchestrator import ListSink

    scn = load_scenario("default", ["time.duration=0.2"])
    sinks = [ListSink(), ListSink()]
    res = [run_in_process_scenario(scn, f"det-{i}", sinks[i]) for i in range(2)]
    assert res[0].ok and res[1].ok
    assert res[0].trajectory_sha256() == res[1].trajectory_sha256()
    q = np.array([r.q for r in sinks[0].records])
    assert_array_equal(q, res[0].q)
    import hashlib
    assert res[0].trajectory_sha256() == hashlib.sha256(q.astype("<f8").tobytes()).hexdigest()


def _wait_for_grant(ep, run_id, step, procs_alive, timeout=60.0):
    """Listen to the run (a passive Zenoh peer on the orchestrator's endpoint) until GRANT ``step``:
    on a loaded machine the participants may take many seconds to start, so a fixed sleep is no
    proof that the run is under way."""
    from smcspo.orchestrator.runtime.protocol import Codec, Keys, MessageKind, Role
    from smcspo.orchestrator.runtime.zenoh_transport import ZenohSettings, ZenohTransport

    keys, codec = Keys(run_id), Codec(run_id, load_scenario("fake").n_joints, Role.NONE)
    tr = ZenohTransport(ZenohSettings(connect=(ep,)))
    try:
        tr.subscribe(keys.grant)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            assert all(p.poll() is None for p in procs_alive), "a process of the run exited early"
            ev = tr.recv(0.5)
            if ev is not None and getattr(ev, "key", None) == keys.grant and ev.payload[6] == MessageKind.GRANT:
                if codec.decode(ev.payload, MessageKind.GRANT).step >= step:
                    return
        raise AssertionError(f"run {run_id} did not reach step {step} within {timeout} s")
    finally:
        tr.close()


def _start_trio(procs, run_id, extra_orch=(), duration="600"):
    from smcspo.orchestrator.runtime.zenoh_transport import free_tcp_port

    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    common = ["fake", "--duration", duration, "--run-id", run_id]
    orch = procs.start(["orchestrate", *common, "--listen", ep, "--json", "--set", "runtime.realtime=true",
                        *extra_orch])
    plant = procs.start(["plant", *common, "--connect", ep, "--set", "runtime.realtime=true"])
    ctrl = procs.start(["controller", *common, "--connect", ep, "--set", "runtime.realtime=true"])
    return orch, plant, ctrl, ep


def test_killed_controller_ends_the_run_naming_it_and_keeps_the_recording(procs, tmp_path):
    rec = tmp_path / "killed.rrd"
    orch, plant, ctrl, ep = _start_trio(procs, "kill-test", ("--record", str(rec)))
    # realtime fake run: 500 steps/s; once it is under way (step 300 granted), kill the controller
    _wait_for_grant(ep, "kill-test", 300, (orch, plant, ctrl))
    ctrl.send_signal(signal.SIGKILL)
    out, err = orch.communicate(timeout=60)
    assert orch.returncode == 1, err
    summary = json.loads(out)
    m = re.search(r"controller died at step (\d+)", summary["error"])
    assert m, summary["error"]
    assert summary["steps"] == int(m.group(1)) > 0
    assert summary["status"].startswith("aborted")
    assert "controller died at step" in err
    plant.communicate(timeout=30)
    assert plant.returncode == 3  # aborted by the orchestrator, shut down cleanly
    from smcspo.orchestrator.recording import read_recording
    run = read_recording(rec)
    assert run.n_steps == summary["steps"]
    assert_array_equal(run.k, np.arange(summary["steps"]))
    assert run.status is not None and run.status.startswith("aborted")


def test_two_runs_at_once_do_not_interfere(procs):
    args = ["fake", "--duration", "1", "--no-record", "--json"]
    ps = [procs.start(["run", *args]) for _ in range(2)]
    outs = []
    for p in ps:
        out, err = p.communicate(timeout=120)
        assert p.returncode == 0, err
        outs.append(json.loads(out))
    assert outs[0]["run_id"] != outs[1]["run_id"]
    assert outs[0]["trajectory_sha256"] == outs[1]["trajectory_sha256"]
    assert outs[0]["steps"] == outs[1]["steps"] == 500
    assert outs[0]["rejected_messages"] == outs[1]["rejected_messages"] == 0


def test_join_prints_the_participant_commands_and_waits_for_them(procs):
    p = procs.start(["run", "fake", "--duration", "0.5", "--join", "--json", "--no-record"])
    lines = {}
    deadline = time.monotonic() + 60
    while len(lines) < 2 and time.monotonic() < deadline:
        line = p.stderr.readline()
        m = re.match(r"\s+(plant|controller): (.*)$", line)
        if m:
            lines[m.group(1)] = m.group(2)
    assert set(lines) == {"plant", "controller"}
    import shlex
    # both name the orchestrator's session, so they obey no other session's START, GRANT or END
    ids = {role: shlex.split(cmd)[shlex.split(cmd).index("--orchestrator-id") + 1] for role, cmd in lines.items()
           if "--orchestrator-id" in shlex.split(cmd)}
    assert set(ids) == {"plant", "controller"} and len(set(ids.values())) == 1, lines
    assert re.fullmatch(r"[0-9a-f]{1,32}", ids["plant"]), ids
    for role, cmd in lines.items():
        argv = shlex.split(cmd)
        # portable: the installed command, the scenario by name, no path of this machine
        assert argv[:3] == ["smcspo", role, "fake"] and "--run-id" in argv and "--connect" in argv
        assert os.getcwd() not in cmd and sys.executable not in cmd and "/" not in argv[2]
        procs.procs.append(procs.spawn(SMCSPO + argv[1:], stdout=subprocess.DEVNULL,
                                       stderr=subprocess.DEVNULL))
    out, err = p.communicate(timeout=60)
    assert p.returncode == 0, err
    s = json.loads(out)
    assert s["steps"] == 250 and s["mode"] == "join"


def test_join_with_another_scenario_names_the_key_that_differs(procs):
    """Over Zenoh: a controller started with another lambda_d_ini is refused, and the reason says so."""
    p = procs.start(["run", "fake", "--duration", "0.5", "--join", "--json", "--no-record"])
    lines = {}
    deadline = time.monotonic() + 60
    while len(lines) < 2 and time.monotonic() < deadline:
        m = re.match(r"\s+(plant|controller): (.*)$", p.stderr.readline())
        if m:
            lines[m.group(1)] = m.group(2)
    import shlex
    for role, cmd in lines.items():
        extra = ["--set", "controller.lambda_d_ini=31.5"] if role == "controller" else []
        procs.procs.append(procs.spawn(SMCSPO + shlex.split(cmd)[1:] + extra, stdout=subprocess.DEVNULL,
                                       stderr=subprocess.DEVNULL))
    out, err = p.communicate(timeout=60)
    assert p.returncode != 0
    assert "runs another scenario" in out + err
    assert "controller.lambda_d_ini: participant 31.5, orchestrator" in out + err, (out + err)[-2000:]


def test_launcher_template_and_realtime_report(procs):
    s = run_json(procs, ["fake", "--duration", "0.4", "--no-record", "--realtime",
                         "--set", 'launcher.template="env SMCSPO_TEST_HOST={host} {command}"',
                         "--set", 'launcher.hosts.plant="p"', "--set", 'launcher.hosts.controller="c"'])
    assert s["steps"] == 200 and s["participant_exit"] == {"plant": 0, "controller": 0}
    tm = s["timing"]
    assert set(tm) == {"step_time_s", "grant_jitter_s", "deadline_misses", "deadline_miss_steps",
                       "deadline_miss_overrun_s", "step_time_clock", "report_time_s", "reported_after_slot"}
    assert tm["step_time_clock"] == "plant (slot to COMMAND)"  # the plant keeps the slots
    assert len(tm["deadline_miss_steps"]) == min(tm["deadline_misses"], 20)
    assert set(tm["step_time_s"]) == {"p50", "p99", "max"}
    # paced to the wall clock: 200 steps of 2 ms cannot take less than 0.398 s (199 slots)
    assert s["wall_time_s"] >= 199 * 0.002


@pytest.mark.parametrize("where", [[], ["--in-process"]])
def test_a_realtime_run_records_every_step_through_the_recorder_process(procs, tmp_path, where):
    # in real time the recorder runs in a child process (it would hold the GIL against the pacing loop)
    from smcspo.orchestrator.recording import read_recording

    path = tmp_path / "rt.rrd"
    s = run_json(procs, ["fake", "--duration", "0.4", "--realtime", "--record", str(path), *where])
    assert s["steps"] == 200 and s["recording"] == str(path)
    run = read_recording(path)
    assert run.status == "completed" and run.has_footer and run.n_steps == 200
    assert list(run.k) == list(range(200))


def test_recording_is_wired_and_complete(procs, tmp_path):
    rec = tmp_path / "run.rrd"
    s = run_json(procs, ["default", "--duration", "0.2", "--record", str(rec)])
    assert s["recording"] == str(rec)
    from smcspo.orchestrator.recording import read_recording
    run = read_recording(rec)
    assert run.n_steps == s["steps"] == 100
    assert run.status == "completed"


# --------------------------------------------------------------------------- bad input


def test_unknown_key_is_rejected_with_file_key_and_suggestion(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text('[time]\ndt = 0.002\ndurtion = 1.0\n')
    with pytest.raises(ScenarioError, match=r"bad\.toml.*unknown key 'time\.durtion'.*did you mean 'time\.duration'"):
        load_scenario(str(f))


@pytest.mark.parametrize("overrides, match", [
    (["time.dt=-1"], r"time\.dt: must be > 0"),
    (['plant.kind="bullet"'], r"plant\.kind: must be one of .*did you mean 'pybullet'"),
    (['robot.name="ur5"'], r"robot\.name: must be one of"),
    (["initial.q0=[1, 2]"], r"initial\.q0: must be 7 finite numbers"),
    (["controller.eps_o=-0.1"], r"\[controller\]: eps_o must be finite and > 0"),
    (["runtime.actuation_delay_steps=2"], r"runtime\.actuation_delay_steps: must be 0 or 1"),
    (["nodot=1"], r"must look like table\.key=value"),
    (['launcher.template="ssh {host}"'], r"launcher\.template: must be a string containing \{command\}"),
    (['controller.implementation="cpp"'], r'^--set controller\.implementation="cpp": controller\.implementation: '
                                          r"must be one of \['python', 'fmu'\]"),
    (["runtime.report_every=17"], r"runtime\.report_every: must be an integer in 1\.\.grant_window \(16\)"),
    (["runtime.report_every=0"], r"runtime\.report_every: must be an integer"),
    (['runtime.pin_cpus="first"'], r'runtime\.pin_cpus: must be "auto", "off" or \[plant_cpu, controller_cpu\]'),
    (["runtime.pin_cpus=[0]"], r"runtime\.pin_cpus: must be"),
    (["runtime.pin_cpus=[0, -1]"], r"runtime\.pin_cpus: must be"),
])
def test_bad_overrides_are_rejected_before_anything_starts(overrides, match):
    with pytest.raises(ScenarioError, match=match):
        load_scenario("default", overrides)


@pytest.mark.parametrize("overrides, match", [
    (["plant.pybullet.link_damping=nan"], r"plant\.pybullet\.link_damping: must be a finite number >= 0, got nan"),
    (["plant.pybullet.link_damping=-0.1"], r"plant\.pybullet\.link_damping: must be a finite number >= 0"),
    (["plant.pybullet.joint_damping=nan"], r"plant\.pybullet\.joint_damping: must be a finite number >= 0 or 7"),
    (['plant.pybullet.joint_damping="x"'], r'plant\.pybullet\.joint_damping: must be "none", "urdf", a finite'),
    (["plant.pybullet.joint_damping=[1, 2]"], r"plant\.pybullet\.joint_damping: must be a finite number >= 0 or 7"),
    (["plant.pybullet.num_substeps=1.5"], r"plant\.pybullet\.num_substeps: must be an integer >= 0"),
    (["plant.armature=nan"], r"plant\.armature: must be a finite number >= 0 or 7 of them"),
    (["plant.armature=-5"], r"plant\.armature: must be a finite number >= 0 or 7 of them"),
    # `rigid`: the default gives [plant] viscous, which [plant.fmu] may not repeat
    (["@rigid", "plant.fmu.viscous=nan"], r"plant\.fmu\.viscous: must be a finite number >= 0"),
    (["plant.fmu.coulomb=inf"], r"plant\.fmu\.coulomb: must be a finite number >= 0"),
    (["plant.fmu.n_substeps=0"], r"plant\.fmu\.n_substeps: must be an integer >= 1"),
    (["launcher.hosts.plant=5"], r"launcher\.hosts\.plant: must be a host name"),
    # values the plant used to refuse only once it was built (exit 1, named options.payload_mass)
    (["plant.payload_mass=-1"], r"^smcspo run: error: --set plant\.payload_mass=-1: plant\.payload_mass: must be a "
                                r"finite number >= 0 \(kg\), got -1$"),
    (["plant.payload_t_attach=nan"], r"--set plant\.payload_t_attach=nan: plant\.payload_t_attach: must be a finite"),
    (["plant.payload_offset=[0, 1]"], r"plant\.payload_offset: must be 3 finite numbers"),
    (['plant.enforce_limits="yes"'], r"plant\.enforce_limits: must be true or false, got 'yes'"),
    # a [plant] key is named as [plant] (it used to be named plant.fmu.viscous)
    (["plant.viscous=inf"], r"--set plant\.viscous=inf: plant\.viscous: must be a finite number >= 0 or 7"),
    (["plant.coulomb=-1"], r"plant\.coulomb: must be a finite number >= 0"),
    (["plant.fmu.viscous=1"], r"--set plant\.fmu\.viscous=1: plant\.fmu\.viscous: is also given in \[plant\]"),
    (["imperfections.encoder_counts_per_rev=0"], r"imperfections\.encoder_counts_per_rev: must be whole numbers >= 1"),
    (["imperfections.encoder_counts_per_rev=100.5"], r"encoder_counts_per_rev: must be whole numbers >= 1"),
    (["time.durtion=1"], r"^smcspo run: error: --set time\.durtion=1: unknown key 'time\.durtion'"),
    # what the plant refused at reset or once built (exit 1 or a recording left), now before anything
    (["initial.q0_deg=[500, 0, 0, 0, 0, 0, 0]"], r"initial\.q0_deg: joints \['lbr_iiwa_joint_1'\] start outside "
                                                r"their position limits"),
    (['security.dir="/nonexistent-smcspo"'], r"security\.dir: /nonexistent-smcspo is missing \(not a directory\): "
                                             r"make it with "
                                             r"`smcspo secure init DIR`"),
    (['recording.path=""'], r"recording\.path: must be a file path string, got ''"),
    (["plant.pybullet.link_damping=0.1"], r"plant\.pybullet\.link_damping: must be 0 when plant\.armature is set"),
    (["plant.pybullet.joint_damping=1e6"], r"--set plant\.pybullet\.joint_damping=1e6: plant\.pybullet\.joint_damping: "
                                           r"options\.joint_damping is unstable"),
    (['plant.kind="fmu"', "plant.fmu.path=ZIP"], r"plant\.fmu\.path: .* is not an FMU: the archive has no "
                                                  r"modelDescription\.xml"),
    (['plant.kind="fmu"', "plant.fmu.path=TEXT"], r"plant\.fmu\.path: .* is not an FMU: not a zip archive"),
])
@pytest.mark.parametrize("mode", ["in-process", "distributed"])
def test_every_scenario_value_is_checked_before_anything_starts(tmp_path, capsys, overrides, match, mode):
    """NaN, inf, negative, a wrong type, a file that is not an FMU: one line naming the key and the
    rule, exit code 2, no recording written, no process started, with --in-process or not."""
    import zipfile

    with zipfile.ZipFile(tmp_path / "not-an-fmu.fmu", "w") as z:
        z.writestr("readme.txt", "a zip, but no modelDescription.xml")
    (tmp_path / "text.fmu").write_text("not a zip")
    subst = {"ZIP": f'"{tmp_path / "not-an-fmu.fmu"}"', "TEXT": f'"{tmp_path / "text.fmu"}"'}
    scenario = [overrides[0][1:]] if overrides[0].startswith("@") else []
    overrides = overrides[len(scenario):]
    args = (["run", *scenario, "--record", str(tmp_path / "run.rrd")]
            + (["--in-process"] if mode == "in-process" else []))
    for o in overrides:
        key, _, value = o.partition("=")
        args += ["--set", f"{key}={subst.get(value, value)}"]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err
    assert re.search(match, err), err
    assert not (tmp_path / "run.rrd").exists()


def test_cli_reports_bad_input_without_traceback(capsys):
    assert main(["run", "no-such-scenario", "--in-process"]) == 2
    err = capsys.readouterr().err
    assert "no such file and no shipped scenario" in err and "Traceback" not in err
    assert main(["run", "--duration", "-3", "--in-process"]) == 2
    assert "error: --duration -3.0: time.duration: must be > 0" in capsys.readouterr().err  # the flag, not the file
    assert main(["plant", "--run-id", "bad/id"]) == 2
    assert "run id" in capsys.readouterr().err
    assert main(["run", "fake", "--connect", "localhost:7447"]) == 2
    assert "proto/address" in capsys.readouterr().err


def _strict(text):
    """json.loads that refuses NaN and Infinity, as strict JSON parsers do."""
    def refuse(name):
        raise ValueError(f"not strict JSON: {name}")
    return json.loads(text, parse_constant=refuse)


def test_participant_that_cannot_start_fails_the_run_at_once(procs, tmp_path, capsys):
    """The failed start prints strict JSON (no NaN, no hash of nothing), and its recording of 0 steps
    reads back: `smcspo report` says how the run ended, exit 0."""
    rec = tmp_path / "failed.rrd"
    p = procs.start(["run", "fake", "--json", "--record", str(rec), "--set", 'launcher.template="false {command}"'])
    out, err = p.communicate(timeout=60)
    assert p.returncode == 1
    s = _strict(out)
    assert s["steps"] == 0 and "process exited with code 1" in s["error"]
    assert s["trajectory_sha256"] is None and s["joints"] == [] and s["steps_per_s"] is None
    assert main(["report", str(rec)]) == 0
    text = capsys.readouterr().out
    assert "0 steps (the run ended before its first step), status aborted: " in text
    assert "process exited with code 1" in text


def test_a_failed_start_prints_the_error_what_was_done_and_the_recording(procs, tmp_path):
    rec = tmp_path / "failed.rrd"
    p = procs.start(["run", "fake", "--record", str(rec), "--set", 'launcher.template="false {command}"'])
    out, err = p.communicate(timeout=60)
    assert p.returncode == 1
    assert "nan" not in out and "e3b0c442" not in out and "trajectory_sha256" not in out, out
    assert out.splitlines()[0].startswith("run failed after 0 of 500 steps (0.000 s simulated"), out
    assert f"recording: {rec} (its 0 steps and how the run ended: smcspo report {rec})" in out
    assert "smcspo: run failed: run fake-" in err and "could not start" in err


# The C controller FMU runs the same discrete-time update (docs/conventions.md) as the Python
# controller; the two agree to ~1e-12 relative per step (tests/test_controller_fmu*.py). Through the
# closed loop such a difference could grow, so the bound asserted on q is 1e-9 rad over 0.2 s (100
# steps) -- far below any physical effect, far above rounding. Observed on this machine: the
# trajectories are bit-identical (same trajectory_sha256, also over the full 6 s default scenario).
FMU_Q_ATOL = 1e-9  # rad


def test_fmu_controller_in_process_gives_the_python_trajectory(procs):
    from smcspo.orchestrator.runtime.runs import run_in_process_scenario
    from smcspo.orchestrator.runtime.orchestrator import ListSink

    fmu = run_json(procs, ["--in-process", "--controller", "fmu", "--duration", "0.2", "--no-record"])
    assert fmu["status"] == "completed" and fmu["steps"] == 100 and fmu["rejected_messages"] == 0
    res = {}
    for impl in ("python", "fmu"):
        scn = load_scenario("default", ["time.duration=0.2", f'controller.implementation="{impl}"'])
        sink = ListSink()
        res[impl] = (run_in_process_scenario(scn, f"fmu-vs-py-{impl}", sink), sink)
        assert res[impl][0].ok, res[impl][0].error
    (py, py_sink), (fm, fm_sink) = res["python"], res["fmu"]
    np.testing.assert_allclose(fm.q, py.q, rtol=0, atol=FMU_Q_ATOL)
    np.testing.assert_allclose([r.tau for r in fm_sink.records], [r.tau for r in py_sink.records],
                               rtol=1e-7, atol=1e-7)  # N m: tau = dq-scaled gains x 1e-9 rad, generously
    np.testing.assert_allclose(fm.lambda_d, py.lambda_d, rtol=1e-9)
    assert fm.trajectory_sha256() == fmu["trajectory_sha256"]  # the CLI run is the same run
    for a, b in zip(fmu["joints"], py.joint_metrics()):
        assert a["name"] == b["name"]
        np.testing.assert_allclose(a["lambda_d_final"], b["lambda_d_final"], rtol=1e-9)


def test_fmu_controller_distributed_run(procs):
    dist = run_json(procs, ["--controller", "fmu", "--duration", "0.2", "--no-record"])
    assert dist["status"] == "completed" and dist["mode"] == "distributed" and dist["steps"] == 100
    assert dist["participant_exit"] == {"plant": 0, "controller": 0} and dist["rejected_messages"] == 0
    from smcspo.orchestrator.runtime.runs import run_in_process_scenario
    scn = load_scenario("default", ["time.duration=0.2"])
    py = run_in_process_scenario(scn, "fmu-dist-ref")
    for a, b in zip(dist["joints"], py.joint_metrics()):
        # rmse of e = q - q_ref: |e| ~ 1e-4..1e-2 rad, q agrees to FMU_Q_ATOL -> relative 1e-5 at worst
        np.testing.assert_allclose(a["rmse_deg"], b["rmse_deg"], rtol=1e-5, err_msg=a["name"])
        np.testing.assert_allclose(a["lambda_d_final"], b["lambda_d_final"], rtol=1e-9)


def test_orchestrator_yields_the_cpu_to_its_participants():
    """Every thread of the orchestrator process (also ones started later) runs at a lower priority;
    a participant started before keeps its own."""
    code = r"""
import os, subprocess, sys, threading, time
child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(5)"])
ev = threading.Event()
t = threading.Thread(target=ev.wait, daemon=True); t.start()
from smcspo.orchestrator.commands.run import _yield_cpu_to_participants
_yield_cpu_to_participants()
later = threading.Thread(target=ev.wait, daemon=True); later.start()
time.sleep(0.1)
prios = [os.getpriority(os.PRIO_PROCESS, int(tid)) for tid in os.listdir("/proc/self/task")]
print(min(prios), len(prios), os.getpriority(os.PRIO_PROCESS, child.pid))
ev.set(); child.kill(); child.wait()
"""
    base = os.getpriority(os.PRIO_PROCESS, 0)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    lowest, n_threads, child_prio = map(int, out.stdout.split())
    assert n_threads >= 3
    assert lowest == min(19, base + 10)
    assert child_prio == base


def test_cpu_pinning_of_local_participants():
    """runtime.pin_cpus: "auto" lets the plant and the controller claim a CPU each, "off" pins nobody,
    a pair gives those CPUs (checked against what is available), never to a remote participant."""
    from smcspo.orchestrator.runtime.cpus import bench_cpus, participant_cpus

    cpus = sorted(os.sched_getaffinity(0))
    auto = participant_cpus(load_scenario("fake"))
    assert auto == ({"plant": "auto", "controller": "auto"} if len(cpus) >= 2 else {})
    if len(cpus) >= 2:
        assert bench_cpus(load_scenario("fake")) == {"plant": cpus[0], "controller": cpus[1]}
    assert participant_cpus(load_scenario("fake"), realtime=True) == {}  # the tail: see participant_cpus
    assert participant_cpus(load_scenario("fake", ['runtime.pin_cpus="off"'])) == {}
    pair = [cpus[-1], cpus[0]]
    for realtime in (False, True):  # an explicit pair is honoured either way
        assert participant_cpus(load_scenario("fake", [f"runtime.pin_cpus={pair}"]), realtime) == {
            "plant": cpus[-1], "controller": cpus[0]}
    remote = ['launcher.template="ssh {host} {command}"', 'launcher.hosts.plant="a"']
    assert "plant" not in participant_cpus(load_scenario("fake", remote))
    with pytest.raises(ScenarioError, match=r"runtime\.pin_cpus: CPU\(s\) \[4096\] not available here"):
        participant_cpus(load_scenario("fake", ["runtime.pin_cpus=[4096, 0]"]))


def test_participant_cpus_flag(capsys):
    """--cpus LIST pins a participant before Zenoh starts; a bad list or an absent CPU is a clear error."""
    from smcspo.common.errors import ParticipantError
    from smcspo.orchestrator.runtime.cpus import apply_cpu_affinity, cpu_list

    assert cpu_list("0") == (0,) and cpu_list("3,1") == (1, 3) and cpu_list("2-4,0") == (0, 2, 3, 4)
    assert cpu_list("auto") == "auto"
    with pytest.raises(SystemExit):
        main(["plant", "fake", "--run-id", "x", "--cpus", "one"])
    assert "not a CPU list" in capsys.readouterr().err
    with pytest.raises(ParticipantError, match=r"plant: --cpus 4096: CPU\(s\) 4096 not available"):
        apply_cpu_affinity((4096,), "plant")
    before = os.sched_getaffinity(0)
    code = ("import os; from orchestrator.runtime.cpus import apply_cpu_affinity; "
            f"apply_cpu_affinity(({min(before)},), 'plant'); print(sorted(os.sched_getaffinity(0)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == f"[{min(before)}]"
    assert os.sched_getaffinity(0) == before


_CLAIMER = """
import os, sys
from pathlib import Path
from smcspo.orchestrator.runtime.cpus import claim_cpu
c = claim_cpu(Path(sys.argv[1]))
print(c, sorted(os.sched_getaffinity(0)), flush=True)
sys.stdin.read()  # hold the claim until the test closes our stdin
"""


def test_auto_claims_give_each_process_its_own_cpu_and_end_with_it(tmp_path, spawn):
    """claim_cpu: distinct CPUs while they last, then unpinned; a claim ends with its process."""
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < 2:
        pytest.skip("needs 2 CPUs")

    def start():
        p = spawn([sys.executable, "-c", _CLAIMER, str(tmp_path)], stdin=subprocess.PIPE,
                  stdout=subprocess.PIPE, text=True)
        got, affinity = p.stdout.readline().split(" ", 1)
        return p, (None if got == "None" else int(got)), affinity.strip()

    held = [start() for _ in cpus]
    try:
        assert sorted(c for _, c, _ in held) == cpus  # each CPU once
        assert all(aff == f"[{c}]" for _, c, aff in held)
        extra, c_extra, aff_extra = start()
        assert c_extra is None and aff_extra == str(cpus)  # all held: unpinned, affinity untouched
        extra.communicate(timeout=10)
        first, c_first, _ = held.pop(0)
        first.communicate(timeout=10)  # ends: its CPU is free again
        again, c_again, _ = start()
        held.append((again, c_again, None))
        assert c_again == c_first
    finally:
        for p, _, _ in held:
            p.communicate(timeout=10)


def _participant_affinities(p, timeout=30.0):
    """{role: sorted CPUs} of a running `smcspo run`'s plant and controller, read from /proc once
    both have pinned themselves (or at the timeout: what they had then)."""
    seen = {}
    deadline = time.monotonic() + timeout
    while (len(seen) < 2 or any(len(v) != 1 for v in seen.values())) and time.monotonic() < deadline:
        try:
            children = open(f"/proc/{p.pid}/task/{p.pid}/children").read().split()
        except OSError:
            break
        for c in map(int, children):
            try:
                argv = open(f"/proc/{c}/cmdline", "rb").read().split(b"\0")
                role = argv[argv.index(b"smcspo") + 1].decode()  # python -P -m smcspo ROLE ...
                if role in ("plant", "controller"):  # not a forked child that has not exec'd yet
                    seen[role] = sorted(os.sched_getaffinity(c))
            except (OSError, IndexError, ValueError):
                pass
        time.sleep(0.05)
    return seen


@pytest.mark.parametrize("pin", ["pair", "auto"])
def test_run_passes_each_local_participant_its_cpu(procs, pin, tmp_path):
    """The participants `smcspo run` spawns run on the CPUs runtime.pin_cpus gave them (read from /proc):
    a pair as given, "auto" one claimed CPU each, different ones."""
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < 2:
        pytest.skip("needs 2 CPUs")
    extra = ["--set", f"runtime.pin_cpus=[{cpus[1]}, {cpus[0]}]"] if pin == "pair" else []
    # long enough (simulated; the fake plant is fast) to read /proc while it runs; not --realtime,
    # where "auto" pins nobody
    # its own claims directory: CPUs other smcspo runs on this machine hold do not count
    env = dict(os.environ, SMCSPO_CPU_CLAIMS_DIR=str(tmp_path / "claims"))
    p = procs.start(["run", "fake", "--duration", "16", "--no-record", "--json", *extra], env=env)
    seen = _participant_affinities(p)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 0, err
    if pin == "pair":
        assert seen == {"plant": [cpus[1]], "controller": [cpus[0]]}
    else:
        assert set(seen) == {"plant", "controller"}
        assert all(len(v) == 1 for v in seen.values()) and seen["plant"] != seen["controller"]


def test_an_in_process_run_that_fails_before_step_0_closes_its_recording_saying_why(tmp_path, capsys,
                                                                                    monkeypatch):
    """The plant cannot be built (what a checked scenario can still hit: a broken FMU, a crash):
    one error line, exit 2, and the recording of 0 steps names the error (it was left to the
    interpreter's exit hook, 'aborted: interpreter exited before close()')."""
    from smcspo.common.errors import PlantError
    from smcspo.orchestrator.recording import read_recording
    from smcspo.orchestrator.runtime import scenario_model

    def broken(self):
        raise PlantError("the plant cannot start here")

    monkeypatch.setattr(scenario_model.Scenario, "build_physics_plant", broken)
    rec = tmp_path / "r.rrd"
    monkeypatch.setattr("smcspo.orchestrator.runtime.scenario.check_plant_builds", lambda scn: None)
    assert main(["run", "fake", "--in-process", "--record", str(rec)]) == 2
    assert capsys.readouterr().err.strip() == "smcspo run: error: the plant cannot start here"
    run = read_recording(rec)
    assert run.n_steps == 0 and run.status == "error: PlantError: the plant cannot start here"
