"""Our in-process runtime against other FMI masters on the same two FMUs (``smcspo bench``).

The closed loop of our arm FMU (plant) and our SMCSPO controller FMU, the
scenario's parameters, ``dt`` and steps, three masters measured alternately in
one process (figures are steps per second of simulated steps; FMU loading and
initialisation are outside the timed part of each):

- ``inprocess``: ``smcspo run --in-process --plant fmu --controller fmu``
  (:func:`orchestrator.runtime.runs.run_in_process_scenario`, the fast path,
  every check and every step's record);
- ``fmpy_loop``: the plainest Python master a user writes with fmpy: two
  ``FMU2Slave`` instances, per step ``setReal`` of the controller's inputs
  (``q``, ``qd`` and the reference), ``doStep``, ``getReal`` of ``tau``,
  ``setReal`` of the plant's torques, ``doStep``, ``getReal`` of ``q``,
  ``qd``, each by value-reference list; nothing checked or recorded. Its
  trajectory is compared with ours (``fmpy_loop_trajectory_equal``: the same
  Gauss-Seidel exchange, so it should be bit-identical);
- ``libcosim``: OSP libcosim (``libcosimpy``, installed by the ``bench``
  extra) with the same two FMUs connected output to input and one
  ``step(n)`` call; its fixed-step algorithm is Jacobi (both FMUs step in
  parallel on the previous outputs) and the reference is held at ``q0``, so
  it is a speed peer only. ``None`` where libcosimpy is not installed.

Each figure comes twice: steps per wall-clock second (``*_steps_per_s``) and
steps per CPU second of this process (``*_cpu_steps_per_s``, CPU time of all
its threads): on a machine shared with other jobs the wall-clock figures move
with the load, the CPU ones much less.

This module drives fmpy and libcosim directly on purpose: it measures those
masters, not ours (our runtime reaches FMUs only through :mod:`plant.fmi`).
"""

from __future__ import annotations

import statistics
import time
import uuid

import numpy as np


def spread(values) -> dict:
    """``{min, median, max}`` of repeated measurements (NaNs dropped; all None if none is left)."""
    v = [float(x) for x in values if x is not None and np.isfinite(x)]
    if not v:
        return {"min": None, "median": None, "max": None}
    return {"min": min(v), "median": statistics.median(v), "max": max(v)}


def _ratio(a, b):
    return None if a is None or b is None or not b else a / b


class _FmuLoopSetup:
    """Paths, start values and value references of the scenario's two FMUs (read, not run)."""

    def __init__(self, scn):
        from smcspo.fmu.controller_fmu import build_controller_fmu, fmu_parameters
        from smcspo.plant.fmi import read_fmu

        plant = scn.build_plant()
        try:
            self.plant_info = plant.info
            m = plant.mapping
            effort = plant.effort_limits
        finally:
            plant.close()
        self.n = n = scn.n_joints
        self.dt, self.n_steps = scn.dt, scn.n_steps
        self.q0, self.qd0 = np.asarray(scn.q0, float), np.asarray(scn.qd0, float)
        pvar = self.plant_info.variable
        starts = [(pvar(k), v) for k, v in m.parameters.items()]
        for names, values in ((m.initial_position_parameters, self.q0), (m.initial_velocity_parameters, self.qd0)):
            starts += [(pvar(s), float(x)) for s, x in zip(names or (), values)]
        self.plant_starts = starts
        self.p_tau = [pvar(s).value_reference for s in m.torque_inputs]
        self.p_out = [pvar(s).value_reference for s in m.position_outputs + m.velocity_outputs]
        self.effort = effort
        cfg = scn.controller_config()
        self.ctrl_info = read_fmu(build_controller_fmu(), validate=False)
        cvar = self.ctrl_info.variable
        self.ctrl_starts = [(cvar(k), v) for k, v in fmu_parameters(cfg).items()]
        self.c_in = {a: [cvar(f"{a}[{j + 1}]").value_reference for j in range(n)]
                     for a in ("q", "qd", "q_ref", "qd_ref", "qdd_ref")}
        self.c_tau = [cvar(f"tau[{j + 1}]").value_reference for j in range(n)]
        self.refs = scn.build_trajectory().sample_many(np.arange(self.n_steps) * self.dt)


