"""Going past the paper: extremum seeking with phase-compensated demodulation (an option).

The paper demodulates the high-passed cost with the dither itself,
``cos(omega k)`` (25). The high-pass filter ``H(z) = (z - 1)/(z + h)`` of
(24) shifts the dither component of the cost by ``phi = arg H(e^{j omega})``
(+86.1 deg at Table I's ``omega = 0.4`` rad/sample, ``h = 0.5``), so the
product's mean keeps only ``Re H = |H| cos(phi)`` of the gradient: the
averaged rate (43) becomes ``1 - gamma alpha^2 / 2 Re H f''`` (docs/conventions.md), and
with the cost in rad (1e-8 .. 1e-6) the estimate barely moves in a 7 s run;
the iterative protocol then advances mostly by its "start from the maximum"
rule (``+alpha`` per iteration, the dither's first value).

Demodulating with ``cos(omega k + phi)`` instead aligns the reference with
the filtered dither component and keeps ``|H|`` of the gradient, a factor
``1 / cos(phi)`` (14.8 at Table I) more, with no other change: same dither,
filter, gain and projection. The plant's own phase lag of the cost response
(unknown, model free) is not compensated; only the filter's, which is known
exactly. :class:`PhaseCompensatedSeeker` is
:class:`controller.es.ExtremumSeeker` with that one change, and
:class:`PhaseCompensatedController` is the adaptive controller using it. It is
an option reported next to the paper's protocol, not a replacement.
"""

from __future__ import annotations

import cmath
import math

import numpy as np

from smcspo.controller.adaptive import AdaptiveController, ControllerConfig
from smcspo.controller.es import ExtremumSeeker, hpf_response


def hpf_phase(omega: float, h: float) -> float:
    """``arg H(e^{j omega})`` of ``H(z) = (z - 1)/(z + h)``, rad (``omega`` in rad/sample)."""
    return cmath.phase(hpf_response(omega, h))


class PhaseCompensatedSeeker(ExtremumSeeker):
    """Minimising ES demodulating with ``cos(omega k + phase)`` (25'); otherwise (24)-(26) unchanged.

    Parameters
    ----------
    phase : float, optional
        Demodulation phase, rad; default :func:`hpf_phase` of this seeker's ``omega`` and ``h``.
    Other parameters as :class:`controller.es.ExtremumSeeker`.
    """

    def __init__(self, lambda_ini, *, phase: float | None = None, **kwargs) -> None:
        super().__init__(lambda_ini, **kwargs)
        self.phase = hpf_phase(self.omega, self.h) if phase is None else float(phase)

    def adapt_rows(self, k: int, eta, lambda_hat, lambda_d) -> None:
        """(25) with ``cos(omega k + phase)``, projection ``P``, then (26), in place on the arrays."""
        step = -self.gamma * self.alpha * math.cos(self.omega * k + self.phase)
        np.add(lambda_hat, step * np.asarray(eta), out=lambda_hat)                 # (25'), descending
        np.clip(lambda_hat, self.lambda_min, self.lambda_max, out=lambda_hat)      # projection P
        np.add(lambda_hat, self.alpha * math.cos(self.omega * (k + 1)), out=lambda_d)  # (26)


class PhaseCompensatedController(AdaptiveController):
    """:class:`controller.adaptive.AdaptiveController` whose seeker is a :class:`PhaseCompensatedSeeker`.

    Parameters
    ----------
    config : ControllerConfig
    phase : float, optional
        Demodulation phase, rad (default: the HPF's phase at the dither frequency).
    """

    def __init__(self, config: ControllerConfig, phase: float | None = None) -> None:
        super().__init__(config)
        c = config
        self.es = PhaseCompensatedSeeker(c.lambda_d_ini, phase=phase, h=c.h, omega=c.omega_rad_per_sample,
                                         alpha=c.alpha, gamma=c.gamma, lambda_min=c.lambda_min,
                                         lambda_max=c.lambda_max, enabled=c.es_enabled)
        self.reset()  # copies the seeker's lambda_hat(0), lambda_d(0) into the controller
