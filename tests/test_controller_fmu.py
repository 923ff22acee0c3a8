"""The SMCSPO + ES controller FMU (fmu/smcspo_controller) against the Python controller.

Tiers: the model description and the binary (fmpy validate, libc/libm only);
numerical identity with :class:`controller.adaptive.AdaptiveController` on the
same input sequences (1-DOF and 7-DOF synthetic closed loops, every cost, ES
per joint / shared / off); the FMI step semantics (both master orders, step
size, time); bad parameters rejected at initialisation with the parameter
named; FMU state save/restore; a stock master (fmpy.simulate_fmu).

Tolerance of the numerical comparison: both implementations compute the same
algebra in IEEE double (the C code follows the modular Python classes
controller/smcspo.py, es.py, costs.py operation by operation, closed forms
included); they differ only in rounding, because the AdaptiveController's
fused kernel (controller/kernel.py) evaluates the step as BLAS
matrix-vector products that sum in another order. Rounding differences of a
few ulp per step are kept at that level by the stable observer and the ES
integrator (measured: <= 4e-13 of each signal's scale over 1500 steps). The
test asserts the issue's bound, 1e-9 relative, with an absolute floor of
1e-9 times the signal's largest magnitude over the run (signals such as
``cost_hp`` and ``s_hat`` cross zero, where a relative error is
meaningless); ``saturated`` must be equal.

The FMU is built once per session (cached under build/ by fmu.arm_build).
Some tests call fmpy directly on purpose: fmpy is the independent FMI
master importing our FMU, as another tool would.
"""

from __future__ import annotations

import math
import shutil
import subprocess

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from smcspo.controller.adaptive import AdaptiveController, ControllerConfig
from smcspo.common.errors import FmuError, ParameterError
from smcspo.fmu.controller_fmu import FmuController, build_controller_fmu, fmu_parameters
from smcspo.fmu.controller_model import MAX_JOINTS, read_vr_header, scalar_variables
from smcspo.plant.fmi import FmuInstance, read_fmu, validate_fmu

FIELDS = ("tau", "tau_cmd", "lambda_d", "lambda_hat", "cost", "cost_hp",
          "xhat1", "xhat2", "xhat3", "psi_hat", "s_hat")
RTOL = 1e-9


@pytest.fixture(scope="session")
def controller_fmu():
    return build_controller_fmu()


# --------------------------------------------------------------------------- the artifact

def test_fmpy_validate_finds_no_problem(controller_fmu):
    assert validate_fmu(controller_fmu) == []


def test_binary_needs_only_libc_and_libm(controller_fmu, tmp_path):
    readelf = shutil.which("readelf")
    if readelf is None:
        pytest.skip("readelf (binutils) not installed")
    import zipfile

    with zipfile.ZipFile(controller_fmu) as zf:
        zf.extract("binaries/linux64/smcspo_controller.so", tmp_path)
        names = set(zf.namelist())
    assert {"sources/fmi2_smcspo.c", "sources/smcspo_core.c", "sources/smcspo_core.h",
            "sources/smcspo_vr.h"} <= names
    out = subprocess.run([readelf, "-d", str(tmp_path / "binaries/linux64/smcspo_controller.so")],
                         capture_output=True, text=True, check=True).stdout
    needed = {line.split("[")[1].split("]")[0] for line in out.splitlines() if "(NEEDED)" in line}
    assert needed <= {"libc.so.6", "libm.so.6"}, needed


def test_model_description_names_units_and_references(controller_fmu):
    info = read_fmu(controller_fmu, validate=False)
    v = info.variables
    expect = {"q[1]": ("input", "rad"), "qd[7]": ("input", "rad/s"), "qdd_ref[3]": ("input", "rad/s2"),
              "tau[1]": ("output", "N.m"), "psi_hat[2]": ("output", "rad/s2"), "lambda_d[7]": ("output", "1/s"),
              "J[1]": ("parameter", "kg.m2"), "B[4]": ("parameter", "N.m.s/rad"), "dt": ("parameter", "s"),
              "eps_o[1]": ("parameter", "rad"), "tau_max[6]": ("parameter", "N.m")}
    for name, (causality, unit) in expect.items():
        assert (v[name].causality, v[name].unit) == (causality, unit), name
    assert all(var.description for var in v.values())
    assert f"q[{MAX_JOINTS + 1}]" not in v and f"q[{MAX_JOINTS}]" in v
    # value references are the C header's (the single source of truth)
    defs = read_vr_header()
    for sv in scalar_variables(defs):
        assert v[sv.name].value_reference == sv.value_reference
    assert v["tau[3]"].value_reference == int(defs["VR_TAU"]) + 3


