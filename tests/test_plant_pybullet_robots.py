"""Robot registry, URDF parsing and the Indy-7 URDF (pure; pinocchio as the independent reader)."""


import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from smcspo.common.errors import PlantError, SmcspoError
from smcspo.plant.base import JointSpec
from smcspo.plant.robots import KNOWN_ROBOTS, get_robot
from smcspo.plant.robots.urdf import (check_inertia, inertia_matrix, matrix_to_rpy, parse_urdf,
                               rpy_to_matrix, serial_chain)

# The published Indy-7 limits (plant/robots/README.md), deg, deg/s, N m.
INDY7_LIMITS = [(175, 150, 431.97), (175, 150, 431.97), (175, 150, 197.23),
                (175, 180, 79.79), (175, 180, 79.79), (215, 180, 79.79)]


def test_registry_knows_both_robots():
    assert set(KNOWN_ROBOTS) == {"kuka_iiwa", "indy7"}
    kuka, indy = get_robot("kuka_iiwa"), get_robot("indy7")
    assert kuka.urdf_path.is_absolute() and kuka.urdf_path.name == "model.urdf"
    assert kuka.urdf_path.parent.name == "kuka_iiwa"
    assert indy.urdf_path.is_absolute() and indy.urdf_path.name == "indy7.urdf"
    assert kuka.joint_names == tuple(f"lbr_iiwa_joint_{i}" for i in range(1, 8))
    assert indy.joint_names == tuple(f"joint{i}" for i in range(6))


def test_unknown_robot_lists_the_known_ones():
    with pytest.raises(PlantError) as exc:
        get_robot("ur5")
    assert isinstance(exc.value, SmcspoError)
    for name in KNOWN_ROBOTS:
        assert name in str(exc.value)
    assert "ur5" in str(exc.value)


def test_indy7_limits_are_the_published_ones():
    indy = get_robot("indy7")
    pos, vel, eff = (np.array(c, dtype=float) for c in zip(*INDY7_LIMITS))
    assert_allclose(indy.upper, np.radians(pos), rtol=1e-15)
    assert_allclose(indy.lower, -np.radians(pos), rtol=1e-15)
    assert_allclose(indy.velocity_limit, np.radians(vel), rtol=1e-15)
    assert_array_equal(indy.effort_limit, eff)
    assert_array_equal(indy.joint_damping, np.zeros(6))  # none published, none modelled


def test_kuka_limits_and_damping_parsed_from_its_urdf():
    kuka = get_robot("kuka_iiwa")
    assert_allclose(kuka.upper, [2.96705972839, 2.09439510239, 2.96705972839, 2.09439510239,
                                 2.96705972839, 2.09439510239, 3.05432619099], rtol=0, atol=0)
    assert_array_equal(kuka.lower, -kuka.upper)
    assert_array_equal(kuka.effort_limit, np.full(7, 300.0))
    assert_array_equal(kuka.velocity_limit, np.full(7, 10.0))
    assert_array_equal(kuka.joint_damping, np.full(7, 0.5))


def test_joint_specs_and_poses():
    for name in KNOWN_ROBOTS:
        robot = get_robot(name)
        specs = robot.joint_specs()
        assert all(isinstance(s, JointSpec) for s in specs)
        assert [s.name for s in specs] == list(robot.joint_names)
        assert_array_equal([s.effort_limit for s in specs], robot.effort_limit)
        for q in (robot.q_home, robot.q_initial):
            assert q.shape == (robot.n_joints,)
            assert np.all(q >= robot.lower) and np.all(q <= robot.upper)
    # the paper's Indy-7 experiment starts here (Section IV)
    assert_allclose(np.degrees(get_robot("indy7").q_initial), [45, -45, -45, 0, 90, 0], atol=1e-12)


def test_rpy_round_trip():
    rng = np.random.default_rng(3)
    for _ in range(50):
        rpy = rng.uniform([-np.pi, -np.pi / 2 + 1e-3, -np.pi], [np.pi, np.pi / 2 - 1e-3, np.pi])
        R = rpy_to_matrix(rpy)
        assert_allclose(R @ R.T, np.eye(3), atol=1e-14)
        assert_allclose(rpy_to_matrix(matrix_to_rpy(R)), R, atol=1e-12)
    # URDF convention: R = Rz(y) Ry(p) Rx(r); a pure yaw of pi/2 sends x to y
    assert_allclose(rpy_to_matrix([0, 0, np.pi / 2]) @ [1, 0, 0], [0, 1, 0], atol=1e-15)


