"""The paper's iterative ES tuning protocol (Section IV), as a pure loop.

The paper tunes ``lambda_d`` "iteratively (slow adaptation)": each iteration
is a full run of the trajectory with extremum seeking online; after each
iteration the **maximum** ``lambda_d`` reached is the initial guess of the
next; it stops when ``mean(|ehat_2|) < 0.05 deg`` on joint 2.

:func:`tune` is that loop over a callable ``run_once(lambda_d_ini) ->
IterationResult``; it knows nothing about plants, transports or the
controller, so it is tested with a static-map stand-in and used with the
lock-step runtime by :mod:`orchestrator.experiments.paper`. :func:`iteration_metrics`
turns the arrays of one run into an :class:`IterationResult`.

Conventions (docs/conventions.md): ``ehat = xhat1 - q_ref`` (the observer's
estimated tracking error, the paper's criterion), ``e = q - q_ref`` (the
measured one); both in rad internally, reported in deg where the name says
``_deg``. Which samples enter the means is set by ``metric_from_s``; the
scenarios of this project start the window at the end of the initial hold, so
the observer's start-up transient (``psi_hat = 0`` at ``t = 0`` while gravity
acts) is **excluded** from the criterion and reported separately.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from smcspo.common.errors import ParameterError

#: Paper, Section IV: stop when the mean |ehat| of joint 2 is below this, deg.
PAPER_THRESHOLD_DEG = 0.05
#: Joint 2 (0-based index 1) is the joint the paper observes.
PAPER_JOINT = 1


@dataclass(frozen=True)
class RunTrace:
    """Time series of one run kept for the figures (tracked joint only unless stated).

    Attributes
    ----------
    t : ndarray (m,)
        Sample times, s.
    q, q_ref, xhat1 : ndarray (m,)
        Measured, reference and estimated position of the tracked joint, rad.
    lambda_d : ndarray (m,)
        Gain in force at each sample (tracked joint's, or the shared one), 1/s.
    tau : ndarray (m, n)
        Torque sent to the plant, every joint, N m.
    e_all : ndarray (m, n)
        Measured error ``q - q_ref`` of every joint, rad.
    """

    t: np.ndarray
    q: np.ndarray
    q_ref: np.ndarray
    xhat1: np.ndarray
    lambda_d: np.ndarray
    tau: np.ndarray
    e_all: np.ndarray


@dataclass(frozen=True)
class IterationResult:
    """What one full run with ES online contributes to the protocol.

    Per-joint arrays have shape ``(n,)`` in the plant's joint order.

    Attributes
    ----------
    lambda_d_ini : float
        Initial guess of this run, 1/s.
    lambda_d_min, lambda_d_max, lambda_d_final : float
        Extremes and last value of the tuned joint's ``lambda_d`` over the run, 1/s.
    mean_abs_ehat_deg : ndarray (n,)
        ``mean |xhat1 - q_ref|`` over the metric window, deg (the paper's criterion).
    mean_abs_err_deg, max_abs_err_deg, rmse_deg : ndarray (n,)
        Measured error ``q - q_ref`` statistics over the metric window, deg.
    max_abs_err_all_deg : ndarray (n,)
        Max measured error over the whole run (hold included), deg.
    diverged : bool
        Any joint non-finite or beyond ``divergence_deg`` during the run.
    joint_names : tuple of str
    trace : RunTrace or None
        Time series for figures (optional).
    """

    lambda_d_ini: float
    lambda_d_min: float
    lambda_d_max: float
    lambda_d_final: float
    mean_abs_ehat_deg: np.ndarray
    mean_abs_err_deg: np.ndarray
    max_abs_err_deg: np.ndarray
    rmse_deg: np.ndarray
    max_abs_err_all_deg: np.ndarray
    diverged: bool
    joint_names: tuple[str, ...] = ()
    trace: RunTrace | None = field(default=None, repr=False, compare=False)

    @property
    def delta_lambda_d(self) -> float:
        """``lambda_d_max - lambda_d_min`` of this run (the paper's Fig. 4), 1/s."""
        return self.lambda_d_max - self.lambda_d_min


def iteration_metrics(t: np.ndarray, q: np.ndarray, q_ref: np.ndarray, xhat1: np.ndarray,
                      lambda_d: np.ndarray, *, lambda_d_ini: float, joint: int,
                      metric_from_s: float = 0.0, lambda_from_s: float = 0.0, divergence_deg: float = 30.0,
                      joint_names: Sequence[str] = (), tau: np.ndarray | None = None,
                      keep_trace: bool = True) -> IterationResult:
    """Reduce one run's arrays to an :class:`IterationResult`.

    Parameters
    ----------
    t : ndarray (m,)
        Sample times, s.
    q, q_ref, xhat1 : ndarray (m, n)
        Measured, reference and estimated joint positions, rad.
    lambda_d : ndarray (m, n)
        ``lambda_d`` in force at each sample, 1/s.
    lambda_d_ini : float
        The run's initial guess, 1/s.
    joint : int
        0-based index of the tracked (tuned) joint.
    metric_from_s : float
        Only samples with ``t >= metric_from_s`` enter the means, s.
    lambda_from_s : float
        Only samples with ``t >= lambda_from_s`` enter ``lambda_d_min/max``, s: the end of
        the controller's start-up gain schedule (``t_start``), whose gains are not ES's.
    divergence_deg : float
        A measured error beyond this (or a non-finite value) marks the run diverged, deg.
    joint_names : sequence of str
    tau : ndarray (m, n), optional
        Torques, kept in the trace.
    keep_trace : bool
        Keep a :class:`RunTrace` for figures.
    """
    t = np.asarray(t, dtype=float)
    q, q_ref, xhat1, lambda_d = (np.asarray(a, dtype=float) for a in (q, q_ref, xhat1, lambda_d))
    if q.ndim != 2 or not (q.shape == q_ref.shape == xhat1.shape == lambda_d.shape) \
            or t.shape != (q.shape[0],):
        raise ParameterError(f"iteration_metrics: t {t.shape}, q {q.shape}, q_ref {q_ref.shape}, "
                             f"xhat1 {xhat1.shape}, lambda_d {lambda_d.shape} must be (m,) and (m, n)")
    n = q.shape[1]
    if not 0 <= joint < n:
        raise ParameterError(f"joint index {joint} is out of range for {n} joints (0-based)")
    window = t >= metric_from_s - 1e-12
    if not np.any(window):
        raise ParameterError(f"metric_from_s = {metric_from_s} s leaves no samples (run ends at {t[-1]} s)")
    e = np.degrees(q - q_ref)
    ehat = np.degrees(xhat1 - q_ref)
    finite = np.all(np.isfinite(e)) and np.all(np.isfinite(lambda_d))
    with np.errstate(invalid="ignore"):
        diverged = (not finite) or bool(np.nanmax(np.abs(e)) > divergence_deg)
    ew, ehw = e[window], ehat[window]
    lam = lambda_d[:, joint]
    lam_es = lam[t >= lambda_from_s - 1e-12] if np.any(t >= lambda_from_s - 1e-12) else lam
    trace = None
    if keep_trace:
        trace = RunTrace(t=t, q=q[:, joint], q_ref=q_ref[:, joint], xhat1=xhat1[:, joint],
                         lambda_d=lam.copy(), tau=np.asarray(tau, dtype=float) if tau is not None
                         else np.zeros((t.size, n)), e_all=q - q_ref)
    return IterationResult(
        lambda_d_ini=float(lambda_d_ini),
        lambda_d_min=float(np.nanmin(lam_es)), lambda_d_max=float(np.nanmax(lam_es)),
        lambda_d_final=float(lam[-1]),
        mean_abs_ehat_deg=np.mean(np.abs(ehw), axis=0),
        mean_abs_err_deg=np.mean(np.abs(ew), axis=0),
        max_abs_err_deg=np.max(np.abs(ew), axis=0),
        rmse_deg=np.sqrt(np.mean(ew**2, axis=0)),
        max_abs_err_all_deg=np.max(np.abs(e), axis=0),
        diverged=diverged, joint_names=tuple(joint_names), trace=trace)


@dataclass(frozen=True)
class TuningProtocol:
    """Settings of the iterative protocol.

    Attributes
    ----------
    joint : int
        0-based index of the joint whose error is the criterion (paper: joint 2 -> 1).
    threshold_deg : float
        Stop when the criterion is below this, deg (paper: 0.05).
    max_iterations : int
        Stop after this many runs.
    criterion : {"ehat", "e"}
        ``"ehat"``: mean |xhat1 - q_ref| (the paper's ``mean(|ehat_2|)``);
        ``"e"``: the measured error.
    carry : {"max", "final"}
        What the next iteration starts from: ``"max"`` (the paper: the
        previous iteration's maximum ``lambda_d``) or ``"final"`` (its last
        ``lambda_d``, an option outside the paper).
    """

    joint: int = PAPER_JOINT
    threshold_deg: float = PAPER_THRESHOLD_DEG
    max_iterations: int = 30
    criterion: str = "ehat"
    carry: str = "max"

    def __post_init__(self):
        if int(self.max_iterations) < 1:
            raise ParameterError(f"max_iterations must be >= 1, got {self.max_iterations!r}")
        if not (math.isfinite(self.threshold_deg) and self.threshold_deg > 0):
            raise ParameterError(f"threshold_deg must be > 0 deg, got {self.threshold_deg!r}")
        if self.criterion not in ("ehat", "e"):
            raise ParameterError(f"criterion must be 'ehat' or 'e', got {self.criterion!r}")
        if self.carry not in ("max", "final"):
            raise ParameterError(f"carry must be 'max' or 'final', got {self.carry!r}")
        if int(self.joint) < 0:
            raise ParameterError(f"joint must be a 0-based index >= 0, got {self.joint!r}")

    def criterion_deg(self, it: IterationResult) -> float:
        """The stop criterion of one iteration, deg."""
        arr = it.mean_abs_ehat_deg if self.criterion == "ehat" else it.mean_abs_err_deg
        return float(arr[self.joint])


@dataclass(frozen=True)
class TuningResult:
    """Outcome of :func:`tune`.

    Attributes
    ----------
    iterations : tuple of IterationResult
        One per run, in order.
    converged : bool
        The criterion fell below the threshold.
    iterations_to_converge : int or None
        1-based index of the first iteration meeting it.
    lambda_star : float
        The tuned gain, 1/s: ``lambda_d_max`` of the converging iteration
        (the value the protocol would carry on); if not converged, that of
        the iteration with the lowest criterion.
    e_mean_deg : float
        The criterion of that iteration, deg (Table II's ``e_mean``).
    stop_reason : str
        ``"converged"``, ``"max_iterations"`` or ``"diverged"``.
    protocol : TuningProtocol
    """

    iterations: tuple[IterationResult, ...]
    converged: bool
    iterations_to_converge: int | None
    lambda_star: float
    e_mean_deg: float
    stop_reason: str
    protocol: TuningProtocol

    def criterion_deg(self) -> np.ndarray:
        """The criterion of every iteration, deg, shape (iterations,)."""
        return np.array([self.protocol.criterion_deg(it) for it in self.iterations])

    def to_json(self) -> dict:
        """The summary ``smcspo tune --json`` prints (units in the key names)."""
        j = self.protocol.joint
        return {
            "iterations": [
                {"index": i + 1, "lambda_d_ini": it.lambda_d_ini,
                 "lambda_d_min": it.lambda_d_min, "lambda_d_max": it.lambda_d_max,
                 "delta_lambda_d": it.delta_lambda_d, "lambda_d_final": it.lambda_d_final,
                 "mean_abs_err_deg": self.protocol.criterion_deg(it),
                 "mean_abs_e_measured_deg": float(it.mean_abs_err_deg[j]),
                 "max_abs_err_deg": float(it.max_abs_err_deg[j]),
                 "diverged": it.diverged,
                 "joints": [
                     {"name": (it.joint_names[m] if m < len(it.joint_names) else f"joint{m + 1}"),
                      "mean_abs_ehat_deg": float(it.mean_abs_ehat_deg[m]),
                      "mean_abs_err_deg": float(it.mean_abs_err_deg[m]),
                      "max_abs_err_deg": float(it.max_abs_err_deg[m]),
                      "rmse_deg": float(it.rmse_deg[m])}
                     for m in range(len(it.mean_abs_err_deg))],
                 }
                for i, it in enumerate(self.iterations)],
            "converged": self.converged,
            "iterations_to_converge": self.iterations_to_converge,
            "lambda_star": self.lambda_star,
            "e_mean_deg": self.e_mean_deg,
            "stop_reason": self.stop_reason,
            "criterion": {"joint_index": j, "threshold_deg": self.protocol.threshold_deg,
                          "signal": self.protocol.criterion, "carry": self.protocol.carry},
        }


def tune(run_once: Callable[[float], IterationResult], lambda_d_ini: float,
         protocol: TuningProtocol = TuningProtocol(),
         progress: Callable[[int, IterationResult], None] | None = None) -> TuningResult:
    """Run the paper's iterative protocol.

    Parameters
    ----------
    run_once : callable ``(lambda_d_ini) -> IterationResult``
        One full run with ES online starting from ``lambda_d_ini`` (1/s).
    lambda_d_ini : float
        First iteration's initial guess, 1/s (paper: 10).
    protocol : TuningProtocol
    progress : callable ``(index, result)``, optional
        Called after each iteration (1-based index).

    Returns
    -------
    TuningResult
        Stops at the first iteration whose criterion is below the threshold,
        at the first diverged iteration, or after ``max_iterations``.
    """
    if not (math.isfinite(lambda_d_ini) and lambda_d_ini > 0):
        raise ParameterError(f"lambda_d_ini must be > 0 (1/s), got {lambda_d_ini!r}")
    its: list[IterationResult] = []
    lam = float(lambda_d_ini)
    reason = "max_iterations"
    for i in range(int(protocol.max_iterations)):
        it = run_once(lam)
        if protocol.joint >= len(it.mean_abs_ehat_deg):
            raise ParameterError(f"tracked joint index {protocol.joint} is out of range for a "
                                 f"{len(it.mean_abs_ehat_deg)}-joint run")
        its.append(it)
        if progress is not None:
            progress(i + 1, it)
        if it.diverged:
            reason = "diverged"
            break
        if protocol.criterion_deg(it) < protocol.threshold_deg:
            reason = "converged"
            break
        lam = it.lambda_d_max if protocol.carry == "max" else it.lambda_d_final
    return tuning_result(its, reason, protocol)


def tuning_result(its: Sequence[IterationResult], reason: str, protocol: TuningProtocol) -> TuningResult:
    """The outcome of a finished iteration loop (any update rule).

    ``lambda_star`` and ``e_mean_deg`` are those of the converging iteration,
    or, when the loop stopped without converging, of the best non-diverged one.
    """
    crit = np.array([protocol.criterion_deg(it) for it in its])
    converged = reason == "converged"
    if converged:
        best = len(its) - 1
    else:
        ok = [i for i, it in enumerate(its) if not it.diverged and np.isfinite(crit[i])]
        best = min(ok, key=lambda i: crit[i]) if ok else len(its) - 1
    return TuningResult(iterations=tuple(its), converged=converged,
                        iterations_to_converge=len(its) if converged else None,
                        lambda_star=float(its[best].lambda_d_max), e_mean_deg=float(crit[best]),
                        stop_reason=reason, protocol=protocol)


def format_table(result: TuningResult) -> str:
    """The per-iteration table ``smcspo tune`` prints (plain text, deg and 1/s)."""
    j = result.protocol.joint
    head = (f"{'iter':>4}  {'lambda_ini':>10}  {'lambda_min':>10}  {'lambda_max':>10}  "
            f"{'delta':>8}  {'mean|ehat|':>10}  {'mean|e|':>9}  {'max|e|':>8}  note")
    lines = [f"joint {j + 1} (index {j}); criterion mean |{result.protocol.criterion}| "
             f"< {result.protocol.threshold_deg} deg", head, "-" * len(head)]
    for i, it in enumerate(result.iterations):
        note = "DIVERGED" if it.diverged else ""
        if result.converged and i == len(result.iterations) - 1:
            note = "converged"
        lines.append(f"{i + 1:>4}  {it.lambda_d_ini:>10.4f}  {it.lambda_d_min:>10.4f}  "
                     f"{it.lambda_d_max:>10.4f}  {it.delta_lambda_d:>8.4f}  "
                     f"{it.mean_abs_ehat_deg[j]:>10.5f}  {it.mean_abs_err_deg[j]:>9.5f}  "
                     f"{it.max_abs_err_deg[j]:>8.4f}  {note}")
    if result.iterations:
        last = result.iterations[-1]
        names = last.joint_names or tuple(f"joint{m + 1}" for m in range(len(last.mean_abs_err_deg)))
        lines.append("every joint, last iteration (mean |e| / max |e| over the window, max |e| whole run, deg): "
                     + ", ".join(f"{nm} {a:.4f}/{b:.4f}/{c:.3f}" for nm, a, b, c in
                                 zip(names, last.mean_abs_err_deg, last.max_abs_err_deg, last.max_abs_err_all_deg)))
    lines.append(f"converged: {result.converged} ({result.stop_reason}); "
                 f"iterations_to_converge: {result.iterations_to_converge}; "
                 f"lambda_star: {result.lambda_star:.4f} 1/s; e_mean: {result.e_mean_deg:.5f} deg")
    return "\n".join(lines)
