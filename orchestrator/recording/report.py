"""Per-joint tracking metrics and PNG plots of a recorded run.

The metrics are pure functions of the recorded arrays
(:func:`joint_metrics`); :func:`write_plots` draws the figures with
matplotlib's Agg backend (no display needed).

Definitions, per joint ``j``, over the recorded samples ``k = 0 .. N-1`` with
``e = q - q_ref`` (docs/conventions.md) and ``t`` the simulated time:

==================  ===========================================  ===========
key                 definition                                   unit
==================  ===========================================  ===========
``rmse_deg``        ``sqrt(mean(e^2))``                          deg
``max_abs_err_deg`` ``max |e|``                                  deg
``mean_abs_err_deg````mean |e|``                                 deg
``iae``             ``int |e| dt`` (trapezoid rule)              rad s
``ise``             ``int e^2 dt`` (trapezoid rule)              rad^2 s
``itae``            ``int t |e| dt`` (trapezoid rule)            rad s^2
``effort_rms_nm``   ``sqrt(mean(tau^2))``, ``tau`` sent          N m
``chattering_nm``   ``sum |tau_{k+1} - tau_k|`` (total variation) N m
``saturated_frac``  fraction of steps with ``tau != tau_cmd``    -
``lambda_d_final``  ``lambda_d`` at the last step                1/s
==================  ===========================================  ===========
"""

from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from smcspo.common.errors import RecordingError
from smcspo.orchestrator.recording import RecordedRun
from smcspo.orchestrator.recording.panels import joint_panels, output_dir, pyplot, save

_DEG = 180.0 / math.pi

#: The PNG files :func:`write_plots` writes, by plot name.
PLOT_FILES = {"tracking": "tracking.png", "error": "error.png", "lambda_d": "lambda_d.png",
              "cost": "cost.png", "torque": "torque.png"}


@dataclass(frozen=True)
class JointMetrics:
    """Tracking metrics of one joint (definitions in the module docstring)."""

    name: str
    rmse_deg: float
    max_abs_err_deg: float
    mean_abs_err_deg: float
    iae: float
    ise: float
    itae: float
    effort_rms_nm: float
    chattering_nm: float
    saturated_frac: float
    lambda_d_final: float


