"""The MuJoCo plant: its dynamics against pinocchio and our arm FMU, the scenario keys'
meaning on it, bad input, and runs on it (in-process equal to distributed).

Dynamics tolerance, as for the arm FMU (tests/test_fmu_plant_dynamics.py): MuJoCo and
pinocchio both compute in double precision through ~n chained 3x3 products from the
same URDF numbers (MuJoCo diagonalises each inertia tensor first, a rotation exact to
round-off), so they agree at ~1e-15 relative; we assert 1e-9 relative to each
quantity's largest entry (headroom for summation order and, for the forward dynamics,
the mass matrix's conditioning, < 1e4).

One 2 ms step against our arm FMU, both RK4 with the same sub-steps: the two integrate
the same ODE with the same method, so they differ only by the right-hand sides' round-off
difference ``delta f <= 1e-9 |f|`` (the bound above), carried through the step: the
velocities by ``<= dt |delta qdd|`` and the positions by ``<= dt^2 / 2 |delta qdd|`` (plus
RK4's own stage combination, a factor of order 1). With ``|qdd| <= 1e3 rad/s^2`` at the
states drawn, ``dt = 2e-3`` s: ``|delta qd| <= 2e-3 * 1e-9 * 1e3 = 2e-9`` rad/s; we assert
``atol = 1e-8`` rad/s and rad (a factor 5 for the stages) and nothing relative.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from smcspo.common.errors import PlantError, ScenarioError
from smcspo.plant.mujoco_plant import MuJoCoOptions, MuJoCoPlant
from smcspo.plant.robots import get_robot

ROBOTS = ("kuka_iiwa", "indy7", "pybullet_data:franka_panda/panda.urdf", "pybullet_data:xarm/xarm6_robot.urdf")
GRAVITY = np.array([0.0, 0.0, -9.81])
RTOL = 1e-9
N_STATES = 20
DT = 0.002


def _pin_model(pin, info):
    """Pinocchio's model of the arm both plants simulate (as tests/test_fmu_plant_dynamics.py builds it)."""
    model = pin.buildModelFromUrdf(str(info.urdf_path))
    if info.chain().locked_joints:  # Panda: fingers held at 0
        model = pin.buildReducedModel(model, [model.getJointId(j) for j in info.chain().locked_joints],
                                      pin.neutral(model))
    if info.chain().repaired_inertias:  # xArm6: the repaired tensors every plant uses
        model = pin.buildModelFromUrdf(str(info.pybullet_urdf()))
    model.gravity.linear = GRAVITY
    return model


@pytest.fixture(scope="module", params=ROBOTS)
def arm(request):
    pin = pytest.importorskip("pinocchio")
    info = get_robot(request.param)
    model = _pin_model(pin, info)
    return info, pin, model, model.createData()


def _states(info, seed):
    rng = np.random.default_rng(seed)
    lo, hi = np.maximum(info.lower, -np.pi), np.minimum(info.upper, np.pi)
    for _ in range(N_STATES):
        yield rng.uniform(lo, hi), rng.uniform(-2, 2, info.n_joints), rng.uniform(-5, 5, info.n_joints)


def _close(actual, desired):
    assert_allclose(actual, desired, rtol=0, atol=RTOL * max(1.0, np.abs(desired).max()))


def _sym(M):
    return np.triu(M) + np.triu(M, 1).T


def test_joints_and_limits_are_the_urdf_s(arm):
    info, pin, model, data = arm
    with MuJoCoPlant(info) as p:
        assert p.joint_names == info.joint_names == tuple(model.names[1:])
        assert_array_equal(p.effort_limits, info.effort_limit)


def test_mass_matrix_and_bias_forces_match_pinocchio(arm):
    info, pin, model, data = arm
    with MuJoCoPlant(info) as p:
        for q, qd, _ in _states(info, 1):
            _close(p.mass_matrix(q), _sym(pin.crba(model, data, q)))
            _close(p.gravity_torque(q), pin.computeGeneralizedGravity(model, data, q))
            _close(p.bias_torque(q, qd), pin.nonLinearEffects(model, data, q, qd))


