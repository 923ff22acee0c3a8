"""Comparing recorded runs side by side, aligned on ``step``.

:func:`compare_runs` takes a reference recording and one or more others and,
for each other run, gives per joint and per signal (:data:`SIGNALS`: ``q``,
``e = q - q_ref``, ``tau``, ``lambda_d``) the largest and the RMS difference
``other - reference`` over the steps both hold, the first step where it
exceeds a tolerance, and the scenario keys that differ (the recorded
scenario text with its recorded overrides applied, flattened to
``table.key``). :func:`write_plots` draws PNG overlays with matplotlib;
:func:`write_overlay_recording` writes one Rerun file holding every run under
``/runs/<label>/`` with a blueprint that puts the same signal of every run in
one panel per joint.

Alignment: runs are compared on the steps ``k`` they have in common (the
intersection of their ``step`` values). Runs of different lengths (a shorter
``--duration``, an aborted run) are compared on that common prefix and the
result says so; runs with different joints, a different ``dt``, or no step in
common are refused with a :class:`RecordingError`.

Units: ``q`` and ``e`` in degrees, ``tau`` in N m, ``lambda_d`` in 1/s.
"""

from __future__ import annotations

import copy
import hashlib
import math
import os
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from smcspo.common.errors import RecordingError, ScenarioError
from smcspo.orchestrator.recording import RecordedRun
from smcspo.orchestrator.recording.panels import joint_panels, output_dir, pyplot, save

_DEG = 180.0 / math.pi

#: Compared signals: name -> (unit, description).
SIGNALS: dict[str, tuple[str, str]] = {
    "q": ("deg", "measured joint position"),
    "e": ("deg", "tracking error e = q - q_ref"),
    "tau": ("N m", "torque sent to the plant"),
    "lambda_d": ("1/s", "SMCSPO gain in force"),
}

#: Default tolerance of ``q`` and ``e``: the angle a joint turning at this rate sweeps in one step, deg/s.
TOL_RATE_DEG_S = 1.0
#: Default tolerances of ``tau`` (N m) and ``lambda_d`` (1/s).
TOL_TAU_NM = 1e-3
TOL_LAMBDA = 1e-3

#: The PNG files :func:`write_plots` writes, by plot name.
PLOT_FILES = {"q": "q.png", "e": "e.png", "tau": "tau.png", "lambda_d": "lambda_d.png", "q_diff": "q_diff.png"}
#: The Rerun file :func:`write_overlay_recording` writes into the output folder.
OVERLAY_FILE = "compare.rrd"
#: Application id of that file (not ``smcspo-cosim``, so its blueprint is its own).
OVERLAY_APPLICATION_ID = "smcspo-compare"


def signal_values(run: RecordedRun, name: str) -> np.ndarray:
    """The ``(N, n)`` values of signal ``name`` of ``run``, in the units of :data:`SIGNALS`."""
    if name == "q":
        return run.q * _DEG
    if name == "e":
        return run.error * _DEG
    if name == "tau":
        return run.tau
    if name == "lambda_d":
        return run.lambda_d
    raise RecordingError(f"unknown signal {name!r}; compared signals: {', '.join(SIGNALS)}")


def trajectory_sha256(run: RecordedRun) -> str:
    """sha256 of the recorded ``q`` (float64 little-endian, step-major): ``smcspo run``'s ``trajectory_sha256``."""
    return hashlib.sha256(np.ascontiguousarray(run.q, dtype="<f8").tobytes()).hexdigest()


def default_tolerances(dt: float) -> dict[str, float]:
    """Tolerances of :func:`compare_runs`, in the units of :data:`SIGNALS`.

    ``q`` and ``e``: ``TOL_RATE_DEG_S * dt`` deg (0.002 deg at ``dt`` = 2 ms:
    what a joint moving at 1 deg/s covers in one step); ``tau``:
    :data:`TOL_TAU_NM`; ``lambda_d``: :data:`TOL_LAMBDA`.
    """
    angle = TOL_RATE_DEG_S * float(dt)
    return {"q": angle, "e": angle, "tau": TOL_TAU_NM, "lambda_d": TOL_LAMBDA}


def parse_tolerances(items: list[str] | tuple[str, ...], dt: float, *, exact: bool = False) -> dict[str, float]:
    """:func:`default_tolerances` (all 0 with ``exact``) updated by ``SIGNAL=VALUE`` strings."""
    tol = {k: 0.0 for k in SIGNALS} if exact else default_tolerances(dt)
    for item in items:
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or name not in SIGNALS:
            raise RecordingError(f"--tol {item!r}: must be SIGNAL=VALUE with SIGNAL one of {', '.join(SIGNALS)} "
                                 "(units deg, deg, N m, 1/s), e.g. --tol q=0.01")
        try:
            v = float(value)
        except ValueError:
            v = float("nan")
        if not (math.isfinite(v) and v >= 0):
            raise RecordingError(f"--tol {item!r}: the tolerance must be a finite number >= 0")
        tol[name] = v
    return tol


