"""Our FMUs in co-simulation masters we did not write: OSP libcosim (libcosimpy) and ecos (ecospy).

The closed loop of the paper's simulation (``paper-sim``: KUKA iiwa with
armature, shared extremum seeking driven by joint 2's cost, a cubic move),
plant = our arm FMU, controller = our controller FMU, run

- by our runtime, in-process, with ``--delay 1`` (the plant applies
  ``tau_{k-1}`` over ``[t_k, t_{k+1}]``): the reference;
- by libcosim and by ecos, fixed-step Jacobi masters (every FMU steps from the
  values of ``t_k``, which is that delay), with the reference set on the
  controller before each step (a master's override), and from the SSP package
  ``smcspo ssp export`` writes (the reference is then our reference FMU);
- by our runtime from that SSP package (``smcspo run --ssp``);
- by ecos from the package of the FMI 3.0 scalars variant (``--variant fmi3-scalars``);
- by a plain Gauss-Seidel master over fmpy: controller first is our ``--delay 0`` run.

Every joint must agree with the reference run to 1e-9 deg over the whole run.
Nothing of ours runs inside the third-party masters: they load the .fmu files.

ecos: ecospy's ``libecosc.so`` needs ``libtbb.so.12``, which the ecospy wheel
does not ship. ``pip install tbb`` puts it in ``<sys.prefix>/lib``; either
start Python with ``LD_LIBRARY_PATH=<sys.prefix>/lib`` or, as :func:`_ecospy`
does, load it with ctypes (RTLD_GLOBAL) before importing ecospy. Where that
fails the ecos tests are skipped with the reason.
"""

from __future__ import annotations

import ctypes
import os
import sys

import numpy as np
import pytest

from smcspo.common.errors import FmuError

DURATION = 3.0   # s: 1 s hold + 2 s of the 5 s move (the reference moves, lambda_d adapts)
TOL_DEG = 1e-9
OVERRIDES = ['plant.kind="fmu"', 'controller.implementation="fmu"', "runtime.actuation_delay_steps=1",
             f"time.duration={DURATION}"]


def _libcosim():
    try:
        from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    except ImportError as exc:  # pragma: no cover - depends on the environment
        pytest.skip(f"libcosimpy not installed ({exc}); it is a [test] dependency (a cp311 wheel)")
    log_output_level(CosimLogLevel.WARNING)
    from libcosimpy import CosimExecution, CosimManipulator, CosimObserver, CosimSlave
    return CosimExecution.CosimExecution, CosimSlave.CosimLocalSlave, CosimManipulator.CosimManipulator, \
        CosimObserver.CosimObserver


def _ecospy():
    """Import ecospy after making libtbb.so.12 (pip package ``tbb``) loadable; skip with the reason if not."""
    tbb = os.path.join(sys.prefix, "lib", "libtbb.so.12")
    try:
        if os.path.isfile(tbb):
            ctypes.CDLL(tbb, mode=ctypes.RTLD_GLOBAL)
        from ecospy.EcosSimulation import EcosSimulation
        from ecospy.EcosSimulationStructure import EcosSimulationStructure
        from ecospy.lib import EcosLib
    except (ImportError, OSError) as exc:
        pytest.skip(f"ecos unavailable ({exc}); needs pip install ecospy==0.7.2 tbb "
                    "(libtbb.so.12 preloaded or on LD_LIBRARY_PATH)")
    EcosLib.set_log_level("warn")
    return EcosSimulation, EcosSimulationStructure


@pytest.fixture(scope="module")
def scenario():
    from smcspo.orchestrator.runtime.scenario import load_scenario

    return load_scenario("paper-sim", OVERRIDES)


@pytest.fixture(scope="module")
def runtime_run(scenario):
    """Our runtime's ``--delay 1`` run: q(t_k) of every step, shape (steps, n)."""
    from smcspo.orchestrator.runtime.runs import run_in_process_scenario

    res = run_in_process_scenario(scenario, "masters-reference")
    assert res.ok, res.error
    return res


@pytest.fixture(scope="module")
def loop(scenario):
    from smcspo.orchestrator.commands.ssp import loop_from_scenario

    return loop_from_scenario(scenario)