def _trapezoid(y: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Trapezoid-rule integral of ``y`` (N, n) over ``t`` (N,) along axis 0; 0 for N < 2."""
    if t.shape[0] < 2:
        return np.zeros(y.shape[1:])
    return np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)[:, None], axis=0)


def joint_metrics(joint_names, t, q, q_ref, tau, lambda_d, saturated=None) -> list[JointMetrics]:
    """Per-joint metrics from arrays.

    Parameters
    ----------
    joint_names : sequence of str, length n
    t : ndarray (N,)
        Simulated time, s.
    q, q_ref : ndarray (N, n)
        Measured and reference positions, rad.
    tau : ndarray (N, n)
        Torque sent to the plant, N m.
    lambda_d : ndarray (N, n)
        Gain in force, 1/s.
    saturated : ndarray (N, n) of bool, optional
    """
    t = np.asarray(t, dtype=float)
    q, q_ref, tau, lambda_d = (np.asarray(a, dtype=float) for a in (q, q_ref, tau, lambda_d))
    N = t.shape[0]
    n = len(joint_names)
    for name, a in (("q", q), ("q_ref", q_ref), ("tau", tau), ("lambda_d", lambda_d)):
        if a.shape != (N, n):
            raise RecordingError(f"{name} has shape {a.shape}, expected ({N}, {n})")
    if N == 0:
        raise RecordingError("no steps: nothing to report")
    e = q - q_ref
    abs_e = np.abs(e)
    rmse = np.sqrt(np.mean(e ** 2, axis=0))
    iae = _trapezoid(abs_e, t)
    ise = _trapezoid(e ** 2, t)
    itae = _trapezoid(t[:, None] * abs_e, t)
    effort = np.sqrt(np.mean(tau ** 2, axis=0))
    chatter = np.sum(np.abs(np.diff(tau, axis=0)), axis=0)
    sat = np.zeros(n) if saturated is None else np.mean(np.asarray(saturated, dtype=bool), axis=0)
    return [JointMetrics(name=str(name), rmse_deg=float(rmse[j] * _DEG),
                         max_abs_err_deg=float(abs_e[:, j].max() * _DEG),
                         mean_abs_err_deg=float(abs_e[:, j].mean() * _DEG), iae=float(iae[j]), ise=float(ise[j]),
                         itae=float(itae[j]), effort_rms_nm=float(effort[j]), chattering_nm=float(chatter[j]),
                         saturated_frac=float(sat[j]), lambda_d_final=float(lambda_d[-1, j]))
            for j, name in enumerate(joint_names)]


def run_metrics(run: RecordedRun) -> list[JointMetrics]:
    """:func:`joint_metrics` of a recording."""
    return joint_metrics(run.joint_names, run.t, run.q, run.q_ref, run.tau, run.lambda_d, run.saturated)


def report_dict(run: RecordedRun, metrics: list[JointMetrics], plots: dict[str, Path] | None = None) -> dict[str, Any]:
    """The JSON form of a report (``smcspo report --json``)."""
    return {
        "recording": str(run.path), "scenario": run.scenario_name, "status": run.status,
        "complete": run.complete, "steps": run.n_steps,
        "sim_time_s": float(run.t[-1] - run.t[0]) if run.n_steps else 0.0, "dt": run.dt,
        "joints": [asdict(m) for m in metrics],
        "plots": {k: str(v) for k, v in (plots or {}).items()},
    }


def format_report(run: RecordedRun, metrics: list[JointMetrics]) -> str:
    """The human-readable table ``smcspo report`` prints."""
    status = run.status if run.complete else "INCOMPLETE (the run was killed before closing its recording)"
    head = (f"{run.path}: scenario {run.scenario_name!r}, {run.n_steps} steps "
            f"({float(run.t[-1] - run.t[0]) if run.n_steps else 0.0:.3f} s at dt {run.dt:g} s), status {status}")
    cols = [("joint", 20, "s"), ("rmse deg", 9, ".4g"), ("max|e| deg", 10, ".4g"), ("mean|e| deg", 11, ".4g"),
            ("IAE rad s", 10, ".4g"), ("ISE rad2 s", 10, ".4g"), ("ITAE rad s2", 11, ".4g"),
            ("tau rms Nm", 10, ".4g"), ("TV(tau) Nm", 10, ".4g"), ("sat %", 6, ".1f"), ("lambda_d", 9, ".4g")]
    lines = [head, " ".join(f"{c:>{w}}" if i else f"{c:<{w}}" for i, (c, w, _) in enumerate(cols))]
    for m in metrics:
        vals = [m.name, m.rmse_deg, m.max_abs_err_deg, m.mean_abs_err_deg, m.iae, m.ise, m.itae, m.effort_rms_nm,
                m.chattering_nm, 100.0 * m.saturated_frac, m.lambda_d_final]
        lines.append(" ".join(f"{v:<{w}{f}}" if i == 0 else f"{v:>{w}{f}}"
                              for i, (v, (_, w, f)) in enumerate(zip(vals, cols))))
    return "\n".join(lines)


def _positive(c: np.ndarray) -> np.ndarray:
    """``c`` with its non-positive values masked (NaN), for a log axis."""
    return np.where(c > 0, c, np.nan)


def write_plots(run: RecordedRun, out_dir: str | os.PathLike[str]) -> dict[str, Path]:
    """Write the PNG plots (:data:`PLOT_FILES`) of ``run`` into ``out_dir``; return their paths.

    - ``tracking``: ``q`` and ``q_ref`` per joint, deg.
    - ``error``: ``e = q - q_ref`` per joint, deg.
    - ``lambda_d``: the ES estimate ``lambda_hat`` and the envelope of ``lambda_d`` in force
      (min/max over a moving window of :data:`ENVELOPE_S`: the dither as a band, not as a
      line oscillating at tens of Hz) per joint, 1/s.
    - ``cost``: ES cost ``J`` and its high-passed value ``eta`` per joint (the cost's unit).

    Every panel has its own time axis labels.
    - ``torque``: sent torque ``tau`` (and unclipped ``tau_cmd``) per joint, N m.
    """
    plt = pyplot()
    out = output_dir(out_dir, "report")
    if run.n_steps == 0:
        raise RecordingError(f"{run.path} has no steps: nothing to plot")
    t = run.t
    title = f"{run.scenario_name}  ({run.path.name})"
    paths: dict[str, Path] = {}
    zoom = None  # lambda_d: the y-range after the start-up gain schedule (set below)

    def per_joint(name: str, ylabel: str, series) -> None:
        fig, panels = joint_panels(plt, run.joint_names, ylabel, "simulated time t (s)", 0.8)
        for j, ax in enumerate(panels):
            if name == "error":
                ax.axhline(0.0, color="0.4", linewidth=0.6)
            for values, label, style in series(j):
                if style == "band":
                    lo_, hi_ = values
                    # a filled band with its edges drawn: visible even when it is thin
                    ax.fill_between(t, lo_, hi_, color="C1", alpha=0.35, linewidth=0, label=label)
                    ax.plot(t, lo_, "-", t, hi_, "-", color="C1", linewidth=0.6, alpha=0.9)
                else:
                    ax.plot(t, values, style, label=label, linewidth=1.2)
            if name == "cost" and np.any(run.cost[:, j] > 0):
                ax.set_yscale("log")
            if name == "lambda_d" and zoom is not None:
                ax.set_ylim(*zoom[j])
                ax.text(0.01, 0.97, "start-up gain schedule above the axis", transform=ax.transAxes,
                        fontsize=7, va="top", color="0.35")
            ax.tick_params(labelbottom=True)
            if j == 0:
                ax.legend(fontsize=8, loc="best")
        fig.suptitle(f"{name}: {title}", fontsize=11)
        fig.tight_layout()
        paths[name] = save(plt, fig, out / PLOT_FILES[name])

    per_joint("tracking", "q (deg)", lambda j: [(run.q[:, j] * _DEG, "q measured", "-"),
                                                (run.q_ref[:, j] * _DEG, "q_ref", "--")])
    per_joint("error", "e = q - q_ref (deg)", lambda j: [((run.q[:, j] - run.q_ref[:, j]) * _DEG, "e", "-")])
    per_joint("torque", "torque (N m)", lambda j: [(run.tau_cmd[:, j], "tau_cmd (unclipped)", ":"),
                                                   (run.tau[:, j], "tau (sent)", "-")])

    dt = float(t[1] - t[0]) if t.size > 1 else 1.0
    w = max(1, int(round(ENVELOPE_S / dt)))
    lo, hi = _envelope(run.lambda_d, w)
    zoom = _lambda_zoom(run, lo, hi)
    per_joint("lambda_d", "gain (1/s)", lambda j: [(run.lambda_hat[:, j], "lambda_hat (ES estimate)", "-"),
                                                   ((lo[:, j], hi[:, j]), "lambda_d in force (dither envelope)",
                                                    "band")])
    unit = _cost_unit(run)
    c_lo, c_hi = _envelope(run.cost, w)
    c_mean = _moving_mean(run.cost, w)
    per_joint("cost", f"J ({unit})", lambda j: [
        ((_positive(c_lo[:, j]), _positive(c_hi[:, j])), f"J, min-max over {ENVELOPE_S:g} s", "band"),
        (_positive(c_mean[:, j]), f"J, mean over {ENVELOPE_S:g} s", "-")])
    return paths


def _moving_mean(x: np.ndarray, w: int) -> np.ndarray:
    """Moving mean of each column over ``w`` samples centred on each sample."""
    from numpy.lib.stride_tricks import sliding_window_view

    h = w // 2
    pad = np.pad(x, ((h, w - 1 - h), (0, 0)), mode="edge")
    return sliding_window_view(pad, w, axis=0).mean(axis=-1)


def _lambda_zoom(run: RecordedRun, lo: np.ndarray, hi: np.ndarray):
    """Per joint, the y-range of ``lambda_d`` after the start-up gain schedule (``lambda_start``
    over ``t_start``, which reaches far above the ES range and would flatten the dither band into a
    line), with a margin; None when the run has no schedule or stops within it."""
    from smcspo.orchestrator.recording.schema import controller_setting

    overrides = run.metadata.get("overrides") or ()
    try:
        lam0 = float(controller_setting(run.scenario_text, "lambda_start", "0", overrides))
        t0 = float(controller_setting(run.scenario_text, "t_start", "0", overrides))
    except ValueError:
        return None
    after = run.t >= t0 + ENVELOPE_S
    if lam0 <= 0 or not np.any(after):
        return None
    out = []
    for j in range(run.n_joints):
        a, b = float(np.min(lo[after, j])), float(np.max(hi[after, j]))
        pad = max(0.15 * (b - a), 0.02 * max(abs(a), abs(b), 1.0))
        out.append((a - pad, b + pad))
    return out


#: Window of the ``lambda_d`` envelope, s (a few periods of any dither the seeker uses).
ENVELOPE_S = 0.1


def _envelope(x: np.ndarray, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Moving min and max of each column over ``w`` samples centred on each sample."""
    from numpy.lib.stride_tricks import sliding_window_view

    h = w // 2
    pad = np.pad(x, ((h, w - 1 - h), (0, 0)), mode="edge")
    win = sliding_window_view(pad, w, axis=0)
    return win.min(axis=-1), win.max(axis=-1)


def _cost_unit(run: RecordedRun) -> str:
    """The unit of the recorded run's ES cost (``s rad^2`` for ``tise`` on errors in rad)."""
    from smcspo.orchestrator.recording.schema import cost_unit_label

    return cost_unit_label(run.scenario_text, run.metadata.get("overrides") or ())
