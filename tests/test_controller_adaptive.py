"""AdaptiveController: discretisation pinned against a scalar reference of
docs/conventions.md, state copy/restore, parameter and input validation."""

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from smcspo.controller.adaptive import AdaptiveController, ControllerConfig, ControlOutput
from smcspo.common.errors import ParameterError


def clip1(y):
    return max(-1.0, min(1.0, y))


class ScalarReference:
    """conventions.md "One step, in order", written literally for one joint with floats."""

    def __init__(self, J, B, eps_o, eps_c, tau_max, lam_ini, dt, h, omega, alpha, gamma,
                 lmin, lmax, w, es_enabled=True, cost="es"):
        self.__dict__.update(locals())
        self.x1 = self.x2 = self.x3 = 0.0
        self.init = False
        self.zeta = 0.0
        self.J_prev = 0.0
        self.lh = lam_ini
        self.lam = lam_ini + (alpha if es_enabled else 0.0)
        self.v_prev = 0.0

    def step(self, k, t, x1m, x2m, xd, xdv, xdd):
        lam = self.lam
        k1 = 3 * lam * self.eps_o                                      # 1
        k2 = lam * k1
        a3 = math.sqrt(lam / 3)
        c = lam
        K = lam * self.eps_c
        if not self.init:                                              # 2
            self.x1, self.x2, self.x3 = x1m, 0.0, 0.0
            self.init = True
        x1, x2, x3 = self.x1, self.x2, self.x3
        eo, ec = self.eps_o, self.eps_c
        xt1 = x1 - x1m                                                 # 3
        so = clip1(xt1 / eo)
        psi = a3 * (a3 * x2 - x3)                                      # 4
        e = x1 - xd                                                    # 5
        ed = x2 - k1 * so - xdv
        s = ed + c * e
        ubar = (1 / a3) * (-K * clip1(s / ec)                          # 6
                           + xt1 * (k2 / eo + c * k1 / eo - k1 ** 2 / eo ** 2)
                           - c * (x2 - xdv) + xdd - psi)
        tc = self.J * a3 * ubar + self.B * x2                          # 7
        tau = max(-self.tau_max, min(self.tau_max, tc))
        ua = (tau - self.B * x2) / (self.J * a3)
        g = self.w[0] * ed + self.w[1] * e + self.w[2] * (x2 - x2m)    # 8
        if self.cost == "es":
            Jk = g * g
        else:  # tise, N = 1
            v = t * g * g
            Jk = 0.5 * (self.v_prev + v)
            self.v_prev = v
        self.x1 = x1 + self.dt * (x2 - k1 * so)                        # 9
        self.x2 = x2 + self.dt * (-k2 * so + a3 * ua + psi)
        self.x3 = x3 + self.dt * a3 ** 2 * (a3 * x2 + ua - x3)
        self.zeta = -self.h * self.zeta + self.J_prev                  # 10
        eta = Jk - (1 + self.h) * self.zeta
        self.J_prev = Jk
        out = dict(tau=tau, tau_cmd=tc, saturated=tau != tc, lambda_d=lam, lambda_hat=self.lh,
                   cost=Jk, cost_hp=eta, xhat1=x1, xhat2=x2, xhat3=x3, psi_hat=psi, s_hat=s)
        if self.es_enabled:
            lh = self.lh - self.gamma * self.alpha * math.cos(self.omega * k) * eta
            self.lh = min(self.lmax, max(self.lmin, lh))
            self.lam = self.lh + self.alpha * math.cos(self.omega * (k + 1))
        return out


def _plant_step(q, qd, tau, J, B, psi, dt):
    """Exact-enough decoupled plant for driving both implementations identically."""
    qdd = tau / J - B / J * qd + psi
    return q + dt * qd + 0.5 * dt * dt * qdd, qd + dt * qdd


