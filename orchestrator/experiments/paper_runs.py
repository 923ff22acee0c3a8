"""The paper's runs: its two set-ups, one run through the lock-step runtime, the tuning protocol, baselines,
design checks.

Every run goes through the project's lock-step runtime
(:func:`orchestrator.runtime.inprocess.run_fast`, what ``smcspo run --in-process``
runs: the protocol's order and checks, the trajectory bit for bit of the
message path, :data:`IN_PROCESS_PATH` ``= "messages"`` runs that path instead); an
:class:`ArraySink` collects the :class:`~orchestrator.runtime.records.StepRecord` of
every step. Nothing here simulates on its own.

- :func:`load_paper_scenario` / :func:`build_plant`: a scenario and its plant,
  with the scenario's ``[plant] armature`` (both plants apply it).
- :func:`run_controller`: one run of any controller with the ``step(...)``
  interface (SMCSPO+ES, fixed-gain SMCSPO, the baselines of :mod:`controller.baselines`).
- :func:`make_run_once` / :func:`tune_scenario`: the paper's protocol
  (:func:`orchestrator.experiments.tuning.tune`) on a scenario for one cost of Table II.
- :func:`tune_secant`: the option going past the paper (see its docstring).
- :func:`baseline_table`: RMSE, max error, effort, chattering per controller.

Metrics windows: the tuning criterion and the baseline metrics use the samples
with ``t >= t_hold`` (the move and the final hold); the initial hold, where the
observer converges from ``psi_hat = 0`` under gravity, is excluded and its
largest error reported separately (``max_abs_err_all_deg``).
"""

from __future__ import annotations

import dataclasses
import math
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from smcspo.common.errors import ScenarioError
from smcspo.orchestrator.experiments.tuning import (IterationResult, TuningProtocol, TuningResult, iteration_metrics,
                                             tune, tuning_result)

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


def setup_for_name(name: str) -> PaperSetup:
    return SETUPS.get(name, PaperSetup())


# --------------------------------------------------------------------------- scenario and plant
def load_paper_scenario(name: str, *, plant: str | None = None, overrides: Sequence[str] = ()):
    """Load a scenario (``plant`` overrides ``plant.kind``), validated by :mod:`orchestrator.runtime.scenario`."""
    from smcspo.orchestrator.runtime.scenario import load_scenario
    ov = list(overrides)
    if plant:
        ov.append(f'plant.kind="{plant}"')
    return load_scenario(name, ov)


def armature_of(scn) -> np.ndarray:
    """The scenario's armature, kg m^2 per joint (``[plant] armature``; zeros if absent)."""
    opts = {"pybullet": scn.pybullet_options, "mujoco": scn.mujoco_options}.get(scn.plant_kind, scn.fmu_options)
    a = opts.get("armature", 0.0)
    return np.broadcast_to(np.asarray(a, dtype=float), (scn.n_joints,)).copy()


def build_plant(scn):
    """The scenario's plant, with its armature (both plants apply ``[plant] armature`` themselves)."""
    return scn.build_plant()


def quick_overrides(duration: float = 1.2, t_hold: float = 0.3, t_move: float = 0.7) -> list[str]:
    """Scenario overrides of ``--quick`` (short runs for tests), s."""
    return [f"time.duration={duration}", f"trajectory.t_hold={t_hold}", f"trajectory.t_move={t_move}"]


# --------------------------------------------------------------------------- one run
#: "fast" (one thread, :func:`orchestrator.runtime.inprocess.run_fast`) or "messages" (the orchestrator
#: and both participants over the in-process bus): the same results bit for bit.
IN_PROCESS_PATH = "fast"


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
        """A :class:`orchestrator.runtime.records.StepBlock`: the rows ``k0 .. k0+m-1`` at once."""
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
    from smcspo.orchestrator.runtime.inprocess import run_fast
    from smcspo.orchestrator.runtime.participants import run_in_process
    from smcspo.orchestrator.runtime.runs import orchestrator_config

    run_id = f"{scn.name}-{label}-{uuid.uuid4().hex[:8]}".replace("_", "-")
    plant = build_plant(scn)
    sink = ArraySink(scn.n_steps, scn.n_joints)
    try:
        runner = run_fast if IN_PROCESS_PATH == "fast" else run_in_process
        res = runner(orchestrator_config(scn, run_id), plant, np.array(scn.q0), np.array(scn.qd0),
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
    from smcspo.controller.adaptive import ControllerConfig
    return ControllerConfig.from_mapping({**scn.controller, **changes}, dt=scn.dt, n_joints=scn.n_joints)


def _adaptive(scn, variant: str = "paper", **changes):
    from smcspo.controller.adaptive import AdaptiveController
    cfg = controller_config(scn, **changes)
    if variant == "phase":
        from smcspo.orchestrator.experiments.paper_es import PhaseCompensatedController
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
                           lambda_from_s=(float(scn.controller.get("t_start", 1.0))
                                          if float(scn.controller.get("lambda_start", 0.0)) > 0 else 0.0),
                           joint_names=scn.joint_names, tau=run.tau)
    if not run.ok:
        it = dataclasses.replace(it, diverged=True)
    return it


