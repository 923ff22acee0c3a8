"""Robustness study: SMCSPO against PD and computed torque on an imperfect arm.

The paper's claim is robustness: the perturbation observer of SMCSPO estimates
and cancels whatever the decoupled model (4) leaves out. This study runs the
paper-sim arm (KUKA iiwa with armature, joint 2 lifting against gravity) under
conditions the controllers were not designed for, and measures every joint:

- **payload** 0, 1, 2, 3 kg, a point mass picked up by the flange in the middle
  of the move (``t_hold + t_move / 2``): a step perturbation;
- **friction** 0.5, 1, 1.5 x a nominal friction :data:`NOMINAL_VISCOUS`,
  :data:`NOMINAL_COULOMB` (the arm's friction is not known exactly);
- **sensor noise** off / on (:data:`NOISE_STD` rad on every joint's ``q``, seeded).

Controllers (all on the scenario's ``J``, ``B`` and torque limits):

- ``smcspo_tuned``: SMCSPO, ES off, ``lambda_d`` = the tuned gain (default
  :data:`LAMBDA_TUNED`, what the paper's protocol converges to on this arm);
- ``smcspo_es``: SMCSPO with ES online, the scenario as it is (from ``lambda_d_ini``);
- ``pd``: independent-joint PD at the baselines' bandwidth, no gravity compensation;
- ``ctc_nominal``: computed torque with the **nominal** model (rigid body +
  armature + nominal friction, no payload): it knows the arm as designed, not
  as it is, which is the fair comparison.

Errors are measured on the **true** joint positions (the plant's, before the
sensor noise), ``e = q - q_ref`` over ``t >= t_hold``; torque RMS and
chattering (total variation of the torque sent, ``sum |tau_{k+1} - tau_k|``)
per joint, as :mod:`orchestrator.recording.report` defines them. Every run goes
through the lock-step runtime like every other experiment.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import time
import uuid
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from smcspo.plant.base import Plant, PlantSample

#: Nominal friction of the study's arm (N m s/rad, N m per joint): the arm "as designed".
NOMINAL_VISCOUS = (2.0, 2.0, 1.0, 1.0, 0.5, 0.5, 0.5)
NOMINAL_COULOMB = (3.0, 3.0, 1.5, 1.5, 0.5, 0.5, 0.5)
#: Sensor noise when on, rad (0.0057 deg) on every joint.
NOISE_STD = 1e-4
#: Payload point in the flange frame, m.
PAYLOAD_OFFSET = (0.0, 0.0, 0.1)
#: The fixed SMCSPO gain "as tuned", 1/s (the paper's protocol converges to 23-25 on paper-sim).
LAMBDA_TUNED = 24.0

PAYLOADS = (0.0, 1.0, 2.0, 3.0)
FRICTION_SCALES = (0.5, 1.0, 1.5)
NOISE = (False, True)
CONTROLLERS = ("smcspo_tuned", "smcspo_es", "pd", "ctc_nominal")
LABELS = {"smcspo_tuned": "SMCSPO, tuned lambda_d (ES off)", "smcspo_es": "SMCSPO + ES online",
          "pd": "PD (no gravity comp.)", "ctc_nominal": "computed torque, nominal model"}


@dataclasses.dataclass(frozen=True)
class Condition:
    """One cell of the grid: payload (kg), friction scale (x nominal), sensor noise on/off."""

    payload_kg: float
    friction_scale: float
    noise: bool

    @property
    def label(self) -> str:
        return (f"payload {self.payload_kg:g} kg, friction x{self.friction_scale:g}, "
                f"noise {'on' if self.noise else 'off'}")


class _TruthTap(Plant):
    """Passes a plant through, keeping the true positions of every sample (rad)."""

    def __init__(self, inner: Plant):
        self.inner, self.joints, self.dt = inner, inner.joints, inner.dt
        self.q: list[np.ndarray] = []

    def reset(self, q0, qd0=None) -> PlantSample:
        s = self.inner.reset(q0, qd0)
        self.q = [s.q]
        return s

    def step(self, tau) -> PlantSample:
        s = self.inner.step(tau)
        self.q.append(s.q)
        return s

    def close(self) -> None:
        self.inner.close()


def condition_overrides(scn, c: Condition) -> list[str]:
    """Scenario overrides (``table.key=value``) that put the scenario's arm in condition ``c``."""
    v = [round(x * c.friction_scale, 12) for x in NOMINAL_VISCOUS[:scn.n_joints]]
    f = [round(x * c.friction_scale, 12) for x in NOMINAL_COULOMB[:scn.n_joints]]
    out = [f"plant.viscous={v}", f"plant.coulomb={f}"]
    if c.payload_kg > 0:
        out += [f"plant.payload_mass={c.payload_kg!r}", f"plant.payload_offset={list(PAYLOAD_OFFSET)}",
                f"plant.payload_t_attach={scn.t_hold + scn.t_move / 2!r}"]
    if c.noise:
        out += [f"imperfections.q_noise_std={NOISE_STD!r}", "imperfections.seed=1"]
    return out


