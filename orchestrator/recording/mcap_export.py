"""A recording as a ROS 2 bag in MCAP: :func:`export_mcap` (``smcspo export FILE.rrd --format mcap``).

The one module that imports the MCAP project's libraries (``mcap``, and
``mcap_ros2`` for the ROS 2 messages' CDR serialisation); their errors become
:class:`common.errors.RecordingError`. The recording is read through
:func:`orchestrator.recording.read_recording`, so the export follows whatever
layout the ``.rrd`` file has.

Every recorded step ``k`` gives one message on each topic, stamped with the
simulated time ``t_k`` (``header.stamp`` where the type has a header, and the
MCAP log and publish times, ns), in step order:

=====================  ==============================  ===============================================
topic                  type                            content (joints in the plant's order)
=====================  ==============================  ===============================================
``/joint_states``      ``sensor_msgs/msg/JointState``  ``name``: joints; ``position``: q (rad);
                                                       ``velocity``: qd (rad/s); ``effort``: the torque
                                                       the plant applied over the step ending at t_k
                                                       (``tau_applied``, N m)
``/joint_reference``   ``sensor_msgs/msg/JointState``  ``position``: q_ref (rad); ``velocity``: qd_ref
                                                       (rad/s); ``effort``: empty
``/smcspo/lambda_d``   ``std_msgs/msg/Float64MultiArray``  the gain lambda_d per joint (1/s)
``/smcspo/lambda_hat`` ``std_msgs/msg/Float64MultiArray``  the ES estimate lambda_hat per joint (1/s)
``/smcspo/cost``       ``std_msgs/msg/Float64MultiArray``  the ES cost per joint
``/smcspo/psi_hat``    ``std_msgs/msg/Float64MultiArray``  the perturbation estimate psi_hat (rad/s^2)
``/smcspo/s_hat``      ``std_msgs/msg/Float64MultiArray``  the estimated sliding variable s_hat (rad/s)
=====================  ==============================  ===============================================

A ``Float64MultiArray`` has one dimension, labelled ``joint`` (size n, stride n):
``data[j]`` is joint ``j`` of ``/joint_states``' ``name``. The file's metadata
records: ``smcspo.scenario`` (``name``, ``text``: the scenario TOML,
``overrides``: JSON list) and ``smcspo.run`` (run id, ``dt``, joints, status,
step count, the recording's schema version, source file, and the run's
metadata as JSON).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from smcspo.common.errors import RecordingError

#: ROS 2 message definitions (concatenated, as rosbag2 stores them), by type name.
_HEADER_DEFS = """================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""
MSGDEFS = {
    "sensor_msgs/msg/JointState": "std_msgs/Header header\n\nstring[] name\nfloat64[] position\n"
                                  "float64[] velocity\nfloat64[] effort\n" + _HEADER_DEFS,
    "std_msgs/msg/Float64MultiArray": """MultiArrayLayout layout
float64[] data
================================================================================
MSG: std_msgs/MultiArrayLayout
MultiArrayDimension[] dim
uint32 data_offset
================================================================================
MSG: std_msgs/MultiArrayDimension
string label
uint32 size
uint32 stride
""",
}

#: The controller's signals: topic -> recorded per-joint signal (Float64MultiArray).
SIGNAL_TOPICS = {"/smcspo/lambda_d": "lambda_d", "/smcspo/lambda_hat": "lambda_hat", "/smcspo/cost": "cost",
                 "/smcspo/psi_hat": "psi_hat", "/smcspo/s_hat": "s_hat"}
#: Every topic and its type.
TOPICS = {"/joint_states": "sensor_msgs/msg/JointState", "/joint_reference": "sensor_msgs/msg/JointState",
          **{t: "std_msgs/msg/Float64MultiArray" for t in SIGNAL_TOPICS}}


def _libraries():
    try:
        from mcap.exceptions import McapError
        from mcap_ros2.writer import Writer
    except ImportError as exc:
        raise RecordingError(f"MCAP export needs the packages mcap and mcap-ros2-support ({exc}); "
                             "pip install mcap mcap-ros2-support") from None
    return Writer, McapError


