"""The arm FMU's rigid-body dynamics against pinocchio (an independent library),
and its integrator's order.

The FMU's dynamics code (fmu/arm/arm_dynamics.c, compiled with the robot's
generated parameters) is also built as a plain shared library and called here
through ctypes. Pinocchio builds its model from the same URDF.

Tolerance: both compute in double precision through ~n chained 3x3 products,
so agreement is expected at round-off, ~1e-15 relative; we assert 1e-9
relative to each quantity's largest entry (headroom for different summation
orders and, for the forward dynamics, the mass matrix's conditioning, < 1e4).
"""

from __future__ import annotations

import ctypes

import numpy as np
import pytest
from numpy.testing import assert_allclose

from smcspo.fmu.arm_plant import arm_fmu_plant
from smcspo.fmu.arm_build import build_arm_fmu
from smcspo.plant.robots import get_robot

#: the registry's two and two URDF arms of pybullet_data (Panda with its fingers locked, xArm6)
ROBOTS = ("kuka_iiwa", "indy7", "pybullet_data:franka_panda/panda.urdf", "pybullet_data:xarm/xarm6_robot.urdf")
GRAVITY = np.array([0.0, 0.0, -9.81])
RTOL = 1e-9
N_STATES = 20


@pytest.fixture(scope="module", params=ROBOTS)
def arm(request):
    pin = pytest.importorskip("pinocchio")
    robot = request.param
    build = build_arm_fmu(robot)
    lib = ctypes.CDLL(str(build.dynamics_lib))
    P = np.ctypeslib.ndpointer(np.float64, flags="C_CONTIGUOUS")
    lib.arm_rnea.argtypes = [P, P, P, P, P]
    lib.arm_rnea.restype = None
    lib.arm_mass_matrix.argtypes = [P, P]
    lib.arm_mass_matrix.restype = None
    lib.arm_forward_dynamics_flat.argtypes = [P, P, P, ctypes.c_double, P, P, P, P, P]
    lib.arm_forward_dynamics_flat.restype = ctypes.c_int
    info = get_robot(robot)
    model = pin.buildModelFromUrdf(str(info.urdf_path))
    if info.chain().locked_joints:  # Panda: its fingers held at 0, as both plants hold them
        model = pin.buildReducedModel(model, [model.getJointId(j) for j in info.chain().locked_joints],
                                      pin.neutral(model))
    if info.chain().repaired_inertias:  # xArm6: the tensors both plants use (plant.robots.urdf.physical_inertia)
        model = pin.buildModelFromUrdf(str(info.pybullet_urdf()))
    model.gravity.linear = GRAVITY
    return robot, info, lib, pin, model, model.createData()


def _states(info, seed):
    rng = np.random.default_rng(seed)
    n = info.n_joints
    lo = np.maximum(info.lower, -np.pi)
    hi = np.minimum(info.upper, np.pi)
    for _ in range(N_STATES):
        yield rng.uniform(lo, hi), rng.uniform(-2, 2, n), rng.uniform(-5, 5, n)


def _close(actual, desired):
    assert_allclose(actual, desired, rtol=0, atol=RTOL * max(1.0, np.abs(desired).max()))


def test_joint_count_and_order_match(arm):
    robot, info, lib, pin, model, data = arm
    assert lib.arm_n_joints() == info.n_joints == model.nq
    assert tuple(model.names[1:]) == info.joint_names


def test_mass_matrix_matches_pinocchio(arm):
    robot, info, lib, pin, model, data = arm
    n = info.n_joints
    for q, _, _ in _states(info, 1):
        M = np.zeros((n, n))
        lib.arm_mass_matrix(q, M)
        Mp = pin.crba(model, data, q)
        Mp = np.triu(Mp) + np.triu(Mp, 1).T
        _close(M, Mp)
        assert np.all(np.linalg.eigvalsh(M) > 0)


def test_gravity_and_inverse_dynamics_match_pinocchio(arm):
    robot, info, lib, pin, model, data = arm
    n = info.n_joints
    z = np.zeros(n)
    for q, qd, qdd in _states(info, 2):
        g = np.zeros(n)
        lib.arm_rnea(q, z, z, GRAVITY, g)
        _close(g, pin.computeGeneralizedGravity(model, data, q))
        tau = np.zeros(n)
        lib.arm_rnea(q, qd, qdd, GRAVITY, tau)
        _close(tau, pin.rnea(model, data, q, qd, qdd))


def test_forward_dynamics_with_friction_and_armature(arm):
    """qdd = (M + diag(a))^-1 (tau - nle(q, qd) - b qd - c tanh(qd / v_s)), nle from pinocchio."""
    robot, info, lib, pin, model, data = arm
    n = info.n_joints
    rng = np.random.default_rng(4)
    visc, coul, armat, vs = rng.uniform(0, 1, n), rng.uniform(0, 2, n), rng.uniform(0, 0.5, n), 0.05
    for q, qd, tau in _states(info, 3):
        qdd = np.zeros(n)
        assert lib.arm_forward_dynamics_flat(visc, coul, armat, vs, GRAVITY, q, qd, tau, qdd) == 0
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T + np.diag(armat)
        rhs = tau - pin.nonLinearEffects(model, data, q, qd) - visc * qd - coul * np.tanh(qd / vs)
        _close(qdd, np.linalg.solve(M, rhs))
        # frictionless, no armature: pinocchio's articulated-body algorithm
        z = np.zeros(n)
        lib.arm_forward_dynamics_flat(z, z, z, vs, GRAVITY, q, qd, tau, qdd)
        _close(qdd, pin.aba(model, data, q, qd, tau))


def test_rk4_substeps_converge_at_fourth_order(arm):
    """Halving the RK4 sub-step divides the error by 2^4 = 16 (we accept 10..22 for the
    asymptotic constant), against a 64-sub-step reference, over 0.2 s of free fall."""

    robot, info, lib, pin, model, data = arm
    q0 = np.array(info.q_initial)
    finals = {}
    for ns in (1, 2, 64):
        with arm_fmu_plant(robot, n_substeps=ns, fmu_path=build_arm_fmu(robot).fmu, dt=0.01) as p:
            p.reset(q0)
            for _ in range(20):
                s = p.step(np.zeros(info.n_joints))
            finals[ns] = s.q
    e1 = np.abs(finals[1] - finals[64]).max()
    e2 = np.abs(finals[2] - finals[64]).max()
    assert 10.0 < e1 / e2 < 22.0, (e1, e2)
