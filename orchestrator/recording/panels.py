"""The figure both ``smcspo report`` and ``smcspo compare`` draw per signal: one panel per joint, in
two columns when there are several, each titled with its joint and labelled with the signal's unit.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

from smcspo.common.errors import RecordingError


def pyplot():
    """matplotlib's ``pyplot`` on the Agg backend (PNG files, no display needed)."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    return plt


def output_dir(out_dir: str | os.PathLike[str], what: str) -> Path:
    """``out_dir``, made if missing; a RecordingError naming ``what`` folder it is when it cannot be."""
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RecordingError(f"cannot create the {what} folder {out}: {exc.strerror or exc}") from exc
    return out


def grid(n: int) -> tuple[int, int]:
    """Rows and columns for ``n`` panels (two columns when ``n > 1``)."""
    cols = 2 if n > 1 else 1
    return math.ceil(n / cols), cols


def joint_panels(plt, joint_names, ylabel: str, xlabel: str, extra_height: float):
    """A figure with one panel per joint of ``joint_names`` (shared x axis, grid on, unused panels
    hidden, ``xlabel`` under the bottom row); the figure and the panels, in joint order.
    ``extra_height`` (in): room for the title and legend above the panels."""
    n = len(joint_names)
    rows, cols = grid(n)
    fig, axes = plt.subplots(rows, cols, figsize=(6.0 * cols, 2.3 * rows + extra_height), sharex=True,
                             squeeze=False)
    panels = []
    for j in range(rows * cols):
        ax = axes[j // cols][j % cols]
        if j >= n:
            ax.set_visible(False)
            continue
        ax.set_title(joint_names[j], fontsize=10)
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        panels.append(ax)
    for ax in axes[-1]:
        ax.set_xlabel(xlabel)
    return fig, panels


def save(plt, fig, path: Path) -> Path:
    """Write the figure as a PNG (110 dpi) and close it."""
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