KERNELS = ["modular", "fused"]


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("cost", ["es", "tise"])
@pytest.mark.parametrize("tau_max", [math.inf, 0.8])
def test_step_matches_scalar_reference(cost, tau_max, kernel):
    """30 closed-loop steps, 3 joints with different parameters, gamma large enough that
    lambda_d moves visibly and the projection and torque clipping both act (tau_max = 0.8).
    The vectorised step may reorder the algebra of (21)/(23) (e.g. the bracket is
    -3 lambda_d^2 in closed form), so agreement is to rounding: rtol 1e-10."""
    n = 3
    J = np.array([0.8, 0.3, 0.05])
    B = np.array([0.2, 0.0, 0.01])
    eps_o = np.array([0.05, 0.1, 0.2])
    eps_c = np.array([0.1, 0.2, 0.05])
    dt, h, omega, alpha, gamma = 0.002, 0.5, 0.4, 0.5, 5e4
    lmin, lmax = 5.0, 12.0
    w = (0.1, 0.8, 0.1)
    cfg = ControllerConfig(J=J, B=B, eps_o=eps_o, eps_c=eps_c, tau_max=tau_max, lambda_d_ini=10.0,
                           h=h, omega=omega, alpha=alpha, gamma=gamma, lambda_min=lmin,
                           lambda_max=lmax, cost=cost, weights=w, dt=dt, kernel=kernel)
    ctl = AdaptiveController(cfg)
    refs = [ScalarReference(J[j], B[j], eps_o[j], eps_c[j], tau_max, 10.0, dt, h, omega, alpha,
                            gamma, lmin, lmax, w, cost=cost) for j in range(n)]
    q = np.array([0.1, -0.2, 0.3])
    qd = np.zeros(n)
    psi = np.array([-3.0, 5.0, 40.0])
    saw_sat = False
    for k in range(30):
        t = k * dt
        xd = 0.2 * np.sin(3 * t + np.arange(n))
        xdv = 0.6 * np.cos(3 * t + np.arange(n))
        xdd = -1.8 * np.sin(3 * t + np.arange(n))
        out = ctl.step(k, t, q, qd, xd, xdv, xdd)
        assert isinstance(out, ControlOutput)
        for j in range(n):
            ref = refs[j].step(k, t, q[j], qd[j], xd[j], xdv[j], xdd[j])
            for name, val in ref.items():
                got = getattr(out, name)[j]
                if name == "saturated":
                    assert got == val, (k, j, name)
                else:
                    assert_allclose(got, val, rtol=1e-10, atol=1e-12, err_msg=f"k={k} joint={j} {name}")
        saw_sat |= bool(out.saturated.any())
        q, qd = _plant_step(q, qd, out.tau, J, B, psi, dt)
    assert saw_sat == math.isfinite(tau_max)


@pytest.mark.parametrize("kernel", KERNELS)
def test_state_copy_restore_is_bit_identical(kernel):
    cfg = ControllerConfig(J=[0.5, 0.2], B=0.1, lambda_d_ini=15.0, gamma=1e4, cost="tise", kernel=kernel)
    ctl = AdaptiveController(cfg)
    rng = np.random.default_rng(1)
    inputs = [rng.normal(size=(5, 2)) * 0.1 for _ in range(40)]
    for k in range(20):
        ctl.step(k, k * 0.002, *inputs[k])
    saved = ctl.get_state()
    first = [ctl.step(k, k * 0.002, *inputs[k]) for k in range(20, 40)]
    after = ctl.get_state()
    assert after != saved
    ctl.set_state(saved)
    assert ctl.get_state() == saved
    second = [ctl.step(k, k * 0.002, *inputs[k]) for k in range(20, 40)]
    for a, b in zip(first, second):
        for name in ControlOutput.__slots__:
            assert_array_equal(getattr(a, name), getattr(b, name))
    assert ctl.get_state() == after
    # a fresh controller given the saved state reproduces too
    other = AdaptiveController(cfg)
    other.set_state(saved.copy())
    third = [other.step(k, k * 0.002, *inputs[k]) for k in range(20, 40)]
    assert_array_equal(third[-1].tau, first[-1].tau)


@pytest.mark.parametrize("kernel", KERNELS)
def test_reset_repeats_run(kernel):
    cfg = ControllerConfig(J=[0.5, 0.2], gamma=1e3, kernel=kernel)
    ctl = AdaptiveController(cfg)
    x = [np.full(2, 0.05), np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2)]
    a = [ctl.step(k, k * 0.002, *x).tau for k in range(10)]
    ctl.reset()
    b = [ctl.step(k, k * 0.002, *x).tau for k in range(10)]
    assert_array_equal(np.array(a), np.array(b))


