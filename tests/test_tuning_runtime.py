"""The paper's protocol through the real lock-step runtime on a shortened paper-sim.

Three iterations of a 2.2 s version of paper-sim (0.5 s hold, 1.2 s move,
0.5 s hold) on PyBullet, every run through orchestrator.runtime.participants.run_in_process.
What must hold, and why: each iteration starts from the previous maximum
lambda_d, which is at least lambda_hat(0) + alpha (the dither's first value),
so lambda_d rises across iterations; the tracking error of joint 2 decreases
with lambda_d on this arm (the observer's error dynamics have a triple pole at
-lambda_d), so the criterion falls. Every joint stays finite and bounded.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from smcspo.orchestrator.experiments import paper
from smcspo.orchestrator.commands.cli import main
from smcspo.orchestrator.experiments.tuning import TuningProtocol

SHORT = ["time.duration=2.2", "trajectory.t_hold=0.5", "trajectory.t_move=1.2"]


@pytest.fixture(scope="module")
def short_sim():
    return paper.load_paper_scenario("paper-sim", overrides=SHORT)


def test_protocol_on_the_runtime_lowers_the_error(short_sim):
    runs = []
    res = paper.tune_scenario(short_sim, "tise", TuningProtocol(joint=1, max_iterations=3, threshold_deg=1e-6),
                              keep_runs=runs)
    assert len(res.iterations) == 3 and not res.converged
    crit = res.criterion_deg()
    lam_max = [it.lambda_d_max for it in res.iterations]
    assert np.all(np.diff(crit) < 0), crit
    assert np.all(np.diff(lam_max) > 0), lam_max
    for prev, nxt in zip(res.iterations, res.iterations[1:]):
        assert nxt.lambda_d_ini == pytest.approx(prev.lambda_d_max)
    for it, run in zip(res.iterations, runs):
        assert not it.diverged and run.ok and run.steps == short_sim.n_steps
        assert np.all(np.isfinite(run.q))
        assert np.all(it.max_abs_err_all_deg < 30.0)      # every joint bounded
        # lambda_d is shared: every joint carries the same gain
        assert np.all(run.lambda_d == run.lambda_d[:, :1])


def test_tune_command_json(capsys):
    rc = main(["tune", "paper-sim", "--cost", "es", "--max-iterations", "2", "--json"]
              + [x for s in SHORT for x in ("--set", s)])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) >= {"iterations", "converged", "iterations_to_converge", "lambda_star", "e_mean_deg"}
    assert [i["index"] for i in out["iterations"]] == [1, 2]
    for i in out["iterations"]:
        assert set(i) >= {"index", "lambda_d_min", "lambda_d_max", "mean_abs_err_deg"}
        assert i["lambda_d_min"] <= i["lambda_d_max"]
        assert len(i["joints"]) == 7
    assert out["converged"] is False and out["iterations_to_converge"] is None


def test_tune_command_rejects_bad_input(capsys):
    assert main(["tune", "paper-sim", "--max-iterations", "0"]) == 2
    assert "max-iterations" in capsys.readouterr().err
    assert main(["tune", "no-such-scenario"]) == 2
    assert "no-such-scenario" in capsys.readouterr().err
