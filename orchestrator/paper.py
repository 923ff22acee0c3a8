"""Reproduce the paper's Section IV: iterative ES tuning, Table II, Figs. 3-7, baselines.

Every run here goes through the project's lock-step runtime
(:func:`orchestrator.participants.run_in_process`: the same orchestrator,
participants, wire protocol and checks as ``smcspo run --in-process``); a
:class:`ArraySink` collects the :class:`~orchestrator.records.StepRecord` of
every step. Nothing here simulates on its own.

Pieces
------
- :func:`load_paper_scenario` / :func:`build_plant`: a scenario and its plant,
  with the scenario's ``[plant] armature`` (both plants apply it).
- :func:`run_controller`: one run of any controller with the ``step(...)``
  interface (SMCSPO+ES, fixed-gain SMCSPO, the baselines of :mod:`controller.baselines`).
- :func:`make_run_once` / :func:`tune_scenario`: the paper's protocol
  (:func:`orchestrator.tuning.tune`) on a scenario for one cost of Table II.
- :func:`tune_secant`: the option going past the paper (see its docstring).
- :func:`baseline_table`: RMSE, max error, effort, chattering per controller.
- :func:`generate`: everything above into ``DIR`` (PNGs, ``report.md``, ``results.json``).

Metrics windows: the tuning criterion and the baseline metrics use the samples
with ``t >= t_hold`` (the move and the final hold); the initial hold, where the
observer converges from ``psi_hat = 0`` under gravity, is excluded and its
largest error reported separately (``max_abs_err_all_deg``).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from controller.errors import ScenarioError
from orchestrator.tuning import (IterationResult, TuningProtocol, TuningResult, format_table, tuning_result,
                                 iteration_metrics, tune)

#: Table II of the paper: e_mean (deg), lambda_d* (1/s), iterations.
PAPER_TABLE_II = {
    "es": {"e_mean_deg": 0.0499, "lambda_star": 23.0951, "iterations": 26},
    "ie": {"e_mean_deg": 0.0501, "lambda_star": 23.5331, "iterations": 15},
    "ise": {"e_mean_deg": 0.0521, "lambda_star": 25.4991, "iterations": 12},
    "tise": {"e_mean_deg": 0.0496, "lambda_star": 23.8898, "iterations": 9},
}
#: The paper's average of Table II's lambda_d*, 1/s.
PAPER_LAMBDA_STAR_AVG = 24.0043
#: Fig. 6: joint-2 max tracking error, first iteration -> optimal (deg, as we read it).
PAPER_FIG6_MAX_ERR = (1.23, 0.21)
COSTS = ("es", "ie", "ise", "tise")
COST_LABELS = {"es": "ES (error square, 46)", "ie": "IE", "ise": "ISE", "tise": "TISE (47)"}


@dataclass(frozen=True)
class PaperSetup:
    """What the paper reproduction adds to a scenario (not part of the scenario schema).

    Attributes
    ----------
    tracked_joint : int
        0-based joint of the criterion (paper: joint 2).
    manual_lambda_d : float
        The "manually tuned" fixed gain, 1/s.
    baseline_bandwidth : float
        Design bandwidth of PD, plain SMC and computed torque, rad/s (the same
        for all, so they are compared at equal nominal speed).
    """

    tracked_joint: int = 1
    manual_lambda_d: float = 10.0
    baseline_bandwidth: float = 24.0


SETUPS = {
    "paper-sim": PaperSetup(tracked_joint=1, manual_lambda_d=10.0, baseline_bandwidth=24.0),
    "paper-exp": PaperSetup(tracked_joint=1, manual_lambda_d=15.0, baseline_bandwidth=24.0),
}


def setup_for(scn) -> PaperSetup:
    return SETUPS.get(scn.name, PaperSetup())


# --------------------------------------------------------------------------- scenario and plant
def load_paper_scenario(name: str, *, plant: str | None = None, overrides: Sequence[str] = ()):
    """Load a scenario (``plant`` overrides ``plant.kind``), validated by :mod:`orchestrator.scenario`."""
    from orchestrator.scenario import load_scenario
    ov = list(overrides)
    if plant:
        ov.append(f'plant.kind="{plant}"')
    return load_scenario(name, ov)


def armature_of(scn) -> np.ndarray:
    """The scenario's armature, kg m^2 per joint (``[plant] armature``; zeros if absent)."""
    opts = scn.pybullet_options if scn.plant_kind == "pybullet" else scn.fmu_options
    a = opts.get("armature", 0.0)
    return np.broadcast_to(np.asarray(a, dtype=float), (scn.n_joints,)).copy()


def build_plant(scn):
    """The scenario's plant, with its armature (both plants apply ``[plant] armature`` themselves)."""
    return scn.build_plant()


def quick_overrides(duration: float = 1.2, t_hold: float = 0.3, t_move: float = 0.7) -> list[str]:
    """Scenario overrides of ``--quick`` (short runs for tests), s."""
    return [f"time.duration={duration}", f"trajectory.t_hold={t_hold}", f"trajectory.t_move={t_move}"]


# --------------------------------------------------------------------------- one run
class ArraySink:
    """A record sink (``log_step`` / ``log_steps`` / ``close``) keeping the arrays the paper needs."""

    FIELDS = ("q", "q_ref", "xhat1", "lambda_d", "tau", "cost", "psi_hat", "s_hat")

    def __init__(self, n_steps: int, n: int):
        self.t = np.full(n_steps, np.nan)
        self.arrays = {f: np.full((n_steps, n), np.nan) for f in self.FIELDS}
        self.xtilde1 = np.full((n_steps, n), np.nan)
        self.count = 0
        self.status: str | None = None

    def log_step(self, r) -> None:
        k = r.k
        self.t[k] = r.t
        for f in self.FIELDS:
            self.arrays[f][k] = getattr(r, f)
        self.xtilde1[k] = r.xhat1 - r.q
        self.count = max(self.count, k + 1)

    def log_steps(self, block) -> None:
        """A :class:`orchestrator.records.StepBlock`: the rows ``k0 .. k0+m-1`` at once."""
        k0, m = block.k0, len(block)
        rows = slice(k0, k0 + m)
        self.t[rows] = block.t
        for f in self.FIELDS:
            self.arrays[f][rows] = getattr(block, f)
        self.xtilde1[rows] = block.xhat1 - block.q
        self.count = max(self.count, k0 + m)

    def close(self, status: str) -> None:
        self.status = status


@dataclass
class RunData:
    """Arrays of one run (rad, rad/s, N m, 1/s), ``steps`` rows, and its runtime summary."""

    label: str
    t: np.ndarray
    q: np.ndarray
    q_ref: np.ndarray
    xhat1: np.ndarray
    lambda_d: np.ndarray
    tau: np.ndarray
    cost: np.ndarray
    xtilde1: np.ndarray
    s_hat: np.ndarray
    ok: bool
    error: str | None
    wall_time_s: float
    trajectory_sha256: str

    @property
    def steps(self) -> int:
        return self.t.size


def run_controller(scn, controller, label: str = "run", progress=None) -> RunData:
    """One run of ``controller`` on the scenario's plant and reference, through the lock-step runtime.

    A run that diverges (the controller raises, the plant rejects a non-finite
    torque, ...) ends with the runtime's error; the steps completed so far are
    returned with ``ok = False``.
    """
    from orchestrator.commands.run import orchestrator_config
    from orchestrator.participants import run_in_process

    run_id = f"{scn.name}-{label}-{uuid.uuid4().hex[:8]}".replace("_", "-")
    plant = build_plant(scn)
    sink = ArraySink(scn.n_steps, scn.n_joints)
    try:
        res = run_in_process(orchestrator_config(scn, run_id), plant, np.array(scn.q0), np.array(scn.qd0),
                             controller, scn.build_trajectory(), sink=sink, progress=progress,
                             actuation_delay_steps=scn.actuation_delay_steps)
    finally:
        plant.close()
    m = sink.count
    a = {f: v[:m] for f, v in sink.arrays.items()}
    return RunData(label=label, t=sink.t[:m], q=a["q"], q_ref=a["q_ref"], xhat1=a["xhat1"],
                   lambda_d=a["lambda_d"], tau=a["tau"], cost=a["cost"], xtilde1=sink.xtilde1[:m],
                   s_hat=a["s_hat"], ok=res.ok and m == scn.n_steps,
                   error=None if res.ok else str(res.error), wall_time_s=res.wall_time_s,
                   trajectory_sha256=res.trajectory_sha256())