def test_forward_dynamics_with_friction_and_armature_matches_pinocchio(arm):
    """qdd = (M + diag(a))^-1 (tau - nle - b qd - c tanh(qd / v_s)) with MuJoCo's armature and damping."""
    info, pin, model, data = arm
    n = info.n_joints
    rng = np.random.default_rng(4)
    visc, coul, armat, vs = rng.uniform(0, 1, n), rng.uniform(0, 2, n), rng.uniform(0.05, 0.5, n), 0.05
    opts = MuJoCoOptions(viscous=visc.tolist(), coulomb=coul.tolist(), armature=armat.tolist(), n_substeps=64)
    with MuJoCoPlant(info, options=opts) as p, MuJoCoPlant(info) as bare:
        for q, qd, tau in _states(info, 3):
            M = _sym(pin.crba(model, data, q)) + np.diag(armat)
            rhs = tau - pin.nonLinearEffects(model, data, q, qd) - visc * qd - coul * np.tanh(qd / vs)
            _close(p.forward_dynamics(q, qd, tau), np.linalg.solve(M, rhs))
            _close(bare.forward_dynamics(q, qd, tau), pin.aba(model, data, q, qd, tau))


@pytest.mark.parametrize("robot", ["kuka_iiwa", "indy7"])
def test_one_step_equals_the_arm_fmu_with_the_same_rk4(robot):
    """From random states with armature and viscous friction: one 2 ms RK4 step (2 sub-steps) of
    MuJoCo and of our arm FMU agree to the bound derived in the module docstring."""
    from smcspo.fmu.arm_plant import arm_fmu_plant

    info = get_robot(robot)
    extra = dict(armature=info.armature.tolist(), viscous=info.viscous.tolist())
    with MuJoCoPlant(robot, options=MuJoCoOptions(integrator="RK4", n_substeps=2, **extra)) as mj, \
            arm_fmu_plant(robot, n_substeps=2, **extra) as fmu:
        for q, qd, tau in _states(info, 11):
            tau = np.clip(tau * 10, -info.effort_limit, info.effort_limit)
            assert np.abs(mj.forward_dynamics(q, qd, tau)).max() < 1e3  # the bound's premise
            mj.reset(q, qd)
            fmu.reset(q, qd)
            a, b = mj.step(tau), fmu.step(tau)
            assert_allclose(a.qd, b.qd, rtol=0, atol=1e-8)
            assert_allclose(a.q, b.q, rtol=0, atol=1e-8)
            assert_array_equal(a.tau_applied, b.tau_applied)
            assert np.abs(a.q - q).max() > 1e-6  # the step moved the arm


def test_rk4_substeps_converge_at_fourth_order():
    """Halving MuJoCo's RK4 sub-step divides the error by ~16 (10..22 accepted), over 0.2 s of free
    fall at dt = 10 ms against 64 sub-steps: the integrator option acts as documented."""
    info = get_robot("kuka_iiwa")
    finals = {}
    for ns in (1, 2, 64):
        with MuJoCoPlant("kuka_iiwa", dt=0.01, options=MuJoCoOptions(n_substeps=ns)) as p:
            p.reset(info.q_initial)
            for _ in range(20):
                s = p.step(np.zeros(7))
            finals[ns] = s.q
    e1, e2 = (np.abs(finals[k] - finals[64]).max() for k in (1, 2))
    assert 10.0 < e1 / e2 < 22.0, (e1, e2)


def test_torque_is_clipped_and_steps_are_deterministic():
    info = get_robot("indy7")
    tau = 2.0 * info.effort_limit * np.array([1, -1, 1, -1, 1, -1])
    runs = []
    for _ in range(2):
        with MuJoCoPlant("indy7") as p:
            s0 = p.reset(info.q_initial)
            assert s0.t == 0.0 and not s0.tau_applied.any()
            samples = [p.step(tau * 0.01 * (k % 5)) for k in range(50)]
            runs.append(np.array([np.r_[s.q, s.qd] for s in samples]))
            s = p.step(tau)
            assert_array_equal(s.tau_applied, np.clip(tau, -info.effort_limit, info.effort_limit))
            assert s.t == pytest.approx(51 * DT, abs=1e-15)
    assert_array_equal(runs[0], runs[1])


