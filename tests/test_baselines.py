"""Analytic tests of the baseline controllers (controller/baselines.py).

Every plant here is simulated in the test itself with a known model, so the
expected behaviour is derived, not recorded.
"""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from smcspo.controller.baselines import (ComputedTorqueController, PDController, PlainSMC,
                                  pd_gains_from_model)
from smcspo.common.errors import ParameterError


def _simulate_1dof(ctrl, J, B, psi, q0, qd0, dt, n_steps, ref=lambda t: (0.0, 0.0, 0.0)):
    """Semi-implicit Euler on J qdd + B qd = tau + J psi (psi: constant acceleration, rad/s^2)."""
    q, qd = float(q0), float(qd0)
    qs = np.empty(n_steps + 1)
    qs[0] = q
    for k in range(n_steps):
        t = k * dt
        r = ref(t)
        out = ctrl.step(k, t, np.array([q]), np.array([qd]), np.array([r[0]]),
                        np.array([r[1]]), np.array([r[2]]))
        qdd = (out.tau[0] - B * qd) / J + psi
        qd += dt * qdd
        q += dt * qd
        qs[k + 1] = q
    return qs, qd


def test_pd_double_integrator_matches_critically_damped_solution():
    # J qdd = tau with Kp = J wn^2, Kd = 2 J wn: e(t) = e0 (1 + wn t) exp(-wn t).
    J, wn, e0 = 2.0, 10.0, 0.1
    Kp, Kd = pd_gains_from_model(J, 0.0, wn, 1.0)
    assert_allclose([Kp[0], Kd[0]], [J * wn**2, 2 * J * wn])
    ctrl = PDController(Kp, Kd, tau_max=1e6)
    dt, T = 1e-4, 1.0
    qs, _ = _simulate_1dof(ctrl, J, 0.0, 0.0, e0, 0.0, dt, int(T / dt))
    t = np.arange(qs.size) * dt
    expected = e0 * (1 + wn * t) * np.exp(-wn * t)
    # semi-implicit Euler: global error O(dt) with constant ~ wn * e0; 5x margin
    assert_allclose(qs, expected, atol=5 * wn * dt * e0)


def test_pd_gravity_not_compensated_offset():
    # A constant load acceleration psi (gravity) settles at e = J psi / Kp.
    J, psi = 1.5, -9.0
    ctrl = PDController(Kp=300.0, Kd=40.0, tau_max=1e6)
    qs, qd = _simulate_1dof(ctrl, J, 0.0, psi, 0.0, 0.0, 1e-3, 5000)
    # the discrete fixed point equals the continuous one; residual decays as exp(-5 t)
    assert_allclose(qs[-1], J * psi / 300.0, rtol=1e-6)
    assert abs(qd) < 1e-8


def test_pd_saturates_and_reports_it():
    ctrl = PDController(Kp=[100.0, 100.0], Kd=0.0, tau_max=[5.0, 1000.0])
    out = ctrl.step(0, 0.0, np.array([1.0, 1.0]), np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2))
    assert_allclose(out.tau_cmd, [-100.0, -100.0])
    assert_allclose(out.tau, [-5.0, -100.0])
    assert out.saturated.tolist() == [True, False]
    assert np.all(np.isfinite(out.lambda_d)) and np.all(out.cost == 0.0)


def test_plain_smc_steady_state_error_inside_boundary_layer():
    # s' = -(K/eps_c) s + psi  =>  s_ss = eps_c psi / K, e_ss = s_ss / c (class docstring).
    J, B, psi = 0.8, 0.3, 12.0
    c, K, eps_c = 20.0, 30.0, 0.5
    ctrl = PlainSMC(J=J, B=B, c=c, K=K, eps_c=eps_c, tau_max=1e6)
    qs, qd = _simulate_1dof(ctrl, J, B, psi, 0.05, 0.0, 1e-3, 6000)
    assert_allclose(qs[-1], eps_c * psi / (K * c), rtol=1e-6)
    assert abs(qd) < 1e-8


def test_plain_smc_tracks_moving_reference_without_perturbation():
    # exact model, no perturbation, start on the reference: s stays 0 up to Euler error
    J, B = 1.0, 0.5
    ctrl = PlainSMC(J=J, B=B, c=10.0, K=5.0, eps_c=0.1, tau_max=1e6)

    def ref(t):
        return np.sin(t), np.cos(t), -np.sin(t)
    dt = 1e-3
    qs, _ = _simulate_1dof(ctrl, J, B, 0.0, 0.0, 1.0, dt, 3000, ref=ref)
    t = np.arange(qs.size) * dt
    # per-step mismatch of semi-implicit Euler vs the sine is O(dt^2); closed loop keeps it O(dt)
    assert np.max(np.abs(qs - np.sin(t))) < 5 * dt


