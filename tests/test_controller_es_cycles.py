"""ES over cycles (``update = "cycle"``): the law on analytic cycle costs, its freeze rule,
the ``cycles`` trajectory, and ``smcspo run`` of the shipped scenario (its ``cycles`` summary)."""

import json

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from smcspo.common.errors import ParameterError
from smcspo.controller.es import CYC_FROZEN, CYC_MINUS, ExtremumSeeker
from smcspo.controller.trajectory import CubicTrajectory, CyclesTrajectory

M, K0 = 50, 20          # samples per cycle, start-up samples before cycle 0
ALPHA, GAMMA = 2.0, 30.0


def run_cycles(f, lambda_ini, cycles, **kw):
    """Feed the seeker J(k) = f(lambda_d(k)) every sample; lambda_d and lambda_hat per cycle (at its end)."""
    es = ExtremumSeeker([lambda_ini], alpha=ALPHA, gamma=GAMMA, lambda_min=5.0, lambda_max=80.0,
                        update="cycle", cycle_samples=M, cycle_offset=K0, **kw)
    lam_d, lam_hat = [], []
    for k in range(K0 + cycles * M):
        if k >= K0 and (k - K0) % M == M - 1:
            lam_d.append(es.lambda_d[0])
        es.update(k, f(es.lambda_d[0]))
        if k >= K0 and (k - K0) % M == M - 1:
            lam_hat.append(es.lambda_hat[0])
    return np.array(lam_d), np.array(lam_hat), es


def test_quadratic_cost_converges_to_its_minimum():
    """C(lambda) = 1 + (lambda - 30)^2 / 100. Near the minimum the normalised step is
    -gamma alpha C'/C = -1.2 (lambda_hat - 30) per pair: contraction 0.2 per pair, so after
    10 pairs from lambda = 10 lambda_hat is within 0.05 of 30 (computed: the first pairs are
    nonlinear, r is bounded by 1)."""
    lam_d, lam_hat, es = run_cycles(lambda lam: 1.0 + (lam - 30.0) ** 2 / 100.0, 10.0, 20)
    assert abs(lam_hat[-1] - 30.0) < 0.05, lam_hat
    assert_array_equal(lam_d[0::2], lam_hat[0::2] - ALPHA)      # -alpha on even cycles
    assert np.all(np.abs(np.diff(lam_hat)) <= GAMMA)             # |r| < 1: the step is bounded by gamma
    assert np.all(lam_hat[0::2] == np.concatenate(([10.0], lam_hat[1:-1:2])))  # one step per pair
    # the step of the first pair is the law's, computed by hand
    c_minus, c_plus = 1.0 + (8.0 - 30.0) ** 2 / 100, 1.0 + (12.0 - 30.0) ** 2 / 100
    assert lam_hat[1] == pytest.approx(10.0 - GAMMA * (c_plus - c_minus) / (c_plus + c_minus), rel=1e-14)


def test_the_step_does_not_depend_on_cost_units():
    f = lambda lam: 1.0 + (lam - 30.0) ** 2 / 100.0   # noqa: E731
    _, a, _ = run_cycles(f, 12.0, 8)
    _, b, _ = run_cycles(lambda lam: 1e-6 * f(lam), 12.0, 8)
    np.testing.assert_allclose(b, a, rtol=1e-12)


def test_monotone_cost_freezes_at_the_first_cycle_below_the_target():
    """C = 1e4 / lambda^3 falls forever (the ideal arm): cycle_target stops ES, at the gain of
    the cycle that met it, with no dither from then on."""
    f = lambda lam: 1e4 / lam ** 3   # noqa: E731
    lam_d, lam_hat, es = run_cycles(f, 10.0, 16, cycle_target=0.5)
    first = int(np.argmax(f(lam_d) < 0.5))
    assert f(lam_d[first]) < 0.5 and np.all(f(lam_d[:first]) >= 0.5)
    assert np.all(lam_d[first:] == lam_d[first]) and np.all(lam_hat[first:] == lam_d[first])
    assert es.cycle[CYC_FROZEN, 0] == 1.0 and es.lambda_d[0] == lam_d[first]
    assert lam_d[first] < 80.0 - ALPHA                           # stopped by the target, not the bound
    # without the target it keeps climbing
    _, free, _ = run_cycles(f, 10.0, 16)
    assert free[-1] > lam_d[first] + 5.0


