"""The PyBullet plant: interface contract, determinism, torque handling, free dynamics, errors."""

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from smcspo.common.errors import PlantError
from smcspo.plant.base import Plant, PlantSample
from smcspo.plant.pybullet_plant import PyBulletOptions, PyBulletPlant
from smcspo.plant.robots import KNOWN_ROBOTS, get_robot

from plant_helpers import drive

DT = 0.002


@pytest.fixture(scope="module", params=KNOWN_ROBOTS)
def plant(request):
    p = PyBulletPlant(request.param, dt=DT)
    yield p
    p.close()


def torque_sequence(plant, n_steps, seed, scale=0.2):
    """Seeded torques: gravity hold at q_initial plus noise of ``scale`` x the effort limit / 10."""
    rng = np.random.default_rng(seed)
    g = plant.gravity_torque(plant.robot.q_initial)
    return g + rng.normal(0.0, 1.0, (n_steps, plant.n_joints)) * scale * plant.effort_limits / 10


def run(plant, taus):
    """Drive ``plant`` from its robot's q_initial: q, qd ``(m + 1, n)``, the applied torques ``(m, n)``."""
    q, qd, ta = drive(plant, plant.robot.q_initial, taus)
    return q, qd, ta[1:]


# --------------------------------------------------------------------------- contract
def test_declares_joints_limits_units(plant):
    robot = plant.robot
    assert isinstance(plant, Plant)
    assert plant.joint_names == robot.joint_names
    assert plant.n_joints == len(robot.joint_names)
    assert plant.dt == DT
    assert_array_equal(plant.effort_limits, robot.effort_limit)
    assert_array_equal([j.lower for j in plant.joints], robot.lower)
    assert_array_equal([j.upper for j in plant.joints], robot.upper)
    assert_array_equal([j.velocity_limit for j in plant.joints], robot.velocity_limit)


def test_reset_and_step_samples(plant):
    n = plant.n_joints
    q0 = plant.robot.q_initial + 0.01
    qd0 = np.linspace(-0.1, 0.1, n)
    s = plant.reset(q0, qd0)
    assert isinstance(s, PlantSample)
    assert s.t == 0.0
    assert_array_equal(s.q, q0)        # resetJointState sets exactly what we asked
    assert_array_equal(s.qd, qd0)
    assert_array_equal(s.tau_applied, np.zeros(n))
    for k in range(1, 6):
        s = plant.step(np.zeros(n))
        assert s.t == k * DT           # t_k = k dt, not an accumulated sum
        for arr in (s.q, s.qd, s.tau_applied):
            assert arr.shape == (n,) and arr.dtype == np.float64
    # semi-implicit Euler: q(t+dt) = q(t) + dt qd(t+dt)
    prev = plant.reset(q0, qd0)
    nxt = plant.step(np.zeros(n))
    assert_allclose(nxt.q, prev.q + DT * nxt.qd, rtol=0, atol=1e-15)


# --------------------------------------------------------------------------- determinism
@pytest.mark.parametrize("name", KNOWN_ROBOTS)
def test_bit_identical_runs_and_instances(name):
    """Same torques -> bit-identical samples: twice on one instance, and on two instances stepped interleaved."""
    a, b = PyBulletPlant(name), PyBulletPlant(name)
    try:
        taus = torque_sequence(a, 400, seed=7)
        ref = run(a, taus)
        again = run(a, taus)
        for x, y in zip(ref, again):
            assert_array_equal(x, y)
        # interleave two instances step by step: they must not interfere
        sa = a.reset(a.robot.q_initial, np.zeros(a.n_joints))
        sb = b.reset(b.robot.q_initial, np.zeros(b.n_joints))
        for k, tau in enumerate(taus):
            sa = a.step(tau)
            sb = b.step(-tau if k % 2 else tau * 0.5)  # b does something else meanwhile
            assert_array_equal(sa.q, ref[0][k + 1])
            assert_array_equal(sa.qd, ref[1][k + 1])
        assert not np.array_equal(sa.q, sb.q)
        # model access between steps does not disturb the simulation
        s = a.reset(a.robot.q_initial, np.zeros(a.n_joints))
        for k, tau in enumerate(taus[:50]):
            a.mass_matrix(s.q)
            a.gravity_torque(s.q)
            s = a.step(tau)
            assert_array_equal(s.q, ref[0][k + 1])
    finally:
        a.close()
        b.close()