@pytest.mark.parametrize("link", range(7))
def test_indy7_inertia_tensors_are_physical(link):
    """Each published tensor (about the COM) is positive definite and meets the triangle inequality."""
    model = parse_urdf(get_robot("indy7").urdf_path)
    check = check_inertia(model.link(f"link{link}").inertial.inertia)
    assert check.positive_definite, check.eigenvalues
    assert check.triangle, check.triangle_margin
    assert check.triangle_margin > 5e-4  # smallest published margin: link6, 5.8e-4 kg m^2


def test_check_inertia_rejects_unphysical_tensors():
    assert not check_inertia(inertia_matrix(1.0, 1.0, 3.0)).triangle          # 3 > 1 + 1
    assert not check_inertia(inertia_matrix(1.0, 1.0, 1.0, ixy=1.5)).positive_definite
    assert check_inertia(inertia_matrix(1.0, 1.0, 2.0)).ok                    # flat plate: equality
    with pytest.raises(PlantError):
        check_inertia(np.array([[1.0, 2.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]))


@pytest.mark.parametrize("name", KNOWN_ROBOTS)
def test_chain_agrees_with_pinocchio(name):
    """Joint placements and body inertials of the parsed chain equal pinocchio's reading of the same URDF."""
    pin = pytest.importorskip("pinocchio")
    robot = get_robot(name)
    chain = robot.chain()
    model = pin.buildModelFromUrdf(str(robot.urdf_path))
    assert tuple(model.names[1:]) == chain.joint_names
    for i in range(chain.n):
        place, inertia = model.jointPlacements[i + 1], model.inertias[i + 1]
        # round-off of two parsers of the same decimal strings: 1e-15 scale
        assert_allclose(chain.origin_R[i], place.rotation, atol=1e-12)
        assert_allclose(chain.origin_xyz[i], place.translation, atol=1e-12)
        assert_allclose(chain.mass[i], inertia.mass, rtol=1e-14)
        assert_allclose(chain.com[i], inertia.lever, atol=1e-12)
        assert_allclose(chain.inertia[i], inertia.inertia, atol=1e-12)
    assert_allclose(chain.axis, np.tile([0.0, 0.0, 1.0], (chain.n, 1)))


def test_fixed_links_are_merged_and_tip_found(tmp_path):
    """A fixed child with mass is merged into its moving parent by the parallel-axis theorem."""
    urdf = tmp_path / "two.urdf"
    urdf.write_text("""<robot name="two">
  <link name="base"/>
  <link name="a"><inertial><origin xyz="0 0 0.1"/><mass value="2"/>
    <inertia ixx="0.01" iyy="0.01" izz="0.02" ixy="0" iyz="0" ixz="0"/></inertial></link>
  <link name="tool"><inertial><origin xyz="0 0 0"/><mass value="1"/>
    <inertia ixx="0.001" iyy="0.001" izz="0.001" ixy="0" iyz="0" ixz="0"/></inertial></link>
  <link name="mount"/>
  <joint name="fix0" type="fixed"><parent link="base"/><child link="mount"/><origin xyz="0 0 0.5"/></joint>
  <joint name="j" type="revolute"><parent link="mount"/><child link="a"/><origin xyz="0 0 0.2"/>
    <axis xyz="0 0 2"/><limit lower="-1" upper="1" effort="10" velocity="3"/></joint>
  <joint name="t" type="fixed"><parent link="a"/><child link="tool"/><origin xyz="0 0 0.4"/></joint>
</robot>""")
    chain = serial_chain(urdf)
    assert chain.joint_names == ("j",)
    assert_allclose(chain.origin_xyz[0], [0, 0, 0.7])           # fixed base offset composed in
    assert_allclose(chain.axis[0], [0, 0, 1])                   # normalised
    assert_allclose(chain.mass[0], 3.0)
    assert_allclose(chain.com[0], [0, 0, (2 * 0.1 + 1 * 0.4) / 3])
    c = (2 * 0.1 + 0.4) / 3
    ixx = 0.01 + 2 * (0.1 - c) ** 2 + 0.001 + 1 * (0.4 - c) ** 2
    assert_allclose(np.diag(chain.inertia[0]), [ixx, ixx, 0.021], rtol=1e-12)
    assert_allclose(chain.tip_xyz, [0, 0, 0.4])


def test_bad_urdf_errors(tmp_path):
    with pytest.raises(PlantError, match="not found"):
        parse_urdf(tmp_path / "missing.urdf")
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot><link name='a'>")
    with pytest.raises(PlantError, match="not valid XML"):
        parse_urdf(bad)
    bad.write_text("<robot name='x'><link name='a'/></robot>")
    with pytest.raises(PlantError, match="no movable joints"):
        serial_chain(bad)
