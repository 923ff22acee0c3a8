"""Extremum seeking (24)-(26) on the static quadratic map (42), and its averaged rate (43)."""

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from smcspo.common.errors import ParameterError
from smcspo.controller.es import (TABLE_I, ExtremumSeeker, averaged_rate, hpf_response,
                           omega_rad_per_sample)

H, OMEGA, ALPHA, GAMMA = TABLE_I["h"], TABLE_I["omega"], TABLE_I["alpha"], TABLE_I["gamma"]
LAMBDA_STAR = 30.0
F_STAR = 1e-3
#: f'' chosen so that the predicted averaged rate is 1 - 2e-4 per sample (5000-sample time
#: constant). Averaging needs the per-sample loop gain gamma alpha f'' |lambda_tilde| << 1: here
#: 0.09 at |lambda_tilde| = 2. (With Re H = 0.018 a faster rate needs a loop gain above 1, and
#: the seeker then kicks itself around instead of averaging.) f* is small because the high-pass
#: transient of the constant part kicks lambda_hat by ~ gamma alpha f* Re 1/(1 + h e^{j omega}).
RATE = 2e-4
F2 = RATE / (GAMMA * ALPHA ** 2 / 2 * hpf_response(OMEGA, H).real)


def run(lambda_ini, steps, f2=F2):
    es = ExtremumSeeker([lambda_ini], h=H, omega=OMEGA, alpha=ALPHA, gamma=GAMMA,
                        lambda_min=1.0, lambda_max=100.0)
    lh = np.empty(steps)
    for k in range(steps):
        lh[k] = es.lambda_hat[0]
        lam = es.lambda_d[0]
        es.update(k, F_STAR + f2 / 2 * (LAMBDA_STAR - lam) ** 2)      # (42)
    return lh, es


@pytest.mark.parametrize("lambda_ini", [28.0, 32.0])
def test_converges_to_optimum_from_both_sides(lambda_ini):
    """Minimisation from below and from above. After 30000 samples (6 time constants of the
    averaged dynamics) the averaged error is 2 e^-6 = 5e-3 (plus the start-up kick, < 0.2,
    decayed likewise); tolerance 0.02 on the mean of the last 1000 samples."""
    lh, es = run(lambda_ini, 30000)
    assert abs(lh[-1000:].mean() - LAMBDA_STAR) < 0.02
    # monotone approach on average: 2000-sample means move towards lambda*
    means = lh[2000:20000].reshape(-1, 2000).mean(axis=1)
    assert np.all(np.diff(np.abs(means - LAMBDA_STAR)) < 0)
    assert abs(es.lambda_d[0] - LAMBDA_STAR) <= ALPHA + 0.02


@pytest.mark.parametrize("lambda_ini", [28.0, 32.0])
def test_averaged_rate_matches_43_with_hpf_factor(lambda_ini):
    """(43) with the high-pass filter's factor: lambda_tilde(k+1) = rho lambda_tilde(k),
    rho = 1 - gamma alpha^2/2 Re H(e^{j omega}) f''. The decay rate -log|lambda_tilde| per sample
    is fitted by least squares over k in [1000, 10000] (|lambda_tilde| from ~1.6 to ~0.2; the
    dither ripple is < 1 % and multiplicative, so it does not bias the slope). Averaging theory
    neglects terms of relative size O(1 - rho) and the ripple; tolerance 10 % of the rate.
    The uncorrected (43), without Re H (= 0.018 at omega = 0.4), would predict a rate 55x larger."""
    lh, _ = run(lambda_ini, 10000)
    k = np.arange(1000, 10000)
    slope = np.polyfit(k, np.log(np.abs(lh[k] - LAMBDA_STAR)), 1)[0]
    rho = averaged_rate(GAMMA, ALPHA, F2, OMEGA, H)
    assert_allclose(-slope, -math.log(rho), rtol=0.10)
    naive = -math.log(1 - GAMMA * ALPHA ** 2 / 2 * F2)
    assert naive > 20 * -slope


def test_hpf_response_matches_filter_recursion():
    """eta = J - (1+h) zeta with (24) is (z-1)/(z+h): drive it with cos(omega k) and compare
    the steady-state output with Re(H e^{j omega k})."""
    es = ExtremumSeeker([10.0], h=H, omega=OMEGA, alpha=ALPHA, gamma=0.0, lambda_min=1, lambda_max=100)
    out = []
    for k in range(400):
        es.update(k, math.cos(OMEGA * k))
        out.append(es.eta[0])
    Hj = hpf_response(OMEGA, H)
    k = np.arange(300, 400)
    assert_allclose(np.array(out)[300:], (Hj * np.exp(1j * OMEGA * k)).real, atol=1e-12)
    assert math.degrees(math.atan2(Hj.imag, Hj.real)) == pytest.approx(86.1, abs=0.1)


def test_projection_and_first_values():
    es = ExtremumSeeker([10.0], h=H, omega=OMEGA, alpha=ALPHA, gamma=1e6, lambda_min=9.0, lambda_max=11.0)
    assert es.lambda_d[0] == 10.0 + ALPHA                       # lambda_d(0) = lambda_hat(0) + alpha cos 0
    for k in range(50):
        es.update(k, (k % 7) * 10.0)
        assert 9.0 <= es.lambda_hat[0] <= 11.0
        assert_allclose(es.lambda_d[0], es.lambda_hat[0] + ALPHA * math.cos(OMEGA * (k + 1)), rtol=1e-15)


def test_disabled_holds_lambda():
    es = ExtremumSeeker([10.0, 12.0], enabled=False)
    for k in range(10):
        es.update(k, [1.0 * k, 2.0])
    assert es.lambda_d.tolist() == [10.0, 12.0]


def test_omega_units_and_validation():
    assert omega_rad_per_sample(0.4, "rad_per_sample", 0.002) == 0.4
    assert_allclose(omega_rad_per_sample(0.4, "hz", 0.002), 2 * math.pi * 0.4 * 0.002)
    with pytest.raises(ParameterError, match="omega_unit"):
        omega_rad_per_sample(0.4, "rpm", 0.002)
    with pytest.raises(ParameterError, match="lambda_min"):
        ExtremumSeeker([10.0], alpha=0.5, lambda_min=0.5)
    with pytest.raises(ParameterError, match="lambda_d_ini"):
        ExtremumSeeker([10.0], lambda_min=11.0, lambda_max=20.0)
    with pytest.raises(ParameterError, match="h must"):
        ExtremumSeeker([10.0], h=1.0)
