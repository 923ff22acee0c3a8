"""Identification of the decoupled J_j, B_j (eq. 4) through the plant interface only.

Agreement with the plant's mass-matrix diagonal, tolerance 5 % relative: the
fit sees the locked-joint inertia M_jj only as far as the held joints are
locked. Their closed-loop bandwidth (f_hold = 10 Hz) against the highest
excitation frequency (f_max = 2 Hz) leaves a coupling error of order
(f_max/f_hold)^2 = 4 % of the coupled inertia M_jk^2/M_kk, and gravity and
Coriolis vary non-linearly over the +-q_amp = 0.05 rad excursion; the largest
deviation measured on both robots is 2.6 % (Indy-7 joint1).
"""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from smcspo.common.errors import ParameterError
from smcspo.orchestrator.commands.cli import main
from smcspo.plant.base import Plant
from smcspo.plant.identify import (IdentifyConfig, identified_path, identify, load_identified,
                            multisine, to_toml)
from smcspo.plant.pybullet_plant import PyBulletOptions, PyBulletPlant
from smcspo.plant.robots import KNOWN_ROBOTS

RTOL_J = 0.05


class InterfaceOnly(Plant):
    """Exposes reset/step/joints/dt of a plant and nothing else (no model access)."""

    def __init__(self, inner):
        self._inner = inner
        self.joints = inner.joints
        self.dt = inner.dt

    def reset(self, q0, qd0):
        return self._inner.reset(q0, qd0)

    def step(self, tau):
        return self._inner.step(tau)


@pytest.mark.parametrize("name", KNOWN_ROBOTS)
def test_J_matches_mass_matrix_diagonal(name):
    with PyBulletPlant(name) as plant:
        q0 = plant.robot.q_initial
        result = identify(InterfaceOnly(plant), q0)
        M = plant.mass_matrix(q0)  # model access, for the check only
        M_inv = np.linalg.inv(M)
    assert_allclose(result.J, np.diag(M), rtol=RTOL_J)
    # the one-step probe is exact for a semi-implicit Euler plant: 1/(M^-1)_jj
    assert_allclose(result.J_probe, 1.0 / np.diag(M_inv), rtol=1e-6)
    assert np.all(result.r2 > 0.98)
    # no joint damping in the plant: the apparent B is small against J's scale
    # (B qd vs J qdd at the 0.25-2 Hz excitation: B/J << 2 pi 0.25 rad/s)
    assert np.all(np.abs(result.B) < 0.1 * result.J * 2 * np.pi * 0.25 + 1e-6), result.B


def test_B_recovers_urdf_damping():
    """With the KUKA URDF's 0.5 N m s/rad applied, the fitted B_j is 0.5 +- 0.1.

    0.1 N m s/rad is the largest apparent damping of the undamped plant on
    these joints (0.056, joint 2, from coupling) with margin. Wrist joints are
    left out: PyBullet's explicit damping there is not a continuous-time
    damping (see plant/pybullet_plant.py).
    """
    with PyBulletPlant("kuka_iiwa", options=PyBulletOptions(joint_damping="urdf")) as plant:
        result = identify(plant, plant.robot.q_initial, joints=[0, 1, 2, 3])
        M = np.diag(plant.mass_matrix(plant.robot.q_initial))
    assert_allclose(result.B[:4], 0.5, atol=0.1)
    assert_allclose(result.J[:4], M[:4], rtol=RTOL_J)
    assert np.all(np.isnan(result.J[4:]))


def test_cli_writes_toml_matching_committed_file(tmp_path, capsys, monkeypatch):
    from smcspo.orchestrator.commands import progress

    monkeypatch.setattr(progress, "wanted", lambda args: True)   # as on a terminal
    monkeypatch.setattr(progress, "DELAY_S", 0.0)
    out = tmp_path / "indy7.toml"
    assert main(["identify", "--robot", "indy7", "--plant", "pybullet", "--out", str(out)]) == 0
    n = IdentifyConfig().passes * 6
    err = capsys.readouterr().err
    assert "identify" in err and f"{n}/{n}" in err and "joint" in err   # the bar reached its end
    J, B, meta = load_identified(out)
    assert meta["robot"] == "indy7" and meta["plant"] == "pybullet"
    assert meta["joint_names"] == [f"joint{i}" for i in range(6)]
    assert_allclose(J, meta["model_check"]["M_jj"], rtol=RTOL_J)
    assert np.all(B >= 0.0)
    # the committed file is what the code produces today (deterministic plant;
    # the tolerance only allows for a different BLAS in the least squares)
    J_c, B_c, _ = load_identified(identified_path("indy7", "pybullet"))
    assert_allclose(J_c, J, rtol=1e-9)
    assert_allclose(B_c, B, rtol=1e-9, atol=1e-12)


