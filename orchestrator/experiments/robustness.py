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
        return f"payload {self.payload_kg:g} kg, friction x{self.friction_scale:g}, noise {'on' if self.noise else 'off'}"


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
        head = f"| {c['payload_kg']:g} | x{c['friction_scale']:g} | {'on' if c['noise'] else 'off'} | {r['controller']} |"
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
