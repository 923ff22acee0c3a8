"""Tables: a recording as one row per step, and the writer of every table the project produces.

The one place that writes Parquet (through pyarrow) and CSV files:
:func:`export_recording` turns an ``.rrd`` file into a per-step table for
pandas, MATLAB and spreadsheets (``smcspo export``, ``smcspo run --export``);
the sweep writes its results with :func:`write_table` and reads them back with
:func:`read_table`.

Columns of an exported recording, in this order (units in the name, the
signal names of :class:`~orchestrator.runtime.records.StepRecord`, joints in
the plant's order)::

    k                         step index
    t [s]                     simulated time t_k
    q.<joint> [rad]           one column per joint, then q_ref, error (= q - q_ref),
    qd.<joint> [rad/s]        and every other per-joint signal of the recording
    ...
    saturated.<joint> [bool]  tau != tau_cmd (1/0 in CSV)
    cost.<joint> [s rad^2]    the ES cost in the run's cost unit (its [controller] cost and
                              cost_unit: s rad^2 for tise on rad), as cost_hp
    exchange_latency_s [s], step_wall_s [s]

Parquet keeps each column's ``unit``, ``signal`` and ``joint`` as field
metadata and the run's identity (scenario, run id, dt, joints, status) as
file metadata under the key ``smcspo``. CSV holds the same values: floats are
written with Python's shortest round-trip repr, so reading a CSV back gives
the recorded values exactly (``nan``/``inf`` spelled that way; the signals the
recording holds as float32, docs/recording.md, are those float32 values).
"""

from __future__ import annotations

import csv
import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from smcspo.common.errors import RecordingError
from smcspo.common.toml_text import toml_literal as common_toml_literal

#: Table formats :func:`write_table` writes, by file suffix.
FORMATS = ("parquet", "csv")
#: What :func:`export_recording` writes: the tables, and a ROS 2 bag in MCAP (:mod:`.mcap_export`).
EXPORT_FORMATS = FORMATS + ("mcap",)

#: Unit of each recorded signal (docs/recording.md); "cost": the run's cost unit
#: (recording.schema.cost_unit_label, e.g. ``s rad^2``), "bool" for true/false.
SIGNAL_UNITS: dict[str, str] = {
    "q": "rad", "q_ref": "rad", "error": "rad", "qd": "rad/s", "qd_ref": "rad/s", "qdd_ref": "rad/s^2",
    "tau_cmd": "N m", "tau": "N m", "tau_applied": "N m", "saturated": "bool",
    "xhat1": "rad", "xhat2": "rad/s", "xhat3": "rad/s^2", "psi_hat": "rad/s^2", "s_hat": "rad/s",
    "lambda_d": "1/s", "lambda_hat": "1/s", "cost": "cost", "cost_hp": "cost",
    "t": "s", "exchange_latency_s": "s", "step_wall_s": "s",
}

#: Per-joint signals in column order (position first: q, q_ref, the error).
JOINT_SIGNALS: tuple[str, ...] = (
    "q", "q_ref", "error", "qd", "qd_ref", "qdd_ref", "tau_cmd", "tau", "tau_applied", "saturated",
    "xhat1", "xhat2", "xhat3", "psi_hat", "s_hat", "lambda_d", "lambda_hat", "cost", "cost_hp",
)

#: Per-step signals after the per-joint ones (``t`` comes second, after ``k``).
STEP_SIGNALS: tuple[str, ...] = ("exchange_latency_s", "step_wall_s")


@dataclass(frozen=True)
class Column:
    """One column of a table: its name, values (1-D array or list) and metadata (strings)."""

    name: str
    values: Any
    meta: Mapping[str, str] = field(default_factory=dict)


def column_name(signal: str, joint: str | None = None, cost_unit: str = "") -> str:
    """``signal.joint [unit]`` (no bracket for a dimensionless signal); ``cost_unit`` is the unit
    of ``cost`` and ``cost_hp``."""
    unit = SIGNAL_UNITS.get(signal, "")
    if unit == "cost":
        unit = cost_unit
    base = signal if joint is None else f"{signal}.{joint}"
    return f"{base} [{unit}]" if unit else base


def recording_columns(run) -> list[Column]:
    """The per-step table of a :class:`~orchestrator.recording.RecordedRun` (see the module docstring)."""
    cols = [Column("k", np.asarray(run.k, dtype=np.int64), {"signal": "k", "unit": ""}),
            Column(column_name("t"), np.asarray(run.t, dtype=np.float64), {"signal": "t", "unit": "s"})]
    from smcspo.orchestrator.recording.schema import cost_unit_label

    cost_unit = cost_unit_label(run.scenario_text, run.metadata.get("overrides") or ())
    for sig in JOINT_SIGNALS:
        arr = np.asarray(getattr(run, sig))
        unit = cost_unit if SIGNAL_UNITS[sig] == "cost" else SIGNAL_UNITS[sig]
        for j, joint in enumerate(run.joint_names):
            cols.append(Column(column_name(sig, joint, cost_unit), arr[:, j],
                               {"signal": sig, "joint": joint, "unit": unit}))
    for sig in STEP_SIGNALS:
        cols.append(Column(column_name(sig), np.asarray(getattr(run, sig), dtype=np.float64),
                           {"signal": sig, "unit": SIGNAL_UNITS[sig]}))
    return cols