# --------------------------------------------------------------------------- same numbers as Python

def _reference(t, n):
    w = 1.0 + 0.5 * np.arange(n)
    a = 0.4 / (1.0 + 0.2 * np.arange(n))
    return a * np.sin(w * t), a * w * np.cos(w * t), -a * w * w * np.sin(w * t)


def _synthetic_loop(config: ControllerConfig, fmu_path, steps: int):
    """Drive the Python controller in a closed loop with a coupled synthetic plant and feed the
    FMU the very same samples; return the two output histories ``{field: (steps, n)}``."""
    n = config.n_joints
    rng = np.random.default_rng(7 + n)
    J_true = config.J * rng.uniform(1.1, 1.4, n)          # model error: the observer's job
    B_true = config.B + rng.uniform(0.0, 0.2, n)
    G = rng.uniform(1.0, 4.0, n)                          # gravity-like sin(q) torque
    C = 0.05 * rng.standard_normal((n, n))                # velocity coupling
    dt = config.dt
    q = rng.uniform(-0.2, 0.2, n)
    qd = np.zeros(n)
    py = AdaptiveController(config)
    hist_py = {f: [] for f in FIELDS + ("saturated",)}
    hist_fmu = {f: [] for f in FIELDS + ("saturated",)}
    with FmuController(config, fmu_path) as fm:
        for k in range(steps):
            t = k * dt
            q_ref, qd_ref, qdd_ref = _reference(t, n)
            a = py.step(k, t, q, qd, q_ref, qd_ref, qdd_ref)
            b = fm.step(k, t, q, qd, q_ref, qd_ref, qdd_ref)
            for f in hist_py:
                hist_py[f].append(getattr(a, f))
                hist_fmu[f].append(getattr(b, f))
            qdd = (a.tau - B_true * qd - G * np.sin(q) - C @ qd) / J_true
            qd = qd + dt * qdd                            # semi-implicit Euler
            q = q + dt * qd
    return ({f: np.array(h) for f, h in hist_py.items()}, {f: np.array(h) for f, h in hist_fmu.items()})


_J7 = [2.0, 2.5, 0.8, 0.6, 0.2, 0.1, 0.05]
CASES = {
    # name: (ControllerConfig kwargs, what the case must exercise)
    "1dof-es": (dict(J=[0.5], B=[0.1], cost="es"), "es"),
    "1dof-ie": (dict(J=[0.5], B=[0.1], cost="ie"), "es"),
    "1dof-ise-window4": (dict(J=[0.5], B=[0.1], cost="ise", window_samples=4), "es"),
    "1dof-tise-saturating": (dict(J=[0.5], B=[0.1], cost="tise", tau_max=[0.8]), "sat"),
    "7dof-es-per-joint": (dict(J=_J7, B=0.05, cost="es"), "es"),
    "7dof-ie-shared-sum": (dict(J=_J7, B=0.05, cost="ie", es_mode="shared"), "es"),
    "7dof-ise-shared-joint2-deg": (dict(J=_J7, B=0.05, cost="ise", es_mode="shared", shared_cost=1,
                                        cost_unit="deg", gamma=5.0), "es"),
    "7dof-tise-per-joint-window3-hz": (dict(J=_J7, B=0.05, cost="tise", window_samples=3, omega=20.0,
                                            omega_unit="hz"), "es"),
    "7dof-tise-shared-sum": (dict(J=_J7, B=0.05, cost="tise", es_mode="shared"), "es"),
    "7dof-tise-es-off": (dict(J=_J7, B=0.05, cost="tise", es_enabled=False), "off"),
    "7dof-es-deg-saturating": (dict(J=_J7, B=0.05, cost="es", cost_unit="deg", gamma=2.0,
                                    tau_max=[3.0, 3.0, 2.0, 1.0, 0.5, 0.3, 0.2]), "sat"),
    "7dof-tise-startup": (dict(J=_J7, B=0.05, cost="tise", lambda_start=60.0, t_start=0.8), "start"),
    "7dof-startup-es-off": (dict(J=_J7, B=0.05, cost="tise", es_enabled=False, lambda_start=50.0,
                                 t_start=0.5), "start"),
    "7dof-tise-fade": (dict(J=_J7, B=0.05, cost="tise", fade_start=1.0, fade_end=2.5), "fade"),
    "7dof-ie-cycle-shared-joint2": (dict(J=_J7, B=0.05, cost="ie", es_mode="shared", shared_cost=1,
                                         weights=(0.0, 1.0, 0.0), cost_unit="deg", es_update="cycle",
                                         cycle_samples=100, cycle_offset=50, alpha=2.0, gamma=30.0, lambda_min=5.0,
                                         lambda_start=40.0, t_start=0.1), "es"),
    "1dof-tise-cycle-frozen": (dict(J=[0.5], B=[0.1], cost="tise", es_update="cycle", cycle_samples=80,
                                    alpha=1.0, gamma=20.0, lambda_min=5.0, cycle_target=1e9), "frozen"),
    # ES over cycles frozen when settled (per joint) or by a target (shared), re-armed by a costlier cycle
    "7dof-ie-cycle-settle-rearm": (dict(J=_J7, B=0.05, cost="ie", cost_unit="deg", es_update="cycle",
                                        cycle_samples=100, cycle_offset=50, alpha=2.0, gamma=30.0, lambda_min=5.0,
                                        cycle_settle=0.9, cycle_rearm=1e-3), "rearm"),
    "7dof-ie-cycle-shared-target-rearm": (dict(J=_J7, B=0.05, cost="ie", es_mode="shared", es_update="cycle",
                                               cycle_samples=100, cycle_offset=50, alpha=2.0, gamma=30.0,
                                               lambda_min=5.0, cycle_target=0.45, cycle_rearm=1e-3), "rearm"),
}