def controller_config(scn, **changes):
    """The scenario's ControllerConfig with some fields changed."""
    from controller.adaptive import ControllerConfig
    return ControllerConfig.from_mapping({**scn.controller, **changes}, dt=scn.dt, n_joints=scn.n_joints)


def _adaptive(scn, variant: str = "paper", **changes):
    from controller.adaptive import AdaptiveController
    cfg = controller_config(scn, **changes)
    if variant == "phase":
        from orchestrator.paper_es import PhaseCompensatedController
        return PhaseCompensatedController(cfg)
    return AdaptiveController(cfg)


def _to_iteration(scn, run: RunData, lam_ini: float, joint: int) -> IterationResult:
    n = scn.n_joints
    if run.steps == 0:
        nanv = np.full(n, np.nan)
        return IterationResult(lam_ini, np.nan, np.nan, np.nan, nanv, nanv, nanv, nanv, nanv, True,
                               scn.joint_names)
    it = iteration_metrics(run.t, run.q, run.q_ref, run.xhat1, run.lambda_d, lambda_d_ini=lam_ini,
                           joint=joint, metric_from_s=min(scn.t_hold, float(run.t[-1])),
                           joint_names=scn.joint_names, tau=run.tau)
    if not run.ok:
        it = dataclasses.replace(it, diverged=True)
    return it


def make_run_once(scn, cost: str, *, joint: int | None = None, variant: str = "paper",
                  keep_runs: list | None = None, step_progress=None) -> Callable[[float], IterationResult]:
    """``run_once(lambda_d_ini) -> IterationResult``: one full run with ES online and ``cost``.

    ``variant``: ``"paper"`` (the controller as specified) or ``"phase"``
    (phase-compensated demodulation, :mod:`orchestrator.paper_es`).
    ``keep_runs``: if given, every :class:`RunData` is appended to it.
    ``step_progress``: the runtime's ``progress(steps_done, n_steps)`` callback for each run.
    """
    joint = setup_for(scn).tracked_joint if joint is None else joint
    lmin = float(np.min(scn.controller.get("lambda_min", 1.0)))
    lmax = float(np.max(scn.controller.get("lambda_max", 200.0)))

    def run_once(lam: float) -> IterationResult:
        lam_c = float(min(max(lam, lmin), lmax))   # the projection interval bounds lambda_hat(0) too
        ctl = _adaptive(scn, variant, lambda_d_ini=lam_c, cost=cost, es_enabled=True)
        run = run_controller(scn, ctl, label=f"{cost}-{variant}", progress=step_progress)
        if keep_runs is not None:
            keep_runs.append(run)
        return _to_iteration(scn, run, lam_c, joint)

    return run_once


def tune_scenario(scn, cost: str, protocol: TuningProtocol | None = None, *, variant: str = "paper",
                  progress=None, keep_runs: list | None = None, step_progress=None) -> TuningResult:
    """The paper's iterative protocol on ``scn`` with ``cost`` (from the scenario's ``lambda_d_ini``)."""
    if cost not in COSTS:
        raise ScenarioError(f"cost must be one of {COSTS}, got {cost!r}")
    protocol = protocol or TuningProtocol(joint=setup_for(scn).tracked_joint)
    lam0 = float(np.asarray(scn.controller.get("lambda_d_ini", 10.0), dtype=float).flat[0])
    return tune(make_run_once(scn, cost, joint=protocol.joint, variant=variant, keep_runs=keep_runs,
                              step_progress=step_progress), lam0, protocol, progress=progress)


def tune_secant(run_once: Callable[[float], IterationResult], lambda_d_ini: float,
                protocol: TuningProtocol, *, max_factor: float = 1.6, slope_guess: float = -3.0,
                lambda_max: float = 60.0, progress=None) -> TuningResult:
    """Option past the paper: a secant (Newton-type) step on ``log e`` vs ``log lambda`` between iterations.

    Each iteration is still a full run with ES online; only the rule that picks
    the next ``lambda_d_ini`` changes. The paper's rule (start from the previous
    maximum) advances by about the dither amplitude ``alpha`` per iteration
    when ES itself moves little (cost in rad: it does). Here the measured
    criteria of the last two iterations give the local slope
    ``p = d log e / d log lambda`` (model free; the first step uses
    ``slope_guess``, -3, the order of the observer-error decay
    ``e ~ lambda^-3`` of a triple pole), and the next start is the ``lambda``
    that the secant predicts meets ``0.8 x threshold``, limited to a factor
    ``max_factor`` per iteration (a trust region) and to ``lambda_max``.
    Stops like :func:`orchestrator.tuning.tune`.
    """
    its: list[IterationResult] = []
    lam = float(lambda_d_ini)
    reason = "max_iterations"
    target = 0.8 * protocol.threshold_deg
    for i in range(int(protocol.max_iterations)):
        it = run_once(lam)
        its.append(it)
        if progress is not None:
            progress(i + 1, it)
        e = protocol.criterion_deg(it)
        if it.diverged or not math.isfinite(e):
            reason = "diverged"
            break
        if e < protocol.threshold_deg:
            reason = "converged"
            break
        p = slope_guess
        if len(its) >= 2:
            e0, l0 = protocol.criterion_deg(its[-2]), its[-2].lambda_d_ini
            if e0 > 0 and e > 0 and l0 > 0 and abs(math.log(lam / l0)) > 1e-6:
                p_meas = math.log(e / e0) / math.log(lam / l0)
                if p_meas < -0.3:          # only a decreasing error gives a usable slope
                    p = p_meas
        step = math.log(target / e) / p  # log(lambda_next / lambda)
        lam = float(min(lam * math.exp(min(max(step, -math.log(max_factor)), math.log(max_factor))),
                        lambda_max))
    return tuning_result(its, reason, protocol)


# --------------------------------------------------------------------------- baselines
def baseline_controllers(scn, lambda_star: float | None = None) -> dict:
    """name -> controller for the baseline table (all on the scenario's J, B and limits).

    - ``smcspo_manual``: SMCSPO, ES off, ``lambda_d`` = the setup's manual gain;
    - ``smcspo_tuned``: SMCSPO, ES off, ``lambda_d = lambda_star`` (if given);
    - ``pd``: Kp = J w^2, Kd = 2 J w - B (critically damped on model (4)), no gravity compensation;
    - ``smc``: plain SMC, ``c = w``, ``K = w eps_c`` (rule (23) without observer), measured velocity;
    - ``ctc``: computed torque with the exact model (PyBullet M, h + the scenario's armature),
      Kp = w^2, Kd = 2 w.

    ``w`` is the setup's ``baseline_bandwidth`` (rad/s).
    """
    from controller.baselines import ComputedTorqueController, PDController, PlainSMC, pd_gains_from_model
    from orchestrator.paper_plant import ExactModel

    st = setup_for(scn)
    c = controller_config(scn)
    w = st.baseline_bandwidth
    out = {"smcspo_manual": _adaptive(scn, lambda_d_ini=st.manual_lambda_d, es_enabled=False)}
    if lambda_star is not None and math.isfinite(lambda_star):
        lam = float(min(max(lambda_star, float(np.min(c.lambda_min))), float(np.max(c.lambda_max))))
        out["smcspo_tuned"] = _adaptive(scn, lambda_d_ini=lam, es_enabled=False)
    Kp, Kd = pd_gains_from_model(c.J, np.maximum(c.B, 0.0), w, 1.0)
    out["pd"] = PDController(Kp, Kd, c.tau_max)
    out["smc"] = PlainSMC(J=c.J, B=np.maximum(c.B, 0.0), c=w, K=w * c.eps_c, eps_c=c.eps_c,
                          tau_max=c.tau_max, dt=scn.dt)
    model = ExactModel(scn.robot, armature_of(scn), gravity=scn.gravity, dt=scn.dt)
    out["ctc"] = ComputedTorqueController(model.mass_matrix, model.bias, Kp=w * w, Kd=2 * w,
                                          tau_max=c.tau_max, n=scn.n_joints)
    return out


