"""Speed of one controller step, against one PyBullet step of the KUKA iiwa.

``measure()`` times the real :meth:`controller.adaptive.AdaptiveController.step`
(SMCSPO + ES + TISE cost, 7 joints, ES per joint) on a closed loop around a
cheap decoupled plant, and one ``stepSimulation`` of pybullet_data's
``kuka_iiwa/model.urdf`` (DIRECT, 2 ms, torque control with the velocity
motors disabled) in the same process, and reports both and their ratio,
for each kernel (``"modular"``, ``"fused"``, ``"native"``; the default
``"auto"`` is ``"native"`` when gcc is available). The step timed is the whole
``AdaptiveController.step`` the runtime calls (input checks, the kernel, the
fresh ``ControlOutput``), not the kernel alone.
No timing asserts anywhere: this is a measurement.
"""

from __future__ import annotations

import time

import numpy as np

from smcspo.controller.adaptive import AdaptiveController, ControllerConfig
from smcspo.controller.trajectory import CubicTrajectory

N_JOINTS = 7
KERNELS = ("modular", "fused", "native")


def _best_per_call(fn, n_calls: int, repeats: int) -> float:
    """Best-of-``repeats`` mean wall time per call of ``fn(i)``, microseconds."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for i in range(n_calls):
            fn(i)
        best = min(best, (time.perf_counter() - t0) / n_calls)
    return best * 1e6


def controller_step_us(n_calls: int = 5000, repeats: int = 5, cost: str = "tise",
                       kernel: str = "modular") -> float:
    """Microseconds per :meth:`AdaptiveController.step` (7 joints, per-joint ES, ``kernel``)."""
    dt = 0.002
    cfg = ControllerConfig(J=np.linspace(0.5, 0.05, N_JOINTS), B=0.05, eps_o=0.1, eps_c=0.1,
                           tau_max=300.0, lambda_d_ini=20.0, cost=cost, dt=dt, kernel=kernel)
    ctl = AdaptiveController(cfg)
    assert ctl.kernel_name == kernel, (ctl.kernel_name, kernel)
    traj = CubicTrajectory(np.zeros(N_JOINTS), np.full(N_JOINTS, 0.5), 0.2, 5.0)
    refs = [traj.sample(i * dt) for i in range(n_calls)]
    q = np.zeros(N_JOINTS)
    qd = np.zeros(N_JOINTS)
    step = ctl.step

    def one(i):
        r = refs[i]
        step(i, i * dt, q, qd, r[0], r[1], r[2])

    # closed loop once to get realistic (non-zero) signals, then time the step alone
    for i in range(200):
        r = refs[i]
        out = step(i, i * dt, q, qd, r[0], r[1], r[2])
        qd += dt * (out.tau / cfg.J)
        q += dt * qd
    ctl.reset()
    return _best_per_call(one, n_calls, repeats)


def pybullet_step_us(n_calls: int = 5000, repeats: int = 5) -> float:
    """Microseconds per ``stepSimulation`` of the KUKA iiwa (DIRECT, 2 ms, torque control)."""
    import pybullet_data

    from smcspo.plant.pybullet_plant import _import_pybullet

    p = _import_pybullet()

    cid = p.connect(p.DIRECT)
    try:
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=cid)
        robot = p.loadURDF("kuka_iiwa/model.urdf", useFixedBase=True, physicsClientId=cid)
        p.setGravity(0, 0, -9.81, physicsClientId=cid)
        p.setTimeStep(0.002, physicsClientId=cid)
        joints = list(range(p.getNumJoints(robot, physicsClientId=cid)))
        p.setJointMotorControlArray(robot, joints, p.VELOCITY_CONTROL, forces=[0.0] * len(joints),
                                    physicsClientId=cid)
        p.setJointMotorControlArray(robot, joints, p.TORQUE_CONTROL, forces=[0.0] * len(joints),
                                    physicsClientId=cid)
        for _ in range(100):
            p.stepSimulation(physicsClientId=cid)
        return _best_per_call(lambda i: p.stepSimulation(physicsClientId=cid), n_calls, repeats)
    finally:
        p.disconnect(physicsClientId=cid)


def measure(n_calls: int = 5000, repeats: int = 5) -> dict:
    """The figures and their ratios, measured in this run (interleaved, best of ``repeats``).

    Returns
    -------
    dict
        ``controller_step_us_<kernel>`` and ``ratio_<kernel>`` (controller / PyBullet) for
        ``kernel`` in ``modular``, ``fused``, ``native`` (``native`` is NaN, and
        ``native_error`` says why, when it cannot be built here);
        ``default_kernel`` (what ``kernel = "auto"``, the runtime's default, picks) with
        ``controller_step_us`` and ``ratio`` for it; ``pybullet_step_us``, ``n_joints``,
        ``n_calls``, ``repeats``.
    """
    from smcspo.controller.native import availability

    why = availability(N_JOINTS)
    kernels = KERNELS if why is None else tuple(k for k in KERNELS if k != "native")
    best = {k: float("inf") for k in KERNELS}
    b = float("inf")
    for _ in range(repeats):      # interleave so that load from other processes hits all of them
        for k in kernels:
            best[k] = min(best[k], controller_step_us(n_calls, 1, kernel=k))
        b = min(b, pybullet_step_us(n_calls, 1))
    out: dict = {}
    for k in KERNELS:
        us = best[k] if k in kernels else float("nan")
        out[f"controller_step_us_{k}"] = us
        out[f"ratio_{k}"] = us / b
    default = "native" if why is None else "modular"
    out.update({"default_kernel": default, "controller_step_us": best[default], "ratio": best[default] / b,
                "pybullet_step_us": b, "n_joints": N_JOINTS, "n_calls": n_calls, "repeats": repeats})
    if why is not None:
        out["native_error"] = why
    return out
