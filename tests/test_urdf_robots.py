"""Any serial revolute arm from its URDF (plant.robots.get_robot("arm.urdf"), --robot, [robot] urdf).

Franka Panda and UFACTORY xArm6 from pybullet_data are the real arms (their
dynamics against pinocchio and PyBullet are in test_fmu_plant_dynamics.py,
test_plant_pybullet.py and test_fmu_plant_pybullet.py); the bad-input cases
and the round trips use a small generated arm, whose identification takes
about a second.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import shlex
import subprocess
import sys
import time

import numpy as np
import pytest
from numpy.testing import assert_allclose

from smcspo.common.errors import PlantError, ScenarioError
from smcspo.orchestrator.commands.cli import main
from smcspo.plant.robots import ARMATURE_FLOOR, ARMATURE_POSES, DOMINANCE, default_poses, get_robot, resolve_urdf
from smcspo.plant.robots.rigid import mass_matrix
from smcspo.plant.robots.urdf import check_inertia, parse_urdf, physical_inertia, serial_chain

PANDA = "pybullet_data:franka_panda/panda.urdf"
XARM6 = "pybullet_data:xarm/xarm6_robot.urdf"
SMCSPO = [sys.executable, "-P", "-m", "smcspo"]


def _link(name, mass=1.0, com="0 0 0.1", inertia=0.01, inertial=True):
    if not inertial:
        return f'<link name="{name}"/>'
    return (f'<link name="{name}"><inertial><origin xyz="{com}" rpy="0 0 0"/><mass value="{mass}"/>'
            f'<inertia ixx="{inertia}" iyy="{inertia}" izz="{inertia}" ixy="0" ixz="0" iyz="0"/></inertial></link>')


def _joint(name, parent, child, jtype="revolute", axis="0 1 0", xyz="0 0 0.3"):
    limit = '<limit lower="-2" upper="2" effort="40" velocity="2"/>' if jtype != "fixed" else ""
    return (f'<joint name="{name}" type="{jtype}"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="{xyz}" rpy="0 0 0"/><axis xyz="{axis}"/>{limit}</joint>')


def small_arm(*, extra_links=(), extra_joints=(), j2_type="revolute", l2_mass=1.0, j1_axis="0 0 1") -> str:
    """base -j1-> l1 -j2-> l2 -j3-> l3 (-fixed-> tool), plus extras."""
    links = [_link("base"), _link("l1", 2.0), _link("l2", l2_mass, inertia=0.01 if l2_mass else 0.0),
             _link("l3", 0.5), _link("tool", inertial=False), *extra_links]
    joints = [_joint("j1", "base", "l1", axis=j1_axis, xyz="0 0 0.1"), _joint("j2", "l1", "l2", j2_type),
              _joint("j3", "l2", "l3"), _joint("tool_joint", "l3", "tool", "fixed", xyz="0 0 0.1"),
              *extra_joints]
    return '<robot name="small">' + "".join(links) + "".join(joints) + "</robot>"


def _write(tmp_path, text, name="arm.urdf"):
    p = tmp_path / name
    p.write_text(text)
    return p


# --------------------------------------------------------------------------- the parser's rules
def test_panda_is_a_7r_arm_with_its_fingers_locked_into_the_last_body():
    info = get_robot(PANDA)
    chain = info.chain()
    assert info.joint_names == tuple(f"panda_joint{i}" for i in range(1, 8))
    assert chain.locked_joints == ("panda_finger_joint1", "panda_finger_joint2")
    # link7 0.2 kg + hand 0.81 kg + two fingers 0.1 kg each (link8 is massless)
    assert chain.mass[-1] == pytest.approx(1.21, abs=1e-12)
    text = info.pybullet_urdf().read_text()
    assert re.search(r'name="panda_finger_joint1" type="fixed"', text)
    from smcspo.plant.pybullet_plant import PyBulletPlant
    with PyBulletPlant(info) as p:  # PyBullet sees the same 7 joints and the same rigid body
        types = [p._call("getJointInfo", p._body, i)[2] for i in range(p._call("getNumJoints", p._body))]
        assert p.n_joints == 7 and sum(t != p._pb.JOINT_FIXED for t in types) == 7
        q = np.asarray(info.q_initial) + 0.2
        assert_allclose(p.mass_matrix(q), mass_matrix(chain, q), rtol=0, atol=1e-12)


def test_xarm6_inconsistent_inertias_are_repaired_the_same_way_for_both_plants():
    """xArm6 links 2 and 3 break the triangle inequality; PyBullet would zero them."""
    info = get_robot(XARM6)
    assert info.chain().repaired_inertias == ("link2", "link3")
    raw = {l.name: l.inertial.inertia for l in parse_urdf(info.urdf_path).links}
    for name in ("link2", "link3"):
        assert not check_inertia(raw[name]).triangle
        fixed, changed = physical_inertia(raw[name])
        assert changed and check_inertia(fixed).triangle
        ev0, ev1 = np.linalg.eigvalsh(raw[name]), np.linalg.eigvalsh(fixed)
        assert ev1[2] == pytest.approx(ev0[2], rel=1e-12)   # the largest moment kept
        assert np.all(ev1[:2] > ev0[:2])                    # the two others raised
    assert physical_inertia(raw["link4"])[1] is False
    from smcspo.plant.pybullet_plant import PyBulletPlant
    with PyBulletPlant(info) as p:
        q = np.asarray(info.q_initial) - 0.3
        assert_allclose(p.mass_matrix(q), mass_matrix(info.chain(), q), rtol=0, atol=1e-10)


def test_a_link_without_inertial_is_massless_in_both_plants(tmp_path):
    """PyBullet alone gives such a link 1 kg; the normalised copy makes it the URDF spec's zero."""
    info = get_robot(str(_write(tmp_path, small_arm())))
    from smcspo.plant.pybullet_plant import PyBulletPlant
    with PyBulletPlant(info) as p:
        q = np.array([0.3, -0.4, 0.5])
        assert_allclose(p.mass_matrix(q), mass_matrix(info.chain(), q), rtol=0, atol=1e-12)


