"""Reproduce the paper's Section IV: iterative ES tuning, Table II, Figs. 3-7, baselines.

:func:`generate` runs everything of :mod:`.paper_runs` and writes ``DIR``
(PNGs from :mod:`.paper_figures`, ``report.md`` from :mod:`.paper_report`,
``results.json``). The run-level API of :mod:`.paper_runs` is re-exported here.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from smcspo.orchestrator.experiments.paper_figures import (_fig_baselines, fig_delta_lambda, fig_experiment,
                                                    fig_lambda_iterations, fig_mean_error, fig_tracking)
from smcspo.orchestrator.experiments.paper_report import _best_index, best_iteration_label, render_report
from smcspo.orchestrator.experiments import es_cycles, self_tune
from smcspo.orchestrator.experiments.engine import Engine
from smcspo.orchestrator.experiments.paper_runs import (COST_LABELS, COSTS, PAPER_TABLE_II, ArraySink, RunData,
                                                 _adaptive, armature_of, baseline_names, baseline_run,
                                                 baseline_table, build_plant,
                                                 controller_config, eps_sensitivity, load_paper_scenario,
                                                 make_run_once, quick_overrides, recommended_rigid_runs,
                                                 reidentify, rigid_divergence, run_controller, run_metrics,
                                                 setup_for, setup_for_name, stability_checks, tune_scenario,
                                                 tune_secant)
from smcspo.orchestrator.experiments.tuning import TuningProtocol, TuningResult


def startup_comparison(scn) -> dict:
    """Start-up max |e| per joint (t < t_hold, deg) of one ES run from ``lambda_d_ini``, with the
    scenario's start-up gain schedule ("after") and with ``lambda_start = 0`` ("before")."""
    from smcspo.orchestrator.runtime.runs import phase_metrics

    out = {"lambda_start": float(scn.controller.get("lambda_start", 0.0)),
           "t_start_s": float(scn.controller.get("t_start", 1.0)), "joint_names": list(scn.joint_names)}
    for key, changes in (("before", {"lambda_start": 0.0}), ("after", {})):
        run = run_controller(scn, _adaptive(scn, **changes), f"startup-{key}")
        m = phase_metrics(run.q[:run.steps], run.q_ref[:run.steps], scn.dt, scn.t_hold, 0.0)
        out[key] = {"ok": bool(run.ok),
                    "startup_max_abs_err_deg": [x["startup_max_abs_err_deg"] for x in m],
                    "max_abs_err_after_startup_deg": [x["max_abs_err_after_startup_deg"] for x in m]}
    return out