@pytest.mark.parametrize("kernel", KERNELS)
def test_outputs_are_fresh_arrays(kernel):
    ctl = AdaptiveController(ControllerConfig(J=[1.0, 1.0], kernel=kernel))
    x = [np.full(2, 0.05), np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2)]
    o1 = ctl.step(0, 0.0, *x)
    keep = o1.xhat1.copy()
    ctl.step(1, 0.002, *x)
    assert_array_equal(o1.xhat1, keep)


@pytest.mark.parametrize("kernel", KERNELS)
def test_es_disabled_keeps_lambda(kernel):
    ctl = AdaptiveController(ControllerConfig(J=[1.0, 1.0], es_enabled=False, lambda_d_ini=7.0,
                                              kernel=kernel))
    x = [np.full(2, 0.05), np.zeros(2), np.full(2, 0.1), np.zeros(2), np.zeros(2)]
    for k in range(20):
        out = ctl.step(k, k * 0.002, *x)
        assert_array_equal(out.lambda_d, [7.0, 7.0])
    assert np.isfinite(out.cost_hp).all()


@pytest.mark.parametrize("kernel", KERNELS)
def test_shared_mode_one_gain_sum_and_index(kernel):
    x = [np.array([0.05, -0.02, 0.01]), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3)]
    for shared_cost in ("sum", 1):
        ctl = AdaptiveController(ControllerConfig(J=[1.0, 0.5, 0.2], es_mode="shared", kernel=kernel,
                                                  shared_cost=shared_cost, gamma=1e5, cost="es"))
        per = AdaptiveController(ControllerConfig(J=[1.0, 0.5, 0.2], gamma=1e5, cost="es", kernel=kernel))
        for k in range(15):
            out = ctl.step(k, k * 0.002, *x)
            p = per.step(k, k * 0.002, *x)
            assert_array_equal(out.lambda_d, np.full(3, out.lambda_d[0]))
            expected = p.cost.sum() if shared_cost == "sum" else p.cost[1]
            if k == 0:
                assert_allclose(out.cost, expected, rtol=1e-12)
        assert not np.all(out.lambda_d == 10.5)


# -- validation ---------------------------------------------------------------------

@pytest.mark.parametrize("key, value", [
    ("lambda_d_ini", 0.0), ("lambda_d_ini", -1.0), ("eps_o", 0.0), ("eps_c", -0.1), ("J", 0.0),
    ("J", [1.0, -1.0]), ("J", [1.0, float("nan")]), ("B", float("inf")), ("tau_max", 0.0),
    ("eps_o", [0.1, 0.1, 0.1]), ("gamma", float("nan")), ("alpha", float("inf")), ("dt", 0.0),
    ("lambda_min", 0.4), ("lambda_max", 0.5), ("h", 1.5), ("omega", 4.0), ("cost", "xyz"),
    ("cost_unit", "grad"), ("es_mode", "both"), ("shared_cost", 5), ("omega_unit", "rpm"),
    ("weights", (1.0, 2.0)), ("window_samples", 0), ("lambda_d_ini", 500.0), ("eps_c", float("nan")),
    ("kernel", "numba"),
])
def test_bad_parameter_names_it(key, value):
    kw = {"J": [1.0, 1.0], "es_mode": "shared"} if key == "shared_cost" else {"J": [1.0, 1.0]}
    kw[key] = value
    with pytest.raises(ParameterError, match=key):
        ControllerConfig(**kw)


def test_from_mapping_unknown_and_broadcast():
    with pytest.raises(ParameterError, match="lamda_d_ini"):
        ControllerConfig.from_mapping({"J": [1.0], "lamda_d_ini": 3})
    with pytest.raises(ParameterError, match="'J'"):
        ControllerConfig.from_mapping({"B": 1.0})
    cfg = ControllerConfig.from_mapping({"J": [1.0, 2.0, 3.0], "eps_o": 0.05, "omega": 0.4,
                                         "omega_unit": "hz"})
    assert_array_equal(cfg.eps_o, [0.05] * 3)
    assert cfg.n_joints == 3
    assert_allclose(cfg.omega_rad_per_sample, 2 * math.pi * 0.4 * 0.002)
    again = ControllerConfig.from_mapping(cfg.to_mapping())
    assert again == cfg
    assert again != ControllerConfig.from_mapping(cfg.to_mapping(), eps_o=0.06)


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("which", range(5))
@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_nonfinite_input_raises_and_leaves_state(which, bad, kernel):
    names = ["q", "qd", "q_ref", "qd_ref", "qdd_ref"]
    ctl = AdaptiveController(ControllerConfig(J=[1.0, 0.5, 0.3], weights=(0.0, 0.0, 0.0), kernel=kernel))
    good = [np.full(3, 0.05), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3)]
    for first in (True, False):
        if not first:
            ctl.step(0, 0.0, *good)
        before = ctl.get_state()
        x = [a.copy() for a in good]
        x[which][1] = bad
        with np.errstate(invalid="ignore", over="ignore"):
            with pytest.raises(ParameterError, match=rf"^{names[which]} "):
                ctl.step(1, 0.002, *x)
        assert ctl.get_state() == before


