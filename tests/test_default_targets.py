"""The default scenario meets its accuracy targets on every plant and on both robots.

Targets (per joint, deg): RMSE over the run <= 0.1; max |e| during the start-up
(t < t_hold) <= 1; max |e| after it <= 0.3; peak-to-peak error over the final 2 s
<= 0.02 (no limit cycle). These are accuracy figures of a deterministic simulation,
not timings. The configurations run in-process (bit-identical to distributed runs,
tests/test_run.py); one distributed `smcspo run --json` checks the summary fields the
targets are read from.
"""

import json
import subprocess
import sys

import pytest

from smcspo.orchestrator.runtime.runs import move_summary, phase_metrics, run_in_process_scenario
from smcspo.orchestrator.runtime.scenario import load_scenario

TARGETS = {"rmse_deg": 0.1, "startup_max_abs_err_deg": 1.0, "max_abs_err_after_startup_deg": 0.3,
           "final_hold_pp_deg": 0.02}
CONFIGS = {"pybullet": [], "fmu": ['plant.kind="fmu"'], "indy7": ['robot.name="indy7"'],
           "mujoco": ['plant.kind="mujoco"'], "mujoco-indy7": ['plant.kind="mujoco"', 'robot.name="indy7"']}


def _check(joints):
    bad = [(j["name"], k, round(j[k], 4)) for j in joints for k, lim in TARGETS.items() if not j[k] <= lim]
    assert not bad, f"targets missed (joint, figure, deg): {bad}"


@pytest.mark.parametrize("config", list(CONFIGS))
def test_default_scenario_meets_the_targets(config):
    import numpy as np

    scn = load_scenario("default", CONFIGS[config])
    assert scn.duration - scn.t_hold - scn.t_move >= 3.0      # settling is visible
    res = run_in_process_scenario(scn, f"targets-{config}")
    assert res.ok and res.steps == scn.n_steps
    mv = move_summary(scn)
    joints = phase_metrics(res.q, res.q_ref, scn.dt, scn.t_hold, mv["final_hold_s"])
    err = np.rad2deg(res.q - res.q_ref)
    for j, m in enumerate(joints):
        m["name"] = scn.joint_names[j]
        m["rmse_deg"] = float(np.sqrt(np.mean(err[:, j] ** 2)))
    _check(joints)
    # the move is a real one (every joint of the KUKA by 30 deg, the Indy-7 to home)
    assert min(abs(a - b) for a, b in zip(mv["from_deg"], mv["to_deg"])) >= (29.9 if "indy7" not in config else 0.0)


def test_run_json_reports_the_phases_and_the_move():
    p = subprocess.run([sys.executable, "-P", "-m", "smcspo", "run", "default", "--json", "--no-record"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    s = json.loads(p.stdout)
    mv = s["move"]
    assert set(mv) >= {"from_deg", "to_deg", "t_hold_s", "t_move_s", "final_hold_s"}
    assert (mv["t_hold_s"], mv["t_move_s"], mv["final_hold_s"]) == (1.0, 5.0, pytest.approx(3.0))
    assert mv["to_deg"][1] == pytest.approx(mv["from_deg"][1] + 30.0)
    _check(s["joints"])
