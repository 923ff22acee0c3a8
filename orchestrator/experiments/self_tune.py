"""Extremum seeking where it pays: the ``self-tune`` scenario against fixed gains.

The shipped scenario ``self-tune`` (the default geared KUKA with 20-bit encoders doing a
repeated pick-and-place, ES over cycles from a low gain; its comments say why each setting) is
judged against a sweep of fixed gains (ES off) of the same scenario:

- :func:`es_run`: the ES run's per-cycle cost and gain (``smcspo run self-tune --json``'s
  ``cycles``), optionally with the arm changed at the end of a cycle (:data:`CHANGES`: a 2 kg
  payload attached, or the friction doubled);
- :func:`fixed_sweep`: the same runs at fixed gains (:data:`SWEEP_GAINS`), ES off;
- :func:`judge`: from a given cycle on, the ES run's worst cycle cost against the best fixed
  gain's mean cycle cost over the same cycles.

Every run is ``smcspo run``'s (:func:`orchestrator.experiments.es_cycles._run`).
"""

from __future__ import annotations

import time
from typing import Sequence

import numpy as np

SCENARIO = "self-tune"
#: Fixed gains of the sweep, 1/s: from the start gain to lambda_max, about doubling.
SWEEP_GAINS = (20.0, 40.0, 80.0, 150.0)
#: The arm changes at the end of this cycle (1-based).
CHANGE_AFTER = 10
#: From this cycle on (1-based) the cost must be within TOLERANCE of the best fixed gain's:
#: on the arm as it is, and on the changed arm.
SETTLED_FROM, RETUNED_FROM = 6, 16
TOLERANCE = 0.10
#: The changes of the arm: scenario overrides, ``{t}`` the time of the change (s).
CHANGES = {
    "payload": ["plant.payload_mass=2.0", "plant.payload_offset=[0.0, 0.0, 0.1]", "plant.payload_t_attach={t}"],
    "friction": ["plant.friction_scale_after=2.0", "plant.friction_t_change={t}"],
}
LABELS = {None: "the arm as it is", "payload": "2 kg payload attached at the end of cycle {c}",
          "friction": "friction doubled at the end of cycle {c}"}


def _scenario(overrides: Sequence[str] = ()):
    from smcspo.orchestrator.runtime.scenario import load_scenario
    return load_scenario(SCENARIO, list(overrides))


def length_overrides(cycles: int, scn=None) -> list[str]:
    """The scenario shortened (or lengthened) to ``cycles`` cycles."""
    from smcspo.controller.trajectory import cycle_period

    scn = scn or _scenario()
    return [f"trajectory.cycles={cycles}",
            f"time.duration={scn.t_hold + cycles * cycle_period(scn.t_move, scn.t_hold)!r}"]


def change_overrides(change: str | None, after_cycle: int = CHANGE_AFTER, scn=None) -> list[str]:
    """Overrides that change the arm (``change`` of :data:`CHANGES`) at the end of cycle ``after_cycle``."""
    from smcspo.controller.trajectory import cycle_period

    if change is None:
        return []
    scn = scn or _scenario()
    t = scn.t_hold + after_cycle * cycle_period(scn.t_move, scn.t_hold)
    return [o.format(t=repr(t)) for o in CHANGES[change]]


def es_run(change: str | None = None, cycles: int | None = None, overrides: Sequence[str] = (),
           after_cycle: int = CHANGE_AFTER) -> dict:
    """The ES run: per cycle ``cost`` and ``lambda_d_end``, and from which cycle the gain stays frozen."""
    from smcspo.orchestrator.experiments.es_cycles import _run

    t0 = time.perf_counter()
    ov = list(overrides) + (length_overrides(cycles) if cycles else []) + change_overrides(change, after_cycle)
    s = _run(SCENARIO, ov)
    cyc = s["cycles"]
    lam = [c["lambda_d_end"] for c in cyc]
    return {"change": change, "overrides": ov, "status": s["status"], "cycles": cyc,
            "frozen_from": frozen_spans(lam), "trajectory_sha256": s["trajectory_sha256"],
            "wall_time_s": time.perf_counter() - t0}


