"""The sliding perturbation observer (9)-(12) under rule (23), and SMCSPO on a 1-DOF plant."""

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from smcspo.controller.adaptive import AdaptiveController, ControllerConfig
from smcspo.controller.smcspo import gains_from_lambda, stability_margins

LAMBDAS = [3.0, 10.0, 24.0, 80.0]


def continuous_error_jacobian(lam, eps_o):
    """Error dynamics inside the boundary layer (|xtilde1| <= eps_o), states
    (xtilde1, xtilde2, psi_tilde), constant psi, alpha1 = alpha2 = 0:
    xtilde1' = xtilde2 - (k1/eps_o) xtilde1                                   (13)
    xtilde2' = -(k2/eps_o) xtilde1 + psi_tilde                               (14)
    psi_tilde' = psi_hat' = -alpha3^2 (k2/eps_o) xtilde1     from (10)-(12), psi_hat algebraic."""
    g = gains_from_lambda(lam, eps_o, 1.0)
    return np.array([[-g.k1 / eps_o, 1.0, 0.0],
                     [-g.k2 / eps_o, 0.0, 1.0],
                     [-g.alpha3 ** 2 * g.k2 / eps_o, 0.0, 0.0]])


@pytest.mark.parametrize("lam", LAMBDAS)
@pytest.mark.parametrize("eps_o", [0.01, 0.2])
def test_continuous_error_dynamics_triple_pole(lam, eps_o):
    """Rule (23) gives s^3 + 3 lam s^2 + 3 lam^2 s + lam^3 = (s + lam)^3. The characteristic
    polynomial is compared (well conditioned, rtol 1e-12); eigenvalues of a defective triple
    root are perturbed by ~ (1e-16)^(1/3) relative, so they are compared to 1e-4 relative."""
    A = continuous_error_jacobian(lam, eps_o)
    assert_allclose(np.poly(A), [1.0, 3 * lam, 3 * lam ** 2, lam ** 3], rtol=1e-12)
    assert_allclose(np.linalg.eigvals(A).real, -lam, rtol=1e-4)
    assert np.abs(np.linalg.eigvals(A).imag).max() < 1e-4 * lam


def discrete_observer_jacobian(lam, eps_o, dt, kernel):
    """Jacobian of the controller's observer update xhat(k) -> xhat(k+1) (item 9), with the
    plant at rest at x1 = 0 and zero applied input (B = 0, tau clipped to ~0, ES off): the
    observer error dynamics of one discrete step, by central differences inside the boundary
    layer (the map is affine there, so the differences are exact up to rounding)."""
    ctl = AdaptiveController(ControllerConfig(J=[1.0], B=[0.0], eps_o=[eps_o], eps_c=[1.0],
                                              tau_max=[1e-300], dt=dt, lambda_d_ini=lam,
                                              es_enabled=False, kernel=kernel))
    z = np.zeros(1)

    def f(x):
        st = ctl.get_state()
        st.smcspo.xhat[...] = np.reshape(x, (3, 1))
        st.smcspo.initialised = True
        ctl.set_state(st)
        ctl.step(1, dt, z, z, z, z, z)
        return ctl.get_state().smcspo.xhat[:, 0].copy()

    d = 1e-4 * eps_o
    M = np.empty((3, 3))
    for i in range(3):
        e = np.zeros(3)
        e[i] = d
        M[:, i] = (f(e) - f(-e)) / (2 * d)
    return M


@pytest.mark.parametrize("kernel", ["modular", "fused"])
@pytest.mark.parametrize("lam", LAMBDAS)
def test_discrete_observer_step_eigenvalues(lam, kernel):
    """Forward Euler maps the triple pole -lam to a triple eigenvalue 1 - lam dt of the
    step (in xhat coordinates, a similarity transform of the error coordinates). That equals
    exp(-lam dt) to O(dt^2): |1 - lam dt - exp(-lam dt)| <= (lam dt)^2 / 2."""
    dt, eps_o = 0.002, 0.1
    M = discrete_observer_jacobian(lam, eps_o, dt, kernel)
    z = 1 - lam * dt
    assert_allclose(np.poly(M), np.poly([z, z, z]), rtol=1e-9, atol=1e-11)
    assert_allclose(np.linalg.eigvals(M).real, z, atol=1e-4)
    assert abs(z - math.exp(-lam * dt)) <= (lam * dt) ** 2 / 2
    # and the continuous Jacobian is (M - I)/dt up to a similarity: same polynomial
    assert_allclose(np.poly((M - np.eye(3)) / dt), np.poly(continuous_error_jacobian(lam, eps_o)),
                    rtol=1e-6)


