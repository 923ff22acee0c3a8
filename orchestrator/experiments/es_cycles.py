"""ES that converges within one run: the cycle-synchronous seeker on a periodic task.

Two shipped scenarios (``orchestrator/scenarios/``), the paper-sim arm doing its move and
return ten (twenty) times in one run, ES with ``es_update = "cycle"``
(:class:`controller.es.ExtremumSeeker`, docs/controller.md "ES over cycles"):

- :func:`one_run` on ``paper-sim-cycles`` (ideal arm): from ``lambda_d = 10``, the
  per-cycle criterion (mean ``|ehat|`` of joint 2) and ``lambda_d`` per cycle, the first cycle
  below the paper's 0.05 deg and its end time, the gain range against the projection bounds;
- :func:`noise_sweep` on ``paper-sim-cycles-noise`` (sensor noise on ``q``): the cost at fixed
  gains (ES off) over a grid of ``lambda_d``, an interior optimum;
- :func:`noise_es`: the ES run on that scenario and where it settles, against the sweep's minimum.

Every run is ``smcspo run``'s: :func:`orchestrator.runtime.runs.run_in_process_scenario`
and the summary of :func:`orchestrator.runtime.runs.run_summary` (its ``cycles``).
"""

from __future__ import annotations

import time
import uuid
from pathlib import Path
from typing import Sequence

import numpy as np

#: The paper's stop criterion on joint 2's mean |ehat|, deg.
CRITERION_DEG = 0.05
#: The paper's protocol, 9 iterations (its fastest, TISE) of a 7 s paper-sim run, s.
PAPER_TIME_S = 9 * 7.0
#: Fixed gains of the noise sweep, 1/s.
SWEEP_LAMBDAS = (20.0, 25.0, 30.0, 32.5, 35.0, 37.5, 40.0, 42.5, 45.0, 50.0, 55.0, 60.0)
#: Cycles of each fixed-gain run of the sweep (its cost is the mean over them).
SWEEP_CYCLES = 4
IDEAL = "paper-sim-cycles"
NOISY = "paper-sim-cycles-noise"


def quick_overrides(cycles: int = 2) -> list[str]:
    """Shortened cycle scenarios for tests: ``cycles`` cycles of 6 s after the 1 s hold."""
    return [f"trajectory.cycles={cycles}", f"time.duration={1.0 + 6.0 * cycles}"]


def _run(name: str, overrides: Sequence[str] = ()) -> dict:
    """One in-process run of scenario ``name``; its ``smcspo run --json`` summary."""
    from smcspo.orchestrator.runtime.runs import run_in_process_scenario, run_summary
    from smcspo.orchestrator.runtime.scenario import load_scenario

    scn = load_scenario(name, list(overrides))
    res = run_in_process_scenario(scn, f"{scn.name}-{uuid.uuid4().hex[:8]}")
    full = run_summary(res, scn, "in-process")
    # what the report uses, all of it deterministic but the wall time (no run id, no rates)
    s = {k: full[k] for k in ("status", "steps", "sim_time_s", "wall_time_s", "trajectory_sha256", "cycle_joint",
                              "cycles", "lambda_d_final") if k in full}
    s["controller"] = {k: scn.controller.get(k) for k in ("alpha", "gamma", "cycle_target", "lambda_min",
                                                          "lambda_max", "lambda_d_ini", "cost", "cost_unit")}
    s["imperfections_on"] = scn.imperfections is not None
    s["lambda_d_range"] = [float(np.min(res.lambda_d[:, 1])), float(np.max(res.lambda_d[:, 1]))] if res.steps else []
    s["lambda_d_after_startup_range"] = _after_startup_range(res, scn)
    return s


def _after_startup_range(res, scn) -> list[float]:
    k = int(round(float(scn.controller.get("t_start", 0.0)) / scn.dt)) + 1
    lam = res.lambda_d[k:, 1]
    return [float(lam.min()), float(lam.max())] if lam.size else []