def frozen_spans(lam: Sequence[float]) -> list[list[int]]:
    """The runs of >= 2 cycles (1-based first, last) with one and the same gain: where ES was frozen."""
    out, i = [], 0
    while i < len(lam):
        j = i
        while j + 1 < len(lam) and lam[j + 1] == lam[i]:
            j += 1
        if j > i:
            out.append([i + 1, j + 1])
        i = j + 1
    return out


def _fixed_point(lam: float, change, cycles: int, after_cycle: int, overrides: tuple) -> dict:
    from smcspo.orchestrator.experiments.es_cycles import _run

    ov = list(overrides) + ["controller.es_enabled=false", f"controller.lambda_d_ini={lam!r}"] + \
        length_overrides(cycles) + change_overrides(change, after_cycle)
    s = _run(SCENARIO, ov)
    return {"lambda_d": lam, "ok": s["status"] == "completed", "costs": [c["cost"] for c in s["cycles"]],
            "wall_time_s": s["wall_time_s"]}


def fixed_sweep(gains: Sequence[float] = SWEEP_GAINS, change: str | None = None, cycles: int = 20,
                after_cycle: int = CHANGE_AFTER, overrides: Sequence[str] = (), engine=None) -> dict:
    """The scenario at each fixed gain (ES off), the same change of the arm: per-cycle costs."""
    from smcspo.orchestrator.experiments.engine import Engine

    engine = engine if engine is not None else Engine.serial()
    pts = engine.map(_fixed_point, [(float(g), change, int(cycles), int(after_cycle), tuple(overrides))
                                    for g in gains])
    return {"change": change, "cycles": int(cycles), "points": pts}


def judge(es: dict, sweep: dict, from_cycle: int, to_cycle: int | None = None,
          sweep_from: int | None = None) -> dict:
    """Cycles ``from_cycle .. to_cycle`` (1-based, inclusive; default: to the end of the ES run): the
    ES run's worst and mean cycle cost against the best fixed gain's mean cost over the same cycles
    (or, given ``sweep_from``, over the sweep's cycles ``sweep_from ..`` to its end: a shorter sweep whose
    arm is already in the same state, for tests)."""
    n = len(es["cycles"]) if to_cycle is None else to_cycle
    a = from_cycle - 1
    mine = [c["cost"] for c in es["cycles"][a:n]]
    if sweep_from is None:
        fixed = {p["lambda_d"]: float(np.mean(p["costs"][a:n])) for p in sweep["points"]
                 if p["ok"] and len(p["costs"]) >= n}
    else:
        fixed = {p["lambda_d"]: float(np.mean(p["costs"][sweep_from - 1:])) for p in sweep["points"]
                 if p["ok"] and len(p["costs"]) >= sweep_from}
    if not mine or not fixed:
        return {"ok": False, "from_cycle": from_cycle, "to_cycle": n}
    best = min(fixed, key=fixed.get)
    worst = max(mine)
    return {"from_cycle": from_cycle, "to_cycle": n, "fixed_mean_costs": fixed, "best_gain": best,
            "best_cost": fixed[best], "es_worst_cost": worst, "es_mean_cost": float(np.mean(mine)),
            "worst_excess": worst / fixed[best] - 1.0, "mean_excess": float(np.mean(mine)) / fixed[best] - 1.0,
            "ok": worst <= (1.0 + TOLERANCE) * fixed[best]}


def study(cycles: int = 20, engine=None, changes: Sequence[str | None] = (None, "payload", "friction"),
          overrides: Sequence[str] = (), gains: Sequence[float] = SWEEP_GAINS) -> dict:
    """For the arm as it is and each change: the ES run, the fixed sweep, and the judgement."""
    t0 = time.perf_counter()
    out = {"scenario": SCENARIO, "cycles": cycles, "gains": list(gains), "change_after": CHANGE_AFTER,
           "tolerance": TOLERANCE, "overrides": list(overrides), "runs": []}
    for ch in changes:
        es = es_run(ch, cycles, overrides)
        sw = fixed_sweep(gains, ch, cycles, overrides=overrides, engine=engine)
        frm = SETTLED_FROM if ch is None else RETUNED_FROM
        out["runs"].append({"change": ch, "es": es, "sweep": sw, "judged": judge(es, sw, frm)})
    out["wall_time_s"] = time.perf_counter() - t0
    return out