def _froze_then_rearmed(lam, lh, M, k0) -> bool:
    """Some channel ran a whole cycle undithered (frozen: lambda_d = lambda_hat) and dithered again later."""
    cycles = (lam.shape[0] - k0) // M
    for ch in range(lam.shape[1]):
        dith = [bool(np.any(lam[k0 + c * M:k0 + (c + 1) * M, ch] != lh[k0 + c * M:k0 + (c + 1) * M, ch]))
                for c in range(cycles)]
        if any(not a and b for i, a in enumerate(dith) for b in dith[i + 1:]):
            return True
    return False


@pytest.mark.parametrize("case", list(CASES))
def test_fmu_matches_python_controller(case, controller_fmu):
    kwargs, exercises = CASES[case]
    # The numpy kernel, not the default native one (which runs the FMU's own C
    # core): the FMU is checked against an independent implementation.
    config = ControllerConfig(**kwargs, kernel="modular")
    py, fm = _synthetic_loop(config, controller_fmu, steps=1500)
    for f in FIELDS:
        scale = float(np.max(np.abs(py[f]))) or 1.0
        assert_allclose(fm[f], py[f], rtol=RTOL, atol=RTOL * scale, err_msg=f"{case}: {f}")
    assert_array_equal(fm["saturated"], py["saturated"])
    # the case exercises what its name says (else it could not fail for that reason)
    lam = py["lambda_d"]
    if exercises == "off":
        assert np.all(lam == config.lambda_d_ini)
    elif exercises == "start":
        assert np.all(lam[0] == config.lambda_start)
        assert np.all(lam[-1] < config.lambda_start)
    elif exercises == "fade":
        assert np.all(lam[-1] == py["lambda_hat"][-1])
    elif exercises == "rearm":
        assert _froze_then_rearmed(lam, py["lambda_hat"], config.cycle_samples, config.cycle_offset)
    elif exercises == "frozen":   # ES over cycles, frozen by cycle_target after cycle 0
        assert np.all(lam[80:] == config.lambda_d_ini - config.alpha)
    else:
        assert np.ptp(py["lambda_hat"], axis=0).min() > 1e-3, "ES did not adapt lambda_hat"
    if exercises == "sat":
        assert py["saturated"].any() and not py["saturated"].all()
    if config.es_mode == "shared":
        assert np.all(lam == lam[:, :1])
    assert np.all(np.isfinite(py["tau"]))


# --------------------------------------------------------------------------- FMI semantics

def _instance(fmu_path, params: dict, name="ctrl"):
    info = read_fmu(fmu_path, validate=False)
    inst = FmuInstance(info, instance_name=name)
    inst.instantiate()
    inst.enter_initialization(0.0)
    for key, value in params.items():
        var = info.variables[key]
        if var.type == "Real":
            inst.set_real([var.value_reference], [value])
        elif var.type == "Boolean":
            inst.set_boolean([var.value_reference], [value])
        else:
            inst.set_integer([var.value_reference], [value])
    return info, inst


def _vrs(info, base, n):
    return [info.variables[f"{base}[{j + 1}]"].value_reference for j in range(n)]


