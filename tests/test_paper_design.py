"""The frozen-pose linear model of orchestrator/experiments/paper_design.py against the real controller.

The linear one-sample matrix is derived independently from docs/conventions.md
(inside both boundary layers); it must reproduce AdaptiveController (ES off)
driving a linear plant ``qdd = M^-1 tau`` to rounding error, and its growth
rate must predict whether that closed loop grows or decays.
"""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from smcspo.controller.adaptive import AdaptiveController, ControllerConfig
from smcspo.orchestrator.experiments.paper_design import closed_loop_matrix, growth_rate, modal_ratios

DT = 0.002


def _simulate(M_inv, J, B, lam, q0, n_steps):
    n = len(J)
    ctl = AdaptiveController(ControllerConfig(J=J, B=B, eps_o=1e6, eps_c=1e6, lambda_d_ini=lam,
                                              es_enabled=False, dt=DT, n_joints=n))
    q, qd = np.array(q0, float), np.zeros(n)
    z = np.zeros(n)
    qs = [q.copy()]
    for k in range(n_steps):
        tau = ctl.step(k, k * DT, q, qd, z, z, z).tau
        qd = qd + DT * M_inv @ tau          # semi-implicit Euler, as PyBullet
        q = q + DT * qd
        qs.append(q.copy())
    return np.array(qs)


def _linear(M_inv, J, B, lam, q0, n_steps):
    n = len(J)
    A = closed_loop_matrix(M_inv, J, B, np.full(n, lam), DT)
    x = np.concatenate([q0, np.zeros(n), np.zeros(n), q0, np.zeros(n)])  # conventions item 2
    qs = [x[3 * n:4 * n].copy()]
    for _ in range(n_steps):
        x = A @ x
        qs.append(x[3 * n:4 * n].copy())
    return np.array(qs)


def test_linear_model_reproduces_the_controller():
    rng = np.random.default_rng(3)
    G = rng.normal(size=(3, 3))
    M = G @ G.T + np.diag([1.0, 0.5, 0.2])
    J = np.diag(M) * np.array([1.0, 0.8, 1.3])
    B = np.array([0.1, 0.0, 0.05])
    q0 = np.array([0.01, -0.02, 0.015])
    M_inv = np.linalg.inv(M)
    sim = _simulate(M_inv, J, B, 20.0, q0, 400)
    lin = _linear(M_inv, J, B, 20.0, q0, 400)
    # same algebra, different operation order: agreement to a few ulps of the state scale
    assert_allclose(lin, sim, rtol=0, atol=1e-12)


@pytest.mark.parametrize("r, grows", [(1.0, False), (2.0, False), (6.0, True), (0.1, True)])
def test_growth_rate_predicts_the_closed_loop(r, grows):
    # one joint, model inertia J = 1, true inertia 1/r
    rate = growth_rate(np.array([[r]]), [1.0], [0.0], [24.0], DT)
    assert (rate > 0) == grows
    # 500 steps: an unstable run stays far inside the (huge) boundary layers, so it is linear
    qs = _simulate(np.array([[r]]), [1.0], [0.0], 24.0, [0.01], 500)
    head, tail = np.abs(qs[100:200]).max(), np.abs(qs[400:500]).max()
    # the envelope follows exp(rate t); the windows are 0.6 s apart
    assert (tail > head) == grows
    assert np.log(tail / head) / 0.6 == pytest.approx(rate, abs=0.35 * abs(rate) + 0.5)


def test_modal_ratios_of_a_diagonal_arm_are_the_inertia_ratios():
    M = np.diag([2.0, 0.5])
    assert_allclose(modal_ratios(lambda q: M, [0.0, 0.0], [1.0, 1.0]), [0.5, 2.0])
