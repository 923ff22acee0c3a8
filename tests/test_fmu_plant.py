"""FmuPlant: the generic FMU adapter (mapping, reset, determinism) and its errors,
each provoked with a small file made here (not a zip, no model description,
model exchange only, missing binary, mistyped variables, a doStep failing mid-run).
"""

from __future__ import annotations

import warnings
import zipfile

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from smcspo.fmu.arm_plant import arm_fmu_plant, fmu_plant_from_config
from smcspo.common.errors import FmuError, PlantError
from smcspo.fmu.arm_build import build_arm_fmu
from smcspo.plant.fmu_plant import FmuMapping, FmuPlant, FmuValidationWarning
from smcspo.plant.robots import get_robot

from plant_helpers import one_input_model_description


@pytest.fixture(scope="session")
def kuka_fmu():
    return build_arm_fmu("kuka_iiwa").fmu


@pytest.fixture(scope="session")
def indy_fmu():
    return build_arm_fmu("indy7").fmu


def _generic_mapping(n, **extra):
    idx = lambda b: [f"{b}[{i+1}]" for i in range(n)]  # noqa: E731
    d = dict(torque_inputs=idx("tau"), position_outputs=idx("q"), velocity_outputs=idx("qd"),
             initial_position_parameters=idx("q0"), initial_velocity_parameters=idx("qd0"))
    d.update(extra)
    return d


def _run(plant, q0, taus):
    plant.reset(q0, np.zeros(plant.n_joints))
    return np.array([np.concatenate([s.q, s.qd, s.tau_applied]) for s in (plant.step(t) for t in taus)])


def test_for_robot_declares_the_robots_joints(kuka_fmu):
    r = get_robot("kuka_iiwa")
    with arm_fmu_plant("kuka_iiwa", fmu_path=kuka_fmu) as p:
        assert p.joint_names == r.joint_names
        assert_array_equal(p.effort_limits, r.effort_limit)
        assert p.dt == 0.002
        s = p.reset(r.q_initial)
        assert s.t == 0.0
        assert_array_equal(s.q, r.q_initial)
        assert_array_equal(s.qd, np.zeros(7))
        assert_array_equal(s.tau_applied, np.zeros(7))
        s1 = p.step(np.zeros(7))
        assert s1.t == pytest.approx(0.002)


def test_same_torques_give_bit_identical_runs_after_reset(indy_fmu):
    rng = np.random.default_rng(3)
    taus = rng.uniform(-20, 20, (200, 6))
    q0 = np.array(get_robot("indy7").q_initial)
    with arm_fmu_plant("indy7", fmu_path=indy_fmu) as p:
        a = _run(p, q0, taus)
        b = _run(p, q0, taus)
    with FmuPlant(indy_fmu, _generic_mapping(6), 0.002, reinstantiate_on_reset=True) as p2:
        c = _run(p2, q0, taus)
        d = _run(p2, q0, taus)
    assert_array_equal(a, b)
    assert_array_equal(c, d)
    assert_array_equal(a[:, :12], c[:, :12])  # generic mapping of the same FMU = the convenience one
    assert np.abs(a[-1, :6] - q0).max() > 1e-2


def test_torque_saturates_at_the_effort_limit_and_is_reported(indy_fmu):
    r = get_robot("indy7")
    with arm_fmu_plant("indy7", fmu_path=indy_fmu) as p:
        p.reset(r.q_initial)
        tau = np.array([1e4, -1e4, 0.0, 10.0, -1e3, 0.0])
        s = p.step(tau)
        assert_array_equal(s.tau_applied, np.clip(tau, -r.effort_limit, r.effort_limit))


