"""The paper report's figures (matplotlib PNGs): Figs. 3-7 and the baseline comparison.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from smcspo.orchestrator.experiments.paper_runs import COST_LABELS, RunData


# --------------------------------------------------------------------------- figures
def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def fig_lambda_iterations(results: dict, runs: dict, path: Path) -> None:
    """Fig. 3: lambda_d over every iteration (one panel per cost), iterations laid end to end."""
    plt = _plt()
    fig, axes = plt.subplots(len(results), 1, figsize=(9, 2.4 * len(results)), squeeze=False)
    for ax, (cost, res) in zip(axes[:, 0], results.items()):
        offset = 0.0
        for i, run in enumerate(runs[cost]):
            if run.steps == 0:
                continue
            ax.plot(offset + run.t, run.lambda_d[:, res.protocol.joint], lw=0.6,
                    color=plt.cm.viridis(i / max(1, len(runs[cost]) - 1)))
            offset += run.t[-1] + run.t[1] - run.t[0] if run.steps > 1 else 1.0
        ax.set_ylabel("lambda_d (1/s)")
        ax.set_title(f"{COST_LABELS[cost]}: {len(res.iterations)} iterations, end to end", fontsize=9)
    axes[-1, 0].set_xlabel("simulated time over all iterations (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig_delta_lambda(results: dict, path: Path) -> None:
    """Fig. 4: Delta lambda_d = max - min of each iteration."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3.6))
    for cost, res in results.items():
        ax.plot(np.arange(1, len(res.iterations) + 1), [it.delta_lambda_d for it in res.iterations],
                "o-", ms=3, label=COST_LABELS[cost])
    ax.set_xlabel("iteration")
    _integer_ticks(ax)
    ax.set_ylabel("lambda_d,max - lambda_d,min (1/s)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig_mean_error(results: dict, path: Path, extra: dict | None = None) -> None:
    """Fig. 5: the criterion mean |ehat_2| per iteration, with the 0.05 deg threshold."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3.6))
    thr = None
    for cost, res in {**results, **(extra or {})}.items():
        ax.semilogy(np.arange(1, len(res.iterations) + 1), res.criterion_deg(), "o-", ms=3,
                    label=COST_LABELS.get(cost, cost))
        thr = res.protocol.threshold_deg
    if thr is not None:
        ax.axhline(thr, color="k", ls="--", lw=0.8, label=f"threshold {thr} deg")
    ax.set_xlabel("iteration")
    _integer_ticks(ax)
    ax.set_ylabel("mean |ehat_2| (deg)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _integer_ticks(ax) -> None:
    """Whole-number ticks on the x axis (iterations, cycles)."""
    from matplotlib.ticker import MaxNLocator

    ax.xaxis.set_major_locator(MaxNLocator(integer=True))


def fig_tracking(first: RunData, best: RunData, joint: int, path: Path, title: str,
                 best_label: str = "last iteration") -> None:
    """Fig. 6: joint tracking and error, the first iteration vs ``best`` (named ``best_label``:
    the iteration that met the criterion, or the lowest one when none did)."""
    plt = _plt()
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 5.4), sharex=True)
    a1.plot(first.t, np.degrees(first.q_ref[:, joint]), "k--", lw=1.0, label="reference")
    for run, lab in ((first, "first iteration"), (best, best_label)):
        a1.plot(run.t, np.degrees(run.q[:, joint]), lw=0.9, label=lab)
        a2.plot(run.t, np.degrees(run.q[:, joint] - run.q_ref[:, joint]), lw=0.9, label=lab)
    a1.set_ylabel(f"q{joint + 1} (deg)")
    a2.set_ylabel(f"e{joint + 1} = q - q_ref (deg)")
    a2.set_xlabel("t (s)")
    a1.legend(fontsize=8)
    a2.legend(fontsize=8)
    a1.set_title(title, fontsize=9)
    for a in (a1, a2):
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig_experiment(manual: RunData, tuned: RunData, joint: int, path: Path, labels=("manual", "auto-tuned")) -> None:
    """Fig. 7: joint-2 error and lambda_d, manual gains vs auto-tuned."""
    plt = _plt()
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 5.4), sharex=True)
    for run, lab in ((manual, labels[0]), (tuned, labels[1])):
        a1.plot(run.t, np.degrees(run.q[:, joint] - run.q_ref[:, joint]), lw=0.9, label=lab)
        a2.plot(run.t, run.lambda_d[:, joint], lw=0.9, label=lab)
    a1.set_ylabel(f"e{joint + 1} (deg)")
    a2.set_ylabel("lambda_d (1/s)")
    a2.set_xlabel("t (s)")
    for a in (a1, a2):
        a.legend(fontsize=8)
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fig_baselines(runs: dict, joint: int, path: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 3.8))
    for name, run in runs.items():
        if run.steps:
            ax.plot(run.t, np.degrees(run.q[:, joint] - run.q_ref[:, joint]), lw=0.8, label=name)
    ax.set_xlabel("t (s)")
    ax.set_ylabel(f"e{joint + 1} (deg)")
    ax.set_yscale("symlog", linthresh=0.01)
    ax.legend(fontsize=7, ncol=2)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)

