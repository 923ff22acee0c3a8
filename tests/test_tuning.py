"""The iterative protocol (orchestrator/experiments/tuning.py) on a static-map stand-in for a run.

The stand-in is one "run" of discrete extremum seeking (docs/conventions.md
item 10: HPF (z-1)/(z+h), cosine dither, descent, projection) on the static
quadratic cost ``J = f'' / 2 (lambda - lambda*)^2``; the tracking error of a
sample is the static map ``e(lambda) = e* + a (lambda - lambda*)^2``. So the
expected behaviour (lambda moving to lambda*, the error falling) follows from
the averaged ES rate (43), not from recorded numbers.
"""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from smcspo.common.errors import ParameterError
from smcspo.orchestrator.experiments.tuning import (TuningProtocol, format_table,
                                 iteration_metrics, tune)

LAMBDA_STAR, E_STAR, A_ERR = 24.0, 0.03, 1e-3  # 1/s, deg, deg per (1/s)^2
N_JOINTS = 3


def _es_run(lambda_ini, n_steps=1500, h=0.5, omega=0.4, alpha=0.5, gamma=0.1, f2=1.0):
    """One run of ES on the static map; returns the lambda_d trace (1/s), shape (n_steps,)."""
    lam_hat, zeta, J_prev = lambda_ini, 0.0, 0.0
    out = np.empty(n_steps)
    for k in range(n_steps):
        lam = lam_hat + alpha * np.cos(omega * k)                   # (26)
        out[k] = lam
        J = 0.5 * f2 * (lam - LAMBDA_STAR) ** 2
        zeta = -h * zeta + J_prev                                    # (24)
        eta = J - (1 + h) * zeta
        lam_hat = float(np.clip(lam_hat - gamma * alpha * np.cos(omega * k) * eta, 1.0, 100.0))  # (25), descent
        J_prev = J
    return out


def _fake_run_once(lambda_ini):
    lam = _es_run(lambda_ini)
    m = lam.size
    t = np.arange(m) * 0.002
    err_rad = np.radians(E_STAR + A_ERR * (lam - LAMBDA_STAR) ** 2)
    q_ref = np.zeros((m, N_JOINTS))
    q = q_ref + err_rad[:, None] * np.array([0.5, 1.0, 2.0])   # joint index 1 carries e(lambda)
    xhat1 = q.copy()
    return iteration_metrics(t, q, q_ref, xhat1, np.repeat(lam[:, None], N_JOINTS, 1),
                             lambda_d_ini=lambda_ini, joint=1, joint_names=("a", "b", "c"))


def test_protocol_from_below_cost_falls_and_lambda_rises_to_optimum():
    res = tune(_fake_run_once, 10.0, TuningProtocol(joint=1, threshold_deg=0.05, max_iterations=20))
    crit = res.criterion_deg()
    lam_max = np.array([it.lambda_d_max for it in res.iterations])
    assert res.converged and res.stop_reason == "converged"
    assert res.iterations_to_converge == len(res.iterations) >= 2
    assert np.all(np.diff(crit) < 0), crit                 # the cost falls every iteration
    assert np.all(np.diff(lam_max) > 0), lam_max           # lambda moves toward the better side
    assert lam_max[-1] < LAMBDA_STAR + 3.0                 # and does not run far past it
    # the next iteration starts at the previous maximum (the paper's rule)
    for prev, nxt in zip(res.iterations, res.iterations[1:]):
        assert nxt.lambda_d_ini == prev.lambda_d_max
    # criterion of the converging iteration is what is reported, and meets the threshold
    assert_allclose(res.e_mean_deg, crit[-1])
    assert res.e_mean_deg < 0.05
    assert res.lambda_star == res.iterations[-1].lambda_d_max
    js = res.to_json()
    assert [d["index"] for d in js["iterations"]] == list(range(1, len(crit) + 1))
    assert js["converged"] is True and js["iterations_to_converge"] == len(crit)
    assert {"lambda_d_min", "lambda_d_max", "mean_abs_err_deg"} <= set(js["iterations"][0])
    assert len(js["iterations"][0]["joints"]) == N_JOINTS
    assert "converged" in format_table(res)