@pytest.mark.parametrize("kernel", KERNELS)
def test_bad_input_shape_and_time(kernel):
    ctl = AdaptiveController(ControllerConfig(J=[1.0, 0.5], kernel=kernel))
    z = np.zeros(2)
    with pytest.raises(ParameterError, match="qd_ref"):
        ctl.step(0, 0.0, z, z, z, np.zeros(3), z)
    with pytest.raises(ParameterError, match="q "):
        ctl.step(0, 0.0, 1.0, z, z, z, z)
    with pytest.raises(ParameterError, match="t must be finite"):
        ctl.step(0, float("nan"), z, z, z, z, z)


def test_kernels_agree_to_rounding_over_a_long_closed_loop():
    """2000 steps (4 s) of a 7-joint closed loop with per-joint ES, TISE in deg (lambda_d moves
    by ~2), torque clipping active on the last joint: the fused kernel equals the modular one
    to rounding. Measured: 7e-12 abs, 5e-11 rel, the same as the modular kernel against itself
    with the initial q perturbed by 1e-15. (With gamma = 50 the seeker slams lambda_d between
    its bounds and the loop amplifies any 1e-15 difference to 1e-3 within 2 s, for either
    kernel: such a run is not reproducible across implementations at all.) rtol 1e-9."""
    n = 7
    J = np.linspace(0.6, 0.05, n)
    kw = dict(J=J, B=0.05, eps_o=0.1, eps_c=0.2, tau_max=np.linspace(40, 0.25, n), lambda_d_ini=20.0,
              cost="tise", cost_unit="deg", gamma=0.5, lambda_min=5.0, lambda_max=60.0)
    ctls = [AdaptiveController(ControllerConfig(**kw, kernel=kern)) for kern in KERNELS]
    psi = np.linspace(-9.0, 4.0, n)
    states = [(np.full(n, 0.2), np.zeros(n)) for _ in ctls]
    outs = [[], []]
    for k in range(2000):
        t = k * 0.002
        ref = (0.5 * np.sin(t + np.arange(n)), 0.5 * np.cos(t + np.arange(n)), -0.5 * np.sin(t + np.arange(n)))
        for i, c in enumerate(ctls):
            q, qd = states[i]
            o = c.step(k, t, q, qd, *ref)
            outs[i].append(np.concatenate([o.tau, o.lambda_d, o.psi_hat, o.cost]))
            states[i] = _plant_step(q, qd, o.tau, J, 0.05, psi, 0.002)
    a, b = np.array(outs[0]), np.array(outs[1])
    assert np.abs(a[:, n:2 * n] - 20.0).max() > 1.0                      # lambda_d really moved
    assert np.abs(a[:, :n]).max(axis=0)[-1] == 0.25                      # clipping happened
    assert_allclose(b, a, rtol=1e-9, atol=1e-10)


@pytest.mark.parametrize("kernel", KERNELS)
def test_replaced_seeker_is_rebound_by_reset(kernel):
    """A subclass may swap ``self.es`` (e.g. another demodulation) and call reset(): the cost
    must then feed the new seeker, for both kernels."""
    from smcspo.controller.es import ExtremumSeeker

    cfg = ControllerConfig(J=[1.0, 0.5], gamma=1e4, cost="es", kernel=kernel)
    ref = AdaptiveController(cfg)
    ctl = AdaptiveController(cfg)
    ctl.es = ExtremumSeeker(cfg.lambda_d_ini, h=cfg.h, omega=cfg.omega, alpha=cfg.alpha, gamma=cfg.gamma,
                            lambda_min=cfg.lambda_min, lambda_max=cfg.lambda_max)
    ctl.reset()
    x = [np.array([0.05, -0.03]), np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2)]
    for k in range(30):
        a = ref.step(k, k * 0.002, *x)
        b = ctl.step(k, k * 0.002, *x)
    assert np.abs(b.cost).max() > 0
    assert_array_equal(b.lambda_d, a.lambda_d)


