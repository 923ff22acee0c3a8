"""Writing one run to an ``.rrd`` file: :class:`Recorder`.

:meth:`Recorder.log_step` copies a
:class:`~orchestrator.runtime.records.StepRecord`'s arrays into the current batch
(their raw float64 bytes: about 5 us for 7 joints, no Rerun call); every
``flush_every`` steps the batch goes to a writer thread that turns it into
numpy columns and one Arrow record batch (``send_record_batch``) and asks
Rerun's file sink to write it out. :meth:`Recorder.close` flushes the
rest, writes the end-of-run property and the file footer. It is also called
from ``with`` exit, from an ``atexit`` hook, and (through the SIGTERM/SIGINT
handling described on :class:`Recorder`) when the orchestrator is
terminated, so an aborted run still leaves a valid file up to the abort.
"""

from __future__ import annotations

import atexit
import json
import math
import operator
import os
import platform
import queue
import signal
import threading
import uuid
import weakref
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np

from smcspo.common.errors import RecordingError
from smcspo.orchestrator.recording.robot_view import _quat_from_rpy, _RobotJoint, build_blueprint, robot_view_eye
from smcspo.orchestrator.recording.schema import (_BOOL_FIELDS, _F8_SET, _FLOAT_INDEX, _JOINT_FIELDS, _STEP_INDEX,
                                                  APPLICATION_ID, CYCLES_PATH, DEFAULT_FLUSH_EVERY, DEFAULT_ROBOT_EVERY,
                                                  ES_STYLE,
                                                  EXACT_FIELDS, EXACT_PATH, FAULTS_PATH, FLOAT32_COMPONENT,
                                                  FLOAT32_FIELDS, FLOAT32_PATH, FLOAT32_STEP_FIELDS, JOINT_COLORS,
                                                  PROP_END, PROP_ENVIRONMENT, PROP_METADATA, PROP_RUN, PROP_SCENARIO,
                                                  Q_COLOR, Q_REF_COLOR, ROBOT_JOINTS_PATH, ROBOT_PATH,
                                                  ROBOT_TF_STATIC_PATH, SATURATED_COMPONENT, SCHEMA_VERSION,
                                                  STEP_FIELDS, VIEW_FIELDS, VIEW_PATH, _json_default,
                                                  _property_values, _rerun, _tobytes, _utc_now, cost_unit_label,
                                                  cycles_of,
                                                  git_commit, package_versions)
from smcspo.orchestrator.runtime.records import StepBlock, StepRecord

# --------------------------------------------------------------------------- #
# Abort paths: atexit and SIGTERM/SIGINT
# --------------------------------------------------------------------------- #
_OPEN: "weakref.WeakSet[Recorder]" = weakref.WeakSet()


_SIG_LOCK = threading.Lock()


_SAVED_HANDLERS: dict[int, Any] = {}


_PENDING_SIGNAL: list[int] = []


def _busy() -> bool:
    return any(r._busy for r in list(_OPEN))


def _raise_for_signal(signum: int) -> None:
    if signum == signal.SIGINT:
        raise KeyboardInterrupt
    raise SystemExit(128 + signum)


def _on_signal(signum: int, frame: FrameType | None) -> None:
    """SIGTERM/SIGINT while a recording is open: unwind at a safe point.

    The signal becomes an exception (``SystemExit(143)`` for SIGTERM,
    ``KeyboardInterrupt`` for SIGINT) so ``with``/``finally`` blocks, and with
    them :meth:`Recorder.close`, run. If it arrives while a recorder is
    closing, it is raised once the file is complete.
    """
    if not any(not r._closed for r in list(_OPEN)):
        # No recording open any more: behave as the interpreter's default would.
        if signum == signal.SIGINT:
            raise KeyboardInterrupt
        signal.signal(signum, signal.SIG_DFL)
        os.kill(os.getpid(), signum)
        return
    if _busy():
        _PENDING_SIGNAL.append(signum)
        return
    _raise_for_signal(signum)


def _install_signal_handlers() -> None:
    if threading.current_thread() is not threading.main_thread():
        return
    with _SIG_LOCK:
        if _SAVED_HANDLERS:
            return
        for signum, default in ((signal.SIGTERM, signal.SIG_DFL), (signal.SIGINT, signal.default_int_handler)):
            current = signal.getsignal(signum)
            # Only replace the interpreter's defaults: a handler the orchestrator
            # installed itself stays in charge.
            if current is default:
                _SAVED_HANDLERS[signum] = current
                signal.signal(signum, _on_signal)


def _restore_signal_handlers() -> None:
    if threading.current_thread() is not threading.main_thread():
        return
    with _SIG_LOCK:
        if any(not r._closed for r in list(_OPEN)):
            return
        for signum, previous in list(_SAVED_HANDLERS.items()):
            if signal.getsignal(signum) is _on_signal:
                signal.signal(signum, previous)
            del _SAVED_HANDLERS[signum]


_ATEXIT_REGISTERED = False