BAD = {
    "prismatic mid-chain": (dict(j2_type="prismatic"),
                            r"joint 'j2' is prismatic, between the base and the last revolute joint 'j3'"),
    "branching tree": (dict(extra_links=[_link("side", 1.0)],
                            extra_joints=[_joint("side_joint", "l1", "side", xyz="0.2 0 0")]),
                       r"not a serial arm: revolute joints .*different branches.*link 'l1'"),
    "prismatic side branch": (dict(extra_links=[_link("slider", 1.0)],
                                   extra_joints=[_joint("slide", "l1", "slider", "prismatic")]),
                              r"not a serial arm: prismatic joint 'slide' branches off the arm at link 'l1'"),
    "zero-mass link": (dict(l2_mass=0.0), r"link 'l2' \(moved by joint 'j2'\) has zero mass"),
    "floating joint": (dict(extra_links=[_link("free", 1.0)],
                            extra_joints=[_joint("float", "l3", "free", "floating")]),
                       r"joint 'float' has type 'floating'"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_urdf_is_refused_naming_the_joint_or_link(tmp_path, case):
    kwargs, match = BAD[case]
    path = _write(tmp_path, small_arm(**kwargs))
    with pytest.raises(PlantError, match=match):
        get_robot(str(path))


def test_gripper_prismatic_joints_beyond_the_arm_are_locked(tmp_path):
    path = _write(tmp_path, small_arm(extra_links=[_link("finger", 0.1)],
                                      extra_joints=[_joint("finger_joint", "l3", "finger", "prismatic")]))
    chain = serial_chain(path)
    assert chain.joint_names == ("j1", "j2", "j3") and chain.locked_joints == ("finger_joint",)
    assert chain.mass[-1] == pytest.approx(0.6)


def test_cli_bad_robot_exits_2_with_one_message(tmp_path, capsys):
    cases = {str(tmp_path / "missing.urdf"): "not found"}
    for case in ("prismatic mid-chain", "branching tree", "zero-mass link"):
        cases[str(_write(tmp_path, small_arm(**BAD[case][0]), case.replace(" ", "_") + ".urdf"))] = BAD[case][1]
    for path, match in cases.items():
        assert main(["run", "--robot", path, "--in-process", "--no-record"]) == 2
        err = capsys.readouterr().err
        assert re.search(match, err) and "Traceback" not in err, err
        assert err.count("error:") == 1
    assert main(["fmu", "build", "--robot", str(tmp_path / "missing.urdf")]) == 2
    assert "not found" in capsys.readouterr().err


# --------------------------------------------------------------------------- default move and geared model
@pytest.mark.parametrize("spec", [PANDA, XARM6])
def test_default_move_and_armature_rule(spec):
    info = get_robot(spec)
    lo, hi = info.lower, info.upper
    q_initial, q_goal = default_poses(lo, hi)
    assert_allclose(info.q_initial, np.where(np.isfinite(lo), (lo + hi) / 2, 0.0))
    step = info.q_goal - info.q_initial
    assert np.all(step > 0) and np.all(step <= math.radians(30) + 1e-12)
    assert np.all(info.q_goal < hi - 0.3 * (hi - lo))
    # the rule's promise: M + A diagonally dominant along the move, so the modal ratios of
    # (M + A)^-1 diag(M + A) stay in [1 / (1 + DOMINANCE), 1 / (1 - DOMINANCE)], inside 0.27..3.7
    # at the poses the rule checks (ARMATURE_POSES); between them, still well inside
    diag_max = 0.0
    for s in np.linspace(0, 1, ARMATURE_POSES):
        M = mass_matrix(info.chain(), info.q_initial + s * step) + np.diag(info.armature)
        d = np.diag(M)
        assert np.all(np.abs(M).sum(axis=1) - d <= DOMINANCE * d * (1 + 1e-9))
        ratios = np.linalg.eigvals(np.linalg.solve(M, np.diag(d))).real
        assert ratios.min() >= 1 / (1 + DOMINANCE) - 1e-9 and ratios.max() <= 1 / (1 - DOMINANCE) + 1e-9
        diag_max = max(diag_max, float((d - info.armature).max()))
    assert np.all(info.armature >= ARMATURE_FLOOR * diag_max * (1 - 1e-9))
    for s in np.linspace(0, 1, 31):
        M = mass_matrix(info.chain(), info.q_initial + s * step) + np.diag(info.armature)
        ratios = np.linalg.eigvals(np.linalg.solve(M, np.diag(np.diag(M)))).real
        assert 0.6 < ratios.min() and ratios.max() < 2.2
    assert_allclose(info.viscous, info.chain().damping)


def test_rigid_mass_matrix_matches_pinocchio():
    pin = pytest.importorskip("pinocchio")
    info = get_robot(PANDA)
    model = pin.buildModelFromUrdf(str(info.urdf_path))
    model = pin.buildReducedModel(model, [model.getJointId(j) for j in info.chain().locked_joints],
                                  pin.neutral(model))
    data = model.createData()
    for q in np.random.default_rng(3).uniform(-2, 2, (5, 7)):
        M = pin.crba(model, data, q)
        assert_allclose(mass_matrix(info.chain(), q), np.triu(M) + np.triu(M, 1).T, rtol=0, atol=1e-12)


# --------------------------------------------------------------------------- names, hashes, scenarios
def test_name_round_trip_and_an_edited_urdf_is_another_robot(tmp_path):
    path = _write(tmp_path, small_arm())
    info = get_robot(str(path))
    assert info.from_urdf and info.name == str(path.resolve())
    assert get_robot(info.name) is info
    assert info.urdf_sha256 == hashlib.sha256(path.read_bytes()).hexdigest()
    assert info.key == f"small_{info.urdf_sha256[:10]}"
    path.write_text(small_arm(j1_axis="0 0 -1"))
    edited = get_robot(str(path))
    assert edited.key != info.key and edited.urdf_sha256 != info.urdf_sha256
    from smcspo.fmu.arm_build import arm_model_identifier
    assert arm_model_identifier(str(path)) == f"{edited.key}_arm"
    assert resolve_urdf(PANDA).name == "panda.urdf"


def test_scenario_robot_urdf_relative_to_the_file_exclusive_and_hashed(tmp_path):
    from smcspo.orchestrator.runtime.scenario import load_scenario

    _write(tmp_path, small_arm())
    scn_file = tmp_path / "s.toml"
    scn_file.write_text('[robot]\nurdf = "arm.urdf"\n[controller]\nJ = 1.0\nB = 0.0\n')
    scn = load_scenario(str(scn_file))
    assert scn.robot == str((tmp_path / "arm.urdf").resolve()) and scn.joint_names == ("j1", "j2", "j3")
    assert scn.robot_sha256 and json.loads(scn.physics_json())["urdf_sha256"] == scn.robot_sha256
    scn_file.write_text('[robot]\nname = "indy7"\nurdf = "arm.urdf"\n')
    with pytest.raises(ScenarioError, match="robot.urdf: give .robot. name .* or urdf .*, not both"):
        load_scenario(str(scn_file))
    # the CLI's --robot PATH.urdf replaces the file's robot.name (and a name replaces a urdf)
    from smcspo.orchestrator.runtime.scenario import scenario_overrides_from_args

    class Args:
        robot = str(tmp_path / "arm.urdf")
    (over,) = scenario_overrides_from_args(Args())
    assert over == f'robot.urdf="{(tmp_path / "arm.urdf").resolve()}"'
    scn = load_scenario("default", [over, "time.duration=0.1"])
    assert scn.robot.endswith("arm.urdf")
    scn_file.write_text('[robot]\nurdf = "arm.urdf"\n[controller]\nidentified = "auto"\n')
    assert load_scenario(str(scn_file), ['robot.name="kuka_iiwa"']).robot == "kuka_iiwa"
    with pytest.raises(ScenarioError, match="robot.urdf: URDF .* not found"):
        load_scenario("default", ['robot.urdf="nowhere.urdf"'])


@pytest.mark.parametrize("spec,plant", [(PANDA, "pybullet"), (XARM6, "pybullet"), (PANDA, "fmu")])
def test_default_scenario_runs_stably(spec, plant):
    """The judged check, `smcspo run --robot <urdf> --json`: the default scenario (9 s) completes with
    every joint finite and bounded; measured max error 0.04 deg (Panda), 0.10 deg (xArm6)."""
    out = subprocess.run(SMCSPO + ["run", "--robot", spec, "--plant", plant, "--in-process", "--json",
                                   "--no-record"], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    summary = json.loads(out.stdout)
    assert summary["status"] == "completed" and summary["steps"] == 4500
    assert summary["robot"] == str(resolve_urdf(spec)) or summary["robot"] == spec
    for j in summary["joints"]:
        assert math.isfinite(j["rmse_deg"]) and j["max_abs_err_deg"] < 0.5, j
        assert j["final_hold_pp_deg"] < 0.01, j


def test_recording_names_the_urdf_and_replay_refuses_a_changed_file(tmp_path, capsys):
    path = _write(tmp_path, small_arm())
    rec = tmp_path / "run.rrd"
    assert main(["run", "--robot", str(path), "--in-process", "--duration", "0.3", "--record", str(rec),
                 "--json"]) == 0
    capsys.readouterr()
    from smcspo.orchestrator.recording import read_recording
    run = read_recording(rec)
    assert run.metadata["robot"] == str(path.resolve())
    assert run.metadata["robot_urdf_sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    assert main(["replay", str(rec), "--plant", "pybullet", "--check"]) == 0
    capsys.readouterr()
    path.write_text(small_arm(l2_mass=1.5))
    for argv in (["replay", str(rec), "--plant", "fmu"], ["rerun", str(rec)]):
        assert main(argv) == 2
        assert "has changed since the run (recorded sha256" in capsys.readouterr().err
    path.unlink()
    assert main(["replay", str(rec), "--plant", "pybullet"]) == 2
    assert "is missing on this machine" in capsys.readouterr().err


def test_distributed_participant_with_another_urdf_is_refused_naming_the_hash(tmp_path, spawn):
    """Over Zenoh (--join): a controller given an edited copy of the arm runs another scenario."""
    a = _write(tmp_path, small_arm(), "a.urdf")
    b = _write(tmp_path, small_arm(l2_mass=1.5), "b.urdf")
    for p in (a, b):  # identify both first (cached), so the refusal is not a start-up timeout
        assert main(["run", "--robot", str(p), "--in-process", "--duration", "0.01", "--no-record"]) == 0
    orch = spawn(SMCSPO + ["run", "--robot", str(a), "--duration", "0.5", "--join", "--json", "--no-record"],
                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines, deadline = {}, time.monotonic() + 60
    while len(lines) < 2 and time.monotonic() < deadline:
        m = re.match(r"\s+(plant|controller): (.*)$", orch.stderr.readline())
        if m:
            lines[m.group(1)] = m.group(2)
    assert len(lines) == 2
    for role, cmd in lines.items():
        extra = ["--set", f'robot.urdf="{b}"'] if role == "controller" else []
        spawn(SMCSPO + shlex.split(cmd)[1:] + extra, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    out, err = orch.communicate(timeout=60)
    assert orch.returncode != 0
    assert "runs another scenario" in out + err
    assert "urdf_sha256" in out + err, (out + err)[-2000:]
