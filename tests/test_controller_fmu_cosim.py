"""Co-simulation of our controller FMU with our plant FMU, fmpy alone (no Zenoh, no PyBullet).

Two FMUs, one plain fixed-step master written here (the loop any FMI tool
runs): at each communication point ``t_k`` the plant's outputs ``q[j]``,
``qd[j]`` are set as the controller's inputs with the reference, the
controller steps, its ``tau[j]`` is set as the plant's input and the plant
steps ``[t_k, t_k + dt]``. The same loop with the Python
:class:`controller.adaptive.AdaptiveController` in place of the controller
FMU gives the reference run.

Plant: our KUKA iiwa arm FMU (``fmu/arm``, rigid-body dynamics generated from
the URDF, built by ``fmu/arm_build.py``) with 0.5 kg m^2 of armature per
joint, which conditions the wrist joints (1e-3 kg m^2 alone) for the
decoupled model; the controller's ``J`` is the committed PyBullet
identification plus that armature. This test is about the FMU being the same
controller, not about tuning.

Compared: the plant's joint trajectories, the torques and ``lambda_d`` of the
two runs (bound 1e-9 relative, as the issue asks; the two controllers compute
the same algebra and differ by rounding only), and the
tracking of joint 2 (mean ``|q - q_ref|`` over the move), which must also be
good (< 1 deg), so that the comparison is between two working loops.
"""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from smcspo.controller.adaptive import AdaptiveController, ControllerConfig
from smcspo.controller.trajectory import CubicTrajectory
from smcspo.fmu.controller_fmu import build_controller_fmu, fmu_parameters
from smcspo.plant.fmi import FmuInstance, read_fmu

DT = 0.002
T_HOLD, T_MOVE = 0.5, 2.0
STEPS = int(round((T_HOLD + T_MOVE + 0.5) / DT))
ARMATURE = 0.5  # kg m^2 per joint


@pytest.fixture(scope="module")
def fmus():
    from smcspo.fmu.arm_build import build_arm_fmu

    return build_controller_fmu(), build_arm_fmu("kuka_iiwa").fmu


@pytest.fixture(scope="module")
def setup():
    from smcspo.plant.identify import identified_path, load_identified
    from smcspo.plant.robots import get_robot

    robot = get_robot("kuka_iiwa")
    J, B, _ = load_identified(identified_path("kuka_iiwa", "pybullet"))
    config = ControllerConfig(J=J + ARMATURE, B=B, eps_o=0.05, eps_c=1.0, lambda_d_ini=20.0, cost="tise",
                              cost_unit="deg", gamma=5.0, tau_max=robot.effort_limit, dt=DT)
    q0 = np.array(robot.q_initial)
    traj = CubicTrajectory(q0, q0 + np.deg2rad([10.0, 30.0, 10.0, 10.0, 10.0, 10.0, 10.0]), T_HOLD, T_MOVE)
    return config, q0, traj


def _open(path, name, params=None, reals=None):
    info = read_fmu(path, validate=False)
    inst = FmuInstance(info, instance_name=name)
    inst.instantiate()
    inst.enter_initialization(0.0)
    for key, value in (params or {}).items():
        var = info.variables[key]
        if var.type == "Real":
            inst.set_real([var.value_reference], [value])
        elif var.type == "Boolean":
            inst.set_boolean([var.value_reference], [value])
        else:  # Integer, Enumeration
            inst.set_integer([var.value_reference], [value])
    for base, values in (reals or {}).items():
        inst.set_real([info.variables[f"{base}[{j + 1}]"].value_reference for j in range(len(values))], values)
    inst.exit_initialization()
    vr = lambda base: [info.variables[f"{base}[{j + 1}]"].value_reference for j in range(7)]  # noqa: E731
    return inst, vr


def _cosim(fmus, setup, controller: str):
    """Run the loop; return (q, tau, lambda_d, q_ref) histories, shape (STEPS, 7)."""
    ctrl_fmu, plant_fmu = fmus
    config, q0, traj = setup
    plant, pv = _open(plant_fmu, "plant", reals={"q0": q0, "qd0": np.zeros(7), "armature": np.full(7, ARMATURE)})
    if controller == "fmu":
        ctrl, cv = _open(ctrl_fmu, "controller", params=fmu_parameters(config))
        c_in = cv("q") + cv("qd") + cv("q_ref") + cv("qd_ref") + cv("qdd_ref")
        c_out = cv("tau") + cv("lambda_d")
    else:
        py = AdaptiveController(config)
    q, qd = plant.get_real(pv("q")), plant.get_real(pv("qd"))
    Q, TAU, LAM, REF = [], [], [], []
    try:
        for k in range(STEPS):
            t = k * DT
            q_ref, qd_ref, qdd_ref = traj.sample(t)
            if controller == "fmu":
                ctrl.set_real(c_in, np.concatenate([q, qd, q_ref, qd_ref, qdd_ref]))  # plant -> controller
                ctrl.do_step(t, DT)
                y = ctrl.get_real(c_out)
                tau, lam = y[:7], y[7:]
            else:
                out = py.step(k, t, q, qd, q_ref, qd_ref, qdd_ref)
                tau, lam = out.tau, out.lambda_d
            plant.set_real(pv("tau"), tau)                                              # controller -> plant
            plant.do_step(t, DT)
            Q.append(q)
            REF.append(q_ref)
            TAU.append(tau)
            LAM.append(lam)
            q, qd = plant.get_real(pv("q")), plant.get_real(pv("qd"))
    finally:
        plant.free()
        if controller == "fmu":
            ctrl.free()
    return np.array(Q), np.array(TAU), np.array(LAM), np.array(REF)


def test_controller_fmu_with_plant_fmu_tracks_like_the_python_controller(fmus, setup):
    q_f, tau_f, lam_f, ref = _cosim(fmus, setup, "fmu")
    q_p, tau_p, lam_p, _ = _cosim(fmus, setup, "python")
    # the same closed loop
    assert_allclose(q_f, q_p, rtol=1e-9, atol=1e-9 * np.abs(q_p).max())
    assert_allclose(tau_f, tau_p, rtol=1e-9, atol=1e-9 * np.abs(tau_p).max())
    assert_allclose(lam_f, lam_p, rtol=1e-9)
    # the same tracking, and it is tracking: joint 2 over the move and after it
    move = slice(int(T_HOLD / DT), STEPS)
    e2_f = np.rad2deg(np.abs(q_f[move, 1] - ref[move, 1])).mean()
    e2_p = np.rad2deg(np.abs(q_p[move, 1] - ref[move, 1])).mean()
    assert_allclose(e2_f, e2_p, rtol=1e-9)
    assert e2_p < 1.0, f"mean |e_2| = {e2_p:.3f} deg: the loop does not track, the comparison means little"
    # ES was on and adapted the gains beyond the dither's +-alpha (lambda_d compared while it changes)
    assert np.ptp(lam_p, axis=0).max() > 2 * setup[0].alpha + 0.1