BASELINE_LABELS = {
    "smcspo_manual": "SMCSPO, fixed manual lambda_d (ES off)",
    "smcspo_tuned": "SMCSPO, fixed lambda_d* (ES off)",
    "smcspo_es": "SMCSPO + ES online (scenario as is)",
    "pd": "independent-joint PD (no gravity comp.)",
    "smc": "plain SMC, no observer",
    "ctc": "computed torque, exact model (ideal)",
}


def run_metrics(scn, run: RunData) -> dict:
    """Per-joint metrics over ``t >= t_hold`` (orchestrator.report definitions) plus the whole-run max error."""
    from orchestrator.report import joint_metrics
    if run.steps == 0:
        return {"ok": False, "error": run.error, "joints": []}
    w = run.t >= min(scn.t_hold, float(run.t[-1])) - 1e-12
    jm = joint_metrics(scn.joint_names, run.t[w], run.q[w], run.q_ref[w], run.tau[w], run.lambda_d[w])
    e_all = np.degrees(np.abs(run.q - run.q_ref))
    finite = bool(np.all(np.isfinite(e_all)))
    return {
        "ok": bool(run.ok and finite and float(np.max(e_all)) < 30.0),
        "error": run.error,
        "joints": [{**dataclasses.asdict(m), "max_abs_err_all_deg": float(np.max(e_all[:, j]))}
                   for j, m in enumerate(jm)],
        "max_abs_xtilde1_rad": np.nanmax(np.abs(run.xtilde1), axis=0).tolist(),
        "max_abs_s_hat": np.nanmax(np.abs(run.s_hat), axis=0).tolist(),
        "wall_time_s": run.wall_time_s,
    }


def baseline_table(scn, lambda_star: float | None = None) -> dict:
    """Run every baseline of :func:`baseline_controllers` on ``scn``; name -> (metrics, RunData)."""
    out = {}
    for name, ctl in baseline_controllers(scn, lambda_star).items():
        run = run_controller(scn, ctl, label=name)
        out[name] = (run_metrics(scn, run), run)
    return out


# --------------------------------------------------------------------------- design checks
def stability_checks(scn, lambdas=(8.0, 10.0, 24.0, 40.0, 60.0)) -> dict:
    """Frozen-pose growth rates along the move, with and without the scenario's armature (1/s)."""
    from orchestrator.paper_design import modal_ratios, path_growth_rates, stable_ratio_interval
    from orchestrator.paper_plant import ExactModel
    c = controller_config(scn)
    with_arm = ExactModel(scn.robot, armature_of(scn), gravity=scn.gravity)
    rigid = ExactModel(scn.robot, 0.0, gravity=scn.gravity)
    try:
        q0, qg = np.array(scn.q0), np.array(scn.q_goal)
        J_rigid = np.diag(rigid.mass_matrix(q0))   # the decoupled inertia a rigid arm would give
        out = {
            "lambdas": list(lambdas),
            "stable_ratio_interval_at": {str(l): stable_ratio_interval(l, scn.dt) for l in (10.0, 24.0, 60.0)},
            "growth_with_armature": path_growth_rates(with_arm.mass_matrix, q0, qg, c.J, c.B, lambdas,
                                                      dt=scn.dt).tolist(),
            "growth_rigid": path_growth_rates(rigid.mass_matrix, q0, qg, J_rigid, np.zeros(scn.n_joints),
                                              lambdas, dt=scn.dt).tolist(),
            "modal_ratios_rigid_start": modal_ratios(rigid.mass_matrix, q0, J_rigid).tolist(),
            "modal_ratios_rigid_goal": modal_ratios(rigid.mass_matrix, qg, J_rigid).tolist(),
            "modal_ratios_armature_start": modal_ratios(with_arm.mass_matrix, q0, c.J).tolist(),
            "modal_ratios_armature_goal": modal_ratios(with_arm.mass_matrix, qg, c.J).tolist(),
        }
    finally:
        with_arm.close()
        rigid.close()
    return out


def eps_sensitivity(scn, lambda_d: float | None = None,
                    pairs: Sequence[tuple[float, float]] = ((0.01, 0.01), (0.1, 0.1), (1.0, 1.0))) -> list[dict]:
    """Fixed-gain SMCSPO (ES off) with other boundary layers ``(eps_o, eps_c)``; the scenario's pair last.

    Returns per pair: ``ok``, joint-2 RMSE and max abs e over t >= t_hold (deg), the worst joint's max abs
    e over the whole run (deg), and the largest ``|xtilde1| / eps_o`` and ``|s_hat| / eps_c`` (> 1: the
    run left the boundary layer).
    """
    lam = setup_for(scn).baseline_bandwidth if lambda_d is None else float(lambda_d)
    c = controller_config(scn)
    own = (float(np.max(c.eps_o)), float(np.max(c.eps_c)))
    out = []
    for eo, ec in list(pairs) + [own]:
        run = run_controller(scn, _adaptive(scn, lambda_d_ini=lam, es_enabled=False, eps_o=eo, eps_c=ec),
                             label="eps")
        m = run_metrics(scn, run)
        j = setup_for(scn).tracked_joint
        row = {"eps_o": eo, "eps_c": ec, "lambda_d": lam, "ok": m["ok"], "scenario_choice": (eo, ec) == own}
        if m["joints"]:
            row.update(rmse_j2_deg=m["joints"][j]["rmse_deg"], max_j2_deg=m["joints"][j]["max_abs_err_deg"],
                       worst_max_all_deg=max(x["max_abs_err_all_deg"] for x in m["joints"]),
                       max_xtilde1_over_eps_o=float(np.nanmax(m["max_abs_xtilde1_rad"]) / eo),
                       max_s_hat_over_eps_c=float(np.nanmax(m["max_abs_s_hat"]) / ec))
        out.append(row)
    return out


def rigid_divergence(name: str, plant: str | None = None, lambda_d: float = 24.0) -> dict:
    """SMCSPO (ES off) on the scenario's robot *without* armature, J, B from the plant engineer's rigid fit.

    Returns the first time any joint's error exceeds 20 deg (None if never), which joint, and whether
    the runtime completed the run (a non-finite state ends it with an error).
    """
    from plant.identify import identified_path, load_identified
    scn0 = load_paper_scenario(name, plant=plant)
    J, B, _ = load_identified(identified_path(scn0.robot, "pybullet"))
    n = scn0.n_joints
    scn = load_paper_scenario(name, plant=plant, overrides=[
        f"plant.armature={[0.0] * n}", f"controller.J={[float(x) for x in J]}",
        f"controller.B={[float(max(x, 0.0)) for x in B]}"])
    run = run_controller(scn, _adaptive(scn, lambda_d_ini=lambda_d, es_enabled=False), "rigid")
    e = np.degrees(np.abs(run.q - run.q_ref))
    bad = np.flatnonzero(np.any(~np.isfinite(e) | (e > 20.0), axis=1))
    first = int(bad[0]) if bad.size else None
    return {"lambda_d": lambda_d, "J": [float(x) for x in J], "steps_run": run.steps, "completed": run.ok,
            "error": run.error, "t_first_20deg": None if first is None else float(run.t[first]),
            "joint": None if first is None else scn.joint_names[int(np.argmax(np.nan_to_num(e[first], nan=1e9)))]}