def _controllers(scn, lambda_tuned: float) -> dict:
    from smcspo.controller.baselines import ComputedTorqueController, PDController, pd_gains_from_model
    from smcspo.orchestrator.experiments.paper_plant import ExactModel
    from smcspo.orchestrator.experiments.paper_runs import _adaptive, armature_of, controller_config, setup_for

    c = controller_config(scn)
    w = setup_for(scn).baseline_bandwidth
    Kp, Kd = pd_gains_from_model(c.J, np.maximum(c.B, 0.0), w, 1.0)
    model = ExactModel(scn.robot, armature_of(scn), gravity=scn.gravity, dt=scn.dt)
    n = scn.n_joints
    visc, coul = np.array(NOMINAL_VISCOUS[:n]), np.array(NOMINAL_COULOMB[:n])

    def nominal_bias(q, qd):  # rigid body + nominal friction; the payload is not in it
        qd = np.asarray(qd, dtype=float)
        return model.bias(q, qd) + visc * qd + coul * np.tanh(qd / 0.05)

    return {"smcspo_tuned": _adaptive(scn, lambda_d_ini=lambda_tuned, es_enabled=False),
            "smcspo_es": _adaptive(scn),
            "pd": PDController(Kp, Kd, c.tau_max),
            "ctc_nominal": ComputedTorqueController(model.mass_matrix, nominal_bias, Kp=w * w, Kd=2 * w,
                                                    tau_max=c.tau_max, n=n)}, model


def run_condition(scn, controller, label: str) -> dict:
    """One run of ``controller`` on ``scn`` (already in its condition); metrics on the true ``q``."""
    from smcspo.orchestrator.experiments.paper_runs import ArraySink
    from smcspo.orchestrator.recording.report import joint_metrics
    from smcspo.orchestrator.runtime.inprocess import run_fast
    from smcspo.orchestrator.runtime.runs import orchestrator_config

    tap = _TruthTap(scn.build_physics_plant())
    plant: Plant = tap
    if scn.imperfections is not None:
        from smcspo.plant.imperfections import ImperfectPlant
        plant = ImperfectPlant(tap, scn.imperfections)
    sink = ArraySink(scn.n_steps, scn.n_joints)
    run_id = f"robust-{label}-{uuid.uuid4().hex[:8]}".replace("_", "-")
    try:
        res = run_fast(orchestrator_config(scn, run_id), plant, np.array(scn.q0), np.array(scn.qd0),
                       controller, scn.build_trajectory(), sink=sink, actuation_delay_steps=scn.actuation_delay_steps)
    finally:
        plant.close()
    m = sink.count
    t, q_ref, tau = sink.t[:m], sink.arrays["q_ref"][:m], sink.arrays["tau"][:m]
    q_true = np.array(tap.q[:m])
    ok = bool(res.ok and m == scn.n_steps and np.all(np.isfinite(q_true)))
    if m == 0:
        return {"ok": False, "error": str(res.error), "joints": []}
    w = t >= min(scn.t_hold, float(t[-1])) - 1e-12
    jm = joint_metrics(scn.joint_names, t[w], q_true[w], q_ref[w], tau[w], sink.arrays["lambda_d"][:m][w])
    return {"ok": ok, "error": None if res.ok else str(res.error), "wall_time_s": res.wall_time_s,
            "lambda_d_final": float(sink.arrays["lambda_d"][m - 1, 0]),
            "joints": [{k: getattr(j, k) for k in ("name", "rmse_deg", "max_abs_err_deg", "effort_rms_nm",
                                                   "chattering_nm")} for j in jm]}