@pytest.fixture(scope="module")
def ssp_file(loop, tmp_path_factory):
    from smcspo.fmu.ssp import write_ssp

    return write_ssp(tmp_path_factory.mktemp("ssp") / "paper-sim.ssp", loop)


def _check(q, runtime_run, scenario, who):
    ref = runtime_run.q
    assert q.shape == ref.shape, (who, q.shape, ref.shape)
    err = np.rad2deg(np.abs(q - ref)).max(axis=0)
    assert (err <= TOL_DEG).all(), f"{who}: max |q - q_runtime| per joint = {err} deg"
    # a run worth comparing: joint 2 left the start by the move, and shared ES changed lambda_d
    assert np.rad2deg(abs(ref[-1, 1] - scenario.q0[1])) > 5.0
    assert np.ptp(runtime_run.lambda_d[:, 1]) > 2 * scenario.controller_config().alpha


def _values(loop, role):
    """Parameter values with their kinds, for a master's initial-value calls."""
    for name, value in loop.components[role].parameters.items():
        kind = "bool" if isinstance(value, bool) else "int" if isinstance(value, int) else "real"
        yield name, kind, value


def test_libcosim_runs_the_loop_like_our_runtime_with_delay_1(scenario, loop, runtime_run, capfd):
    Execution, LocalSlave, Manipulator, Observer = _libcosim()
    from smcspo.fmu.ssp import CONTROLLER, PLANT

    n, dt = scenario.n_joints, scenario.dt
    ex = Execution.from_step_size(int(round(dt * 1e9)))
    ip = ex.add_local_slave(LocalSlave(fmu_path=str(loop.components[PLANT].fmu), instance_name="plant"))
    ic = ex.add_local_slave(LocalSlave(fmu_path=str(loop.components[CONTROLLER].fmu), instance_name="controller"))
    vr = {i: {v.name.decode(): v.reference for v in ex.slave_variables(i)} for i in (ip, ic)}
    for index, role in ((ip, PLANT), (ic, CONTROLLER)):
        for name, kind, value in _values(loop, role):
            {"real": ex.real_initial_value, "int": ex.integer_initial_value,
             "bool": ex.boolean_initial_value}[kind](index, vr[index][name], value)
    for j in range(1, n + 1):
        ex.connect_real_variables(ip, vr[ip][f"q[{j}]"], ic, vr[ic][f"q[{j}]"])
        ex.connect_real_variables(ip, vr[ip][f"qd[{j}]"], ic, vr[ic][f"qd[{j}]"])
        ex.connect_real_variables(ic, vr[ic][f"tau[{j}]"], ip, vr[ip][f"tau[{j}]"])
    traj = scenario.build_trajectory()
    ref_vr = [vr[ic][f"{b}[{j}]"] for b in ("q_ref", "qd_ref", "qdd_ref") for j in range(1, n + 1)]
    for r, x in zip(ref_vr, np.concatenate(traj.sample(0.0))):  # the reference at t_0, for initialization
        ex.real_initial_value(ic, r, float(x))
    man = Manipulator.create_override()
    ex.add_manipulator(man)
    obs = Observer.create_last_value()
    ex.add_observer(obs)
    q_vr = [vr[ip][f"q[{j}]"] for j in range(1, n + 1)]
    q = []
    for k in range(scenario.n_steps):
        man.slave_real_values(ic, ref_vr, [float(x) for x in np.concatenate(traj.sample(k * dt))])
        ex.step(1)
        q.append(obs.last_real_values(ip, q_vr))  # q(t_{k+1})
    q = np.vstack([np.asarray(scenario.q0), np.array(q[:-1])])
    err = capfd.readouterr().err
    assert "not supported" not in err and "ignored" not in err, err  # every variable was settable
    _check(q, runtime_run, scenario, "libcosim")