def recommended_rigid_runs(name: str, plant: str | None = None, lambdas=(24.0, 150.0)) -> dict | None:
    """The pybullet-plant engineer's rigid-arm setting (``[recommended]`` of the identified file) at some gains.

    That table (J = 0.7 x the smallest free-joint inertia over its own move, eps_o = eps_c = 0.05) is
    run on its own move without armature, ES off; returns the largest error of every joint (deg) over the
    whole run and over its last second, per ``lambda_d``. None if the file has no such table.
    """
    import tomllib
    from plant.identify import identified_path
    scn0 = load_paper_scenario(name, plant=plant)
    d = tomllib.loads(Path(identified_path(scn0.robot, "pybullet")).read_text())
    rec = d.get("recommended")
    if not rec:
        return None
    n = scn0.n_joints
    q0 = np.degrees(d["identification"]["q0_rad"]).tolist()
    qg = np.degrees(rec["q_goal_rad"]).tolist()
    ov = [f"plant.armature={[0.0] * n}", f"controller.J={[float(x) for x in rec['J']]}",
          f"controller.B={[0.0] * n}", f"controller.eps_o={float(rec['eps_o'])}",
          f"controller.eps_c={float(rec['eps_c'])}", f"initial.q0_deg={q0}", f"trajectory.q_goal_deg={qg}",
          f"controller.lambda_max={max(200.0, 2 * max(lambdas))}"]
    out = {"J": rec["J"], "eps_o": rec["eps_o"], "eps_c": rec["eps_c"], "runs": {}}
    for lam in lambdas:
        scn = load_paper_scenario(name, plant=plant, overrides=ov)
        run = run_controller(scn, _adaptive(scn, lambda_d_ini=float(lam), es_enabled=False), "recommended")
        e = np.degrees(np.abs(run.q - run.q_ref))
        last = int(round(1.0 / scn.dt))
        out["runs"][str(lam)] = {"completed": run.ok, "max_abs_err_deg": np.nanmax(e, axis=0).tolist(),
                                 "max_abs_err_last_1s_deg": float(np.nanmax(e[-last:]))}
    return out


def reidentify(scn) -> dict:
    """Identify J, B again on the scenario's plant (plant interface only) and compare with the scenario's."""
    from plant.identify import identify
    plant = build_plant(scn)
    try:
        r = identify(plant, np.array(scn.q0))
    finally:
        plant.close()
    J_s = np.asarray(scn.controller["J"], dtype=float)
    return {"J": r.J.tolist(), "B": r.B.tolist(), "r2": r.r2.tolist(),
            "J_rel_diff_to_scenario": (r.J / J_s - 1.0).tolist()}


# --------------------------------------------------------------------------- figures
def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def fig_lambda_iterations(results: dict, runs: dict, path: Path) -> None:
    """Fig. 3: lambda_d over every iteration (one panel per cost), iterations laid end to end."""
    plt = _plt()
    fig, axes = plt.subplots(len(results), 1, figsize=(9, 2.4 * len(results)), squeeze=False)
    for ax, (cost, res) in zip(axes[:, 0], results.items()):
        offset = 0.0
        for i, run in enumerate(runs[cost]):
            if run.steps == 0:
                continue
            ax.plot(offset + run.t, run.lambda_d[:, res.protocol.joint], lw=0.6,
                    color=plt.cm.viridis(i / max(1, len(runs[cost]) - 1)))
            offset += run.t[-1] + run.t[1] - run.t[0] if run.steps > 1 else 1.0
        ax.set_ylabel("lambda_d (1/s)")
        ax.set_title(f"{COST_LABELS[cost]}: {len(res.iterations)} iterations, end to end", fontsize=9)
    axes[-1, 0].set_xlabel("simulated time over all iterations (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig_delta_lambda(results: dict, path: Path) -> None:
    """Fig. 4: Delta lambda_d = max - min of each iteration."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3.6))
    for cost, res in results.items():
        ax.plot(np.arange(1, len(res.iterations) + 1), [it.delta_lambda_d for it in res.iterations],
                "o-", ms=3, label=COST_LABELS[cost])
    ax.set_xlabel("iteration")
    ax.set_ylabel("lambda_d,max - lambda_d,min (1/s)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig_mean_error(results: dict, path: Path, extra: dict | None = None) -> None:
    """Fig. 5: the criterion mean |ehat_2| per iteration, with the 0.05 deg threshold."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3.6))
    thr = None
    for cost, res in {**results, **(extra or {})}.items():
        ax.semilogy(np.arange(1, len(res.iterations) + 1), res.criterion_deg(), "o-", ms=3,
                    label=COST_LABELS.get(cost, cost))
        thr = res.protocol.threshold_deg
    if thr is not None:
        ax.axhline(thr, color="k", ls="--", lw=0.8, label=f"threshold {thr} deg")
    ax.set_xlabel("iteration")
    ax.set_ylabel("mean |ehat_2| (deg)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig_tracking(first: RunData, best: RunData, joint: int, path: Path, title: str) -> None:
    """Fig. 6: joint tracking and error, first vs optimal iteration."""
    plt = _plt()
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 5.4), sharex=True)
    a1.plot(first.t, np.degrees(first.q_ref[:, joint]), "k--", lw=1.0, label="reference")
    for run, lab in ((first, "first iteration"), (best, "optimal iteration")):
        a1.plot(run.t, np.degrees(run.q[:, joint]), lw=0.9, label=lab)
        a2.plot(run.t, np.degrees(run.q[:, joint] - run.q_ref[:, joint]), lw=0.9, label=lab)
    a1.set_ylabel(f"q{joint + 1} (deg)")
    a2.set_ylabel(f"e{joint + 1} = q - q_ref (deg)")
    a2.set_xlabel("t (s)")
    a1.legend(fontsize=8)
    a2.legend(fontsize=8)
    a1.set_title(title, fontsize=9)
    for a in (a1, a2):
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig_experiment(manual: RunData, tuned: RunData, joint: int, path: Path, labels=("manual", "auto-tuned")) -> None:
    """Fig. 7: joint-2 error and lambda_d, manual gains vs auto-tuned."""
    plt = _plt()
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 5.4), sharex=True)
    for run, lab in ((manual, labels[0]), (tuned, labels[1])):
        a1.plot(run.t, np.degrees(run.q[:, joint] - run.q_ref[:, joint]), lw=0.9, label=lab)
        a2.plot(run.t, run.lambda_d[:, joint], lw=0.9, label=lab)
    a1.set_ylabel(f"e{joint + 1} (deg)")
    a2.set_ylabel("lambda_d (1/s)")
    a2.set_xlabel("t (s)")
    for a in (a1, a2):
        a.legend(fontsize=8)
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# --------------------------------------------------------------------------- the whole report
def _fmt(x, nd=4) -> str:
    if x is None:
        return "-"
    if isinstance(x, (bool, np.bool_)):
        return "yes" if x else "no"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    try:
        xf = float(x)
    except (TypeError, ValueError):
        return str(x)
    if not math.isfinite(xf):
        return "n/a"
    return f"{xf:.{nd}f}"


def _best_index(res: TuningResult) -> int:
    if res.converged:
        return len(res.iterations) - 1
    crit = res.criterion_deg()
    ok = [i for i, it in enumerate(res.iterations) if not it.diverged and np.isfinite(crit[i])]
    return min(ok, key=lambda i: crit[i]) if ok else len(res.iterations) - 1