def test_plain_smc_filtered_difference_velocity():
    dt, fc, a = 0.002, 20.0, 0.7
    ctrl = PlainSMC(J=1.0, B=0.0, c=1.0, K=1.0, eps_c=1.0, tau_max=1e6,
                    velocity="difference", velocity_cutoff_hz=fc, dt=dt)
    alpha = 1 - np.exp(-2 * np.pi * fc * dt)
    vs = []
    for k in range(50):
        out = ctrl.step(k, k * dt, np.array([a * k * dt]), np.array([123.0]),
                        np.zeros(1), np.zeros(1), np.zeros(1))
        vs.append(out.xhat2[0])
    # v_0 = 0; for k >= 1 the raw difference is exactly a: v_k = a (1 - (1 - alpha)^k)
    k = np.arange(50)
    assert_allclose(vs, a * (1 - (1 - alpha) ** k), rtol=1e-12, atol=1e-12)
    # state round trip reproduces the next output
    st = ctrl.get_state()
    o1 = ctrl.step(50, 0.1, np.array([a * 50 * dt]), np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1))
    ctrl.set_state(st)
    o2 = ctrl.step(50, 0.1, np.array([a * 50 * dt]), np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1))
    assert_allclose(o1.tau, o2.tau, rtol=0, atol=0)


# --- computed torque on a two-link planar arm with a known model ---------------------------
_M1, _M2, _L1, _L2, _G = 1.0, 0.7, 0.5, 0.4, 9.81  # point masses at the link tips


def _arm_M(q):
    c2 = np.cos(q[1])
    m11 = (_M1 + _M2) * _L1**2 + _M2 * _L2**2 + 2 * _M2 * _L1 * _L2 * c2
    m12 = _M2 * _L2**2 + _M2 * _L1 * _L2 * c2
    return np.array([[m11, m12], [m12, _M2 * _L2**2]])


def _arm_h(q, qd):
    s2 = np.sin(q[1])
    hc = _M2 * _L1 * _L2 * s2
    cor = np.array([-hc * (2 * qd[0] * qd[1] + qd[1] ** 2), hc * qd[0] ** 2])
    g = np.array([(_M1 + _M2) * _G * _L1 * np.cos(q[0]) + _M2 * _G * _L2 * np.cos(q[0] + q[1]),
                  _M2 * _G * _L2 * np.cos(q[0] + q[1])])
    return cor + g


def _ctc_max_error(dt, T=2.0):
    ctrl = ComputedTorqueController(_arm_M, _arm_h, Kp=100.0, Kd=20.0, tau_max=1e6, n=2)

    def ref(t):
        return (np.array([0.5 * np.sin(2 * t), 0.3 * np.cos(3 * t)]),
                np.array([np.cos(2 * t), -0.9 * np.sin(3 * t)]),
                np.array([-2 * np.sin(2 * t), -2.7 * np.cos(3 * t)]))

    x = np.concatenate(ref(0.0)[:2])  # start on the reference

    def f(x, tau):
        q, qd = x[:2], x[2:]
        return np.concatenate([qd, np.linalg.solve(_arm_M(q), tau - _arm_h(q, qd))])

    err = 0.0
    for k in range(int(round(T / dt))):
        t = k * dt
        qr, qdr, qddr = ref(t)
        tau = ctrl.step(k, t, x[:2], x[2:], qr, qdr, qddr).tau  # zero-order hold over dt
        k1 = f(x, tau)
        k2 = f(x + dt / 2 * k1, tau)
        k3 = f(x + dt / 2 * k2, tau)
        k4 = f(x + dt * k3, tau)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        err = max(err, float(np.max(np.abs(x[:2] - ref(t + dt)[0]))))
    return err


def test_ctc_exact_model_tracks_up_to_zero_order_hold():
    # With the exact model the only error source is the ZOH of tau over dt (RK4 integrates
    # the plant essentially exactly): the error is first order in dt.
    e1 = _ctc_max_error(0.002)
    e2 = _ctc_max_error(0.001)
    assert e1 < 1e-3  # bound: |qdd_ref'| dt / Kp-ish ~ 8 * 0.002 / 20 ~ 1e-3 rad
    assert 1.6 < e1 / e2 < 2.5, (e1, e2)


def test_ctc_rejects_bad_model_shape():
    ctrl = ComputedTorqueController(lambda q: np.eye(3), _arm_h, Kp=1.0, Kd=1.0, tau_max=1.0, n=2)
    with pytest.raises(ParameterError, match="model callables"):
        ctrl.step(0, 0.0, np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2))


def test_bad_parameters_are_named():
    with pytest.raises(ParameterError, match="eps_c"):
        PlainSMC(J=1.0, B=0.0, c=1.0, K=1.0, eps_c=0.0, tau_max=1.0)
    with pytest.raises(ParameterError, match="Kp"):
        PDController(Kp=[1.0, -1.0], Kd=0.0, tau_max=1.0)
    with pytest.raises(ParameterError, match="velocity"):
        PlainSMC(J=1.0, B=0.0, c=1.0, K=1.0, eps_c=1.0, tau_max=1.0, velocity="guess")