def recording_metadata(run) -> dict[str, Any]:
    """Identity of the recorded run, stored with an exported table."""
    return {"source": run.path.name, "scenario_name": run.scenario_name,
            "run_id": run.metadata.get("run_id", run.run.get("run_id")),
            "dt": run.dt, "joint_names": list(run.joint_names), "status": run.status,
            "recording_schema_version": run.schema_version, "n_steps": run.n_steps}


def export_recording(rrd_path: str | os.PathLike[str], fmt: str, out: str | os.PathLike[str] | None = None) -> Path:
    """Write the recording ``rrd_path`` as a per-step table; return the table's path.

    ``fmt`` is ``"parquet"`` or ``"csv"``, or ``"mcap"`` (a ROS 2 bag, not a table:
    :func:`orchestrator.recording.mcap_export.export_mcap`); ``out`` defaults to the
    recording's path with that suffix. Raises RecordingError (unreadable recording, bad
    format, unwritable output).
    """
    from smcspo.orchestrator.recording import read_recording

    if fmt == "mcap":
        from smcspo.orchestrator.recording.mcap_export import export_mcap
        return export_mcap(rrd_path, out)
    if fmt not in EXPORT_FORMATS:
        raise RecordingError(f"export format {fmt!r}: must be one of {', '.join(EXPORT_FORMATS)}")
    fmt = check_format(fmt)
    src = Path(rrd_path)
    dst = Path(out) if out is not None else src.with_suffix(f".{fmt}")
    if dst.resolve() == src.resolve():
        raise RecordingError(f"--out {dst} is the recording itself; give another path")
    run = read_recording(src)
    write_table(recording_columns(run), dst, fmt, metadata=recording_metadata(run))
    return dst


def check_format(fmt: str) -> str:
    if fmt not in FORMATS:
        raise RecordingError(f"table format {fmt!r}: must be one of {', '.join(FORMATS)}")
    return fmt


# --------------------------------------------------------------------------- #
# Writing and reading tables
# --------------------------------------------------------------------------- #
def _pa():
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError as exc:  # pragma: no cover - a dependency of the project
        raise RecordingError(f"pyarrow is not installed ({exc}); pip install pyarrow") from exc
    return pa, pq


def _arrow_array(pa, values):
    """An Arrow array of ``values``; a list whose items Arrow cannot type as one becomes their text."""
    if isinstance(values, np.ndarray):
        return pa.array(values)
    try:
        return pa.array(list(values))
    except (pa.ArrowInvalid, pa.ArrowTypeError, OverflowError):
        return pa.array([None if v is None else cell_text(v) for v in values], type=pa.string())


def write_table(columns: Sequence[Column], path: str | os.PathLike[str], fmt: str,
                metadata: Mapping[str, Any] | None = None) -> Path:
    """Write ``columns`` (equal lengths) to ``path`` as Parquet or CSV, atomically (a temp file renamed).

    ``metadata`` (JSON-able) goes into the Parquet file under the key ``smcspo``;
    CSV has no place for it.
    """
    fmt = check_format(fmt)
    path = Path(path)
    lengths = {len(c.values) for c in columns}
    if len(lengths) > 1:
        raise RecordingError(f"{path}: columns of different lengths {sorted(lengths)}")
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        if fmt == "parquet":
            pa, pq = _pa()
            arrays = [_arrow_array(pa, c.values) for c in columns]
            fields = [pa.field(c.name, a.type, metadata={k: str(v) for k, v in c.meta.items()} or None)
                      for c, a in zip(columns, arrays)]
            schema = pa.schema(fields, metadata={"smcspo": json.dumps(dict(metadata or {}), default=str)})
            pq.write_table(pa.Table.from_arrays(arrays, schema=schema), tmp)
        else:
            _write_csv(columns, tmp)
        os.replace(tmp, path)
    except OSError as exc:
        raise RecordingError(f"cannot write {path}: {exc.strerror or exc}") from exc
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def cell_text(v: Any) -> str:
    """One value as CSV text: floats exactly (repr), bools 1/0, lists and tables in TOML syntax."""
    if v is None:
        return ""
    if isinstance(v, (bool, np.bool_)):
        return "1" if v else "0"
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, str):
        return v
    return toml_literal(v)


def toml_literal(v: Any) -> str:
    """``v`` (number, bool, string, list, table) as a TOML value: what ``--set KEY=VALUE`` reads back
    (:func:`common.toml_text.toml_literal`; :class:`RecordingError` for a value TOML cannot hold)."""
    try:
        return common_toml_literal(v)
    except TypeError as exc:
        raise RecordingError(str(exc)) from None


def _write_csv(columns: Sequence[Column], path: Path) -> None:
    texts = []
    for c in columns:
        vals = c.values
        if isinstance(vals, np.ndarray) and vals.dtype.kind == "f":
            texts.append([repr(x) for x in vals.tolist()])
        else:
            texts.append([cell_text(x) for x in (vals.tolist() if isinstance(vals, np.ndarray) else vals)])
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow([c.name for c in columns])
        w.writerows(zip(*texts))


def read_table(path: str | os.PathLike[str]) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """A Parquet table written by :func:`write_table`: its rows (dicts) and its ``smcspo`` metadata."""
    pa, pq = _pa()
    p = Path(path)
    try:
        table = pq.read_table(p)
    except (OSError, pa.ArrowInvalid) as exc:
        raise RecordingError(f"cannot read the table {p}: {exc}") from exc
    meta_raw = (table.schema.metadata or {}).get(b"smcspo")
    try:
        meta = json.loads(meta_raw) if meta_raw else {}
    except ValueError:
        meta = {}
    return table.to_pylist(), meta
