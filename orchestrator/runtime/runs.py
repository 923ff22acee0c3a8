"""Running a scenario: the orchestrator's and the participants' settings, and a whole run in this process.

:func:`run_in_process_scenario` is what ``smcspo run --in-process``, the paper
experiments and the benchmarks call: the scenario's plant, controller and
reference in the lock-step order with the protocol's checks, on one thread
(:mod:`orchestrator.runtime.inprocess`), or through the orchestrator, the
participants and the wire protocol over the in-process transport
(``path="messages"``); both give a distributed run's trajectory bit for bit.
"""

from __future__ import annotations


def orchestrator_config(scn, run_id: str, realtime: bool = False):
    """The orchestrator's settings for one run of ``scn`` (steps, dt, deadlines, grant window)."""
    from smcspo.orchestrator.runtime.orchestrator import OrchestratorConfig

    return OrchestratorConfig(run_id=run_id, n_steps=scn.n_steps, dt=scn.dt, joint_names=scn.joint_names,
                              scenario_sha256=scn.sha256(), step_deadline_s=scn.step_deadline_s,
                              startup_timeout_s=scn.startup_timeout_s, realtime=realtime or scn.realtime,
                              grant_window=scn.grant_window, report_every=scn.report_every,
                              report_idle_s=report_idle_s(scn), scenario_json=scn.physics_json())


def report_idle_s(scn) -> float:
    """How long the plant stays idle before reporting what it holds: well inside the deadline."""
    return min(0.05, scn.step_deadline_s / 4)


#: How :func:`run_in_process_scenario` runs: one thread, no messages (default), or the message path.
IN_PROCESS_PATHS = ("fast", "messages")


def run_in_process_scenario(scn, run_id: str, sink=None, progress=None, realtime: bool = False,
                            path: str = "fast", plant_hooks=(), pacer=None):
    """Run ``scn`` to the end in this process; return the orchestrator's :class:`RunResult`.

    ``path = "fast"`` (default): :func:`orchestrator.runtime.inprocess.run_fast`, one
    thread handing arrays to the controller and the plant with the protocol's checks;
    ``"messages"``: the orchestrator and both participants on threads over the
    in-process bus (every message encoded and decoded). Both give the same trajectory
    bit for bit. ``plant_hooks`` (fast path): per-step plant-side hooks, see
    :class:`orchestrator.runtime.inprocess.PlantStage`. ``pacer`` (fast path,
    realtime): an :class:`orchestrator.runtime.pacer.Pacer`; default one at ``dt``
    with the default settings when ``realtime``.
    """
    from smcspo.orchestrator.runtime.participants import ParticipantConfig, run_in_process
    from smcspo.orchestrator.runtime.scenario import close_controller

    if path not in IN_PROCESS_PATHS:
        raise ValueError(f"path must be one of {IN_PROCESS_PATHS}, got {path!r}")
    ocfg = orchestrator_config(scn, run_id, realtime)
    if path == "fast":
        from smcspo.orchestrator.runtime.inprocess import run_fast

        if ocfg.realtime and pacer is None:
            from smcspo.orchestrator.runtime.pacer import Pacer
            pacer = Pacer(ocfg.dt)
        plant = scn.build_plant()
        try:
            controller = scn.build_controller()
            try:
                if ocfg.realtime:
                    from smcspo.orchestrator.runtime.pacer import freeze_heap
                    freeze_heap()
                return run_fast(ocfg, plant, scn.q0, scn.qd0, controller, scn.build_trajectory(), sink=sink,
                                progress=progress, actuation_delay_steps=scn.actuation_delay_steps,
                                plant_hooks=plant_hooks, pacer=pacer if ocfg.realtime else None)
            finally:
                close_controller(controller)
        finally:
            plant.close()
    pcfg = ParticipantConfig(run_id, ocfg.scenario_sha256, tuple(ocfg.joint_names), ocfg.dt,
                             startup_timeout_s=ocfg.startup_timeout_s,
                             silence_timeout_s=max(5.0, 4 * ocfg.step_deadline_s),
                             report_every=scn.report_every, report_idle_s=report_idle_s(scn),
                             n_steps=scn.n_steps, grant_window=1 if ocfg.realtime else ocfg.grant_window,
                             scenario_json=ocfg.scenario_json, realtime=ocfg.realtime)
    plant = scn.build_plant()
    try:
        controller = scn.build_controller()
        try:
            return run_in_process(ocfg, plant, scn.q0, scn.qd0, controller, scn.build_trajectory(), sink=sink,
                                  progress=progress, actuation_delay_steps=scn.actuation_delay_steps,
                                  participant_config=pcfg)
        finally:
            close_controller(controller)
    finally:
        plant.close()


