"""The recommended controller settings keep every joint of both robots stable on PyBullet.

In-process loop (no transport): PyBulletPlant + AdaptiveController + CubicTrajectory,
1 s hold at q_initial, 5 s cubic move to q_goal, 0.5 s hold; settings from the
committed identification file's [recommended] table (benchmarks/closed_loop_probe.py
found them). Bound: 3 deg max |e| over the move (measured 1.9 deg KUKA, 1.6 deg
Indy-7; the hold's start-up transient is excluded, the arm starts under gravity
with psi_hat = 0).
"""

import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from smcspo.plant.identify import identified_path
from smcspo.plant.pybullet_plant import PyBulletPlant
from smcspo.plant.robots import KNOWN_ROBOTS, get_robot

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from closed_loop_probe import run_once  # noqa: E402

MOVE_MAX_DEG = 3.0


def recommended(name):
    return tomllib.loads(identified_path(name, "pybullet").read_text())["recommended"]


@pytest.mark.parametrize("name", KNOWN_ROBOTS)
def test_recommended_settings_track_on_every_joint(name):
    rec = recommended(name)
    robot = get_robot(name)
    with PyBulletPlant(name) as plant:
        r = run_once(plant, np.array(rec["J"]), np.array(rec["B"]), rec["eps_o"], rec["lambda_d_ini"],
                     False, q_start=np.array(robot.q_initial), q_goal=np.array(rec["q_goal_rad"]))
    assert not r["diverged"], r
    assert r["saturated_fraction"] == 0.0
    assert max(r["move_max_deg"]) < MOVE_MAX_DEG, r["move_max_deg"]


@pytest.mark.parametrize("name", KNOWN_ROBOTS)
def test_recommended_J_keeps_the_input_gain_ratio_small(name):
    """Why J = kappa * min 1/(M^-1)_jj: eig(M(q)^-1 diag(J)) stays <= 2 along the move; with M_jj it exceeds 5."""
    rec = recommended(name)
    robot = get_robot(name)
    J_rec = np.array(rec["J"])
    with PyBulletPlant(name) as plant:  # model access, for the check only
        q0, q1 = np.array(robot.q_initial), np.array(rec["q_goal_rad"])
        Ms = [plant.mass_matrix(q0 + (q1 - q0) * s) for s in np.linspace(0, 1, 11)]
    ev_rec = max(np.linalg.eigvals(np.linalg.solve(M, np.diag(J_rec))).real.max() for M in Ms)
    ev_mjj = max(np.linalg.eigvals(np.linalg.solve(M, np.diag(np.diag(Ms[0])))).real.max() for M in Ms)
    assert ev_rec < 2.0, ev_rec
    assert ev_mjj > 5.0, ev_mjj
