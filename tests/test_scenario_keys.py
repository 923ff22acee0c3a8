"""docs/scenarios.md is generated from the code and up to date; `smcspo scenarios` lists the shipped ones."""

from pathlib import Path

import pytest

from smcspo.orchestrator.commands.cli import main
from smcspo.orchestrator.runtime.scenario import SCENARIO_DIR, parse_scenario
from smcspo.orchestrator.runtime.scenario_keys import KEY_DOCS, default_of, markdown, schema_keys

DOC = Path(__file__).resolve().parents[1] / "docs" / "scenarios.md"


def test_every_accepted_key_is_documented_and_nothing_else():
    keys = schema_keys()
    assert len(keys) == len(set(keys))
    assert keys == list(KEY_DOCS)  # the parser's SCHEMA is made from the key description, in its order
    assert all(meaning for _, _, meaning in KEY_DOCS.values())


def test_docs_scenarios_md_is_the_generated_text():
    assert DOC.read_text() == markdown(), "regenerate: smcspo scenarios --keys > docs/scenarios.md"


def test_documented_defaults_are_the_parser_s():
    scn = parse_scenario({"controller": {"J": 1.0}}, "<test>")
    for key, value in (("time.dt", scn.dt), ("time.duration", scn.duration), ("plant.gravity", scn.gravity),
                       ("trajectory.t_hold", scn.t_hold), ("trajectory.t_move", scn.t_move),
                       ("runtime.step_deadline_s", scn.step_deadline_s),
                       ("runtime.startup_timeout_s", scn.startup_timeout_s)):
        assert float(default_of(key)) == value, key
    assert default_of("plant.kind") == f'"{scn.plant_kind}"' and default_of("robot.name") == f'"{scn.robot}"'
    assert default_of("controller.lambda_start") == "0.0" and default_of("controller.fade_end") == "0.0"


def test_smcspo_scenarios_lists_every_shipped_scenario(capsys):
    assert main(["scenarios"]) == 0
    out = capsys.readouterr().out
    for path in SCENARIO_DIR.glob("*.toml"):
        assert any(line.split()[0] == path.stem for line in out.splitlines() if line.strip())
    assert "geared KUKA iiwa" in out and "limit cycle" in out


@pytest.mark.parametrize("argv", [["scenarios", "--keys"]])
def test_keys_option_prints_the_markdown(argv, capsys):
    assert main(argv) == 0
    assert capsys.readouterr().out == markdown()
