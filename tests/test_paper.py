"""`smcspo paper --quick`: the report command runs end to end and writes non-trivial files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from smcspo.orchestrator.commands.cli import main
from smcspo.orchestrator.experiments.paper import PAPER_TABLE_II


#: what the quick run wrote on stderr (its progress bar, shown as on a terminal)
_STDERR: dict[str, str] = {}


@pytest.fixture(scope="module")
def quick_report(tmp_path_factory):
    import contextlib
    import io

    from smcspo.orchestrator.commands import progress

    out = tmp_path_factory.mktemp("paper")
    err = io.StringIO()
    with pytest.MonkeyPatch.context() as mp, contextlib.redirect_stderr(err):
        mp.setattr(progress, "wanted", lambda args: True)
        mp.setattr(progress, "DELAY_S", 0.0)
        assert main(["paper", "--quick", "--out", str(out)]) == 0
    _STDERR["text"] = err.getvalue()
    return out


def test_progress_bar_counts_every_part(quick_report):
    import re

    text = _STDERR["text"]
    ends = re.findall(r"paper: 100%\|[^|]*\| (\d+)/(\d+) ", text)
    assert ends, text[-500:]
    done, total = map(int, ends[-1])
    assert done == total >= 10                     # the parts, the baselines, the figures and report
    assert "figures and report" in text


def test_files_exist_and_are_not_trivial(quick_report):
    names = ["fig3_lambda_d.png", "fig4_delta_lambda_d.png", "fig5_mean_error.png",
             "fig6_joint2_tracking.png", "fig7_experiment_joint2.png", "fig_baselines_joint2.png",
             "fig_es_cycles.png"]
    for n in names:
        data = (quick_report / n).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n", n
        assert len(data) > 15_000, n           # a drawn figure, not an empty canvas
    md = (quick_report / "report.md").read_text()
    for n in names:
        assert f"]({n})" in md
    for heading in ("## Table II", "## Baselines", "## Where and why", "## Going past the paper",
                    "## ES that converges in one online run", "### With sensor noise: an interior optimum"):
        assert heading in md
    for c, v in PAPER_TABLE_II.items():          # the paper's numbers sit beside ours
        assert f"{v['lambda_star']:.4f}" in md


def test_results_are_consistent(quick_report):
    r = json.loads((quick_report / "results.json").read_text())
    assert set(r["table_ii"]) == {"es", "ie", "ise", "tise"}
    for c, t in r["table_ii"].items():
        assert len(t["iterations"]) == 2
        assert t["iterations"][1]["lambda_d_ini"] == pytest.approx(t["iterations"][0]["lambda_d_max"])
    for scn in ("paper-sim", "paper-exp"):
        b = r["baselines"][scn]
        assert {"smcspo_manual", "pd", "smc", "ctc", "smcspo_es"} <= set(b)
        for name, m in b.items():
            assert m["ok"], (scn, name, m.get("error"))
            e = np.array([j["rmse_deg"] for j in m["joints"]])
            assert np.all(np.isfinite(e)) and len(e) == (7 if scn == "paper-sim" else 6)
        # the ideal computed-torque reference tracks joint 2 better than PD without gravity compensation
        assert b["ctc"]["joints"][1]["rmse_deg"] < b["pd"]["joints"][1]["rmse_deg"]
    st = r["stability"]["paper-sim"]
    assert max(st["growth_rigid"]) > 0 > max(st["growth_with_armature"])


def test_array_sink_blocks_equal_steps():
    """ArraySink keeps the same arrays whether the orchestrator hands it blocks or single steps."""
    import numpy as np
    from numpy.testing import assert_array_equal

    from smcspo.orchestrator.experiments.paper import ArraySink
    from smcspo.orchestrator.runtime.records import STEP_ARRAY_FIELDS, StepBlock
    from smcspo.orchestrator.bench.recording import synthetic_records

    recs = synthetic_records(40, 3, seed=5)
    a, b = ArraySink(40, 3), ArraySink(40, 3)
    for r in recs:
        a.log_step(r)
    for i in range(0, 40, 8):
        c = recs[i:i + 8]
        b.log_steps(StepBlock(c[0].k, np.array([r.t for r in c]),
                              *(np.array([getattr(r, f) for r in c]) for f in STEP_ARRAY_FIELDS),
                              np.array([r.exchange_latency_s for r in c]), np.array([r.step_wall_s for r in c])))
    assert a.count == b.count == 40
    assert_array_equal(a.t, b.t)
    assert_array_equal(a.xtilde1, b.xtilde1)
    for f in ArraySink.FIELDS:
        assert_array_equal(a.arrays[f], b.arrays[f], err_msg=f)


def test_es_over_cycles_part(quick_report):
    """The one-run ES part: the ideal run's per-cycle criterion, the sweep with its minimum, the noisy ES run."""
    r = json.loads((quick_report / "results.json").read_text())["es_cycles"]
    cyc = r["ideal"]["cycles"]
    assert [c["index"] for c in cyc] == [0, 1] and [c["lambda_d_end"] for c in cyc] == [8.0, 12.0]
    pts = r["sweep"]["points"]
    assert [p["lambda_d"] for p in pts] == [20.0, 40.0, 60.0] and all(p["ok"] for p in pts)
    assert r["sweep"]["cost_min_deg"] == min(p["cost_deg"] for p in pts)
    assert r["noise_es"]["lambda_hat_per_pair"] == [10.0]
    md = (quick_report / "report.md").read_text()
    assert f"{r['sweep']['cost_min_deg']:.4f}" in md and "| 2 | 13 | 12.000 |" in md


def test_self_tune_part(quick_report):
    """The self-tune part in quick mode: the ES run's two cycles (-alpha, +alpha around 20) and the two
    fixed gains, in the results and the report."""
    r = json.loads((quick_report / "results.json").read_text())["self_tune"]
    (run,) = r["runs"]
    assert run["change"] is None and [c["lambda_d_end"] for c in run["es"]["cycles"]] == [12.0, 28.0]
    points = run["sweep"]["points"]
    assert [p["lambda_d"] for p in points] == [20.0, 150.0] and all(p["ok"] for p in points)
    md = (quick_report / "report.md").read_text()
    assert "## ES where it pays" in md and "1: 697.7" in md