def _register_atexit() -> None:
    """Register :func:`_close_open_recorders` once, after Rerun is imported.

    ``atexit`` runs hooks last-registered-first: registering after Rerun's own
    shutdown hook makes ours run before it, while the file sink still works.
    """
    global _ATEXIT_REGISTERED
    if not _ATEXIT_REGISTERED:
        atexit.register(_close_open_recorders)
        _ATEXIT_REGISTERED = True


def _close_open_recorders() -> None:  # pragma: no cover - exercised in subprocess tests
    for rec in list(_OPEN):
        try:
            rec.close(status="aborted: interpreter exited before close()")
        except Exception:  # noqa: BLE001 - best effort at exit
            pass


# --------------------------------------------------------------------------- #
# Writer
# --------------------------------------------------------------------------- #
class Recorder:
    """Write one run to a Rerun ``.rrd`` file (schema: docs/recording.md).

    Parameters
    ----------
    path : str or Path
        The ``.rrd`` file to create (parent folders are created). An existing
        file is overwritten, unless ``exclusive``.
    scenario_name : str
        Scenario name; also the recording's display name (with the start time).
    scenario_text : str
        The scenario file's full contents (TOML), stored as a property so the
        run can be reproduced (``smcspo replay --controller``).
    joint_names : sequence of str
        The plant's joint names, in joint order (docs/conventions.md).
    dt : float
        Sample time, s.
    metadata : dict
        Caller's run metadata (protocol version, plant, robot, run id, ...):
        stored as the ``metadata`` property, each key as a field plus the whole
        dict as JSON text in ``json``.
    urdf_path : str or Path, optional
        URDF of the robot. When given, the model is logged under ``/robot``
        and animated from the recorded ``q`` for the blueprint's 3D view.
    flush_every : int
        Steps per batch handed to the writer thread (default 250). A SIGKILL
        loses at most the steps not yet handed off (< ``flush_every``) and a
        batch still being written; every other abort path loses none.
    robot_every : int
        One 3D pose and one row of the viewer's copies (/view) every this many steps (default 20).
    handle_signals : bool
        Install the SIGTERM/SIGINT handler (see below) while recording.
    exclusive : bool
        Create the file exclusively (``O_EXCL``): if it exists, raise
        :class:`RecordingError` and leave it untouched (what ``smcspo run`` does:
        a recording is never overwritten).
    live : str, optional
        A Rerun gRPC proxy URL (``rerun+http://HOST:PORT/proxy``, a viewer's:
        :class:`~orchestrator.recording.live.LiveViewer`): the same stream goes
        there too while the run runs, sent by Rerun's own network thread; the
        file gets exactly what it gets without it.

    Notes
    -----
    Abort safety. ``with Recorder(...)`` closes on exit with status
    ``completed`` / ``interrupted`` (KeyboardInterrupt) / ``terminated``
    (SystemExit) / ``error: <type>: <message>``. An ``atexit`` hook closes a
    recorder left open. If the interpreter's default SIGTERM/SIGINT handlers
    are in place (and this runs in the main thread), they are replaced while
    a recording is open by one that raises ``SystemExit(143)`` /
    ``KeyboardInterrupt`` at a point where no batch is half-written, so the
    ``finally`` paths flush everything. SIGKILL cannot be caught: everything
    up to the last completed batch (at most ``flush_every`` steps before the
    kill) is in the file, which then has no footer: :func:`read_recording`
    reads it, and :func:`recover_recording` (``smcspo recover FILE``) rewrites
    it with its footer so that ``rerun rrd verify`` accepts it.

    :meth:`log_step` and :meth:`close` must be called from one thread.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        scenario_name: str,
        scenario_text: str,
        joint_names: Sequence[str],
        dt: float,
        metadata: Mapping[str, Any],
        urdf_path: str | os.PathLike[str] | None = None,
        flush_every: int = DEFAULT_FLUSH_EVERY,
        robot_every: int = DEFAULT_ROBOT_EVERY,
        handle_signals: bool = True,
        exclusive: bool = False,
        live: str | None = None,
    ) -> None:
        self._closed = True  # until fully opened (close() and the atexit hook check it)
        self._busy = False
        self._writer_error: BaseException | None = None
        names = tuple(joint_names)
        if not names or not all(isinstance(n, str) and n for n in names):
            raise RecordingError(f"joint_names must be a non-empty sequence of non-empty strings, got {joint_names!r}")
        if len(set(names)) != len(names):
            raise RecordingError(f"joint_names must be unique, got {names!r}")
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise RecordingError(f"dt must be a positive finite number of seconds, got {dt!r}")
        if not isinstance(flush_every, int) or flush_every < 1:
            raise RecordingError(f"flush_every must be an integer >= 1, got {flush_every!r}")
        if not isinstance(robot_every, int) or robot_every < 1:
            raise RecordingError(f"robot_every must be an integer >= 1, got {robot_every!r}")
        if not isinstance(metadata, Mapping):
            raise RecordingError(f"metadata must be a dict, got {type(metadata).__name__}")

        self.path = Path(path)
        self.joint_names = names
        self.n = len(names)
        self.dt = float(dt)
        self.flush_every = flush_every
        self.robot_every = robot_every
        self._last_k: int | None = None
        self._first_k: int | None = None
        self._steps_written = 0
        self._checked_first = False

        blocking = next((a for a in (self.path.parent, *self.path.parent.parents)
                         if a.exists() and not a.is_dir()), None)
        if blocking is not None:
            raise RecordingError(f"cannot create recording file {self.path}: {blocking} is a file, not a folder; "
                                 "pass a --record PATH in a folder (or --no-record)")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            with open(self.path, "xb" if exclusive else "wb"):
                pass
        except FileExistsError as exc:
            raise RecordingError(f"recording file {self.path} already exists and is never overwritten; "
                                 "pass another --record PATH (or --no-record), or move that file away") from exc
        except OSError as exc:
            raise RecordingError(f"cannot create recording file {self.path}: {exc.strerror or exc}; "
                                 "pass another --record PATH or fix the folder's permissions") from exc

        self._robot_joints: tuple[_RobotJoint, ...] = ()
        self._tree = None
        if urdf_path is not None:
            self._tree, self._robot_joints = self._load_urdf(Path(urdf_path))

        rr = _rerun()
        import pyarrow as pa

        _register_atexit()

        self._pa = pa
        self._rr = rr
        self._new_buffers()
        self._get_scalars = operator.attrgetter("k", *STEP_FIELDS)
        self._row_dtype = np.dtype([("f", "<f8", (len(_JOINT_FIELDS) - 1, self.n)), ("sat", "?", (self.n,))])
        self._row_bytes = self._row_dtype.itemsize
        self._get_joint_arrays = operator.attrgetter(*_JOINT_FIELDS)
        self._get_float_arrays = operator.attrgetter(*_JOINT_FIELDS[:-1])
        self._queue: queue.Queue = queue.Queue()
        self._schema = self._build_schema()
        w_exact, w_f32 = len(EXACT_FIELDS) * self.n + 1, len(FLOAT32_FIELDS) * self.n + len(FLOAT32_STEP_FIELDS)
        self._offsets = {w: pa.array(np.arange(0, w * (flush_every + 1), w, dtype=np.int32))
                         for w in (w_exact, w_f32, self.n)}
        self._exact_idx = [_FLOAT_INDEX[f] for f in EXACT_FIELDS]
        self._f32_idx = [_FLOAT_INDEX[f] for f in FLOAT32_FIELDS]
        self._f32_step_idx = [_STEP_INDEX[f] for f in FLOAT32_STEP_FIELDS]

        self.started_utc = _utc_now()
        try:
            self._rec = rr.RecordingStream(APPLICATION_ID, recording_id=uuid.uuid4())
            blueprint = build_blueprint(
                names, robot_name=self._tree.name if self._tree is not None else None,
                robot_eye=robot_view_eye(self._tree) if self._tree is not None else None,
                cost_unit=cost_unit_label(scenario_text, metadata.get("overrides") or ()),
                cycles=cycles_of(scenario_text))
            if live:  # watched live: the same stream also goes to a viewer's gRPC proxy
                self._rec.set_sinks(rr.FileSink(self.path), rr.GrpcSink(live), default_blueprint=blueprint)
            else:
                self._rec.save(self.path, default_blueprint=blueprint)
            self._rec.send_recording_name(f"{scenario_name} {self.started_utc}")
            self._send_properties(scenario_name, scenario_text, metadata)
            self._send_static()
            self._rec.flush()
        except RecordingError:
            raise
        except Exception as exc:  # noqa: BLE001 - the Rerun chokepoint: any SDK failure
            raise RecordingError(f"cannot start recording {self.path} with Rerun {rr.__version__}: {exc}") from exc

        self._writer = threading.Thread(target=self._writer_loop, name=f"smcspo-recorder {self.path.name}",
                                        daemon=True)
        self._writer.start()
        self._closed = False
        _OPEN.add(self)
        if handle_signals:
            _install_signal_handlers()

    # ------------------------------------------------------------------ setup
    def _load_urdf(self, urdf_path: Path):
        rr = _rerun()
        if not urdf_path.is_file():
            raise RecordingError(f"URDF {urdf_path} does not exist; pass the robot's urdf_path or None")
        try:
            tree = rr.urdf.UrdfTree.from_file_path(urdf_path, ROBOT_PATH.lstrip("/"),
                                                   static_transform_entity_path=ROBOT_TF_STATIC_PATH)
        except Exception as exc:  # noqa: BLE001
            raise RecordingError(f"Rerun cannot load URDF {urdf_path}: {exc}") from exc
        by_name = {j.name: j for j in tree.joints()}
        joints = []
        for idx, name in enumerate(self.joint_names):
            j = by_name.get(name)
            if j is None:
                raise RecordingError(
                    f"joint {name!r} is not in URDF {urdf_path} (its joints: {sorted(by_name)}); "
                    "joint_names must be the plant's URDF joint names")
            if j.joint_type not in ("revolute", "continuous", "prismatic"):
                raise RecordingError(f"joint {name!r} of URDF {urdf_path} is {j.joint_type}, not a movable joint")
            axis = np.asarray(j.axis, dtype=float)
            norm = float(np.linalg.norm(axis))
            joints.append(_RobotJoint(
                index=idx, joint_type=j.joint_type, parent_frame=j.parent_link, child_frame=j.child_link,
                origin_xyz=np.asarray(j.origin_xyz, dtype=float), origin_quat=_quat_from_rpy(j.origin_rpy),
                axis=axis / norm if norm > 0 else np.array([0.0, 0.0, 1.0])))
        return tree, tuple(joints)

    def _new_buffers(self) -> None:
        # One batch: the per-joint arrays of each step as raw bytes (a copy, so
        # the caller may reuse its arrays), and the per-step scalars. The full
        # lists go to the writer thread, which turns them into numpy columns.
        # chunks of consecutive steps: ((floats (m, fields, n), saturated (m, n)), float array
        # (m, 1 + len(STEP_FIELDS)) of k, t, latency, wall), copies (the caller may reuse its
        # arrays); log_step adds 1-step chunks, log_steps a StepBlock's worth
        self._batch: list[tuple] = []

    def _batch_steps(self) -> int:
        """Steps in the current batch, read from its chunks (their k column), so that one
        ``append`` is all that changes it: a signal between two statements cannot skew it."""
        b = self._batch
        return int(b[-1][1][-1, 0] - b[0][1][0, 0]) + 1 if b else 0

    def _build_schema(self):
        """The Arrow schema of one batch of steps: the two timelines, :data:`EXACT_PATH` (float64
        Scalars) and :data:`FLOAT32_PATH` (float32 and bool components), as docs/recording.md."""
        pa = self._pa

        def data_field(path: str, component: str, value_type, archetype: bytes | None = None,
                       component_type: bytes | None = None):
            meta = {b"rerun:kind": b"data", b"rerun:entity_path": path.encode(), b"rerun:component": component.encode()}
            if archetype is not None:
                meta[b"rerun:archetype"] = archetype
            if component_type is not None:
                meta[b"rerun:component_type"] = component_type
            return pa.field(f"{path}:{component}", pa.list_(value_type), metadata=meta)

        return pa.schema([
            pa.field("step", pa.int64(), metadata={b"rerun:kind": b"index", b"rerun:index_name": b"step"}),
            pa.field("sim_time", pa.duration("ns"),
                     metadata={b"rerun:kind": b"index", b"rerun:index_name": b"sim_time"}),
            data_field(EXACT_PATH, "Scalars:scalars", pa.float64(), b"rerun.archetypes.Scalars",
                       b"rerun.components.Scalar"),
            data_field(FLOAT32_PATH, FLOAT32_COMPONENT, pa.float32()),
            data_field(FLOAT32_PATH, SATURATED_COMPONENT, pa.bool_())])

    def _send_properties(self, scenario_name: str, scenario_text: str, metadata: Mapping[str, Any]) -> None:
        rr, rec = self._rr, self._rec
        rec.send_property(PROP_RUN, rr.AnyValues(
            schema_version=SCHEMA_VERSION, application=APPLICATION_ID, scenario_name=str(scenario_name),
            joint_names=list(self.joint_names), n_joints=self.n, dt=self.dt, started_utc=self.started_utc,
            rerun_version=rr.__version__, flush_every=self.flush_every, robot_every=self.robot_every,
            has_robot=bool(self._robot_joints)))
        rec.send_property(PROP_SCENARIO, rr.AnyValues(name=str(scenario_name), text=str(scenario_text)))
        try:
            meta_json = json.dumps(dict(metadata), default=_json_default, sort_keys=True)
        except (TypeError, ValueError) as exc:
            raise RecordingError(f"metadata must be JSON-serialisable (str keys): {exc}") from exc
        rec.send_property(PROP_METADATA, rr.AnyValues(json=meta_json, **_property_values(
            {str(k): v for k, v in metadata.items() if str(k) != "json"})))
        commit, dirty = git_commit()
        env = {"python": platform.python_version(), "platform": platform.platform(),
               "git_commit": commit, "git_dirty": dirty}
        env.update({f"version_{k.replace('-', '_')}": v for k, v in package_versions().items()})
        rec.send_property(PROP_ENVIRONMENT, rr.AnyValues(json=json.dumps(env, sort_keys=True), **env))

    def _send_static(self) -> None:
        rr, rec = self._rr, self._rec
        names, colors, widths = [], [], []
        for field in EXACT_FIELDS:
            for j, joint in enumerate(self.joint_names):
                names.append(f"{joint} {field}")
                colors.append(Q_COLOR if field == "q" else Q_REF_COLOR if field == "q_ref" else
                              ES_STYLE["lambda_d"][0] if field == "lambda_d" else JOINT_COLORS[j % len(JOINT_COLORS)])
                widths.append(ES_STYLE["lambda_d"][1] if field == "lambda_d" else 1.5)
        rec.log(EXACT_PATH, rr.SeriesLines(names=names + ["t"], colors=colors + [(0, 0, 0)], widths=widths + [1.0]),
                static=True)
        names, colors, widths = [], [], []
        for field, unit in VIEW_FIELDS:
            for j, joint in enumerate(self.joint_names):
                names.append(f"{joint} {field} ({unit if unit != 'cost unit' else 'cost'})")
                colors.append(Q_COLOR if field == "q" else Q_REF_COLOR if field == "q_ref" else
                              ES_STYLE[field][0] if field in ES_STYLE else JOINT_COLORS[j % len(JOINT_COLORS)])
                widths.append(ES_STYLE[field][1] if field in ES_STYLE else 2.0 if field == "q" else 1.5)
        rec.log(VIEW_PATH, rr.SeriesLines(names=names, colors=colors, widths=widths), static=True)
        if self._tree is not None:
            # the visual model and the static transforms; the collision shapes coincide with the visual
            # ones and the blueprint hides them, so they are not written (about 0.4 MB for the iiwa)
            rec.send_chunks(self._tree.stream().filter(
                content=f"+ /** - {ROBOT_PATH}/{self._tree.name}/collision_geometries/**"))

    # ------------------------------------------------------------------- API
    def log_faults(self, faults: Sequence[Mapping[str, Any]]) -> None:
        """Log the run's timed faults on the timeline, each as its own entity under ``/faults``.

        ``faults``: :func:`orchestrator.runtime.faults.fault_summary` entries (``name``,
        ``first_step``, ``last_step``, ``signal``, ``kind``, ``value``, ``joint``). Call before
        the first step.
        """
        rr, rec = self._rr, self._rec
        try:
            for i, f in enumerate(faults):
                base = f"{FAULTS_PATH}/{i}_{f['name']}"
                rec.log(f"{base}/active", rr.SeriesLines(names=f"{f['name']} active"), static=True)
                k0, k1 = f.get("first_step"), f.get("last_step")
                if k0 is None:
                    steps, values = np.array([0]), np.array([0.0])
                else:
                    ends = {k1 + 1} if f.get("t_end") is not None else set()  # None: to the end of the run
                    steps = np.array(sorted({0, max(0, k0 - 1), k0, k1} | ends))
                    values = ((steps >= k0) & (steps <= k1)).astype(float)
                t_ns = np.round(steps * self.dt * 1e9).astype(np.int64).astype("timedelta64[ns]")
                rec.send_columns(f"{base}/active",
                                 indexes=[rr.TimeColumn("step", sequence=steps),
                                          rr.TimeColumn("sim_time", duration=t_ns)],
                                 columns=rr.Scalars.columns(scalars=values))
                if k0 is None:
                    continue
                what = (f"{f['signal']} joint {f['joint']}: {f['kind']}"
                        + ("" if f['kind'] == "stuck" else f" {f['value']:g}"))
                edges = [(k0, f"fault on: {what}")] + [(k1 + 1, f"fault off: {what}") for _ in ends]
                for k, text in edges:
                    rec.set_time("step", sequence=int(k))
                    rec.set_time("sim_time", duration=float(k * self.dt))
                    rec.log(f"{base}/event", rr.TextLog(text, level="WARN"))
                rec.reset_time()
        except Exception as exc:  # noqa: BLE001 - the Rerun chokepoint
            raise RecordingError(f"cannot record the faults in {self.path}: {exc}") from exc

    def log_cycle(self, index: int, k_end: int, cost: float, lambda_d: float) -> None:
        """One point per completed cycle of a periodic task (:mod:`.cycles`): ``/cycles/cost`` (the
        cycle's mean ES cost) and ``/cycles/lambda_d`` (1/s) at the cycle's last step ``k_end``, also on
        the ``cycle`` timeline (``index + 1``)."""
        rr, rec = self._rr, self._rec
        try:
            if not getattr(self, "_cycles_named", False):
                for name in ("cost", "lambda_d"):
                    rec.log(f"{CYCLES_PATH}/{name}", rr.SeriesLines(names=f"cycle {name}"),
                            rr.SeriesPoints(names=f"cycle {name}", marker_sizes=4.0), static=True)
                self._cycles_named = True
            idx = [rr.TimeColumn("step", sequence=[int(k_end)]),
                   rr.TimeColumn("sim_time", duration=np.array([round(k_end * self.dt * 1e9)],
                                                               dtype="timedelta64[ns]")),
                   rr.TimeColumn("cycle", sequence=[int(index) + 1])]
            for name, value in (("cost", cost), ("lambda_d", lambda_d)):
                rec.send_columns(f"{CYCLES_PATH}/{name}", indexes=idx, columns=rr.Scalars.columns(scalars=[value]))
        except Exception as exc:  # noqa: BLE001 - the Rerun chokepoint
            raise RecordingError(f"cannot record cycle {index + 1} in {self.path}: {exc}") from exc

    @property
    def steps_logged(self) -> int:
        """Steps given to :meth:`log_step` so far (written or still buffered)."""
        return self._steps_written + self._batch_steps()

    @property
    def closed(self) -> bool:
        return self._closed

    def log_step(self, record: StepRecord) -> None:
        """Buffer step ``record.k``: a copy of its arrays' bytes into the current batch, no Rerun call.

        Every ``flush_every`` steps the batch is handed to the writer thread
        (which builds the Arrow record batch and sends it to the file) and a
        new one is started. The caller may reuse its arrays afterwards.

        Raises
        ------
        RecordingError
            The recorder is closed or its writer failed, the step is not the one
            after the previous one (no step may be skipped, repeated or
            reordered), or (first step only) an array has the wrong shape.
        """
        if self._closed:
            raise RecordingError(f"recording {self.path} is closed; step {record.k} not recorded")
        k = record.k
        if self._last_k is None:
            self._check_first(record)
        elif k != self._last_k + 1:
            raise RecordingError(f"recording {self.path}: step {k} follows step {self._last_k}; "
                                 "steps must be logged once each, in order")
        row = b"".join(map(_tobytes, self._get_joint_arrays(record)))
        if len(row) != self._row_bytes:
            raise RecordingError(f"recording {self.path}: step {k} has per-joint arrays of the wrong size or "
                                 f"dtype (expected float64 of shape ({self.n},), saturated bool)")
        d = np.frombuffer(row, dtype=self._row_dtype)  # the 1-step chunk log_steps would make
        sc = np.array([self._get_scalars(record)], dtype=float)
        self._batch.append(((d["f"], d["sat"]), sc))  # one append: a step is in the batch or not
        self._last_k = k
        if self._batch_steps() == self.flush_every:
            self._hand_off()

    def log_steps(self, block: StepBlock) -> None:
        """Buffer the steps of ``block`` (``k0 .. k0+m-1``): :meth:`log_step` for many steps at once.

        The same file as logging each of its records with :meth:`log_step`
        (tested); one numpy copy per field instead of Python work per step.
        Raises as :meth:`log_step` (also for a field of the wrong shape or dtype).
        """
        if self._closed:
            raise RecordingError(f"recording {self.path} is closed; steps from {block.k0} not recorded")
        m = len(block)
        if m == 0:
            return
        k0 = block.k0
        if self._last_k is not None and k0 != self._last_k + 1:
            raise RecordingError(f"recording {self.path}: step {k0} follows step {self._last_k}; "
                                 "steps must be logged once each, in order")
        floats = self._get_float_arrays(block)
        sat = block.saturated
        try:
            ok = ({a.dtype for a in floats} == _F8_SET and isinstance(sat, np.ndarray) and sat.dtype == np.bool_
                  and sat.shape == (m, self.n))
            fb = np.concatenate(floats, axis=1).reshape(m, len(floats), self.n) if ok else None  # a copy
        except (AttributeError, ValueError):
            ok = False
        if not ok or fb.shape != (m, len(floats), self.n):
            for name in _JOINT_FIELDS:  # name the first bad field
                arr = getattr(block, name)
                want = np.bool_ if name in _BOOL_FIELDS else np.float64
                if not isinstance(arr, np.ndarray) or arr.shape != (m, self.n) or arr.dtype != want:
                    got = f"{type(arr).__name__} {getattr(arr, 'dtype', '')} of shape {np.shape(arr)}"
                    raise RecordingError(f"StepBlock.{name} is {got}, expected a {np.dtype(want).name} array "
                                         f"of shape ({m}, {self.n}) for joints {self.joint_names}")
            raise RecordingError(  # pragma: no cover
                f"StepBlock from step {k0}: per-joint arrays of inconsistent shapes")
        if self._last_k is None:
            self._first_k = k0
        sat = sat.copy()
        sc = np.empty((m, 1 + len(STEP_FIELDS)))
        sc[:, 0] = np.arange(k0, k0 + m)
        sc[:, 1], sc[:, 2], sc[:, 3] = block.t, block.exchange_latency_s, block.step_wall_s
        i = 0
        while i < m:  # batches of exactly flush_every steps, as log_step makes them
            take = min(m - i, self.flush_every - self._batch_steps())
            self._batch.append(((fb[i:i + take], sat[i:i + take]), sc[i:i + take]))
            i += take
            self._last_k = k0 + i - 1
            if self._batch_steps() == self.flush_every:
                self._hand_off()

    def _check_first(self, record: StepRecord) -> None:
        for name in _JOINT_FIELDS:
            arr = getattr(record, name)
            want = np.bool_ if name in _BOOL_FIELDS else np.float64
            if not isinstance(arr, np.ndarray) or arr.shape != (self.n,) or arr.dtype != want:
                got = (f"{type(arr).__name__} {getattr(arr, 'dtype', '')} of shape {np.shape(arr)}")
                raise RecordingError(f"StepRecord.{name} is {got}, expected a {np.dtype(want).name} array of "
                                     f"shape ({self.n},) for joints {self.joint_names}")
        self._first_k = record.k

    def _hand_off(self) -> None:
        """Give the filled buffers to the writer thread and start fresh ones."""
        if self._writer_error is not None:
            raise RecordingError(f"writing {self.path} failed: {self._writer_error}") from self._writer_error
        m = self._batch_steps()
        if m == 0:
            return
        was_busy, self._busy = self._busy, True  # a signal now would hand the batch off twice
        try:
            self._queue.put(self._batch)
            self._steps_written += m
            self._new_buffers()
        finally:
            self._busy = was_busy
        if _PENDING_SIGNAL and not _busy():
            _raise_for_signal(_PENDING_SIGNAL.pop())

    def flush(self) -> None:
        """Write every buffered step to the file now and wait until it is written."""
        if self._closed:
            return
        self._hand_off()
        self._queue.join()
        if self._writer_error is not None:
            raise RecordingError(f"writing {self.path} failed: {self._writer_error}") from self._writer_error
        try:
            self._rec.flush()
        except Exception as exc:  # noqa: BLE001
            raise RecordingError(f"cannot flush recording {self.path}: {exc}") from exc

    def _writer_loop(self) -> None:
        while True:
            item = self._queue.get()
            try:
                if item is None:
                    return
                if self._writer_error is None:
                    self._send_batch(item)
            except BaseException as exc:  # noqa: BLE001 - reported to the logging thread
                self._writer_error = exc
            finally:
                self._queue.task_done()

    def _send_batch(self, batch: list[tuple]) -> None:
        """Build one Arrow record batch of the buffered steps and send it (writer thread); the
        viewer's copies (:data:`VIEW_PATH`) and the 3D poses every ``robot_every`` steps."""
        pa = self._pa
        rows, scalars = zip(*batch)
        jb = np.concatenate([f for f, _ in rows])           # (m, fields, n)
        sat = np.concatenate([b for _, b in rows])          # (m, n) bool
        m = len(jb)
        sc = np.concatenate(scalars)                        # (m, 1 + len(STEP_FIELDS)): k (exact), t, ...
        k = sc[:, 0].astype(np.int64)
        t = sc[:, _STEP_INDEX["t"]]
        t_ns = np.round(t * 1e9).astype(np.int64)
        exact = np.concatenate([jb[:, self._exact_idx].reshape(m, -1), t[:, None]], axis=1)
        f32 = np.concatenate([jb[:, self._f32_idx].reshape(m, -1), sc[:, self._f32_step_idx]],
                             axis=1).astype(np.float32)

        def lists(vals: np.ndarray):
            return pa.ListArray.from_arrays(self._offsets[vals.shape[1]].slice(0, m + 1), pa.array(vals.reshape(-1)))

        cols = [pa.array(k), pa.array(t_ns.astype("timedelta64[ns]")), lists(exact), lists(f32), lists(sat)]
        try:
            self._rec.send_record_batch(pa.RecordBatch.from_arrays(cols, schema=self._schema))
            sel = np.flatnonzero(k % self.robot_every == 0)
            if sel.size:
                self._send_view(k[sel], t_ns[sel], jb[sel])
                if self._robot_joints:
                    self._send_robot(k[sel], t_ns[sel], jb[sel, _FLOAT_INDEX["q"]])
            # Start writing this batch to the file now (non-blocking): bounds what a SIGKILL loses.
            self._rec.flush(timeout_sec=0.0)
        except Exception as exc:  # noqa: BLE001 - the Rerun chokepoint
            raise RecordingError(f"cannot write steps {int(k[0])}..{int(k[-1])} to {self.path}: {exc}") from exc

    def _send_view(self, k: np.ndarray, t_ns: np.ndarray, jb: np.ndarray) -> None:
        """The viewer's copies (:data:`VIEW_FIELDS`) of the steps ``k`` (every ``robot_every``-th)."""
        rr = self._rr
        q, q_ref = jb[:, _FLOAT_INDEX["q"]], jb[:, _FLOAT_INDEX["q_ref"]]
        values = {"q": np.rad2deg(q), "q_ref": np.rad2deg(q_ref), "error": np.rad2deg(q - q_ref)}
        view = np.concatenate([values[f] if f in values else jb[:, _FLOAT_INDEX[f]] for f, _ in VIEW_FIELDS], axis=1)
        self._rec.send_columns(
            VIEW_PATH, indexes=[rr.TimeColumn("step", sequence=k),
                                rr.TimeColumn("sim_time", duration=t_ns.astype("timedelta64[ns]"))],
            columns=rr.Scalars.columns(scalars=view.reshape(-1)).partition([view.shape[1]] * len(k)))

    def _send_robot(self, k: np.ndarray, t_ns: np.ndarray, qs: np.ndarray) -> None:
        rr = self._rr
        nj = len(self._robot_joints)
        trans = np.empty((len(k), nj, 3))
        quats = np.empty((len(k), nj, 4))
        for c, joint in enumerate(self._robot_joints):
            trans[:, c], quats[:, c] = joint.transforms(qs[:, joint.index])
        self._rec.send_columns(
            ROBOT_JOINTS_PATH,
            indexes=[rr.TimeColumn("step", sequence=np.repeat(k, nj)),
                     rr.TimeColumn("sim_time", duration=np.repeat(t_ns, nj).astype("timedelta64[ns]"))],
            columns=rr.Transform3D.columns(
                translation=trans.reshape(-1, 3), quaternion=quats.reshape(-1, 4),
                parent_frame=[j.parent_frame for j in self._robot_joints] * len(k),
                child_frame=[j.child_frame for j in self._robot_joints] * len(k)))

    def close(self, status: str = "completed") -> None:
        """Write every buffered step, record the end-of-run status, finalise the file.

        Idempotent. ``status`` is stored in the ``end`` property (``completed``,
        ``interrupted``, ``terminated (...)``, ``aborted: ...``, ``error: ...``).
        A SIGTERM/SIGINT arriving meanwhile is raised once the file is complete.
        """
        if self._closed:
            return
        self._busy = True
        error: BaseException | None = None
        try:
            try:
                self._hand_off()
            except RecordingError as exc:
                error = exc
            self._queue.put(None)
            self._writer.join()
            self._closed = True
            if error is None and self._writer_error is not None:
                error = self._writer_error
            self._rec.send_property(PROP_END, self._rr.AnyValues(
                status=str(status) if error is None else f"{status}; recording error: {error}",
                steps=self._steps_written,
                first_k=-1 if self._first_k is None else self._first_k,
                last_k=-1 if self._last_k is None else self._last_k, closed_utc=_utc_now()))
            self._rec.flush()
            self._rec.disconnect()  # drops the file sink: writes the footer
        except Exception as exc:  # noqa: BLE001
            raise RecordingError(f"cannot finalise recording {self.path}: {exc}") from exc
        finally:
            self._closed = True
            self._busy = False
            _OPEN.discard(self)
            _restore_signal_handlers()
        if error is not None:
            raise RecordingError(f"writing {self.path} failed: {error}") from error
        if _PENDING_SIGNAL and not _busy():
            _raise_for_signal(_PENDING_SIGNAL.pop())

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            status = "completed"
        elif issubclass(exc_type, KeyboardInterrupt):
            status = "interrupted"
        elif issubclass(exc_type, SystemExit):
            status = f"terminated (exit code {getattr(exc, 'code', None)})"
        else:
            status = f"error: {exc_type.__name__}: {exc}"
        self.close(status=status)


def open_sink(scn, path: str | None, run_id: str, mode: str, extra_metadata: dict | None = None,
              own_process: bool = False, live: str | None = None):
    """A :class:`Recorder` of a run of ``scn`` to ``path`` behind a BackgroundSink (None when ``path`` is None).

    ``mode`` ("in-process", "distributed", ...) goes into the recording's run
    metadata, and so does ``extra_metadata`` (``smcspo rerun`` names its source
    recording and the changes there), the scenario's imperfections and faults.
    ``own_process`` (real-time runs): the recorder runs in a child process
    (:class:`~orchestrator.recording.process_sink.ProcessSink`), the same file.
    ``live``: a Rerun gRPC proxy URL (:class:`~orchestrator.recording.live.LiveViewer`) the
    recorder streams to as well, from its own thread or process, off the step path.
    """
    if path is None:
        return None
    from smcspo.orchestrator.runtime.protocol import PROTOCOL_VERSION

    meta = {"protocol_version": PROTOCOL_VERSION, "run_id": run_id, "mode": mode, "plant": scn.plant_kind,
            "robot": scn.robot, "dt": scn.dt, "n_steps": scn.n_steps, "overrides": list(scn.overrides),
            "scenario_source": scn.source, **(extra_metadata or {})}
    if scn.robot_sha256:  # a URDF arm: replay and rerun check the file is the one that ran
        meta["robot_urdf_sha256"] = scn.robot_sha256
    if scn.imperfections is not None:
        meta["imperfections"] = scn.imperfections.as_dict()
    if scn.faults:
        meta["faults"] = [f.as_dict() for f in scn.faults]
    kwargs = dict(scenario_name=scn.name, scenario_text=scn.text, joint_names=tuple(scn.joint_names),
                  dt=scn.dt, metadata=meta, urdf_path=scn.urdf_path, exclusive=True, live=live)
    from smcspo.orchestrator.recording.cycles import cycle_layout

    cycles = cycle_layout(scn)
    faults = None
    if scn.faults:
        from smcspo.orchestrator.runtime.faults import fault_summary
        faults = fault_summary(scn.faults, scn.dt, scn.n_steps)
    if own_process:
        import functools

        from smcspo.orchestrator.recording.process_sink import ProcessSink
        return ProcessSink(functools.partial(build_recorder, path, kwargs, faults, cycles=cycles), path)
    from smcspo.orchestrator.runtime.orchestrator import BackgroundSink
    return BackgroundSink(build_recorder(path, kwargs, faults, cycles=cycles))


def build_recorder(path, kwargs: dict, faults=None, handle_signals: bool = True, cycles=None):
    """``Recorder(path, **kwargs)``, with the run's faults logged (``open_sink``'s recorder); with
    ``cycles = (k0, M, joint)`` behind a :class:`~.cycles.CycleSink` (one point per cycle)."""
    rec = Recorder(path, handle_signals=handle_signals, **kwargs)
    if faults:
        rec.log_faults(faults)
    if cycles is not None:
        from smcspo.orchestrator.recording.cycles import CycleSink
        return CycleSink(rec, *cycles)
    return rec