def test_ecos_runs_the_loop_like_our_runtime_with_delay_1(scenario, loop, runtime_run):
    EcosSimulation, EcosSimulationStructure = _ecospy()
    from smcspo.fmu.ssp import CONTROLLER, PLANT

    n, dt = scenario.n_joints, scenario.dt
    traj = scenario.build_trajectory()
    with EcosSimulationStructure() as ss:
        ss.add_model("plant", str(loop.components[PLANT].fmu))
        ss.add_model("controller", str(loop.components[CONTROLLER].fmu))
        for j in range(1, n + 1):
            ss.make_real_connection(f"plant::q[{j}]", f"controller::q[{j}]")
            ss.make_real_connection(f"plant::qd[{j}]", f"controller::qd[{j}]")
            ss.make_real_connection(f"controller::tau[{j}]", f"plant::tau[{j}]")
        values = {f"{role}::{name}": value for role in (PLANT, CONTROLLER) for name, _, value in _values(loop, role)}
        for b, arr in zip(("q_ref", "qd_ref", "qdd_ref"), traj.sample(0.0)):
            values.update({f"controller::{b}[{j + 1}]": float(arr[j]) for j in range(n)})
        ss.add_parameter_set("init", values)
        with EcosSimulation(structure=ss, step_size=dt) as sim:
            sim.init(parameter_set="init")
            q = []
            for k in range(scenario.n_steps):
                q.append([sim.get_real(f"plant::q[{j + 1}]") for j in range(n)])
                for b, arr in zip(("q_ref", "qd_ref", "qdd_ref"), traj.sample(k * dt)):
                    for j in range(n):
                        sim.set_real(f"controller::{b}[{j + 1}]", float(arr[j]))
                sim.step()
            sim.terminate()
    _check(np.array(q), runtime_run, scenario, "ecos")


def test_the_ssp_package_runs_unchanged_in_libcosim(scenario, ssp_file, runtime_run, capfd):
    Execution, _, _, Observer = _libcosim()

    ex = Execution.from_ssp_file(str(ssp_file))  # step size from the package's annotation
    obs = Observer.create_last_value()
    ex.add_observer(obs)
    index = {s.name.decode(): s.index for s in ex.slave_infos()}
    assert set(index) == {"plant", "controller", "reference"}
    ip = index["plant"]
    names = {v.name.decode(): v.reference for v in ex.slave_variables(ip)}
    q_vr = [names[f"q[{j}]"] for j in range(1, scenario.n_joints + 1)]
    q = [list(scenario.q0)]
    for _ in range(scenario.n_steps - 1):
        ex.step(1)
        q.append(obs.last_real_values(ip, q_vr))
    err = capfd.readouterr().err
    assert "SSP parameter set" not in err, err  # libcosim only warns when a parameter does not apply
    _check(np.array(q), runtime_run, scenario, "libcosim (SSP)")


def test_the_ssp_package_runs_unchanged_in_ecos(scenario, ssp_file, runtime_run):
    EcosSimulation, _ = _ecospy()
    _check(_ecos_q(EcosSimulation, ssp_file, scenario, "plant::q[{}]"), runtime_run, scenario, "ecos (SSP)")


def _ecos_q(EcosSimulation, ssp, scenario, name: str) -> np.ndarray:
    """The plant's q (rad, (n_steps, n)) through the run of the SSP package ``ssp`` in ecos; ``name``
    formats the 1-based joint number into the variable's name."""
    from smcspo.fmu.ssp import PARAMETER_SET

    with EcosSimulation(ssp_path=str(ssp), step_size=scenario.dt) as sim:
        sim.init(parameter_set=PARAMETER_SET)  # ecos applies a parameter set only when named
        q = []
        for _ in range(scenario.n_steps):
            q.append([sim.get_real(name.format(j + 1)) for j in range(scenario.n_joints)])
            sim.step()
        sim.terminate()
    return np.array(q)