def test_friction_and_armature_parameters_take_effect(kuka_fmu):
    """The FMU's qdd output right after initialization at (q0, qd0) must equal
    (M + diag(a))^-1 (tau - h(q0, qd0) - b qd0 - c tanh(qd0 / v_s)) with M and h
    from the same C dynamics (ctypes) and the parameters set through the FMU
    interface; round-off only (1e-11 relative)."""
    import ctypes

    lib = ctypes.CDLL(str(build_arm_fmu("kuka_iiwa").dynamics_lib))
    P = np.ctypeslib.ndpointer(np.float64, flags="C_CONTIGUOUS")
    lib.arm_mass_matrix.argtypes = [P, P]
    lib.arm_rnea.argtypes = [P, P, P, P, P]
    r = get_robot("kuka_iiwa")
    q0 = np.array(r.q_initial)
    qd0 = np.linspace(-0.3, 0.3, 7)
    arm, visc, coul, vs = np.linspace(0.1, 0.4, 7), np.linspace(0.5, 2.0, 7), np.linspace(1.0, 3.0, 7), 0.2
    with arm_fmu_plant("kuka_iiwa", armature=arm, viscous=visc, coulomb=coul, coulomb_velocity_scale=vs,
                            fmu_path=kuka_fmu) as p:
        p.reset(q0, qd0)
        qdd_fmu = p.get_outputs([f"qdd[{i+1}]" for i in range(7)])  # tau = 0 at reset
    M = np.zeros((7, 7))
    lib.arm_mass_matrix(q0, M)
    h = np.zeros(7)
    lib.arm_rnea(q0, qd0, np.zeros(7), np.array([0.0, 0.0, -9.81]), h)
    want = np.linalg.solve(M + np.diag(arm), -h - visc * qd0 - coul * np.tanh(qd0 / vs))
    assert_allclose(qdd_fmu, want, rtol=1e-11, atol=1e-11 * np.abs(want).max())
    # and the defaults are zero: without them the same state accelerates as the rigid chain
    with arm_fmu_plant("kuka_iiwa", fmu_path=kuka_fmu) as p:
        p.reset(q0, qd0)
        qdd0 = p.get_outputs([f"qdd[{i+1}]" for i in range(7)])
    assert_allclose(qdd0, np.linalg.solve(M, -h), rtol=1e-11, atol=1e-11 * np.abs(qdd0).max())


def test_mapping_from_a_scenario_table(kuka_fmu):
    d = _generic_mapping(7, joint_names=[f"j{i}" for i in range(7)], effort_limit=[10.0] * 7,
                         parameters={"n_substeps": 3, "viscous[2]": 0.5})
    with FmuPlant(kuka_fmu, d, 0.001) as p:
        assert p.joint_names == tuple(f"j{i}" for i in range(7))
        p.reset(np.zeros(7))
        s = p.step(np.full(7, 50.0))
        assert_array_equal(s.tau_applied, np.full(7, 10.0))  # clipped by the plant (no applied outputs mapped)
        assert p.dt == 0.001


def test_mapping_errors_name_the_key(kuka_fmu):
    with pytest.raises(FmuError, match=r"unknown keys \['torque'\]"):
        FmuMapping.from_dict({"torque": ["tau[1]"]})
    with pytest.raises(FmuError, match="missing keys"):
        FmuMapping.from_dict({"torque_inputs": ["tau[1]"]})
    with pytest.raises(FmuError, match="'velocity_outputs' has 1 entries, torque_inputs has 2"):
        FmuMapping.from_dict({"torque_inputs": ["tau[1]", "tau[2]"], "position_outputs": ["q[1]", "q[2]"],
                              "velocity_outputs": ["qd[1]"]})


def test_mistyped_variable_lists_close_matches(kuka_fmu):
    d = _generic_mapping(7)
    d["position_outputs"] = ["q[1]", "q[2]", "q[3]", "q[4]", "q[5]", "q[6]", "qq[7]"]
    with pytest.raises(FmuError, match=r"position output 'qq\[7\]' is not a variable.*close matches: q\[7\]"):
        FmuPlant(kuka_fmu, d)
    d = _generic_mapping(7)
    d["torque_inputs"] = [f"q[{i+1}]" for i in range(7)]  # outputs where inputs are needed
    with pytest.raises(FmuError, match=r"torque input 'q\[1\]' has causality 'output', expected input"):
        FmuPlant(kuka_fmu, d)
    d = _generic_mapping(7, parameters={"n_substep": 2})
    with pytest.raises(FmuError, match=r"parameter 'n_substep'.*close matches: n_substeps"):
        FmuPlant(kuka_fmu, d)
    d = _generic_mapping(7, parameters={"n_substeps": 2.5})
    with pytest.raises(FmuError, match=r"parameter 'n_substeps' is Integer, got 2.5 \(an integer is needed\)"):
        FmuPlant(kuka_fmu, d)
    d = _generic_mapping(7, parameters={"viscous[1]": "high"})
    with pytest.raises(FmuError, match=r"parameter 'viscous\[1\]' is Real, got 'high'"):
        FmuPlant(kuka_fmu, d)


def test_not_a_zip_and_no_model_description(tmp_path):
    bad = tmp_path / "plant.fmu"
    bad.write_text("not a zip")
    with pytest.raises(FmuError, match="not an FMU: not a zip archive"):
        FmuPlant(bad, _generic_mapping(1))
    with zipfile.ZipFile(bad, "w") as zf:
        zf.writestr("README.txt", "hello")
    with pytest.raises(FmuError, match="no modelDescription.xml"):
        FmuPlant(bad, _generic_mapping(1))
    with pytest.raises(FmuError, match="does not exist"):
        FmuPlant(tmp_path / "missing.fmu", _generic_mapping(1))