def test_committed_files_exist_for_both_robots():
    for name in KNOWN_ROBOTS:
        J, B, meta = load_identified(identified_path(name, "pybullet"))
        assert meta["robot"] == name and len(J) == len(B) == len(meta["joint_names"])
        assert np.all(J > 0) and np.all(B >= 0)


def test_multisine_is_unit_peak_and_periodic():
    t = np.arange(0, 8.0, 0.002)
    x = multisine(t, 0.25, 2.0, 8)
    assert_allclose(np.max(np.abs(x)), 1.0, atol=1e-3)
    assert_allclose(x[: 2000], x[2000:4000], atol=1e-9)  # period 1/f_min = 4 s


def test_bad_config_and_pose():
    with pytest.raises(ParameterError, match="f_max"):
        IdentifyConfig(f_max=6.0).validate()      # must stay below f_hold / 2
    with pytest.raises(ParameterError, match="t_excite"):
        IdentifyConfig(t_excite=1.0).validate()   # shorter than one period of f_min
    with PyBulletPlant("indy7") as plant:
        with pytest.raises(ParameterError, match="q0"):
            identify(plant, np.zeros(5))
    assert main(["identify", "--robot", "ur5"]) == 2
    assert main(["identify", "--robot", "indy7", "--pose", "1,2"]) == 2


def test_toml_round_trip(tmp_path):
    from smcspo.plant.identify import IdentifyResult
    n = 2
    r = IdentifyResult(joint_names=("a", "b"), q0=np.zeros(n), dt=0.002,
                       J=np.array([1.5, 0.25]), B=np.array([0.1, -0.01]),
                       **{k: np.ones(n) for k in ("stiffness", "offset", "J_probe", "residual_rms",
                                                  "tau_rms", "r2", "q_dev_max", "tau_peak")})
    path = tmp_path / "x.toml"
    path.write_text(to_toml(r, robot="r", plant="p"))
    J, B, meta = load_identified(path)
    assert_allclose(J, [1.5, 0.25], rtol=0)
    assert_allclose(B, [0.1, 0.0], rtol=0)          # negative fit clamped in [controller]
    assert_allclose(meta["B_fit"], [0.1, -0.01], rtol=0)


@pytest.mark.slow
def test_mujoco_identification_is_the_committed_one_and_recovers_the_geared_model(tmp_path, capsys):
    """`smcspo identify --plant mujoco --geared` on the Indy-7: the committed file; J = M_jj + A
    within RTOL_J, and B the geared model's 0.5 N m s/rad within 0.1 on every joint (MuJoCo
    integrates the damping inside its RK4 stages, so unlike PyBullet the wrist joints count too;
    0.1 is the coupling's apparent damping bound of test_B_recovers_urdf_damping)."""
    from smcspo.plant.robots import get_robot

    out = tmp_path / "indy7-mujoco-geared.toml"
    assert main(["identify", "--robot", "indy7", "--plant", "mujoco", "--geared", "--out", str(out)]) == 0
    J, B, meta = load_identified(out)
    assert meta["plant"] == "mujoco" and meta["plant_options"]["integrator"] == "RK4"
    info = get_robot("indy7")
    assert_allclose(J, np.array(meta["model_check"]["M_jj"]) + info.armature, rtol=RTOL_J)
    assert_allclose(B, info.viscous, atol=0.1)
    J_c, B_c, _ = load_identified(identified_path("indy7", "mujoco-geared"))
    assert_allclose(J_c, J, rtol=1e-9)
    assert_allclose(B_c, B, rtol=1e-9, atol=1e-12)
