"""Building FMUs from source: the generic builder, its cache and errors, our arm FMUs
as standard FMUs (fmpy's validator, fmpy's own master, a plain-C master).

The arm FMUs are built once per session (cached under build/, rebuilt only
when a source or a URDF changes).
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from smcspo.fmu.arm_plant import arm_fmu_plant
from smcspo.common.errors import FmuError
from smcspo.fmu import arm_build as fmu_build
from smcspo.fmu.arm_build import build_arm_fmu, build_fmu, fmi_headers_dir

from plant_helpers import one_input_model_description

ROBOTS = ("kuka_iiwa", "indy7")


@pytest.fixture(scope="session")
def arm_builds():
    return {r: build_arm_fmu(r) for r in ROBOTS}


@pytest.fixture(scope="session")
def arm_builds3():
    return {r: build_arm_fmu(r, fmi_version="3.0") for r in ROBOTS}


# A tiny FMI 2.0 co-simulation FMU source (x' = u, output y = x), for builder tests.
TINY_C = r"""
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"
typedef struct { double x, u; } S;
const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }
fmi2Component fmi2Instantiate(fmi2String n, fmi2Type t, fmi2String g, fmi2String l,
    const fmi2CallbackFunctions *cb, fmi2Boolean v, fmi2Boolean lo) { return calloc(1, sizeof(S)); }
void fmi2FreeInstance(fmi2Component c) { free(c); }
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean b) {
    S *s = (S *)c; s->x += h * s->u; return fmi2OK; }