def run_changing(f_before, f_after, change_cycle, cycles, **kw):
    """As run_cycles, the cost map switching from ``f_before`` to ``f_after`` at cycle
    ``change_cycle`` (the arm changes); also whether the seeker was frozen at each cycle's end."""
    es = ExtremumSeeker([10.0], alpha=ALPHA, gamma=GAMMA, lambda_min=5.0, lambda_max=80.0,
                        update="cycle", cycle_samples=M, cycle_offset=K0, **kw)
    lam_d, frozen = [], []
    for k in range(K0 + cycles * M):
        f = f_before if k < K0 + change_cycle * M else f_after
        end = k >= K0 and (k - K0) % M == M - 1
        if end:
            lam_d.append(es.lambda_d[0])
        es.update(k, f(es.lambda_d[0]))
        if end:
            frozen.append(es.cycle[CYC_FROZEN, 0] == 1.0)
    return np.array(lam_d), np.array(frozen), es


def quad(lam_opt):
    return lambda lam: 1.0 + (lam - lam_opt) ** 2 / 100.0


def test_settle_freezes_at_an_interior_minimum_without_a_target():
    """cycle_settle: the first pair whose |r| is below it freezes lambda_hat after its step; no dither
    from then on; C_f is the pair's mean cost."""
    lam_d, frozen, es = run_changing(quad(30.0), quad(30.0), 99, 24, cycle_settle=0.02)
    first = int(np.argmax(frozen))
    assert frozen[first] and not frozen[:first].any() and frozen[first:].all()
    assert first % 2 == 1                                        # after a pair (an odd cycle)
    c_minus, c_plus = quad(30.0)(lam_d[first - 1]), quad(30.0)(lam_d[first])
    r = (c_plus - c_minus) / (c_plus + c_minus)
    assert abs(r) < 0.02
    if first >= 3:   # the pair before did not settle
        cm, cp = quad(30.0)(lam_d[first - 3]), quad(30.0)(lam_d[first - 2])
        assert abs((cp - cm) / (cp + cm)) >= 0.02
    assert es.cycle[CYC_MINUS, 0] == pytest.approx(0.5 * (c_plus + c_minus), rel=1e-15)
    lam_f = float(es.lambda_hat[0])
    assert lam_f == pytest.approx(lam_d[first - 1] + ALPHA - GAMMA * r, rel=1e-14)   # the pair's step, then frozen
    assert np.all(lam_d[first + 1:] == lam_f) and abs(lam_f - 30.0) < 2.0


def test_rearm_when_the_cost_rises_and_settle_again_at_the_new_minimum():
    """The arm changes at cycle 12 (the minimum moves from 30 to 50): the cost at the frozen gain rises
    by far more than cycle_rearm = 20 %, ES re-arms at the end of that cycle, climbs and freezes again
    near 50. With cycle_rearm = 0 it stays frozen at the old gain."""
    lam_d, frozen, es = run_changing(quad(30.0), quad(50.0), 12, 40, cycle_settle=0.02, cycle_rearm=0.2)
    assert frozen[11], "frozen before the change"
    assert not frozen[12], "re-armed at the end of the first changed cycle"
    assert lam_d[12] == lam_d[11]                                # that cycle still ran frozen (no dither)
    assert np.any(lam_d[13:] != lam_d[12]), "ES moved again"
    assert frozen[-1] and abs(float(es.lambda_hat[0]) - 50.0) < 2.0
    # cycle 12 is even: its cost is the C_- of the next pair (13 runs at lambda_hat + alpha)
    assert lam_d[13] == lam_d[12] + ALPHA
    still, frozen0, _ = run_changing(quad(30.0), quad(50.0), 12, 40, cycle_settle=0.02, cycle_rearm=0.0)
    assert frozen0[11:].all() and np.all(still[11:] == still[11])
    # a rise below the fraction does not re-arm: the minimum moves by 1 (cost +1 %)
    _, frozen1, _ = run_changing(quad(30.0), quad(31.0), 12, 40, cycle_settle=0.02, cycle_rearm=0.2)
    assert frozen1[11:].all()


def test_rearm_after_a_target_freeze():
    """A cycle_target freeze records that cycle's cost as C_f; a rise above (1 + cycle_rearm) C_f re-arms."""
    f0 = lambda lam: 1e4 / lam ** 3   # noqa: E731
    f1 = lambda lam: 3e4 / lam ** 3   # noqa: E731  (three times the cost at every gain)
    lam_d, frozen, es = run_changing(f0, f1, 14, 16, cycle_target=0.5, cycle_rearm=0.5)
    first = int(np.argmax(frozen))
    assert first < 14 and frozen[first:14].all() and not frozen[14]
    assert es.cycle[CYC_MINUS, 0] > 0.0


def test_before_cycle_zero_there_is_no_dither():
    es = ExtremumSeeker([10.0], alpha=ALPHA, gamma=GAMMA, lambda_min=5.0, lambda_max=80.0, update="cycle",
                        cycle_samples=M, cycle_offset=K0)
    seen = []
    for k in range(K0 + 2):
        seen.append(es.lambda_d[0])
        es.update(k, 1.0)
    assert seen[:K0] == [10.0] * K0 and seen[K0:] == [10.0 - ALPHA] * 2


