"""Phase-compensated demodulation (orchestrator/experiments/paper_es.py) on a static quadratic map.

On ``J = f''/2 (lambda - lambda*)^2`` the averaged error rate (43) with the
HPF's phase is ``1 - gamma alpha^2/2 Re H f''`` for the paper's cos(omega k)
and ``1 - gamma alpha^2/2 |H| f''`` when demodulating with cos(omega k + arg H).
"""

from __future__ import annotations

import math

import pytest

from smcspo.controller.es import ExtremumSeeker, hpf_response
from smcspo.orchestrator.experiments.paper_es import PhaseCompensatedSeeker, hpf_phase

H, OMEGA, ALPHA = 0.5, 0.4, 0.5


def _decay_per_step(seeker, lam_star, f2, n, warmup=300):
    """Mean per-step log decay of |lambda_hat - lambda*| after ``warmup`` steps.

    The warm-up skips the HPF's start-up (zeta(-1) = J(-1) = 0 makes eta(0) = J(0),
    a one-step kick of gamma alpha J(0)).
    """
    e1 = None
    for k in range(warmup + n):
        if k == warmup:
            e1 = abs(float(seeker.lambda_hat[0]) - lam_star)
        seeker.update(k, 0.5 * f2 * (seeker.lambda_d - lam_star) ** 2)
    return math.log(abs(float(seeker.lambda_hat[0]) - lam_star) / e1) / n


@pytest.mark.parametrize("start", [14.0, 34.0])
def test_phase_compensation_restores_the_full_gradient(start):
    # gamma f'' small enough that the start-up kick is a few % of the distance to lambda*
    gamma, f2 = 4.0, 0.01
    Hj = hpf_response(OMEGA, H)
    assert hpf_phase(OMEGA, H) == pytest.approx(math.atan2(Hj.imag, Hj.real))
    assert math.degrees(hpf_phase(OMEGA, H)) == pytest.approx(86.13, abs=0.01)
    kw = dict(h=H, omega=OMEGA, alpha=ALPHA, gamma=gamma, lambda_min=1.0, lambda_max=100.0)
    d_paper = _decay_per_step(ExtremumSeeker([start], **kw), 24.0, f2, 20000)
    d_phase = _decay_per_step(PhaseCompensatedSeeker([start], **kw), 24.0, f2, 1500)
    expect_paper = math.log(1 - gamma * ALPHA**2 / 2 * Hj.real * f2)
    expect_phase = math.log(1 - gamma * ALPHA**2 / 2 * abs(Hj) * f2)
    # averaging theory: first order in gamma alpha^2 f''; 25 % covers the neglected terms
    assert d_paper == pytest.approx(expect_paper, rel=0.25)
    assert d_phase == pytest.approx(expect_phase, rel=0.25)
    assert d_phase < 5 * d_paper < 0   # at least 5x faster (|H|/Re H = 14.8)