def generate(out_dir: str | Path, *, quick: bool = False, plant: str | None = None,
             costs: Sequence[str] = COSTS, max_iterations: int = 30, identify: bool | None = None,
             log: Callable[[str], None] = lambda m: None, engine: Engine | None = None,
             progress: Callable[[int, int, str], None] | None = None,
             robustness: str | Path | None = None) -> dict:
    """Regenerate the whole reproduction into ``out_dir``; return the results dict (also ``results.json``).

    Parameters
    ----------
    quick : bool
        Shortened scenarios (:func:`quick_overrides`) and 2 iterations: for tests.
    plant : {"pybullet", "fmu", "mujoco"}, optional
        Override both scenarios' plant.
    costs : sequence of str
        Table II columns to run.
    max_iterations : int
        Iteration limit of the protocol (paper's longest run: 26).
    identify : bool, optional
        Re-identify J, B on each scenario's plant (default: not in quick mode).
    engine : Engine, optional
        Where the independent runs go (the four costs, the experiment, the
        baselines, the robustness checks): default one after the other in
        this process; a Dask engine runs them at once. The results are the
        same either way (only wall times differ).
    progress : callable, optional
        ``progress(done, total, what)`` as the work advances: ``total`` is the number of
        independent parts plus two (the baselines, then the figures and the report),
        ``what`` the part just finished.
    robustness : path, optional
        A ``robustness.json`` written by ``smcspo robustness``: the report shows its summary
        table and figure (the study is its own command: it is not re-run here).
    """
    engine = engine if engine is not None else Engine.serial()
    t_start = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ov = quick_overrides() if quick else []
    sim = load_paper_scenario("paper-sim", plant=plant, overrides=ov)
    exp = load_paper_scenario("paper-exp", plant=plant, overrides=ov)
    n_it = 2 if quick else int(max_iterations)
    protocol = TuningProtocol(joint=setup_for(sim).tracked_joint, max_iterations=n_it)
    identify = (not quick) if identify is None else identify
    cmd = _command_line(out_dir, quick, plant, max_iterations, costs, robustness)
    rob = _read_robustness(Path(robustness)) if robustness is not None else None
    data: dict = {"quick": quick, "plant": sim.plant_kind, "command": cmd,
                  "scenarios": {scn.name: _scenario_summary(scn) for scn in (sim, exp)},
                  "paper_table_ii": PAPER_TABLE_II}
    st_e = setup_for(exp)
    calls = _independent_calls(sim, exp, costs, protocol, n_it, quick, plant, identify)
    labels = list(calls)
    log(f"{len(labels)} independent parts on {engine.description}")
    t_part = time.perf_counter()
    advance = _Progress(progress, len(labels) + 2)

    def part_done(i: int) -> None:
        log(f"  done ({time.perf_counter() - t_part:.0f} s): {labels[i]}")
        advance(labels[i])

    values = engine.run_all(list(calls.values()), done=part_done)
    part = dict(zip(labels, values))
    data["startup"] = {s.name: part[f"{s.name}: start-up with and without the start-up gain schedule"]
                       for s in (sim, exp)}
    data["es_cycles"] = part["paper-sim-cycles: ES over cycles in one run (ideal arm, noise sweep, noisy arm)"]
    data["self_tune"] = part["self-tune: ES over cycles from a low gain against fixed gains, before and after a change"]

    # Table II: the paper's protocol for each cost
    tuned = {cost: part[f"paper-sim: tuning with cost {cost} (up to {n_it} iterations)"] for cost in costs}
    results: dict[str, TuningResult] = {c: t[0] for c, t in tuned.items()}
    runs: dict[str, list[RunData]] = {c: t[1] for c, t in tuned.items()}
    data["table_ii"] = {c: r.to_json() for c, r in results.items()}

    # going past the paper: the secant rule between iterations (TISE), and one phase-compensated run
    secant = part["paper-sim: secant option (TISE)"]
    data["secant_tise"] = secant.to_json()
    data["phase_compensated_tise_one_run"] = _phase_summary(
        sim, protocol, part["paper-sim: one run with phase-compensated demodulation (TISE)"])

    ref_cost = "tise" if "tise" in results else next(iter(results))
    man, auto_best, exp_res, base_sim = _experiment_and_baselines(data, engine, log, part, sim, exp, st_e,
                                                                  results, runs, ref_cost)
    advance("baselines")

    data.update(_design_parts(part, sim, exp, quick, identify))

    # per-joint stability of every tuning run
    data["all_runs_ok"] = {c: [not it.diverged for it in r.iterations] for c, r in results.items()}

    # figures
    figs = _figures(out, data, results, runs, secant, ref_cost, protocol.joint, man, auto_best, exp_res, st_e,
                    base_sim)
    if rob is not None:
        data["robustness"] = _robustness_summary(rob, robustness, out, setup_for(sim).tracked_joint)
    data["figures"] = {k: p.name for k, p in figs.items()}
    data["wall_time_s"] = time.perf_counter() - t_start
    (out / "results.json").write_text(json.dumps(data, indent=1, default=_json_default))
    (out / "report.md").write_text(render_report(data, results, secant))
    advance("figures and report")
    return data


class _Progress:
    """``progress(done, total, what)`` of :func:`generate`, told at the start and after each part."""

    def __init__(self, progress: Callable[[int, int, str], None] | None, total: int):
        self.progress, self.total, self.done = progress, total, 0
        if progress is not None:
            progress(0, total, "")

    def __call__(self, what: str) -> None:
        self.done += 1
        if self.progress is not None:
            self.progress(self.done, self.total, what)