# --------------------------------------------------------------------------- torques
def test_torque_clipping_is_reported(plant):
    n = plant.n_joints
    lim = plant.effort_limits
    tau = np.where(np.arange(n) % 2 == 0, 3.0, -3.0) * lim
    tau[-1] = 0.5 * lim[-1]  # one joint inside its limit stays untouched
    plant.reset(plant.robot.q_initial, np.zeros(n))
    clipped = plant.step(tau)
    expected = np.clip(tau, -lim, lim)
    assert_array_equal(clipped.tau_applied, expected)
    # and the plant really applied the clipped torque: same as sending it directly
    plant.reset(plant.robot.q_initial, np.zeros(n))
    direct = plant.step(expected)
    assert_array_equal(clipped.q, direct.q)
    assert_array_equal(clipped.qd, direct.qd)


def test_zero_torque_is_free_fall_and_gravity_torque_holds(plant):
    """Velocity motors are off: at rest with tau = 0 the arm accelerates as M^-1 (-g).

    PyBullet integrates semi-implicitly, qd(dt) = qd(0) + dt qdd(q0, qd0, tau),
    so from rest the first step's qd/dt *is* the forward-dynamics
    acceleration; what remains is the round-off between PyBullet's
    articulated-body forward dynamics and its CRBA/RNEA model functions
    (measured below 1e-13 relative). A tolerance tied to dt: a plant that
    integrated exactly would differ by at most dt/2 * |dqdd/dt|; we assert
    the tighter round-off bound because this integrator is exact for step 1.
    An enabled velocity motor (PyBullet's default) would hold the joint
    and give qd ~ 0 instead.
    """
    n = plant.n_joints
    q0 = plant.robot.q_initial
    M = plant.mass_matrix(q0)
    g = plant.gravity_torque(q0)
    qdd_expected = np.linalg.solve(M, -g)
    assert np.max(np.abs(qdd_expected)) > 1.0  # gravity really acts at this pose
    plant.reset(q0, np.zeros(n))
    s = plant.step(np.zeros(n))
    assert_allclose(s.qd / DT, qdd_expected, rtol=1e-9, atol=1e-9 * np.max(np.abs(qdd_expected)))
    assert_allclose(s.q, q0 + DT * s.qd, rtol=0, atol=1e-15)
    # the gravity torque holds the arm still (to round-off), over 50 steps
    s = plant.reset(q0, np.zeros(n))
    for _ in range(50):
        s = plant.step(plant.gravity_torque(s.q))
    assert_allclose(s.q, q0, rtol=0, atol=1e-9)
    # and a torque tau gives qdd = M^-1 (tau - g)
    tau = 0.05 * plant.effort_limits * np.cos(np.arange(n))
    plant.reset(q0, np.zeros(n))
    s = plant.step(tau)
    ref = np.linalg.solve(M, tau - g)
    assert_allclose(s.qd / DT, ref, rtol=1e-9, atol=1e-9 * np.max(np.abs(ref)))


def test_joint_damping_is_applied_only_when_asked():
    """PyBullet applies URDF <dynamics damping> as -d qd; default 'none' turns it off."""
    q0 = get_robot("kuka_iiwa").q_initial
    qd0 = np.full(7, 0.3)
    out = {}
    for mode in ("none", "urdf"):
        with PyBulletPlant("kuka_iiwa", options=PyBulletOptions(joint_damping=mode)) as p:
            p.reset(q0, qd0)
            s = p.step(np.zeros(7))
            bias = p.inverse_dynamics(q0, qd0, np.zeros(7))   # C qd + g, rigid body only
            d = p.joint_damping
            out[mode] = ((s.qd - qd0) / DT, np.linalg.solve(p.mass_matrix(q0), -bias - d * qd0), d)
    assert_array_equal(out["none"][2], np.zeros(7))
    assert_array_equal(out["urdf"][2], np.full(7, 0.5))
    for qdd, ref, _ in out.values():
        assert_allclose(qdd, ref, rtol=1e-8, atol=1e-8 * np.max(np.abs(ref)))
    assert not np.allclose(out["none"][0], out["urdf"][0])