def _set_start(set_real, set_int, set_bool, var, value) -> None:
    if var.type in ("Real", "Float64"):
        set_real([var.value_reference], [float(value)])
    elif var.type == "Boolean":
        set_bool([var.value_reference], [bool(value)])
    else:
        set_int([var.value_reference], [int(value)])


def fmpy_loop(setup: _FmuLoopSetup) -> tuple[float, float, np.ndarray]:
    """The plain fmpy master over the two FMUs; return (steps per wall s, per CPU s, q of every step)."""
    import shutil

    from fmpy import extract
    from fmpy.fmi2 import FMU2Slave

    slaves, dirs = [], []
    try:
        for info, starts, name in ((setup.plant_info, setup.plant_starts, "plant"),
                                   (setup.ctrl_info, setup.ctrl_starts, "controller")):
            d = extract(str(info.path))
            dirs.append(d)
            s = FMU2Slave(guid=info.guid, unzipDirectory=d, modelIdentifier=info.model_identifier,
                          instanceName=name)
            s.instantiate()
            slaves.append(s)
            s.setupExperiment(startTime=0.0)
            s.enterInitializationMode()
            for var, value in starts:
                _set_start(s.setReal, s.setInteger, s.setBoolean, var, value)
            if name == "plant":
                s.setReal(setup.p_tau, [0.0] * setup.n)
            s.exitInitializationMode()
        ps, cs = slaves
        n, N, dt = setup.n, setup.n_steps, setup.dt
        c_in = setup.c_in["q"] + setup.c_in["qd"] + setup.c_in["q_ref"] + setup.c_in["qd_ref"] + setup.c_in["qdd_ref"]
        refs = [r.reshape(-1).tolist() for r in setup.refs]
        c_tau, p_tau, p_out = setup.c_tau, setup.p_tau, setup.p_out
        Q = [None] * N
        x = ps.getReal(p_out)
        c0, t0 = time.process_time(), time.perf_counter()
        for k in range(N):
            t = k * dt
            Q[k] = x
            cs.setReal(c_in, x + refs[k])
            cs.doStep(t, dt)
            tau = cs.getReal(c_tau)
            ps.setReal(p_tau, tau)
            ps.doStep(t, dt)
            x = ps.getReal(p_out)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        q = np.array(Q)[:, :n]
        return N / wall, N / cpu, q
    finally:
        for s in slaves:
            try:
                s.terminate()
                s.freeInstance()
            except Exception:  # noqa: BLE001 - best effort
                pass
        for d in dirs:
            shutil.rmtree(d, ignore_errors=True)


def libcosim_available() -> bool:
    try:
        import libcosimpy.CosimExecution  # noqa: F401
    except Exception:  # noqa: BLE001 - not installed, or its library does not load
        return False
    return True


def libcosim_loop(setup: _FmuLoopSetup) -> tuple[float, float]:
    """OSP libcosim over the two FMUs, one ``step(n_steps)``; return (steps per wall s, per CPU s)."""
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.ERROR)  # its default prints every FMI call it makes
    ex = CosimExecution.from_step_size(step_size=int(round(setup.dt * 1e9)))
    idx = {}
    for info, starts, name in ((setup.plant_info, setup.plant_starts, "plant"),
                               (setup.ctrl_info, setup.ctrl_starts, "controller")):
        i = ex.add_local_slave(CosimLocalSlave(fmu_path=str(info.path), instance_name=name))
        if i < 0:
            raise RuntimeError(f"libcosim could not load {info.path}")
        idx[name] = i
        for var, value in starts:
            _set_start(lambda vr, v, i=i: ex.real_initial_value(i, vr[0], v[0]),
                       lambda vr, v, i=i: ex.integer_initial_value(i, vr[0], v[0]),
                       lambda vr, v, i=i: ex.boolean_initial_value(i, vr[0], v[0]), var, value)
    p, c = idx["plant"], idx["controller"]
    n = setup.n
    for j in range(n):
        ex.connect_real_variables(p, setup.p_out[j], c, setup.c_in["q"][j])
        ex.connect_real_variables(p, setup.p_out[n + j], c, setup.c_in["qd"][j])
        ex.connect_real_variables(c, setup.c_tau[j], p, setup.p_tau[j])
        ex.real_initial_value(c, setup.c_in["q_ref"][j], float(setup.q0[j]))
    c0, t0 = time.process_time(), time.perf_counter()
    ok = ex.step(setup.n_steps)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    if not ok:
        raise RuntimeError("libcosim's step failed")
    return setup.n_steps / wall, setup.n_steps / cpu


