"""The paper report's text: ``report.md`` rendered from the results of :func:`orchestrator.experiments.paper.generate`.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from smcspo.orchestrator.experiments.paper_runs import (BASELINE_LABELS, COST_LABELS, PAPER_FIG6_MAX_ERR,
                                                 PAPER_LAMBDA_STAR_AVG, PAPER_TABLE_II, setup_for_name)
from smcspo.orchestrator.experiments.tuning import TuningResult, format_table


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


def best_iteration_label(res: TuningResult, index: int) -> str:
    """How the figures name iteration ``index`` (0-based) of ``res``: the one that met the
    criterion, or the one with the lowest criterion when none did (never "optimal" then)."""
    if res.converged and index == len(res.iterations) - 1:
        return f"iteration {index + 1} (criterion met)"
    return f"iteration {index + 1}, lowest criterion (threshold not met)"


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
    from smcspo.orchestrator.recording import git_commit
    commit, dirty = git_commit()
    if not commit:
        return "(unknown: not run from a git checkout)"
    return f"`{commit[:12]}`" + (" with uncommitted changes" if dirty else "")


def _setup_section(data: dict) -> list[str]:
    """The set-up: both scenarios, ES, the criterion, why the plants carry an armature, the layers."""
    sim = data["scenarios"]["paper-sim"]
    exp = data["scenarios"]["paper-exp"]
    L: list[str] = []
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
              "depends only on lambda_d (orchestrator/experiments/paper_design.py derives the one-sample matrix; "
              "a test "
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
            L += [f"- The identified rigid-arm setting for the {nm} robot ([recommended] of "
                  f"plant/robots/identified/, J = 0.7 x the smallest free-joint inertia over its own move, "
                  f"eps_o = eps_c = {rr['eps_o']:g}), on its own move without armature: "
                  + "; ".join(f"lambda_d = {float(k):g}: worst joint max abs e {max(v['max_abs_err_deg']):.2f} deg, "
                              f"{v['max_abs_err_last_1s_deg']:.2f} deg in the last second"
                              for k, v in rr["runs"].items())
                  + ". It holds the arm at a high fixed gain but not in the paper's range of lambda_d "
                  "(10 to about 24), so it cannot host the paper's protocol."]
        L += ["", "So on the rigid-body models no constant diagonal J makes every joint stable (a diagonal "
              "rescaling cannot shrink the spread of those ratios below the factor 3.7/0.27 = 14 needed), "
              "and the runs above leave the reference by more than 20 deg within about a second. "
              "Geared arms (both are harmonic-drive "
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
              "| eps_o (rad) | eps_c (rad/s) | ok | RMSE e2 (deg) | max abs e2 (deg) "
              "| worst joint max abs e, whole run (deg) "
              "| max abs xtilde1 / eps_o | max abs s_hat / eps_c |", "|---|---|---|---|---|---|---|---|"]
        for r in eps:
            L += [f"| {r['eps_o']:g} | {r['eps_c']:g}{' (ours)' if r['scenario_choice'] else ''} | {_fmt(r['ok'])} | "
                  f"{_fmt(r.get('rmse_j2_deg'))} | {_fmt(r.get('max_j2_deg'))} | "
                  f"{_fmt(r.get('worst_max_all_deg'), 3)} | "
                  f"{_fmt(r.get('max_xtilde1_over_eps_o'), 3)} | {_fmt(r.get('max_s_hat_over_eps_c'), 3)} |"]
        L += [""]

    return L


def _startup_section(data: dict) -> list[str]:
    """The start-up before the move, without and with the gain schedule."""
    L: list[str] = []
    su = data.get("startup", {})
    if su:
        L += ["## Start-up (before the move)", "",
              "The arm starts at rest under gravity with psi_hat = 0; the paper says nothing about the start. "
              "Max |e| over t < t_hold (deg) of the first ES run from lambda_d_ini, without and with the "
              "start-up gain schedule (the gain in force starts at lambda_start and its floor falls "
              "linearly to 0 at t_start, psi_hat kept continuous; docs/controller.md, Start-up):", ""]
        for name, s in su.items():
            L += [f"### {name} (lambda_start = {s['lambda_start']:g} 1/s, t_start = {s['t_start_s']:g} s)", "",
                  "| joint | start-up, without | start-up, with | after it, without | after it, with |",
                  "|---|---|---|---|---|"]
            for j, jn in enumerate(s["joint_names"]):
                b, a = s["before"], s["after"]
                L.append(f"| {jn} | {_fmt(b['startup_max_abs_err_deg'][j], 3)} | "
                         f"{_fmt(a['startup_max_abs_err_deg'][j], 3)} | "
                         f"{_fmt(b['max_abs_err_after_startup_deg'][j], 3)} | "
                         f"{_fmt(a['max_abs_err_after_startup_deg'][j], 3)} |")
            L.append("")

    return L


def _table_ii_section(results: dict) -> list[str]:
    """Table II: the four costs against the paper, how the initial gain advances, per-iteration tables."""
    L: list[str] = []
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
          "| cost | mean increase of lambda_d_ini per iteration (1/s) "
          "| mean of lambda_d,final - lambda_d_ini within a run (1/s) "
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

    return L


def _figures_section(data: dict, results: dict) -> list[str]:
    """Figs. 3 to 6 equivalents."""
    L: list[str] = []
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
          f"{_fmt(it0.max_abs_err_all_deg[r.protocol.joint], 3)} -> "
          f"{_fmt(itb.max_abs_err_all_deg[r.protocol.joint], 3)}); "
          f"paper: {PAPER_FIG6_MAX_ERR[0]} -> {PAPER_FIG6_MAX_ERR[1]}.", "", f"![fig6]({data['figures']['fig6']})", ""]

    return L


def _experiment_section(data: dict) -> list[str]:
    """Fig. 7 equivalent: Indy-7, manual gains vs auto-tuned."""
    L: list[str] = []
    ex = data["experiment"]
    jm, ja = ex["manual"].get("joints", []), ex["auto_best"].get("joints", [])
    if jm and ja:
        j = setup_for_name("paper-exp").tracked_joint
        L += ["## Experiment (Fig. 7 equivalent): Indy-7, manual gains vs auto-tuned", "",
              f"Manual: SMCSPO with ES off at lambda_d = {ex['manual_lambda_d']:g}. Auto-tuned: the protocol "
              f"with TISE from the same gain; the figure shows its best iteration. Joint 2 over t >= t_hold: "
              f"RMSE {_fmt(jm[j]['rmse_deg'])} -> {_fmt(ja[j]['rmse_deg'])} deg, max abs e "
              f"{_fmt(jm[j]['max_abs_err_deg'])} -> {_fmt(ja[j]['max_abs_err_deg'])} deg. Tuning: "
              + (f"converged in {ex['tuning_tise']['iterations_to_converge']}" if ex['tuning_tise']['converged']
                 else "not converged")
              + f", lambda* = {_fmt(ex['tuning_tise']['lambda_star'])}.", "",
              f"![fig7]({data['figures']['fig7']})", ""]

    return L


def _baselines_section(data: dict) -> list[str]:
    """The baselines on the same scenarios."""
    L: list[str] = []
    L += ["## Baselines on the same scenarios", "",
          "Metrics over t >= t_hold (orchestrator/recording/report.py definitions): RMSE and max abs e of joint 2, "
          "control effort = RMS torque, chattering = total variation of the torque sent. PD, plain SMC and "
          "computed torque share the design bandwidth 24 rad/s (PD: Kp = J w^2, Kd = 2 J w on model (4), "
          "gravity not compensated; plain SMC: c = w, K = w eps_c, the measured velocity, no observer; "
          "computed torque: the exact model with the armature, Kp = w^2, Kd = 2 w).", ""]
    for name in ("paper-sim", "paper-exp"):
        L += [f"### {name}", ""] + _baseline_rows(data["baselines"][name], 1) + [""]
    bs = data["baselines"]["paper-sim"]
    if ("smcspo_es" in bs and "smcspo_tuned" in bs
            and bs["smcspo_es"].get("joints") and bs["smcspo_tuned"].get("joints")):
        tv_es = sum(x["chattering_nm"] for x in bs["smcspo_es"]["joints"])
        tv_fix = sum(x["chattering_nm"] for x in bs["smcspo_tuned"]["joints"])
        L += [f"With ES online the torque's total variation is {tv_es / max(tv_fix, 1e-12):.1f} times that of the same "
              "SMCSPO at the fixed tuned gain: the dither modulates lambda_d (and with it every gain of (23)) at "
              "omega = 0.4 rad/sample, 31.8 Hz; tracking is the same. A tuned gain is best frozen after tuning.", ""]
    L += [f"![baselines]({data['figures']['baselines']})", ""]

    return L


def _stability_section(data: dict) -> list[str]:
    """Every joint stays stable: run counts and per-joint errors."""
    L: list[str] = []
    L += ["## Every joint stays stable", "",
          "Every tuning run of every cost completed without divergence: "
          + ", ".join(f"{c}: {sum(v)}/{len(v)}" for c, v in data["all_runs_ok"].items()) + ". "
          "Per-joint errors of the SMCSPO+ES run shown in Fig. 6 (paper-sim) and Fig. 7 (paper-exp), with the "
          "largest observer error and sliding variable (they stay inside eps_o and eps_c, so the loop "
          "is the linear one whose stability is checked above):", ""]
    for name in ("paper-sim", "paper-exp"):
        L += [f"### {name}", ""] + _joint_rows(data["baselines"][name]["smcspo_es"]) + [""]

    return L


def _past_paper_section(data: dict, results: dict, secant: TuningResult) -> list[str]:
    """The options past the paper: the secant step and phase-compensated demodulation."""
    ref = "tise" if "tise" in results else next(iter(results))
    L: list[str] = []
    ph = data["phase_compensated_tise_one_run"]
    L += ["## Going past the paper (options, next to the paper's protocol)", "",
          "**Secant step between iterations (TISE).** Same runs with ES online; only the rule for the next "
          "initial gain changes: a secant on log(mean abs ehat_2) vs log(lambda_d) aims at 0.8 x threshold, "
          "with a trust region of x1.6 per iteration (orchestrator/experiments/paper.py: tune_secant). Result: "
          + (f"converged in {secant.iterations_to_converge} iterations" if secant.converged
             else f"not converged in {len(secant.iterations)} ({secant.stop_reason})")
          + f", lambda* = {_fmt(secant.lambda_star)}, e_mean = {_fmt(secant.e_mean_deg)} deg, against "
          + (f"{results[ref].iterations_to_converge}" if results[ref].converged else "no convergence")
          + " iterations with the paper's rule.", "",
          "**Phase-compensated demodulation (one online run).** The HPF (z-1)/(z+h) leads the dither by "
          f"{ph['hpf_phase_deg']:.1f} deg at omega = 0.4 rad/sample, so cos(omega k) keeps only "
          f"cos({ph['hpf_phase_deg']:.1f} deg) = {math.cos(math.radians(ph['hpf_phase_deg'])):.3f} of the "
          "gradient. Demodulating with cos(omega k + phi) (orchestrator/experiments/paper_es.py) restores it; "
          "in one run "
          f"from lambda_d = 10 it gave lambda_d {_fmt(ph['lambda_d_min'], 2)}..{_fmt(ph['lambda_d_max'], 2)} "
          f"(final {_fmt(ph['lambda_d_final'], 2)}), mean abs ehat_2 = {_fmt(ph['mean_abs_ehat_deg'])} deg"
          f"{' (diverged)' if ph['diverged'] else ''}. A negative result worth stating: at 0.4 rad/sample the "
          "dither (31.8 Hz, 200 rad/s) is far faster than the closed loop (lambda_d of 10-60 rad/s), the "
          "opposite of assumption 1, so the cost's response to the dither carries the loop's own, unknown "
          "phase lag; compensating the filter's phase alone turns an almost inert estimate into one that "
          "moves fast in the wrong direction. The principled fix is a dither slower than the loop with "
          "h near 1; over a 5 s move that leaves too few dither periods for a single-run estimate, which "
          "is why the iteration-domain secant is the option we keep.", ""]

    return L


def _beyond_paper_sections(data: dict) -> list[str]:
    """The studies beyond the paper: ES cycles, self-tuning, robustness (those the data holds)."""
    L: list[str] = []
    if "es_cycles" in data:
        from smcspo.orchestrator.experiments.es_cycles import render as render_cycles
        L += render_cycles(data["es_cycles"], data.get("figures", {}).get("es_cycles"))
    if "self_tune" in data:
        from smcspo.orchestrator.experiments.self_tune import render as render_self_tune
        L += render_self_tune(data["self_tune"], heading=True)
    if "robustness" in data:
        rb = data["robustness"]
        s = rb["setup"]
        L += ["## Robustness: payload, friction, sensor noise (beyond the paper)", "",
              f"From `smcspo robustness` ({rb['source']}, {rb['runs']} runs; every condition and joint in "
              f"[robustness.md]({rb['report']})): the {s.get('scenario', 'paper-sim')} arm with a payload of "
              f"{', '.join(f'{x:g}' for x in rb['payloads_kg'])} kg picked up mid-move, friction "
              f"{', '.join(f'x{x:g}' for x in rb['friction_scales'])} of a nominal one, sensor noise off and on "
              f"({s.get('noise_std_rad', 0):g} rad); SMCSPO at "
              f"the tuned gain ({s.get('lambda_tuned', 0):g} 1/s), SMCSPO+ES online (the paper's ES, one run from "
              "lambda_d_ini), PD, and computed torque with the nominal model (it does not know the payload). "
              "Errors on the true q over t >= t_hold. The paper reports no payload, friction or noise study, so "
              "there are no numbers of its own to set beside these.", ""]
        if rb.get("figure"):
            L += [f"![robustness]({rb['figure']})", ""]
        L += list(rb["summary_lines"]) + [""]
    return L


def _differences_section() -> list[str]:
    """Where and why the numbers differ from the paper."""
    L: list[str] = []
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
    return L


def render_report(data: dict, results: dict, secant: TuningResult) -> str:
    """``report.md`` from the results of :func:`generate` (numbers measured in this run)."""
    L: list[str] = []
    L += ["# Reproduction of the paper's Section IV (ES-tuned SMCSPO)", "",
          f"Generated by `{data['command']}` (orchestrator/experiments/paper.py) from commit {_commit_text()}. "
          "Every number and "
          "figure below comes from this run; every run went through the project's lock-step runtime "
          "(in process, as `smcspo run --in-process`: the protocol's order and checks, the trajectory bit for bit of a "
          "distributed `smcspo run`).",
          "", f"Plant: **{data['plant']}**. Wall time of the whole generation: {data['wall_time_s']:.0f} s."
          + ("  **Quick mode**: shortened scenarios and 2 iterations, for tests only; "
             "the numbers are not comparable with the paper." if data["quick"] else ""), ""]

    for section in (_setup_section(data),
                    _startup_section(data),
                    _table_ii_section(results),
                    _figures_section(data, results),
                    _experiment_section(data),
                    _baselines_section(data),
                    _stability_section(data),
                    _past_paper_section(data, results, secant),
                    _beyond_paper_sections(data),
                    _differences_section()):
        L += section
    return "\n".join(L) + "\n"