def test_link_damping_option():
    """PyBullet's default link damping (0.04) slows a spinning arm; our default 0 does not."""
    q0 = get_robot("indy7").q_initial
    qd0 = np.array([1.0, 0, 0, 0, 0, 0])
    res = {}
    for lin in (0.0, 0.04):
        with PyBulletPlant("indy7", gravity=0.0, options=PyBulletOptions(link_damping=lin)) as p:
            p.reset(q0, qd0)
            s = p.step(np.zeros(6))
            ref = np.linalg.solve(p.mass_matrix(q0), -p.inverse_dynamics(q0, qd0, np.zeros(6)))
            res[lin] = (s.qd - qd0) / DT - ref   # acceleration beyond rigid-body dynamics
    assert_allclose(res[0.0], 0.0, atol=1e-9)
    assert np.max(np.abs(res[0.04])) > 1e-3


# --------------------------------------------------------------------------- errors
def test_bad_inputs_raise_plant_error():
    with pytest.raises(PlantError, match="known robots"):
        PyBulletPlant("nope")
    with pytest.raises(PlantError, match="dt"):
        PyBulletPlant("indy7", dt=0.0)
    with pytest.raises(PlantError, match="gravity"):
        PyBulletPlant("indy7", gravity=[0, 1])
    with pytest.raises(PlantError, match="joint_damping"):
        PyBulletPlant("indy7", options=PyBulletOptions(joint_damping="lots"))
    with pytest.raises(PlantError, match="unstable"):
        PyBulletPlant("indy7", options=PyBulletOptions(joint_damping=2.0))  # wrist: dt d / J = 6.9
    p = PyBulletPlant("indy7")
    try:
        with pytest.raises(PlantError, match="reset"):
            p.step(np.zeros(6))
        with pytest.raises(PlantError, match="shape"):
            p.reset(np.zeros(5))
        with pytest.raises(PlantError, match="outside the position limits of joints \\['joint2'\\]"):
            p.reset(np.array([0, 0, 4.0, 0, 0, 0]))
        p.reset(np.zeros(6))
        with pytest.raises(PlantError, match="shape"):
            p.step(np.zeros(7))
        with pytest.raises(PlantError, match="not finite"):
            p.step(np.array([0, 0, np.nan, 0, 0, 0]))
        with pytest.raises(PlantError, match="not finite"):
            p.mass_matrix(np.array([0, 0, np.inf, 0, 0, 0]))
    finally:
        p.close()
    p.close()  # idempotent
    with pytest.raises(PlantError, match="closed"):
        p.step(np.zeros(6))
    with pytest.raises(PlantError, match="closed"):
        p.reset(np.zeros(6))


def test_disconnected_client_is_reported():
    p = PyBulletPlant("indy7")
    p.reset(np.zeros(6))
    p._pb.disconnect(physicsClientId=p._client)  # the server goes away under the plant
    with pytest.raises(PlantError, match="disconnected"):
        p.step(np.zeros(6))
    p.close()


# --------------------------------------------------------------------------- the URDFs as PyBullet reads them
def test_indy7_as_pybullet_loads_it():
    """PyBullet sees 6 revolute joints joint0..joint5 (+ the fixed tcp) with the published limits and masses."""
    with PyBulletPlant("indy7") as p:
        infos = [p._call("getJointInfo", p._body, i) for i in range(p._call("getNumJoints", p._body))]
        movable = [i for i in infos if i[2] == p._pb.JOINT_REVOLUTE]
        assert [i[1].decode() for i in movable] == [f"joint{k}" for k in range(6)]
        assert [i[1].decode() for i in infos if i[2] == p._pb.JOINT_FIXED] == ["tcp"]
        pos = np.radians([175, 175, 175, 175, 175, 215])
        assert_allclose([i[8] for i in movable], -pos, rtol=1e-15)
        assert_allclose([i[9] for i in movable], pos, rtol=1e-15)
        assert_allclose([i[10] for i in movable], [431.97, 431.97, 197.23, 79.79, 79.79, 79.79], rtol=1e-15)
        assert_allclose([i[11] for i in movable], np.radians([150, 150, 150, 180, 180, 180]), rtol=1e-15)
        masses = [p._call("getDynamicsInfo", p._body, i[0])[0] for i in movable]
        assert_allclose(masses, get_robot("indy7").chain().mass, rtol=1e-15)