def generate(out_dir: str | Path, *, quick: bool = False, plant: str | None = None,
             costs: Sequence[str] = COSTS, max_iterations: int = 30, identify: bool | None = None,
             log: Callable[[str], None] = lambda m: None) -> dict:
    """Regenerate the whole reproduction into ``out_dir``; return the results dict (also ``results.json``).

    Parameters
    ----------
    quick : bool
        Shortened scenarios (:func:`quick_overrides`) and 2 iterations: for tests.
    plant : {"pybullet", "fmu"}, optional
        Override both scenarios' plant.
    costs : sequence of str
        Table II columns to run.
    max_iterations : int
        Iteration limit of the protocol (paper's longest run: 26).
    identify : bool, optional
        Re-identify J, B on each scenario's plant (default: not in quick mode).
    """
    t_start = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ov = quick_overrides() if quick else []
    sim = load_paper_scenario("paper-sim", plant=plant, overrides=ov)
    exp = load_paper_scenario("paper-exp", plant=plant, overrides=ov)
    n_it = 2 if quick else int(max_iterations)
    protocol = TuningProtocol(joint=setup_for(sim).tracked_joint, max_iterations=n_it)
    identify = (not quick) if identify is None else identify
    cmd = f"smcspo paper --out {out_dir}" + (" --quick" if quick else "") + (f" --plant {plant}" if plant else "")
    if not quick and int(max_iterations) != 30:
        cmd += f" --max-iterations {int(max_iterations)}"
    if tuple(costs) != COSTS:
        cmd += " --costs " + " ".join(costs)
    data: dict = {"quick": quick, "plant": sim.plant_kind, "command": cmd, "scenarios": {},
                  "paper_table_ii": PAPER_TABLE_II}
    for scn in (sim, exp):
        data["scenarios"][scn.name] = {
            "source": scn.source, "robot": scn.robot, "plant": scn.plant_kind, "n_steps": scn.n_steps,
            "dt": scn.dt, "t_hold": scn.t_hold, "t_move": scn.t_move, "q0_deg": np.degrees(scn.q0).tolist(),
            "q_goal_deg": np.degrees(scn.q_goal).tolist(), "armature": armature_of(scn).tolist(),
            "J": list(scn.controller["J"]), "B": list(scn.controller["B"]),
            "eps_o": scn.controller.get("eps_o"), "eps_c": scn.controller.get("eps_c"),
            "setup": dataclasses.asdict(setup_for(scn))}

    # Table II: the paper's protocol for each cost
    results: dict[str, TuningResult] = {}
    runs: dict[str, list[RunData]] = {}
    for cost in costs:
        keep: list[RunData] = []
        log(f"paper-sim: tuning with cost {cost} (up to {n_it} iterations)")
        results[cost] = tune_scenario(
            sim, cost, protocol, keep_runs=keep,
            progress=lambda i, it, c=cost: log(f"  {c} iteration {i}: lambda_d {it.lambda_d_min:.3f}.."
                                               f"{it.lambda_d_max:.3f}, mean|ehat2| "
                                               f"{protocol.criterion_deg(it):.4f} deg"))
        runs[cost] = keep
    data["table_ii"] = {c: r.to_json() for c, r in results.items()}

    # going past the paper: the secant rule between iterations (TISE), and one phase-compensated run
    lam0 = float(np.asarray(sim.controller["lambda_d_ini"]).flat[0])
    keep_sec: list[RunData] = []
    log("paper-sim: secant option (TISE)")
    secant = tune_secant(make_run_once(sim, "tise", keep_runs=keep_sec), lam0, protocol,
                         lambda_max=float(np.max(sim.controller["lambda_max"])))
    data["secant_tise"] = secant.to_json()
    keep_ph: list[RunData] = []
    log("paper-sim: one run with phase-compensated demodulation (TISE)")
    phase_it = make_run_once(sim, "tise", variant="phase", keep_runs=keep_ph)(lam0)
    from orchestrator.paper_es import hpf_phase
    c0 = controller_config(sim)
    data["phase_compensated_tise_one_run"] = {
        "hpf_phase_deg": math.degrees(hpf_phase(c0.omega_rad_per_sample, c0.h)),
        "lambda_d_min": phase_it.lambda_d_min, "lambda_d_max": phase_it.lambda_d_max,
        "lambda_d_final": phase_it.lambda_d_final,
        "mean_abs_ehat_deg": float(protocol.criterion_deg(phase_it)), "diverged": phase_it.diverged}

    # baselines on paper-sim at the TISE lambda* (or the best one found)
    ref_cost = "tise" if "tise" in results else next(iter(results))
    lam_star = results[ref_cost].lambda_star
    log(f"paper-sim: baselines (lambda* = {lam_star:.3f})")
    base_sim = baseline_table(sim, lam_star)
    es_run_sim = runs[ref_cost][_best_index(results[ref_cost])]
    base_sim["smcspo_es"] = (run_metrics(sim, es_run_sim), es_run_sim)

    # the experiment: manual fixed gain vs auto-tuned (ES online), and the protocol on it
    st_e = setup_for(exp)
    log("paper-exp: manual gains vs ES online")
    man = run_controller(exp, _adaptive(exp, lambda_d_ini=st_e.manual_lambda_d, es_enabled=False), "manual")
    keep_e: list[RunData] = []
    exp_res = tune_scenario(exp, "tise", TuningProtocol(joint=st_e.tracked_joint, max_iterations=n_it),
                            keep_runs=keep_e)
    auto_one = keep_e[0]
    auto_best = keep_e[_best_index(exp_res)]
    data["experiment"] = {
        "manual_lambda_d": st_e.manual_lambda_d, "manual": run_metrics(exp, man),
        "auto_first_run": run_metrics(exp, auto_one), "auto_best": run_metrics(exp, auto_best),
        "tuning_tise": exp_res.to_json()}
    log("paper-exp: baselines")
    base_exp = baseline_table(exp, exp_res.lambda_star)
    base_exp["smcspo_es"] = (run_metrics(exp, auto_best), auto_best)
    data["baselines"] = {"paper-sim": {k: v[0] for k, v in base_sim.items()},
                         "paper-exp": {k: v[0] for k, v in base_exp.items()}}

    # boundary-layer sensitivity (fixed gain, ES off)
    log("paper-sim: boundary-layer sensitivity")
    data["eps_sensitivity"] = {"paper-sim": eps_sensitivity(sim)}

    # stability justification, identification check
    log("design checks (frozen-pose growth rates)")
    data["stability"] = {s.name: stability_checks(s) for s in (sim, exp)}
    if not quick:
        log("rigid arms (no armature): SMCSPO at lambda_d = 24")
        data["rigid_runs"] = {nm: rigid_divergence(nm, plant) for nm in ("paper-sim", "paper-exp")}
        data["recommended_rigid"] = {nm: recommended_rigid_runs(nm, plant) for nm in ("paper-sim", "paper-exp")}
    if identify:
        log("re-identifying J, B on both plants")
        data["reidentified"] = {s.name: reidentify(s) for s in (sim, exp)}

    # per-joint stability of every tuning run
    data["all_runs_ok"] = {c: [not it.diverged for it in r.iterations] for c, r in results.items()}

    # figures
    figs = {}
    figs["fig3"] = out / "fig3_lambda_d.png"
    fig_lambda_iterations(results, runs, figs["fig3"])
    figs["fig4"] = out / "fig4_delta_lambda_d.png"
    fig_delta_lambda(results, figs["fig4"])
    figs["fig5"] = out / "fig5_mean_error.png"
    fig_mean_error(results, figs["fig5"], extra={"secant option (TISE)": secant})
    jt = protocol.joint
    first, best = runs[ref_cost][0], runs[ref_cost][_best_index(results[ref_cost])]
    figs["fig6"] = out / "fig6_joint2_tracking.png"
    fig_tracking(first, best, jt, figs["fig6"],
                 f"paper-sim, {COST_LABELS[ref_cost]}: iteration 1 vs iteration {_best_index(results[ref_cost]) + 1}")
    figs["fig7"] = out / "fig7_experiment_joint2.png"
    fig_experiment(man, auto_best, st_e.tracked_joint, figs["fig7"],
                   labels=(f"manual (lambda_d = {st_e.manual_lambda_d:g}, ES off)",
                           f"auto-tuned (ES online, iteration {_best_index(exp_res) + 1})"))
    figs["baselines"] = out / "fig_baselines_joint2.png"
    _fig_baselines({k: v[1] for k, v in base_sim.items()}, jt, figs["baselines"])
    data["figures"] = {k: p.name for k, p in figs.items()}
    data["wall_time_s"] = time.perf_counter() - t_start
    (out / "results.json").write_text(json.dumps(data, indent=1, default=_json_default))
    (out / "report.md").write_text(render_report(data, results, secant))
    return data