# --------------------------------------------------------------------------- #
# Scenario keys
# --------------------------------------------------------------------------- #
def _flatten(table: dict, prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in table.items():
        dotted = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flatten(value, f"{dotted}."))
        else:
            out[dotted] = value
    return out


def scenario_keys(run: RecordedRun) -> dict[str, Any]:
    """The recorded scenario as ``{"table.key": value}``: its text with its recorded overrides applied.

    Raises
    ------
    ScenarioError
        The recorded text is not valid TOML or an override does not apply.
    """
    from smcspo.orchestrator.runtime.scenario import apply_override

    where = f"{run.path} (recorded scenario {run.scenario_name!r})"
    try:
        raw = copy.deepcopy(tomllib.loads(run.scenario_text))
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{where}: the recorded scenario is not valid TOML: {exc}") from exc
    for o in run.metadata.get("overrides") or ():
        apply_override(raw, str(o), where)
    return _flatten(raw)


def scenario_diff(a: RecordedRun, b: RecordedRun) -> list[tuple[str, Any, Any]]:
    """``(key, value in a, value in b)`` for every scenario key whose value differs (None: not set)."""
    ka, kb = scenario_keys(a), scenario_keys(b)
    return [(key, ka.get(key), kb.get(key)) for key in sorted(set(ka) | set(kb)) if ka.get(key) != kb.get(key)]


# --------------------------------------------------------------------------- #
# Differences
# --------------------------------------------------------------------------- #
@dataclass(frozen=True)
class SignalDiff:
    """Differences ``other - reference`` of one signal over the common steps, per joint.

    Attributes
    ----------
    name, unit : str
        Signal of :data:`SIGNALS` and its unit.
    tol : float
        Tolerance of :attr:`first_step` (signal units).
    max_abs, rms : ndarray (n,)
        ``max |d|`` and ``sqrt(mean(d^2))`` per joint (inf where one run has NaN and the other not).
    first_step : tuple of (int or None)
        Per joint: the first step ``k`` where ``|d| > tol``; None if none.
    """

    name: str
    unit: str
    tol: float
    max_abs: np.ndarray
    rms: np.ndarray
    first_step: tuple[int | None, ...]

    @property
    def first(self) -> int | None:
        """First step beyond the tolerance on any joint (None: within it everywhere)."""
        ks = [k for k in self.first_step if k is not None]
        return min(ks) if ks else None


@dataclass(frozen=True)
class RunDiff:
    """One run compared with the reference run."""

    reference: RecordedRun
    other: RecordedRun
    k: np.ndarray                      # the common steps
    signals: dict[str, SignalDiff]
    scenario: list[tuple[str, Any, Any]]
    scenario_error: str | None         # why the scenario keys could not be compared, else None

    @property
    def same_steps(self) -> bool:
        return self.reference.n_steps == self.other.n_steps == self.k.size

    @property
    def identical(self) -> bool:
        """Same steps, and ``q``, ``e``, ``tau``, ``lambda_d`` equal bit for bit as recorded (NaN equal to NaN)."""
        return self.same_steps and all(
            np.array_equal(getattr(self.reference, f), getattr(self.other, f), equal_nan=True)
            for f in ("q", "error", "tau", "lambda_d"))

    def to_dict(self) -> dict[str, Any]:
        names = self.reference.joint_names
        return {
            "reference": str(self.reference.path), "other": str(self.other.path),
            "steps_reference": self.reference.n_steps, "steps_other": self.other.n_steps,
            "common_steps": int(self.k.size), "first_k": int(self.k[0]), "last_k": int(self.k[-1]),
            "identical": self.identical,
            "trajectory_sha256": {"reference": trajectory_sha256(self.reference),
                                  "other": trajectory_sha256(self.other)},
            "scenario_diff": [{"key": key, "reference": va, "other": vb} for key, va, vb in self.scenario],
            "scenario_error": self.scenario_error,
            "signals": {
                s.name: {"unit": s.unit, "tol": s.tol, "first_step": s.first,
                         "max_abs": float(np.max(s.max_abs)), "worst_joint_rms": float(np.max(s.rms)),
                         "joints": [{"name": j, "max_abs": float(s.max_abs[i]), "rms": float(s.rms[i]),
                                     "first_step": s.first_step[i]} for i, j in enumerate(names)]}
                for s in self.signals.values()},
        }