def run_cell(scn, cond: Condition, name: str, lambda_tuned: float) -> dict:
    """One run of the study: controller ``name`` on ``scn`` (already in condition ``cond``); its row."""
    ctls, model = _controllers(scn, lambda_tuned)
    try:
        return {"condition": dataclasses.asdict(cond), "controller": name, **run_condition(scn, ctls[name], name)}
    finally:
        model.close()


def study(scenario: str = "paper-sim", *, payloads: Sequence[float] = PAYLOADS,
          friction_scales: Sequence[float] = FRICTION_SCALES, noise: Sequence[bool] = NOISE,
          controllers: Sequence[str] = CONTROLLERS, lambda_tuned: float = LAMBDA_TUNED,
          overrides: Sequence[str] = (), log: Callable[[str], None] = lambda m: None, engine=None) -> dict:
    """Run the grid; return ``{"setup": ..., "runs": [{condition, controller, metrics}]}``.

    ``engine`` (:class:`~orchestrator.experiments.engine.Engine`): where the
    runs go, all independent (default: one after the other here); the rows
    are the same either way but for wall times.
    """
    from smcspo.common.errors import ScenarioError
    from smcspo.orchestrator.experiments.engine import Engine
    from smcspo.orchestrator.runtime.scenario import load_scenario

    bad = sorted(set(controllers) - set(CONTROLLERS))
    if bad:
        raise ScenarioError(f"unknown controllers {bad}; choose from {list(CONTROLLERS)}")
    engine = engine if engine is not None else Engine.serial()
    base = load_scenario(scenario, list(overrides))
    t0 = time.perf_counter()
    jobs = []
    for pl, fs, nz in itertools.product(payloads, friction_scales, noise):
        cond = Condition(float(pl), float(fs), bool(nz))
        scn = load_scenario(scenario, list(overrides) + condition_overrides(base, cond))
        jobs += [(scn, cond, name, lambda_tuned) for name in controllers]
    runs = engine.map(run_cell, jobs, done=lambda i: log(f"robustness: {jobs[i][1].label}: {jobs[i][2]}"))
    return {"setup": {"scenario": base.name, "robot": base.robot, "plant": base.plant_kind,
                      "duration_s": base.duration, "t_hold_s": base.t_hold, "t_move_s": base.t_move,
                      "payload_t_attach_s": base.t_hold + base.t_move / 2, "payload_offset_m": list(PAYLOAD_OFFSET),
                      "nominal_viscous": list(NOMINAL_VISCOUS[:base.n_joints]),
                      "nominal_coulomb": list(NOMINAL_COULOMB[:base.n_joints]), "noise_std_rad": NOISE_STD,
                      "lambda_tuned": lambda_tuned, "joint_names": list(base.joint_names),
                      "overrides": list(overrides)},
            "runs": runs, "wall_time_s": time.perf_counter() - t0}


# --------------------------------------------------------------------------- table and figure
def _summary(run: dict, joint: int) -> dict:
    js = run["joints"]
    if not js:
        return {"ok": False}
    return {"ok": run["ok"], "rmse_j": js[joint]["rmse_deg"], "max_j": js[joint]["max_abs_err_deg"],
            "worst_max": max(j["max_abs_err_deg"] for j in js),
            "worst_joint": min(range(len(js)), key=lambda i: -js[i]["max_abs_err_deg"]) + 1,
            "torque_rms": math.sqrt(sum(j["effort_rms_nm"] ** 2 for j in js) / len(js)),
            "chattering": sum(j["chattering_nm"] for j in js)}


def _f(x, nd=3) -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{nd}f}"


