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

import json
import math
import operator
import os
import platform
import queue
import threading
import uuid
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from smcspo.common.errors import RecordingError
from smcspo.orchestrator.recording.abort import (_OPEN, _PENDING_SIGNAL, _busy, _install_signal_handlers,
                                                 _raise_for_signal, _register_atexit, _restore_signal_handlers)
from smcspo.orchestrator.recording.batches import batch_columns, batch_schema, send_view
from smcspo.orchestrator.recording.faults_view import send_fault
from smcspo.orchestrator.recording.robot_view import (_RobotJoint, build_blueprint, load_robot, robot_view_eye,
                                                      send_robot_transforms, series_lines)
from smcspo.orchestrator.recording.schema import (_BOOL_FIELDS, _F8_SET, _FLOAT_INDEX, _JOINT_FIELDS, _STEP_INDEX,
                                                  APPLICATION_ID, CYCLES_PATH, DEFAULT_FLUSH_EVERY, DEFAULT_ROBOT_EVERY,
                                                  EXACT_FIELDS, EXACT_PATH, FLOAT32_FIELDS, FLOAT32_STEP_FIELDS,
                                                  PROP_END, PROP_ENVIRONMENT, PROP_METADATA, PROP_RUN, PROP_SCENARIO,
                                                  ROBOT_PATH, SCHEMA_VERSION, STEP_FIELDS, VIEW_PATH, _json_default,
                                                  _property_values, _rerun, _tobytes, _utc_now, cost_unit_label,
                                                  cycles_of, git_commit, package_versions)
from smcspo.orchestrator.runtime.records import StepBlock, StepRecord


def _checked_arguments(joint_names, dt, flush_every, robot_every, metadata) -> tuple[str, ...]:
    """The joint names as a tuple, after checking every argument of :class:`Recorder` that is data."""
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
    return names


def _create_file(path: Path, exclusive: bool) -> None:
    """Create the (empty) recording file, its folders too; never overwrite one with ``exclusive``."""
    blocking = next((a for a in (path.parent, *path.parent.parents) if a.exists() and not a.is_dir()), None)
    if blocking is not None:
        raise RecordingError(f"cannot create recording file {path}: {blocking} is a file, not a folder; "
                             "pass a --record PATH in a folder (or --no-record)")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "xb" if exclusive else "wb"):
            pass
    except FileExistsError as exc:
        raise RecordingError(f"recording file {path} already exists and is never overwritten; "
                             "pass another --record PATH (or --no-record), or move that file away") from exc
    except OSError as exc:
        raise RecordingError(f"cannot create recording file {path}: {exc.strerror or exc}; "
                             "pass another --record PATH or fix the folder's permissions") from exc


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
        names = _checked_arguments(joint_names, dt, flush_every, robot_every, metadata)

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

        _create_file(self.path, exclusive)

        self._robot_joints: tuple[_RobotJoint, ...] = ()
        self._tree = None
        if urdf_path is not None:
            self._tree, self._robot_joints = load_robot(Path(urdf_path), self.joint_names)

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
        self._open_stream(scenario_name, scenario_text, metadata, live)

        self._writer = threading.Thread(target=self._writer_loop, name=f"smcspo-recorder {self.path.name}",
                                        daemon=True)
        self._writer.start()
        self._closed = False
        _OPEN.add(self)
        if handle_signals:
            _install_signal_handlers()

    # ------------------------------------------------------------------ setup
    def _open_stream(self, scenario_name: str, scenario_text: str, metadata: Mapping[str, Any],
                     live: str | None) -> None:
        """Open the Rerun stream to the file (and, ``live``, to a viewer) with the blueprint, and write
        the recording properties and the static entities."""
        rr, names = self._rr, self.joint_names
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
        """The Arrow schema of one batch of steps (:func:`.batches.batch_schema`)."""
        return batch_schema(self._pa)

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
        exact_lines, view_lines = series_lines(rr, self.joint_names)
        rec.log(EXACT_PATH, exact_lines, static=True)
        rec.log(VIEW_PATH, view_lines, static=True)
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
        try:
            for i, f in enumerate(faults):
                send_fault(self._rr, self._rec, i, f, self.dt)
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
        k, t_ns, jb, record_batch = batch_columns(self._pa, self._schema, self._offsets, batch, self._exact_idx,
                                                  self._f32_idx, self._f32_step_idx)
        try:
            self._rec.send_record_batch(record_batch)
            sel = np.flatnonzero(k % self.robot_every == 0)
            if sel.size:
                send_view(self._rr, self._rec, k[sel], t_ns[sel], jb[sel])
                if self._robot_joints:
                    send_robot_transforms(self._rr, self._rec, self._robot_joints, k[sel], t_ns[sel],
                                          jb[sel, _FLOAT_INDEX["q"]])
            # Start writing this batch to the file now (non-blocking): bounds what a SIGKILL loses.
            self._rec.flush(timeout_sec=0.0)
        except Exception as exc:  # noqa: BLE001 - the Rerun chokepoint
            raise RecordingError(f"cannot write steps {int(k[0])}..{int(k[-1])} to {self.path}: {exc}") from exc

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