@pytest.mark.parametrize("kernel", KERNELS)
def test_lists_are_accepted_as_inputs(kernel):
    a = AdaptiveController(ControllerConfig(J=[1.0, 0.5], kernel=kernel))
    b = AdaptiveController(ControllerConfig(J=[1.0, 0.5], kernel=kernel))
    x = [[0.05, -0.02], [0.0, 0.1], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]]
    for k in range(5):
        oa = a.step(k, k * 0.002, *x)
        ob = b.step(k, k * 0.002, *[np.array(v) for v in x])
    assert_array_equal(oa.tau, ob.tau)


# --------------------------------------------------------------------------- start-up schedule

def test_startup_transfer_keeps_psi_hat_and_sets_the_floor():
    from smcspo.controller.smcspo import startup_transfer

    lam_old = np.array([80.0, 30.0])
    xhat = np.array([[0.1, 0.2], [0.3, -0.4], [5.0, -2.0]])
    a = np.sqrt(lam_old / 3.0)
    psi_before = a * (a * xhat[1] - xhat[2])
    out = np.zeros(2)
    # t_{k+1} = 0.5 s of t_start = 1 s: floor 100 * 0.5 = 50 above joint 2's base, below joint 1's
    startup_transfer(lam_old, np.array([60.0, 20.0]), xhat, 0.498, 0.002, 100.0, 1.0, out)
    assert_allclose(out, [60.0, 50.0], rtol=1e-12)
    a_new = np.sqrt(out / 3.0)
    assert_allclose(a_new * (a_new * xhat[1] - xhat[2]), psi_before, rtol=1e-12)
    # after t_start: no floor and no transfer
    x3 = xhat[2].copy()
    startup_transfer(out, np.array([20.0, 20.0]), xhat, 1.0, 0.002, 100.0, 1.0, out)
    assert_array_equal(out, [20.0, 20.0])
    assert_array_equal(xhat[2], x3)


@pytest.mark.parametrize("es_enabled", [True, False])
def test_startup_schedule_fused_agrees_with_modular(es_enabled):
    kw = dict(J=[1.0, 0.5, 0.2], B=0.05, eps_o=0.05, eps_c=5.0, lambda_d_ini=20.0, lambda_min=8.0,
              lambda_max=60.0, lambda_start=90.0, t_start=0.4, es_enabled=es_enabled)
    ctls = [AdaptiveController(ControllerConfig(**kw, kernel=k)) for k in ("modular", "fused")]
    qs = [np.array([0.1, 0.2, 0.3]) for _ in ctls]
    qds = [np.zeros(3) for _ in ctls]
    hist = [[], []]
    for k in range(400):
        t = k * 0.002
        for i, c in enumerate(ctls):
            o = c.step(k, t, qs[i], qds[i], np.array([0.1, 0.2, 0.3]), np.zeros(3), np.zeros(3))
            qdd = (o.tau - 3.0 * np.sin(qs[i])) / np.array([1.2, 0.6, 0.25])   # gravity-like load
            qds[i] = qds[i] + 0.002 * qdd
            qs[i] = qs[i] + 0.002 * qds[i]
            hist[i].append(np.concatenate([o.tau, o.lambda_d, o.psi_hat]))
    a, b = np.array(hist[0]), np.array(hist[1])
    assert_allclose(b, a, rtol=1e-9, atol=1e-9 * np.abs(a).max())
    assert a[0, 3] == 90.0 and a[-1, 3] < 25.0          # the schedule ran: 90 1/s down to ~20


@pytest.mark.parametrize("kw, match", [(dict(lambda_start=-1.0), "lambda_start must be >= 0"),
                                       (dict(lambda_start=50.0, t_start=0.0), "t_start must be > 0"),
                                       (dict(t_start=math.inf), "t_start must be finite")])
def test_startup_parameters_are_checked(kw, match):
    with pytest.raises(ParameterError, match=match):
        ControllerConfig(J=[1.0], **kw)
