"""The Python API: run a scenario, read a recording, sweep, from a script or a notebook.

Everything here is re-exported by the package itself (``import smcspo``;
``smcspo.run``, ``smcspo.Run``, ...) and documented in ``docs/api.md``, whose
examples the tests execute. The functions do what the command line does, with
the same checks and the same messages: a bad scenario, key, value or file
raises the project's exception (:class:`~common.errors.ScenarioError`,
:class:`~common.errors.RecordingError`, ... all :class:`~common.errors.SmcspoError`)
with the text ``smcspo run`` would print after ``error:``.

- :func:`load_scenario`: a scenario by name or path, with overrides as a dict;
- :func:`run`: run it (in-process or distributed over Zenoh, real time or not,
  recorded to a file or not, optionally watched live) and get a :class:`Run`;
- :func:`read_recording`: the same :class:`Run` from an ``.rrd`` file;
- :func:`sweep`: a parameter sweep on Dask, its results as a pandas DataFrame.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from smcspo.common.errors import ScenarioError

#: Unit of each signal of a :class:`Run` ("" for dimensionless and bool; ``cost`` and
#: ``cost_hp`` carry the unit of the scenario's cost, see ``Run.cost_unit``).
from smcspo.orchestrator.recording.export import SIGNAL_UNITS as UNITS  # noqa: E402

MODES = ("in-process", "distributed")


def _overrides(set: Mapping[str, Any] | None, plant: str | None = None, robot: str | None = None,
               realtime: bool = False) -> list[str]:
    """``table.key=value`` strings (what ``--set`` takes) from the keyword arguments."""
    from smcspo.orchestrator.recording.export import toml_literal

    out: list[str] = []
    if plant is not None:
        out.append(f"plant.kind={toml_literal(str(plant))}")
    if robot is not None:
        from smcspo.plant.robots import PYBULLET_DATA_PREFIX, is_urdf_spec

        robot = os.fspath(robot)
        if is_urdf_spec(robot):
            spec = robot if robot.startswith(PYBULLET_DATA_PREFIX) else str(Path(robot).resolve())
            out.append(f"robot.urdf={toml_literal(spec)}")
        else:
            out.append(f"robot.name={toml_literal(robot)}")
    if realtime:
        out.append("runtime.realtime=true")
    if set is not None:
        if not isinstance(set, Mapping):
            raise ScenarioError(f"set= takes a dict of scenario keys, e.g. {{'time.duration': 1.0}}; "
                                f"got {type(set).__name__}")
        for key, value in set.items():
            if not isinstance(key, str) or "." not in key:
                raise ScenarioError(f"set: key {key!r} must be 'table.key' (e.g. 'time.duration'); "
                                    "`smcspo scenarios --keys` lists them")
            out.append(f"{key}={toml_literal(value)}")
    return out


def load_scenario(name_or_path: str | os.PathLike[str] = "default", set: Mapping[str, Any] | None = None, *,
                  plant: str | None = None, robot: str | None = None):
    """A checked :class:`~orchestrator.runtime.scenario_model.Scenario`.

    Parameters
    ----------
    name_or_path : str or path
        A shipped scenario's name (``smcspo scenarios`` lists them) or a TOML file.
    set : dict, optional
        Scenario keys to override, ``{"time.duration": 1.0, "controller.es_enabled": False}``
        (what ``--set table.key=value`` does).
    plant, robot : str, optional
        As ``--plant`` and ``--robot`` (``robot`` also takes a ``.urdf`` path).

    Raises
    ------
    ScenarioError
        Unknown scenario, key or value, with the CLI's message.
    """
    from smcspo.orchestrator.runtime.scenario import check_scenario_runs
    from smcspo.orchestrator.runtime.scenario import load_scenario as _load

    scn = _load(os.fspath(name_or_path), _overrides(set, plant, robot))
    check_scenario_runs(scn)
    return scn


def _scenario(scenario, plant, robot, set, realtime):
    """The scenario to run: loaded from a name/path, or a Scenario with the extra overrides applied."""
    from smcspo.orchestrator.runtime.scenario import check_scenario_runs
    from smcspo.orchestrator.runtime.scenario import load_scenario as _load

    extra = _overrides(set, plant, robot, realtime)
    if hasattr(scenario, "source") and hasattr(scenario, "overrides"):
        if not extra:
            return scenario
        scn = _load(scenario.source, [*scenario.overrides, *extra])
    else:
        scn = _load(os.fspath(scenario), extra)
    check_scenario_runs(scn)
    return scn


class Run:
    """One run: its summary and every recorded signal per step as numpy arrays.

    Attributes
    ----------
    summary : dict
        What ``smcspo run --json`` prints (``status``, ``steps``, ``trajectory_sha256``,
        per-joint figures under ``joints``, ...). From :func:`read_recording`: the
        identity and status the file holds (``run_id``, ``scenario``, ``status``, ``steps``,
        ``trajectory_sha256``, ``joints`` with the same per-joint figures as ``smcspo report``).
    recording : pathlib.Path or None
        The ``.rrd`` file, if the run was recorded to one.
    joint_names : tuple of str
        The plant's joints, in joint order (the column order of every per-joint array).
    dt : float
        Sample time, s.
    k : numpy.ndarray, shape (N,)
        Step numbers; ``t`` (s) is the simulated time of each step.

    Each signal is an attribute (``run.q``, ``run.tau``, ...) and an item
    (``run["q"]``): per-joint ones have shape ``(N, n)``, per-step ones ``(N,)``;
    :data:`UNITS` (``Run.units``) gives each one's unit. The signals:
    ``q``, ``q_ref``, ``e`` (= ``q - q_ref``, also as ``error``), ``qd``, ``qd_ref``,
    ``qdd_ref``, ``tau_cmd`` (the law's torque before the limit), ``tau`` (sent),
    ``tau_applied`` (what the plant applied), ``saturated``, ``xhat1``, ``xhat2``,
    ``xhat3``, ``psi_hat``, ``s_hat``, ``lambda_d``, ``lambda_hat``, ``cost``,
    ``cost_hp``, ``t``, ``exchange_latency_s``, ``step_wall_s``.
    """

    units = UNITS

    def __init__(self, summary: dict, recorded):
        self.summary = summary
        self._rec = recorded
        self.recording = None if recorded is None or getattr(recorded, "_temporary", False) else Path(recorded.path)
        self.joint_names = tuple(recorded.joint_names) if recorded is not None else ()
        self.dt = float(recorded.dt) if recorded is not None else float(summary.get("dt", 0.0))
        self.k = recorded.k if recorded is not None else np.empty(0, dtype=np.int64)
        self.signals: dict[str, np.ndarray] = dict(recorded.signals) if recorded is not None else {}
        if "error" in self.signals:
            self.signals.setdefault("e", self.signals["error"])

    # ------------------------------------------------------------------ identity
    @property
    def status(self) -> str:
        """``completed``, or why the run stopped (``aborted: ...``)."""
        return str(self.summary.get("status", ""))

    @property
    def ok(self) -> bool:
        return self.status == "completed"

    @property
    def trajectory_sha256(self) -> str:
        return str(self.summary.get("trajectory_sha256", ""))

    @property
    def n_steps(self) -> int:
        return int(self.k.shape[0])

    @property
    def cost_unit(self) -> str:
        """Unit of ``cost`` and ``cost_hp`` (that of the scenario's ES cost)."""
        if self._rec is None:
            return ""
        from smcspo.orchestrator.recording.schema import cost_unit_label

        return cost_unit_label(self._rec.scenario_text, self._rec.metadata.get("overrides") or ())

    # ------------------------------------------------------------------ signals
    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.signals[name]
        except KeyError:
            raise KeyError(f"no signal {name!r}; the signals are {', '.join(sorted(self.signals))}") from None

    def __getattr__(self, name: str) -> np.ndarray:
        signals = self.__dict__.get("signals", {})
        if name in signals:
            return signals[name]
        raise AttributeError(f"{type(self).__name__!r} has no attribute {name!r} (signals: "
                             f"{', '.join(sorted(signals))})")

    def __repr__(self) -> str:
        return (f"<smcspo.Run {self.summary.get('scenario', '')!s} {self.status!r}: {self.n_steps} steps of "
                f"{len(self.joint_names)} joints, recording={str(self.recording) if self.recording else None}>")

    def to_pandas(self):
        """The per-step table of ``smcspo export``: ``k``, ``t [s]``, then ``signal.joint [unit]`` per
        joint, then the per-step signals; a :class:`pandas.DataFrame`."""
        import pandas as pd

        from smcspo.orchestrator.recording.export import recording_columns

        if self._rec is None:
            return pd.DataFrame()
        cols = recording_columns(self._rec)
        return pd.DataFrame({c.name: np.asarray(c.values) for c in cols})


def _recording_summary(recorded) -> dict:
    """The summary of a run read from its file (identity, status, per-joint figures)."""
    import hashlib

    from dataclasses import asdict

    from smcspo.orchestrator.recording.report import run_metrics

    q = np.ascontiguousarray(recorded.signals["q"], dtype="<f8")
    summary = {
        "scenario": recorded.scenario_name,
        "run_id": recorded.metadata.get("run_id", recorded.run.get("run_id")),
        "mode": recorded.metadata.get("mode"),
        "plant": recorded.metadata.get("plant"),
        "robot": recorded.metadata.get("robot"),
        "status": recorded.status if recorded.status is not None else "unknown (the recording has no end)",
        "steps": recorded.n_steps,
        "dt": recorded.dt,
        "sim_time_s": recorded.n_steps * recorded.dt,
        "trajectory_sha256": hashlib.sha256(q.tobytes()).hexdigest(),
        "recording": str(recorded.path),
    }
    if recorded.n_steps:
        summary["joints"] = [asdict(m) for m in run_metrics(recorded)]
    return summary


def read_recording(path: str | os.PathLike[str]) -> Run:
    """The :class:`Run` recorded in ``path`` (an smcspo ``.rrd``), as :func:`run` returns it.

    Raises
    ------
    RecordingError
        Not a file, not an smcspo recording, or one of another schema version (the CLI's message).
    """
    from smcspo.orchestrator.recording.reader import read_recording as _read

    recorded = _read(path)
    return Run(_recording_summary(recorded), recorded)


def run(scenario="default", *, plant: str | None = None, robot: str | None = None,
        set: Mapping[str, Any] | None = None, record: str | os.PathLike[str] | None = None,
        mode: str = "in-process", realtime: bool = False, view: bool = False, web: bool = False,
        web_port: int = 9090) -> Run:
    """Run a scenario to its end and return the :class:`Run`.

    Parameters
    ----------
    scenario : str, path or Scenario
        A shipped name, a TOML file, or what :func:`load_scenario` returned.
    plant, robot, set
        As in :func:`load_scenario` (``--plant``, ``--robot``, ``--set``).
    record : path, optional
        Keep the recording in this ``.rrd`` file (never overwritten). Without it the run
        is recorded to a temporary file that is read back and deleted.
    mode : "in-process" or "distributed"
        All participants on threads of this process (``smcspo run --in-process``), or the
        plant and the controller as processes over Zenoh on loopback (``smcspo run``). Both
        give the same trajectory, bit for bit.
    realtime : bool
        Release each step at its wall-clock slot (``--realtime``).
    view, web, web_port
        Watch the run live (``--view``, ``--web``, ``--web-port``); the web viewer is stopped
        when the run ends (the recording has the run).

    A run that stops early (a participant failed, a deadline was missed) is returned,
    with :attr:`Run.ok` false and the reason in :attr:`Run.status`.

    Raises
    ------
    ScenarioError, RecordingError, ...
        Bad input, with the message ``smcspo run`` prints.
    """
    import argparse

    from smcspo.orchestrator.commands.run import new_run_id, open_sink
    from smcspo.orchestrator.recording.reader import read_recording as _read
    from smcspo.orchestrator.runtime.runs import run_in_process_scenario, run_summary

    if mode not in MODES:
        raise ScenarioError(f"mode {mode!r}: use one of {', '.join(MODES)}")
    scn = _scenario(scenario, plant, robot, set, realtime)
    realtime = bool(realtime or scn.realtime)
    run_id = new_run_id(scn.name)
    tmp_dir = None
    if record is None:
        tmp_dir = tempfile.TemporaryDirectory(prefix="smcspo-run-")
        rec_path = os.path.join(tmp_dir.name, f"{run_id}.rrd")
    else:
        rec_path = os.fspath(record)
    viewer = None
    try:
        args = argparse.Namespace(view=view, web=web, web_port=web_port, command="run")
        if view or web:
            from smcspo.orchestrator.commands.run import start_viewer
            viewer = start_viewer(args, rec_path)
        live = getattr(args, "live_url", None)
        if realtime:
            from smcspo.orchestrator.runtime.pacer import enter_realtime
            enter_realtime()
        try:
            if mode == "in-process":
                sink = open_sink(scn, rec_path, run_id, "in-process", realtime=realtime, live=live)
                result = run_in_process_scenario(scn, run_id, sink, None, realtime)
                extra = None
            else:
                result, codes = _distributed(scn, run_id, rec_path, realtime, live)
                extra = {"participant_exit": codes} if codes else None
        finally:
            if realtime:
                from smcspo.orchestrator.runtime.pacer import leave_realtime
                leave_realtime()
        summary = run_summary(result, scn, mode, None if record is None else rec_path, realtime, extra)
        recorded = _read(rec_path)
        if record is None:
            recorded._temporary = True
            summary["recording_off"] = "record=None: recorded to a temporary file, read back and deleted"
        return Run(summary, recorded)
    finally:
        if viewer is not None:
            viewer.stop()
        if tmp_dir is not None:
            tmp_dir.cleanup()


def _distributed(scn, run_id: str, rec_path: str, realtime: bool, live: str | None):
    """``smcspo run``'s distributed run (plant and controller processes over Zenoh on loopback)."""
    from smcspo.orchestrator.commands.cli import build_parser
    from smcspo.orchestrator.commands.run import distributed_result

    args = build_parser().parse_args(["run", scn.source, "--json"])
    args.live_url = live
    return distributed_result(scn, args, run_id, rec_path, None, realtime)


def sweep(spec, *, workers: int | None = 2, scheduler: str | None = None, out: str | os.PathLike[str] | None = None,
          distributed: bool = False, record: bool = False):
    """Run a sweep SPEC (``smcspo sweep``) and return its results as a :class:`pandas.DataFrame`.

    Parameters
    ----------
    spec : path or dict
        A SPEC file, or its tables as a dict (``{"sweep": {"scenario": "default", "set":
        ["time.duration=1.0"]}, "grid": {"controller.lambda_d_ini": [20.0, 60.0]}}``;
        docs/sweeps.md has the format).
    workers, scheduler
        A local Dask cluster of ``workers`` processes (0: serially in this process), or an
        existing cluster's ``tcp://HOST:PORT`` (``--workers`` / ``--scheduler``).
    out : path, optional
        The results directory (default ``recordings/sweep-<UTC>-<id>/``); it holds
        ``results.parquet`` and ``results.csv`` as ``smcspo sweep`` writes them.
    distributed, record
        As ``--distributed`` and ``--record``.

    One row per point; the columns of ``DIR/results.parquet`` (``docs/sweeps.md``).
    """
    import pandas as pd

    from smcspo.orchestrator.experiments import sweep as _sweep
    from smcspo.orchestrator.experiments.engine import Engine, check_scheduler_address

    if scheduler is not None:
        check_scheduler_address(scheduler)
    tmp = None
    if isinstance(spec, Mapping):
        tmp = tempfile.TemporaryDirectory(prefix="smcspo-sweep-")
        spec_path = Path(tmp.name) / "spec.toml"
        spec_path.write_text(_spec_toml(spec))
        # a relative scenario path in a dict is relative to the working folder
        sc = spec.get("sweep", {}).get("scenario") if isinstance(spec.get("sweep"), Mapping) else None
        if isinstance(sc, (str, os.PathLike)) and os.path.sep in os.fspath(sc) and not os.path.isabs(sc):
            spec = {**spec, "sweep": {**spec["sweep"], "scenario": os.path.abspath(sc)}}
            spec_path.write_text(_spec_toml(spec))
    else:
        spec_path = Path(os.fspath(spec))
    try:
        prep = _sweep.prepare(str(spec_path), None if out is None else os.fspath(out), None)
        with Engine.from_options(workers, scheduler) as engine:
            _sweep.run_sweep(prep, engine, distributed=distributed, record=record, progress=None)
        return pd.read_parquet(prep.out / _sweep.RESULTS_PARQUET)
    finally:
        if tmp is not None:
            tmp.cleanup()


def _spec_toml(spec: Mapping[str, Any]) -> str:
    """A SPEC dict as TOML text: each table's keys quoted (``"controller.eps_o" = [...]``)."""
    import json

    from smcspo.orchestrator.recording.export import toml_literal

    lines: list[str] = []
    for table, body in spec.items():
        if not isinstance(body, Mapping):
            raise ScenarioError(f"sweep spec: {table!r} must be a table (a dict), got {type(body).__name__}")
        lines.append(f"[{table}]")
        lines += [f"{json.dumps(str(k))} = {toml_literal(v)}" for k, v in body.items()]
        lines.append("")
    return "\n".join(lines)
