"""A user FMU (plant.fmu.path with its variable mapping) on every shipped scenario, and the one-line
errors that say which key to set when it does not fit. The "user FMU" is our KUKA arm FMU seen
through the generic mapping (plant.fmu_plant.FmuPlant), as a third-party FMU would be.
"""

from __future__ import annotations

import json
import re

import pytest

from smcspo.common.errors import ScenarioError
from smcspo.orchestrator.commands.cli import main
from smcspo.orchestrator.runtime.scenario import SCENARIO_DIR, load_scenario

SHIPPED = sorted(p.stem for p in SCENARIO_DIR.glob("*.toml") if p.stem != "fake")


@pytest.fixture(scope="module")
def user_fmu():
    from smcspo.fmu.arm_build import build_arm_fmu
    return str(build_arm_fmu("kuka_iiwa").fmu)


def mapping(fmu: str, n: int = 7) -> list[str]:
    idx = lambda b: json.dumps([f"{b}[{i + 1}]" for i in range(n)])  # noqa: E731
    return ['plant.kind="fmu"', f"plant.fmu.path={json.dumps(fmu)}", f"plant.fmu.torque_inputs={idx('tau')}",
            f"plant.fmu.position_outputs={idx('q')}", f"plant.fmu.velocity_outputs={idx('qd')}",
            f"plant.fmu.initial_position_parameters={idx('q0')}"]


@pytest.mark.parametrize("name", SHIPPED)
def test_a_user_fmu_plugs_into_every_shipped_scenario(name):
    """The scenario's [plant] arm properties (armature "robot", viscous ...) describe the arm
    PyBullet and our arm FMU simulate: they do not reach the user's FMU (they used to be refused
    with "[plant.fmu] ['armature', 'viscous'] apply only to our arm FMU"). The FMU is the arm FMU
    of the scenario's robot, so that its joints fit the scenario's q0 and goal."""
    from smcspo.fmu.arm_build import build_arm_fmu
    plain = load_scenario(name)
    fmu = str(build_arm_fmu(plain.robot).fmu)
    scn = load_scenario(name, mapping(fmu, plain.n_joints))
    assert scn.q0 == plain.q0 and scn.joint_names == plain.joint_names
    assert set(scn.fmu_options) == {"path", "torque_inputs", "position_outputs", "velocity_outputs",
                                    "initial_position_parameters"}


@pytest.mark.parametrize("mode", ["in-process", "distributed"])
def test_a_user_fmu_runs_the_default_scenario(mode, user_fmu, tmp_path, capsys):
    args = ["run", "--duration", "0.02", "--no-record", "--json"] + (["--in-process"] if mode == "in-process" else [])
    for o in mapping(user_fmu):
        args += ["--set", o]
    assert main(args) == 0, capsys.readouterr().err
    s = json.loads(capsys.readouterr().out)
    assert s["status"] == "completed" and s["steps"] == 10


@pytest.mark.parametrize("extra, match", [
    # a [plant] arm property set by a flag to something that would act: one line naming the flag
    (["plant.viscous=0.5"], r"^--set plant\.viscous=0\.5: plant\.viscous: PyBullet and our arm FMU apply it, your "
                            r"FMU \(plant\.fmu\.path\) models its own arm; set your FMU's own parameter in "
                            r"plant\.fmu\.parameters = \{ name = value \}$"),
    (["plant.fmu.n_substeps=4"], r"plant\.fmu\.n_substeps: applies to our arm FMU only.*"
                                 r"plant\.fmu\.parameters = \{ name = value \}$"),
    (["plant.fmu.lower=0.5"], r"initial\.q0: joints \['lbr_iiwa_joint_1', .*start outside plant\.fmu\.lower"),
    # the mapping's own errors are named by its key (they used to be plant.fmu.path, or a traceback)
    (["plant.fmu.effort_limit=[1, 2]"], r"^--set plant\.fmu\.effort_limit=\[1, 2\]: plant\.fmu\.effort_limit: "
                                        r"\[plant\.fmu\]: 'effort_limit' has 2 entries, torque_inputs has 7"),
    (['plant.fmu.effort_limit="x"'], r"plant\.fmu\.effort_limit: .*must be a number or a list of numbers"),
])
def test_a_user_fmu_that_does_not_fit_names_the_key_to_set(extra, match, user_fmu):
    with pytest.raises(ScenarioError, match=match):
        load_scenario("default", mapping(user_fmu) + extra)


def test_arm_properties_set_to_off_by_a_flag_are_accepted(user_fmu):
    """`--set plant.armature=0.0 --set plant.viscous=0.0` used to fail the same way as before."""
    load_scenario("default", mapping(user_fmu) + ["plant.armature=0.0", "plant.viscous=0.0"])


def test_a_user_fmu_with_another_number_of_joints_is_told_which_keys_to_set(user_fmu):
    """Two of the FMU's seven torque inputs mapped: a 2-joint plant for the scenario; the robot's
    7-joint defaults (q0, the goal, the torque limits) do not fit and each is named in turn."""
    two = mapping(user_fmu, 2)
    with pytest.raises(ScenarioError, match=r"initial\.q0: your FMU \(plant\.fmu\.path\) has 2 joints, the robot "
                                            r"'kuka_iiwa' .* has 7: set initial\.q0 \(rad\) or initial\.q0_deg"):
        load_scenario("default", two)
    with pytest.raises(ScenarioError, match=r"trajectory\.q_goal: \"robot\" is the goal of 'kuka_iiwa'"):
        load_scenario("default", two + ["initial.q0=[0.0, 0.5]"])
    with pytest.raises(ScenarioError, match=r"controller\.identified: .* was identified for joints"):
        load_scenario("default", two + ["initial.q0=[0.0, 0.5]", "trajectory.q_goal=[0.1, 0.6]"])


def test_a_user_fmu_with_other_joints_needs_its_torque_limits(user_fmu, tmp_path):
    f = tmp_path / "two.toml"
    f.write_text("[controller]\nJ = 0.5\nB = 0.1\n")
    two = mapping(user_fmu, 2) + ["initial.q0=[0.0, 0.5]"]
    with pytest.raises(ScenarioError, match=r"controller\.tau_max: the robot 'kuka_iiwa'.s effort limits \(7 joints\) "
                                            r"do not fit your FMU's 2 joints: set controller\.tau_max \(N m\) or "
                                            r"plant\.fmu\.effort_limit"):
        load_scenario(str(f), two)
    scn = load_scenario(str(f), two + ["plant.fmu.effort_limit=[100.0, 50.0]"])
    assert scn.controller["tau_max"] == [100.0, 50.0] and scn.joint_names == ("tau[1]", "tau[2]")


def test_the_flag_that_set_a_bad_value_is_named_not_the_file(capsys):
    assert main(["run", "--in-process", "--no-record", "--dt", "-0.1"]) == 2
    err = capsys.readouterr().err
    assert re.fullmatch(r"smcspo run: error: --dt -0\.1: time\.dt: must be > 0, got -0\.1\n", err), err
    assert main(["run", "--in-process", "--no-record", "--set", "controller.eps_o=-1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("smcspo run: error: --set controller.eps_o=-1: [controller]: eps_o"), err


def test_a_user_fmu_s_torque_limits_are_the_controller_s_default(user_fmu):
    scn = load_scenario("default", mapping(user_fmu) + ["plant.fmu.effort_limit=50.0"])
    assert scn.controller["tau_max"] == [50.0] * 7
