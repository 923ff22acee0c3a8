"""Cost functions (46)-(47) / Table II on hand-computed sequences."""

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from smcspo.controller.costs import WindowedCost, cost_signal, unit_scale
from smcspo.common.errors import ParameterError

G = [1.0, 2.0, -3.0, 4.0]   # g(k), k = 0..3
DT = 0.5                    # t_k = 0, 0.5, 1.0, 1.5

# Worked by hand from docs/conventions.md (g = 0 before k = 0; trapezoid; / (N dt)):
EXPECTED = {
    ("es", 1): [1.0, 4.0, 9.0, 16.0],
    ("ie", 1): [0.5, 1.5, 2.5, 3.5],                  # (|g_{k-1}| + |g_k|)/2
    ("ise", 1): [0.5, 2.5, 6.5, 12.5],                # (g_{k-1}^2 + g_k^2)/2
    ("tise", 1): [0.0, 1.0, 5.5, 16.5],               # t g^2 = 0, 2, 9, 24
    ("ise", 2): [0.25, 1.5, 4.5, 9.5],                # (v_{k-2}/2 + v_{k-1} + v_k/2)/2
    ("ie", 3): [1 / 6, 4 / 6, 9 / 6, 15 / 6],         # (|g|_{k-3}/2 + .. + |g|_k/2)/3
    ("tise", 2): [0.0, 0.5, 3.25, 11.0],
}


@pytest.mark.parametrize("name, N", sorted(EXPECTED))
def test_cost_hand_computed(name, N):
    c = WindowedCost(name, 2, N)
    out = np.empty(2)
    got = []
    for k, g in enumerate(G):
        c.update(np.array([g, 2 * g]), k * DT, out)
        got.append(out.copy())
    got = np.array(got)
    exp = np.array(EXPECTED[(name, N)])
    # second channel has g doubled: |.| scales by 2, squares by 4
    factor = 2.0 if name == "ie" else 4.0
    assert_allclose(got[:, 0], exp, rtol=1e-15)
    assert_allclose(got[:, 1], factor * exp, rtol=1e-15)


def test_reset_and_state_roundtrip():
    c = WindowedCost("tise", 1, 3)
    out = np.empty(1)
    for k in range(5):
        c.update(np.array([k + 1.0]), k * DT, out)
    saved = c.get_state()
    c.update(np.array([7.0]), 5 * DT, out)
    a = out.copy()
    c.set_state(saved)
    c.update(np.array([7.0]), 5 * DT, out)
    assert_allclose(out, a, rtol=0)
    c.reset()
    c.update(np.array([1.0]), 0.0, out)
    assert out[0] == 0.0


def test_cost_signal_and_units():
    g = cost_signal(np.array([1.0]), np.array([2.0]), np.array([-4.0]))
    assert_allclose(g, [0.1 * 1 + 0.8 * 2 - 0.1 * 4], rtol=1e-15)
    gd = cost_signal(np.array([1.0]), np.array([2.0]), np.array([-4.0]), scale=unit_scale("deg"))
    assert_allclose(gd, g * 180 / math.pi, rtol=1e-15)
    with pytest.raises(ParameterError, match="cost_unit"):
        unit_scale("turns")


def test_bad_cost_settings():
    with pytest.raises(ParameterError, match="cost"):
        WindowedCost("iae", 1)
    with pytest.raises(ParameterError, match="window_samples"):
        WindowedCost("ise", 1, 0)