def render(data: dict, joint: int = 1, figure: str | None = None) -> str:
    """Markdown: the setup, a summary table (one row per condition and controller) and per-joint tables."""
    s = data["setup"]
    names = s["joint_names"]
    lines = [
        "# Robustness study: SMCSPO, PD and computed torque on an imperfect arm", "",
        f"Generated by `smcspo robustness` on {s['scenario']} ({s['robot']}, plant {s['plant']}, "
        f"{s['duration_s']:g} s: hold {s['t_hold_s']:g} s, move {s['t_move_s']:g} s). "
        f"Payload at {s['payload_offset_m']} m in the flange frame, picked up at t = {s['payload_t_attach_s']:g} s "
        f"(mid-move). Nominal friction viscous {s['nominal_viscous']} N m s/rad, Coulomb {s['nominal_coulomb']} N m "
        f"(tanh, 0.05 rad/s). Noise on: {s['noise_std_rad']:g} rad on every q (seeded). "
        f"SMCSPO tuned: lambda_d = {s['lambda_tuned']:g} 1/s. Errors on the true q over t >= t_hold. "
        f"Wall time {data['wall_time_s']:.0f} s.", "",
        f"Columns: joint {joint + 1} ({names[joint]}) RMSE and max |e| (deg); the worst joint's max |e| (deg, "
        "joint in brackets); torque RMS over joints (N m); chattering = sum over joints of the torque's total "
        "variation (N m). A failed run (diverged, or the runtime stopped it) shows `failed`.", ""]
    if figure:
        lines += [f"![robustness]({figure})", ""]
    lines += ["## Per controller, over the grid", ""] + summary_lines(data, joint)
    lines += ["", "## Every condition", "",
              "| payload (kg) | friction | noise | controller | RMSE j (deg) | max j (deg) | worst max (deg) | "
              "torque RMS (N m) | chattering (N m) |", "|---|---|---|---|---|---|---|---|---|"]
    for r in data["runs"]:
        c, sm = r["condition"], _summary(r, joint)
        head = (f"| {c['payload_kg']:g} | x{c['friction_scale']:g} | {'on' if c['noise'] else 'off'} "
                f"| {r['controller']} |")
        if not sm.get("ok"):
            lines.append(head + " failed | | | | |")
            continue
        lines.append(head + f" {_f(sm['rmse_j'], 4)} | {_f(sm['max_j'], 4)} | {_f(sm['worst_max'])} "
                     f"[{sm['worst_joint']}] | {_f(sm['torque_rms'], 1)} | {_f(sm['chattering'], 0)} |")
    lines += ["", "## Every joint (RMSE / max |e|, deg)", "",
              "| payload | friction | noise | controller | " + " | ".join(f"j{i + 1}" for i in range(len(names)))
              + " |", "|---|---|---|---|" + "---|" * len(names)]
    for r in data["runs"]:
        c = r["condition"]
        cells = [f"{_f(j['rmse_deg'])} / {_f(j['max_abs_err_deg'])}" for j in r["joints"]] or ["-"] * len(names)
        lines.append(f"| {c['payload_kg']:g} | x{c['friction_scale']:g} | {'on' if c['noise'] else 'off'} | "
                     f"{r['controller']}{'' if r['ok'] else ' (failed)'} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def summary_lines(data: dict, joint: int = 1) -> list[str]:
    """The per-controller summary table over the grid (markdown lines), as :func:`render` and
    ``smcspo paper``'s report show it."""
    lines = [f"Mean and worst of joint {joint + 1}'s RMSE and max |e| over every condition, the worst joint's "
             "max |e|, its mean at the lightest and the heaviest payload, and the mean chattering with the "
             "sensor noise off and on (deg, N m; only the runs that finished).", "",
             "| controller | runs ok | RMSE j mean | RMSE j worst | max j worst | worst-joint max, lightest / "
             "heaviest payload (mean) | chattering, noise off / on (mean) |", "|---|---|---|---|---|---|---|"]
    pay = sorted({r["condition"]["payload_kg"] for r in data["runs"]})
    for ctl in CONTROLLERS:
        rs = [r for r in data["runs"] if r["controller"] == ctl]
        if not rs:
            continue
        ok = [(r, _summary(r, joint)) for r in rs if _summary(r, joint).get("ok")]
        if not ok:
            lines.append(f"| {ctl} | 0 / {len(rs)} | | | | | |")
            continue
        mean = lambda xs: float(np.mean(xs)) if xs else float("nan")  # noqa: E731
        wm = [mean([sm["worst_max"] for r, sm in ok if r["condition"]["payload_kg"] == p]) for p in (pay[0], pay[-1])]
        ch = [mean([sm["chattering"] for r, sm in ok if r["condition"]["noise"] == nz]) for nz in (False, True)]
        lines.append(f"| {ctl} | {len(ok)} / {len(rs)} | {_f(mean([sm['rmse_j'] for _, sm in ok]), 4)} | "
                     f"{_f(max(sm['rmse_j'] for _, sm in ok), 4)} | {_f(max(sm['max_j'] for _, sm in ok), 4)} | "
                     f"{_f(wm[0])} / {_f(wm[1])} | {_f(ch[0], 0)} / {_f(ch[1], 0)} |")
    return lines


def figure(data: dict, path: Path, joint: int = 1) -> None:
    """Joint ``joint``'s RMSE and the worst joint's max |e| against the payload, per controller
    (line: nominal friction; band: friction x0.5 .. x1.5), noise off and on side by side."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = data["runs"]
    noises = sorted({r["condition"]["noise"] for r in runs})
    fig, axes = plt.subplots(2, len(noises), figsize=(5.5 * len(noises), 7), squeeze=False, sharex=True)
    for col, nz in enumerate(noises):
        for row, (key, title) in enumerate((("rmse_j", f"joint {joint + 1} RMSE (deg)"),
                                            ("worst_max", "worst joint max |e| (deg)"))):
            ax = axes[row][col]
            for ctl in CONTROLLERS:
                pts = {}
                for r in runs:
                    c = r["condition"]
                    if r["controller"] != ctl or c["noise"] != nz:
                        continue
                    sm = _summary(r, joint)
                    if sm.get("ok"):
                        pts.setdefault(c["payload_kg"], {})[c["friction_scale"]] = sm[key]
                if not pts:
                    continue
                xs = sorted(pts)
                mid = [pts[x].get(1.0, np.median(list(pts[x].values()))) for x in xs]
                lo = [min(pts[x].values()) for x in xs]
                hi = [max(pts[x].values()) for x in xs]
                (line,) = ax.plot(xs, mid, marker="o", label=LABELS[ctl])
                ax.fill_between(xs, lo, hi, color=line.get_color(), alpha=0.15)
            ax.set_yscale("log")
            ax.set_title(f"{title}, noise {'on' if nz else 'off'}")
            ax.grid(True, which="both", alpha=0.3)
            if row == 1:
                ax.set_xlabel("payload (kg)")
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write(data: dict, out_dir: Path, joint: int = 1) -> dict:
    """``robustness.json``, ``robustness.png`` and ``robustness.md`` in ``out_dir``; return their paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {"json": out_dir / "robustness.json", "figure": out_dir / "robustness.png",
             "report": out_dir / "robustness.md"}
    paths["json"].write_text(json.dumps(data, indent=1, allow_nan=True))
    figure(data, paths["figure"], joint)
    paths["report"].write_text(render(data, joint, figure=paths["figure"].name))
    return paths


# --------------------------------------------------------------------------- ES over cycles
# ``smcspo robustness --es-cycles``: what ES is for, on a periodic task. Per condition of a payload x
# friction x noise grid, ES over cycles from a low gain and from the nominal tuned gain, against a
# sweep of fixed gains (ES off) of the same condition.

#: The cycles task (a scenario with a ``"cycles"`` trajectory and ``es_update = "cycle"``).
CYCLES_SCENARIO = "self-tune"
#: The grid: payload carried from the start (kg), friction x the scenario's own, extra read noise.
CYCLES_PAYLOADS = (0.0, 2.0)
CYCLES_FRICTION = (1.0, 2.0)
#: Read noise with "noise on", rad on every q (replaces the scenario's; the encoder's quantization stays).
CYCLES_NOISE_STD = 1e-4
#: Fixed gains of each condition's sweep, 1/s, and the nominal tuned gain among them (the best of the
#: sweep on the nominal arm, measured: docs/robustness/robustness-cycles.md).
CYCLES_GAINS = (40.0, 80.0, 120.0, 140.0)
CYCLES_LAMBDA_TUNED = 140.0
#: Cycles of each ES run and of each fixed-gain run; the ES cost is the mean over the last CYCLES_LAST.
CYCLES_ES_CYCLES = 12
CYCLES_SWEEP_CYCLES = 4
CYCLES_LAST = 4


def cycles_condition_overrides(c: Condition) -> list[str]:
    """Overrides that put a cycles scenario's arm in condition ``c`` (payload and friction from t = 0)."""
    out = []
    if c.friction_scale != 1.0:
        out += [f"plant.friction_scale_after={c.friction_scale!r}", "plant.friction_t_change=0.0"]
    if c.payload_kg > 0:
        out += [f"plant.payload_mass={c.payload_kg!r}", f"plant.payload_offset={list(PAYLOAD_OFFSET)}",
                "plant.payload_t_attach=0.0"]
    if c.noise:
        out += [f"imperfections.q_noise_std={CYCLES_NOISE_STD!r}"]
    return out


def _cycles_job(scenario: str, overrides: tuple, cond: dict, what: str, lam: float, cycles: int) -> dict:
    """One run of the cycles study: ES from ``lam`` (``what`` "es_low" / "es_tuned") or the fixed gain ``lam``."""
    from smcspo.controller.trajectory import cycle_period
    from smcspo.orchestrator.experiments.es_cycles import _run
    from smcspo.orchestrator.runtime.scenario import load_scenario

    base = load_scenario(scenario, list(overrides))
    ov = list(overrides) + [f"controller.lambda_d_ini={lam!r}", f"trajectory.cycles={cycles}",
                            f"time.duration={base.t_hold + cycles * cycle_period(base.t_move, base.t_hold)!r}"]
    if what == "fixed":
        ov.append("controller.es_enabled=false")
    s = _run(scenario, ov)
    return {"condition": cond, "what": what, "lambda_start": lam, "ok": s["status"] == "completed",
            "cycles": [{"cost": c["cost"], "lambda_d": c["lambda_d_end"]} for c in s["cycles"]],
            "wall_time_s": s["wall_time_s"], "alpha": s["controller"]["alpha"]}


def settle_cycle(lam: Sequence[float], alpha: float) -> int | None:
    """The first cycle (1-based) from which every cycle's gain is within ``alpha + 5 %`` of the last
    cycle's (the dither, and a little more); None without cycles."""
    if not lam:
        return None
    final = lam[-1]
    tol = alpha + 0.05 * abs(final)
    c = len(lam)
    while c >= 2 and abs(lam[c - 2] - final) <= tol:
        c -= 1
    return c


def cycles_study(scenario: str = CYCLES_SCENARIO, *, payloads: Sequence[float] = CYCLES_PAYLOADS,
                 friction_scales: Sequence[float] = CYCLES_FRICTION, noise: Sequence[bool] = NOISE,
                 gains: Sequence[float] = CYCLES_GAINS, lambda_tuned: float = CYCLES_LAMBDA_TUNED,
                 es_cycles: int = CYCLES_ES_CYCLES, sweep_cycles: int = CYCLES_SWEEP_CYCLES,
                 overrides: Sequence[str] = (), log: Callable[[str], None] = lambda m: None, engine=None) -> dict:
    """ES over cycles across the grid: per condition the two ES runs (from the scenario's
    ``lambda_d_ini`` and from ``lambda_tuned``) and the fixed-gain sweep (``gains`` plus ``lambda_tuned``)."""
    from smcspo.common.errors import ScenarioError
    from smcspo.orchestrator.experiments.engine import Engine
    from smcspo.orchestrator.runtime.scenario import load_scenario

    engine = engine if engine is not None else Engine.serial()
    base = load_scenario(scenario, list(overrides))
    if base.trajectory_kind != "cycles" or base.controller.get("es_update") != "cycle":
        raise ScenarioError(f"--es-cycles needs a scenario with a \"cycles\" trajectory and es_update = \"cycle\" "
                            f"(e.g. {CYCLES_SCENARIO}); {base.name} has trajectory {base.trajectory_kind!r}")
    low = float(np.asarray(base.controller.get("lambda_d_ini"), dtype=float).ravel()[0])
    sweep = sorted(set(float(g) for g in gains) | {float(lambda_tuned)})
    t0 = time.perf_counter()
    jobs = []
    for pl, fs, nz in itertools.product(payloads, friction_scales, noise):
        cond = Condition(float(pl), float(fs), bool(nz))
        ov = tuple(overrides) + tuple(cycles_condition_overrides(cond))
        cd = dataclasses.asdict(cond)
        jobs += [(scenario, ov, cd, "es_low", low, es_cycles), (scenario, ov, cd, "es_tuned", float(lambda_tuned),
                                                                 es_cycles)]
        jobs += [(scenario, ov, cd, "fixed", g, sweep_cycles) for g in sweep]
    runs = engine.map(_cycles_job, jobs, done=lambda i: log(
        f"robustness --es-cycles: {Condition(**jobs[i][2]).label}: {jobs[i][3]} {jobs[i][4]:g}"))
    return {"setup": {"scenario": base.name, "robot": base.robot, "plant": base.plant_kind,
                      "cycle_s": round(2 * (base.t_move + base.t_hold), 12), "t_hold_s": base.t_hold,
                      "lambda_low": low, "lambda_tuned": float(lambda_tuned), "gains": sweep,
                      "es_cycles": es_cycles, "sweep_cycles": sweep_cycles, "last": CYCLES_LAST,
                      "payload_offset_m": list(PAYLOAD_OFFSET), "noise_std_rad": CYCLES_NOISE_STD,
                      "cost": {k: base.controller.get(k) for k in ("cost", "weights", "cost_unit", "shared_cost")},
                      "overrides": list(overrides)},
            "runs": runs, "conditions": summarise_cycles(runs, float(lambda_tuned), CYCLES_LAST),
            "wall_time_s": time.perf_counter() - t0}


def summarise_cycles(runs: list[dict], lambda_tuned: float, last: int = CYCLES_LAST) -> list[dict]:
    """Per condition: the best fixed gain (mean cycle cost over the sweep's cycles after the first), the
    tuned gain's cost, and per ES run the settle cycle, the settled gain and its cost (mean over the
    last ``last`` cycles) against both."""
    out = []
    keys = []
    for r in runs:
        k = tuple(sorted(r["condition"].items()))
        if k not in keys:
            keys.append(k)
    for k in keys:
        rs = [r for r in runs if tuple(sorted(r["condition"].items())) == k]
        fixed = {r["lambda_start"]: float(np.mean([c["cost"] for c in r["cycles"][1:]]))
                 for r in rs if r["what"] == "fixed" and r["ok"] and len(r["cycles"]) >= 2}
        row = {"condition": dict(k), "fixed": fixed}
        if fixed:
            best = min(fixed, key=fixed.get)
            row.update(best_gain=best, best_cost=fixed[best], tuned_cost=fixed.get(lambda_tuned))
        for r in rs:
            if r["what"] == "fixed":
                continue
            lam = [c["lambda_d"] for c in r["cycles"]]
            e = {"ok": r["ok"], "lambda_start": r["lambda_start"], "settle_cycle": settle_cycle(lam, r["alpha"]),
                 "gain": lam[-1] if lam else None,
                 "cost": float(np.mean([c["cost"] for c in r["cycles"][-last:]])) if r["cycles"] else None}
            if e["cost"] is not None and row.get("best_cost"):
                e["vs_best"] = e["cost"] / row["best_cost"] - 1.0
                e["vs_tuned"] = e["cost"] / row["tuned_cost"] - 1.0 if row.get("tuned_cost") else None
                e["gain_vs_best"] = e["gain"] / row["best_gain"] - 1.0
            row[r["what"]] = e
        out.append(row)
    return out


def _pct(x) -> str:
    return "-" if x is None else f"{100 * x:+.1f} %"


def render_cycles(data: dict) -> str:
    """Markdown of :func:`cycles_study`: the setup and one row per condition."""
    s = data["setup"]
    c = s["cost"]
    lines = [
        "# Robustness study: ES over cycles on a periodic task", "",
        f"Generated by `smcspo robustness --es-cycles` on {s['scenario']} ({s['robot']}, plant {s['plant']}, "
        f"cycles of {s['cycle_s']:g} s after a {s['t_hold_s']:g} s hold). Per condition: ES over cycles from "
        f"lambda_d = {s['lambda_low']:g} 1/s (the scenario's low start) and from the nominal tuned gain "
        f"{s['lambda_tuned']:g} 1/s, {s['es_cycles']} cycles each; fixed gains (ES off) {s['gains']} 1/s, "
        f"{s['sweep_cycles']} cycles each. Payload at {s['payload_offset_m']} m in the flange frame, carried from "
        f"t = 0; friction x the scenario's own (viscous) from t = 0; noise on: {s['noise_std_rad']:g} rad read "
        f"noise on every q instead of the scenario's (the encoder's quantization stays). Cost: the ES cost "
        f"({c['cost']}, weights {c['weights']}, {c['cost_unit']}, "
        f"joint {int(c['shared_cost']) + 1 if isinstance(c['shared_cost'], int) else c['shared_cost']}), "
        f"a cycle's mean; fixed gains: the mean over their cycles after the first; ES: the mean over its last "
        f"{s['last']} cycles (dither included when not frozen). Settles at: the first cycle from which the gain "
        f"stays within alpha + 5 % of its last value. Wall time {data['wall_time_s']:.0f} s.", "",
        "| payload (kg) | friction | noise | best fixed gain (cost) | tuned gain's cost | ES from low: settles at "
        "cycle, gain, cost vs best / vs tuned | ES from tuned: settles at cycle, gain, cost vs best / vs tuned |",
        "|---|---|---|---|---|---|---|"]
    for row in data["conditions"]:
        cd = row["condition"]
        head = f"| {cd['payload_kg']:g} | x{cd['friction_scale']:g} | {'on' if cd['noise'] else 'off'} |"
        if "best_gain" not in row:
            lines.append(head + " failed | | | |")
            continue
        cells = [f"{row['best_gain']:g} ({row['best_cost']:.5f})",
                 "-" if row.get("tuned_cost") is None else f"{row['tuned_cost']:.5f}"]
        for what in ("es_low", "es_tuned"):
            e = row.get(what)
            if not e or not e["ok"]:
                cells.append("failed")
                continue
            cells.append(f"{e['settle_cycle']}, {e['gain']:.1f}, {e['cost']:.5f}: {_pct(e.get('vs_best'))} / "
                         f"{_pct(e.get('vs_tuned'))}")
        lines.append(head + " " + " | ".join(cells) + " |")
    lines += ["", "## Per condition, per cycle (cost / lambda_d)", ""]
    for r in data["runs"]:
        if r["what"] == "fixed":
            continue
        cd = Condition(**r["condition"])
        lines.append(f"- {cd.label}, {r['what']} (from {r['lambda_start']:g}): "
                     + "; ".join(f"{c['cost']:.5f} / {c['lambda_d']:.1f}" for c in r["cycles"]))
    return "\n".join(lines) + "\n"


def write_cycles(data: dict, out_dir: Path) -> dict:
    """``robustness-cycles.json`` and ``robustness-cycles.md`` in ``out_dir``; return their paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {"json": out_dir / "robustness-cycles.json", "report": out_dir / "robustness-cycles.md"}
    paths["json"].write_text(json.dumps(data, indent=1, allow_nan=True))
    paths["report"].write_text(render_cycles(data))
    return paths