def _stamp(t: float) -> tuple[dict, int]:
    """``builtin_interfaces/Time`` of ``t`` (s, >= 0) and the same time in ns."""
    ns = int(round(t * 1e9))
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}, ns


def export_mcap(rrd_path: str | os.PathLike[str], out: str | os.PathLike[str] | None = None) -> Path:
    """Write the recording ``rrd_path`` as a ROS 2 bag in MCAP (topics in the module docstring).

    ``out`` defaults to the recording's path with the suffix ``.mcap``; the file is written
    atomically (a temporary file renamed). Raises RecordingError (unreadable recording,
    unwritable output, the MCAP libraries missing).
    """
    from smcspo.orchestrator.recording import read_recording

    src = Path(rrd_path)
    dst = Path(out) if out is not None else src.with_suffix(".mcap")
    if dst.resolve() == src.resolve():
        raise RecordingError(f"--out {dst} is the recording itself; give another path")
    run = read_recording(src)
    return write_mcap(run, dst)


def write_mcap(run, dst: str | os.PathLike[str]) -> Path:
    """Write a :class:`~orchestrator.recording.RecordedRun` as a ROS 2 bag in MCAP at ``dst``."""
    Writer, McapError = _libraries()
    dst = Path(dst)
    names = [str(n) for n in run.joint_names]
    n = len(names)
    t = np.asarray(run.t, dtype=float)
    if t.size and not (np.all(np.isfinite(t)) and t.min() >= 0.0):
        raise RecordingError(f"{run.path}: the recorded times are not finite and >= 0; cannot stamp messages")
    q, qd, tau = (np.asarray(getattr(run, s), dtype=float) for s in ("q", "qd", "tau_applied"))
    q_ref, qd_ref = (np.asarray(getattr(run, s), dtype=float) for s in ("q_ref", "qd_ref"))
    signals = {topic: np.asarray(getattr(run, sig), dtype=float) for topic, sig in SIGNAL_TOPICS.items()}
    layout = {"dim": [{"label": "joint", "size": n, "stride": n}], "data_offset": 0}
    tmp = dst.with_name(f".{dst.name}.tmp-{os.getpid()}")
    try:
        dst.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "wb") as fh:
            w = Writer(fh)
            schemas = {name: w.register_msgdef(name, text) for name, text in MSGDEFS.items()}
            js, fa = schemas["sensor_msgs/msg/JointState"], schemas["std_msgs/msg/Float64MultiArray"]
            for i in range(run.n_steps):
                stamp, ns = _stamp(float(t[i]))
                header = {"stamp": stamp, "frame_id": ""}
                w.write_message("/joint_states", js, {
                    "header": header, "name": names, "position": q[i].tolist(), "velocity": qd[i].tolist(),
                    "effort": tau[i].tolist()}, log_time=ns, publish_time=ns, sequence=i)
                w.write_message("/joint_reference", js, {
                    "header": header, "name": names, "position": q_ref[i].tolist(),
                    "velocity": qd_ref[i].tolist(), "effort": []}, log_time=ns, publish_time=ns, sequence=i)
                for topic, values in signals.items():
                    w.write_message(topic, fa, {"layout": layout, "data": values[i].tolist()},
                                    log_time=ns, publish_time=ns, sequence=i)
            w.add_metadata("smcspo.scenario", {
                "name": str(run.scenario_name), "text": str(run.scenario_text),
                "overrides": json.dumps(list(run.metadata.get("overrides") or []))})
            w.add_metadata("smcspo.run", {
                "run_id": str(run.metadata.get("run_id", run.run.get("run_id", ""))), "dt": repr(float(run.dt)),
                "joint_names": json.dumps(names), "status": str(run.status), "n_steps": str(run.n_steps),
                "recording_schema_version": str(run.schema_version), "source": run.path.name,
                "metadata": json.dumps(run.metadata, default=str, sort_keys=True)})
            w.finish()
        os.replace(tmp, dst)
    except OSError as exc:
        raise RecordingError(f"cannot write {dst}: {exc.strerror or exc}") from exc
    except (McapError, ValueError, TypeError, KeyError) as exc:
        raise RecordingError(f"cannot write {dst} as MCAP: {exc}") from exc
    finally:
        if tmp.exists():
            tmp.unlink()
    return dst