#: Length of the window of ``final_hold_pp_deg`` when the final hold is longer, s.
FINAL_WINDOW_S = 2.0


def move_summary(scn) -> dict:
    """The ``move`` object of the run summary: what the reference did (deg, s)."""
    import math

    from smcspo.controller.trajectory import cycle_period

    kind = scn.trajectory_kind
    moves = kind in ("cubic", "cycles")
    if kind == "cycles":
        t_cycle = cycle_period(scn.t_move, scn.t_hold)
        t_end = scn.t_hold + scn.cycles * t_cycle
    else:
        t_end = scn.t_hold + scn.t_move if moves else 0.0
    out = {
        "kind": kind,
        "from_deg": [math.degrees(x) for x in scn.q0],
        "to_deg": [math.degrees(x) for x in (scn.q_goal if moves else scn.q0)],
        "t_hold_s": scn.t_hold,
        "t_move_s": scn.t_move if moves else 0.0,
        "final_hold_s": max(0.0, scn.duration - t_end),
    }
    if kind == "cycles":
        out["cycles"] = scn.cycles
        out["cycle_s"] = t_cycle
    return out


#: The joint of the per-cycle criterion when the controller's ES does not take its cost from one
#: joint: joint 2 (0-based 1), the joint the paper observes.
CYCLE_JOINT_DEFAULT = 1


def cycle_metrics(xhat1, q_ref, lambda_d, dt: float, t_hold: float, t_cycle: float, cycles: int,
                  joint: int, cost=None) -> list[dict]:
    """Per completed cycle of a ``"cycles"`` trajectory: ``index`` (0-based),
    ``mean_abs_ehat_deg`` (mean ``|xhat1 - q_ref|`` of ``joint`` over the cycle's samples, deg;
    the paper's criterion), ``lambda_d_end`` (``lambda_d`` of ``joint`` at the cycle's last
    sample, 1/s: the gain of the cycle once the start-up schedule is over), ``t_end_s`` (time
    the cycle ends, s) and, given ``cost`` (the controller's ``J(k)``, (steps, n)), ``cost``: the
    mean of ``J(k)`` of ``joint`` over the cycle, the cycle cost ``C_c`` ES over cycles acts on
    (cost units). Cycle ``c`` holds the samples ``k0 + c M .. k0 + (c+1) M - 1``,
    ``k0 = round(t_hold/dt)``, ``M = round(t_cycle/dt)``."""
    import numpy as np

    k0, M = int(round(t_hold / dt)), int(round(t_cycle / dt))
    steps = 0 if xhat1 is None else len(xhat1)
    out = []
    for c in range(cycles):
        a, b = k0 + c * M, k0 + (c + 1) * M
        if b > steps:
            break
        ehat = np.rad2deg(np.abs(np.asarray(xhat1[a:b, joint]) - np.asarray(q_ref[a:b, joint])))
        out.append({"index": c, "mean_abs_ehat_deg": float(np.mean(ehat)),
                    "lambda_d_end": float(lambda_d[b - 1, joint]), "t_end_s": b * dt})
        if cost is not None:
            out[-1]["cost"] = float(np.mean(np.asarray(cost[a:b, joint])))
    return out