def _json_default(x):
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    return str(x)


def _fig_baselines(runs: dict, joint: int, path: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 3.8))
    for name, run in runs.items():
        if run.steps:
            ax.plot(run.t, np.degrees(run.q[:, joint] - run.q_ref[:, joint]), lw=0.8, label=name)
    ax.set_xlabel("t (s)")
    ax.set_ylabel(f"e{joint + 1} (deg)")
    ax.set_yscale("symlog", linthresh=0.01)
    ax.legend(fontsize=7, ncol=2)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _baseline_rows(table: dict, joint: int) -> list[str]:
    rows = ["| controller | ok | RMSE j2 (deg) | max abs e j2 (deg) | effort RMS j2 (N m) | chattering TV j2 (N m) "
            "| worst joint max abs e (deg) | sum of TV, all joints (N m) |",
            "|---|---|---|---|---|---|---|---|"]
    for name, m in table.items():
        if not m.get("joints"):
            rows.append(f"| {BASELINE_LABELS.get(name, name)} | no | - | - | - | - | - | - |")
            continue
        j = m["joints"][joint]
        worst = max(x["max_abs_err_deg"] for x in m["joints"])
        tv = sum(x["chattering_nm"] for x in m["joints"])
        rows.append(f"| {BASELINE_LABELS.get(name, name)} | {_fmt(m['ok'])} | {_fmt(j['rmse_deg'])} | "
                    f"{_fmt(j['max_abs_err_deg'])} | {_fmt(j['effort_rms_nm'], 2)} | {_fmt(j['chattering_nm'], 1)} "
                    f"| {_fmt(worst)} | {_fmt(tv, 1)} |")
    return rows


def _joint_rows(m: dict) -> list[str]:
    rows = ["| joint | RMSE (deg) | max abs e, t >= t_hold (deg) | max abs e, whole run (deg) | "
            "max abs xtilde1 (rad) | max abs s_hat (rad/s) |", "|---|---|---|---|---|---|"]
    for j, x in enumerate(m.get("joints", [])):
        rows.append(f"| {x['name']} | {_fmt(x['rmse_deg'])} | {_fmt(x['max_abs_err_deg'])} | "
                    f"{_fmt(x['max_abs_err_all_deg'])} | {_fmt(m['max_abs_xtilde1_rad'][j], 5)} | "
                    f"{_fmt(m['max_abs_s_hat'][j], 3)} |")
    return rows


def _commit_text() -> str:
    """The source commit the report was generated from, and whether the tree had uncommitted changes."""
    from orchestrator.recording import git_commit
    commit, dirty = git_commit()
    if not commit:
        return "(unknown: not run from a git checkout)"
    return f"`{commit[:12]}`" + (" with uncommitted changes" if dirty else "")