ME_ONLY = one_input_model_description("me", "{0}", "ModelExchange", "tau", 0, ' numberOfEventIndicators="0"')


def test_model_exchange_only_fmu_is_rejected(tmp_path):
    fmu = tmp_path / "me.fmu"
    with zipfile.ZipFile(fmu, "w") as zf:
        zf.writestr("modelDescription.xml", ME_ONLY)
        zf.writestr("binaries/linux64/me.so", b"")
    with pytest.raises(FmuError, match=r"not a co-simulation FMU \(it provides model exchange only\)"):
        FmuPlant(fmu, {"torque_inputs": ["tau"], "position_outputs": ["q"], "velocity_outputs": ["qd"]})


def test_missing_platform_binary_names_what_the_fmu_has(tmp_path, kuka_fmu):
    fmu = tmp_path / "win_only.fmu"
    with zipfile.ZipFile(kuka_fmu) as src, zipfile.ZipFile(fmu, "w") as dst:
        dst.writestr("modelDescription.xml", src.read("modelDescription.xml"))
        dst.writestr("binaries/win64/kuka_iiwa_arm.dll", b"MZ")
    with pytest.raises(FmuError, match=r"needs binaries/linux64/kuka_iiwa_arm.so; the FMU has win64"):
        FmuPlant(fmu, _generic_mapping(7))


def test_validator_findings_warn_or_raise(tmp_path, kuka_fmu):
    """A model description with an undefined unit: fmpy's validator flags it;
    FmuPlant warns by default and raises with strict=True."""
    fmu = tmp_path / "bad_unit.fmu"
    with zipfile.ZipFile(kuka_fmu) as src, zipfile.ZipFile(fmu, "w") as dst:
        for name in src.namelist():
            data = src.read(name)
            if name == "modelDescription.xml":
                data = data.replace(b'<Unit name="rad/s2"><BaseUnit rad="1" s="-2"/></Unit>', b"")
            dst.writestr(name, data)
    with pytest.warns(FmuValidationWarning, match=r'unit "rad/s2" of variable "qdd\[1\]".*is not defined'):
        FmuPlant(fmu, _generic_mapping(7)).close()
    with pytest.raises(FmuError, match=r"validator found 7 problems"):
        FmuPlant(fmu, _generic_mapping(7), strict=True)


def test_our_fmu_loads_without_validation_findings(kuka_fmu):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        FmuPlant(kuka_fmu, _generic_mapping(7)).close()


def test_dostep_failure_mid_run_names_step_and_time(kuka_fmu):
    """With saturation disabled (effort_limit <= 0) an absurd torque drives the state
    to overflow; the FMU's doStep reports the broken state, the plant raises
    FmuError naming the step and time, and refuses to go on until reset."""
    d = _generic_mapping(7, parameters={f"effort_limit[{i+1}]": 0.0 for i in range(7)})
    with FmuPlant(kuka_fmu, d) as p:
        p.reset(np.zeros(7))
        for _ in range(3):
            p.step(np.zeros(7))
        with pytest.raises(FmuError, match=r"step 3 from t = 0.006 s to 0.008 s failed; the run stops here: "
                                           r"fmi2DoStep \(t = 0.006 s, h = 0.002 s\) failed.*"
                                           r"FMU log: .*fmi2DoStep: t = 0.006"):
            p.step(np.full(7, 1e300))
        with pytest.raises(FmuError, match="failed earlier"):
            p.step(np.zeros(7))
        s = p.reset(np.zeros(7))  # a reset recovers
        assert_array_equal(s.q, np.zeros(7))
        p.step(np.zeros(7))


def test_reset_and_step_check_their_inputs(kuka_fmu):
    with arm_fmu_plant("kuka_iiwa", fmu_path=kuka_fmu) as p:
        with pytest.raises(PlantError, match="call reset"):
            p.step(np.zeros(7))
        with pytest.raises(PlantError, match=r"q0 has shape \(6,\)"):
            p.reset(np.zeros(6))
        with pytest.raises(PlantError, match="outside the position limits of joints \\['lbr_iiwa_joint_1'\\]"):
            p.reset(np.array([3.5, 0, 0, 0, 0, 0, 0]))
        p.reset(np.zeros(7))
        with pytest.raises(PlantError, match="not finite"):
            p.step(np.array([np.nan] + [0.0] * 6))