def one_run(overrides: Sequence[str] = ()) -> dict:
    """The ideal arm, ES over cycles from lambda_d = 10: per-cycle criterion and gain, and when it is met."""
    t0 = time.perf_counter()
    s = _run(IDEAL, overrides)
    cyc = s["cycles"]
    below = [c["mean_abs_ehat_deg"] < CRITERION_DEG for c in cyc]
    first = below.index(True) if any(below) else None
    lam_end = [c["lambda_d_end"] for c in cyc]
    frozen_from = None   # the first cycle from which lambda_d never changes (no dither: frozen)
    for i in range(len(cyc) - 1):
        if all(x == lam_end[i] for x in lam_end[i:]) and len(lam_end) - i >= 2:
            frozen_from = i
            break
    return {"scenario": IDEAL, "overrides": list(overrides), "summary": s, "cycles": cyc,
            "first_below": first, "t_criterion_s": cyc[first]["t_end_s"] if first is not None else None,
            "stays_below": first is not None and all(below[first:]), "frozen_from_cycle": frozen_from,
            "lambda_d_final": s["lambda_d_final"], "lambda_max": s["controller"]["lambda_max"],
            "lambda_min": s["controller"]["lambda_min"], "wall_time_s": time.perf_counter() - t0}


def _sweep_point(lam: float, overrides: Sequence[str], cycles: int) -> dict:
    ov = list(overrides) + ["controller.es_enabled=false", f"controller.lambda_d_ini={lam!r}",
                            f"trajectory.cycles={cycles}", f"time.duration={1.0 + 6.0 * cycles!r}"]
    s = _run(NOISY, ov)
    costs = [c["mean_abs_ehat_deg"] for c in s["cycles"]]
    return {"lambda_d": lam, "ok": s["status"] == "completed", "cycle_costs_deg": costs,
            "cost_deg": float(np.mean(costs)) if costs else float("nan"), "wall_time_s": s["wall_time_s"]}


def noise_sweep(lambdas: Sequence[float] = SWEEP_LAMBDAS, overrides: Sequence[str] = (),
                cycles: int = SWEEP_CYCLES, engine=None) -> dict:
    """The noisy arm at fixed gains (ES off): mean over ``cycles`` cycles of the per-cycle criterion."""
    from smcspo.orchestrator.experiments.engine import Engine

    engine = engine if engine is not None else Engine.serial()
    pts = engine.map(_sweep_point, [(float(lam), tuple(overrides), int(cycles)) for lam in lambdas])
    ok = [p for p in pts if p["ok"]]
    best = min(ok, key=lambda p: p["cost_deg"]) if ok else None
    return {"scenario": NOISY, "points": pts, "cycles": int(cycles),
            "lambda_best": best["lambda_d"] if best else None, "cost_min_deg": best["cost_deg"] if best else None}