def _design_parts(part: dict, sim, exp, quick: bool, identify: bool) -> dict:
    """The report's design checks from the independent parts: boundary-layer sensitivity (fixed gain,
    ES off), the stability justification, the rigid arms (not in quick mode), the re-identification."""
    names = ("paper-sim", "paper-exp")
    out = {"eps_sensitivity": {"paper-sim": part["paper-sim: boundary-layer sensitivity"]},
           "stability": {s.name: part[f"{s.name}: design checks (frozen-pose growth rates)"] for s in (sim, exp)}}
    if not quick:
        out["rigid_runs"] = {nm: part[f"{nm}: rigid arm (no armature), SMCSPO at lambda_d = 24"] for nm in names}
        out["recommended_rigid"] = {nm: part[f"{nm}: the recommended rigid-arm setting"] for nm in names}
    if identify:
        out["reidentified"] = {s.name: part[f"{s.name}: re-identifying J, B"] for s in (sim, exp)}
    return out


def _experiment_and_baselines(data: dict, engine: Engine, log, part: dict, sim, exp, st_e, results, runs,
                              ref_cost: str):
    """``data["experiment"]`` (manual fixed gain vs auto-tuned, ES online, and the protocol on it) and
    ``data["baselines"]`` (paper-sim at the ``ref_cost`` lambda*, paper-exp at its own); what the
    figures need of them: the manual run, the best auto-tuned run, paper-exp's tuning, paper-sim's
    baselines (name -> (metrics, run))."""
    man = part["paper-exp: manual gains"]
    exp_res, keep_e = part["paper-exp: tuning with cost tise"]
    auto_one = keep_e[0]
    auto_best = keep_e[_best_index(exp_res)]
    base_sim, base_exp = _baselines(engine, log, sim, exp, results[ref_cost].lambda_star, exp_res.lambda_star)
    es_run_sim = runs[ref_cost][_best_index(results[ref_cost])]
    base_sim["smcspo_es"] = (run_metrics(sim, es_run_sim), es_run_sim)
    data["experiment"] = {
        "manual_lambda_d": st_e.manual_lambda_d, "manual": run_metrics(exp, man),
        "auto_first_run": run_metrics(exp, auto_one), "auto_best": run_metrics(exp, auto_best),
        "tuning_tise": exp_res.to_json()}
    base_exp["smcspo_es"] = (run_metrics(exp, auto_best), auto_best)
    data["baselines"] = {"paper-sim": {k: v[0] for k, v in base_sim.items()},
                         "paper-exp": {k: v[0] for k, v in base_exp.items()}}
    return man, auto_best, exp_res, base_sim


def _baselines(engine: Engine, log, sim, exp, lam_sim: float, lam_exp: float) -> tuple[dict, dict]:
    """The baseline controllers on paper-sim at ``lam_sim`` and on paper-exp at ``lam_exp`` (the tuned
    gains): name -> (metrics, run) for each scenario."""
    log(f"baselines (paper-sim at lambda* = {lam_sim:.3f}, paper-exp at {lam_exp:.3f})")
    jobs = [(s, lam, nm) for s, lam in ((sim, lam_sim), (exp, lam_exp)) for nm in baseline_names(lam)]
    base_runs = engine.map(baseline_run, jobs)
    base_sim = {nm: r for (s, _, nm), r in zip(jobs, base_runs) if s is sim}
    base_exp = {nm: r for (s, _, nm), r in zip(jobs, base_runs) if s is exp}
    return base_sim, base_exp


def _phase_summary(sim, protocol: TuningProtocol, phase_it) -> dict:
    """The one run with phase-compensated demodulation: the HPF's phase and what the run gave."""
    from smcspo.orchestrator.experiments.paper_es import hpf_phase
    c0 = controller_config(sim)
    return {"hpf_phase_deg": math.degrees(hpf_phase(c0.omega_rad_per_sample, c0.h)),
            "lambda_d_min": phase_it.lambda_d_min, "lambda_d_max": phase_it.lambda_d_max,
            "lambda_d_final": phase_it.lambda_d_final,
            "mean_abs_ehat_deg": float(protocol.criterion_deg(phase_it)), "diverged": phase_it.diverged}


def _command_line(out_dir, quick: bool, plant: str | None, max_iterations: int, costs: Sequence[str],
                  robustness) -> str:
    """The ``smcspo paper`` command that makes this report (shown in it)."""
    cmd = f"smcspo paper --out {out_dir}" + (" --quick" if quick else "") + (f" --plant {plant}" if plant else "")
    if not quick and int(max_iterations) != 30:
        cmd += f" --max-iterations {int(max_iterations)}"
    if tuple(costs) != COSTS:
        cmd += " --costs " + " ".join(costs)
    if robustness is not None:
        cmd += f" --robustness {robustness}"
    return cmd