def test_fmu_without_initial_parameters_must_start_where_asked(kuka_fmu):
    d = _generic_mapping(7)
    del d["initial_position_parameters"]
    with FmuPlant(kuka_fmu, d) as p:
        p.reset(np.zeros(7))  # the FMU's own start is q = 0
        with pytest.raises(FmuError, match="map initial_position_parameters"):
            p.reset(np.full(7, 0.1))


def test_fmi3_variant_gives_the_same_samples_as_fmi2(kuka_fmu):
    """The FMI 3.0 interface of the same C core, through FmuPlant's FMI 3.0 path:
    bit-identical samples; fmpy's validator has no findings for it."""
    from fmpy.validation import validate_fmu

    fmu3 = build_arm_fmu("kuka_iiwa", fmi_version="3.0").fmu
    assert validate_fmu(str(fmu3)) == []
    rng = np.random.default_rng(5)
    taus = rng.uniform(-10, 10, (100, 7))
    q0 = np.array(get_robot("kuka_iiwa").q_initial)
    with arm_fmu_plant("kuka_iiwa", fmu_path=kuka_fmu, n_substeps=3, viscous=0.1) as p2:
        a = _run(p2, q0, taus)
    with arm_fmu_plant("kuka_iiwa", fmu_path=fmu3, n_substeps=3, viscous=0.1) as p3:
        assert p3.info.fmi_version == "3.0"
        # FMI 3.0 arrays: q is one Float64 of 7 elements, mapped through the names q[1] .. q[7]
        q3 = p3.info.variables["q"]
        assert (q3.type, q3.size, q3.causality) == ("Float64", 7, "output")
        assert "q[1]" not in p3.info.variables and p3.info.variable("q[3]").element == 2
        b = _run(p3, q0, taus)
        c = _run(p3, q0, taus)  # fmi3Reset path
    assert_array_equal(a, b)
    assert_array_equal(b, c)


def test_fmi3_dostep_failure_is_reported(tmp_path):
    fmu3 = build_arm_fmu("indy7", fmi_version="3.0").fmu
    d = _generic_mapping(6, parameters={f"effort_limit[{i+1}]": 0.0 for i in range(6)})
    with FmuPlant(fmu3, d) as p:
        p.reset(np.zeros(6))
        with pytest.raises(FmuError, match=r"step 0 from t = 0 s.*fmi3DoStep.*FMU log: .*fmi3DoStep: t = 0"):
            p.step(np.full(6, 1e300))


def test_from_config_builds_our_arm_or_a_mapped_user_fmu(kuka_fmu, tmp_path):
    import shutil

    with fmu_plant_from_config({"robot": "indy7", "viscous": 0.2, "n_substeps": 2}, dt=0.004) as p:
        assert p.n_joints == 6 and p.dt == 0.004
    user = tmp_path / "mine.fmu"
    shutil.copy(kuka_fmu, user)
    cfg = dict(_generic_mapping(7), path="mine.fmu")
    with fmu_plant_from_config(cfg, base_dir=tmp_path) as p:
        assert p.n_joints == 7 and p.joint_names[0] == "tau[1]"
        assert p.dt == 0.002  # the FMU's DefaultExperiment stepSize
    with pytest.raises(FmuError, match=r"unknown keys \['frictoin'\]"):
        fmu_plant_from_config({"robot": "indy7", "frictoin": 1.0})
    with pytest.raises(FmuError, match="give either robot"):
        fmu_plant_from_config({"torque_inputs": ["a"]})


@pytest.mark.parametrize("version", ["2.0", "3.0"])
def test_fmu_state_save_and_restore_through_the_chokepoint(version):
    """plant.fmi's get_state/set_state: restoring a saved state replays the same samples."""
    from smcspo.plant.fmi import FmuInstance, ValueAccess, read_fmu

    fmu = build_arm_fmu("indy7", fmi_version=version).fmu
    info = read_fmu(fmu)
    access = lambda *bs: ValueAccess(info, [info.variable(f"{b}[{i + 1}]") for b in bs for i in range(6)])  # noqa: E731
    inst = FmuInstance(info)
    try:
        inst.instantiate()
        inst.enter_initialization(0.0)
        access("q0").set(inst, np.full(6, 0.2))
        inst.exit_initialization()
        tau = np.array([5.0, -3.0, 2.0, 1.0, -1.0, 0.5])
        access("tau").set(inst, tau)
        inst.do_step(0.0, 0.002)
        blob = inst.get_state()
        outs = []
        for _ in range(2):
            for k in range(1, 11):
                inst.do_step(k * 0.002, 0.002)
            outs.append(access("q", "qd").get(inst))
            inst.set_state(blob)
        assert_array_equal(outs[0], outs[1])
        assert np.abs(outs[0][:6] - 0.2).max() > 1e-4
    finally:
        inst.free()