def test_payload_acts_from_its_attach_time_as_a_point_mass():
    """Before t_attach the arm is the bare one; from the first step with t_k >= t_attach its gravity
    torque is the bare one plus the point mass's J^T m g at the offset (pinocchio's frame Jacobian)."""
    pin = pytest.importorskip("pinocchio")
    info = get_robot("kuka_iiwa")
    off = np.array([0.0, 0.05, 0.1])
    opts = MuJoCoOptions(payload_mass=2.0, payload_offset=off.tolist(), payload_t_attach=0.01)
    model = _pin_model(pin, info)
    data = model.createData()
    q = np.array(info.q_initial)
    with MuJoCoPlant("kuka_iiwa", options=opts) as p, MuJoCoPlant("kuka_iiwa") as bare:
        p.reset(q)
        bare.reset(q)
        for k in range(5):  # t_k = 0 .. 0.008 < 0.01: the same bits as the bare arm
            assert_array_equal(p.step(np.zeros(7)).q, bare.step(np.zeros(7)).q)
        _close(p.gravity_torque(q), bare.gravity_torque(q))
        p.step(np.zeros(7))  # t_k = 0.01: attached
        pin.computeJointJacobians(model, data, q)
        pin.framesForwardKinematics(model, data, q)
        jid = model.getJointId(info.joint_names[-1])
        placement = data.oMi[jid]
        J = pin.getJointJacobian(model, data, jid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        r = placement.rotation @ off            # offset from the joint origin, world axes
        Jp = J[:3] + np.cross(J[3:].T, r).T     # the point's velocity: v + omega x r
        expected = bare.gravity_torque(q) + Jp.T @ (2.0 * -GRAVITY)
        _close(p.gravity_torque(q), expected)


def test_enforce_limits_stops_a_joint_at_its_limit():
    info = get_robot("indy7")
    q0 = np.array(info.q_initial)
    q0[0] = info.upper[0] - 1e-3
    with MuJoCoPlant("indy7", options=MuJoCoOptions(enforce_limits=True)) as p:
        p.reset(q0)
        tau = np.zeros(6)
        tau[0] = info.effort_limit[0]
        for _ in range(100):
            s = p.step(tau)
        assert s.q[0] == info.upper[0] and s.qd[0] == 0.0
        assert np.all(np.abs(s.qd) <= info.velocity_limit)
    with MuJoCoPlant("indy7") as p:       # off by default: no limit constraint acts, as on the arm FMU
        p.reset(q0)
        for _ in range(100):
            s = p.step(tau)
        assert s.q[0] > info.upper[0] + 0.1


@pytest.mark.parametrize("kwargs, match", [
    (dict(options=MuJoCoOptions(integrator="rk4")), "integrator must be one of RK4"),
    (dict(options=MuJoCoOptions(n_substeps=0)), "n_substeps must be an integer >= 1"),
    (dict(options=MuJoCoOptions(viscous=[0.1, 0.2])), "options.viscous must be >= 0"),
    (dict(options=MuJoCoOptions(payload_offset=(0, 1))), "payload_offset"),
    (dict(options=MuJoCoOptions(coulomb=50.0, coulomb_velocity_scale=1e-4)), "unstable under the explicit"),
    (dict(dt=-1.0), "dt must be a positive"),
])
def test_bad_options_are_refused_naming_them(kwargs, match):
    with pytest.raises(PlantError, match=match):
        MuJoCoPlant("kuka_iiwa", **kwargs)


def test_bad_input_names_the_joint_or_the_call():
    with MuJoCoPlant("indy7") as p:
        with pytest.raises(PlantError, match="before step"):
            p.step(np.zeros(6))
        with pytest.raises(PlantError, match="outside the position limits of joints \\['joint0'\\]"):
            p.reset([10.0, 0, 0, 0, 0, 0])
        p.reset(np.zeros(6))
        with pytest.raises(PlantError, match="torque has shape"):
            p.step(np.zeros(7))
        with pytest.raises(PlantError, match="not finite"):
            p.step([np.nan, 0, 0, 0, 0, 0])
    with pytest.raises(PlantError, match="closed"):
        p.reset(np.zeros(6))


def test_a_diverging_simulation_stops_with_an_error_instead_of_mujoco_s_silent_reset(tmp_path, monkeypatch):
    """MuJoCo resets its data (to q = 0, t = 0) when the state blows up, and only warns; the plant
    raises instead of returning that state as the next sample, with MuJoCo's warning in its message
    (and MuJoCo writes no MUJOCO_LOG.TXT into the working directory)."""
    monkeypatch.chdir(tmp_path)
    info = get_robot("kuka_iiwa")
    with MuJoCoPlant("kuka_iiwa") as p:
        p.reset(info.q_initial)
        with pytest.raises(PlantError, match=r"diverged \(MuJoCo: Nan, Inf or huge value"):
            for _ in range(1000):
                s = p.step(info.effort_limit)   # 300 N m on a 1e-3 kg m^2 wrist: the speeds blow up
                assert np.any(s.q != 0.0)
        with pytest.raises(PlantError, match="before step"):
            p.step(np.zeros(7))
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()


# --------------------------------------------------------------------------- scenarios and runs
def test_scenario_keys_reach_the_plant():
    from smcspo.orchestrator.runtime.scenario import load_scenario

    scn = load_scenario("default", ['plant.kind="mujoco"', 'plant.mujoco.integrator="implicitfast"',
                                    "plant.mujoco.n_substeps=3", "plant.coulomb=0.5", "plant.payload_mass=1.0",
                                    "plant.payload_t_attach=2.0", "plant.enforce_limits=true"])
    info = get_robot("kuka_iiwa")
    assert scn.mujoco_options["armature"] == info.armature.tolist()   # [plant] armature = "robot"
    assert scn.mujoco_options["viscous"] == info.viscous.tolist()
    with scn.build_physics_plant() as p:
        assert isinstance(p, MuJoCoPlant)
        assert (p.options.integrator, p.n_substeps, p.options.payload_mass) == ("implicitfast", 3, 1.0)
        assert_array_equal(p.coulomb, np.full(7, 0.5))
        assert p.options.enforce_limits and p._model.opt.timestep == pytest.approx(DT / 3)
    other = load_scenario("default", ['plant.kind="mujoco"', "plant.mujoco.n_substeps=2"])
    assert other.sha256() != load_scenario("default", ['plant.kind="mujoco"']).sha256()
    # the other plants' scenario hash does not see [plant.mujoco]
    assert load_scenario("default", ["plant.mujoco.n_substeps=2"]).sha256() == load_scenario("default").sha256()


@pytest.mark.parametrize("override, match", [
    ('plant.mujoco.integrator="RK5"', "plant.mujoco.integrator: must be one of"),
    ("plant.mujoco.n_substeps=0", "plant.mujoco.n_substeps: must be an integer >= 1"),
    ("plant.mujoco.timestep=0.001", "unknown key 'plant.mujoco.timestep'"),
])
def test_bad_mujoco_keys_are_refused_before_anything_starts(override, match):
    from smcspo.orchestrator.runtime.scenario import load_scenario

    with pytest.raises(ScenarioError, match=match):
        load_scenario("default", ['plant.kind="mujoco"', override])


def test_cli_bad_mujoco_key_exits_2_naming_it():
    p = subprocess.run([sys.executable, "-P", "-m", "smcspo", "run", "--plant", "mujoco", "--no-record",
                        "--set", 'plant.mujoco.integrator="rk4"'], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2, p.stderr
    assert "plant.mujoco.integrator" in p.stderr and "Traceback" not in p.stderr


def test_faults_and_imperfections_wrap_the_mujoco_plant(tmp_path):
    """[[faults]] and [imperfections] act on the MuJoCo plant through the same wrappers: the run is the
    clean one up to the fault's first step and differs from it after."""
    from pathlib import Path

    import smcspo.orchestrator.runtime.scenario as scenario_mod
    from smcspo.orchestrator.runtime.runs import run_in_process_scenario
    from smcspo.orchestrator.runtime.scenario import load_scenario

    text = (Path(scenario_mod.__file__).parent.parent / "scenarios" / "default.toml").read_text()
    path = tmp_path / "faulty.toml"
    path.write_text(text + '\n[[faults]]\nsignal = "tau"\njoint = 2\nkind = "bias"\nvalue = 5.0\nt_start = 0.1\n'
                    '\n[imperfections]\ntorque_rate_limit = 1e6\n')
    over = ['plant.kind="mujoco"', "time.duration=0.3"]
    clean = run_in_process_scenario(load_scenario("default", over), "mj-clean")
    scn = load_scenario(str(path), over)
    plant = scn.build_plant()
    try:
        assert type(plant).__name__ == "FaultyPlant"
    finally:
        plant.close()
    faulty = run_in_process_scenario(scn, "mj-faulty")
    assert clean.ok and faulty.ok
    k = round(0.1 / DT)
    assert_array_equal(clean.q[:k + 1], faulty.q[:k + 1])
    assert np.abs(clean.q[k + 2:] - faulty.q[k + 2:]).max() > 1e-6


def test_the_arm_s_keys_mean_the_same_on_mujoco_and_on_the_arm_fmu():
    """Closed loop, the geared arm picking up a payload mid-run with enforced limits: with the FMU's
    RK4 and sub-steps (2) the MuJoCo run is the FMU's to round-off (measured 6e-14 deg; asserted
    1e-9 deg). Coulomb friction is the one term integrated differently (inside the FMU's RK4 stages,
    explicit per sub-step on MuJoCo): a first-order difference in the sub-step h, so the runs agree
    to 1e-3 deg and doubling the sub-steps halves the gap (measured 2.0; 1.6..2.4 accepted)."""
    from smcspo.orchestrator.runtime.runs import run_in_process_scenario
    from smcspo.orchestrator.runtime.scenario import load_scenario

    def gap(over, ns):
        res = {kind: run_in_process_scenario(load_scenario("default", over + [f'plant.kind="{kind}"'] + (
            [f"plant.mujoco.n_substeps={ns}"] if kind == "mujoco" else [])), f"same-{kind}")
            for kind in ("mujoco", "fmu")}
        assert all(r.ok for r in res.values())
        return np.rad2deg(np.abs(res["mujoco"].q - res["fmu"].q)).max()

    payload = ["time.duration=1.6", "plant.payload_mass=1.5", "plant.payload_t_attach=1.2",
               "plant.payload_offset=[0.0, 0.0, 0.1]", "plant.enforce_limits=true"]
    assert gap(payload, 2) < 1e-9
    coulomb = ["time.duration=1.0", "plant.coulomb=0.3"]
    g1, g2 = gap(coulomb, 1), gap(coulomb, 2)
    assert g1 < 1e-3 and 1.6 < g1 / g2 < 2.4, (g1, g2)
    # the payload is felt: the payload-free run parts from it by far more than the plants do
    free = run_in_process_scenario(load_scenario("default", payload[:1] + ['plant.kind="mujoco"']), "free")
    loaded = run_in_process_scenario(load_scenario("default", payload + ['plant.kind="mujoco"']), "loaded")
    assert np.rad2deg(np.abs(free.q - loaded.q)).max() > 1e-3


@pytest.mark.slow
@pytest.mark.parametrize("robot", ["kuka_iiwa", "indy7"])
def test_distributed_run_equals_in_process_bit_for_bit(robot):
    args = [sys.executable, "-P", "-m", "smcspo", "run", "default", "--plant", "mujoco", "--robot", robot,
            "--duration", "0.4", "--no-record", "--json"]
    out = {}
    for mode in ("distributed", "in-process"):
        p = subprocess.run(args + (["--in-process"] if mode == "in-process" else []), capture_output=True,
                           text=True, timeout=180)
        assert p.returncode == 0, p.stderr[-3000:]
        out[mode] = json.loads(p.stdout)
        assert out[mode]["mode"] == mode and out[mode]["steps"] == 200
    assert out["distributed"]["trajectory_sha256"] == out["in-process"]["trajectory_sha256"]
    assert out["distributed"]["joints"] == out["in-process"]["joints"]


def test_a_mujoco_recording_replays_open_loop_bit_for_bit(tmp_path, capsys):
    """`smcspo replay FILE --plant mujoco --check` rebuilds the recorded MuJoCo plant (with the
    recorded scenario's options) and reproduces the recorded trajectory exactly."""
    from smcspo.orchestrator.commands.cli import main

    rrd = tmp_path / "m.rrd"
    assert main(["run", "--in-process", "--plant", "mujoco", "--duration", "0.2", "--record", str(rrd),
                 "--set", "plant.coulomb=0.2", "--set", "plant.mujoco.n_substeps=2"]) == 0
    capsys.readouterr()
    assert main(["replay", str(rrd), "--plant", "mujoco", "--check", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["plant"] == "mujoco" and res["steps"] == 99 and res["max_abs_q_deg"] == 0.0