def _read_robustness(rob_path: Path) -> dict:
    """The ``robustness.json`` of ``smcspo robustness`` given by ``--robustness``."""
    try:
        return json.loads(rob_path.read_text())
    except (OSError, ValueError) as exc:
        from smcspo.common.errors import ScenarioError
        raise ScenarioError(f"--robustness {rob_path}: cannot read a robustness.json of `smcspo robustness` "
                            f"({exc})") from exc


def _scenario_summary(scn) -> dict:
    """What the report says of one of the two scenarios."""
    return {
        "source": scn.source, "robot": scn.robot, "plant": scn.plant_kind, "n_steps": scn.n_steps,
        "dt": scn.dt, "t_hold": scn.t_hold, "t_move": scn.t_move, "q0_deg": np.degrees(scn.q0).tolist(),
        "q_goal_deg": np.degrees(scn.q_goal).tolist(), "armature": armature_of(scn).tolist(),
        "J": list(scn.controller["J"]), "B": list(scn.controller["B"]),
        "eps_o": scn.controller.get("eps_o"), "eps_c": scn.controller.get("eps_c"),
        "setup": dataclasses.asdict(setup_for(scn))}


def _independent_calls(sim, exp, costs, protocol, n_it: int, quick: bool, plant, identify: bool
                       ) -> dict[str, tuple[Callable, tuple]]:
    """The parts that need no other part's result: label -> (function, arguments), longest first.

    They run as one batch of independent calls on the engine; then the baselines, which need the
    tuned lambda*. Every call is deterministic, so where it runs changes no number."""
    protocol_e = TuningProtocol(joint=setup_for(exp).tracked_joint, max_iterations=n_it)
    calls: dict[str, tuple[Callable, tuple]] = {}
    for cost in costs:
        calls[f"paper-sim: tuning with cost {cost} (up to {n_it} iterations)"] = (_job_tune, (sim, cost, protocol))
    calls["paper-exp: tuning with cost tise"] = (_job_tune, (exp, "tise", protocol_e))
    calls["paper-sim: secant option (TISE)"] = (_job_secant, (sim, protocol))
    calls["paper-sim: boundary-layer sensitivity"] = (eps_sensitivity, (sim,))
    calls["paper-sim: one run with phase-compensated demodulation (TISE)"] = (_job_phase, (sim,))
    calls["paper-exp: manual gains"] = (_job_manual, (exp,))
    for s in (sim, exp):
        calls[f"{s.name}: design checks (frozen-pose growth rates)"] = (stability_checks, (s,))
    if not quick:
        for nm in ("paper-sim", "paper-exp"):
            calls[f"{nm}: rigid arm (no armature), SMCSPO at lambda_d = 24"] = (rigid_divergence, (nm, plant))
            calls[f"{nm}: the recommended rigid-arm setting"] = (recommended_rigid_runs, (nm, plant))
    if identify:
        for s in (sim, exp):
            calls[f"{s.name}: re-identifying J, B"] = (reidentify, (s,))
    for s in (sim, exp):
        calls[f"{s.name}: start-up with and without the start-up gain schedule"] = (startup_comparison, (s,))
    calls["paper-sim-cycles: ES over cycles in one run (ideal arm, noise sweep, noisy arm)"] = (
        es_cycles.run_all, (quick, None, plant))
    calls["self-tune: ES over cycles from a low gain against fixed gains, before and after a change"] = (
        self_tune.run_all, (quick, plant))
    return calls