def test_run_ssp_is_our_runtime_with_delay_1(ssp_file, runtime_run, capsys):
    """``smcspo run --ssp`` runs the package's FMUs and values: the reference run, bit for bit."""
    import json

    from smcspo.orchestrator.commands.cli import main

    assert main(["run", "--ssp", str(ssp_file), "--in-process", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["steps"] == runtime_run.steps
    assert summary["trajectory_sha256"] == runtime_run.trajectory_sha256()


def test_run_ssp_refuses_the_fmi3_variant_with_the_reason(scenario, tmp_path, capsys):
    from smcspo.fmu.ssp import write_ssp
    from smcspo.orchestrator.commands.cli import main
    from smcspo.orchestrator.commands.ssp import loop_from_scenario

    ssp = write_ssp(tmp_path / "v3.ssp", loop_from_scenario(scenario, "fmi3-scalars"))
    assert main(["run", "--ssp", str(ssp), "--in-process"]) == 2
    assert "smcspo_controller_fmi3_scalars" in capsys.readouterr().err


def test_an_ssp_of_another_shape_is_refused_with_the_reason(ssp_file, tmp_path, capsys):
    import zipfile

    from smcspo.fmu.ssp import SSD_NAME, read_ssp
    from smcspo.orchestrator.commands.cli import main

    broken = tmp_path / "broken.ssp"
    with zipfile.ZipFile(ssp_file) as src, zipfile.ZipFile(broken, "w") as dst:
        for item in src.namelist():
            data = src.read(item)
            if item == SSD_NAME:  # cut the controller -> plant torque of joint 3
                data = data.replace(b'<ssd:Connection startElement="controller" startConnector="tau[3]" '
                                    b'endElement="plant" endConnector="tau[3]"/>', b"")
            dst.writestr(item, data)
    with pytest.raises(FmuError, match=r"not the closed loop.*missing: \[\('controller', 'tau\[3\]'"):
        read_ssp(broken, tmp_path / "x")
    assert main(["run", "--ssp", str(broken), "--in-process"]) == 2
    assert "not the closed loop" in capsys.readouterr().err
    not_zip = tmp_path / "plain.ssp"
    not_zip.write_text("hello")
    with pytest.raises(FmuError, match="not an SSP package"):
        read_ssp(not_zip, tmp_path / "y")


def test_ssp_export_command_and_its_errors(tmp_path, capsys):
    import zipfile

    from smcspo.fmu.ssp import SSD_NAME
    from smcspo.orchestrator.commands.cli import main

    out = tmp_path / "default.ssp"
    assert main(["ssp", "export", "default", str(out), "--robot", "indy7", "--duration", "0.1"]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    with zipfile.ZipFile(out) as zf:
        assert set(zf.namelist()) == {SSD_NAME, "resources/plant.fmu", "resources/controller.fmu",
                                      "resources/reference.fmu"}
        ssd = zf.read(SSD_NAME)
        assert b'<ssv:Parameter name="n_joints"><ssv:Integer value="6"/>' in ssd
        # OMSimulator takes the system's master from this annotation and wants identifier names
        assert b'<oms:FixedStepMaster description="oms-ma" stepSize="0.002"/>' in ssd
        assert b'<ssd:System name="default" ' in ssd and b"FMU variant: FMI 2.0" in ssd
    out3 = tmp_path / "default3.ssp"
    assert main(["ssp", "export", "paper-sim", str(out3), "--duration", "0.1", "--variant", "fmi3-scalars"]) == 0
    with zipfile.ZipFile(out3) as zf:
        ssd = zf.read(SSD_NAME)
        assert b'<ssd:System name="paper_sim" ' in ssd and b"FMU variant: FMI 3.0 with scalar variables" in ssd
        assert b'startConnector="tau_7" endElement="plant" endConnector="tau_7"' in ssd
        assert b'<ssv:Parameter name="J_2">' in ssd and b'<ssv:Parameter name="armature_2">' in ssd
    assert main(["ssp", "export", "default", str(tmp_path / "x.zip")]) == 2
    assert "must end in .ssp" in capsys.readouterr().err
    assert main(["ssp", "export", "fake", str(tmp_path / "f.ssp")]) == 2
    assert "the fake plant is not an FMU" in capsys.readouterr().err
    assert not (tmp_path / "f.ssp").exists()


def test_the_fmi3_scalars_ssp_runs_unchanged_in_ecos(scenario, runtime_run, tmp_path):
    """``smcspo ssp export --variant fmi3-scalars``: the FMI 3.0 plant and controller with scalar
    variables (``q_1`` ...), which ecos addresses (it cannot address FMI 3.0 array elements)."""
    EcosSimulation, _ = _ecospy()
    from smcspo.fmu.ssp import write_ssp
    from smcspo.orchestrator.commands.ssp import loop_from_scenario

    ssp = write_ssp(tmp_path / "paper-sim-fmi3.ssp", loop_from_scenario(scenario, "fmi3-scalars"))
    _check(_ecos_q(EcosSimulation, ssp, scenario, "plant::q_{}"), runtime_run, scenario, "ecos (SSP, FMI 3.0 scalars)")


class _Fmu2:
    """One FMU of the loop under fmpy's FMU2Slave, with the package's parameter values set."""

    def __init__(self, comp, tmp):
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave

        md = read_model_description(str(comp.fmu))
        self.vr = {v.name: (v.valueReference, v.type) for v in md.modelVariables}
        self.f = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(comp.fmu), unzipdir=str(tmp / comp.name)),
                           modelIdentifier=md.coSimulation.modelIdentifier, instanceName=comp.name)
        self.f.instantiate()
        self.f.setupExperiment(startTime=0.0)
        self.f.enterInitializationMode()
        for name, value in comp.parameters.items():
            vr, kind = self.vr[name]
            {"Real": self.f.setReal, "Integer": self.f.setInteger, "Boolean": self.f.setBoolean}[kind]([vr], [value])

    def get(self, names):
        return self.f.getReal([self.vr[x][0] for x in names])

    def set(self, names, values):
        self.f.setReal([self.vr[x][0] for x in names], list(values))


def _gauss_seidel(loop, n_steps, order, tmp):
    """A plain master: the FMUs step one after the other in ``order`` ("C", "P", "R"), each with its
    inputs set from the latest outputs right before its step; q(t_k) of every step."""
    from smcspo.fmu.ssp import CONTROLLER, PLANT, REFERENCE

    n, dt = loop.n_joints, loop.dt
    fmus = {r: _Fmu2(loop.components[r], tmp) for r in (PLANT, CONTROLLER, REFERENCE)}
    P, C, R = fmus[PLANT], fmus[CONTROLLER], fmus[REFERENCE]
    q_names = [f"{b}[{j}]" for b in ("q", "qd") for j in range(1, n + 1)]
    ref_names = [f"{b}[{j}]" for b in ("q_ref", "qd_ref", "qdd_ref") for j in range(1, n + 1)]
    tau_names = [f"tau[{j}]" for j in range(1, n + 1)]
    feed = {"C": lambda: (C.set(ref_names, R.get(ref_names)), C.set(q_names, P.get(q_names))),
            "P": lambda: P.set(tau_names, C.get(tau_names)), "R": lambda: None}
    by = {"C": C, "P": P, "R": R}
    try:
        feed["C"](), feed["P"]()   # initialization: the loop's values of t_0
        for f in fmus.values():
            f.f.exitInitializationMode()
        q = [P.get(q_names[:n])]
        for k in range(n_steps - 1):
            for name in order:
                feed[name]()
                by[name].f.doStep(currentCommunicationPoint=k * dt, communicationStepSize=dt)
            q.append(P.get(q_names[:n]))
    finally:
        for f in fmus.values():
            f.f.freeInstance()
    return np.array(q)


@pytest.mark.slow
def test_step_order_of_a_gauss_seidel_master(scenario, loop, runtime_run, tmp_path):
    """docs/fmi.md, "Step order and delay": controller first is our --delay 0 bit for bit; plant
    first is not the one-step delay (it stays near --delay 0, the controller's clock one sample behind)."""
    from smcspo.orchestrator.runtime.runs import run_in_process_scenario
    from smcspo.orchestrator.runtime.scenario import load_scenario

    delay0 = load_scenario("paper-sim",
                           [o for o in OVERRIDES if "delay" not in o] + ["runtime.actuation_delay_steps=0"])
    run0 = run_in_process_scenario(delay0, "gauss-seidel-reference")
    assert run0.ok, run0.error
    controller_first = _gauss_seidel(loop, scenario.n_steps, "CPR", tmp_path / "cpr")
    np.testing.assert_array_equal(controller_first, run0.q)
    plant_first = _gauss_seidel(loop, scenario.n_steps, "PRC", tmp_path / "prc")
    to0 = np.rad2deg(np.abs(plant_first - run0.q)).max()
    to1 = np.rad2deg(np.abs(plant_first - runtime_run.q)).max()
    assert 1e-6 < to0 < 0.01 < to1, (to0, to1)