def test_both_master_orders_give_the_same_torques(controller_fmu):
    """set q_k -> doStep -> get tau_k  ==  set q_k -> get tau_k -> doStep; and after doStep,
    before new inputs are set, the outputs stay those of step k."""
    config = ControllerConfig(J=[0.5, 0.3], B=0.1, cost="tise")
    params = fmu_parameters(config)
    runs = []
    for order in ("step-then-get", "get-then-step"):
        info, inst = _instance(controller_fmu, params)
        inst.exit_initialization()
        q_vr, ref_vr = _vrs(info, "q", 2), _vrs(info, "q_ref", 2)
        tau_vr = _vrs(info, "tau", 2)
        taus, held = [], []
        q = np.array([0.05, -0.05])
        for k in range(200):
            inst.set_real(q_vr + ref_vr, np.concatenate([q, [0.3, -0.2]]))
            if order == "step-then-get":
                inst.do_step(k * config.dt, config.dt)
                tau = inst.get_real(tau_vr)
            else:
                tau = inst.get_real(tau_vr)          # direct feedthrough: the sample of step k
                again = inst.get_real(tau_vr)        # idempotent
                assert_array_equal(again, tau)
                inst.do_step(k * config.dt, config.dt)
                held.append(inst.get_real(tau_vr))   # after doStep, before new inputs: still tau_k
            taus.append(tau)
            q = q + 0.002 * (0.3 - q)               # any deterministic input sequence
        inst.free()
        runs.append(np.array(taus))
        if held:
            assert_array_equal(np.array(held), runs[-1])
    assert_array_equal(runs[0], runs[1])
    # and both are the Python controller's (to the module's tolerance)
    py = AdaptiveController(config)
    q = np.array([0.05, -0.05])
    ref = []
    for k in range(200):
        ref.append(py.step(k, k * config.dt, q, np.zeros(2), np.array([0.3, -0.2]), np.zeros(2), np.zeros(2)).tau)
        q = q + 0.002 * (0.3 - q)
    ref = np.array(ref)
    assert_allclose(runs[0], ref, rtol=RTOL, atol=RTOL * np.abs(ref).max())


@pytest.mark.parametrize("params, steps, match", [
    # a step size other than dt
    ({"n_joints": 1, "dt": 0.002}, [(0.0, 0.001)], r"communication step size 0\.001 s differs .*dt = 0\.002"),
    # a skipped step
    ({"n_joints": 1}, [(0.0, 0.002), (0.006, 0.002)], r"t = 0\.006.* not the next sample time 0\.002"),
], ids=["step_size_other_than_dt", "skipped_step"])
def test_rejects_a_step_off_the_sample_grid(controller_fmu, params, steps, match):
    info, inst = _instance(controller_fmu, params)
    inst.exit_initialization()
    *good, bad = steps
    for t, h in good:
        inst.do_step(t, h)
    with pytest.raises(FmuError, match=match):
        inst.do_step(*bad)
    inst.free()


def test_rejects_non_finite_inputs(controller_fmu):
    info, inst = _instance(controller_fmu, {"n_joints": 2})
    inst.exit_initialization()
    inst.set_real(_vrs(info, "qd", 2), [0.0, math.nan])
    with pytest.raises(FmuError, match=r"input qd\[2\] = nan is not finite"):
        inst.do_step(0.0, 0.002)
    inst.free()


