"""Report metrics against a hand-computed sequence; the PNG plots exist and are not blank."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from smcspo.common.errors import RecordingError
from smcspo.orchestrator.commands.cli import main
from smcspo.orchestrator.recording import Recorder, read_recording
from smcspo.orchestrator.runtime.records import StepRecord
from smcspo.orchestrator.recording.report import PLOT_FILES, joint_metrics, run_metrics

DEG = 180.0 / math.pi


def test_metrics_of_a_hand_computed_sequence():
    # Two joints, three samples 0.5 s apart. Joint a: e = 0, 1, -1 rad; joint b: e = 0.
    t = np.array([0.0, 0.5, 1.0])
    q_ref = np.array([[0.2, 1.0], [0.2, 1.0], [0.2, 1.0]])
    q = q_ref + np.array([[0.0, 0.0], [1.0, 0.0], [-1.0, 0.0]])
    tau = np.array([[1.0, 0.0], [-1.0, 3.0], [2.0, 3.0]])
    lam = np.array([[10.0, 10.0], [11.0, 9.0], [12.0, 8.0]])
    sat = np.array([[False, False], [True, False], [False, False]])
    a, b = joint_metrics(("a", "b"), t, q, q_ref, tau, lam, sat)
    # By hand (trapezoid rule, h = 0.5):
    #   RMSE = sqrt((0 + 1 + 1) / 3);  max|e| = 1;  mean|e| = 2/3
    #   IAE  = 0.5 * (0 + 1)/2 + 0.5 * (1 + 1)/2 = 0.75
    #   ISE  = same squares = 0.75
    #   ITAE = 0.5 * (0 + 0.5)/2 + 0.5 * (0.5 + 1)/2 = 0.5
    #   tau rms = sqrt((1 + 1 + 4) / 3) = sqrt(2);  TV = |-1 - 1| + |2 + 1| = 5
    assert_allclose(a.rmse_deg, math.sqrt(2 / 3) * DEG, rtol=1e-15)
    assert_allclose(a.max_abs_err_deg, DEG, rtol=1e-15)
    assert_allclose(a.mean_abs_err_deg, 2 / 3 * DEG, rtol=1e-15)
    assert_allclose([a.iae, a.ise, a.itae], [0.75, 0.75, 0.5], rtol=1e-15)
    assert_allclose(a.effort_rms_nm, math.sqrt(2), rtol=1e-15)
    assert_allclose(a.chattering_nm, 5.0, rtol=1e-15)
    assert_allclose(a.saturated_frac, 1 / 3, rtol=1e-15)
    assert a.lambda_d_final == 12.0 and b.lambda_d_final == 8.0
    # Joint b tracks perfectly: zero errors, TV = 3, rms = sqrt(18/3).
    assert [b.rmse_deg, b.max_abs_err_deg, b.iae, b.ise, b.itae] == [0.0] * 5
    assert_allclose([b.chattering_nm, b.effort_rms_nm], [3.0, math.sqrt(6.0)], rtol=1e-15)


def test_metrics_reject_bad_shapes():
    with pytest.raises(RecordingError, match="shape"):
        joint_metrics(("a",), np.zeros(3), np.zeros((3, 2)), np.zeros((3, 1)), np.zeros((3, 1)), np.zeros((3, 1)))


def _smooth_recording(path, n_steps=600, joints=("shoulder", "elbow", "wrist")):
    """A plausible-looking run: q follows a cubic-ish ramp with a decaying error."""
    n = len(joints)
    dt = 0.002
    with Recorder(path, scenario_name="plots", scenario_text="", joint_names=joints, dt=dt, metadata={},
                  handle_signals=False) as rec:
        for k in range(n_steps):
            t = k * dt
            q_ref = np.array([0.3 * min(t, 1.0) * (j + 1) for j in range(n)])
            e = 0.05 * np.exp(-3 * t) * np.cos(8 * t + np.arange(n))
            tau = 5 * np.sin(4 * t + np.arange(n)) + 0.2 * np.sign(np.sin(60 * t))
            lam = 10 + 2 * np.cos(0.4 * k) * np.exp(-t) + t * np.arange(n)
            z = np.zeros(n)
            rec.log_step(StepRecord(k=k, t=t, q=q_ref + e, qd=z, q_ref=q_ref, qd_ref=z, qdd_ref=z,
                                    tau_cmd=tau * 1.1, tau=tau, tau_applied=tau, saturated=np.abs(tau) > 5,
                                    xhat1=q_ref + e, xhat2=z, xhat3=z, psi_hat=z, s_hat=z,
                                    lambda_d=lam, lambda_hat=lam - 0.5, cost=e ** 2, cost_hp=e ** 2 - 1e-4))


def test_report_cli_json_and_plots(tmp_path, capsys):
    import matplotlib.image as mpimg

    path = tmp_path / "cli.rrd"
    _smooth_recording(path)
    out_dir = tmp_path / "rep"
    assert main(["report", str(path), "--out", str(out_dir), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    metrics = run_metrics(read_recording(path))
    assert doc["steps"] == 600 and doc["status"] == "completed"
    assert [j["name"] for j in doc["joints"]] == ["shoulder", "elbow", "wrist"]
    for got, want in zip(doc["joints"], metrics):
        assert got["rmse_deg"] == want.rmse_deg and got["lambda_d_final"] == want.lambda_d_final
    assert sorted(doc["plots"]) == sorted(PLOT_FILES)
    for name, file_name in PLOT_FILES.items():
        p = out_dir / file_name
        assert doc["plots"][name] == str(p)
        assert p.is_file() and p.stat().st_size > 20_000, name
        img = mpimg.imread(p)[..., :3]
        ink = np.mean(np.any(img < 0.9, axis=-1))  # fraction of pixels that are not (near) white
        assert 0.02 < ink < 0.6, (name, ink)
        assert img.shape[0] >= 400 and img.shape[1] >= 600, (name, img.shape)


def test_report_cli_text(tmp_path, capsys):
    path = tmp_path / "text.rrd"
    _smooth_recording(path, n_steps=50)
    assert main(["report", str(path), "--no-plots"]) == 0
    text = capsys.readouterr().out
    assert "rmse deg" in text and "TV(tau) Nm" in text and "wrist" in text and "status completed" in text
    assert not (tmp_path / "text-report").exists()


def test_lambda_d_plot_shows_the_dither_band_and_the_cost_plot_its_unit(tmp_path, monkeypatch):
    """A start-up gain schedule from 100 1/s used to set the lambda_d axis, flattening a +-0.5 1/s
    dither band into a line; the cost axis said "errors in rad" with no unit."""
    import matplotlib.figure

    from smcspo.orchestrator.recording.report import write_plots

    joints, dt, n_steps = ("a", "b"), 0.002, 1000
    text = '[controller]\nlambda_start = 100.0\nt_start = 0.5\ncost = "ise"\n'
    path = tmp_path / "es.rrd"
    with Recorder(path, scenario_name="es", scenario_text=text, joint_names=joints, dt=dt, metadata={},
                  handle_signals=False) as rec:
        for k in range(n_steps):
            t = k * dt
            lam_hat = np.full(2, 30.0)
            lam = np.maximum(lam_hat + 0.5 * np.sin(0.4 * k), 100.0 * (1 - t / 0.5))
            z = np.zeros(2)
            e = np.full(2, 1e-3 * np.cos(3 * t))
            rec.log_step(StepRecord(k=k, t=t, q=e, qd=z, q_ref=z, qd_ref=z, qdd_ref=z, tau_cmd=z, tau=z,
                                    tau_applied=z, saturated=np.zeros(2, bool), xhat1=e, xhat2=z, xhat3=z,
                                    psi_hat=z, s_hat=z, lambda_d=lam, lambda_hat=lam_hat, cost=e ** 2 + 1e-9,
                                    cost_hp=z))
    figures = {}
    real_savefig = matplotlib.figure.Figure.savefig

    def keep(fig, fname, *a, **kw):
        figures[str(fname).rsplit("/", 1)[-1]] = [(ax.get_ylim(), ax.get_ylabel()) for ax in fig.axes
                                                  if ax.get_visible()]
        return real_savefig(fig, fname, *a, **kw)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", keep)
    write_plots(read_recording(path), tmp_path / "plots")
    for (lo, hi), _ in figures["lambda_d.png"]:
        assert lo < 29.5 and hi > 30.5, (lo, hi)     # the band is in view ...
        assert hi - lo < 3.0, (lo, hi)               # ... and fills it (not 30..100)
    assert [label for _, label in figures["cost.png"]] == ["J (rad^2)"] * 2