def check_comparable(a: RecordedRun, b: RecordedRun) -> None:
    """Raise :class:`RecordingError` unless ``a`` and ``b`` can be compared step by step, joint by joint."""
    if tuple(a.joint_names) != tuple(b.joint_names):
        raise RecordingError(
            f"cannot compare {a.path} and {b.path}: different joints ({', '.join(a.joint_names)} vs "
            f"{', '.join(b.joint_names)}); compare runs of the same robot (`smcspo rerun FILE` re-runs a "
            "recording with other settings on its robot)")
    if not math.isclose(a.dt, b.dt, rel_tol=1e-12):
        raise RecordingError(f"cannot compare {a.path} (dt {a.dt:g} s) and {b.path} (dt {b.dt:g} s): the same "
                             "step is a different time; compare runs of the same dt")
    for r in (a, b):
        if r.n_steps == 0:
            raise RecordingError(f"{r.path} has no steps: nothing to compare")
    if not np.intersect1d(a.k, b.k).size:
        raise RecordingError(f"{a.path} (steps {a.k[0]}..{a.k[-1]}) and {b.path} (steps {b.k[0]}..{b.k[-1]}) "
                             "have no step in common")


def diff_runs(a: RecordedRun, b: RecordedRun, tol: dict[str, float] | None = None) -> RunDiff:
    """Compare ``b`` with the reference ``a`` on their common steps (see the module docstring)."""
    check_comparable(a, b)
    tol = default_tolerances(a.dt) if tol is None else tol
    k, ia, ib = np.intersect1d(a.k, b.k, assume_unique=True, return_indices=True)
    signals: dict[str, SignalDiff] = {}
    for name, (unit, _) in SIGNALS.items():
        va, vb = signal_values(a, name)[ia], signal_values(b, name)[ib]
        with np.errstate(invalid="ignore"):
            d = np.abs(vb - va)
        both_nan = np.isnan(va) & np.isnan(vb)
        d = np.where(both_nan, 0.0, np.where(np.isnan(d), np.inf, d))
        beyond = d > tol[name]
        first = tuple(int(k[np.argmax(beyond[:, j])]) if beyond[:, j].any() else None for j in range(d.shape[1]))
        with np.errstate(over="ignore"):
            rms = np.sqrt(np.mean(d ** 2, axis=0))
        signals[name] = SignalDiff(name=name, unit=unit, tol=float(tol[name]), max_abs=d.max(axis=0), rms=rms,
                                   first_step=first)
    try:
        scen, scen_err = scenario_diff(a, b), None
    except ScenarioError as exc:
        scen, scen_err = [], str(exc)
    return RunDiff(reference=a, other=b, k=k, signals=signals, scenario=scen, scenario_error=scen_err)


def compare_runs(runs: list[RecordedRun], tol: dict[str, float] | None = None) -> list[RunDiff]:
    """Every run after the first compared with the first (:func:`diff_runs`)."""
    if len(runs) < 2:
        raise RecordingError("compare needs at least two recordings (the first is the reference)")
    for r in runs[1:]:
        check_comparable(runs[0], r)
    return [diff_runs(runs[0], r, tol) for r in runs[1:]]


def comparison_dict(diffs: list[RunDiff], plots: dict[str, Path] | None = None,
                    overlay: Path | None = None) -> dict[str, Any]:
    """The JSON form of a comparison (``smcspo compare --json``)."""
    return {"reference": str(diffs[0].reference.path), "runs": [d.to_dict() for d in diffs],
            "plots": {k: str(v) for k, v in (plots or {}).items()},
            "overlay_recording": str(overlay) if overlay else None}


def _describe(run: RecordedRun) -> str:
    meta = run.metadata
    bits = [f"scenario {run.scenario_name!r}"]
    for key in ("plant", "robot", "mode"):
        if meta.get(key):
            bits.append(f"{key} {meta[key]}")
    bits.append(f"{run.n_steps} steps")
    if not run.complete:
        bits.append("INCOMPLETE")
    return ", ".join(bits)