def test_carry_max_cannot_descend_but_carry_final_does():
    # From above the optimum, the paper's "start from the maximum" rule ratchets lambda up
    # (the max of a run is at least lambda_ini + alpha, the dither's first value), while
    # carrying the final value lets ES descend toward lambda*.
    up = tune(_fake_run_once, 40.0, TuningProtocol(threshold_deg=1e-6, max_iterations=3, carry="max"))
    down = tune(_fake_run_once, 40.0, TuningProtocol(threshold_deg=1e-6, max_iterations=3, carry="final"))
    assert all(b.lambda_d_ini >= a.lambda_d_ini + 0.5 - 1e-9
               for a, b in zip(up.iterations, up.iterations[1:]))
    finals = [it.lambda_d_final for it in down.iterations]
    assert np.all(np.diff(finals) < 0) and finals[-1] > LAMBDA_STAR
    assert down.criterion_deg()[-1] < up.criterion_deg()[-1]
    assert not up.converged and up.stop_reason == "max_iterations"
    assert up.iterations_to_converge is None


def test_divergence_stops_the_protocol():
    def run_once(lam):
        m = 10
        t = np.arange(m) * 0.002
        q = np.zeros((m, 2))
        q[-1, 0] = np.radians(90.0)
        return iteration_metrics(t, q, np.zeros((m, 2)), q, np.full((m, 2), lam),
                                 lambda_d_ini=lam, joint=1)
    res = tune(run_once, 10.0, TuningProtocol(joint=1))
    assert res.stop_reason == "diverged" and not res.converged and len(res.iterations) == 1


def test_iteration_metrics_window_and_values():
    t = np.arange(5) * 1.0
    q_ref = np.zeros((5, 2))
    q = np.radians(np.array([[9.0, 0], [1, 1], [-1, 2], [1, 3], [-1, 4]]))
    xhat1 = q * 0.5
    lam = np.array([[10.0, 10], [11, 10], [9, 10], [12, 10], [10.5, 10]])
    it = iteration_metrics(t, q, q_ref, xhat1, lam, lambda_d_ini=10.0, joint=0, metric_from_s=1.0)
    assert_allclose(it.mean_abs_err_deg, [1.0, 2.5])          # hold sample t=0 excluded
    assert_allclose(it.mean_abs_ehat_deg, [0.5, 1.25])
    assert_allclose(it.max_abs_err_deg, [1.0, 4.0])
    assert_allclose(it.max_abs_err_all_deg, [9.0, 4.0])
    assert_allclose(it.rmse_deg, [1.0, np.sqrt(np.mean([1, 4, 9, 16]))])
    assert (it.lambda_d_min, it.lambda_d_max, it.lambda_d_final) == (9.0, 12.0, 10.5)
    assert it.delta_lambda_d == 3.0 and not it.diverged
    # a start-up gain schedule's gains (here 50 1/s at t < 2 s) are not ES's: left out of min/max
    lam[:2, 0] = 50.0
    it = iteration_metrics(t, q, q_ref, xhat1, lam, lambda_d_ini=10.0, joint=0, metric_from_s=1.0,
                           lambda_from_s=2.0)
    assert (it.lambda_d_min, it.lambda_d_max) == (9.0, 12.0)


def test_bad_protocol_settings_are_named():
    with pytest.raises(ParameterError, match="max_iterations"):
        TuningProtocol(max_iterations=0)
    with pytest.raises(ParameterError, match="carry"):
        TuningProtocol(carry="mean")
    with pytest.raises(ParameterError, match="lambda_d_ini"):
        tune(_fake_run_once, -1.0)
    with pytest.raises(ParameterError, match="metric_from_s"):
        iteration_metrics(np.zeros(2), np.zeros((2, 1)), np.zeros((2, 1)), np.zeros((2, 1)),
                          np.zeros((2, 1)), lambda_d_ini=1.0, joint=0, metric_from_s=5.0)