def inprocess_run(scn) -> tuple[float, float, str]:
    """Our fast in-process path on the scenario (what ``run_in_process_scenario`` runs); return
    (steps per wall s, steps per CPU s of the run itself, trajectory_sha256)."""
    from smcspo.orchestrator.runtime.inprocess import run_fast
    from smcspo.orchestrator.runtime.runs import orchestrator_config
    from smcspo.orchestrator.runtime.scenario import close_controller

    plant = scn.build_plant()
    try:
        controller = scn.build_controller()
        try:
            c0 = time.process_time()
            res = run_fast(orchestrator_config(scn, f"bench-peers-{uuid.uuid4().hex[:8]}"), plant, scn.q0, scn.qd0,
                           controller, scn.build_trajectory(), actuation_delay_steps=scn.actuation_delay_steps)
            cpu = time.process_time() - c0
        finally:
            close_controller(controller)
    finally:
        plant.close()
    if not res.ok:
        raise RuntimeError(f"in-process run failed: {res.error}")
    return res.steps / res.wall_time_s, res.steps / cpu, res.trajectory_sha256()


def measure(scenario: str = "paper-sim", duration_s: float | None = 10.0, repeats: int = 5) -> dict:
    """The three masters, ``repeats`` alternating rounds; ``{min, median, max}`` each, ratios of medians."""
    import hashlib

    from smcspo.orchestrator.runtime.scenario import load_scenario

    over = ['plant.kind="fmu"', 'controller.implementation="fmu"']
    if duration_s is not None:
        over.append(f"time.duration={duration_s!r}")
    scn = load_scenario(scenario, over)
    setup = _FmuLoopSetup(scn)
    have_cosim = libcosim_available()
    ours, plain, cosim = [], [], []
    equal = None
    cosim_error = None
    for _ in range(repeats):
        w, c, sha = inprocess_run(scn)
        ours.append((w, c))
        w, c, q = fmpy_loop(setup)
        plain.append((w, c))
        equal = hashlib.sha256(np.ascontiguousarray(q, dtype="<f8").tobytes()).hexdigest() == sha
        if have_cosim and cosim_error is None:
            try:
                cosim.append(libcosim_loop(setup))
            except Exception as exc:  # noqa: BLE001 - reported, the other figures stay
                cosim_error = f"{type(exc).__name__}: {exc}"
    out = {"peers_scenario": scenario, "peers_steps_per_run": scn.n_steps, "peers_repeats": repeats,
           "fmpy_loop_trajectory_equal": equal}
    for suffix, i in (("", 0), ("_cpu", 1)):  # per wall second, and per CPU second of the process
        o, f = spread(x[i] for x in ours), spread(x[i] for x in plain)
        c = spread(x[i] for x in cosim) if cosim else None
        out.update({f"inprocess_fmu{suffix}_steps_per_s": o, f"fmpy_loop{suffix}_steps_per_s": f,
                    f"libcosim{suffix}_steps_per_s": c,
                    f"ratio_inprocess_fmu_to_fmpy_loop{suffix}": _ratio(o["median"], f["median"]),
                    f"ratio_inprocess_fmu_to_libcosim{suffix}": _ratio(o["median"], c["median"]) if c else None})
    if not have_cosim:
        out["libcosim_note"] = "libcosimpy is not installed (pip install -e '.[bench]')"
    if cosim_error:
        out["libcosim_error"] = cosim_error
    return out
