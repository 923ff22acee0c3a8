"""`smcspo export --format mcap` and `smcspo run --export mcap`: a recording as a ROS 2 bag.

Read back by an independent reader (rosbags, its own CDR decoder and ROS 2 type store:
the message definitions are the standard ones, not only ours) and by the MCAP project's
own reader: every topic holds one message per recorded step, with the recording's names
and values, bit for bit, stamped with the simulated time.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from smcspo.orchestrator.commands.cli import main
from smcspo.orchestrator.recording import read_recording
from smcspo.orchestrator.recording.mcap_export import SIGNAL_TOPICS, TOPICS

rosbags = pytest.importorskip("rosbags")


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    d = tmp_path_factory.mktemp("mcap")
    rrd = d / "run.rrd"
    # a run on MuJoCo with a payload picked up mid-run: every signal moves
    assert main(["run", "--in-process", "--plant", "mujoco", "--duration", "0.3", "--record", str(rrd),
                 "--set", "plant.payload_mass=1.0", "--set", "plant.payload_t_attach=0.1",
                 "--export", "mcap"]) == 0
    return read_recording(rrd), d / "run.mcap"


def _rosbags_messages(path: Path):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    out = {}
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        for conn, t_ns, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t_ns, reader.deserialize(raw, conn.msgtype)))
    return types, out


def test_rosbags_reads_one_message_per_step_with_the_recorded_values(exported):
    run, path = exported
    assert path.is_file()
    types, msgs = _rosbags_messages(path)
    assert types == TOPICS
    n = run.n_steps
    assert n == 150 and all(len(msgs[t]) == n for t in TOPICS)
    t_ns = np.round(run.t * 1e9).astype(np.int64)
    for topic in TOPICS:
        assert_array_equal([t for t, _ in msgs[topic]], t_ns)        # log time = simulated time
    js = [m for _, m in msgs["/joint_states"]]
    assert all(list(m.name) == list(run.joint_names) for m in js)
    assert_array_equal([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in js], t_ns)
    assert_array_equal(np.array([m.position for m in js]), run.q)
    assert_array_equal(np.array([m.velocity for m in js]), run.qd)
    assert_array_equal(np.array([m.effort for m in js]), run.tau_applied)
    ref = [m for _, m in msgs["/joint_reference"]]
    assert_array_equal(np.array([m.position for m in ref]), run.q_ref)
    assert_array_equal(np.array([m.velocity for m in ref]), run.qd_ref)
    assert all(len(m.effort) == 0 and list(m.name) == list(run.joint_names) for m in ref)
    for topic, signal in SIGNAL_TOPICS.items():
        arrays = [m for _, m in msgs[topic]]
        assert all(m.layout.dim[0].label == "joint" and m.layout.dim[0].size == run.n_joints for m in arrays)
        assert_array_equal(np.array([m.data for m in arrays]), getattr(run, signal), err_msg=topic)
    assert np.ptp(run.tau_applied[:, 1]) > 0 and np.ptp(run.psi_hat[:, 1]) > 0   # the values move


def test_the_scenario_and_the_run_are_in_the_metadata_records(exported):
    from mcap.reader import make_reader

    run, path = exported
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        summary = reader.get_summary()
    assert meta["smcspo.scenario"]["text"] == run.scenario_text and meta["smcspo.scenario"]["name"] == "default"
    assert json.loads(meta["smcspo.scenario"]["overrides"]) == list(run.metadata["overrides"])
    r = meta["smcspo.run"]
    assert r["run_id"] == run.metadata["run_id"] and float(r["dt"]) == run.dt and int(r["n_steps"]) == run.n_steps
    assert json.loads(r["joint_names"]) == list(run.joint_names) and r["status"] == run.status
    assert json.loads(r["metadata"])["plant"] == "mujoco"
    # a ROS 2 bag as rosbag2 writes one: profile ros2, ros2msg schemas, CDR messages
    assert summary.statistics.message_count == len(TOPICS) * run.n_steps
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}


def test_export_command_defaults_and_errors(exported, tmp_path, capsys):
    run, path = exported
    out = tmp_path / "again.mcap"
    assert main(["export", str(run.path), "--out", str(out)]) == 0       # the format from the suffix
    assert "wrote" in capsys.readouterr().out
    assert out.read_bytes() == path.read_bytes()                         # deterministic
    assert main(["export", str(tmp_path / "missing.rrd"), "--format", "mcap"]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert not (tmp_path / "missing.mcap").exists()
    assert main(["export", str(run.path), "--format", "mcap", "--out", str(tmp_path / "no" / "dir" / "x.mcap")]) == 0
    assert main(["run", "fake", "--in-process", "--no-record", "--export", "mcap"]) == 2
    assert "--export" in capsys.readouterr().err
