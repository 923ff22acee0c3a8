"""Imperfections of a real arm (plant.imperfections, PyBullet friction) and timed faults
(orchestrator.runtime.faults), each on a 1-DOF case with an analytic expectation; the
scenario keys and their validation; PyBullet and our arm FMU agree with them on."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from smcspo.common.errors import ScenarioError
from smcspo.orchestrator.runtime.faults import FaultyPlant, fault_summary, parse_faults
from smcspo.orchestrator.runtime.fakes import FakePlant
from smcspo.plant.imperfections import Imperfections, ImperfectPlant

from plant_helpers import drive

DT = 0.002


def _fake(**kw):
    return FakePlant(1, DT, J=1.0, B=0.0, effort_limit=1e6, **kw)


def _drive(plant, taus, q0=0.0, qd0=0.0):
    """Samples (q, qd, tau_applied) of ``plant`` under ``taus`` from (q0, qd0): arrays (K+1, n)."""
    return drive(plant, q0, taus, qd0)


# --------------------------------------------------------------------------- imperfections


def test_q_noise_is_gaussian_with_the_given_std_seeded_and_leaves_the_physics_alone():
    taus = np.sin(np.arange(4000) * 0.01)
    q_true, qd_true, _ = _drive(_fake(), taus)
    std = 0.003
    plant = ImperfectPlant(_fake(), Imperfections(q_noise_std=(std,), seed=5))
    q, qd, _ = _drive(plant, taus)
    noise = (q - q_true)[:, 0]
    assert abs(noise.std() - std) < 0.05 * std          # 4001 draws: the sample std is within ~1.1 % (1 sigma)
    assert abs(noise.mean()) < 4 * std / math.sqrt(noise.size)
    assert_array_equal(qd, qd_true)                       # velocity untouched, physics not fed back
    # the noise is the seeded generator's: reset replays it, another seed differs
    assert_array_equal(_drive(plant, taus)[0], q)
    assert_allclose(noise, std * np.random.default_rng(5).standard_normal(noise.size), rtol=0, atol=1e-12)
    other = _drive(ImperfectPlant(_fake(), Imperfections(q_noise_std=(std,), seed=6)), taus)[0]
    assert np.abs(other - q).max() > std


def test_encoder_quantization_rounds_to_the_resolution():
    counts = 4096.0
    res = 2 * math.pi / counts
    taus = np.full(500, 3.0)                      # q = 3 t^2 / 2: sweeps many counts
    q_true = _drive(_fake(), taus)[0]
    q = _drive(ImperfectPlant(_fake(), Imperfections(encoder_counts_per_rev=(counts,))), taus)[0]
    assert_allclose(q, res * np.round(q_true / res), rtol=0, atol=1e-15)
    assert np.abs(q - q_true).max() <= res / 2 + 1e-15
    assert np.unique(np.round(q / res)).size > 50


def test_torque_rate_limit_ramps_a_step_command_at_the_rate():
    rate = 100.0                                   # N m/s: 0.2 N m per 2 ms step
    inner = _fake()
    plant = ImperfectPlant(inner, Imperfections(torque_rate_limit=(rate,)))
    _, _, applied = _drive(plant, np.full(100, 10.0))
    expect = np.minimum(10.0, rate * DT * np.arange(1, 101))
    assert_allclose(applied[1:, 0], expect, rtol=0, atol=1e-12)
    assert_allclose(np.array(inner.taus)[:, 0], expect, rtol=0, atol=1e-12)
    # and down again: -10 from +10 takes 100 steps
    s = plant.step(np.array([-10.0]))
    assert_allclose(s.tau_applied, [10.0 - rate * DT], rtol=0, atol=1e-12)


def test_imperfections_off_is_the_bare_plant():
    taus = np.linspace(-1, 1, 50)
    assert_array_equal(_drive(ImperfectPlant(_fake(), Imperfections()), taus)[0], _drive(_fake(), taus)[0])
    assert not Imperfections(q_noise_std=(0.0,), torque_rate_limit=(math.inf,)).active


# --------------------------------------------------------------------------- faults


def _faults(*entries, n=1):
    return parse_faults([dict(e) for e in entries], n, "test")


def _window(lo=0.02, hi=0.04):
    k = np.arange(0, 101)
    return (k >= round(lo / DT)) & (k < round(hi / DT))


SENSOR = {"signal": "q", "joint": 1, "t_start": 0.02, "t_end": 0.04}


@pytest.mark.parametrize("kind,value,expect", [
    ("bias", 0.25, lambda q, on: q + 0.25 * on),
    ("scale", -2.0, lambda q, on: np.where(on, -2.0 * q, q)),
    ("override", 1.5, lambda q, on: np.where(on, 1.5, q)),
    ("stuck", 0.0, lambda q, on: np.where(on, q[np.argmax(on)], q)),
])
def test_sensor_fault_kinds_change_only_what_the_controller_receives_in_the_window(kind, value, expect):
    taus = np.full(100, 2.0)
    q_true, qd_true, _ = _drive(_fake(), taus)
    inner = _fake()
    q, qd, applied = _drive(FaultyPlant(inner, _faults({**SENSOR, "kind": kind, "value": value})), taus)
    on = _window()[:, None]
    assert_allclose(q, expect(q_true, on), rtol=0, atol=1e-15)
    assert_array_equal(qd, qd_true)
    assert_array_equal(inner.q, q_true[-1])           # the plant's own state is untouched


def test_sensor_noise_fault_is_seeded_gaussian_in_the_window_only():
    taus = np.zeros(100)
    q_true = _drive(_fake(), taus, q0=0.1)[0]
    f = _faults({**SENSOR, "kind": "noise", "value": 0.01, "seed": 9})
    q = _drive(FaultyPlant(_fake(), f), taus, q0=0.1)[0]
    on = _window()
    assert_array_equal(q[~on], q_true[~on])
    assert_allclose(q[on, 0] - q_true[on, 0], 0.01 * np.random.default_rng(9).standard_normal(on.sum()),
                    rtol=0, atol=1e-15)


def test_dropout_holds_the_last_delivered_value():
    taus = np.full(100, 2.0)
    q_true = _drive(_fake(), taus)[0][:, 0]
    on = _window()
    # probability 1: every sample in the window is lost, the one before it is held
    q = _drive(FaultyPlant(_fake(), _faults({**SENSOR, "kind": "dropout", "value": 1.0})), taus)[0][:, 0]
    assert_array_equal(q[on], np.full(on.sum(), q_true[np.argmax(on) - 1]))
    assert_array_equal(q[~on], q_true[~on])
    # probability 0.5: each sample is either the true one or a repeat of the previous delivered one
    q = _drive(FaultyPlant(_fake(), _faults({**SENSOR, "kind": "dropout", "value": 0.5, "seed": 3})), taus)[0][:, 0]
    rng = np.random.default_rng(3)
    lost = rng.random(on.sum()) < 0.5
    idx = np.flatnonzero(on)
    for i, k in enumerate(idx):
        assert q[k] == (q[k - 1] if lost[i] else q_true[k])
    assert 0 < lost.sum() < lost.size


@pytest.mark.parametrize("kind,value", [("bias", 1.0), ("scale", 0.5), ("override", -3.0), ("stuck", 0.0),
                                        ("noise", 0.5), ("dropout", 1.0)])
def test_actuator_faults_change_the_torque_the_plant_applies_over_the_window(kind, value):
    cmd = 2.0 + np.sin(np.arange(100) * 0.1)          # command of step k, applied over [t_k, t_k+1]
    inner = _fake()
    f = _faults({"signal": "tau", "joint": "all", "kind": kind, "value": value, "t_start": 0.02, "t_end": 0.04,
                 "seed": 4})
    _, _, applied = _drive(FaultyPlant(inner, f), cmd)
    on = _window()[:100]
    k0 = np.argmax(on)
    expect = {"bias": cmd + on * 1.0, "scale": np.where(on, 0.5 * cmd, cmd), "override": np.where(on, -3.0, cmd),
              "stuck": np.where(on, cmd[k0], cmd), "dropout": np.where(on, cmd[k0 - 1], cmd)}.get(kind)
    if kind == "noise":
        expect = cmd.copy()
        expect[on] += 0.5 * np.random.default_rng(4).standard_normal(on.sum())
    assert_allclose(applied[1:, 0], expect, rtol=0, atol=1e-15)
    assert_allclose(np.array(inner.taus)[:, 0], expect, rtol=0, atol=1e-15)


def test_fault_on_one_joint_leaves_the_others_and_faults_compose_in_order():
    taus = np.ones((50, 3))
    ref = _drive(FakePlant(3, DT, J=1.0, B=0.0), taus)[0]
    f = parse_faults([{"signal": "q", "joint": 2, "kind": "scale", "value": 2.0, "t_start": 0.0},
                      {"signal": "q", "joint": 2, "kind": "bias", "value": 1.0, "t_start": 0.0}], 3, "t")
    q = _drive(FaultyPlant(FakePlant(3, DT, J=1.0, B=0.0), f), taus)[0]
    assert_array_equal(q[:, [0, 2]], ref[:, [0, 2]])
    assert_allclose(q[:, 1], 2.0 * ref[:, 1] + 1.0, rtol=0, atol=1e-15)


def test_fault_summary_lists_the_active_steps():
    f = _faults({**SENSOR, "kind": "bias", "value": 1.0}, {"signal": "tau", "joint": 1, "kind": "override",
                                                             "value": 0.0, "t_start": 5.0})
    s = fault_summary(f, DT, 1000)
    assert (s[0]["first_step"], s[0]["last_step"], s[0]["steps"]) == (10, 19, 10)
    assert s[1]["steps"] == 0 and s[1]["first_step"] is None     # starts after the run's 2 s


@pytest.mark.parametrize("entry,message", [
    ({"signal": "x", "joint": 1, "kind": "bias", "value": 1, "t_start": 0}, "faults[0].signal"),
    ({"signal": "q", "joint": 3, "kind": "bias", "value": 1, "t_start": 0}, "faults[0].joint"),
    ({"signal": "q", "joint": 1, "kind": "biass", "value": 1, "t_start": 0}, "did you mean 'bias'"),
    ({"signal": "q", "joint": 1, "kind": "bias", "t_start": 0}, "faults[0].value: is required"),
    ({"signal": "q", "joint": 1, "kind": "dropout", "value": 2, "t_start": 0}, "dropout probability"),
    ({"signal": "q", "joint": 1, "kind": "bias", "value": 1, "t_start": 1, "t_end": 0.5}, "faults[0].t_end"),
    ({"signal": "q", "joint": 1, "kind": "bias", "value": 1, "t_start": 0, "when": 1}, "unknown key 'when'"),
])
def test_bad_faults_are_refused_naming_the_key(entry, message):
    with pytest.raises(ScenarioError, match=message.replace("[", r"\[").replace("]", r"\]")):
        parse_faults([entry], 2, "s.toml")


# --------------------------------------------------------------------------- scenario and CLI

FAKE_SCENARIO = """
[scenario]
name = "fault-check"
[robot]
name = "fake2"
[plant]
kind = "fake"
[time]
duration = 0.2
[controller]
J = 1.0
[imperfections]
q_noise_std = [0.001, 0.0]
torque_rate_limit = 2000.0
seed = 3
[[faults]]
signal = "q"
joint = 2
kind = "bias"
value = 0.05
t_start = 0.05
t_end = 0.1
[[faults]]
signal = "tau"
joint = "all"
kind = "dropout"
value = 0.5
t_start = 0.12
[recording]
enabled = false
"""


def _smcspo(args, timeout=120):
    p = subprocess.Popen([sys.executable, "-m", "smcspo.orchestrator.commands.cli", *args], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    try:
        out, err = p.communicate(timeout=timeout)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    return p.returncode, out, err


def test_faults_and_imperfections_are_bit_identical_in_process_and_distributed_and_recorded(tmp_path):
    from smcspo.orchestrator.recording.reader import read_recording

    path = tmp_path / "s.toml"
    path.write_text(FAKE_SCENARIO)
    rec = tmp_path / "r.rrd"
    code, out, err = _smcspo(["run", str(path), "--json", "--in-process", "--record", str(rec)])
    assert code == 0, err[-2000:]
    inproc = json.loads(out)
    code, out, err = _smcspo(["run", str(path), "--json"])
    assert code == 0, err[-2000:]
    dist = json.loads(out)
    assert dist["mode"] == "distributed"
    assert dist["trajectory_sha256"] == inproc["trajectory_sha256"]
    assert [f["name"] for f in dist["faults"]] == ["q_bias_j2", "tau_dropout_jall"]
    assert (dist["faults"][0]["first_step"], dist["faults"][0]["last_step"]) == (25, 49)
    assert dist["imperfections"]["seed"] == 3
    # the seed reaches the plant wherever it runs: another seed, another run
    code, out, err = _smcspo(["run", str(path), "--json", "--in-process", "--set", "imperfections.seed=4"])
    assert json.loads(out)["trajectory_sha256"] != inproc["trajectory_sha256"]
    # recorded: the measured q carries the bias in its window; each fault is its own entity
    r = read_recording(rec)
    steps, active = r.faults["0_q_bias_j2"]
    assert_array_equal(steps[active == 1], [25, 49])
    assert r.metadata["faults"][0]["kind"] == "bias"
    d2 = np.diff(r.signals["q"][:, 1], 2)          # q[k+1] - 2 q[k] + q[k-1] at k = 1 ..
    assert_allclose([d2[23], d2[48]], [0.05, -0.05], rtol=0, atol=0.005)   # the bias steps on at 25, off at 50
    assert np.abs(np.delete(d2, [23, 24, 48, 49])[:100]).max() < 0.005


def test_a_bad_fault_is_a_clear_error_with_exit_code_2(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(FAKE_SCENARIO.replace('kind = "bias"', 'kind = "offset"'))
    code, out, err = _smcspo(["run", str(path), "--in-process"])
    assert code == 2
    assert "faults[0].kind" in err and "Traceback" not in err


def test_imperfection_keys_are_validated():
    from smcspo.orchestrator.runtime.scenario import load_scenario

    with pytest.raises(ScenarioError, match="imperfections.q_noise_std"):
        load_scenario("fake", ["imperfections.q_noise_std=-1.0"])
    with pytest.raises(ScenarioError, match="imperfections.seed"):
        load_scenario("fake", ["imperfections.q_noise_std=0.1", "imperfections.seed=-2"])
    with pytest.raises(ScenarioError, match="did you mean 'imperfections.torque_rate_limit'"):
        load_scenario("fake", ["imperfections.torque_rate_limt=1.0"])
    scn = load_scenario("fake", ["imperfections.q_noise_std=0.1"])
    assert scn.imperfections.q_noise_std == (0.1,) * 7
    assert scn.sha256() != load_scenario("fake").sha256()


# --------------------------------------------------------------------------- friction, both plants


def test_pybullet_friction_is_the_fmu_model_applied_at_the_step_start():
    """First step from rest but for joint 7's velocity, no gravity, no torque: PyBullet's
    velocity change is dt (M + A)^-1 (-h(q, qd) - viscous qd - coulomb tanh(qd / v_s))."""
    from smcspo.plant.pybullet_plant import PyBulletOptions, PyBulletPlant
    from smcspo.plant.robots import get_robot

    A = np.array([1.0, 1.0, 0.5, 0.5, 0.2, 0.2, 0.2])
    visc, coul, vs = 0.3, 1.5, 0.05
    q0 = np.array(get_robot("kuka_iiwa").q_initial)
    qd0 = np.zeros(7)
    qd0[6] = 0.04
    opts = PyBulletOptions(armature=A, viscous=visc, coulomb=coul, coulomb_velocity_scale=vs)
    with PyBulletPlant("kuka_iiwa", dt=DT, gravity=0.0, options=opts) as p:
        p.reset(q0, qd0)
        s = p.step(np.zeros(7))
        M = p.mass_matrix(q0) + np.diag(A)
        h = p.inverse_dynamics(q0, qd0, np.zeros(7))
    f = visc * qd0 + coul * np.tanh(qd0 / vs)
    assert_allclose(s.qd, qd0 + DT * np.linalg.solve(M, -h - f), rtol=0, atol=1e-12)
    assert s.qd[6] < qd0[6] - 0.5 * DT * coul * np.tanh(qd0[6] / vs) / (A[6] + 0.01)


def test_pybullet_refuses_friction_its_explicit_step_cannot_integrate():
    from smcspo.common.errors import PlantError
    from smcspo.plant.pybullet_plant import PyBulletOptions, PyBulletPlant

    with pytest.raises(PlantError, match="unstable under the explicit friction step"):
        PyBulletPlant("kuka_iiwa", dt=DT, options=PyBulletOptions(coulomb=5.0))


def test_pybullet_and_fmu_agree_with_friction_armature_payload_and_imperfections():
    """The tolerance of tests/test_fmu_plant_pybullet.py (1.5 x Richardson's estimate of
    PyBullet's first-order error), now with friction, armature and a payload picked up at
    0.4 s on both plants, and both seen through the same ImperfectPlant (rate limit, noise):
    the same noise draws on both, so the measured difference is the physics' difference."""
    from smcspo.fmu.arm_build import build_arm_fmu
    from smcspo.fmu.arm_plant import arm_fmu_plant
    from smcspo.plant.pybullet_plant import PyBulletOptions, PyBulletPlant
    from smcspo.plant.robots import get_robot
    import ctypes

    robot, n_steps = "kuka_iiwa", 400
    A = np.array([1.0, 1.0, 0.5, 0.5, 0.2, 0.2, 0.2])
    visc = np.full(7, 0.5)
    coul = np.array([2.0, 2.0, 1.0, 1.0, 0.5, 0.5, 0.5])
    g = np.array([0.0, 0.0, -9.81])
    info = get_robot(robot)
    q0 = np.array(info.q_initial)
    lib = ctypes.CDLL(str(build_arm_fmu(robot).dynamics_lib))
    P = np.ctypeslib.ndpointer(np.float64, flags="C_CONTIGUOUS")
    lib.arm_forward_dynamics_flat.argtypes = [P, P, P, ctypes.c_double, P, P, P, P, P]
    lib.arm_rnea.argtypes = [P, P, P, P, P]
    grav = np.zeros(7)
    lib.arm_rnea(q0, np.zeros(7), np.zeros(7), g, grav)
    rng = np.random.default_rng(2)
    f, phi = rng.uniform(0.5, 2.0, 7), rng.uniform(0, 2 * np.pi, 7)
    t = np.arange(n_steps)[:, None] * DT
    taus = grav + 3.0 * (1 + np.arange(7) < 3) * np.sin(2 * np.pi * f * t + phi) + 1.0 * np.sin(3 * t + phi)
    rate = np.full(7, 400.0)                      # N m/s: binds on the start (tau_{-1} = 0)
    imp = Imperfections(q_noise_std=(1e-3,) * 7, torque_rate_limit=tuple(rate), seed=1)
    payload = dict(payload_mass=2.5, payload_offset=(0.0, 0.05, 0.1), payload_t_attach=0.4)
    lib.arm_forward_dynamics_payload_flat.argtypes = [P, P, P, ctypes.c_double, P, ctypes.c_double, P, P, P, P, P]
    off = np.array(payload["payload_offset"])

    def se(substeps):  # semi-implicit Euler on the FMU's own dynamics, rate limit and payload applied
        q, qd, prev, out = q0.copy(), np.zeros(7), np.zeros(7), [q0.copy()]
        qdd, h = np.zeros(7), DT / substeps
        for k, tau in enumerate(taus):
            prev = np.clip(tau, prev - rate * DT, prev + rate * DT)
            mp = payload["payload_mass"] if k >= round(payload["payload_t_attach"] / DT) else 0.0
            for _ in range(substeps):
                assert lib.arm_forward_dynamics_payload_flat(visc, coul, A, 0.05, g, mp, off, q, qd, prev, qdd) == 0
                qd = qd + h * qdd
                q = q + h * qd
            out.append(q.copy())
        return np.array(out)

    with ImperfectPlant(arm_fmu_plant(robot, dt=DT, viscous=visc, coulomb=coul, armature=A, **payload), imp) as fm:
        q_f = _run7(fm, q0, taus)
    opts = PyBulletOptions(armature=A, viscous=visc, coulomb=coul, **payload)
    with ImperfectPlant(PyBulletPlant(robot, dt=DT, options=opts), imp) as pb:
        q_p = _run7(pb, q0, taus)
    q_1, q_2 = se(1), se(2)
    noise = 1e-3 * np.random.default_rng(1).standard_normal((n_steps + 1, 7))
    assert np.abs(q_1 - q0).max() > 0.1                                  # the arm moves
    bare = ImperfectPlant(PyBulletPlant(robot, dt=DT, options=PyBulletOptions(armature=A, viscous=visc,
                                                                              coulomb=coul)), imp)
    with bare:
        assert np.abs(_run7(bare, q0, taus) - q_p).max() > 10 * np.abs(q_p - q_f).max()   # the payload matters
    assert np.abs(q_p - noise - q_1).max() < 1e-6                        # PyBullet is SE1 on the FMU's model
    tol = 1.5 * 2.0 * np.abs(q_1 - q_2).max()
    assert np.abs(q_p - q_f).max() < tol, (np.abs(q_p - q_f).max(), tol)


def _run7(plant, q0, taus):
    s = plant.reset(q0, np.zeros(q0.size))
    out = [s.q]
    for tau in taus:
        out.append(plant.step(tau).q)
    return np.array(out)


# --------------------------------------------------------------------------- payload


def test_payload_is_a_point_mass_on_the_flange_from_its_attach_time():
    """Before t_attach the arm is the bare one (bit for bit); from then on the gravity torque
    grows by m g dz_p/dq (z_p the payload point's height, by central differences) and the
    step integrates the loaded arm: qd' = qd + dt (M + A)^-1 (tau - h) with its M, h."""
    from smcspo.plant.pybullet_plant import PyBulletOptions, PyBulletPlant
    from smcspo.plant.robots import get_robot

    A = np.array([1.0, 1.0, 0.5, 0.5, 0.2, 0.2, 0.2])
    m, off, t_at = 2.0, (0.0, 0.05, 0.1), 0.01
    q0 = np.array(get_robot("kuka_iiwa").q_initial)
    with PyBulletPlant("kuka_iiwa", dt=DT, options=PyBulletOptions(armature=A)) as bare, \
            PyBulletPlant("kuka_iiwa", dt=DT, options=PyBulletOptions(
                armature=A, payload_mass=m, payload_offset=off, payload_t_attach=t_at)) as pl:
        g0 = bare.gravity_torque(q0)
        bare.reset(q0)
        pl.reset(q0)
        for _ in range(round(t_at / DT)):
            a, b = bare.step(g0), pl.step(g0)
            assert_array_equal(a.q, b.q)
        assert_array_equal(pl.gravity_torque(q0), g0)      # not attached yet
        b = pl.step(g0)                                      # step 5 starts at t = t_attach
        q, qd = b.q, b.qd
        M = pl.mass_matrix(q) + np.diag(A)
        h = pl.inverse_dynamics(q, qd, np.zeros(7))
        c = pl.step(g0)
        assert_allclose(c.qd, qd + DT * np.linalg.solve(M, g0 - h), rtol=0, atol=1e-12)
        g1 = pl.gravity_torque(q0)
        link = pl._call("getNumJoints", pl._body) - 1        # the payload link, last

        def z_payload(q):
            for i, qi in zip(pl._idx, q):
                pl._call("resetJointState", pl._body, i, targetValue=float(qi), targetVelocity=0.0)
            return pl._call("getLinkState", pl._body, link, computeForwardKinematics=1)[4][2]

        eps = 1e-3       # PyBullet reports link positions in single precision: a wide step
        dz = np.array([(z_payload(q0 + eps * e) - z_payload(q0 - eps * e)) / (2 * eps)
                       for e in np.eye(7)])  # O(eps^2) = 1e-6 relative
    assert_allclose(g1 - g0, m * 9.81 * dz, rtol=0, atol=2e-3)
    assert abs(g1[1] - g0[1]) > 5.0                          # joint 2 carries it


def test_payload_and_friction_are_scenario_keys_of_both_plants():
    from smcspo.orchestrator.runtime.scenario import load_scenario

    scn = load_scenario("paper-sim", ["plant.payload_mass=1.5", "plant.payload_t_attach=2.0",
                                      "plant.viscous=0.2", "plant.coulomb=0.5"])
    assert scn.pybullet_options["payload_mass"] == scn.fmu_options["payload_mass"] == 1.5
    assert scn.pybullet_options["viscous"] == scn.fmu_options["viscous"] == 0.2
    with pytest.raises(ScenarioError, match="payload_mass.*keep one"):
        load_scenario("paper-sim", ["plant.payload_mass=1.5", "plant.pybullet.payload_mass=1.0"])


# --------------------------------------------------------------------------- joint limits


@pytest.mark.parametrize("kind", ["pybullet", "fmu", "mujoco"])
def test_enforced_limits_cap_the_speed_and_stop_the_joint_at_its_position_limit(kind):
    """The wrist joint driven hard towards its upper limit, no gravity: its speed rises to the
    URDF limit and stays there exactly, then it stops exactly on the limit (qd = 0) and stays."""
    from smcspo.plant.robots import get_robot

    info = get_robot("kuka_iiwa")
    A = np.array([1.0, 1.0, 0.5, 0.5, 0.2, 0.2, 0.02])
    if kind == "pybullet":
        from smcspo.plant.pybullet_plant import PyBulletOptions, PyBulletPlant
        plant = PyBulletPlant("kuka_iiwa", dt=DT, gravity=0.0, options=PyBulletOptions(armature=A, enforce_limits=True))
    elif kind == "mujoco":
        from smcspo.plant.mujoco_plant import MuJoCoOptions, MuJoCoPlant
        plant = MuJoCoPlant("kuka_iiwa", dt=DT, gravity=0.0, options=MuJoCoOptions(armature=A, enforce_limits=True))
    else:
        from smcspo.fmu.arm_plant import arm_fmu_plant
        plant = arm_fmu_plant("kuka_iiwa", dt=DT, gravity=0.0, armature=A, enforce_limits=True)
    tau = np.zeros(7)
    tau[6] = 20.0                                     # N m: 1000 rad/s^2 on the wrist
    with plant:
        q, qd, _ = drive(plant, np.array(info.q_initial), np.tile(tau, (300, 1)))
    v, hi = info.velocity_limit[6], info.upper[6]
    assert np.abs(qd).max() <= v
    capped = np.flatnonzero(qd[:, 6] == v)
    stopped = np.flatnonzero(q[:, 6] == hi)
    assert capped.size > 10 and stopped.size > 10 and capped[-1] < stopped[0]
    assert np.all(q[stopped[0]:, 6] == hi) and np.all(qd[stopped[0]:, 6] == 0.0)
    assert_allclose(q[stopped[0] - 1, 6], hi - v * DT, atol=v * DT)   # it arrived at full speed


def test_limits_are_off_by_default_on_the_fmu():
    from smcspo.fmu.arm_plant import arm_fmu_plant
    from smcspo.plant.robots import get_robot

    info = get_robot("kuka_iiwa")
    tau = np.zeros(7)
    tau[6] = 20.0
    A = np.array([1.0, 1.0, 0.5, 0.5, 0.2, 0.2, 0.02])
    with arm_fmu_plant("kuka_iiwa", dt=DT, gravity=0.0, armature=A) as plant:
        q, qd, _ = drive(plant, np.array(info.q_initial), np.tile(tau, (300, 1)))
    assert qd[:, 6].max() > info.velocity_limit[6] and q[:, 6].max() > info.upper[6]