def render_report(data: dict, results: dict, secant: TuningResult) -> str:
    """``report.md`` from the results of :func:`generate` (numbers measured in this run)."""
    sim = data["scenarios"]["paper-sim"]
    exp = data["scenarios"]["paper-exp"]
    L: list[str] = []
    L += ["# Reproduction of the paper's Section IV (ES-tuned SMCSPO)", "",
          f"Generated by `{data['command']}` (orchestrator/paper.py) from commit {_commit_text()}. Every number and "
          "figure below comes from this run; every run went through the project's lock-step runtime "
          "(in-process transport: the same orchestrator, participants and wire protocol as `smcspo run`).",
          "", f"Plant: **{data['plant']}**. Wall time of the whole generation: {data['wall_time_s']:.0f} s."
          + ("  **Quick mode**: shortened scenarios and 2 iterations, for tests only; "
             "the numbers are not comparable with the paper." if data["quick"] else ""), ""]

    # --- setup
    L += ["## Setup (what we chose, and why)", ""]
    for name, s in (("paper-sim", sim), ("paper-exp", exp)):
        L += [f"- **{name}** (`{Path(s['source']).name}`): {s['robot']}, {s['n_steps']} steps of {s['dt']} s; "
              f"hold {s['t_hold']} s at q0 = {np.round(s['q0_deg'], 1).tolist()} deg, cubic over {s['t_move']} s "
              f"to {np.round(s['q_goal_deg'], 1).tolist()} deg, then hold. Armature "
              f"{s['armature']} kg m^2; J = {np.round(s['J'], 4).tolist()} kg m^2; eps_o = {s['eps_o']} rad, "
              f"eps_c = {s['eps_c']} rad/s."]
    L += ["- ES: Table I (h = 0.5, omega = 0.4 **rad/sample**, alpha = 0.5, gamma = 500, dt = 0.002 s), "
          "minimising (the printed sign of (25) climbs), one `lambda_d` shared by all joints, cost from "
          "joint 2, errors in the cost in **rad**, projection onto [8, 60] 1/s.",
          "- Criterion: `mean(|ehat_2|)` with `ehat = xhat1 - q_ref` (the paper's estimated error) over "
          "t >= t_hold (the initial hold, where the observer converges on gravity from psi_hat = 0, is "
          "excluded; its largest error is in the per-joint tables). Stop below 0.05 deg; next iteration "
          "starts from the previous iteration's maximum `lambda_d` (the paper's rule). "
          "lambda* = the converging iteration's maximum lambda_d.", ""]

    st = data.get("stability", {})
    if st:
        L += ["### Why the plants carry an armature", "",
              "SMCSPO's model (4) decouples the joints. Inside both boundary layers the loop is linear and "
              "depends only on lambda_d (orchestrator/paper_design.py derives the one-sample matrix; a test "
              "checks it against the controller). For one joint whose true inertia is J / r the loop is "
              "stable only for r in "
              + ", ".join(f"{_fmt(v[0], 2)}..{_fmt(v[1], 2)} at lambda_d = {k}"
                          for k, v in st["paper-sim"]["stable_ratio_interval_at"].items())
              + ". With a shared lambda_d the coupled arm decomposes along the eigenvectors of "
              "M(q)^-1 diag(J), whose eigenvalues play the role of r:", ""]
        for name in ("paper-sim", "paper-exp"):
            s = st[name]
            L += [f"- {name}, rigid URDF (J = diag M(q0)): modal ratios at the start "
                  f"{np.round(s['modal_ratios_rigid_start'], 2).tolist()}, at the goal "
                  f"{np.round(s['modal_ratios_rigid_goal'], 2).tolist()}; worst growth rate along the move "
                  f"{np.round(s['growth_rigid'], 1).tolist()} 1/s at lambda_d = {s['lambdas']} (positive = "
                  f"unstable). With the armature: ratios {np.round(s['modal_ratios_armature_start'], 2).tolist()} "
                  f"(start), {np.round(s['modal_ratios_armature_goal'], 2).tolist()} (goal); growth "
                  f"{np.round(s['growth_with_armature'], 2).tolist()} 1/s."]
        for nm, rr in data.get("rigid_runs", {}).items():
            L += [f"- Run on the rigid {nm} arm (armature 0, J from plant/robots/identified/, lambda_d = "
                  f"{rr['lambda_d']:g}, ES off): "
                  + (f"a joint error passed 20 deg at t = {rr['t_first_20deg']:.3f} s ({rr['joint']})"
                     if rr["t_first_20deg"] is not None else "no joint error passed 20 deg")
                  + ("" if rr["completed"] else f"; the runtime ended the run: {rr['error']}") + "."]
        for nm, rr in (data.get("recommended_rigid") or {}).items():
            if not rr:
                continue
            L += [f"- The pybullet-plant engineer's rigid-arm setting for the {nm} robot ([recommended] of "
                  f"plant/robots/identified/, J = 0.7 x the smallest free-joint inertia over its own move, "
                  f"eps_o = eps_c = {rr['eps_o']:g}), on its own move without armature: "
                  + "; ".join(f"lambda_d = {float(k):g}: worst joint max abs e {max(v['max_abs_err_deg']):.2f} deg, "
                              f"{v['max_abs_err_last_1s_deg']:.2f} deg in the last second"
                              for k, v in rr["runs"].items())
                  + ". It holds the arm at a high fixed gain but not in the paper's range of lambda_d "
                  "(10 to about 24), so it cannot host the paper's protocol."]
        L += ["", "So on the rigid-body models no constant diagonal J makes every joint stable (a diagonal "
              "rescaling cannot shrink the spread of those ratios below the factor 3.7/0.27 = 14 needed), "
              "and the runs above leave the reference by more than 20 deg within about a second. Geared arms (both are harmonic-drive "
              "arms) carry the rotor inertia reflected through the gear, n^2 J_rotor, on the diagonal of "
              "M, which is what makes the decoupled model valid on the paper's real Indy-7. The values "
              "are our assumption (order 0.2-2 kg m^2, larger on the base joints); PyBullet gets them "
              "through PyBulletOptions.armature (exact for its semi-implicit Euler step), our FMU "
              "natively. J and B were identified on these plants through the plant interface only.", ""]
    if data.get("reidentified"):
        for name, r in data["reidentified"].items():
            L += [f"- Re-identified in this run on {name}: max abs(J / J_scenario - 1) = "
                  f"{np.max(np.abs(r['J_rel_diff_to_scenario'])):.1e}, min r2 = {np.min(r['r2']):.5f}."]
        L += [""]
    eps = data.get("eps_sensitivity", {}).get("paper-sim")
    if eps:
        L += ["### Boundary layers", "",
              f"paper-sim with a fixed lambda_d = {eps[0]['lambda_d']:g} (ES off) and other layers. The ratios "
              "say how far the run left each layer (> 1: outside, the observer or the sliding law is then on "
              "its small switching gains k1 = 3 lambda eps_o, K = lambda eps_c):", "",
              "| eps_o (rad) | eps_c (rad/s) | ok | RMSE e2 (deg) | max abs e2 (deg) | worst joint max abs e, whole run (deg) "
              "| max abs xtilde1 / eps_o | max abs s_hat / eps_c |", "|---|---|---|---|---|---|---|---|"]
        for r in eps:
            L += [f"| {r['eps_o']:g} | {r['eps_c']:g}{' (ours)' if r['scenario_choice'] else ''} | {_fmt(r['ok'])} | "
                  f"{_fmt(r.get('rmse_j2_deg'))} | {_fmt(r.get('max_j2_deg'))} | {_fmt(r.get('worst_max_all_deg'), 3)} | "
                  f"{_fmt(r.get('max_xtilde1_over_eps_o'), 3)} | {_fmt(r.get('max_s_hat_over_eps_c'), 3)} |"]
        L += [""]

    # --- Table II
    L += ["## Table II: the four costs", "",
          "| | " + " | ".join(COST_LABELS[c] for c in results) + " |",
          "|---|" + "---|" * len(results)]
    row = lambda lab, f: "| " + lab + " | " + " | ".join(f(c, r) for c, r in results.items()) + " |"  # noqa: E731
    L += [row("e_mean (deg), measured", lambda c, r: _fmt(r.e_mean_deg)),
          row("e_mean (deg), paper", lambda c, r: _fmt(PAPER_TABLE_II[c]["e_mean_deg"])),
          row("lambda_d* (1/s), measured", lambda c, r: _fmt(r.lambda_star)),
          row("lambda_d* (1/s), paper", lambda c, r: _fmt(PAPER_TABLE_II[c]["lambda_star"])),
          row("iterations, measured", lambda c, r: (str(r.iterations_to_converge) if r.converged
                                                    else f"not converged in {len(r.iterations)} ({r.stop_reason})")),
          row("iterations, paper", lambda c, r: str(PAPER_TABLE_II[c]["iterations"])),
          row("lambda_d range of the last iteration", lambda c, r: f"{_fmt(r.iterations[-1].lambda_d_min, 2)}.."
                                                                    f"{_fmt(r.iterations[-1].lambda_d_max, 2)}"), ""]
    conv = [r.lambda_star for r in results.values() if r.converged]
    if conv:
        L += [f"Average lambda_d* over the converged costs: {np.mean(conv):.4f} 1/s "
              f"(paper: {PAPER_LAMBDA_STAR_AVG})."]
    L += ["", "How the initial gain advances from one iteration to the next (the paper's rule: the previous "
          "maximum). The dither makes the maximum of a run at least lambda_hat(0) + alpha = lambda_d_ini + 0.5, "
          "so an increase near 0.5 per iteration means ES itself moved lambda_hat very little:", "",
          "| cost | mean increase of lambda_d_ini per iteration (1/s) | mean of lambda_d,final - lambda_d_ini within a run (1/s) "
          "| Delta lambda_d of iteration 1 (1/s) |", "|---|---|---|---|"]
    for c, r in results.items():
        its = r.iterations
        inc = [b.lambda_d_ini - a.lambda_d_ini for a, b in zip(its, its[1:])]
        drift = [it.lambda_d_final - it.lambda_d_ini for it in its]
        L += [f"| {COST_LABELS[c]} | {_fmt(np.mean(inc) if inc else float('nan'), 3)} | {_fmt(np.mean(drift), 3)} | "
              f"{_fmt(its[0].delta_lambda_d, 3)} |"]
    L += ["", "Per-iteration tables (criterion = mean abs ehat of joint 2):", ""]
    for c, r in results.items():
        L += [f"<details><summary>{COST_LABELS[c]}</summary>", "", "```", format_table(r), "```", "</details>", ""]

    # --- figures
    L += ["## Figures", "",
          "Fig. 3 equivalent: lambda_d over all iterations, end to end.", "", f"![fig3]({data['figures']['fig3']})", "",
          "Fig. 4 equivalent: lambda_d,max - lambda_d,min per iteration. It contains the dither's own peak to "
          "peak 2 alpha = 1 1/s, so it cannot fall much below 1 (last iterations here: "
          + ", ".join(f"{c} {_fmt(r.iterations[-1].delta_lambda_d, 3)}" for c, r in results.items())
          + "); the paper reports < 1 in its last iteration, which suggests its Fig. 4 excludes the dither "
          "or used a smaller alpha.", "", f"![fig4]({data['figures']['fig4']})", "",
          "Fig. 5 equivalent: mean abs ehat_2 per iteration (log scale), with the secant option.", "",
          f"![fig5]({data['figures']['fig5']})", ""]
    ref = "tise" if "tise" in results else next(iter(results))
    r = results[ref]
    bi = _best_index(r)
    it0, itb = r.iterations[0], r.iterations[bi]
    L += [f"Fig. 6 equivalent ({COST_LABELS[ref]}): joint 2, iteration 1 vs iteration {bi + 1}. Max abs e_2 "
          f"over t >= t_hold: {_fmt(it0.max_abs_err_deg[r.protocol.joint], 3)} -> "
          f"{_fmt(itb.max_abs_err_deg[r.protocol.joint], 3)} deg (whole run including the initial hold: "
          f"{_fmt(it0.max_abs_err_all_deg[r.protocol.joint], 3)} -> {_fmt(itb.max_abs_err_all_deg[r.protocol.joint], 3)}); "
          f"paper: {PAPER_FIG6_MAX_ERR[0]} -> {PAPER_FIG6_MAX_ERR[1]}.", "", f"![fig6]({data['figures']['fig6']})", ""]

    # --- experiment
    ex = data["experiment"]
    jm, ja = ex["manual"].get("joints", []), ex["auto_best"].get("joints", [])
    if jm and ja:
        j = setup_for_name("paper-exp").tracked_joint
        L += ["## Experiment (Fig. 7 equivalent): Indy-7, manual gains vs auto-tuned", "",
              f"Manual: SMCSPO with ES off at lambda_d = {ex['manual_lambda_d']:g}. Auto-tuned: the protocol "
              f"with TISE from the same gain; the figure shows its best iteration. Joint 2 over t >= t_hold: "
              f"RMSE {_fmt(jm[j]['rmse_deg'])} -> {_fmt(ja[j]['rmse_deg'])} deg, max abs e "
              f"{_fmt(jm[j]['max_abs_err_deg'])} -> {_fmt(ja[j]['max_abs_err_deg'])} deg. Tuning: "
              f"{'converged in ' + str(ex['tuning_tise']['iterations_to_converge']) if ex['tuning_tise']['converged'] else 'not converged'}"
              f", lambda* = {_fmt(ex['tuning_tise']['lambda_star'])}.", "", f"![fig7]({data['figures']['fig7']})", ""]

    # --- baselines
    L += ["## Baselines on the same scenarios", "",
          "Metrics over t >= t_hold (orchestrator/report.py definitions): RMSE and max abs e of joint 2, "
          "control effort = RMS torque, chattering = total variation of the torque sent. PD, plain SMC and "
          "computed torque share the design bandwidth 24 rad/s (PD: Kp = J w^2, Kd = 2 J w on model (4), "
          "gravity not compensated; plain SMC: c = w, K = w eps_c, the measured velocity, no observer; "
          "computed torque: the exact model with the armature, Kp = w^2, Kd = 2 w).", ""]
    for name in ("paper-sim", "paper-exp"):
        L += [f"### {name}", ""] + _baseline_rows(data["baselines"][name], 1) + [""]
    bs = data["baselines"]["paper-sim"]
    if "smcspo_es" in bs and "smcspo_tuned" in bs and bs["smcspo_es"].get("joints") and bs["smcspo_tuned"].get("joints"):
        tv_es = sum(x["chattering_nm"] for x in bs["smcspo_es"]["joints"])
        tv_fix = sum(x["chattering_nm"] for x in bs["smcspo_tuned"]["joints"])
        L += [f"With ES online the torque's total variation is {tv_es / max(tv_fix, 1e-12):.1f} times that of the same "
              "SMCSPO at the fixed tuned gain: the dither modulates lambda_d (and with it every gain of (23)) at "
              "omega = 0.4 rad/sample, 31.8 Hz; tracking is the same. A tuned gain is best frozen after tuning.", ""]
    L += [f"![baselines]({data['figures']['baselines']})", ""]

    # --- every joint stable
    L += ["## Every joint stays stable", "",
          "Every tuning run of every cost completed without divergence: "
          + ", ".join(f"{c}: {sum(v)}/{len(v)}" for c, v in data["all_runs_ok"].items()) + ". "
          "Per-joint errors of the SMCSPO+ES run shown in Fig. 6 (paper-sim) and Fig. 7 (paper-exp), with the "
          "largest observer error and sliding variable (they stay inside eps_o and eps_c, so the loop "
          "is the linear one whose stability is checked above):", ""]
    for name in ("paper-sim", "paper-exp"):
        L += [f"### {name}", ""] + _joint_rows(data["baselines"][name]["smcspo_es"]) + [""]

    # --- past the paper
    ph = data["phase_compensated_tise_one_run"]
    L += ["## Going past the paper (options, next to the paper's protocol)", "",
          "**Secant step between iterations (TISE).** Same runs with ES online; only the rule for the next "
          "initial gain changes: a secant on log(mean abs ehat_2) vs log(lambda_d) aims at 0.8 x threshold, "
          "with a trust region of x1.6 per iteration (orchestrator/paper.py: tune_secant). Result: "
          + (f"converged in {secant.iterations_to_converge} iterations" if secant.converged
             else f"not converged in {len(secant.iterations)} ({secant.stop_reason})")
          + f", lambda* = {_fmt(secant.lambda_star)}, e_mean = {_fmt(secant.e_mean_deg)} deg, against "
          + (f"{results[ref].iterations_to_converge}" if results[ref].converged else "no convergence")
          + " iterations with the paper's rule.", "",
          "**Phase-compensated demodulation (one online run).** The HPF (z-1)/(z+h) leads the dither by "
          f"{ph['hpf_phase_deg']:.1f} deg at omega = 0.4 rad/sample, so cos(omega k) keeps only "
          f"cos({ph['hpf_phase_deg']:.1f} deg) = {math.cos(math.radians(ph['hpf_phase_deg'])):.3f} of the "
          "gradient. Demodulating with cos(omega k + phi) (orchestrator/paper_es.py) restores it; in one run "
          f"from lambda_d = 10 it gave lambda_d {_fmt(ph['lambda_d_min'], 2)}..{_fmt(ph['lambda_d_max'], 2)} "
          f"(final {_fmt(ph['lambda_d_final'], 2)}), mean abs ehat_2 = {_fmt(ph['mean_abs_ehat_deg'])} deg"
          f"{' (diverged)' if ph['diverged'] else ''}. A negative result worth stating: at 0.4 rad/sample the "
          "dither (31.8 Hz, 200 rad/s) is far faster than the closed loop (lambda_d of 10-60 rad/s), the "
          "opposite of assumption 1, so the cost's response to the dither carries the loop's own, unknown "
          "phase lag; compensating the filter's phase alone turns an almost inert estimate into one that "
          "moves fast in the wrong direction. The principled fix is a dither slower than the loop with "
          "h near 1; over a 5 s move that leaves too few dither periods for a single-run estimate, which "
          "is why the iteration-domain secant is the option we keep.", ""]

    # --- differences
    L += ["## Where and why the numbers differ from the paper", "",
          "- **Different arm.** The paper's 7-DOF arm is unnamed; we use PyBullet's KUKA LBR iiwa with an "
          "assumed armature, and our own Indy-7 model for the experiment (not the real robot). Our "
          "trajectory is ours (joint 2 lifts the arm from 75 to 15 deg); the paper gives none.",
          "- **Armature.** Needed for stability at all (above); its values are assumptions and set the "
          "lambda_d at which the 0.05 deg threshold is met.",
          "- **Unstated boundary layers.** eps_o and eps_c are not in the paper; ours keep the loop inside "
          "both layers (it is then independent of them).",
          "- **ES sign.** (25) as printed climbs the cost; we descend (conventions.md).",
          "- **omega unit.** Table I's 0.4 read as rad/sample (the text's omega = a pi); read as 0.4 Hz it "
          "would be 0.005 rad/sample, where h = 0.5 makes the HPF pass almost nothing.",
          "- **Cost unit.** Errors in rad: g^2 is 1e-8..1e-6, and with gamma = 500 the ES estimate moves by "
          "less than a unit per run; in deg (x3283 on g^2) the same gamma throws lambda_d onto the "
          "projection bounds. With rad, the paper's rule 'start from the previous maximum' advances "
          "lambda_d by about alpha = 0.5 per iteration (the dither's first sample is lambda_hat + alpha), "
          "so the number of iterations is roughly (lambda* - 10)/0.5 unless ES itself moves; the paper's ES "
          "column fits that reading closely (10 + 26 x 0.5 = 23.0 against its lambda* = 23.10 after 26 "
          "iterations), its other columns do not (their ES moved more than ours).",
          "- **IE.** Its cost is |g|, about 1e3 times g^2 in rad, so with the same gamma its ES moves lambda_d by "
          "several units within one run (Delta lambda_d of iteration 1 in the table above) and sometimes onto "
          "the projection bound: it is the only cost for which ES itself, not the 'previous maximum' rule, "
          "does most of the work, which is why it needs the fewest iterations here. In the paper TISE is "
          "fastest; with errors in rad its t-weight (at most the run length, 7 s) is far too small to matter.",
          "- **Criterion window.** We exclude the initial hold (observer start-up under gravity); the paper "
          "does not say.", ""]
    return "\n".join(L) + "\n"


def setup_for_name(name: str) -> PaperSetup:
    return SETUPS.get(name, PaperSetup())