def _figures(out: Path, data: dict, results, runs, secant, ref_cost: str, jt: int, man, auto_best, exp_res, st_e,
             base_sim: dict) -> dict[str, Path]:
    """Draw the report's figures into ``out``: name -> file."""
    figs = {}
    figs["fig3"] = out / "fig3_lambda_d.png"
    fig_lambda_iterations(results, runs, figs["fig3"])
    figs["fig4"] = out / "fig4_delta_lambda_d.png"
    fig_delta_lambda(results, figs["fig4"])
    figs["fig5"] = out / "fig5_mean_error.png"
    fig_mean_error(results, figs["fig5"], extra={"secant option (TISE)": secant})
    first, best = runs[ref_cost][0], runs[ref_cost][_best_index(results[ref_cost])]
    figs["fig6"] = out / "fig6_joint2_tracking.png"
    ref_res, best_i = results[ref_cost], _best_index(results[ref_cost])
    fig_tracking(first, best, jt, figs["fig6"],
                 f"paper-sim, {COST_LABELS[ref_cost]}: iteration 1 vs iteration {best_i + 1}",
                 best_label=best_iteration_label(ref_res, best_i))
    figs["fig7"] = out / "fig7_experiment_joint2.png"
    fig_experiment(man, auto_best, st_e.tracked_joint, figs["fig7"],
                   labels=(f"manual (lambda_d = {st_e.manual_lambda_d:g}, ES off)",
                           f"auto-tuned (ES online, iteration {_best_index(exp_res) + 1})"))
    figs["baselines"] = out / "fig_baselines_joint2.png"
    _fig_baselines({k: v[1] for k, v in base_sim.items()}, jt, figs["baselines"])
    figs["es_cycles"] = out / "fig_es_cycles.png"
    ec = data["es_cycles"]
    es_cycles.figure(ec["sweep"], ec["noise_es"], ec["ideal"], figs["es_cycles"])
    return figs


def _robustness_summary(rob: dict, robustness: str | Path, out: Path, joint: int) -> dict:
    """The report's summary of a ``robustness.json`` (its table and figure, relative to ``out``)."""
    import os

    from smcspo.orchestrator.experiments import robustness as rb
    rob_path = Path(robustness)
    rob_fig = rob_path.parent / "robustness.png"
    return {"source": str(robustness), "setup": rob.get("setup", {}),
            "runs": len(rob.get("runs", [])), "wall_time_s": rob.get("wall_time_s"),
            "payloads_kg": sorted({r["condition"]["payload_kg"] for r in rob.get("runs", [])}),
            "friction_scales": sorted({r["condition"]["friction_scale"] for r in rob.get("runs", [])}),
            "summary_lines": rb.summary_lines(rob, joint),
            "figure": os.path.relpath(rob_fig, out) if rob_fig.is_file() else None,
            "report": os.path.relpath(rob_path.parent / "robustness.md", out)}


# --------------------------------------------------------------------------- the independent parts
# Module-level functions, so that a Dask worker finds them by name.
def tune_cost(scn, cost: str, protocol: TuningProtocol, rule: str = "paper") -> TuningResult:
    """The iterative protocol on ``scn`` with ``cost``; ``rule`` "secant" uses :func:`tune_secant` between runs."""
    if rule == "secant":
        lam0 = float(np.asarray(scn.controller.get("lambda_d_ini", 10.0)).flat[0])
        return tune_secant(make_run_once(scn, cost, joint=protocol.joint), lam0, protocol,
                           lambda_max=float(np.max(scn.controller.get("lambda_max", 60.0))))
    return tune_scenario(scn, cost, protocol)


def _job_tune(scn, cost: str, protocol: TuningProtocol) -> tuple[TuningResult, list[RunData]]:
    """The paper's protocol with ``cost``, and the run of every iteration."""
    keep: list[RunData] = []
    return tune_scenario(scn, cost, protocol, keep_runs=keep), keep


def _job_secant(scn, protocol: TuningProtocol) -> TuningResult:
    """The secant option (TISE) from the scenario's lambda_d_ini."""
    lam0 = float(np.asarray(scn.controller["lambda_d_ini"]).flat[0])
    return tune_secant(make_run_once(scn, "tise"), lam0, protocol,
                       lambda_max=float(np.max(scn.controller["lambda_max"])))


def _job_phase(scn):
    """One TISE run with phase-compensated demodulation from the scenario's lambda_d_ini."""
    return make_run_once(scn, "tise", variant="phase")(float(np.asarray(scn.controller["lambda_d_ini"]).flat[0]))


def _job_manual(scn) -> RunData:
    """The setup's manual fixed gain, ES off."""
    st = setup_for(scn)
    return run_controller(scn, _adaptive(scn, lambda_d_ini=st.manual_lambda_d, es_enabled=False), "manual")


def _json_default(x):
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    return str(x)



#: The run-level API of :mod:`.paper_runs`, for callers of this module.
__all__ = ["generate", "setup_for_name", "ArraySink", "build_plant", "load_paper_scenario", "make_run_once",
           "run_controller", "tune_scenario", "tune_secant", "tune_cost", "baseline_table", "PAPER_TABLE_II",
           "COSTS"]