BAD = {
    "n_joints": ({"n_joints": 0}, r"n_joints = 0 is out of range"),
    "n_joints_too_many": ({"n_joints": MAX_JOINTS + 1}, rf"n_joints = {MAX_JOINTS + 1} is out of range"),
    "J_zero": ({"n_joints": 2, "J[1]": 0.0}, r"J\[1\] = 0 kg\.m2 must be finite and > 0"),
    "J_negative": ({"n_joints": 3, "J[3]": -1.0}, r"J\[3\] = -1 kg\.m2 must be finite and > 0"),
    "eps_o_zero": ({"n_joints": 1, "eps_o[1]": 0.0}, r"eps_o\[1\] = 0 rad must be finite and > 0"),
    "eps_c_negative": ({"n_joints": 2, "eps_c[2]": -0.1}, r"eps_c\[2\] = -0.1 .*must be finite and > 0"),
    "eps_o_nan": ({"n_joints": 2, "eps_o[2]": math.nan}, r"eps_o\[2\] = nan"),
    "lambda_min_below_alpha": ({"n_joints": 1, "lambda_min[1]": 0.4}, r"lambda_min\[1\] = 0\.4 .* > alpha"),
    "dt": ({"dt": -0.002}, r"dt = -0\.002 s must be finite and > 0"),
    "lambda_start_negative": ({"lambda_start": -1.0}, r"lambda_start = -1 1/s must be finite and >= 0"),
    "t_start_zero": ({"t_start": 0.0}, r"t_start = 0 s must be finite and > 0"),
    "fade_reversed": ({"fade_start": 2.0, "fade_end": 1.0}, r"the dither fade needs 0 <= fade_start < fade_end"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_parameter_fails_initialisation_naming_it(case, controller_fmu):
    params, message = BAD[case]
    info, inst = _instance(controller_fmu, params)
    try:
        with pytest.raises(FmuError, match=r"fmi2ExitInitializationMode.*invalid parameter: " + message):
            inst.exit_initialization()
    finally:
        inst.free()


def test_parameters_are_fixed_after_initialisation(controller_fmu):
    info, inst = _instance(controller_fmu, {"n_joints": 1})
    inst.exit_initialization()
    with pytest.raises(FmuError, match="fixed parameter; set it before fmi2ExitInitializationMode"):
        inst.set_real([info.variables["J[1]"].value_reference], [2.0])
    inst.free()


# --------------------------------------------------------------------------- adapter

def test_adapter_reset_repeats_and_checks_k(controller_fmu):
    config = ControllerConfig(J=[0.5, 0.2, 0.1], cost="es", es_mode="shared", shared_cost=2)
    q_ref = np.array([0.2, -0.1, 0.05])
    z = np.zeros(3)
    with FmuController(config, controller_fmu) as fm:
        first = [fm.step(k, k * config.dt, 0.01 * k * q_ref, z, q_ref, z, z).tau for k in range(50)]
        with pytest.raises(ParameterError, match="got k = 7, expected k = 50"):
            fm.step(7, 0.014, z, z, q_ref, z, z)
        with pytest.raises(ParameterError, match=r"q_ref must have shape \(3,\)"):
            fm.step(50, 0.1, z, z, q_ref[:2], z, z)
        with pytest.raises(ParameterError, match=r"qd contains NaN or inf at joint\(s\) \[1\]"):
            fm.step(50, 0.1, z, np.array([0.0, math.inf, 0.0]), q_ref, z, z)
        fm.reset()
        second = [fm.step(k, k * config.dt, 0.01 * k * q_ref, z, q_ref, z, z).tau for k in range(50)]
    assert_array_equal(np.array(second), np.array(first))


def test_adapter_get_set_state_repeats_bit_for_bit(controller_fmu):
    config = ControllerConfig(J=[0.5, 0.2], cost="ise", window_samples=3)
    z, r = np.zeros(2), np.array([0.1, -0.1])
    with FmuController(config, controller_fmu) as fm:
        for k in range(100):
            fm.step(k, k * config.dt, 0.001 * k * r, z, r, z, z)
        state = fm.get_state()
        a = [fm.step(k, k * config.dt, 0.001 * k * r, z, r, z, z).cost for k in range(100, 150)]
        fm.set_state(state)
        b = [fm.step(k, k * config.dt, 0.001 * k * r, z, r, z, z).cost for k in range(100, 150)]
        with pytest.raises(ParameterError, match="t = 0.5 s is not k dt"):
            fm.step(150, 0.5, z, z, r, z, z)
    assert_array_equal(np.array(b), np.array(a))
    assert np.ptp(np.array(a)) > 0


def test_adapter_rejects_more_joints_than_the_fmu_has(controller_fmu):
    with pytest.raises(ParameterError, match=f"supports 1..{MAX_JOINTS} joints"):
        FmuController(ControllerConfig(J=[1.0] * (MAX_JOINTS + 1)), controller_fmu)


def test_fmu_state_save_restore_and_serialize(controller_fmu):
    """fmi2GetFMUstate / SetFMUstate / (De)SerializeFMUstate return to a step bit for bit."""
    from fmpy.fmi2 import FMU2Slave
    from smcspo.plant.fmi import extract

    info = read_fmu(controller_fmu, validate=False)
    d = extract(info)
    s = FMU2Slave(guid=info.guid, unzipDirectory=str(d), modelIdentifier="smcspo_controller")
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    params = fmu_parameters(ControllerConfig(J=[0.5, 0.2], cost="ise", window_samples=3))
    vr = {v.name: v.value_reference for v in info.variables.values()}
    for key, value in params.items():
        (s.setReal if isinstance(value, float) else s.setBoolean if isinstance(value, bool) else s.setInteger)(
            [vr[key]], [value])
    s.exitInitializationMode()
    q_vr, tau_vr, lam_vr = [vr["q[1]"], vr["q[2]"]], [vr["tau[1]"], vr["tau[2]"]], [vr["lambda_d[1]"]]

    def run(k0, k1):
        out = []
        for k in range(k0, k1):
            s.setReal(q_vr, [0.1 * math.sin(0.01 * k), -0.05])
            s.doStep(k * 0.002, 0.002)
            out.append(s.getReal(tau_vr) + s.getReal(lam_vr))
        return np.array(out)

    run(0, 100)
    state = s.getFMUstate()
    blob = s.serializeFMUstate(state)
    a = run(100, 150)
    s.setFMUstate(state)
    b = run(100, 150)
    s.setFMUstate(s.deSerializeFMUstate(blob))
    c = run(100, 150)
    assert_array_equal(a, b)
    assert_array_equal(a, c)
    s.freeFMUstate(state)
    s.terminate()
    s.freeInstance()
    shutil.rmtree(d, ignore_errors=True)


def test_boolean_and_integer_variables_read_back(controller_fmu):
    """``saturated[j]`` (Boolean output) is ``tau != tau_cmd``; Boolean/Integer parameters read back;
    joints beyond ``n_joints`` output 0."""
    params = fmu_parameters(ControllerConfig(J=[0.5, 0.5], tau_max=[0.2, 50.0], cost="ie", es_enabled=False))
    info, inst = _instance(controller_fmu, params)
    inst.exit_initialization()
    s = inst._slave  # plant.fmi has no Boolean getter; read as any FMI master would
    vr = {v.name: v.value_reference for v in info.variables.values()}
    sat_seen = set()
    for k in range(100):
        inst.set_real([vr["q_ref[1]"], vr["q_ref[2]"]], [0.5 * math.sin(0.05 * k), 0.3])
        inst.do_step(k * 0.002, 0.002)
        tau = inst.get_real([vr["tau[1]"], vr["tau[2]"], vr["tau[3]"]])
        tau_cmd = inst.get_real([vr["tau_cmd[1]"], vr["tau_cmd[2]"], vr["tau_cmd[3]"]])
        sat = s.getBoolean([vr["saturated[1]"], vr["saturated[2]"], vr["saturated[3]"]])
        assert list(sat) == list(tau != tau_cmd)
        assert tau[2] == 0.0 and not sat[2]
        sat_seen.add(bool(sat[0]))
    assert sat_seen == {True, False}
    assert list(s.getBoolean([vr["es_enabled"]])) == [False]
    assert list(inst.get_integer([vr["n_joints"], vr["cost_function"], vr["window_samples"]])) == [2, 2, 1]
    inst.free()


def test_runs_in_a_stock_master_fmpy_simulate_fmu(controller_fmu):
    """fmpy's own fixed-step master (no project code): it sets the inputs at t_k, calls
    doStep and records the outputs at t_k+1, which are then tau_k of the Python controller."""
    import fmpy

    dt, steps = 0.002, 100
    t = np.arange(steps + 1) * dt
    q_in = 0.1 * np.sin(5.0 * t)
    signals = np.array(list(zip(t, q_in)), dtype=[("time", np.float64), ("q[1]", np.float64)])
    config = ControllerConfig(J=[0.4], B=[0.05], cost="es")
    start = {k: v for k, v in fmu_parameters(config).items()}
    start["q_ref[1]"] = 0.2
    res = fmpy.simulate_fmu(str(controller_fmu), start_time=0.0, stop_time=steps * dt, output_interval=dt,
                            input=signals, start_values=start, output=["tau[1]", "lambda_d[1]"])
    py = AdaptiveController(config)
    tau = [py.step(k, k * dt, [q_in[k]], [0.0], [0.2], [0.0], [0.0]).tau[0] for k in range(steps)]
    assert_allclose(res["time"][1:], t[1:], rtol=0, atol=1e-12)
    assert_allclose(res["tau[1]"][1:], tau, rtol=RTOL, atol=RTOL * np.abs(tau).max())


def test_cli_fmu_build_controller(controller_fmu, capsys):
    """``smcspo fmu build --controller`` builds (or finds up to date) the same FMU."""
    from smcspo.orchestrator.commands.cli import build_parser, main

    try:
        build_parser().parse_args(["fmu", "build", "--controller"])
    except SystemExit:
        capsys.readouterr()
        pytest.skip("`smcspo fmu build --controller` is not wired into orchestrator/commands/fmu.py yet")
    assert main(["fmu", "build", "--controller"]) == 0
    assert capsys.readouterr().out.strip().splitlines()[-1] == str(controller_fmu)


# --------------------------------------------------------------------------- a master with no Python

_C_MASTER = r"""
/* A minimal FMI 2.0 co-simulation master in C: dlopen the FMU's binary, no Python. */
#include <dlfcn.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include "fmi2Functions.h"
#include "smcspo_vr.h"

static void logger(fmi2ComponentEnvironment e, fmi2String name, fmi2Status s, fmi2String cat, fmi2String msg, ...) {
    va_list ap; (void)e; (void)s;
    fprintf(stderr, "[%s %s] ", name, cat); va_start(ap, msg); vfprintf(stderr, msg, ap); va_end(ap);
    fputc('\n', stderr);
}
#define SYM(T, n) T n = (T)dlsym(lib, #n); if (!n) { fprintf(stderr, "missing %s\n", #n); return 3; }
#define OK(call) if ((call) != fmi2OK) { fprintf(stderr, "failed: %s\n", #call); return 4; }

int main(int argc, char **argv) {
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    const char *guid = argv[2];
    int steps = atoi(argv[3]), k;
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2Component c;
    double dt = 0.002, q = 0.05, qd = 0.0;
    if (argc < 4 || !lib) { fprintf(stderr, "usage/dlopen: %s\n", dlerror()); return 2; }
    {
        SYM(fmi2InstantiateTYPE *, fmi2Instantiate) SYM(fmi2SetupExperimentTYPE *, fmi2SetupExperiment)
        SYM(fmi2EnterInitializationModeTYPE *, fmi2EnterInitializationMode)
        SYM(fmi2ExitInitializationModeTYPE *, fmi2ExitInitializationMode)
        SYM(fmi2SetRealTYPE *, fmi2SetReal) SYM(fmi2SetIntegerTYPE *, fmi2SetInteger)
        SYM(fmi2GetRealTYPE *, fmi2GetReal) SYM(fmi2DoStepTYPE *, fmi2DoStep)
        SYM(fmi2TerminateTYPE *, fmi2Terminate) SYM(fmi2FreeInstanceTYPE *, fmi2FreeInstance)
        const fmi2ValueReference vr_int[2] = {VR_N_JOINTS, VR_COST};
        const fmi2Integer ints[2] = {1, 1};                       /* one joint, cost es (46) */
        const fmi2ValueReference vr_par[3] = {VR_J + 1, VR_B + 1, VR_Q_REF + 1};
        const fmi2Real pars[3] = {0.5, 0.1, 0.3};
        const fmi2ValueReference vr_in[2] = {VR_Q + 1, VR_QD + 1}, vr_tau = VR_TAU + 1;
        c = fmi2Instantiate("c-master", fmi2CoSimulation, guid, "", &cb, fmi2False, fmi2False);
        if (!c) { fprintf(stderr, "fmi2Instantiate failed\n"); return 5; }
        OK(fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0))
        OK(fmi2EnterInitializationMode(c))
        OK(fmi2SetInteger(c, vr_int, 2, ints))
        OK(fmi2SetReal(c, vr_par, 3, pars))
        OK(fmi2ExitInitializationMode(c))
        for (k = 0; k < steps; k++) {
            double in[2] = {q, qd}, tau;
            OK(fmi2SetReal(c, vr_in, 2, in))
            OK(fmi2DoStep(c, k * dt, dt, fmi2True))
            OK(fmi2GetReal(c, &vr_tau, 1, &tau))
            printf("%.17g\n", tau);
            qd += dt * (tau - 0.15 * qd - 2.0 * sin(q)) / 0.6;  /* a 1-DOF pendulum-like plant */
            q += dt * qd;
        }
        OK(fmi2Terminate(c))
        if (fmi2Terminate(c) != fmi2Error) { fprintf(stderr, "a second fmi2Terminate did not fail\n"); return 6; }
        fmi2FreeInstance(c);
    }
    dlclose(lib);
    return 0;
}
"""


def test_a_c_master_without_python_runs_it(controller_fmu, tmp_path):
    """The FMU in a plain C master (dlopen, malloc callbacks, no Python, no environment):
    the torques of a closed loop are the Python controller's on the same loop."""
    import zipfile

    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        pytest.skip("no C compiler")
    from smcspo.fmu.controller_model import VR_HEADER, guid
    from smcspo.fmu.arm_build import fmi_headers_dir

    with zipfile.ZipFile(controller_fmu) as zf:
        zf.extract("binaries/linux64/smcspo_controller.so", tmp_path)
    (tmp_path / "master.c").write_text(_C_MASTER)
    exe = tmp_path / "master"
    subprocess.run([cc, "-std=c99", "-O1", "-I", str(fmi_headers_dir()), "-I", str(VR_HEADER.parent),
                    str(tmp_path / "master.c"), "-o", str(exe), "-ldl", "-lm"], check=True, capture_output=True)
    steps = 1000
    proc = subprocess.run([str(exe), str(tmp_path / "binaries/linux64/smcspo_controller.so"), guid(), str(steps)],
                          capture_output=True, text=True, env={}, timeout=30)
    assert proc.returncode == 0, proc.stderr
    assert "fmi2Terminate: only allowed after fmi2ExitInitializationMode (the instance is already terminated)" \
        in proc.stderr  # the second fmi2Terminate: an error with a message
    tau_c = np.array([float(x) for x in proc.stdout.split()])
    py = AdaptiveController(ControllerConfig(J=[0.5], B=[0.1], cost="es"))
    q, qd, tau_py = 0.05, 0.0, []
    for k in range(steps):
        tau = py.step(k, k * 0.002, [q], [qd], [0.3], [0.0], [0.0]).tau[0]
        tau_py.append(tau)
        qd += 0.002 * (tau - 0.15 * qd - 2.0 * math.sin(q)) / 0.6
        q += 0.002 * qd
    tau_py = np.array(tau_py)
    assert_allclose(tau_c, tau_py, rtol=RTOL, atol=RTOL * np.abs(tau_py).max())


def test_coded_parameters_are_integers_with_their_codes(controller_fmu):
    """Masters without Enumeration support (libcosim, ecos) must be able to set es_mode & co:
    they are Integers with min/max and the codes in the description; no Enumeration is left."""
    import zipfile

    from smcspo.fmu.controller_model import CODES, code_of

    info = read_fmu(controller_fmu, validate=False)
    for name, items in CODES.items():
        var = info.variables[name]
        assert var.type == "Integer", name
        for i, (item, _) in enumerate(items, start=1):
            assert f"{i} = {item}" in var.description, (name, var.description)
    assert code_of("es_mode", "shared") == 2 and code_of("cost_function", "tise") == 4
    with zipfile.ZipFile(controller_fmu) as zf:
        assert b"Enumeration" not in zf.read("modelDescription.xml")


@pytest.fixture(scope="module")
def controller_fmu3():
    return build_controller_fmu(fmi_version="3.0")


def test_fmi3_controller_is_valid_and_declares_arrays(controller_fmu3):
    from smcspo.plant.fmi import validate_fmu

    assert validate_fmu(controller_fmu3) == []
    info = read_fmu(controller_fmu3, validate=False)
    assert info.fmi_version == "3.0"
    for name, typ in (("q", "Float64"), ("tau", "Float64"), ("J", "Float64"), ("saturated", "Boolean")):
        v = info.variables[name]
        assert (v.type, v.size) == (typ, 7), name
    assert (info.variables["es_mode"].type, info.variables["es_mode"].size) == ("Int32", 1)


@pytest.mark.parametrize("case", ["3dof-tise-shared", "7dof-ise-per-joint", "3dof-ie-cycle",
                                  "7dof-ie-cycle-settle-rearm"])
def test_fmi3_controller_gives_the_fmi2_numbers_bit_for_bit(controller_fmu, controller_fmu3, case):
    """fmpy's FMI 3.0 path (FMU3Slave, arrays) and its FMI 2.0 path on the same closed loop."""
    kw = {"3dof-tise-shared": dict(J=[1.0, 0.5, 0.2], B=0.05, cost="tise", es_mode="shared", shared_cost=1),
          "7dof-ise-per-joint": dict(J=_J7, B=0.05, cost="ise", window_samples=5, cost_unit="deg"),
          "3dof-ie-cycle": dict(J=[1.0, 0.5, 0.2], B=0.05, cost="ie", cost_unit="deg", es_update="cycle",
                                cycle_samples=50, cycle_offset=10, alpha=2.0, gamma=30.0, lambda_min=5.0),
          "7dof-ie-cycle-settle-rearm": CASES["7dof-ie-cycle-settle-rearm"][0]}[case]
    config = ControllerConfig(**kw)
    steps = 1500 if "rearm" in case else 400
    _, h2 = _synthetic_loop(config, controller_fmu, steps)
    _, h3 = _synthetic_loop(config, controller_fmu3, steps)
    for f in h2:
        assert_array_equal(h3[f], h2[f], err_msg=f)
    assert np.ptp(h2["lambda_d"]) > 0.5  # ES moved the gain
    if "rearm" in case:
        assert _froze_then_rearmed(h2["lambda_d"], h2["lambda_hat"], config.cycle_samples, config.cycle_offset)


def test_fmi3_controller_in_our_runtime_gives_the_fmi2_trajectory(controller_fmu3):
    """``[controller] fmu_path`` = the FMI 3.0 controller: the same run, bit for bit."""
    from smcspo.orchestrator.runtime.runs import run_in_process_scenario
    from smcspo.orchestrator.runtime.scenario import load_scenario

    base = ['plant.kind="fmu"', 'controller.implementation="fmu"', "time.duration=0.6"]
    a = run_in_process_scenario(load_scenario("paper-sim", base), "fmi2-controller")
    b = run_in_process_scenario(load_scenario("paper-sim", base + [f'controller.fmu_path="{controller_fmu3}"']),
                                "fmi3-controller")
    assert a.ok and b.ok
    assert a.trajectory_sha256() == b.trajectory_sha256()
    assert_array_equal(a.lambda_d, b.lambda_d)
