"""Swapping the robot is a flag: robot-agnostic scenario keys resolve per robot."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from smcspo.common.errors import ScenarioError
from smcspo.orchestrator.runtime.scenario import load_scenario
from smcspo.plant.identify import identified_path
from smcspo.plant.robots import get_robot

AGNOSTIC = """
[scenario]
name = "agnostic"
[robot]
name = "kuka_iiwa"
[time]
duration = 0.1
[trajectory]
kind = "cubic"
t_hold = 0.02
t_move = 0.05
q_goal = "robot"
[controller]
identified = "auto"
identified_table = "recommended"
[recording]
enabled = false
"""


@pytest.fixture
def agnostic(tmp_path):
    path = tmp_path / "agnostic.toml"
    path.write_text(AGNOSTIC)
    return path


@pytest.mark.parametrize("robot", ["kuka_iiwa", "indy7"])
def test_robot_goal_and_identification_follow_the_robot(agnostic, robot):
    import tomllib

    scn = load_scenario(str(agnostic), overrides=[f'robot.name="{robot}"'])
    info = get_robot(robot)
    assert scn.n_joints == len(info.joint_names)
    assert_allclose(scn.q0, info.q_initial)
    assert_allclose(scn.q_goal, info.q_goal)
    path = identified_path(robot, "pybullet")
    assert scn.identified_path == str(path)
    rec = tomllib.loads(path.read_text())["recommended"]
    assert_allclose(scn.controller["J"], rec["J"])
    assert_allclose(scn.controller["lambda_d_ini"], rec["lambda_d_ini"])


def test_robot_goal_needs_a_registry_robot(tmp_path):
    path = tmp_path / "fake.toml"
    path.write_text(AGNOSTIC.replace('name = "kuka_iiwa"', 'name = "fake3"')
                    .replace('identified = "auto"\nidentified_table = "recommended"', "J = 1.0")
                    + '[plant]\nkind = "fake"\n')
    with pytest.raises(ScenarioError, match=r"q_goal.*registry robot"):
        load_scenario(str(path))


def test_default_scenario_runs_every_robot_on_every_plant():
    """The shipped default scenario loads for both robots and every plant (flags only)."""
    for robot in ("kuka_iiwa", "indy7"):
        for plant in ("pybullet", "fmu", "mujoco"):
            scn = load_scenario(None, overrides=[f'robot.name="{robot}"', f'plant.kind="{plant}"'])
            info = get_robot(robot)
            assert scn.joint_names == tuple(info.joint_names)
            assert np.all(np.isfinite(scn.q_goal)) and len(scn.q_goal) == scn.n_joints
