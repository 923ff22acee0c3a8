"""``smcspo rerun`` re-runs a recording's scenario closed loop (bit for bit when nothing changes);
``smcspo compare`` puts runs side by side; ``smcspo replay --plant OTHER`` says it is open loop.

The runs are 0.1 s (50 steps) of the default scenario; every exact equality
holds because the runtime is deterministic and a recording stores float64
values unchanged.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from smcspo.common.errors import SmcspoError
from smcspo.orchestrator.commands.cli import main
from smcspo.orchestrator.recording import Recorder, read_recording
from smcspo.orchestrator.recording.compare import SIGNALS, diff_runs, parse_tolerances
from smcspo.orchestrator.recording.report import run_metrics
from smcspo.orchestrator.recording.rerun_run import format_reproduction, reproduction
from smcspo.orchestrator.runtime.records import StepRecord

DURATION = "0.1"
STEPS = 50
COMPARED = ("q", "qd", "tau", "tau_cmd", "lambda_d", "psi_hat", "cost")


def _json(capsys) -> dict:
    return json.loads(capsys.readouterr().out)


@pytest.fixture(scope="module")
def source(tmp_path_factory) -> Path:
    """A PyBullet run recorded through the runtime, as a user makes one."""
    path = tmp_path_factory.mktemp("rerun") / "src.rrd"
    assert main(["run", "--in-process", "--duration", DURATION, "--record", str(path)]) == 0
    return path


def _arm_fmu_or_skip() -> None:
    pytest.importorskip("fmpy")
    try:
        from smcspo.fmu.arm_plant import arm_fmu_plant

        arm_fmu_plant("kuka_iiwa", dt=0.002).close()
    except SmcspoError as exc:
        pytest.skip(f"arm FMU not buildable here: {exc}")


def _assert_same_run(a: Path, b: Path) -> None:
    ra, rb = read_recording(a), read_recording(b)
    assert_array_equal(ra.k, rb.k)
    for name in COMPARED:
        assert_array_equal(getattr(ra, name), getattr(rb, name), err_msg=name)


# --------------------------------------------------------------------------- rerun


def test_rerun_without_change_is_bit_identical(source, tmp_path, capsys):
    out = tmp_path / "again.rrd"
    capsys.readouterr()
    assert main(["rerun", str(source), "--out", str(out), "--json"]) == 0
    captured = capsys.readouterr()
    summary = json.loads(captured.out)
    assert summary["physics_unchanged"] is True and summary["rerun_changes"] == []
    repro = summary["reproduction"]
    assert repro["identical"] is True and repro["first_step"] is None and repro["steps"] == STEPS
    assert summary["trajectory_sha256"] == repro["source_sha256"] == repro["rerun_sha256"]
    assert "reproduces" in captured.err and "bit for bit" in captured.err
    _assert_same_run(source, out)
    src, new = read_recording(source), read_recording(out)
    assert new.scenario_text == src.scenario_text
    assert new.metadata["overrides"] == src.metadata["overrides"] == [f"time.duration={DURATION}"]
    assert new.metadata["scenario_source"] == src.metadata["scenario_source"]
    assert new.metadata["rerun_of"] == str(source.resolve()) and new.metadata["rerun_changes"] == []
    assert new.metadata["rerun_of_trajectory_sha256"] == repro["source_sha256"]
    # A re-run of the re-run keeps the chain and still reproduces the source.
    assert main(["rerun", str(out), "--out", str(tmp_path / "again2.rrd")]) == 0
    assert "reproduces" in capsys.readouterr().out
    _assert_same_run(source, tmp_path / "again2.rrd")


def test_reproduction_of_a_shorter_source(source):
    """A source cut short (an aborted run): the re-run is longer, its common steps are compared."""
    run = read_recording(source)
    longer = np.vstack([run.q, run.q[-1:] + 1e-3])
    res = reproduction(run, longer)
    assert not res.identical and res.first_step is None and (res.steps, res.rerun_steps) == (STEPS, STEPS + 1)
    assert res.source_reproduced
    assert f"holds {STEPS} steps" in format_reproduction(run, res) and "identical" in format_reproduction(run, res)
    off = run.q.copy()
    off[17, 3] = np.nextafter(off[17, 3], np.inf)  # one ulp at step 17
    res = reproduction(run, off)
    assert not res.identical and not res.source_reproduced and res.first_step == 17
    assert 0 < res.max_abs_q_deg < 1e-12
    assert "DOES NOT reproduce" in format_reproduction(run, res) and "step 17" in format_reproduction(run, res)


@pytest.mark.parametrize("plant", ["fmu", "mujoco"])
def test_rerun_on_another_plant_equals_a_direct_run_there(source, tmp_path, capsys, plant):
    """rerun --plant P of a PyBullet recording is `smcspo run --plant P` of that scenario, bit for bit."""
    if plant == "fmu":
        _arm_fmu_or_skip()
    rerun, direct = tmp_path / f"rerun-{plant}.rrd", tmp_path / f"direct-{plant}.rrd"
    capsys.readouterr()
    assert main(["rerun", str(source), "--plant", plant, "--out", str(rerun), "--json"]) == 0
    summary = _json(capsys)
    assert summary["physics_unchanged"] is False and summary["reproduction"] is None
    assert summary["rerun_changes"] == [f'plant.kind="{plant}"']
    assert main(["run", "--in-process", "--plant", plant, "--duration", DURATION, "--record", str(direct),
                 "--json"]) == 0
    assert _json(capsys)["trajectory_sha256"] == summary["trajectory_sha256"]
    _assert_same_run(rerun, direct)
    # the same error bounds as the direct run (equal), and the arm tracks: errors of a
    # well-tuned run during the hold, far below the divergence of an open-loop re-drive
    got, want = run_metrics(read_recording(rerun)), run_metrics(read_recording(direct))
    assert got == want
    assert max(m.max_abs_err_deg for m in got) < 5.0
    meta = read_recording(rerun).metadata
    assert meta["plant"] == plant and meta["rerun_changes"] == [f'plant.kind="{plant}"']
    # compare names the change, and sees the direct run as the same run
    assert main(["compare", str(source), str(rerun), str(direct), "--no-plots", "--json"]) == 0
    doc = _json(capsys)
    on_other, same = doc["runs"]
    assert [d["key"] for d in on_other["scenario_diff"]] == ["plant.kind"]
    assert on_other["scenario_diff"][0]["reference"] == "pybullet" and on_other["scenario_diff"][0]["other"] == plant
    assert on_other["identical"] is False and on_other["signals"]["q"]["first_step"] is not None
    assert [d["key"] for d in same["scenario_diff"]] == ["plant.kind"]


def test_rerun_distributed_reproduces_the_source(tmp_path, capsys):
    """From a scenario file of the user's that names a file by a relative path and has no [scenario] name."""
    from smcspo.orchestrator.runtime.scenario import SCENARIO_DIR
    from smcspo.plant.identify import identified_path

    folder = tmp_path / "mine"
    folder.mkdir()
    (folder / "ident.toml").write_text(identified_path("kuka_iiwa", "pybullet").read_text())
    text = (SCENARIO_DIR / "default.toml").read_text()
    text = text.replace('name = "default"\n', "").replace('identified = "auto"', 'identified = "ident.toml"')
    (folder / "my_arm.toml").write_text(text)
    src, out = tmp_path / "src.rrd", tmp_path / "dist.rrd"
    assert main(["run", str(folder / "my_arm.toml"), "--in-process", "--duration", "0.04", "--record", str(src)]) == 0
    assert read_recording(src).scenario_name == "my_arm"
    capsys.readouterr()
    assert main(["rerun", str(src), "--distributed", "--out", str(out), "--json"]) == 0
    summary = _json(capsys)
    assert summary["mode"] == "distributed" and summary["reproduction"]["identical"] is True
    assert summary["participant_exit"] == {"plant": 0, "controller": 0}
    _assert_same_run(src, out)
    new = read_recording(out)
    assert new.metadata["mode"] == "distributed" and new.scenario_name == "my_arm"
    assert new.metadata["scenario_source"] == str(folder / "my_arm.toml")