def simulate(psi_fn, lam=20.0, J=0.5, B=0.2, eps=0.5, T=3.0, dt=0.002, substeps=3):
    """Closed loop on x'' = u/J - (B/J) x' + psi(t), RK4 with `substeps` sub-steps per dt and
    tau held constant over each dt (zero-order hold, conventions). Reference xd = 0.5 sin t."""
    ctl = AdaptiveController(ControllerConfig(J=[J], B=[B], eps_o=eps, eps_c=eps, es_enabled=False,
                                              lambda_d_ini=lam, dt=dt))
    x = np.array([0.1, 0.0])
    ts, psi_hat, psi, err = [], [], [], []

    def f(t, s, tau):
        return np.array([s[1], tau / J - B / J * s[1] + psi_fn(t)])

    n = int(round(T / dt))
    for k in range(n):
        t = k * dt
        ref = [np.array([0.5 * math.sin(t)]), np.array([0.5 * math.cos(t)]),
               np.array([-0.5 * math.sin(t)])]
        out = ctl.step(k, t, x[:1].copy(), x[1:].copy(), *ref)
        ts.append(t)
        psi_hat.append(out.psi_hat[0])
        psi.append(psi_fn(t))
        err.append(x[0] - ref[0][0])
        tau = out.tau[0]
        h = dt / substeps
        for i in range(substeps):
            s = t + i * h
            k1 = f(s, x, tau)
            k2 = f(s + h / 2, x + h / 2 * k1, tau)
            k3 = f(s + h / 2, x + h / 2 * k2, tau)
            k4 = f(s + h, x + h * k3, tau)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return np.array(ts), np.array(psi_hat), np.array(psi), np.array(err)


def test_constant_perturbation_estimated_and_tracked():
    """Constant psi = -5.9 rad/s^2 (gravity-like). Inside the boundary layers the observer gives
    psi_hat = lam^3/(s+lam)^3 psi (derived from (13), (14), (12)), so for a constant psi the
    continuous-time estimation error decays to zero with the triple pole -lam, and the tracking
    error follows s_hat' = -lam s_hat - 3 lam xtilde2 (22), also -> 0. What remains is the
    discretisation: the forward-Euler observer sampled every dt lags the continuous plant by
    O(dt), so |psi_hat - psi| = O(dt |x^(3)|) and |e| = O(dt |x'|) with unit-order constants;
    with |x^(3)|, |x'| <= 0.5 and dt = 2 ms we assert |psi_hat - psi| < 2 dt 0.5 = 2e-3 rad/s^2
    and |e| < dt 0.5 = 1e-3 rad after 1.5 s (30/lam: the start transient, e^-30, is gone).
    Measured: 4.8e-4 and 5e-5."""
    dt = 0.002
    t, ph, p, e = simulate(lambda t: -5.9, dt=dt)
    late = t > 1.5
    assert np.abs(ph[late] - p[late]).max() < 2 * dt * 0.5
    assert np.abs(e[late]).max() < dt * 0.5
    # the transient really happened (the test can fail): psi_hat started at 0
    assert abs(ph[0]) == 0.0 and np.abs(ph - p)[: 10].max() > 5.0


def test_slowly_varying_perturbation():
    """psi = -5.9 + A sin(w t), A = 3 rad/s^2, w = 2 rad/s. From psi_hat/psi = lam^3/(s+lam)^3:
    psi_tilde ~ -(3 s/lam) psi at low frequency, so |psi_hat - psi| ~ 3 A w / lam = 0.9 rad/s^2
    (lam = 20); xtilde2 = -(s+3lam) s/(s+lam)^3 psi ~ 3 A w/lam^2, s_hat ~ 3 xtilde2 (22),
    ehat ~ s_hat/lam and xtilde1 ~ A w / lam^3, so |e| <~ 10 A w / lam^3 = 7.5e-3 rad.
    We assert 1.3x these (margin for the O(lam dt) = 4 % discretisation and higher-order terms;
    measured 0.899 and 7.3e-3); and a 2x slower observer (lam = 10) must do measurably worse
    (the bound scales with 1/lam)."""
    A, w, lam = 3.0, 2.0, 20.0
    psi_fn = lambda t: -5.9 + A * math.sin(w * t)  # noqa: E731
    t, ph, p, e = simulate(psi_fn, lam=lam)
    late = t > 1.5
    assert np.abs(ph[late] - p[late]).max() < 1.3 * 3 * A * w / lam
    assert np.abs(e[late]).max() < 1.3 * 10 * A * w / lam ** 3
    t2, ph2, p2, e2 = simulate(psi_fn, lam=lam / 2)
    assert np.abs(ph2[late] - p2[late]).max() > 1.5 * np.abs(ph[late] - p[late]).max()


def test_stability_margins_closed_form():
    """(35) under (23): K - k1^2/eps_o = lam (eps_c - 9 lam eps_o); (41): lam - |s|/(9 eps_o)."""
    m35, m41 = stability_margins([10.0, 20.0], [0.1, 0.01], [0.5, 5.0], [0.3, -1.0])
    assert_allclose(m35, [10 * (0.5 - 9 * 10 * 0.1), 20 * (5.0 - 9 * 20 * 0.01)], rtol=1e-12)
    assert_allclose(m41, [10 - 0.3 / 0.9, 20 - 1.0 / 0.09], rtol=1e-12)
