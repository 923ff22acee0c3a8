"""The report of a sweep (``smcspo sweep report``): one figure per result column over each swept key,
and ``report.md`` with the table of points (:func:`report`, from the results :mod:`.sweep` wrote).
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from smcspo.common.errors import RecordingError
from smcspo.orchestrator.experiments.sweep import RESULTS_PARQUET, STATUSES, _read_meta, read_results, toml_literal


#: Run-level columns :func:`report` plots beside the per-joint figures (the others are bookkeeping).
RUN_FIGURES = ("steps", "wall_time_s", "steps_per_s")


def figure_groups(columns: Sequence[str], rows: Sequence[dict]) -> dict[str, list[str]]:
    """The figures of the table: ``{"rmse_deg": ["joint_1.rmse_deg", ...], ..., "steps": ["steps"], ...}``.

    Every numeric per-joint column ``joint_<i>.<figure>``, grouped by figure,
    and the run-level :data:`RUN_FIGURES`.
    """
    def numeric(c: str) -> bool:
        vals = [r.get(c) for r in rows if r.get(c) is not None]
        return bool(vals) and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals)

    groups: dict[str, list[str]] = {}
    for c in columns:
        head, _, fig = c.partition(".")
        if head.startswith("joint_") and head[6:].isdigit() and fig and numeric(c):
            groups.setdefault(fig, []).append(c)
    for c in RUN_FIGURES:
        if c in columns and numeric(c):
            groups[c] = [c]
    return groups


#: Axis titles of the figures :func:`report` plots (the summary's names, with their units).
FIGURE_LABELS = {
    "rmse_deg": "RMS tracking error (deg)", "max_abs_err_deg": "max |e| (deg)", "mean_abs_err_deg": "mean |e| (deg)",
    "lambda_d_final": "lambda_d at the end (1/s)", "startup_max_abs_err_deg": "max |e| before the move (deg)",
    "max_abs_err_after_startup_deg": "max |e| from the move on (deg)",
    "final_hold_pp_deg": "peak-to-peak e, final hold (deg)", "steps": "steps completed",
    "wall_time_s": "wall time of the run (s)", "steps_per_s": "speed (steps per wall second)",
}


def figure_label(name: str) -> str:
    """The axis title of a figure of the results table, with its unit (from its name's suffix
    when it is not in :data:`FIGURE_LABELS`)."""
    if name in FIGURE_LABELS:
        return FIGURE_LABELS[name]
    for suffix, unit in (("_deg", "deg"), ("_per_s", "1/s"), ("_s", "s"), ("_nm", "N m"), ("_rad", "rad")):
        if name.endswith(suffix):
            return f"{name} ({unit})"
    return name


def key_label(key: str) -> str:
    """The axis title of a swept scenario key: the key with its unit (docs/scenarios.md)."""
    from smcspo.orchestrator.runtime.scenario_keys import KEY_DOCS

    unit = KEY_DOCS.get(key, (None, "", ""))[1]
    return f"{key} ({unit})" if unit and unit != "-" else key


#: Markers telling apart the values of the other swept keys in a plot against one key.
_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*", "<", ">")


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.4g}"
    s = toml_literal(v) if not isinstance(v, str) else v
    return s.replace("|", "\\|").replace("\n", " ")


def report(sweep_dir: str | os.PathLike[str]) -> Path:
    """PNG plots of every figure against every swept key and ``report.md`` with the table; return its path."""
    d = Path(sweep_dir)
    if not (d / RESULTS_PARQUET).is_file():
        raise RecordingError(f"{d}: no {RESULTS_PARQUET}; give the --out directory of a sweep")
    rows, meta = read_results(d)
    keys = list(meta.get("keys") or _read_meta(d).get("keys") or [])
    rows.sort(key=lambda r: r["point"])
    columns = list(rows[0].keys()) if rows else []
    groups = figure_groups(columns, rows)
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plots = d / "plots"
    plots.mkdir(exist_ok=True)
    images = []
    from matplotlib.lines import Line2D

    for key in keys:
        xs_all = [r.get(key) for r in rows]
        categorical = not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in xs_all)
        cats = sorted({_fmt(x) for x in xs_all}) if categorical else None
        others = [k for k in keys if k != key]
        # the other swept keys' values of each point: one marker per combination
        combo_of = [", ".join(f"{k}={_fmt(r.get(k))}" for k in others) for r in rows]
        combos = sorted(set(combo_of))
        marker = {c: _MARKERS[i % len(_MARKERS)] for i, c in enumerate(combos)}
        for fig_name, cols in groups.items():
            fig, ax = plt.subplots(figsize=(6.8, 4.2))
            for ci, c in enumerate(cols):
                for combo in combos:
                    pts = [(x, r.get(c)) for x, r, cb in zip(xs_all, rows, combo_of)
                           if cb == combo and r.get(c) is not None
                           and not (isinstance(r.get(c), float) and math.isnan(r.get(c)))]
                    if not pts:
                        continue
                    xs = [cats.index(_fmt(x)) if categorical else x for x, _ in pts]
                    ax.plot(xs, [y for _, y in pts], marker[combo], ms=5, alpha=0.8, color=f"C{ci % 10}",
                            mfc="none" if len(combos) > 1 and combos.index(combo) % 2 else f"C{ci % 10}")
            if categorical:
                ax.set_xticks(range(len(cats)), cats, rotation=20)
            ax.set_xlabel(key_label(key))
            ax.set_ylabel(figure_label(fig_name))
            ax.set_title(f"{figure_label(fig_name)} vs {key} ({len(rows)} points)", fontsize=10)
            ax.grid(True, alpha=0.3)
            handles = []
            if len(cols) > 1:  # the joints by colour
                handles += [Line2D([], [], color=f"C{ci % 10}", ls="", marker="o", label=c.partition(".")[0])
                            for ci, c in enumerate(cols)]
            if len(combos) > 1:  # the other keys' values by marker
                handles += [Line2D([], [], color="0.3", ls="", marker=marker[cb],
                                   mfc="none" if i % 2 else "0.3", label=cb) for i, cb in enumerate(combos)]
            if handles:
                ax.legend(handles=handles, fontsize=7, ncol=2)
            fig.tight_layout()
            name = f"{fig_name}--{key}.png".replace("/", "_")
            fig.savefig(plots / name, dpi=100)
            plt.close(fig)
            images.append(name)

    joint_figs = [f for f, cols in groups.items() if cols[0].startswith("joint_")]
    counts = {s: sum(1 for r in rows if r.get("status") == s) for s in STATUSES}
    lines = [f"# Sweep {d.name}", "",
             f"{len(rows)} of {meta.get('points', len(rows))} points: "
             + ", ".join(f"{n} {s}" for s, n in counts.items() if n) + ".", "",
             "Per-joint figures: the largest over the joints. Full table: `results.parquet`, `results.csv`.", ""]
    head = ["point"] + keys + ["status", "wall_time_s"] + [f"max {f}" for f in joint_figs] + ["error"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        worst = []
        for f in joint_figs:
            vals = [r.get(c) for c in groups[f] if isinstance(r.get(c), (int, float))]
            worst.append(max(vals) if vals else None)
        err = r.get("error") or ""
        cells = [r["point"]] + [r.get(k) for k in keys] + [r.get("status"), r.get("wall_time_s")] + worst \
            + [err[:80] + ("..." if len(err) > 80 else "")]
        lines.append("| " + " | ".join(_fmt(c) for c in cells) + " |")
    lines += ["", "## Plots", ""] + [f"![{n}](plots/{n})" for n in images] + [""]
    path = d / "report.md"
    path.write_text("\n".join(lines))
    return path