@pytest.mark.parametrize("name", KNOWN_ROBOTS + ("pybullet_data:franka_panda/panda.urdf",
                                                  "pybullet_data:xarm/xarm6_robot.urdf"))
def test_mass_matrix_and_gravity_match_pinocchio(name):
    """URDF_USE_INERTIA_FROM_FILE in effect: PyBullet's M(q), g(q) equal pinocchio's from the same URDF.

    Tolerance 1e-8 (kg m^2, N m): PyBullet diagonalises each non-diagonal
    inertia tensor iteratively and stores principal moments plus a rotation;
    on the Indy-7 that round trip changes M by up to 3e-9 (measured);
    the KUKA's tensors are diagonal and agree to 1e-15.
    """
    pin = pytest.importorskip("pinocchio")
    robot = get_robot(name)
    model = pin.buildModelFromUrdf(str(robot.urdf_path))
    if robot.chain().locked_joints:  # a URDF arm's gripper joints, held at 0 by both plants
        model = pin.buildReducedModel(model, [model.getJointId(j) for j in robot.chain().locked_joints],
                                      pin.neutral(model))
    if robot.chain().repaired_inertias:  # the consistent tensors PyBullet is given (physical_inertia)
        model = pin.buildModelFromUrdf(str(robot.pybullet_urdf()))
    data = model.createData()
    rng = np.random.default_rng(11)
    with PyBulletPlant(name) as p:
        for _ in range(5):
            q = rng.uniform(0.9 * robot.lower, 0.9 * robot.upper)
            qd = rng.normal(0.0, 1.0, robot.n_joints)
            M = pin.crba(model, data, q)
            M = np.triu(M) + np.triu(M, 1).T
            assert_allclose(p.mass_matrix(q), M, rtol=0, atol=1e-8)
            assert_allclose(p.gravity_torque(q), pin.computeGeneralizedGravity(model, data, q), rtol=0, atol=1e-8)
            assert_allclose(p.inverse_dynamics(q, qd, np.zeros_like(q)), pin.rnea(model, data, q, qd, np.zeros_like(q)),
                            rtol=0, atol=1e-8)


@pytest.mark.parametrize("robot", ["kuka_iiwa", "indy7"])
def test_armature_is_added_to_the_mass_matrix_diagonal(robot):
    """With ``armature = a`` the first step from rest integrates ``(M + diag(a)) qdd = tau - g``.

    PyBullet's step is semi-implicit Euler, so ``qd_1 = dt * qdd_0`` exactly
    (to round-off): compare ``qd_1 / dt`` with the solve on PyBullet's own
    mass matrix and gravity at ``q_0``.
    """
    from smcspo.plant.pybullet_plant import PyBulletOptions

    rigid = PyBulletPlant(robot)
    n = rigid.n_joints
    a = np.linspace(0.2, 1.0, n)
    plant = PyBulletPlant(robot, options=PyBulletOptions(armature=a.tolist()))
    q0 = np.asarray(plant.robot.q_initial, dtype=float)
    plant.reset(q0)
    tau = np.linspace(-3.0, 3.0, n)
    s1 = plant.step(tau)
    M = rigid.mass_matrix(q0) + np.diag(a)
    qdd = np.linalg.solve(M, tau - rigid.gravity_torque(q0))
    assert_allclose(s1.qd / plant.dt, qdd, rtol=1e-9, atol=1e-9 * np.abs(qdd).max())
    assert_allclose(s1.tau_applied, tau)
    rigid.close()
    plant.close()


def test_armature_rejects_bad_values():
    from smcspo.plant.pybullet_plant import PyBulletOptions

    with pytest.raises(PlantError, match="armature"):
        PyBulletPlant("kuka_iiwa", options=PyBulletOptions(armature=[1.0, 2.0]))
    with pytest.raises(PlantError, match="armature"):
        PyBulletPlant("kuka_iiwa", options=PyBulletOptions(armature=-1.0))
    with pytest.raises(PlantError, match="link_damping"):
        PyBulletPlant("kuka_iiwa", options=PyBulletOptions(armature=0.5, link_damping=0.04))
