"""The robustness study (orchestrator.experiments.robustness, `smcspo robustness`) on short runs."""

from __future__ import annotations

import json

import numpy as np
import pytest

from smcspo.orchestrator.commands.cli import main


@pytest.fixture(scope="module")
def quick_study(tmp_path_factory):
    out = tmp_path_factory.mktemp("robust")
    code = main(["robustness", "--out", str(out), "--quick", "--payloads", "0", "3", "--friction", "1",
                 "--noise", "both", "--controllers", "smcspo_tuned", "pd", "ctc_nominal"])
    assert code == 0
    return out, json.loads((out / "robustness.json").read_text())


def _run(data, controller, payload, noise):
    (r,) = [r for r in data["runs"] if r["controller"] == controller
            and r["condition"]["payload_kg"] == payload and r["condition"]["noise"] == noise]
    return r


def test_every_cell_runs_and_the_report_has_the_table_and_figure(quick_study):
    out, data = quick_study
    assert len(data["runs"]) == 2 * 1 * 2 * 3 and all(r["ok"] for r in data["runs"])
    assert all(len(r["joints"]) == 7 for r in data["runs"])
    md = (out / "robustness.md").read_text()
    assert md.count("| ctc_nominal |") == 1 + 2 * 4 and "![robustness](robustness.png)" in md  # summary + 2 tables
    assert (out / "robustness.png").stat().st_size > 10_000


def test_the_study_measures_what_it_varies(quick_study):
    _, data = quick_study
    rmse2 = lambda r: r["joints"][1]["rmse_deg"]  # noqa: E731
    # computed torque's nominal model lacks the payload: its joint-2 error grows with it
    assert rmse2(_run(data, "ctc_nominal", 3.0, False)) > 2 * rmse2(_run(data, "ctc_nominal", 0.0, False))
    # the payload is carried: more torque with it
    tau = lambda r: np.sqrt(np.mean([j["effort_rms_nm"] ** 2 for j in r["joints"]]))  # noqa: E731
    assert tau(_run(data, "pd", 3.0, False)) > tau(_run(data, "pd", 0.0, False))
    # sensor noise reaches the torque (chattering) of a law that differentiates nothing on its own
    chat = lambda r: sum(j["chattering_nm"] for j in r["joints"])  # noqa: E731
    assert chat(_run(data, "pd", 0.0, True)) > 1.2 * chat(_run(data, "pd", 0.0, False))


def test_bad_study_arguments_are_clear_errors(tmp_path, capsys):
    assert main(["robustness", "--out", str(tmp_path), "--payloads", "-1"]) == 2
    assert "--payloads" in capsys.readouterr().err
    assert main(["robustness", "--out", str(tmp_path), "--lambda-tuned", "0"]) == 2
    assert "--lambda-tuned" in capsys.readouterr().err


def test_settle_cycle_and_the_cycles_summary():
    """The settle cycle is the first from which the gain stays within alpha + 5 % of its last value; the
    summary compares each ES run's last-cycles cost with the best and the tuned fixed gain's."""
    from smcspo.orchestrator.experiments.robustness import settle_cycle, summarise_cycles

    assert settle_cycle([12.0, 28.0, 88.5, 104.5, 128.7, 144.7, 133.1, 141.1, 141.1], 8.0) == 5
    assert settle_cycle([10.0, 10.0], 1.0) == 1 and settle_cycle([], 1.0) is None
    cond = {"payload_kg": 0.0, "friction_scale": 1.0, "noise": False}
    fixed = [{"condition": cond, "what": "fixed", "lambda_start": g, "ok": True, "alpha": 8.0,
              "cycles": [{"cost": 9.0, "lambda_d": g}] + [{"cost": c, "lambda_d": g}] * 3}
             for g, c in ((40.0, 4.0), (140.0, 2.0))]
    es = {"condition": cond, "what": "es_low", "lambda_start": 20.0, "ok": True, "alpha": 8.0,
          "cycles": [{"cost": 50.0, "lambda_d": 12.0}, {"cost": 3.0, "lambda_d": 130.0},
                     {"cost": 2.2, "lambda_d": 131.0}, {"cost": 2.0, "lambda_d": 131.0}]}
    (row,) = summarise_cycles(fixed + [es], lambda_tuned=40.0, last=2)
    assert (row["best_gain"], row["best_cost"], row["tuned_cost"]) == (140.0, 2.0, 4.0)   # first cycle left out
    e = row["es_low"]
    assert (e["settle_cycle"], e["gain"]) == (2, 131.0)
    assert e["cost"] == pytest.approx(2.1) and e["vs_best"] == pytest.approx(0.05)
    assert e["vs_tuned"] == pytest.approx(2.1 / 4.0 - 1.0)


@pytest.mark.slow
def test_es_cycles_study_quick(tmp_path):
    """`smcspo robustness --es-cycles --quick` on one condition: both ES runs and the sweep, the report."""
    out = tmp_path / "rc"
    assert main(["robustness", "--es-cycles", "--quick", "--out", str(out), "--payloads", "0", "--friction", "1",
                 "--noise", "off"]) == 0
    data = json.loads((out / "robustness-cycles.json").read_text())
    assert [r["what"] for r in data["runs"]][:2] == ["es_low", "es_tuned"] and len(data["runs"]) == 2 + 4
    (row,) = data["conditions"]
    assert row["es_low"]["lambda_start"] == 20.0 and row["es_tuned"]["lambda_start"] == 140.0
    assert all(len(r["cycles"]) == 2 for r in data["runs"])
    assert "| 0 | x1 | off |" in (out / "robustness-cycles.md").read_text()


def test_es_cycles_needs_a_cycles_scenario(tmp_path, capsys):
    assert main(["robustness", "--es-cycles", "--quick", "--out", str(tmp_path), "--scenario", "paper-sim"]) == 2
    assert "es_update" in capsys.readouterr().err