def test_rerun_with_a_change_records_it(source, tmp_path, capsys):
    out = tmp_path / "lam.rrd"
    capsys.readouterr()
    assert main(["rerun", str(source), "--set", "controller.lambda_d_ini=120.0", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "smcspo compare" in text and str(out) in text
    meta = read_recording(out).metadata
    assert meta["rerun_changes"] == ["controller.lambda_d_ini=120.0"]
    assert meta["overrides"] == [f"time.duration={DURATION}", "controller.lambda_d_ini=120.0"]
    assert main(["compare", str(source), str(out), "--no-plots", "--json"]) == 0
    (d,) = _json(capsys)["runs"]
    assert d["scenario_diff"] == [{"key": "controller.lambda_d_ini", "reference": 30.0, "other": 120.0}]
    assert d["identical"] is False
    assert d["signals"]["lambda_d"]["first_step"] == 0  # the gain differs from the first step on
    assert d["signals"]["lambda_d"]["max_abs"] > 20.0


# --------------------------------------------------------------------------- compare


def test_compare_a_run_with_itself_is_zero_everywhere(source, capsys):
    capsys.readouterr()
    assert main(["compare", str(source), str(source), "--no-plots", "--json", "--exact"]) == 0
    (d,) = _json(capsys)["runs"]
    assert d["identical"] is True and d["scenario_diff"] == [] and d["common_steps"] == STEPS
    assert d["trajectory_sha256"]["reference"] == d["trajectory_sha256"]["other"]
    assert sorted(d["signals"]) == sorted(SIGNALS)
    for name, s in d["signals"].items():
        assert s["tol"] == 0.0 and s["first_step"] is None and s["max_abs"] == 0.0 and s["worst_joint_rms"] == 0.0, name
        assert len(s["joints"]) == 7
        assert all(j["max_abs"] == 0.0 and j["rms"] == 0.0 and j["first_step"] is None for j in s["joints"])
    assert main(["compare", str(source), str(source), "--no-plots"]) == 0
    text = capsys.readouterr().out
    assert "identical to A bit for bit" in text and "same scenario keys" in text


def _two_joint_run(path: Path, n_steps: int, bump_at: int | None = None, bump: float = 0.0) -> None:
    """A synthetic 2-joint recording; ``q`` of joint b (and so e) shifted by ``bump`` rad from step ``bump_at``."""
    with Recorder(path, scenario_name="synthetic", scenario_text='[time]\ndt = 0.002\n', joint_names=("a", "b"),
                  dt=0.002, metadata={"overrides": []}, handle_signals=False) as rec:
        for k in range(n_steps):
            t = k * 0.002
            q_ref = np.array([0.1 * t, -0.2 * t])
            q = q_ref + np.array([0.01, 0.02]) * np.cos(5 * t)
            if bump_at is not None and k >= bump_at:
                q = q + np.array([0.0, bump])
            z = np.zeros(2)
            tau = np.array([1.0, 2.0]) * np.sin(3 * t)
            lam = np.full(2, 150.0)
            rec.log_step(StepRecord(k=k, t=t, q=q, qd=z, q_ref=q_ref, qd_ref=z, qdd_ref=z, tau_cmd=tau, tau=tau,
                                    tau_applied=tau, saturated=np.zeros(2, bool), xhat1=q, xhat2=z, xhat3=z,
                                    psi_hat=z, s_hat=z, lambda_d=lam, lambda_hat=lam, cost=z, cost_hp=z))


def test_first_step_beyond_the_tolerance(tmp_path):
    a, b = tmp_path / "a.rrd", tmp_path / "b.rrd"
    _two_joint_run(a, 40)
    _two_joint_run(b, 30, bump_at=12, bump=np.radians(0.01))  # 0.01 deg from step 12, 10 steps shorter
    ra, rb = read_recording(a), read_recording(b)
    d = diff_runs(ra, rb, parse_tolerances([], ra.dt))  # default q tolerance: 1 deg/s x 2 ms = 0.002 deg
    assert d.k.size == 30 and not d.same_steps and not d.identical
    q = d.signals["q"]
    assert q.tol == pytest.approx(0.002) and q.first_step == (None, 12) and q.first == 12
    assert q.max_abs[0] == 0.0 and q.max_abs[1] == pytest.approx(0.01, rel=1e-9)
    assert q.rms[1] == pytest.approx(0.01 * np.sqrt(18 / 30), rel=1e-9)  # 18 of the 30 steps carry it
    assert d.signals["e"].first_step == (None, 12)
    assert d.signals["tau"].first is None and not np.any(d.signals["tau"].max_abs)
    # above the tolerance it is not reported; bit for bit it is
    assert diff_runs(ra, rb, parse_tolerances(["q=0.02", "e=0.02"], ra.dt)).signals["q"].first is None
    assert diff_runs(ra, rb, parse_tolerances([], ra.dt, exact=True)).signals["q"].first == 12


def test_runs_of_different_lengths_are_aligned_on_common_steps(source, tmp_path, capsys):
    short = tmp_path / "short.rrd"
    assert main(["run", "--in-process", "--duration", "0.05", "--record", str(short)]) == 0
    capsys.readouterr()
    assert main(["compare", str(source), str(short), "--no-plots", "--json"]) == 0
    (d,) = _json(capsys)["runs"]
    assert (d["steps_reference"], d["steps_other"], d["common_steps"]) == (STEPS, 25, 25)
    assert [x["key"] for x in d["scenario_diff"]] == ["time.duration"]
    assert d["identical"] is False and d["signals"]["q"]["max_abs"] == 0.0  # the same run, cut short
    assert main(["compare", str(source), str(short), "--no-plots"]) == 0
    assert "compared on the 25 steps both hold (steps 0..24); A has 50, B has 25" in capsys.readouterr().out


def test_compare_plots_and_overlay_recording(tmp_path, capsys):
    import rerun as rr

    a, b = tmp_path / "a.rrd", tmp_path / "b.rrd"
    _two_joint_run(a, 40)
    _two_joint_run(b, 30, bump_at=12, bump=0.01)
    out = tmp_path / "cmp"
    capsys.readouterr()
    assert main(["compare", str(a), str(b), "--out", str(out), "--json"]) == 0
    doc = _json(capsys)
    for name in ("q", "e", "tau", "lambda_d", "q_diff"):
        p = out / f"{name}.png"
        assert doc["plots"][name] == str(p) and p.stat().st_size > 10_000, name
    overlay = Path(doc["overlay_recording"])
    assert overlay == out / "compare.rrd"
    reader = rr.chunk.RrdReader(overlay)
    (store,) = reader.recordings()
    rows: dict[str, int] = {}
    for c in reader.stream(store=store):
        if not c.is_static:
            rows[c.entity_path] = rows.get(c.entity_path, 0) + c.num_rows
    assert rows["/runs/a/q/b"] == 40 and rows["/runs/b/lambda_d/a"] == 30
    # the blueprint: one panel per signal and joint, overlaying that signal of both runs
    (bp,) = reader.blueprints()
    queries = [q for c in reader.stream(store=bp) if "ViewContents:query" in c.to_record_batch().schema.names
               for q in c.to_record_batch().column("ViewContents:query").to_pylist()]
    assert len(queries) == 4 * 2
    assert ["/runs/a/tau/b", "/runs/b/tau/b"] in queries and ["/runs/a/e/a", "/runs/b/e/a"] in queries


def test_compare_view_without_display_is_a_clear_error(source):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    proc = subprocess.run([sys.executable, "-P", "-m", "smcspo", "compare", str(source), str(source), "--view"],
                          env=env, capture_output=True, text=True, check=False)
    assert proc.returncode == 2 and "no display" in proc.stderr and "--web" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_bad_inputs_are_clear_errors(source, tmp_path, capsys):
    junk = tmp_path / "junk.rrd"
    junk.write_text("not a recording")
    fake = tmp_path / "fake.rrd"
    assert main(["run", "fake", "--in-process", "--duration", "0.02", "--record", str(fake)]) == 0
    cases = [
        (["rerun", str(tmp_path / "missing.rrd")], "does not exist"),
        (["rerun", str(junk)], "cannot read"),
        (["rerun", str(source), "--set", "controller.no_such_key=1"], "unknown key 'controller.no_such_key'"),
        (["rerun", str(source), "--set", "eps_o"], "table.key=value"),
        (["rerun", str(source), "--out", str(source)], "is the recording being re-run"),
        (["compare", str(source)], "at least two"),
        (["compare", str(source), str(tmp_path / "missing.rrd")], "does not exist"),
        (["compare", str(source), str(junk)], "cannot read"),
        (["compare", str(source), str(fake)], "different joints"),
        (["compare", str(source), str(source), "--tol", "psi=1"], "SIGNAL=VALUE"),
    ]
    for argv, message in cases:
        capsys.readouterr()
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err, (argv, err)
    assert read_recording(source).n_steps == STEPS  # the source is untouched


def test_replay_on_another_plant_says_it_is_open_loop(source, capsys):
    _arm_fmu_or_skip()
    capsys.readouterr()
    assert main(["replay", str(source), "--plant", "fmu", "--json"]) == 0
    captured = capsys.readouterr()
    json.loads(captured.out)  # the JSON stays clean; the note is on stderr
    assert "diverges by design" in captured.err and f"smcspo rerun {source} --plant fmu" in captured.err
    assert main(["replay", str(source), "--plant", "pybullet"]) == 0
    assert "diverges by design" not in capsys.readouterr().err  # its own plant: no note


def test_plots_name_each_run_by_what_differs_in_one_legend_outside_the_panels(tmp_path, monkeypatch):
    """The legends used to be the two long file names (differing only in their tails), and q_diff's
    legend sat in the first panel and overflowed into the next one."""
    import matplotlib.figure

    from smcspo.orchestrator.bench.recording import synthetic_records
    from smcspo.orchestrator.recording import Recorder, read_recording
    from smcspo.orchestrator.recording.compare import legend_labels, write_plots

    runs = []
    for i, (kind, eps) in enumerate((("pybullet", 0.05), ("fmu", 0.05), ("fmu", 0.1))):
        path = tmp_path / f"default-0123456789ab-20260101T00000{i}Z.rrd"
        text = f'[plant]\nkind = "{kind}"\n[controller]\neps_o = {eps}\n'
        with Recorder(path, scenario_name="default", scenario_text=text, joint_names=("a", "b"), dt=0.002,
                      metadata={}, handle_signals=False) as rec:
            for r in synthetic_records(50, 2, seed=i):
                rec.log_step(r)
        runs.append(read_recording(path))
    assert legend_labels(runs) == ["controller.eps_o=0.05, plant=pybullet", "controller.eps_o=0.05, plant=fmu",
                                   "controller.eps_o=0.1, plant=fmu"]
    assert legend_labels(runs[:1] * 2) == ["default-0123456789ab-20260101T000000Z",
                                           "default-0123456789ab-20260101T000000Z_2"]  # nothing differs
    seen = {}
    real_savefig = matplotlib.figure.Figure.savefig

    def keep(fig, fname, *a, **kw):
        seen[str(fname).rsplit("/", 1)[-1]] = (
            [ax.get_legend() for ax in fig.axes], [[t.get_text() for t in lg.get_texts()] for lg in fig.legends])
        return real_savefig(fig, fname, *a, **kw)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", keep)
    write_plots(runs[:2], tmp_path / "plots")
    for name, (panel_legends, figure_legends) in seen.items():
        assert panel_legends == [None] * len(panel_legends), name
    assert seen["q.png"][1] == [["plant=pybullet", "plant=fmu"]]
    assert seen["q_diff.png"][1] == [["[plant=fmu] - [plant=pybullet]"]]