def phase_metrics(q, q_ref, dt: float, t_hold: float, final_hold_s: float) -> list[dict]:
    """Per joint, from the completed samples ``q``, ``q_ref`` (rad, shape (steps, n)):

    - ``startup_max_abs_err_deg``: max |e| over ``t < t_hold`` (the start-up);
    - ``max_abs_err_after_startup_deg``: max |e| over ``t >= t_hold``;
    - ``final_hold_pp_deg``: peak-to-peak e over the last :data:`FINAL_WINDOW_S` s, or over
      the final hold if it is shorter (the last 2 s when the run ends with the move).

    ``t = k dt`` is the time of sample ``k``; a phase without samples gives NaN.
    """
    import numpy as np

    e = np.rad2deg(np.asarray(q, dtype=float) - np.asarray(q_ref, dtype=float))
    steps = e.shape[0]
    t = np.arange(steps) * dt
    window = min(FINAL_WINDOW_S, final_hold_s) if final_hold_s > 0 else FINAL_WINDOW_S
    n_final = min(steps, max(1, int(round(window / dt))))
    parts = {"startup_max_abs_err_deg": e[t < t_hold - 1e-9 * dt],
             "max_abs_err_after_startup_deg": e[t >= t_hold - 1e-9 * dt]}
    out = []
    for j in range(e.shape[1]):
        m = {k: (float(np.max(np.abs(v[:, j]))) if v.shape[0] else float("nan")) for k, v in parts.items()}
        fin = e[steps - n_final:, j]
        m["final_hold_pp_deg"] = float(np.ptp(fin)) if steps else float("nan")
        out.append(m)
    return out


def run_summary(result, scn, mode: str, recording: str | None = None, realtime: bool = False,
                extra: dict | None = None) -> dict:
    """The summary of a run of ``scn``: what ``smcspo run --json`` prints and a sweep's row holds.

    ``result`` is the orchestrator's :class:`RunResult`; ``mode`` how the run
    went ("in-process", "distributed", ...); ``realtime`` adds the wall-clock
    statistics (``timing``); the scenario's imperfections and faults are
    listed; ``extra`` adds more top-level fields.
    """
    ex = {"mode": mode, "scenario": scn.name}
    if scn.imperfections is not None:
        ex["imperfections"] = scn.imperfections.as_dict()
    if scn.faults:
        from smcspo.orchestrator.runtime.faults import fault_summary
        ex["faults"] = fault_summary(scn.faults, scn.dt, scn.n_steps)
    if realtime:
        ex["timing"] = result.timing()
    if extra:
        ex.update(extra)
    summary = result.summary(recording=recording, extra=ex)
    if scn.plant_kind != "fake":   # what the move was, and the error by phase
        mv = move_summary(scn)
        summary["robot"] = scn.robot
        summary["move"] = mv
        for j, m in zip(summary["joints"], phase_metrics(result.q, result.q_ref, scn.dt, scn.t_hold,
                                                         mv["final_hold_s"])):
            j.update(m)
        if scn.trajectory_kind == "cycles":
            sc = scn.controller.get("shared_cost", "sum")
            joint = sc if isinstance(sc, int) and not isinstance(sc, bool) and scn.controller.get(
                "es_mode") == "shared" else CYCLE_JOINT_DEFAULT
            joint = min(joint, scn.n_joints - 1)
            summary["cycle_joint"] = joint + 1
            summary["cycles"] = cycle_metrics(result.xhat1, result.q_ref, result.lambda_d, scn.dt, scn.t_hold,
                                              mv["cycle_s"], scn.cycles, joint, result.cost)
            summary["lambda_d_final"] = (float(result.lambda_d[-1, joint]) if result.steps
                                         else float("nan"))
    return summary
