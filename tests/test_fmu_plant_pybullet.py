"""Cross-check: PyBullet and our arm FMU, same robot, same torque sequence, same start.

Friction and rotor inertia are off in the FMU; PyBullet's link damping is 0
and its joint damping off (PyBulletOptions), so both model the same rigid
chain. They integrate differently: the FMU uses classical RK4 (2 sub-steps of
1 ms per 2 ms step; its own error is ~1e-9 rad here), PyBullet semi-implicit
(symplectic) Euler at dt: ``qd += dt * qdd(q, qd); q += dt * qd``, whose global
error is first order, e(t) ~ C(t) dt.

Derived tolerance: we integrate the FMU's own dynamics (its C code via ctypes)
with semi-implicit Euler at dt and at dt/2 (SE1, SE2). Since e(dt) ~ C dt,
``SE1 - SE2 ~ C dt / 2`` and Richardson's estimate of PyBullet's expected
deviation from the exact solution is ``2 |SE1 - SE2|``; we allow 1.5 times its
maximum over the run (q and qd separately). We also check the premise (the
ratio |SE1 - FMU| / |SE2 - FMU| is ~2, i.e. first order and the FMU accurate)
and, more sharply, that PyBullet *is* semi-implicit Euler on the same model:
|PyBullet - SE1| < 1e-6 rad (measured: ~1e-14 for the iiwa, ~4e-8 for the
Indy-7, where PyBullet diagonalises the URDF's non-diagonal inertia tensors).

Motion: 1 s (500 steps of 2 ms) from the robot's initial pose under
``tau = g(q0) + 0.2 diag(M(q0)) sin(2 pi f_j t + phi_j)`` (f_j in 0.5..2 Hz,
seeded): the arm falls off its unstable gravity equilibrium, inside the
position limits (PyBullet would clamp there; neither enforces the velocity
limits). Measured: iiwa max |q - q0| 0.88 rad, max |qd| 5.9 rad/s, PyBullet -
FMU 3.9e-3 rad / 2.3e-2 rad/s against tolerances 5.8e-3 / 3.4e-2; Indy-7
4.0 rad, 14 rad/s, 1.1e-2 rad / 3.1e-2 rad/s against 1.7e-2 / 4.7e-2.
"""

from __future__ import annotations

import ctypes

import numpy as np
import pytest
from numpy.testing import assert_allclose

from smcspo.fmu.arm_plant import arm_fmu_plant
from smcspo.fmu.arm_build import build_arm_fmu
from smcspo.plant.robots import get_robot

DT = 0.002
N_STEPS = 500
GRAVITY = np.array([0.0, 0.0, -9.81])


def _dynamics(robot):
    lib = ctypes.CDLL(str(build_arm_fmu(robot).dynamics_lib))
    P = np.ctypeslib.ndpointer(np.float64, flags="C_CONTIGUOUS")
    lib.arm_forward_dynamics_flat.argtypes = [P, P, P, ctypes.c_double, P, P, P, P, P]
    lib.arm_forward_dynamics_flat.restype = ctypes.c_int
    lib.arm_mass_matrix.argtypes = [P, P]
    lib.arm_rnea.argtypes = [P, P, P, P, P]
    return lib


def _torques(lib, q0, seed, n_steps=N_STEPS):
    n = q0.size
    g = np.zeros(n)
    lib.arm_rnea(q0, np.zeros(n), np.zeros(n), GRAVITY, g)
    M = np.zeros((n, n))
    lib.arm_mass_matrix(q0, M)
    rng = np.random.default_rng(seed)
    f, phi = rng.uniform(0.5, 2.0, n), rng.uniform(0, 2 * np.pi, n)
    t = np.arange(n_steps)[:, None] * DT
    return g + 0.2 * np.diag(M) * np.sin(2 * np.pi * f * t + phi)


def _semi_implicit_euler(lib, q0, taus, substeps):
    n = q0.size
    z = np.zeros(n)
    q, qd = q0.copy(), np.zeros(n)
    Q, V = [q.copy()], [qd.copy()]
    h = DT / substeps
    qdd = np.zeros(n)
    for tau in taus:
        for _ in range(substeps):
            assert lib.arm_forward_dynamics_flat(z, z, z, 0.05, GRAVITY, q, qd, tau, qdd) == 0
            qd = qd + h * qdd
            q = q + h * qd
        Q.append(q.copy())
        V.append(qd.copy())
    return np.array(Q), np.array(V)


def _run(plant, q0, taus):
    s = plant.reset(q0, np.zeros(q0.size))
    Q, V = [s.q], [s.qd]
    for tau in taus:
        s = plant.step(tau)
        Q.append(s.q)
        V.append(s.qd)
    return np.array(Q), np.array(V)


#: URDF arms of pybullet_data (plant.robots.get_robot reads any serial revolute arm):
#: Franka Panda (its two finger joints locked) and UFACTORY xArm6.
URDF_ARMS = ("pybullet_data:franka_panda/panda.urdf", "pybullet_data:xarm/xarm6_robot.urdf")


@pytest.mark.parametrize("robot", ["kuka_iiwa", "indy7", *URDF_ARMS])
def test_pybullet_and_fmu_agree_within_the_integration_error(robot):
    from smcspo.plant.pybullet_plant import PyBulletOptions, PyBulletPlant

    info = get_robot(robot)
    q0 = np.array(info.q_initial)
    lib = _dynamics(robot)
    # the URDF arms start mid-range, where they fall faster: 0.5 s stays inside their limits
    taus = _torques(lib, q0, seed=11, n_steps=N_STEPS if robot in ("kuka_iiwa", "indy7") else N_STEPS // 2)
    with arm_fmu_plant(robot, dt=DT, viscous=0.0, coulomb=0.0, armature=0.0) as fmu:
        q_f, qd_f = _run(fmu, q0, taus)
    with PyBulletPlant(robot, dt=DT, options=PyBulletOptions(link_damping=0.0, joint_damping="none")) as pb:
        q_p, qd_p = _run(pb, q0, taus)
    q_1, qd_1 = _semi_implicit_euler(lib, q0, taus, 1)
    q_2, qd_2 = _semi_implicit_euler(lib, q0, taus, 2)

    # the run is not trivial and stays inside the limits (PyBullet would clamp there)
    assert np.abs(q_f - q0).max() > 0.3
    assert np.all(q_f >= info.lower) and np.all(q_f <= info.upper)

    # premise: semi-implicit Euler is first order and the FMU far more accurate
    ratio = np.abs(q_1 - q_f).max() / np.abs(q_2 - q_f).max()
    assert 1.7 < ratio < 2.3, ratio

    # derived tolerance: 1.5 x Richardson estimate of PyBullet's O(dt) error
    tol_q = 1.5 * 2.0 * np.abs(q_1 - q_2).max()
    tol_qd = 1.5 * 2.0 * np.abs(qd_1 - qd_2).max()
    assert_allclose(q_p, q_f, rtol=0, atol=tol_q)
    assert_allclose(qd_p, qd_f, rtol=0, atol=tol_qd)

    # sharper: PyBullet is semi-implicit Euler on the same rigid-body model
    assert_allclose(q_p, q_1, rtol=0, atol=1e-6)
    assert_allclose(qd_p, qd_1, rtol=0, atol=1e-5)
