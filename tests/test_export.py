"""`smcspo export` and `smcspo run --export`: a recording as a per-step table, value for value."""

import csv

import numpy as np
import pyarrow.parquet as pq

from smcspo.orchestrator.commands.cli import main
from smcspo.orchestrator.recording import read_recording
from smcspo.orchestrator.recording.export import read_table, recording_columns


def _csv_value(text: str, like):
    if like.dtype == bool:
        return text == "1"
    if like.dtype.kind == "i":
        return int(text)
    return float(text)


def test_export_round_trip_parquet_and_csv(tmp_path, capsys):
    rrd = tmp_path / "run.rrd"
    assert main(["run", "--in-process", "--duration", "0.1", "--record", str(rrd), "--export", "csv"]) == 0
    assert (tmp_path / "run.csv").is_file()  # --export: beside the recording
    assert main(["export", str(rrd), "--format", "parquet", "--out", str(tmp_path / "t.parquet")]) == 0
    run = read_recording(rrd)
    expected = recording_columns(run)
    assert len(expected) == 2 + 19 * run.n_joints + 2
    rows, meta = read_table(tmp_path / "t.parquet")
    assert meta["run_id"] == run.metadata["run_id"] and meta["joint_names"] == list(run.joint_names)
    schema = pq.read_schema(tmp_path / "t.parquet")
    assert schema.names == [c.name for c in expected]
    assert schema.field(f"q.{run.joint_names[1]} [rad]").metadata[b"unit"] == b"rad"
    table = pq.read_table(tmp_path / "t.parquet")
    with open(tmp_path / "run.csv", newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader)
        body = list(reader)
    assert header == [c.name for c in expected] and len(body) == run.n_steps
    for i, col in enumerate(expected):
        want = np.asarray(col.values)
        got = table.column(col.name).to_numpy()
        np.testing.assert_array_equal(got, want, err_msg=col.name)
        assert got.dtype == want.dtype, col.name
        from_csv = np.array([_csv_value(row[i], want) for row in body], dtype=want.dtype)
        np.testing.assert_array_equal(from_csv, want, err_msg=col.name)
    # spot checks against the recording's own arrays
    j = run.joint_names[2]
    np.testing.assert_array_equal(table.column(f"tau.{j} [N m]").to_numpy(), run.tau[:, 2])
    np.testing.assert_array_equal(table.column(f"error.{j} [rad]").to_numpy(), run.error[:, 2])
    np.testing.assert_array_equal(table.column("k").to_numpy(), run.k)
    # every column has its unit: the cost in the run's (tise on rad errors: s rad^2), saturated bool
    assert all("[" in name for name in header if name != "k"), [n for n in header if "[" not in n]
    assert f"cost.{j} [s rad^2]" in header and f"cost_hp.{j} [s rad^2]" in header
    assert f"xhat3.{j} [rad/s^2]" in header and f"saturated.{j} [bool]" in header


def test_the_cost_unit_follows_the_recorded_cost_and_its_overrides():
    from smcspo.orchestrator.recording.schema import cost_unit_label

    assert cost_unit_label("") == "s rad^2"
    assert cost_unit_label('[controller]\ncost = "ise"\ncost_unit = "deg"\n') == "deg^2"
    assert cost_unit_label('[controller]\ncost = "ise"\n', ['controller.cost="ie"']) == "rad"


def test_export_errors_exit_2(tmp_path, capsys):
    assert main(["export", str(tmp_path / "missing.rrd")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["run", "fake", "--in-process", "--no-record", "--export", "csv"]) == 2
    assert "--export" in capsys.readouterr().err