"""
TINY_CMAKE = """cmake_minimum_required(VERSION 3.15)
project(tiny C)
add_library(${FMI_MODEL_IDENTIFIER} SHARED tiny.c)
target_include_directories(${FMI_MODEL_IDENTIFIER} PRIVATE ${FMI_HEADERS_DIR})
set_target_properties(${FMI_MODEL_IDENTIFIER} PROPERTIES PREFIX "")
"""
TINY_MD = one_input_model_description("tiny", "{00000000-0000-0000-0000-000000000001}", "CoSimulation", "u", 1)


def _tiny_source(tmp_path, c_text=TINY_C):
    src = tmp_path / "tiny"
    src.mkdir()
    (src / "tiny.c").write_text(c_text)
    (src / "CMakeLists.txt").write_text(TINY_CMAKE)
    (src / "modelDescription.xml").write_text(TINY_MD)
    return src


def test_generic_builder_packages_a_fmu_and_caches_it(tmp_path):
    src = _tiny_source(tmp_path)
    out, bdir = tmp_path / "out", tmp_path / "b"
    fmu = build_fmu(src, "tiny", out, build_dir=bdir)
    assert fmu == (out / "tiny.fmu").resolve()
    with zipfile.ZipFile(fmu) as zf:
        names = set(zf.namelist())
    assert names == {"modelDescription.xml", "binaries/linux64/tiny.so"}
    mtime = fmu.stat().st_mtime_ns
    assert build_fmu(src, "tiny", out, build_dir=bdir).stat().st_mtime_ns == mtime  # cache hit
    (src / "tiny.c").write_text(TINY_C + "\n/* changed */\n")
    assert build_fmu(src, "tiny", out, build_dir=bdir).stat().st_mtime_ns != mtime  # source changed


def test_builder_shows_the_compiler_error(tmp_path):
    src = _tiny_source(tmp_path, TINY_C + "\nint broken( { \n")
    with pytest.raises(FmuError, match=r"(?s)cmake build failed.*last lines of its output.*tiny.c:14:13: error") as exc:
        build_fmu(src, "tiny", tmp_path / "out", build_dir=tmp_path / "b")
    assert "tiny.c" in str(exc.value)


def test_builder_names_missing_toolchain(tmp_path, monkeypatch):
    src = _tiny_source(tmp_path)
    monkeypatch.setattr(fmu_build.shutil, "which", lambda name: None)
    with pytest.raises(FmuError, match=r"cmake.*not found.*apt-get install cmake gcc"):
        build_fmu(src, "tiny", tmp_path / "out", build_dir=tmp_path / "b")


def test_builder_rejects_bad_inputs(tmp_path):
    with pytest.raises(FmuError, match="no CMakeLists.txt"):
        build_fmu(tmp_path, "tiny", tmp_path / "out")
    src = _tiny_source(tmp_path)
    with pytest.raises(FmuError, match='does not declare modelIdentifier="other"'):
        build_fmu(src, "other", tmp_path / "out", build_dir=tmp_path / "b")
    with pytest.raises(FmuError, match="not a C identifier"):
        build_fmu(src, "bad-name", tmp_path / "out")
    with pytest.raises(FmuError, match="unknown robot 'ur5' for the arm FMU; known: kuka_iiwa, indy7"):
        build_arm_fmu("ur5")
    with pytest.raises(FmuError, match="fmi_version must be '2.0' or '3.0'"):
        build_arm_fmu("indy7", fmi_version="1.0")


@pytest.mark.parametrize("version", ["2.0", "3.0"])
@pytest.mark.parametrize("robot", ROBOTS)
def test_arm_fmu_is_a_valid_standard_fmu(arm_builds, arm_builds3, robot, version):
    from fmpy.validation import validate_fmu

    fmu = (arm_builds if version == "2.0" else arm_builds3)[robot].fmu
    stem, folder = (f"{robot}_arm", "linux64") if version == "2.0" else (f"{robot}_arm_fmi3", "x86_64-linux")
    assert fmu.name == f"{stem}.fmu"
    assert validate_fmu(str(fmu)) == []
    with zipfile.ZipFile(fmu) as zf:
        assert f"binaries/{folder}/{stem}.so" in zf.namelist()
    # the command-line validator too (what a user would run)
    proc = subprocess.run([sys.executable, "-m", "fmpy.cli", "validate", str(fmu)],
                          capture_output=True, text=True, check=False)
    assert proc.returncode == 0 and "No problems found" in proc.stdout, proc.stdout + proc.stderr


def test_arm_fmu_links_only_libc_and_libm(arm_builds, tmp_path):
    if shutil.which("readelf") is None:
        pytest.skip("readelf not available")
    with zipfile.ZipFile(arm_builds["kuka_iiwa"].fmu) as zf:
        zf.extract("binaries/linux64/kuka_iiwa_arm.so", tmp_path)
    out = subprocess.run(["readelf", "-d", str(tmp_path / "binaries/linux64/kuka_iiwa_arm.so")],
                         capture_output=True, text=True, check=True).stdout
    needed = sorted(line.split("[")[1].rstrip("]") for line in out.splitlines() if "(NEEDED)" in line)
    assert set(needed) <= {"libc.so.6", "libm.so.6"}, needed


@pytest.mark.parametrize("version", ["2.0", "3.0"])
def test_fmpy_simulate_runs_the_arm_fmu_as_master(arm_builds, arm_builds3, version):
    """fmpy's own co-simulation master (not our adapter) runs it; held torque = gravity at q0
    keeps the arm at rest, so q stays at q0 to integration round-off (1e-9 rad)."""
    from fmpy import simulate_fmu

    from smcspo.plant.robots import get_robot
    r = get_robot("kuka_iiwa")
    lib = _dyn(arm_builds["kuka_iiwa"].dynamics_lib)
    q0 = np.array(r.q_initial)
    g = np.zeros(7)
    lib.arm_rnea(q0, np.zeros(7), np.zeros(7), np.array([0.0, 0.0, -9.81]), g)
    fmu = (arm_builds if version == "2.0" else arm_builds3)["kuka_iiwa"].fmu
    if version == "2.0":  # scalars q[1] .. q[7]
        start = {f"q0[{i+1}]": q0[i] for i in range(7)}
        start.update({f"tau[{i+1}]": g[i] for i in range(7)})
        res = simulate_fmu(str(fmu), stop_time=0.2, step_size=0.002,
                           start_values=start, output=[f"q[{i+1}]" for i in range(7)], validate=True)
        q = np.column_stack([res[f"q[{i+1}]"] for i in range(7)])
    else:  # FMI 3.0: one Float64 array per block
        res = simulate_fmu(str(fmu), stop_time=0.2, step_size=0.002,
                           start_values={"q0": q0, "tau": g}, output=["q"], validate=True)
        q = np.asarray(res["q"])
    assert q.shape[0] == 101
    assert_allclose(q, np.broadcast_to(q0, q.shape), rtol=0, atol=1e-9)


def _dyn(path):
    import ctypes

    lib = ctypes.CDLL(str(path))
    P = np.ctypeslib.ndpointer(np.float64, flags="C_CONTIGUOUS")
    lib.arm_rnea.argtypes = [P, P, P, P, P]
    lib.arm_rnea.restype = None
    return lib


def test_plain_c_master_runs_the_fmu_outside_fmpy(arm_builds, tmp_path):
    """A 60-line C master (dlopen + the FMI 2.0 C API, no fmpy) gets bit-identical
    results to FmuPlant for the same inputs."""
    from fmpy import read_model_description

    if shutil.which("gcc") is None:
        pytest.skip("gcc not available")
    exe = tmp_path / "master"
    subprocess.run(["gcc", "-O1", "-I", str(fmi_headers_dir()), str(Path(__file__).parent / "data" / "fmi2_master.c"),
                    "-o", str(exe), "-ldl"], check=True, capture_output=True)
    fmu = arm_builds["indy7"].fmu
    unz = tmp_path / "unz"
    with zipfile.ZipFile(fmu) as zf:
        zf.extractall(unz)
    guid = read_model_description(str(fmu)).guid
    rng = np.random.default_rng(7)
    q0 = rng.uniform(-0.5, 0.5, 6)
    tau = rng.uniform(-5.0, 5.0, 6)
    steps = 100
    args = [str(exe), str(unz / "binaries/linux64/indy7_arm.so"), guid, (unz / "resources").as_uri(), "6",
            str(steps), "0.002"] + [repr(float(x)) for x in q0] + [repr(float(x)) for x in tau]
    proc = subprocess.run(args, capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    numbers = np.array([float(x) for x in lines if " " not in x])
    assert numbers.shape == (24,), proc.stdout
    init_out, c_out = numbers[:12], numbers[12:]
    # in Initialization Mode the outputs are already the start values (a master may read them there)
    assert_array_equal(init_out, np.concatenate([q0, np.zeros(6)]))
    with arm_fmu_plant("indy7", dt=0.002, fmu_path=fmu) as plant:
        plant.reset(q0, np.zeros(6))
        for _ in range(steps):
            s = plant.step(tau)
    assert_array_equal(c_out, np.concatenate([s.q, s.qd]))
    assert np.abs(s.q - q0).max() > 1e-2  # it did move
    # life-cycle calls in a wrong state: fmi2Error (3) and a log message naming the call and the state
    status = dict(line.split() for line in lines if " " in line)
    assert status == {"fmi2EnterInitializationMode-again": "3", "fmi2SetupExperiment-after-init": "3",
                      "fmi2Terminate-again": "3", "fmi2DoStep-after-terminate": "3"}, proc.stdout
    for needle in ("fmi2EnterInitializationMode: only allowed in the instantiated state (the instance is "
                   "initialization mode", "fmi2SetupExperiment: only allowed in the instantiated state",
                   "fmi2Terminate: only allowed in step mode, after initialization (the instance is terminated)",
                   "fmi2DoStep: only allowed in step mode, after initialization (the instance is terminated)"):
        assert needle in proc.stderr, proc.stderr


def test_cli_fmu_build_and_check(arm_builds, capsys):
    from smcspo.orchestrator.commands.cli import main

    assert main(["fmu", "build", "--robot", "indy7"]) == 0
    assert capsys.readouterr().out.strip() == str(arm_builds["indy7"].fmu)
    assert main(["fmu", "check", str(arm_builds["indy7"].fmu)]) == 0
    assert "no problems" in capsys.readouterr().out


@pytest.mark.parametrize("version", ["2.0", "3.0"])
def test_arm_fmu_initial_unknowns_are_consistent_in_initialization_mode(arm_builds, arm_builds3, version):
    """A master may read the InitialUnknowns (q, qd, qdd, tau_applied) in Initialization Mode:
    they are the start values there, equal to what the FMU reports after leaving it; a
    life-cycle call in a wrong state fails with the FMU's message."""
    from smcspo.plant.fmi import FmuInstance, ValueAccess, read_fmu

    fmu = (arm_builds if version == "2.0" else arm_builds3)["indy7"].fmu
    info = read_fmu(fmu, validate=False)
    access = lambda *bs: ValueAccess(info, [info.variable(f"{b}[{i + 1}]") for b in bs for i in range(6)])  # noqa: E731
    q0 = [0.3, -0.2, 0.4, 0.1, -0.5, 0.2]
    qd0 = [0.1, 0.0, -0.1, 0.2, 0.0, 0.05]
    tau = [0.0, 1e6, -1e6, 1.0, 0.0, 0.0]  # two beyond the effort limits
    inst = FmuInstance(info, instance_name="init")
    try:
        inst.instantiate()
        inst.enter_initialization(0.0)
        assert_array_equal(access("q").get(inst), np.zeros(6))  # q0's start values, before they are set
        access("q0", "qd0", "tau").set(inst, q0 + qd0 + tau)
        init = {b: access(b).get(inst) for b in ("q", "qd", "qdd", "tau_applied")}
        assert_array_equal(init["q"], q0)
        assert_array_equal(init["qd"], qd0)
        limit = access("effort_limit").get(inst)
        assert_array_equal(init["tau_applied"], [0.0, limit[1], -limit[2], 1.0, 0.0, 0.0])
        inst.exit_initialization()
        for b, values in init.items():  # qdd too: computed from the same state and torque
            assert_array_equal(access(b).get(inst), values, err_msg=b)
        inst.do_step(0.0, 0.002)
        inst.terminate()
        name = "fmi2" if version == "2.0" else "fmi3"
        with pytest.raises(FmuError, match=rf"{name}Terminate: only allowed in step mode.*is terminated"):
            inst.terminate()
        with pytest.raises(FmuError, match=rf"{name}DoStep: only allowed in step mode.*is terminated"):
            inst.do_step(0.002, 0.002)
    finally:
        inst.free()
