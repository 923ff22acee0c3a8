"""What the paper's figures say: a non-converged iteration is not called optimal, iterations and
cycles are whole-number ticks, the ideal-arm line stays visible beside the noisy one. Each figure
is drawn from small hand-made data; the axes are read just before the file is written."""

from __future__ import annotations

from types import SimpleNamespace

import matplotlib.figure
import numpy as np
import pytest

from smcspo.orchestrator.experiments import es_cycles
from smcspo.orchestrator.experiments.paper_figures import fig_mean_error, fig_tracking
from smcspo.orchestrator.experiments.paper_report import best_iteration_label


@pytest.fixture
def drawn(monkeypatch):
    """The figures drawn during the test: file name -> the figure, as it is saved."""
    figures = {}
    real = matplotlib.figure.Figure.savefig

    def keep(fig, fname, *a, **kw):
        fig.canvas.draw()
        figures[str(fname).rsplit("/", 1)[-1]] = fig
        return real(fig, fname, *a, **kw)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", keep)
    return figures


def _run(offset):
    t = np.arange(0, 1, 0.01)
    q_ref = np.stack([np.sin(t)] * 2, axis=1)
    return SimpleNamespace(t=t, q_ref=q_ref, q=q_ref + offset)


def test_fig6_names_a_non_converged_iteration_by_what_it_is(drawn, tmp_path):
    res = SimpleNamespace(converged=False, iterations=[0] * 6)
    label = best_iteration_label(res, 3)
    assert label == "iteration 4, lowest criterion (threshold not met)"
    assert best_iteration_label(SimpleNamespace(converged=True, iterations=[0] * 6), 5) == \
        "iteration 6 (criterion met)"
    fig_tracking(_run(0.01), _run(0.001), 1, tmp_path / "fig6.png", "title", best_label=label)
    texts = [t.get_text() for ax in drawn["fig6.png"].axes for t in ax.get_legend().get_texts()]
    assert label in texts and not any("optimal" in t for t in texts)


def test_fig5_iteration_ticks_are_whole_numbers(drawn, tmp_path):
    res = SimpleNamespace(iterations=[0] * 3, criterion_deg=lambda: np.array([0.3, 0.1, 0.04]),
                          protocol=SimpleNamespace(threshold_deg=0.05))
    fig_mean_error({"tise": res}, tmp_path / "fig5.png")
    ax = drawn["fig5.png"].axes[0]
    lo, hi = ax.get_xlim()
    ticks = [x for x in ax.get_xticks() if lo <= x <= hi]
    assert ticks and all(float(x).is_integer() for x in ticks), ticks


def test_es_cycles_figure_keeps_the_ideal_arm_visible_under_the_noisy_run(drawn, tmp_path):
    cyc = lambda lam: [{"index": i, "lambda_d_end": v, "mean_abs_ehat_deg": 0.1 / (i + 1)} for i, v in enumerate(lam)]  # noqa: E731
    ideal = {"cycles": cyc([10, 14, 18, 22, 26])}
    noisy = {"cycles": cyc([10, 14, 18, 21, 22]), "lambda_settled": 22.0, "lambda_settled_spread": [21.0, 23.0]}
    sweep = {"points": [{"ok": True, "lambda_d": 10, "cost_deg": 0.2}, {"ok": True, "lambda_d": 20, "cost_deg": 0.1}]}
    es_cycles.figure(sweep, noisy, ideal, tmp_path / "fig_es_cycles.png")
    ax = drawn["fig_es_cycles.png"].axes[1]
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    ideal_line, noisy_line = lines["lambda_d, ideal arm"], lines["lambda_d, sensor noise"]
    # where the two coincide (cycles 1-3) the noisy line is drawn over the ideal one: it must be
    # thinner and broken (dashed), with hollow markers, so that the ideal one shows through
    assert noisy_line.get_zorder() > ideal_line.get_zorder()
    assert noisy_line.get_linewidth() < ideal_line.get_linewidth()
    assert noisy_line.get_linestyle() == "--" and noisy_line.get_markerfacecolor() == "none"
    lo, hi = ax.get_xlim()
    assert all(float(x).is_integer() for x in ax.get_xticks() if lo <= x <= hi)