def make_run_once(scn, cost: str, *, joint: int | None = None, variant: str = "paper",
                  keep_runs: list | None = None, step_progress=None) -> Callable[[float], IterationResult]:
    """``run_once(lambda_d_ini) -> IterationResult``: one full run with ES online and ``cost``.

    ``variant``: ``"paper"`` (the controller as specified) or ``"phase"``
    (phase-compensated demodulation, :mod:`orchestrator.experiments.paper_es`).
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
    Stops like :func:`orchestrator.experiments.tuning.tune`.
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
def baseline_names(lambda_star: float | None = None) -> list[str]:
    """The baselines :func:`baseline_controllers` builds (``smcspo_tuned`` only with a finite ``lambda_star``)."""
    tuned = ["smcspo_tuned"] if lambda_star is not None and math.isfinite(lambda_star) else []
    return ["smcspo_manual", *tuned, "pd", "smc", "ctc"]


def baseline_controllers(scn, lambda_star: float | None = None, names: Sequence[str] | None = None) -> dict:
    """name -> controller for the baseline table (all on the scenario's J, B and limits); only ``names`` if given.

    - ``smcspo_manual``: SMCSPO, ES off, ``lambda_d`` = the setup's manual gain;
    - ``smcspo_tuned``: SMCSPO, ES off, ``lambda_d = lambda_star`` (if given);
    - ``pd``: Kp = J w^2, Kd = 2 J w - B (critically damped on model (4)), no gravity compensation;
    - ``smc``: plain SMC, ``c = w``, ``K = w eps_c`` (rule (23) without observer), measured velocity;
    - ``ctc``: computed torque with the exact model (PyBullet M, h + the scenario's armature),
      Kp = w^2, Kd = 2 w.

    ``w`` is the setup's ``baseline_bandwidth`` (rad/s).
    """
    from smcspo.controller.baselines import ComputedTorqueController, PDController, PlainSMC, pd_gains_from_model
    from smcspo.orchestrator.experiments.paper_plant import ExactModel

    st = setup_for(scn)
    c = controller_config(scn)
    w = st.baseline_bandwidth
    wanted = set(baseline_names(lambda_star) if names is None else names)
    out = {}
    if "smcspo_manual" in wanted:
        out["smcspo_manual"] = _adaptive(scn, lambda_d_ini=st.manual_lambda_d, es_enabled=False)
    if "smcspo_tuned" in wanted and lambda_star is not None and math.isfinite(lambda_star):
        lam = float(min(max(lambda_star, float(np.min(c.lambda_min))), float(np.max(c.lambda_max))))
        out["smcspo_tuned"] = _adaptive(scn, lambda_d_ini=lam, es_enabled=False)
    Kp, Kd = pd_gains_from_model(c.J, np.maximum(c.B, 0.0), w, 1.0)
    if "pd" in wanted:
        out["pd"] = PDController(Kp, Kd, c.tau_max)
    if "smc" in wanted:
        out["smc"] = PlainSMC(J=c.J, B=np.maximum(c.B, 0.0), c=w, K=w * c.eps_c, eps_c=c.eps_c,
                              tau_max=c.tau_max, dt=scn.dt)
    if "ctc" in wanted:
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
    """Per-joint metrics over ``t >= t_hold`` (orchestrator.recording.report definitions) plus the whole-run max
    error."""
    from smcspo.orchestrator.recording.report import joint_metrics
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


def baseline_run(scn, lambda_star: float | None, name: str) -> tuple[dict, RunData]:
    """Run the baseline ``name`` of :func:`baseline_controllers` on ``scn``: (metrics, RunData)."""
    run = run_controller(scn, baseline_controllers(scn, lambda_star, [name])[name], label=name)
    return run_metrics(scn, run), run


def baseline_table(scn, lambda_star: float | None = None, engine=None) -> dict:
    """Run every baseline on ``scn``; name -> (metrics, RunData).

    ``engine`` (:class:`~orchestrator.experiments.engine.Engine`): where the
    runs go (default: one after the other here); the results do not depend on it.
    """
    names = baseline_names(lambda_star)
    if engine is None:
        return {name: baseline_run(scn, lambda_star, name) for name in names}
    return dict(zip(names, engine.map(baseline_run, [(scn, lambda_star, name) for name in names])))


# --------------------------------------------------------------------------- design checks
def stability_checks(scn, lambdas=(8.0, 10.0, 24.0, 40.0, 60.0)) -> dict:
    """Frozen-pose growth rates along the move, with and without the scenario's armature (1/s)."""
    from smcspo.orchestrator.experiments.paper_design import modal_ratios, path_growth_rates, stable_ratio_interval
    from smcspo.orchestrator.experiments.paper_plant import ExactModel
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
    """SMCSPO (ES off) on the scenario's robot *without* armature, J, B from the identified rigid fit.

    Returns the first time any joint's error exceeds 20 deg (None if never), which joint, and whether
    the runtime completed the run (a non-finite state ends it with an error).
    """
    from smcspo.plant.identify import identified_path, load_identified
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
    """The identified rigid-arm setting (``[recommended]`` of the identified file) at some gains.

    That table (J = 0.7 x the smallest free-joint inertia over its own move, eps_o = eps_c = 0.05) is
    run on its own move without armature, ES off; returns the largest error of every joint (deg) over the
    whole run and over its last second, per ``lambda_d``. None if the file has no such table.
    """
    import tomllib

    from smcspo.plant.identify import identified_path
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
    from smcspo.plant.identify import identify
    plant = build_plant(scn)
    try:
        r = identify(plant, np.array(scn.q0))
    finally:
        plant.close()
    J_s = np.asarray(scn.controller["J"], dtype=float)
    return {"J": r.J.tolist(), "B": r.B.tolist(), "r2": r.r2.tolist(),
            "J_rel_diff_to_scenario": (r.J / J_s - 1.0).tolist()}