def noise_es(sweep: dict, overrides: Sequence[str] = ()) -> dict:
    """ES over cycles on the noisy arm; the settled gain (mean lambda_hat over the last half of the
    pairs, lambda_hat of a pair = the mean of its two cycles' lambda_d) against the sweep's minimum."""
    t0 = time.perf_counter()
    s = _run(NOISY, overrides)
    cyc = s["cycles"]
    lam_end = np.array([c["lambda_d_end"] for c in cyc])
    pairs = len(cyc) // 2
    lam_hat = [(lam_end[2 * p] + lam_end[2 * p + 1]) / 2 for p in range(pairs)]
    late = lam_hat[pairs // 2:] if pairs >= 2 else lam_hat
    settled = float(np.mean(late)) if late else float("nan")
    late_costs = [c["mean_abs_ehat_deg"] for c in cyc[2 * (pairs // 2):2 * pairs]] if pairs else []
    pts = sorted((p for p in sweep["points"] if p["ok"]), key=lambda p: p["lambda_d"])
    xs, ys = [p["lambda_d"] for p in pts], [p["cost_deg"] for p in pts]
    out = {"scenario": NOISY, "overrides": list(overrides), "summary": s, "cycles": cyc,
           "lambda_hat_per_pair": lam_hat, "lambda_settled": settled,
           "lambda_settled_spread": [float(np.min(late)), float(np.max(late))] if late else [],
           "cost_settled_measured_deg": float(np.mean(late_costs)) if late_costs else float("nan"),
           "wall_time_s": time.perf_counter() - t0}
    if len(xs) >= 2 and sweep.get("cost_min_deg"):
        cmin, lbest = sweep["cost_min_deg"], sweep["lambda_best"]
        out["cost_settled_sweep_deg"] = float(np.interp(settled, xs, ys))
        out["cost_excess_pct"] = 100.0 * (out["cost_settled_sweep_deg"] - cmin) / cmin
        out["measured_excess_pct"] = 100.0 * (out["cost_settled_measured_deg"] - cmin) / cmin
        out["lambda_offset_pct"] = 100.0 * (settled - lbest) / lbest
    return out


def figure(sweep: dict, es: dict, ideal: dict, path: Path) -> None:
    """Left: the noisy arm's cost over lambda_d (sweep) with ES's settled gain; right: lambda_d and
    the criterion per cycle of both ES runs."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.5))
    pts = sorted((p for p in sweep["points"] if p["ok"]), key=lambda p: p["lambda_d"])
    a.plot([p["lambda_d"] for p in pts], [p["cost_deg"] for p in pts], "o-", label="fixed gain, ES off (sweep)")
    if sweep.get("lambda_best") is not None:
        a.plot([sweep["lambda_best"]], [sweep["cost_min_deg"]], "k*", ms=12, label="sweep minimum")
    lam = es.get("lambda_settled")
    if lam is not None and np.isfinite(lam):
        a.axvline(lam, color="C3", ls="--", label=f"ES settles at {lam:.1f} 1/s")
        lo, hi = es["lambda_settled_spread"]
        a.axvspan(lo, hi, color="C3", alpha=0.12)
    a.set_xlabel("lambda_d (1/s)")
    a.set_ylabel("mean |ehat_2| per cycle (deg)")
    a.set_title("paper-sim-cycles-noise: the cost has an interior optimum")
    a.grid(True, alpha=0.3)
    a.legend(fontsize=8)
    # the ideal arm thick and solid under the noisy run's thin dashed line with hollow markers:
    # where both runs follow the same gains (the first cycles) both stay visible
    styles = {"ideal arm": dict(marker="o", ls="-", lw=2.2, ms=5, zorder=3),
              "sensor noise": dict(marker="^", ls="--", lw=1.2, ms=6, mfc="none", zorder=4)}
    for run, label, col in ((es, "sensor noise", "C3"), (ideal, "ideal arm", "C0")):
        idx = [c["index"] + 1 for c in run["cycles"]]
        b.plot(idx, [c["lambda_d_end"] for c in run["cycles"]], color=col, label=f"lambda_d, {label}",
               **styles[label])
    from matplotlib.ticker import MaxNLocator
    b.xaxis.set_major_locator(MaxNLocator(integer=True))
    b.set_xlabel("cycle")
    b.set_ylabel("lambda_d in the cycle (1/s)")
    b2 = b.twinx()
    for run, label, col in ((ideal, "ideal arm", "C0"), (es, "sensor noise", "C3")):
        idx = [c["index"] + 1 for c in run["cycles"]]
        b2.semilogy(idx, [c["mean_abs_ehat_deg"] for c in run["cycles"]], "s:" if label == "ideal arm" else "d:",
                    color=col, alpha=0.6, mfc="none" if label == "sensor noise" else col,
                    label=f"mean |ehat_2|, {label}")
    b2.axhline(CRITERION_DEG, color="k", lw=0.8, ls="--")
    b2.set_ylabel("mean |ehat_2| of the cycle (deg, dotted)")
    b.set_title("ES over cycles, one run from lambda_d = 10")
    h1, l1 = b.get_legend_handles_labels()
    h2, l2 = b2.get_legend_handles_labels()
    b.legend(h1 + h2, l1 + l2, fontsize=7, loc="center right")
    b.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def render(data: dict, figure_name: str | None = None) -> list[str]:
    """Markdown lines of the report section from :func:`one_run`, :func:`noise_sweep`, :func:`noise_es`."""
    ideal, sweep, es = data["ideal"], data["sweep"], data["noise_es"]
    c = ideal["summary"]["controller"]
    lines = ["## ES that converges in one online run (beyond the paper)", "",
             f"The paper-sim arm and move as a periodic task (`{IDEAL}.toml`: the 1 s start-up hold, then "
             "cycles of 6 s: cubic move to the goal over 2 s, hold 1 s, back over 2 s, hold 1 s) and ES with "
             "`es_update = \"cycle\"` (docs/controller.md, \"ES over cycles\"): lambda_d = lambda_hat - alpha and "
             "+ alpha on alternate cycles, one step of lambda_hat per pair from the two cycles' mean costs, "
             "normalised (the step is gamma (C_+ - C_-)/(C_+ + C_-), at most gamma), freezing once a cycle's cost "
             f"is below cycle_target. Cost: joint 2's |ehat| in deg, so a cycle's cost is the criterion. "
             f"alpha = {c['alpha']:g} 1/s, gamma = {c['gamma']:g} 1/s, cycle_target = {c['cycle_target']:g} deg, "
             f"projection [{c['lambda_min']:g}, {c['lambda_max']:g}] 1/s, from lambda_d = {c['lambda_d_ini']:g}.", ""]
    if figure_name:
        lines += [f"![ES over cycles]({figure_name})", ""]
    lines += ["### Ideal arm (`smcspo run paper-sim-cycles --json`, its `cycles`)", "",
              "| cycle | ends at (s) | lambda_d (1/s) | mean abs ehat_2 (deg) |", "|---|---|---|---|"]
    for cy in ideal["cycles"]:
        lines.append(f"| {cy['index'] + 1} | {cy['t_end_s']:g} | {cy['lambda_d_end']:.3f} | "
                     f"{cy['mean_abs_ehat_deg']:.4f} |")
    lines.append("")
    fb = ideal["first_below"]
    lo, hi = ideal["summary"]["lambda_d_after_startup_range"] or [float("nan")] * 2
    if fb is None:
        lines.append(f"The criterion ({CRITERION_DEG} deg) was not met within the run.")
    else:
        lines.append(
            f"**Result:** mean |ehat_2| below {CRITERION_DEG} deg from cycle {fb + 1} on "
            f"({'and in every later cycle' if ideal['stays_below'] else 'but not in every later cycle'}), "
            f"reached at t = {ideal['t_criterion_s']:g} s of simulated time, against {PAPER_TIME_S:g} s for the "
            f"paper's 9 iterations of a 7 s run (Table II above has our reproduction's iteration counts). "
            f"Last cycle: {ideal['cycles'][-1]['mean_abs_ehat_deg']:.4f} deg; lambda_d_final = "
            f"{ideal['lambda_d_final']:.3f} 1/s. After the start-up schedule lambda_d stayed in "
            f"[{lo:.2f}, {hi:.2f}] 1/s, well inside the projection bound {c['lambda_max']:g} (the largest gain the "
            "design checks above cover).")
    fz = ideal["frozen_from_cycle"]
    lines += ["", "What stops it: on the ideal arm the cost only falls as lambda_d rises, "
              "so a gradient method alone would climb to the projection bound. "
              + (f"The freeze rule stops it: the cycle-{fz + 1} cost was below cycle_target, lambda_d was frozen at "
                 f"that cycle's gain and no longer dithers (constant from cycle {fz + 1} on)."
                 if fz is not None else "In this run the freeze rule did not trigger."),
              f"Wall time of the {ideal['summary']['sim_time_s']:g} s run: {ideal['wall_time_s']:.1f} s "
              "(machine shared).", ""]
    lines += ["### With sensor noise: an interior optimum (`paper-sim-cycles-noise`)", "",
              "The same with Gaussian noise of 2e-3 rad on every measured q (seeded) and no freeze "
              "(cycle_target = 0). The observer passes more of the noise into xhat1 the higher lambda_d, while the "
              "tracking error falls with it, so the cost has a minimum inside the projection interval. "
              f"Sweep: fixed gains, ES off, {sweep['cycles']} cycle(s) each, cost = mean over the cycles of the "
              "per-cycle mean |ehat_2|:", "",
              "| lambda_d (1/s) | cost (deg) | per cycle (deg) |", "|---|---|---|"]
    for p in sorted(sweep["points"], key=lambda p: p["lambda_d"]):
        mark = " (minimum)" if p["lambda_d"] == sweep["lambda_best"] else ""
        lines.append(f"| {p['lambda_d']:g}{mark} | {p['cost_deg']:.4f} | "
                     f"{', '.join(f'{x:.4f}' for x in p['cycle_costs_deg'])} |" if p["ok"] else
                     f"| {p['lambda_d']:g} | failed | |")
    lines.append("")
    lam_hat = es["lambda_hat_per_pair"]
    lines.append("ES from lambda_d = 10, lambda_hat after each pair of cycles (1/s): "
                 + ", ".join(f"{x:.2f}" for x in lam_hat) + ".")
    if "cost_excess_pct" in es:
        ok = abs(es["cost_excess_pct"]) <= 10.0
        lines.append(
            f"**Settled value** (mean lambda_hat over the last {len(lam_hat) - len(lam_hat) // 2} pairs): "
            f"{es['lambda_settled']:.2f} 1/s (range {es['lambda_settled_spread'][0]:.2f}..."
            f"{es['lambda_settled_spread'][1]:.2f}); the sweep's minimum is {sweep['cost_min_deg']:.4f} deg at "
            f"{sweep['lambda_best']:g} 1/s. The swept cost at the settled gain is {es['cost_settled_sweep_deg']:.4f} "
            f"deg, {es['cost_excess_pct']:+.1f}% from the minimum ({'within' if ok else 'outside'} 10%); the gain is "
            f"{es['lambda_offset_pct']:+.1f}% from the minimising gain of the grid; the cost ES itself measured over "
            f"those cycles (dither included) is {es['cost_settled_measured_deg']:.4f} deg "
            f"({es['measured_excess_pct']:+.1f}%). "
            + ("Here the cost itself stops ES: the gradient estimate vanishes at the optimum, and lambda_hat stays "
               "near it, moved only by the cycle-to-cycle noise of the cost. " if ok else
               "ES had not settled at the optimum within this run. ")
            + f"Wall time of the {es['summary']['sim_time_s']:g} s ES run: {es['wall_time_s']:.1f} s.")
    lines.append("")
    return lines


def run_all(quick: bool = False, engine=None, plant: str | None = None) -> dict:
    """The three parts (in quick mode 2-cycle runs and a 3-point sweep of 1 cycle each);
    ``plant`` overrides the scenarios' ``plant.kind``."""
    ov = (quick_overrides() if quick else []) + ([f'plant.kind="{plant}"'] if plant else [])
    lams = (20.0, 40.0, 60.0) if quick else SWEEP_LAMBDAS
    sweep = noise_sweep(lams, overrides=[f'plant.kind="{plant}"'] if plant else [],
                        cycles=1 if quick else SWEEP_CYCLES, engine=engine)
    return {"ideal": one_run(ov), "sweep": sweep, "noise_es": noise_es(sweep, ov)}
