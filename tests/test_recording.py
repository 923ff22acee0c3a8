"""Recordings: what Recorder writes is what Rerun's own reader reads back, every step, every value.

Tolerances: values go through float64 Arrow columns unchanged, so round trips
are compared exactly (``assert_array_equal``); the 3D joint transforms are
compared with Rerun's URDF helper, which stores float32 (tolerance 1e-6).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

import rerun as rr

import smcspo.orchestrator.recording as recording
from smcspo.common.errors import RecordingError
from smcspo.orchestrator.recording import (EXACT_FIELDS, EXACT_PATH, FLOAT32_FIELDS, FLOAT32_PATH,
                                           FLOAT32_STEP_FIELDS, SCHEMA_VERSION, VIEW_FIELDS, VIEW_PATH, Recorder,
                                           read_recording)
from smcspo.orchestrator.bench.recording import FLOAT_FIELDS, synthetic_records

ROOT = Path(__file__).resolve().parents[1]
JOINTS = ("j_a", "j_b", "j_c")
SCENARIO = '[controller]\nlambda_d_ini = 20.0\n# a comment\n'


def _record(path, records, *, flush_every=100, **kw):
    with Recorder(path, scenario_name="unit", scenario_text=SCENARIO, joint_names=JOINTS, dt=0.002,
                  metadata={"protocol_version": 3, "plant": "pybullet", "nested": {"a": [1, 2]}},
                  flush_every=flush_every, handle_signals=False, **kw) as rec:
        for r in records:
            rec.log_step(r)
    return rec


def _stored(name, values):
    """What the recording keeps of a field: float64 bit for bit, or its float32 rounding."""
    values = np.asarray(values, dtype=float)
    return values.astype(np.float32).astype(float) if name in FLOAT32_FIELDS + FLOAT32_STEP_FIELDS else values


def _assert_same(run, records):
    assert run.n_steps == len(records)
    assert_array_equal(run.k, [r.k for r in records])
    for name in FLOAT_FIELDS:
        assert_array_equal(run.signals[name], _stored(name, [getattr(r, name) for r in records]), err_msg=name)
    assert_array_equal(run.saturated, np.array([r.saturated for r in records]))
    assert_array_equal(run.t, [r.t for r in records])
    assert_array_equal(run.exchange_latency_s, _stored("exchange_latency_s", [r.exchange_latency_s for r in records]))
    assert_array_equal(run.step_wall_s, _stored("step_wall_s", [r.step_wall_s for r in records]))
    assert_array_equal(run.error, run.q - run.q_ref)


def _verify(path, *extra):
    return subprocess.run(["rerun", "rrd", "verify", *extra, str(path)], capture_output=True, text=True,
                          check=False)


def test_round_trip_every_step_and_value(tmp_path):
    # 1234 steps with batches of 100: twelve full batches and a partial one at close.
    records = synthetic_records(1234, len(JOINTS), seed=1)
    path = tmp_path / "run.rrd"
    rec = _record(path, records)
    assert rec.closed and rec.steps_logged == 1234
    run = read_recording(path)
    _assert_same(run, records)
    assert run.status == "completed" and run.complete and run.has_footer
    assert run.dropped_partial_steps == 0
    assert run.schema_version == SCHEMA_VERSION
    assert run.joint_names == JOINTS
    assert run.dt == 0.002
    assert run.scenario_name == "unit" and run.scenario_text == SCENARIO
    assert run.metadata == {"protocol_version": 3, "plant": "pybullet", "nested": {"a": [1, 2]}}
    assert run.environment["version_rerun_sdk"] == rr.__version__
    assert "git_commit" in run.environment and "python" in run.environment
    rebuilt = run.step_record(17)
    for name in FLOAT_FIELDS:
        assert_array_equal(getattr(rebuilt, name), _stored(name, getattr(records[17], name)))
    proc = _verify(path)
    assert proc.returncode == 0, proc.stderr


def test_entity_layout_matches_docs(tmp_path):
    """Read with Rerun's chunk API directly: the paths and widths docs/recording.md promises."""
    records = synthetic_records(300, len(JOINTS), seed=2)
    path = tmp_path / "layout.rrd"
    _record(path, records, flush_every=128)
    reader = rr.chunk.RrdReader(path)
    assert [s.application_id for s in reader.recordings()] == [recording.APPLICATION_ID]
    assert len(reader.blueprints()) == 1  # the default blueprint travels with the file
    n = len(JOINTS)
    cols: dict[tuple[str, str], list] = {}
    timelines: dict[str, set] = {}
    for chunk in reader.stream():
        if chunk.is_static:
            continue
        rb = chunk.to_record_batch()
        timelines.setdefault(chunk.entity_path, set()).update(chunk.timeline_names)
        for name in rb.schema.names:
            if ":" in name and not name.startswith("rerun."):
                cols.setdefault((chunk.entity_path, name), []).append((rb.column("step").to_numpy(), rb.column(name)))
    # the entities and components, their widths and types, as docs/recording.md says
    expected = {(EXACT_PATH, "Scalars:scalars"): (len(EXACT_FIELDS) * n + 1, "double", 300),
                (FLOAT32_PATH, "smcspo:float32"): (len(FLOAT32_FIELDS) * n + len(FLOAT32_STEP_FIELDS), "float", 300),
                (FLOAT32_PATH, "smcspo:saturated"): (n, "bool", 300),
                (VIEW_PATH, "Scalars:scalars"): (len(VIEW_FIELDS) * n, "double", 300 // recording.DEFAULT_ROBOT_EVERY)}
    assert set(cols) == set(expected)
    for key, (width, value_type, n_rows) in expected.items():
        parts = cols[key]
        assert sum(len(c) for _, c in parts) == n_rows, key
        assert {int(x) for _, c in parts for x in np.diff(c.offsets.to_numpy())} == {width}, key
        assert {str(c.type.value_type) for _, c in parts} == {value_type}, key
        assert timelines[key[0]] == {"step", "sim_time"}, key
    # instance i * n + j of /exact is field i of joint j; the last one is t
    steps, col = cols[(EXACT_PATH, "Scalars:scalars")][0]
    row = np.asarray(col[5].as_py())
    r = records[int(steps[5])]
    assert_array_equal(row, np.concatenate([getattr(r, f) for f in EXACT_FIELDS] + [[r.t]]))
    # the viewer's copies: positions and errors in deg, every robot_every steps
    steps, col = cols[(VIEW_PATH, "Scalars:scalars")][0]
    assert list(steps[:3]) == [0, recording.DEFAULT_ROBOT_EVERY, 2 * recording.DEFAULT_ROBOT_EVERY]
    row = np.asarray(col[1].as_py())
    r = records[int(steps[1])]
    view = {"q": np.rad2deg(r.q), "q_ref": np.rad2deg(r.q_ref), "error": np.rad2deg(r.q - r.q_ref)}
    assert_array_equal(row, np.concatenate([view.get(f, getattr(r, f, None)) for f, _ in VIEW_FIELDS]))
    doc = (ROOT / "docs" / "recording.md").read_text()
    for path, component in expected:
        assert f"`{path}`" in doc and f"`{component}`" in doc, f"{path} {component} is not documented"


def test_steps_must_be_contiguous_and_shapes_checked(tmp_path):
    records = synthetic_records(3, len(JOINTS))
    rec = Recorder(tmp_path / "a.rrd", scenario_name="x", scenario_text="", joint_names=JOINTS, dt=0.002,
                   metadata={}, handle_signals=False)
    rec.log_step(records[0])
    with pytest.raises(RecordingError, match="step 2 follows step 0"):
        rec.log_step(records[2])
    rec.close()
    with pytest.raises(RecordingError, match="closed"):
        rec.log_step(records[1])
    bad = synthetic_records(1, 2)[0]  # two joints for a three-joint recorder
    with Recorder(tmp_path / "b.rrd", scenario_name="x", scenario_text="", joint_names=JOINTS, dt=0.002,
                  metadata={}, handle_signals=False) as rec2:
        with pytest.raises(RecordingError, match=r"shape \(3,\)"):
            rec2.log_step(bad)


@pytest.mark.parametrize("kwargs, match", [
    ({"joint_names": ()}, "joint_names"),
    ({"joint_names": ("a", "a")}, "unique"),
    ({"dt": 0.0}, "dt must be"),
    ({"flush_every": 0}, "flush_every"),
])
def test_bad_arguments_are_named(tmp_path, kwargs, match):
    args = dict(scenario_name="x", scenario_text="", joint_names=JOINTS, dt=0.002, metadata={})
    args.update(kwargs)
    with pytest.raises(RecordingError, match=match):
        Recorder(tmp_path / "c.rrd", **args)


def test_exception_inside_with_keeps_every_step(tmp_path):
    records = synthetic_records(150, len(JOINTS), seed=3)
    path = tmp_path / "err.rrd"
    with pytest.raises(ZeroDivisionError):
        with Recorder(path, scenario_name="x", scenario_text="", joint_names=JOINTS, dt=0.002, metadata={},
                      flush_every=64, handle_signals=False) as rec:
            for r in records:
                rec.log_step(r)
            1 / 0  # noqa: B018
    run = read_recording(path)
    _assert_same(run, records)
    assert run.status.startswith("error: ZeroDivisionError")
    assert _verify(path).returncode == 0


def test_schema_version_mismatch_is_a_clear_error(tmp_path, monkeypatch):
    path = tmp_path / "future.rrd"
    monkeypatch.setattr(recording.recorder, "SCHEMA_VERSION", 999)  # what the writer stamps
    _record(path, synthetic_records(5, len(JOINTS)))
    monkeypatch.undo()
    with pytest.raises(RecordingError, match=r"schema version 999, this smcspo reads version 2"):
        read_recording(path)


def test_not_an_rrd_and_foreign_rrd_are_clear_errors(tmp_path):
    junk = tmp_path / "junk.rrd"
    junk.write_bytes(b"this is not a rerun file\n" * 10)
    with pytest.raises(RecordingError, match="cannot read"):
        read_recording(junk)
    other = tmp_path / "other.rrd"
    with rr.RecordingStream("someone-else") as stream:
        stream.save(other)
        stream.log("x", rr.Scalars(1.0))
    with pytest.raises(RecordingError, match="not an smcspo recording"):
        read_recording(other)
    with pytest.raises(RecordingError, match="does not exist"):
        read_recording(tmp_path / "missing.rrd")
    # The CLI prints the message, exit code 2, no traceback.
    proc = subprocess.run([sys.executable, "-P", "-m", "smcspo", "report", str(junk)], capture_output=True,
                          text=True, check=False)
    assert proc.returncode == 2
    assert "cannot read" in proc.stderr and "Traceback" not in proc.stderr


def test_other_rerun_version_header_is_a_clear_error(tmp_path):
    """Patch the RRD stream header's Rerun version bytes, as a file of another Rerun release has."""
    path = tmp_path / "v.rrd"
    _record(path, synthetic_records(5, len(JOINTS)))
    data = bytearray(path.read_bytes())
    assert data[:4] == b"RRF2"
    data[4:8] = bytes([0, 1, 0, 0])  # crate version 0.1.0: far older than 0.41
    old = tmp_path / "old.rrd"
    old.write_bytes(bytes(data))
    with pytest.raises(RecordingError, match=r"Rerun .* cannot read .*incompatible.*rerun rrd migrate"):
        read_recording(old)


def test_urdf_robot_transforms_match_rerun_urdf_helper(tmp_path):
    import pybullet_data

    urdf = Path(pybullet_data.getDataPath()) / "kuka_iiwa" / "model.urdf"
    names = tuple(f"lbr_iiwa_joint_{i}" for i in range(1, 8))
    rec = Recorder(tmp_path / "robot.rrd", scenario_name="x", scenario_text='[controller]\ncost_unit = "deg"\n',
                   joint_names=names, dt=0.002, metadata={}, urdf_path=urdf, flush_every=40, robot_every=10,
                   handle_signals=False)
    records = synthetic_records(95, 7, seed=4)
    for r in records:
        rec.log_step(r)
    rec.close()
    tree = rr.urdf.UrdfTree.from_file_path(urdf)
    angles = np.array([-1.3, -0.2, 0.0, 0.4, 2.0])
    for joint in rec._robot_joints:
        ref = tree.get_joint_by_name(names[joint.index])
        trans, quat = joint.transforms(angles)
        for a, tr, qu in zip(angles, trans, quat):
            t3d = ref.compute_transform(float(a), clamp=False)
            want_q = np.asarray(t3d.quaternion.as_arrow_array().to_pylist()[0])
            want_t = np.asarray(t3d.translation.as_arrow_array().to_pylist()[0])
            # q and -q are the same rotation.
            sign = 1.0 if np.dot(want_q, qu) >= 0 else -1.0
            assert_allclose(sign * qu, want_q, atol=1e-6)
            assert_allclose(tr, want_t, atol=1e-6)
    # One pose every 10 steps (k = 0, 10, ..., 90), 7 joint transforms each.
    n_rows = sum(c.num_rows for c in rr.chunk.RrdReader(tmp_path / "robot.rrd").stream()
                 if c.entity_path == recording.ROBOT_JOINTS_PATH)
    assert n_rows == 10 * 7
    geometry = [c.entity_path for c in rr.chunk.RrdReader(tmp_path / "robot.rrd").stream()
                if c.entity_path.startswith("/robot/") and "visual_geometries" in c.entity_path]
    assert geometry, "the URDF meshes are not in the recording"
    # The default blueprint in the file has the 3D view of the robot and a q vs q_ref view per joint.
    reader = rr.chunk.RrdReader(tmp_path / "robot.rrd")
    queries, view_names = [], []
    for chunk in reader.stream(store=reader.blueprints()[0]):
        rb = chunk.to_record_batch()
        if "ViewContents:query" in rb.schema.names:
            queries += [tuple(q) for q in rb.column("ViewContents:query").to_pylist()]
        view_names += [n[0] for col in rb.schema.names if col.endswith("name")
                       for n in rb.column(col).to_pylist() if n]
    # The 3D view shows the visual geometry only (the collision meshes coincide with it and would hide it).
    assert ("+ /robot/**", "- /robot/lbr_iiwa/collision_geometries/**") in queries
    assert "robot (lbr_iiwa)" in view_names
    for j in names:
        assert f"{j}: q vs q_ref (deg)" in view_names
        # one ES panel per joint: lambda_d with lambda_hat, and the cost, with units in the titles
        assert f"{j}: lambda_d, lambda_hat (1/s)" in view_names
        assert f"{j}: ES cost J (s deg^2)" in view_names   # the scenario's cost (tise) and cost_unit
    assert "tracking error e = q - q_ref (deg)" in view_names and "torque tau sent (N m)" in view_names
    assert "lambda joints 1-4" in view_names and "cost joints 5-7" in view_names
    assert (EXACT_PATH, VIEW_PATH) in queries and (VIEW_PATH,) in queries
    # each per-joint panel shows only its joint's series of the shared entities (visible_series)
    visible = []
    for chunk in reader.stream(store=reader.blueprints()[0]):
        rb = chunk.to_record_batch()
        for col in rb.schema.names:
            if col.endswith("visible_series"):
                visible += [tuple(v) for v in rb.column(col).to_pylist() if v]
    n = len(names)
    at = {f: i for i, (f, _) in enumerate(VIEW_FIELDS)}
    for j in range(n):
        want = [False] * (len(VIEW_FIELDS) * n)
        want[at["q"] * n + j] = want[at["q_ref"] * n + j] = True
        assert tuple(want) in visible, f"no panel shows q, q_ref of joint {j} alone"
    # q and q_ref have the same fixed, distinct colours in every joint's panel.
    colors = None
    for chunk in rr.chunk.RrdReader(tmp_path / "robot.rrd").stream():
        rb = chunk.to_record_batch()
        if chunk.entity_path == VIEW_PATH and "SeriesLines:colors" in rb.schema.names:
            colors = rb.column("SeriesLines:colors").to_pylist()[0]
    rgba = lambda c: (c[0] << 24) | (c[1] << 16) | (c[2] << 8) | 255  # noqa: E731
    assert recording.Q_COLOR != recording.Q_REF_COLOR
    assert colors[at["q"] * n:(at["q"] + 1) * n] == [rgba(recording.Q_COLOR)] * n
    assert colors[at["q_ref"] * n:(at["q_ref"] + 1) * n] == [rgba(recording.Q_REF_COLOR)] * n
    with pytest.raises(RecordingError, match="not in URDF"):
        Recorder(tmp_path / "bad.rrd", scenario_name="x", scenario_text="", joint_names=JOINTS, dt=0.002,
                 metadata={}, urdf_path=urdf, handle_signals=False)


@pytest.mark.parametrize("robot", ["kuka_iiwa", "indy7"])
def test_robot_view_camera_frames_the_arm(robot):
    """The default 3D camera looks at the arm: every link frame is in front of it, within its field of view.

    Link frames come from pybullet's forward kinematics (independent of the
    recorder's own URDF arithmetic) at zero and at 20 seeded random poses
    within the joint limits. Rerun's 3D camera has a vertical field of view of
    about 55 degrees (measured on a screenshot against a pybullet render from
    the same eye, see docs/recording.md); the panel is wider than high, so a
    cone of half-angle 27.5 degrees around the view axis is inside the picture.
    """
    import pybullet as p

    from smcspo.plant.robots import get_robot

    info = get_robot(robot)
    eye, target = (np.asarray(v) for v in recording.robot_view_eye(rr.urdf.UrdfTree.from_file_path(info.urdf_path)))
    axis = (target - eye) / np.linalg.norm(target - eye)
    cid = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(str(info.urdf_path), useFixedBase=True, physicsClientId=cid)
        idx = {p.getJointInfo(body, i, physicsClientId=cid)[1].decode(): i
               for i in range(p.getNumJoints(body, physicsClientId=cid))}
        lower = np.array([p.getJointInfo(body, idx[n], physicsClientId=cid)[8] for n in info.joint_names])
        upper = np.array([p.getJointInfo(body, idx[n], physicsClientId=cid)[9] for n in info.joint_names])
        rng = np.random.default_rng(11)
        poses = [np.zeros(len(info.joint_names))] + [rng.uniform(lower, upper) for _ in range(20)]
        worst = 0.0
        for q in poses:
            for name, v in zip(info.joint_names, q):
                p.resetJointState(body, idx[name], float(v), physicsClientId=cid)
            for i in range(p.getNumJoints(body, physicsClientId=cid)):
                pos = np.asarray(p.getLinkState(body, i, computeForwardKinematics=True, physicsClientId=cid)[4])
                ray = pos - eye
                assert np.dot(ray, axis) > 0.2, f"link {i} at {pos} is behind or at the camera {eye}"
                worst = max(worst, np.degrees(np.arccos(np.dot(ray, axis) / np.linalg.norm(ray))))
    finally:
        p.disconnect(cid)
    assert worst < 27.5, f"a link frame is {worst:.1f} deg off the view axis"


# --------------------------------------------------------------------------- #
# Aborted runs, in a child process
# --------------------------------------------------------------------------- #
CHILD = textwrap.dedent("""
    import sys, time, os
    import numpy as np
    from smcspo.orchestrator.recording import Recorder
    from smcspo.orchestrator.bench.recording import synthetic_records
    mode, path, n_first, flush_every = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
    records = synthetic_records(n_first + 1500, 3, seed=7)
    rec = Recorder(path, scenario_name="child", scenario_text="", joint_names=("a", "b", "c"), dt=0.002,
                   metadata={}, flush_every=flush_every)
    def run():
        for r in records[:n_first]:
            rec.log_step(r)
        print("ready", flush=True)
        if mode == "raise":
            raise RuntimeError("participant died")
        if mode == "exit":
            sys.exit(3)          # never closes: the atexit hook must
        i = n_first
        while True:              # wait for the signal, still logging now and then
            time.sleep(0.01)
            if mode != "kill" and i < len(records):
                rec.log_step(records[i]); i += 1
    if mode == "exit":
        run()
    try:
        with rec:
            run()
    except KeyboardInterrupt:
        sys.exit(130)
""")


def _child(spawn, tmp_path, mode, n_first=500, flush_every=64):
    path = tmp_path / f"{mode}.rrd"
    script = tmp_path / "child.py"
    script.write_text(CHILD)
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = spawn([sys.executable, str(script), mode, str(path), str(n_first), str(flush_every)],
                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    line = proc.stdout.readline()
    assert line.strip() == "ready", proc.stderr.read()
    return proc, path


@pytest.mark.parametrize("sig, code, status", [
    (signal.SIGTERM, 143, "terminated (exit code 143)"),
    (signal.SIGINT, 130, "interrupted"),
])
def test_sigterm_and_ctrl_c_leave_a_complete_file(spawn, tmp_path, sig, code, status):
    proc, path = _child(spawn, tmp_path, "signal")
    time.sleep(0.2)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == code, err
    run = read_recording(path)
    assert run.status == status and run.has_footer
    assert run.n_steps >= 500
    _assert_same(run, synthetic_records(run.n_steps, 3, seed=7))
    assert _verify(path).returncode == 0


def test_exception_and_exit_without_close(spawn, tmp_path):
    proc, path = _child(spawn, tmp_path, "raise", n_first=300)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 1 and "participant died" in err
    run = read_recording(path)
    assert run.status == "error: RuntimeError: participant died"
    _assert_same(run, synthetic_records(300, 3, seed=7))

    proc, path = _child(spawn, tmp_path, "exit", n_first=333)
    proc.communicate(timeout=30)
    assert proc.returncode == 3
    run = read_recording(path)
    assert run.status == "aborted: interpreter exited before close()"
    _assert_same(run, synthetic_records(333, 3, seed=7))
    assert _verify(path).returncode == 0


def test_sigkill_loses_at_most_the_unflushed_batch(spawn, tmp_path):
    """SIGKILL cannot be caught: the file keeps every handed-off batch but has no footer."""
    flush_every = 64
    proc, path = _child(spawn, tmp_path, "kill", n_first=1000, flush_every=flush_every)
    # Let the writer thread and Rerun's file sink catch up: wait until the file stops growing.
    size, stable_since, deadline = -1, time.monotonic(), time.monotonic() + 20
    while time.monotonic() - stable_since < 0.5 and time.monotonic() < deadline:
        time.sleep(0.05)
        if path.stat().st_size != size:
            size, stable_since = path.stat().st_size, time.monotonic()
    proc.kill()
    proc.communicate(timeout=30)
    run = read_recording(path)
    assert run.status is None and not run.complete and not run.has_footer
    # 1000 = 15 * 64 + 40: the 960 handed-off steps survive, the 40 buffered ones are lost.
    assert run.n_steps == (1000 // flush_every) * flush_every
    _assert_same(run, synthetic_records(run.n_steps, 3, seed=7))
    assert _verify(path).returncode != 0  # "Missing RRD footer"
    proc2 = _verify(path, "--check-footers", "false")
    assert proc2.returncode == 0, proc2.stderr
    _assert_recovers(path, run)


def test_recover_rejects_what_is_not_a_recording(tmp_path, capsys):
    from smcspo.orchestrator.commands.cli import main

    junk = tmp_path / "junk.rrd"
    junk.write_bytes(b"not a recording at all")
    assert main(["recover", str(junk)]) == 2
    assert "cannot be recovered" in capsys.readouterr().err
    assert junk.read_bytes() == b"not a recording at all"  # left as it was
    assert main(["recover", str(tmp_path / "missing.rrd")]) == 2
    assert "does not exist" in capsys.readouterr().err


# --------------------------------------------------------------------------- #
# Aborting a real run (the runtime's `smcspo run --in-process`)
# --------------------------------------------------------------------------- #
RUN_SCRIPT = textwrap.dedent("""
    import argparse, sys
    from smcspo.orchestrator.commands import run as run_cmd
    parser = argparse.ArgumentParser()
    run_cmd.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["run", *sys.argv[1:]])
    sys.exit(args.handler(args))
""")


def _start_real_run(spawn, tmp_path, name):
    pytest.importorskip("smcspo.orchestrator.commands.run")
    path = tmp_path / f"{name}.rrd"
    script = tmp_path / "run_script.py"
    script.write_text(RUN_SCRIPT)
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = spawn([sys.executable, str(script), "--in-process", "--duration", "60", "--record", str(path),
                  "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    deadline = time.monotonic() + 60
    while not (path.exists() and path.stat().st_size > 2_000_000):  # the URDF meshes (~1 MB) and several batches
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "the run did not start recording"
        time.sleep(0.05)
    return proc, path


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGKILL, -9)])
def test_aborted_real_run_leaves_a_readable_file(spawn, tmp_path, sig, code):
    proc, path = _start_real_run(spawn, tmp_path, f"abort{int(sig)}")
    proc.send_signal(sig)
    proc.communicate(timeout=60)
    assert proc.returncode == code
    run = read_recording(path)
    assert run.n_steps >= recording.DEFAULT_FLUSH_EVERY
    assert_array_equal(run.k, np.arange(run.n_steps))  # from step 0, none missing
    assert_array_equal(run.error, run.q - run.q_ref)
    if sig == signal.SIGTERM:
        assert run.complete and run.has_footer and run.status
        assert _verify(path).returncode == 0
    else:
        assert not run.complete and not run.has_footer
        assert run.n_steps % recording.DEFAULT_FLUSH_EVERY == 0  # whole batches only
        assert _verify(path, "--check-footers", "false").returncode == 0
        _assert_recovers(path, run)


def _assert_recovers(path, run):
    """`smcspo recover FILE` rewrites a footerless file in place: the same steps and values, and
    `rerun rrd verify` (footers checked) accepts it; a second recover leaves it alone."""
    from smcspo.orchestrator.commands.cli import main

    assert _verify(path).returncode != 0  # "Missing RRD footer"
    assert main(["recover", str(path)]) == 0
    assert _verify(path).returncode == 0
    again = read_recording(path)
    assert again.has_footer and again.n_steps == run.n_steps
    assert_array_equal(again.q, run.q)
    assert_array_equal(again.tau, run.tau)
    assert main(["recover", str(path)]) == 0


def _block(records):
    """The StepBlock of consecutive records (what the orchestrator hands over per OBSERVATION batch)."""
    from smcspo.orchestrator.runtime.records import STEP_ARRAY_FIELDS, StepBlock

    return StepBlock(records[0].k, np.array([r.t for r in records]),
                     *(np.array([getattr(r, f) for r in records]) for f in STEP_ARRAY_FIELDS),
                     np.array([r.exchange_latency_s for r in records]), np.array([r.step_wall_s for r in records]))


def test_log_steps_blocks_record_the_same_as_log_step(tmp_path):
    """Blocks of 8 (as OBSERVATION batches) across flush boundaries that are not multiples of 8,
    mixed with single steps: every step, every value, as log_step records them."""
    records = synthetic_records(345, len(JOINTS), seed=11)
    path = tmp_path / "blocks.rrd"
    with Recorder(path, scenario_name="unit", scenario_text=SCENARIO, joint_names=JOINTS, dt=0.002,
                  metadata={}, flush_every=50, handle_signals=False) as rec:
        i = 0
        while i < len(records):
            if i % 5 == 0:
                rec.log_step(records[i])
                i += 1
            else:
                rec.log_steps(_block(records[i:i + 8]))
                i += 8
            assert rec.steps_logged == min(i, len(records))
    _assert_same(read_recording(path), records)
    assert _verify(path).returncode == 0


def test_log_steps_rejects_a_gap_and_a_bad_field(tmp_path):
    records = synthetic_records(20, len(JOINTS), seed=2)
    with Recorder(tmp_path / "bad.rrd", scenario_name="unit", scenario_text=SCENARIO, joint_names=JOINTS,
                  dt=0.002, metadata={}, handle_signals=False) as rec:
        rec.log_steps(_block(records[0:8]))
        with pytest.raises(RecordingError, match="step 9 follows step 7"):
            rec.log_steps(_block(records[9:12]))
        bad = _block(records[8:12])
        object.__setattr__(bad, "psi_hat", bad.psi_hat[:, :2])
        with pytest.raises(RecordingError, match="StepBlock.psi_hat"):
            rec.log_steps(bad)
        rec.log_steps(_block(records[8:20]))
        assert rec.steps_logged == 20


def test_a_record_path_under_a_file_is_named_as_such(tmp_path):
    """The parent "folder" is a file: said so (it used to say "already exists")."""
    (tmp_path / "notes.md").write_text("a file")
    with pytest.raises(RecordingError, match=r"notes\.md is a file, not a folder; pass a --record PATH in a folder"):
        _record(tmp_path / "notes.md" / "run.rrd", synthetic_records(3, 2))


def test_a_truncated_recording_is_sent_to_smcspo_recover_not_migrate(tmp_path):
    path = tmp_path / "run.rrd"
    _record(path, synthetic_records(400, 3))
    cut = tmp_path / "cut.rrd"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size - 2000])
    with pytest.raises(RecordingError, match=r"cut short .*`smcspo recover .*cut\.rrd` rewrites it") as info:
        recording.read_recording(cut)
    assert "migrate" not in str(info.value)


@pytest.mark.slow
def test_the_default_run_records_at_most_0_4_mb_per_simulated_second_and_replays_bit_for_bit(tmp_path):
    """The size the recording layout is for (schema version 1 wrote 1.27 MB per simulated second),
    and what it keeps: the controller replays bit for bit (float32 outputs at float32), the report's
    figures come from float64 signals."""
    from smcspo.orchestrator.recording.recorder import open_sink
    from smcspo.orchestrator.recording.replay import replay_controller
    from smcspo.orchestrator.recording.report import run_metrics
    from smcspo.orchestrator.runtime.runs import run_in_process_scenario
    from smcspo.orchestrator.runtime.scenario import load_scenario

    scn = load_scenario("default")
    path = tmp_path / "default.rrd"
    result = run_in_process_scenario(scn, "size", open_sink(scn, str(path), "size", "in-process"))
    assert result.ok and result.steps == scn.n_steps
    mb_per_s = path.stat().st_size / 1e6 / scn.duration
    assert mb_per_s <= 0.4, f"{mb_per_s:.3f} MB per simulated second"
    run = read_recording(path)
    assert_array_equal(run.q, result.q)
    assert_array_equal(run.lambda_d, result.lambda_d)
    res = replay_controller(run)
    assert res.ok and all(fm is None for fm in res.first_mismatch.values()), res.first_mismatch
    m = run_metrics(run)
    e = result.q - result.q_ref
    assert_array_equal([x.rmse_deg for x in m], np.sqrt(np.mean(e ** 2, axis=0)) * (180.0 / np.pi))