def format_comparison(diffs: list[RunDiff]) -> str:
    """The human-readable text ``smcspo compare`` prints."""
    ref = diffs[0].reference
    lines = [f"reference A: {ref.path} ({_describe(ref)})"]
    for i, d in enumerate(diffs):
        label = chr(ord("B") + i) if i < 25 else f"#{i + 2}"
        o = d.other
        lines.append("")
        lines.append(f"{label}: {o.path} ({_describe(o)})")
        span = f"steps {int(d.k[0])}..{int(d.k[-1])}"
        if d.same_steps:
            lines.append(f"  {d.k.size} steps compared ({span})")
        else:
            lines.append(f"  compared on the {d.k.size} steps both hold ({span}); A has {ref.n_steps}, "
                         f"{label} has {o.n_steps}")
        if d.identical:
            lines.append(f"  identical to A bit for bit (trajectory_sha256 {trajectory_sha256(o)})")
        if d.scenario_error:
            lines.append(f"  scenario keys not compared: {d.scenario_error}")
        elif d.scenario:
            lines.append(f"  scenario keys that differ (A -> {label}):")
            for key, va, vb in d.scenario:
                lines.append(f"    {key}: {_fmt_value(va)} -> {_fmt_value(vb)}")
        else:
            lines.append("  same scenario keys")
        names = ref.joint_names
        w = max(12, max(len(n) for n in names))
        for s in d.signals.values():
            first = "within the tolerance at every step" if s.first is None else \
                f"first beyond it at step {s.first}"
            lines.append(f"  {s.name} ({s.unit}, {label} - A), tol {s.tol:g}: {first}")
            lines.append(f"    {'joint':<{w}} {'max|diff|':>11} {'rms':>11} {'first k':>8}")
            for j, name in enumerate(names):
                fk = s.first_step[j]
                lines.append(f"    {name:<{w}} {s.max_abs[j]:11.4g} {s.rms[j]:11.4g} {'-' if fk is None else fk:>8}")
    return "\n".join(lines)


def _fmt_value(v: Any) -> str:
    if v is None:
        return "(not set)"
    if isinstance(v, str):
        return f'"{v}"'
    return str(v).lower() if isinstance(v, bool) else str(v)


# --------------------------------------------------------------------------- #
# Labels, plots, overlay recording
# --------------------------------------------------------------------------- #
def run_labels(runs: list[RecordedRun]) -> list[str]:
    """A short unique label per run (its file stem, made an entity-path-safe word)."""
    labels: list[str] = []
    for r in runs:
        base = re.sub(r"[^A-Za-z0-9_-]+", "_", r.path.stem) or "run"
        label, i = base, 2
        while label in labels:
            label, i = f"{base}_{i}", i + 1
        labels.append(label)
    return labels


def legend_labels(runs: list[RecordedRun], max_keys: int = 3) -> list[str]:
    """What tells the runs apart, for the plots' legends: per run the scenario keys whose values
    differ between the runs (``plant=fmu`` vs ``plant=pybullet``, ``controller.eps_o=0.1``; a
    table's ``kind``/``name`` key is named by the table), at most ``max_keys`` of them. Runs of the
    same scenario (or whose scenarios cannot be read) are named by their file stems."""
    try:
        keys = [scenario_keys(r) for r in runs]
    except ScenarioError:
        keys = None
    varying = [] if keys is None else sorted(
        {k for kk in keys for k in kk if any(other.get(k) != kk.get(k) for other in keys)})
    if not varying:
        return run_labels(runs)

    def short(key: str) -> str:
        table, _, last = key.rpartition(".")
        return table if table and last in ("kind", "name") else key

    out = []
    for kk in keys:
        parts = [f"{short(k)}={'(not set)' if kk.get(k) is None else _fmt_value(kk.get(k)).strip(chr(34))}"
                 for k in varying[:max_keys]]
        if len(varying) > max_keys:
            parts.append(f"+{len(varying) - max_keys} more keys")
        out.append(", ".join(parts))
    if len(set(out)) < len(out):  # runs that differ only beyond max_keys: add the file
        out = [f"{label} ({stem})" for label, stem in zip(out, run_labels(runs))]
    return out