def run_all(quick: bool = False, plant: str | None = None) -> dict:
    """``smcspo paper``'s part: :func:`study` (quick: 2 cycles, the arm as it is, 2 fixed gains);
    ``plant`` overrides ``plant.kind`` (the friction change acts on the PyBullet plant only)."""
    ov = [f'plant.kind="{plant}"'] if plant else []
    if quick:
        return study(2, changes=(None,), overrides=ov, gains=(SWEEP_GAINS[0], SWEEP_GAINS[-1]))
    changes = (None, "payload", "friction") if plant in (None, "pybullet") else (None, "payload")
    return study(changes=changes, overrides=ov)


def render(data: dict, heading: bool = False) -> list[str]:
    """Markdown lines: per change, the ES run per cycle and the fixed sweep, and the verdict (with
    ``heading``: under a section heading with the setup, as ``smcspo paper``'s report shows it)."""
    lines = []
    if heading:
        lines += ["## ES where it pays: finding the gain on the default arm (beyond the paper)", "",
                  f"`{SCENARIO}.toml`: the default geared KUKA with 20-bit encoders, pick-and-place cycles of 3 s, "
                  "ES over cycles from lambda_d = 20 1/s with the settle freeze (cycle_settle) and the re-arm rule "
                  "(cycle_rearm) (docs/controller.md, \"ES over cycles\"). Judged against a sweep of fixed gains "
                  f"(ES off) {', '.join(f'{g:g}' for g in data['gains'])} 1/s of the same scenario and the same "
                  f"change of the arm: from cycle {SETTLED_FROM} on (the arm as it is) and from cycle {RETUNED_FROM} "
                  f"on (after the change at the end of cycle {data['change_after']}), every ES cycle within "
                  f"{data['tolerance'] * 100:g} % of the best fixed gain's mean cost over the same cycles. "
                  f"{data['cycles']} cycles per run; wall time {data.get('wall_time_s', float('nan')):.0f} s.", ""]
    for r in data["runs"]:
        es, jd = r["es"], r["judged"]
        label = LABELS[r["change"]].format(c=data["change_after"])
        lines += [f"**{label}** (ES run {es['wall_time_s']:.0f} s wall): cycle cost (mean |ehat_2|, "
                  "1e-3 deg) / lambda_d (1/s) per cycle:", "",
                  " ".join(f"{c['index'] + 1}: {c['cost'] * 1e3:.3f} / {c['lambda_d_end']:.1f};" for c in es["cycles"]),
                  "", "Frozen (same gain in consecutive cycles): cycles "
                  + (", ".join(f"{a}-{b}" for a, b in es["frozen_from"]) or "none") + "."]
        if jd.get("best_cost") is not None:
            fixed = ", ".join(f"{g:g}: {c * 1e3:.3f}" for g, c in jd["fixed_mean_costs"].items())
            lines.append(
                f"Fixed gains (ES off), mean cycle cost over cycles {jd['from_cycle']}-{jd['to_cycle']} "
                f"(1e-3 deg): {fixed}. Best: {jd['best_gain']:g} 1/s. ES over the same cycles: worst cycle "
                f"{jd['es_worst_cost'] * 1e3:.3f} ({jd['worst_excess'] * 100:+.1f} %), mean "
                f"{jd['es_mean_cost'] * 1e3:.3f} ({jd['mean_excess'] * 100:+.1f} %): "
                f"{'within' if jd['ok'] else 'NOT within'} {data['tolerance'] * 100:g} %.")
        lines.append("")
    return lines