@pytest.mark.parametrize("kw, match", [
    (dict(update="cycles"), "es_update"),
    (dict(update="cycle", cycle_samples=1), "cycle_samples"),
    (dict(update="cycle", cycle_samples=10, cycle_offset=-1), "cycle_offset"),
    (dict(update="cycle", cycle_samples=10, cycle_target=-1.0), "cycle_target"),
    (dict(update="cycle", cycle_samples=10, cycle_settle=1.0), "cycle_settle"),
    (dict(update="cycle", cycle_samples=10, cycle_rearm=-0.1), "cycle_rearm"),
    (dict(update="cycle", cycle_samples=10, fade_start=0.1, fade_end=0.5), "fade"),
])
def test_bad_cycle_settings_are_named(kw, match):
    with pytest.raises(ParameterError, match=match):
        ExtremumSeeker([10.0], lambda_min=5.0, lambda_max=80.0, **kw)


def test_cycles_trajectory_repeats_the_move_and_return():
    q0, q1 = np.array([0.1, -0.4]), np.array([0.9, 0.3])
    tr = CyclesTrajectory(q0, q1, t_hold=0.5, t_move=1.0, cycles=3)
    go, back = CubicTrajectory(q0, q1, 0.0, 1.0), CubicTrajectory(q1, q0, 0.0, 1.0)
    assert tr.period == 3.0
    for c in range(3):
        for u in (0.25, 0.7, 1.2):              # the move, and the hold at the goal
            assert_allclose(np.stack(tr.sample(0.5 + 3.0 * c + u)), np.stack(go.sample(u)), rtol=1e-12, atol=1e-12)
        for u in (1.75, 2.3, 2.9):              # the return, and the hold at the start
            assert_allclose(np.stack(tr.sample(0.5 + 3.0 * c + u)), np.stack(back.sample(u - 1.5)), rtol=1e-12,
                            atol=1e-12)
    for t in (0.0, 0.5, 9.5, 12.0):            # start-up hold, after the last cycle
        assert_array_equal(tr.sample(t)[0], q0)
    t = np.arange(0, 5200) * 0.002
    block = tr.sample_many(t)
    for i in range(0, len(t), 7):
        assert_array_equal(block[i], np.stack(tr.sample(float(t[i]))))
    with pytest.raises(ParameterError, match="cycles"):
        CyclesTrajectory(q0, q1, 0.5, 1.0, 0)


def test_smcspo_run_paper_sim_cycles_summary(capsys):
    """Two cycles of the shipped scenario (13 s simulated): the summary's per-cycle criterion."""
    from smcspo.orchestrator.commands.cli import main

    rc = main(["run", "paper-sim-cycles", "--in-process", "--json", "--no-record",
               "--set", "trajectory.cycles=2", "--duration", "13"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["status"] == "completed" and out["cycle_joint"] == 2
    cyc = out["cycles"]
    assert [c["index"] for c in cyc] == [0, 1]
    assert set(cyc[0]) == {"index", "mean_abs_ehat_deg", "lambda_d_end", "t_end_s", "cost"}
    # the cost is ES's: cost "ie", weights (0, 1, 0), deg: J(k) = (|ehat_2(k-1)| + |ehat_2(k)|)/2 in deg
    # (the trapezoid over one sample), so its cycle mean is the criterion shifted by half a sample
    for c in cyc:
        assert c["cost"] == pytest.approx(c["mean_abs_ehat_deg"], rel=1e-3)
        assert c["cost"] != c["mean_abs_ehat_deg"]
    assert [c["lambda_d_end"] for c in cyc] == [10.0 - 2.0, 10.0 + 2.0]   # lambda_d_ini -+ alpha
    assert [c["t_end_s"] for c in cyc] == [7.0, 13.0]
    assert cyc[0]["mean_abs_ehat_deg"] > cyc[1]["mean_abs_ehat_deg"] > 0.0   # the lower gain tracks worse
    assert out["lambda_d_final"] == out["joints"][1]["lambda_d_final"]


def test_cycle_update_needs_whole_cycles_of_steps():
    from smcspo.common.errors import ScenarioError
    from smcspo.orchestrator.runtime.scenario import load_scenario

    with pytest.raises(ScenarioError, match="whole number of steps"):
        load_scenario("paper-sim-cycles", ["trajectory.t_move=2.0003"])
    with pytest.raises(ScenarioError, match="cycles"):
        load_scenario("paper-sim", ["trajectory.cycles=3"])