def write_plots(runs: list[RecordedRun], out_dir: str | os.PathLike[str]) -> dict[str, Path]:
    """PNG overlays (:data:`PLOT_FILES`) of ``runs`` into ``out_dir``; return their paths.

    One figure per signal of :data:`SIGNALS`, one panel per joint, one line per
    run, against the step ``k``; ``q_diff``: ``q_run - q_reference`` (deg) per
    joint for every run after the first.
    """
    plt = pyplot()
    out = output_dir(out_dir, "comparison")
    ref = runs[0]
    labels = legend_labels(runs)
    paths: dict[str, Path] = {}

    def figure(name: str, ylabel: str, lines) -> None:
        fig, panels = joint_panels(plt, ref.joint_names, ylabel, "step k", 1.4)
        handles = None
        for j, ax in enumerate(panels):
            for i, (k, values, label) in enumerate(lines(j)):
                ax.plot(k, values, label=label, linewidth=1.6 if i == 0 else 1.0,
                        linestyle="-" if i == 0 else "--")
            if handles is None:
                handles = ax.get_legend_handles_labels()
        # one legend for the figure, under its title: in a panel it would cover (or overflow) the curves
        h = fig.get_figheight()
        fig.suptitle(ylabel, fontsize=11, y=1.0 - 0.15 / h)
        fig.legend(*handles, loc="upper center", bbox_to_anchor=(0.5, 1.0 - 0.45 / h),
                   ncol=min(len(handles[0]), 2), fontsize=8, frameon=False)
        fig.tight_layout(rect=(0.0, 0.0, 1.0, 1.0 - (0.5 + 0.25 * math.ceil(len(handles[0]) / 2)) / h))
        paths[name] = save(plt, fig, out / PLOT_FILES[name])

    values = {name: [signal_values(r, name) for r in runs] for name in SIGNALS}
    for name, (unit, _) in SIGNALS.items():
        figure(name, f"{name} ({unit})" if name != "e" else f"e = q - q_ref ({unit})",
               lambda j, name=name: [(r.k, values[name][i][:, j], labels[i]) for i, r in enumerate(runs)])

    def q_diff(j):
        lines = []
        for i, r in enumerate(runs[1:], start=1):
            k, ia, ib = np.intersect1d(ref.k, r.k, assume_unique=True, return_indices=True)
            lines.append((k, values["q"][i][ib, j] - values["q"][0][ia, j], f"[{labels[i]}] - [{labels[0]}]"))
        return lines

    figure("q_diff", "q difference (deg)", q_diff)
    return paths


def overlay_paths(label: str, signal: str, joint: str) -> str:
    """Entity path of one run's signal of one joint in the overlay recording."""
    return f"/runs/{label}/{signal}/{joint}"


def build_overlay_blueprint(labels: list[str], joint_names: tuple[str, ...]):
    """One tab per signal, one panel per joint, each overlaying that signal of every run; time on ``step``."""
    import rerun.blueprint as rrb

    tabs = []
    for name, (unit, _) in SIGNALS.items():
        views = [rrb.TimeSeriesView(name=f"{joint}: {name} ({unit})",
                                    contents=[overlay_paths(lab, name, joint) for lab in labels])
                 for joint in joint_names]
        tabs.append(rrb.Grid(*views, name=f"{name} ({unit})", grid_columns=2 if len(views) > 1 else 1))
    return rrb.Blueprint(rrb.Tabs(*tabs), rrb.TimePanel(timeline="step"), collapse_panels=True)


#: Line colours of the runs in the overlay recording (matplotlib's tab10).
_COLORS = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
           (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207))


def write_overlay_recording(runs: list[RecordedRun], path: str | os.PathLike[str]) -> Path:
    """One Rerun file overlaying ``runs`` (see the module docstring); return its path.

    Every run's :data:`SIGNALS` go under ``/runs/<label>/<signal>/<joint>``
    (:func:`run_labels`) on the ``step`` and ``sim_time`` timelines; the file's
    blueprint (:func:`build_overlay_blueprint`) overlays the runs per joint.
    """
    from smcspo.orchestrator.recording.schema import _rerun

    rr = _rerun()
    p = Path(path)
    labels = run_labels(runs)
    joint_names = runs[0].joint_names
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        rec = rr.RecordingStream(OVERLAY_APPLICATION_ID)
        rec.save(p, default_blueprint=build_overlay_blueprint(labels, joint_names))
        rec.send_recording_name("compare " + " vs ".join(labels))
        for i, (run, label) in enumerate(zip(runs, labels)):
            color = _COLORS[i % len(_COLORS)]
            times = [rr.TimeColumn("step", sequence=run.k),
                     rr.TimeColumn("sim_time", duration=np.round(run.t * 1e9).astype("timedelta64[ns]"))]
            for name in SIGNALS:
                vals = signal_values(run, name)
                for j, joint in enumerate(joint_names):
                    ep = overlay_paths(label, name, joint)
                    rec.log(ep, rr.SeriesLines(names=label, colors=color, widths=2.0 if i == 0 else 1.2),
                            static=True)
                    rr.send_columns(ep, indexes=times, columns=rr.Scalars.columns(scalars=vals[:, j]),
                                    recording=rec)
        rec.flush()
        rec.disconnect()
    except OSError as exc:
        raise RecordingError(f"cannot write the overlay recording {p}: {exc.strerror or exc}") from exc
    except Exception as exc:  # noqa: BLE001 - the Rerun chokepoint
        raise RecordingError(f"cannot write the overlay recording {p} with Rerun {rr.__version__}: {exc}") from exc
    return p
