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
